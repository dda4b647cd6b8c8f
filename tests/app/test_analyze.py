"""``station analyze`` on the shared rendered scene: runs against truth, outputs, bad input."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from conftest import TEST_PRESET, Render, brisk, derived
from helpers import config_with_true_lens

from station.app.analyze import analyze_plan, analyze_video
from station.app.results import VideoAnalysis
from station.app.session import plan_folder
from station.cli import main
from station.io.config import load_config
from station.io.video import VideoReader, VideoWriter
from station.synth.render import RenderedScene


@pytest.fixture(scope="module")
def analysis(scene: RenderedScene) -> VideoAnalysis:
    cfg = load_config(scene.out_dir / "station.toml")
    return analyze_video(scene.video, cfg, scene.camera.intrinsics, set_name="before")


def test_every_run_is_found_and_no_carry_counts(analysis: VideoAnalysis, scene: RenderedScene) -> None:
    truth = json.loads((scene.out_dir / "truth" / "truth.json").read_text())["runs"]
    assert len(analysis.runs) == len(truth) == 2
    assert len(analysis.rejected) == 1 and analysis.rejected[0].reason.startswith("carry-back")
    for r, t in zip(analysis.runs, truth, strict=True):
        for end in ("start", "stop"):
            got, want = getattr(r, end), t[end]
            assert np.hypot(got.x_mm - want["x_mm"], got.y_mm - want["y_mm"]) < 0.5
        true_dtheta = np.degrees(t["stop"]["heading_rad"] - t["start"]["heading_rad"])
        assert abs(np.degrees(r.dtheta_rad) - true_dtheta) < 0.1
        assert abs(np.degrees(r.chord_rad) - true_dtheta) < 0.15  # 400 mm runs: a short chord
        assert t["t_start_s"] - 1.0 < r.t_start_s < t["t_start_s"] + 0.2


def test_analyze_json_csv_tum_and_run_log(scene: RenderedScene, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    db, csv, tum = tmp_path / "log.db", tmp_path / "runs.csv", tmp_path / "tum"
    camera = str(scene.out_dir / "truth" / "camera_true.toml")
    argv = ["analyze", str(scene.video), "--camera", camera, "--db", str(db), "--json",
            "--csv", str(csv), "--tum", str(tum)]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"runs", "rejected", "frames", "frames_with_marker", "lenses", "inputs", "clocks"}
    assert out["clocks"] == []   # no robot log: no clock to find
    (inputs,) = out["inputs"]
    assert inputs["floor_assumed"] and set(inputs["shares_mm"]) >= {"marker height", "floor"}
    (lens,) = out["lenses"]   # the true lens states no uncertainty: used as it is, and said so
    assert lens["video"] == str(scene.video) and lens["refined"] is False and lens["note"]
    run = out["runs"][0]
    assert set(run) >= {"video", "set", "index", "kind", "t_start_s", "t_stop_s", "start", "stop", "x_e_mm",
                        "y_e_mm", "dtheta_deg", "radial_mm", "sigma_mm"}
    assert set(run["start"]) == {"x_mm", "y_mm", "heading_deg"} and run["set"] == "test"
    assert out["frames"] == scene.frames and 0 < out["frames_with_marker"] < out["frames"]
    assert len(csv.read_text().splitlines()) == 3
    line = (tum / "session.tum").read_text().splitlines()[1].split()
    assert len(line) == 8 and abs(float(line[1])) < 0.1  # metres
    # Analysing the same video again replaces its runs.
    assert main(argv) == 0
    capsys.readouterr()
    with sqlite3.connect(db) as con:
        assert con.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 2
        assert con.execute("SELECT COUNT(*) FROM videos").fetchone()[0] == 1
        assert con.execute("SELECT COUNT(*) FROM sessions").fetchone()[0] == 2
        assert con.execute("SELECT COUNT(*) FROM configs").fetchone()[0] == 1


def test_a_video_that_stops_half_way_keeps_the_runs_before(scene: RenderedScene, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "cut.mkv"
    truth = json.loads((scene.out_dir / "truth" / "truth.json").read_text())["runs"]

    def as_mkv(path: Path) -> None:
        with VideoReader(scene.video) as r, VideoWriter(path, r.width_px, r.height_px, r.fps, crf=18) as w:
            for f in r:
                w.write(f.gray, f.t_s)

    data = derived(scene, "whole.mkv", as_mkv).read_bytes()
    # Keep what covers the first run and its rest; the cut lands in the second run.
    keep = int(len(data) * (truth[1]["t_start_s"] + 1.0) / (truth[-1]["t_stop_s"] + 1.5))
    cut.write_bytes(data[:keep])
    argv = ["analyze", str(cut), "--camera", str(scene.out_dir / "truth" / "camera_true.toml"),
            "--config", str(scene.out_dir / "station.toml"), "--db", str(tmp_path / "l.db"), "--json"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert len(json.loads(captured.out)["runs"]) == 1
    assert "WARNING" in captured.err and "cut.mkv" in captured.err


def test_config_with_an_unknown_key(scene: RenderedScene, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "station.toml"
    cfg.write_text((scene.out_dir / "station.toml").read_text().replace("[robot]\n", "[robot]\nwheels = 2\n"))
    assert main(["analyze", str(scene.video), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "unknown key(s): robot.wheels" in err and str(cfg) in err


def test_marker_never_seen(scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    short = tmp_path / "short.mkv"
    with VideoReader(scene.video) as r, VideoWriter(short, r.width_px, r.height_px, r.fps) as w:
        for f in r:
            if f.index >= 10:
                break
            w.write(f.gray, f.t_s)
    cfg = tmp_path / "station.toml"
    cfg.write_text((scene.out_dir / "station.toml").read_text().replace("[robot_marker]\nid = 0",
                                                                         "[robot_marker]\nid = 7"))
    assert main(["analyze", str(short), "--config", str(cfg), "--db", str(tmp_path / "l.db"),
                 "--camera", str(scene.out_dir / "truth" / "camera_true.toml")]) == 2
    assert "robot marker 7 (DICT_4X4_50, 100 mm) not seen in any of 10 frames" in capsys.readouterr().err


def test_run_log_from_a_newer_station(tmp_path: Path, scene: RenderedScene,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "new.db"
    with sqlite3.connect(db) as con:
        con.execute("CREATE TABLE schema_version (version INTEGER NOT NULL)")
        con.execute("INSERT INTO schema_version VALUES (99)")
    con.close()
    assert main(["analyze", str(scene.video), "--db", str(db),
                 "--camera", str(scene.out_dir / "truth" / "camera_true.toml")]) == 2
    assert "newer station (schema 99" in capsys.readouterr().err


@pytest.mark.slow(25)
def test_a_umbmark_square_is_one_run_with_its_return_error(rendered: Render) -> None:
    from dataclasses import replace

    from station.core.measure import RunKind
    from station.synth.scene import CalibrationClipSpec, ImagingSpec, ProtocolSpec, SceneSpec

    imaging = replace(ImagingSpec(), fps=15.0, blur_subframes=1, preset=TEST_PRESET)
    spec = replace(SceneSpec(name="square"), imaging=imaging, robot=brisk(),
                   protocol=replace(ProtocolSpec(), kind=RunKind.SQUARE_CCW, length_mm=400.0, runs=1,
                                    start_mm=(500.0, -250.0), rest_before_s=1.5, rest_after_s=1.5),
                   calibration_clip=replace(CalibrationClipSpec(), enabled=False))
    scene = rendered(spec)
    cfg = load_config(scene.out_dir / "station.toml")
    assert cfg.protocol.kind is RunKind.SQUARE_CCW
    a = analyze_video(scene.video, cfg, scene.camera.intrinsics, set_name="square")
    truth = json.loads((scene.out_dir / "truth" / "truth.json").read_text())["runs"][0]
    assert len(a.runs) == 1 and not a.rejected, [m.reason for m in a.motions]
    r = a.runs[0]
    # Return error: stop minus start in the frame of the first leg (start heading).
    s, e = truth["start"], truth["stop"]
    c, sn = np.cos(s["heading_rad"]), np.sin(s["heading_rad"])
    dx, dy = e["x_mm"] - s["x_mm"], e["y_mm"] - s["y_mm"]
    assert r.x_e_mm == pytest.approx(c * dx + sn * dy, abs=0.5)
    assert r.y_e_mm == pytest.approx(-sn * dx + c * dy, abs=0.5)
    assert np.hypot(r.x_e_mm, r.y_e_mm) > 3.0  # the wheels are off: the square does not close


def test_calibrate_a_set_from_the_run_log(scene: RenderedScene, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "log.db"
    camera = str(scene.out_dir / "truth" / "camera_true.toml")
    assert main(["analyze", str(scene.video), "--camera", camera, "--db", str(db), "--json"]) == 0
    capsys.readouterr()
    assert main(["calibrate", "test", "--db", str(db), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    truth = json.loads((scene.out_dir / "truth" / "truth.json").read_text())["robot"]
    assert out["n"] == 2 and out["nominal"]["wheel_separation_mm"] == 300.0
    # F_lat is the left-to-right speed ratio that drives straight: about D_R / D_L.
    ratio = truth["wheel_diameter_right_mm"] / truth["wheel_diameter_left_mm"]
    assert out["f_lat"]["value"] == pytest.approx(ratio, abs=1e-3)
    assert out["lambda_deg"]["used"] in ("heading", "chord")
    assert main(["calibrate", "after", "--db", str(db)]) == 2
    assert "set 'after' has no runs (sets in this log: test)" in capsys.readouterr().err


def test_what_would_pass_without_a_word_is_said(analysis: VideoAnalysis, scene: RenderedScene) -> None:
    from dataclasses import replace

    from station.app.checks import silent_problems
    from station.app.selfcal import Measured
    from station.core.observation import Miss, missing

    cfg = load_config(scene.out_dir / "station.toml")
    assert analysis.lens is not None
    a = analysis
    assert silent_problems(cfg, Measured(a.survey, a.observations, a.motions, a.runs, [], a.lens, 0.0),
                           a.observations) == []
    # A nearly black video: the floor fits badly, the marker is seen in a third of the frames
    # and no motion comes of it.
    dark = [o if i % 3 == 0 else missing(o.frame, o.t_s, Miss.NOT_FOUND)
            for i, o in enumerate(analysis.observations)]
    blurred = replace(analysis.survey, rms_mm=2.26)
    notes = silent_problems(cfg, Measured(blurred, dark, [], [], [], analysis.lens, 0.0), dark)
    assert len(notes) == 2
    assert "fit to 2.26 mm RMS" in notes[0] and "position_sigma_mm" in notes[0]
    assert "no run and no motion found" in notes[1] and "seen in only 28%" in notes[1]


def test_a_marker_that_looks_lifted_in_every_frame_is_said_so(analysis: VideoAnalysis,
                                                              scene: RenderedScene) -> None:
    from dataclasses import replace

    from station.app.checks import silent_problems
    from station.app.selfcal import Measured

    cfg = load_config(scene.out_dir / "station.toml")
    assert analysis.lens is not None
    # 6 % larger in every frame, and no rest found to judge the marker's size by.
    held = [replace(o, size_ratio=1.06) if o.seen else o for o in analysis.observations]
    notes = silent_problems(cfg, Measured(analysis.survey, held, [], [], [], analysis.lens, 0.0), held)
    assert any("robot marker looks 6.0% larger in every frame it was seen" in n for n in notes), notes


@pytest.mark.parametrize("typed_off_mm", [2.0, -2.0, 12.0, -12.0])
def test_a_typed_height_the_marker_contradicts_is_named_beyond_its_sigma(analysis: VideoAnalysis,
                                                                         scene: RenderedScene,
                                                                         typed_off_mm: float) -> None:
    from dataclasses import replace

    from station.app.checks import marker_size_note

    cfg = load_config(scene.out_dir / "station.toml")
    rm = cfg.robot_marker
    wrong = replace(cfg, robot_marker=replace(rm, height_mm=rm.height_mm + typed_off_mm))
    # Mapped onto a plane typed higher, nearer the camera, the marker's side looks smaller.
    distance_mm = float(analysis.survey.camera.pose.center_mm[2]) - rm.height_mm
    shrink = (distance_mm - typed_off_mm) / distance_mm
    seen = [replace(o, size_ratio=o.size_ratio * shrink) if o.seen else o for o in analysis.observations]
    note = marker_size_note(wrong, analysis.survey, seen, analysis.motions)
    if abs(typed_off_mm) < 5:   # well within twice what a ruler's 1 mm and a printed side's 0.2 mm allow
        assert note is None
        return
    assert note is not None and f"height_mm = {rm.height_mm + typed_off_mm:g} say" in note
    fits = float(note.split("height_mm = ")[2].split(" would fit")[0])
    assert fits == pytest.approx(rm.height_mm, abs=2.0)     # the true height, to the size's measurement
    assert "size_sigma_mm = 0.2" in note and "height_sigma_mm = 1" in note


def test_the_lab_inputs_shares_are_said_and_the_largest_named(analysis: VideoAnalysis,
                                                              scene: RenderedScene) -> None:
    from dataclasses import replace

    from station.app.budget import input_budget
    from station.cli.text import input_lines

    cfg = load_config(scene.out_dir / "station.toml")
    b = input_budget(cfg, analysis)
    assert b is not None and b.floor_assumed
    z = float(analysis.survey.camera.pose.center_mm[2]) - cfg.robot_marker.height_mm
    assert b.height_mm == pytest.approx(b.length_mm * 1.0 / z, rel=1e-6)   # a ruler's 1 mm, as a scale
    lines = input_lines(b)
    assert "(assumed: [floor] says nothing of it)" in lines[1]
    assert f"the {b.largest}'s is the largest" in lines[2]
    # A floor measured flat and a height measured with a gauge: the survey is left.
    good = replace(cfg, floor=replace(cfg.floor, flatness_mm=0.2, slope_mm_per_m=0.2),
                   robot_marker=replace(cfg.robot_marker, height_sigma_mm=0.05))
    g = input_budget(good, analysis)
    assert g is not None and not g.floor_assumed and g.total_mm < b.total_mm
    assert g.largest == "survey" and g.shares["survey"] > 0.05   # a taped survey: 0.5 mm a marker


def test_a_floor_marker_the_measured_heights_put_off_the_plane_is_named(analysis: VideoAnalysis,
                                                                        scene: RenderedScene) -> None:
    from dataclasses import replace

    from station.app.checks import off_plane_notes
    from station.io.config import FloorHeightConfig

    cfg = load_config(scene.out_dir / "station.toml")
    centres = {m.id: (m.x_mm, m.y_mm) for m in cfg.floor.markers}
    assert 12 in centres
    # A level read 0.0 at every marker but one, 4 mm up, and on a grid between them.
    heights = [FloorHeightConfig(x, y, 4.0 if i == 12 else 0.0) for i, (x, y) in centres.items()]
    heights += [FloorHeightConfig(x, y, 0.0) for x in (0.0, 700.0, 1400.0) for y in (-300.0, 300.0)]
    raised = replace(cfg, floor=replace(cfg.floor, heights=tuple(heights), heights_sigma_mm=0.3))
    (note,) = off_plane_notes(raised, analysis.survey)
    assert "floor marker(s) 12 (+" in note and "the survey takes them at those heights" in note
    assert off_plane_notes(cfg, analysis.survey) == []   # no heights, nothing to say


@pytest.mark.parametrize("wall", [False, True])
def test_a_survey_by_tape_distances_measures_as_the_coordinate_survey(scene: RenderedScene, tmp_path: Path,
                                                                       wall: bool) -> None:
    """Five floor markers, their ten distances taped (0.5 mm), no coordinates (and four markers'
    distances to a wall 400 mm beyond the farthest): the same runs."""
    import itertools
    import math
    from dataclasses import replace

    from station.core.tape import TapeDistance, WallDistance
    from station.io.config import FloorMarkerConfig, save_config

    cfg = load_config(scene.out_dir / "station.toml")
    five = [m for m in cfg.floor.markers if m.id != 15]
    rng = np.random.default_rng(5)
    taped = tuple(TapeDistance(a.id, b.id, round(math.dist((a.x_mm, a.y_mm), (b.x_mm, b.y_mm))
                                                 + float(rng.normal(0.0, 0.5)), 1))   # type: ignore[arg-type]
                  for a, b in itertools.combinations(five, 2))
    wall_y = max(m.y_mm for m in five) + 400.0   # type: ignore[type-var, operator]
    to_wall = tuple(WallDistance(m.id, round(wall_y - m.y_mm + float(rng.normal(0.0, 0.5)), 1))   # type: ignore[operator]
                    for m in five[:4]) if wall else ()
    floor = replace(cfg.floor, markers=tuple(FloorMarkerConfig(m.id, yaw_deg=m.yaw_deg) for m in five),
                    distances=taped, origin=10, x_toward=12, left=11, distance_sigma_mm=0.5, wall=to_wall)
    config = tmp_path / "station.toml"
    save_config(replace(cfg, floor=floor), config, defaults=False)
    tape = load_config(config)
    assert {m.id for m in tape.floor.markers} == {10, 11, 12, 13, 14}
    k = scene.camera.intrinsics
    coordinates = replace(cfg, floor=replace(cfg.floor, markers=tuple(five)))
    by_coordinates = analyze_video(scene.video, coordinates, k, set_name="c")
    by_tape = analyze_video(scene.video, tape, k, set_name="t")
    assert len(by_tape.runs) == len(by_coordinates.runs) == 2
    # The frames differ (origin at marker 10, +x toward 12); the camera's height and the runs do not.
    dz = by_tape.survey.camera.pose.center_mm[2] - by_coordinates.survey.camera.pose.center_mm[2]
    print(f"camera height: tape minus coordinates {dz:+.2f} mm")
    assert abs(dz) < 2.0
    for a, b in zip(by_tape.runs, by_coordinates.runs, strict=True):
        assert abs(a.x_e_mm - b.x_e_mm) < a.sigma_mm and abs(a.y_e_mm - b.y_e_mm) < a.lateral_sigma_mm


def test_one_progress_display_counts_the_whole_folder(scene: RenderedScene, tmp_path: Path) -> None:
    """A folder's time left is the folder's: one display, its total every video's frames."""
    folder = tmp_path / "session"
    folder.mkdir()
    config_with_true_lens(scene, folder)
    def first_90(path: Path) -> None:
        with VideoReader(scene.video) as r, VideoWriter(path, r.width_px, r.height_px, r.fps) as w:
            for f in r:
                if f.index < 90:
                    w.write(f.gray, f.t_s)

    shutil.copy(derived(scene, "first-90.mkv", first_90), folder / "b.mkv")
    (folder / "a.mp4").write_bytes(scene.video.read_bytes())
    shown: list[tuple[int, int]] = []
    labels: list[str] = []
    closed = []

    class Display:
        def __call__(self, done: int, total: int) -> None:
            shown.append((done, total))

        def close(self) -> None:
            closed.append(True)

    def display(label: str) -> Display:
        labels.append(label)
        return Display()

    analyze_plan(plan_folder(folder), tmp_path / "log.db", command="test", progress_for=display)
    assert labels == ["2 videos"] and closed == [True]
    done = [d for d, _ in shown]
    assert done == sorted(done) and done[-1] > scene.frames      # the second video follows the first
    assert all(abs(total - (scene.frames + 90)) <= 2 for _, total in shown), shown


def test_the_analysis_loads_no_heavy_library_before_its_first_frame() -> None:
    """What analyze imports before it decodes is a fixed cost of every video (bench/throughput.py):
    SciPy's signal, stats and optimize (half a second and more on a small machine), plots and
    tables load only where a clock is compared, a set fitted or a report drawn."""
    code = ("import sys, station.cli.commands, station.app.analyze, station.app.live\n"
            "heavy = ('scipy.signal', 'scipy.stats', 'scipy.optimize', 'matplotlib', 'pandas', 'rosbags')\n"
            "print(sorted(m for m in sys.modules if m in heavy))")
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
