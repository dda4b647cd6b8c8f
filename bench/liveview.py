"""The live view's cost to the measurement: ``analyze`` with three pages watching against
``analyze`` alone, alternately, on one video; the runs must be the same. The pages are headless
Chromium on this machine (their drawing takes its share of the same two cores), and, to tell
the station's own part, plain HTTP clients in another process asking as the page asks.

    .venv/bin/python bench/liveview.py [VIDEO]     (part of `make bench`)
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from browser import Browser

from station.app.analyze import analyze_plan
from station.app.session import plan_folder
from station.present.liveview import LiveView
from station.present.web import access_for, serve_live

# Asks as live.js does: a frame 50 ms after the last arrived, the state four times a second.
CLIENT = """
import signal, sys, threading, time, urllib.request
base, n, stop = sys.argv[1], int(sys.argv[2]), time.monotonic() + float(sys.argv[3])
halt = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: halt.set())
got = [0] * n
def viewer(i):
    last_state = 0.0
    while time.monotonic() < stop and not halt.is_set():
        try:
            urllib.request.urlopen(base + "frame.jpg", timeout=5).read()
            got[i] += 1
            if time.monotonic() - last_state > 0.25:
                urllib.request.urlopen(base + "state.json", timeout=5).read()
                last_state = time.monotonic()
        except OSError:
            time.sleep(0.2)
        time.sleep(0.05)
threads = [threading.Thread(target=viewer, args=(i,)) for i in range(n)]
[t.start() for t in threads]
[t.join() for t in threads]
print(got)
"""


def _chromium(url: str, viewers: int, analyse: Callable[[], Any]) -> tuple[Any, list[int]]:
    with Browser() as browser:
        tabs = [browser.open(url) for _ in range(viewers)]
        for tab in tabs:
            tab.wait_loaded(url)
        result = analyse()
        return result, [tab.evaluate("drawn.frames") for tab in tabs]


def _http(url: str, viewers: int, analyse: Callable[[], Any]) -> tuple[Any, list[int]]:
    proc = subprocess.Popen([sys.executable, "-c", CLIENT, url, str(viewers), "600"], stdout=subprocess.PIPE,
                            text=True)
    time.sleep(1.0)
    try:
        result = analyse()
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
    return result, json.loads(out) if out.strip() else []


def run(video: Path, viewers: int = 3, pairs: int = 3) -> None:
    for kind, watch in (("headless Chromium pages", _chromium), ("plain HTTP clients", _http)):
        _pairs(video, viewers, pairs, kind, watch)


def _pairs(video: Path, viewers: int, pairs: int, kind: str,
           watch: Callable[[str, int, Callable[[], Any]], tuple[Any, list[int]]]) -> None:
    print(f"\n== the live view's cost: analyze {video.name} alone and with {viewers} {kind} watching, "
          f"{pairs} pairs alternately")
    plan = plan_folder(video, config=None, camera=None, set_name=None)
    cfg = next(iter(plan.configs.values()))
    db = Path("/tmp") / "station-bench-liveview.db"
    alone, watched, drawn = [], [], []
    runs = set()
    for _ in range(pairs):
        t0 = time.perf_counter()
        a = analyze_plan(plan, db, command="bench")
        alone.append(time.perf_counter() - t0)
        view = LiveView(cfg, title=video.name)
        server = serve_live(view, access_for("127.0.0.1", 0, None))
        def analyse() -> Any:
            t0 = time.perf_counter()
            result = analyze_plan(plan, db, command="bench", view=view)   # noqa: B023 (used at once)
            watched.append(time.perf_counter() - t0)
            return result

        try:
            b, frames_drawn = watch(server.url, viewers, analyse)
            drawn.append(frames_drawn)
        finally:
            server.stop()
        for result in (a, b):
            runs.add(tuple((r.x_e_mm, r.y_e_mm) for an in result.analyses for r in an.runs))
    ratio = sorted(w / a for a, w in zip(alone, watched, strict=True))[pairs // 2]
    frames = sum(x.frames for x in a.analyses)
    print(f"  alone {min(alone):.1f} s, watched {min(watched):.1f} s: {ratio:.2f} times as long (median of "
          f"{pairs}); frames each viewer was sent, of {frames}: {drawn}")
    print(f"  runs identical with and without the pages: {'yes' if len(runs) == 1 else 'NO'}")


if __name__ == "__main__":
    run(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "sample_videos" / "before" / "session.mp4")
