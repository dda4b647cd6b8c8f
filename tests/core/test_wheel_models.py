"""The wheel models of core.kinematics against closed forms and the differential drive's odometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from station.core.errors import InvalidValueError
from station.core.kinematics import Drive, Rotate, Translate, WheelModel, dead_reckon, end_pose, square
from station.core.odometry import dead_reckon as differential_dead_reckon
from station.synth.kinematics import drive_wheels, planned_wheel_angles

OMNI = WheelModel(Drive.OMNI3, (60.0, 60.0, 60.0), 150.0)
MECANUM = WheelModel(Drive.MECANUM, (80.0,) * 4, 300.0)
DIFFERENTIAL = WheelModel(Drive.DIFFERENTIAL, (100.0, 100.0), 300.0)


@pytest.mark.parametrize("model", [OMNI, MECANUM])
def test_wheel_angles_and_body_motion_are_inverse(model: WheelModel) -> None:
    twist = np.array([[120.0, -40.0, 0.3], [0.0, 500.0, 0.0], [0.0, 0.0, -2.0]])
    assert model.body_motion(model.wheel_angles(twist)) == pytest.approx(twist, abs=1e-9)


def test_a_differential_drive_cannot_slide_sideways() -> None:
    assert DIFFERENTIAL.body_motion(DIFFERENTIAL.wheel_angles(np.array([100.0, 50.0, 0.2]))) == \
        pytest.approx([100.0, 0.0, 0.2])


def test_the_differential_model_dead_reckons_as_the_robots_odometry() -> None:
    rng = np.random.default_rng(0)
    left, right = np.cumsum(rng.uniform(0, 0.05, 500)), np.cumsum(rng.uniform(0, 0.06, 500))
    model = WheelModel(Drive.DIFFERENTIAL, (99.2, 100.6), 302.0)
    x, y, h = dead_reckon(model, np.column_stack([left, right]))
    expected = differential_dead_reckon(left, right, d_left_mm=99.2, d_right_mm=100.6, separation_mm=302.0)
    assert (x[-1], y[-1], h[-1]) == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("model", [OMNI, MECANUM])
@pytest.mark.parametrize("direction_deg", [0.0, 45.0, 90.0, 200.0])
def test_nominal_wheels_translate_exactly_and_close_a_square(model: WheelModel, direction_deg: float) -> None:
    x, y, h = end_pose([Translate(1000.0, direction_deg)], model, model)
    a = math.radians(direction_deg)
    assert (x, y, h) == pytest.approx((1000 * math.cos(a), 1000 * math.sin(a), 0.0), abs=1e-9)
    closed = end_pose(square(500.0, clockwise=True), model, model)
    assert closed == pytest.approx((0, 0, -2 * math.pi), abs=1e-9)


def test_one_wheel_larger_turns_an_omni_robot_by_the_closed_form() -> None:
    """Forward on a kiwi drive with wheel 1 at the front: wheels 2 and 3 drive, wheel 1 idles. Wheel
    3 (at 240 deg, pushing forward) 1 % larger turns the robot by L * 0.01 * sin(60) / (3 R)."""
    actual = WheelModel(Drive.OMNI3, (60.0, 60.0, 60.6), 150.0)
    _, _, h = end_pose([Translate(1000.0)], OMNI, actual)
    assert h == pytest.approx(1000.0 * 0.01 * math.sin(math.radians(60)) / (3 * 150.0), rel=1e-9)


@pytest.mark.parametrize(("planned", "actual"), [
    (OMNI, WheelModel(Drive.OMNI3, (60.6, 59.4, 60.3), 151.0)),
    (MECANUM, WheelModel(Drive.MECANUM, (80.8, 79.2, 80.4, 79.6), 303.0)),
])
def test_a_drive_ends_where_the_closed_form_says_whatever_the_speed_profile(planned: WheelModel,
                                                                            actual: WheelModel) -> None:
    program = [Translate(800.0, 30.0), Rotate(-135.0), Translate(400.0, 90.0)]
    wheels = planned_wheel_angles(program, planned, speed_mm_s=250.0, accel_mm_s2=400.0, turn_speed_rad_s=1.0,
                                  pause_s=0.3, dt=1e-3)
    track = drive_wheels(wheels, actual, start=(0.0, 0.0, 0.0), t0_s=0.0, dt=1e-3)
    assert (track.x_mm[-1], track.y_mm[-1], track.heading_rad[-1]) == \
        pytest.approx(end_pose(program, planned, actual), abs=1e-6)


def test_a_model_refuses_a_wrong_number_of_wheels() -> None:
    with pytest.raises(InvalidValueError, match="3 wheels"):
        WheelModel(Drive.OMNI3, (60.0, 60.0), 150.0)


def test_a_turn_on_the_spot_rolls_each_wheel_over_the_drives_turn_radius() -> None:
    # The paper's l is half the separation; an omni wheel sits R from the centre; mecanum's L.
    assert WheelModel(Drive.DIFFERENTIAL, (100.0, 100.0), 300.0).turn_radius_mm == 150.0
    assert WheelModel(Drive.OMNI3, (60.0,) * 3, 140.0).turn_radius_mm == pytest.approx(140.0)
    assert WheelModel(Drive.MECANUM, (80.0,) * 4, 310.0).turn_radius_mm == 310.0


def test_body_steps_undo_dead_reckoning() -> None:
    """A robot's odometry turned back into wheel rotations (a bag with /odom but no joints):
    the wheels that dead_reckon integrates into the poses are the ones it was given."""
    from station.core.kinematics import body_steps

    model = WheelModel(Drive.DIFFERENTIAL, (99.4, 100.5), 302.0)
    rng = np.random.default_rng(3)
    wheels = np.cumsum(rng.uniform(0.0, 0.2, (400, 2)), axis=0)   # forward, turning both ways
    x, y, h = dead_reckon(model, wheels)
    again = np.vstack([np.zeros((1, 2)), np.cumsum(model.wheel_angles(body_steps(x, y, h)), axis=0)])
    assert np.abs(again - (wheels - wheels[0])).max() < 1e-9
