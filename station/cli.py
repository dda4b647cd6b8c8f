"""The ``station`` command line: argument parsing and printing, nothing else.

Every command returns an exit code; bad input or config prints one ``ERROR:`` line naming
the file and the problem and exits with 2, without a traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from station import __version__
from station.errors import InputFileError, StationError

log = logging.getLogger("station")
EXIT_BAD_INPUT = 2


def find_config(start: Path, explicit: Path | None) -> Path:
    """``--config`` if given, else ``station.toml`` in ``start`` or a folder above it."""
    if explicit is not None:
        return explicit
    here = start if start.is_dir() else start.parent
    for folder in (here.resolve(), *here.resolve().parents):
        candidate = folder / "station.toml"
        if candidate.is_file():
            return candidate
    raise InputFileError(start, "no station.toml here or in a folder above; give one with --config")


def _print_json(data: Any) -> None:
    print(json.dumps(data, indent=2))


# --- commands ---------------------------------------------------------------------------------

def cmd_synth(args: argparse.Namespace) -> int:
    from station.synth.render import render_scene
    from station.synth.scene import SceneSpec, load_scene

    spec = load_scene(args.scene) if args.scene is not None else SceneSpec()
    if args.apply is not None:
        import dataclasses

        from station.config import load_applied_calibration

        spec = dataclasses.replace(spec, applied_calibration=load_applied_calibration(args.apply))
    bar = _progress("rendering", args.quiet)
    result = render_scene(spec, args.out, scene_dir=args.scene.parent if args.scene else None,
                          progress=bar)
    _close(bar)
    print(f"wrote {result.frames} frames to {result.video}")
    if result.calibration_clip:
        print(f"wrote calibration clip {result.calibration_clip}")
    print(f"truth in {args.out / 'truth'}; the lab's config in {args.out / 'station.toml'}")
    return 0


def cmd_targets(args: argparse.Namespace) -> int:
    from station.sheets import render_sheets

    written = render_sheets(args.defs, args.out)
    for p in written:
        print(p)
    return 0


def cmd_calibrate_camera(args: argparse.Namespace) -> int:
    from station.pipeline import calibrate_camera
    from station.targets import load_board

    board = load_board(args.board)
    cal = calibrate_camera(args.source, board, args.out, max_views=args.max_views,
                           min_views=args.min_views, min_coverage=args.min_coverage)
    k = cal.intrinsics
    if args.json:
        _print_json({"width_px": k.width_px, "height_px": k.height_px, "fx": k.fx, "fy": k.fy,
                     "cx": k.cx, "cy": k.cy, "dist": list(k.dist), **cal.report()})
        return 0
    print(f"lens calibrated from {len(cal.views)} of {cal.candidates} views showing the board")
    print(f"  fx {k.fx:.2f}  fy {k.fy:.2f}  cx {k.cx:.2f}  cy {k.cy:.2f} px  ({k.width_px}x{k.height_px})")
    print("  k1 {:+.5f}  k2 {:+.5f}  p1 {:+.6f}  p2 {:+.6f}  k3 {:+.5f}".format(*k.dist))
    worst = max(cal.views, key=lambda v: v.rms_px)
    print(f"  reprojection RMS {cal.rms_px:.3f} px (worst view {worst.source}: {worst.rms_px:.3f} px); "
          f"corners cover {cal.coverage:.0%} of the image")
    if cal.dropped:
        print(f"  dropped views: {', '.join(cal.dropped)}")
    if args.out:
        print(f"wrote {args.out}")
    return 0


def cmd_survey(args: argparse.Namespace) -> int:
    from station.config import load_config
    from station.io.camerafile import load_camera
    from station.pipeline import survey

    cfg = load_config(find_config(args.source, args.config))
    intrinsics = load_camera(args.camera)[0] if args.camera else None
    result = survey(cfg, args.source, intrinsics=intrinsics, frames=args.frames, out=args.out)
    if args.json:
        _print_json(result.report())
        return 0
    print_survey(result)
    if args.out:
        print(f"wrote {args.out}")
    return 0


def print_survey(result: Any) -> None:
    c = result.camera.pose.center_mm
    print(f"camera pose solved from {sum(m.used for m in result.markers)} floor markers over "
          f"{result.frames} frames: centre ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm, "
          f"{result.camera.mm_per_px(0.0):.3f} mm/px on the floor")
    print(f"  residual RMS {result.rms_mm:.3f} mm, {result.rms_px:.3f} px")
    print("  marker  frames  residual_mm  residual_px")
    for m in result.markers:
        note = "" if m.used else "   <- disagrees with the others: left out, check its position"
        print(f"  {m.id:6d}  {m.frames:6d}  {m.residual_mm:11.3f}  {m.residual_px:11.3f}{note}")
    if result.missing:
        print(f"  not seen: {', '.join(map(str, result.missing))}")


def cmd_analyze(args: argparse.Namespace) -> int:
    import pandas as pd

    from station import __version__
    from station.analyze import analyze_video, find_videos, set_name_for
    from station.config import load_config, snapshot
    from station.io.camerafile import load_camera
    from station.io.runlog import RunLog
    from station.results import flat_run, record, rejected_rows, run_rows, write_tum

    videos = find_videos(args.path)
    # Each video is measured with the station.toml nearest to it (before/ and after/ differ in
    # what the robot ran with); all are read and checked before any video is decoded.
    config_of = {v: find_config(v, args.config) for v in videos}
    configs = {p: load_config(p) for p in sorted(set(config_of.values()))}
    lenses = {p: load_camera(args.camera if args.camera else c.camera_path)[0] for p, c in configs.items()}
    db_path = args.db or (args.path if args.path.is_dir() else args.path.parent) / "station.db"
    runs: list[dict[str, Any]] = []
    rejected: list[dict[str, Any]] = []
    frames = seen = 0
    problems: list[str] = []
    with RunLog(db_path) as runlog:
        config_ids = {p: runlog.add_config(snapshot(c)) for p, c in configs.items()}
        session = runlog.start_session(" ".join(sys.argv[1:]) or "analyze", config_ids[config_of[videos[0]]],
                                       __version__)
        for video in videos:
            cfg, config_id = configs[config_of[video]], config_ids[config_of[video]]
            bar = _progress(video.name, args.json)
            try:
                set_name = args.set or set_name_for(video, args.path, cfg)
                result = analyze_video(video, cfg, lenses[config_of[video]], set_name=set_name, progress=bar)
            except StationError as err:
                if len(videos) == 1:
                    raise
                problems.append(str(err))  # the other videos still count
                continue
            finally:
                _close(bar)
            record(runlog, result, session_id=session, config_id=config_id)
            runs += run_rows(result)
            rejected += rejected_rows(result)
            frames += result.frames
            seen += result.frames_with_marker
            problems += [f"{video}: {note}" for note in result.notes]
            if result.decode_error:
                problems.append(f"{video}: {result.decode_error}; the runs before that are kept")
            if result.frames_with_marker == 0:
                rm = cfg.robot_marker
                problems.append(f"{video}: robot marker {rm.id} ({rm.dictionary}) not seen in any of "
                                f"{result.frames} frames")
            if args.tum:
                write_tum(result, args.tum)
    if args.csv:
        pd.DataFrame([flat_run(r) for r in runs]).to_csv(args.csv, index=False)
    if frames and seen == 0:
        rm = next(iter(configs.values())).robot_marker
        raise StationError(f"robot marker {rm.id} ({rm.dictionary}, {rm.size_mm:g} mm) not seen in any of "
                           f"{frames} frames of {len(videos)} video(s): check [robot_marker] in "
                           f"{', '.join(map(str, configs))}")
    if args.json:
        _print_json({"runs": runs, "rejected": rejected, "frames": frames, "frames_with_marker": seen})
    else:
        print_runs(runs, rejected, frames, seen, db_path)
    for p in problems:
        print(f"WARNING: {p}", file=sys.stderr)
    return 0 if frames else EXIT_BAD_INPUT


def print_runs(runs: list[dict[str, Any]], rejected: list[dict[str, Any]], frames: int, seen: int,
               db_path: Path) -> None:
    print(f"{len(runs)} run(s); marker seen in {seen} of {frames} frames; run log {db_path}")
    if runs:
        print(f"  {'set':8s} {'video':20s} {'#':>2s} {'t_start':>8s} {'t_stop':>8s} {'x_e mm':>8s} "
              f"{'y_e mm':>8s} {'radial':>8s} {'dtheta':>8s} {'chord':>8s} {'sigma':>6s}")
    for r in runs:
        chord = "" if r["chord_deg"] is None else f"{r['chord_deg']:+8.3f}"
        print(f"  {r['set'][:8]:8s} {Path(r['video']).name[:20]:20s} {r['index']:2d} {r['t_start_s']:8.2f} "
              f"{r['t_stop_s']:8.2f} {r['x_e_mm']:+8.2f} {r['y_e_mm']:+8.2f} {r['radial_mm']:8.2f} "
              f"{r['dtheta_deg']:+8.3f} {chord:>8s} {r['sigma_mm']:6.3f}")
    if not runs:
        print("  no run found")
    for j in rejected:
        span = f"{j['t_start_s']:.2f}-{j['t_stop_s']:.2f} s"
        print(f"  not a run: {Path(j['video']).name} {span}: {j['reason']}")
    if runs:
        print("  (angles in degrees; dtheta from the marker's heading, chord = 2 atan2(y_s, x_s))")


def cmd_calibrate(args: argparse.Namespace) -> int:
    from station.io.records import to_plain
    from station.io.tomlio import dump_toml
    from station.sets import applied_calibration, calibrate_set, calibration_json
    from station.summaries import calibration_lines

    result = calibrate_set(args.db, tuple(args.set))
    if args.json:
        _print_json(calibration_json(result))
    else:
        print("\n".join(calibration_lines(result)))
    if args.toml:
        table = {k: v for k, v in to_plain(applied_calibration(result)).items() if v is not None}
        dump_toml({"applied_calibration": table}, args.toml, header=(
            f"The calibration from set {result.set_runs.label!r}, for the robot to run with. Append this\n"
            "table to the after set's station.toml, so that its results say what the robot ran with."))
        if not args.json:
            print(f"wrote {args.toml} (append it to the after set's station.toml)")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from station.sets import compare_sets, comparison_json
    from station.summaries import comparison_lines

    result = compare_sets(args.db, args.before, args.after)
    if args.json:
        _print_json(comparison_json(result))
    else:
        print("\n".join(comparison_lines(result)))
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from station.importer import import_runs, load_import_config
    from station.io.runlog import RunLog

    cfg = load_import_config(find_config(args.csv, args.config))
    set_name = args.set or cfg.set
    if not set_name:
        raise StationError(f"{args.csv}: name the set the runs belong to (--set, or set = in station.toml)")
    db = args.db or args.csv.parent / "station.db"
    with RunLog(db) as log:
        runs = import_runs(log, args.csv, cfg, set_name, " ".join(sys.argv[1:]) or "import")
    kinds = sorted({r.kind.value for r in runs})
    print(f"imported {len(runs)} run(s) ({', '.join(kinds)}) from {args.csv} into set {set_name!r} of {db}")
    for i, r in enumerate(runs):
        print(f"  {i:2d} {r.kind.value:10s} x_e {r.x_e_mm:+8.2f}  y_e {r.y_e_mm:+8.2f}  "
              f"radial {r.radial_mm:7.2f} mm")
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from station.batch import plan, report_json, run_batch

    items, problems, db = plan(args.archive, args.config, find_config, args.db)
    if not items and not problems:
        raise StationError(f"{args.archive}: no videos to re-analyse")
    cache = None if args.no_cache else (args.cache or db.parent / ".station-cache")
    bar = _progress("batch", args.json)
    try:
        report = run_batch(items, db, camera=args.camera, cache_dir=cache, jobs=args.jobs,
                           command=" ".join(sys.argv[1:]) or "batch", progress=bar, problems=problems)
    finally:
        _close(bar)
    if args.json:
        _print_json(report_json(report))
        return 0 if not report.failed else EXIT_BAD_INPUT
    print(f"re-analysed {report.analysed} of {report.items} video(s) into {db} in {report.seconds:.1f} s "
          f"({report.from_cache} from cached detections, {report.resumed_skipped} already done by an "
          f"interrupted batch)")
    moved = [d for d in report.run_deltas if max(abs(d.d_x_e_mm), abs(d.d_y_e_mm)) >= 0.005]
    if report.run_deltas:
        print(f"  against the previous analysis: {len(moved)} of {len(report.run_deltas)} runs changed by "
              "0.005 mm or more")
    for d in moved:
        print(f"    {Path(d.video).name} run {d.index}: x_e {d.d_x_e_mm:+.3f} mm, y_e {d.d_y_e_mm:+.3f} mm")
    for video, old, new in report.run_count_changes:
        print(f"    {Path(video).name}: {old} runs before, {new} now")
    for name, factors in report.factor_deltas.items():
        parts = [f"{k} {'-' if b is None else f'{b:.6f}'} -> {'-' if a is None else f'{a:.6f}'}"
                 for k, (b, a) in factors.items()]
        print(f"  set {name!r}: {', '.join(parts)}")
    for video, error in report.failed:
        print(f"WARNING: {video}: {error}", file=sys.stderr)
    return 0 if not report.failed else EXIT_BAD_INPUT


def cmd_live(args: argparse.Namespace) -> int:
    import math

    from station.config import load_config
    from station.io.camerafile import load_camera
    from station.live import CaptureStats, LiveState, Source, run_live
    from station.measure import RunResult
    from station.results import rejected_rows, run_rows

    source = Source.parse(args.source)
    cfg = load_config(find_config(Path.cwd(), args.config))
    intrinsics, _ = load_camera(args.camera or cfg.camera_path)
    record_dir = None if args.no_record else args.record
    tty = sys.stdout.isatty()

    def say(text: str) -> None:
        print(("\n" if tty else "") + f"  {text}", flush=True)

    def announce(i: int, r: RunResult) -> None:
        say(f"run {i} ended at {r.t_stop_s:.1f} s: x_e {r.x_e_mm:+.2f} mm, y_e {r.y_e_mm:+.2f} mm, radial "
            f"{r.radial_mm:.2f} mm, heading change {math.degrees(r.dtheta_rad):+.3f} deg")

    def status(s: LiveState, stats: CaptureStats) -> None:
        print(f"\r  t {s.t_s:7.1f} s | marker {'seen' if s.seen else 'LOST'} | "
              f"{'moving' if s.moving else 'at rest'} | runs {len(s.runs)} | dropped {stats.dropped}   ",
              end="", flush=True)

    print(f"live from {source.url} ({source.kind.value}); recording to {record_dir or 'nowhere'}; "
          f"run log {args.db}; Ctrl-C ends the session", flush=True)
    if cfg.encoders is not None:
        print("  (encoder logs are not read live: station analyze the recording with its log beside it)")
    out = run_live(source, cfg, intrinsics, db=args.db, set_name=args.set or cfg.set or "live",
                   record_dir=record_dir, realtime=args.realtime, reconnects=args.reconnects,
                   command=" ".join(sys.argv[1:]) or "live", on_run=announce, on_message=say,
                   on_status=status if tty else None)
    stats, final = out.stats, out.analysis
    print(("\n" if tty else "") + f"{'interrupted' if out.interrupted else 'ended'}: {stats.frames} frames "
          f"received, {stats.dropped} dropped by a busy analysis, {stats.reconnects} reconnect(s)")
    for p in stats.segments:
        print(f"  recording: {p}")
    if final is not None:
        print_runs(run_rows(final), rejected_rows(final), final.frames, final.frames_with_marker, args.db)
    if stats.error and final is None:
        raise StationError(stats.error)
    if stats.error:
        print(f"WARNING: {stats.error}; the runs measured before are kept", file=sys.stderr)
    return 0 if final is not None or out.interrupted else EXIT_BAD_INPUT


def cmd_report(args: argparse.Namespace) -> int:
    from station.report import write_report

    page = write_report(args.db, args.before, args.after, args.out)
    print(f"wrote {page} (figures and CSV tables beside it)")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from station.demo import run_demo

    return run_demo(args.folder, args.out)


# --- plumbing ---------------------------------------------------------------------------------

def _progress(label: str, quiet: bool) -> Callable[[int, int], None] | None:
    if quiet or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    bar = tqdm(desc=label, unit="frame", leave=False)

    def update(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    update.bar = bar  # type: ignore[attr-defined]
    return update


def _close(progress: Callable[[int, int], None] | None) -> None:
    if progress is not None:
        progress.bar.close()  # type: ignore[attr-defined]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="station", description=(
        "Vision-based ground truth for odometry calibration: an overhead camera measures a wheeled "
        "robot's test runs to fractions of a millimetre, and the station computes its corrective "
        "factors (the seed paper's F_lat, F_lon, and UMBmark)."))
    p.add_argument("--version", action="version", version=f"station {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="log what the station decides")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("synth", help="render a scene with exact ground truth (videos, truth, station.toml)")
    s.add_argument("scene", type=Path, nargs="?", help="scene file (TOML); default: the default lab scene")
    s.add_argument("out", type=Path, help="output folder")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--apply", type=Path, help="an after set: the robot runs with the [applied_calibration] "
                   "in this file (station calibrate --toml writes it)")
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser("targets", help="printable PDF/PNG sheets of the markers and boards, at true scale")
    s.add_argument("--out", type=Path, required=True, help="output folder")
    s.add_argument("--defs", type=Path, default=None,
                   help="a target file or a folder of them (default: calibration_targets/)")
    s.set_defaults(func=cmd_targets)

    s = sub.add_parser("calibrate-camera", help="calibrate the lens from a ChArUco video or image folder")
    s.add_argument("source", type=Path, help="video file, or folder of images")
    s.add_argument("--board", type=Path, required=True, help="ChArUco board definition (TOML)")
    s.add_argument("--out", type=Path, help="camera file to write (TOML)")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.add_argument("--max-views", type=int, default=150, help="views to calibrate from (default 150)")
    s.add_argument("--min-views", type=int, default=4, help="refuse with fewer views (default 4)")
    s.add_argument("--min-coverage", type=float, default=0.25,
                   help="refuse when corners cover less of the image, 0..1 (default 0.25)")
    s.set_defaults(func=cmd_calibrate_camera)

    s = sub.add_parser("survey", help="solve the camera's floor pose from the surveyed floor markers")
    s.add_argument("source", type=Path, help="video or image of the floor markers")
    s.add_argument("--config", type=Path, help="station.toml (default: found beside SOURCE or above)")
    s.add_argument("--camera", type=Path, help="camera file (default: the config's camera_file)")
    s.add_argument("--frames", type=int, default=30, help="frames to use from a video (default 30)")
    s.add_argument("--out", type=Path, help="survey file to write (TOML)")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.set_defaults(func=cmd_survey)

    s = sub.add_parser("analyze", help="track the robot marker and measure every run in videos")
    s.add_argument("path", type=Path, help="a video, or a folder of them (searched recursively)")
    s.add_argument("--config", type=Path, help="station.toml (default: found in PATH or above)")
    s.add_argument("--camera", type=Path, help="camera file (default: the config's camera_file)")
    s.add_argument("--set", help="the set these videos belong to (default: config, or folder name)")
    s.add_argument("--db", type=Path, help="run log (default: station.db beside PATH)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    s.add_argument("--csv", type=Path, help="write the runs table as CSV")
    s.add_argument("--tum", type=Path, help="write each video's track in the TUM format into this folder")
    s.set_defaults(func=cmd_analyze)

    s = sub.add_parser("calibrate", help="odometry factors of a set: the seed paper's (straight runs) or "
                       "UMBmark (CW and CCW squares)")
    s.add_argument("set", nargs="+", help="the set's name in the run log (e.g. before); several are pooled "
                   "(e.g. the CW and CCW squares)")
    s.add_argument("--db", type=Path, default=Path("station.db"), help="run log (default station.db)")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.add_argument("--toml", type=Path, help="write the [applied_calibration] table for the after set")
    s.set_defaults(func=cmd_calibrate)

    s = sub.add_parser("compare", help="before against after: improvement index (eq. 7) and its tests")
    s.add_argument("before", help="the before set's name")
    s.add_argument("after", help="the after set's name")
    s.add_argument("--db", type=Path, default=Path("station.db"), help="run log (default station.db)")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.set_defaults(func=cmd_compare)

    s = sub.add_parser("import", help="runs measured by another instrument (CSV of true start and stop "
                       "poses), into a set")
    s.add_argument("csv", type=Path, help="one row per run (columns: see station/importer.py or the README)")
    s.add_argument("--set", help="the set's name (default: set = in station.toml)")
    s.add_argument("--config", type=Path,
                   help="station.toml with [robot] (default: found beside CSV or above)")
    s.add_argument("--db", type=Path, help="run log (default: station.db beside CSV)")
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("live", help="measure runs live: a camera, a network stream, or a file in real time")
    s.add_argument("--source", required=True,
                   help="camera index or device, stream URL (rtsp/udp/tcp/http), or a video file")
    s.add_argument("--realtime", action="store_true",
                   help="play a file at its own frame rate (rehearsal, tests)")
    s.add_argument("--record", type=Path, default=Path("recordings"),
                   help="folder for the raw recording (default recordings/)")
    s.add_argument("--no-record", action="store_true", help="do not record the stream")
    s.add_argument("--config", type=Path, help="station.toml (default: in this folder or above)")
    s.add_argument("--camera", type=Path, help="camera file (default: the config's camera_file)")
    s.add_argument("--set", help="the set these runs belong to (default: the config's, else 'live')")
    s.add_argument("--db", type=Path, default=Path("station.db"), help="run log (default station.db)")
    s.add_argument("--reconnects", type=int, default=3,
                   help="times to reopen a stream that drops (default 3)")
    s.set_defaults(func=cmd_live)

    s = sub.add_parser("batch", help="re-analyse archived sessions (a folder or a run log) with the current "
                       "or a new config, in parallel, resumably")
    s.add_argument("archive", type=Path, help="a folder of sessions, or a run log (.db) whose videos to redo")
    s.add_argument("--config", type=Path, help="station.toml for every video (default: each video's own)")
    s.add_argument("--camera", type=Path, help="camera file for every video (e.g. a better lens calibration)")
    s.add_argument("--db", type=Path, help="run log to write (default: the archive's)")
    s.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2)), help="worker processes")
    s.add_argument("--cache", type=Path,
                   help="detection cache folder (default: .station-cache beside the log)")
    s.add_argument("--no-cache", action="store_true", help="decode every video again")
    s.add_argument("--json", action="store_true", help="print the result as JSON")
    s.set_defaults(func=cmd_batch)

    s = sub.add_parser("report", help="HTML page, PNG figures and CSV tables of a set or a before/after pair")
    s.add_argument("before", help="the (before) set")
    s.add_argument("after", nargs="?", help="the after set, to compare against")
    s.add_argument("--db", type=Path, default=Path("station.db"), help="run log (default station.db)")
    s.add_argument("--out", type=Path, required=True, help="folder to write the report into")
    s.set_defaults(func=cmd_report)

    s = sub.add_parser("demo", help="the main job on the bundled sample videos")
    s.add_argument("folder", type=Path, nargs="?", default=Path("sample_videos"))
    s.add_argument("--out", type=Path, default=Path("out/demo"), help="where results go (default out/demo)")
    s.set_defaults(func=cmd_demo)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s: %(message)s")
    try:
        code: int = args.func(args)
    except StationError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    raise SystemExit(main())
