"""Benchmarks: accuracy and speed of the station, measured side by side in one run.

    make bench            (or: .venv/bin/python bench/run.py [SCENE_DIR])

SCENE_DIR defaults to sample_videos/before/ (rendered by `make samples`). Prints, for the
foundation: the renderer checked against its own truth, corner refinements compared,
the lens calibration against truth and against the real reference photos, the floor
survey's mapping error on the robot-marker plane, and the spread of lens calibrations
over simulated clips (what a single rendered clip can and cannot promise); then each
module's section (bench/*.py), the lab's own inputs (bench/lab_inputs.py) among them.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

import analysis
import batch
import closed_loop
import holonomic
import lab_inputs
import live_headroom
import liveview
import robot_targets
import selfcal
import throughput
from helpers import measured_poses

from station.app.lens import calibrate_camera
from station.app.survey import survey
from station.core.camera import Intrinsics, plane_mapping_error
from station.core.marker import marker_corners_xy
from station.core.targets import CharucoSpec, CornerRefinement
from station.io.config import FloorMarkerConfig, load_config
from station.io.targetfile import load_board
from station.io.video import VideoReader
from station.synth.raycast import background, ray_grid
from station.synth.render import (
    board_keyframes,
    load_rendered,
    render_calibration_clip,
    resolve_board,
    true_camera,
)
from station.synth.scene import CalibrationClipSpec, SceneSpec, load_scene
from station.vision.detect import MarkerDetector
from station.vision.lens import calibrate_from_frames
from station.vision.refine import refine_marker_corners
from station.vision.survey import solve_survey

REAL = ROOT.parent / "shared" / "real_data" / "opencv_contrib_aruco"


def section(title: str) -> None:
    print(f"\n== {title}")


def renderer(scene_dir: Path, spec: SceneSpec) -> None:
    section("renderer: detections with the TRUE camera vs truth (rest frames, no hand)")
    sc = load_rendered(scene_dir)
    df = measured_poses(scene_dir, sc.camera, spec.robot)
    rest = df[(df.phase == "rest") & (df.hand == 0)]
    per_rest = rest.groupby("x_true")[["dx", "dy"]].median()
    print(f"  frames {len(rest)}; per-frame |error| max {np.hypot(rest.dx, rest.dy).max():.3f} mm, "
          f"std x {rest.dx.std():.3f} y {rest.dy.std():.3f} mm, heading max {rest.dth_deg.abs().max():.3f} deg")
    print(f"  per-rest medians ({len(per_rest)} rests): max |error| {np.abs(per_rest.to_numpy()).max():.3f} mm"
          "   (target < 0.3 mm)")


def refinements(scene_dir: Path, spec: SceneSpec) -> None:
    section("corner refinement on floor markers: error vs projected truth (px) and time per marker")
    sc = load_rendered(scene_dir)
    cfg = load_config(scene_dir / "station.toml")
    truth = {m.id: sc.camera.project(np.column_stack([
        marker_corners_xy(m.x_mm + m.bump_mm[0], m.y_mm + m.bump_mm[1], np.radians(m.yaw_deg),
                          spec.floor.marker_size_mm), np.zeros(4)])) for m in spec.floor.markers}
    frames = []
    with VideoReader(sc.video) as r:
        for f in r:
            if f.index % 40 == 0:
                frames.append(f.gray)
            if len(frames) == 12:
                break
    print(f"  {'method':24s} {'mean dx':>8s} {'mean dy':>8s} {'RMS':>7s} {'max':>7s} {'ms/marker':>10s}")
    for ref in CornerRefinement:
        for edge in (False, True):
            det = MarkerDetector(cfg.floor.dictionary, ref)
            errs, n, t0 = [], 0, time.perf_counter()
            for g in frames:
                for mid, c in det.detect(g).as_dict().items():
                    if mid not in truth:
                        continue
                    if edge:
                        c2 = refine_marker_corners(g, c, sc.camera.intrinsics)
                        c = c if c2 is None else c2
                    errs.append(c - truth[mid])
                    n += 1
            dt = (time.perf_counter() - t0) / max(n, 1) * 1e3
            e = np.concatenate(errs)
            name = ref.value + (" + edge lines" if edge else "")
            print(f"  {name:24s} {e[:, 0].mean():+8.3f} {e[:, 1].mean():+8.3f} {np.sqrt((e**2).mean()):7.3f} "
                  f"{np.abs(e).max():7.3f} {dt:10.2f}")


def bench_clip(spec: SceneSpec, scene_dir: Path) -> Path:
    """The sample scene's lens clip at the session's own quality (crf 20), rendered once.

    The bundled clip is encoded harder (crf 26) to keep sample_videos/ under 20 MB; the
    station's accuracy with a calibrated lens is measured on a clip as a lab would record it.
    """
    out = analysis.CACHE / "clip" / "charuco.mp4"
    if not out.exists():
        print(f"  rendering the lens clip at crf {spec.imaging.crf} into {out} (once) ...", flush=True)
        out.parent.mkdir(parents=True, exist_ok=True)
        camera = true_camera(spec)
        grid = ray_grid(camera, spec.imaging.clip_supersample, seed=1)
        board = load_board(resolve_board(spec.calibration_clip.board, scene_dir))
        part = out.with_suffix(".part.mp4")
        render_calibration_clip(replace(spec, imaging=replace(spec.imaging, clip_crf=None)), camera, grid,
                                background(grid, spec.floor), board, part)
        part.rename(out)
    return out


def lens(scene_dir: Path, spec: SceneSpec) -> Intrinsics | None:
    section("lens calibration")
    sc = load_rendered(scene_dir)
    cal = None
    clips = [("bundled clip", sc.calibration_clip)] if sc.calibration_clip is not None else []
    clips.append((f"clip at crf {spec.imaging.crf}", bench_clip(spec, scene_dir)))
    for label, clip in clips:
        if clip is None:
            continue
        t0 = time.perf_counter()
        cal = calibrate_camera(clip, load_board(resolve_board(spec.calibration_clip.board, scene_dir)), None)
        k, t = cal.intrinsics, sc.camera.intrinsics
        print(f"  {label}: {len(cal.views)} of {cal.candidates} views, RMS {cal.rms_px:.3f} px, "
              f"{time.perf_counter() - t0:.1f} s")
        print(f"    fx {(k.fx / t.fx - 1) * 100:+.3f} %  fy {(k.fy / t.fy - 1) * 100:+.3f} %  (target 0.5 %); "
              f"principal point ({k.cx - t.cx:+.2f}, {k.cy - t.cy:+.2f}) px (target 3 px); "
              f"k1 {k.dist[0]:+.4f} vs {t.dist[0]:+.4f}")
    # The rest of the bench uses the last: the clip at the session's quality.
    if REAL.is_dir():
        board = CharucoSpec(5, 7, 40.0, 20.0, "DICT_6X6_250")
        imgs = [(f"img_0{i}", cv2.imread(str(REAL / "images" / f"img_0{i}.jpg"), 0)) for i in range(4)]
        # The reference is OpenCV's calibration on its own saddle-point corners: compared on those.
        # Four photos do not pin this lens (fx 326-660 px as k2, k3 are held or freed), so the
        # squares' corners are shown beside it with their stated deviation.
        ref = (452.51, 456.77, 317.70, 277.75)
        for label, squares in (("detector's corners", False), ("squares' corners", True)):
            c = calibrate_from_frames(lambda: imgs, board, consecutive=False, min_coverage=0.25,
                                      from_squares=squares)
            r = c.intrinsics
            print(f"  real photos img_00..03, {label}: fx {r.fx:.1f} ({(r.fx / ref[0] - 1) * 100:+.2f} %, "
                  f"sd {c.std_devs[0]:.1f} px), fy {r.fy:.1f} ({(r.fy / ref[1] - 1) * 100:+.2f} %), cx {r.cx:.1f}, "
                  f"cy {r.cy:.1f}, RMS {c.rms_px:.3f} px vs reference 452.5 / 456.8 / 317.7 / 277.8 (target 2 % "
                  "on the detector's corners)")
    return cal.intrinsics if cal else None


def survey_error(scene_dir: Path, calibrated: Intrinsics | None, spec: SceneSpec) -> None:
    section("floor survey: pixel -> robot-marker plane vs truth, across the image (mm)")
    sc = load_rendered(scene_dir)
    taped = load_config(scene_dir / "station.toml")
    # The same config with the floor markers where they truly are: the instrument alone,
    # without the tape measure's scatter that the sample's station.toml carries.
    exact = replace(taped, floor=replace(taped.floor, markers=tuple(
        FloorMarkerConfig(m.id, m.x_mm, m.y_mm, m.yaw_deg) for m in spec.floor.markers)))
    h = taped.robot_marker.height_mm
    for name, k, cfg in (("true lens, exact", sc.camera.intrinsics, exact),
                         ("true lens, taped", sc.camera.intrinsics, taped),
                         ("calibrated, taped", calibrated, taped)):
        if k is None:
            continue
        res = survey(cfg, sc.video, intrinsics=k)
        e = plane_mapping_error(res.camera, sc.camera, h)
        c = plane_mapping_error(res.camera, sc.camera, h, margin=0.1)
        print(f"  {name:18s} RMS {np.sqrt(np.mean(e**2)):.3f}  max {e.max():.3f}  central-80% max {c.max():.3f}"
              f"   survey residual {res.rms_mm:.3f} mm   (targets: max 0.5 true, 1.5 calibrated)")


def lens_spread(spec: SceneSpec, seeds: int = 10) -> None:
    section(f"lens spread: {seeds} simulated clips (true corners + 0.12 px noise), survey, plane error")
    from station.synth.render import true_camera

    cam = true_camera(spec)
    board = load_board(ROOT / "calibration_targets" / "charuco_a3.toml")
    obj = board.corner_points_mm()
    surveyed = {m.id: np.column_stack([marker_corners_xy(m.x_mm, m.y_mm, np.radians(m.yaw_deg), 150.0),
                                       np.zeros(4)]) for m in spec.floor.markers}
    rows = []
    for seed in range(seeds):
        s = replace(spec, calibration_clip=replace(CalibrationClipSpec(), seed=seed))
        rng = np.random.default_rng(seed)
        o, i = [], []
        for r, t in board_keyframes(s, cam, board):
            p = cam.project(obj @ r.T + t)
            ok = (p[:, 0] > 5) & (p[:, 0] < cam.intrinsics.width_px - 5) & (p[:, 1] > 5) & (
                p[:, 1] < cam.intrinsics.height_px - 5)
            for _ in range(3) if ok.sum() >= 6 else ():
                o.append(obj[ok].astype(np.float32))
                i.append((p[ok] + rng.normal(0, 0.12, (ok.sum(), 2))).astype(np.float32))
        _, km, d, *_ = cv2.calibrateCamera(o, i, (cam.intrinsics.width_px, cam.intrinsics.height_px),
                                           np.eye(3), np.zeros(5))
        dd = np.asarray(d).ravel()
        k = Intrinsics(cam.intrinsics.width_px, cam.intrinsics.height_px, km[0, 0], km[1, 1], km[0, 2],
                       km[1, 2], (dd[0], dd[1], dd[2], dd[3], dd[4]))
        det = [{mid: cam.project(c) for mid, c in surveyed.items()}]
        res = solve_survey(k, surveyed, det, outlier_mm=8.0)
        e = plane_mapping_error(res.camera, cam, spec.robot.height_mm)
        c = plane_mapping_error(res.camera, cam, spec.robot.height_mm, margin=0.1)
        rows.append((e.max(), c.max(), np.sqrt(np.mean(e**2))))
    a = np.array(rows)
    print(f"  whole-image max: median {np.median(a[:, 0]):.2f}, worst {a[:, 0].max():.2f} mm; "
          f"central-80% max: median {np.median(a[:, 1]):.2f}, worst {a[:, 1].max():.2f} mm; "
          f"RMS median {np.median(a[:, 2]):.2f} mm")


def main() -> None:
    scene_dir = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "sample_videos" / "before"
    if not (scene_dir / "truth" / "truth.json").exists():
        raise SystemExit(f"{scene_dir} holds no rendered scene: run `make samples` first")
    spec = load_scene(scene_dir / "scene.toml") if (scene_dir / "scene.toml").exists() else SceneSpec()
    print(f"benchmarks on {scene_dir}")
    renderer(scene_dir, spec)
    refinements(scene_dir, spec)
    k = lens(scene_dir, spec)
    survey_error(scene_dir, k, spec)
    lens_spread(spec)
    analysis.run(scene_dir, k)
    throughput.run(scene_dir)
    closed_loop.run()
    holonomic.run()
    batch.run(scene_dir.parent, scene_dir / "truth" / "camera_true.toml")
    batch.per_core(scene_dir.parent)
    selfcal.run()
    lab_inputs.run()
    lab_inputs.dark_room_own_lens()
    robot_targets.run()
    robot_targets.fleet_run()
    liveview.run(scene_dir / "session.mp4")
    live_headroom.run()


if __name__ == "__main__":
    main()
