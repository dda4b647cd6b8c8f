"""Robot targets of two markers 300 mm apart (issue 12), beside the one-marker figures of the
same videos.

    .venv/bin/python bench/robot_targets.py [scene ...]      (all of them: a section of `make bench`)

Each scene is rendered once into out/bench/targets/. Per scene, the same video analysed with the
first marker alone (today's one-marker target) and with the pair, with the true lens and, where
the scene has a hurried board clip, with the station's own lens refined by the session. Printed:
runs found, start-heading RMS (deg), start/stop position RMS, run-frame x_e and y_e RMS (mm)
against truth, and the mean stated sigma of y_e. In "cover" a card hides the first marker for the
middle half of every run.

Then two robots in one arena driving at the same time and passing each other about 100 mm apart
(``fleet_run``): per robot, the runs found, how many were another robot's (swapped) or found
twice, and the pose, x_e and y_e RMS against its own truth.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests"))

import selfcal
from selfcal import _truth_runs, full_hd

from station.app.analyze import analyze_fleet, analyze_video
from station.app.lens import calibrate_camera
from station.app.results import VideoAnalysis
from station.app.selfcal import LensSource
from station.core.measure import in_run_frame
from station.core.segment import RestPose
from station.errors import StationError
from station.io.camerafile import load_camera
from station.io.config import StationConfig, load_config
from station.io.targetfile import load_board
from station.synth.scene import (
    CalibrationClipSpec,
    CameraSpec,
    FleetRobotSpec,
    ImagingSpec,
    MarkerSpec,
    ProtocolSpec,
    RobotSpec,
    SceneSpec,
)

CACHE = ROOT / "out" / "bench" / "targets"
APART_MM = 300.0


def scenes() -> dict[str, SceneSpec]:
    robot = replace(RobotSpec(), body_length_mm=440.0, marker_forward_mm=APART_MM / 2,
                    more_markers=(MarkerSpec(1, forward_mm=-APART_MM / 2, left_mm=-15.0),))
    protocol = replace(ProtocolSpec(), runs=5, length_mm=1500.0, rest_before_s=1.2, rest_after_s=1.5,
                       hand_reach_s=0.5, seed=21)
    lazy = replace(CalibrationClipSpec(), poses=6, region=0.33, tilt_max_deg=15.0, hold_s=1.0, move_s=0.6, seed=21)
    base = SceneSpec(name="pair", robot=robot, imaging=replace(ImagingSpec(), fps=15.0, seed=21), protocol=protocol,
                     calibration_clip=lazy)
    dark = replace(base.imaging, noise_sigma=4.0, shot_noise=0.1, vignetting=0.5, crf=30, clip_crf=30, seed=22)
    return {
        "pair-720p": replace(base, name="pair-720p"),
        "pair-1080p-dark": replace(base, name="pair-1080p-dark", imaging=dark,
                                   camera=full_hd(replace(CameraSpec(), dist=(-0.30, 0.10, 0.0004, 0.0005, -0.015))),
                                   calibration_clip=replace(lazy, seed=22),
                                   protocol=replace(protocol, seed=22)),
        "pair-h120-cover": replace(base, name="pair-h120-cover", robot=replace(robot, height_mm=120.0),
                                   calibration_clip=replace(CalibrationClipSpec(), enabled=False),
                                   protocol=replace(protocol, runs=4, seed=23, cover_marker=0,
                                                    cover_span=(0.25, 0.75))),
    }


def rendered(spec: SceneSpec) -> Path:
    return selfcal.rendered(spec, CACHE)


def _rms(v: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(v)))) if v else math.nan


def _row(folder: Path, a: VideoAnalysis, length_mm: float) -> str:
    truth = _truth_runs(folder)
    if len(a.runs) != len(truth):
        return f"{len(a.runs)} of {len(truth)} runs found"
    heading, pose, x_err, y_err = [], [], [], []
    for r, t in zip(a.runs, truth, strict=True):
        heading.append(math.degrees(math.remainder(r.start.heading_rad - t["start"]["heading_rad"], math.tau)))
        for end in ("start", "stop"):
            got, want = getattr(r, end), t[end]
            pose.append(math.hypot(got.x_mm - want["x_mm"], got.y_mm - want["y_mm"]))
        s, p = (RestPose(t[e]["x_mm"], t[e]["y_mm"], t[e]["heading_rad"], 0, 0, 1, 0, 0) for e in ("start", "stop"))
        x_s, y_s = in_run_frame(s, p)
        x_err.append(r.x_e_mm - (length_mm - x_s))
        y_err.append(r.y_e_mm - y_s)
    sd_y = float(np.mean([r.lateral_sigma_mm for r in a.runs]))
    return (f"{len(a.runs)} of {len(truth)}  {_rms(heading):7.4f}  {_rms(pose):5.2f}  {_rms(x_err):5.2f}  "
            f"{_rms(y_err):5.2f}  {sd_y:5.2f}")


def _one_marker(cfg: StationConfig) -> StationConfig:
    return replace(cfg, robot_marker=replace(cfg.robot_marker, others=()))


def run(only: list[str] | None = None) -> None:
    print("\n== robot targets of two markers 300 mm apart (issue 12), beside the first marker alone")
    print("   same videos; RMS against truth: start heading (deg), start/stop position, x_e, y_e (mm); sd_y:")
    print("   the mean stated 1-sigma of y_e. Targets with the true lens: heading <= 0.01 deg, x_e and y_e <= 0.4")
    print(f"  {'scene':17s} {'target':12s} {'lens':15s} {'runs':6s} {'heading':>7s}  {'pose':>5s}  {'x_e':>5s}  "
          f"{'y_e':>5s}  {'sd_y':>5s}")
    for name, spec in scenes().items():
        if only and name not in only:
            continue
        folder = rendered(spec)
        cfg = load_config(folder / "station.toml")
        cfg = dataclasses.replace(cfg, lens=dataclasses.replace(cfg.lens, max_sigma_mm=1e9))   # measured anyway
        true_k, _ = load_camera(folder / "truth" / "camera_true.toml")
        lenses = [("true lens", true_k, LensSource())]
        clip = folder / "calibration" / "charuco.mp4"
        if clip.exists():
            cam = CACHE / f"{name}.camera.toml"
            try:
                if not cam.exists():
                    calibrate_camera(clip, load_board(folder / "calibration" / "board.toml"), cam)
                lenses.append(("clip + session", load_camera(cam)[0], LensSource.read(cam)))
            except StationError as err:
                print(f"  {name:17s} clip refused: {err}")
        for label, k, source in lenses:
            for target, c in (("first alone", _one_marker(cfg)), ("the pair", cfg)):
                a = analyze_video(folder / "session.mp4", c, k, set_name=name, lens_source=source)
                print(f"  {name:17s} {target:12s} {label:15s} {_row(folder, a, cfg.protocol.length_mm)}", flush=True)


def fleet_scene() -> SceneSpec:
    """alpha and beta, 1 m straight runs the opposite ways, beta starting later: they pass each
    other with about 100 mm between their bodies, and each stands still while the other drives."""
    protocol = replace(ProtocolSpec(), runs=4, length_mm=1000.0, rest_before_s=1.2, rest_after_s=1.5,
                       hand_reach_s=0.5, start_mm=(0.0, -200.0), seed=31)
    beta = replace(RobotSpec(), name="beta", marker_id=2, wheel_diameter_left_mm=100.5, wheel_diameter_right_mm=99.6)
    return SceneSpec(name="fleet-720p", robot=replace(RobotSpec(), name="alpha"),
                     imaging=replace(ImagingSpec(), fps=15.0, seed=31), protocol=protocol,
                     more_robots=(FleetRobotSpec(beta, replace(protocol, start_mm=(1200.0, 250.0),
                                                               start_heading_deg=180.0, rest_before_s=2.7,
                                                               seed=32)),),
                     calibration_clip=replace(CalibrationClipSpec(), enabled=False))


def fleet_run() -> None:
    print("\n== two robots in one arena, driving at the same time (issue 12), true lens")
    print("   per robot: runs found of its truth; swapped: a run nearer another robot's true start than its own;")
    print("   twice: runs found twice; RMS against its own truth: start/stop position, x_e, y_e (mm)")
    spec = fleet_scene()
    folder = rendered(spec)
    cfg = load_config(folder / "station.toml")
    k, _ = load_camera(folder / "truth" / "camera_true.toml")
    truth = _truth_robots(folder)
    for a in analyze_fleet(folder / "session.mp4", cfg, k, set_name="fleet", lens_source=LensSource()):
        own = truth[a.robot]
        others = [t for name, runs in truth.items() if name != a.robot for t in runs]
        swapped = sum(1 for r in a.runs if min(_start_distance(r, t) for t in others) <
                      min(_start_distance(r, t) for t in own))
        twice = len(a.runs) - len({round(r.t_start_s, 1) for r in a.runs})
        pose, x_err, y_err = [], [], []
        for r, t in zip(a.runs, own, strict=False):
            for end in ("start", "stop"):
                got, want = getattr(r, end), t[end]
                pose.append(math.hypot(got.x_mm - want["x_mm"], got.y_mm - want["y_mm"]))
            s, p = (RestPose(t[e]["x_mm"], t[e]["y_mm"], t[e]["heading_rad"], 0, 0, 1, 0, 0) for e in ("start", "stop"))
            x_s, y_s = in_run_frame(s, p)
            x_err.append(r.x_e_mm - (cfg.protocol.length_mm - x_s))
            y_err.append(r.y_e_mm - y_s)
        print(f"  {a.robot:6s} set {a.set_name:12s} runs {len(a.runs)} of {len(own)}  swapped {swapped}  twice {twice}  "
              f"pose {_rms(pose):.2f}  x_e {_rms(x_err):.2f}  y_e {_rms(y_err):.2f}", flush=True)


def _truth_robots(folder: Path) -> dict[str, list[dict[str, Any]]]:
    data = json.loads((folder / "truth" / "truth.json").read_text())
    return {name: robot["runs"] for name, robot in data["robots"].items()}


def _start_distance(r: Any, t: dict[str, Any]) -> float:
    return math.hypot(r.start.x_mm - t["start"]["x_mm"], r.start.y_mm - t["start"]["y_mm"])


if __name__ == "__main__":
    run(sys.argv[1:])
    fleet_run()
