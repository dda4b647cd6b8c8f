"""Two robots in one arena, driving at the same time and passing each other (rendered; the true
lens): each robot's runs found, in its own set, none swapped, none counted twice."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import TEST_PRESET, Render

from station.app.analyze import analyze_fleet, analyze_plan, analyze_video
from station.app.batch import plan, run_batch
from station.app.calibrate import calibrate_set
from station.app.doctor import diagnose
from station.app.live import LiveAnalysis
from station.app.selfcal import LensSource, rests_of
from station.app.session import plan_folder
from station.cli import main
from station.errors import StationError
from station.io.config import load_config
from station.io.runlog import RunLog
from station.synth.render import RenderedScene
from station.synth.scene import (
    CalibrationClipSpec,
    FleetRobotSpec,
    ImagingSpec,
    ProtocolSpec,
    RobotSpec,
    SceneSpec,
)


@pytest.fixture(scope="module")
def fleet(rendered: Render) -> RenderedScene:
    # beta starts later and drives the other way, so the two pass each other with about 100 mm
    # between their bodies, and each stands still while the other drives.
    beta = replace(RobotSpec(), name="beta", marker_id=2, wheel_diameter_left_mm=100.5,
                   wheel_diameter_right_mm=99.6, nominal_wheel_separation_mm=280.0, wheel_separation_mm=281.0)
    protocol = replace(ProtocolSpec(), runs=2, length_mm=700.0, rest_before_s=1.0, rest_after_s=1.2,
                       hand_reach_s=0.5)
    return rendered(replace(
        SceneSpec(name="fleet"), robot=replace(RobotSpec(), name="alpha"),
        # One instant per frame: motion blur is the small scene's to test.
        imaging=replace(ImagingSpec(), fps=15.0, blur_subframes=1, preset=TEST_PRESET),
        protocol=replace(protocol, start_mm=(0.0, -200.0)),
        more_robots=(FleetRobotSpec(beta, replace(protocol, start_mm=(900.0, 250.0), start_heading_deg=180.0,
                                                  rest_before_s=2.5, seed=9)),),
        calibration_clip=replace(CalibrationClipSpec(), enabled=False)))


def test_two_robots_are_each_measured_into_their_own_set(fleet: RenderedScene, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    camera = fleet.out_dir / "truth" / "camera_true.toml"
    plan = plan_folder(fleet.video, config=None, camera=camera, set_name="before")
    db = tmp_path / "log.db"
    out = analyze_plan(plan, db, command="test")
    truth = json.loads((fleet.out_dir / "truth" / "truth.json").read_text())["robots"]
    assert sorted(a.robot for a in out.analyses) == ["alpha", "beta"]
    for a in out.analyses:
        want = truth[a.robot]["runs"]
        assert a.set_name == f"before-{a.robot}"
        assert len(a.runs) == len(want), (a.robot, [m.reason for m in a.rejected])
        for run, t in zip(a.runs, want, strict=True):   # each run is its own robot's: none swapped
            for end in ("start", "stop"):
                got, true = getattr(run, end), t[end]
                assert math.hypot(got.x_mm - true["x_mm"], got.y_mm - true["y_mm"]) < 0.5
            assert run.t_start_s < t["t_start_s"] < t["t_stop_s"] < run.t_stop_s
    # While one drove the other stood still: no motion of the one standing is taken for a run.
    assert all(m.reason.startswith("carry-back") for a in out.analyses for m in a.rejected)
    # Analysed again, each robot's runs are replaced, not added; each set calibrates on its own.
    analyze_plan(plan, db, command="test")
    with RunLog(db) as log:
        assert {s: len(log.runs(s)) for s in ("before-alpha", "before-beta")} == {"before-alpha": 2,
                                                                                   "before-beta": 2}
    calibrations = [calibrate_set(db, s, store=False) for s in ("before-alpha", "before-beta")]
    # Each set is calibrated with its own robot's nominal geometry (beta's wheels are 280 mm apart).
    assert [c.set_runs.separation_mm for c in calibrations] == [300.0, 280.0]
    alpha, beta = (c.straight for c in calibrations)
    assert alpha is not None and beta is not None
    assert (alpha.f_lat.value - 1) * (beta.f_lat.value - 1) < 0   # their wheels are off opposite ways
    # The command line names one robot's sets by the robot.
    assert main(["calibrate", "before", "--robot", "beta", "--db", str(db), "--json"]) == 0
    said = json.loads(capsys.readouterr().out)
    assert said["set"] == "before-beta" and said["f_lat"]["value"] == pytest.approx(beta.f_lat.value)


def test_doctor_names_each_robot_and_one_robots_analysis_refuses_several(fleet: RenderedScene) -> None:
    cfg = load_config(fleet.out_dir / "station.toml")
    # station doctor looks at every robot, each finding naming its robot.
    found = diagnose(fleet.video, cfg, fleet.camera.intrinsics, lens_source=LensSource())
    runs = {f.topic: f for f in found.findings if f.topic.endswith("runs") and "run(s) found" in f.text}
    assert sorted(runs) == ["alpha: runs", "beta: runs"]
    assert all(f.text.startswith("2 run(s)") for f in runs.values())
    assert [m.name for m in cfg.fleet()] == ["alpha", "beta"]
    with pytest.raises(StationError, match=r"names 2 robots .*analyze and station batch measure an arena"):
        analyze_video(fleet.video, cfg, fleet.camera.intrinsics, set_name="x")
    with pytest.raises(StationError, match=r"names 2 robots .*one live analysis per robot"):
        LiveAnalysis(cfg, fleet.camera.intrinsics)


def test_a_batch_re_analyses_every_robot_of_the_arena(fleet: RenderedScene, tmp_path: Path) -> None:
    folder = tmp_path / "before"
    folder.mkdir()
    (folder / "session.mp4").symlink_to(fleet.video)
    # The rendered config, its set left to the folder's name, with the true lens.
    lens = fleet.out_dir / "truth" / "camera_true.toml"
    cfg = (fleet.out_dir / "station.toml").read_text().replace('set = "fleet"\n', "")
    (folder / "station.toml").write_text(cfg.replace('camera_file = "camera.toml"',
                                                     f'camera_file = "{lens}"'))
    items, db = plan(folder)
    first = run_batch(items, db, cache_dir=tmp_path / "cache", jobs=1)
    assert (first.analysed, first.failed) == (1, [])
    with RunLog(db) as log:
        counts = {s: len(log.runs(s)) for s in ("before-alpha", "before-beta")}
    assert counts == {"before-alpha": 2, "before-beta": 2}
    # Again from the run log, from the cache: each robot's runs replaced, compared run by run.
    again = run_batch(plan(db, config=folder / "station.toml")[0], db, cache_dir=tmp_path / "cache", jobs=1)
    assert (again.analysed, again.from_cache, again.failed) == (1, 1, [])
    assert len(again.run_deltas) == 4 and max(abs(d.d_x_e_mm) for d in again.run_deltas) < 1e-6
    with RunLog(db) as log:
        assert {s: len(log.runs(s)) for s in counts} == counts


@pytest.mark.slow(45)
def test_live_measures_every_robot_of_the_arena(fleet: RenderedScene, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "live.db"
    cfg, lens = fleet.out_dir / "station.toml", fleet.out_dir / "truth" / "camera_true.toml"
    argv = ["live", "--source", str(fleet.video), "--realtime", "--config", str(cfg), "--camera", str(lens),
            "--db", str(db), "--no-record"]
    assert main(argv) == 0
    said = capsys.readouterr().out
    assert "alpha: run 0 ended" in said and "beta: run 1 ended" in said
    assert "robot alpha, set fleet-alpha:" in said and "robot beta, set fleet-beta:" in said
    truth = json.loads((fleet.out_dir / "truth" / "truth.json").read_text())["robots"]
    with RunLog(db) as log:
        for robot in ("alpha", "beta"):
            runs = log.runs(f"fleet-{robot}")
            assert len(runs) == 2, robot
            for run, t in zip(runs, truth[robot]["runs"], strict=True):
                # Its own robot's run: the robots drive at other times (and their wheels are off
                # the opposite ways, so their y_e have opposite signs).
                assert run["t_start_s"] < t["t_start_s"] < t["t_stop_s"] < run["t_stop_s"]
                assert abs(run["x_e_mm"]) < 5.0


def test_one_lens_is_refined_from_every_robots_rests(fleet: RenderedScene) -> None:
    cfg = load_config(fleet.out_dir / "station.toml")
    # A lens stated to 0.2 % in f and 1 px in the principal point: the session may refine it.
    stated = LensSource(std=(2.0, 2.0, 1.0, 1.0, 0.005, 0.005, 0.0002, 0.0002, 0.005))
    alpha, beta = analyze_fleet(fleet.video, cfg, fleet.camera.intrinsics, set_name="t", lens_source=stated)
    assert alpha.lens is not None and beta.lens is not None and alpha.lens.refined
    assert alpha.lens is beta.lens                         # one camera filmed both
    rests = len(rests_of(alpha.motions)) + len(rests_of(beta.motions))
    assert rests >= 6 and alpha.lens.corners["rest"] == 4 * rests   # both robots' rests, four corners each
    for a in (alpha, beta):
        assert all(run.sigma_mm > 0 for run in a.runs)
