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
from muscleplan.capture.kinematics import (
    LUMBAR_SHARE,
    balance_lean,
    check_angles,
    kinematics_from_points,
    leaned_about_ankle,
    plausible_frames,
    trunk_note,
)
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
    """'left' or 'right' from the image keypoints: the side whose keypoints are more visible (the
    near leg of a side view); where the confidences tie within 0.02 (an oblique view sees both
    legs), by geometry: the side whose thigh and shank keep their image length best (coefficient
    of variation over the frames seen). Returns the side and the figures per side."""
    seen = vk.seen[person]
    figures = {}
    for side in ("left", "right"):
        pts = _side_points(vk, person, side)
        conf = float(np.mean([pts[k][1][seen].mean() for k in _SIDE_LANDMARKS if k in pts]))
        spreads = []
        for a, b in (("hip", "knee"), ("knee", "ankle")):
            length = np.linalg.norm(pts[a][0][seen] - pts[b][0][seen], axis=1)
            spreads.append(float(np.nanstd(length) / max(np.nanmean(length), 1e-9)))
        figures[side] = {"length_spread": float(np.mean(spreads)), "confidence": conf}
    left, right = figures["left"], figures["right"]
    if abs(left["confidence"] - right["confidence"]) >= 0.02:
        side = "left" if left["confidence"] > right["confidence"] else "right"
    else:
        side = "left" if left["length_spread"] <= right["length_spread"] else "right"
    return side, figures


def choose_side_3d(vk, person: int) -> tuple[str, dict]:
    """'left' or 'right' from the model's 3D points: the leg with the larger knee flexion range
    (5th to 95th percentile). Monocular depth is compressed, so a leg the model resolves less
    well flexes less (on the OpenCap clip: peak 90 vs 99 deg, 15.2 vs 6.6 deg RMS); the length
    spread of its 3D thigh and shank is reported beside it."""
    from muscleplan.capture import world

    seen = vk.seen[person]
    figures = {}
    for side in ("left", "right"):
        w = vk.world[person][seen]
        names = list(vk.names)
        knee = np.degrees(
            world._hinge(w[:, names.index(f"{side}_hip")], w[:, names.index(f"{side}_knee")],
                         w[:, names.index(f"{side}_ankle")])
        )  # fmt: skip
        figures[side] = {
            "knee_range_deg": float(np.nanpercentile(knee, 95) - np.nanpercentile(knee, 5)),
            "length_spread": world.segment_length_spread(w, names, side),
        }
    side = max(figures, key=lambda s: figures[s]["knee_range_deg"])
    return side, figures


def _stretches(frames: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive frame indices as (first, last)."""
    if frames.size == 0:
        return []
    split = np.flatnonzero(np.diff(frames) > 1)
    firsts = np.r_[frames[0], frames[split + 1]]
    lasts = np.r_[frames[split], frames[-1]]
    return [(int(a), int(b)) for a, b in zip(firsts, lasts)]


LENGTH_JUMP = 0.3
"""A frame whose thigh, shank or trunk image length differs from the clip's median by more than
this fraction is not in good view (a limb mistaken for another, a misplaced keypoint)."""


def _length_jumps(points: dict) -> np.ndarray:
    """(T,) frames where a segment's length jumps (``LENGTH_JUMP``)."""
    bad = np.zeros(len(points["ankle"]), bool)
    for a, b in (("ankle", "knee"), ("knee", "hip"), ("hip", "shoulder")):
        length = np.linalg.norm(points[b] - points[a], axis=1)
        if not np.isfinite(length).any():
            continue
        median = np.nanmedian(length)
        with np.errstate(invalid="ignore"):
            bad |= np.abs(length - median) > LENGTH_JUMP * median
    return bad


def _runs(valid: np.ndarray, max_gap: int, breaks=()) -> list[tuple[int, int]]:
    """[start, stop) of every run of frames whose invalid gaps are all <= max_gap and that
    crosses none of ``breaks`` (frames that start a new shot)."""
    valid = np.asarray(valid, bool).copy()
    good = np.flatnonzero(valid)
    if good.size == 0:
        return []
    cut_after = np.zeros(len(valid), bool)  # a break between good[i] and good[i + 1]
    for frame in breaks:
        i = np.searchsorted(good, frame)
        if 0 < i < len(good):
            cut_after[i - 1] = True
    breaks = np.flatnonzero((np.diff(good) > max_gap + 1) | cut_after[: len(good) - 1])
    starts = np.concatenate([[good[0]], good[breaks + 1]])
    stops = np.concatenate([good[breaks], [good[-1]]]) + 1
    return [(int(a), int(b)) for a, b in zip(starts, stops)]


def _best_stretch(stretches, frontal) -> tuple[int, int]:
    """The longest stretch not filmed from the front (``frontal(start, stop)``), else the longest."""
    if not stretches:
        return 0, 0
    ordered = sorted(stretches, key=lambda ab: ab[0] - ab[1])  # longest first
    for start, stop in ordered:
        if not frontal(start, stop):
            return start, stop
    return ordered[0]


SIDE_VIEW_DEG = 15.0
"""A clip filmed within this of the side (median view angle) keeps the 2D method."""
FRONTAL_DEG = 70.0
"""A clip filmed within 20 deg of the front (median view angle above this) cannot give sagittal
angles: ``run`` stops (exit 2) unless forced."""
SIDE_VIEW_LEAN_SIGMA_DEG = 4.0
"""[deg] How well the 2D method knows the whole body's lean about the ankle: the image's vertical
is the camera's, and a phone held by hand is rolled or pitched by a few degrees. (The 3D method's
is ``capture.world.TILT_SIGMA_DEG``.) Used to weigh the balance prior
(``capture.kinematics.balance_lean``)."""


def _frontal_problem(what: str) -> str:
    return (
        f"filmed from the front ({what}): sagittal angles cannot be measured. Film from the side, or at "
        "most about 60 deg off the side, with the whole body in view"
    )


def _view_angles(vk, person: int) -> np.ndarray | None:
    """Per frame of the subject in view: the view angle [deg] from the model's 3D points, or None."""
    if vk.world is None:
        return None
    from muscleplan.capture import world

    seen = vk.seen[person]
    w = vk.world[person][seen]
    trunk = [list(vk.names).index(n) for n in ("left_hip", "right_hip", "left_shoulder", "right_shoulder")]
    if len(w) < 8 or not np.isfinite(w[:, trunk]).all():
        return None
    m, _ = world.body_axes(w, vk.names, vk.fps)
    return world.view_angles(m)


def kinematics_from_keypoints(
    vk,
    *,
    height_m: float | None = None,
    metres_per_pixel: float | None = None,
    side: str = "auto",
    min_confidence: float = 0.5,
    cutoff_hz: float | None = 6.0,
    max_gap_s: float = 0.25,
    method: str = "auto",
    lumbar_share: float = LUMBAR_SHARE,
    balance: bool = True,
) -> tuple[Kinematics, VideoFrame]:
    """Kinematics of the subject of ``vk`` (``capture.pose.VideoKeypoints``), and the mapping
    back onto the video.

    Frames whose angles leave their anatomical bands (``capture.kinematics.PLAUSIBLE_DEG``: a
    keypoint model that lost the leg, a view that swapped) split the clip like frames out of
    view: the longest stretch in good view is used, and the quality block gives the times of the
    implausible frames (``implausible_s``); a clip with no plausible stretch long enough is an
    ``InputError`` naming joint, time and value.

    ``method``: '2d' (the image keypoints: a side view), '3d' (the model's 3D points in the
    subject's own sagittal plane, ``capture.world``), or 'auto': 3D when the model gives 3D
    points and the median view angle is more than ``SIDE_VIEW_DEG`` from the side. The
    kinematics' ``video`` dict carries ``quality``: view angle, method, side and why, frames used,
    confidence, the scale and where it came from, and how the trunk was split (``trunk``: a
    keypoint model has no lumbar point; ``lumbar_share`` as in ``kinematics_from_points``).
    ``balance``: where the subject is on their feet, lean the body about the ankle towards where
    people hold the COM over the foot (``capture.kinematics.balance_lean``; False: as captured)."""
    excluded = np.zeros(vk.xy.shape[1], bool)
    last = None
    for _ in range(3):
        try:
            kin, frame, q_bad = _kinematics_from_keypoints(
                vk, excluded, height_m=height_m, metres_per_pixel=metres_per_pixel, side=side,
                min_confidence=min_confidence, cutoff_hz=cutoff_hz, max_gap_s=max_gap_s, method=method,
                lumbar_share=lumbar_share, balance=balance,
            )  # fmt: skip
        except InputError:
            if last is None:
                raise
            break  # too little is left without the implausible frames
        if not q_bad.any():
            return kin, frame
        last = (kin, frame)
        excluded[frame.first_frame + np.flatnonzero(q_bad)] = True
    kin, frame = last
    check_angles(vk.path, kin.time + frame.first_frame / vk.fps, kin.q)  # implausible: say where
    raise AssertionError("unreachable")  # pragma: no cover


def _kinematics_from_keypoints(
    vk,
    excluded,
    *,
    height_m,
    metres_per_pixel,
    side,
    min_confidence,
    cutoff_hz,
    max_gap_s,
    method,
    lumbar_share,
    balance,
) -> tuple[Kinematics, VideoFrame, np.ndarray]:
    """One pass of ``kinematics_from_keypoints`` with the frames ``excluded`` (implausible angles
    found by an earlier pass) out of view; also returns, per frame used, whether its angles are
    implausible."""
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
    views = _view_angles(vk, person)
    view = None if views is None else float(np.median(views))
    quality = {
        "view_angle_deg": None if view is None else round(view, 1),
        "view_angle_range_deg": None if views is None else [round(float(views.min()), 1), round(float(views.max()), 1)],
        "side_view_ratio": round(vk.side_view(person), 3),
    }
    if method not in ("auto", "2d", "3d"):
        raise InputError(f"{origin}: method {method!r}: expected 'auto', '2d' or '3d'")
    if method == "3d" and view is None:
        raise InputError(f"{origin}: method '3d': the keypoint model gives no 3D points")
    use_3d = method == "3d" or (method == "auto" and view is not None and view > SIDE_VIEW_DEG)
    frontal = view > FRONTAL_DEG if view is not None else vk.side_view(person) >= SIDE_VIEW_RATIO
    quality["method"] = (
        "3D world landmarks in the subject's sagittal plane" if use_3d else "2D image keypoints (a side view)"
    )
    quality["plannable"] = not frontal
    if frontal:
        what = f"view angle {view:.0f} deg" if view is not None else f"side-view ratio {vk.side_view(person):.2f}"
        quality["problem"] = _frontal_problem(what)
        notes.append(quality["problem"])
    if side == "auto":
        if use_3d:
            side, figures = choose_side_3d(vk, person)
            why = (
                f"the larger 3D knee flexion range ({figures[side]['knee_range_deg']:.0f} vs "
                f"{figures['left' if side == 'right' else 'right']['knee_range_deg']:.0f} deg): monocular depth is "
                "compressed, so the leg the model resolves worse flexes less"
            )
        else:
            side, figures = choose_side(vk, person)
            other = figures["left" if side == "right" else "right"]
            mine = figures[side]
            if abs(mine["confidence"] - other["confidence"]) >= 0.02:
                why = (
                    f"its keypoints are more visible (confidence {mine['confidence']:.2f} vs {other['confidence']:.2f})"
                )
            else:
                why = (
                    f"confidences tie ({mine['confidence']:.2f} vs {other['confidence']:.2f}): its thigh and shank "
                    f"keep their image length best (spread {mine['length_spread']:.3f} vs {other['length_spread']:.3f})"
                )
        notes.append(f"side: {side}, {why}")
        quality["side"] = {"used": side, "why": why, "per_side": figures}
    elif side not in ("left", "right"):
        raise InputError(f"{origin}: side {side!r}: expected 'auto', 'left' or 'right'")
    else:
        quality["side"] = {"used": side, "why": "given (--side)"}
    raw = _side_points(vk, person, side)
    points = {}
    for landmark, (xy, conf) in raw.items():
        keep = conf >= min_confidence
        points[landmark] = np.where(keep[:, None], xy, np.nan)
    valid = np.all([~np.isnan(points[k]).any(axis=1) for k in _REQUIRED], axis=0)
    if use_3d:
        from muscleplan.capture import world

        names = list(vk.names)
        needed = [names.index(n) for n in world.needed_names(side)]
        valid &= np.isfinite(vk.world[person][:, needed]).all(axis=(1, 2))
        # segment lengths in 3D: an oblique view foreshortens image lengths without anything wrong
        w = vk.world[person]
        jumps = _length_jumps({k: w[:, names.index(f"{side}_{k}")] for k in ("ankle", "knee", "hip", "shoulder")})
    else:
        jumps = _length_jumps(points)
    valid &= ~jumps
    implausible = excluded & np.all([~np.isnan(points[k]).any(axis=1) for k in _REQUIRED], axis=0)
    valid &= ~excluded
    if implausible.any():
        spans = _stretches(np.flatnonzero(implausible))
        quality["implausible_s"] = [[round(a / vk.fps, 3), round((b + 1) / vk.fps, 3)] for a, b in spans]
        notes.append(
            "angles outside what a body does (e.g. knee under -30 or over 170 deg) at "
            + ", ".join(f"{a / vk.fps:.2f}..{(b + 1) / vk.fps:.2f} s" for a, b in spans)
            + ": those frames are not used"
        )
    if not valid.any():
        raise InputError(
            f"{origin}: the subject's {side} ankle, knee, hip and shoulder are never all seen with confidence "
            f">= {min_confidence}; film from the side with the whole body in view"
        )

    def frontal_stretch(a, b):
        part = dataclasses.replace(vk, xy=vk.xy[:, a:b], world=None if vk.world is None else vk.world[:, a:b])
        angles = _view_angles(part, person)
        return (
            float(np.median(angles)) > FRONTAL_DEG if angles is not None else part.side_view(person) >= SIDE_VIEW_RATIO
        )

    # implausible frames split the clip (a gap of them is not bridged like keypoints missed)
    splits = sorted({*vk.cuts, *(int(f) for f in np.flatnonzero(excluded))})
    start, stop = _best_stretch(_runs(valid, int(round(max_gap_s * vk.fps)), breaks=splits), frontal_stretch)
    if stop - start < max(8, int(0.5 * vk.fps)):
        raise InputError(
            f"{origin}: the subject is seen continuously for only {stop - start} frame(s) "
            f"({(stop - start) / vk.fps:.2f} s); need at least 0.5 s"
        )
    if views is not None and (start, stop) != (0, len(valid)):  # the view of the stretch used
        stretch = _view_angles(dataclasses.replace(vk, world=vk.world[:, start:stop], xy=vk.xy[:, start:stop]), person)
        if stretch is not None:
            view = float(np.median(stretch))
            quality["view_angle_deg"] = round(view, 1)
            quality["view_angle_range_deg"] = [round(float(stretch.min()), 1), round(float(stretch.max()), 1)]
            if quality["plannable"] is False and view <= FRONTAL_DEG:
                quality["plannable"] = True
                notes.remove(quality.pop("problem"))
            elif quality["plannable"] and view > FRONTAL_DEG:
                quality["plannable"] = False
                quality["problem"] = _frontal_problem(f"view angle {view:.0f} deg")
                notes.append(quality["problem"])
    quality["frames"] = {"used": [start, stop - 1], "of": int(len(valid))}
    if vk.cuts:
        quality["scene_cuts_s"] = [round(c / vk.fps, 3) for c in vk.cuts]
        notes.append("scene cuts at " + ", ".join(f"{c / vk.fps:.2f} s" for c in vk.cuts) + ": the clip is split there")
    if jumps.any():
        quality["length_jump_frames"] = int(jumps.sum())
    if (start, stop) != (0, len(valid)):
        dropped = _stretches(np.r_[np.arange(0, start), np.arange(stop, len(valid))])
        spans = ", ".join(f"{a / vk.fps:.2f}..{(b + 1) / vk.fps:.2f} s" for a, b in dropped)
        why = "outside the longest stretch with the subject in good view (keypoints seen, segment lengths steady, "
        why += "angles plausible, " if implausible.any() else ""
        why += "not frontal, no scene cut)" if vk.cuts else "not frontal)"
        notes.append(f"used frames {start}..{stop - 1} of {len(valid)}; not used: {spans} ({why})")
        quality["frames"]["dropped_why"] = why
        quality["frames"]["dropped_s"] = [[round(a / vk.fps, 3), round((b + 1) / vk.fps, 3)] for a, b in dropped]
    for landmark in list(points):
        segment = points[landmark][start:stop]
        usable = ~np.isnan(segment).any(axis=1)
        edge = int(np.argmax(usable)) + int(np.argmax(usable[::-1])) if usable.any() else len(usable)
        if landmark not in _REQUIRED and usable.mean() < 0.8:
            if usable.any():
                notes.append(f"{landmark}: seen in only {usable.mean():.0%} of frames, not used")
            del points[landmark]
        elif landmark not in _REQUIRED and edge:
            # unseen in the stretch's first or last frames, where no gap filling reaches: hold the
            # nearest seen place there (a foot point barely moves), if only for a short while
            if edge > int(round(max_gap_s * vk.fps)):
                notes.append(f"{landmark}: not seen in {edge} frames at the start or end of those used, not used")
                del points[landmark]
                continue
            seen_at = np.flatnonzero(usable)
            held = segment.copy()
            held[: seen_at[0]] = segment[seen_at[0]]
            held[seen_at[-1] + 1 :] = segment[seen_at[-1]]
            points[landmark] = held
        else:
            points[landmark] = segment
    # pixels -> metres for the image (drawing; the 2D method's points): each segment's length
    # where it is longest in the image (most nearly parallel to it), not a foreshortened median
    chain_px = sum(
        float(np.nanpercentile(np.linalg.norm(points[b] - points[a], axis=1), 90))
        for a, b in (("ankle", "knee"), ("knee", "hip"), ("hip", "shoulder"))
    )
    if height_m is not None and not (0.5 <= height_m <= 2.5):
        raise InputError(f"{origin}: subject height {height_m} m is outside 0.5..2.5 m")
    height_used = height_m if height_m is not None else DEFAULT_HEIGHT_M
    if metres_per_pixel is None:
        if height_m is None:
            notes.append(f"subject's height not given: assumed {DEFAULT_HEIGHT_M} m (angles do not depend on it)")
        metres_per_pixel = CHAIN_FRACTION * height_used / chain_px
        quality["scale"] = (
            f"{1000 * metres_per_pixel:.3f} mm/px from a height of {height_used} m "
            f"({'given' if height_m is not None else 'assumed'})"
        )
    elif not (metres_per_pixel > 0):
        raise InputError(f"{origin}: metres per pixel {metres_per_pixel} must be positive")
    else:
        quality["scale"] = f"{1000 * metres_per_pixel:.3f} mm/px (given)"
    notes.append(f"scale: {quality['scale']}")
    time = np.arange(start, stop) / vk.fps
    conf = np.mean([raw[k][1][start:stop] for k in _REQUIRED], axis=0)
    quality["keypoint_confidence"] = round(float(conf.mean()), 3)
    if use_3d:
        seen_px = vk.confidence[person][start:stop, :, None] >= min_confidence
        image = np.where(seen_px, vk.xy[person][start:stop], np.nan)
        metric, _ = world.sagittal_points(
            vk.world[person][start:stop], vk.names, side, vk.fps, cutoff_hz=cutoff_hz, image=image
        )
        chain_m = sum(
            float(np.median(np.linalg.norm(metric[b] - metric[a], axis=1)))
            for a, b in (("ankle", "knee"), ("knee", "hip"), ("hip", "shoulder"))
        )
        factor = CHAIN_FRACTION * height_used / chain_m
        metric = {k: v * factor for k, v in metric.items()}
        notes.append(
            f"3D landmarks: view angle {view:.0f} deg from the side (0 side, 90 front); sagittal angles in the "
            "subject's own plane, each segment's tilt also from its image height (the 3D depth is compressed); "
            f"segment lengths scaled x{factor:.3f} to a height of {height_used} m; the ankle held still "
            "(movements in place)"
        )
        quality["expert_height_m"] = {"value": height_used, "from": "given" if height_m is not None else "assumed",
                                      "segments": "3D landmark lengths (not foreshortened)"}  # fmt: skip
        kin = kinematics_from_points(time - time[0], metric, cutoff_hz=None, max_gap_s=max_gap_s, source=origin,
                                     notes=notes, check=False, lumbar_share=lumbar_share)  # fmt: skip
        # drawing: the sagittal figure stands where the subject's ankle is in the image
        facing = 1.0 if np.nanmedian(points.get("toe", points["ankle"])[:, 0] - points["ankle"][:, 0]) >= 0 else -1.0
        feet = [points[k][:, 1] for k in ("heel", "toe") if k in points] or [points["ankle"][:, 1]]
        floor_px = float(np.nanmax(np.concatenate(feet)))
        ankle_px = float(np.nanmedian(points["ankle"][:, 0]))
        mapping_origin = (facing * ankle_px * metres_per_pixel, -floor_px * metres_per_pixel)
        kin_facing = facing
    else:
        flip = np.array([metres_per_pixel, -metres_per_pixel])
        metric = {k: v * flip for k, v in points.items()}
        quality["expert_height_m"] = {"value": height_used, "from": "given" if height_m is not None else "assumed",
                                      "segments": "2D image lengths where each segment is longest"}  # fmt: skip
        kin = kinematics_from_points(
            time - time[0],
            metric,
            cutoff_hz=cutoff_hz,
            max_gap_s=max_gap_s,
            source=origin,
            notes=notes,
            check=False,
            lumbar_share=lumbar_share,
        )
        mapping_origin, kin_facing = kin.origin, kin.facing
    if balance:
        travel, sigma = None, SIDE_VIEW_LEAN_SIGMA_DEG
        if use_3d:  # the 3D method holds the ankle still: how far it travels is read off the image
            ankle_x = points["ankle"][:, 0]  # the frames used
            travel, sigma = float(np.nanmax(ankle_x) - np.nanmin(ankle_x)) * metres_per_pixel, world.TILT_SIGMA_DEG
        lean, leaned = balance_lean(kin, sigma, travel_m=travel)
        if leaned is not None:
            quality["balance_lean"] = leaned
            note = f"{_balance_line(leaned)}: {leaned['why']}; none where it sits"
            kin = dataclasses.replace(leaned_about_ankle(kin, lean), notes=(*kin.notes, note))
    kin = dataclasses.replace(kin, confidence=np.minimum(kin.confidence, conf))
    quality["trunk"] = trunk_note(lumbar_share)
    frame = VideoFrame(
        str(Path(origin).resolve()), vk.fps, vk.size, start, metres_per_pixel, kin_facing, mapping_origin
    )
    kin = dataclasses.replace(kin, video={**frame.to_dict(), "quality": quality})
    return kin, frame, ~plausible_frames(kin.q)


def read_video(
    path,
    *,
    height_m: float | None = None,
    metres_per_pixel: float | None = None,
    side: str = "auto",
    cutoff_hz: float | None = 6.0,
    method: str = "auto",
    lumbar_share: float = LUMBAR_SHARE,
    balance: bool = True,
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
        vk,
        height_m=height_m,
        metres_per_pixel=metres_per_pixel,
        side=side,
        cutoff_hz=cutoff_hz,
        method=method,
        lumbar_share=lumbar_share,
        balance=balance,
    )
    notes = (f"video: {vk.frames} frames at {vk.fps:g} fps, a person found in {found:.0%}", *kin.notes)
    kin.video["quality"]["person_found"] = round(found, 3)
    return dataclasses.replace(kin, notes=notes), frame, vk


def _balance_line(lean: dict) -> str:
    """What ``capture.kinematics.balance_lean`` did (its ``info``), in one line."""
    return (
        f"balance lean: COM {100 * lean['com_before_m']:.1f} -> {100 * lean['com_after_m']:.1f} cm in front of "
        f"the ankle (medians), the body leaned {lean['lean_deg']:+.1f} deg about it (at most "
        f"{lean['largest_lean_deg']:+.1f}) over the {lean['on_feet_s']:.1f} s on its feet"
    )


def quality_lines(quality: dict) -> list[str]:
    """The capture quality of a video (the ``quality`` of ``kinematics_from_keypoints``) in a few
    lines, for the terminal and report.html."""
    lines = []
    view = quality.get("view_angle_deg")
    if view is not None:
        low, high = quality.get("view_angle_range_deg") or (view, view)
        lines.append(f"view: {view:.0f} deg from the side ({low:.0f}..{high:.0f}; 0 side, 90 front)")
    else:
        lines.append(f"view: side-view ratio {quality.get('side_view_ratio', float('nan')):.2f} (no 3D points)")
    lines.append(f"angles from: {quality.get('method')}")
    if quality.get("trunk"):
        lines.append(f"trunk: {quality['trunk']}")
    side = quality.get("side") or {}
    lines.append(f"side: {side.get('used')} ({side.get('why')})")
    frames = quality.get("frames") or {}
    if frames:
        first, last = frames["used"]
        why = f"; the rest {frames['dropped_why']}" if "dropped_why" in frames else ""
        lines.append(f"frames: {first}..{last} of {frames['of']} used{why}")
    found = quality.get("person_found")
    lines.append(
        f"keypoint confidence: {quality.get('keypoint_confidence', float('nan')):.2f}"
        + (f"; a person in {found:.0%} of frames" if found is not None else "")
    )
    height = quality.get("expert_height_m") or {}
    if height:
        lines.append(f"expert height: {height['value']} m ({height['from']}); segments from {height['segments']}")
    lines.append(f"scale: {quality.get('scale')}")
    if quality.get("balance_lean"):
        lines.append(f"{_balance_line(quality['balance_lean'])} (people hold it over the mid-foot)")
    if not quality.get("plannable", True):
        lines.append(f"NOT PLANNABLE: {quality.get('problem')}")
    return lines
