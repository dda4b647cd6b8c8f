"""An omni robot in a rendered session: translations in four directions and turns on the spot
told apart from carries, measured along their directions, and its every wheel calibrated."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import TEST_PRESET, Render, brisk

from station.app.analyze import analyze_plan
from station.app.calibrate import applied_calibration, calibrate_set
from station.app.session import plan_folder
from station.app.setjson import calibration_json
from station.app.sets import factor_table
from station.core.calibrator import Method
from station.core.endfit import EndRun, fit_end_points
from station.core.kinematics import Drive, Rotate, Translate, translation_square
from station.core.measure import RunKind
from station.io.config import load_config
from station.synth.scene import CalibrationClipSpec, ImagingSpec, ProtocolSpec, SceneSpec

T, R, SQ = RunKind.TRANSLATION, RunKind.ROTATION, RunKind.TRANSLATION_SQUARE_CCW


def omni_scene() -> SceneSpec:
    robot = replace(brisk(), kinematics=Drive.OMNI3, nominal_wheel_diameter_mm=80.0,
                    wheel_diameters_mm=(80.8, 79.2, 80.4), nominal_size_mm=160.0, size_mm=161.0,
                    marker_forward_mm=20.0, marker_left_mm=0.0, encoder_ticks_per_rev=4096)
    return replace(SceneSpec(name="omni"), robot=robot,
                   imaging=replace(ImagingSpec(), fps=10.0, blur_subframes=1, preset=TEST_PRESET),
                   protocol=replace(ProtocolSpec(), runs=5, length_mm=400.0, start_mm=(700.0, -100.0),
                                    sequence=(T, T, R, T, SQ), directions_deg=(0.0, 90.0, 225.0),
                                    turns_deg=(360.0,), rest_before_s=1.0, rest_after_s=1.2,
                                    hand_reach_s=0.5),
                   calibration_clip=replace(CalibrationClipSpec(), enabled=False))


@pytest.mark.slow(35)
def test_an_omni_robots_runs_are_read_and_its_wheels_calibrated(rendered: Render, tmp_path: Path) -> None:
    spec = omni_scene()
    scene = rendered(spec)
    cfg = load_config(scene.out_dir / "station.toml")
    assert cfg.robot.kinematics is Drive.OMNI3 and cfg.protocol.directions_deg == (0.0, 90.0, 225.0)
    plan = plan_folder(scene.video, config=None, camera=scene.out_dir / "truth" / "camera_true.toml",
                       set_name="omni")
    db = tmp_path / "log.db"
    (a,) = analyze_plan(plan, db, command="test").analyses
    truth = json.loads((scene.out_dir / "truth" / "truth.json").read_text())["runs"]
    # Sideways and diagonal drives are runs, the turn on the spot too; the carries are not.
    assert [r.kind for r in a.runs] == [T, T, R, T, SQ]
    assert [r.direction_deg for r in a.runs if r.kind is T] == [0.0, 90.0, 225.0]
    assert [r.turn_deg for r in a.runs if r.kind is R] == [360.0]
    assert len(a.rejected) == 4 and all("carry-back" in m.reason for m in a.rejected)
    # Translations and rotations are what an omni protocol mixes; a square where the config's kind
    # expects translations is named.
    said = [n for n in a.notes if "measured as" in n]
    assert len(said) == 1 and "square of translations" in said[0], a.notes
    # Each translation's errors along and across its own direction, as from the true poses.
    for run, t in zip(a.runs, truth, strict=True):
        s, e = t["start"], t["stop"]
        c, sn = np.cos(s["heading_rad"]), np.sin(s["heading_rad"])
        dx, dy = e["x_mm"] - s["x_mm"], e["y_mm"] - s["y_mm"]
        assert (run.x_s_mm, run.y_s_mm) == pytest.approx((c * dx + sn * dy, -sn * dx + c * dy), abs=0.5)
        if run.kind is T:
            d = np.radians(run.direction_deg)
            along = np.cos(d) * run.x_s_mm + np.sin(d) * run.y_s_mm
            assert run.x_e_mm == pytest.approx(400.0 - along, abs=1e-9)
    # The station's calibration, against the same fit on the true end poses.
    cal = calibrate_set(db, "omni", store=False)
    assert cal.method is Method.WHEELS and cal.end_fit is not None and cal.end_fit.size_fitted
    # What the runs share (survey, lens) stretches them all alike: in every interval, not in the scatter.
    shared = float(np.median([r.common_sigma_mm for r in a.runs]))
    assert cal.end_fit.scale_sigma == pytest.approx(shared / 400.0) and shared > 0
    assert all(sd >= d * cal.end_fit.scale_sigma for d, sd in zip(cal.end_fit.model.diameters_mm,
                                                                 cal.end_fit.sigma_diameters_mm, strict=True))
    true_runs = []
    for t in truth:
        s, e = t["start"], t["stop"]
        c, sn = np.cos(s["heading_rad"]), np.sin(s["heading_rad"])
        dx, dy = e["x_mm"] - s["x_mm"], e["y_mm"] - s["y_mm"]
        program = ((Rotate(t["turn_deg"]),) if t["kind"] == "rotation"
                   else tuple(translation_square(400.0, False)) if t["kind"] == SQ.value
                   else (Translate(400.0, t["direction_deg"]),))
        true_runs.append(EndRun(program, c * dx + sn * dy, -sn * dx + c * dy,
                                e["heading_rad"] - s["heading_rad"], 0.05, 1e-4))
    want = fit_end_points(true_runs, cfg.robot.model())
    assert want.model.diameters_mm == pytest.approx(spec.robot.wheel_diameters_mm, rel=1e-6)
    for got, true, sd in zip(cal.end_fit.model.diameters_mm, spec.robot.wheel_diameters_mm,
                             cal.end_fit.sigma_diameters_mm, strict=True):
        assert abs(got - true) < max(4 * sd, 0.08), (got, true, sd)
    assert abs(cal.end_fit.model.size_mm - 161.0) < max(4 * cal.end_fit.sigma_size_mm, 0.3)
    applied = applied_calibration(cal)
    assert applied.method is Method.WHEELS and len(applied.wheel_factors) == 3
    assert applied.wheel_factors[0] == pytest.approx(80.8 / 80.0, abs=1e-3)
    # The whole-trajectory fit, from the robot's log of its three wheels: every frame of every run.
    w = cal.wheels
    assert w is not None and w.model.drive is Drive.OMNI3 and w.size_fitted
    assert w.scale_sigma == cal.end_fit.scale_sigma
    print(f"whole-trajectory fit: {w.model.diameters_mm} +- {w.sigma_diameters_mm}, R {w.model.size_mm:.3f} "
          f"+- {w.sigma_size_mm:.3f}, clock {w.clock_offset_s * 1000:+.1f} ms")
    assert w.model.diameters_mm == pytest.approx(spec.robot.wheel_diameters_mm, rel=1e-3)
    assert w.model.size_mm == pytest.approx(161.0, abs=0.5)
    assert applied_calibration(cal, method=Method.TRAJECTORY).wheel_factors == pytest.approx(
        [d / 80.0 for d in w.model.diameters_mm], abs=1e-6)


@pytest.mark.slow
def test_an_after_sets_wheel_factors_are_of_the_nominal_wheels_wherever_they_are_shown(
        rendered: Render, tmp_path: Path) -> None:
    """The fit measures the wheels themselves: for a set that ran with a calibration, the factors
    printed, stored and written for the robot are all of the config's nominal wheels."""
    scene = rendered(omni_scene())
    ran_with = "\n[applied_calibration]\nfrom_set = \"omni\"\ndate = \"2026-12-18\"\nc_left = 1.0\n" \
               "c_right = 1.0\nmethod = \"wheels\"\nwheel_factors = [1.004, 0.996, 1.002]\nsize_mm = 160.5\n"
    config = tmp_path / "station.toml"
    config.write_text((scene.out_dir / "station.toml").read_text() + ran_with)
    db = tmp_path / "log.db"
    analyze_plan(plan_folder(scene.video, config=config, camera=scene.out_dir / "truth" / "camera_true.toml",
                             set_name="after"), db, command="test")
    cal = calibrate_set(db, "after", store=False)
    assert cal.end_fit is not None and cal.set_runs.model is not None
    absolute = [d / 80.0 for d in cal.end_fit.model.diameters_mm]
    assert calibration_json(cal)["wheels"]["diameter_factors"] == pytest.approx(absolute, rel=1e-12)
    assert applied_calibration(cal).wheel_factors == pytest.approx(absolute, abs=1e-6)
    table = {f.key: f.estimate.value for f in factor_table(cal)}
    assert [table[f"c_{k}"] for k in (1, 2, 3)] == pytest.approx(absolute, rel=1e-12)
