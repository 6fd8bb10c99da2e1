"""Output that never loses a user's data: checked targets, atomic replacement, finite JSON.

The rule for ``--out`` (``check_output_folder``): it may name a path that does not exist yet,
an empty folder, or a folder that muscleplan wrote before (it holds our marker file and only
files muscleplan writes). Anything else is refused before any work starts: a file, a folder
with anything of the user's in it, the current folder, the home folder, a folder that holds
the input. Replacement (``atomic_directory``) writes a temporary sibling, then swaps it in under
a lock, so the earlier output stays until the new one is complete and two runs to the same
target never collide. Temporary folders left by killed runs are removed by the next run.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import re
import shutil
import tempfile
from pathlib import Path

from muscleplan.errors import OutputError

_INTERRUPTED = [False]
"""Whether the command running in this process was sent SIGINT (``mark_interrupted``)."""


def mark_interrupted(value: bool = True) -> None:
    """Note (or, with False, forget) a SIGINT: ``cli.main``'s handler notes it as it raises
    ``KeyboardInterrupt``, so that an interrupt that some code swallowed still stops the command
    before it puts any output in place (``raise_if_interrupted``)."""
    _INTERRUPTED[0] = value


def raise_if_interrupted() -> None:
    """``KeyboardInterrupt`` if a SIGINT was noted: outputs are complete or absent, never the
    work of a command the user interrupted."""
    if _INTERRUPTED[0]:
        raise KeyboardInterrupt


MARKER = ".muscleplan"
"""The marker file in every folder muscleplan writes: JSON with ``format`` = ``MARKER_FORMAT``."""
MARKER_FORMAT = "muscleplan-output/1"

OPENSIM_FILES = ("rajagopal2016.mot", "rajagopal2016_activations.sto", "rajagopal2016_forces.sto")
"""The plan in the coordinate and muscle names of OpenSim's Rajagopal 2016 model (``report.write_opensim``)."""
PLAN_FILES = frozenset(
    {
        "plan.json",
        "targets.json",
        "motion.csv",
        "activations.csv",
        "muscle_forces.csv",
        "torques.csv",
        "grf.csv",
        "plan.mot",
        "activations.sto",
        "excitations.csv",
        "excitations.sto",
        "activations.png",
        "angles.png",
        "filmstrip.png",
        "balance.png",
        "motion.mp4",
        "report.html",
        "trial.json",
        *OPENSIM_FILES,
    }
)
SIMULATE_FILES = frozenset({"motion.csv", "activations.csv", "summary.json"})
OUTPUT_FILES = PLAN_FILES | SIMULATE_FILES | {MARKER}

_TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<pid>\d+)-[A-Za-z0-9_]+$")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def check_output_folder(out, *, inputs=()) -> Path:
    """Refuse (``OutputError``) an output folder whose replacement could delete a user's data.

    ``inputs``: the files this run reads; the output may neither be one of them nor contain one.
    Returns the absolute path. Also checks that the folder can be created where it is asked for.
    """
    out = Path(out).expanduser()
    target = _checked_place(out, inputs)
    if target.exists():
        if not target.is_dir():
            raise OutputError(f"--out {out}: is an existing file, not a folder; give a folder path")
        foreign = foreign_entries(target)
        if foreign:  # None (empty) or an empty set: nothing of the user's in it
            raise OutputError(
                f"--out {out}: an existing folder muscleplan did not write (it holds {_some(foreign)}); "
                "give a new or empty folder"
            )
    _check_parent_writable(target, out)
    return target


def _some(names) -> str:
    """The first three names, sorted, for a message."""
    return ", ".join(sorted(names)[:3]) + (", ..." if len(names) > 3 else "")


def _checked_place(out: Path, inputs) -> Path:
    """The absolute path of an output folder, refused (``OutputError``) where replacing or
    filling it could harm: the root, home, the current folder (or above them), the input or a
    folder holding it, a symbolic link."""
    target = Path(os.path.abspath(out))
    home = Path(os.path.abspath(Path.home()))
    cwd = Path(os.path.abspath(Path.cwd()))
    if target == Path(target.anchor):
        raise OutputError(f"--out {out}: is the file system's root; give a new folder, e.g. --out out/plan")
    if target == home or target in home.parents:
        raise OutputError(f"--out {out}: is your home folder (or above it); give a new folder, e.g. --out out/plan")
    if target == cwd or target in cwd.parents:
        raise OutputError(
            f"--out {out}: is the current folder (or above it); replacing it would delete it. Give a new "
            "folder, e.g. --out out/plan"
        )
    for source in inputs:
        source = Path(os.path.abspath(Path(source).expanduser()))
        if source == target:
            raise OutputError(f"--out {out}: is the input file itself; give another path")
        if target in source.parents:
            raise OutputError(
                f"--out {out}: holds the input {source.name}; replacing the folder would delete it. Give a new folder"
            )
    if target.is_symlink():
        raise OutputError(f"--out {out}: is a symbolic link; give a real folder")
    return target


BATCH_MARKER = ".muscleplan-batch"
"""The marker file of a batch folder (``muscleplan batch``): JSON with ``format`` = ``BATCH_FORMAT``."""
BATCH_FORMAT = "muscleplan-batch/1"


def check_batch_folder(out, *, inputs=()) -> Path:
    """Refuse (``OutputError``) a batch folder that is not new, empty or one a batch wrote (it
    holds ``BATCH_MARKER``). Inside a batch folder, each trial folder is then checked on its own
    (``check_output_folder``), so nothing there that muscleplan did not write is replaced."""
    out = Path(out).expanduser()
    target = _checked_place(out, inputs)
    if target.exists():
        if not target.is_dir():
            raise OutputError(f"--out {out}: is an existing file, not a folder; give a folder path")
        names = os.listdir(target)
        if names and json_format_of(target / BATCH_MARKER) != BATCH_FORMAT:
            raise OutputError(
                f"--out {out}: an existing folder that no muscleplan batch wrote (it holds {_some(names)}); "
                "give a new or empty folder, or the folder of an earlier batch to resume it"
            )
    _check_parent_writable(target, out)
    return target


def foreign_entries(folder: Path) -> set[str] | None:
    """Names in ``folder`` that muscleplan did not write: None if the folder is empty; the
    whole listing if it lacks our marker; else the entries that are not output files."""
    names = set(os.listdir(folder))
    if not names:
        return None
    if not is_ours(folder):
        return names
    return {n for n in names if n not in OUTPUT_FILES or not (folder / n).is_file() or (folder / n).is_symlink()}


def is_ours(folder: Path) -> bool:
    marker = Path(folder) / MARKER
    try:
        return json.loads(marker.read_text()).get("format") == MARKER_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def _check_parent_writable(target: Path, shown) -> None:
    parent = target.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"--out {shown}: {parent} is a file, so the folder cannot be created there")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"--out {shown}: cannot write in {parent} (permission denied)")


def check_output_file(out, *, inputs=(), formats=()) -> Path:
    """Refuse (``OutputError``) an output file that would overwrite something a user made: a
    folder, the input, or an existing file that is not one muscleplan wrote (``formats``:
    predicates that recognise our files)."""
    out = Path(out).expanduser()
    target = Path(os.path.abspath(out))
    for source in inputs:
        if Path(os.path.abspath(Path(source).expanduser())) == target:
            raise OutputError(f"--out {out}: is the input file itself; give another file name")
    if target.is_dir():
        raise OutputError(f"--out {out}: is a folder; give a file name, e.g. {Path(out) / 'kinematics.csv'}")
    if target.exists() and not any(recognise(target) for recognise in formats):
        raise OutputError(f"--out {out}: an existing file muscleplan did not write; give a new file name")
    _check_parent_writable(target, out)
    return target


def _clean_stale(target: Path) -> None:
    """Remove temporaries of earlier runs on ``target`` whose process is gone (killed runs)."""
    parent = target.parent
    if not parent.is_dir():
        return
    for entry in parent.iterdir():
        match = _TEMP.match(entry.name)
        if match and match["name"] == target.name and not _pid_alive(int(match["pid"])):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)


@contextlib.contextmanager
def _locked(folder: Path):
    """An exclusive lock on ``folder`` (flock on the folder itself: nothing is left behind)."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


@contextlib.contextmanager
def atomic_directory(target, *, inputs=()):
    """Yield a fresh temporary folder; when the block succeeds it replaces ``target``.

    On any error or signal inside the block, the temporary folder is removed and ``target`` is
    untouched. The swap is done under a lock on the parent folder, after checking again that
    ``target`` is still safe to replace; the earlier output is kept until the new one is in place.
    """
    target = check_output_folder(target, inputs=inputs)
    parent = target.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {target}: cannot create {parent}: {exc.strerror}") from None
    _clean_stale(target)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-{os.getpid()}-", dir=parent))
    os.chmod(tmp, 0o777 & ~umask())  # mkdtemp makes it private; the output is an ordinary folder
    try:
        (tmp / MARKER).write_text(json.dumps({"format": MARKER_FORMAT}) + "\n")
        yield tmp
        raise_if_interrupted()
        with _locked(parent):
            check_output_folder(target, inputs=inputs)
            old = None
            if target.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-{os.getpid()}-", dir=parent))
                os.replace(target, old / "previous")
            os.replace(tmp, target)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def atomic_file(target, write, *, inputs=(), formats=()) -> None:
    """Write one file through a temporary sibling renamed into place (after ``check_output_file``)."""
    target = check_output_file(target, inputs=inputs, formats=formats)
    target.parent.mkdir(parents=True, exist_ok=True)
    _clean_stale(target)
    handle, tmp = tempfile.mkstemp(prefix=f".{target.name}.tmp-{os.getpid()}-", dir=target.parent)
    os.close(handle)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~umask())
        raise_if_interrupted()
        with _locked(target.parent):
            check_output_file(target, inputs=inputs, formats=formats)
            os.replace(tmp, target)
    finally:
        Path(tmp).unlink(missing_ok=True)


def umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def finite_json(value):
    """``value`` with every non-finite float replaced by None (JSON has no inf or NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, str):  # numpy scalars and arrays
        return finite_json(value.tolist())
    return value


def write_json(path: Path, value, *, atomic: bool = True) -> None:
    """JSON with finite numbers only (``null`` where a value does not exist)."""
    text = json.dumps(finite_json(value), indent=1, allow_nan=False) + "\n"
    path = Path(path)
    if not atomic:
        path.write_text(text)
        return
    handle, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-{os.getpid()}-", dir=path.parent)
    os.close(handle)
    try:
        Path(tmp).write_text(text)
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def json_format_of(path: Path):
    """The ``format`` field of a JSON file, or None."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8-sig")).get("format")
    except (OSError, ValueError, AttributeError):
        return None
