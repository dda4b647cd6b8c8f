"""Self-calibration (issue 9): the station's own lens from a hurried clip, with and without the
session's evidence, against the true lens, on scenes made for it (not the sample).

    .venv/bin/python bench/selfcal.py [scene ...]    (all of them: the last section of `make bench`)

Each scene is rendered once into out/bench/selfcal/ (about a minute each at 720p). Per scene,
three analyses of the same video: the true lens; the clip's lens as OpenCV gives it
([lens] refine = "off"); the clip's lens refined by the session. Printed side by side: start
and stop positions against truth (RMS, mm), run-frame x_e and y_e against truth (RMS, mm), the
expected mapping error the station reports, and how often the true pose error is within twice
the run's stated uncertainty.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from station.app.analyze import analyze_video
from station.app.lens import calibrate_camera
from station.app.selfcal import LensSource
from station.core.measure import RunKind, in_run_frame
from station.core.segment import RestPose
from station.errors import StationError
from station.io.camerafile import load_camera
from station.io.config import LensConfig, LensRefinement, load_config
from station.io.targetfile import load_board
from station.synth.render import render_scene
from station.synth.scene import (
    CalibrationClipSpec,
    CameraSpec,
    ImagingSpec,
    ProtocolSpec,
    RobotSpec,
    SceneSpec,
)

CACHE = ROOT / "out" / "bench" / "selfcal"


def scenes() -> dict[str, SceneSpec]:
    base = replace(SceneSpec(name="selfcal"), imaging=replace(ImagingSpec(), fps=15.0),
                   protocol=replace(ProtocolSpec(), runs=3, length_mm=1000.0, rest_before_s=1.2,
                                    rest_after_s=1.5, hand_reach_s=0.5))
    lazy = replace(CalibrationClipSpec(), poses=6, region=0.33, tilt_max_deg=15.0, hold_s=1.0, move_s=0.6)
    k = CameraSpec()
    return {
        "lazy-720p": replace(base, name="lazy-720p", calibration_clip=lazy),
        "lazy-k1-0.35": replace(base, name="lazy-k1-0.35", calibration_clip=replace(lazy, seed=5),
                                camera=replace(k, dist=(-0.35, 0.12, 0.0005, -0.0003, -0.02))),
        "lazy-k1-0.10": replace(base, name="lazy-k1-0.10", calibration_clip=replace(lazy, seed=6),
                                camera=replace(k, dist=(-0.10, 0.01, 0.0005, -0.0003, 0.0))),
        "far-board": replace(base, name="far-board", calibration_clip=replace(
            lazy, poses=10, region=0.6, distance_min_mm=1600.0, distance_max_mm=2100.0, seed=7)),
        "dark-crf30": replace(base, name="dark-crf30", calibration_clip=replace(lazy, seed=8),
                              imaging=replace(base.imaging, noise_sigma=4.0, shot_noise=0.1, vignetting=0.5,
                                              crf=30, clip_crf=30)),
        "lazy-h70": replace(base, name="lazy-h70", calibration_clip=replace(lazy, seed=9),
                            robot=replace(RobotSpec(), height_mm=70.0)),
        "lazy-h350": replace(base, name="lazy-h350", calibration_clip=replace(lazy, seed=10),
                             robot=replace(RobotSpec(), height_mm=350.0)),
    }


def rendered(spec: SceneSpec) -> Path:
    out = CACHE / spec.name
    if not (out / "complete").exists():
        print(f"  rendering {spec.name} into {out} (once) ...", flush=True)
        render_scene(spec, out)
        (out / "complete").touch()
    return out


def _truth_runs(folder: Path) -> list[dict[str, dict[str, float]]]:
    runs: list[dict[str, dict[str, float]]] = json.loads((folder / "truth" / "truth.json").read_text())["runs"]
    return runs


def _score(folder: Path, analysis: object) -> dict[str, float]:
    runs = analysis.runs  # type: ignore[attr-defined]
    truth = _truth_runs(folder)
    if len(runs) != len(truth):
        return {"found": float(len(runs))}
    pos, xe, ye, inside, inside_run = [], [], [], [], []
    length = load_config(folder / "station.toml").protocol.length_mm
    lens = analysis.lens  # type: ignore[attr-defined]
    # A pose's own uncertainty: its rest's scatter, the survey's residual, the lens's mapping
    # error where the robot rested (absolute: the floor frame's uncertainty does not cancel).
    lens_abs = lens.working_sigma_mm if lens is not None and lens.refined else 0.0
    survey_rms = analysis.survey.rms_mm  # type: ignore[attr-defined]
    for r, t in zip(runs, truth, strict=True):
        for end in ("start", "stop"):
            got, want = getattr(r, end), t[end]
            e = math.hypot(got.x_mm - want["x_mm"], got.y_mm - want["y_mm"])
            pos.append(e)
            inside.append(e <= 2 * math.sqrt(got.sigma_mm**2 + survey_rms**2 + lens_abs**2))
        s, p = (RestPose(t[e]["x_mm"], t[e]["y_mm"], t[e]["heading_rad"], 0, 0, 1, 0, 0) for e in ("start", "stop"))
        x_s, y_s = in_run_frame(s, p)
        assert r.kind is RunKind.STRAIGHT
        xe.append(r.x_e_mm - (length - x_s))
        ye.append(r.y_e_mm - y_s)
        inside_run.append(abs(xe[-1]) <= 2 * r.sigma_mm)
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    return {"found": float(len(runs)), "pose": rms(pos), "x_e": rms(xe), "y_e": rms(ye),
            "within_2sigma": float(np.mean(inside)), "x_e_within_2sigma": float(np.mean(inside_run)),
            "sigma": float(np.mean([r.sigma_mm for r in runs]))}


def run(only: list[str] | None = None) -> None:
    print("\n== self-calibration: the station's own lens from a hurried clip, with the session's evidence")
    print("   per scene: start/stop position RMS, x_e and y_e RMS against truth (mm); the runs' mean sigma_mm;")
    print("   how often |pose error| and |x_e error| are within 2 sigma (pose: with the lens's absolute mapping error)")
    header = (f"  {'scene':14s} {'lens':16s} {'pose':>6s} {'x_e':>6s} {'y_e':>6s} {'sigma':>6s} {'pose<=2s':>8s} "
              f"{'x_e<=2s':>7s}  note")
    print(header)
    totals: dict[str, list[float]] = {"refined": [], "off": []}
    for name, spec in scenes().items():
        if only and name not in only:
            continue
        folder = rendered(spec)
        cfg = load_config(folder / "station.toml")
        truth_cam = folder / "truth" / "camera_true.toml"
        cam = CACHE / f"{name}.camera.toml"
        try:
            if not cam.exists():
                calibrate_camera(folder / "calibration" / "charuco.mp4",
                                 load_board(folder / "calibration" / "board.toml"), cam)
        except StationError as err:
            print(f"  {name:14s} clip refused: {err}")
            continue
        rows = [("true lens", truth_cam, cfg, LensSource())]
        off = dataclasses.replace(cfg, lens=LensConfig(refine=LensRefinement.OFF))
        rows += [("clip lens", cam, off, LensSource.read(cam)), ("clip + session", cam, cfg, LensSource.read(cam))]
        for label, camera_file, c, source in rows:
            k, _ = load_camera(camera_file)
            try:
                a = analyze_video(folder / "session.mp4", c, k, set_name=name, lens_source=source)
            except StationError as err:
                print(f"  {name:14s} {label:16s} refused: {str(err)[:120]}")
                continue
            s = _score(folder, a)
            note = ""
            if a.lens is not None and a.lens.refined:
                note = f"fx {a.lens.focal_change:+.2%}, working sigma {a.lens.working_sigma_mm:.2f} mm"
            if "pose" not in s:
                print(f"  {name:14s} {label:16s} {int(s['found'])} runs found (truth {len(_truth_runs(folder))})")
                continue
            print(f"  {name:14s} {label:16s} {s['pose']:6.2f} {s['x_e']:6.2f} {s['y_e']:6.2f} {s['sigma']:6.2f} "
                  f"{s['within_2sigma']:8.0%} {s['x_e_within_2sigma']:7.0%}  {note}")
            if label == "clip + session":
                totals["refined"].append(s["within_2sigma"])
            elif label == "clip lens":
                totals["off"].append(s["within_2sigma"])
    if totals["refined"]:
        print(f"  poses within 2 sigma, all scenes: clip lens {np.mean(totals['off']):.0%}, "
              f"clip + session {np.mean(totals['refined']):.0%} (target >= 90 %)")


if __name__ == "__main__":
    run(sys.argv[1:])
