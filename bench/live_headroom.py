"""Live headroom: a 1080p 30 fps session played from a file at real time, with a headless
Chromium page watching and two subscribers of the pose stream (a WebSocket client and a UDP
listener); the frames the analysis dropped, and the stream's latency.

    .venv/bin/python bench/live_headroom.py [--minutes M]     (part of `make bench`; 5 minutes)

The session is the rendered 1080p scene of bench/analysis.py repeated (its packets copied: no
decoding or encoding again) to M minutes. Latency is taken from each message's
``captured_unix_s`` (the frame left the decoder) to ``sent_unix_s`` (the station let it go) and
to its arrival at the subscriber: the same machine's clock, so the difference is the station's.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

import analysis
from browser import Browser
from helpers import free_port
from throughput import looped, without_encoders
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from station.io.targetfile import load_board
from station.synth.raycast import background, ray_grid
from station.synth.render import render_calibration_clip, resolve_board, true_camera
from station.synth.scene import SceneSpec


class Subscribers:
    """A WebSocket client and a UDP listener, each on a thread, noting every message's arrival."""

    def __init__(self, web_port: int) -> None:
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 2**20)
        self.udp.bind(("127.0.0.1", 0))
        self.udp.settimeout(0.5)
        self.udp_port = int(self.udp.getsockname()[1])
        self.web_port = web_port
        self.ws: list[tuple[dict[str, object], float]] = []
        self.dgrams: list[tuple[dict[str, object], float]] = []
        self.halt = threading.Event()
        self._threads = [threading.Thread(target=self._socket, daemon=True),
                         threading.Thread(target=self._datagrams, daemon=True)]
        for t in self._threads:
            t.start()

    def _socket(self) -> None:
        while not self.halt.is_set():
            try:
                with connect(f"ws://127.0.0.1:{self.web_port}/poses", open_timeout=1) as ws:
                    with contextlib.suppress(ConnectionClosed):
                        for text in ws:
                            self.ws.append((json.loads(text), time.time()))
                    return
            except OSError:
                time.sleep(0.05)

    def _datagrams(self) -> None:
        while not self.halt.is_set():
            try:
                data = self.udp.recv(65536)
            except TimeoutError:
                continue
            self.dgrams.append((json.loads(data), time.time()))

    def stop(self) -> None:
        time.sleep(1.0)
        self.halt.set()
        for t in self._threads:
            t.join(timeout=5)
        self.udp.close()


def _latency(label: str, got: list[tuple[dict[str, object], float]]) -> None:
    poses = [(m, t) for m, t in got if "frame" in m]
    if not poses:
        print(f"  {label:9s} no messages")
        return
    sent = np.array([float(m["sent_unix_s"]) - float(m["captured_unix_s"]) for m, _ in poses]) * 1e3  # type: ignore[arg-type]
    arrived = np.array([t - float(m["captured_unix_s"]) for m, t in poses]) * 1e3  # type: ignore[arg-type]
    ended = any(m.get("end") for m, _ in got)
    print(f"  {label:9s} {len(poses):6d} poses{' and the end' if ended else ''}; latency from the decoder: "
          f"to sent median {np.median(sent):.1f} ms, p99 {np.percentile(sent, 99):.1f} ms; to arrival median "
          f"{np.median(arrived):.1f} ms, p99 {np.percentile(arrived, 99):.1f} ms, max {arrived.max():.0f} ms")


def own_lens(spec: SceneSpec, scene_dir: Path) -> Path:
    """The 1080p camera's lens as a lab has it: its ChArUco clip rendered and calibrated by the
    station (once), so the camera file has the board views every live refinement weighs."""
    out = analysis.CACHE / "1080p-3-lens"
    camera = out / "camera.toml"
    if camera.exists():
        return camera
    out.mkdir(parents=True, exist_ok=True)
    print(f"  rendering the 1080p camera's lens clip and calibrating it into {out} (once) ...", flush=True)
    spec = replace(spec, calibration_clip=replace(SceneSpec().calibration_clip, enabled=True))
    true = true_camera(spec)
    grid = ray_grid(true, spec.imaging.clip_supersample, seed=1)
    board_file = resolve_board(spec.calibration_clip.board, scene_dir)
    clip = out / "charuco.mp4"
    render_calibration_clip(spec, true, grid, background(grid, spec.floor), load_board(board_file), clip)
    subprocess.run([sys.executable, "-m", "station.cli", "calibrate-camera", str(clip), "--board", str(board_file),
                    "--out", str(camera)], check=True, stdout=subprocess.DEVNULL)
    return camera


def run(minutes: float = 5.0) -> None:
    spec = analysis.scenes()["1080p-3"]
    hd = analysis.rendered("1080p-3", spec)
    video = looped(hd / "session.mp4", analysis.CACHE / f"1080p-3-{minutes:g}min.mp4", minutes)
    config = without_encoders(hd / "station.toml", analysis.CACHE / "1080p-3-live.toml")
    camera = own_lens(spec, hd)
    print(f"\n== live headroom: {video.name} ({minutes:g} min of 1080p 30 fps) at real time, a Chromium page "
          f"watching, a WebSocket and a UDP subscriber, on {os.cpu_count()} cores; the station's own lens "
          f"({camera}: its board views refine the lens at the start and after every run)")
    web = free_port()
    subs = Subscribers(web)
    with tempfile.TemporaryDirectory() as tmp, Browser() as browser:
        cmd = [sys.executable, "-m", "station.cli", "live", "--source", str(video), "--realtime", "--config",
               str(config), "--camera", str(camera), "--db", str(Path(tmp) / "live.db"), "--no-record",
               "--serve", "--port", str(web), "--udp", str(subs.udp_port)]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp)
        base = f"http://127.0.0.1:{web}/"
        deadline = time.monotonic() + 60
        while not subs.ws and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        tab = browser.open(base)
        tab.wait_loaded(base)
        out, _ = proc.communicate(timeout=minutes * 60 * 2 + 120)
        wall = time.perf_counter() - t0
        drawn = 0
        with contextlib.suppress(Exception):
            drawn = int(tab.evaluate("drawn.frames"))
    subs.stop()
    if proc.returncode != 0:
        raise SystemExit(f"station live exited with {proc.returncode}:\n{out[-3000:]}")
    m = re.search(r"(\d+) frames received, (\d+) dropped by a busy analysis", out)
    runs = re.findall(r"run \d+ ended at", out)
    received, dropped = (int(m.group(1)), int(m.group(2))) if m else (-1, -1)
    refined = re.search(r"  lens: .*", out)
    print(f"  {received} frames received in {wall:.0f} s, {dropped} dropped by a busy analysis (target 0); "
          f"{len(runs)} runs reported live; the page drew {drawn} frames")
    if refined:
        print(f"  {refined.group(0)}")
    _latency("WebSocket", subs.ws)
    _latency("UDP", subs.dgrams)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=5.0)
    run(parser.parse_args().minutes)


if __name__ == "__main__":
    main()
