"""Runs told apart by their paths: one video of UMBmark squares both ways, measured and
calibrated without cutting it in two."""

from __future__ import annotations

import importlib.util
import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import TEST_PRESET, Render, brisk

from station.app.analyze import analyze_plan
from station.app.calibrate import applied_calibration, calibrate_set
from station.app.session import plan_folder
from station.app.sets import SetCalibration
from station.app.steps import judged_by_protocol
from station.core.calibrator import Method, umbmark
from station.core.measure import RunKind
from station.core.segment import Track, extract_motions
from station.errors import StationError
from station.io.config import load_config
from station.synth.render import RenderedScene
from station.synth.scene import CalibrationClipSpec, ImagingSpec, ProtocolSpec, RobotSpec, SceneSpec


@pytest.mark.slow(70)
def test_one_video_of_squares_both_ways_gives_umbmark(rendered: Render, tmp_path: Path) -> None:
    # 10 fps: the squares are measured at their rests and in the wheel log, not by the frame rate
    # (at 15 the fit and UMBmark come out as close to the truth, with half again the frames).
    imaging = replace(ImagingSpec(), fps=10.0, blur_subframes=1, preset=TEST_PRESET)
    cw, ccw = RunKind.SQUARE_CW, RunKind.SQUARE_CCW
    spec = replace(SceneSpec(name="both-ways"), imaging=imaging,
                   robot=replace(brisk(), encoder_ticks_per_rev=2048),
                   protocol=replace(ProtocolSpec(), kind=cw, sequence=(cw, ccw, ccw, cw), length_mm=400.0,
                                    runs=4, start_mm=(500.0, 0.0), rest_before_s=1.5, rest_after_s=1.5),
                   calibration_clip=replace(CalibrationClipSpec(), enabled=False))
    scene = rendered(spec)
    cfg = load_config(scene.out_dir / "station.toml")
    assert cfg.protocol.kind is cw   # the config names one kind; the video holds both
    camera = scene.out_dir / "truth" / "camera_true.toml"
    plan = plan_folder(scene.video, config=None, camera=camera, set_name="squares")
    db = tmp_path / "log.db"
    (a,) = analyze_plan(plan, db, command="test").analyses
    truth = json.loads((scene.out_dir / "truth" / "truth.json").read_text())["runs"]
    kinds = [k.value for k in spec.protocol.sequence]
    assert [r.kind.value for r in a.runs] == [t["kind"] for t in truth] == kinds
    # The two counter-clockwise squares disagree with the config, and it says so.
    said = [n for n in a.notes if "counter-clockwise square" in n and "measured as square_ccw" in n]
    assert len(said) == 2, a.notes
    # UMBmark from the one video, as from the true poses of the same runs.
    cal = calibrate_set(db, "squares", store=False)
    assert cal.umbmark is not None
    eps: dict[str, list[tuple[float, float]]] = {"square_cw": [], "square_ccw": []}
    for t in truth:
        s, e = t["start"], t["stop"]
        c, sn = np.cos(s["heading_rad"]), np.sin(s["heading_rad"])
        dx, dy = e["x_mm"] - s["x_mm"], e["y_mm"] - s["y_mm"]
        eps[t["kind"]].append((c * dx + sn * dy, -sn * dx + c * dy))
    want = umbmark(np.array(eps["square_cw"]), np.array(eps["square_ccw"]), side_mm=400.0,
                   separation_mm=cfg.robot.wheel_separation_mm)
    assert cal.umbmark.e_d == pytest.approx(want.e_d, abs=1e-4)
    assert cal.umbmark.e_b == pytest.approx(want.e_b, abs=1e-4)
    # The whole-trajectory fit over the same runs and the robot's wheel log: the squares turn on
    # the spot, so the separation is fitted too.
    robot = json.loads((scene.out_dir / "truth" / "truth.json").read_text())["robot"]
    w = cal.wheels
    assert w is not None and w.separation_fitted
    print(f"E_d {cal.umbmark.e_d:.6f} (truth {want.e_d:.6f}), E_b {cal.umbmark.e_b:.6f} ({want.e_b:.6f}); "
          f"fit D_L {w.d_left_mm:.4f} ({robot['wheel_diameter_left_mm']}), D_R {w.d_right_mm:.4f} "
          f"({robot['wheel_diameter_right_mm']}), b {w.separation_mm:.3f} ({robot['wheel_separation_mm']})")
    assert w.d_left_mm == pytest.approx(robot["wheel_diameter_left_mm"], rel=1e-3)
    assert w.d_right_mm == pytest.approx(robot["wheel_diameter_right_mm"], rel=1e-3)
    assert w.separation_mm == pytest.approx(robot["wheel_separation_mm"], abs=0.5)
    # What the robot is given to run with: the fitted wheels as factors of the nominal diameter.
    applied = applied_calibration(cal, method=Method.TRAJECTORY)
    assert applied.method is Method.TRAJECTORY
    assert applied.wheel_separation_mm == pytest.approx(w.separation_mm, abs=1e-3)   # to the micrometre
    assert applied.c_left == pytest.approx(w.d_left_mm / cfg.robot.wheel_diameter_left_mm, abs=1e-6)
    with pytest.raises(StationError, match="gives a umbmark calibration, not seed"):
        applied_calibration(cal, method=Method.SEED)
    if importlib.util.find_spec("rosbags") is not None:
        _the_robots_bag_gives_the_same(scene, spec.robot, tmp_path, cal)


def _the_robots_bag_gives_the_same(scene: RenderedScene, robot: RobotSpec, tmp_path: Path,
                                   cal: SetCalibration) -> None:
    """The same session with the robot's wheels in its ROS bag (50 Hz, jittered, on its own clock
    3.217 s and 56 years ahead) instead of the CSV: the offset is found and UMBmark and the
    whole-trajectory fit are the CSV's."""
    import pandas as pd

    from station.synth.render import write_bag
    from station.synth.scene import BagSpec

    folder = tmp_path / "bag"
    folder.mkdir()
    shutil.copy(scene.video, folder / "session.mp4")
    truth = pd.read_csv(scene.out_dir / "truth" / "encoders.csv")
    bag = BagSpec(format="mcap")
    write_bag(bag, robot, truth["t_s"].to_numpy(),
              truth[["left_rad", "right_rad"]].to_numpy(), folder / f"session{bag.suffix}", seed=3)
    text = (scene.out_dir / "station.toml").read_text()
    text = text[:text.index("[encoders]")] + f'[encoders]\nsource = "bag"\nsuffix = "{bag.suffix}"\n'
    (folder / "station.toml").write_text(text.replace('camera_file = "camera.toml"',
                                                      f'camera_file = "{scene.out_dir / "camera.toml"}"'))
    plan = plan_folder(folder / "session.mp4", config=None,
                       camera=scene.out_dir / "truth" / "camera_true.toml", set_name="squares")
    (a,) = analyze_plan(plan, tmp_path / "bag.db", command="test").analyses
    assert a.clock_offset_s == pytest.approx(-(bag.epoch_s + bag.clock_offset_s), abs=0.005)
    again = calibrate_set(tmp_path / "bag.db", "squares", store=False)
    assert again.umbmark is not None and cal.umbmark is not None and again.wheels is not None
    assert cal.wheels is not None
    print(f"from the bag: E_d {again.umbmark.e_d:.7f} ({cal.umbmark.e_d:.7f} from the CSV), E_b "
          f"{again.umbmark.e_b:.7f} ({cal.umbmark.e_b:.7f}); fit D_L {again.wheels.d_left_mm:.4f} "
          f"({cal.wheels.d_left_mm:.4f}), b {again.wheels.separation_mm:.3f} "
          f"({cal.wheels.separation_mm:.3f})")
    # The bag samples the wheels at 50 Hz where the CSV has 100: the odometry's dead reckoning
    # through each square's turns differs by that much (measured 3e-6 in E_d), well within the
    # 2e-5 UMBmark is asked to hold against the truth.
    assert again.umbmark.e_d == pytest.approx(cal.umbmark.e_d, abs=1e-5)
    assert again.umbmark.e_b == pytest.approx(cal.umbmark.e_b, abs=1e-5)
    assert again.wheels.d_left_mm == pytest.approx(cal.wheels.d_left_mm, abs=0.01)
    assert again.wheels.separation_mm == pytest.approx(cal.wheels.separation_mm, abs=0.05)


def _arc(turn_deg: float, *, length_mm: float = 1000.0, fps: float = 30.0, speed_mm_s: float = 200.0,
         ) -> Track:
    """A robot at rest, then driving a bend of ``turn_deg`` evenly along ``length_mm`` (forward
    along its heading, as a differential drive does), then at rest."""
    n = round(length_mm / speed_mm_s * fps)
    s = np.linspace(0.0, length_mm, n)
    k = np.radians(turn_deg) / length_mm
    h = k * s
    x = np.sin(h) / k if turn_deg else s
    y = (1 - np.cos(h)) / k if turn_deg else 0 * s
    rest = round(3.0 * fps)
    xs = np.concatenate([np.zeros(rest), x, np.full(rest, x[-1])])
    ys = np.concatenate([np.zeros(rest), y, np.full(rest, y[-1])])
    hs = np.concatenate([np.zeros(rest), h, np.full(rest, h[-1])])
    noise = np.random.default_rng(1).normal(0, 0.05, (2, xs.size))
    t = np.arange(xs.size) / fps
    return Track(t, xs + noise[0], ys + noise[1], hs, np.zeros(xs.size))


@pytest.mark.parametrize(("turn_deg", "run"), [(8.0, True), (33.0, False), (-40.0, False)])
def test_a_path_that_turned_past_any_straight_run_is_not_measured_as_one(turn_deg: float, run: bool) -> None:
    """A path turned 30-45 deg is no shape the station tells (not a straight run, not yet an
    arc), and the config used to decide: a marker moved along a bend by hand was then measured as a
    straight run 33 deg off. Under a straight protocol it is not a run, and says why."""
    cfg = load_config(Path(__file__).parents[2] / "sample_videos" / "before" / "station.toml")
    assert cfg.protocol.kind is RunKind.STRAIGHT
    (motion,) = extract_motions(_arc(turn_deg), cfg.analysis, wheel_separation_mm=cfg.robot.span_mm)
    assert motion.is_run and motion.shape is not None
    judged = judged_by_protocol(motion, cfg)
    assert judged.is_run == run
    if not run:
        assert judged.reason == (f"not a straight run: it turned {turn_deg:+.0f} deg (a straight run turns "
                                 "under 30; moved by hand, or steered?)")
    squares = replace(cfg, protocol=replace(cfg.protocol, kind=RunKind.SQUARE_CW))
    assert judged_by_protocol(motion, squares).is_run   # for squares the config still decides
