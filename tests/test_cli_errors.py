"""Every bad input and dangerous --out the restructure issue lists, as a table: each gives exit 2
(or 130/143 for signals) with one line and no traceback, and nothing outside --out changes.

The cases run in a subprocess, as a user runs them (``python -m muscleplan.cli.main``), so that
tracebacks, exit codes and signals are the real ones. Cases that would plan are refused before
planning, so the table runs in seconds.
"""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from muscleplan import demo, sim

from tests.test_capture import marker_table, write_csv

PRESET = Path(sim.model_io.PRESET_DIR)


def _cli(*argv, cwd, env=None, timeout=120):
    environment = {**os.environ, **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "muscleplan.cli.main", *argv],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=environment,
    )


def _snapshot(root: Path) -> dict:
    """Every file under ``root`` with its bytes (folders as None)."""
    return {str(p.relative_to(root)): (None if p.is_dir() else p.read_bytes()) for p in sorted(root.rglob("*"))}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("cases")
    t, q, _ = demo.expert_squat()
    model = sim.preset("paper")
    good = root / "good.csv"
    write_csv(good, t, marker_table(model, q))
    text = good.read_text()
    (root / "bom.csv").write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode())
    lines = text.splitlines()
    (root / "three_rows.csv").write_text("\n".join(lines[:4]) + "\n")
    header = lines[0].split(",")
    rows = [r.split(",") for r in lines[1:]]
    inf_rows = [list(r) for r in rows]
    inf_rows[5][header.index("knee_x")] = "inf"
    (root / "inf.csv").write_text("\n".join([lines[0]] + [",".join(r) for r in inf_rows]) + "\n")
    flipped = [list(r) for r in rows]
    for r in flipped:
        for c, h in enumerate(header):
            if h.endswith("_y"):
                r[c] = str(-float(r[c]))
    (root / "upside_down.csv").write_text("\n".join([lines[0]] + [",".join(r) for r in flipped]) + "\n")
    back = [list(r) for r in rows]
    for r in back[10:]:
        r[0] = "0.0"
    (root / "time_back.csv").write_text("\n".join([lines[0]] + [",".join(r) for r in back]) + "\n")
    deg = np.degrees(q)
    mot_rows = "\n".join("\t".join(f"{v:.5f}" for v in (ti, *d)) for ti, d in zip(t, deg))
    mot = (
        "name\nversion=1\nnRows={}\nnColumns=5\ninDegrees={}\nendheader\n"
        "time\tankle_angle_r\tknee_angle_r\thip_flexion_r\tlumbar_extension\n"
    )
    (root / "radians_lie.mot").write_text(mot.format(len(t), "no") + mot_rows + "\n")
    (root / "x.csv").mkdir()
    (root / "profile_bad.toml").write_text('[user]\nheight_m = 1.8\nmass_kg = "heavy"\nsex = "male"\n')
    base = (PRESET / "paper.toml").read_text()
    (root / "muscle5.toml").write_text(base + "\nmuscle = 5\n")
    (root / "radius.toml").write_text(base.replace("radius = 0.05 ", "radius = 1e300 ", 1))
    (root / "gravity.toml").write_text(base.replace("gravity = 9.80665", "gravity = 1e300", 1))
    (root / "targets_no_angles.json").write_text(
        json.dumps(
            {
                "format": "muscleplan-targets/1",
                "base_preset": "paper",
                "keyframes": [{"name": "a", "time_s": 0}, {"name": "b", "time_s": 1}],
                "expert_motion": {"time_s": [0, 1], "angles_deg": [[0, 0, 0, 0], [0, 0, 0, 0]]},
            }
        )
    )
    (root / "targets_bad_velocity_tol.json").write_text(
        json.dumps(
            {
                "format": "muscleplan-targets/1",
                "base_preset": "paper",
                "keyframes": [
                    {"name": "a", "time_s": 0, "angles_deg": [0, 0, 0, 0]},
                    {"name": "b", "time_s": 1, "angles_deg": [10, 20, 20, 0], "velocity_tol_rad_s": -0.3},
                ],
                "expert_motion": {"time_s": [0, 1], "angles_deg": [[0, 0, 0, 0], [10, 20, 20, 0]]},
            }
        )
    )
    (root / "targets_empty_motion.json").write_text(
        json.dumps(
            {
                "format": "muscleplan-targets/1",
                "base_preset": "paper",
                "keyframes": [
                    {"name": "a", "time_s": 0, "angles_deg": [0, 0, 0, 0]},
                    {"name": "b", "time_s": 1, "angles_deg": [10, 20, 20, 0]},
                ],
                "expert_motion": {"time_s": [], "angles_deg": []},
            }
        )
    )
    (root / "acts_inf.csv").write_text("time_s,vasti\n0,0.1\n0.5,inf\n")
    (root / "report_folder").mkdir()
    (root / "report_folder" / "plan.json").write_text("{}")
    users = root / "thesis"
    users.mkdir()
    (users / "thesis.tex").write_text("draft")
    (users / "squat.csv").write_text(text)
    (root / "notes.txt").write_text("my notes")
    (root / "mine.video.json").write_text('{"path": "my own notes about a video"}')
    (root / "home").mkdir()
    (root / "home" / ".bashrc").write_text("# a home folder")
    return root


# (name, argv with {root} for the case folder, text the one-line message must contain)
CASES = [
    ("out is the input's own folder", ["run", "{root}/thesis/squat.csv", "--out", "{root}/thesis"], "holds the input"),
    ("out is a foreign folder", ["demo", "--out", "{root}/thesis"], "did not write"),
    ("out is the home folder", ["demo", "--out", "~"], "home folder"),
    ("out is the current folder", ["demo", "--out", "."], "current folder"),
    ("out is a file", ["demo", "--out", "{root}/notes.txt"], "existing file"),
    ("capture out is its input", ["capture", "{root}/good.csv", "--out", "{root}/good.csv"], "input file itself"),
    ("capture out is a folder", ["capture", "{root}/good.csv", "--out", "{root}/thesis"], "is a folder"),
    ("capture out is a user's file", ["capture", "{root}/good.csv", "--out", "{root}/bom.csv"], "did not write"),
    (
        "capture would replace a user's .video.json",
        ["capture", "{root}/good.csv", "--out", "{root}/mine.csv"],
        "mine.video.json: an existing file muscleplan did not write",
    ),  # fmt: skip
    ("retarget out is a folder", ["retarget", "{root}/good.csv", "--out", "{root}/thesis"], "is a folder"),
    ("out under a file", ["demo", "--out", "{root}/notes.txt/plan"], "is a file"),
    ("max-seconds 0", ["demo", "--max-seconds", "0", "--out", "{root}/o"], "--max-seconds 0.0"),
    ("max-seconds -1", ["demo", "--max-seconds", "-1", "--out", "{root}/o"], "--max-seconds -1.0"),
    ("dt 0", ["simulate", "--dt", "0", "--out", "{root}/o"], "--dt 0.0"),
    ("dt 1e-9", ["simulate", "--dt", "1e-9", "--out", "{root}/o"], "--dt 1e-09"),
    ("too many steps", ["simulate", "--dt", "1e-5", "--seconds", "60", "--out", "{root}/o"], "at most"),
    ("cutoff nan", ["run", "{root}/good.csv", "--cutoff-hz", "nan", "--out", "{root}/o"], "--cutoff-hz nan"),
    ("lumbar 1", ["capture", "{root}/good.csv", "--lumbar-share", "1", "--out", "{root}/o.csv"], "--lumbar-share 1"),
    ("muscle = 5", ["simulate", "--model", "{root}/muscle5.toml", "--out", "{root}/o"], "unknown key(s) muscle"),
    ("radius 1e300", ["simulate", "--model", "{root}/radius.toml", "--out", "{root}/o"], "radius = 1e+300"),
    ("gravity 1e300", ["simulate", "--model", "{root}/gravity.toml", "--out", "{root}/o"], "gravity = 1e+300"),
    ("targets without angles", ["plan", "{root}/targets_no_angles.json", "--out", "{root}/o"], "angles_deg"),
    ("targets empty motion", ["plan", "{root}/targets_empty_motion.json", "--out", "{root}/o"], "expert_motion"),
    (
        "targets velocity_tol < 0",
        ["plan", "{root}/targets_bad_velocity_tol.json", "--out", "{root}/o"],
        "velocity_tol_rad_s = -0.3",
    ),
    ("report without motion.csv", ["report", "{root}/report_folder"], "not a plan folder"),
    ("input folder named x.csv", ["run", "{root}/x.csv", "--out", "{root}/o"], "is a folder"),
    ("3-row CSV", ["run", "{root}/three_rows.csv", "--out", "{root}/o"], "too short"),
    ("keyframes 0,0", ["run", "{root}/good.csv", "--keyframes", "0,0", "--out", "{root}/o"], "must increase"),
    ("upside-down CSV", ["run", "{root}/upside_down.csv", "--out", "{root}/o"], "y must point up"),
    ("inDegrees=no with degrees", ["run", "{root}/radians_lie.mot", "--out", "{root}/o"], "look like degrees"),
    ("inf in a CSV", ["run", "{root}/inf.csv", "--out", "{root}/o"], "row 7, column 'knee_x'"),
    ("time goes back", ["capture", "{root}/time_back.csv", "--out", "{root}/k.csv"], "not strictly increasing"),
    (
        "profile mass is text",
        ["run", "{root}/good.csv", "--user", "{root}/profile_bad.toml", "--out", "{root}/o"],
        "user.mass_kg = 'heavy'",
    ),  # fmt: skip
    ("activations inf", ["simulate", "--activations", "{root}/acts_inf.csv", "--out", "{root}/o"], "'inf'"),
    ("expert mass nan", ["run", "{root}/good.csv", "--expert-mass", "nan", "--out", "{root}/o"], "--expert-mass"),
    ("unknown device", ["demo", "--device", "tpu", "--out", "{root}/o"], "'tpu'"),
    (
        "--model with markers",
        ["run", "{root}/good.csv", "--model", "moco-squat", "--out", "{root}/o"],
        "takes joint-angle input",
    ),  # fmt: skip
    (
        "--model unknown",
        ["retarget", "{root}/radians_lie.mot", "--model", "opensim", "--out", "{root}/t.json"],
        "--model 'opensim'",
    ),  # fmt: skip
]


@pytest.mark.parametrize("name,argv,message", CASES, ids=[c[0] for c in CASES])
def test_bad_input_exits_2_with_one_line(files, name, argv, message, tmp_path):
    argv = [a.replace("{root}", str(files)) for a in argv]
    before = _snapshot(files)
    result = _cli(*argv, cwd=tmp_path, env={"HOME": str(files / "home")})
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, (name, result.returncode, result.stderr[-2000:])
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert message in lines[0], (message, lines[0])
    assert _snapshot(files) == before, f"{name}: a file changed"
    assert list(tmp_path.iterdir()) == []


def test_bom_and_windows_line_endings_are_read(files, tmp_path):
    result = _cli("capture", str(files / "bom.csv"), "--out", str(tmp_path / "k.csv"), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "k.csv").read_text().startswith("time_s,ankle_dorsiflexion_deg,")


def test_internal_error_exit_1_traceback_only_with_debug(tmp_path, monkeypatch, capsys):
    from muscleplan.cli import main as cli

    def broken(args):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(cli, "cmd_demo", broken)
    parser_func = cli.build_parser

    def parser():
        built = parser_func()
        for action in built._subparsers._group_actions:
            action.choices["demo"].set_defaults(func=broken)
        return built

    monkeypatch.setattr(cli, "build_parser", parser)
    assert cli.main(["demo", "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "internal error, please report" in err and "Traceback" not in err
    assert cli.main(["demo", "--out", str(tmp_path / "o"), "--debug"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_rerun_into_own_output_and_concurrent_runs(files, tmp_path):
    """A folder muscleplan wrote is replaced; two runs to one --out both succeed and leave no
    temporaries; a stale temporary of a killed run is cleaned up by the next."""
    out = tmp_path / "sim"
    assert _cli("simulate", "--seconds", "0.05", "--out", str(out), "--quiet", cwd=tmp_path).returncode == 0
    stale = tmp_path / ".sim.tmp-999999-abc"
    stale.mkdir()
    (stale / "motion.csv").write_text("half")
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "muscleplan.cli.main",
                "simulate",
                "--seconds",
                "0.05",
                "--out",
                str(out),
                "--quiet",
            ],
            cwd=tmp_path,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(3)
    ]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim"]
    assert json.loads((out / "summary.json").read_text())["format"] == "muscleplan-simulate/1"
    (out / "mine.txt").write_text("a user's file dropped into an output folder")
    result = _cli("simulate", "--seconds", "0.05", "--out", str(out), cwd=tmp_path)
    assert result.returncode == 2 and "mine.txt" in result.stderr
    assert (out / "mine.txt").exists()


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signals_exit_cleanly_without_output(tmp_path, sig, code):
    out = tmp_path / "demo"
    proc = subprocess.Popen(
        # the paper's cost: the search alone, seconds long (following the expert takes one)
        [sys.executable, "-m", "muscleplan.cli.main", "demo", "--cost", "paper", "--out", str(out)],
        cwd=tmp_path,
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        # SIGINT as a terminal delivers it: a runner started in the background by a script has it
        # ignored, its children inherit that, and the demo then (rightly) ignores it too
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    # into the kernel compile or the search: once it says it is planning (a fixed sleep raced a
    # fast machine, where the whole demo had finished before the signal)
    seen = ""
    while "planning" not in seen and proc.poll() is None:
        seen += proc.stderr.readline()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    err = seen + err
    assert proc.returncode == code, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("muscleplan demo:")
    assert list(tmp_path.iterdir()) == []


def test_version_and_quiet(tmp_path):
    import muscleplan

    result = _cli("--version", cwd=tmp_path)
    assert result.returncode == 0 and result.stdout.strip() == f"muscleplan {muscleplan.__version__}"
    result = _cli("simulate", "--seconds", "0.05", "--out", str(tmp_path / "s"), "--quiet", cwd=tmp_path)
    assert result.returncode == 0 and result.stdout == "" and result.stderr == ""


def test_tiny_budget_gives_partial_plan_exit_3(tmp_path):
    """--max-seconds 0.01: the first attempt still runs (after the kernels compile), and the
    partial plan is written with a diagnosis naming the limit."""
    out = tmp_path / "tiny"
    # the paper's cost: the search alone (no following of the expert's motion)
    result = _cli("demo", "--cost", "paper", "--max-seconds", "0.01", "--out", str(out), "--quiet", cwd=tmp_path)
    assert result.returncode == 3, result.stderr
    assert "search budget ran out (time" in result.stderr and "Traceback" not in result.stderr
    summary = json.loads((out / "plan.json").read_text())
    assert summary["complete"] is False and summary["format"] == "muscleplan-plan/1"


def test_an_interrupt_that_code_swallowed_still_stops_the_command(tmp_path, monkeypatch):
    """SIGINT while some code catches the KeyboardInterrupt it raises (a broad ``except``; Python
    itself drops one raised in a destructor or at thread shutdown): the command still exits 130
    and writes nothing."""
    import os
    import time

    from muscleplan import plan as plan_package
    from muscleplan.cli.main import main

    real = plan_package.plan

    def swallowing(*args, **kwargs):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(2.0)  # the KeyboardInterrupt is raised in here...
        except KeyboardInterrupt:
            pass  # ... and swallowed
        return real(*args, **kwargs)

    monkeypatch.setattr(plan_package, "plan", swallowing)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # not ignored (see above)
    out = tmp_path / "demo"
    try:
        assert main(["demo", "--out", str(out), "--quiet"]) == 130
    finally:
        signal.signal(signal.SIGINT, previous)
    assert list(tmp_path.iterdir()) == []
