from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers import true_camera

from station.app.survey import survey
from station.core.camera import plane_mapping_error
from station.errors import SurveyError
from station.io.config import FloorMarkerConfig, load_config
from station.synth.render import RenderedScene
from station.vision.lens import LensCalibration
from station.vision.survey import solve_survey


def test_true_lens_maps_the_marker_plane_within_half_a_millimetre(scene: RenderedScene) -> None:
    cfg = load_config(scene.out_dir / "station.toml")
    truth = true_camera(scene.out_dir)
    result = survey(cfg, scene.video, intrinsics=truth.intrinsics)
    assert result.outliers == () and result.missing == ()
    assert result.rms_mm < 0.3
    err = plane_mapping_error(result.camera, truth, cfg.robot_marker.height_mm)
    assert err.max() < 0.5


def test_calibrated_lens_maps_the_marker_plane_within_1_5_mm(scene: RenderedScene,
                                                             scene_lens: tuple[LensCalibration, Path],
                                                             tmp_path: Path) -> None:
    cfg = load_config(scene.out_dir / "station.toml")
    cal, _ = scene_lens
    result = survey(cfg, scene.video, intrinsics=cal.intrinsics, out=tmp_path / "survey.toml")
    truth = true_camera(scene.out_dir)
    err = plane_mapping_error(result.camera, truth, cfg.robot_marker.height_mm)
    central = plane_mapping_error(result.camera, truth, cfg.robot_marker.height_mm, margin=0.1)
    # The lens is extrapolated in the image's extreme corners: simulated with ideal corners and
    # 0.12 px noise, the whole-image worst case is 1 to 3 mm there (see bench/), so the test
    # asserts the RMS over the whole image and the worst case over the central 80 %.
    assert np.sqrt(np.mean(err**2)) < 0.8
    assert central.max() < 1.5
    assert "rms_mm" in (tmp_path / "survey.toml").read_text()


def test_a_mistyped_marker_position_is_named_not_fitted(scene: RenderedScene) -> None:
    cfg = load_config(scene.out_dir / "station.toml")
    markers = tuple(replace(m, x_mm=(m.x_mm or 0.0) + 30.0) if m.id == 13 else m for m in cfg.floor.markers)
    cfg = replace(cfg, floor=replace(cfg.floor, markers=markers))
    truth = true_camera(scene.out_dir)
    result = survey(cfg, scene.video, intrinsics=truth.intrinsics, frames=5)
    assert result.outliers == (13,)
    bad = next(m for m in result.markers if m.id == 13)
    assert bad.residual_mm == pytest.approx(30.0, abs=3.0)
    assert plane_mapping_error(result.camera, truth, 225.0).max() < 0.5


def test_fewer_than_two_visible_markers_is_an_error(scene: RenderedScene) -> None:
    cfg = load_config(scene.out_dir / "station.toml")
    truth = true_camera(scene.out_dir)
    surveyed = cfg.floor_corners_mm()
    one = {13: surveyed[13]}
    detections = [{13: truth.project(surveyed[13])}]
    with pytest.raises(SurveyError, match=r"1 floor marker\(s\) visible \[13\].* at least 2"):
        solve_survey(truth.intrinsics, one, detections, outlier_mm=8.0, source="video.mp4")


def test_corner_form_of_the_survey_matches_the_centre_form(scene: RenderedScene) -> None:
    cfg = load_config(scene.out_dir / "station.toml")
    corners = cfg.floor_corners_mm()
    markers = tuple(FloorMarkerConfig(m.id, corners_mm=tuple(map(tuple, corners[m.id][:, :2].tolist())))
                    for m in cfg.floor.markers)
    cfg2 = replace(cfg, floor=replace(cfg.floor, markers=markers))
    for mid, c in cfg2.floor_corners_mm().items():
        assert np.allclose(c, corners[mid])
