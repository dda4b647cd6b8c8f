"""Definitions of the printed targets: ArUco markers and ChArUco boards.

A definition is a TOML file (see ``calibration_targets/``); any marker or board size a lab
already owns can be described. Lengths in millimetres. Bit patterns come from OpenCV's
predefined dictionaries, so what the renderer draws is exactly what the detector decodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from station.errors import ConfigError
from station.io.tomlio import Table, load_toml

DICTIONARIES: dict[str, int] = {
    name: getattr(cv2.aruco, name)
    for name in dir(cv2.aruco)
    if name.startswith("DICT_") and name.upper() == name
}


def dictionary_size(name: str) -> int:
    return int(get_dictionary(name).bytesList.shape[0])


@cache
def get_dictionary(name: str) -> cv2.aruco.Dictionary:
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


def _dictionary_name(t: Table, key: str = "dictionary") -> str:
    name = t.get_str(key)
    if name not in DICTIONARIES:
        raise t.error(key, f"unknown ArUco dictionary {name!r}; expected one of cv2.aruco's DICT_* names")
    return name


def read_marker_set(t: Table, *, name: str = "markers") -> MarkerSet:
    dictionary = _dictionary_name(t)
    size = t.get_float("size_mm", positive=True)
    raw_ids = t.raw("ids")
    if not isinstance(raw_ids, list) or not raw_ids or not all(
        isinstance(i, int) and not isinstance(i, bool) for i in raw_ids
    ):
        raise t.error("ids", f"expected a non-empty list of marker ids, got {raw_ids!r}")
    limit = dictionary_size(dictionary)
    bad = [i for i in raw_ids if not 0 <= i < limit]
    if bad:
        raise t.error("ids", f"ids {bad} are outside {dictionary} (0..{limit - 1})")
    if len(set(raw_ids)) != len(raw_ids):
        raise t.error("ids", "ids repeat")
    quiet = t.get_float("quiet_zone_mm", 10.0, min_value=0.0)
    t.finish()
    return MarkerSet(dictionary, size, tuple(raw_ids), quiet, name)


def read_charuco(t: Table, *, name: str = "charuco") -> CharucoSpec:
    sx, sy = t.get_int("squares_x", min_value=3), t.get_int("squares_y", min_value=3)
    square = t.get_float("square_mm", positive=True)
    marker = t.get_float("marker_mm", positive=True)
    if marker >= square:
        raise t.error("marker_mm", f"a marker ({marker} mm) must be smaller than its square ({square} mm)")
    if marker < 0.3 * square:
        raise t.error("marker_mm", f"a {marker} mm marker in a {square} mm square is too small to decode")
    dictionary = _dictionary_name(t)
    spec = CharucoSpec(
        sx, sy, square, marker, dictionary,
        t.get_bool("legacy_pattern", False), t.get_float("margin_mm", 10.0, min_value=0.0), name,
    )  # fmt: skip
    if spec.n_markers > dictionary_size(dictionary):
        raise t.error("dictionary", f"{dictionary} has {dictionary_size(dictionary)} markers; "
                      f"a {sx}x{sy} board needs {spec.n_markers}")
    t.finish()
    return spec


def load_target(path: Path) -> MarkerSet | CharucoSpec:
    """Read a target definition file: a ``[board]`` (ChArUco) or a ``[markers]`` table."""
    root = Table(load_toml(path), path)
    name = path.stem
    if "board" in root:
        board = root.table("board")
        kind = board.get_str("kind", "charuco", choices=("charuco",))
        del kind
        spec: MarkerSet | CharucoSpec = read_charuco(board, name=name)
    elif "markers" in root:
        spec = read_marker_set(root.table("markers"), name=name)
    else:
        raise ConfigError(path, "expected a [board] or a [markers] table")
    root.finish()
    return spec


def load_board(path: Path) -> CharucoSpec:
    spec = load_target(path)
    if not isinstance(spec, CharucoSpec):
        raise ConfigError(path, "expected a ChArUco [board] definition, found [markers]")
    return spec
