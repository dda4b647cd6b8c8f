"""station doctor on recordings made to show each problem: what a lab would otherwise find late."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import TEST_PRESET, derived
from helpers import runs_of_both

from station.cli import EXIT_BAD_INPUT, main
from station.io.video import VideoReader, VideoWriter
from station.synth.render import RenderedScene
from station.vision.steadiness import image_steps


def _doctor(scene: RenderedScene, video: Path, capsys: pytest.CaptureFixture[str],
            *extra: str) -> tuple[int, dict[str, list[str]]]:
    code = main(["doctor", str(video), "--config", str(scene.out_dir / "station.toml"), "--camera",
                 str(scene.out_dir / "truth" / "camera_true.toml"), "--json", *extra])
    found: dict[str, list[str]] = {}
    for f in json.loads(capsys.readouterr().out)["findings"]:
        found.setdefault(f["topic"], []).append(f"{f['level']}: {f['text']}")
    return code, found


def test_a_good_recording_is_ready(scene: RenderedScene, capsys: pytest.CaptureFixture[str]) -> None:
    code, found = _doctor(scene, scene.video, capsys)
    assert code == 0
    for topic in ("video", "frames", "exposure", "focus", "light", "floor markers", "robot marker", "speed"):
        assert all(f.startswith("ok") for f in found[topic]), (topic, found[topic])
    assert found["runs"][0] == "ok: 2 run(s) found; 1 motion(s) not runs:"


def _settling(scene: RenderedScene, first: int = 0, frames: int = 8) -> Path:
    """The session as a webcam with auto exposure and autofocus records it: from frame ``first``,
    for ``frames`` frames, too bright and out of focus, the image breathing (a 0.4 % larger view),
    then right again (made once, kept beside the render)."""
    def record(video: Path) -> None:
        with VideoReader(scene.video) as src, \
                VideoWriter(video, src.width_px, src.height_px, 15.0, preset=TEST_PRESET) as out:
            for f in src:
                g = f.gray
                if first <= f.index < first + frames:
                    k = 1.0 - (f.index - first) / frames
                    centre = (src.width_px / 2, src.height_px / 2)
                    g = cv2.warpAffine(g, cv2.getRotationMatrix2D(centre, 0.0, 1.0 + 0.004 * k),
                                       (src.width_px, src.height_px), flags=cv2.INTER_CUBIC)
                    g = cv2.GaussianBlur(g, (0, 0), 0.3 + 2.5 * k)
                    g = np.clip(g.astype(np.float32) * (1.0 + 0.5 * k), 0, 255).astype(np.uint8)
                out.write(g, f.t_s)

    return derived(scene, f"autofocus-{first}-{frames}.mp4", record)


def test_auto_exposure_and_focus_at_the_start_are_caught(scene: RenderedScene, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    video = _settling(scene)
    code, found = _doctor(scene, video, capsys)
    assert code == 0
    assert found["exposure"][0].startswith("check: the image's brightness jumped"), found["exposure"]
    assert found["focus"][0].startswith("check: the image's sharpness jumped"), found["focus"]
    assert "lock the camera's focus" in found["focus"][0]


def test_a_marker_size_typed_wrong_and_a_missing_encoder_log_are_named(
        scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (scene.out_dir / "station.toml").read_text(encoding="utf-8").replace("size_mm = 100.0",
                                                                               "size_mm = 96.0", 1)
    config = tmp_path / "station.toml"
    config.write_text(text, encoding="utf-8")
    code, found = _doctor(scene, scene.video, capsys, "--config", str(config))
    assert code == 0 and any("robot marker looks 4." in f for f in found["analysis"]), found
    config.write_text(text + '\n[encoders]\nsuffix = ".encoders.csv"\n', encoding="utf-8")
    code, found = _doctor(scene, scene.video, capsys, "--config", str(config))
    assert code == EXIT_BAD_INPUT and found["analysis"][0].startswith("problem:") and \
        "encoders.csv" in found["analysis"][0]


@pytest.mark.parametrize(("typed", "told"), [
    ("id = 0\n", "id = 7\n"),                                    # the id of another robot's marker
    ('dictionary = "DICT_4X4_50"\n', 'dictionary = "DICT_5X5_50"\n'),   # another family
])
def test_a_robot_marker_never_seen_is_told_which_markers_are_in_view(
        scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str], typed: str,
        told: str) -> None:
    text = (scene.out_dir / "station.toml").read_text(encoding="utf-8")
    if typed not in text:   # the scene's config leaves the default dictionary out
        text = text.replace("[robot_marker]\n", f"[robot_marker]\n{typed}", 1)
    config = tmp_path / "station.toml"
    config.write_text(text.replace(typed, told, 1), encoding="utf-8")
    code, found = _doctor(scene, scene.video, capsys, "--config", str(config))
    assert code == EXIT_BAD_INPUT   # no run: a PROBLEM
    (said,) = found["robot marker"]
    assert said.startswith("check:") and "seen in 0 of" in said, said
    # The robot's marker is id 0 of the 4x4 family, in every frame looked at; the floor's (10-15)
    # are not listed as candidates.
    assert "DICT_4X4_1000 id 0 (in 6)" in said and "id 10 " not in said, said
    assert "is [robot_marker] id or dictionary one of these?" in said


def test_steps_stand_out_from_the_level_around_them() -> None:
    t = np.arange(100) / 10.0                           # 10 s at 10 frames/s
    slow = np.linspace(100.0, 130.0, 100)               # the lab's light changing over 10 s
    steady = image_steps(t, slow, np.full(100, 8.0))
    assert steady.exposure_jumps_s == () and steady.focus_jumps_s == ()
    settling = slow.copy()
    settling[:4] *= 1.2                                 # too bright for the first 0.4 s
    blur = np.full(100, 8.0)
    blur[50:53] = 5.0                                   # focus hunting at 5 s
    blur[[25, 75]] = 10.0                               # H.264 keyframes: sharper, not a focus step
    jumped = image_steps(t, settling, blur)
    assert jumped.exposure_jumps_s == (0.0, 0.1, 0.2, 0.3) and jumped.focus_jumps_s == (5.0, 5.1, 5.2)


def test_frames_of_a_camera_settling_are_left_out_of_the_rests(scene: RenderedScene, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    # Hunting again in the 1.5 s rest before the second run (frames 111 to 132).
    video = _settling(scene, first=113, frames=6)
    steady, runs, err = runs_of_both(scene, video, tmp_path, capsys)
    assert len(runs) == len(steady) == 2
    assert abs(runs[1]["x_e_mm"] - steady[1]["x_e_mm"]) < 2 * runs[1]["sigma_mm"]
    assert "left out while the camera's exposure or focus moved" in err and "lock both" in err, err


def test_doctor_says_how_far_it_has_read(scene: RenderedScene) -> None:
    # Issue 35: doctor was silent for its 14 s. It tells a progress display the frames it has read.
    from station.app.doctor import diagnose
    from station.app.selfcal import LensSource
    from station.io.camerafile import load_camera
    from station.io.config import load_config

    cfg = load_config(scene.out_dir / "station.toml")
    k, _ = load_camera(scene.out_dir / "truth" / "camera_true.toml")
    said: list[tuple[int, int]] = []
    diagnose(scene.video, cfg, k, lens_source=LensSource(),
             progress=lambda done, total: said.append((done, total)))
    assert said and said[-1][0] == said[-1][1] == scene.frames
    assert [d for d, _ in said] == sorted(d for d, _ in said)
