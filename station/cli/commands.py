"""One function per command: parse nothing, decide nothing, call the use case and print.

Every command returns an exit code; a :class:`StationError` is printed by :func:`station.cli.main`
as one ``ERROR:`` line.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from station.errors import StationError

EXIT_BAD_INPUT = 2


def _print_json(data: Any) -> None:
    print(json.dumps(data, indent=2))


def _print(lines: list[str]) -> None:
    print("\n".join(lines))


def _command(args: argparse.Namespace) -> str:
    """What the run log records as the session's command: the arguments ``main`` was given."""
    return " ".join(args.argv) or args.command


class _Bar:
    """A tqdm bar behind the :class:`station.app.analyze.Progress` protocol."""

    def __init__(self, label: str, unit: str) -> None:
        from tqdm import tqdm

        self._bar = tqdm(desc=label, unit=unit, leave=False)

    def __call__(self, done: int, total: int) -> None:
        self._bar.total = total
        self._bar.n = done
        self._bar.refresh()

    def close(self) -> None:
        self._bar.close()


def _progress(label: str, quiet: bool, unit: str = "frame") -> _Bar | None:
    if quiet or not sys.stderr.isatty():
        return None
    return _Bar(label, unit)


def cmd_synth(args: argparse.Namespace) -> int:
    import dataclasses

    from station.io.config import load_applied_calibration
    from station.synth.render import render_scene
    from station.synth.scene import SceneSpec, load_scene

    spec = load_scene(args.scene) if args.scene is not None else SceneSpec()
    if args.apply is not None:
        spec = dataclasses.replace(spec, applied_calibration=load_applied_calibration(args.apply))
    bar = _progress("rendering", args.quiet)
    try:
        result = render_scene(spec, args.out, scene_dir=args.scene.parent if args.scene else None,
                              progress=bar)
    finally:
        if bar is not None:
            bar.close()
    print(f"wrote {result.frames} frames to {result.video}")
    if result.calibration_clip:
        print(f"wrote calibration clip {result.calibration_clip}")
    print(f"truth in {args.out / 'truth'}; the lab's config in {args.out / 'station.toml'}")
    return 0


def cmd_targets(args: argparse.Namespace) -> int:
    from station.present.sheets import render_sheets

    bar = _progress("targets", False, unit="target")
    try:
        written = render_sheets(args.defs, args.out, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    for p in written:
        print(p)
    return 0


@contextlib.contextmanager
def _served(args: argparse.Namespace, cfg: Any, title: str, feed: Any = None) -> Iterator[Any]:
    """With ``--serve``: a live view, served for the length of the block (with ``feed``, a
    :class:`station.io.posestream.PoseFeed`, its WebSocket of poses too); else None."""
    if not getattr(args, "serve", False):
        yield None
        return
    from station.present.liveview import LiveView
    from station.present.web import FINAL_VIEW_S, access_for, serve_live

    view = LiveView(cfg, title=title)
    server = serve_live(view, access_for(args.host, args.port, args.token), feed)
    print(f"live view: {server.url}" + ("  (open to the network: the token is in the address)"
                                       if server.access.open_to_network else ""), flush=True)
    if feed is not None:
        print(f"  poses: {server.address('ws', '/poses')}, a JSON message a frame", flush=True)
    try:
        yield view
    finally:
        view.finished = True
        server.stop(linger_s=FINAL_VIEW_S)


def _targets(*files: Path | None, folders: tuple[Path | None, ...] = ()) -> None:
    """Check where the results will go before the work starts (an analysis of an hour's video
    must not end in "no such folder")."""
    from station.io.atomic import check_target, output_folder

    for f in files:
        if f is not None:
            check_target(f)
    for d in folders:
        if d is not None:
            output_folder(d)


def cmd_calibrate_camera(args: argparse.Namespace) -> int:
    from station.app.lens import calibrate_camera, lens_json
    from station.cli.text import lens_lines
    from station.io.targetfile import load_board

    _targets(args.out)
    bar = _progress("reading the board", args.json)
    try:
        cal = calibrate_camera(args.source, load_board(args.board), args.out, max_views=args.max_views,
                               min_views=args.min_views, min_coverage=args.min_coverage, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        _print_json(lens_json(cal))
        return 0
    _print(lens_lines(cal))
    if args.out:
        print(f"wrote {args.out}")
    return 0


def cmd_doctor(args: argparse.Namespace) -> int:
    from station.app.doctor import Level, diagnose
    from station.app.session import plan_folder
    from station.io.surveyfile import read_survey_file

    plan = plan_folder(args.video, config=args.config, camera=args.camera)
    if len(plan.videos) != 1:
        raise StationError(f"{args.video}: station doctor looks at one recording (a video file)")
    (item,) = plan.videos
    saved = read_survey_file(args.survey) if args.survey else None
    bar = _progress("doctor", args.json)
    try:
        d = diagnose(item.video, plan.config_of(item), plan.lens_of(item),
                     lens_source=plan.lens_source_of(item), saved_survey=saved, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        _print_json(d.as_json())
    else:
        mark = {Level.OK: "  ok     ", Level.CHECK: "  CHECK  ", Level.PROBLEM: "  PROBLEM"}
        print(f"{d.video} with {item.config}:")
        for f in d.findings:
            print(f"{mark[f.level]} {f.topic}: {f.text}")
        verdict = {Level.OK: "ready to record a set like this",
                   Level.CHECK: "measurable; read the CHECK lines before recording a whole set",
                   Level.PROBLEM: "not measurable as it is: mend the PROBLEM lines first"}
        print(verdict[d.worst])
    return EXIT_BAD_INPUT if d.worst is Level.PROBLEM else 0


def cmd_survey(args: argparse.Namespace) -> int:
    from station.app.survey import survey_and_lens
    from station.cli.text import session_lens_lines, survey_lines
    from station.io.config import find_config, load_config
    from station.present.lensmap import video_lens_map

    _targets(args.out, args.lens_map)
    cfg = load_config(find_config(args.source, args.config))
    done = survey_and_lens(cfg, args.source, camera_file=args.camera, frames=args.frames, out=args.out)
    m = video_lens_map(done.lens, cfg, []) if args.lens_map or not args.json else None
    written = m.write(args.lens_map, title=args.source.name) if m is not None and args.lens_map else None
    if args.json:
        _print_json(done.as_json())
        return 0
    _print(survey_lines(done.result))
    _print(session_lens_lines(done.lens, "board views and floor markers, before any run"))
    if m is not None:
        print(f"    {m.advice}")
        if written is not None:
            print(f"    map: {written}")
    if args.out:
        print(f"wrote {args.out}")
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from station.app.analyze import analyze_plan
    from station.app.budget import input_budget
    from station.app.exports import (
        analysis_json,
        marker_height_mm,
        output_stems,
        runs_of,
        write_runs_csv,
        write_tracks,
        write_truth_bags,
    )
    from station.app.session import plan_folder
    from station.cli.text import input_lines, measured_lens_lines, runs_lines
    from station.io.surveyfile import read_survey_file
    from station.present.lensmap import video_lens_map

    _targets(args.csv, folders=(args.tum, args.lens_map, args.bag))
    plan = plan_folder(args.path, config=args.config, camera=args.camera, set_name=args.set)
    saved = read_survey_file(args.survey) if args.survey else None
    db_path = args.db or (args.path if args.path.is_dir() else args.path.parent) / "station.db"
    with _served(args, next(iter(plan.configs.values())), str(args.path)) as view:
        result = analyze_plan(plan, db_path, command=_command(args),
                              progress_for=lambda label: _progress(label, args.json), saved_survey=saved,
                              view=view)
    configs = {v.video: plan.config_of(v) for v in plan.videos}
    if args.tum:
        _, tracks = write_tracks(result, args.tum, configs)
        said = sys.stderr if args.json else sys.stdout
        for t in tracks:
            print(f"  {t.video.name} run {t.index}: the robot's nominal odometry strays {t.ape_rms_mm:.2f} "
                  f"mm RMS (at most {t.ape_max_mm:.2f}) from the truth ({t.odometry.name} against "
                  f"{t.truth.name}; evo_ape tum gives the same)", file=said)
    if args.bag:
        for path in write_truth_bags(result.analyses, args.bag, configs):
            print(f"  ground truth: {path}", file=sys.stderr if args.json else sys.stdout)
    if args.csv:
        write_runs_csv(result, args.csv)
    # The maps are for the text's advice and for --lens-map: not drawn for --json alone.
    maps = {a.path: video_lens_map(a.lens, configs[a.path], [e for r in a.runs for e in (r.start, r.stop)])
            for a in result.analyses if a.path in configs and (args.lens_map or not args.json)}
    stems = output_stems(list(maps))
    written = {path: m.write(args.lens_map / f"{stems[path]}.lens_map.png", title=path.name)
               for path, m in maps.items() if m is not None and args.lens_map}
    if args.json:
        _print_json(analysis_json(result, configs))
    else:
        runs, rejected = runs_of(result)
        _print(runs_lines(runs, rejected, result.frames, result.frames_with_marker, db_path))
        for a in result.analyses:
            _print(measured_lens_lines(a.lens, a.runs, marker_height_mm(configs.get(a.path), a.robot),
                                       a.path.name, a.camera_file_runs))
            cfg = configs.get(a.path)
            _print(input_lines(None if cfg is None else input_budget(cfg, a)))
            if a.clock:
                print(f"    clock: {a.clock}")
            m = maps.get(a.path)
            if m is not None:
                print(f"    {m.advice}")
                print(f"    map: {written[a.path]}" if a.path in written else
                      "    (--lens-map DIR draws the expected error over the image)")
    for p in result.problems:
        print(f"WARNING: {p}", file=sys.stderr)
    if result.flagged:    # stored, but not to be used unless asked: the user must know
        print(f"ERROR: measured above the limit, stored flagged (calibrate, compare and report leave these "
              f"runs out; --include-flagged takes them): {'; '.join(result.flagged)}", file=sys.stderr)
    if result.unstored:   # shown above (and in --json), but not in the log: the user must know
        print(f"ERROR: measured but not stored: {'; '.join(result.unstored)}", file=sys.stderr)
    if result.flagged or result.unstored:
        return EXIT_BAD_INPUT
    return 0 if result.frames else EXIT_BAD_INPUT


def _of_robot(set_name: str, robot: str | None) -> str:
    """A set's name for one robot of several (``--robot``): ``<set>-<robot>``, as analyze names it."""
    return set_name if robot is None else f"{set_name}-{robot}"


def cmd_calibrate(args: argparse.Namespace) -> int:
    from station.app.calibrate import (
        calibrate_set,
        require_method,
        write_applied_calibration,
        write_odometry_bag,
        write_odometry_tracks,
    )
    from station.app.setjson import calibration_json
    from station.cli.text import calibration_lines
    from station.core.calibrator import Method

    _targets(args.toml, folders=(args.tum, args.bag))
    result = calibrate_set(args.db, tuple(_of_robot(name, args.robot) for name in args.set),
                           flagged=args.include_flagged)
    chosen = None if args.method is None else Method(args.method)
    require_method(result, chosen)   # before any figure is printed: none of another method passes for it
    if args.json:
        _print_json(calibration_json(result))
    else:
        _print(calibration_lines(result))
    if args.toml:
        write_applied_calibration(result, args.toml, method=chosen)
        if not args.json:
            print(f"wrote {args.toml} (append it to the after set's station.toml)")
    if args.tum:
        said = sys.stderr if args.json else sys.stdout
        for t in write_odometry_tracks(result, args.tum, chosen):
            print(f"  {Path(t.video).name} run {t.index}: the robot's odometry strays {t.nominal_rms_mm:.2f} "
                  f"mm RMS from the truth with the nominal geometry, {t.calibrated_rms_mm:.2f} mm with the "
                  f"calibrated ({t.files['calibrated'].name}; evo_ape tum gives the same)", file=said)
    if args.bag:
        bag = write_odometry_bag(result, args.bag, chosen)
        print(f"wrote {bag} (evo_ape bag2 {bag} /odom_calibrated /ground_truth)",
              file=sys.stderr if args.json else sys.stdout)
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from station.app.comparison import compare_sets
    from station.app.setjson import comparison_json
    from station.cli.text import comparison_lines

    result = compare_sets(args.db, _of_robot(args.before, args.robot), _of_robot(args.after, args.robot),
                          flagged=args.include_flagged)
    if args.json:
        _print_json(comparison_json(result))
    else:
        _print(comparison_lines(result))
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from station.app.importer import import_runs, load_import_config
    from station.io.config import find_config

    config_path = find_config(args.csv, args.config)
    cfg = load_import_config(config_path)
    set_name = args.set or cfg.set
    if not set_name:
        raise StationError(f"{args.csv}: name the set the runs belong to (--set, or set = in station.toml)")
    db = args.db or args.csv.parent / "station.db"
    done = import_runs(db, args.csv, cfg, set_name, _command(args), config_path, move=args.move)
    runs = done.runs
    kinds = sorted({r.kind.value for r in runs})
    print(f"imported {len(runs)} run(s) ({', '.join(kinds)}) from {args.csv} into set {set_name!r} of {db}")
    if done.replaced:
        print(f"replaced: the {done.replaced} run(s) an earlier version of {args.csv} had stored")
    if done.moved_from is not None:
        print(f"moved: {args.csv} was in set {done.moved_from!r}; its runs are now in {set_name!r} only")
    for i, r in enumerate(runs):
        print(f"  {i:2d} {r.kind.value:10s} x_e {r.x_e_mm:+8.2f}  y_e {r.y_e_mm:+8.2f}  "
              f"radial {r.radial_mm:7.2f} mm")
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from station.app.batch import plan, report_json, run_batch

    session, db = plan(args.archive, config=args.config, camera=args.camera, db=args.db)
    if not session.videos and not session.problems:
        raise StationError(f"{args.archive}: no videos to re-analyse")
    cache = None if args.no_cache else (args.cache or db.parent / ".station-cache")
    bar = _progress("batch", args.json, unit="video")
    try:
        report = run_batch(session, db, cache_dir=cache, jobs=args.jobs, command=_command(args), progress=bar,
                           scheduler=args.scheduler)
    finally:
        if bar is not None:
            bar.close()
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


def cmd_track(args: argparse.Namespace) -> int:
    from station.app.exports import output_stems, write_truth_bags
    from station.app.session import plan_folder
    from station.app.track import track_plan, tracked_json, write_frames_csv
    from station.io.surveyfile import read_survey_file
    from station.io.tum import write_tum

    _targets(args.csv, folders=(args.tum, args.bag))
    plan = plan_folder(args.path, config=args.config, camera=args.camera, tracking=True)
    saved = read_survey_file(args.survey) if args.survey else None
    tracked, problems = track_plan(plan, progress_for=lambda label: _progress(label, args.json),
                                   saved_survey=saved)
    said = sys.stderr if args.json else sys.stdout
    stems = output_stems([t.analysis.path for t in tracked])
    for t in tracked:
        if args.tum:
            path = write_tum(t.analysis.observations, args.tum / f"{stems[t.analysis.path]}.tum",
                             source=str(t.analysis.path))
            print(f"wrote {path}", file=said)
    if args.csv:
        print(f"wrote {write_frames_csv(tracked, args.csv)}", file=said)
    if args.bag:
        configs = {v.video: plan.config_of(v) for v in plan.videos}
        for path in write_truth_bags([t.analysis for t in tracked], args.bag, configs):
            print(f"wrote {path}", file=said)
    if args.json:
        _print_json({"videos": [tracked_json(t) for t in tracked], "problems": problems})
    else:
        for t in tracked:
            a, s = t.analysis, t.sigma
            print(f"{a.path.name}: marker seen in {a.frames_with_marker} of {a.frames} frames over "
                  f"{t.seconds:.1f} s; path {t.length_mm / 1000:.2f} m")
            print(f"  each pose to {s.position_mm:.2f} mm (1 sigma: one frame's scatter {s.frame_mm:.2f} mm, "
                  f"what the video's poses share {s.shared_mm:.2f} mm), heading to "
                  f"{math.degrees(s.heading_rad):.3f} deg")
            for note in a.notes:
                print(f"  note: {note}")
    for p in problems:
        print(f"WARNING: {p}", file=sys.stderr)
    return 0 if not problems else EXIT_BAD_INPUT


def cmd_live(args: argparse.Namespace) -> int:
    from station.app.budget import input_budget
    from station.app.exports import marker_height_mm
    from station.app.live import LiveState, run_live
    from station.app.rows import rejected_rows, run_rows
    from station.app.selfcal import LensSource
    from station.cli.text import input_lines, measured_lens_lines, runs_lines
    from station.core.measure import RunResult
    from station.io.camerafile import load_camera
    from station.io.config import find_config, load_config
    from station.io.posestream import PoseFeed, UdpPoses, UdpTarget
    from station.io.stream import CaptureStats, Source

    source = Source.parse(args.source)
    cfg = load_config(find_config(Path.cwd(), args.config))
    camera_file = args.camera or cfg.camera_path
    intrinsics, report = load_camera(camera_file)
    record_dir = None if args.no_record else args.record
    _targets(folders=(record_dir,))
    tty = sys.stdout.isatty()

    def say(text: str) -> None:
        print(("\n" if tty else "") + f"  {text}", flush=True)

    def announce(robot: str, i: int, r: RunResult) -> None:
        who = f"{robot}: " if robot else ""
        say(f"{who}run {i} ended at {r.t_stop_s:.1f} s: x_e {r.x_e_mm:+.2f} mm, y_e {r.y_e_mm:+.2f} mm, "
            f"radial {r.radial_mm:.2f} mm, heading change {math.degrees(r.dtheta_rad):+.3f} deg")

    def status(s: LiveState, stats: CaptureStats) -> None:
        print(f"\r  t {s.t_s:7.1f} s | marker {'seen' if s.seen else 'LOST'} | "
              f"{'moving' if s.moving else 'at rest'} | runs {len(s.runs)} | dropped {stats.dropped}   ",
              end="", flush=True)

    print(f"live from {source.url} ({source.kind.value}); recording to {record_dir or 'nowhere'}; "
          f"run log {args.db}; Ctrl-C ends the session", flush=True)
    if cfg.encoders is not None:
        print("  (encoder logs are not read live: station analyze the recording with its log beside it)")
    udp = UdpPoses(UdpTarget.parse(args.udp)) if args.udp else None
    if udp is not None:
        print(f"  poses to udp://{udp.target.host}:{udp.target.port}, a JSON datagram a frame", flush=True)
    # The poses go to the UDP target and to the web view's WebSocket clients (--serve).
    poses = PoseFeed(udp) if udp is not None or args.serve else None
    try:
        with _served(args, cfg, source.url, poses) as view:
            out = run_live(source, cfg, intrinsics, db=args.db, set_name=args.set or cfg.set or "live",
                           record_dir=record_dir, realtime=args.realtime, reconnects=args.reconnects,
                           command=_command(args), on_run=announce, on_message=say,
                           on_status=status if tty else None,
                           lens_source=LensSource.read(camera_file, report), view=view, poses=poses)
    finally:
        if poses is not None:
            poses.close()
        if udp is not None:
            print(f"  poses sent: {udp.sent}" + (f" ({udp.failed} not delivered: nobody listening?)"
                                                 if udp.failed else ""), flush=True)
    stats, final = out.stats, out.analysis
    finals = out.analyses or ((final,) if final is not None else ())
    print(("\n" if tty else "") + f"{'interrupted' if out.interrupted else 'ended'}: {stats.frames} frames "
          f"received, {stats.dropped} dropped by a busy analysis, {stats.reconnects} reconnect(s)")
    for p in stats.segments:
        print(f"  recording: {p}")
    for a in finals:
        if len(finals) > 1:
            print(f"robot {a.robot}, set {a.set_name}:")
        _print(runs_lines(run_rows(a), rejected_rows(a), a.frames, a.frames_with_marker, args.db)
               + measured_lens_lines(a.lens, a.runs, marker_height_mm(cfg, a.robot),
                                     camera_file_runs=a.camera_file_runs)
               + input_lines(input_budget(cfg, a)))
        for note in a.notes:
            print(f"WARNING: {a.robot + ': ' if len(finals) > 1 else ''}{note}", file=sys.stderr)
    final = final or (finals[0] if finals else None)
    if stats.error and final is None:
        raise StationError(stats.error)
    if stats.error:
        print(f"WARNING: {stats.error}; the runs measured before are kept", file=sys.stderr)
    return 0 if final is not None or out.interrupted else EXIT_BAD_INPUT


def cmd_report(args: argparse.Namespace) -> int:
    from station.present.report import write_report

    after = None if args.after is None else _of_robot(args.after, args.robot)
    page = write_report(args.db, _of_robot(args.before, args.robot), after, args.out,
                        flagged=args.include_flagged)
    print(f"wrote {page} (figures and CSV tables beside it)")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from station.cli.demo import run_demo

    return run_demo(args.folder, args.out, render=args.render)


def cmd_serve(args: argparse.Namespace) -> int:
    from station.present.logview import serve_log
    from station.present.web import access_for

    if not args.db.is_file():
        raise StationError(f"{args.db}: no such run log (station analyze writes one; --db names another)")
    server = serve_log(args.db, access_for(args.host, args.port, args.token))
    print(f"run log {args.db}: {server.url}  (Ctrl-C stops)", flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        print("stopped")
    finally:
        server.stop()
    return 0
