"""The command line: real commands on small inputs, and one clear line for bad input."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from station.cli import main
from station.errors import InputFileError
from station.synth.render import RenderedScene

TARGETS = Path(__file__).resolve().parents[2] / "calibration_targets"


def _bad(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ERROR: "), err
    for n in needles:
        assert n in err[0]


def test_help_lists_the_commands() -> None:
    out = subprocess.run([sys.executable, "-m", "station.cli", "--help"], capture_output=True, text=True,
                         check=True).stdout
    for cmd in ("synth", "targets", "calibrate-camera", "survey", "demo"):
        assert cmd in out
    version = subprocess.run([sys.executable, "-m", "station.cli", "--version"], capture_output=True,
                             text=True, check=True).stdout
    assert version.startswith("station ")


def test_missing_source(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    board = str(TARGETS / "charuco_a3.toml")
    _bad(capsys, ["calibrate-camera", str(tmp_path / "nope.mp4"), "--board", board], "nope.mp4", "not found")


def test_video_that_does_not_decode(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00\x01garbage" * 500)
    _bad(capsys, ["calibrate-camera", str(bad), "--board", str(TARGETS / "charuco_a3.toml")],
         "broken.mp4", "cannot be opened as a video")


def test_impossible_board(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    board = tmp_path / "board.toml"
    board.write_text("[board]\nsquares_x = 5\nsquares_y = 7\nsquare_mm = 20\nmarker_mm = 25\n"
                     "dictionary = 'DICT_4X4_50'\n")
    _bad(capsys, ["calibrate-camera", str(tmp_path), "--board", str(board)], "board.toml", "smaller than")


def test_survey_prints_residuals_and_json(scene: RenderedScene, capsys: pytest.CaptureFixture[str],
                                          tmp_path: Path) -> None:
    camera = scene.out_dir / "truth" / "camera_true.toml"
    assert main(["survey", str(scene.video), "--camera", str(camera), "--frames", "3",
                 "--out", str(tmp_path / "survey.toml")]) == 0
    out = capsys.readouterr().out
    assert "residual RMS" in out and (tmp_path / "survey.toml").exists()
    assert main(["survey", str(scene.video), "--camera", str(camera), "--frames", "3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["outliers"] == [] and len(report["markers"]) == 6 and report["rms_mm"] < 0.3


def test_survey_with_too_few_visible_markers(scene: RenderedScene, capsys: pytest.CaptureFixture[str],
                                             tmp_path: Path) -> None:
    text = (scene.out_dir / "station.toml").read_text()
    for old, new in (("id = 10,", "id = 20,"), ("id = 11,", "id = 21,"), ("id = 12,", "id = 22,"),
                     ("id = 13,", "id = 23,"), ("id = 14,", "id = 24,")):
        text = text.replace(old, new)
    cfg = tmp_path / "station.toml"
    cfg.write_text(text)
    _bad(capsys, ["survey", str(scene.video), "--config", str(cfg), "--frames", "2",
                  "--camera", str(scene.out_dir / "truth" / "camera_true.toml")],
         "session.mp4", "1 floor marker(s) visible [15]", "at least 2")


def test_camera_file_for_another_image_size(scene: RenderedScene, capsys: pytest.CaptureFixture[str],
                                            tmp_path: Path) -> None:
    camera = tmp_path / "camera.toml"
    text = (scene.out_dir / "truth" / "camera_true.toml").read_text()
    camera.write_text(text.replace("width_px = 1280", "width_px = 1920").replace("height_px = 720",
                                                                                  "height_px = 1080"))
    _bad(capsys, ["survey", str(scene.video), "--camera", str(camera), "--frames", "1",
                  "--config", str(scene.out_dir / "station.toml")], "1920x1080", "1280x720")


def test_targets_command(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["targets", "--out", str(tmp_path), "--defs", str(TARGETS / "robot_marker.toml")]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot_marker_id0.pdf", "robot_marker_id0.png"]
    _bad(capsys, ["targets", "--out", str(tmp_path), "--defs", str(tmp_path / "none")], "none", "not found")


def test_synth_renders_a_tiny_scene(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scene = tmp_path / "tiny.toml"
    scene.write_text(
        "name = 'tiny'\n[camera]\nwidth_px = 320\nheight_px = 180\nfx = 229\nfy = 229\ncx = 160\ncy = 90\n"
        "[imaging]\nfps = 10\nsupersample = 2\nblur_subframes = 1\n"
        "[protocol]\nruns = 1\nlength_mm = 200\nrest_before_s = 0.3\nrest_after_s = 0.3\n"
        "[calibration_clip]\nenabled = false\n")
    out = tmp_path / "out"
    assert main(["synth", str(scene), str(out), "--quiet"]) == 0
    assert "frames" in capsys.readouterr().out
    for name in ("session.mp4", "station.toml", "truth/truth.json", "truth/frames.csv", "truth/encoders.csv"):
        assert (out / name).exists(), name
    _bad(capsys, ["synth", str(scene.with_name("missing.toml")), str(out)], "missing.toml", "not found")


def test_demo_names_what_is_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    shutil.rmtree(tmp_path, ignore_errors=True)
    tmp_path.mkdir()
    _bad(capsys, ["demo", str(tmp_path), "--out", str(tmp_path / "o")], "calibration/charuco.mp4", "missing",
         "wheel does not carry", f"`station demo {tmp_path} --render` renders them")
    assert "make samples" not in capsys.readouterr().err   # a wheel has no Makefile


def test_an_installed_station_renders_its_samples_from_the_scenes_it_carries(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from station.cli.demo import SAMPLE_SETS, sample_scenes

    samples = Path(__file__).resolve().parents[2] / "sample_videos"
    assert sample_scenes(samples) == samples   # a checkout: its own
    installed = tmp_path / "prefix" / "share" / "station" / "sample_scenes"
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "prefix"))
    with pytest.raises(InputFileError, match="sample scenes are missing"):
        sample_scenes(tmp_path / "empty")
    for name in SAMPLE_SETS:
        (installed / name).mkdir(parents=True)
        shutil.copy(samples / name / "scene.toml", installed / name)
    assert sample_scenes(tmp_path / "empty") == installed   # a wheel: the copy under its prefix


def test_targets_without_defs_are_the_bundled_ones() -> None:
    from station.io.targetfile import targets_dir

    assert targets_dir() == TARGETS and sorted(targets_dir().glob("*.toml"))


def test_a_wheel_carries_the_target_definitions(tmp_path: Path) -> None:
    # `pip install .` (not editable) once left station targets and synth without them.
    import subprocess
    import sys
    import zipfile

    root = Path(__file__).resolve().parents[2]
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                            "-w", str(tmp_path), str(root)], capture_output=True, text=True, check=False,
                           timeout=300)
    offline = ("No matching distribution", "Could not find a version", "No module named", "unreachable",
               "Temporary failure in name resolution")
    if built.returncode != 0 and any(o in built.stderr for o in offline):   # no index for setuptools
        pytest.skip(f"cannot build a wheel here: {built.stderr.strip().splitlines()[-1]}")
    assert built.returncode == 0, built.stderr
    (wheel,) = tmp_path.glob("station-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for target in TARGETS.glob("*.toml"):
        assert any(n.endswith(f".data/data/share/station/calibration_targets/{target.name}") for n in names)
    for name in ("before", "after"):   # what station demo --render renders from
        assert any(n.endswith(f".data/data/share/station/sample_scenes/{name}/scene.toml") for n in names)


def test_the_run_log_records_the_command_it_was_given(tmp_path: Path) -> None:
    from helpers import store_set

    db = tmp_path / "log.db"
    store_set(db, "before", [(1.0, 2.0), (1.5, 2.5)])
    csv = tmp_path / "runs.csv"
    csv.write_text("protocol,start_x_mm,start_y_mm,start_heading_deg,stop_x_mm,stop_y_mm,stop_heading_deg\n"
                   "straight,0,0,0,1490,3,0.1\nstraight,0,0,0,1492,2,0.1\n")
    (tmp_path / "station.toml").write_text("[robot]\nwheel_diameter_left_mm = 100.0\n"
                                           "wheel_diameter_right_mm = 100.0\nwheel_separation_mm = 300.0\n")
    argv = ["import", str(csv), "--set", "mocap", "--db", str(db)]
    assert main(argv) == 0
    with sqlite3.connect(db) as con:
        commands = [r[0] for r in con.execute("SELECT command FROM sessions ORDER BY id")]
    con.close()
    assert commands[-1] == " ".join(argv)


@pytest.mark.parametrize("args", [
    ["batch", "archive", "--jobs", "-3"], ["batch", "archive", "--jobs", "0"],
    ["batch", "archive", "--jobs", "x"],
    ["calibrate-camera", "clip.mp4", "--board", "b.toml", "--max-views", "0"],
    ["calibrate-camera", "clip.mp4", "--board", "b.toml", "--min-views", "-1"],
    ["calibrate-camera", "clip.mp4", "--board", "b.toml", "--min-coverage", "1.5"],
    ["survey", "floor.png", "--frames", "0"], ["serve", "--port", "70000"], ["serve", "--port", "-1"],
    ["live", "--source", "0", "--reconnects", "-2"],
])
def test_a_value_out_of_range_is_refused_by_name(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    # A count of 0 or -3, or a port beyond 65535, must never be used as if it made sense.
    with pytest.raises(SystemExit) as exit_:
        main(args)
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    flag = [a for a in args if a.startswith("--")][-1]
    assert f"argument {flag}: " in err and ("out of range" in err or "not a whole number" in err), err
