"""Target definition files: ArUco marker sets, robot targets and ChArUco boards (see
``calibration_targets/``).

A file holds a ``[board]`` (ChArUco), a ``[markers]`` or a ``[robot_target]`` table; every key
is checked against what OpenCV's dictionaries can decode, and a mistake names the file and the key.
"""

from __future__ import annotations

import sys
from pathlib import Path

from station.core.targets import (
    DICTIONARY_SIZES,
    CharucoSpec,
    MarkerSet,
    PlacedMarker,
    RobotTargetSpec,
    dictionary_size,
)
from station.errors import ConfigError, InputFileError
from station.io.tomlio import Table, load_toml

Target = MarkerSet | CharucoSpec | RobotTargetSpec


def targets_dir() -> Path:
    """The bundled target definitions: the checkout's ``calibration_targets/``, or, installed from
    a wheel, the copy in ``<prefix>/share/station/calibration_targets``."""
    checkout = Path(__file__).resolve().parents[2] / "calibration_targets"
    installed = Path(sys.prefix) / "share" / "station" / "calibration_targets"
    for folder in (checkout, installed):
        if folder.is_dir():
            return folder
    raise InputFileError(installed, f"the bundled target definitions are missing (nor in {checkout}): "
                                    "reinstall station, or name a target file")


def _dictionary_name(t: Table, key: str = "dictionary") -> str:
    name = t.get_str(key)
    if name not in DICTIONARY_SIZES:
        raise t.error(key, f"unknown ArUco dictionary {name!r}; expected one of cv2.aruco's DICT_* names")
    return name


def read_marker_set(t: Table, *, name: str = "markers") -> MarkerSet:
    """A ``[markers]`` table: dictionary, size_mm, ids (each within the dictionary), quiet_zone_mm."""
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


def read_robot_target(t: Table, *, name: str = "robot_target") -> RobotTargetSpec:
    """A ``[robot_target]`` table: dictionary, quiet_zone_mm, and ``[[robot_target.markers]]``
    each with id, size_mm, forward_mm, left_mm, yaw_deg; markers may not overlap."""
    dictionary = _dictionary_name(t)
    quiet = t.get_float("quiet_zone_mm", 10.0, min_value=0.0)
    limit = dictionary_size(dictionary)
    markers = []
    for m in t.tables("markers", required=True):
        marker_id = m.get_int("id", min_value=0)
        if marker_id >= limit:
            raise m.error("id", f"{marker_id} is outside {dictionary} (0..{limit - 1})")
        size = m.get_float("size_mm", positive=True)
        markers.append(PlacedMarker(marker_id, size, m.get_float("forward_mm"), m.get_float("left_mm"),
                                    m.get_float("yaw_deg", 0.0)))
        m.finish()
    ids = [m.id for m in markers]
    if len(set(ids)) != len(ids):
        raise t.error("markers", f"ids repeat: {sorted(ids)}")
    for i, a in enumerate(markers):
        for b in markers[i + 1:]:
            # Circles round each marker and its quiet zone: apart enough whatever their yaw.
            reach = (a.size_mm + b.size_mm) / 2 ** 0.5 / 2 + quiet
            if ((a.forward_mm - b.forward_mm) ** 2 + (a.left_mm - b.left_mm) ** 2) ** 0.5 < reach:
                raise t.error("markers", f"markers {a.id} and {b.id} overlap (with their quiet zones)")
    t.finish()
    return RobotTargetSpec(dictionary, tuple(markers), quiet, name)


def read_charuco(t: Table, *, name: str = "charuco") -> CharucoSpec:
    """A ``[board]`` table: squares, square_mm, marker_mm, dictionary; checked to be decodable."""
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


def load_target(path: Path) -> Target:
    """Read a target definition file: a ``[board]`` (ChArUco), ``[markers]`` or ``[robot_target]``."""
    root = Table(load_toml(path), path)
    name = path.stem
    if "board" in root:
        board = root.table("board")
        kind = board.get_str("kind", "charuco", choices=("charuco",))
        del kind
        spec: Target = read_charuco(board, name=name)
    elif "markers" in root:
        spec = read_marker_set(root.table("markers"), name=name)
    elif "robot_target" in root:
        spec = read_robot_target(root.table("robot_target"), name=name)
    else:
        raise ConfigError(path, "expected a [board], a [markers] or a [robot_target] table")
    root.finish()
    return spec


def load_board(path: Path) -> CharucoSpec:
    """A ChArUco board definition file; ConfigError when it holds markers or is malformed."""
    spec = load_target(path)
    if not isinstance(spec, CharucoSpec):
        found = "[markers]" if isinstance(spec, MarkerSet) else "[robot_target]"
        raise ConfigError(path, f"expected a ChArUco [board] definition, found {found}")
    return spec
