"""ROS bags: the robot's wheels read from ROS 1, ROS 2 sqlite3 and MCAP bags alike, and every
bad bag named in one line (the file, the topic, what was wrong)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from station.errors import InputFileError
from station.io.rosbag import FORMATS, read_joint_log, write_robot_bag

pytest.importorskip("rosbags")

JOINTS = ("left_wheel_joint", "right_wheel_joint")
EPOCH_S = 1_766_400_000.0


def _bag(folder: Path, fmt: str, t_s: np.ndarray | None = None,
         name: str = "robot") -> tuple[Path, np.ndarray, np.ndarray]:
    t = EPOCH_S + np.arange(0.0, 8.0, 0.02) if t_s is None else t_s
    wheels = np.stack([np.linspace(0.0, 25.0, t.size), np.linspace(0.0, 25.4, t.size)], axis=1)
    path = folder / (f"{name}.bag" if fmt == "ros1" else f"{name}_{fmt}")
    odometry = np.stack([np.linspace(0.0, 1250.0, t.size), np.zeros(t.size), np.zeros(t.size)], axis=1)
    write_robot_bag(path, fmt, t, wheels, joints=JOINTS, odometry=odometry)
    return path, t, wheels


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_kind_of_bag_gives_the_wheels_it_holds(tmp_path: Path, fmt: str) -> None:
    path, t, wheels = _bag(tmp_path, fmt)
    log = read_joint_log(path, topic="/joint_states", joints=JOINTS)
    assert np.abs(log.t_s - t).max() < 1e-6   # the robot's clock, from the Unix epoch, to the microsecond
    assert np.array_equal(log.wheels_rad, wheels)
    swapped = read_joint_log(path, topic="/joint_states", joints=JOINTS[::-1])   # by name, not position
    assert np.array_equal(swapped.wheels_rad, wheels[:, ::-1])
    again, _, fewer = _bag(tmp_path, fmt, t_s=t[:100])   # written again: the new bag, whole
    assert again == path and read_joint_log(path, topic="/joint_states", joints=JOINTS).t_s.size == 100
    assert np.array_equal(read_joint_log(path, topic="/joint_states", joints=JOINTS).wheels_rad, fewer)


def _one_error(path: Path, said: tuple[str, ...], **kwargs: object) -> None:
    args: dict[str, object] = {"topic": "/joint_states", "joints": JOINTS, **kwargs}
    with pytest.raises(InputFileError) as err:
        read_joint_log(path, **args)   # type: ignore[arg-type]
    message = str(err.value)
    assert message.startswith(str(path)) and "\n" not in message, message
    for text in said:
        assert text in message, (text, message)


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_bag_without_the_topic_names_the_topics_it_has(tmp_path: Path, fmt: str) -> None:
    path, _, _ = _bag(tmp_path, fmt)
    _one_error(path, ("no topic /wheels in the bag", "/joint_states (sensor_msgs/msg/JointState)",
                      "/odom (nav_msgs/msg/Odometry)"), topic="/wheels")
    _one_error(path, ("topic /odom holds nav_msgs/msg/Odometry messages, not sensor_msgs/msg/JointState",),
               topic="/odom")


def test_joints_the_messages_do_not_name_are_named_with_those_they_do(tmp_path: Path) -> None:
    path, _, _ = _bag(tmp_path, "mcap")
    said = ("joint(s) wheel_l not in its messages", "they name left_wheel_joint, right_wheel_joint")
    _one_error(path, said, joints=("wheel_l", JOINTS[1]))


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_a_bag_cut_short_is_named_not_a_traceback(tmp_path: Path, fmt: str) -> None:
    path, _, _ = _bag(tmp_path, fmt)
    file = path if path.is_file() else next(path.glob("*.mcap"))
    data = file.read_bytes()
    file.write_bytes(data[: len(data) // 2])   # the recorder killed, the disk full
    _one_error(path, ("is the bag whole?",))


def test_time_going_back_is_named_with_the_message(tmp_path: Path) -> None:
    t = EPOCH_S + np.arange(0.0, 4.0, 0.02)
    t[100] = t[98]   # a clock stepped back (an NTP correction mid-recording); read in time order
    path, _, _ = _bag(tmp_path, "ros2", t_s=t)
    _one_error(path, ("topic /joint_states: time goes back at message 100 (1766400001.9600 s then "
                      "1766400001.9600 s",))


def test_a_gap_longer_than_allowed_is_named(tmp_path: Path) -> None:
    t = EPOCH_S + np.concatenate([np.arange(0.0, 2.0, 0.02), np.arange(3.0, 5.0, 0.02)])
    path, _, _ = _bag(tmp_path, "ros1", t_s=t)
    _one_error(path, ("no message for 1.020 s after message 100", "max_gap_s"))


def test_a_bag_that_is_not_there_or_not_a_bag(tmp_path: Path) -> None:
    _one_error(tmp_path / "gone.bag", ("no such bag",))
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V1.0\n" + bytes(range(256)) * 4)
    _one_error(junk, ("cannot read the bag", "is the bag whole?"))
