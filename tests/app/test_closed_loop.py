"""Closed-loop acceptance on a small rendered scene, through the command line as a lab runs it.

Render a before set with wheels about 1 % off, let the station measure and calibrate it,
render the after set with the robot applying the station's c_L and c_R, measure and compare.
The factors must match the ones computed from the true poses, and the after set must be
much better. (`make bench` runs the same loop on five 1.5 m runs.)
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import TEST_PRESET, Render, brisk
from helpers import truth_calibration

from station.cli import main
from station.io.config import load_applied_calibration
from station.synth.scene import CalibrationClipSpec, ImagingSpec, ProtocolSpec, SceneSpec


def _scene(name: str, seed: int) -> SceneSpec:
    return replace(
        SceneSpec(name=name),
        # One instant per frame, ten a second: what the loop proves is measured at rest and in the
        # wheel log; motion blur and the frame rate are the small scene's to test.
        imaging=replace(ImagingSpec(), fps=10.0, seed=seed, blur_subframes=1, preset=TEST_PRESET),
        robot=replace(brisk(), encoder_ticks_per_rev=2048),
        protocol=replace(ProtocolSpec(), runs=3, length_mm=1000.0, rest_before_s=1.2, rest_after_s=1.5,
                         hand_reach_s=0.5, seed=seed),
        calibration_clip=replace(CalibrationClipSpec(), enabled=False),
    )


@pytest.mark.slow(65)
def test_the_station_closes_the_loop(rendered: Render, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    db = str(tmp_path / "station.db")
    folders = {}
    for name, seed in (("before", 11), ("after", 12)):
        spec = _scene(name, seed)
        if name == "after":   # what `station synth --apply applied.toml` renders
            spec = replace(spec, applied_calibration=load_applied_calibration(tmp_path / "applied.toml"))
        folders[name] = rendered(spec).out_dir
        camera = str(folders[name] / "truth" / "camera_true.toml")
        assert main(["analyze", str(folders[name]), "--camera", camera, "--db", db, "--json"]) == 0
        found = json.loads(capsys.readouterr().out)
        assert len(found["runs"]) == 3, found["rejected"]
        if name == "before":
            applied = str(tmp_path / "applied.toml")
            assert main(["calibrate", "before", "--db", db, "--json", "--toml", applied]) == 0
            measured = json.loads(capsys.readouterr().out)
    assert main(["compare", "before", "after", "--db", db, "--json"]) == 0
    cmp = json.loads(capsys.readouterr().out)
    truth = truth_calibration(folders["before"])
    assert measured["theta_source"] == "encoders"
    assert measured["f_lat"]["value"] == pytest.approx(truth.f_lat.value, abs=4e-4)
    assert measured["f_lon"]["value"] == pytest.approx(truth.f_lon.value, abs=4e-4)
    assert cmp["improvement_pct"] >= 85.0, cmp
    # The whole-trajectory fit of the same straight runs: the separation is held (nothing turns on
    # the spot), and the diameters carry the heading through (D_R - D_L) / b.
    robot = json.loads((folders["before"] / "truth" / "truth.json").read_text())["robot"]
    w = measured["whole_trajectory"]
    assert not w["separation_fitted"] and w["wheel_separation_mm"] == 300.0
    d_l, d_r, b = (robot[k] for k in ("wheel_diameter_left_mm", "wheel_diameter_right_mm",
                                      "wheel_separation_mm"))
    assert w["wheel_diameter_left_mm"] + w["wheel_diameter_right_mm"] == pytest.approx(d_l + d_r, rel=1e-3)
    assert (w["wheel_diameter_right_mm"] - w["wheel_diameter_left_mm"]) / 300.0 == pytest.approx(
        (d_r - d_l) / b, rel=0.05)
    assert cmp["warnings"] == [] and cmp["after"]["applied_calibration"]["from_set"] == "before"
