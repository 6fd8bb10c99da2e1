"""Many trials: ``muscleplan batch MANIFEST --out DIR`` on local cores or a Ray cluster.

A *manifest* lists trials (``read_manifest``): CSV with an ``input`` column (relative paths are
relative to the manifest), optional ``id`` and ``user``, and any option of ``muscleplan run``
by its long name with underscores (``keyframes``, ``rep``, ``cost``, ...; an empty cell is the
default); or TOML with the same keys in ``[[trial]]`` tables and ``[defaults]`` for all.

Each trial is exactly ``muscleplan run INPUT --out DIR/<id> [options]``, executed by a worker
(``run_trial``) into a private temporary folder; the worker returns the folder's files and the
driver alone writes them into ``DIR/<id>/`` (atomically, with ``trial.json``), so the same code
serves local processes and Ray workers on other machines. A trial's identity (``trial_hash``) is
a hash of its input file's bytes, its profile's bytes, its options and the muscleplan version: a
re-run skips every trial whose complete folder (or, for bad input, whose record in
``DIR/.trials/``) carries the same hash. ``DIR/summary.csv`` is rewritten after every trial and
``DIR/index.html`` at the end, so a killed batch loses at most the trials that were running.

Where trials run (``Executor``): in this process (``jobs=1``), a pool of local worker processes
(default: one per core; a worker that dies is replaced and its trial retried), Ray tasks on
an existing cluster (``ray_address``; one CPU per task, one GPU with ``--device cuda``), or in
this process ``lockstep`` trials at a time with their simulator launches shared
(``plan.lockstep``: the plans are the same as alone; for a GPU, which one plan leaves idle).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import hashlib
import io
import json
import math
import os
import pickle
import re
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import tomllib
from collections import deque
from pathlib import Path

from muscleplan.errors import InputError, OutputError
from muscleplan.output import BATCH_FORMAT, BATCH_MARKER, MARKER, check_batch_folder, umask, write_json

TRIAL_FORMAT = "muscleplan-trial/1"
STATUSES = ("ok", "incomplete", "bad input", "error")
EXIT_STATUS = {0: "ok", 3: "incomplete", 2: "bad input"}
"""``muscleplan run``'s exit code -> the trial's status (anything else is ``error``)."""
RESERVED = {"summary.csv", "index.html", "cohort.png", ".trials", BATCH_MARKER}
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")
_NOT_OPTIONS = {"help", "input", "out", "quiet", "debug", "verbose", "func", "command"}
_TRUE, _FALSE = {"1", "true", "yes", "on"}, {"0", "false", "no", "off", ""}

SUMMARY_COLUMNS = (
    "id",
    "input",
    "status",
    "exit_code",
    "feasible",
    "complete",
    "effort_s",
    "duration_s",
    "expert_duration_s",
    "keyframes_reached",
    "worst_keyframe_angle_error_deg",
    "worst_keyframe_time_error_s",
    "capture_quality",
    "diagnosis",
    "seconds",
    "attempts",
    "host",
    "hash",
)


# -- the manifest -------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Trial:
    """One row of a manifest: ``muscleplan run INPUT`` with these options."""

    id: str
    input: Path
    user: Path | None
    options: dict
    """``run`` option (long name with underscores) -> its text (flags: 'true'/'false')."""
    where: str
    """Where it was given, for messages: 'manifest.csv, row 3'."""

    def argv(self, out) -> list[str]:
        """The ``muscleplan run`` command line of this trial, writing to ``out``."""
        args = ["run", str(self.input), "--out", str(out), "--quiet"]
        if self.user is not None:
            args += ["--user", str(self.user)]
        actions = run_options()
        for key, value in self.options.items():
            action = actions[key]
            flag = action.option_strings[-1]
            if action.nargs == 0:
                if str(value).strip().lower() in _TRUE:
                    args.append(flag)
            else:
                args += [flag, str(value)]
        return args


@functools.cache
def run_options() -> dict:
    """The options of ``muscleplan run`` a manifest may set: dest -> argparse action (built once)."""
    from muscleplan.cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    run = sub.choices["run"]
    return {a.dest: a for a in run._actions if a.dest not in _NOT_OPTIONS and a.option_strings}


def _option_value(key: str, value, where: str) -> str | None:
    """A manifest cell as the text ``run`` takes, or None for the default."""
    action = run_options()[key]
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, int | float):
        if isinstance(value, float) and not math.isfinite(value):
            raise InputError(f"{where}: {key} = {value}: expected a finite number")
        text = repr(value) if isinstance(value, float) else str(value)
    elif isinstance(value, str):
        text = value.strip()
    else:
        raise InputError(f"{where}: {key} = {value!r}: expected a string, a number or true/false")
    if text == "":
        return None
    if action.nargs == 0 and text.lower() not in _TRUE | _FALSE:
        raise InputError(f"{where}: {key} = {text!r}: a flag; expected true/false (or 1/0, yes/no)")
    if action.choices and action.nargs != 0 and text not in action.choices:
        raise InputError(f"{where}: {key} = {text!r}: expected one of {', '.join(map(str, action.choices))}")
    return text


def _trial(fields: dict, base: Path, where: str, manifest: Path) -> tuple[str | None, Path, Path | None, dict]:
    allowed = set(run_options()) | {"input", "id", "user"}
    unknown = sorted(k for k in fields if k not in allowed)
    if unknown:
        raise InputError(
            f"{where}: unknown column/key {unknown[0]!r}; expected input, id, user or an option of "
            f"'muscleplan run' by its long name with underscores: {', '.join(sorted(run_options()))}"
        )
    raw_input = fields.get("input")
    if raw_input is None or str(raw_input).strip() == "":
        raise InputError(f"{where}: input is empty (every trial needs its recording)")
    path = Path(str(raw_input).strip()).expanduser()
    path = path if path.is_absolute() else base / path
    user = fields.get("user")
    user_path = None
    if user is not None and str(user).strip():
        user_path = Path(str(user).strip()).expanduser()
        user_path = user_path if user_path.is_absolute() else base / user_path
    trial_id = fields.get("id")
    trial_id = str(trial_id).strip() if trial_id is not None and str(trial_id).strip() else None
    if trial_id is not None and (not _ID.match(trial_id) or trial_id in RESERVED):
        raise InputError(
            f"{where}: id {trial_id!r}: expected letters, digits, '.', '_' or '-' (starting with a letter or "
            f"digit, at most 100), and none of {', '.join(sorted(RESERVED))}"
        )
    options = {}
    for key, value in fields.items():
        if key in ("input", "id", "user"):
            continue
        text = _option_value(key, value, where)
        if text is not None:
            options[key] = text
    return trial_id, path, user_path, options


def read_manifest(path) -> list[Trial]:
    """The trials of a CSV or TOML manifest (module docstring); ``InputError`` naming the file,
    row or key and value for anything wrong in it. Missing input files are not an error here: the
    trial then ends with the status 'bad input' and the reason."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: no such manifest file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the manifest: {exc}") from None
    base = path.parent.resolve()
    entries = []
    if path.suffix.lower() == ".toml":
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{path}: not valid TOML: {exc}") from None
        extra = sorted(set(doc) - {"defaults", "trial"})
        if extra:
            raise InputError(f"{path}: unknown table {extra[0]!r}; expected [defaults] and [[trial]] tables")
        defaults = doc.get("defaults", {})
        trials = doc.get("trial", [])
        if not isinstance(defaults, dict) or not isinstance(trials, list):
            raise InputError(f"{path}: expected a [defaults] table and [[trial]] tables")
        for n, table in enumerate(trials, start=1):
            if not isinstance(table, dict):
                raise InputError(f"{path}: trial {n}: expected a [[trial]] table")
            entries.append(({**defaults, **table}, f"{path}, trial {n}"))
    elif path.suffix.lower() == ".csv":
        lines = [line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
        rows = list(csv.reader(lines))
        if not rows:
            raise InputError(f"{path}: empty manifest (need a header with 'input' and one row per trial)")
        header = [h.strip() for h in rows[0]]
        if "input" not in header:
            raise InputError(f"{path}: the header {header} has no 'input' column")
        if len(set(header)) != len(header):
            dup = next(h for h in header if header.count(h) > 1)
            raise InputError(f"{path}: column {dup!r} appears twice in the header")
        for n, row in enumerate(rows[1:], start=2):
            if len(row) != len(header):
                raise InputError(f"{path}: row {n} has {len(row)} cells, the header has {len(header)}")
            entries.append((dict(zip(header, row)), f"{path}, row {n}"))
    else:
        raise InputError(f"{path}: expected a .csv or .toml manifest")
    if not entries:
        raise InputError(f"{path}: no trials in the manifest")
    parsed = [(*_trial(fields, base, where, path), where) for fields, where in entries]
    given = [p[0] for p in parsed if p[0] is not None]
    for trial_id in given:
        if given.count(trial_id) > 1:
            raise InputError(f"{path}: id {trial_id!r} is given to more than one trial")
    taken = set(given)
    trials = []
    for trial_id, input_path, user_path, options, where in parsed:
        if trial_id is None:
            stem = re.sub(r"[^A-Za-z0-9._-]", "_", input_path.stem).lstrip("._-") or "trial"
            trial_id, k = stem[:90], 2
            while trial_id in taken or trial_id in RESERVED:
                trial_id, k = f"{stem[:90]}-{k}", k + 1
            taken.add(trial_id)
        trials.append(Trial(trial_id, input_path, user_path, options, where))
    return trials


# -- identity -----------------------------------------------------------------------------------


def _file_digest(path: Path | None) -> str | None:
    if path is None:
        return None
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    except OSError as exc:
        return f"unreadable: {path} ({exc.strerror})"
    return digest.hexdigest()


def trial_hash(trial: Trial, *, device: str = "cpu") -> str:
    """The identity of a trial's result: its input's and profile's bytes, its options, the
    device and the muscleplan version (sha256, hex)."""
    import muscleplan

    doc = {
        "input": _file_digest(trial.input),
        "input_name": trial.input.name,  # the suffix picks the reader
        "user": _file_digest(trial.user),
        "options": dict(sorted(trial.options.items())),
        "device": trial.options.get("device", device),
        "muscleplan": muscleplan.__version__,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


# -- one trial (runs in a worker) ---------------------------------------------------------------


def _spec(trial: Trial, digest: str, *, device: str, ship: bool) -> dict:
    """What a worker needs to run one trial. ``ship``: carry the input and profile bytes (for
    workers on other machines)."""
    options = dict(trial.options)
    options.setdefault("device", device)
    spec = {
        "id": trial.id,
        "input": str(trial.input),
        "user": None if trial.user is None else str(trial.user),
        "options": options,
        "hash": digest,
        "payload": None,
    }
    if ship:
        payload = {}
        for key in ("input", "user"):
            path = spec[key]
            if path is not None:
                with contextlib.suppress(OSError):
                    payload[key] = Path(path).read_bytes()
        spec["payload"] = payload
    return spec


def run_trial(spec: dict) -> dict:
    """Run one trial (``muscleplan run``) into a private temporary folder; returns its exit code,
    the last of what it printed, and the folder's files as bytes (nothing is written elsewhere)."""
    from muscleplan.cli.main import main

    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="muscleplan-trial-") as work:
        work = Path(work)
        input_path, user_path = spec["input"], spec["user"]
        payload = spec.get("payload")
        moved = {}  # the inputs' folders here -> on the driver's machine
        if payload is not None:  # inputs carried from the driver's machine
            for key in ("input", "user"):
                if key in payload:
                    here = work / key / Path(spec[key]).name
                    here.parent.mkdir()
                    here.write_bytes(payload[key])
                    moved[str(here.parent)] = str(Path(spec[key]).parent)
                    input_path, user_path = (str(here), user_path) if key == "input" else (input_path, str(here))
        trial = Trial(spec["id"], Path(input_path), None if user_path is None else Path(user_path), spec["options"], "")
        out = work / "plan"
        stdout, stderr = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            try:
                code = main(trial.argv(out))
            except SystemExit as exc:  # argparse refused an option value
                code = exc.code if isinstance(exc.code, int) else 2
        files = {}
        if out.is_dir():
            files = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file() and p.name != MARKER}
        message = _last_message(stderr.getvalue())
        for here, there in moved.items():  # name the driver's files, not this worker's copies
            message = message.replace(here, there)
            for name in ("plan.json", "targets.json", "report.html"):
                if name in files:
                    files[name] = files[name].replace(here.encode(), there.encode())
    return {
        "id": spec["id"],
        "exit_code": int(code),
        "message": message,
        "files": files,
        "seconds": time.perf_counter() - start,
        "host": socket.gethostname(),
        "pid": os.getpid(),
    }


def _last_message(text: str) -> str:
    """The line that says why a run failed (the CLI's 'muscleplan run: ...' line), else the last."""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for line in reversed(lines):
        if line.startswith("muscleplan run:"):
            return line.removeprefix("muscleplan run: ").removeprefix("error: ")
    return lines[-1] if lines else ""


# -- rows and records ---------------------------------------------------------------------------


def _row(trial: Trial, digest: str, result: dict, attempts: int, plan: dict | None) -> dict:
    code = result["exit_code"]
    status = EXIT_STATUS.get(code, "error")
    row = {c: None for c in SUMMARY_COLUMNS}
    row.update(
        id=trial.id,
        input=str(trial.input),
        status=status,
        exit_code=code,
        seconds=round(result["seconds"], 3),
        attempts=attempts,
        host=result.get("host"),
        hash=digest,
        diagnosis=result.get("message") or "",
        options=dict(trial.options),
    )
    if plan is not None:
        fidelity = plan.get("fidelity") or {}
        keyframes = plan.get("keyframes", [])
        angle = [max(k["angle_error_deg"].values()) for k in keyframes if k.get("angle_error_deg")]
        timing = [abs(v) for v in (fidelity.get("keyframe_time_error_s") or {}).values() if v is not None]
        notes = (plan.get("inputs") or {}).get("capture_notes") or []
        row.update(
            feasible=bool(plan.get("feasible")),
            complete=bool(plan.get("complete")),
            effort_s=(plan.get("cost_terms") or {}).get("effort_s"),
            duration_s=plan.get("duration_s"),
            expert_duration_s=fidelity.get("expert_duration_s"),
            keyframes_reached=f"{sum(bool(k['reached']) for k in keyframes)}/{len(keyframes)}",
            worst_keyframe_angle_error_deg=max(angle) if angle else None,
            worst_keyframe_time_error_s=max(timing) if timing else None,
            capture_quality="; ".join(notes),
            diagnosis=(plan.get("diagnosis") or row["diagnosis"]) if status != "ok" else "",
        )
    return row


def _folder_hash(folder: Path) -> str | None:
    """The hash in a complete trial folder's trial.json, else None."""
    from muscleplan.output import is_ours

    try:
        doc = json.loads((folder / "trial.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != TRIAL_FORMAT or not is_ours(folder):
        return None
    if not (folder / "plan.json").is_file():
        return None
    return doc.get("hash")


def _read_record(batch: Path, trial_id: str) -> dict | None:
    try:
        doc = json.loads((batch / ".trials" / f"{trial_id}.json").read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def _done(batch: Path, trial: Trial, digest: str) -> dict | None:
    """The summary row of a trial already done with this hash (so it is skipped), else None."""
    record = _read_record(batch, trial.id)
    if record is None or record.get("hash") != digest:
        return None
    row = record.get("row") or {}
    if row.get("status") in ("ok", "incomplete") and _folder_hash(batch / trial.id) == digest:
        return row
    if row.get("status") == "bad input":  # deterministic: the same bytes give the same refusal
        return row
    return None


def _store(batch: Path, trial: Trial, digest: str, result: dict, attempts: int) -> dict:
    """Write a finished trial: its folder (when it produced one) and its record; its row."""
    from muscleplan.output import atomic_directory

    plan = None
    files = result.get("files") or {}
    if "plan.json" in files:
        with contextlib.suppress(ValueError):
            plan = json.loads(files["plan.json"])
    row = _row(trial, digest, result, attempts, plan)
    if files:
        try:
            with atomic_directory(batch / trial.id) as tmp:
                for name, data in files.items():
                    (tmp / name).write_bytes(data)
                write_json(
                    tmp / "trial.json",
                    {
                        "format": TRIAL_FORMAT,
                        "hash": digest,
                        "id": trial.id,
                        "input": str(trial.input),
                        "user": None if trial.user is None else str(trial.user),
                        "options": trial.options,
                        "status": row["status"],
                        "exit_code": row["exit_code"],
                        "attempts": attempts,
                        "seconds": row["seconds"],
                        "host": row["host"],
                    },
                    atomic=False,
                )
        except OutputError as exc:
            row.update(status="error", diagnosis=f"not written: {exc}")
    (batch / ".trials").mkdir(exist_ok=True)
    write_json(batch / ".trials" / f"{trial.id}.json", {"hash": digest, "row": row})
    return row


def write_summary(batch: Path, rows: list[dict]) -> None:
    """summary.csv (one row per trial, in manifest order), replaced atomically."""
    option_keys = sorted({k for r in rows for k in (r.get("options") or {})})
    handle, tmp = tempfile.mkstemp(prefix=".summary.csv.tmp-", dir=batch)
    try:
        with os.fdopen(handle, "w", newline="") as stream:
            writer = csv.writer(stream)
            writer.writerow([*SUMMARY_COLUMNS[:2], *option_keys, *SUMMARY_COLUMNS[2:]])
            for r in rows:
                cells = [r.get(c) for c in SUMMARY_COLUMNS]
                opts = [(r.get("options") or {}).get(k, "") for k in option_keys]
                writer.writerow([csv_cell(v) for v in cells[:2] + opts + cells[2:]])
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, batch / "summary.csv")
    finally:
        Path(tmp).unlink(missing_ok=True)


def csv_cell(value) -> str:
    """A summary value as CSV text: '' for None, true/false, 6 significant digits."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def read_summary(path) -> list[dict]:
    """summary.csv back as dicts of text."""
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def write_index(batch: Path, rows: list[dict]) -> None:
    """index.html and cohort.png of the batch."""
    from muscleplan import pages

    pages.cohort_figure(rows, batch / "cohort.png", parameter=pages.swept_parameter(rows))
    (batch / ".index.html.tmp").write_text(pages.index_html(batch, rows, cohort_png=batch / "cohort.png"))
    os.replace(batch / ".index.html.tmp", batch / "index.html")


# -- where trials run ---------------------------------------------------------------------------


def _die_with_parent() -> None:
    """Linux: this process gets SIGKILL when the batch that started it dies (no orphans)."""
    with contextlib.suppress(Exception):
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _send(stream, value) -> None:
    data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(data)) + data)
    stream.flush()


def _receive(stream):
    """One message, or EOFError when the other side has gone."""
    head = stream.read(8)
    if len(head) < 8:
        raise EOFError
    (size,) = struct.unpack("<Q", head)
    data = stream.read(size)
    if len(data) < size:
        raise EOFError
    return pickle.loads(data)


def worker_loop() -> None:
    """A local worker (``python -m muscleplan.batch --worker``): trial specs in on stdin, results
    out on the original stdout; whatever else prints goes to stderr."""
    _die_with_parent()
    protocol = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # stray prints (C level included) must not corrupt the protocol
    inbox = sys.stdin.buffer
    with contextlib.suppress(Exception):  # OpenCV's own pool, to the worker's share of the cores
        import cv2

        cv2.setNumThreads(int(os.environ.get("OMP_NUM_THREADS", "0")))
    while True:
        try:
            spec = _receive(inbox)
        except EOFError:
            return
        if spec is None:
            return
        try:
            result = run_trial(spec)
        except Exception as exc:  # a bug: reported as the trial's error, the worker goes on
            result = {"id": spec["id"], "exit_code": 1, "message": f"{type(exc).__name__}: {exc}", "files": {},
                      "seconds": 0.0, "host": socket.gethostname(), "pid": os.getpid()}  # fmt: skip
        _send(protocol, result)


THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")
"""Set for each local worker to its share of the cores (as Ray does for its tasks), so that N
workers do not each start a thread per core; unless the user set them."""


class _Crashed(Exception):
    """A worker died while running a trial."""


class InProcess:
    """Trials one after another in this process (``--jobs 1``): the sequential baseline."""

    name = "this process"

    def __init__(self):
        self._queue = deque()

    def submit(self, spec):
        self._queue.append(spec)

    def running(self) -> int:
        return 0

    def wait(self, timeout):
        if not self._queue:
            return []
        spec = self._queue.popleft()
        return [(spec, run_trial(spec))]

    def close(self):
        """Nothing to release: the trials ran in this process."""


class Lockstep(InProcess):
    """Up to ``size`` trials at a time in this process, in lockstep (``plan.lockstep``): each
    trial is ``run_trial`` in its own thread, one thread at a time, and their simulator calls
    are merged into shared launches. A trial's files are what it writes alone (its plan is bit
    for bit the same); its ``seconds`` is the wall time from its group's start to its end."""

    def __init__(self, size: int):
        super().__init__()
        self.name = f"this process, {size} trials in lockstep"
        self.size = size
        self._group: _Group | None = None

    def running(self) -> int:
        return 0 if self._group is None else len(self._group.specs) - self._group.done

    def wait(self, timeout):
        """Advance the group (started from the queue when there is none) to its next finished
        trial: so each trial is stored as it finishes, and an interrupt loses only those running."""
        from muscleplan.plan import lockstep

        if self._group is None:
            if not self._queue:
                return []
            specs = [self._queue.popleft() for _ in range(min(self.size, len(self._queue)))]
            trials = lockstep.stream([functools.partial(run_trial, spec) for spec in specs])
            self._group = _Group(specs, trials, time.perf_counter())
        group = self._group
        try:
            index, result = next(group.trials)
        except StopIteration:
            self._group = None
            return []
        group.done += 1
        if isinstance(result, KeyboardInterrupt):
            raise result
        if isinstance(result, BaseException):  # run_trial catches what a trial raises: a bug here
            result = _Crashed(f"lockstep: {type(result).__name__}: {result}")
        else:
            result = {**result, "seconds": time.perf_counter() - group.start}
        return [(group.specs[index], result)]

    def close(self):
        """Stop the trials of a group still running (interrupted batch)."""
        if self._group is not None:
            self._group.trials.close()
            self._group = None


@dataclasses.dataclass
class _Group:
    """Trials running together in lockstep: their specs, the ``plan.lockstep.stream`` of their
    results, when they started and how many have finished."""

    specs: list
    trials: object
    start: float
    done: int = 0


class LocalPool:
    """``jobs`` worker processes (``python -m muscleplan.batch --worker``: fresh interpreters, so
    nothing is shared with the driver), each running one trial at a time. A worker that dies
    (killed, out of memory) is replaced; its trial comes back as ``_Crashed`` (with the end of
    what the worker printed) for the driver to retry."""

    def __init__(self, jobs: int):
        self.name = f"{jobs} local processes"
        threads = str(max(1, (os.cpu_count() or 1) // jobs))
        # the workers' temporary folders live in one of the pool's, removed when it closes: a
        # worker killed mid-trial (SIGKILL, out of memory) cannot clean up its trial's folder
        self._scratch = tempfile.mkdtemp(prefix="muscleplan-batch-")
        scratch = {name: self._scratch for name in ("TMPDIR", "TEMP", "TMP")}
        self._env = {**os.environ, **{k: os.environ.get(k, threads) for k in THREAD_VARIABLES}, **scratch}
        self._idle, self._busy, self._queue = [], {}, deque()
        for _ in range(jobs):
            self._idle.append(self._start())

    def _start(self):
        log = tempfile.TemporaryFile()
        process = subprocess.Popen(
            [sys.executable, "-m", "muscleplan.batch", "--worker"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, env=self._env,
        )  # fmt: skip
        return _Worker(process, log)

    def submit(self, spec):
        self._queue.append(spec)

    def running(self) -> int:
        return len(self._busy)

    def wait(self, timeout):
        import select

        while self._queue and self._idle:
            worker = self._idle.pop()
            spec = self._queue.popleft()
            with contextlib.suppress(BrokenPipeError, OSError):  # died idle: found below as a crash
                _send(worker.process.stdin, spec)
            self._busy[worker] = spec
        if not self._busy:
            return []
        readable, _, _ = select.select([w.process.stdout for w in self._busy], [], [], timeout)
        finished = []
        for stream in readable:
            worker = next(w for w in self._busy if w.process.stdout is stream)
            spec = self._busy.pop(worker)
            try:
                finished.append((spec, _receive(stream)))
                self._idle.append(worker)
            except (EOFError, pickle.UnpicklingError, OSError):
                code = worker.process.wait()
                finished.append((spec, _Crashed(f"the worker process died (exit code {code}){worker.tail()}")))
                worker.close()
                self._idle.append(self._start())
        return finished

    def close(self):
        workers = self._idle + list(self._busy)
        for worker in workers:
            with contextlib.suppress(OSError, BrokenPipeError, ValueError):
                _send(worker.process.stdin, None)
        for worker in workers:
            try:
                worker.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                worker.process.kill()
                worker.process.wait()
            worker.close()
        shutil.rmtree(self._scratch, ignore_errors=True)


@dataclasses.dataclass(eq=False)
class _Worker:
    process: subprocess.Popen
    log: object

    def tail(self) -> str:
        """': <the last line the worker printed>', or ''."""
        with contextlib.suppress(OSError, ValueError):
            self.log.seek(0)
            lines = [line for line in self.log.read().decode(errors="replace").splitlines() if line.strip()]
            if lines:
                return ": " + lines[-1].strip()[:300]
        return ""

    def close(self):
        for stream in (self.process.stdin, self.process.stdout, self.log):
            with contextlib.suppress(OSError, ValueError):
                stream.close()


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Refuse (``InputError``) a Ray address with no head listening: ``ray.init`` would retry for
    minutes."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--ray {address!r}: expected 'auto' or HOST:PORT of a Ray head (e.g. 127.0.0.1:6379)")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise InputError(
            f"--ray {address}: no Ray head answers there ({exc.strerror or exc}); start one with "
            f"'ray start --head --port {port}' or give its address"
        ) from None


class RayCluster:
    """Trials as Ray tasks on an existing cluster (``ray start --head``, then workers): one CPU
    each, and one GPU with ``--device cuda``. Inputs travel with the task and the folder's
    files come back to the driver, so the workers need muscleplan installed but no shared disk.
    Ray's own retries are off: a crashed task comes back as ``_Crashed`` for the driver's bounded
    retries, so the summary can say how many attempts each trial took."""

    def __init__(self, address: str, *, gpus: float = 0.0):
        if address != "auto":
            _check_reachable(address)
        try:
            import ray
        except ImportError:
            raise InputError(
                "--ray: Ray is not installed; pip install 'muscleplan[cluster]' (Ray Core) on the driver and workers"
            ) from None
        self._ray = ray
        try:
            ray.init(address=address, logging_level="ERROR", log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise InputError(f"--ray {address}: cannot connect to a Ray cluster there: {exc}") from None
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        cpus = sum(n.get("Resources", {}).get("CPU", 0) for n in nodes)
        self.name = f"Ray cluster at {address} ({len(nodes)} node(s), {cpus:g} CPUs)"
        self._task = ray.remote(num_cpus=1, num_gpus=gpus, max_retries=0)(run_trial)
        self._refs = {}

    def submit(self, spec):
        self._refs[self._task.remote(spec)] = spec

    def running(self) -> int:
        return len(self._refs)

    def wait(self, timeout):
        if not self._refs:
            return []
        ready, _ = self._ray.wait(list(self._refs), num_returns=1, timeout=timeout)
        finished = []
        for ref in ready:
            spec = self._refs.pop(ref)
            try:
                finished.append((spec, self._ray.get(ref)))
            except self._ray.exceptions.RayError as exc:
                finished.append((spec, _Crashed(f"{type(exc).__name__}: {str(exc).splitlines()[0]}")))
        return finished

    def close(self):
        self._ray.shutdown()


# -- the batch ----------------------------------------------------------------------------------


@dataclasses.dataclass
class BatchResult:
    rows: list[dict]
    skipped: int
    ran: int
    seconds: float
    where: str

    @property
    def exit_code(self) -> int:
        """0 when every trial is ok, 3 when any is not (summary.csv says which)."""
        return 0 if all(r["status"] == "ok" for r in self.rows) else 3


class Progress:
    """One status line (trials done, running, failed, time left) on a terminal; one line per
    finished trial otherwise; nothing when quiet."""

    def __init__(self, total: int, *, stream=None, quiet=False):
        self.total, self.stream, self.quiet = total, stream or sys.stderr, quiet
        self.live = not quiet and self.stream.isatty()
        self.start = time.perf_counter()
        self.done = self.failed = 0
        self.durations = []

    def update(self, running: int, row: dict | None = None, *, skipped=False) -> None:
        if row is not None:
            self.done += 1
            self.failed += row["status"] != "ok"
            if not skipped:
                self.durations.append(row["seconds"] or 0.0)
        if self.quiet:
            return
        left = self.total - self.done
        eta = ""
        if self.durations and left:
            elapsed = time.perf_counter() - self.start
            rate = len(self.durations) / max(elapsed, 1e-9)
            eta = f", about {left / max(rate, 1e-9):.0f} s left"
        status = f"{self.done}/{self.total} done, {running} running, {self.failed} not ok{eta}"
        if self.live:
            width = 24
            filled = int(width * self.done / max(self.total, 1))
            print(f"\r  [{'#' * filled}{'.' * (width - filled)}] {status}".ljust(100), end="", file=self.stream,
                  flush=True)  # fmt: skip
            if self.done == self.total:
                print(file=self.stream)
        elif row is not None:
            what = "skipped (done before)" if skipped else f"{row['status']} in {row['seconds']:.1f} s"
            extra = f": {row['diagnosis']}" if row["status"] != "ok" and row.get("diagnosis") else ""
            print(f"  trial {row['id']}: {what}{extra} [{status}]", file=self.stream, flush=True)


def run_batch(manifest, out, **settings) -> BatchResult:
    """Run every trial of ``manifest`` not already done into ``out`` (module docstring);
    ``settings``: those of ``run_trials``."""
    manifest = Path(manifest)
    return run_trials(read_manifest(manifest), out, inputs=[manifest], **settings)


def check_pool(jobs: int | None, ray_address: str | None, lockstep: int | None) -> None:
    """Refuse (``InputError``) a ``--lockstep`` that is not a whole number >= 1 or comes with
    ``--jobs`` or ``--ray`` (before anything is written)."""
    if lockstep is not None and (lockstep < 1 or jobs is not None or ray_address):
        raise InputError(f"--lockstep {lockstep}: expected a whole number >= 1, and not with --jobs or --ray")


def run_trials(
    trials: list[Trial],
    out,
    *,
    inputs=(),
    jobs: int | None = None,
    ray_address: str | None = None,
    device: str = "cpu",
    retries: int = 2,
    quiet: bool = False,
    stream=None,
    lockstep: int | None = None,
) -> BatchResult:
    """Run every one of ``trials`` not already done into the batch folder ``out``; ``inputs``:
    files the folder must not hold (the manifest); ``lockstep``: run that many at a time in
    this process with shared simulator launches (``Lockstep``) instead of ``jobs`` processes."""
    check_pool(jobs, ray_address, lockstep)
    start = time.perf_counter()
    batch = check_batch_folder(out, inputs=inputs)
    for trial in trials:
        folder = batch / trial.id
        if folder.exists() and _folder_hash(folder) is None and not _is_empty_dir(folder):
            from muscleplan.output import check_output_folder

            check_output_folder(folder)  # raises, naming what of the user's is there
    digests = {t.id: trial_hash(t, device=device) for t in trials}
    rows: dict[str, dict] = {}
    progress = Progress(len(trials), stream=stream, quiet=quiet)
    todo = []
    for trial in trials:
        row = _done(batch, trial, digests[trial.id])
        if row is None:
            todo.append(trial)
        else:
            rows[trial.id] = row
            progress.update(0, row, skipped=True)
    ordered = lambda: [rows[t.id] for t in trials if t.id in rows]  # noqa: E731
    executor = None
    if todo:  # connect first: a refused --ray leaves nothing behind
        if ray_address:
            executor = RayCluster(ray_address, gpus=1.0 if device.startswith("cuda") else 0.0)
        elif lockstep is not None:
            executor = Lockstep(min(lockstep, len(todo)))
        elif (jobs or os.cpu_count() or 1) <= 1 or len(todo) == 1:
            executor = InProcess()
        else:
            executor = LocalPool(min(jobs or os.cpu_count() or 1, len(todo)))
    batch.mkdir(parents=True, exist_ok=True)
    if not (batch / BATCH_MARKER).exists():
        write_json(batch / BATCH_MARKER, {"format": BATCH_FORMAT})
    if executor is not None:
        where = executor.name
        by_id = {t.id: t for t in trials}
        attempts = {t.id: 0 for t in todo}
        try:
            for trial in todo:
                attempts[trial.id] += 1
                executor.submit(_spec(trial, digests[trial.id], device=device, ship=ray_address is not None))
            remaining = len(todo)
            progress.update(executor.running())
            while remaining:
                for spec, result in executor.wait(0.5):
                    trial = by_id[spec["id"]]
                    if isinstance(result, _Crashed):
                        if attempts[trial.id] <= retries:
                            attempts[trial.id] += 1
                            executor.submit(spec)
                            continue
                        result = {"exit_code": 1, "files": {}, "seconds": 0.0, "host": None,
                                  "message": f"{result} on every one of {attempts[trial.id]} attempts"}  # fmt: skip
                    rows[trial.id] = _store(batch, trial, digests[trial.id], result, attempts[trial.id])
                    remaining -= 1
                    write_summary(batch, ordered())
                    progress.update(executor.running(), rows[trial.id])
        finally:
            executor.close()
    else:
        where = "nothing to run"
    final = ordered()
    write_summary(batch, final)
    write_index(batch, final)
    return BatchResult(final, len(trials) - len(todo), len(todo), time.perf_counter() - start, where)


def _is_empty_dir(path: Path) -> bool:
    return path.is_dir() and not any(path.iterdir())


if __name__ == "__main__":
    if sys.argv[1:] != ["--worker"]:
        sys.exit("usage: python -m muscleplan.batch --worker (started by 'muscleplan batch'; not for use by hand)")
    worker_loop()
