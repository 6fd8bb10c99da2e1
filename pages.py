"""Pages people open in a browser: ``report.html`` of a plan folder and ``index.html`` of a batch.

Both are one self-contained file: the figures are embedded as data URIs and the video as
base64 that a few lines of script turn into a Blob URL (so it plays from disk, with no server,
no network and no size limit on ``data:`` URLs). Everything shown is read from the files of
the folder (``plan.json``, the PNGs, ``motion.mp4``), so ``muscleplan report`` can redraw it.
"""

from __future__ import annotations

import base64
import contextlib
import html
import json
from pathlib import Path

FIGURES = (
    ("activations.png", "Muscle activations over time"),
    ("angles.png", "Joint angles, plan and expert"),
    ("balance.png", "Balance: centre of pressure and ground reaction"),
    ("filmstrip.png", "Stick figures at regular times"),
)

_STYLE = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;max-width:1100px;
 color:#222;line-height:1.45;padding:0 1em}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ddd;padding:.25em .6em;text-align:left}
th{background:#f4f4f4}td.num{text-align:right;font-variant-numeric:tabular-nums}
.badge{display:inline-block;padding:.1em .6em;border-radius:.8em;color:#fff;font-weight:600;white-space:nowrap}
.ok{background:#2a7d2e}.incomplete{background:#b26a00}.bad{background:#a12}.error{background:#555}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}figcaption{color:#555;font-size:.9em}
video{max-width:100%;background:#000}.small{color:#666;font-size:.9em}img.thumb{width:240px}
"""

STATUS_CLASS = {"ok": "ok", "incomplete": "incomplete", "bad input": "bad", "error": "error"}


def _e(value) -> str:
    return html.escape(str(value), quote=True)


def _data_uri(path: Path, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def _page(title: str, body: str) -> str:
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta name="viewport" content="width=device-width, initial-scale=1"><title>{_e(title)}</title>'
        f"<style>{_STYLE}</style></head><body>\n{body}\n</body></html>\n"
    )


def _table(header, rows, numeric=()) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    lines = []
    for row in rows:
        cells = []
        for i, cell in enumerate(row):
            cls = ' class="num"' if i in numeric else ""
            cells.append(f"<td{cls}>{cell}</td>")
        lines.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(lines)}</table>"


def _fmt(value, digits=2, unit="") -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int | float):
        return f"{value:.{digits}f}{unit}"
    return _e(value)


def plan_status(summary: dict) -> str:
    """ok (complete and feasible) or incomplete."""
    return "ok" if summary.get("complete") and summary.get("feasible") else "incomplete"


SEATED_FEET_NOTE_S = 0.02
"""[s] How long the feet's own COP must lie outside the foot while seated
(``fidelity.seated_feet_outside``) before ``plain_words`` says so (a step or two at a seat's
touch-down or seat-off is the transition, not the plan)."""

SHOE_FRICTION = 0.8
"""[-] About the most friction a shoe on a dry floor gives (the ratio of horizontal to vertical
force); ``plain_words`` warns of a plan that needs more (``fidelity.foot_friction_required``)."""


def plain_words(summary: dict) -> str:
    """What the plan says, in a few sentences a coach or a physiotherapist reads."""
    fidelity = summary.get("fidelity") or {}
    keyframes = summary.get("keyframes", [])
    reached = sum(bool(k.get("reached")) for k in keyframes)
    parts = []
    if summary.get("complete") and summary.get("feasible"):
        margin = summary.get("min_cop_margin_m")
        where = "its support" if (summary.get("inputs") or {}).get("seat") else "the foot"
        parts.append(
            f"The plan reaches all {len(keyframes)} keyframes and keeps its balance throughout"
            + (f" (the centre of pressure stays at least {100 * margin:.1f} cm inside {where})." if margin else ".")
        )
    else:
        parts.append(
            f"The plan is incomplete: {reached} of {len(keyframes)} keyframes reached. "
            f"Why: {summary.get('diagnosis') or 'no diagnosis recorded'}."
        )
    seat = (summary.get("inputs") or {}).get("seat")
    if seat:
        off, expert_off = fidelity.get("seat_off_s"), fidelity.get("expert_seat_off_s")
        text = f"It rises from a seat {100 * seat['height_m']:.0f} cm high"
        if off is not None:
            text += f", leaving it at {off:.2f} s" + (f" (the expert at {expert_off:.2f} s)" if expert_off else "")
        parts.append(text + "; while seated, balance counts the seat with the feet.")
        outside, by = fidelity.get("seated_feet_outside_s"), fidelity.get("seated_feet_outside_m")
        if outside and by and outside >= SEATED_FEET_NOTE_S:
            parts.append(
                f"While seated, the feet's own centre of pressure lies outside the foot for {outside:.2f} s "
                f"(by up to {100 * by:.0f} cm): a real foot would lift its heel or toes there, so the ankle "
                "muscles' activations at those moments are not a real body's (the model holds the foot on the floor)."
            )
    friction, at = fidelity.get("foot_friction_required"), fidelity.get("foot_friction_required_at_s")
    if friction is not None and at is not None and friction > SHOE_FRICTION:
        parts.append(
            f"At {at:.2f} s it needs a horizontal force from the floor {friction:.1f} times the vertical one, "
            f"more than a shoe on a dry floor gives (about {SHOE_FRICTION:g} at most): a real foot would slip there "
            "(the model holds the foot on the floor)."
        )
    duration, expert = summary.get("duration_s"), fidelity.get("expert_duration_s")
    if duration is not None and expert:
        ratio = duration / expert
        pace = "at the expert's pace" if abs(ratio - 1) < 0.1 else ("slower" if ratio > 1 else "faster")
        parts.append(f"It takes {duration:.2f} s where the expert took {expert:.2f} s ({ratio:.2f}×, {pace}).")
    elif duration is not None:
        parts.append(f"It takes {duration:.2f} s.")
    share = fidelity.get("activation_share") or {}
    if share:
        total: dict[str, float] = {}
        for phase in share.values():
            for name, value in phase.items():
                total[name] = total.get(name, 0.0) + value
        norm = sum(total.values()) or 1.0
        top = sorted(total.items(), key=lambda kv: -kv[1])[:3]
        parts.append(
            "The muscles doing most of the work: "
            + ", ".join(f"{name.replace('_', ' ')} ({100 * v / norm:.0f}%)" for name, v in top)
            + " (share of the summed squared activation over the plan)."
        )
    return " ".join(parts)


def _video_block(video: Path) -> str:
    if not video.exists():
        return '<p class="small">No motion.mp4 in this folder.</p>'
    payload = base64.b64encode(video.read_bytes()).decode("ascii")
    return (
        '<video id="motion" controls muted playsinline preload="auto" width="960"></video>\n'
        f'<script id="motion-data" type="application/octet-stream">{payload}</script>\n'
        "<script>(function(){const s=atob(document.getElementById('motion-data').textContent);"
        "const b=new Uint8Array(s.length);for(let i=0;i<s.length;i++)b[i]=s.charCodeAt(i);"
        "document.getElementById('motion').src=URL.createObjectURL(new Blob([b],{type:'video/mp4'}));})();</script>"
        '<p class="small">Blue: the plan on this user\'s body; orange: the expert; red dot: centre of pressure. '
        'The same video is <a href="motion.mp4">motion.mp4</a> (H.264).</p>'
    )


def report_html(folder: Path) -> str:
    """``report.html`` of a plan folder, from its plan.json, figures and motion.mp4."""
    folder = Path(folder)
    summary = json.loads((folder / "plan.json").read_text())
    inputs = summary.get("inputs", {})
    status = plan_status(summary)
    source = inputs.get("source", folder.name)
    fidelity = summary.get("fidelity") or {}
    body = [
        f"<h1>Plan: {_e(Path(str(source)).name)}</h1>",
        f'<p><span class="badge {STATUS_CLASS[status]}">{_e(status)}</span> '
        f'<span class="small">model {_e(inputs.get("model", "?"))}, muscleplan '
        f"{_e(summary.get('versions', {}).get('muscleplan', '?'))}, source {_e(source)}</span></p>",
        f"<p>{_e(plain_words(summary))}</p>",
        "<h2>Motion</h2>",
        _video_block(folder / "motion.mp4"),
    ]
    time_errors = fidelity.get("keyframe_time_error_s") or {}
    rows = []
    for k in summary.get("keyframes", []):
        rows.append(
            [
                _e(k["name"]),
                "yes" if k["reached"] else "<b>no</b>",
                _fmt(k["time_s"], 2, " s"),
                _fmt(time_errors.get(k["name"]), 2, " s"),
                _fmt(max(k["angle_error_deg"].values()), 2, "°"),
                _fmt(100 * max(k["com_error_m"].values()), 1, " cm"),
            ]
        )
    body += [
        "<h2>Keyframes</h2>",
        _table(
            ["keyframe", "reached", "at", "vs expert's time", "worst joint error", "worst segment COM error"],
            rows,
            numeric=(2, 3, 4, 5),
        ),
    ]
    terms = summary.get("cost_terms", {})
    cost_rows = [
        ["muscle effort (Σ activation² over time)", _fmt(terms.get("effort_s"), 3, " s")],
    ]
    form = (summary.get("search") or {}).get("effort_form")
    if form and form != "sum a^2 dt":  # the plan minimised another form of the effort
        words = form.replace("sum a^3 dt", "Σ activation³ over time").replace("sum a^2 dt", "Σ activation² over time")
        cost_rows.append([f"effort minimised ({words})", _fmt(terms.get("effort_objective_s"), 3, " s")])
    cost_rows += [
        ["joint torque work", _fmt(terms.get("joint_torque_work_J"), 0, " J")],
        ["segment force work", _fmt(terms.get("segment_force_work_J"), 0, " J")],
        ["muscle work", _fmt(terms.get("muscle_work_J"), 0, " J")],
        ["cost searched (the cost preset's weighted sum)", _fmt(summary.get("cost_J"), 0, " J")],
        ["duration", _fmt(summary.get("duration_s"), 2, " s")],
        ["expert's duration", _fmt(fidelity.get("expert_duration_s"), 2, " s")],
        ["joint-angle RMS against the expert", _fmt(fidelity.get("angle_rms_deg"), 1, "°")],
        ["least centre-of-pressure margin", _fmt(100 * (summary.get("min_cop_margin_m") or 0), 1, " cm")],
    ]
    peak = summary.get("peak_activation", {})
    body += [
        "<h2>Cost and effort</h2>",
        _table(["quantity", "value"], cost_rows, numeric=(1,)),
        "<h3>Peak activation per muscle</h3>",
        _table(
            ["muscle", "peak activation"],
            [[_e(m.replace("_", " ")), _fmt(v, 2)] for m, v in peak.items()],
            numeric=(1,),
        ),
    ]
    quality = inputs.get("capture_quality")
    notes = inputs.get("capture_notes") or []
    body.append("<h2>Capture quality</h2>")
    if isinstance(quality, dict) and quality:
        from muscleplan.capture.video import quality_lines

        body.append("<ul>" + "".join(f"<li>{_e(line)}</li>" for line in quality_lines(quality)) + "</ul>")
    if notes:
        body.append("<ul>" + "".join(f"<li>{_e(n)}</li>" for n in notes) + "</ul>")
    if not notes and not quality:
        body.append('<p class="small">Nothing to report: the input was joint angles or the built-in demo.</p>')
    changes = inputs.get("adaptations") or []
    body.append("<h2>Adaptations to this user's body</h2>")
    if changes:
        body.append(
            _table(
                ["keyframe", "joint", "expert", "planned", "why"],
                [
                    [
                        _e(c["keyframe"]),
                        _e(c["joint"]),
                        _fmt(c["before_deg"], 1, "°"),
                        _fmt(c["after_deg"], 1, "°"),
                        _e(c["reason"]),
                    ]
                    for c in changes
                ],
                numeric=(2, 3),
            )
        )
    else:
        body.append("<p>None: the expert's keyframes suit this body as they are.</p>")
    body.append("<h2>Figures</h2>")
    for name, caption in FIGURES:
        if (folder / name).exists():
            body.append(
                f'<figure><img src="{_data_uri(folder / name, "image/png")}" alt="{_e(caption)}">'
                f"<figcaption>{_e(caption)} ({_e(name)})</figcaption></figure>"
            )
    tables = [n for n in sorted(p.name for p in folder.iterdir()) if n.endswith((".csv", ".mot", ".sto", ".json"))]
    body.append(
        '<h2>Files</h2><p class="small">' + " · ".join(f'<a href="{_e(n)}">{_e(n)}</a>' for n in tables) + "</p>"
    )
    return _page(f"muscleplan: {Path(str(source)).name}", "\n".join(body))


def write_report_html(folder: Path, target: Path | None = None) -> Path:
    """Write ``report.html`` (into ``target``, default the folder itself)."""
    folder = Path(folder)
    path = Path(target or folder / "report.html")
    path.write_text(report_html(folder), encoding="utf-8")
    return path


def _thumbnail(folder: Path, width: int = 240) -> str | None:
    """A JPEG data URI of the plan video's frame at the first keyframe reached (the deepest
    point of a squat), else its middle; None without a readable video."""
    import cv2

    when = None  # the video's first frame when plan.json cannot say
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        summary = json.loads((folder / "plan.json").read_text())
        reached = [k["time_s"] for k in summary.get("keyframes", []) if k.get("reached")]
        when = reached[0] if reached else 0.5 * float(summary.get("duration_s") or 0.0)
    video = cv2.VideoCapture(str(folder / "motion.mp4"))
    try:
        if when is not None:
            video.set(cv2.CAP_PROP_POS_MSEC, 1000.0 * when)
        ok, image = video.read()
    finally:
        video.release()
    if not ok or image is None:
        return None
    height = max(1, round(image.shape[0] * width / image.shape[1]))
    small = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 85])
    return ("data:image/jpeg;base64," + base64.b64encode(jpeg.tobytes()).decode("ascii")) if ok else None


def cohort_figure(rows: list[dict], path: Path, *, parameter: str | None = None) -> None:
    """Effort and feasibility per trial (or against one swept option) as a PNG."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    colours = {"ok": "tab:green", "incomplete": "tab:orange", "bad input": "tab:red", "error": "0.4"}
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 5.5), constrained_layout=True, sharex=parameter is None)
    if parameter is None:
        x = list(range(len(rows)))
        ax.bar(x, [r.get("effort_s") or 0.0 for r in rows], color=[colours.get(r["status"], "0.4") for r in rows])
        ax2.set_xticks(x, [r["id"] for r in rows], rotation=45, ha="right", fontsize=8)
        ax2.set_xlabel("trial")
    else:
        x = [float(r["options"][parameter]) for r in rows]
        for r, xi in zip(rows, x):
            ax.scatter(xi, r.get("effort_s") or 0.0, color=colours.get(r["status"], "0.4"))
        ax2.set_xlabel(parameter)
    for r, xi in zip(rows, x):
        feasible = bool(r.get("feasible"))
        ax2.scatter(xi, 1.0 if feasible else 0.0, marker="o" if feasible else "x", s=80,
                    color=colours.get(r["status"], "0.4"))  # fmt: skip
    ax.set(ylabel="muscle effort [s]", title="Effort per trial (green ok, orange incomplete, red bad input)")
    ax2.set(ylabel="feasible", yticks=[0, 1], yticklabels=["no", "yes"], ylim=(-0.2, 1.2))
    for a in (ax, ax2):
        a.grid(alpha=0.3)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def swept_parameter(rows: list[dict]) -> str | None:
    """The one option that varies across trials with numeric values, if there is exactly one."""
    varying = []
    keys = sorted({k for r in rows for k in r.get("options", {})})
    for key in keys:
        values = [r.get("options", {}).get(key) for r in rows]
        try:
            numbers = {float(v) for v in values}
        except (TypeError, ValueError):
            continue
        if len(numbers) > 1:
            varying.append(key)
    return varying[0] if len(varying) == 1 else None


def index_html(batch: Path, rows: list[dict], *, cohort_png: Path | None = None) -> str:
    """``index.html`` of a batch: every trial with its thumbnail, status and report link, and the
    cohort plot."""
    batch = Path(batch)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    body = [
        f"<h1>Batch: {_e(batch.name)}</h1>",
        "<p>" + ", ".join(f"{n} {_e(s)}" for s, n in sorted(counts.items())) + f" of {len(rows)} trials. "
        'The table is also <a href="summary.csv">summary.csv</a>.</p>',
    ]
    if cohort_png is not None and Path(cohort_png).exists():
        body.append(
            f'<figure><img src="{_data_uri(cohort_png, "image/png")}" alt="effort and feasibility per trial">'
            "<figcaption>Effort and feasibility across the cohort</figcaption></figure>"
        )
    table = []
    for r in rows:
        folder = batch / r["id"]
        link = (folder / "report.html").exists()
        thumb = _thumbnail(folder) if folder.is_dir() else None
        image = f'<img class="thumb" src="{thumb}" alt="{_e(r["id"])}">' if thumb else ""
        name = f'<a href="{_e(r["id"])}/report.html">{_e(r["id"])}</a>' if link else _e(r["id"])
        table.append(
            [
                (f'<a href="{_e(r["id"])}/report.html">{image}</a>' if link and image else image),
                name,
                f'<span class="badge {STATUS_CLASS.get(r["status"], "error")}">{_e(r["status"])}</span>',
                _fmt(r.get("feasible")) if r.get("feasible") is not None else "—",
                _fmt(r.get("effort_s"), 3),
                _fmt(r.get("duration_s"), 2, " s"),
                _e(r.get("diagnosis") or ""),
            ]
        )
    body.append(
        _table(["", "trial", "status", "feasible", "effort [s]", "duration", "diagnosis"], table, numeric=(4, 5))
    )
    return _page(f"muscleplan batch: {batch.name}", "\n".join(body))
