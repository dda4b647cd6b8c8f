"""``station.toml``: the one configuration file, validated once.

Every result the station produces carries a snapshot of the config that produced it
(:func:`snapshot`). Lengths in mm, angles in degrees as typed by a person.

    camera_file = "camera.toml"     # lens intrinsics (station calibrate-camera)
    set = "before"                   # optional; otherwise the folder name says
    [robot_marker]  dictionary, id, size_mm, height_mm, forward_mm, left_mm, yaw_deg, quiet_zone_mm,
                    size_sigma_mm (how well the printed side was measured: ruler 0.2, calipers 0.05),
                    height_sigma_mm (how well height_mm was: a ruler 1, a height gauge 0.2);
                    [[robot_marker.others]] id, forward_mm, left_mm, yaw_deg, size_mm, height_mm:
                    more markers of one rigid target (same dictionary; size and height: the first's)
    [floor]         dictionary, size_mm, z_mm, outlier_mm, position_sigma_mm (the tape's
                    uncertainty), flatness_mm and slope_mm_per_m (how far and how steeply the floor
                    under the working area departs from the markers' plane; default: an ordinary
                    lab floor), [[floor.heights]] x_mm, y_mm, z_mm with heights_sigma_mm (measured
                    heights: the station corrects each rest); [[floor.markers]] id, x_mm, y_mm,
                    yaw_deg; or, instead of coordinates, [[floor.distances]] a, b, mm (tape
                    distances between marker centres) with origin, x_toward, left (the frame)
                    and distance_sigma_mm, and optionally [[floor.wall]] marker, mm (each a
                    marker's distance to one straight line: a wall's foot); [[floor.points]]
                    x_mm, y_mm, u_px, v_px (a surveyed point's pixel in the survey image)
                    (or corners_mm = [[x, y] x 4], OpenCV's corner order), size_mm per marker
    [robot]         kinematics = "differential" (default): wheel_diameter_left_mm,
                    wheel_diameter_right_mm, wheel_separation_mm (full b); "omni3":
                    wheel_diameters_mm = [3], wheel_distance_mm, wheel_angles_deg; "mecanum":
                    wheel_diameters_mm = [FL, FR, RL, RR], half_length_mm, half_width_mm
    [protocol]      kind = "straight" | "square_cw" | "square_ccw" (an omni or mecanum robot:
                    "translation" | "rotation" too), length_mm, directions_deg, turn_deg
    [detector]      corner_refinement = "contour" | "subpix" | "apriltag" | "none"
    [lens]          refine = "session" | "off" (refine the lens with the session's own evidence),
                    max_sigma_mm (refuse a video whose mapping uncertainty is above it),
                    bootstrap (resampled refits that check the stated uncertainty: 0 or >= 10)
    [analysis]      window_s, rest_speed_mm_s, min_rest_s, max_gap_s, lift_mm, ... (station.core.segment)
    [encoders]      optional: the robot's wheel log beside each video, <video stem><suffix>;
                    source = "csv" | "bag", suffix, unit = "rad" | "deg" | "ticks", ticks_per_rev,
                    time_offset_s, max_gap_s; a bag's topic, joints, find_offset, offset_window_s
    [ros]           optional: frame_id, truth_topic, odometry_topic (analyze --bag writes the truth)
    [applied_calibration]  an after set: the calibration the robot ran with (station calibrate
                    --toml writes it): from_set, date, method, c_left, c_right, f_lat, f_lon
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from station.core.calibrator import AppliedCalibration
from station.core.errors import InvalidValueError, NotEnoughDataError
from station.core.floor import FloorModel, FloorSurface
from station.core.kinematics import OMNI3_ANGLES_DEG, Drive, WheelModel
from station.core.marker import RobotMarker, marker_corners_xy
from station.core.measure import RunKind
from station.core.segment import SegmentParams
from station.core.tape import TapeDistance, WallDistance, solve_tape
from station.core.targets import DICTIONARY_SIZES, CornerRefinement, dictionary_size
from station.errors import ConfigError, InputFileError
from station.io.encoders import AngleUnit
from station.io.records import read_dataclass, to_plain
from station.io.tomlio import Table, dump_toml, load_toml


@dataclass(frozen=True)
class FloorMarkerConfig:
    """One surveyed floor marker: its centre (mm) and yaw (deg), or its four corners (mm)."""

    id: int
    x_mm: float | None = None
    y_mm: float | None = None
    yaw_deg: float = 0.0
    size_mm: float | None = None
    corners_mm: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        has_centre = self.x_mm is not None and self.y_mm is not None
        if self.corners_mm and has_centre:
            raise ValueError(f"floor marker {self.id}: give either x_mm and y_mm or corners_mm")
        if self.corners_mm and len(self.corners_mm) != 4:
            raise ValueError(f"floor marker {self.id}: corners_mm needs 4 corners")


@dataclass(frozen=True)
class FloorPointConfig:
    """A surveyed floor point (a tape cross, a tile's corner) where it lies in the survey's image:
    its floor position (mm) and its pixel position (px, the survey image's own, with the lens's
    distortion), for ``station survey`` of that image when floor markers cannot be laid."""

    x_mm: float
    y_mm: float
    u_px: float
    v_px: float


@dataclass(frozen=True)
class FloorHeightConfig:
    """A measured height of the floor (a level, a laser line) at the floor point x_mm, y_mm: z_mm
    from any datum, the same for all of them."""

    x_mm: float
    y_mm: float
    z_mm: float


# An ordinary lab floor, for a lab that says nothing of its own: within 3 mm of the markers'
# plane under the working area, and 4 mm per metre at its steepest (DIN 18202's floors).
DEFAULT_FLATNESS_MM = 3.0
DEFAULT_SLOPE_MM_PER_M = 4.0


@dataclass(frozen=True)
class FloorConfig:
    """``[floor]``: the floor markers' dictionary and size (mm), the surveyed plane's height and
    the distance (mm) beyond which a marker's position is named as disagreeing; ``points``:
    surveyed points typed in with their pixel positions in the survey image.
    """

    markers: tuple[FloorMarkerConfig, ...] = ()
    points: tuple[FloorPointConfig, ...] = ()
    dictionary: str = "DICT_4X4_50"
    size_mm: float = 150.0
    z_mm: float = 0.0            # height of the surveyed plane (the floor)
    outlier_mm: float = 8.0      # a marker further than this from the others' fit is named
    position_sigma_mm: float = 0.5   # how well each marker's position was measured (a tape: 0.3-1)
    # How far (either way) and how steeply the floor under the working area departs from the
    # markers' plane, as a straightedge or a laser line shows it; None: an ordinary lab floor's
    # (DEFAULT_FLATNESS_MM, DEFAULT_SLOPE_MM_PER_M), and the station says it assumed them.
    flatness_mm: float | None = None
    slope_mm_per_m: float | None = None
    # Measured heights, from any datum (a laser level's): the station measures them from the
    # floor markers' mean height, read off the surface (FloorSurface.levelled).
    heights: tuple[FloorHeightConfig, ...] = ()
    heights_sigma_mm: float = 0.5    # how well each height was measured (a laser line: 0.5)
    # A survey by tape distances between marker centres (core.tape), instead of coordinates: the
    # frame's origin at one marker, +x toward another, +y on the side of a third.
    distances: tuple[TapeDistance, ...] = ()
    distance_sigma_mm: float = 0.5   # how well each distance was taped
    # Optional: some markers' perpendicular distances to one straight line (a wall's foot).
    wall: tuple[WallDistance, ...] = ()
    origin: int | None = None
    x_toward: int | None = None
    left: int | None = None

    @property
    def flatness_assumed(self) -> bool:
        """Whether nothing was said of the floor, and an ordinary lab floor's flatness is assumed."""
        return self.flatness_mm is None and self.slope_mm_per_m is None and not self.heights

    @cached_property
    def surface(self) -> FloorSurface | None:
        """The measured heights as a surface, levelled to the floor markers' mean height (the
        survey's z = 0 is the floor where its markers lie); None without heights. Raises
        NotEnoughDataError for heights that span no surface."""
        if not self.heights:
            return None
        surface = FloorSurface(tuple((h.x_mm, h.y_mm, h.z_mm) for h in self.heights), self.heights_sigma_mm)
        centres = [xy.mean(axis=0) for xy in self._corners_xy().values()]
        return surface.levelled(np.array(centres).reshape(-1, 2))

    def model(self, height_sigma_mm: float) -> FloorModel:
        """The floor and the marker's height as core.floor weighs them (``height_sigma_mm``: the
        marker height's). Raises NotEnoughDataError for heights that span no surface."""
        return FloorModel(DEFAULT_FLATNESS_MM if self.flatness_mm is None else self.flatness_mm,
                          DEFAULT_SLOPE_MM_PER_M if self.slope_mm_per_m is None else self.slope_mm_per_m,
                          height_sigma_mm, self.surface)

    def _corners_xy(self) -> dict[int, NDArray[np.float64]]:
        out: dict[int, NDArray[np.float64]] = {}
        for m in self.markers:
            if m.corners_mm:
                out[m.id] = np.asarray(m.corners_mm, dtype=np.float64)
            else:
                assert m.x_mm is not None and m.y_mm is not None
                out[m.id] = marker_corners_xy(m.x_mm, m.y_mm, np.radians(m.yaw_deg),
                                              m.size_mm or self.size_mm)
        return out

    def corners_mm(self) -> dict[int, NDArray[np.float64]]:
        """Surveyed corners of each marker, (4, 3), OpenCV's corner order, floor frame: on the
        plane z_mm, or where measured heights put the floor under each corner."""
        surface = self.surface
        out: dict[int, NDArray[np.float64]] = {}
        for i, xy in self._corners_xy().items():
            z = np.full(4, self.z_mm) if surface is None else \
                self.z_mm + np.array([surface.height_mm(float(x), float(y)) for x, y in xy])
            out[i] = np.column_stack([xy, z])
        return out


@dataclass(frozen=True)
class RobotConfig:
    """``[robot]``: the robot's kinematics and nominal geometry (mm).

    A differential drive (the default) gives its two wheel diameters and the FULL wheel
    separation b; a three-wheel omni robot its wheel diameters, their distance from the centre
    and their angles round it; a mecanum robot its four diameters (front-left, front-right,
    rear-left, rear-right) and its half length and half width between the wheels' contacts.
    """

    wheel_diameter_left_mm: float = 0.0
    wheel_diameter_right_mm: float = 0.0
    wheel_separation_mm: float = 0.0   # full distance between the wheels; the paper's l is half of it
    name: str = ""               # needed when the arena holds several robots ([[robots]])
    kinematics: Drive = Drive.DIFFERENTIAL
    wheel_diameters_mm: tuple[float, ...] = ()      # omni3 (3) or mecanum (4)
    wheel_distance_mm: float = 0.0                  # omni3: each wheel's distance from the centre
    wheel_angles_deg: tuple[float, ...] = OMNI3_ANGLES_DEG   # omni3: where the wheels sit, from forward
    half_length_mm: float = 0.0                     # mecanum: centre to the front (and rear) axle
    half_width_mm: float = 0.0                      # mecanum: centre to the wheels' contact line

    def model(self) -> WheelModel:
        """The nominal wheels (core.kinematics), which the robot plans and dead-reckons with."""
        if self.kinematics is Drive.DIFFERENTIAL:
            return WheelModel(Drive.DIFFERENTIAL, (self.wheel_diameter_left_mm, self.wheel_diameter_right_mm),
                              self.wheel_separation_mm)
        if self.kinematics is Drive.OMNI3:
            return WheelModel(Drive.OMNI3, self.wheel_diameters_mm, self.wheel_distance_mm,
                              self.wheel_angles_deg)
        return WheelModel(Drive.MECANUM, self.wheel_diameters_mm, self.half_length_mm + self.half_width_mm)

    @property
    def span_mm(self) -> float:
        """How wide the robot stands on its wheels (b; twice the wheel distance; the wheelbase's
        diagonal): a turn on the spot keeps its centre within half of it."""
        if self.kinematics is Drive.DIFFERENTIAL:
            return self.wheel_separation_mm
        if self.kinematics is Drive.OMNI3:
            return 2.0 * self.wheel_distance_mm
        return 2.0 * math.hypot(self.half_length_mm, self.half_width_mm)


@dataclass(frozen=True)
class OtherRobot:
    """``[[robots]]``: a further robot in the same arena, with its own target and geometry.

    ``set``: the set its runs go to (default: the session's set and the robot's name,
    ``before-beta``); its encoder log is ``<video stem>.<name><suffix>``;
    ``applied_calibration``: what it runs with in an after set (the top-level table is the
    first robot's).
    """

    name: str
    robot_marker: RobotMarker
    robot: RobotConfig
    set: str = ""
    applied_calibration: AppliedCalibration | None = None


@dataclass(frozen=True)
class ProtocolConfig:
    """``[protocol]``: what each run drives, and its commanded length L (mm)."""

    kind: RunKind = RunKind.STRAIGHT
    length_mm: float = 1500.0
    # An omni or mecanum robot: the directions its translations drive in (deg in the robot's
    # frame, 0 forward, 90 left); each run's is read from its path and named as the nearest.
    directions_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
    turn_deg: float = 360.0    # its rotations' commanded turn, either way


@dataclass(frozen=True)
class DetectorConfig:
    """``[detector]``: the corner refinement of the ArUco detector."""

    corner_refinement: CornerRefinement = CornerRefinement.CONTOUR


class LensRefinement(enum.Enum):
    """Whether each session refines the lens with its own evidence (core.bundle)."""

    SESSION = "session"   # board views, floor markers and rests in one bundle adjustment
    OFF = "off"           # the camera file's lens as it is


@dataclass(frozen=True)
class RosConfig:
    """``[ros]``: how the ground truth is written for ROS tools (``analyze --bag``): the frame
    its poses are in (the floor's), its topic, and the robot's own odometry topic copied beside
    it from the robot's bag."""

    frame_id: str = "floor"
    truth_topic: str = "/ground_truth"
    odometry_topic: str = "/odom"


@dataclass(frozen=True)
class LensConfig:
    """``[lens]``: the session's self-calibration, and the mapping uncertainty it must reach."""

    refine: LensRefinement = LensRefinement.SESSION
    max_sigma_mm: float = 1.0     # refuse a video whose expected mapping error over its
                                  # working area (1 sigma, marker plane) is above this
    bootstrap: int = 0            # resampled refits that check the covariance (0: analytic only;
                                  # 30 is a fair check, about a second each)


class EncoderSource(enum.Enum):
    """Where the robot's wheel log is: a CSV, or a ROS bag's joint states."""

    CSV = "csv"
    BAG = "bag"


@dataclass(frozen=True)
class EncoderConfig:
    """``[encoders]``: the robot's wheel log beside each video, and how to read it.

    A CSV (``source = "csv"``, ``<video stem>.encoders.csv``) is on the video's clock once
    ``time_offset_s`` is added. A ROS bag (``source = "bag"``, ``<video stem>.bag``: a ROS 1 file,
    a ROS 2 folder, ``.mcap`` or ``.db3``) gives the wheels as ``topic``'s JointState ``joints``
    (left, right) on the robot's clock, whose offset to the video's is found from the motion
    (``joints = []``: the robot's own odometry, ``[ros] odometry_topic``, instead of its joints)
    (``find_offset``, the default for a bag): searched everywhere, or with ``offset_window_s``
    within that much of ``time_offset_s``."""

    source: EncoderSource = EncoderSource.CSV
    suffix: str | None = None        # None: ".encoders.csv" for a CSV, ".bag" for a bag
    unit: AngleUnit = AngleUnit.RAD
    ticks_per_rev: float | None = None
    time_offset_s: float = 0.0      # video time = log time + offset
    max_gap_s: float = 0.25
    topic: str = "/joint_states"
    joints: tuple[str, ...] = ("left_wheel_joint", "right_wheel_joint")
    find_offset: bool | None = None      # None: for a bag, not for a CSV
    offset_window_s: float | None = None

    @property
    def file_suffix(self) -> str:
        if self.suffix is not None:
            return self.suffix
        return ".bag" if self.source is EncoderSource.BAG else ".encoders.csv"

    @property
    def finds_offset(self) -> bool:
        return self.source is EncoderSource.BAG if self.find_offset is None else self.find_offset

    def log_for(self, video: Path) -> Path:
        """The encoder log of ``video``: ``<video stem><suffix>`` beside it."""
        return video.with_name(video.stem + self.file_suffix)


@dataclass(frozen=True)
class FleetMember:
    """One robot of the arena: its name, its own config, and the set its runs go to (``set_in``)."""

    name: str
    cfg: StationConfig
    set: str = ""       # [[robots]] set; empty: the session's set and the robot's name
    alone: bool = False  # the only robot: its runs keep the session's set

    def set_in(self, session_set: str) -> str:
        """The set this robot's runs go to when the session's videos are in ``session_set``."""
        if self.alone:
            return session_set
        return self.set or f"{session_set}-{self.name}"


@dataclass(frozen=True)
class StationConfig:
    """The whole of ``station.toml``; ``[analysis]`` holds :class:`SegmentParams`."""

    camera_file: str
    robot_marker: RobotMarker
    floor: FloorConfig
    robot: RobotConfig
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    lens: LensConfig = field(default_factory=LensConfig)
    analysis: SegmentParams = field(default_factory=SegmentParams)
    encoders: EncoderConfig | None = None
    ros: RosConfig = field(default_factory=RosConfig)
    applied_calibration: AppliedCalibration | None = None
    set: str = ""
    robots: tuple[OtherRobot, ...] = ()
    path: Path = field(default=Path("station.toml"), compare=False, metadata={"toml": False})

    def fleet(self) -> list[FleetMember]:
        """Every robot in the arena, this config's own first: each with a config of its own
        (its target, geometry and encoder log, ``<video stem>.<name><suffix>``; no other robots)."""
        if not self.robots:
            return [FleetMember(self.robot.name, self, alone=True)]
        first = replace(self, robots=())
        members = [(self.robot.name, first.robot_marker, first.robot, "", first.applied_calibration)]
        members += [(r.name, r.robot_marker, replace(r.robot, name=r.name), r.set, r.applied_calibration)
                    for r in self.robots]
        out = []
        for name, marker, robot, set_name, applied in members:
            enc = None if self.encoders is None else \
                replace(self.encoders, suffix=f".{name}{self.encoders.file_suffix}")
            own = replace(first, robot_marker=marker, robot=robot, encoders=enc, applied_calibration=applied)
            out.append(FleetMember(name, own, set_name))
        return out

    @property
    def camera_path(self) -> Path:
        p = Path(self.camera_file)
        return p if p.is_absolute() else self.path.parent / p

    def floor_points(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The typed survey points: floor positions (N, 3) mm and their pixels (N, 2)."""
        pts = self.floor.points
        world = np.array([[q.x_mm, q.y_mm, self.floor.z_mm] for q in pts], dtype=np.float64).reshape(-1, 3)
        pixels = np.array([[q.u_px, q.v_px] for q in pts], dtype=np.float64).reshape(-1, 2)
        return world, pixels

    def floor_corners_mm(self) -> dict[int, NDArray[np.float64]]:
        """Surveyed corners of each floor marker, (4, 3), OpenCV's corner order, floor frame."""
        return self.floor.corners_mm()


def config_snapshots(path: Path, cfg: StationConfig) -> dict[Path, dict[str, Any]]:
    """The snapshots the run log keeps of a config, keyed as results name them (``member_key``):
    the config itself, and with several robots each robot's own (its target and geometry, as
    its set's calibration reads them)."""
    out = {path: snapshot(cfg)}
    if cfg.robots:
        out |= {member_key(path, m.name): snapshot(m.cfg) for m in cfg.fleet()}
    return out


def member_key(path: Path, robot: str) -> Path:
    """The key of one robot's config snapshot, of the arena config ``path``."""
    return path.with_name(f"{path.name}#{robot}")


def _check_target(rm: RobotMarker, where: str, path: Path) -> None:
    """One robot's target: its dictionary, and each marker's id, side and height."""
    if rm.dictionary not in DICTIONARY_SIZES:
        raise ConfigError(path, f"[{where}.dictionary] unknown ArUco dictionary {rm.dictionary!r}")
    for i, m in enumerate(rm.markers):
        def named(name: str, i: int = i) -> str:
            return f"[{where}.{name}]" if i == 0 else f"[{where}.others] entry {i}: {name}"

        if not 0 <= m.id < dictionary_size(rm.dictionary):
            raise ConfigError(path, f"{named('id')} {m.id} is not in {rm.dictionary}")
        if m.size_mm <= 0:
            raise ConfigError(path, f"{named('size_mm')} must be positive")
        # Zero is a height: a tag on a low platform, a sheet on the floor.
        if not 0 <= m.height_mm < 10_000:
            raise ConfigError(path, f"{named('height_mm')} = {m.height_mm:g}: the marker's plane above the "
                                    "floor, mm, zero or more (0 for a marker lying on the floor)")
        if not abs(m.yaw_deg) <= 360:
            raise ConfigError(path, f"{named('yaw_deg')} = {m.yaw_deg:g}: the marker's turn on the robot, "
                                    "degrees, within -360 to 360")
    if len(set(rm.ids)) != len(rm.ids):
        raise ConfigError(path, f"[{where}] the target's marker ids repeat: {sorted(rm.ids)}")
    if not 0 <= rm.quiet_zone_mm < rm.size_mm:
        raise ConfigError(path, f"[{where}.quiet_zone_mm] = {rm.quiet_zone_mm:g}: the white margin round the "
                                "printed marker, mm, zero or more and less than its side")
    if not (math.isfinite(rm.height_sigma_mm) and 0 < rm.height_sigma_mm < 100):
        raise ConfigError(path, f"[{where}.height_sigma_mm] = {rm.height_sigma_mm:g}: how well height_mm was "
                                "measured, mm, positive (a ruler on the top plate: 1, a height gauge: 0.2)")
    size_sd = rm.size_sigma_mm
    if not 0 < size_sd < rm.size_mm / 10:
        raise ConfigError(path, f"[{where}.size_sigma_mm] = {size_sd:g}: how well the printed side was "
                                "measured, mm, positive and well under the side (a ruler: 0.2)")


GEOMETRY_KEYS = {
    Drive.DIFFERENTIAL: ("wheel_diameter_left_mm", "wheel_diameter_right_mm", "wheel_separation_mm"),
    Drive.OMNI3: ("wheel_diameters_mm", "wheel_distance_mm"),
    Drive.MECANUM: ("wheel_diameters_mm", "half_length_mm", "half_width_mm"),
}


def _check_robot(r: RobotConfig, where: str, path: Path) -> None:
    """One robot's geometry: the keys its kinematics needs, each positive, and no other's."""
    needed = GEOMETRY_KEYS[r.kinematics]
    for drive, keys in GEOMETRY_KEYS.items():
        for key in keys:
            if drive is not r.kinematics and key not in needed and getattr(r, key):
                raise ConfigError(path, f"[{where}.{key}] is for a {drive.value} robot; this one has "
                                        f"kinematics = \"{r.kinematics.value}\" (it needs "
                                        f"{', '.join(needed)})")
    wheels = len(r.kinematics.wheel_names)
    for key in needed:
        value = getattr(r, key)
        if key == "wheel_diameters_mm":
            if len(value) != wheels or not all(d > 0 for d in value):
                names = ", ".join(r.kinematics.wheel_names)
                raise ConfigError(path, f"[{where}.{key}] = {list(value)}: a {r.kinematics.value} robot "
                                        f"needs {wheels} positive diameters ({names})")
        elif value <= 0:
            raise ConfigError(path, f"[{where}.{key}] must be positive (needed by kinematics = "
                                    f"\"{r.kinematics.value}\")")
    if r.kinematics is Drive.OMNI3 and len(r.wheel_angles_deg) != 3:
        raise ConfigError(path, f"[{where}.wheel_angles_deg] needs the three wheels' angles round the centre")


# A floor marker's side, and the survey plane's height, in mm: within a room.
ROOM_MM = 10_000.0


def _check_floor(f: FloorConfig, path: Path) -> None:
    """The floor markers' side and plane, the survey's outlier threshold, the floor's flatness,
    slope and measured heights."""
    if not 0 < f.size_mm < ROOM_MM:
        raise ConfigError(path, f"[floor.size_mm] = {f.size_mm:g}: the floor markers' printed side, mm, "
                                "positive (the sheets of station targets: 150)")
    for m in f.markers:
        if m.size_mm is not None and not 0 < m.size_mm < ROOM_MM:
            raise ConfigError(path, f"[floor.markers] id {m.id}: size_mm = {m.size_mm:g}: its printed side, "
                                    "mm, positive")
        if not abs(m.yaw_deg) <= 360:
            raise ConfigError(path, f"[floor.markers] id {m.id}: yaw_deg = {m.yaw_deg:g}: its turn on the "
                                    "floor, degrees, within -360 to 360")
    if not abs(f.z_mm) < ROOM_MM:
        raise ConfigError(path, f"[floor.z_mm] = {f.z_mm:g}: the surveyed plane's height, mm (the floor: 0)")
    if not f.outlier_mm > 0:
        raise ConfigError(path, f"[floor.outlier_mm] = {f.outlier_mm:g}: how far a floor marker may sit from "
                                "where the others put it before it is named, mm, positive (8)")
    bounds = (("flatness_mm", f.flatness_mm, "how far the floor departs from the markers' plane",
               DEFAULT_FLATNESS_MM),
              ("slope_mm_per_m", f.slope_mm_per_m, "how steep it is against that plane",
               DEFAULT_SLOPE_MM_PER_M))
    for key, value, what, ordinary in bounds:
        if value is not None and not (math.isfinite(value) and 0 <= value < 1000):
            raise ConfigError(path, f"[floor.{key}] = {value:g}: {what}, zero or more (an ordinary lab "
                                    f"floor: {ordinary:g})")
    if not (math.isfinite(f.heights_sigma_mm) and f.heights_sigma_mm > 0):
        raise ConfigError(path, f"[floor.heights_sigma_mm] = {f.heights_sigma_mm:g}: how well each height "
                                "was measured, mm, positive (a laser line: 0.5)")
    for i, h in enumerate(f.heights):
        if not all(math.isfinite(v) for v in (h.x_mm, h.y_mm, h.z_mm)) or abs(h.z_mm) > 1000:
            raise ConfigError(path, f"[[floor.heights]] entry {i + 1}: ({h.x_mm:g}, {h.y_mm:g}, {h.z_mm:g}) "
                                    "mm is not a floor point with its height (mm, from the level's datum)")
    if f.heights:
        try:
            f.surface   # noqa: B018  (its fit refuses heights that span no surface; kept for later)
        except NotEnoughDataError as e:
            raise ConfigError(path, f"[[floor.heights]]: {e}") from None


def _check(cfg: StationConfig, path: Path) -> None:
    if cfg.floor.dictionary not in DICTIONARY_SIZES:
        raise ConfigError(path, f"[floor.dictionary] unknown ArUco dictionary {cfg.floor.dictionary!r}")
    if not cfg.floor.markers and len(cfg.floor.points) < 4:
        raise ConfigError(path, f"[floor] has no markers and {len(cfg.floor.points)} points: survey at least "
                                "two floor markers ([[floor.markers]]) or four points ([[floor.points]], "
                                "x_mm, y_mm, u_px, v_px)")
    ids = [m.id for m in cfg.floor.markers]
    for m in cfg.floor.markers:
        if not m.corners_mm and (m.x_mm is None or m.y_mm is None):
            raise ConfigError(path, f"[[floor.markers]] id {m.id} has no position: give x_mm and y_mm, "
                                    "corners_mm, or tape distances to it ([[floor.distances]])")
        if not 0 <= m.id < dictionary_size(cfg.floor.dictionary):
            raise ConfigError(path, f"[floor.markers] id {m.id} is not in {cfg.floor.dictionary} (ids 0 to "
                                    f"{dictionary_size(cfg.floor.dictionary) - 1})")
    if len(set(ids)) != len(ids):
        raise ConfigError(path, f"[floor.markers] ids repeat: {sorted(ids)}")
    if cfg.robots and not cfg.robot.name:
        raise ConfigError(path, "[robot.name] is needed when [[robots]] names more robots: every robot in "
                                "the arena is named, its runs go to sets of its name")
    fleet = cfg.fleet()
    names = [m.name for m in fleet]
    if len(set(names)) != len(names):
        raise ConfigError(path, f"[[robots]] names repeat: {sorted(names)}")
    taken: dict[tuple[str, int], str] = {(cfg.floor.dictionary, i): "a floor marker's" for i in ids}
    for i, member in enumerate(fleet):
        where = "robot_marker" if i == 0 else f"robots] entry {i} ({member.name}) [robot_marker"
        rm, r = member.cfg.robot_marker, member.cfg.robot
        _check_target(rm, where, path)
        for marker_id in rm.ids:
            other = taken.get((rm.dictionary, marker_id))
            if other is not None:
                # Two markers of one id in view: a robot's pose could be taken from another's marker.
                raise ConfigError(path, f"[{where}] id {marker_id} is {other} id too")
            taken[(rm.dictionary, marker_id)] = f"robot {member.name}'s" if member.name else \
                "a robot marker's"
        _check_robot(r, "robot" if i == 0 else f"robots] entry {i} ({member.name}) [robot", path)
    if cfg.floor.position_sigma_mm <= 0:
        raise ConfigError(path, "[floor.position_sigma_mm] must be positive (how well the tape measured)")
    _check_floor(cfg.floor, path)
    if cfg.lens.max_sigma_mm <= 0:
        raise ConfigError(path, "[lens.max_sigma_mm] must be positive")
    if cfg.lens.bootstrap != 0 and not 10 <= cfg.lens.bootstrap <= 1000:
        raise ConfigError(path, f"[lens.bootstrap] = {cfg.lens.bootstrap}: 0 (none) or 10 to 1000 resampled "
                                "refits (fewer say nothing of a spread)")
    if cfg.protocol.length_mm <= 0:
        raise ConfigError(path, "[protocol.length_mm] must be positive")
    holonomic = cfg.robot.kinematics.holonomic
    if cfg.protocol.kind.holonomic and not holonomic:
        raise ConfigError(path, f"[protocol.kind] = \"{cfg.protocol.kind.value}\" is for an omni or mecanum "
                                "robot; [robot] kinematics is differential (a differential drive runs "
                                "\"straight\")")
    if holonomic and (not cfg.protocol.directions_deg or cfg.protocol.turn_deg <= 0):
        raise ConfigError(path, "[protocol] directions_deg needs at least one direction and turn_deg must be "
                                "positive")
    enc = cfg.encoders
    if enc is not None and enc.unit is AngleUnit.TICKS and not (enc.ticks_per_rev and enc.ticks_per_rev > 0):
        raise ConfigError(path, "[encoders.ticks_per_rev] must be given and positive when unit = \"ticks\"")
    if enc is not None and enc.ticks_per_rev is not None and not enc.ticks_per_rev > 0:
        raise ConfigError(path, f"[encoders.ticks_per_rev] = {enc.ticks_per_rev:g}: the encoder's counts a "
                                "wheel turn, positive")
    if enc is not None and not enc.max_gap_s >= 0:
        raise ConfigError(path, f"[encoders.max_gap_s] = {enc.max_gap_s:g}: the longest stretch without a "
                                "reading that is bridged, s, zero or more")
    for key in ("truth_topic", "odometry_topic"):
        if not _topic(getattr(cfg.ros, key)):
            raise ConfigError(path, f"[ros.{key}] = {getattr(cfg.ros, key)!r}: a ROS topic name, such as "
                                    "\"/ground_truth\"")
    if not cfg.ros.frame_id.strip() or cfg.ros.frame_id.startswith("/"):
        raise ConfigError(path, f"[ros.frame_id] = {cfg.ros.frame_id!r}: a TF frame name, such as \"floor\"")
    if enc is not None and enc.offset_window_s is not None and not enc.offset_window_s > 0:
        raise ConfigError(path, f"[encoders.offset_window_s] = {enc.offset_window_s:g}: how far from "
                                "time_offset_s the clocks' offset is searched, s, positive")
    if enc is not None and enc.source is EncoderSource.BAG:
        wheels = cfg.robot.model().wheels
        named = [j for j in enc.joints if j.strip()]
        if enc.joints and (len(named) != wheels or len(set(named)) != wheels):
            raise ConfigError(path, f"[encoders.joints] = {list(enc.joints)}: the {wheels} wheels' joint "
                                    "names in the bag's JointState messages, each once, in the robot's order "
                                    "(or [] for the robot's own odometry, [ros] odometry_topic, instead)")
        if not _topic(enc.topic):
            raise ConfigError(path, f"[encoders.topic] = {enc.topic!r}: a ROS topic name, such as "
                                    "\"/joint_states\"")


def _topic(name: str) -> bool:
    """Whether ``name`` is a ROS topic name: a slash, then letters, digits, _ and /."""
    return len(name) > 1 and name[0] == "/" and all(c.isalnum() or c in "_/" for c in name)


# What ``station track`` takes for a robot the config does not describe: tracking a marker
# needs none, and this geometry only shapes how the motions are told apart, which it does not
# report.
TRACKING_ROBOT = {"wheel_diameter_left_mm": 100.0, "wheel_diameter_right_mm": 100.0,
                  "wheel_separation_mm": 300.0}


def load_config(path: Path, *, tracking: bool = False) -> StationConfig:
    """Read and validate ``station.toml``; every problem names the file and the key.
    ``tracking``: for ``station track``, which needs no ``[robot]``."""
    data = load_toml(path)
    if tracking and "robot" not in data:
        data = {**data, "robot": dict(TRACKING_ROBOT)}
    root = Table(data, path)
    if "floor" not in root:   # the first thing footage from another lab lacks: say what will do
        raise ConfigError(path, "missing required table [floor]: the floor markers as the lab measured "
                                "them ([[floor.markers]] id, x_mm, y_mm), or, for footage without floor "
                                "markers, four or more floor points typed with their pixels in one image "
                                "([[floor.points]] x_mm, y_mm, u_px, v_px), solved once with `station survey "
                                "IMAGE --out survey.toml` and given to analyze as `--survey survey.toml`")
    cfg = read_dataclass(StationConfig, root)
    cfg = StationConfig(**{**cfg.__dict__, "path": path.resolve()})
    cfg = replace(cfg, floor=_taped(cfg.floor, path))
    _check(cfg, path)
    return cfg


def _taped(f: FloorConfig, path: Path) -> FloorConfig:
    """The floor with its markers placed by the tape distances, when it gives distances; the
    positions' uncertainty, as the distances leave it, becomes the survey's stated sigma."""
    if not (math.isfinite(f.distance_sigma_mm) and f.distance_sigma_mm > 0):   # given distances or not
        raise ConfigError(path, f"[floor.distance_sigma_mm] = {f.distance_sigma_mm:g}: how well each "
                                "distance was taped, mm, positive (a tape: 0.5)")
    if not f.distances:
        if f.wall:
            raise ConfigError(path, "[[floor.wall]] gives distances to a wall, but there are no "
                                    "[[floor.distances]] between the markers to solve them with")
        return f
    where = "[[floor.distances]]" + (" and [[floor.wall]]" if f.wall else "")
    if f.origin is None or f.x_toward is None or f.left is None:
        raise ConfigError(path, f"{where} needs the frame they put the markers in: [floor] origin (the "
                                "marker at 0, 0), x_toward (a marker on +x) and left (a marker on the +y "
                                "side)")
    typed = [m.id for m in f.markers if m.x_mm is not None or m.corners_mm]
    if typed:
        raise ConfigError(path, f"floor marker(s) {', '.join(map(str, typed))} have coordinates as well as "
                                f"{where}: give the markers' positions one way, coordinates or distances")
    try:
        tape = solve_tape(f.distances, origin=f.origin, toward=f.x_toward, left=f.left,
                          sigma_mm=f.distance_sigma_mm, wall=f.wall)
    except (InvalidValueError, NotEnoughDataError) as err:
        raise ConfigError(path, f"{where}: {err}") from None
    listed = {m.id: m for m in f.markers}
    markers = tuple(replace(listed.get(i, FloorMarkerConfig(i)), x_mm=round(x, 3), y_mm=round(y, 3))
                    for i, (x, y) in sorted(tape.positions_mm.items()))
    unplaced = sorted(set(listed) - set(tape.positions_mm))
    if unplaced:
        raise ConfigError(path, f"floor marker(s) {', '.join(map(str, unplaced))} have no distance in "
                                f"{where}")
    sigma = float(np.sqrt(np.mean(np.square(list(tape.position_sigma_mm.values())))))
    return replace(f, markers=markers, position_sigma_mm=max(sigma, 1e-3))


@dataclass(frozen=True)
class StoredConfig:
    """The parts of a config snapshot in the run log that a set's calibration and its report
    read, with this module's defaults for whatever the snapshot left out (a snapshot keeps only
    what was set; runs imported from another instrument have no ``[floor]``)."""

    robot: RobotConfig
    protocol: ProtocolConfig
    floor: FloorConfig
    applied_calibration: AppliedCalibration | None


def read_snapshot(data: dict[str, Any], where: str) -> StoredConfig:
    """A config snapshot of the run log as values (``where``: which snapshot, for the errors)."""
    def table(key: str) -> Table:
        return Table(data.get(key) or {}, Path(where), key)

    applied = data.get("applied_calibration")
    return StoredConfig(read_dataclass(RobotConfig, table("robot")),
                        read_dataclass(ProtocolConfig, table("protocol")),
                        read_dataclass(FloorConfig, table("floor")),
                        None if applied is None else read_dataclass(AppliedCalibration,
                                                                    table("applied_calibration")))


def load_applied_calibration(path: Path) -> AppliedCalibration:
    """The ``[applied_calibration]`` table of a file (what ``station calibrate --toml`` writes)."""
    root = Table(load_toml(path), path)
    table = root.table("applied_calibration")
    return read_dataclass(AppliedCalibration, table)


def snapshot(cfg: StationConfig) -> dict[str, Any]:
    """The config as plain data, to store beside every result it produced."""
    data = to_plain(cfg)
    data.pop("path", None)
    return {k: v for k, v in data.items() if v not in (None, "")}


def save_config(cfg: StationConfig | dict[str, Any], path: Path, *, header: str = "",
                defaults: bool = True) -> None:
    """Write a config (or its snapshot) as a station.toml; ``defaults`` False writes only the
    keys that differ from their defaults, as a lab types a config."""
    if isinstance(cfg, StationConfig):
        data = snapshot(cfg) if defaults else {
            k: v for k, v in to_plain(cfg, defaults=False).items() if k != "path" and v not in (None, "", {})}
    else:
        data = cfg
    dump_toml(_drop_none(data), path, header=header)


def _drop_none(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _drop_none(x) for k, x in v.items() if x is not None and x not in ((), [])}
    if isinstance(v, list):
        return [_drop_none(x) for x in v]
    return v


def resolved(path: Path) -> Path:
    """``path`` made absolute, its links followed; a link that leads back to itself is an
    :class:`InputFileError` naming it (Python raises RuntimeError or ELOOP there)."""
    try:
        return path.resolve()
    except (RuntimeError, OSError) as err:
        raise InputFileError(path, f"cannot be followed: a symbolic link that leads back to itself ({err})") \
            from err


def find_config(start: Path, explicit: Path | None = None) -> Path:
    """``explicit`` if given, else ``station.toml`` in ``start`` (a file's folder) or a folder above.

    Raises :class:`InputFileError` when there is none.
    """
    if explicit is not None:
        return resolved(explicit)
    here = start if start.is_dir() else start.parent
    for folder in (here.resolve(), *here.resolve().parents):
        candidate = folder / "station.toml"
        if candidate.is_file():
            return candidate
    raise InputFileError(start, "no station.toml here or in a folder above; give one with --config")
