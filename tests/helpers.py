"""Test helpers: reading a rendered scene's truth and measuring poses with the true camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from station.config import CornerRefinement
from station.detect import MarkerDetector
from station.geometry.camera import Camera
from station.geometry.marker import marker_on_plane, robot_pose_from_marker
from station.io.video import VideoReader
from station.refine import refine_marker_corners
from station.synth.render import load_rendered
from station.synth.scene import RobotSpec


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
