"""The lab's own inputs (issue 30): uneven floors, a typed marker height off, a survey taped with a
tape's errors, on scenes made for it (not the samples), against the truth.

    .venv/bin/python bench/lab_inputs.py [scene ...]     (all of them: a section of `make bench`)

Each scene is rendered once into out/bench/lab_inputs/ (about a minute each at 720p, three at
1080p). The true lens throughout, so that what is measured is what the lab's inputs do; the
inputs are what the scene's lab typed (its survey, height, side, and what it says of its floor)
and, beside them, the same video with the true inputs typed (the reference column). Printed
per scene: start/stop positions and run-frame x_e against truth (RMS, mm), the mean stated sigma
of x_e, |error| / sigma RMS of x_e and y_e (an honest sigma gives about 1), how often x_e, y_e
and the poses are within twice their sigma, and what the analysis warned of the inputs.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from selfcal import Score, measured, rendered

from station.app.lens import calibrate_camera
from station.app.selfcal import LensSource
from station.errors import StationError
from station.io.camerafile import load_camera
from station.io.config import FloorHeightConfig, LensConfig, LensRefinement, StationConfig, load_config
from station.io.targetfile import load_board
from station.synth.scene import (
    BumpSpec,
    CalibrationClipSpec,
    CameraSpec,
    FloorSpec,
    ImagingSpec,
    LabInputsSpec,
    ProtocolSpec,
    RobotSpec,
    SceneSpec,
)

CACHE = ROOT / "out" / "bench" / "lab_inputs"


def relief(seed: int, *, amplitude_mm: float = 3.0) -> tuple[BumpSpec, ...]:
    """A floor of bumps and dips 2-3 mm high and 450-700 mm wide (steepest about 3-4 mm/m), some
    under the path (x 0-1000) and some under the floor markers."""
    rng = np.random.default_rng(seed)
    bumps = []
    for i in range(5):
        x = rng.uniform(-300.0, 1300.0) if i < 3 else rng.uniform(-600.0, 2100.0)
        y = rng.uniform(-250.0, 250.0) if i < 3 else rng.uniform(-750.0, 750.0)
        height = rng.uniform(2.0 / 3.0, 1.0) * amplitude_mm * rng.choice([-1.0, 1.0])
        bumps.append(BumpSpec(round(float(x), 1), round(float(y), 1), round(float(rng.uniform(450.0, 700.0)), 1),
                              round(float(height), 2)))
    return tuple(bumps)


def within(floor: FloorSpec, flatness_mm: float = 3.0, slope_mm_per_m: float = 4.0) -> FloorSpec:
    """The floor with its relief scaled so that it just meets an ordinary lab floor's bounds
    (the defaults of [floor] flatness_mm and slope_mm_per_m): one of them reached, neither passed."""
    flat, steep = floor_figures(replace(SceneSpec(), floor=floor))
    k = min(flatness_mm / flat, slope_mm_per_m / steep)
    return replace(floor, bumps=tuple(replace(b, height_mm=round(b.height_mm * k, 3)) for b in floor.bumps))


def floor_figures(spec: SceneSpec) -> tuple[float, float]:
    """How far (mm) and how steeply (mm/m) the floor under the working area departs from the plane
    through the floor markers: what a lab's flatness_mm and slope_mm_per_m should say."""
    f = spec.floor
    if not f.bumps:
        return 0.0, 0.0
    m = np.array([[k.x_mm, k.y_mm, float(f.height_mm(k.x_mm, k.y_mm))] for k in f.markers])
    plane, *_ = np.linalg.lstsq(np.column_stack([np.ones(len(m)), m[:, :2]]), m[:, 2], rcond=None)
    xs, ys = np.meshgrid(np.linspace(-400.0, 1400.0, 37), np.linspace(-400.0, 400.0, 17))
    z = f.height_mm(xs, ys) - (plane[0] + plane[1] * xs + plane[2] * ys)
    slopes = [math.hypot(gx - plane[1], gy - plane[2]) for gx, gy in (f.slope(float(x), float(y))
                                                                       for x, y in zip(xs.ravel(), ys.ravel(), strict=True))]
    return float(np.abs(z).max()), 1000.0 * max(slopes)


def grid(step_x: float = 250.0, ys: tuple[float, ...] = (-500.0, -250.0, 0.0, 250.0, 500.0)) -> tuple[tuple[float, float], ...]:
    """Where a lab with a laser level measured its floor: a grid over the working area."""
    return tuple((float(x), y) for x in np.arange(-500.0, 1751.0, step_x) for y in ys)


def full_hd(k: CameraSpec) -> CameraSpec:
    return replace(k, width_px=1920, height_px=1080, fx=k.fx * 1.5, fy=k.fy * 1.5, cx=k.cx * 1.5, cy=k.cy * 1.5)


def typical_lab(seed: int) -> LabInputsSpec:
    """A lab's typed inputs with the errors of a ruler (height, 1 mm) and of a printed side
    (0.2 mm), stated at the station's defaults."""
    rng = np.random.default_rng(seed)
    return LabInputsSpec(height_error_mm=round(float(rng.normal(0.0, 1.0)), 2),
                         size_error_mm=round(float(rng.normal(0.0, 0.2)), 3))


def scenes() -> dict[str, SceneSpec]:
    base = replace(SceneSpec(name="lab"), imaging=replace(ImagingSpec(), fps=15.0),
                   protocol=replace(ProtocolSpec(), runs=5, length_mm=1000.0, rest_before_s=1.2,
                                    rest_after_s=1.5, hand_reach_s=0.5),
                   calibration_clip=replace(CalibrationClipSpec(), enabled=False))
    k = CameraSpec()

    def scene(name: str, seed: int, **kw: object) -> SceneSpec:
        spec = replace(base, name=name, protocol=replace(base.protocol, seed=seed),
                       imaging=replace(base.imaging, seed=seed))
        return replace(spec, **kw)  # type: ignore[arg-type]

    taped = FloorSpec(survey_noise_mm=0.5)
    out = {
        # Uneven floors, said nothing of (the default), or their flatness stated.
        "bumpy-default": scene("bumpy-default", 41, floor=within(replace(taped, bumps=relief(41), survey_seed=41))),
        "bumpy-stated": scene("bumpy-stated", 42, floor=within(replace(taped, bumps=relief(42), survey_seed=42)),
                              lab=LabInputsSpec(flatness_mm=3.0, slope_mm_per_m=4.0)),
        "bumpy-1080p-h150": scene("bumpy-1080p-h150", 43, camera=full_hd(k),
                                  floor=within(replace(taped, bumps=relief(43), survey_seed=43)),
                                  robot=replace(RobotSpec(), height_mm=150.0)),
        "bumpy-h350-low": scene("bumpy-h350-low", 44, camera=replace(k, position_mm=(700.0, -40.0, 2300.0)),
                                floor=within(replace(taped, bumps=relief(44), survey_seed=44)),
                                robot=replace(RobotSpec(), height_mm=350.0)),
        # Heights measured on a grid, and calipers-grade inputs (a height gauge, calipers, a
        # careful survey): what measuring the floor buys.
        "bumpy-heights": scene("bumpy-heights", 45, floor=within(replace(FloorSpec(survey_noise_mm=0.2, survey_seed=45),
                                                                         bumps=relief(45))),
                               lab=LabInputsSpec(floor_heights_at=grid(), heights_noise_mm=0.2, heights_sigma_mm=0.3,
                                                 height_sigma_mm=0.2, size_sigma_mm=0.05)),
        "bumpy-heights-1080p": scene("bumpy-heights-1080p", 46, camera=full_hd(k),
                                     floor=within(replace(FloorSpec(survey_noise_mm=0.2, survey_seed=46), bumps=relief(46))),
                                     lab=LabInputsSpec(floor_heights_at=grid(), heights_noise_mm=0.2,
                                                       heights_sigma_mm=0.3, height_sigma_mm=0.2, size_sigma_mm=0.05)),
        # A typed height off (a flat floor): 2 mm, inside a ruler's sigma twice; 10 mm, a warning.
        "height+2": scene("height+2", 47, lab=LabInputsSpec(height_error_mm=2.0, flatness_mm=0.5, slope_mm_per_m=0.5)),
        "height-2-1080p": scene("height-2-1080p", 48, camera=full_hd(k),
                                lab=LabInputsSpec(height_error_mm=-2.0, flatness_mm=0.5, slope_mm_per_m=0.5)),
        "height+10": scene("height+10", 49, lab=LabInputsSpec(height_error_mm=10.0)),
        # A dark, noisy, flickering 1080p room on an uneven floor. Its rests are the 2 s a lab
        # gives them: under a 6 % flicker the marker's edges breathe, and the 1.2 s of the other
        # scenes leave less than the window and min_rest_s the segmentation needs.
        "dark-1080p-bumpy": scene("dark-1080p-bumpy", 50, camera=full_hd(k),
                                  floor=within(replace(taped, bumps=relief(50), survey_seed=50)),
                                  protocol=replace(base.protocol, rest_before_s=2.0, rest_after_s=2.5, seed=50),
                                  imaging=replace(base.imaging, brightness=0.4, noise_sigma=6.0, shot_noise=0.1,
                                                  vignetting=0.5, flicker=0.06, crf=30, seed=50)),
    }
    # Labs as they are: every input typed with a ruler's and a tape's errors, floors uneven,
    # nothing stated beyond the defaults.
    for i in range(4):
        name = f"typical-{i}" + ("-1080p" if i % 2 else "")
        out[name] = scene(name, 60 + i, camera=full_hd(k) if i % 2 else k,
                          floor=within(replace(taped, bumps=relief(60 + i), survey_seed=60 + i)),
                          lab=typical_lab(60 + i))
    return out


def true_inputs(spec: SceneSpec, cfg: StationConfig) -> StationConfig:
    """The config with the truth typed: the survey without the tape's errors, the height and side
    as built, the floor's true heights at the markers' grid. The reference column."""
    rm = replace(cfg.robot_marker, height_mm=spec.robot.height_mm, size_mm=spec.robot.marker_size_mm)
    markers = tuple(replace(m, x_mm=f.x_mm, y_mm=f.y_mm) for m, f in zip(cfg.floor.markers, spec.floor.markers,
                                                                          strict=True))
    heights = tuple(FloorHeightConfig(x, y, float(spec.floor.height_mm(x, y))) for x, y in grid(125.0))
    floor = replace(cfg.floor, markers=markers, heights=heights if spec.floor.bumps else (),
                    heights_sigma_mm=0.05, flatness_mm=0.0, slope_mm_per_m=0.0)
    return replace(cfg, robot_marker=rm, floor=floor)


def _held(sc: Score, name: str) -> str:
    """Whether the factor's 95 % interval from this scene's runs holds the true poses' value."""
    return "yes" if sc.factors[name].covers else "NO"


def _ratio_rms(err: list[float], sigma: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(np.array(err) / np.array(sigma)))))


def run(only: list[str] | None = None) -> None:
    print("\n== the lab's inputs: uneven floors, typed heights, taped surveys (true lens; issue 30)")
    print("   per scene: start/stop position and x_e against truth (RMS mm), mean sigma of x_e, |error|/sigma RMS of")
    print("   x_e and y_e (honest: about 1), share within 2 sigma (pose, x_e, y_e), whether F_lat's and F_lon's 95 %")
    print("   intervals from the 5 runs hold the factors of the true poses; 'true inputs': the same video, the truth")
    print("   typed (survey, height, side, the floor's heights)")
    print(f"  {'scene':20s} {'inputs':11s} {'pose':>5s} {'x_e':>5s} {'sd_x':>5s} {'x/sd':>5s} {'y/sd':>5s} "
          f"{'2s:pose':>7s} {'x_e':>4s} {'y_e':>4s} {'95%:lat':>7s} {'lon':>3s}  warnings")
    # Honesty is judged over the labs whose typed inputs are within what they state; the scenes
    # that type a height 2 or 10 mm off on purpose are printed, not pooled.
    pooled: dict[str, Score] = {"typed": Score(), "true": Score()}
    held: dict[str, list[bool]] = {"typed": [], "true": []}   # the factors' intervals, scene by scene
    for name, spec in scenes().items():
        if only and name not in only:
            continue
        folder = rendered(spec, CACHE)
        flat, steep = floor_figures(spec)
        if flat:
            print(f"  {name:20s} (floor: within {flat:.1f} mm of the markers' plane, {steep:.1f} mm/m at its steepest)")
        cfg = load_config(folder / "station.toml")
        cfg = dataclasses.replace(cfg, lens=LensConfig(refine=LensRefinement.OFF))
        k, _ = load_camera(folder / "truth" / "camera_true.toml")
        for label, c in (("as typed", cfg), ("true inputs", true_inputs(spec, cfg))):
            got = measured(folder, c, k, label, LensSource(), name=name, width=11)
            if got is None:
                continue
            a, sc = got
            # A pose's own sigma: its rest's, the survey's residual, and what the floor and the
            # typed height leave at that place (their shares of a run are of its two ends).
            model = c.floor.model(c.robot_marker.height_sigma_mm)
            centre, h = a.survey.camera.pose.center_mm, c.robot_marker.height_mm
            kh = model.scale_sigma(float(centre[2]), h)
            sc.pose_sigma = [math.hypot(end.sigma_mm, a.survey.rms_mm, model.rest(end, centre, h)[1].largest_mm,
                                        math.hypot(end.x_mm - centre[0], end.y_mm - centre[1]) * kh)
                             for r in a.runs for end in (r.start, r.stop)]
            warned = [n for n in a.notes if "height_mm" in n or "size_mm" in n or "exposure or focus" in n
                      or "floor.heights" in n]
            inside = [np.mean(sc.within(e, s)) for e, s in ((sc.pose_err, sc.pose_sigma), (sc.x_err, sc.x_sigma),
                                                            (sc.y_err, sc.y_sigma))]
            note = ("WARNS: " + warned[0][:150]) if warned else ""
            print(f"  {name:20s} {label:11s} {sc.rms(sc.pose_err):5.2f} {sc.rms(sc.x_err):5.2f} "
                  f"{np.mean(sc.x_sigma):5.2f} {_ratio_rms(sc.x_err, sc.x_sigma):5.2f} "
                  f"{_ratio_rms(sc.y_err, sc.y_sigma):5.2f} {inside[0]:7.0%} {inside[1]:4.0%} {inside[2]:4.0%} "
                  f"{_held(sc, 'f_lat'):>7s} {_held(sc, 'f_lon'):>3s}  {note}",
                  flush=True)
            if not name.startswith("height"):
                kind = "typed" if label == "as typed" else "true"
                pooled[kind].extend(sc)
                held[kind] += [sc.factors[f].covers for f in ("f_lat", "f_lon")]
    for kind, sc in pooled.items():
        if not sc.x_err:
            continue
        rates = [np.mean(sc.within(e, s)) for e, s in ((sc.pose_err, sc.pose_sigma), (sc.x_err, sc.x_sigma),
                                                      (sc.y_err, sc.y_sigma))]
        print(f"  {kind} inputs, {len(sc.x_err)} runs of the labs within their stated sigmas: |error|/sigma RMS x_e {_ratio_rms(sc.x_err, sc.x_sigma):.2f}, "
              f"y_e {_ratio_rms(sc.y_err, sc.y_sigma):.2f} (target 0.8-1.25); within 2 sigma: poses {rates[0]:.0%}, "
              f"x_e {rates[1]:.0%}, y_e {rates[2]:.0%} (target 90-97 %); F_lat's and F_lon's 95 % intervals "
              f"hold the true poses' factors in {sum(held[kind])} of {len(held[kind])}")


def dark_room_own_lens(bootstrap: int = 30) -> None:
    """The dark room measured as a lab measures it: the lens from a clip filmed in the same dim,
    noisy, flickering light (the station's calibrate-camera), refined by the session, its typed
    inputs as the lab typed them. Issue 30's line: run-frame RMS <= 1.5 mm, none outside 2 sigma."""
    dark = scenes()["dark-1080p-bumpy"]
    spec = replace(dark, name="dark-1080p-bumpy-clip", calibration_clip=CalibrationClipSpec())
    folder = rendered(spec, CACHE)
    cam = CACHE / f"{spec.name}.camera.toml"
    print("\n  the dark room with the station's own lens (its clip filmed in the same light; clip + session, "
          f"[lens] bootstrap = {bootstrap}):")
    try:
        if not cam.exists():
            calibrate_camera(folder / "calibration" / "charuco.mp4", load_board(folder / "calibration" / "board.toml"),
                             cam)
    except StationError as err:
        print(f"  {spec.name:20s} clip refused: {str(err)[:140]}")
        return
    cfg = load_config(folder / "station.toml")
    cfg = dataclasses.replace(cfg, lens=dataclasses.replace(cfg.lens, bootstrap=bootstrap, max_sigma_mm=1e9))
    k, _ = load_camera(cam)
    got = measured(folder, cfg, k, "clip + session", LensSource.read(cam), name=spec.name)
    if got is None:
        return
    a, sc = got
    run_frame = math.sqrt((sc.rms(sc.x_err) ** 2 + sc.rms(sc.y_err) ** 2) / 2.0)
    inside = [int(np.sum(sc.within(e, sd))) for e, sd in ((sc.x_err, sc.x_sigma), (sc.y_err, sc.y_sigma))]
    print(f"  {spec.name:20s} {len(a.runs)} runs: pose {sc.rms(sc.pose_err):.2f} mm RMS, x_e {sc.rms(sc.x_err):.2f}, "
          f"y_e {sc.rms(sc.y_err):.2f} (run frame {run_frame:.2f} mm RMS, target 1.5); within 2 sigma: "
          f"x_e {inside[0]} of {len(sc.x_err)}, y_e {inside[1]} of {len(sc.y_err)}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if args == ["--dark-own-lens"]:
        dark_room_own_lens()
    else:
        run(args or None)
        if not args:
            dark_room_own_lens()
