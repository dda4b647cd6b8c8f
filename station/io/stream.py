"""Frames from a camera, a network stream, or a file played in real time, and their recording.

A capture thread reads the source and never waits for its consumer: it writes every packet of
the raw stream to the recording as it comes (remuxed, not re-encoded, in Matroska, which
stays readable when the process dies), decodes it and hands the frame over through a bounded
queue; when the queue is full the frame is dropped and counted, so a consumer falls behind by
frames, never by time. A stream that drops is reopened (a limited number of times) and its
recording goes on in the same file, on the session's clock, so that a later re-analysis of that
file sees every run the live session saw; only a stream that comes back in another format (size,
codec) starts a second file. The recording is written in clusters of a tenth of a second, each
flushed as it closes: a process that is killed loses that much, not the muxer's buffers.
"""

from __future__ import annotations

import contextlib
import enum
import errno
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import av
import numpy as np
from numpy.typing import NDArray

from station.io.video import luma


class SourceKind(enum.Enum):
    """What ``station live --source`` points at."""

    DEVICE = "device"     # a camera: index or device path
    NETWORK = "network"   # rtsp://, udp://, tcp://, http(s)://, ...
    FILE = "file"         # a recording, for rehearsal and tests


@dataclass(frozen=True)
class Source:
    """A live source as FFmpeg opens it: URL or device path, and the demuxer to use if any."""

    url: str
    kind: SourceKind
    format: str | None = None

    @classmethod
    def parse(cls, text: str) -> Source:
        """A camera index (``0``), a device (``/dev/video2``), a URL (``rtsp://...``) or a file."""
        if text.isdigit():
            return cls(f"/dev/video{text}", SourceKind.DEVICE, "v4l2")
        if "://" in text:
            return cls(text, SourceKind.NETWORK)
        if text.startswith("/dev/"):
            return cls(text, SourceKind.DEVICE, "v4l2")
        return cls(text, SourceKind.FILE)


@dataclass
class Frame:
    """A frame from the capture: its time on the session's clock (s) and its grey image."""

    t_s: float
    gray: NDArray[np.uint8]
    captured_unix_s: float = 0.0   # when it left the decoder (the pose stream's latency starts here)


@dataclass
class CaptureStats:
    """What the capture saw: frames received and dropped, reconnects, recording segments, error."""

    frames: int = 0
    dropped: int = 0
    reconnects: int = 0
    segments: list[Path] = field(default_factory=list)
    error: str | None = None


# Matroska options for a recording that a killed process leaves readable to within a tenth of a
# second: clusters of 100 ms (FFmpeg's default of 5 s held that much in memory), each flushed.
RECORDING_OPTIONS = {"cluster_time_limit": "100", "flush_packets": "1"}


def new_recording(folder: Path, stamp: str) -> Path:
    """A recording file of this session's own in ``folder``: ``live_<stamp>.mkv``, or with a
    counter when another session (started in the same second) or segment has that name. Created
    empty and exclusively, so that two sessions never write one file."""
    for k in range(1000):
        path = folder / (f"live_{stamp}.mkv" if k == 0 else f"live_{stamp}_{k:02d}.mkv")
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
        except FileExistsError:
            continue
        return path
    raise FileExistsError(errno.EEXIST, "1000 recordings of one second already", str(folder))


def _signature(stream: Any) -> tuple[object, ...]:
    """What must not change for a reconnected stream's packets to go on in the same recording."""
    cc = stream.codec_context
    return (cc.name, cc.width, cc.height, bytes(cc.extradata or b""))


class _Recording:
    """The session's recording: packets of every connection, remuxed onto the session's clock."""

    def __init__(self, folder: Path) -> None:
        self.folder, self.stamp = folder, time.strftime("%Y%m%d_%H%M%S")
        self.out: Any = None
        self.out_stream: Any = None
        self.signature: tuple[object, ...] | None = None

    def follow(self, stream: Any, stats: CaptureStats) -> bool:
        """Go on recording ``stream`` (a new connection): in the same file when it is the same
        kind of stream, else in a new one. Whether a new file was started."""
        signature = _signature(stream)
        if self.out is not None and signature == self.signature:
            return False
        self.close()
        self.folder.mkdir(parents=True, exist_ok=True)
        path = new_recording(self.folder, self.stamp)
        self.out = av.open(str(path), "w", format="matroska", options=RECORDING_OPTIONS)
        self.out_stream = self.out.add_stream_from_template(stream)
        self.signature = signature
        stats.segments.append(path)
        return len(stats.segments) > 1

    def mux(self, packet: Any, shift: int) -> None:
        """``packet`` with its times moved by ``shift`` ticks of its own time base."""
        if packet.dts is None:
            return
        packet.dts += shift
        if packet.pts is not None:
            packet.pts += shift
        packet.stream = self.out_stream
        self.out.mux(packet)

    def close(self) -> None:
        if self.out is not None:
            self.out.close()
            self.out = None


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
        self._recording = _Recording(record_dir) if record_dir is not None else None
        self._last_wall = time.monotonic()

    def stop(self) -> None:
        self._halt.set()

    def _open(self) -> Any:
        network = self.source.kind is not SourceKind.FILE
        options = {"timeout": str(int(self.open_timeout_s * 1e6))} if network else {}
        if self.source.kind is SourceKind.FILE and not Path(self.source.url).exists():
            # An OSError, as av.open's own: run() reports it as the capture's error (a StationError
            # raised on this thread would escape it as a traceback, and the session end unexplained).
            raise FileNotFoundError(errno.ENOENT, "not found", self.source.url)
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
                try:
                    end = self._pump(container, offset_s)
                except _RecordingError as err:
                    self.stats.error = str(err)
                    return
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
                time.sleep(self.retry_s)
                # The camera went on while the station was away: the clock goes on by the time
                # that passed (the frames of the gap are missing, as dropped frames are).
                offset_s = last_t + max(1.0 / 30.0, time.monotonic() - self._last_wall)
        finally:
            if self._recording is not None:
                with contextlib.suppress(av.FFmpegError, OSError):
                    self._recording.close()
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
        try:
            if self._recording is not None and self._recording.follow(stream, self.stats):
                self.on_message(f"{self.source.url} came back as another kind of stream; its recording goes "
                                f"on in {self.stats.segments[-1]}")
        except (av.FFmpegError, OSError) as err:
            container.close()
            raise _RecordingError(f"cannot record into {self.record_dir}: {err}") from err
        wall0, t0, last = time.monotonic(), None, None
        # Counted from the stream's start in whole ticks (see io.video.VideoReader): a camera that
        # stamps its frames from the Unix epoch must not put them 56 years in, nor lose precision.
        # The recording's packets are moved by the same count onto the session's clock.
        start_pts: int | None = stream.start_time
        shift: int | None = None
        try:
            for packet in container.demux(stream):
                if self._halt.is_set():
                    break
                if start_pts is None:
                    start_pts = packet.pts if packet.pts is not None else packet.dts
                frames = packet.decode()
                if self._recording is not None and packet.time_base is not None:
                    if shift is None:
                        shift = round(offset_s / packet.time_base) - (start_pts or 0)
                    try:
                        self._recording.mux(packet, shift)
                    except (av.FFmpegError, OSError) as err:   # a full disk, a pulled drive
                        raise _RecordingError(f"cannot go on recording into {self.stats.segments[-1]}: "
                                              f"{err}") from err
                for f in frames:
                    if f.pts is not None and f.time_base is not None:
                        start_pts = f.pts if start_pts is None else start_pts
                        t = float((f.pts - start_pts) * f.time_base)
                    else:
                        t = float(f.time) if f.time is not None else 0.0
                    t0 = t if t0 is None else t0
                    if self.realtime and self.source.kind is SourceKind.FILE:
                        delay = (t - t0) - (time.monotonic() - wall0)
                        if delay > 0:
                            time.sleep(delay)
                    last = offset_s + t
                    self._last_wall = time.monotonic()
                    self.stats.frames += 1
                    if self.source.kind is SourceKind.FILE and not self.realtime:
                        self._put_waiting(Frame(last, luma(f), time.time()))   # a file as fast as it goes
                        continue
                    try:
                        self.frames.put_nowait(Frame(last, luma(f), time.time()))
                    except queue.Full:
                        self.stats.dropped += 1
        except (av.FFmpegError, OSError) as err:
            self.on_message(f"{self.source.url}: read error ({err})")
        finally:
            container.close()
        return last


class _RecordingError(Exception):
    """The recording could not be made (a full disk, a folder that is a file): the session stops."""
