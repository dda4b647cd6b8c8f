"""``station batch``: re-analyse archived sessions with the current (or a new) config.

Videos run in parallel worker processes; the run log is written by this process alone, one
video per transaction, and every finished video is ticked off in the log's batch table. A
batch that is killed resumes where it stopped when it is started again with the same videos
and configs, and since a video's results replace its earlier ones, nothing is counted twice.
Per-frame detections are cached by video content and detector settings, so a new lens or new
thresholds re-map and re-segment without decoding.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from station import __version__
from station.analyze import VideoAnalysis, analyze_video, find_videos, set_name_for
from station.config import StationConfig, load_config, snapshot
from station.errors import InputFileError, StationError
from station.geometry.camera import Intrinsics
from station.io import detcache
from station.io.camerafile import load_camera
from station.io.runlog import RunLog, file_sha256
from station.pipeline import SURVEY_FRAMES
from station.results import record
from station.sets import calibrate_set

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class BatchItem:
    video: Path
    sha256: str
    config: Path
    set_name: str


@dataclass(frozen=True)
class RunDelta:
    video: str
    index: int
    d_x_e_mm: float
    d_y_e_mm: float


@dataclass
class BatchReport:
    db: Path
    items: int
    analysed: int = 0
    resumed_skipped: int = 0
    from_cache: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    run_deltas: list[RunDelta] = field(default_factory=list)
    run_count_changes: list[tuple[str, int, int]] = field(default_factory=list)   # video, before, after
    factor_deltas: dict[str, dict[str, tuple[float | None, float | None]]] = field(default_factory=dict)
    seconds: float = 0.0


def plan(archive: Path, config: Path | None, find_config: Callable[[Path, Path | None], Path],
         db: Path | None) -> tuple[list[BatchItem], list[tuple[str, str]], Path]:
    """The videos of an archive (a folder, or a run log), each with its config and set."""
    problems: list[tuple[str, str]] = []
    if not archive.exists():
        raise InputFileError(archive, "not found (expected a folder of sessions or a run log .db)")
    if archive.is_file() and archive.suffix == ".db":
        db = db or archive
        with RunLog(archive) as log:
            known = log.videos()
        videos = []
        for v in known:
            path = Path(v["path"])
            if not path.is_absolute():   # written by an older station: relative to where it ran
                path = next((p for p in (Path.cwd() / path, archive.parent / path) if p.exists()),
                            Path.cwd() / path)
            if path.exists():
                videos.append((path, v["set_name"]))
            else:
                problems.append((str(path), "archived video not found (moved or deleted?)"))
        root = None
    else:
        db = db or (archive if archive.is_dir() else archive.parent) / "station.db"
        videos = [(v, "") for v in find_videos(archive)]
        root = archive
    items = []
    configs: dict[Path, StationConfig] = {}   # each station.toml read once, however many videos
    for video, logged_set in videos:
        cfg_path = find_config(video, config).resolve()
        if cfg_path not in configs:
            configs[cfg_path] = load_config(cfg_path)
        cfg = configs[cfg_path]
        name = logged_set or set_name_for(video, root if root is not None else video.parent, cfg)
        items.append(BatchItem(video.resolve(), file_sha256(video), cfg_path, name))
    return items, problems, db


def _analyse(item: BatchItem, cfg: StationConfig, intrinsics: Intrinsics,
             cache: Path | None) -> tuple[VideoAnalysis | None, str | None, bool]:
    """One video in a worker: (analysis, error, came from the cache)."""
    hit = cache is not None and cache.exists()
    try:
        return analyze_video(item.video, cfg, intrinsics, set_name=item.set_name, cache=cache), None, hit
    except StationError as err:
        return None, str(err), hit


def _factors(db: Path, sets: set[str]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for name in sorted(sets):
        try:
            c = calibrate_set(db, name, store=False)
        except StationError:
            continue
        if c.straight is not None:
            out[name] = {"F_lat": c.straight.f_lat.value, "F_lon": c.straight.f_lon.value}
        elif c.umbmark is not None:
            out[name] = {"E_d": c.umbmark.e_d, "E_b": c.umbmark.e_b}
    return out


def batch_key(items: list[BatchItem], configs: dict[Path, StationConfig], camera: Path | None) -> str:
    h = hashlib.sha256()
    for it in sorted(items, key=lambda i: i.sha256):
        h.update(f"{it.sha256} {it.set_name} ".encode())
        cfg = configs[it.config]
        h.update(json.dumps(snapshot(cfg), sort_keys=True).encode())
        lens = camera or cfg.camera_path
        h.update(lens.read_bytes() if lens.exists() else b"")
    return h.hexdigest()


def run_batch(items: list[BatchItem], db: Path, *, camera: Path | None = None, cache_dir: Path | None = None,
              jobs: int = 1, command: str = "batch", progress: Progress | None = None,
              problems: list[tuple[str, str]] | None = None) -> BatchReport:
    """Re-analyse ``items`` into the run log ``db``; ``problems``: archive entries already failed."""
    t0 = time.perf_counter()
    configs = {p: load_config(p) for p in sorted({it.config for it in items})}
    lenses = {p: load_camera(camera or c.camera_path)[0] for p, c in configs.items()}
    report = BatchReport(db, len(items), failed=list(problems or []))
    sets = {it.set_name for it in items}
    with RunLog(db) as log:
        previous = {it.sha256: log.runs_of(it.sha256) for it in items}
        batch_id, done = log.open_batch(batch_key(items, configs, camera), [it.sha256 for it in items])
        config_ids = {p: log.add_config(snapshot(c)) for p, c in configs.items()}
        first = next(iter(config_ids.values()), None)
        session = log.start_session(command, first, __version__) if first is not None else 0
    before = _factors(db, sets) if db.exists() else {}
    todo = [it for it in items if it.sha256 not in done]
    report.resumed_skipped = len(items) - len(todo)

    def cache_for(it: BatchItem) -> Path | None:
        if cache_dir is None:
            return None
        return cache_dir / f"{detcache.cache_key(it.sha256, configs[it.config], SURVEY_FRAMES)}.npz"

    def finished(it: BatchItem, analysis: VideoAnalysis | None, error: str | None, hit: bool) -> None:
        with RunLog(db) as log:
            if analysis is not None:
                record(log, analysis, session_id=session, config_id=config_ids[it.config])
                report.analysed += 1
                report.from_cache += hit
            else:
                report.failed.append((str(it.video), error or "failed"))
            log.batch_item_done(batch_id, it.sha256, error)
        if progress is not None:
            progress(report.analysed + len(report.failed), len(todo))

    if jobs <= 1:
        for it in todo:
            finished(it, *_analyse(it, configs[it.config], lenses[it.config], cache_for(it)))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(_analyse, it, configs[it.config], lenses[it.config], cache_for(it)): it
                       for it in todo}
            for fut in as_completed(futures):
                finished(futures[fut], *fut.result())
    with RunLog(db) as log:
        log.finish_batch(batch_id)
        for it in items:
            old, new = previous[it.sha256], log.runs_of(it.sha256)
            if not old:
                continue
            if len(old) != len(new):
                report.run_count_changes.append((str(it.video), len(old), len(new)))
            for o, n in zip(old, new, strict=False):
                report.run_deltas.append(RunDelta(str(it.video), int(n["idx"]), n["x_e_mm"] - o["x_e_mm"],
                                                  n["y_e_mm"] - o["y_e_mm"]))
    after = _factors(db, sets)
    for name in sorted(set(before) | set(after)):
        was, now = before.get(name, {}), after.get(name, {})
        report.factor_deltas[name] = {k: (was.get(k), now.get(k)) for k in sorted(set(was) | set(now))}
    report.seconds = time.perf_counter() - t0
    return report


def report_json(r: BatchReport) -> dict[str, Any]:
    return {"db": str(r.db), "videos": r.items, "analysed": r.analysed, "resumed_skipped": r.resumed_skipped,
            "from_cache": r.from_cache, "failed": [{"video": v, "error": e} for v, e in r.failed],
            "run_deltas": [d.__dict__ for d in r.run_deltas],
            "run_count_changes": [{"video": v, "before": b, "after": a} for v, b, a in r.run_count_changes],
            "factors": {s: {k: {"before": b, "after": a} for k, (b, a) in f.items()}
                        for s, f in r.factor_deltas.items()},
            "seconds": r.seconds}

