"""Test helpers: a rendered scene's truth, poses measured with the true camera, sets in a run log,
videos as other recorders write them."""

from __future__ import annotations

import math
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from station.core.calibrator import StraightCalibration, calibrate_straight
from station.core.camera import Camera
from station.core.kinematics import Drive, Step, WheelModel
from station.core.marker import marker_on_plane, robot_pose_from_marker
from station.core.measure import RunKind, measure_run
from station.core.segment import RestPose
from station.core.targets import CornerRefinement
from station.io.runlog import RunLog, VideoRecord
from station.io.video import VideoReader
from station.synth.kinematics import WheelTrack, drive_wheels, planned_wheel_angles
from station.synth.render import load_rendered
from station.synth.scene import RobotSpec
from station.vision.detect import MarkerDetector
from station.vision.refine import refine_marker_corners


def differential(left_mm: float, right_mm: float, separation_mm: float) -> WheelModel:
    """A two-wheel robot's wheels: diameters and the full separation b (mm)."""
    return WheelModel(Drive.DIFFERENTIAL, (left_mm, right_mm), separation_mm)


def drive_program(program: list[Step], actual: WheelModel, planned: WheelModel, *,
                  commands: tuple[float, ...] = (1.0, 1.0),
                  start: tuple[float, float, float] = (0.0, 0.0, 0.0),
                  pause_s: float = 0.3) -> WheelTrack:
    """The renderer's kinematics: ``program`` planned on ``planned``, each wheel's command times
    its multiplier, rolled on ``actual`` at 1 kHz."""
    wheels = planned_wheel_angles(program, planned, speed_mm_s=200.0, accel_mm_s2=300.0,
                                  turn_speed_rad_s=1.0, pause_s=pause_s, dt=1e-3) * np.asarray(commands)
    return drive_wheels(wheels, actual, start=start, t0_s=0.0, dt=1e-3)


def true_camera(out_dir: Path) -> Camera:
    return load_rendered(out_dir).camera


def measured_poses(out_dir: Path, camera: Camera, robot: RobotSpec) -> pd.DataFrame:
    """Per frame with the marker seen: measured axle pose minus truth, and the truth row."""
    truth = pd.read_csv(out_dir / "truth" / "frames.csv")
    det = MarkerDetector(robot.marker_dictionary, CornerRefinement.CONTOUR)
    rows = []
    with VideoReader(out_dir / "session.mp4") as reader:
        for f in reader:
            corners = det.detect(f.gray).get(robot.marker_id)
            if corners is None:
                continue
            refined = refine_marker_corners(f.gray, corners, camera.intrinsics)
            if refined is None:
                continue
            m = marker_on_plane(camera, refined, robot.height_mm)
            p = robot_pose_from_marker(m, forward_mm=robot.marker_forward_mm,
                                       left_mm=robot.marker_left_mm, yaw_rad=np.radians(robot.marker_yaw_deg))
            t = truth.iloc[f.index]
            rows.append({"frame": f.index, "t_s": f.t_s, "t_truth": t.t_s, "phase": t.phase, "hand": t.hand,
                         "lift_mm": t.lift_mm, "dx": p.x_mm - t.x_mm, "dy": p.y_mm - t.y_mm,
                         "dth_deg": np.degrees(p.heading_rad - t.heading_rad), "side_mm": m.side_mm,
                         "x_true": t.x_mm})
    return pd.DataFrame(rows)


ROBOT = {"wheel_diameter_left_mm": 100.0, "wheel_diameter_right_mm": 100.0, "wheel_separation_mm": 300.0}


def store_set(db: Path, set_name: str, errors: list[tuple[float, float]], *, kind: str = "straight",
           applied: dict[str, Any] | None = None, length_mm: float = 1500.0, source: str = "v",
           robot: dict[str, float] = ROBOT) -> None:
    """A set of runs with the given end-point errors, stored in the run log as one source."""
    snapshot: dict[str, Any] = {"robot": robot, "protocol": {"kind": kind, "length_mm": length_mm}}
    if applied is not None:
        snapshot["applied_calibration"] = applied
    runs = []
    for i, (x_e, y_e) in enumerate(errors):
        x_s = length_mm - x_e if kind == "straight" else x_e
        runs.append({"idx": i, "kind": kind, "t_start_s": 10.0 * i, "t_stop_s": 10.0 * i + 8,
                     "start_x_mm": 0.0, "start_y_mm": 0.0, "start_heading_rad": 0.0, "stop_x_mm": x_s,
                     "stop_y_mm": y_e, "stop_heading_rad": 2 * math.atan2(y_e, x_s), "x_s_mm": x_s,
                     "y_s_mm": y_e, "x_e_mm": x_e, "y_e_mm": y_e, "radial_mm": math.hypot(x_e, y_e),
                     "dtheta_rad": 2 * math.atan2(y_e, x_s), "chord_rad": 2 * math.atan2(y_e, x_s),
                     "turned_rad": None, "sigma_mm": 0.4})
    with RunLog(db) as log:
        cid = log.add_config(snapshot)
        sid = log.start_session("test", cid, "0")
        log.store_video(VideoRecord(f"{set_name}-{source}", f"{set_name}/{source}.mp4", set_name, 100, 100,
                                    None, 0.3), runs, [], session_id=sid, config_id=cid)


def truth_calibration(out_dir: Path) -> StraightCalibration:
    """The seed paper's factors computed from a rendered set's TRUE start and stop poses."""
    import json

    truth = json.loads((out_dir / "truth" / "truth.json").read_text(encoding="utf-8"))
    nominal, length = truth["scene"]["robot"], truth["scene"]["protocol"]["length_mm"]
    runs = []
    for t in truth["runs"]:
        start, stop = (RestPose(t[e]["x_mm"], t[e]["y_mm"], t[e]["heading_rad"], 0.0, 0.0, 1, 0.0, 0.0)
                       for e in ("start", "stop"))
        runs.append(measure_run(RunKind.STRAIGHT, start, stop, 0.0, 1.0, length_mm=length))
    d, b = nominal["nominal_wheel_diameter_mm"], nominal["nominal_wheel_separation_mm"]
    return calibrate_straight(
        np.array([r.x_e_mm for r in runs]), np.array([r.y_e_mm for r in runs]),
        np.array([r.dtheta_rad for r in runs]), np.array([r.chord_rad for r in runs]), length_mm=length,
        d_left_mm=d, d_right_mm=d, separation_mm=b,
        theta_left_rad=np.array([t["wheel_left_rad"] for t in truth["runs"]]), bootstrap=10,
    )  # fmt: skip


def write_decode_order_avi(path: Path, frames: list[NDArray[np.uint8]], fps: int) -> None:
    """An AVI with B-frames, whose timestamps come back in decoding order (1, 3, 4, 2, ...), as
    XVID and many camera recordings do."""
    import av

    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.height, stream.width = frames[0].shape
        stream.pix_fmt = "yuv420p"
        stream.codec_context.options = {"bf": "2", "preset": "veryfast"}
        for i, gray in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(gray, format="gray").reformat(format="yuv420p")
            frame.pts = i
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


_SCENE_RUNS: dict[Path, list[dict[str, Any]]] = {}


def runs_of_both(scene: Any, video: Path, tmp_path: Path, capsys: Any) -> tuple[list[dict[str, Any]],
                                                                                list[dict[str, Any]], str]:
    """``station analyze --json`` of the scene's own video and of ``video`` (made from it), with
    the scene's config and true lens: (the scene's runs, the video's runs, the video's stderr)."""
    import json

    from station.cli import main

    args = ["--config", str(scene.out_dir / "station.toml"), "--camera",
            str(scene.out_dir / "truth" / "camera_true.toml"), "--json"]
    own = _SCENE_RUNS.get(scene.video)
    if own is None:   # the same for every fault made from this scene: measured once a process
        assert main(["analyze", str(scene.video), "--db", str(tmp_path / "a.db"), *args]) == 0
        own = _SCENE_RUNS[scene.video] = json.loads(capsys.readouterr().out)["runs"]
    assert main(["analyze", str(video), "--db", str(tmp_path / "b.db"), *args]) == 0
    out, err = capsys.readouterr()
    return own, json.loads(out)["runs"], err


def config_with_true_lens(scene: Any, folder: Path) -> Path:
    """The scene's station.toml in ``folder``, measuring with the true lens."""
    lens = scene.out_dir / "truth" / "camera_true.toml"
    text = (scene.out_dir / "station.toml").read_text()
    cfg = folder / "station.toml"
    cfg.write_text(text.replace('camera_file = "camera.toml"', f'camera_file = "{lens}"'))
    return cfg


def free_port() -> int:
    """A loopback port nobody listens on (now)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def remux_with_clock(src: Path, dst: Path, start_s: float) -> None:
    """``src``'s packets, not decoded, in a Matroska file whose clock starts at ``start_s``: as an
    IP camera or a recorder stamps frames from the Unix epoch (or ffmpeg -copyts keeps them)."""
    import av

    with av.open(str(src)) as inp, av.open(str(dst), "w", format="matroska") as out:
        video = inp.streams.video[0]
        stream = out.add_stream_from_template(video)
        for packet in inp.demux(video):
            if packet.dts is None or packet.pts is None or packet.time_base is None:
                continue   # the demuxer's flush packet
            shift = round(start_s / packet.time_base)
            packet.pts, packet.dts = packet.pts + shift, packet.dts + shift
            packet.stream = stream
            out.mux(packet)
