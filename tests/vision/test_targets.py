from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from station.cli import EXIT_BAD_INPUT, main
from station.core.targets import DICTIONARY_SIZES, CharucoSpec, MarkerSet, RobotTargetSpec
from station.errors import ConfigError
from station.io.targetfile import load_board, load_target
from station.present.sheets import render_sheets
from station.vision.lens import CharucoFinder
from station.vision.targets import DICTIONARIES, charuco_board, get_dictionary, marker_cells

TARGETS = Path(__file__).resolve().parents[2] / "calibration_targets"


def test_the_dictionary_table_is_opencvs() -> None:
    # Files are checked against the core's table without OpenCV; it must be OpenCV's exactly.
    assert set(DICTIONARY_SIZES) == set(DICTIONARIES)
    for name, size in DICTIONARY_SIZES.items():
        assert get_dictionary(name).bytesList.shape[0] == size, name


@pytest.mark.parametrize("legacy", [False, True])
def test_board_corners_are_where_opencv_puts_them(legacy: bool) -> None:
    spec = CharucoSpec(5, 7, 40.0, 20.0, "DICT_6X6_250", legacy_pattern=legacy)
    opencv = np.asarray(charuco_board(spec).getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
    np.testing.assert_array_equal(spec.corner_points_mm(), opencv)


def test_bundled_targets_load() -> None:
    kinds = {p.stem: type(load_target(p)) for p in TARGETS.glob("*.toml")}
    assert kinds == {"charuco_a3": CharucoSpec, "robot_marker": MarkerSet, "floor_markers": MarkerSet,
                     "robot_target_pair": RobotTargetSpec}


@pytest.mark.parametrize(("body", "message"), [
    ("squares_x = 7\nsquares_y = 5\nsquare_mm = 40\nmarker_mm = 45\ndictionary = 'DICT_4X4_50'",
     "must be smaller than its square"),
    ("squares_x = 7\nsquares_y = 5\nsquare_mm = 40\nmarker_mm = 30\ndictionary = 'DICT_9X9'",
     "unknown ArUco dictionary 'DICT_9X9'"),
    ("squares_x = 11\nsquares_y = 11\nsquare_mm = 40\nmarker_mm = 30\ndictionary = 'DICT_4X4_50'",
     "has 50 markers; a 11x11 board needs 60"),
    ("squares_x = 2\nsquares_y = 5\nsquare_mm = 40\nmarker_mm = 30\ndictionary = 'DICT_4X4_50'",
     r"\[board.squares_x\] expected at least 3"),
    ("squares_x = 7\nsquares_y = 5\nsquare_mm = -40\nmarker_mm = 30\ndictionary = 'DICT_4X4_50'",
     "expected a positive number"),
])
def test_impossible_boards_are_refused(tmp_path: Path, body: str, message: str) -> None:
    p = tmp_path / "board.toml"
    p.write_text("[board]\n" + body + "\n")
    with pytest.raises(ConfigError, match=message):
        load_board(p)


def test_marker_cells_are_what_the_detector_decodes() -> None:
    cells = marker_cells("DICT_4X4_50", 7)
    img = np.kron(np.where(cells, 255, 0).astype(np.uint8), np.ones((20, 20), np.uint8))
    img = cv2.copyMakeBorder(img, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
    corners, ids, _ = cv2.aruco.ArucoDetector(get_dictionary("DICT_4X4_50")).detectMarkers(img)
    assert ids is not None and ids.ravel().tolist() == [7]
    # Corner 0 is the top-left of the cell grid.
    assert np.allclose(np.asarray(corners[0]).reshape(4, 2)[0], [40, 40], atol=1.0)


def test_sheets_print_at_true_scale(tmp_path: Path) -> None:
    said: list[tuple[int, int]] = []   # a progress display is told each target done
    written = render_sheets(TARGETS, tmp_path, progress=lambda done, total: said.append((done, total)))
    n = len(list(TARGETS.glob("*.toml")))
    assert said == [(k, n) for k in range(1, n + 1)]
    assert {p.suffix for p in written} == {".pdf", ".png"}
    board = load_board(TARGETS / "charuco_a3.toml")
    png = cv2.imread(str(tmp_path / "charuco_a3.png"), cv2.IMREAD_GRAYSCALE)
    assert png.shape == (3507, 4960)  # A3 landscape at 300 dpi: fits on the paper named
    view = CharucoFinder(board).find(png, "sheet")
    assert view is not None and view.ids.size == board.n_corners
    obj = board.corner_points_mm()[view.ids, :2]
    px_per_mm = np.median(np.linalg.norm(np.diff(view.corners_px, axis=0), axis=1)
                          / np.linalg.norm(np.diff(obj, axis=0), axis=1))
    assert px_per_mm == pytest.approx(300 / 25.4, rel=2e-3)
    assert (tmp_path / "robot_marker_id0.pdf").read_bytes().startswith(b"%PDF")


def test_a_robot_target_prints_its_markers_where_the_robot_frame_puts_them(tmp_path: Path) -> None:
    target = tmp_path / "turned.toml"
    target.write_text("""[robot_target]
dictionary = "DICT_4X4_50"
[[robot_target.markers]]
id = 3
size_mm = 80
forward_mm = 120
left_mm = 40
[[robot_target.markers]]
id = 4
size_mm = 60
forward_mm = -130
left_mm = -20
yaw_deg = 90
""")
    (png,) = [p for p in render_sheets(target, tmp_path) if p.suffix == ".png"]
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    corners, ids, _ = cv2.aruco.ArucoDetector(get_dictionary("DICT_4X4_50")).detectMarkers(img)
    assert ids is not None and sorted(ids.ravel().tolist()) == [3, 4]
    found = {int(i): np.asarray(c).reshape(4, 2) / (300 / 25.4)
             for i, c in zip(ids.ravel(), corners, strict=True)}
    # The page's up is the robot's forward, its left the robot's left (image y grows downward).
    offset = found[3].mean(axis=0) - found[4].mean(axis=0)
    assert offset == pytest.approx([-(40 - -20), -(120 - -130)], abs=0.3)
    side = np.linalg.norm(found[3][1] - found[3][0])
    assert side == pytest.approx(80.0, abs=0.3)
    up3 = (found[3][0] + found[3][1]) / 2 - found[3].mean(axis=0)     # marker 3 faces forward: up
    up4 = (found[4][0] + found[4][1]) / 2 - found[4].mean(axis=0)     # marker 4, yaw 90: to the left
    assert up3 / np.linalg.norm(up3) == pytest.approx([0.0, -1.0], abs=0.01)
    assert up4 / np.linalg.norm(up4) == pytest.approx([-1.0, 0.0], abs=0.01)


def test_overlapping_markers_of_a_target_are_refused(tmp_path: Path) -> None:
    p = tmp_path / "overlap.toml"
    p.write_text("[robot_target]\ndictionary = 'DICT_4X4_50'\n"
                 "[[robot_target.markers]]\nid = 0\nsize_mm = 100\nforward_mm = 40\nleft_mm = 0\n"
                 "[[robot_target.markers]]\nid = 1\nsize_mm = 100\nforward_mm = -40\nleft_mm = 0\n")
    with pytest.raises(ConfigError, match="markers 0 and 1 overlap"):
        load_target(p)


def test_a_target_larger_than_any_sheet_names_its_file(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    big = tmp_path / "huge_board.toml"
    big.write_text("[board]\nsquares_x = 11\nsquares_y = 9\nsquare_mm = 120\nmarker_mm = 90\n"
                   "dictionary = 'DICT_4X4_100'\n", encoding="utf-8")
    assert main(["targets", "--defs", str(big), "--out", str(tmp_path / "sheets")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"ERROR: {big}: ") and "larger than A0" in err[0]
