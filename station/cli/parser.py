"""The ``station`` argument parser: every command, its arguments and their help."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from pathlib import Path

from station import __version__
from station.cli.commands import (
    cmd_analyze,
    cmd_batch,
    cmd_calibrate,
    cmd_calibrate_camera,
    cmd_compare,
    cmd_demo,
    cmd_doctor,
    cmd_import,
    cmd_live,
    cmd_report,
    cmd_serve,
    cmd_survey,
    cmd_synth,
    cmd_targets,
    cmd_track,
)


def _count(low: int, high: int | None = None, what: str = "") -> Callable[[str], int]:
    """An argument type: a whole number from ``low`` (to ``high``), refused by argparse otherwise
    with what was typed and what is expected (a value out of range must never be used silently)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < low or (high is not None and value > high):
            span = f"at least {low}" if high is None else f"from {low} to {high}"
            raise argparse.ArgumentTypeError(f"{value} is out of range: expected {span}{what}")
        return value

    parse.__name__ = "whole number"   # what argparse calls the type in its messages
    return parse


def _share(text: str) -> float:
    """An argument type: a share of 0 to 1."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{value:g} is out of range: expected a share from 0 to 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The ``station`` parser; each command's ``func`` is its function in :mod:`station.cli.commands`."""
    p = argparse.ArgumentParser(prog="station", description=(
        "Vision-based ground truth for odometry calibration: an overhead camera measures a wheeled "
        "robot's test runs to fractions of a millimetre, and the station computes its corrective "
        "factors (the seed paper's F_lat, F_lon, and UMBmark)."))
    p.add_argument("--version", action="version", version=f"station {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log what the station decides")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("synth", help="render a scene with exact ground truth (videos, truth, station.toml)")
    s.add_argument("scene", type=Path, nargs="?", help="scene file (TOML); default: the default lab scene")
    s.add_argument("out", type=Path, help="output folder")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--apply", type=Path, help="an after set: the robot runs with the [applied_calibration] "
                   "in this file (station calibrate --toml writes it)")
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser("targets", help="printable PDF/PNG sheets of the markers and boards, at true scale")
    s.add_argument("--out", type=Path, required=True, help="output folder")
    s.add_argument("--defs", type=Path, default=None,
                   help="a target file or a folder of them (default: calibration_targets/)")
    s.set_defaults(func=cmd_targets)

    s = sub.add_parser("calibrate-camera", help="calibrate the lens from a ChArUco video or image folder")
    s.add_argument("source", type=Path, help="video file, or folder of images")
    s.add_argument("--board", type=Path, required=True, help="ChArUco board definition (TOML)")
    s.add_argument("--out", type=Path, help="camera file to write (TOML)")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.add_argument("--max-views", type=_count(1), default=150, help="views to calibrate from (default 150)")
    s.add_argument("--min-views", type=_count(1), default=4, help="refuse with fewer views (default 4)")
    s.add_argument("--min-coverage", type=_share, default=0.25,
                   help="refuse when corners cover less of the image, 0..1 (default 0.25)")
    s.set_defaults(func=cmd_calibrate_camera)

    s = sub.add_parser("survey", help="solve the camera's floor pose from the surveyed floor markers")
    s.add_argument("source", type=Path, help="video or image of the floor markers")
    s.add_argument("--config", type=Path, help="station.toml (default: found beside SOURCE or above)")
    s.add_argument("--camera", type=Path, help="camera file (default: the config's camera_file)")
    s.add_argument("--frames", type=_count(1), default=30, help="frames to use from a video (default 30)")
    s.add_argument("--out", type=Path, help="survey file to write (TOML)")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.add_argument("--lens-map", type=Path, metavar="PNG",
                   help="draw the lens's expected error over the image (needs the camera file's board views)")
    s.set_defaults(func=cmd_survey)

    s = sub.add_parser("track", help="the robot's trajectory through any motion, each pose with its sigma "
                       "(ground truth for a planner or SLAM: no protocol, no runs, no run log)")
    s.add_argument("path", type=Path, help="a video, or a folder of them (searched recursively)")
    s.add_argument("--config", type=Path, help="station.toml (default: found in PATH or above); [robot] and "
                   "[protocol] may be left out")
    s.add_argument("--camera", type=Path, help="camera file (default: the config's camera_file)")
    s.add_argument("--survey", type=Path, metavar="SURVEY_TOML", help="a survey made earlier (as analyze)")
    s.add_argument("--tum", type=Path, metavar="DIR", help="write each video's trajectory as TUM into this "
                   "folder")
    s.add_argument("--csv", type=Path, help="write every frame's pose and sigma as CSV")
    s.add_argument("--bag", type=Path, metavar="DIR", help="write each video's trajectory as a ROS bag")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    s.set_defaults(func=cmd_track)

    s = sub.add_parser("analyze", help="track the robot marker and measure every run in videos")
    s.add_argument("path", type=Path, help="a video, or a folder of them (searched recursively)")
    s.add_argument("--config", type=Path, help="station.toml (default: found in PATH or above)")
    s.add_argument("--camera", type=Path, help="camera file (default: the config's camera_file)")
    s.add_argument("--set", help="the set these videos belong to (default: config, or folder name)")
    s.add_argument("--survey", type=Path, metavar="SURVEY_TOML",
                   help="the camera's pose from a survey made earlier (station survey --out), for videos "
                   "without floor markers; each video is checked for a camera that moved since")
    s.add_argument("--db", type=Path, help="run log (default: station.db beside PATH)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    s.add_argument("--csv", type=Path, help="write the runs table as CSV")
    s.add_argument("--tum", type=Path, help="write each video's track in the TUM format into this folder "
                   "(with the robot's wheel log, each run's truth and its nominal odometry too)")
    s.add_argument("--bag", type=Path, metavar="DIR",
                   help="write each video's ground truth as a ROS bag into this folder (on the robot's "
                        "clock, its odometry beside it; pip install 'station[ros]')")
    s.add_argument("--lens-map", type=Path, metavar="DIR",
                   help="draw each video's expected mapping error over the image (PNG) into this folder")
    _serve_args(s, "watch the tracking in a browser while the videos are analysed")
    s.set_defaults(func=cmd_analyze)

    s = sub.add_parser("doctor", help="inspect one recording and its config before recording a whole set: "
                       "timestamps, frames lost, exposure and focus, floor markers, lens, marker size, runs")
    s.add_argument("video", type=Path, help="a recording made as the set will be")
    s.add_argument("--config", type=Path, help="station.toml (default: found beside the video or above)")
    s.add_argument("--camera", type=Path, help="camera file (default: the config's camera_file)")
    s.add_argument("--survey", type=Path, metavar="SURVEY_TOML", help="a survey made earlier (as analyze)")
    s.add_argument("--json", action="store_true", help="print the findings as JSON")
    s.set_defaults(func=cmd_doctor)

    s = sub.add_parser("calibrate", help="odometry factors of a set: the seed paper's (straight runs), "
                       "UMBmark (CW and CCW squares), or an omni or mecanum robot's wheels")
    s.add_argument("set", nargs="+", help="the set's name in the run log (e.g. before); several are pooled "
                   "(e.g. the CW and CCW squares)")
    s.add_argument("--db", type=Path, default=Path("station.db"), help="run log (default station.db)")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.add_argument("--toml", type=Path, help="write the [applied_calibration] table for the after set")
    s.add_argument("--tum", type=Path, metavar="DIR",
                   help="write each run's truth and the robot's odometry with the nominal and the calibrated "
                        "geometry as TUM files into this folder (runs with the robot's wheel log)")
    s.add_argument("--bag", type=Path, metavar="DIR",
                   help="the same as one ROS bag of the set (/ground_truth, /odom_nominal, /odom_calibrated)")
    _flagged_arg(s)
    _robot_arg(s)
    s.add_argument("--method", choices=["seed", "umbmark", "wheels", "trajectory"],
                   help="which calibration to give and --toml to write, refused when the set's runs "
                   "cannot give it (default: the set's own, seed for straight runs, umbmark for squares, "
                   "wheels for an omni or mecanum robot; trajectory: the whole-trajectory fit, with an "
                   "encoder log)")
    s.set_defaults(func=cmd_calibrate)

    s = sub.add_parser("compare", help="before against after: improvement index (eq. 7) and its tests")
    s.add_argument("before", help="the before set's name")
    s.add_argument("after", help="the after set's name")
    s.add_argument("--db", type=Path, default=Path("station.db"), help="run log (default station.db)")
    _flagged_arg(s)
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    _robot_arg(s)
    s.set_defaults(func=cmd_compare)

    s = sub.add_parser("import", help="runs measured by another instrument (CSV of true start and stop "
                       "poses), into a set")
    s.add_argument("csv", type=Path, help="one row per run (columns: see station/importer.py or the README)")
    s.add_argument("--set", help="the set's name (default: set = in station.toml)")
    s.add_argument("--config", type=Path,
                   help="station.toml with [robot] (default: found beside CSV or above)")
    s.add_argument("--db", type=Path, help="run log (default: station.db beside CSV)")
    s.add_argument("--move", action="store_true",
                   help="the file's runs are in another set already: take them into this one")
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("live", help="measure runs live: a camera, a network stream, or a file in real time")
    s.add_argument("--source", required=True,
                   help="camera index or device, stream URL (rtsp/udp/tcp/http), or a video file")
    s.add_argument("--realtime", action="store_true",
                   help="play a file at its own frame rate (rehearsal, tests)")
    s.add_argument("--record", type=Path, default=Path("recordings"),
                   help="folder for the raw recording (default recordings/)")
    s.add_argument("--no-record", action="store_true", help="do not record the stream")
    s.add_argument("--udp", metavar="[HOST:]PORT",
                   help="send every frame's pose as a JSON datagram to this UDP port (this machine unless "
                        "a host is given; the format is in station/io/posestream.py and the README; "
                        "--serve streams the same poses as a WebSocket, /poses)")
    s.add_argument("--config", type=Path, help="station.toml (default: in this folder or above)")
    s.add_argument("--camera", type=Path, help="camera file (default: the config's camera_file)")
    s.add_argument("--set", help="the set these runs belong to (default: the config's, else 'live')")
    s.add_argument("--db", type=Path, default=Path("station.db"), help="run log (default station.db)")
    s.add_argument("--reconnects", type=_count(0), default=3,
                   help="times to reopen a stream that drops (default 3)")
    _serve_args(s, "show the camera image, the overlay, the runs and the status in a browser")
    s.set_defaults(func=cmd_live)

    s = sub.add_parser("batch", help="re-analyse archived sessions (a folder or a run log) with the current "
                       "or a new config, in parallel, resumably")
    s.add_argument("archive", type=Path, help="a folder of sessions, or a run log (.db) whose videos to redo")
    s.add_argument("--config", type=Path, help="station.toml for every video (default: each video's own)")
    s.add_argument("--camera", type=Path, help="camera file for every video (e.g. a better lens calibration)")
    s.add_argument("--db", type=Path, help="run log to write (default: the archive's)")
    # Each video's analysis keeps two cores busy already (decoding on a thread beside the tracking):
    # a worker per core made a batch slower on 2 cores (bench/batch.py per_core: 0.88x).
    s.add_argument("--jobs", type=_count(1), default=max(1, (os.cpu_count() or 2) // 2),
                   help="worker processes (default: one per two cores; each analysis decodes on a thread "
                   "of its own)")
    s.add_argument("--cache", type=Path,
                   help="detection cache folder (default: .station-cache beside the log)")
    s.add_argument("--no-cache", action="store_true", help="decode every video again")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="analyse on Dask distributed: 'local' for a local cluster of --jobs workers, or a "
                   "scheduler's address (tcp://host:8786); only this process writes the run log")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.set_defaults(func=cmd_batch)

    s = sub.add_parser("report", help="HTML page, PNG figures and CSV tables of a set or a before/after pair")
    s.add_argument("before", help="the (before) set")
    s.add_argument("after", nargs="?", help="the after set, to compare against")
    s.add_argument("--db", type=Path, default=Path("station.db"), help="run log (default station.db)")
    s.add_argument("--out", type=Path, required=True, help="folder to write the report into")
    _flagged_arg(s)
    _robot_arg(s)
    s.set_defaults(func=cmd_report)

    s = sub.add_parser("serve", help="the run log in a browser: sessions, sets, runs, calibrations, "
                       "comparisons, and each report one click away")
    s.add_argument("--db", type=Path, default=Path("station.db"), help="run log (default station.db)")
    _listen_args(s)
    s.set_defaults(func=cmd_serve)

    s = sub.add_parser("demo", help="the main job on the bundled sample videos")
    s.add_argument("folder", type=Path, nargs="?", default=Path("sample_videos"))
    s.add_argument("--out", type=Path, default=Path("out/demo"), help="where results go (default out/demo)")
    s.add_argument("--render", action="store_true",
                   help="render the sample videos into the folder first, as a checkout's are made (an "
                        "installed wheel carries their scenes, not the videos; some 6 minutes on two cores)")
    s.set_defaults(func=cmd_demo)
    return p


def _listen_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("--port", type=_count(0, 65535, " (a TCP port; 0: any free one)"), default=8750,
                   help="port to listen on (default 8750; 0: any free)")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only; others need a token)")
    s.add_argument("--token", help="access token for an address beyond this machine (default: a new one)")


def _flagged_arg(s: argparse.ArgumentParser) -> None:
    s.add_argument("--include-flagged", action="store_true",
                   help="take the runs of videos stored flagged (measured with an uncertainty above the "
                        "limit, [lens] max_sigma_mm), which are otherwise left out and named")


def _robot_arg(s: argparse.ArgumentParser) -> None:
    s.add_argument("--robot", metavar="NAME",
                   help="one robot of an arena of several: its sets, <set>-<NAME>, as analyze names them")


def _serve_args(s: argparse.ArgumentParser, what: str) -> None:
    s.add_argument("--serve", action="store_true", help=f"{what} (http://127.0.0.1:8750/ by default)")
    _listen_args(s)
