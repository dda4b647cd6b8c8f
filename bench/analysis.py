"""Benchmarks of `station analyze`: accuracy against truth and throughput against decoding.

Scenes are rendered on first use into out/bench/ (a few minutes) and reused afterwards.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from station.app.analyze import analyze_video, track_video
from station.app.survey import survey
from station.core.camera import Intrinsics
from station.io.config import load_config
from station.io.video import VideoReader
from station.synth.render import load_rendered, render_scene
from station.synth.scene import CameraSpec, ImagingSpec, ProtocolSpec, RobotSpec, SceneSpec

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "out" / "bench"


def scenes() -> dict[str, SceneSpec]:
    base = SceneSpec(name="bench")
    no_clip = replace(base.calibration_clip, enabled=False)
    slow = replace(base, name="slow", calibration_clip=no_clip,
                   imaging=replace(ImagingSpec(), fps=10.0, exposure_s=0.03),
                   robot=replace(RobotSpec(), speed_mm_s=2.0, accel_mm_s2=5.0),
                   protocol=replace(ProtocolSpec(), runs=2, length_mm=150.0, rest_before_s=3.0, rest_after_s=3.0))
    fast = replace(base, name="fast", calibration_clip=no_clip,
                   imaging=replace(ImagingSpec(), exposure_s=1 / 60, blur_subframes=5),
                   robot=replace(RobotSpec(), speed_mm_s=500.0, accel_mm_s2=1000.0),
                   protocol=replace(ProtocolSpec(), runs=3))
    k = CameraSpec()
    hd = replace(base, name="1080p", calibration_clip=no_clip,
                 camera=replace(k, width_px=1920, height_px=1080, fx=k.fx * 1.5, fy=k.fy * 1.5,
                                cx=(k.cx + 0.5) * 1.5 - 0.5, cy=(k.cy + 0.5) * 1.5 - 0.5),
                 imaging=replace(ImagingSpec(), crf=20), protocol=replace(ProtocolSpec(), runs=3))
    # Three runs (about 50 s): long enough that a process's fixed costs (start, survey, lens
    # refinement, storing) weigh on its throughput as they would in a lab's session, not more.
    return {"slow": slow, "fast": fast, "1080p-3": hd}


def rendered(name: str, spec: SceneSpec) -> Path:
    out = CACHE / name
    if not (out / "complete").exists():
        print(f"  rendering the {name} scene into {out} (once) ...", flush=True)
        render_scene(spec, out)
        (out / "complete").touch()
    return out


def accuracy(scene_dir: Path, intrinsics: Intrinsics | None, label: str) -> None:
    sc = load_rendered(scene_dir)
    cfg = load_config(scene_dir / "station.toml")
    k = intrinsics or sc.camera.intrinsics
    if (k.width_px, k.height_px) != (sc.camera.intrinsics.width_px, sc.camera.intrinsics.height_px):
        k = k.scaled(sc.camera.intrinsics.width_px, sc.camera.intrinsics.height_px)
    t0 = time.perf_counter()
    a = analyze_video(sc.video, cfg, k, set_name=scene_dir.name)
    dt = time.perf_counter() - t0
    truth = json.loads((scene_dir / "truth" / "truth.json").read_text())["runs"]
    pos, dth, chord = [], [], []
    matched = 0
    for t in truth:
        near = [r for r in a.runs if abs(r.t_start_s - t["t_start_s"]) < 2.0 + 0.2 * (t["t_stop_s"] - t["t_start_s"])]
        if not near:
            continue
        r = near[0]
        matched += 1
        for end in ("start", "stop"):
            g, w = getattr(r, end), t[end]
            pos.append(np.hypot(g.x_mm - w["x_mm"], g.y_mm - w["y_mm"]))
        true_dth = np.degrees(t["stop"]["heading_rad"] - t["start"]["heading_rad"])
        dth.append(abs(np.degrees(r.dtheta_rad) - true_dth))
        chord.append(abs(np.degrees(r.chord_rad) - true_dth))
    extra = len(a.runs) - matched
    print(f"  {scene_dir.name:14s} {label:10s} runs {matched}/{len(truth)}, extra {extra}, rejected "
          f"{len(a.rejected)}; start/stop RMS {np.sqrt(np.mean(np.square(pos))):.3f} mm (max {max(pos):.3f}); "
          f"heading change max err {max(dth):.3f} deg (chord {max(chord):.3f}); {a.frames / dt:.0f} fps")


def throughput(scene_dir: Path, repeats: int = 5) -> None:
    sc = load_rendered(scene_dir)
    cfg = load_config(scene_dir / "station.toml")
    k = sc.camera.intrinsics
    s = survey(cfg, sc.video, intrinsics=k)
    dec, ana = [], []
    for _ in range(repeats):  # interleaved: the machine is shared and noisy
        t0 = time.perf_counter()
        with VideoReader(sc.video) as r:
            n = sum(1 for _ in r)
        dec.append(n / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        obs, _, _ = track_video(sc.video, cfg, k, s)
        ana.append(len(obs) / (time.perf_counter() - t0))
    d, a = np.array(dec), np.array(ana)
    print(f"  {k.width_px}x{k.height_px} {sc.video.name}: decode-only {np.median(d):.0f} fps, analyze "
          f"{np.median(a):.0f} fps, ratio median {np.median(a / d):.2f} (runs: "
          f"{', '.join(f'{x:.2f}' for x in a / d)}; target 0.8)")


def run(sample_dir: Path, calibrated: Intrinsics | None) -> None:
    print("\n== analyze: runs against truth (positions of start and stop, heading change)")
    specs = scenes()
    dirs = [sample_dir] + [rendered(n, specs[n]) for n in ("slow", "fast")]
    for d in dirs:
        accuracy(d, None, "true lens")
        if calibrated is not None:
            accuracy(d, calibrated, "calibrated")
    print("\n== the tracking loop's throughput, side by side with decode-only on the same file, in one process")
    throughput(sample_dir)
    throughput(rendered("1080p-3", specs["1080p-3"]))
