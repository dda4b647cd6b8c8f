"""`station batch`: re-analysis from cached detections against decoding again, side by side."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from analysis import CACHE

from station.app.batch import plan, run_batch


def run(archive: Path, lens: Path, repeats: int = 3) -> None:
    print(f"\n== batch re-analysis of {archive} with a new lens: from cached detections vs decoding again")
    root = CACHE / "batch"
    shutil.rmtree(root, ignore_errors=True)
    items, _ = plan(archive)
    relensed, _ = plan(archive, camera=lens)
    run_batch(items, root / "station.db", cache_dir=root / "cache", jobs=1)   # fills the cache
    cold, warm = [], []
    for _ in range(repeats):   # interleaved: the machine is shared and noisy
        t0 = time.perf_counter()
        run_batch(relensed, root / "station.db", cache_dir=None, jobs=1)
        cold.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        report = run_batch(relensed, root / "station.db", cache_dir=root / "cache", jobs=1)
        warm.append(time.perf_counter() - t0)
        assert report.from_cache == len(items.videos)
    ratios = [c / w for c, w in zip(cold, warm, strict=True)]
    print(f"  {len(items.videos)} videos, one worker: decoding {min(cold):.1f} s, from the cache {min(warm):.2f} s; "
          f"speed-up {sorted(ratios)[len(ratios) // 2]:.1f}x (runs: {', '.join(f'{r:.1f}' for r in ratios)})")


def per_core(archive: Path, repeats: int = 2) -> None:
    """A folder of sessions on one worker against one per core, decoding every video."""
    import os

    cores = os.cpu_count() or 1
    print(f"\n== batch of {archive} decoding every video: 1 worker against {cores} (one per core; "
          f"station batch's default is {max(1, cores // 2)})")
    root = CACHE / "batch_cores"
    shutil.rmtree(root, ignore_errors=True)
    items, _ = plan(archive)
    one, many = [], []
    for _ in range(repeats):   # alternately: the machine is shared and noisy
        for jobs, times in ((1, one), (cores, many)):
            t0 = time.perf_counter()
            run_batch(items, root / "station.db", cache_dir=None, jobs=jobs)
            times.append(time.perf_counter() - t0)
    speedup = min(one) / min(many)
    print(f"  {len(items.videos)} videos: 1 worker {min(one):.1f} s, {cores} workers {min(many):.1f} s; "
          f"speed-up {speedup:.2f}x, {speedup / cores:.2f} per core (each video's analysis already decodes "
          "on a thread of its own beside the tracking)")
