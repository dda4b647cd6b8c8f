"""What one frame says of the robot: its pose on the floor, or why there is none.

A frame without the target is an expected value (:class:`Miss`), counted, never raised. These
values are pure: tracking (:mod:`station.vision.track`) makes them, the detection cache and the
track files (:mod:`station.io`) store them, the use cases count them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


class Miss(enum.Enum):
    """Why a frame has no observation: an expected value, counted, never raised."""

    NONE = ""
    NOT_FOUND = "marker not found"
    EDGES = "marker edges not located"   # partly occluded, or blurred beyond use
    UNSTEADY = "camera settling"          # its exposure or focus stood out (vision.steadiness)


@dataclass(frozen=True, slots=True)   # one per frame: 54 000 in a 30-minute session
class Observation:
    """One frame. Poses in the floor frame, mm and rad; NaN when the marker was not seen."""

    frame: int
    t_s: float
    x_mm: float
    y_mm: float
    heading_rad: float
    marker_x_mm: float          # the marker centre (not the axle midpoint)
    marker_y_mm: float
    size_ratio: float           # side on the plane z = h over the printed side: > 1 when lifted
    skew: float                 # diagonal ratio - 1: nonzero when the marker is not flat at z = h
    miss: Miss = Miss.NONE
    # The refined corners (4 M, 2) of the target's M markers in its order, NaN for a marker not seen.
    corners_px: NDArray[np.float64] | None = field(default=None, compare=False, repr=False)

    @property
    def seen(self) -> bool:
        return self.miss is Miss.NONE


def seen_quads(corners_px: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """The corners (4, 2) of each marker seen, from an observation's (4 M, 2) with NaN rows."""
    quads = corners_px.reshape(-1, 4, 2)
    return [q for q in quads if not np.isnan(q[0, 0])]


def missing(frame: int, t_s: float, why: Miss) -> Observation:
    """The observation of a frame without the marker: NaN pose, and why."""
    nan = float("nan")
    return Observation(frame, t_s, nan, nan, nan, nan, nan, nan, nan, why)
