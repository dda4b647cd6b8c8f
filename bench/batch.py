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
