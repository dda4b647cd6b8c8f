"""Robot kinematics with actual wheel geometry that differs from nominal, for any drive the
station knows (differential, omni, mecanum) through core.kinematics's wheel model.

The robot plans every motion with its NOMINAL wheel diameter and separation (that is what
its odometry believes); the floor moves under its ACTUAL wheels. Integration runs at 1 kHz
with the exact arc of each step, so integration error is far below a micrometre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from station.core.kinematics import Step, Translate, WheelModel

Array = NDArray[np.float64]


def trapezoid(distance: float, v_max: float, a_max: float, dt: float) -> Array:
    """Travelled distance at steps of ``dt`` for a trapezoidal (or triangular) speed profile."""
    d = abs(distance)
    if d == 0.0:
        return np.zeros(1)
    t_acc = v_max / a_max
    if a_max * t_acc**2 > d:  # never reaches v_max: triangle
        t_acc = float(np.sqrt(d / a_max))
        v_peak = a_max * t_acc
        t_flat = 0.0
    else:
        v_peak = v_max
        t_flat = (d - a_max * t_acc**2) / v_max
    total = 2 * t_acc + t_flat
    t = np.arange(0.0, total + dt, dt)
    t[-1] = min(t[-1], total)
    s = np.where(
        t < t_acc, 0.5 * a_max * t**2,
        np.where(t < t_acc + t_flat, 0.5 * a_max * t_acc**2 + v_peak * (t - t_acc),
                 d - 0.5 * a_max * np.clip(total - t, 0.0, None) ** 2),
    )  # fmt: skip
    s[-1] = d
    return np.asarray(np.sign(distance) * s)


@dataclass(frozen=True, eq=False)
class WheelTrack:
    """Dense samples of any robot's drive: time, centre pose, every wheel's cumulative angle (m, n)."""

    t_s: Array
    x_mm: Array
    y_mm: Array
    heading_rad: Array  # unwrapped
    wheels_rad: Array


def planned_wheel_angles(program: list[Step], planned: WheelModel, *, speed_mm_s: float, accel_mm_s2: float,
                         turn_speed_rad_s: float, pause_s: float, dt: float) -> Array:
    """Cumulative wheel angles (m, wheels) a controller commands for ``program``, planned on
    ``planned``: each step a trapezoidal profile (a turn's over the arc its wheels roll, at the
    drive's turn radius), every wheel in fixed proportion through it."""
    out = [np.zeros((1, planned.wheels))]
    for i, step in enumerate(program):
        total = planned.wheel_angles(step.twist())
        if isinstance(step, Translate):
            distance, speed = abs(step.length_mm), speed_mm_s
        else:
            distance = abs(np.radians(step.angle_deg)) * planned.turn_radius_mm
            speed = turn_speed_rad_s * planned.turn_radius_mm
        s = trapezoid(distance, speed, accel_mm_s2, dt)
        fraction = s / distance if distance > 0 else s
        out.append(out[-1][-1] + fraction[1:, None] * total)
        if i < len(program) - 1 and pause_s > 0:
            out.append(np.repeat(out[-1][-1:], round(pause_s / dt), axis=0))
    return np.concatenate(out)


def drive_wheels(wheels_rad: Array, actual: WheelModel, *, start: tuple[float, float, float], t0_s: float,
                 dt: float, slip_noise: float = 0.0, rng: np.random.Generator | None = None) -> WheelTrack:
    """Integrate the pose of a robot whose wheels turn by these angles (m, wheels): the actual
    wheels' motion (core.kinematics), each step an exact arc."""
    steps_rad = np.diff(wheels_rad, axis=0)
    if slip_noise > 0.0:
        gen = rng if rng is not None else np.random.default_rng()
        walk = np.cumsum(gen.normal(0.0, slip_noise * np.sqrt(dt), steps_rad.shape), axis=0)
        steps_rad = steps_rad * (1.0 + np.clip(walk, -3 * slip_noise, 3 * slip_noise))
    twist = actual.body_motion(steps_rad)
    heading = start[2] + np.concatenate([[0.0], np.cumsum(twist[:, 2])])
    mid = heading[:-1] + 0.5 * twist[:, 2]
    k = np.sinc(twist[:, 2] / (2.0 * np.pi))   # a constant twist's exact chord
    c, s = np.cos(mid), np.sin(mid)
    x = start[0] + np.concatenate([[0.0], np.cumsum(k * (c * twist[:, 0] - s * twist[:, 1]))])
    y = start[1] + np.concatenate([[0.0], np.cumsum(k * (s * twist[:, 0] + c * twist[:, 1]))])
    t = t0_s + dt * np.arange(heading.size)
    return WheelTrack(t.astype(np.float64), x, y, heading, np.asarray(wheels_rad, dtype=np.float64))
