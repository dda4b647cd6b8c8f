"""Several cameras over one arena: what one camera's analysis says of another's.

Each camera is surveyed from the floor markers it sees, in the one floor frame the lab measured
them in, and tracks the robot on its own clock. Two recordings started by hand do not start
together: the offset between two cameras' clocks is found from the robot's motion where both
saw it (its speed and turn rate, in the floor frame, against time: :mod:`station.core.clocksync`,
as a robot's log is set on the camera's clock), carry-backs included, since both cameras see
the hand's motion alike. With the clocks put together, the rests both cameras saw say how well
the two agree on the floor (:func:`shared_rests`); the floor markers both saw say it of their
surveys (:func:`shared_markers`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from station.app.results import VideoAnalysis
from station.app.selfcal import rests_of
from station.app.steps import track_of
from station.core.camera import wrap_angle
from station.core.clocksync import ClockOffset, Twists, find_offset, track_twists
from station.core.segment import RestPose
from station.io.config import StationConfig
from station.vision.survey import SurveyResult, median_corners


def views_offset(first: VideoAnalysis, other: VideoAnalysis, cfg: StationConfig, *,
                 guess_s: float | None = None, window_s: float | None = None) -> ClockOffset:
    """The offset of ``other``'s clock to ``first``'s (``first``'s time = ``other``'s +
    ``offset_s``), with its sigma. ``guess_s`` with ``window_s``: only offsets that near a typed
    one. Raises :class:`station.core.errors.NotEnoughDataError` when the views do not share
    enough of the robot's motion to tell (overlapping too little, or the robot hardly moving
    where both saw it), :class:`station.core.errors.IllPosedError` when another offset fits
    about as well."""
    return find_offset(_twists(first, cfg), _twists(other, cfg), guess_s=guess_s, window_s=window_s)


def _twists(a: VideoAnalysis, cfg: StationConfig) -> Twists:
    track = track_of(a.observations, a.survey, cfg)
    radius = cfg.robot.model().turn_radius_mm
    return track_twists(track.t_s, track.x_mm, track.y_mm, track.heading_rad, radius)


@dataclass(frozen=True)
class SharedRest:
    """A rest both cameras saw: its time span on the first camera's clock, and how far the
    second camera's pose of it is from the first's (mm, floor frame; rad), with the two poses'
    sigmas (of their means: each rest's frames' scatter)."""

    t_from_s: float
    t_to_s: float
    dx_mm: float
    dy_mm: float
    dheading_rad: float
    sigma_mm: float

    @property
    def apart_mm(self) -> float:
        return math.hypot(self.dx_mm, self.dy_mm)


def shared_rests(first: VideoAnalysis, other: VideoAnalysis, offset_s: float, *,
                 min_overlap_s: float = 0.25) -> list[SharedRest]:
    """The rests of ``first`` and ``other`` that overlap in time by ``min_overlap_s`` at least (a
    few frames of each camera),
    with ``other``'s clock put on ``first``'s (``offset_s``, :func:`views_offset`): where the two
    cameras see the same standing robot, the best evidence of how well they agree."""
    mine = _rests(first, 0.0)
    theirs = _rests(other, offset_s)
    out = []
    for a in mine:
        for b in theirs:
            t0, t1 = max(a.t_from_s, b.t_from_s), min(a.t_to_s, b.t_to_s)
            if t1 - t0 < min_overlap_s:
                continue
            out.append(SharedRest(t0, t1, b.x_mm - a.x_mm, b.y_mm - a.y_mm,
                                  float(wrap_angle(b.heading_rad - a.heading_rad)),
                                  math.hypot(a.sigma_mm, b.sigma_mm)))
    return out


def _rests(a: VideoAnalysis, offset_s: float) -> list[RestPose]:
    """Every rest of a video once, on the first camera's clock."""
    return [replace(r, t_from_s=r.t_from_s + offset_s, t_to_s=r.t_to_s + offset_s)
            for r in rests_of(a.motions)]


@dataclass(frozen=True)
class SharedMarker:
    """A floor marker both cameras saw: how far apart the two cameras' surveys put its detected
    corners on its plane (mm, the mean over its four corners; and the largest), and each
    camera's own residual against the position the lab measured."""

    id: int
    apart_mm: float
    apart_max_mm: float
    first_residual_mm: float
    other_residual_mm: float


def shared_markers(first: SurveyResult, first_floor: Sequence[Mapping[int, NDArray[np.float64]]],
                   other: SurveyResult, other_floor: Sequence[Mapping[int, NDArray[np.float64]]],
                   cfg: StationConfig) -> list[SharedMarker]:
    """The floor markers both cameras saw (``*_floor``: each camera's floor detections, per
    frame), each mapped to the floor by each camera's survey: where the two views overlap, how
    well their surveys agree, marker by marker, independently of the taped positions."""
    corners = cfg.floor_corners_mm()
    a, _, _ = median_corners(first_floor, corners)
    b, _, _ = median_corners(other_floor, corners)
    residual = {s: {m.id: m.residual_mm for m in s.markers} for s in (first, other)}
    out = []
    for mid in sorted(set(a) & set(b)):
        z = float(np.mean(corners[mid][:, 2]))
        d = np.linalg.norm(first.camera.pixels_to_plane(a[mid], z) - other.camera.pixels_to_plane(b[mid], z),
                           axis=1)
        out.append(SharedMarker(mid, float(d.mean()), float(d.max()), residual[first].get(mid, math.nan),
                                residual[other].get(mid, math.nan)))
    return out
