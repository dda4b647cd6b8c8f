"""A session whose wheels come in the robot's own ROS bag, on the robot's clock: the station
finds the clock's offset from the motion, and measures as with the same samples in a CSV."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import config_with_true_lens

from station.cli import main
from station.io.rosbag import read_joint_log
from station.synth.render import RenderedScene, write_bag
from station.synth.scene import BagSpec, RobotSpec

pytest.importorskip("rosbags")


def _session(scene: RenderedScene, folder: Path, fmt: str) -> tuple[Path, BagSpec]:
    """The scene's video with the bag its robot would have recorded beside it (from the true
    wheel angles), and a config that reads it."""
    folder.mkdir()
    video = folder / "session.mp4"
    shutil.copy(scene.video, video)   # a link is followed to the scene's folder, where no bag is
    truth = pd.read_csv(scene.out_dir / "truth" / "encoders.csv")
    bag = BagSpec(format=fmt)
    write_bag(bag, RobotSpec(), truth["t_s"].to_numpy(), truth[["left_rad", "right_rad"]].to_numpy(),
              folder / f"session{bag.suffix}", seed=7)
    cfg = config_with_true_lens(scene, folder)
    cfg.write_text(cfg.read_text() + f'\n[encoders]\nsource = "bag"\nsuffix = "{bag.suffix}"\n')
    return video, bag


def _evo_agrees(out: str, folder: Path) -> None:
    """evo, as a ROS lab runs it, on the TUM files the station wrote of each run: its APE of the
    robot's nominal odometry against the truth is the station's."""
    pattern = r"run (\d+): the robot's nominal odometry strays ([0-9.]+) mm RMS \(at most ([0-9.]+)\)"
    said = re.findall(pattern, out)
    assert len(said) == 2, out
    evo = Path(sys.executable).with_name("evo_ape")
    if not evo.exists():
        if os.environ.get("CI") == "true":
            pytest.fail("evo is in the dev dependencies: under CI it must be here")
        pytest.skip("evo is not installed (pip install evo)")
    for index, rms_mm, max_mm in said:
        files = [str(folder / f"session.run{index}.{kind}.tum") for kind in ("truth", "odometry")]
        run = subprocess.run([str(evo), "tum", *files], capture_output=True, text=True, check=True,
                             env={**os.environ, "MPLBACKEND": "Agg"}, timeout=120)
        stats = dict(re.findall(r"^\s*(\w+)\s+([0-9.]+)\s*$", run.stdout, re.MULTILINE))
        assert float(stats["rmse"]) * 1000 == pytest.approx(float(rms_mm), abs=0.006), run.stdout
        assert float(stats["max"]) * 1000 == pytest.approx(float(max_mm), abs=0.006), run.stdout


def _fit(db: Path, capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    assert main(["calibrate", "test", "--db", str(db), "--json"]) == 0
    fit: dict[str, object] = json.loads(capsys.readouterr().out)["whole_trajectory"]
    return fit


def test_the_clock_offset_is_found_and_the_bag_measures_as_its_csv(
        scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    video, bag = _session(scene, tmp_path / "bag", "ros1")
    db = tmp_path / "bag.db"
    assert main(["analyze", str(video), "--config", str(tmp_path / "bag" / "station.toml"), "--db",
                 str(db), "--tum", str(tmp_path / "tum"), "--bag", str(tmp_path / "gt")]) == 0
    out, err = capsys.readouterr()
    _evo_agrees(out, tmp_path / "tum")
    _evo_reads_the_bag(tmp_path / "gt" / "session.ground_truth.bag")
    # The whole session's dead reckoning, from the first pose seen: on the truth at its start.
    session = [line.split() for line in (tmp_path / "tum" / "session.odometry.tum").read_text().splitlines()
               if not line.startswith("#")]
    track = [line.split() for line in (tmp_path / "tum" / "session.tum").read_text().splitlines()
             if not line.startswith("#")]
    assert len(session) > 0.9 * len(track) and session[0][1:3] == track[0][1:3]
    pattern = r"clock: the robot's log is ([-+0-9.]+) s from the video's clock \(sigma ([0-9.]+) ms\)"
    found = re.search(pattern, out)
    assert found is not None and "WARNING" not in err, out + err   # a finding, not a warning
    true = -(bag.epoch_s + bag.clock_offset_s)
    error_ms = (float(found.group(1)) - true) * 1e3
    with capsys.disabled():
        print(f"clock offset found {error_ms:+.2f} ms from the true one, stated sigma {found.group(2)} ms")
    assert abs(error_ms) < 5.0 and abs(error_ms) < 3 * max(float(found.group(2)), 0.1)
    # The same samples as a CSV on the video's clock: the same runs and the same fit.
    csv_dir = tmp_path / "csv"
    csv_dir.mkdir()
    shutil.copy(scene.video, csv_dir / "session.mp4")
    log = read_joint_log(tmp_path / "bag" / "session.bag", topic="/joint_states", joints=bag.joints)
    pd.DataFrame({"t_s": log.t_s + true, "left": log.left_rad, "right": log.right_rad}).to_csv(
        csv_dir / "session.encoders.csv", index=False, float_format="%.9f")
    cfg = config_with_true_lens(scene, csv_dir)
    cfg.write_text(cfg.read_text() + "\n[encoders]\n")
    assert main(["analyze", str(csv_dir / "session.mp4"), "--config", str(cfg), "--db",
                 str(tmp_path / "c.db")]) == 0
    capsys.readouterr()
    from_bag, from_csv = _fit(db, capsys), _fit(tmp_path / "c.db", capsys)
    # What the calibration changed, as evo shows it: each run's odometry with both geometries.
    assert main(["calibrate", "test", "--db", str(db), "--tum", str(tmp_path / "cal")]) == 0
    said = re.findall(r"run (\d+): the robot's odometry strays ([0-9.]+) mm RMS from the truth with the "
                      r"nominal geometry, ([0-9.]+) mm with the calibrated", capsys.readouterr().out)
    assert len(said) == 2 and all(float(c) < float(n) for _, n, c in said), said
    evo = Path(sys.executable).with_name("evo_ape")
    if evo.exists():
        files = [str(tmp_path / "cal" / f"test_session.run0.{kind}.tum") for kind in ("truth", "calibrated")]
        run = subprocess.run([str(evo), "tum", *files], capture_output=True, text=True, check=True,
                             env={**os.environ, "MPLBACKEND": "Agg"}, timeout=120)
        rmse = float(re.search(r"rmse\s+([0-9.]+)", run.stdout).group(1))   # type: ignore[union-attr]
        assert rmse * 1000 == pytest.approx(float(said[0][2]), abs=0.006)
        # All the set's runs in one bag, both geometries beside the truth, as evo reads ROS 2 bags.
        assert main(["calibrate", "test", "--db", str(db), "--bag", str(tmp_path / "cal")]) == 0
        capsys.readouterr()
        rms = {}
        for which in ("nominal", "calibrated"):
            run = subprocess.run([str(evo), "bag2", str(tmp_path / "cal" / "test.odometry"), f"/odom_{which}",
                                  "/ground_truth"], capture_output=True, text=True, check=True,
                                 env={**os.environ, "MPLBACKEND": "Agg"}, timeout=120)
            rms[which] = float(re.search(r"rmse\s+([0-9.]+)", run.stdout).group(1))   # type: ignore[union-attr]
        assert rms["calibrated"] < rms["nominal"], rms
    with capsys.disabled():
        print(f"whole-trajectory fit from the bag {from_bag['wheel_diameters_mm']}, from the CSV "
              f"{from_csv['wheel_diameters_mm']} mm")
    for a, b in zip(np.ravel(from_bag["wheel_diameters_mm"]), np.ravel(from_csv["wheel_diameters_mm"]),
                    strict=True):
        assert a == pytest.approx(b, abs=1e-3)


@pytest.mark.parametrize("fmt", ["ros2", "mcap"])   # ROS 1: the test above
def test_the_ground_truth_bag_is_on_the_robots_clock_and_evo_reads_it(
        scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str) -> None:
    """ROS 2 bags give the offset as ROS 1 bags do; --bag writes the truth in the robot's bag's
    format, on its clock, with the robot's own odometry beside it, and evo_ape bag reads it."""
    from station.io.rosbag import read_odometry

    video, bag = _session(scene, tmp_path / fmt, fmt)
    assert main(["analyze", str(video), "--config", str(tmp_path / fmt / "station.toml"), "--db",
                 str(tmp_path / "s.db"), "--json", "--bag", str(tmp_path / "gt")]) == 0
    out = capsys.readouterr().out
    runs = json.loads(out)["runs"]
    assert len(runs) == 2
    (clock,) = json.loads(out)["clocks"]
    assert abs(clock["offset_s"] + bag.epoch_s + bag.clock_offset_s) < 0.005 and "sigma" in clock["said"]
    (written,) = (tmp_path / "gt").iterdir()
    assert written.name == "session.ground_truth" + (".bag" if fmt == "ros1" else "")
    truth = _poses(written, "/ground_truth")
    start = runs[0]["start"]
    at = int(np.argmin(np.abs(truth[0] - (runs[0]["t_start_s"] + bag.epoch_s + bag.clock_offset_s))))
    assert truth[1][at, 0] == pytest.approx(start["x_mm"], abs=2.0)   # the robot's clock puts it there
    assert read_odometry(written, "/odom") is not None


def _evo_reads_the_bag(written: Path) -> None:
    """``evo_ape bag BAG /odom /ground_truth``, as the issue's lab runs it, on the station's bag."""
    evo = Path(sys.executable).with_name("evo_ape")
    if not evo.exists():
        return   # _evo_agrees has said why
    run = subprocess.run([str(evo), "bag", str(written), "/odom", "/ground_truth"], check=False,
                         capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"}, timeout=120)
    assert run.returncode == 0 and "rmse" in run.stdout, run.stdout + run.stderr


def _poses(bag: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """A PoseWithCovarianceStamped topic's stamps (s) and poses (x, y mm, heading rad)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    times, poses = [], []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        for connection, _, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            times.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            poses.append([p.x * 1000, p.y * 1000, 2 * np.arctan2(q.z, q.w)])
            assert msg.pose.covariance[0] > 0 and msg.header.frame_id == "floor"
    return np.array(times), np.array(poses)


def test_a_bag_of_another_session_is_named_not_measured(scene: RenderedScene, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """The before sample's bag (five 1.5 m runs over 71 s) beside the test scene's video (two
    400 mm runs): no offset makes the two motions one, and the analysis says so, naming the bag."""
    folder = tmp_path / "mixed"
    folder.mkdir()
    shutil.copy(scene.video, folder / "session.mp4")
    other = Path(__file__).parents[2] / "sample_videos" / "before" / "truth" / "encoders.csv"
    truth = pd.read_csv(other)
    write_bag(BagSpec(format="ros1"), RobotSpec(), truth["t_s"].to_numpy(),
              truth[["left_rad", "right_rad"]].to_numpy(), folder / "session.bag", seed=5)
    cfg = config_with_true_lens(scene, folder)
    cfg.write_text(cfg.read_text() + '\n[encoders]\nsource = "bag"\n')
    code = main(["analyze", str(folder / "session.mp4"), "--config", str(cfg), "--db",
                 str(tmp_path / "m.db")])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    (line,) = [x for x in err.splitlines() if x.startswith("ERROR:")]
    assert line.startswith(f"ERROR: {folder / 'session.bag'}: cannot find its clock's offset to "
                           "session.mp4's"), line
    assert "at no offset" in line or "about as well" in line, line
    print(line)


def test_runs_at_one_rhythm_are_told_apart_by_the_videos_creation_time(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The before sample (five runs every 15.2 s) with a bag of its last three runs only: one run
    earlier fits as well. The video's container says when it was made (the camera's clock 1 s
    ahead of the robot's): that decides, and the offset is found as without the ambiguity."""
    from datetime import UTC, datetime

    import av

    samples = Path(__file__).parents[2] / "sample_videos"
    folder = tmp_path / "rhythm"
    folder.mkdir()
    bag = BagSpec(format="ros1")
    created = bag.epoch_s + bag.clock_offset_s + 1.0
    with av.open(str(samples / "before" / "session.mp4")) as src, \
            av.open(str(folder / "session.mp4"), "w") as out:
        out.metadata["creation_time"] = datetime.fromtimestamp(created, UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        stream = out.add_stream_from_template(src.streams.video[0])
        for packet in src.demux(src.streams.video[0]):
            if packet.dts is not None:
                packet.stream = stream
                out.mux(packet)
    truth = pd.read_csv(samples / "before" / "truth" / "encoders.csv")
    truth = truth[truth["t_s"] >= 30.0]   # the bag started late: runs 2, 3 and 4
    write_bag(bag, RobotSpec(), truth["t_s"].to_numpy(), truth[["left_rad", "right_rad"]].to_numpy(),
              folder / "session.bag", seed=9)
    text = (samples / "before" / "station.toml").read_text()
    text = text[:text.index("[encoders]")] + '[encoders]\nsource = "bag"\n'
    (folder / "station.toml").write_text(text.replace('camera_file = "../camera.toml"',
                                                      f'camera_file = "{samples / "camera.toml"}"'))
    assert main(["analyze", str(folder / "session.mp4"), "--db", str(tmp_path / "r.db")]) == 0
    out = capsys.readouterr().out
    found = re.search(r"the robot's log is ([-+0-9.]+) s from the video's clock.*first guess the video's "
                      r"creation time", out)
    assert found is not None, out
    assert abs(float(found.group(1)) + bag.epoch_s + bag.clock_offset_s) < 0.005


def test_a_bag_of_the_robots_odometry_alone_gives_what_its_joints_give(
        scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """joints = []: the robot's own /odom, turned back into wheel rotations through its nominal
    geometry, in place of its joint states. The renderer's odometry is its wheels' dead
    reckoning, so the offset and the whole-trajectory fit come out as from the joints."""
    video, bag = _session(scene, tmp_path / "odom", "mcap")
    cfg = tmp_path / "odom" / "station.toml"
    assert main(["analyze", str(video), "--config", str(cfg), "--db", str(tmp_path / "j.db"), "--json"]) == 0
    joints = json.loads(capsys.readouterr().out)["clocks"][0]["offset_s"]
    cfg.write_text(cfg.read_text() + "joints = []\n")
    assert main(["analyze", str(video), "--config", str(cfg), "--db", str(tmp_path / "o.db"), "--json"]) == 0
    odom = json.loads(capsys.readouterr().out)["clocks"][0]["offset_s"]
    assert odom == pytest.approx(joints, abs=1e-4)
    assert abs(odom + bag.epoch_s + bag.clock_offset_s) < 0.005
    a, b = _fit(tmp_path / "j.db", capsys), _fit(tmp_path / "o.db", capsys)
    assert np.ravel(b["wheel_diameters_mm"]) == pytest.approx(np.ravel(a["wheel_diameters_mm"]), abs=1e-3)
    cfg.write_text(cfg.read_text() + "\n[ros]\nodometry_topic = \"/wheel_odom\"\n")
    assert main(["analyze", str(video), "--config", str(cfg), "--db", str(tmp_path / "x.db")]) == 2
    assert "no nav_msgs/Odometry topic /wheel_odom in the bag" in capsys.readouterr().err
