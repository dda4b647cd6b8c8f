"""`station batch`: re-analysis from cached detections against decoding again, side by side."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from analysis import CACHE

from station.batch import plan, run_batch
from station.cli import find_config


def run(archive: Path, lens: Path, repeats: int = 3) -> None:
    print(f"\n== batch re-analysis of {archive} with a new lens: from cached detections vs decoding again")
    root = CACHE / "batch"
    shutil.rmtree(root, ignore_errors=True)
    items, _, _ = plan(archive, None, find_config, root / "station.db")
    run_batch(items, root / "station.db", cache_dir=root / "cache", jobs=1)   # fills the cache
    cold, warm = [], []
    for _ in range(repeats):   # interleaved: the machine is shared and noisy
        t0 = time.perf_counter()
        run_batch(items, root / "station.db", camera=lens, cache_dir=None, jobs=1)
        cold.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        report = run_batch(items, root / "station.db", camera=lens, cache_dir=root / "cache", jobs=1)
        warm.append(time.perf_counter() - t0)
        assert report.from_cache == len(items)
    ratios = [c / w for c, w in zip(cold, warm, strict=True)]
    print(f"  {len(items)} videos, one worker: decoding {min(cold):.1f} s, from the cache {min(warm):.2f} s; "
          f"speed-up {sorted(ratios)[len(ratios) // 2]:.1f}x (runs: {', '.join(f'{r:.1f}' for r in ratios)})")
