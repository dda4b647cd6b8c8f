from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from station.core.marker import marker_corners_xy
from station.core.measure import RunKind
from station.core.targets import CornerRefinement
from station.errors import ConfigError, InputFileError
from station.io.config import load_config, save_config, snapshot
from station.synth.scene import load_scene

GOOD = """
camera_file = "camera.toml"
set = "before"

[robot_marker]
id = 0
size_mm = 100
height_mm = 225

[floor]
markers = [
  { id = 10, x_mm = 0, y_mm = 0 },
  { id = 11, corners_mm = [[500, 0], [500, -150], [350, -150], [350, 0]] },
]

[robot]
wheel_diameter_left_mm = 100
wheel_diameter_right_mm = 100
wheel_separation_mm = 300

[detector]
corner_refinement = "subpix"
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "station.toml"
    p.write_text(text)
    return p


def test_good_config_loads_with_defaults(tmp_path: Path) -> None:
    cfg = load_config(_write(tmp_path, GOOD))
    assert cfg.protocol.kind is RunKind.STRAIGHT and cfg.protocol.length_mm == 1500.0
    assert cfg.detector.corner_refinement is CornerRefinement.SUBPIX
    assert cfg.camera_path == tmp_path.resolve() / "camera.toml"
    assert cfg.set == "before"
    snap = snapshot(cfg)
    assert snap["robot_marker"]["height_mm"] == 225.0 and "path" not in snap


def test_typed_survey_points_may_stand_in_for_floor_markers(tmp_path: Path) -> None:
    markers = GOOD[GOOD.index("markers = ["): GOOD.index("]\n\n[robot]") + 2]
    corners = [(0, 0, 10, 20), (1000, 0, 900, 25), (1000, 800, 905, 600), (0, 800, 12, 610)]
    points = "points = [\n" + "".join(f"  {{ x_mm = {x}, y_mm = {y}, u_px = {u}, v_px = {v} }},\n"
                                      for x, y, u, v in corners) + "]\n"
    cfg = load_config(_write(tmp_path, GOOD.replace(markers, points)))
    world, pixels = cfg.floor_points()
    assert cfg.floor.markers == () and world.shape == (4, 3) and pixels[2].tolist() == [905.0, 600.0]
    three = points.replace("  { x_mm = 0, y_mm = 800, u_px = 12, v_px = 610 },\n", "")
    with pytest.raises(ConfigError, match=r"no markers and 3 points: survey at least two floor markers"):
        load_config(_write(tmp_path, GOOD.replace(markers, three)))


TWO = GOOD.replace("height_mm = 225\n", """height_mm = 225
forward_mm = 150

[[robot_marker.others]]
id = 1
forward_mm = -150
yaw_deg = 90
""", 1)


def test_a_target_of_two_markers_loads_and_round_trips(tmp_path: Path) -> None:
    cfg = load_config(_write(tmp_path, TWO))
    _, second = cfg.robot_marker.markers
    assert (second.id, second.forward_mm, second.yaw_deg, second.size_mm, second.height_mm) == \
        (1, -150.0, 90.0, 100.0, 225.0)
    save_config(cfg, tmp_path / "again.toml")
    assert load_config(tmp_path / "again.toml").robot_marker == cfg.robot_marker
    # A one-marker config writes no empty list of others.
    save_config(load_config(_write(tmp_path, GOOD)), tmp_path / "one.toml")
    assert "others" not in (tmp_path / "one.toml").read_text()


@pytest.mark.parametrize(("change", "message"), [
    (("id = 1\n", "id = 0\n"), r"the target's marker ids repeat: \[0, 0\]"),
    (("id = 1\n", "id = 11\n"), r"\[robot_marker\] id 11 is a floor marker's id too"),
    (("id = 1\n", "id = 60\n"), r"\[robot_marker.others\] entry 1: id 60 is not in DICT_4X4_50"),
    (("yaw_deg = 90\n", "yaw_deg = 90\nsize_mm = -80\n"), r"entry 1: size_mm must be positive"),
    (("yaw_deg = 90\n", "yaw_deg = 90\nheigth_mm = 80\n"), r"unknown key\(s\): robot_marker.others"),
])
def test_a_bad_target_names_the_marker(tmp_path: Path, change: tuple[str, str], message: str) -> None:
    path = _write(tmp_path, TWO.replace(*change, 1))
    with pytest.raises(ConfigError, match=message) as info:
        load_config(path)
    assert str(path) in str(info.value)


FLEET = GOOD.replace("wheel_separation_mm = 300\n", """wheel_separation_mm = 300
name = "alpha"

[[robots]]
name = "beta"
[robots.robot_marker]
id = 3
size_mm = 80
height_mm = 150
[robots.robot]
wheel_diameter_left_mm = 60
wheel_diameter_right_mm = 60
wheel_separation_mm = 200

[encoders]
unit = "deg"
""", 1)


def test_an_arena_of_two_robots_gives_each_its_config_and_set(tmp_path: Path) -> None:
    cfg = load_config(_write(tmp_path, FLEET))
    alpha, beta = cfg.fleet()
    assert (alpha.name, beta.name) == ("alpha", "beta")
    assert (beta.cfg.robot_marker.id, beta.cfg.robot_marker.size_mm, beta.cfg.robot.wheel_separation_mm) == \
        (3, 80.0, 200.0)
    assert alpha.cfg.robot_marker.id == 0 and not alpha.cfg.robots and not beta.cfg.robots
    assert (alpha.set_in("before"), beta.set_in("before")) == ("before-alpha", "before-beta")
    assert beta.cfg.encoders is not None
    assert beta.cfg.encoders.log_for(Path("run.mp4")) == Path("run.beta.encoders.csv")
    # In an after set each robot says what it runs with; the top-level table is the first robot's.
    after = load_config(_write(tmp_path, FLEET.replace("[encoders]", """[robots.applied_calibration]
from_set = "before-beta"
date = "2026-12-15"
method = "seed"
c_left = 1.01
c_right = 0.99

[encoders]""")))
    first, second = after.fleet()
    assert first.cfg.applied_calibration is None
    assert second.cfg.applied_calibration is not None and second.cfg.applied_calibration.c_left == 1.01
    # One robot alone keeps the session's set, named or not.
    (alone,) = load_config(_write(tmp_path, GOOD)).fleet()
    assert alone.set_in("before") == "before"


@pytest.mark.parametrize(("change", "message"), [
    (('name = "alpha"\n', ""), r"\[robot.name\] is needed when \[\[robots\]\] names more robots"),
    (('name = "beta"', 'name = "alpha"'), r"\[\[robots\]\] names repeat: \['alpha', 'alpha'\]"),
    (("id = 3\n", "id = 0\n"), r"\[robots\] entry 1 \(beta\) \[robot_marker\] id 0 is robot alpha's id too"),
    (("id = 3\n", "id = 11\n"), r"id 11 is a floor marker's id too"),
    (("wheel_separation_mm = 200", "wheel_separation_mm = 0"),
     r"\[robots\] entry 1 \(beta\) \[robot.wheel_separation_mm\] must be positive"),
])
def test_a_bad_arena_names_the_robot(tmp_path: Path, change: tuple[str, str], message: str) -> None:
    path = _write(tmp_path, FLEET.replace(*change, 1))
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_a_marker_lying_on_the_floor_has_height_zero(tmp_path: Path) -> None:
    assert load_config(_write(tmp_path, GOOD.replace("height_mm = 225", "height_mm = 0", 1))) \
        .robot_marker.height_mm == 0.0


@pytest.mark.parametrize(("change", "message"), [
    (("height_mm = 225", "heigth_mm = 225"), r"unknown key\(s\): robot_marker.heigth_mm"),
    (("size_mm = 100\n", ""), r"missing required field \[robot_marker.size_mm\]"),
    (('"subpix"', '"best"'), r"\[detector.corner_refinement\] expected one of contour, subpix"),
    (("wheel_separation_mm = 300", 'wheel_separation_mm = "300"'), r"expected a number, got '300'"),
    (("wheel_separation_mm = 300", "wheel_separation_mm = -300"),
     r"\[robot.wheel_separation_mm\] must be positive"),
    (("{ id = 10, x_mm = 0, y_mm = 0 }", "{ id = 10, x_mm = 0 }"),
     "id 10 has no position: give x_mm and y_mm"),
    (("height_mm = 225", "height_mm = 225\nheight_sigma_mm = 0"), r"\[robot_marker.height_sigma_mm\] = 0"),
    (("[floor]\n", "[floor]\nflatness_mm = -1\n"), r"\[floor.flatness_mm\] = -1: how far the floor departs"),
    (("[floor]\n", "[floor]\nslope_mm_per_m = nan\n"), r"\[floor.slope_mm_per_m\] expected a finite number"),
    (("[floor]\n", "[floor]\nheights = [{ x_mm = 0, y_mm = 0, z_mm = 1 }, { x_mm = 9, y_mm = 0, z_mm = 1 }]"
                    "\n"),
     r"\[\[floor.heights\]\]: 2 floor height\(s\): a floor surface needs three or more"),
    (("id = 11,", "id = 10,"), r"ids repeat"),
    (("id = 0\n", "id = 10\n"), "id 10 is a floor marker's id too"),
    (("size_mm = 100\n", "size_mm = 100\nsize_sigma_mm = 0\n"),
     r"\[robot_marker.size_sigma_mm\] = 0: how well"),
    (("height_mm = 225", "height_mm = -5"), r"\[robot_marker.height_mm\] = -5: .* zero or more"),
    (("[detector]", '[encoders]\nsource = "bag"\njoints = ["left_wheel_joint"]\n\n[detector]'),
     r"\[encoders.joints\] = \['left_wheel_joint'\]: the 2 wheels' joint names"),
    (("[detector]", '[encoders]\nsource = "bag"\njoints = ["a", "a"]\n\n[detector]'),
     r"\[encoders.joints\] = \['a', 'a'\]: .* each once"),
    (("[detector]", '[encoders]\nsource = "bag"\ntopic = "joint_states"\n\n[detector]'),
     r"\[encoders.topic\] = 'joint_states': a ROS topic name"),
    (("[detector]", '[encoders]\nsource = "rosbag"\n\n[detector]'),
     r"\[encoders.source\] expected one of csv, bag"),
])
def test_bad_config_names_the_file_and_key(tmp_path: Path, change: tuple[str, str], message: str) -> None:
    path = _write(tmp_path, GOOD.replace(*change, 1))
    with pytest.raises(ConfigError, match=message) as info:
        load_config(path)
    assert str(path) in str(info.value)


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="file not found"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(_write(tmp_path, "camera_file = \n"))


def test_marker_corners_follow_opencv_order_with_up_toward_yaw() -> None:
    c = marker_corners_xy(0.0, 0.0, np.pi / 2, 100.0)
    up = (c[0] + c[1]) / 2 - (c[3] + c[2]) / 2
    assert np.allclose(up / np.linalg.norm(up), [0.0, 1.0])
    # Seen from above, 0 -> 1 -> 2 -> 3 runs clockwise (OpenCV's order in the image).
    area = 0.5 * sum(c[i, 0] * c[(i + 1) % 4, 1] - c[(i + 1) % 4, 0] * c[i, 1] for i in range(4))
    assert area < 0


def test_scene_file_errors_name_the_key(tmp_path: Path) -> None:
    p = tmp_path / "scene.toml"
    p.write_text("[robot]\nwheel_diameter_left_mm = 99\nwheels = 2\n")
    with pytest.raises(ConfigError, match=r"unknown key\(s\): robot.wheels"):
        load_scene(p)
    p.write_text("[camera]\nwidth_px = 641\n")
    with pytest.raises(ConfigError, match="must be even"):
        load_scene(p)


OMNI_ROBOT = """[robot]
kinematics = "omni3"
wheel_diameters_mm = [60, 60, 60]
wheel_distance_mm = 150
"""


def test_an_omni_robot_loads_with_its_wheel_model(tmp_path: Path) -> None:
    head = GOOD[:GOOD.index("[robot]")]
    text = head + OMNI_ROBOT + "\n[protocol]\nkind = \"translation\"\nlength_mm = 800\n"
    cfg = load_config(_write(tmp_path, text))
    model = cfg.robot.model()
    assert model.drive.value == "omni3" and model.diameters_mm == (60.0, 60.0, 60.0)
    assert model.size_mm == 150.0
    assert cfg.robot.span_mm == 300.0 and cfg.protocol.directions_deg == (0.0, 90.0, 180.0, 270.0)
    mecanum = head + ("[robot]\nkinematics = \"mecanum\"\nwheel_diameters_mm = [80, 80, 80, 80]\n"
                      "half_length_mm = 160\nhalf_width_mm = 140\n")
    assert load_config(_write(tmp_path, mecanum)).robot.model().size_mm == 300.0


@pytest.mark.parametrize(("robot", "message"), [
    (OMNI_ROBOT.replace("wheel_distance_mm = 150\n", ""), r"\[robot.wheel_distance_mm\] must be positive"),
    (OMNI_ROBOT.replace("[60, 60, 60]", "[60, 60]"), r"needs 3 positive diameters"),
    (OMNI_ROBOT + "wheel_separation_mm = 300\n",
     r"\[robot.wheel_separation_mm\] is for a differential robot"),
    ("[robot]\nkinematics = \"mecanum\"\nwheel_diameters_mm = [80, 80, 80, 80]\nhalf_length_mm = 160\n",
     r"half_width_mm\] must be positive"),
    ("[robot]\nwheel_diameter_left_mm = 100\nwheel_diameter_right_mm = 100\nwheel_separation_mm = 300\n"
     "[protocol]\nkind = \"translation\"\n", r"is for an omni or mecanum robot"),
])
def test_a_robot_missing_what_its_kinematics_needs_is_named(tmp_path: Path, robot: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config(_write(tmp_path, GOOD[:GOOD.index("[robot]")] + robot))


def test_reading_a_config_loads_no_opencv() -> None:
    # The files a lab types are checked at the boundary without loading the image stack.
    code = ("import sys, station.io.config, station.io.camerafile, station.io.targetfile\n"
            "print(sorted(m for m in sys.modules if m == 'cv2' or m.startswith('station.vision')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_config_written_as_typed_keeps_only_what_differs_and_reads_back_the_same(tmp_path: Path) -> None:
    cfg = load_config(Path(__file__).resolve().parents[2] / "sample_videos" / "before" / "station.toml")
    out = tmp_path / "station.toml"
    save_config(cfg, out, defaults=False)
    text = out.read_text(encoding="utf-8")
    assert "[analysis]" not in text and "window_s" not in text   # every key there holds its default
    again = load_config(out)
    assert snapshot(again) == snapshot(cfg)


@pytest.mark.parametrize(("change", "message"), [
    (("[detector]", "[analysis]\nmax_drive_speed_mm_s = 0\n\n[detector]"),
     r"\[analysis\] max_drive_speed_mm_s must be positive, got 0"),
    (("[detector]", "[analysis]\nwindow_s = nan\n\n[detector]"),
     r"\[analysis.window_s\] expected a finite number, got nan"),
    (("[detector]", "[analysis]\nsettle_s = -0.1\n\n[detector]"), r"settle_s must be zero or more"),
    (("{ id = 10, x_mm = 0", "{ id = 77, x_mm = 0"),
     r"\[floor.markers\] id 77 is not in DICT_4X4_50 \(ids 0 to 49\)"),
    (("height_mm = 225\n", "height_mm = 225\nquiet_zone_mm = -2\n"), r"\[robot_marker.quiet_zone_mm\] = -2"),
])
def test_a_value_that_cannot_be_right_is_refused_by_key(tmp_path: Path, change: tuple[str, str],
                                                         message: str) -> None:
    path = _write(tmp_path, GOOD.replace(*change, 1))
    with pytest.raises(ConfigError, match=message) as info:
        load_config(path)
    assert str(path) in str(info.value)


TAPED = """
[floor]
origin = 10
x_toward = 12
left = 11
distance_sigma_mm = 0.5
markers = [{ id = 11, yaw_deg = 15 }]
distances = [
"""


def _taped_config(tmp_path: Path, change: tuple[str, str] = ("", "")) -> Path:
    import itertools
    import math

    at = {10: (-500.0, 650.0), 11: (760.0, 700.0), 12: (2000.0, 640.0), 13: (-480.0, -620.0),
          14: (760.0, -700.0)}
    lines = "".join(f"  {{ a = {a}, b = {b}, mm = {math.dist(at[a], at[b]):.1f} }},\n"
                    for a, b in itertools.combinations(sorted(at), 2))
    floor = TAPED + lines + "]\n"
    text = GOOD[:GOOD.index("[floor]")] + floor + GOOD[GOOD.index("[robot]"):]
    return _write(tmp_path, text.replace(*change, 1) if change[0] else text)


def test_a_floor_surveyed_by_tape_distances_alone_places_its_markers(tmp_path: Path) -> None:
    cfg = load_config(_taped_config(tmp_path))
    at = {m.id: (m.x_mm, m.y_mm) for m in cfg.floor.markers}
    assert sorted(at) == [10, 11, 12, 13, 14]
    assert at[10] == (0.0, 0.0) and at[12][1] == 0.0 and at[12][0] == pytest.approx(2500.0, abs=0.2)
    assert at[11][1] > 0 > at[13][1]                       # +y on the side of "left"
    assert next(m for m in cfg.floor.markers if m.id == 11).yaw_deg == 15.0   # what was typed is kept
    assert 0.1 < cfg.floor.position_sigma_mm < 1.0         # what the tape leaves, not the default
    assert snapshot(cfg)["floor"]["markers"][0]["x_mm"] == 0.0   # the snapshot keeps the placed markers


def test_distances_to_a_wall_are_solved_with_the_markers(tmp_path: Path) -> None:
    # A wall along y = 1000 in the lab's frame, four markers taped to it.
    wall = ("wall = [{ marker = 10, mm = 350.0 }, { marker = 11, mm = 300.0 }, { marker = 13, mm = 1620.0 },"
            " { marker = 14, mm = 1700.0 }]\n")
    sigma = "distance_sigma_mm = 0.5\n"
    cfg = load_config(_taped_config(tmp_path, (sigma, sigma + wall)))
    assert [w.marker for w in cfg.floor.wall] == [10, 11, 13, 14]
    at = {m.id: (m.x_mm, m.y_mm) for m in cfg.floor.markers}
    assert at[12][0] == pytest.approx(2500.0, abs=0.2)
    wrong = wall.replace("mm = 1620.0", "mm = 1650.0")
    with pytest.raises(ConfigError, match=r"\[\[floor.distances\]\] and \[\[floor.wall\]\]: the distance "
                                          r"from marker 13 to the wall = 1650 mm does not fit"):
        load_config(_taped_config(tmp_path, (sigma, sigma + wrong)))


def test_a_wall_without_distances_between_the_markers_is_refused(tmp_path: Path) -> None:
    text = GOOD.replace("[robot]", "[[floor.wall]]\nmarker = 10\nmm = 300.0\n\n[robot]", 1)
    with pytest.raises(ConfigError, match=r"no \[\[floor.distances\]\]"):
        load_config(_write(tmp_path, text))


@pytest.mark.parametrize(("change", "message"), [
    (("x_toward = 12\n", ""), r"needs the frame .* origin .* x_toward"),
    (("  { a = 10, b = 11, mm = 1261.0 },", "  { a = 10, b = 11, mm = 1291.0 },"),
     r"\[\[floor.distances\]\]: the distance 10-11 = 1291 mm does not fit the others: they put those markers "
     r"126\d\.\d mm apart"),
    (("markers = [{ id = 11, yaw_deg = 15 }]", "markers = [{ id = 11, x_mm = 5, y_mm = 3 }]"),
     "coordinates as well as"),
    (("markers = [{ id = 11, yaw_deg = 15 }]", "markers = [{ id = 15 }]"), "15 have no distance"),
])
def test_a_tape_survey_that_cannot_be_right_is_refused_by_key(tmp_path: Path, change: tuple[str, str],
                                                               message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_config(_taped_config(tmp_path, change))
