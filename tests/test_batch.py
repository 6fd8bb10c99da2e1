"""`muscleplan batch`: manifests, the summary, resuming, SIGKILL, and the same trials on Ray."""

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from muscleplan import batch, demo, sim
from muscleplan.cli.main import main
from muscleplan.errors import InputError

from tests.test_capture import marker_table, write_csv

EXPECTED = {
    "squat": "ok",
    "squat-paper": "ok",
    "slow": "ok",
    "missing": "bad input",
    "garbage": "bad input",
    "weak": "incomplete",
}


def _squat_csv(path: Path, *, stretch: float = 1.0) -> Path:
    t, q, _ = demo.expert_squat()
    write_csv(path, t * stretch, marker_table(sim.preset("paper"), q, facing=-1.0, scale=1000.0),
              header_comment="# units: mm")  # fmt: skip
    return path


@pytest.fixture(scope="module")
def trials_dir(tmp_path_factory):
    """Six trials of synthetic marker recordings: three that plan, two bad inputs, one that
    cannot reach its deepest keyframe (a user far too weak, a small search budget)."""
    folder = tmp_path_factory.mktemp("trials")
    _squat_csv(folder / "squat.csv")
    _squat_csv(folder / "slow.csv", stretch=1.3)
    (folder / "garbage.csv").write_text("time,ankle_x\n0,zero\n")
    (folder / "profiles").mkdir()
    (folder / "profiles" / "weak.toml").write_text(
        '[user]\nheight_m = 1.70\nmass_kg = 70\nsex = "male"\n[strength]\nquadriceps = 0.1\nhip_extensors = 0.1\n'
    )
    (folder / "manifest.csv").write_text(
        "input,id,user,cost,max_expansions\n"
        "squat.csv,,,,\n"
        "squat.csv,squat-paper,,paper,\n"
        "slow.csv,,,,\n"
        "missing.csv,,,,\n"
        "garbage.csv,,,,\n"
        "squat.csv,weak,profiles/weak.toml,,300\n"
    )
    return folder


def _statuses(out: Path) -> dict:
    return {r["id"]: r["status"] for r in batch.read_summary(out / "summary.csv")}


@pytest.fixture(scope="module")
def local_batch(trials_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "run"
    result = batch.run_batch(trials_dir / "manifest.csv", out, jobs=2, quiet=True)
    return out, result


def test_manifest_csv_and_toml_give_the_same_trials(trials_dir, tmp_path):
    toml = tmp_path / "manifest.toml"
    base = trials_dir.as_posix()
    toml.write_text(
        f'[defaults]\ncost = "effort"\n\n[[trial]]\ninput = "{base}/squat.csv"\nid = "a"\nrep = 1\n\n'
        f'[[trial]]\ninput = "{base}/squat.csv"\nenergy_ratio = true\n'
    )
    a, b = batch.read_manifest(toml)
    assert (a.id, a.options) == ("a", {"cost": "effort", "rep": "1"})
    assert b.id == "squat" and b.options["energy_ratio"] == "true"
    assert "--energy-ratio" in b.argv("out") and a.argv("o")[:4] == ["run", f"{base}/squat.csv", "--out", "o"]
    ids = [t.id for t in batch.read_manifest(trials_dir / "manifest.csv")]
    assert ids == list(EXPECTED)  # stems, made unique; relative paths from the manifest's folder
    assert batch.read_manifest(trials_dir / "manifest.csv")[5].user == trials_dir / "profiles" / "weak.toml"


@pytest.mark.parametrize(
    "text, message",
    [
        ("input,speed\nx.csv,1\n", "row 2: unknown column/key 'speed'"),
        ("input,id\nx.csv,a\ny.csv,a\n", "id 'a' is given to more than one trial"),
        ("input,id\nx.csv,../up\n", "id '../up'"),
        ("input,cost\nx.csv,cheap\n", "cost = 'cheap': expected one of effort, effort-cubic, effort-volume, paper"),
        ("input,energy_ratio\nx.csv,maybe\n", "energy_ratio = 'maybe': a flag"),
        ("id\na\n", "has no 'input' column"),
        ("input,cost\nx.csv\n", "row 2 has 1 cells, the header has 2"),
        ("input\n\n", "no trials in the manifest"),
        ("", "empty manifest"),
        ("input\n ,\n", "row 2 has 2 cells"),
    ],
)
def test_bad_manifests_are_refused_naming_the_row(tmp_path, text, message):
    path = tmp_path / "m.csv"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        batch.read_manifest(path)
    assert message in str(info.value) and str(path) in str(info.value)


def test_batch_summary_report_and_resume(local_batch, trials_dir):
    out, result = local_batch
    assert result.ran == 6 and result.skipped == 0 and result.exit_code == 3
    assert _statuses(out) == EXPECTED
    rows = {r["id"]: r for r in batch.read_summary(out / "summary.csv")}
    assert rows["missing"]["diagnosis"].endswith("missing.csv: no such file")
    assert "garbage.csv" in rows["garbage"]["diagnosis"]
    assert rows["weak"]["feasible"] == "false" and "not reached" in rows["weak"]["diagnosis"]
    assert rows["weak"]["keyframes_reached"].startswith("0/")
    for name in ("squat", "squat-paper", "slow"):
        row = rows[name]
        assert row["feasible"] == "true" and row["keyframes_reached"] == "2/2" and float(row["effort_s"]) > 0
        folder = out / name
        assert json.loads((folder / "trial.json").read_text())["hash"] == row["hash"]
        assert {"report.html", "motion.mp4", "plan.json", "rajagopal2016.mot"} <= {p.name for p in folder.iterdir()}
    # the paper cost preset searches and does not follow the expert: a different plan
    assert rows["squat"]["effort_s"] != rows["squat-paper"]["effort_s"]
    assert "squat/report.html" in (out / "index.html").read_text()
    assert not (out / "missing").exists()
    # re-running does no work and touches nothing
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and p.parent != out}
    again = batch.run_batch(trials_dir / "manifest.csv", out, jobs=2, quiet=True)
    assert again.ran == 0 and again.skipped == 6 and _statuses(out) == EXPECTED
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    # a deleted folder is redone, and only that one
    shutil.rmtree(out / "slow")
    third = batch.run_batch(trials_dir / "manifest.csv", out, jobs=2, quiet=True)
    assert third.ran == 1 and (out / "slow" / "plan.json").exists() and _statuses(out) == EXPECTED
    # a changed input is a different trial
    (trials_dir / "garbage.csv").write_text("time,ankle_x\n0,still wrong\n")
    fourth = batch.run_batch(trials_dir / "manifest.csv", out, jobs=1, quiet=True)
    assert fourth.ran == 1 and fourth.where == "this process"


def test_batch_refuses_folders_it_did_not_write(trials_dir, tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    assert main(["batch", str(trials_dir / "manifest.csv"), "--out", str(mine), "--quiet"]) == 2
    assert "no muscleplan batch wrote" in capsys.readouterr().err
    # a batch folder with a user's folder where a trial would go: refused before any work
    out = tmp_path / "b"
    out.mkdir()
    (out / ".muscleplan-batch").write_text('{"format": "muscleplan-batch/1"}')
    (out / "squat").mkdir()
    (out / "squat" / "thesis.docx").write_text("mine")
    assert main(["batch", str(trials_dir / "manifest.csv"), "--out", str(out), "--quiet"]) == 2
    assert "thesis.docx" in capsys.readouterr().err and (out / "squat" / "thesis.docx").read_text() == "mine"
    assert not (out / "summary.csv").exists()


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        found += [int(c) for c in text]
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except FileNotFoundError:
        return False
    return state != "Z"


def test_sigkill_mid_batch_then_rerun_completes(trials_dir, tmp_path):
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "muscleplan.cli.main", "batch", str(trials_dir / "manifest.csv"),
               "--out", str(out), "--jobs", "2", "--quiet"]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "summary.csv").exists():
        time.sleep(0.05)
    assert (out / "summary.csv").exists(), "no trial finished within 120 s"
    workers = _children(process.pid)
    process.send_signal(signal.SIGKILL)
    process.wait()
    done_before = len(batch.read_summary(out / "summary.csv"))
    assert 1 <= done_before < 6
    time.sleep(1.0)
    assert not [w for w in workers if _alive(w)], "worker processes outlived the killed batch"
    result = batch.run_batch(trials_dir / "manifest.csv", out, jobs=2, quiet=True)
    assert result.skipped >= done_before and result.ran == 6 - result.skipped
    assert sorted(r["id"] for r in batch.read_summary(out / "summary.csv")) == sorted(EXPECTED)
    assert _statuses(out) == EXPECTED
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


def test_a_dead_local_worker_is_replaced_and_its_trial_retried(trials_dir, tmp_path, monkeypatch):
    """A worker killed mid-trial: the pool starts another and the trial runs again; the killed
    trial's temporary folder goes with the pool's when it closes."""
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setenv("TMPDIR", str(temp))
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    pool = batch.LocalPool(1)
    try:
        spec = batch._spec(batch.read_manifest(trials_dir / "manifest.csv")[0], "h", device="cpu", ship=False)
        pool.submit(spec)
        pool.wait(0.01)  # hands it to the worker
        victim = next(iter(pool._busy)).process
        deadline = time.time() + 60
        while not list(temp.rglob("muscleplan-trial-*")) and time.time() < deadline:
            time.sleep(0.05)  # until the trial has its folder: killed mid-trial
        assert list(temp.rglob("muscleplan-trial-*"))
        os.kill(victim.pid, signal.SIGKILL)
        finished = []
        while not finished:
            finished = pool.wait(1.0)
        assert isinstance(finished[0][1], batch._Crashed) and "died" in str(finished[0][1])
        pool.submit(spec)
        finished = []
        while not finished:
            finished = pool.wait(1.0)
        assert finished[0][1]["exit_code"] == 0 and "plan.json" in finished[0][1]["files"]
    finally:
        pool.close()
    assert not list(temp.iterdir())


# -- Ray, for real ------------------------------------------------------------------------------

RAY_PORT = 6397


@pytest.fixture(scope="module")
def ray_head(tmp_path_factory):
    """A Ray head on 127.0.0.1 with 2 CPUs (``ray start --head``), stopped at the end. Ray 2.61+
    has token authentication on by default: a token of our own, through RAY_AUTH_TOKEN_PATH, for
    the head, its workers and every driver this module starts (older Ray ignores it)."""
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'muscleplan[cluster]')")
    import secrets

    token = tmp_path_factory.mktemp("ray") / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    saved = os.environ.get("RAY_AUTH_TOKEN_PATH")
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    ray_cli = shutil.which("ray", path=str(Path(sys.executable).parent)) or shutil.which("ray")
    start = subprocess.run(
        [ray_cli, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(RAY_PORT), "--num-cpus", "2",
         "--include-dashboard=false", "--disable-usage-stats"],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert start.returncode == 0, start.stderr[-2000:]
    yield f"127.0.0.1:{RAY_PORT}"
    subprocess.run([ray_cli, "stop", "--force"], capture_output=True, timeout=120)
    if saved is None:
        os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
    else:
        os.environ["RAY_AUTH_TOKEN_PATH"] = saved


COMPARED = ("status", "exit_code", "feasible", "complete", "effort_s", "duration_s", "keyframes_reached",
            "worst_keyframe_angle_error_deg", "capture_quality")  # fmt: skip


def _same_cell(a: str, b: str) -> bool:
    """Summary cells agree: equal text, or numbers equal to 1e-5 relative. The cells carry 6
    significant digits, and two processes (a Ray worker and a local one, with their own BLAS
    thread counts) may round the last bit of a float differently: 0.8383795 then prints as
    0.83838 in one and 0.838379 in the other."""
    if a == b:
        return True
    try:
        return math.isclose(float(a), float(b), rel_tol=1e-5)
    except ValueError:
        return False


def test_ray_batch_gives_the_local_summary(ray_head, local_batch, trials_dir, tmp_path):
    out = tmp_path / "ray"
    code = main(["batch", str(trials_dir / "manifest.csv"), "--out", str(out), "--ray", ray_head, "--quiet"])
    assert code == 3
    ray_rows = {r["id"]: r for r in batch.read_summary(out / "summary.csv")}
    local_rows = {r["id"]: r for r in batch.read_summary(local_batch[0] / "summary.csv")}
    assert set(ray_rows) == set(EXPECTED)
    for key in ("squat", "squat-paper", "slow", "missing", "weak"):  # garbage.csv was edited by an earlier test
        ray, local = ({c: rows[key][c] for c in COMPARED} for rows in (ray_rows, local_rows))
        assert all(_same_cell(ray[c], local[c]) for c in COMPARED), (key, ray, local)
    # the inputs travelled with the tasks, but the folder names the driver's files
    plan = json.loads((out / "squat" / "plan.json").read_text())
    assert plan["inputs"]["source"] == str(trials_dir / "squat.csv")


def _ray_workers_running_a_trial() -> list[int]:
    found = subprocess.run(["pgrep", "-f", "ray::run_trial"], capture_output=True, text=True)
    return [int(p) for p in found.stdout.split()]


def test_ray_worker_killed_mid_trial_is_retried(ray_head, trials_dir, tmp_path):
    manifest = tmp_path / "two.csv"
    manifest.write_text(f"input,id\n{trials_dir / 'squat.csv'},a\n{trials_dir / 'slow.csv'},b\n")
    out = tmp_path / "retried"
    command = [sys.executable, "-m", "muscleplan.cli.main", "batch", str(manifest), "--out", str(out),
               "--ray", ray_head, "--quiet"]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline, killed = time.time() + 120, None
    while time.time() < deadline and killed is None and process.poll() is None:
        workers = _ray_workers_running_a_trial()
        if workers:
            time.sleep(0.5)  # well inside the trial (about 5 s)
            os.kill(workers[0], signal.SIGKILL)
            killed = workers[0]
        time.sleep(0.05)
    _, err = process.communicate(timeout=300)
    assert killed is not None, "no Ray worker was seen running a trial"
    assert process.returncode == 0, err[-2000:]
    rows = batch.read_summary(out / "summary.csv")
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert sorted(int(r["attempts"]) for r in rows) == [1, 2]


def test_an_unreachable_ray_head_is_refused_before_anything_is_written(trials_dir, tmp_path, capsys):
    out = tmp_path / "nowhere"
    code = main(["batch", str(trials_dir / "manifest.csv"), "--out", str(out), "--ray", "127.0.0.1:9", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert "--ray 127.0.0.1:9: no Ray head answers there" in err
    assert main(["batch", str(trials_dir / "manifest.csv"), "--out", str(out), "--ray", "head", "--quiet"]) == 2
    assert "expected 'auto' or HOST:PORT" in capsys.readouterr().err and not out.exists()
