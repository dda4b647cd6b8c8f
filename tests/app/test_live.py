"""``station live``: a file at real time, a stream over loopback, Ctrl-C, drops, an unreachable stream."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from unittest.mock import ANY

import numpy as np
import pytest
from helpers import config_with_true_lens, free_port

from station.cli import main
from station.io.stream import Capture, Source
from station.synth.render import RenderedScene


def _analyze(scene: RenderedScene, cfg: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
             video: Path | None = None) -> list[dict[str, float]]:
    assert main(["analyze", str(video or scene.video), "--config", str(cfg), "--db", str(tmp_path / "a.db"),
                 "--json"]) == 0
    return json.loads(capsys.readouterr().out)["runs"]


def _live_runs(db: Path) -> list[tuple[float, float]]:
    import sqlite3

    with sqlite3.connect(db) as con:
        rows = con.execute("SELECT x_e_mm, y_e_mm FROM runs ORDER BY idx").fetchall()
        sources = con.execute("SELECT COUNT(*) FROM videos").fetchone()[0]
    con.close()
    assert sources == 1   # the provisional record was replaced by the recording's
    return rows


def _same_runs(live: list[tuple[float, float]], analysed: list[dict[str, float]]) -> None:
    assert len(live) == len(analysed) == 2
    for (x, y), a in zip(live, analysed, strict=True):
        assert x == pytest.approx(a["x_e_mm"], abs=0.01) and y == pytest.approx(a["y_e_mm"], abs=0.01)


def test_a_file_at_real_time_gives_the_runs_analyze_finds(scene: RenderedScene, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    cfg = config_with_true_lens(scene, tmp_path)
    analysed = _analyze(scene, cfg, tmp_path, capsys)
    t0 = time.monotonic()
    argv = ["live", "--source", str(scene.video), "--realtime", "--config", str(cfg), "--db",
            str(tmp_path / "live.db"), "--record", str(tmp_path / "rec")]
    assert main(argv) == 0
    elapsed = time.monotonic() - t0
    out = capsys.readouterr().out
    duration = analysed[-1]["t_stop_s"]
    assert elapsed > duration   # played at its own pace
    assert "run 0 ended at" in out and "run 1 ended at" in out and " 0 dropped" in out
    _same_runs(_live_runs(tmp_path / "live.db"), analysed)
    import sqlite3

    with sqlite3.connect(tmp_path / "live.db") as con:   # the report's pictures of each start and stop
        assert con.execute("SELECT idx, at FROM pictures ORDER BY idx, at").fetchall() == [
            (0, "start"), (0, "stop"), (1, "start"), (1, "stop")]
    con.close()
    # The recording is the stream itself: analysing it gives the same runs again.
    (recording,) = (tmp_path / "rec").glob("*.mkv")
    again = _analyze(scene, cfg, tmp_path, capsys, recording)
    _same_runs([(r["x_e_mm"], r["y_e_mm"]) for r in again], analysed)


def test_a_stream_over_loopback(scene: RenderedScene, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    cfg = config_with_true_lens(scene, tmp_path)
    analysed = _analyze(scene, cfg, tmp_path, capsys)
    port = free_port()
    sender = subprocess.Popen([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-re",
                               "-i", str(scene.video), "-c", "copy", "-f", "mpegts",
                               f"tcp://127.0.0.1:{port}?listen=1"])
    try:
        time.sleep(0.5)
        argv = ["live", "--source", f"tcp://127.0.0.1:{port}", "--config", str(cfg), "--db",
                str(tmp_path / "live.db"), "--record", str(tmp_path / "rec"), "--reconnects", "0"]
        assert main(argv) == 0
    finally:
        sender.wait(timeout=60)
    captured = capsys.readouterr()
    assert "dropped" in captured.err   # the sender ended: the stream dropped, and no reconnect was allowed
    _same_runs(_live_runs(tmp_path / "live.db"), analysed)


# The station's command line with Ctrl-C as a terminal delivers it. A process that ignores SIGINT
# hands that on to its children, and Python then installs no handler: in CI a test worker did
# (twice the child played its clip to the end and said "ended"), as `nohup` does on purpose,
# which the station respects.
STATION_WITH_CTRL_C = ["-c", "import runpy, signal, sys; "
                       "signal.signal(signal.SIGINT, signal.default_int_handler); "
                       "sys.argv[0] = 'station'; runpy.run_module('station.cli', run_name='__main__')"]


def test_ctrl_c_closes_the_recording_and_the_log(scene: RenderedScene, tmp_path: Path) -> None:
    cfg = config_with_true_lens(scene, tmp_path)
    proc = subprocess.Popen([sys.executable, *STATION_WITH_CTRL_C, "live", "--source", str(scene.video),
                             "--realtime", "--config", str(cfg), "--db", str(tmp_path / "live.db"),
                             "--record", str(tmp_path / "rec")], stdout=subprocess.PIPE, text=True,
                            cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[2])})
    # Ctrl-C once the session is under way, not after a fixed time: on a loaded machine the start
    # alone (imports, survey, the lens refined) can take several seconds. The recording is opened
    # when the stream starts; 3 s of the 12.7 s clip later (played in real time) it is mid-session.
    # (Its size is no clock: the muxer writes in bursts.)
    deadline = time.monotonic() + 90.0
    while time.monotonic() < deadline and proc.poll() is None:
        if (tmp_path / "rec").is_dir() and list((tmp_path / "rec").glob("*.mkv")):
            break
        time.sleep(0.1)
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    assert "interrupted:" in out, out   # whole, so that a rare miss under CI's load says what it saw
    (recording,) = (tmp_path / "rec").glob("*.mkv")
    from station.io.video import VideoReader

    with VideoReader(recording) as r:
        assert sum(1 for _ in r) > 30 and r.error is None


def test_a_busy_consumer_drops_frames_and_counts_them(scene: RenderedScene) -> None:
    capture = Capture(Source.parse(str(scene.video)), None, realtime=True, queue_s=0.0)
    capture.start()
    time.sleep(2.0)   # nobody takes frames
    capture.stop()
    capture.join(timeout=10)
    assert capture.stats.dropped > 10
    assert capture.stats.frames >= capture.stats.dropped + capture.frames.qsize() - 1


def test_an_unreachable_stream_is_a_clear_error(scene: RenderedScene, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    cfg = config_with_true_lens(scene, tmp_path)
    argv = ["live", "--source", f"tcp://127.0.0.1:{free_port()}", "--config", str(cfg), "--db",
            str(tmp_path / "live.db"), "--no-record", "--reconnects", "0"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("ERROR:") and "cannot open tcp://127.0.0.1" in err


def test_a_missing_file_source_is_a_clear_error_not_a_thread_traceback(
        scene: RenderedScene, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    cfg = config_with_true_lens(scene, tmp_path)
    missing = tmp_path / "no-such-session.mp4"
    argv = ["live", "--source", str(missing), "--config", str(cfg), "--db", str(tmp_path / "live.db"),
            "--no-record"]
    assert main(argv) == 2
    err = capfd.readouterr().err
    assert "Traceback" not in err, err   # the capture thread's error is the session's, said once
    assert [line for line in err.splitlines() if line.startswith("ERROR:")] == \
        [f"ERROR: cannot open {missing}: [Errno 2] not found: '{missing}'"]


def test_sources_are_told_apart() -> None:
    assert Source.parse("0").url == "/dev/video0" and Source.parse("0").format == "v4l2"
    assert Source.parse("rtsp://cam/stream").kind.value == "network"
    assert Source.parse("session.mp4").kind.value == "file"


def _clip(source: Path, path: Path, t_from_s: float, t_to_s: float) -> Path:
    """The frames of ``source`` from ``t_from_s`` to before ``t_to_s``, as a video of their own."""
    from station.io.video import VideoReader, VideoWriter

    with VideoReader(source) as r, VideoWriter(path, r.width_px, r.height_px, r.fps) as w:
        for f in r:
            if t_from_s <= f.t_s < t_to_s:
                w.write(f.gray, f.t_s - t_from_s)
    return path


def _station(*args: str, cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "station.cli", *args], stdout=subprocess.PIPE, text=True,
                            cwd=cwd, env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[2])})


def _truth_runs(scene: RenderedScene) -> list[dict[str, float]]:
    runs: list[dict[str, float]] = json.loads((scene.out_dir / "truth" / "truth.json").read_text())["runs"]
    return runs


def _frames(recording: Path) -> list[float]:
    from station.io.video import VideoReader

    with VideoReader(recording) as r:
        return [f.t_s for f in r]


def test_a_stream_that_drops_goes_on_in_one_recording_with_every_run(
        scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The session's two runs sent as two connections (cut in the rest between them): the live
    session reports both, its one recording holds both halves, and a batch re-analysis of the
    log gives the same two runs (each connection in a file of its own lost the second)."""
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    cfg = config_with_true_lens(scene, tmp_path)
    truth = _truth_runs(scene)
    cut_s = (truth[0]["t_stop_s"] + truth[1]["t_start_s"]) / 2
    halves = [_clip(scene.video, tmp_path / "a.mp4", 0.0, cut_s),
              _clip(scene.video, tmp_path / "b.mp4", cut_s, 1e9)]
    port = free_port()

    def send(clip: Path) -> subprocess.Popen[bytes]:   # at twice its rate: the clock is the stream's
        return subprocess.Popen([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-loglevel", "error",
                                 "-readrate", "2", "-i", str(clip), "-c", "copy", "-f", "mpegts",
                                 f"tcp://127.0.0.1:{port}?listen=1"])

    first = send(halves[0])
    time.sleep(0.5)
    db = tmp_path / "live.db"
    live = _station("live", "--source", f"tcp://127.0.0.1:{port}", "--config", str(cfg), "--db", str(db),
                    "--record", str(tmp_path / "rec"), "--reconnects", "3", cwd=tmp_path)
    first.wait(timeout=60)
    second = send(halves[1])   # the sender comes back on the same port
    second.wait(timeout=60)
    out, _ = live.communicate(timeout=60)
    assert "dropped; reconnecting (1 of 3)" in out, out
    assert "run 0 ended at" in out and "run 1 ended at" in out, out
    (recording,) = (tmp_path / "rec").glob("*.mkv")   # one file for the session, not one per connection
    times, sent = _frames(recording), _frames(scene.video)
    assert len(times) == pytest.approx(len(sent), abs=3)   # every frame of both halves
    assert times[-1] - times[0] > sent[-1] - sent[0]   # on the session's clock, the gap kept
    live_runs = _live_runs(db)
    assert main(["batch", str(db)]) == 0   # the archive's re-analysis: the same runs, none lost
    capsys.readouterr()
    again = _live_runs(db)
    assert len(live_runs) == len(again) == 2
    assert [v for r in again for v in r] == pytest.approx([v for r in live_runs for v in r], abs=0.01)
    # Each run as the half that holds it measures it (the halves are re-encoded, which alone moves
    # this small scene's y_e by 0.3 mm, half its sigma: the whole video is no reference here).
    (run0,), (run1,) = (_analyze(scene, cfg, tmp_path, capsys, half) for half in halves)
    for (x, y), a in zip(again, (run0, run1), strict=True):
        assert x == pytest.approx(a["x_e_mm"], abs=0.01) and y == pytest.approx(a["y_e_mm"], abs=0.01)


def test_a_killed_session_keeps_its_runs_and_its_seconds(scene: RenderedScene, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """SIGKILL (no chance to close anything) two seconds after the first run was reported: that
    run is in the log, the recording holds the stream to within a fraction of a second of the
    kill (FFmpeg's default clusters lost up to 5 s), and an analysis of the recording takes the
    place of the dead session's runs rather than adding to them."""
    cfg = config_with_true_lens(scene, tmp_path)
    db = tmp_path / "live.db"
    live = _station("live", "--source", str(scene.video), "--realtime", "--config", str(cfg), "--db", str(db),
                    "--record", str(tmp_path / "rec"), cwd=tmp_path)
    assert live.stdout is not None
    reported = None
    for line in live.stdout:
        if "run 0 ended at" in line:
            reported = float(line.split("run 0 ended at")[1].split()[0])
            break
    assert reported is not None
    time.sleep(2.0)
    live.kill()
    live.communicate(timeout=10)
    (recording,) = (tmp_path / "rec").glob("*.mkv")
    kept_s = _frames(recording)[-1]
    assert kept_s > reported + 2.0 - 0.3   # (and the run was reported a while after its stop)
    assert len(_live_runs(db)) == 1
    assert main(["analyze", str(recording), "--config", str(cfg), "--db", str(db)]) == 0
    capsys.readouterr()
    # One source: the recording's analysis took the dead session's place.
    assert len(_live_runs(db)) == 1 + (kept_s > _truth_runs(scene)[1]["t_stop_s"] + 1.0)


def test_sessions_started_in_the_same_second_record_to_files_of_their_own(tmp_path: Path) -> None:
    from station.io.stream import new_recording

    paths = [new_recording(tmp_path, "20261222_101500") for _ in range(3)]
    assert len(set(paths)) == 3 and all(p.is_file() for p in paths)
    assert paths[0].name == "live_20261222_101500.mkv"


def test_a_recording_folder_that_is_a_file_is_refused_before_the_session(
        scene: RenderedScene, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    cfg = config_with_true_lens(scene, tmp_path)
    (tmp_path / "rec").write_text("a file\n")
    argv = ["live", "--source", str(scene.video), "--config", str(cfg), "--db", str(tmp_path / "live.db"),
            "--record", str(tmp_path / "rec")]
    assert main(argv) == 2
    err = capfd.readouterr().err
    assert "Traceback" not in err and f"ERROR: {tmp_path / 'rec'}: is a file, not a folder" in err
    assert (tmp_path / "rec").read_text() == "a file\n" and not (tmp_path / "live.db").exists()


def test_every_frames_pose_goes_to_a_udp_listener_and_a_websocket(scene: RenderedScene, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """A controller's socket on this machine receives one JSON datagram per tracked frame, in
    order, with the pose analyze measures, its sigma and the station's latency; a WebSocket
    client of the web view, connected from the start, receives the same messages and the end."""
    import socket
    import threading

    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    cfg = config_with_true_lens(scene, tmp_path)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 2**20)
    listener.bind(("127.0.0.1", 0))
    port, web = listener.getsockname()[1], free_port()
    streamed: list[dict[str, Any]] = []

    def subscriber() -> None:   # connects as soon as the web view listens, reads to the end
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                with connect(f"ws://127.0.0.1:{web}/poses", open_timeout=1) as ws:
                    with contextlib.suppress(ConnectionClosed):
                        streamed.extend(json.loads(m) for m in ws)
                    return
            except OSError:
                time.sleep(0.02)

    client = threading.Thread(target=subscriber)
    client.start()
    try:
        assert main(["live", "--source", str(scene.video), "--config", str(cfg), "--db",
                     str(tmp_path / "l.db"), "--no-record", "--udp", str(port), "--serve", "--port",
                     str(web)]) == 0
        listener.settimeout(0.5)
        messages = []
        with contextlib.suppress(TimeoutError):
            while True:
                messages.append(json.loads(listener.recv(65536)))
    finally:
        listener.close()
        client.join(timeout=30)
    assert messages[-1]["end"] is True and streamed and streamed[-1] == {**messages[-1], "sent_unix_s": ANY}
    end, messages = messages[-1], messages[:-1]
    # The socket's messages are the datagrams' (it may have connected after the first few).
    unstamped = [{k: v for k, v in m.items() if k != "sent_unix_s"} for m in messages]
    tail = [{k: v for k, v in m.items() if k != "sent_unix_s"} for m in streamed[:-1]]
    assert len(tail) > 0.5 * len(unstamped) and unstamped[-len(tail):] == tail
    assert all(m["sent_unix_s"] >= m["captured_unix_s"] for m in streamed[:-1])
    out = capsys.readouterr().out
    assert f"poses sent: {len(messages) + 1}" in out, out   # and the end
    frames = [m["frame"] for m in messages]
    assert frames == sorted(frames) and len(set(frames)) == len(frames)
    seen = [m for m in messages if m["seen"]]
    assert len(seen) > 0.7 * len(messages) > 50
    assert all(m["v"] == 1 and m["state"] in ("rest", "moving", "lost") for m in messages)
    assert all(m["sent_unix_s"] >= m["captured_unix_s"] for m in messages)
    # Each pose's sigma: from the first rest on (a frame's scatter about it), with what every pose
    # shares once the first run is measured (the lens, the survey, the marker's height, the floor).
    sigmas = [m["sigma_mm"] for m in seen]
    first = next(i for i, s in enumerate(sigmas) if s is not None)
    assert first < 0.3 * len(sigmas), sigmas
    assert all(s is not None and 0.005 < s < 3.0 for s in sigmas[first:]), sigmas
    ran = [m["sigma_mm"] for m in seen if m["runs"] >= 1]
    assert ran and all(0.1 < s < 3.0 for s in ran), ran
    assert seen[-1]["sigma_heading_rad"] is not None and seen[-1]["sigma_heading_rad"] < 0.01
    assert {m["state"] for m in messages} >= {"rest", "moving"}
    # Runs counted as they are reported (the last one after the last frame, once its stop rest is
    # long enough to say so: not in these datagrams).
    runs = [m["runs"] for m in messages]
    assert runs == sorted(runs) and runs[-1] >= 1 and end["runs"] >= runs[-1]
    import pandas as pd

    truth = pd.read_csv(scene.out_dir / "truth" / "frames.csv").set_index("frame")
    on_floor = [m for m in seen if truth.loc[m["frame"], "lift_mm"] == 0]
    err = [float(np.hypot(m["x_mm"] - truth.loc[m["frame"], "x_mm"],
                          m["y_mm"] - truth.loc[m["frame"], "y_mm"])) for m in on_floor]
    assert len(on_floor) > 50 and float(np.sqrt(np.mean(np.square(err)))) < 1.0   # the poses, as analyze's


def test_live_segments_only_the_tracks_tail_and_finds_what_the_whole_track_gives(
        scene: RenderedScene, tmp_path: Path) -> None:
    """Twice a second the live analysis segments the track from a little before the last rest
    it has not kept: the motions are those of the whole track segmented, at every step (to the
    hundredths of a millimetre that one frame more or less in a rest makes: the whole track's
    frame jitter, which grows a rest, changes as the track grows)."""
    from station.app.live import LiveAnalysis
    from station.app.steps import motions_of
    from station.io.camerafile import load_camera
    from station.io.config import load_config
    from station.io.stream import Frame
    from station.io.video import VideoReader

    cfg = load_config(config_with_true_lens(scene, tmp_path))
    k, _ = load_camera(cfg.camera_path)
    live = LiveAnalysis(cfg, k)
    compared, kept = 0, 0
    with VideoReader(scene.video) as reader:
        for f in reader:
            before = live._last_segment_t
            live.add(Frame(f.t_s, f.gray))
            if live._last_segment_t != before and live.survey is not None:
                whole = motions_of(live.observations, live.survey, cfg)
                assert [(m.reason, m.start is None, m.stop is None) for m in live._motions] == \
                    [(m.reason, m.start is None, m.stop is None) for m in whole], f.t_s
                for a, b in zip(live._motions, whole, strict=True):
                    assert (a.t_start_s, a.t_stop_s) == pytest.approx((b.t_start_s, b.t_stop_s), abs=0.04)
                    for p, q in ((a.start, b.start), (a.stop, b.stop)):
                        if p is not None and q is not None:
                            assert (p.x_mm, p.y_mm) == pytest.approx((q.x_mm, q.y_mm), abs=0.02), f.t_s
                            assert p.heading_rad == pytest.approx(q.heading_rad, abs=2e-4), f.t_s
                compared += 1
                kept = max(kept, len(live._frozen))
    assert compared > 20 and kept >= 2   # a run and the carry after it were kept, not segmented again
    assert live._anchor > 0.3 * len(live.observations)


def test_a_start_lens_refinement_that_fails_leaves_the_session_measuring(
        scene: RenderedScene, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    """The start's lens is refined on a thread while tracking begins with the camera file's: a
    refinement that raises is said, and the session goes on with the camera file's lens."""
    import station.app.live as live_module
    from station.app.live import LiveAnalysis
    from station.io.camerafile import load_camera
    from station.io.config import load_config
    from station.io.stream import Frame
    from station.io.video import VideoReader

    def broken(*args: object, **kwargs: object) -> object:
        raise RuntimeError("singular normal equations")

    monkeypatch.setattr(live_module, "self_calibrate", broken)
    cfg = load_config(config_with_true_lens(scene, tmp_path))
    k, _ = load_camera(cfg.camera_path)
    reported: list[object] = []
    live = LiveAnalysis(cfg, k, on_run=lambda i, r: reported.append(r))
    with VideoReader(scene.video) as reader:
        for f in reader:
            live.add(Frame(f.t_s, f.gray))
            if live.tracker is not None:
                live.settle()
    assert live.start_lens is None and not live.starting and live.survey is not None
    assert len(reported) >= 1 and "the lens refinement at the start failed (singular normal equations)" \
        in caplog.text
