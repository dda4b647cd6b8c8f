"""Closed-loop acceptance on full scenes: calibrate a robot, let it run with the factors, compare.

Seed paper: five 1.5 m straight runs by a robot whose wheels are about 1 % off; the station's
F_lat, F_lon against the ones computed from the true poses (target 2e-4), and the improvement
index of the after set (target 90 %). UMBmark: CW and CCW squares, before and after applying
B&F's corrected diameters and wheelbase (target: E_max,syst down at least tenfold). Everything
goes through the command line, as a lab runs it; scenes are cached in out/bench/.
"""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
from analysis import CACHE
from helpers import truth_calibration

from station.cli import main
from station.core.calibrator import AppliedCalibration, umbmark
from station.core.compare import improvement_index
from station.core.measure import RunKind, measure_run
from station.core.segment import RestPose
from station.io.config import load_config
from station.io.records import to_plain
from station.io.tomlio import dump_toml
from station.synth.scene import CalibrationClipSpec, ImagingSpec, ProtocolSpec, RobotSpec, SceneSpec


def _cli(*args: str) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(list(args))
    if code != 0:
        raise SystemExit(f"station {' '.join(args)} failed ({code})")
    return out.getvalue()


def _factors(applied: Path) -> list[str]:
    return [line for line in applied.read_text().splitlines() if not line.startswith("date")]


def _render(spec: SceneSpec, folder: Path, applied: Path | None = None) -> None:
    """Render once; an after set again whenever the factors it should run with changed."""
    done = folder / "complete"
    if done.exists() and (applied is None or done.read_text().splitlines() == _factors(applied)):
        return
    print(f"  rendering {folder} ...", flush=True)
    scene = folder.with_suffix(".toml")
    folder.parent.mkdir(parents=True, exist_ok=True)
    dump_toml(to_plain(spec), scene)
    _cli("synth", str(scene), str(folder), "--quiet", *(["--apply", str(applied)] if applied else []))
    done.write_text("\n".join(_factors(applied)) if applied else "")


def _analyse(folder: Path, db: Path) -> dict:
    return json.loads(_cli("analyze", str(folder), "--db", str(db), "--json",
                           "--camera", str(folder / "truth" / "camera_true.toml")))


def seed_loop() -> None:
    print("\n== closed loop, seed paper: 5 x 1.5 m before, the station's c_L, c_R applied after")
    root = CACHE / "loop_seed"
    base = replace(SceneSpec(), calibration_clip=replace(SceneSpec().calibration_clip, enabled=False),
                   robot=replace(RobotSpec(), encoder_ticks_per_rev=2048))
    db = root / "station.db"
    db.unlink(missing_ok=True)
    _render(replace(base, name="before"), root / "before")
    found = _analyse(root / "before", db)
    applied = root / "applied.toml"
    cal = json.loads(_cli("calibrate", "before", "--db", str(db), "--json", "--toml", str(applied)))
    _render(replace(base, name="after", imaging=replace(ImagingSpec(), seed=2),
                    protocol=replace(ProtocolSpec(), seed=8)), root / "after", applied)
    after = _analyse(root / "after", db)
    cmp = json.loads(_cli("compare", "before", "after", "--db", str(db), "--json"))
    truth = truth_calibration(root / "before")
    for name, est in (("F_lat", truth.f_lat), ("F_lon", truth.f_lon)):
        got = cal[name.lower()]["value"]
        print(f"  {name}: station {got:.6f}, from the true poses {est.value:.6f}, difference "
              f"{got - est.value:+.6f} (target within 2e-4)")
    print(f"  runs found: before {len(found['runs'])}/5, after {len(after['runs'])}/5; lambda from the "
          f"{cal['lambda_deg']['used']}, wheel rotations from {cal['theta_source']}")
    print(f"  mean radial error {cmp['before']['mean_radial_mm']:.2f} -> {cmp['after']['mean_radial_mm']:.2f} mm; "
          f"improvement index {cmp['improvement_pct']:.1f} % (95 % {cmp['improvement_ci95'][0]:.1f} to "
          f"{cmp['improvement_ci95'][1]:.1f}; target 90 %, the seed paper reports 83 %); "
          f"Mann-Whitney p {cmp['mann_whitney_p']:.4f}")
    # The same before set, calibrated from its whole trajectories instead, and run again.
    w = cal["whole_trajectory"]
    robot = json.loads((root / "before" / "truth" / "truth.json").read_text())["robot"]
    print(f"  whole-trajectory fit of the same runs: D_L {w['wheel_diameter_left_mm']:.4f} (true "
          f"{robot['wheel_diameter_left_mm']}), D_R {w['wheel_diameter_right_mm']:.4f} (true "
          f"{robot['wheel_diameter_right_mm']}), b held at {w['wheel_separation_mm']:g} (true "
          f"{robot['wheel_separation_mm']}; straight runs cannot tell it)")
    fitted = root / "applied_trajectory.toml"
    _cli("calibrate", "before", "--db", str(db), "--json", "--method", "trajectory", "--toml", str(fitted))
    _render(replace(base, name="after_trajectory", imaging=replace(ImagingSpec(), seed=2),
                    protocol=replace(ProtocolSpec(), seed=8)), root / "after_trajectory", fitted)
    _analyse(root / "after_trajectory", db)
    traj = json.loads(_cli("compare", "before", "after_trajectory", "--db", str(db), "--json"))
    print(f"  closed loop with the fit's diameters: mean radial error {traj['before']['mean_radial_mm']:.2f} -> "
          f"{traj['after']['mean_radial_mm']:.2f} mm, improvement {traj['improvement_pct']:.1f} % "
          f"(seed's factors: {cmp['improvement_pct']:.1f} %)")


def umbmark_loop(side_mm: float = 800.0, runs: int = 3) -> None:
    print(f"\n== closed loop, UMBmark: {runs} CW and {runs} CCW squares of {side_mm:g} mm, before and after")
    root = CACHE / "loop_umbmark"
    db = root / "station.db"
    db.unlink(missing_ok=True)
    base = replace(SceneSpec(), calibration_clip=replace(SceneSpec().calibration_clip, enabled=False),
                   imaging=replace(ImagingSpec(), fps=15.0),
                   robot=replace(RobotSpec(), wheel_diameter_left_mm=99.5, wheel_diameter_right_mm=100.5,
                                 wheel_separation_mm=304.0))
    results = {}
    applied = root / "applied.toml"
    for phase in ("before", "after"):
        for kind in (RunKind.SQUARE_CW, RunKind.SQUARE_CCW):
            folder = root / phase / kind.value
            spec = replace(base, name=f"{phase}_{kind.value}",
                           protocol=replace(ProtocolSpec(), kind=kind, length_mm=side_mm, runs=runs,
                                            start_mm=(400.0, -350.0 if kind is RunKind.SQUARE_CCW else 450.0),
                                            start_jitter_mm=10.0))
            _render(spec, folder, applied if phase == "after" else None)
            _analyse(folder, db)
        sets = [f"{phase}_{k.value}" for k in (RunKind.SQUARE_CW, RunKind.SQUARE_CCW)]
        results[phase] = json.loads(_cli("calibrate", *sets, "--db", str(db), "--json",
                                         *(["--toml", str(applied)] if phase == "before" else [])))
    b, a = results["before"]["umbmark"], results["after"]["umbmark"]
    print(f"  before: E_d {b['e_d']:.5f} (true {100.5 / 99.5:.5f}), E_b {b['e_b']:.5f} (true {304 / 300:.5f}), "
          f"E_max,syst {b['e_max_syst_mm']:.2f} mm")
    print(f"  after:  E_max,syst {a['e_max_syst_mm']:.2f} mm: reduced {b['e_max_syst_mm'] / a['e_max_syst_mm']:.1f}-fold "
          "(B&F claim at least tenfold)")


def one_video_umbmark(side_mm: float = 600.0, runs: int = 5) -> None:
    """Issue 13's acceptance: one video of squares both ways, each run's direction read from its
    path, UMBmark from it without cutting it in two. Both ways from one start: a side the camera
    sees to either side (an 800 mm square to the left leaves the view)."""
    print(f"\n== one video of {runs} CW and {runs} CCW squares of {side_mm:g} mm (the config names CW only)")
    root = CACHE / "one_video_umbmark"
    db = root / "station.db"
    db.unlink(missing_ok=True)
    cw, ccw = RunKind.SQUARE_CW, RunKind.SQUARE_CCW
    spec = replace(SceneSpec(name="squares"), calibration_clip=replace(SceneSpec().calibration_clip, enabled=False),
                   imaging=replace(ImagingSpec(), fps=15.0),
                   robot=replace(RobotSpec(), wheel_diameter_left_mm=99.5, wheel_diameter_right_mm=100.5,
                                 wheel_separation_mm=304.0),
                   protocol=replace(ProtocolSpec(), kind=cw, sequence=(cw,) * runs + (ccw,) * runs,
                                    runs=2 * runs, length_mm=side_mm, start_mm=(450.0, 0.0), start_jitter_mm=10.0))
    folder = root / "squares"
    _render(spec, folder)
    out = _analyse(folder, db)
    truth = json.loads((folder / "truth" / "truth.json").read_text())["runs"]
    got = [r["kind"] for r in out["runs"]]
    want = [t["kind"] for t in truth]
    right = sum(g == w for g, w in zip(got, want, strict=False))
    print(f"  runs found {len(got)} of {len(want)}; direction right for {right} of {len(want)}")
    eps: dict[str, list[tuple[float, float]]] = {cw.value: [], ccw.value: []}
    for t in truth:
        st, en = t["start"], t["stop"]
        c, sn = np.cos(st["heading_rad"]), np.sin(st["heading_rad"])
        dx, dy = en["x_mm"] - st["x_mm"], en["y_mm"] - st["y_mm"]
        eps[t["kind"]].append((c * dx + sn * dy, -sn * dx + c * dy))
    nominal = load_config(folder / "station.toml").robot.wheel_separation_mm   # what the station computes with
    true = umbmark(np.array(eps[cw.value]), np.array(eps[ccw.value]), side_mm=side_mm, separation_mm=nominal)
    got_u = json.loads(_cli("calibrate", "squares", "--db", str(db), "--json"))["umbmark"]
    print(f"  E_d {got_u['e_d']:.6f} (true poses give {true.e_d:.6f}, {abs(got_u['e_d'] - true.e_d):.1e} off), "
          f"E_b {got_u['e_b']:.6f} ({true.e_b:.6f}, {abs(got_u['e_b'] - true.e_b):.1e} off)")


def _true_radial(folder: Path) -> np.ndarray:
    """The end-point radial errors of a rendered set's true poses."""
    runs = json.loads((folder / "truth" / "truth.json").read_text())["runs"]
    length = json.loads((folder / "truth" / "truth.json").read_text())["scene"]["protocol"]["length_mm"]
    out = []
    for t in runs:
        start, stop = (RestPose(t[e]["x_mm"], t[e]["y_mm"], t[e]["heading_rad"], 0.0, 0.0, 1, 0.0, 0.0)
                       for e in ("start", "stop"))
        r = measure_run(RunKind.STRAIGHT, start, stop, 0.0, 1.0, length_mm=length)
        out.append(r.radial_mm)
    return np.array(out)


def own_lens_loop() -> None:
    """The seed loop measured with the lens the station calibrates itself from a lazy clip (six
    holds in the central third of the image), refined by each session: the improvement the robot
    truly reaches with the station's factors against the one the true poses' factors reach."""
    print("\n== closed loop, seed paper, with the station's own lens from a lazy clip (refined per session)")
    root = CACHE / "loop_own_lens"
    lazy = replace(CalibrationClipSpec(), poses=6, region=0.33, tilt_max_deg=15.0, hold_s=1.0, move_s=0.6, seed=21)
    base = replace(SceneSpec(), imaging=replace(ImagingSpec(), fps=15.0), calibration_clip=lazy)
    no_clip = replace(lazy, enabled=False)
    db = root / "station.db"
    db.unlink(missing_ok=True)
    _render(replace(base, name="before"), root / "before")
    camera = root / "camera.toml"
    if not camera.exists():
        _cli("calibrate-camera", str(root / "before" / "calibration" / "charuco.mp4"), "--board",
             str(root / "before" / "calibration" / "board.toml"), "--out", str(camera))

    def analyse(folder: Path) -> dict:
        return json.loads(_cli("analyze", str(folder), "--db", str(db), "--json", "--camera", str(camera)))

    analyse(root / "before")
    applied = root / "applied.toml"
    cal = json.loads(_cli("calibrate", "before", "--db", str(db), "--json", "--toml", str(applied)))
    truth = truth_calibration(root / "before")
    applied_truth = root / "applied_truth.toml"
    dump_toml({"applied_calibration": to_plain(AppliedCalibration(
        "before", "the true poses", truth.c_left.value, truth.c_right.value, f_lat=truth.f_lat.value,
        f_lon=truth.f_lon.value))}, applied_truth)
    after = replace(base, imaging=replace(ImagingSpec(), fps=15.0, seed=2), protocol=replace(ProtocolSpec(), seed=8),
                    calibration_clip=no_clip)
    _render(replace(after, name="after"), root / "after", applied)
    _render(replace(after, name="after_truth"), root / "after_truth", applied_truth)
    analyse(root / "after")
    cmp = json.loads(_cli("compare", "before", "after", "--db", str(db), "--json"))
    for name, est in (("F_lat", truth.f_lat), ("F_lon", truth.f_lon)):
        got = cal[name.lower()]
        inside = got["ci95"][0] <= est.value <= got["ci95"][1]
        print(f"  {name}: station {got['value']:.6f}, from the true poses {est.value:.6f}, difference "
              f"{got['value'] - est.value:+.6f} (target within 2e-4); its 95 % interval "
              f"{'holds' if inside else 'MISSES'} the truth")
    before_true = _true_radial(root / "before")
    true_station = improvement_index(before_true, _true_radial(root / "after"))
    true_truth = improvement_index(before_true, _true_radial(root / "after_truth"))
    print(f"  true improvement with the station's factors {true_station:.1f} %, with the true poses' factors "
          f"{true_truth:.1f} %: {true_station - true_truth:+.1f} points (target within 1)")
    print(f"  the station measured {cmp['improvement_pct']:.1f} % (95 % {cmp['improvement_ci95'][0]:.1f} to "
          f"{cmp['improvement_ci95'][1]:.1f}); mean radial error after: measured "
          f"{cmp['after']['mean_radial_mm']:.2f} mm, true {_true_radial(root / 'after').mean():.2f} mm")


def run() -> None:
    seed_loop()
    own_lens_loop()
    umbmark_loop()
    one_video_umbmark()
