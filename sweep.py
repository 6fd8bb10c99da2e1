"""What-if grids: ``muscleplan sweep INPUT --user me.toml --vary quadriceps=0.5:1.0:6 --out DIR``.

Each ``--vary KEY=LOW:HIGH:N`` is an axis of N evenly spaced values; the grid is their product.
KEY is a strength group or muscle of the profile's ``[strength]`` table (factors, 1 = the
reference adult) or ``mass_kg`` / ``height_m`` of its ``[user]`` table. Every point gets the
base profile with those values (a varied group replaces the base's factors of its muscles) and
is planned as one trial of a batch (``muscleplan.batch``: local processes or Ray, resumable), in
``DIR/<point id>/``. ``DIR/sweep.csv`` has one row per point: the values, status, feasible,
effort, peak activation per muscle, peak joint torque, least COP margin and the diagnosis;
``DIR/sweep.png`` shows effort and feasibility over the grid. Infeasible points keep their row
and their diagnosis.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
from muscleplan.errors import InputError

USER_KEYS = ("mass_kg", "height_m")
MAX_POINTS = 4096


def parse_vary(text: str, *, muscles) -> tuple[str, np.ndarray]:
    """``KEY=LOW:HIGH:N`` -> (KEY, N values); ``InputError`` naming the option and value."""
    from muscleplan.retarget.profile import MUSCLE_GROUPS

    key, sep, spec = text.partition("=")
    key = key.strip()
    parts = spec.split(":")
    if not sep or len(parts) != 3:
        raise InputError(f"--vary {text!r}: expected KEY=LOW:HIGH:N, e.g. quadriceps=0.5:1.0:6")
    allowed = (*USER_KEYS, *MUSCLE_GROUPS, *muscles)
    if key not in allowed:
        raise InputError(f"--vary {text!r}: unknown key {key!r}; expected one of {', '.join(allowed)}")
    try:
        low, high, count = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise InputError(f"--vary {text!r}: LOW and HIGH must be numbers and N a whole number") from None
    if not (math.isfinite(low) and math.isfinite(high)) or count < 1 or (count == 1 and low != high):
        raise InputError(f"--vary {text!r}: expected finite LOW, HIGH and N >= 1 (N = 1 only when LOW = HIGH)")
    return key, np.linspace(low, high, count)


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise InputError(f"profile value {value!r}: cannot be written")


def profile_text(profile: dict) -> str:
    """A profile (tables of scalars and [min, max] pairs) as TOML text, deterministic."""
    lines = []
    for table in ("user", "segments_m", "strength", "joint_range_deg"):
        if profile.get(table):
            lines.append(f"[{table}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in profile[table].items()]
            lines.append("")
    return "\n".join(lines)


def point_profile(base: dict, values: dict) -> dict:
    """The base profile (TOML tables) with the grid point's values set."""
    from muscleplan.retarget.profile import MUSCLE_GROUPS

    profile = {table: dict(content) for table, content in base.items()}
    strength = profile.setdefault("strength", {})
    for key, value in values.items():
        if key in USER_KEYS:
            profile["user"][key] = float(value)
        else:
            for muscle in MUSCLE_GROUPS.get(key, ()):
                strength.pop(muscle, None)  # the varied group sets its muscles
            strength[key] = float(value)
    if not strength:
        profile.pop("strength")
    return profile


def run_sweep(
    input_path, user, varies: list[str], out, *, options: dict | None = None, jobs=None, ray_address=None,
    device="cpu", quiet=False, lockstep=None,
):  # fmt: skip
    """Plan every grid point (module docstring); returns the batch result and the sweep rows."""
    from muscleplan import batch, sim
    from muscleplan.output import BATCH_FORMAT, BATCH_MARKER, check_batch_folder, write_json

    batch.check_pool(jobs, ray_address, lockstep)
    input_path, user = Path(input_path), Path(user)
    base = sim.read_toml(user, "user profile")
    model = (options or {}).get("model", "paper")
    muscles = sim.preset(model).muscle_names if model in sim.PRESETS else ()
    axes = [parse_vary(v, muscles=muscles) for v in varies]
    if not axes:
        raise InputError("--vary: give at least one axis, e.g. --vary quadriceps=0.5:1.0:6")
    keys = [k for k, _ in axes]
    if len(set(keys)) != len(keys):
        raise InputError(f"--vary: the key {next(k for k in keys if keys.count(k) > 1)!r} is given twice")
    grid = list(itertools.product(*(values for _, values in axes)))
    if len(grid) > MAX_POINTS:
        raise InputError(f"--vary: {len(grid)} points; at most {MAX_POINTS} in one sweep")
    from muscleplan import retarget

    for combo in (grid[0], grid[-1]) if len(grid) > 1 else grid:  # the corners: every value's extremes
        values = dict(zip(keys, (float(v) for v in combo)))
        try:
            retarget.profile_from_dict(point_profile(base, values), origin=str(user), muscles=muscles or None)
        except InputError as exc:
            raise InputError(f"--vary {', '.join(varies)}: the point {values} is not a valid profile: {exc}") from None
    folder = check_batch_folder(out, inputs=[input_path, user])
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / BATCH_MARKER).exists():
        write_json(folder / BATCH_MARKER, {"format": BATCH_FORMAT})
    profiles = folder / ".sweep"
    profiles.mkdir(exist_ok=True)
    digits = len(str(len(grid) - 1))
    trials, points = [], []
    for n, combo in enumerate(grid):
        values = dict(zip(keys, (float(v) for v in combo)))
        point = f"p{n:0{digits}d}"
        path = profiles / f"{point}.toml"
        text = profile_text(point_profile(base, values))
        if not path.exists() or path.read_text() != text:
            path.write_text(text)
        trials.append(batch.Trial(point, input_path.resolve(), path, dict(options or {}), f"sweep point {point}"))
        points.append((point, values))
    result = batch.run_trials(
        trials, folder, jobs=jobs, ray_address=ray_address, device=device, quiet=quiet, lockstep=lockstep
    )
    rows = sweep_rows(folder, points, result.rows, muscles)
    write_sweep_csv(folder / "sweep.csv", rows, keys, muscles)
    sweep_figure(folder / "sweep.png", rows, keys)
    return result, rows


def sweep_rows(folder: Path, points, batch_rows, muscles) -> list[dict]:
    """One row per point: its values, the trial's outcome, peaks and margins from its folder."""
    import pandas as pd

    by_id = {r["id"]: r for r in batch_rows}
    rows = []
    for point, values in points:
        trial = by_id[point]
        row = {"id": point, **values, "status": trial["status"], "feasible": trial.get("feasible"),
               "effort_s": trial.get("effort_s"), "diagnosis": trial.get("diagnosis") or ""}  # fmt: skip
        plan_json = folder / point / "plan.json"
        if plan_json.exists() and trial["status"] in ("ok", "incomplete"):
            summary = json.loads(plan_json.read_text())
            for muscle in muscles:
                row[f"peak_{muscle}"] = (summary.get("peak_activation") or {}).get(muscle)
            row["min_cop_margin_m"] = summary.get("min_cop_margin_m")
            torques = pd.read_csv(folder / point / "torques.csv").drop(columns="time_s")
            row["peak_joint_torque_Nm"] = float(torques.abs().to_numpy().max())
            row["peak_torque_joint"] = torques.abs().max().idxmax().removesuffix("_moment_Nm")
        rows.append(row)
    return rows


def write_sweep_csv(path: Path, rows, keys, muscles) -> None:
    from muscleplan import batch

    columns = ["id", *keys, "status", "feasible", "effort_s", *(f"peak_{m}" for m in muscles),
               "peak_joint_torque_Nm", "peak_torque_joint", "min_cop_margin_m", "diagnosis"]  # fmt: skip
    handle, tmp = tempfile.mkstemp(prefix=".sweep.csv.tmp-", dir=path.parent)
    with os.fdopen(handle, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([batch.csv_cell(row.get(c)) for c in columns])
    os.replace(tmp, path)


def sweep_figure(path: Path, rows, keys) -> None:
    """Effort over the grid (one axis: a line; two: a map, the first two axes), infeasible
    points crossed out."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    effort = np.array([r["effort_s"] if r.get("effort_s") is not None else np.nan for r in rows], float)
    feasible = np.array([bool(r.get("feasible")) for r in rows])
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    if len(keys) == 1:
        x = np.array([r[keys[0]] for r in rows])
        ax.plot(x[feasible], effort[feasible], "o-", label="feasible")
        ax.plot(x[~feasible], np.where(np.isfinite(effort[~feasible]), effort[~feasible], 0.0), "x", color="tab:red",
                ms=10, mew=2, label="infeasible (effort so far)")  # fmt: skip
        ax.set(xlabel=keys[0], ylabel="muscle effort [s]")
        ax.legend()
    else:
        xs, ys = sorted({r[keys[0]] for r in rows}), sorted({r[keys[1]] for r in rows})
        grid = np.full((len(ys), len(xs)), np.nan)
        for r, e, ok in zip(rows, effort, feasible):
            if ok:
                grid[ys.index(r[keys[1]]), xs.index(r[keys[0]])] = e
        image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis",
                          extent=(-0.5, len(xs) - 0.5, -0.5, len(ys) - 0.5))  # fmt: skip
        fig.colorbar(image, ax=ax, label="muscle effort [s] (feasible points)")
        for r, ok in zip(rows, feasible):
            if not ok:
                ax.plot(xs.index(r[keys[0]]), ys.index(r[keys[1]]), "x", color="tab:red", ms=14, mew=3)
        ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
        ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
        ax.set(xlabel=keys[0], ylabel=keys[1])
        if len(keys) > 2:
            ax.set_title(f"(the other axes {', '.join(keys[2:])}: the last point drawn per cell)")
    fig.suptitle("Effort over the sweep (red x: infeasible)")
    fig.savefig(path, dpi=100)
    plt.close(fig)
