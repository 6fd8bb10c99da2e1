"""From a side-view video to the expert's kinematics: keypoints -> sagittal points [m] -> angles.

Steps after pose estimation (``capture.pose``):

1. the subject is the most persistent person (``VideoKeypoints.subject``); other people's
   frames count as missing;
2. one body side is used, the one whose leg and trunk keypoints are more visible over the
   clip (the side nearer the camera in a side view);
3. keypoints with confidence below ``min_confidence`` (default 0.5) are dropped; the clip is
   trimmed to its longest stretch whose gaps are short enough to interpolate (``max_gap_s``);
4. pixels -> metres: y flipped to point up, scale from the subject's declared height (the
   ankle-knee-hip-shoulder chain is 0.779 of standing height: Winter 2009, after Drillis &
   Contini 1966) or a known ``metres_per_pixel``;
5. ``kinematics_from_points`` does the rest (gaps, 6 Hz zero-lag Butterworth, facing
   direction, floor from heels and toes, de Leva 1996 COMs).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from muscleplan.capture.kinematics import kinematics_from_points
from muscleplan.capture.pose import SIDE_VIEW_RATIO
from muscleplan.capture.types import Kinematics
from muscleplan.errors import InputError

# landmark -> BlazePose keypoint name without the side prefix
LANDMARKS = {
    "ankle": "ankle", "knee": "knee", "hip": "hip", "shoulder": "shoulder", "heel": "heel", "toe": "foot_index",
    "ear": "ear",
}  # fmt: skip
_SIDE_LANDMARKS = ("hip", "knee", "ankle", "heel", "toe", "shoulder")
_REQUIRED = ("ankle", "knee", "hip", "shoulder")
CHAIN_FRACTION = 0.779
"""(shoulder height - ankle height) / standing height = 0.818 - 0.039 (Winter DA, Biomechanics
and Motor Control of Human Movement, 4th ed. 2009, Fig. 4.1, after Drillis & Contini 1966)."""
DEFAULT_HEIGHT_M = 1.70


@dataclasses.dataclass(frozen=True)
class VideoFrame:
    """How the kinematics map back onto the video (for drawing over it)."""

    path: str
    fps: float
    size: tuple[int, int]
    first_frame: int
    """video frame of the kinematics' first sample"""
    metres_per_pixel: float
    facing: float
    """+1: x forward is image-right, -1: image-left"""
    origin_m: tuple[float, float]
    """the kinematics' origin in metres of the image (x right, y up from the top-left corner)"""

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "size": list(self.size), "origin_m": list(self.origin_m)}

    @staticmethod
    def from_dict(d: dict) -> VideoFrame:
        fields = {f.name for f in dataclasses.fields(VideoFrame)}
        missing = fields - set(d)
        if missing:
            raise InputError(f"video mapping lacks field(s) {sorted(missing)}")
        return VideoFrame(**{**{k: d[k] for k in fields}, "size": tuple(d["size"]), "origin_m": tuple(d["origin_m"])})

    def to_pixels(self, xy_m: np.ndarray) -> np.ndarray:
        """Points [m] in the kinematics' frame -> image pixels (x right, y down)."""
        xy = np.asarray(xy_m, np.float64)
        px = self.facing * (xy[..., 0] + self.origin_m[0]) / self.metres_per_pixel
        py = -(xy[..., 1] + self.origin_m[1]) / self.metres_per_pixel
        return np.stack([px, py], axis=-1)


def _side_points(vk, person: int, side: str) -> dict:
    index = {n: i for i, n in enumerate(vk.names)}
    points = {}
    for landmark, stem in LANDMARKS.items():
        for name in (f"{side}_{stem}", stem):
            if name in index:
                points[landmark] = (vk.xy[person, :, index[name]], vk.confidence[person, :, index[name]])
                break
    return points


def choose_side(vk, person: int) -> tuple[str, dict]:
    """'left' or 'right': the side whose leg and trunk keypoints are more visible."""
    seen = vk.seen[person]
    scores = {}
    for side in ("left", "right"):
        pts = _side_points(vk, person, side)
        scores[side] = float(np.mean([pts[k][1][seen].mean() for k in _SIDE_LANDMARKS if k in pts]))
    return max(scores, key=scores.get), scores


def _longest_stretch(valid: np.ndarray, max_gap: int) -> tuple[int, int]:
    """[start, stop) of the longest run of frames whose invalid gaps are all <= max_gap."""
    good = np.flatnonzero(valid)
    if good.size == 0:
        return 0, 0
    breaks = np.flatnonzero(np.diff(good) > max_gap + 1)
    starts = np.concatenate([[good[0]], good[breaks + 1]])
    stops = np.concatenate([good[breaks], [good[-1]]]) + 1
    best = int(np.argmax(stops - starts))
    return int(starts[best]), int(stops[best])


def kinematics_from_keypoints(
    vk,
    *,
    height_m: float | None = None,
    metres_per_pixel: float | None = None,
    side: str = "auto",
    min_confidence: float = 0.5,
    cutoff_hz: float | None = 6.0,
    max_gap_s: float = 0.25,
) -> tuple[Kinematics, VideoFrame]:
    """Kinematics of the subject of ``vk`` (``capture.pose.VideoKeypoints``), and the mapping
    back onto the video."""
    origin = vk.path
    notes = []
    person = vk.subject()
    seen = vk.seen
    if len(vk.people) > 1:
        views = ", ".join(
            f"{int(seen[p].sum())} frames, side-view ratio {vk.side_view(p):.2f}" for p in range(len(vk.people))
        )
        notes.append(
            f"{len(vk.people)} people tracked ({views}): the subject is person {person + 1}, "
            "the one filmed from the side for the most frames"
        )
    elif vk.side_view(person) >= SIDE_VIEW_RATIO:
        notes.append(
            f"the subject seems filmed from the front (side-view ratio {vk.side_view(person):.2f}): "
            "sagittal angles will be distorted"
        )
    if side == "auto":
        side, scores = choose_side(vk, person)
        notes.append(f"side: {side} (mean keypoint confidence left {scores['left']:.2f}, right {scores['right']:.2f})")
    elif side not in ("left", "right"):
        raise InputError(f"{origin}: side {side!r}: expected 'auto', 'left' or 'right'")
    raw = _side_points(vk, person, side)
    points = {}
    for landmark, (xy, conf) in raw.items():
        keep = conf >= min_confidence
        points[landmark] = np.where(keep[:, None], xy, np.nan)
    valid = np.all([~np.isnan(points[k]).any(axis=1) for k in _REQUIRED], axis=0)
    if not valid.any():
        raise InputError(
            f"{origin}: the subject's {side} ankle, knee, hip and shoulder are never all seen with confidence "
            f">= {min_confidence}; film from the side with the whole body in view"
        )
    start, stop = _longest_stretch(valid, int(round(max_gap_s * vk.fps)))
    if stop - start < max(8, int(0.5 * vk.fps)):
        raise InputError(
            f"{origin}: the subject is seen continuously for only {stop - start} frame(s) "
            f"({(stop - start) / vk.fps:.2f} s); need at least 0.5 s"
        )
    if (start, stop) != (0, len(valid)):
        notes.append(f"used frames {start}..{stop - 1} of {len(valid)} (the longest stretch with the subject in view)")
    for landmark in list(points):
        segment = points[landmark][start:stop]
        usable = ~np.isnan(segment).any(axis=1)
        if landmark not in _REQUIRED and usable.mean() < 0.8:
            if usable.any():
                notes.append(f"{landmark}: seen in only {usable.mean():.0%} of frames, not used")
            del points[landmark]
        else:
            points[landmark] = segment
    if metres_per_pixel is None:
        chain = sum(
            np.linalg.norm(points[b] - points[a], axis=1)
            for a, b in (("ankle", "knee"), ("knee", "hip"), ("hip", "shoulder"))
        )
        chain_px = float(np.nanmedian(chain))
        if height_m is None:
            height_m = DEFAULT_HEIGHT_M
            notes.append(f"subject's height not given: assumed {DEFAULT_HEIGHT_M} m (angles do not depend on it)")
        if not (0.5 <= height_m <= 2.5):
            raise InputError(f"{origin}: subject height {height_m} m is outside 0.5..2.5 m")
        metres_per_pixel = CHAIN_FRACTION * height_m / chain_px
        notes.append(f"scale: {1000 * metres_per_pixel:.3f} mm/px from a height of {height_m} m")
    elif not (metres_per_pixel > 0):
        raise InputError(f"{origin}: metres per pixel {metres_per_pixel} must be positive")
    flip = np.array([metres_per_pixel, -metres_per_pixel])
    metric = {k: v * flip for k, v in points.items()}
    time = np.arange(start, stop) / vk.fps
    kin = kinematics_from_points(
        time - time[0], metric, cutoff_hz=cutoff_hz, max_gap_s=max_gap_s, source=origin, notes=notes
    )
    conf = np.mean([raw[k][1][start:stop] for k in _REQUIRED], axis=0)
    kin = dataclasses.replace(kin, confidence=np.minimum(kin.confidence, conf))
    frame = VideoFrame(str(Path(origin).resolve()), vk.fps, vk.size, start, metres_per_pixel, kin.facing, kin.origin)
    kin = dataclasses.replace(kin, video=frame.to_dict())
    return kin, frame


def read_video(
    path,
    *,
    height_m: float | None = None,
    metres_per_pixel: float | None = None,
    side: str = "auto",
    cutoff_hz: float | None = 6.0,
    model=None,
    progress=None,
    log=None,
) -> tuple[Kinematics, VideoFrame, object]:
    """Pose estimation on every frame, then ``kinematics_from_keypoints``.

    ``model``: a ``capture.pose.KeypointModel`` (default BlazePose, prepared on first use).
    Returns (kinematics, video mapping, VideoKeypoints).
    """
    from muscleplan.capture.pose import open_video, video_keypoints

    open_video(path)[0].release()  # fail on a bad file before preparing any model
    if model is None:
        from muscleplan.capture.models import load_blazepose

        model = load_blazepose(log=log)
    vk = video_keypoints(path, model, progress=progress)
    found = float(vk.found.mean()) if vk.frames else 0.0
    kin, frame = kinematics_from_keypoints(
        vk, height_m=height_m, metres_per_pixel=metres_per_pixel, side=side, cutoff_hz=cutoff_hz
    )
    notes = (f"video: {vk.frames} frames at {vk.fps:g} fps, a person found in {found:.0%}", *kin.notes)
    return dataclasses.replace(kin, notes=notes), frame, vk
