"""A robot's own logs in a ROS bag: its wheel joints read, and a robot's bag written (the renderer's).

A bag is a ROS 1 file (``.bag``), a ROS 2 recording folder (``metadata.yaml`` beside its
storage), or a ROS 2 storage file on its own (``.mcap``, ``.db3``); the ``rosbags`` library
reads and writes all of them without a ROS install (``pip install 'station[ros]'``).

The wheels come from ``sensor_msgs/JointState`` messages: the two joints the config names, their
``position`` in radians, on the robot's clock (each message's header stamp, or the time it was
recorded where the stamp is zero). The times stay on that clock, seconds since the Unix epoch as
ROS counts them: the analysis finds the offset to the video's (:mod:`station.core.clocksync`).
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from station.core.odometry import EncoderLog, time_fault
from station.errors import InputFileError

JOINT_STATE = "sensor_msgs/msg/JointState"
ODOMETRY = "nav_msgs/msg/Odometry"
FORMATS = ("ros1", "ros2", "mcap")   # what write_robot_bag writes: a .bag file, a sqlite3 folder, MCAP


def _rosbags(path: Path) -> Any:
    try:
        import rosbags.highlevel
        import rosbags.typesys
    except ImportError as err:
        raise InputFileError(path, "reading a ROS bag needs the rosbags package: pip install "
                                   "'station[ros]'") from err
    return rosbags


@contextmanager
def _reader(path: Path) -> Iterator[Any]:
    rb = _rosbags(path)
    if not path.exists():
        raise InputFileError(path, "no such bag")
    # A ROS 2 folder or storage file, whatever its name; a ROS 1 bag otherwise.
    store = rb.typesys.get_typestore(rb.typesys.Stores.ROS2_HUMBLE)
    try:
        reader = rb.highlevel.AnyReader([path], default_typestore=store)
        if path.is_dir() and path.suffix == ".bag":
            raise InputFileError(path, "a ROS 2 bag folder named .bag is read as ROS 1: rename it")
        reader.open()
    except InputFileError:
        raise
    except Exception as err:   # rosbags raises its own errors (and struct/EOF errors on a cut file)
        why = f"{type(err).__name__}: {err}"
        raise InputFileError(path, f"cannot read the bag ({why}); is the bag whole?") from err
    try:
        yield reader
    finally:
        reader.close()


def read_joint_log(path: Path, *, topic: str, joints: Sequence[str], max_gap_s: float = 0.25) -> EncoderLog:
    """The wheels' angles (rad) of ``joints``, in order, from ``topic``'s JointState messages, on
    the robot's clock (s). Raises :class:`InputFileError` naming the bag, the topic and what was
    wrong: no such topic, another message type, a joint not in the messages, time going back."""
    times: list[float] = []
    angles: list[list[float]] = []
    with _reader(path) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        if not connections:
            there = ", ".join(sorted(f"{c.topic} ({c.msgtype})" for c in reader.connections)) or "none"
            raise InputFileError(path, f"no topic {topic} in the bag (its topics: {there}); [encoders] topic "
                                       "names the wheels' JointState topic")
        kind = connections[0].msgtype
        if kind != JOINT_STATE:
            raise InputFileError(path, f"topic {topic} holds {kind} messages, not {JOINT_STATE}")
        index: list[int] | None = None
        try:
            for connection, stamp_ns, raw in reader.messages(connections=connections):
                msg = reader.deserialize(raw, connection.msgtype)
                names = list(msg.name)
                if index is None or len(names) <= max(index) or [names[i] for i in index] != list(joints):
                    missing = [j for j in joints if j not in names]
                    if missing:
                        raise InputFileError(path, f"topic {topic}: joint(s) {', '.join(missing)} not in its "
                                                   f"messages (they name {', '.join(names) or 'none'}); "
                                                   "[encoders] joints names the left and right wheels'")
                    index = [names.index(j) for j in joints]
                header = msg.header.stamp
                t = header.sec + header.nanosec * 1e-9 if (header.sec or header.nanosec) else stamp_ns * 1e-9
                times.append(t)
                angles.append([float(msg.position[i]) for i in index])
        except InputFileError:
            raise
        except Exception as err:   # a message cut short, a chunk that does not decompress
            why = f"{type(err).__name__}: {err}"
            raise InputFileError(path, f"topic {topic}: cannot read message {len(times) + 1} ({why}); is the "
                                       "bag whole?") from err
    if len(times) < 2:
        raise InputFileError(path, f"topic {topic} holds {len(times)} message(s): too few for the wheels")
    t = np.asarray(times)
    data = np.asarray(angles, dtype=np.float64)
    if not np.isfinite(data).all():
        i = int(np.argmax(~np.isfinite(data).all(axis=1)))
        raise InputFileError(path, f"topic {topic}: message {i + 1} has a wheel angle that is not a number")
    return _checked(path, topic, t, data, max_gap_s)


def _checked(path: Path, topic: str, t: NDArray[np.float64], data: NDArray[np.float64],
             max_gap_s: float) -> EncoderLog:
    fault = time_fault(t, max_gap_s)
    if fault is not None:
        kind, i = fault
        if kind == "back":
            raise InputFileError(path, f"topic {topic}: time goes back at message {i + 2} ({t[i]:.4f} s "
                                       f"then {t[i + 1]:.4f} s on the robot's clock); the wheels need time "
                                       "in order")
        raise InputFileError(path, f"topic {topic}: no message for {t[i + 1] - t[i]:.3f} s after message "
                                   f"{i + 1}; at most {max_gap_s:g} s ([encoders] max_gap_s), the wheels' "
                                   "motion in a gap is unknown")
    return EncoderLog(t, data)


class _BagOut:
    """A new bag of one of :data:`FORMATS` being written: its writer, message types, the
    serializer of its format, and headers stamped on the clock it is to be read on. A bag the
    station wrote at ``path`` before (its own output, written again) is replaced: rosbags'
    writers refuse to write over anything."""

    def __init__(self, path: Path, fmt: str) -> None:
        rb = _rosbags(path)
        if path.is_dir():   # a ROS 2 bag is a folder
            shutil.rmtree(path)
        path.unlink(missing_ok=True)
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        if fmt not in FORMATS:
            raise ValueError(f"bag format {fmt!r}: expected one of {', '.join(FORMATS)}")
        self.ros1 = fmt == "ros1"
        stores = rb.typesys.Stores
        self.store = rb.typesys.get_typestore(stores.ROS1_NOETIC if self.ros1 else stores.ROS2_HUMBLE)
        self.types = self.store.types
        self.writer: Any = Writer1(path) if self.ros1 else Writer2(
            path, version=9, storage_plugin=StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3)
        self.serialize = self.store.serialize_ros1 if self.ros1 else self.store.serialize_cdr

    def header(self, t: float, frame: str) -> Any:
        sec = math.floor(t)
        nanosec = round((t - sec) * 1e9) % 1_000_000_000
        stamp = self.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
        fields = {"seq": 0} if self.ros1 else {}
        return self.types["std_msgs/msg/Header"](**fields, stamp=stamp, frame_id=frame)

    def connection(self, topic: str, kind: str) -> Any:
        return self.writer.add_connection(topic, kind, typestore=self.store)

    def write(self, connection: Any, t: float, msg: Any, kind: str) -> None:
        self.writer.write(connection, round(t * 1e9), self.serialize(msg, kind))


def write_robot_bag(path: Path, fmt: str, t_s: NDArray[np.float64], wheels_rad: NDArray[np.float64], *,
                    joints: Sequence[str], odometry: NDArray[np.float64] | None = None,
                    joint_topic: str = "/joint_states", odom_topic: str = "/odom") -> Path:
    """The bag a robot records: JointState of ``joints`` at times ``t_s`` (its clock, s since the
    epoch) and, given (x, y, heading in mm, mm, rad per sample), its Odometry (m) at the same
    times. ``fmt``: one of :data:`FORMATS`."""
    out = _BagOut(path, fmt)
    with out.writer:
        js = out.connection(joint_topic, JOINT_STATE)
        od = out.connection(odom_topic, ODOMETRY) if odometry is not None else None
        zeros = np.zeros(len(joints))
        for k, t in enumerate(t_s):
            msg = out.types[JOINT_STATE](header=out.header(float(t), ""), name=list(joints),
                                         position=np.asarray(wheels_rad[k], dtype=np.float64), velocity=zeros,
                                         effort=zeros)
            out.write(js, float(t), msg, JOINT_STATE)
            if od is not None and odometry is not None:
                odo = _odometry(out.types, out.header(float(t), "odom"), odometry[k])
                out.write(od, float(t), odo, ODOMETRY)
    return path


def _odometry(types: Any, header: Any, pose: NDArray[np.float64]) -> Any:
    x, y, h = (float(v) for v in pose)
    g = "geometry_msgs/msg/"
    quat = types[g + "Quaternion"](x=0.0, y=0.0, z=math.sin(h / 2), w=math.cos(h / 2))
    point = types[g + "Point"](x=x / 1000.0, y=y / 1000.0, z=0.0)
    zero = types[g + "Vector3"](x=0.0, y=0.0, z=0.0)
    return types[ODOMETRY](
        header=header, child_frame_id="base_link",
        pose=types[g + "PoseWithCovariance"](pose=types[g + "Pose"](position=point, orientation=quat),
                                             covariance=np.zeros(36)),
        twist=types[g + "TwistWithCovariance"](twist=types[g + "Twist"](linear=zero, angular=zero),
                                               covariance=np.zeros(36)))





def bag_format(path: Path) -> str:
    """The format of a bag as :data:`FORMATS` names it: a ROS 1 file, or ROS 2 sqlite3 or MCAP."""
    if path.is_file():
        return {".bag": "ros1", ".db3": "ros2", ".mcap": "mcap"}.get(path.suffix, "ros1")
    return "mcap" if any(path.glob("*.mcap")) else "ros2"


def read_odometry(path: Path, topic: str) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The robot's own odometry poses on ``topic`` (its clock s; x, y mm and heading rad), or None
    when the bag has no such topic of Odometry messages."""
    times, poses = [], []
    with _reader(path) as reader:
        connections = [c for c in reader.connections if c.topic == topic and c.msgtype == ODOMETRY]
        if not connections:
            return None
        for connection, stamp_ns, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            stamp = msg.header.stamp
            stamped = stamp.sec or stamp.nanosec
            times.append(stamp.sec + stamp.nanosec * 1e-9 if stamped else stamp_ns * 1e-9)
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            poses.append([p.x * 1000.0, p.y * 1000.0, 2.0 * math.atan2(q.z, q.w)])
    return np.asarray(times), np.asarray(poses, dtype=np.float64)


def write_truth_bag(path: Path, fmt: str, t_s: NDArray[np.float64], poses: NDArray[np.float64],
                    sigma_mm: NDArray[np.float64], sigma_heading_rad: NDArray[np.float64], *, frame_id: str,
                    topic: str = "/ground_truth",
                    odometry: tuple[str, NDArray[np.float64], NDArray[np.float64]] | None = None) -> Path:
    """The station's ground truth as a bag: each pose (x, y mm, heading rad) at ``t_s`` (the
    clock the bag is to be read on) as a PoseWithCovarianceStamped on ``topic`` in ``frame_id``,
    its covariance the stated sigmas (position, heading; z and the tilts held exact); with
    ``odometry`` (topic, its times, its poses) the robot's own odometry beside it, so that
    ``evo_ape bag BAG /odom /ground_truth`` reads both from one file."""
    out = _BagOut(path, fmt)
    types, g = out.types, "geometry_msgs/msg/"
    kind = g + "PoseWithCovarianceStamped"
    with out.writer:
        truth = out.connection(topic, kind)
        for t, (x, y, h), s, sh in zip(t_s, poses, sigma_mm, sigma_heading_rad, strict=True):
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(h)):
                continue
            cov = np.zeros(36)
            # Unknown (NaN) stays unknown: ROS reads -1 on the diagonal's first entry as that.
            cov[0] = cov[7] = (s / 1000.0) ** 2 if math.isfinite(s) else -1.0
            cov[35] = sh**2 if math.isfinite(sh) else -1.0
            pose = types[g + "Pose"](position=types[g + "Point"](x=x / 1000.0, y=y / 1000.0, z=0.0),
                                     orientation=types[g + "Quaternion"](x=0.0, y=0.0, z=math.sin(h / 2),
                                                                         w=math.cos(h / 2)))
            msg = types[kind](header=out.header(float(t), frame_id),
                              pose=types[g + "PoseWithCovariance"](pose=pose, covariance=cov))
            out.write(truth, float(t), msg, kind)
        if odometry is not None:
            name, times, odo = odometry
            od = out.connection(name, ODOMETRY)
            for t, pose_mm in zip(times, odo, strict=True):
                out.write(od, float(t), _odometry(types, out.header(float(t), frame_id), pose_mm), ODOMETRY)
    return path
def write_poses_bag(path: Path, topics: dict[str, NDArray[np.float64]], *, frame_id: str) -> Path:
    """Planar tracks as Odometry topics of one MCAP bag: each (samples, 4) of time (s), x, y (mm)
    and heading (rad); samples with a NaN are left out."""
    out = _BagOut(path, "mcap")
    with out.writer:
        for topic, track in topics.items():
            connection = out.connection(topic, ODOMETRY)
            for t, x, y, h in track:
                if math.isfinite(x) and math.isfinite(y) and math.isfinite(h):
                    msg = _odometry(out.types, out.header(float(t), frame_id), np.array([x, y, h]))
                    out.write(connection, float(t), msg, ODOMETRY)
    return path


__all__ = ["FORMATS", "bag_format", "read_joint_log", "read_odometry", "write_poses_bag", "write_robot_bag",
           "write_truth_bag"]
