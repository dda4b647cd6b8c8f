"""Self-calibration (issue 9): the station's own lens from a hurried clip, with and without the
session's evidence, against the true lens, on scenes made for it (not the sample).

    .venv/bin/python bench/selfcal.py [scene ...] [--bootstrap N] [--size-sigma-mm S]
                                                 (all of them: the last section of `make bench`)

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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from helpers import truth_calibration

from station.app.analyze import analyze_video
from station.app.lens import calibrate_camera
from station.app.selfcal import LensSource
from station.core.bundle import WHAT_IF
from station.core.calibrator import calibrate_straight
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
        # Five runs each from here: the coverage of the stated uncertainty is counted over runs.
        "lazy-1080p": replace(five(base, 11), name="lazy-1080p", camera=full_hd(k),
                              calibration_clip=replace(lazy, seed=11)),
        "far-1080p-h150": replace(five(base, 12), name="far-1080p-h150", camera=full_hd(k),
                                  calibration_clip=replace(lazy, poses=8, region=0.5, distance_min_mm=1500.0,
                                                           distance_max_mm=2000.0, seed=12),
                                  robot=replace(RobotSpec(), height_mm=150.0)),
        "dark-1080p-k1-0.30": replace(five(base, 13), name="dark-1080p-k1-0.30",
                                      camera=full_hd(replace(k, dist=(-0.30, 0.10, 0.0004, 0.0005, -0.015))),
                                      calibration_clip=replace(lazy, seed=13),
                                      imaging=replace(base.imaging, noise_sigma=4.0, shot_noise=0.1,
                                                      vignetting=0.5, crf=30, clip_crf=30, seed=13)),
        "lazy-h150-k1-0.20": replace(five(base, 14), name="lazy-h150-k1-0.20",
                                     camera=replace(k, dist=(-0.20, 0.05, -0.0003, 0.0004, 0.0)),
                                     calibration_clip=replace(lazy, poses=5, seed=14),
                                     robot=replace(RobotSpec(), height_mm=150.0)),
        "lazy-h300-low": replace(five(base, 15), name="lazy-h300-low",
                                 camera=replace(k, position_mm=(700.0, -40.0, 2300.0),
                                                dist=(-0.30, 0.09, 0.0005, -0.0002, -0.01)),
                                 calibration_clip=replace(lazy, seed=15), robot=replace(RobotSpec(), height_mm=300.0)),
        "lazy-1080p-h90": replace(five(base, 16), name="lazy-1080p-h90",
                                  camera=full_hd(replace(k, dist=(-0.15, 0.03, 0.0002, 0.0003, 0.0))),
                                  calibration_clip=replace(lazy, poses=4, seed=16),
                                  robot=replace(RobotSpec(), height_mm=90.0)),
        # A camera on a wall bracket, 25 deg off vertical: the floor's perspective pins the focal
        # length, and the far side of the image is seen at half the resolution of the near.
        "tilted-25deg": replace(five(base, 17), name="tilted-25deg",
                                camera=replace(k, position_mm=(-420.0, 20.0, 2450.0), look_at_mm=(760.0, 0.0, 0.0)),
                                calibration_clip=replace(lazy, seed=17)),
        # A robot marker printed with a thin quiet zone (6 mm, 2.4 px) on a dark plate.
        "thin-quiet-zone": replace(five(base, 18), name="thin-quiet-zone", calibration_clip=replace(lazy, seed=18),
                                   robot=replace(RobotSpec(), quiet_zone_mm=6.0)),
    }


def five(base: SceneSpec, seed: int) -> SceneSpec:
    """Five runs, their own starts and noise."""
    return replace(base, protocol=replace(base.protocol, runs=5, seed=seed), imaging=replace(base.imaging, seed=seed))


def full_hd(k: CameraSpec) -> CameraSpec:
    """The same lens on a 1920 x 1080 sensor (the field of view kept)."""
    return replace(k, width_px=1920, height_px=1080, fx=k.fx * 1.5, fy=k.fy * 1.5, cx=k.cx * 1.5, cy=k.cy * 1.5)


def rendered(spec: SceneSpec, cache: Path = CACHE) -> Path:
    """The scene rendered into ``cache``, once."""
    out = cache / spec.name
    if not (out / "complete").exists():
        print(f"  rendering {spec.name} into {out} (once) ...", flush=True)
        render_scene(spec, out)
        (out / "complete").touch()
    return out


def _truth_runs(folder: Path) -> list[dict[str, Any]]:
    runs: list[dict[str, Any]] = json.loads((folder / "truth" / "truth.json").read_text())["runs"]
    return runs


@dataclass(frozen=True)
class FactorCheck:
    """A factor measured from the runs against the true poses' value."""

    diff: float          # measured minus truth
    half_width: float    # of the station's 95 % interval (the robot's own scatter included)
    covers: bool         # the interval holds the truth
    measure_sd: float    # 1 sigma of the measurement alone, as the station states it (F_lon; else nan)


@dataclass
class Score:
    """One analysis against truth: per run and per pose errors, their stated sigmas, the factors."""

    pose_err: list[float] = field(default_factory=list)
    pose_sigma: list[float] = field(default_factory=list)
    x_err: list[float] = field(default_factory=list)
    x_sigma: list[float] = field(default_factory=list)
    y_err: list[float] = field(default_factory=list)
    y_sigma: list[float] = field(default_factory=list)
    factors: dict[str, FactorCheck] = field(default_factory=dict)

    def rms(self, v: list[float]) -> float:
        return float(np.sqrt(np.mean(np.square(v)))) if v else math.nan

    def within(self, err: list[float], sigma: list[float]) -> list[bool]:
        return [abs(e) <= 2 * s for e, s in zip(err, sigma, strict=True)]

    def extend(self, other: Score) -> None:
        for f in ("pose_err", "pose_sigma", "x_err", "x_sigma", "y_err", "y_sigma"):
            getattr(self, f).extend(getattr(other, f))


def measured(folder: Path, cfg: Any, camera: Any, label: str, source: LensSource, *,
             name: str, width: int = 15) -> tuple[Any, Score] | None:
    """The scene's session analysed with ``cfg`` and ``camera`` (its intrinsics), and its score
    against the truth; None, having printed why, when the analysis is refused or its runs are not
    the runs rendered."""
    try:
        a = analyze_video(folder / "session.mp4", cfg, camera, set_name=name, lens_source=source)
    except StationError as err:
        print(f"  {name:20s} {label:{width}s} refused: {str(err)[:120]}")
        return None
    sc = _score(folder, a)
    if sc is None:
        print(f"  {name:20s} {label:{width}s} {len(a.runs)} runs found (truth {len(_truth_runs(folder))})")
        return None
    return a, sc


def _score(folder: Path, analysis: Any, analytic_only: bool = False) -> Score | None:
    """None when the runs found are not the runs rendered. ``analytic_only``: the sigmas the
    covariance alone states (the analysis ran a bootstrap; its figure is taken out again)."""
    runs, truth = analysis.runs, _truth_runs(folder)
    if len(runs) != len(truth):
        return None
    cfg = load_config(folder / "station.toml")
    length, h = cfg.protocol.length_mm, cfg.robot_marker.height_mm
    lens = analysis.lens
    # A pose's own uncertainty: its rest's (scatter and shared corner error), the survey's residual,
    # the lens's mapping error where the robot rested (absolute: the floor frame's does not cancel).
    lens_abs = 0.0
    if lens is not None and lens.refined:
        lens_abs = lens.working_sigma_analytic_mm if analytic_only else lens.working_sigma_mm
    survey_rms = analysis.survey.rms_mm
    sc = Score()
    for r, t in zip(runs, truth, strict=True):
        for end in ("start", "stop"):
            got, want = getattr(r, end), t[end]
            sc.pose_err.append(math.hypot(got.x_mm - want["x_mm"], got.y_mm - want["y_mm"]))
            sc.pose_sigma.append(math.sqrt(got.sigma_mm**2 + survey_rms**2 + lens_abs**2))
        s, p = (RestPose(t[e]["x_mm"], t[e]["y_mm"], t[e]["heading_rad"], 0, 0, 1, 0, 0) for e in ("start", "stop"))
        x_s, y_s = in_run_frame(s, p)
        assert r.kind is RunKind.STRAIGHT
        sigma_x, sigma_y = r.sigma_mm, r.lateral_sigma_mm
        if analytic_only and lens is not None and lens.replicas:
            analytic, boot = lens.run_sigma_parts_mm(r.start, r.stop, h)
            used = max(analytic, boot)
            sigma_x, sigma_y = (math.sqrt(max(v**2 - used**2 + analytic**2, 0.0)) for v in (sigma_x, sigma_y))
        sc.x_err.append(r.x_e_mm - (length - x_s))
        sc.y_err.append(r.y_e_mm - y_s)
        sc.x_sigma.append(sigma_x)
        sc.y_sigma.append(sigma_y)
    sc.factors = _factors(folder, analysis, cfg, sc if analytic_only else None)
    return sc


def _factors(folder: Path, analysis: Any, cfg: Any, analytic: Score | None) -> dict[str, FactorCheck]:
    """The seed factors from the measured runs against those from the true poses, with the same
    wheel rotations and the same lambda: what the measurement alone moved, and whether the
    station's 95 % interval holds the truth."""
    truth = truth_calibration(folder)
    runs = analysis.runs
    theta = np.array([t["wheel_left_rad"] for t in _truth_runs(folder)])
    sigma = np.array(analytic.x_sigma if analytic else [r.sigma_mm for r in runs])
    lateral = np.array(analytic.y_sigma if analytic else [r.lateral_sigma_mm for r in runs])
    common = np.minimum([r.common_sigma_mm for r in runs], sigma)
    if analytic:   # the lens's share as the covariance states it
        h = cfg.robot_marker.height_mm
        common = np.array([math.hypot(analysis.survey.rms_mm, analysis.lens.run_sigma_parts_mm(r.start, r.stop, h)[0])
                           for r in runs])
    r0 = cfg.robot
    got = calibrate_straight(np.array([r.x_e_mm for r in runs]), np.array([r.y_e_mm for r in runs]),
                             np.array([r.dtheta_rad for r in runs]), np.array([r.chord_rad for r in runs]),
                             length_mm=cfg.protocol.length_mm, d_left_mm=r0.wheel_diameter_left_mm,
                             d_right_mm=r0.wheel_diameter_right_mm, separation_mm=r0.wheel_separation_mm,
                             theta_left_rad=theta, sigma_mm=sigma, common_sigma_mm=common,
                             lateral_sigma_mm=lateral,
                             lateral_common_sigma_mm=np.minimum([r.lateral_common_sigma_mm for r in runs], lateral),
                             lambda_source=truth.lambda_used)
    # F_lon = L / |(L - dx, dy)| moves by dx / L: a run's own noise averages over the runs, the
    # share all runs have in common (lens, survey) does not. What separates the measured F_lon from
    # the true poses' is this measurement error alone (the robot's scatter is in both).
    own = np.sqrt(np.maximum(np.square(sigma) - np.square(common), 0.0))
    measure_sd = math.hypot(float(np.mean(common)), float(np.sqrt(np.mean(np.square(own)) / len(runs))))
    out = {}
    for name in ("f_lat", "f_lon"):
        est, want = getattr(got, name), getattr(truth, name).value
        out[name] = FactorCheck(est.value - want, 0.5 * (est.ci95[1] - est.ci95[0]),
                                est.ci95[0] <= want <= est.ci95[1],
                                measure_sd / cfg.protocol.length_mm if name == "f_lon" else math.nan)
    return out


def run(only: list[str] | None = None, *, bootstrap: int = 30, size_sigma_mm: float | None = None) -> None:
    print("\n== self-calibration: the station's own lens from a hurried clip, with the session's evidence")
    print("   per scene: start/stop position, run-frame x_e and y_e against truth, RMS mm; mean stated sigma of")
    print("   x_e and y_e; how often |error| <= 2 sigma (pose, x_e, y_e); F_lat, F_lon minus the true poses'")
    print(f"   (1e-4) and the half-width of the station's 95 % interval, * where it misses. clip + session: [lens] bootstrap = {bootstrap}")
    print(f"  {'scene':20s} {'lens':15s} {'pose':>5s} {'x_e':>5s} {'y_e':>5s} {'sd_x':>5s} {'sd_y':>5s} "
          f"{'2s:pose':>7s} {'x_e':>4s} {'y_e':>4s} {'dF_lat':>12s} {'dF_lon':>12s}  note")
    pooled = {"analytic": Score(), "stated": Score()}
    factor_cover: dict[str, list[FactorCheck]] = {"analytic": [], "stated": []}
    worst: dict[str, float] = {"pose": 0.0, "x_e": 0.0, "y_e": 0.0, "f": 0.0}
    scenes_measured = 0
    per_scene: list[tuple[FactorCheck, float]] = []   # F_lon; its lens sd with the floor surveyed exactly
    names = [n for n in scenes() if not only or n in only]
    for name in names:
        spec = scenes()[name]
        folder = rendered(spec)
        cfg = load_config(folder / "station.toml")
        # Measured even above the refusal limit, so the bench shows what it would have been.
        limit = cfg.lens.max_sigma_mm
        cfg = dataclasses.replace(cfg, lens=dataclasses.replace(cfg.lens, max_sigma_mm=1e9))
        if size_sigma_mm is not None:   # the marker's side measured better (calipers) than a ruler does
            cfg = dataclasses.replace(cfg, robot_marker=dataclasses.replace(cfg.robot_marker,
                                                                            size_sigma_mm=size_sigma_mm))
        cam = CACHE / f"{name}.camera.toml"
        try:
            if not cam.exists():
                calibrate_camera(folder / "calibration" / "charuco.mp4",
                                 load_board(folder / "calibration" / "board.toml"), cam)
        except StationError as err:
            print(f"  {name:20s} clip refused: {err}")
            continue
        rows = [("true lens", folder / "truth" / "camera_true.toml", cfg, LensSource())]
        off = dataclasses.replace(cfg, lens=LensConfig(refine=LensRefinement.OFF))
        boot = dataclasses.replace(cfg, lens=dataclasses.replace(cfg.lens, bootstrap=bootstrap))
        rows += [("clip lens", cam, off, LensSource.read(cam)), ("clip + session", cam, boot, LensSource.read(cam))]
        for label, camera_file, c, source in rows:
            k, _ = load_camera(camera_file)
            got = measured(folder, c, k, label, source, name=name)
            if got is None:
                continue
            a, sc = got
            note = ""
            if a.lens is not None and a.lens.refined:
                parts = [a.lens.run_sigma_parts_mm(r.start, r.stop, c.robot_marker.height_mm) for r in a.runs]
                worst_run = max(p[0] for p in parts)   # the default ([lens] bootstrap = 0) decides on this
                budget = a.lens.budget_mm([(r.start, r.stop) for r in a.runs], c.robot_marker.height_mm)
                note = (f"session moved fx {a.lens.focal_change:+.2%}; lens sd of a run: covariance "
                        f"{np.mean([p[0] for p in parts]):.2f}, bootstrap {np.mean([p[1] for p in parts]):.2f} mm"
                        "; exact survey/print/lens/all " + "/".join(f"{budget[k]:.2f}" for k in WHAT_IF))
                if worst_run > limit:
                    note += f"; REFUSED by default ({worst_run:.2f} mm > {limit:g} mm)"
            inside = [np.mean(sc.within(e, s)) for e, s in ((sc.pose_err, sc.pose_sigma), (sc.x_err, sc.x_sigma),
                                                            (sc.y_err, sc.y_sigma))]
            flags = {n: f"{f.diff * 1e4:+6.2f}{' ' if f.covers else '*'}\u00b1{f.half_width * 1e4:<4.1f}"
                     for n, f in sc.factors.items()}
            note = f"F_lon measurement sd {sc.factors['f_lon'].measure_sd * 1e4:.1f}e-4; {note}"
            print(f"  {name:20s} {label:15s} {sc.rms(sc.pose_err):5.2f} {sc.rms(sc.x_err):5.2f} {sc.rms(sc.y_err):5.2f} "
                  f"{np.mean(sc.x_sigma):5.2f} {np.mean(sc.y_sigma):5.2f} {inside[0]:7.0%} {inside[1]:4.0%} "
                  f"{inside[2]:4.0%} {flags['f_lat']:>12s} {flags['f_lon']:>12s}  {note}")
            if label == "clip + session":
                scenes_measured += 1
                pooled["stated"].extend(sc)
                factor_cover["stated"] += list(sc.factors.values())
                per_scene.append((sc.factors["f_lon"], budget.get("survey", math.nan) / c.protocol.length_mm
                                  if a.lens is not None and a.lens.refined else math.nan))
                analytic = _score(folder, a, analytic_only=True)
                assert analytic is not None
                pooled["analytic"].extend(analytic)
                factor_cover["analytic"] += list(analytic.factors.values())
                worst = {"pose": max(worst["pose"], sc.rms(sc.pose_err)), "x_e": max(worst["x_e"], sc.rms(sc.x_err)),
                         "y_e": max(worst["y_e"], sc.rms(sc.y_err)),
                         "f": max(worst["f"], *(abs(f.diff) for f in sc.factors.values()))}
    if not scenes_measured:
        return
    print(f"  clip + session over {scenes_measured} of {len(names)} scenes: worst RMS pose {worst['pose']:.2f} mm "
          f"(target 0.5), x_e {worst['x_e']:.2f}, y_e {worst['y_e']:.2f} mm (target 1.0); worst |dF| "
          f"{worst['f'] * 1e4:.2f}e-4 (target 2e-4)")
    for kind, sc in pooled.items():
        rates = [np.mean(sc.within(e, s)) for e, s in ((sc.pose_err, sc.pose_sigma), (sc.x_err, sc.x_sigma),
                                                      (sc.y_err, sc.y_sigma))]
        cover = np.mean([f.covers for f in factor_cover[kind]])
        print(f"  within 2 sigma with the {kind:8s} sigma, {len(sc.x_err)} runs: poses {rates[0]:.0%}, x_e {rates[1]:.0%}, "
              f"y_e {rates[2]:.0%} (target >= 90 %); factor 95 % intervals hold the truth "
              f"{cover:.0%} of {len(factor_cover[kind])}")
    # What the evidence allows: the measurement's own sigma of F_lon (lens and survey shared by every
    # run, each run's noise over the runs), as stated and as it would be with the floor markers'
    # positions known exactly (as they are in these renders, where the config states a tape's
    # 0.5 mm), against the target; and the errors measured in each (about 1 RMS when honest).
    for label, sd in (("as stated", np.array([f.measure_sd for f, _ in per_scene])),
                      ("survey exact", np.array([e for _, e in per_scene]))):
        z = np.array([f.diff for f, _ in per_scene]) / sd
        print(f"  F_lon measurement sd {label:12s}: {np.nanmin(sd) * 1e4:.1f} to {np.nanmax(sd) * 1e4:.1f}e-4 "
              f"(median {np.nanmedian(sd) * 1e4:.1f}); above 1e-4, where 2e-4 is under 2 sigma, on "
              f"{int(np.sum(sd > 1e-4))} of {sd.size} scenes; error / sd RMS {float(np.sqrt(np.nanmean(z ** 2))):.2f}, "
              f"|error| <= 2 sd on {np.nanmean(np.abs(z) <= 2):.0%}")


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="*", help="scene names (default: all)")
    parser.add_argument("--bootstrap", type=int, default=30, help="[lens] bootstrap of the session rows")
    parser.add_argument("--size-sigma-mm", type=float, help="[robot_marker] size_sigma_mm (default: the config's)")
    a = parser.parse_args()
    run(a.scenes, bootstrap=a.bootstrap, size_sigma_mm=a.size_sigma_mm)
