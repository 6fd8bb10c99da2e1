"""The pose models, prepared offline: MediaPipe BlazePose's .tflite files -> ONNX, cached.

The two models (Apache-2.0) ship inside the ``mediapipe==0.10.21`` wheel on PyPI. We never
install mediapipe (it pins numpy < 2 and a GUI OpenCV): ``fetch_pose_models`` gets the wheel
with ``pip download --no-deps`` (or takes one you give it), extracts the two files, checks
their SHA-256, converts them with ``capture.tflite_onnx`` and writes the ONNX files into the
cache folder, atomically (temporary name, then rename), with a ``manifest.json``.

Cache folder: ``$MUSCLEPLAN_CACHE`` if set, else ``$XDG_CACHE_HOME/muscleplan``, else
``~/.cache/muscleplan``; models live in its ``models/`` sub-folder.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from muscleplan.errors import InputError

MEDIAPIPE_REQUIREMENT = "mediapipe==0.10.21"
MEDIAPIPE_WHEEL = "mediapipe-0.10.21-cp311-cp311-manylinux_2_28_x86_64.whl"
"""The wheel we download whatever the local platform (the .tflite files are the same in all)."""

POSE_MODELS = {
    "pose_detection": (
        "mediapipe/modules/pose_detection/pose_detection.tflite",
        "9ba9dd3d42efaaba86b4ff0122b06f29c4122e756b329d89dca1e297fd8f866c",
    ),
    "pose_landmark_full": (
        "mediapipe/modules/pose_landmark/pose_landmark_full.tflite",
        "e9a5c5cb17f736fafd4c2ec1da3b3d331d6edbe8a0d32395855aeb2cdfd64b9f",
    ),
}
CONVERTER_VERSION = 1


def cache_dir() -> Path:
    """Where muscleplan keeps prepared models."""
    if os.environ.get("MUSCLEPLAN_CACHE"):
        return Path(os.environ["MUSCLEPLAN_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "muscleplan"


def model_dir(cache=None) -> Path:
    return Path(cache) / "models" if cache is not None else cache_dir() / "models"


def pose_model_paths(cache=None) -> dict[str, Path]:
    """ONNX path per model name (may not exist yet)."""
    return {name: model_dir(cache) / f"{name}.onnx" for name in POSE_MODELS}


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def download_mediapipe_wheel(dest: Path, log=None) -> Path:
    """``pip download --no-deps`` the mediapipe wheel into ``dest``; clear error if offline."""
    cmd = [
        sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:", "--quiet",
        "--platform", "manylinux_2_28_x86_64", "--python-version", "3.11", MEDIAPIPE_REQUIREMENT, "-d", str(dest),
    ]  # fmt: skip
    if log:
        log(f"downloading {MEDIAPIPE_REQUIREMENT} (about 36 MB, not installed) with pip")
    result = subprocess.run(cmd, capture_output=True, text=True)
    wheels = sorted(Path(dest).glob("mediapipe-*.whl"))
    if result.returncode != 0 or not wheels:
        tail = (result.stderr or result.stdout).strip().splitlines()[-3:]
        raise InputError(
            f"could not download {MEDIAPIPE_REQUIREMENT} from the package registry ({' '.join(tail) or 'no wheel'}); "
            f"on a machine with access run 'pip download --no-deps {MEDIAPIPE_REQUIREMENT}' and pass the wheel "
            "with 'muscleplan models fetch --wheel PATH'"
        )
    return wheels[0]


def _read_tflite(source: Path) -> dict[str, bytes]:
    """The two .tflite files from a mediapipe wheel, or from a folder that holds them."""
    out = {}
    if source.is_dir():
        for name in POSE_MODELS:
            path = source / f"{name}.tflite"
            if not path.exists():
                raise InputError(f"{source}: folder lacks {name}.tflite")
            out[name] = path.read_bytes()
    else:
        try:
            with zipfile.ZipFile(source) as wheel:
                for name, (member, _) in POSE_MODELS.items():
                    try:
                        out[name] = wheel.read(member)
                    except KeyError:
                        raise InputError(f"{source}: wheel lacks {member}") from None
        except zipfile.BadZipFile:
            raise InputError(f"{source}: not a wheel (zip) file") from None
    for name, data in out.items():
        if _sha256(data) != POSE_MODELS[name][1]:
            raise InputError(
                f"{source}: {name}.tflite has SHA-256 {_sha256(data)}, expected {POSE_MODELS[name][1]} "
                f"(the file from {MEDIAPIPE_REQUIREMENT})"
            )
    return out


def _manifest_ok(cache) -> bool:
    paths = pose_model_paths(cache)
    manifest = model_dir(cache) / "manifest.json"
    if not manifest.exists() or not all(p.exists() for p in paths.values()):
        return False
    try:
        info = json.loads(manifest.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return info.get("converter_version") == CONVERTER_VERSION and all(
        info.get("models", {}).get(n, {}).get("onnx_sha256") == _sha256(p.read_bytes()) for n, p in paths.items()
    )


def fetch_pose_models(*, source=None, cache=None, force: bool = False, log=None) -> dict[str, Path]:
    """Prepare the BlazePose ONNX files once; return their paths.

    ``source``: a mediapipe wheel or a folder with ``pose_detection.tflite`` and
    ``pose_landmark_full.tflite``; by default the wheel is downloaded with pip.
    """
    from muscleplan.capture.tflite_onnx import convert

    paths = pose_model_paths(cache)
    if not force and _manifest_ok(cache):
        return paths
    folder = model_dir(cache)
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder, prefix=".fetch-") as tmp:
        src = Path(source) if source is not None else download_mediapipe_wheel(Path(tmp), log)
        if not src.exists():
            raise InputError(f"{src}: no such file")
        tflite = _read_tflite(src)
        manifest = {"converter_version": CONVERTER_VERSION, "source": src.name, "models": {}}
        staged = {}
        for name, data in tflite.items():
            if log:
                log(f"converting {name}.tflite to ONNX")
            onnx_bytes = convert(data).SerializeToString()
            staged[name] = Path(tmp) / f"{name}.onnx"
            staged[name].write_bytes(onnx_bytes)
            manifest["models"][name] = {
                "tflite": POSE_MODELS[name][0],
                "tflite_sha256": POSE_MODELS[name][1],
                "onnx_sha256": _sha256(onnx_bytes),
            }
        for name, path in staged.items():
            os.replace(path, paths[name])
        manifest_tmp = Path(tmp) / "manifest.json"
        manifest_tmp.write_text(json.dumps(manifest, indent=2) + "\n")
        os.replace(manifest_tmp, folder / "manifest.json")
    if log:
        log(f"pose models ready in {folder}")
    return paths


SAMPLE_VIDEO_REQUIREMENT = "sports2d==0.8.34"
SAMPLE_VIDEO_MEMBER = "Sports2D/Demo/demo.mp4"
SAMPLE_VIDEO_SHA256 = "d9a66417185647b112304b57093f0c180f37a768e6a14daca75ca541f3b78039"


def sample_video(folder=None) -> Path:
    """Sports2D's demo video (BSD-3; 1768x994, 230 frames, a side-view walker among three
    people), from the ``sports2d==0.8.34`` wheel fetched with ``pip download --no-deps`` into
    ``folder`` (default: the cache's ``samples/``) once; used by the tests and benchmarks."""
    folder = Path(folder) if folder is not None else cache_dir() / "samples"
    video = folder / "demo.mp4"
    if not video.exists():
        folder.mkdir(parents=True, exist_ok=True)
        wheels = sorted(folder.glob("sports2d-0.8.34-*.whl"))
        if not wheels:
            cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", SAMPLE_VIDEO_REQUIREMENT]
            result = subprocess.run([*cmd, "-d", str(folder)], capture_output=True, text=True)
            wheels = sorted(folder.glob("sports2d-0.8.34-*.whl"))
            if result.returncode != 0 or not wheels:
                raise InputError(f"could not download {SAMPLE_VIDEO_REQUIREMENT}: {result.stderr.strip()[-300:]}")
        with zipfile.ZipFile(wheels[0]) as wheel:
            data = wheel.read(SAMPLE_VIDEO_MEMBER)
        tmp = folder / ".demo.mp4.tmp"
        tmp.write_bytes(data)
        os.replace(tmp, video)
    if _sha256(video.read_bytes()) != SAMPLE_VIDEO_SHA256:
        raise InputError(f"{video}: SHA-256 differs from {SAMPLE_VIDEO_REQUIREMENT}'s {SAMPLE_VIDEO_MEMBER}")
    return video


def ensure_pose_models(*, cache=None, log=None) -> dict[str, Path]:
    """The ONNX paths, fetched and converted on first use."""
    return fetch_pose_models(cache=cache, log=log)


def load_blazepose(*, cache=None, threads: int | None = None, log=None):
    """A ready ``capture.pose.BlazePose`` (models prepared on first use)."""
    from muscleplan.capture.pose import BlazePose

    paths = ensure_pose_models(cache=cache, log=log)
    return BlazePose(paths["pose_detection"], paths["pose_landmark_full"], threads=threads)
