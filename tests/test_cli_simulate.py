"""`muscleplan simulate`: files, columns and units; bad input exits 2 and writes nothing."""

import csv
import json

import numpy as np
from muscleplan.cli.main import main


def test_simulate_writes_outputs(tmp_path):
    out = tmp_path / "sim"
    schedule = tmp_path / "act.csv"
    schedule.write_text("time_s,vasti,soleus\n0.0,0.3,0.2\n0.05,0.5,0.2\n")
    assert (
        main(
            [
                "simulate",
                "--seconds",
                "0.1",
                "--pose-deg",
                "2,10,10,0",
                "--activations",
                str(schedule),
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    rows = list(csv.DictReader(open(out / "motion.csv")))
    assert len(rows) == 100 and "knee_deg" in rows[0] and "cop_x_m" in rows[0]
    acts = list(csv.DictReader(open(out / "activations.csv")))
    assert float(acts[10]["vasti"]) == 0.3 and float(acts[60]["vasti"]) == 0.5
    assert float(acts[10]["gluteus_maximus"]) == 0.0  # columns not given are off
    summary = json.loads((out / "summary.json").read_text())
    assert np.isclose(summary["final_pose_deg"][1], float(rows[-1]["knee_deg"]), atol=1e-3)


def test_simulate_bad_input_exit_2(tmp_path, capsys):
    out = tmp_path / "never"
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,deltoid\n0,0.1\n")
    cases = [
        ["--pose-deg", "1,2"],
        ["--model", "nope.txt"],
        ["--activations", str(bad)],
        ["--activations", str(tmp_path / "missing.csv")],
        ["--pose-deg", "0,170,0,0"],
        ["--device", "tpu"],
    ]
    for extra in cases:
        assert main(["simulate", "--seconds", "0.05", "--out", str(out), *extra]) == 2, extra
        assert not out.exists()
    err = capsys.readouterr().err
    assert "deltoid" in err and "missing.csv" in err and "--pose-deg" in err and "tpu" in err


def test_interrupted_write_leaves_nothing_half_written(tmp_path):
    """An error while the folder is being written: no new folder, the old one untouched."""
    import pytest
    from muscleplan.output import atomic_directory

    target = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(target) as tmp:
            (tmp / "half.csv").write_text("1,2")
            raise KeyboardInterrupt
    assert not target.exists() and list(tmp_path.iterdir()) == []
    with atomic_directory(target) as tmp:  # an earlier output of ours
        (tmp / "motion.csv").write_text("kept")
    with pytest.raises(RuntimeError):
        with atomic_directory(target) as tmp:
            (tmp / "motion.csv").write_text("x")
            raise RuntimeError("disk full")
    assert (target / "motion.csv").read_text() == "kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
