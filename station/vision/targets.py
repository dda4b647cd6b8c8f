"""Definitions of the printed targets: ArUco markers and ChArUco boards.

Values only: reading them from their TOML files is :mod:`station.io.targetfile`'s job. Any
marker or board size a lab already owns can be described. Lengths in millimetres. Bit patterns
come from OpenCV's predefined dictionaries, so what the renderer draws is exactly what the
detector decodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np
from numpy.typing import NDArray

DICTIONARIES: dict[str, int] = {
    name: getattr(cv2.aruco, name)
    for name in dir(cv2.aruco)
    if name.startswith("DICT_") and name.upper() == name
}


def dictionary_size(name: str) -> int:
    """How many markers OpenCV's dictionary ``name`` holds."""
    return int(get_dictionary(name).bytesList.shape[0])


@cache
def get_dictionary(name: str) -> cv2.aruco.Dictionary:
    """OpenCV's predefined ArUco dictionary ``name`` (a ``DICT_*`` name); KeyError when unknown."""
    if name not in DICTIONARIES:
        raise KeyError(name)
    return cv2.aruco.getPredefinedDictionary(DICTIONARIES[name])


@cache
def marker_cells(dictionary: str, marker_id: int) -> NDArray[np.bool_]:
    """The marker's cells including its one-cell black border; True is white.

    Row 0 is the marker's top edge (OpenCV corners 0 -> 1), column 0 its left edge.
    """
    d = get_dictionary(dictionary)
    n = int(d.markerSize) + 2
    img = d.generateImageMarker(marker_id, n, borderBits=1)
    cells = np.asarray(img) > 127
    cells.setflags(write=False)
    return cells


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

    def board(self) -> cv2.aruco.CharucoBoard:
        """OpenCV's board, in millimetres."""
        b = cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_mm, self.marker_mm,
            get_dictionary(self.dictionary),
        )  # fmt: skip
        b.setLegacyPattern(self.legacy_pattern)
        return b

    def corner_points_mm(self) -> NDArray[np.float64]:
        """(n_corners, 3) inner-corner positions in the board frame, indexed by ChArUco id."""
        return np.asarray(self.board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
