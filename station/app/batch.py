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

from station.app.analyze import analyze_fleet
from station.app.calibrate import calibrate_set
from station.app.results import VideoAnalysis
from station.app.selfcal import LensSource
from station.app.session import SessionPlan, VideoPlan, plan_archive, plan_folder
from station.app.steps import cache_file
from station.app.store import SessionWriter
from station.core.camera import Intrinsics
from station.errors import InputFileError, StationError
from station.io.config import StationConfig, snapshot
from station.io.runlog import RunLog, record_key, robot_of_key

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class RunDelta:
    """How far a re-analysis moved one run's end-point errors (mm)."""

    video: str
    index: int
    d_x_e_mm: float
    d_y_e_mm: float


@dataclass
class BatchReport:
    """What a batch did: videos analysed, from the cache, skipped as already done, failed; and
    how the runs and each set's factors moved against the previous analysis.
    """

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


def plan(archive: Path, *, config: Path | None = None, camera: Path | None = None,
         db: Path | None = None) -> tuple[SessionPlan, Path]:
    """The videos of an archive (a folder of sessions, or a run log), and the run log to write."""
    if not archive.exists():
        raise InputFileError(archive, "not found (expected a folder of sessions or a run log .db)")
    if archive.is_file() and archive.suffix == ".db":
        return plan_archive(archive, config=config, camera=camera), db or archive
    folder = archive if archive.is_dir() else archive.parent
    return plan_folder(archive, config=config, camera=camera), db or folder / "station.db"


def _analyse(item: VideoPlan, cfg: StationConfig, intrinsics: Intrinsics, source: LensSource,
             cache: Path | None) -> tuple[list[VideoAnalysis], str | None, bool]:
    """One video in a worker: (an analysis per robot of the arena, error, came from the cache)."""
    hit = cache is not None and cache.exists()
    try:
        return analyze_fleet(item.video, cfg, intrinsics, set_name=item.set_name, cache=cache,
                             lens_source=source), None, hit
    except StationError as err:
        return [], str(err), hit


def record_keys(it: VideoPlan, cfg: StationConfig) -> list[str]:
    """Where a video's runs are kept in the run log: its hash, or with several robots in the
    arena its hash and each robot's name."""
    return [it.sha256] if not cfg.robots else [record_key(it.sha256, m.name) for m in cfg.fleet()]


def _factors(db: Path, sets: set[str]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for name in sorted(sets):
        try:
            c = calibrate_set(db, name, store=False, wheels=False)   # the factors alone are compared
        except StationError:
            continue
        if c.straight is not None:
            out[name] = {"F_lat": c.straight.f_lat.value, "F_lon": c.straight.f_lon.value}
        elif c.umbmark is not None:
            out[name] = {"E_d": c.umbmark.e_d, "E_b": c.umbmark.e_b}
    return out


def batch_key(p: SessionPlan) -> str:
    """What makes two batches the same work: the videos, their sets, configs and lenses."""
    h = hashlib.sha256()
    for it in sorted(p.videos, key=lambda i: i.sha256):
        h.update(f"{it.sha256} {it.set_name} ".encode())
        h.update(json.dumps(snapshot(p.config_of(it)), sort_keys=True).encode())
        lens = p.lens_files[it.config]
        h.update(lens.read_bytes() if lens.exists() else b"")
    return h.hexdigest()


def run_batch(p: SessionPlan, db: Path, *, cache_dir: Path | None = None, jobs: int = 1,
              command: str = "batch", progress: Progress | None = None,
              scheduler: str | None = None) -> BatchReport:
    """Re-analyse the plan's videos into the run log ``db``; the plan's problems are failures.

    ``scheduler``: analyse on Dask distributed instead of local processes: ``"local"`` starts a
    local cluster of ``jobs`` workers, anything else is a scheduler's address. Either way only
    this process writes the run log (:mod:`station.app.cluster`)."""
    t0 = time.perf_counter()
    items = list(p.videos)
    report = BatchReport(db, len(items), failed=list(p.problems))
    sets = {m.set_in(it.set_name) for it in items for m in p.config_of(it).fleet()}
    before = _factors(db, sets) if db.exists() else {}
    keys = {it.sha256: record_keys(it, p.config_of(it)) for it in items}
    with RunLog(db) as log:
        previous = {k: log.runs_of(k) for it in items for k in keys[it.sha256]}
        batch_id, done = log.open_batch(batch_key(p), [it.sha256 for it in items])
    writer = SessionWriter(db, p.snapshots(), command) if p.configs else None
    todo = [it for it in items if it.sha256 not in done]
    report.resumed_skipped = len(items) - len(todo)

    def cache_for(it: VideoPlan) -> Path | None:
        return None if cache_dir is None else cache_file(cache_dir, it.sha256, p.config_of(it))

    def finished(it: VideoPlan, analyses: list[VideoAnalysis], error: str | None, hit: bool) -> None:
        several = len(analyses) > 1
        for analysis in analyses:
            who = f"{it.video} ({analysis.robot})" if several else str(it.video)
            if analysis.refused is not None:   # measured, not to the limit: stored flagged, said
                report.failed.append((who, f"stored flagged (left out of calibrations unless asked): "
                                           f"{analysis.refused}"))
            if writer is not None:
                writer.store(analysis, config=it.config, key=it.sha256,
                             robot=analysis.robot if several else None)
        if analyses and any(a.refused is None for a in analyses):
            report.analysed += 1
            report.from_cache += hit
        elif not analyses:
            report.failed.append((str(it.video), error or "failed"))
        with RunLog(db) as log:
            log.batch_item_done(batch_id, it.sha256, error)
        if progress is not None:
            progress(report.analysed + len(report.failed), len(todo))

    def work(it: VideoPlan) -> tuple[Any, ...]:
        return it, p.config_of(it), p.lens_of(it), p.lens_source_of(it), cache_for(it)

    if scheduler is not None:
        from station.app.cluster import on_cluster

        for it, result in on_cluster(scheduler, jobs, _analyse, [(it, work(it)) for it in todo]):
            finished(it, *result)
    elif jobs <= 1:
        for it in todo:
            finished(it, *_analyse(*work(it)))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(_analyse, *work(it)): it for it in todo}
            for fut in as_completed(futures):
                finished(futures[fut], *fut.result())
    with RunLog(db) as log:
        log.finish_batch(batch_id)
        for it in items:
            for key in keys[it.sha256]:
                old, new = previous[key], log.runs_of(key)
                if not old:
                    continue
                who = f"{it.video} ({robot_of_key(key)})" if robot_of_key(key) else str(it.video)
                if len(old) != len(new):
                    report.run_count_changes.append((who, len(old), len(new)))
                for o, n in zip(old, new, strict=False):
                    report.run_deltas.append(RunDelta(who, int(n["idx"]), n["x_e_mm"] - o["x_e_mm"],
                                                      n["y_e_mm"] - o["y_e_mm"]))
    after = _factors(db, sets)
    for name in sorted(set(before) | set(after)):
        was, now = before.get(name, {}), after.get(name, {})
        report.factor_deltas[name] = {k: (was.get(k), now.get(k)) for k in sorted(set(was) | set(now))}
    report.seconds = time.perf_counter() - t0
    return report


def report_json(r: BatchReport) -> dict[str, Any]:
    """The batch report as ``station batch --json`` prints it."""
    return {"db": str(r.db), "videos": r.items, "analysed": r.analysed, "resumed_skipped": r.resumed_skipped,
            "from_cache": r.from_cache, "failed": [{"video": v, "error": e} for v, e in r.failed],
            "run_deltas": [d.__dict__ for d in r.run_deltas],
            "run_count_changes": [{"video": v, "before": b, "after": a} for v, b, a in r.run_count_changes],
            "factors": {s: {k: {"before": b, "after": a} for k, (b, a) in f.items()}
                        for s, f in r.factor_deltas.items()},
            "seconds": r.seconds}

