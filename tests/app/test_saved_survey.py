"""A survey made once and reused: videos without floor markers, and a camera that moved since."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import TEST_PRESET, derived

from station.cli import EXIT_BAD_INPUT, main
from station.core.camera import Camera
from station.io.config import load_config
from station.io.surveyfile import read_survey_file, reference_path
from station.io.video import VideoReader, VideoWriter
from station.synth.render import RenderedScene
from station.vision.survey import view_shift_px


@pytest.fixture(scope="module")
def surveyed(scene: RenderedScene, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("survey") / "survey.toml"
    assert main(["survey", str(scene.video), "--config", str(scene.out_dir / "station.toml"), "--camera",
                 str(scene.out_dir / "truth" / "camera_true.toml"), "--out", str(out)]) == 0
    return out


def _without_floor_markers(scene: RenderedScene, survey: Path, shift_px: float = 0.0) -> Path:
    """The session as if the floor markers had been taken away after the survey (and the camera
    nudged by ``shift_px`` to the right); made once, kept beside the render."""
    cfg = load_config(scene.out_dir / "station.toml")
    saved = read_survey_file(survey)
    camera = Camera(saved.intrinsics, saved.pose)

    def record(out: Path) -> None:
        with VideoReader(scene.video) as src, \
                VideoWriter(out, src.width_px, src.height_px, 15.0, preset=TEST_PRESET) as dst:
            mask = np.zeros((src.height_px, src.width_px), np.uint8)
            for corners in cfg.floor_corners_mm().values():
                px = camera.project(corners)
                cv2.fillConvexPoly(mask, ((px - px.mean(0)) * 1.5 + px.mean(0)).round().astype(np.int32), 255)
            for f in src:
                g = f.gray.copy()
                g[mask > 0] = int(np.median(g[mask == 0]))
                if shift_px:
                    g = cv2.warpAffine(g, np.float32([[1, 0, shift_px], [0, 1, 0]]), (g.shape[1], g.shape[0]),
                                       borderMode=cv2.BORDER_REPLICATE)
                dst.write(g, f.t_s)

    return derived(scene, f"bare-{shift_px:g}.mp4", record)


@pytest.fixture(scope="module")
def bare(scene: RenderedScene, surveyed: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session without its floor markers, made once for the tests that only read it."""
    return _without_floor_markers(scene, surveyed)


def _analyze(scene: RenderedScene, video: Path, survey: Path, tmp_path: Path) -> list[str]:
    return ["analyze", str(video), "--config", str(scene.out_dir / "station.toml"), "--camera",
            str(scene.out_dir / "truth" / "camera_true.toml"), "--survey", str(survey), "--db",
            str(tmp_path / "l.db"), "--json"]


def test_the_survey_keeps_its_lens_and_its_view(surveyed: Path) -> None:
    saved = read_survey_file(surveyed)
    assert reference_path(surveyed).exists() and saved.reference is not None
    assert saved.reference.shape == (saved.intrinsics.height_px, saved.intrinsics.width_px)
    assert saved.rms_px < 0.5


def test_a_video_without_floor_markers_is_measured_with_the_saved_survey(
        scene: RenderedScene, surveyed: Path, bare: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--config", str(scene.out_dir / "station.toml"), "--camera",
            str(scene.out_dir / "truth" / "camera_true.toml"), "--json"]
    assert main(["analyze", str(scene.video), "--db", str(tmp_path / "a.db"), *args]) == 0
    own = json.loads(capsys.readouterr().out)["runs"]
    assert main(["analyze", str(bare), "--db", str(tmp_path / "b.db"), *args]) == EXIT_BAD_INPUT
    assert "floor marker" in capsys.readouterr().err   # alone it cannot be measured
    assert main(_analyze(scene, bare, surveyed, tmp_path)) == 0
    out, err = capsys.readouterr()
    runs = json.loads(out)["runs"]
    assert len(runs) == len(own) == 2 and "WARNING" not in err, err
    for a, b in zip(runs, own, strict=True):
        assert a["x_e_mm"] == pytest.approx(b["x_e_mm"], abs=3 * a["sigma_mm"])
        assert a["y_e_mm"] == pytest.approx(b["y_e_mm"], abs=3 * a["lateral_sigma_mm"])


def test_a_camera_moved_since_the_survey_is_refused(scene: RenderedScene, surveyed: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    moved = Path(shutil.copy(_without_floor_markers(scene, surveyed, shift_px=2.0), tmp_path / "moved.mp4"))
    assert main(_analyze(scene, moved, surveyed, tmp_path)) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    import re

    assert err.count("ERROR:") == 1 and "moved.mp4" in err, err
    assert re.search(r"the camera has moved (1\.[89]|2\.[01]) px", err), err   # 2 px, the markers gone
    assert "survey.toml" in err


def test_a_survey_made_with_another_lens_is_refused(scene: RenderedScene, surveyed: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "survey.toml"
    other.write_text(surveyed.read_text(encoding="utf-8").replace("fx = ", "fx = 1", 1), encoding="utf-8")
    assert main(_analyze(scene, scene.video, other, tmp_path)) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "survey.toml" in err and "solved with another lens" in err, err


def test_without_a_marker_in_view_or_a_reference_the_user_is_told(
        scene: RenderedScene, surveyed: Path, bare: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    lone = tmp_path / "lone.toml"
    lone.write_text(surveyed.read_text(encoding="utf-8"), encoding="utf-8")   # no reference beside it
    assert main(_analyze(scene, bare, lone, tmp_path)) == 0
    assert "nothing shows that the camera has not moved" in capsys.readouterr().err


@pytest.mark.parametrize("shift", [0.0, 0.3, 0.7, 2.5])
def test_the_view_shift_is_measured_to_a_tenth_of_a_pixel(surveyed: Path, shift: float) -> None:
    ref = read_survey_file(surveyed).reference
    assert ref is not None
    moved = cv2.warpAffine(ref, np.float32([[1, 0, shift], [0, 1, 0]]), (ref.shape[1], ref.shape[0]),
                           flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    assert view_shift_px(ref, moved) == pytest.approx(shift, abs=0.1)


def test_tape_crosses_typed_in_survey_a_floor_without_markers(scene: RenderedScene, surveyed: Path,
                                                              bare: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    import tomllib

    from station.core.camera import plane_mapping_error
    from station.io.tomlio import dump_toml

    with VideoReader(bare) as r:
        still = next(iter(r)).gray
    image = tmp_path / "floor.png"
    cv2.imwrite(str(image), still)
    # Eight tape crosses over the floor, their pixels read off the image to a fifth of a pixel.
    xy = [(-500, 650), (760, 700), (2000, 640), (-480, -620), (760, -700), (2020, -630), (300, 0),
          (1500, 200)]
    truth = scene.camera
    px = truth.project(np.array([[x, y, 0.0] for x, y in xy], dtype=np.float64))
    px += np.random.default_rng(4).normal(0.0, 0.2, px.shape)
    data = tomllib.loads((scene.out_dir / "station.toml").read_text(encoding="utf-8"))
    data["floor"].pop("markers")
    data["floor"]["points"] = [{"x_mm": float(x), "y_mm": float(y), "u_px": float(u), "v_px": float(v)}
                               for (x, y), (u, v) in zip(xy, px, strict=True)]
    config = tmp_path / "station.toml"
    dump_toml(data, config)
    camera_file = str(scene.out_dir / "truth" / "camera_true.toml")
    out = tmp_path / "survey.toml"
    assert main(["survey", str(image), "--config", str(config), "--camera", camera_file, "--out",
                 str(out)]) == 0
    assert "8 surveyed points" in capsys.readouterr().out
    saved = read_survey_file(out)
    height = load_config(config).robot_marker.height_mm
    # 0.2 px is 0.56 mm on this floor: eight points put the marker's plane within about a millimetre.
    assert plane_mapping_error(Camera(saved.intrinsics, saved.pose), truth, height, margin=0.2).max() < 1.0
    assert main(["analyze", str(bare), "--config", str(config), "--camera", camera_file, "--survey", str(out),
                 "--db", str(tmp_path / "l.db"), "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["runs"]) == 2
