"""A robot's wheels and how they move it: differential drive, three-wheel omni, four-wheel mecanum.
Pure.

Every drive here is one linear map. Body frame: x forward, y to the left, z up; the body twist
(v_x, v_y, omega) in mm/s and rad/s. Wheel k's rim speed, its radius times its angular rate, is
the k-th row of the wheel matrix A times the twist:

    r_k phi_dot_k = A_k . (v_x, v_y, omega)

- differential (left, right), b the FULL wheel separation: A = [[1, 0, -b/2], [1, 0, b/2]];
- three-wheel omni, wheel k at angle alpha_k round the centre and distance R from it, driving
  along the circle (counter-clockwise tangent): A_k = [-sin alpha_k, cos alpha_k, R]
  (the usual model of a "kiwi" drive, e.g. Palacin et al., Appl. Sci. 2022, 12, 2606);
- four-wheel mecanum with rollers at 45 degrees in the X layout, wheels front-left, front-right,
  rear-left, rear-right, L = half length + half width (the one combination the kinematics
  sees): A = [[1, -1, -L], [1, 1, L], [1, 1, -L], [1, -1, L]].

The inverse (odometry: wheel angles to motion) is A's pseudo-inverse, twist = A+ (r phi_dot): exact
for the square omni matrix; for the differential drive it gives v_y = 0 (it cannot slide), and for
the mecanum's four wheels it is the least-squares motion the standard odometry computes.

The "size" of each drive is the one length its matrix holds: b, R or L. A robot's calibration
corrects each wheel's diameter and that size.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from station.core.errors import InvalidValueError

Array = NDArray[np.float64]


class Drive(enum.Enum):
    """The robot's kinematics (``[robot] kinematics``)."""

    DIFFERENTIAL = "differential"
    OMNI3 = "omni3"
    MECANUM = "mecanum"

    @property
    def holonomic(self) -> bool:
        """Whether it can drive sideways: then a sideways motion is driving, not a carry."""
        return self is not Drive.DIFFERENTIAL

    @property
    def wheel_names(self) -> tuple[str, ...]:
        return {Drive.DIFFERENTIAL: ("left", "right"), Drive.OMNI3: ("wheel 1", "wheel 2", "wheel 3"),
                Drive.MECANUM: ("front-left", "front-right", "rear-left", "rear-right")}[self]

    @property
    def size_name(self) -> str:
        return {Drive.DIFFERENTIAL: "wheel separation", Drive.OMNI3: "wheel distance from the centre",
                Drive.MECANUM: "half length + half width"}[self]


OMNI3_ANGLES_DEG = (0.0, 120.0, 240.0)


@dataclass(frozen=True)
class WheelModel:
    """A robot's wheels: each one's diameter (mm, in ``Drive.wheel_names`` order), the drive's
    size (b, R or L, mm) and, for a three-wheel omni, where each wheel sits round the centre (deg,
    counter-clockwise from forward)."""

    drive: Drive
    diameters_mm: tuple[float, ...]
    size_mm: float
    angles_deg: tuple[float, ...] = OMNI3_ANGLES_DEG

    def __post_init__(self) -> None:
        n = len(self.drive.wheel_names)
        if len(self.diameters_mm) != n:
            raise InvalidValueError(f"a {self.drive.value} robot has {n} wheels; got "
                                    f"{len(self.diameters_mm)} diameters")
        if not all(d > 0 for d in self.diameters_mm) or self.size_mm <= 0:
            raise InvalidValueError("wheel diameters and the drive's size must be positive")
        if self.drive is Drive.OMNI3 and len(self.angles_deg) != 3:
            raise InvalidValueError("a three-wheel omni robot needs three wheel angles")

    @property
    def wheels(self) -> int:
        return len(self.diameters_mm)

    def matrix(self) -> Array:
        """A: (wheels, 3), rim speed of each wheel per unit of body twist."""
        s = self.size_mm
        if self.drive is Drive.DIFFERENTIAL:
            return np.array([[1.0, 0.0, -s / 2], [1.0, 0.0, s / 2]])
        if self.drive is Drive.OMNI3:
            a = np.radians(np.asarray(self.angles_deg, dtype=np.float64))
            return np.column_stack([-np.sin(a), np.cos(a), np.full(3, s)])
        return np.array([[1.0, -1.0, -s], [1.0, 1.0, s], [1.0, 1.0, -s], [1.0, -1.0, s]])

    @property
    def turn_radius_mm(self) -> float:
        """How far a wheel's rim travels per radian of a turn on the spot: b / 2 for a differential
        drive (the paper's l), the wheel distance R for an omni robot, L for a mecanum one."""
        return float(np.max(np.abs(self.matrix()[:, 2])))

    def radii_mm(self) -> Array:
        return np.asarray(self.diameters_mm, dtype=np.float64) / 2.0

    def wheel_angles(self, twist: Array) -> Array:
        """The wheel rotations (rad) that move the body by ``twist`` (3,) or (m, 3), planned on
        this model: (wheels,) or (m, wheels)."""
        return np.asarray(twist, dtype=np.float64) @ self.matrix().T / self.radii_mm()

    def body_motion(self, wheel_rad: Array) -> Array:
        """The body twist (3,) or (m, 3) that wheel rotations (wheels,) or (m, wheels) give."""
        rim = np.asarray(wheel_rad, dtype=np.float64) * self.radii_mm()
        return rim @ np.linalg.pinv(self.matrix()).T

    def factors_over(self, nominal: WheelModel) -> tuple[float, ...]:
        """Each wheel's diameter over ``nominal``'s: the factors a robot's model takes."""
        return tuple(a / b for a, b in zip(self.diameters_mm, nominal.diameters_mm, strict=True))

    def scaled(self, factors: Sequence[float], size_mm: float | None = None) -> WheelModel:
        """This model with each diameter times its factor, and another size if given."""
        diameters = tuple(d * f for d, f in zip(self.diameters_mm, factors, strict=True))
        return replace(self, diameters_mm=diameters,
                       size_mm=self.size_mm if size_mm is None else size_mm)


def widened_by_scale(model: WheelModel, sigma_diameters_mm: Sequence[float], sigma_size_mm: float,
                     relative: float) -> tuple[tuple[float, ...], float]:
    """The 1-sigma uncertainties of a fitted model's diameters and size with a relative scale
    uncertainty added: a scale error stretches every diameter and the size alike."""
    diameters = tuple(math.hypot(sd, d * relative) for d, sd in zip(model.diameters_mm, sigma_diameters_mm,
                                                                     strict=True))
    return diameters, math.hypot(sigma_size_mm, model.size_mm * relative)


def compose(pose: tuple[float, float, float], twist: Array) -> tuple[float, float, float]:
    """The pose after a body motion ``twist`` (dx, dy, dtheta) held at a constant rate from ``pose``:
    the exact arc (a constant twist moves every body point on a circle)."""
    x, y, h = pose
    dx, dy, dth = (float(v) for v in twist)
    mid = h + dth / 2.0
    k = math.sin(dth / 2.0) / (dth / 2.0) if abs(dth) > 1e-12 else 1.0
    c, s = math.cos(mid), math.sin(mid)
    return x + k * (c * dx - s * dy), y + k * (s * dx + c * dy), h + dth


def dead_reckon(model: WheelModel, wheel_rad: Array, start: tuple[float, float, float] = (0.0, 0.0, 0.0),
                ) -> tuple[Array, Array, Array]:
    """The pose at each sample of wheel angles (m, wheels), integrated from ``start`` with this model
    by the midpoint rule (as a robot's odometry does): x, y, heading (unwrapped), each (m,)."""
    steps = model.body_motion(np.diff(np.asarray(wheel_rad, dtype=np.float64), axis=0))
    x0, y0, h0 = start
    heading = h0 + np.concatenate([[0.0], np.cumsum(steps[:, 2])])
    mid = heading[:-1] + steps[:, 2] / 2.0
    c, s = np.cos(mid), np.sin(mid)
    x = x0 + np.concatenate([[0.0], np.cumsum(c * steps[:, 0] - s * steps[:, 1])])
    y = y0 + np.concatenate([[0.0], np.cumsum(s * steps[:, 0] + c * steps[:, 1])])
    return x, y, heading


def body_steps(x_mm: Array, y_mm: Array, heading_rad: Array) -> Array:
    """The body twists (m - 1, 3) that :func:`dead_reckon` integrates into these poses: each
    step's displacement in the body frame at the step's mid heading, and its turn (its inverse,
    for a robot's own odometry turned back into wheel rotations by ``wheel_angles``)."""
    h = np.unwrap(np.asarray(heading_rad, dtype=np.float64))
    dh = np.diff(h)
    mid = h[:-1] + dh / 2.0
    dx, dy = np.diff(x_mm), np.diff(y_mm)
    c, s = np.cos(mid), np.sin(mid)
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, dh])


@dataclass(frozen=True)
class Translate:
    """Drive ``length_mm`` in a straight line at ``direction_deg`` in the robot's frame (0: forward,
    90: to the left), the heading held."""

    length_mm: float
    direction_deg: float = 0.0

    def twist(self) -> Array:
        a = math.radians(self.direction_deg)
        return np.array([self.length_mm * math.cos(a), self.length_mm * math.sin(a), 0.0])


@dataclass(frozen=True)
class Rotate:
    """Turn on the spot by ``angle_deg`` (counter-clockwise positive)."""

    angle_deg: float

    def twist(self) -> Array:
        return np.array([0.0, 0.0, math.radians(self.angle_deg)])


Step = Translate | Rotate


def end_pose(program: Sequence[Step], planned: WheelModel, actual: WheelModel,
             factors: Sequence[float] | None = None) -> tuple[float, float, float]:
    """Where a robot that plans ``program`` on the ``planned`` model but rolls on ``actual`` wheels
    ends, from (0, 0, 0) in its start frame; ``factors``: per-wheel command multipliers.

    Every step turns all wheels in fixed proportion (whatever the speed profile), so the robot
    moves by a constant twist along it: each step is one exact arc."""
    pose = (0.0, 0.0, 0.0)
    scale = np.ones(planned.wheels) if factors is None else np.asarray(factors, dtype=np.float64)
    for step in program:
        pose = compose(pose, actual.body_motion(planned.wheel_angles(step.twist()) * scale))
    return pose


def square(side_mm: float, clockwise: bool) -> list[Step]:
    """UMBmark's square: four legs forward, a 90 degree turn on the spot after each."""
    turn = -90.0 if clockwise else 90.0
    return [s for _ in range(4) for s in (Translate(side_mm), Rotate(turn))]


def translation_square(side_mm: float, clockwise: bool) -> list[Step]:
    """A square of four translations, the heading held: forward, then to the left (clockwise: to
    the right), back and the other way."""
    turn = -90.0 if clockwise else 90.0
    return [Translate(side_mm, k * turn % 360.0) for k in range(4)]
