"""Whole-process throughput and memory of `station analyze`, against decoding alone.

    .venv/bin/python bench/throughput.py [--pairs N] [--long-minutes M]   (part of make bench)

Each pair runs two processes one after the other on the same file: bench/decode_only.py
(PyAV, the decoder's threads on, the Y plane only) and `station analyze` (with a fresh run
log). The ratio of their wall times is taken per pair and the median printed with every pair's
value, since this machine is shared and noisy. Fixed costs (start-up, survey, the lens
refinement, storing) are part of a whole process; sessions of several lengths show how they
weigh. The long session (30 minutes of 1080p by default) is made by repeating a rendered one
(its packets copied, timestamps shifted: nothing is decoded or encoded again) and analysed
once, for its peak memory, its time against decoding alone, and its runs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import analysis

from station.io.tomlio import dump_toml

DECODE = [str(ROOT / "bench" / "decode_only.py")]
STAGES = ("reader", "read-ahead", "look", "track")


@dataclass(frozen=True)
class Process:
    wall_s: float
    cpu_s: float        # user and system, every thread
    peak_mb: float
    stdout: str


def process(cmd: list[str]) -> Process:
    """Run ``cmd`` (``station ...`` or a script) to its end in a process of its own, through
    bench/peak.py: its wall time, its CPU time and its own peak resident memory."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as out, tempfile.TemporaryDirectory() as tmp:
        peak = Path(tmp) / "peak_kb"
        child = subprocess.Popen([sys.executable, str(ROOT / "bench" / "peak.py"), str(peak), *cmd],
                                 stdout=out, stderr=subprocess.DEVNULL)
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - t0
        child.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        text = out.read().decode(errors="replace")
        peak_mb = int(peak.read_text()) / 1024.0 if peak.exists() else float("nan")
    if child.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited with {child.returncode}:\n{text[-2000:]}")
    return Process(wall, usage.ru_utime + usage.ru_stime, peak_mb, text)


def analyze_cmd(video: Path, config: Path, camera: Path, db: Path) -> list[str]:
    return ["station", "analyze", str(video), "--config", str(config), "--camera", str(camera),
            "--db", str(db), "--json"]


def looped(video: Path, out: Path, minutes: float) -> Path:
    """``video`` repeated until it lasts ``minutes``: packets copied with shifted timestamps."""
    if out.exists():
        return out
    tmp = out.with_suffix(".part.mp4")
    with av.open(str(video)) as src, av.open(str(tmp), "w") as dst:
        ins = src.streams.video[0]
        outs = dst.add_stream_from_template(ins)
        packets = [p for p in src.demux(ins) if p.dts is not None]
        last = max(int(p.pts) for p in packets if p.pts is not None)
        step = int(packets[1].pts - packets[0].pts) if len(packets) > 1 else 1
        span = last - min(int(p.pts) for p in packets if p.pts is not None) + abs(step)
        seconds = float(span * ins.time_base)
        for i in range(max(1, round(minutes * 60.0 / seconds))):
            for p in packets:
                q = av.Packet(bytes(p))
                q.pts, q.dts = p.pts + i * span, p.dts + i * span
                q.time_base, q.stream, q.is_keyframe = p.time_base, outs, p.is_keyframe
                dst.mux(q)
    tmp.rename(out)
    return out


def without_encoders(config: Path, out: Path) -> Path:
    """``config`` without its [encoders] table, for a repeated video that has no wheel log."""
    table = tomllib.loads(config.read_text())
    table.pop("encoders", None)
    dump_toml(table, out)
    return out


def pairs(label: str, video: Path, config: Path, camera: Path, n: int) -> None:
    ratios, dec, ana, peaks, cpu = [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(n):
            d = process([*DECODE, str(video)])
            db = Path(tmp) / f"{i}.db"
            a = process(analyze_cmd(video, config, camera, db))
            ratios.append(d.wall_s / a.wall_s)
            dec.append(d.wall_s)
            ana.append(a.wall_s)
            peaks.append(a.peak_mb)
            cpu.append((d.cpu_s, a.cpu_s))
    frames = int(d.stdout.split()[-1])
    d_cpu, a_cpu = np.median(np.array(cpu), axis=0)
    print(f"  {label:34s} {frames:6d} frames: decode-only {np.median(dec):6.2f} s, analyze {np.median(ana):6.2f} s; "
          f"speed ratio median {np.median(ratios):.2f} (pairs: {', '.join(f'{r:.2f}' for r in ratios)}; "
          f"target 0.9); analyze peak {max(peaks):.0f} MB")
    # On a machine whose cores decoding alone keeps busy, the CPU the analysis adds is what slows it:
    # even with every core busy all the time, analyze could not be faster than its CPU over the cores.
    cores = os.cpu_count() or 1
    ceiling = np.median(dec) / max(np.median(dec), a_cpu / cores)
    print(f"  {'':34s} CPU: decode-only {d_cpu:.1f} s ({d_cpu / np.median(dec):.1f} cores busy), analyze "
          f"{a_cpu:.1f} s: {(a_cpu - d_cpu) / frames * 1e3:.2f} ms a frame beyond decoding, on "
          f"{cores} cores; with every core busy from start to end the ratio would be {ceiling:.2f}")


def stages(label: str, video: Path, config: Path, camera: Path, n: int) -> None:
    """What each stage of the pipeline (bench/stages.py) adds to decoding alone: per round, a
    decode-only process and one process per stage, in an order rotated from round to round so
    that a machine slowing down does not load one stage."""
    steps = [*STAGES, "analyze"]
    walls: dict[str, list[float]] = {s: [] for s in ["decode-only", *steps]}
    ratios: dict[str, list[float]] = {s: [] for s in steps}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(n):
            d = process([*DECODE, str(video)]).wall_s
            walls["decode-only"].append(d)
            for step in steps[i % len(steps):] + steps[: i % len(steps)]:
                cmd = (analyze_cmd(video, config, camera, Path(tmp) / f"{i}.db") if step == "analyze" else
                       [str(ROOT / "bench" / "stages.py"), step, str(video), str(config), str(camera)])
                w = process(cmd).wall_s
                walls[step].append(w)
                ratios[step].append(d / w)
    print(f"  {label}: decode-only {np.median(walls['decode-only']):.2f} s; each stage's ratio to it (median of {n})")
    for step in steps:
        print(f"    {step:12s} {np.median(walls[step]):6.2f} s  ratio {np.median(ratios[step]):.2f} "
              f"({', '.join(f'{r:.2f}' for r in ratios[step])})")


def pipeline(sample_dir: Path, five: Path, five_config: Path, n_rounds: int) -> None:
    print("\n== where a whole process loses its speed: the pipeline's stages, each a process of its own")
    camera = sample_dir.parent / "camera.toml"
    stages("720p sample", sample_dir / "session.mp4", sample_dir / "station.toml", camera, n_rounds)
    stages("720p sample repeated to 5 min", five, five_config, camera, max(3, n_rounds // 2))


def long_session(video: Path, config: Path, camera: Path, minutes: float) -> None:
    long = looped(video, analysis.CACHE / f"{video.parent.name}-{minutes:g}min.mp4", minutes)
    with av.open(str(long)) as c:
        s = c.streams.video[0]
        size = f"{s.codec_context.width}x{s.codec_context.height}"
        length_s = float(c.duration or 0) / 1e6
    with tempfile.TemporaryDirectory() as tmp:
        d = process([*DECODE, str(long)])
        a = process(analyze_cmd(long, config, camera, Path(tmp) / "long.db"))
    runs = len(json.loads(a.stdout)["runs"])
    print(f"  {size} session of {length_s / 60:.1f} min ({int(d.stdout.split()[-1])} frames, {video.name} "
          f"repeated): analyze {a.wall_s:.0f} s against decode-only {d.wall_s:.0f} s (ratio {d.wall_s / a.wall_s:.2f}); "
          f"peak memory {a.peak_mb:.0f} MB (target < 300; decode-only {d.peak_mb:.0f} MB); {runs} runs")


def run(sample_dir: Path, *, n_pairs: int = 5, long_minutes: float = 30.0, stages_only: bool = False) -> None:
    sample_camera = sample_dir.parent / "camera.toml"
    sample = sample_dir / "session.mp4"
    five = looped(sample, analysis.CACHE / "sample-5min.mp4", 5.0)
    five_config = without_encoders(sample_dir / "station.toml", analysis.CACHE / "sample-5min.toml")
    if stages_only:
        pipeline(sample_dir, five, five_config, n_pairs)
        return
    print("\n== whole-process analyze against decode-only, alternating pairs (wall time ratio)")
    specs = analysis.scenes()
    hd = analysis.rendered("1080p-3", specs["1080p-3"])
    hd_camera = hd / "truth" / "camera_true.toml"
    pairs(f"720p sample, own lens ({sample_camera.name})", sample, sample_dir / "station.toml", sample_camera,
          n_pairs)
    pairs("720p sample repeated to 5 min", five, five_config, sample_camera, max(3, n_pairs // 2))
    pairs("1080p, 3 runs, true lens", hd / "session.mp4", hd / "station.toml", hd_camera, n_pairs)
    hd3 = looped(hd / "session.mp4", analysis.CACHE / "1080p-3-3min.mp4", 3.0)
    hd3_config = without_encoders(hd / "station.toml", analysis.CACHE / "1080p-3-3min.toml")
    pairs("1080p repeated to 3 min", hd3, hd3_config, hd_camera, max(3, n_pairs // 2))
    pipeline(sample_dir, five, five_config, n_pairs)
    print(f"\n== a long session: memory and time left ({long_minutes:g} minutes of 1080p)")
    long_config = without_encoders(hd / "station.toml", analysis.CACHE / "1080p-3-long.toml")
    long_session(hd / "session.mp4", long_config, hd_camera, long_minutes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--long-minutes", type=float, default=30.0)
    parser.add_argument("--stages-only", action="store_true", help="only the pipeline's stages")
    parser.add_argument("sample", nargs="?", type=Path, default=ROOT / "sample_videos" / "before")
    args = parser.parse_args()
    run(args.sample, n_pairs=args.pairs, long_minutes=args.long_minutes, stages_only=args.stages_only)


if __name__ == "__main__":
    main()
