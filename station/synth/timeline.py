"""A recording session laid out in time: rest, run, rest, carry-back, rest, run, ...

The carry-back is what a real operator does: a hand reaches over the robot, lifts it above its
marker height, carries it back (sideways and backwards, faster than it drives), sets it down a
little off the previous start pose, and the hand withdraws.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from station.core.calibrator import AppliedCalibration, Method
from station.core.endfit import program_of
from station.core.kinematics import Step
from station.core.measure import RunKind
from station.synth.kinematics import drive_wheels, planned_wheel_angles
from station.synth.scene import ProtocolSpec, RobotSpec

Array = NDArray[np.float64]
DT_S = 1e-3


class Phase(enum.IntEnum):
    REST = 0
    RUN = 1
    CARRY = 2


@dataclass(frozen=True)
class PoseMM:
    x_mm: float
    y_mm: float
    heading_rad: float


@dataclass(frozen=True)
class RunTruth:
    index: int
    kind: RunKind
    t_start_s: float
    t_stop_s: float
    start: PoseMM
    stop: PoseMM
    wheel_left_rad: float   # encoder angle turned during the run (the first two wheels')
    wheel_right_rad: float
    wheels_rad: tuple[float, ...] = ()   # every wheel's
    direction_deg: float = 0.0           # a translation's commanded direction
    turn_deg: float = 0.0                # a rotation's commanded turn


@dataclass(frozen=True)
class RobotState:
    x_mm: float
    y_mm: float
    heading_rad: float
    lift_mm: float
    hand: float        # 0: no hand in view; 1: gripping; between: reaching in or out
    phase: Phase
    cover: int = -1    # the marker a card covers (index in the target), -1: none


@dataclass(frozen=True, eq=False)
class SessionTrack:
    t_s: Array
    x_mm: Array
    y_mm: Array
    heading_rad: Array
    lift_mm: Array
    hand: Array
    phase: NDArray[np.int8]
    wheels_rad: Array          # (m, wheels): cumulative angles, a differential drive's left, right
    runs: tuple[RunTruth, ...]
    cover: NDArray[np.int8] | None = None

    @property
    def wheel_left_rad(self) -> Array:
        return self.wheels_rad[:, 0]

    @property
    def wheel_right_rad(self) -> Array:
        return self.wheels_rad[:, 1]

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    def state_at(self, t_s: float) -> RobotState:
        i = int(np.clip(round(t_s / DT_S), 0, self.t_s.size - 1))
        return RobotState(
            float(self.x_mm[i]), float(self.y_mm[i]), float(self.heading_rad[i]),
            float(self.lift_mm[i]), float(self.hand[i]), Phase(int(self.phase[i])),
            -1 if self.cover is None else int(self.cover[i]),
        )  # fmt: skip


def _smoothstep(n: int) -> Array:
    s = np.linspace(0.0, 1.0, n)
    return s * s * (3.0 - 2.0 * s)


class _Builder:
    def __init__(self, start: PoseMM, wheels: int) -> None:
        self.cols: dict[str, list[Array]] = {k: [] for k in ("x", "y", "h", "lift", "hand", "phase", "w")}
        self.pose = start
        self.wheels = np.zeros(wheels)

    @property
    def n(self) -> int:
        return sum(a.size for a in self.cols["x"])

    def add(self, x: Array, y: Array, h: Array, lift: Array, hand: Array, phase: Phase,
            wheels: Array | None = None) -> None:
        n = x.size
        self.cols["x"].append(x)
        self.cols["y"].append(y)
        self.cols["h"].append(h)
        self.cols["lift"].append(lift)
        self.cols["hand"].append(hand)
        self.cols["phase"].append(np.full(n, int(phase), dtype=np.int8))
        self.cols["w"].append(wheels if wheels is not None else np.repeat(self.wheels[None, :], n, axis=0))
        self.pose = PoseMM(float(x[-1]), float(y[-1]), float(h[-1]))
        self.wheels = self.cols["w"][-1][-1].copy()

    def rest(self, duration_s: float, hand: Array | None = None) -> None:
        n = max(1, round(duration_s / DT_S))
        p = self.pose
        self.add(np.full(n, p.x_mm), np.full(n, p.y_mm), np.full(n, p.heading_rad),
                 np.zeros(n), hand if hand is not None else np.zeros(n), Phase.REST)


def build_session(robot: RobotSpec, protocol: ProtocolSpec,
                  applied: AppliedCalibration | None = None) -> SessionTrack:
    """Lay out ``protocol.runs`` runs with rests and carry-backs; return the dense track.

    ``applied``: the calibration the robot runs with. The seed method's c_L, c_R scale the wheel
    commands; UMBmark's, the whole-trajectory fit's and an omni or mecanum robot's correct the
    geometry the robot plans its motions with.
    """
    rng = np.random.default_rng(protocol.seed)
    plans = [_run_plan(protocol, i) for i in range(protocol.runs)]
    drive_run = _differential(robot, protocol, plans, applied) if not robot.kinematics.holonomic else \
        _holonomic(robot, protocol, plans, applied)
    home = PoseMM(*protocol.start_mm, np.radians(protocol.start_heading_deg))
    b = _Builder(home, len(robot.kinematics.wheel_names))
    runs: list[RunTruth] = []
    n_reach = max(2, round(protocol.hand_reach_s / DT_S))
    for index, plan in enumerate(plans):
        b.rest(protocol.rest_before_s)
        start, t_start, w0 = b.pose, b.n * DT_S, b.wheels.copy()
        x, y, h, wheels = drive_run(index, (start.x_mm, start.y_mm, start.heading_rad), t_start, rng)
        n = x.size
        b.add(x[1:], y[1:], h[1:], np.zeros(n - 1), np.zeros(n - 1), Phase.RUN, w0 + wheels[1:])
        turned = b.wheels - w0
        runs.append(RunTruth(index, plan.kind, t_start, b.n * DT_S, start, b.pose, float(turned[0]),
                             float(turned[1]), tuple(float(v) for v in turned), plan.direction_deg,
                             plan.turn_deg))
        b.rest(protocol.rest_after_s)
        if index == protocol.runs - 1:
            break
        # Carry-back: reach in, lift, move, lower, withdraw.
        b.rest(protocol.hand_reach_s, hand=_smoothstep(n_reach))
        target = PoseMM(
            home.x_mm + rng.uniform(-1, 1) * protocol.start_jitter_mm,
            home.y_mm + rng.uniform(-1, 1) * protocol.start_jitter_mm,
            home.heading_rad + np.radians(rng.uniform(-1, 1) * protocol.start_jitter_deg),
        )  # fmt: skip
        _carry(b, target, protocol)
        b.rest(protocol.hand_reach_s, hand=_smoothstep(n_reach)[::-1].copy())
    cols = {k: np.concatenate(v).astype(np.float64) for k, v in b.cols.items()}
    t = (DT_S * np.arange(cols["x"].size)).astype(np.float64)
    return SessionTrack(t, cols["x"], cols["y"], cols["h"], cols["lift"], cols["hand"],
                        cols["phase"].astype(np.int8), cols["w"], tuple(runs), _cover(t, runs, protocol))


@dataclass(frozen=True)
class _Plan:
    kind: RunKind
    direction_deg: float = 0.0
    turn_deg: float = 0.0


def _run_plan(protocol: ProtocolSpec, index: int) -> _Plan:
    """Run ``index``'s kind, and its direction or turn: the sequence's and the lists' in turn."""
    kinds = protocol.sequence or (protocol.kind,)
    kind = kinds[index % len(kinds)]
    done = [kinds[i % len(kinds)] for i in range(index)]   # earlier runs of the same kind
    if kind is RunKind.TRANSLATION:
        directions = protocol.directions_deg
        return _Plan(kind, direction_deg=directions[done.count(kind) % len(directions)])
    if kind is RunKind.ROTATION:
        return _Plan(kind, turn_deg=protocol.turns_deg[done.count(kind) % len(protocol.turns_deg)])
    return _Plan(kind)


# A run's drive from its start pose and time: (x, y, heading, wheel angles (m, wheels)).
DriveRun = Callable[[int, tuple[float, float, float], float, np.random.Generator],
                    tuple[Array, Array, Array, Array]]


def _differential(robot: RobotSpec, protocol: ProtocolSpec, plans: list[_Plan],
                  applied: AppliedCalibration | None) -> DriveRun:
    """Each run's drive for a differential robot: (x, y, heading, wheel angles (m, 2)) from a
    start. The seed's calibration scales the wheels' commands; UMBmark's and the fit's change the
    geometry the robot plans with."""
    planned = robot.nominal_model()
    commands_scale = np.array([robot.command_left, robot.command_right])
    if applied is not None and applied.method is Method.SEED:
        commands_scale = np.array([applied.c_left, applied.c_right])
    elif applied is not None:
        planned = replace(planned.scaled((applied.c_left, applied.c_right)),
                          size_mm=applied.wheel_separation_mm or planned.size_mm)
    actual = robot.actual_model()
    commands: dict[RunKind, Array] = {}
    for kind in {p.kind for p in plans}:
        if kind.holonomic:
            raise ValueError(f"a differential robot cannot run {kind.value} (kinematics = omni3 or mecanum)")
        commands[kind] = planned_wheel_angles(
            program_of(kind, protocol.length_mm), planned, speed_mm_s=robot.speed_mm_s,
            accel_mm_s2=robot.accel_mm_s2, turn_speed_rad_s=np.radians(robot.turn_speed_deg_s), pause_s=0.5,
            dt=DT_S) * commands_scale

    def run(index: int, start: tuple[float, float, float], t0_s: float,
            rng: np.random.Generator) -> tuple[Array, Array, Array, Array]:
        track = drive_wheels(commands[plans[index].kind], actual, start=start, t0_s=t0_s, dt=DT_S,
                             slip_noise=robot.slip_noise, rng=rng)
        return track.x_mm, track.y_mm, track.heading_rad, track.wheels_rad
    return run


def _holonomic(robot: RobotSpec, protocol: ProtocolSpec, plans: list[_Plan],
               applied: AppliedCalibration | None) -> DriveRun:
    """Each run's drive for an omni or mecanum robot, planned on its nominal wheels (or on the
    calibration it runs with) and rolled on its actual ones."""
    planned = robot.nominal_model()
    if applied is not None:
        if len(applied.wheel_factors) != planned.wheels:
            raise ValueError(f"an omni or mecanum robot runs with a calibration of {planned.wheels} wheel "
                             f"factors; got {len(applied.wheel_factors)} ({applied.method.value})")
        planned = planned.scaled(applied.wheel_factors, applied.size_mm)
    actual = robot.actual_model()

    def program(plan: _Plan) -> list[Step]:
        return program_of(plan.kind, protocol.length_mm, direction_deg=plan.direction_deg,
                          turn_deg=plan.turn_deg)

    commands = {plan: planned_wheel_angles(program(plan), planned, speed_mm_s=robot.speed_mm_s,
                                           accel_mm_s2=robot.accel_mm_s2,
                                           turn_speed_rad_s=np.radians(robot.turn_speed_deg_s), pause_s=0.5,
                                           dt=DT_S) for plan in set(plans)}

    def run(index: int, start: tuple[float, float, float], t0_s: float,
            rng: np.random.Generator) -> tuple[Array, Array, Array, Array]:
        track = drive_wheels(commands[plans[index]], actual, start=start, t0_s=t0_s, dt=DT_S,
                             slip_noise=robot.slip_noise, rng=rng)
        return track.x_mm, track.y_mm, track.heading_rad, track.wheels_rad
    return run


def _cover(t: Array, runs: list[RunTruth], protocol: ProtocolSpec) -> NDArray[np.int8] | None:
    """Which marker a card covers at each instant (-1: none)."""
    if protocol.cover_marker < 0:
        return None
    cover = np.full(t.size, -1, dtype=np.int8)
    a, z = protocol.cover_span
    for r in runs:
        if protocol.cover_runs and r.index not in protocol.cover_runs:
            continue
        span = r.t_stop_s - r.t_start_s
        cover[(t >= r.t_start_s + a * span) & (t <= r.t_start_s + z * span)] = protocol.cover_marker
    return cover


def _carry(b: _Builder, target: PoseMM, protocol: ProtocolSpec) -> None:
    p = b.pose
    lift = protocol.carry_lift_mm
    n_lift = round(0.5 / DT_S)
    up = _smoothstep(n_lift) * lift
    b.add(np.full(n_lift, p.x_mm), np.full(n_lift, p.y_mm), np.full(n_lift, p.heading_rad),
          up, np.ones(n_lift), Phase.CARRY)
    dist = float(np.hypot(target.x_mm - p.x_mm, target.y_mm - p.y_mm))
    n_move = max(round(1.0 / DT_S), round(dist / protocol.carry_speed_mm_s / DT_S))
    s = _smoothstep(n_move)
    # The operator's path bows sideways and the robot sways a little in the hand.
    bow = 120.0 * np.sin(np.pi * s)
    dx, dy = target.x_mm - p.x_mm, target.y_mm - p.y_mm
    nx, ny = (-dy / dist, dx / dist) if dist > 0 else (0.0, 1.0)
    dh = float(np.angle(np.exp(1j * (target.heading_rad - p.heading_rad))))
    sway = np.radians(6.0) * np.sin(2 * np.pi * s)
    b.add(p.x_mm + s * dx + bow * nx, p.y_mm + s * dy + bow * ny,
          p.heading_rad + s * dh + sway, lift + 15.0 * np.sin(np.pi * s), np.ones(n_move),
          Phase.CARRY)
    b.add(np.full(n_lift, target.x_mm), np.full(n_lift, target.y_mm),
          np.full(n_lift, target.heading_rad), up[::-1].copy(), np.ones(n_lift), Phase.CARRY)
