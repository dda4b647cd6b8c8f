"""``station live``: the analyze pipeline on a camera, a network stream, or a file played in real time.

A capture thread reads the source and never waits for analysis: it writes every packet of
the raw stream to the recording as it comes (remuxed, not re-encoded, in Matroska, which
stays readable when the process dies), decodes it and hands the frame over through a bounded
queue; when the queue is full the frame is dropped and counted, so the station falls
behind by frames, never by time. A stream that drops is reopened (a limited number of times)
into a new recording segment. The analysis side tracks every frame it gets, re-segments the
track twice a second and reports each run once its stop rest is long enough to average; the
run log always holds the runs so far, and at the end the whole track is segmented once more,
exactly as ``station analyze`` would.
"""

from __future__ import annotations

import contextlib
import enum
import queue
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import av
import numpy as np
from numpy.typing import NDArray

from station import __version__
from station.analyze import VideoAnalysis, to_track
from station.calib.survey import SurveyResult
from station.config import StationConfig, snapshot
from station.detect import MarkerDetector
from station.errors import InputFileError, StationError
from station.geometry.camera import Intrinsics
from station.io.runlog import RunLog, file_sha256
from station.io.video import luma
from station.measure import RunResult, measure_run
from station.pipeline import SURVEY_FRAMES, floor_detections, solve_floor
from station.results import db_rows, video_record
from station.segment import Motion, extract_motions
from station.track import MarkerTracker, Observation


class SourceKind(enum.Enum):
    DEVICE = "device"     # a camera: index or device path
    NETWORK = "network"   # rtsp://, udp://, tcp://, http(s)://, ...
    FILE = "file"         # a recording, for rehearsal and tests


@dataclass(frozen=True)
class Source:
    url: str
    kind: SourceKind
    format: str | None = None

    @classmethod
    def parse(cls, text: str) -> Source:
        if text.isdigit():
            return cls(f"/dev/video{text}", SourceKind.DEVICE, "v4l2")
        if "://" in text:
            return cls(text, SourceKind.NETWORK)
        if text.startswith("/dev/"):
            return cls(text, SourceKind.DEVICE, "v4l2")
        return cls(text, SourceKind.FILE)


@dataclass
class Frame:
    t_s: float
    gray: NDArray[np.uint8]


@dataclass
class CaptureStats:
    frames: int = 0
    dropped: int = 0
    reconnects: int = 0
    segments: list[Path] = field(default_factory=list)
    error: str | None = None


class Capture(threading.Thread):
    """Reads ``source`` into ``frames`` (bounded) and the recording; see the module docstring."""

    def __init__(self, source: Source, record_dir: Path | None, *, realtime: bool, queue_s: float = 2.0,
                 reconnects: int = 3, retry_s: float = 1.0, open_timeout_s: float = 5.0,
                 on_message: Callable[[str], None] = lambda _: None) -> None:
        super().__init__(name="capture", daemon=True)
        self.source, self.record_dir, self.realtime = source, record_dir, realtime
        self.frames: queue.Queue[Frame | None] = queue.Queue(maxsize=max(8, int(queue_s * 30)))
        self.stats = CaptureStats()
        self.reconnects, self.retry_s, self.open_timeout_s = reconnects, retry_s, open_timeout_s
        self.on_message = on_message
        self._halt = threading.Event()

    def stop(self) -> None:
        self._halt.set()

    def _open(self) -> Any:
        network = self.source.kind is not SourceKind.FILE
        options = {"timeout": str(int(self.open_timeout_s * 1e6))} if network else {}
        if self.source.kind is SourceKind.FILE and not Path(self.source.url).exists():
            raise InputFileError(Path(self.source.url), "not found")
        return av.open(self.source.url, format=self.source.format, options=options,
                       timeout=self.open_timeout_s)

    def run(self) -> None:
        offset_s, last_t = 0.0, 0.0
        attempts = 0
        try:
            while not self._halt.is_set():
                try:
                    container = self._open()
                except (av.FFmpegError, OSError) as err:
                    attempts += 1
                    if attempts > self.reconnects or self.source.kind is SourceKind.FILE:
                        self.stats.error = f"cannot open {self.source.url}: {err}"
                        return
                    self.on_message(f"cannot open {self.source.url} ({err}); retry {attempts} of "
                                    f"{self.reconnects} in {self.retry_s:g} s")
                    time.sleep(self.retry_s)
                    continue
                attempts = 0
                end = self._pump(container, offset_s)
                last_t = end if end is not None else last_t
                if self.source.kind is SourceKind.FILE or self._halt.is_set():
                    return
                # A live source that ended: reconnect, continuing the clock where it stopped.
                self.stats.reconnects += 1
                if self.stats.reconnects > self.reconnects:
                    self.stats.error = f"{self.source.url} dropped {self.stats.reconnects} times; stopped"
                    return
                self.on_message(f"{self.source.url} dropped; reconnecting ({self.stats.reconnects} of "
                                f"{self.reconnects})")
                offset_s = last_t + 1.0 / 30.0
                time.sleep(self.retry_s)
        finally:
            while True:   # the end mark is always delivered (the consumer blocks on it), if need be
                try:      # in place of the oldest frame
                    self.frames.put_nowait(None)
                    break
                except queue.Full:
                    with contextlib.suppress(queue.Empty):
                        self.frames.get_nowait()
                        self.stats.dropped += 1

    def _put_waiting(self, frame: Frame) -> None:
        while not self._halt.is_set():
            try:
                self.frames.put(frame, timeout=0.2)
                return
            except queue.Full:
                continue

    def _pump(self, container: Any, offset_s: float) -> float | None:
        stream = container.streams.video[0]
        out, out_stream = None, None
        if self.record_dir is not None:
            self.record_dir.mkdir(parents=True, exist_ok=True)
            stamp = time.strftime("%Y%m%d_%H%M%S")
            path = self.record_dir / f"live_{stamp}_{len(self.stats.segments):02d}.mkv"
            out = av.open(str(path), "w", format="matroska")
            out_stream = out.add_stream_from_template(stream)
            self.stats.segments.append(path)
        wall0, t0, last = time.monotonic(), None, None
        try:
            for packet in container.demux(stream):
                if self._halt.is_set():
                    break
                frames = packet.decode()
                if out is not None and packet.dts is not None:
                    packet.stream = out_stream
                    out.mux(packet)
                for f in frames:
                    t = float(f.time) if f.time is not None else 0.0
                    t0 = t if t0 is None else t0
                    if self.realtime and self.source.kind is SourceKind.FILE:
                        delay = (t - t0) - (time.monotonic() - wall0)
                        if delay > 0:
                            time.sleep(delay)
                    last = offset_s + t
                    self.stats.frames += 1
                    if self.source.kind is SourceKind.FILE and not self.realtime:
                        self._put_waiting(Frame(last, luma(f)))   # a file as fast as it goes: no drops
                        continue
                    try:
                        self.frames.put_nowait(Frame(last, luma(f)))
                    except queue.Full:
                        self.stats.dropped += 1
        except (av.FFmpegError, OSError) as err:
            self.on_message(f"{self.source.url}: read error ({err})")
        finally:
            if out is not None:
                out.close()
            container.close()
        return last


@dataclass
class LiveState:
    t_s: float = 0.0
    seen: bool = False
    moving: bool = False
    runs: list[RunResult] = field(default_factory=list)


class LiveAnalysis:
    """Frames in, runs out as they end. ``on_run`` is called once per run, when it is reported."""

    def __init__(self, cfg: StationConfig, intrinsics: Intrinsics, *, announce_rest_s: float = 1.5,
                 on_run: Callable[[int, RunResult], None] = lambda i, r: None) -> None:
        self.cfg, self.intrinsics = cfg, intrinsics
        self.announce_rest_s = max(announce_rest_s, cfg.analysis.min_rest_s + cfg.analysis.settle_s)
        self.on_run = on_run
        self.survey: SurveyResult | None = None
        self.tracker: MarkerTracker | None = None
        self.observations: list[Observation] = []
        self.state = LiveState()
        self._pending: list[Frame] = []
        self._last_segment_t = -1e9
        self._announced = 0
        self._motions: list[Motion] = []

    def add(self, frame: Frame) -> None:
        k = self.intrinsics
        if (frame.gray.shape[1], frame.gray.shape[0]) != (k.width_px, k.height_px):
            raise StationError(f"the camera file is for {k.width_px}x{k.height_px} images but the stream's "
                               f"are {frame.gray.shape[1]}x{frame.gray.shape[0]}")
        if self.tracker is None:
            self._pending.append(frame)
            if len(self._pending) < SURVEY_FRAMES:
                return
            self._start()
            return
        self._observe(frame)

    def _start(self) -> None:
        frames = [(f"live frame at {f.t_s:.2f} s", f.gray) for f in self._pending]
        self.survey = solve_floor(self.cfg, self.intrinsics, floor_detections(iter(frames), self.cfg,
                                                                               self.intrinsics), Path("live"))
        rm = self.cfg.robot_marker
        self.tracker = MarkerTracker(self.survey.camera, rm,
                                     MarkerDetector(rm.dictionary, self.cfg.detector.corner_refinement),
                                     max_speed_mm_s=self.cfg.analysis.max_drive_speed_mm_s)
        pending, self._pending = self._pending, []
        for f in pending:
            self._observe(f)

    def _observe(self, frame: Frame) -> None:
        assert self.tracker is not None
        o = self.tracker.observe(len(self.observations), frame.t_s, frame.gray)
        self.observations.append(o)
        self.state.t_s, self.state.seen = frame.t_s, o.seen
        if frame.t_s - self._last_segment_t >= 0.5:
            self._last_segment_t = frame.t_s
            self._segment(final=False)

    def _segment(self, *, final: bool) -> list[RunResult]:
        if self.survey is None or len(self.observations) < 3:
            return []
        height = float(self.survey.camera.pose.center_mm[2]) - self.cfg.robot_marker.height_mm
        motions = extract_motions(to_track(self.observations, height), self.cfg.analysis)
        now = self.observations[-1].t_s
        runs = []
        for m in motions:
            if not (m.is_run and m.start is not None and m.stop is not None):
                continue
            if not final and now - m.stop.t_from_s < self.announce_rest_s:
                continue   # still settling: its stop pose is not averaged yet
            runs.append(measure_run(self.cfg.protocol.kind, m.start, m.stop, m.t_start_s, m.t_stop_s,
                                    length_mm=self.cfg.protocol.length_mm,
                                    survey_sigma_mm=self.survey.rms_mm))
        self.state.moving = bool(motions) and motions[-1].stop is None
        self.state.runs = runs
        while self._announced < len(runs):
            self.on_run(self._announced, runs[self._announced])
            self._announced += 1
        self._motions = motions
        return runs

    def so_far(self, path: Path, set_name: str) -> VideoAnalysis | None:
        """The runs reported so far, without segmenting again."""
        if self.survey is None:
            return None
        return VideoAnalysis(path, set_name, self.survey, self.observations, self._motions, self.state.runs,
                             None)

    def finish(self, path: Path, set_name: str, error: str | None) -> VideoAnalysis | None:
        """The whole track segmented once more, as station analyze does; None if nothing was seen."""
        if self.tracker is None and self._pending:
            self._start()
        if self.survey is None:
            return None
        runs = self._segment(final=True)
        return VideoAnalysis(path, set_name, self.survey, self.observations, self._motions, runs, error)


@dataclass(frozen=True)
class LiveOutcome:
    analysis: VideoAnalysis | None     # None when no frame was analysed
    stats: CaptureStats
    interrupted: bool


def run_live(source: Source, cfg: StationConfig, intrinsics: Intrinsics, *, db: Path, set_name: str,
             record_dir: Path | None, realtime: bool, reconnects: int, command: str,
             on_run: Callable[[int, RunResult], None], on_message: Callable[[str], None],
             on_status: Callable[[LiveState, CaptureStats], None] | None = None) -> LiveOutcome:
    """One live session into the run log ``db``: every run is stored the moment it is reported,
    under a provisional key, and at the end the whole session under the recording's hash."""
    provisional = f"live:{uuid.uuid4()}"
    with RunLog(db) as log:
        config_id = log.add_config(snapshot(cfg))
        session = log.start_session(command, config_id, __version__)

    def store(result: VideoAnalysis, key: str, replaces: str | None = None) -> None:
        rows, rejected = db_rows(result)
        with RunLog(db) as log:
            if replaces is not None:
                log.delete_video(replaces)
            log.store_video(video_record(result, key), rows, rejected, session_id=session,
                            config_id=config_id)

    def reported(i: int, run: RunResult) -> None:
        on_run(i, run)
        partial = analysis.so_far(Path(source.url), set_name)
        if partial is not None:
            store(partial, provisional)

    capture = Capture(source, record_dir, realtime=realtime, reconnects=reconnects, on_message=on_message)
    analysis = LiveAnalysis(cfg, intrinsics, on_run=reported)
    capture.start()
    last_status, interrupted = -1.0, False
    try:
        while (frame := capture.frames.get()) is not None:
            analysis.add(frame)
            if on_status is not None and frame.t_s - last_status >= 0.5:
                last_status = frame.t_s
                on_status(analysis.state, capture.stats)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        capture.stop()
        capture.join(timeout=10.0)
    recording = capture.stats.segments[0] if capture.stats.segments else None
    final = analysis.finish(recording or Path(source.url), set_name, capture.stats.error)
    if final is not None:
        store(final, file_sha256(recording) if recording is not None else provisional, replaces=provisional)
    return LiveOutcome(final, capture.stats, interrupted)
