"""What a rendered scene is made of. Every length in mm, angle in degrees (as typed), time in s.

A scene file (TOML) has the tables below; each key is optional and defaults to a 720p lab
camera 2.6 m above the floor, a 100 mm robot marker 225 mm up, and five 1.5 m straight runs
by a robot whose wheels are about 1 % off nominal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from station.core.calibrator import AppliedCalibration
from station.core.kinematics import OMNI3_ANGLES_DEG, Drive, WheelModel
from station.core.measure import RunKind
from station.io.records import read_dataclass
from station.io.tomlio import Table, load_toml
from station.io.video import CAMERA_PRESET, PRESETS, X264_PRESETS


@dataclass(frozen=True)
class CameraSpec:
    width_px: int = 1280
    height_px: int = 720
    fx: float = 915.0
    fy: float = 915.0
    cx: float = 643.7
    cy: float = 356.4
    dist: tuple[float, float, float, float, float] = (-0.25, 0.08, 0.0006, -0.0004, -0.012)
    position_mm: tuple[float, float, float] = (750.0, 30.0, 2600.0)
    look_at_mm: tuple[float, float, float] = (760.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.width_px % 2 or self.height_px % 2:
            raise ValueError("width_px and height_px must be even (H.264 4:2:0)")


@dataclass(frozen=True)
class ImagingSpec:
    fps: float = 30.0
    supersample: int = 3          # sub-pixel rays per pixel side
    clip_supersample: int = 2     # the ChArUco clip: saddle corners need fewer rays
    exposure_s: float = 0.008     # motion blur integrates over this
    blur_subframes: int = 3
    optics_blur_px: float = 0.5   # Gaussian sigma of the lens+sensor PSF
    noise_sigma: float = 1.5      # read noise, 8-bit levels
    shot_noise: float = 0.04      # photon noise: sigma = shot_noise * sqrt(level)
    vignetting: float = 0.25      # relative fall-off at the image corners
    flicker: float = 0.015        # relative frame-to-frame illumination ripple
    brightness: float = 1.0       # the exposure: white paper at 235 levels; 0.35 is a dim room
    crf: int = 20                 # H.264 quality (lower is better)
    clip_crf: int | None = None   # the ChArUco clip's (default: crf)
    preset: str = "medium"        # libx264's speed/compression trade-off, or "camera" (io.video)
    drop_frames: tuple[int, ...] = ()  # frame numbers lost by the "recorder"
    seed: int = 1

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"preset {self.preset!r} is not one of libx264's ({', '.join(X264_PRESETS)}) "
                             f"nor {CAMERA_PRESET!r} (a camera's own encoder)")


@dataclass(frozen=True)
class MarkerSpec:
    """A further marker on the robot's top plate, rigid with the first (same dictionary)."""

    id: int
    forward_mm: float = 0.0       # its centre relative to the axle midpoint
    left_mm: float = 0.0
    yaw_deg: float = 0.0
    size_mm: float = 100.0


@dataclass(frozen=True)
class RobotSpec:
    nominal_wheel_diameter_mm: float = 100.0
    nominal_wheel_separation_mm: float = 300.0
    wheel_diameter_left_mm: float = 99.2
    wheel_diameter_right_mm: float = 100.6
    wheel_separation_mm: float = 302.0
    command_left: float = 1.0     # per-wheel command multipliers (or: SceneSpec.applied_calibration)
    command_right: float = 1.0
    encoder_ticks_per_rev: int = 0  # > 0: the robot logs its wheels (session.encoders.csv, in ticks)
    slip_noise: float = 0.0       # relative per-wheel speed noise (random walk)
    speed_mm_s: float = 200.0
    accel_mm_s2: float = 300.0
    turn_speed_deg_s: float = 60.0
    body_length_mm: float = 360.0
    body_width_mm: float = 340.0
    body_center_forward_mm: float = 0.0   # the box centre relative to the axle midpoint
    height_mm: float = 225.0              # top plate = robot marker height
    marker_id: int = 0
    marker_dictionary: str = "DICT_4X4_50"
    marker_size_mm: float = 100.0
    marker_forward_mm: float = 40.0       # marker centre relative to the axle midpoint
    marker_left_mm: float = -15.0
    marker_yaw_deg: float = 0.0
    quiet_zone_mm: float = 12.0
    plate_level: float = 0.22             # top plate luminance (0..1); the quiet zone is white
    more_markers: tuple[MarkerSpec, ...] = ()   # a target of several markers
    name: str = ""                        # needed when the scene has several robots
    # An omni or mecanum robot: its kinematics, every wheel's actual diameter (nominal: the
    # nominal_wheel_diameter_mm), and its size (core.kinematics: the wheels' distance from the
    # centre, or half length + half width), nominal and actual; the wheel_*_left/right and
    # separation keys are a differential drive's.
    kinematics: Drive = Drive.DIFFERENTIAL
    wheel_diameters_mm: tuple[float, ...] = ()
    nominal_size_mm: float = 0.0
    size_mm: float = 0.0
    wheel_angles_deg: tuple[float, ...] = OMNI3_ANGLES_DEG
    half_width_mm: float = 150.0          # mecanum: what station.toml gives of the nominal size

    def __post_init__(self) -> None:
        if self.kinematics.holonomic:
            self.nominal_model()   # raises on a wrong number of wheels
            self.actual_model()

    def nominal_model(self) -> WheelModel:
        """The wheels the robot plans with (a differential drive's too)."""
        n = len(self.kinematics.wheel_names)
        differential = self.kinematics is Drive.DIFFERENTIAL
        size = self.nominal_wheel_separation_mm if differential else self.nominal_size_mm
        return WheelModel(self.kinematics, (self.nominal_wheel_diameter_mm,) * n, size, self.wheel_angles_deg)

    def actual_model(self) -> WheelModel:
        """The wheels the floor moves under."""
        if self.kinematics is Drive.DIFFERENTIAL:
            return WheelModel(Drive.DIFFERENTIAL, (self.wheel_diameter_left_mm, self.wheel_diameter_right_mm),
                              self.wheel_separation_mm)
        return WheelModel(self.kinematics, self.wheel_diameters_mm, self.size_mm, self.wheel_angles_deg)

    def markers(self) -> tuple[MarkerSpec, ...]:
        """Every marker on the plate, the first one first."""
        first = MarkerSpec(self.marker_id, self.marker_forward_mm, self.marker_left_mm, self.marker_yaw_deg,
                           self.marker_size_mm)
        return (first, *self.more_markers)


@dataclass(frozen=True)
class ProtocolSpec:
    kind: RunKind = RunKind.STRAIGHT
    length_mm: float = 1500.0     # straight length, or the square's side
    runs: int = 5
    # The kinds of the runs in turn (repeated as needed), for a video of several, such as UMBmark's
    # squares both ways; empty: every run is ``kind`` (which the station.toml written names).
    sequence: tuple[RunKind, ...] = ()
    # An omni or mecanum robot: translation runs drive these directions in turn (deg in the robot's
    # frame), rotation runs these turns in turn (deg, counter-clockwise positive).
    directions_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
    turns_deg: tuple[float, ...] = (360.0, -360.0)
    start_mm: tuple[float, float] = (0.0, 0.0)
    start_heading_deg: float = 0.0
    rest_before_s: float = 2.0
    rest_after_s: float = 2.5
    carry_speed_mm_s: float = 600.0
    carry_lift_mm: float = 120.0
    hand_reach_s: float = 0.6     # the hand comes in this long before the lift, leaves as long after
    start_jitter_mm: float = 25.0  # where the operator puts it back, scatter
    start_jitter_deg: float = 2.0
    # A card over one marker of the target (its index, 0 the first; -1: none) while the robot drives,
    # from and to these fractions of each run's time, in the runs listed (empty: every run).
    cover_marker: int = -1
    cover_span: tuple[float, float] = (0.25, 0.75)
    cover_runs: tuple[int, ...] = ()
    seed: int = 7


@dataclass(frozen=True)
class FloorMarkerSpec:
    id: int
    x_mm: float
    y_mm: float
    yaw_deg: float = 0.0
    bump_mm: tuple[float, float] = (0.0, 0.0)   # rendered here, surveyed without it


def _default_floor_markers() -> tuple[FloorMarkerSpec, ...]:
    return (
        FloorMarkerSpec(10, -500.0, 650.0), FloorMarkerSpec(11, 760.0, 700.0, 15.0),
        FloorMarkerSpec(12, 2000.0, 640.0), FloorMarkerSpec(13, -480.0, -620.0, -10.0),
        FloorMarkerSpec(14, 760.0, -700.0), FloorMarkerSpec(15, 2020.0, -630.0, 30.0),
    )  # fmt: skip


@dataclass(frozen=True)
class BumpSpec:
    """A smooth bump of the floor (a dip when ``height_mm`` is negative): a Gaussian hill of
    ``radius_mm`` (its 1-sigma width) centred at x_mm, y_mm."""

    x_mm: float
    y_mm: float
    radius_mm: float
    height_mm: float

    def __post_init__(self) -> None:
        if not self.radius_mm > 0:
            raise ValueError(f"a floor bump's radius_mm must be positive, not {self.radius_mm:g}")


@dataclass(frozen=True)
class FloorSpec:
    marker_dictionary: str = "DICT_4X4_50"
    marker_size_mm: float = 150.0
    sheet_margin_mm: float = 25.0
    markers: tuple[FloorMarkerSpec, ...] = field(default_factory=_default_floor_markers)
    survey_noise_mm: float = 0.0  # tape-measure scatter in the positions written to station.toml
    survey_seed: int = 107        # one lab, one survey: sessions of a floor share it
    bumps: tuple[BumpSpec, ...] = ()   # the floor's relief (flat without); its markers lie on it too

    def height_mm(self, x_mm: ArrayLike, y_mm: ArrayLike) -> NDArray[np.float64]:
        """The floor's height at floor points (the relief; 0 on a flat floor)."""
        x, y = np.asarray(x_mm, dtype=np.float64), np.asarray(y_mm, dtype=np.float64)
        z = np.zeros(np.broadcast(x, y).shape)
        for b in self.bumps:
            z += b.height_mm * np.exp(-((x - b.x_mm) ** 2 + (y - b.y_mm) ** 2) / (2.0 * b.radius_mm**2))
        return z

    def slope(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        """The floor's slope (dz/dx, dz/dy, mm per mm) at a floor point."""
        gx = gy = 0.0
        for b in self.bumps:
            dx, dy = x_mm - b.x_mm, y_mm - b.y_mm
            z = b.height_mm * math.exp(-(dx * dx + dy * dy) / (2.0 * b.radius_mm**2))
            gx -= z * dx / b.radius_mm**2
            gy -= z * dy / b.radius_mm**2
        return gx, gy


@dataclass(frozen=True)
class LabInputsSpec:
    """What the lab typed beside the survey, and how well it says it measured it: the typed marker
    height and printed side may be off the truth; the floor may be stated (flatness, slope) or
    measured at some points (written with ``heights_noise_mm`` of scatter). None: the key is not
    written, and the station takes its default."""

    height_error_mm: float = 0.0      # the typed [robot_marker] height_mm minus the true height
    size_error_mm: float = 0.0        # the typed size_mm minus the printed side
    height_sigma_mm: float | None = None
    size_sigma_mm: float | None = None
    flatness_mm: float | None = None
    slope_mm_per_m: float | None = None
    floor_heights_at: tuple[tuple[float, float], ...] = ()   # where the floor's height was measured
    heights_noise_mm: float = 0.0
    heights_sigma_mm: float | None = None
    seed: int = 31


@dataclass(frozen=True)
class BagSpec:
    """``[bag]``: the ROS bag the robot records beside the session (``format`` "" for none,
    "ros1", "ros2" or "mcap"): its wheels' JointState at ``rate_hz`` with its sampling instants
    jittered by ``jitter_s``, and its own odometry from them, stamped on the robot's clock, which
    is ``epoch_s + clock_offset_s`` ahead of the video's."""

    format: str = ""
    rate_hz: float = 50.0
    jitter_s: float = 0.002
    epoch_s: float = 1_766_400_000.0   # 2025-12-22: ROS stamps count from the Unix epoch
    clock_offset_s: float = 3.217
    joints: tuple[str, ...] = ("left_wheel_joint", "right_wheel_joint")

    def __post_init__(self) -> None:
        if self.format not in ("", "ros1", "ros2", "mcap"):
            raise ValueError(f"bag format {self.format!r}: expected \"\" (none), ros1, ros2 or mcap")
        if not self.rate_hz > 0 or not self.jitter_s >= 0:
            raise ValueError("a bag's rate_hz must be positive and its jitter_s zero or more")

    @property
    def suffix(self) -> str:
        """What the bag beside ``session.mp4`` is called after the stem: a ROS 1 file, or a ROS 2
        recording folder."""
        return {"ros1": ".bag", "ros2": "_bag", "mcap": "_mcap"}.get(self.format, "")


@dataclass(frozen=True)
class CalibrationClipSpec:
    enabled: bool = True
    folder: str = "calibration"   # where the clip and its board.toml go, relative to the output folder
    board: str = "charuco_a3"     # a file in calibration_targets/ or a path
    poses: int = 48
    hold_s: float = 0.6
    move_s: float = 0.5
    fps: float = 10.0
    distance_min_mm: float = 600.0   # held up toward the ceiling camera: close views pin the lens down
    distance_max_mm: float = 1200.0
    tilt_max_deg: float = 50.0
    # The central fraction of the image the board's centre stays in: 1.0 is a careful clip that
    # reaches the corners and edges first; 0.33 the board only in the central third (a lazy one).
    region: float = 1.0
    seed: int = 3


@dataclass(frozen=True)
class FleetRobotSpec:
    """A further robot in the arena, driving its own protocol at the same time (its ``name`` set)."""

    robot: RobotSpec
    protocol: ProtocolSpec = field(default_factory=ProtocolSpec)


@dataclass(frozen=True)
class ViewSpec:
    """Another overhead camera filming the same arena on the same timeline: its own lens and
    pose, its own frame rate, and the moment of the session its recording starts (by hand, so
    not with the first camera's). Its video's clock starts at 0 with its first frame."""

    name: str
    camera: CameraSpec = field(default_factory=CameraSpec)
    fps: float = 30.0
    start_s: float = 0.0          # the session's time (the first camera's clock) of its first frame

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name:
            raise ValueError(f"a camera's name names its folder: {self.name!r}")
        if not self.fps > 0:
            raise ValueError(f"camera {self.name!r}: fps must be positive")


@dataclass(frozen=True)
class SceneSpec:
    name: str = "session"
    camera_file: str = "camera.toml"   # what the lab's station.toml names as its lens file
    camera: CameraSpec = field(default_factory=CameraSpec)
    imaging: ImagingSpec = field(default_factory=ImagingSpec)
    robot: RobotSpec = field(default_factory=RobotSpec)
    protocol: ProtocolSpec = field(default_factory=ProtocolSpec)
    floor: FloorSpec = field(default_factory=FloorSpec)
    lab: LabInputsSpec = field(default_factory=LabInputsSpec)
    calibration_clip: CalibrationClipSpec = field(default_factory=CalibrationClipSpec)
    bag: BagSpec = field(default_factory=BagSpec)
    applied_calibration: AppliedCalibration | None = None   # an after set: what the robot runs with
    more_robots: tuple[FleetRobotSpec, ...] = ()             # robots driving beside the first
    more_cameras: tuple[ViewSpec, ...] = ()                  # cameras filming beside the first

    def __post_init__(self) -> None:
        commands = (self.robot.command_left, self.robot.command_right)
        if self.applied_calibration is not None and commands != (1.0, 1.0):
            raise ValueError("give either [applied_calibration] or robot.command_left/right, not both")
        names = [self.robot.name, *(r.robot.name for r in self.more_robots)]
        if self.more_robots and (not all(names) or len(set(names)) != len(names)):
            raise ValueError(f"every robot of a scene with several needs a name of its own: {names}")
        views = [v.name for v in self.more_cameras]
        if len(set(views)) != len(views):
            raise ValueError(f"every further camera needs a name of its own: {views}")

    def fleet(self) -> list[tuple[RobotSpec, ProtocolSpec]]:
        """Every robot with what it drives, the first robot first."""
        return [(self.robot, self.protocol), *((r.robot, r.protocol) for r in self.more_robots)]


def load_scene(path: Path) -> SceneSpec:
    """Read and validate a scene file."""
    return read_dataclass(SceneSpec, Table(load_toml(path), path))
