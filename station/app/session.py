"""What a command is about to measure: the videos, each with its config, lens and set.

``analyze`` and ``batch`` share one plan. Every station.toml and camera file is read and
checked once, before any video is decoded, so a typo fails in a second instead of after an
hour of decoding; each video is measured with the station.toml nearest to it (``before/`` and
``after/`` differ in what the robot ran with).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from station.app.selfcal import LensSource
from station.core.camera import Intrinsics
from station.errors import InputFileError
from station.io.camerafile import load_camera
from station.io.config import StationConfig, config_snapshots, find_config, load_config
from station.io.runlog import RunLog, file_sha256, robot_of_key
from station.io.video import VIDEO_SUFFIXES, absent


@dataclass(frozen=True)
class VideoPlan:
    """One video to measure, with its key in the run log, its config and its set."""

    video: Path       # absolute
    sha256: str       # the video's content: its key in the run log
    config: Path      # the station.toml it is measured with (absolute)
    set_name: str


@dataclass(frozen=True)
class SessionPlan:
    """The videos to measure; ``problems``: (video, why) for entries that cannot be measured."""

    videos: tuple[VideoPlan, ...]
    configs: Mapping[Path, StationConfig]
    lenses: Mapping[Path, Intrinsics]          # by config: its camera file, or the one given
    lens_files: Mapping[Path, Path]
    lens_sources: Mapping[Path, LensSource]    # what each camera file offers the self-calibration
    problems: tuple[tuple[str, str], ...] = ()

    def config_of(self, v: VideoPlan) -> StationConfig:
        """The config ``v`` is measured with."""
        return self.configs[v.config]

    def lens_of(self, v: VideoPlan) -> Intrinsics:
        """The lens ``v`` is measured with."""
        return self.lenses[v.config]

    def lens_source_of(self, v: VideoPlan) -> LensSource:
        """The board views or stated uncertainty of ``v``'s camera file."""
        return self.lens_sources[v.config]

    def snapshots(self) -> dict[Path, dict[str, Any]]:
        """Each config as the run log stores it beside the runs it produced."""
        return {k: s for p, c in self.configs.items() for k, s in config_snapshots(p, c).items()}


def find_videos(path: Path) -> list[Path]:
    """A video, or every video below a folder (recursively, outside ``calibration/``), sorted.

    Raises :class:`InputFileError` for a missing path, a file that is not a video, or a folder
    without videos.
    """
    if not path.exists():
        raise InputFileError(path, absent(path))
    if path.is_file():
        if path.suffix.lower() not in VIDEO_SUFFIXES:
            raise InputFileError(path, f"not a video file (expected {', '.join(VIDEO_SUFFIXES)})")
        return [path]
    videos = sorted(p for p in path.rglob("*") if p.suffix.lower() in VIDEO_SUFFIXES and p.is_file()
                    and "calibration" not in p.relative_to(path).parts)
    if not videos:
        raise InputFileError(path, "holds no videos")
    return videos


def set_name_for(video: Path, root: Path, cfg: StationConfig) -> str:
    """The config's set, else the video's folder below ``root`` (e.g. before/), else the root's name."""
    if cfg.set:
        return cfg.set
    if root.is_dir() and video.parent != root:
        return video.parent.relative_to(root).parts[0]
    return (root if root.is_dir() else video.parent).resolve().name


def plan_folder(path: Path, *, config: Path | None = None, camera: Path | None = None,
                set_name: str | None = None, tracking: bool = False) -> SessionPlan:
    """The videos of a video file or a folder, each with the station.toml nearest to it;
    ``tracking``: for ``station track`` (configs need no ``[robot]``)."""
    videos = find_videos(path)
    return _plan([(v, set_name or "") for v in videos], path, config=config, camera=camera, tracking=tracking)


def plan_archive(db: Path, *, config: Path | None = None, camera: Path | None = None) -> SessionPlan:
    """The videos a run log has analysed, in their logged sets; videos that have gone are problems."""
    with RunLog(db) as log:
        known = log.videos()
    videos, problems = [], []
    planned: set[Path] = set()
    for v in known:
        path = Path(v["path"])
        if not path.is_absolute():   # written by an older station: relative to where it ran
            path = next((p for p in (Path.cwd() / path, db.parent / path) if p.exists()), Path.cwd() / path)
        # A video of several robots is stored once per robot (its hash and the robot's name), each
        # in the robot's set <session set>-<name>: it is planned once, in the session's set.
        set_name, robot = v["set_name"], robot_of_key(v["sha256"])
        if robot:
            if path in planned:
                continue
            set_name = set_name.removesuffix(f"-{robot}") if set_name.endswith(f"-{robot}") else ""
        planned.add(path)
        if path.exists():
            videos.append((path, set_name))
        else:
            problems.append((str(path), "archived video not found (moved or deleted?)"))
    plan = _plan(videos, None, config=config, camera=camera)
    return replace(plan, problems=tuple(problems))


def _plan(videos: list[tuple[Path, str]], root: Path | None, *, config: Path | None,
          camera: Path | None, tracking: bool = False) -> SessionPlan:
    configs: dict[Path, StationConfig] = {}
    items: list[VideoPlan] = []
    problems: list[tuple[str, str]] = []
    first: dict[str, Path] = {}
    for video, named_set in videos:
        sha = file_sha256(video)
        if sha in first:   # a copy (or a link) of a video already planned: its runs would count twice
            problems.append((str(video), f"the same video as {first[sha]}: measured once, as that one"))
            continue
        first[sha] = video
        cfg_path = find_config(video, config).resolve()
        if cfg_path not in configs:
            configs[cfg_path] = load_config(cfg_path, tracking=tracking)
        cfg = configs[cfg_path]
        name = named_set or set_name_for(video, root if root is not None else video.parent, cfg)
        items.append(VideoPlan(video.resolve(), sha, cfg_path, name))
    lens_files = {p: camera or c.camera_path for p, c in configs.items()}
    loaded = {p: load_camera(f) for p, f in lens_files.items()}
    lenses = {p: k for p, (k, _) in loaded.items()}
    sources = {p: LensSource.read(lens_files[p], report) for p, (_, report) in loaded.items()}
    return SessionPlan(tuple(items), configs, lenses, lens_files, sources, tuple(problems))
