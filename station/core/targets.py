"""Definitions of the printed targets: ArUco markers and ChArUco boards, as values.

Reading them from their TOML files is :mod:`station.io.targetfile`'s job, drawing and detecting
them :mod:`station.vision.targets`'. Any marker or board size a lab already owns can be
described. Lengths in millimetres. The dictionaries are OpenCV's predefined ones, named here
with how many markers each holds, so a file can be checked without loading OpenCV (a test holds
this table to OpenCV's).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

# OpenCV's predefined ArUco dictionaries: name -> how many markers it holds.
DICTIONARY_SIZES: dict[str, int] = {
    "DICT_4X4_50": 50, "DICT_4X4_100": 100, "DICT_4X4_250": 250, "DICT_4X4_1000": 1000,
    "DICT_5X5_50": 50, "DICT_5X5_100": 100, "DICT_5X5_250": 250, "DICT_5X5_1000": 1000,
    "DICT_6X6_50": 50, "DICT_6X6_100": 100, "DICT_6X6_250": 250, "DICT_6X6_1000": 1000,
    "DICT_7X7_50": 50, "DICT_7X7_100": 100, "DICT_7X7_250": 250, "DICT_7X7_1000": 1000,
    "DICT_ARUCO_ORIGINAL": 1024,
    "DICT_APRILTAG_16H5": 30, "DICT_APRILTAG_25H9": 35, "DICT_APRILTAG_36H10": 2320,
    "DICT_APRILTAG_36H11": 587, "DICT_ARUCO_MIP_36H12": 250,
}


def dictionary_size(name: str) -> int:
    """How many markers the dictionary ``name`` holds; KeyError when there is no such dictionary."""
    return DICTIONARY_SIZES[name]


class CornerRefinement(enum.Enum):
    """How detected corners are refined (``[detector] corner_refinement``)."""

    CONTOUR = "contour"
    SUBPIX = "subpix"
    APRILTAG = "apriltag"
    NONE = "none"


@dataclass(frozen=True)
class MarkerSet:
    """Square ArUco markers of one dictionary and size; ``quiet_zone_mm`` is white round each."""

    dictionary: str
    size_mm: float
    ids: tuple[int, ...]
    quiet_zone_mm: float = 10.0
    name: str = "markers"


@dataclass(frozen=True)
class PlacedMarker:
    """A marker of a robot target, placed in the robot frame: its centre relative to the axle
    midpoint (forward, left), its "up" edge turned ``yaw_deg`` from forward."""

    id: int
    size_mm: float
    forward_mm: float
    left_mm: float
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class RobotTargetSpec:
    """Several markers printed on one sheet for the robot's top plate, so that their places on
    the robot are the printer's, not a ruler's."""

    dictionary: str
    markers: tuple[PlacedMarker, ...]
    quiet_zone_mm: float = 10.0
    name: str = "robot_target"


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board: ``squares_x`` columns by ``squares_y`` rows of ``square_mm`` squares."""

    squares_x: int
    squares_y: int
    square_mm: float
    marker_mm: float
    dictionary: str
    legacy_pattern: bool = False
    margin_mm: float = 10.0
    name: str = "charuco"

    @property
    def n_markers(self) -> int:
        return (self.squares_x * self.squares_y) // 2

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def size_mm(self) -> tuple[float, float]:
        return self.squares_x * self.square_mm, self.squares_y * self.square_mm

    def corner_points_mm(self) -> NDArray[np.float64]:
        """(n_corners, 3) inner-corner positions in the board frame, indexed by ChArUco id: row by
        row from the board's origin, as OpenCV numbers them (a test holds it to OpenCV's)."""
        cols, rows = self.squares_x - 1, self.squares_y - 1
        j, i = np.divmod(np.arange(cols * rows), cols)
        return np.stack([(i + 1) * self.square_mm, (j + 1) * self.square_mm, np.zeros(i.size)],
                        axis=1).astype(np.float64)
