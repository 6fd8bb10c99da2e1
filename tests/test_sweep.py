"""`muscleplan sweep`: a what-if grid of strengths and body sizes, end to end on a 2x2 grid."""

import csv
import re
import tomllib

import pytest
from muscleplan import batch, sweep
from muscleplan.cli.main import main
from muscleplan.errors import InputError

from tests.test_batch import _squat_csv


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sweep")
    _squat_csv(folder / "squat.csv")
    (folder / "me.toml").write_text('[user]\nheight_m = 1.70\nmass_kg = 70\nsex = "male"\n[strength]\nvasti = 0.8\n')
    out = folder / "out"
    code = main(["sweep", str(folder / "squat.csv"), "--user", str(folder / "me.toml"), "--vary",
                 "quadriceps=0.1:1.0:2", "--vary", "mass_kg=60:90:2", "--max-expansions", "300", "--out", str(out),
                 "--quiet"])  # fmt: skip
    return folder, out, code


def _rows(out):
    with open(out / "sweep.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def test_sweep_plans_every_point_and_reports_the_infeasible_ones(grid):
    folder, out, code = grid
    assert code == 0
    rows = _rows(out)
    assert [(r["id"], float(r["quadriceps"]), float(r["mass_kg"])) for r in rows] == [
        ("p0", 0.1, 60.0), ("p1", 0.1, 90.0), ("p2", 1.0, 60.0), ("p3", 1.0, 90.0)
    ]  # fmt: skip
    weak, strong = rows[:2], rows[2:]
    assert all(r["feasible"] == "false" and r["status"] == "incomplete" and "not reached" in r["diagnosis"]
               for r in weak)  # fmt: skip
    assert all(r["feasible"] == "true" and r["status"] == "ok" and r["diagnosis"] == "" for r in strong)
    # a heavier body needs more effort and more torque for the same squat
    assert float(strong[1]["effort_s"]) > float(strong[0]["effort_s"])
    assert float(strong[1]["peak_joint_torque_Nm"]) > float(strong[0]["peak_joint_torque_Nm"])
    assert float(strong[0]["peak_vasti"]) > 0.3 and float(strong[0]["min_cop_margin_m"]) > 0
    assert (out / "sweep.png").stat().st_size > 10_000 and (out / "p3" / "report.html").exists()
    # the point's profile: the base with the values; the varied group replaces vasti's own factor
    profile = tomllib.loads((out / ".sweep" / "p3.toml").read_text())
    assert profile["user"]["mass_kg"] == 90.0 and profile["strength"] == {"quadriceps": 1.0}
    # the same sweep again does no work
    again = ["sweep", str(folder / "squat.csv"), "--user", str(folder / "me.toml"), "--vary", "quadriceps=0.1:1.0:2",
             "--vary", "mass_kg=60:90:2", "--max-expansions", "300", "--out", str(out), "--quiet"]  # fmt: skip
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("p*/plan.json")}
    assert main(again) == 0 and {p: p.stat().st_mtime_ns for p in stamps} == stamps and len(stamps) == 4
    assert [r["id"] for r in batch.read_summary(out / "summary.csv")] == ["p0", "p1", "p2", "p3"]


@pytest.mark.parametrize(
    "vary, message",
    [
        ("quadriceps", "expected KEY=LOW:HIGH:N"),
        ("speed=1:2:3", "unknown key 'speed'"),
        ("mass_kg=60:90:0", "N >= 1"),
        ("quadriceps=0.5:9:2", "not a valid profile"),
    ],
)
def test_bad_axes_are_refused(grid, tmp_path, capsys, vary, message):
    folder, _, _ = grid
    out = tmp_path / "never"
    args = ["sweep", str(folder / "squat.csv"), "--user", str(folder / "me.toml"), "--vary", vary, "--out", str(out)]
    assert main(args) == 2
    assert message in capsys.readouterr().err and not out.exists()
    with pytest.raises(InputError):
        sweep.parse_vary("x", muscles=())


def test_a_sweep_needs_the_base_profile(grid, tmp_path, capsys):
    folder, _, _ = grid
    out = tmp_path / "never"
    assert main(["sweep", str(folder / "squat.csv"), "--vary", "mass_kg=60:90:2", "--out", str(out)]) == 2
    assert "--user: a sweep varies a user profile" in capsys.readouterr().err and not out.exists()


def test_a_sweep_in_lockstep_plans_every_point_as_the_worker_processes_do(grid, tmp_path, capsys):
    """``--lockstep 4``: the four points in this process, their simulator launches shared; every
    point's plan is the one made alone: its table row is the worker processes' (apart from
    timings), and its files are, byte for byte, those of ``--jobs 1`` (one after another in this
    process). The files are compared within one process: the workers run NumPy's BLAS on one
    thread each (``batch.THREAD_VARIABLES``), and a large matrix product threaded otherwise
    differs in its last bits, which a plan's feedback grows to 1e-5 in an activation (seen on
    one point of four)."""
    folder, out, _ = grid
    shared, alone = tmp_path / "lockstep", tmp_path / "alone"
    args = ["sweep", str(folder / "squat.csv"), "--user", str(folder / "me.toml"), "--vary", "quadriceps=0.1:1.0:2",
            "--vary", "mass_kg=60:90:2", "--max-expansions", "300", "--out", str(shared),
            "--lockstep", "4"]  # fmt: skip
    assert main(args) == 0
    assert main([*args[:-4], "--out", str(alone), "--jobs", "1", "--quiet"]) == 0

    def untimed(rows):  # a diagnosis names the time the search took
        return [{k: re.sub(r"the plan [0-9.]+ s", "the plan _ s", v) for k, v in r.items() if k not in timing}
                for r in rows]  # fmt: skip

    timing = {"seconds", "host"}
    assert untimed(_rows(shared)) == untimed(_rows(out)) == untimed(_rows(alone))
    for point in ("p0", "p1", "p2", "p3"):
        tables = sorted(p.name for p in (alone / point).glob("*.csv"))
        assert {"motion.csv", "activations.csv", "torques.csv"} <= set(tables)
        for name in tables:
            assert (shared / point / name).read_bytes() == (alone / point / name).read_bytes(), (point, name)
    # --lockstep is for this process only, and a whole number: refused before anything is written
    never = tmp_path / "never"
    for bad in (["--lockstep", "2", "--jobs", "2"], ["--lockstep", "0"]):
        assert main([*args[:-4], "--out", str(never), *bad]) == 2
        assert "not with --jobs or --ray" in capsys.readouterr().err and not never.exists()
