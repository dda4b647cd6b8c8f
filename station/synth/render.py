"""Render a scene to disk: the session video, the calibration clip, the truth, ``station.toml``.

Layout of ``OUTDIR``::

    session.mp4            the robot's runs and carry-backs
    calibration/charuco.mp4, calibration/board.toml
    station.toml           what the lab would have written (camera_file = "camera.toml")
    truth/truth.json       true camera, actual robot geometry, every run's start and stop pose
    truth/frames.csv       the axle-midpoint pose at every written frame
    truth/encoders.csv     cumulative wheel angles at 100 Hz (what the robot's encoders logged)
    session.encoders.csv   the same in whole ticks, when the scene's robot logs its encoders
    truth/camera_true.toml the true lens, in the format of station calibrate-camera
    cameras/NAME/          each further camera of the scene ([[more_cameras]]): its session.mp4
                           (its own clock, from 0 at its first frame), truth/frames.csv (the
                           poses at its frames, with the session's time of each: session_t_s)
                           and truth/camera_true.toml (its lens); truth.json lists them all
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from station import __version__
from station.core.camera import Camera, Intrinsics, Pose, rodrigues
from station.core.kinematics import Drive, dead_reckon
from station.core.marker import OtherMarker, RobotMarker
from station.core.targets import CharucoSpec
from station.errors import InputFileError
from station.io.camerafile import intrinsics_to_dict, pose_to_dict, read_intrinsics, save_camera
from station.io.config import (
    EncoderConfig,
    EncoderSource,
    FloorConfig,
    FloorHeightConfig,
    FloorMarkerConfig,
    OtherRobot,
    ProtocolConfig,
    RobotConfig,
    StationConfig,
    save_config,
)
from station.io.encoders import AngleUnit
from station.io.records import to_plain
from station.io.rosbag import write_robot_bag
from station.io.targetfile import load_board, targets_dir
from station.io.tomlio import Table, dump_toml, load_toml
from station.io.video import VideoWriter
from station.synth.imaging import Sensor
from station.synth.raycast import Background, BoardPainter, RayGrid, RobotPainter, background, ray_grid
from station.synth.scene import BagSpec, CameraSpec, LabInputsSpec, RobotSpec, SceneSpec, ViewSpec
from station.synth.timeline import Phase, SessionTrack, build_session

log = logging.getLogger(__name__)
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class RenderedScene:
    out_dir: Path
    video: Path
    calibration_clip: Path | None
    frames: int
    camera: Camera


def load_rendered(out_dir: Path) -> RenderedScene:
    """A scene rendered earlier, with its true camera read back from the truth file."""
    path = out_dir / "truth" / "truth.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise InputFileError(path, "not found: is this a folder written by station synth?") from err
    except json.JSONDecodeError as err:
        raise InputFileError(path, f"not valid JSON ({err})") from err
    k = read_intrinsics(Table(data["camera"]["intrinsics"], path, "camera.intrinsics"))
    pose = data["camera"]["pose"]
    camera = Camera(k, Pose.from_rvec_tvec(np.array(pose["rvec"]), np.array(pose["tvec_mm"])))
    clip = out_dir / data["scene"]["calibration_clip"].get("folder", "calibration") / "charuco.mp4"
    with (out_dir / "truth" / "frames.csv").open(encoding="utf-8") as fh:
        frames = sum(1 for _ in fh) - 1
    return RenderedScene(out_dir, out_dir / "session.mp4", clip if clip.exists() else None, frames, camera)


def true_camera(spec: SceneSpec) -> Camera:
    return camera_of(spec.camera)


def camera_of(c: CameraSpec) -> Camera:
    """The true camera of a camera's spec: its lens, and its pose looking at ``look_at_mm``."""
    k = Intrinsics(c.width_px, c.height_px, c.fx, c.fy, c.cx, c.cy, c.dist)
    return Camera(k, Pose.look_at(np.array(c.position_mm), np.array(c.look_at_mm)))


def resolve_board(name: str, scene_dir: Path | None) -> Path:
    if name.endswith(".toml"):
        p = Path(name)
        return p if p.is_absolute() or scene_dir is None else scene_dir / p
    return targets_dir() / f"{name}.toml"


def render_scene(spec: SceneSpec, out_dir: Path, *, scene_dir: Path | None = None,
                 progress: Progress | None = None) -> RenderedScene:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "truth").mkdir(exist_ok=True)
    camera = true_camera(spec)
    grid = ray_grid(camera, spec.imaging.supersample)
    floor = background(grid, spec.floor)
    sessions = [build_session(robot, protocol, spec.applied_calibration if i == 0 else None)
                for i, (robot, protocol) in enumerate(spec.fleet())]
    video = out_dir / "session.mp4"
    n = _render_session(spec, camera, grid, floor, sessions, video, out_dir / "truth", progress)
    for i, view in enumerate(spec.more_cameras):
        _render_view(spec, view, sessions, out_dir / "cameras" / view.name, seed=spec.imaging.seed + 1 + i)
    clip = None
    if spec.calibration_clip.enabled:
        board_path = resolve_board(spec.calibration_clip.board, scene_dir)
        board = load_board(board_path)
        folder = out_dir / spec.calibration_clip.folder
        folder.mkdir(parents=True, exist_ok=True)
        dump_toml(load_toml(board_path), folder / "board.toml")
        clip = folder / "charuco.mp4"
        if spec.imaging.clip_supersample != spec.imaging.supersample:
            grid = ray_grid(camera, spec.imaging.clip_supersample, seed=1)
            floor = background(grid, spec.floor)
        render_calibration_clip(spec, camera, grid, floor, board, clip)
    _write_truth(spec, camera, sessions, out_dir)
    _write_station_toml(spec, out_dir / "station.toml")
    return RenderedScene(out_dir, video, clip, n, camera)


def frame_times(duration_s: float, fps: float, drop: tuple[int, ...]) -> list[tuple[int, float]]:
    n = math.floor(duration_s * fps) + 1
    dropped = set(drop)
    return [(k, k / fps) for k in range(n) if k not in dropped]


def _render_view(spec: SceneSpec, view: ViewSpec, sessions: list[SessionTrack], folder: Path, *,
                 seed: int) -> None:
    """A further camera's video of the same sessions, from ``view.start_s`` of the session on, at
    its own rate; its truth beside it (no wheel log: the robot logs once, for every camera)."""
    (folder / "truth").mkdir(parents=True, exist_ok=True)
    camera = camera_of(view.camera)
    grid = ray_grid(camera, spec.imaging.supersample)
    im = replace(spec.imaging, fps=view.fps, drop_frames=(), seed=seed)   # its own sensor's noise
    _render_frames(replace(spec, imaging=im), camera, grid, background(grid, spec.floor), sessions,
                   folder / "session.mp4", folder / "truth", None, start_s=view.start_s)
    save_camera(folder / "truth" / "camera_true.toml", camera.intrinsics,
                {"source": f"true lens of camera {view.name} of the rendered scene"})


def _render_session(spec: SceneSpec, camera: Camera, grid: RayGrid, background: Background,
                    sessions: list[SessionTrack], video: Path, truth_dir: Path,
                    progress: Progress | None) -> int:
    n = _render_frames(spec, camera, grid, background, sessions, video, truth_dir, progress)
    several = len(sessions) > 1
    for (robot, _), track in zip(spec.fleet(), sessions, strict=True):
        _write_wheels(robot, track, truth_dir, video, named=several)
        if spec.bag.format and not several:
            bag = video.with_name(video.stem + spec.bag.suffix)
            write_bag(spec.bag, robot, track.t_s, track.wheels_rad, bag, seed=spec.imaging.seed)
    return n


def _render_frames(spec: SceneSpec, camera: Camera, grid: RayGrid, background: Background,
                   sessions: list[SessionTrack], video: Path, truth_dir: Path,
                   progress: Progress | None, *, start_s: float = 0.0) -> int:
    """One camera's video of the sessions, its frames at the session's times ``start_s + t``
    (``t`` its own clock, from 0), and its truth/frames.csv; the frames written."""
    im = spec.imaging
    robots = [robot for robot, _ in spec.fleet()]
    painter = RobotPainter(grid, background, robots, grip_forward_mm=20.0)
    sensor = Sensor(im, grid.shape, seed=im.seed)
    session = sessions[0]
    times = frame_times(max(s.duration_s for s in sessions) - start_s, im.fps, im.drop_frames)
    offsets = (np.arange(im.blur_subframes) + 0.5) / im.blur_subframes - 0.5
    rows: list[dict[str, Any]] = []
    run_of = np.full(session.t_s.size, -1)
    for r in session.runs:
        run_of[round(r.t_start_s * 1000): round(r.t_stop_s * 1000) + 1] = r.index
    with VideoWriter(video, camera.intrinsics.width_px, camera.intrinsics.height_px, im.fps,
                     crf=im.crf, preset=im.preset) as writer:
        for i, (k, t_video) in enumerate(times):
            t = start_s + t_video
            states = [[s.state_at(t + o * im.exposure_s) for o in offsets] for s in sessions]
            lum = background.mean.copy()
            painter.paint(lum, states)
            writer.write(sensor.expose(lum, t), t_video)
            st = session.state_at(t)
            rows.append({"frame": i, "source_frame": k, "t_s": t_video, "x_mm": st.x_mm, "y_mm": st.y_mm,
                         "heading_rad": st.heading_rad, "lift_mm": st.lift_mm, "hand": st.hand,
                         "cover": st.cover, "phase": Phase(st.phase).name.lower(),
                         "run": int(run_of[min(round(t * 1000), run_of.size - 1)]),
                         **({"session_t_s": t} if start_s else {})})
            if progress:
                progress(i + 1, len(times))
    pd.DataFrame(rows).to_csv(truth_dir / "frames.csv", index=False, float_format="%.6f")
    return len(times)


def board_keyframes(
    spec: SceneSpec, camera: Camera, board: CharucoSpec
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Board poses (board -> floor) spread over the image, near and far, tilted every way."""
    clip = spec.calibration_clip
    rng = np.random.default_rng(clip.seed)
    k = camera.intrinsics
    w, h = board.size_mm
    centre_b = np.array([w / 2, h / 2, 0.0])
    cam_to_floor = camera.pose.rotation.T
    poses = []
    # First the image's corners and edges (half the board may hang outside: ChArUco copes),
    # where the distortion is strongest and a lens fitted without views there extrapolates;
    # then a jittered grid over the rest of the image.
    rim = [(0.03, 0.05), (0.97, 0.05), (0.03, 0.95), (0.97, 0.95),
           (0.5, 0.04), (0.5, 0.96), (0.02, 0.5), (0.98, 0.5)]
    cols, rows = 6, 4
    cells = [(i, j) for j in range(rows) for i in range(cols)]
    order = rng.permutation(len(cells))
    careful = clip.region >= 1.0
    for n in range(clip.poses):
        if careful and n < len(rim):
            u, v = rim[n][0] * k.width_px, rim[n][1] * k.height_px
        else:
            i, j = cells[order[(n - (len(rim) if careful else 0)) % len(cells)]]
            fu = (i + 0.5 + rng.uniform(-0.3, 0.3)) / cols
            fv = (j + 0.5 + rng.uniform(-0.3, 0.3)) / rows
            a = min(clip.region, 1.0)
            u, v = (0.5 + (fu - 0.5) * a) * k.width_px, (0.5 + (fv - 0.5) * a) * k.height_px
        dist = rng.uniform(clip.distance_min_mm, clip.distance_max_mm)
        ray = np.append(k.undistort(np.array([[u, v]]))[0], 1.0)
        pos_cam = ray / np.linalg.norm(ray) * dist
        tilt = np.radians(clip.tilt_max_deg) * rng.uniform(0.3, 1.0)
        axis_angle = rng.uniform(0, 2 * np.pi)
        r_tilt = rodrigues(tilt * np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0]))
        r_roll = rodrigues(np.array([0.0, 0.0, np.radians(rng.uniform(-30, 30))]))
        r_b2c = r_tilt @ r_roll   # board axes start aligned with the camera's: facing it
        t_b2c = pos_cam - r_b2c @ centre_b
        r_b2f = cam_to_floor @ r_b2c
        t_b2f = cam_to_floor @ (t_b2c - camera.pose.translation_mm)
        poses.append((r_b2f, t_b2f))
    return poses


def _interp_pose(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray],
                 s: float) -> tuple[np.ndarray, np.ndarray]:
    from station.core.camera import rotation_to_rvec

    rel = rotation_to_rvec(b[0] @ a[0].T)
    return rodrigues(s * rel) @ a[0], (1 - s) * a[1] + s * b[1]


def render_calibration_clip(spec: SceneSpec, camera: Camera, grid: RayGrid, background: Background,
                            board: CharucoSpec, path: Path) -> int:
    """The operator waves the board: holds each pose a moment (sharp), moves on (blurred)."""
    clip, im = spec.calibration_clip, spec.imaging
    keys = board_keyframes(spec, camera, board)
    painter = BoardPainter(grid, background, board)
    sensor = Sensor(im, grid.shape, seed=im.seed + 1)
    period = clip.hold_s + clip.move_s
    total = period * len(keys)
    rng = np.random.default_rng(clip.seed + 1)

    def pose_at(t: float) -> tuple[np.ndarray, np.ndarray]:
        i = min(int(t // period), len(keys) - 1)
        local = t - i * period
        a, b = keys[i], keys[min(i + 1, len(keys) - 1)]
        if local < clip.hold_s:
            return a
        s = (local - clip.hold_s) / clip.move_s
        return _interp_pose(a, b, s * s * (3 - 2 * s))

    n = 0
    exposure = 1.0 / clip.fps / 2  # a hand-held board under room light: long exposure
    blur = grid.s * grid.s
    with VideoWriter(path, camera.intrinsics.width_px, camera.intrinsics.height_px, clip.fps,
                     crf=im.crf if im.clip_crf is None else im.clip_crf, preset=im.preset) as writer:
        for k, t in enumerate(np.arange(0.0, total, 1.0 / clip.fps)):
            local = t % period
            held = local - exposure / 2 >= 0 and local + exposure / 2 <= clip.hold_s
            # Held: one pose for the whole exposure; moving: one instant for each of a pixel's rays
            # blurs it (raycast.time_slices), spread evenly over the exposure.
            instants = [0.0] if held else list((np.arange(blur) + 0.5) / blur - 0.5)
            tremor = rng.normal(0, 0.3, 3)  # the hand is never quite still
            poses = [(r, tt + tremor) for r, tt in (pose_at(t + o * exposure) for o in instants)]
            lum = background.mean.copy()
            painter.paint(lum, poses)
            writer.write(sensor.expose(lum, float(t)), k / clip.fps)
            n += 1
    return n


def _write_wheels(robot: RobotSpec, session: SessionTrack, truth_dir: Path, video: Path, *,
                  named: bool) -> None:
    """The true wheel angles (truth/encoders.csv) and, when the robot logs them, its own log in
    whole ticks beside the video; with several robots each file carries the robot's name. A
    differential drive's columns are left and right, an omni or mecanum robot's one per wheel."""
    infix = f".{robot.name}" if named else ""
    step = 10  # 1 kHz -> 100 Hz
    names = ["left", "right"] if robot.kinematics is Drive.DIFFERENTIAL else \
        [f"wheel{k + 1}" for k in range(session.wheels_rad.shape[1])]
    wheels = session.wheels_rad[::step]
    columns = {f"{n}_rad": wheels[:, k] for k, n in enumerate(names)}
    pd.DataFrame({"t_s": session.t_s[::step], **columns}).to_csv(
        truth_dir / f"encoders{infix}.csv", index=False, float_format="%.6f")
    ticks = robot.encoder_ticks_per_rev
    if ticks > 0:   # what the robot itself logs: whole ticks
        counts = np.floor(wheels * ticks / (2.0 * math.pi)).astype(np.int64)
        log = pd.DataFrame({"t_s": np.round(session.t_s[::step], 3),
                            **{f"{n}_ticks": counts[:, k] for k, n in enumerate(names)}})
        log.to_csv(video.with_name(f"{video.stem}{infix}.encoders.csv"), index=False)


def write_bag(bag: BagSpec, robot: RobotSpec, t_s: NDArray[np.float64], wheels_rad: NDArray[np.float64],
              path: Path, *, seed: int) -> Path:
    """The robot's own bag of a session whose true wheel angles are ``wheels_rad`` at ``t_s``
    (video clock): its wheels sampled at jittered instants (in whole ticks when it counts them)
    and its odometry dead-reckoned from them with its nominal geometry, stamped on its clock
    (:class:`BagSpec`)."""
    rng = np.random.default_rng(seed + 31)
    t = np.arange(t_s[0], t_s[-1], 1.0 / bag.rate_hz)
    t = np.sort(np.clip(t + rng.normal(0.0, bag.jitter_s, t.size), t_s[0], t_s[-1]))
    wheels = np.stack([np.interp(t, t_s, w) for w in wheels_rad.T], axis=1)
    if robot.encoder_ticks_per_rev > 0:
        per_tick = 2.0 * math.pi / robot.encoder_ticks_per_rev
        wheels = np.floor(wheels / per_tick) * per_tick
    x, y, h = dead_reckon(robot.nominal_model(), wheels)
    return write_robot_bag(path, bag.format, t + bag.epoch_s + bag.clock_offset_s, wheels,
                           joints=bag.joints, odometry=np.stack([x, y, h], axis=1))


def _runs_truth(session: SessionTrack) -> list[dict[str, Any]]:
    def pose(p: Any) -> dict[str, float]:
        return {"x_mm": p.x_mm, "y_mm": p.y_mm, "heading_rad": p.heading_rad}

    return [{"index": r.index, "kind": r.kind.value, "t_start_s": r.t_start_s, "t_stop_s": r.t_stop_s,
             "start": pose(r.start), "stop": pose(r.stop), "wheel_left_rad": r.wheel_left_rad,
             "wheel_right_rad": r.wheel_right_rad, "wheels_rad": list(r.wheels_rad),
             "direction_deg": r.direction_deg, "turn_deg": r.turn_deg} for r in session.runs]


def _write_truth(spec: SceneSpec, camera: Camera, sessions: list[SessionTrack], out_dir: Path) -> None:

    truth = {
        "station_version": __version__,
        "camera": {"intrinsics": intrinsics_to_dict(camera.intrinsics), "pose": pose_to_dict(camera.pose)},
        "robot": to_plain(spec.robot),
        "runs": _runs_truth(sessions[0]),
        # Every robot of the arena by name, the first too (its runs are the "runs" above).
        "robots": {} if len(sessions) == 1 else
        {robot.name: {"robot": to_plain(robot), "runs": _runs_truth(track)}
         for (robot, _), track in zip(spec.fleet(), sessions, strict=True)},
        "scene": to_plain(spec),
        # Every further camera: where its files are and the session's time of its first frame.
        "cameras": {v.name: {"folder": f"cameras/{v.name}", "start_s": v.start_s, "fps": v.fps,
                             "intrinsics": intrinsics_to_dict(c.intrinsics), "pose": pose_to_dict(c.pose)}
                    for v in spec.more_cameras for c in (camera_of(v.camera),)},
    }
    (out_dir / "truth" / "truth.json").write_text(json.dumps(truth, indent=2), encoding="utf-8")
    save_camera(out_dir / "truth" / "camera_true.toml", camera.intrinsics,
                {"source": "true lens of the rendered scene"})


def _robot_marker(r: RobotSpec) -> RobotMarker:
    """The robot's target as the lab describes it: printed size, height, place on the robot."""
    others = tuple(OtherMarker(m.id, m.forward_mm, m.left_mm, m.yaw_deg, m.size_mm) for m in r.more_markers)
    return RobotMarker(r.marker_id, r.marker_size_mm, r.height_mm, r.marker_dictionary, r.marker_forward_mm,
                       r.marker_left_mm, r.marker_yaw_deg, r.quiet_zone_mm, others=others)


def _robot_config(r: RobotSpec) -> RobotConfig:
    """What the lab types in: the nominal geometry (the renderer's robot has other wheels)."""
    d = r.nominal_wheel_diameter_mm
    if r.kinematics is Drive.OMNI3:
        return RobotConfig(name=r.name, kinematics=r.kinematics, wheel_diameters_mm=(d,) * 3,
                           wheel_distance_mm=r.nominal_size_mm, wheel_angles_deg=tuple(r.wheel_angles_deg))
    if r.kinematics is Drive.MECANUM:
        return RobotConfig(name=r.name, kinematics=r.kinematics, wheel_diameters_mm=(d,) * 4,
                           half_length_mm=r.nominal_size_mm - r.half_width_mm, half_width_mm=r.half_width_mm)
    return RobotConfig(d, d, r.nominal_wheel_separation_mm, name=r.name)


def _typed_marker(m: RobotMarker, lab: LabInputsSpec) -> RobotMarker:
    """The target as typed: its height and side with the lab's errors, and what it says of them."""
    out = replace(m, height_mm=round(m.height_mm + lab.height_error_mm, 3),
                  size_mm=round(m.size_mm + lab.size_error_mm, 3))
    if lab.height_sigma_mm is not None:
        out = replace(out, height_sigma_mm=lab.height_sigma_mm)
    if lab.size_sigma_mm is not None:
        out = replace(out, size_sigma_mm=lab.size_sigma_mm)
    return out


def _stated_floor(spec: SceneSpec) -> dict[str, Any]:
    """What the lab says of its floor ([floor] keys): flatness, slope, and heights it measured
    (the relief's, with the level's scatter)."""
    lab = spec.lab
    rng = np.random.default_rng(lab.seed)
    heights = tuple(FloorHeightConfig(x, y, round(float(spec.floor.height_mm(x, y))
                                                  + float(rng.normal(0.0, lab.heights_noise_mm)), 3))
                    for x, y in lab.floor_heights_at)
    stated: dict[str, Any] = {"flatness_mm": lab.flatness_mm, "slope_mm_per_m": lab.slope_mm_per_m,
                              "heights": heights}
    if lab.heights_sigma_mm is not None:
        stated["heights_sigma_mm"] = lab.heights_sigma_mm
    return stated


def _write_station_toml(spec: SceneSpec, path: Path) -> None:
    """The station.toml a lab would have written for this scene, through the config's own schema
    (io.config), so that the renderer cannot write a key the station does not read."""
    r, f, p, lab = spec.robot, spec.floor, spec.protocol, spec.lab
    rng = np.random.default_rng(f.survey_seed)
    markers = []
    for m in f.markers:
        ex, ey = rng.normal(0.0, f.survey_noise_mm, 2) if f.survey_noise_mm > 0 else (0.0, 0.0)
        markers.append(FloorMarkerConfig(m.id, round(float(m.x_mm + ex), 2), round(float(m.y_mm + ey), 2),
                                         m.yaw_deg))
    floor = FloorConfig(markers=tuple(markers), dictionary=f.marker_dictionary, size_mm=f.marker_size_mm,
                        **_stated_floor(spec))
    protocol = ProtocolConfig(p.kind, p.length_mm)
    if r.kinematics.holonomic:
        protocol = replace(protocol, directions_deg=tuple(sorted(set(p.directions_deg))),
                           turn_deg=max(abs(t) for t in p.turns_deg))
    cfg = StationConfig(
        camera_file=spec.camera_file, set=spec.name, robot_marker=_typed_marker(_robot_marker(r), lab),
        floor=floor,
        robot=_robot_config(r), protocol=protocol,
        encoders=(EncoderConfig(EncoderSource.BAG, suffix=spec.bag.suffix, joints=spec.bag.joints)
                  if spec.bag.format else
                  EncoderConfig(unit=AngleUnit.TICKS, ticks_per_rev=r.encoder_ticks_per_rev)
                  if r.encoder_ticks_per_rev > 0 else None),
        applied_calibration=spec.applied_calibration,
        robots=tuple(OtherRobot(m.robot.name, _robot_marker(m.robot), _robot_config(m.robot))
                     for m in spec.more_robots))
    save_config(cfg, path, defaults=False, header=(f"Written by station synth for scene {spec.name!r}:\n"
                                                   "what the lab would have typed in (nominal robot, taped "
                                                   "survey)."))
