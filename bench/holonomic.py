"""Omni and mecanum robots (issue 13): their wheels calibrated from a rendered session, and the
after set run with the station's calibration.

    .venv/bin/python bench/holonomic.py [omni3|mecanum ...]      (both: a section of `make bench`)

Per kinematics, a 720p session at 15 fps of translations forward, left, back, right and on a
diagonal and turns on the spot both ways, by a robot whose wheels are about 1 % off nominal and
whose size is off by a few tenths of a per cent. Everything goes through the command line as a
lab runs it (analyze, calibrate --toml, synth --apply, compare), with the true lens. Printed:
the runs found and their kinds and directions against the truth; each wheel's diameter from
the end-point fit and from the whole-trajectory fit (the robot logs its wheels) against the
true ones; the size; and the closed loop: the mean radial error of the translations before and
after, with the end-point fit's calibration and (omni) with the whole-trajectory fit's.
Scenes are cached in out/bench/holonomic/.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests"))

from analysis import CACHE
from closed_loop import _analyse, _cli, _render

from station.core.kinematics import Drive
from station.core.measure import RunKind, measure_run
from station.core.segment import RestPose
from station.io.targetfile import load_board
from station.synth.raycast import background, ray_grid
from station.synth.render import render_calibration_clip, resolve_board, true_camera
from station.synth.scene import (
    CalibrationClipSpec,
    ImagingSpec,
    MarkerSpec,
    ProtocolSpec,
    RobotSpec,
    SceneSpec,
)  # fmt: skip

T, R = RunKind.TRANSLATION, RunKind.ROTATION
ROBOTS = {
    "omni3": replace(RobotSpec(), kinematics=Drive.OMNI3, nominal_wheel_diameter_mm=80.0,
                     wheel_diameters_mm=(80.8, 79.2, 80.4), nominal_size_mm=160.0, size_mm=161.0,
                     marker_forward_mm=20.0, marker_left_mm=0.0, encoder_ticks_per_rev=4096),
    "mecanum": replace(RobotSpec(), kinematics=Drive.MECANUM, nominal_wheel_diameter_mm=80.0,
                       wheel_diameters_mm=(80.8, 79.2, 80.4, 79.6), nominal_size_mm=300.0, size_mm=302.0,
                       half_width_mm=140.0, marker_forward_mm=40.0, marker_left_mm=0.0,
                       encoder_ticks_per_rev=4096),
}
# The mecanum robot again, with the station's two-marker target (300 mm apart): one 100 mm marker's
# start heading (about 0.05 deg RMS at 720p) puts 0.5 mm across a 600 mm run, the floor of what the
# after set's errors can be measured to.
ROBOTS["mecanum_pair"] = replace(ROBOTS["mecanum"], body_length_mm=440.0, marker_forward_mm=150.0,
                                 more_markers=(MarkerSpec(1, forward_mm=-150.0),))


def scene(kinematics: str) -> SceneSpec:
    protocol = replace(ProtocolSpec(), runs=12, length_mm=600.0, start_mm=(760.0, 0.0),
                       sequence=(T, T, T, T, R, T, T, T, T, R, T, T),
                       directions_deg=(0.0, 90.0, 180.0, 270.0, 45.0), turns_deg=(360.0, -360.0),
                       rest_before_s=1.5, rest_after_s=1.5, start_jitter_mm=15.0)
    return replace(SceneSpec(name="before"), robot=ROBOTS[kinematics], protocol=protocol,
                   imaging=replace(ImagingSpec(), fps=15.0),
                   calibration_clip=replace(CalibrationClipSpec(), enabled=False))


def _truth(folder: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((folder / "truth" / "truth.json").read_text())
    return data


def loop(kinematics: str) -> None:
    target = "two markers 300 mm apart" if ROBOTS[kinematics].more_markers else "one 100 mm marker"
    print(f"\n== {kinematics} robot ({target}): wheels about 1 % off, translations in five directions and "
          "turns both ways")
    root = CACHE / "holonomic" / kinematics
    db = root / "station.db"
    db.unlink(missing_ok=True)
    base = scene(kinematics)
    _render(base, root / "before")
    found = _analyse(root / "before", db)
    truth = _truth(root / "before")
    want = [(t["kind"], t["direction_deg"] if t["kind"] == "translation" else t["turn_deg"]) for t in truth["runs"]]
    got = [(r["kind"], r.get("direction_deg") if r["kind"] == "translation" else r.get("turn_deg"))
           for r in found["runs"]]
    right = sum(g == w for g, w in zip(got, want, strict=False))
    print(f"  runs found {len(got)} of {len(want)}, kind and direction right for {right}; "
          f"{len(found['rejected'])} motions not runs (carries: {len(want) - 1})")
    applied = root / "applied.toml"
    cal = json.loads(_cli("calibrate", "before", "--db", str(db), "--json", "--toml", str(applied)))
    robot = truth["robot"]
    for label, fit in (("end points", cal["wheels"]), ("whole trajectories", cal.get("whole_trajectory"))):
        if fit is None:
            continue
        rel = [f"{d / t - 1:+.1e}" for d, t in zip(fit["wheel_diameters_mm"], robot["wheel_diameters_mm"],
                                                     strict=True)]
        print(f"  {label:18s}: diameters {', '.join(f'{d:.3f}' for d in fit['wheel_diameters_mm'])} mm "
              f"(true {', '.join(f'{d:g}' for d in robot['wheel_diameters_mm'])}; relative error {', '.join(rel)}; "
              f"target 1e-3), size {fit['size_mm']:.2f} +- {fit['sd_size_mm']:.2f} mm (true {robot['size_mm']:g})")
    seeds = {"imaging": replace(ImagingSpec(), fps=15.0, seed=2), "protocol": replace(base.protocol, seed=8)}
    _render(replace(base, name="after", **seeds), root / "after", applied)
    after = _analyse(root / "after", db)
    cmp = json.loads(_cli("compare", "before", "after", "--db", str(db), "--json"))
    print(f"  closed loop, end-point fit: runs {len(after['runs'])} of {len(want)}; translations' mean radial "
          f"error {cmp['before']['mean_radial_mm']:.2f} -> {cmp['after']['mean_radial_mm']:.2f} mm, improvement "
          f"{cmp['improvement_pct']:.1f} % (95 % {cmp['improvement_ci95'][0]:.1f} to {cmp['improvement_ci95'][1]:.1f};"
          " target 90 %)")
    own_lens(kinematics, root, robot, cmp["improvement_pct"])
    print(f"  the true poses' translations: {_true_radial(root / 'before'):.2f} -> {_true_radial(root / 'after'):.2f} "
          "mm mean radial error (what the robot truly did, beside what the station measured)")
    if kinematics != "omni3":
        return
    fitted = root / "applied_trajectory.toml"
    _cli("calibrate", "before", "--db", str(db), "--json", "--method", "trajectory", "--toml", str(fitted))
    _render(replace(base, name="after_trajectory", **seeds), root / "after_trajectory", fitted)
    _analyse(root / "after_trajectory", db)
    traj = json.loads(_cli("compare", "before", "after_trajectory", "--db", str(db), "--json"))
    print(f"  closed loop, whole-trajectory fit: {traj['before']['mean_radial_mm']:.2f} -> "
          f"{traj['after']['mean_radial_mm']:.2f} mm, improvement {traj['improvement_pct']:.1f} % "
          f"(end-point fit: {cmp['improvement_pct']:.1f} %)")


def _true_radial(folder: Path) -> float:
    """The translations' mean radial error from the rendered truth, along each one's direction."""
    truth = _truth(folder)
    length = truth["scene"]["protocol"]["length_mm"]
    out = []
    for t in truth["runs"]:
        if t["kind"] != RunKind.TRANSLATION.value:
            continue
        s, e = t["start"], t["stop"]
        start, stop = (RestPose(p["x_mm"], p["y_mm"], p["heading_rad"], 0.0, 0.0, 1, 0.0, 0.0) for p in (s, e))
        r = measure_run(RunKind.TRANSLATION, start, stop, 0.0, 1.0, length_mm=length,
                        direction_deg=t["direction_deg"])
        out.append(r.radial_mm)
    return float(np.mean(out))


def lazy_camera() -> Path:
    """A lens the station calibrates itself from a clip waved in a hurry: six holds, the board
    only in the central third of the image, tilted 15 deg at most (bench/selfcal.py's "lazy"), of
    the sessions' camera; rendered and calibrated once."""
    folder = CACHE / "holonomic" / "lazy_clip"
    camera = folder / "camera.toml"
    if camera.exists():
        return camera
    folder.mkdir(parents=True, exist_ok=True)
    clip = replace(CalibrationClipSpec(), poses=6, region=0.33, tilt_max_deg=15.0, hold_s=1.0, move_s=0.6, seed=31)
    spec = replace(SceneSpec(), calibration_clip=clip)
    true = true_camera(spec)
    grid = ray_grid(true, spec.imaging.clip_supersample, seed=1)
    board_path = resolve_board(clip.board, None)
    render_calibration_clip(spec, true, grid, background(grid, spec.floor), load_board(board_path),
                            folder / "charuco.mp4")
    _cli("calibrate-camera", str(folder / "charuco.mp4"), "--board", str(board_path), "--out", str(camera))
    return camera


def own_lens(kinematics: str, root: Path, robot: dict[str, Any], true_lens_pct: float) -> None:
    """The same before and after videos measured with the station's own lens, refined by each
    session with its floor markers and rests: the bundled sample clip's calibration (a careful
    clip of the same camera; its principal point 2.8 px off) and one from a hurried clip."""
    for name, camera in (("the sample clip", ROOT / "sample_videos" / "camera.toml"),
                         ("a hurried clip", lazy_camera())):
        db = root / "own_lens.db"
        db.unlink(missing_ok=True)
        for phase in ("before", "after"):
            _cli("analyze", str(root / phase), "--db", str(db), "--json", "--camera", str(camera))
        cal = json.loads(_cli("calibrate", "before", "--db", str(db), "--json"))
        rel = [f"{d / t - 1:+.1e}" for d, t in zip(cal["wheels"]["wheel_diameters_mm"],
                                                     robot["wheel_diameters_mm"], strict=True)]
        cmp = json.loads(_cli("compare", "before", "after", "--db", str(db), "--json"))
        print(f"  own lens from {name}, refined per session: end-point diameters' relative error "
              f"{', '.join(rel)}, size {cal['wheels']['size_mm'] - robot['size_mm']:+.2f} mm; the after set "
              f"measured with it: {cmp['before']['mean_radial_mm']:.2f} -> {cmp['after']['mean_radial_mm']:.2f} mm, "
              f"{cmp['improvement_pct']:.1f} % (true lens: {true_lens_pct:.1f} %)")


def run(kinds: list[str] | None = None) -> None:
    for k in kinds or list(ROBOTS):
        loop(k)


if __name__ == "__main__":
    run(sys.argv[1:] or None)
