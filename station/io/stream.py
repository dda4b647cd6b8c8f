"""Frames from a camera, a network stream, or a file played in real time, and their recording.

A capture thread reads the source and never waits for its consumer: it writes every packet of
the raw stream to the recording as it comes (remuxed, not re-encoded, in Matroska, which
stays readable when the process dies), decodes it and hands the frame over through a bounded
queue; when the queue is full the frame is dropped and counted, so a consumer falls behind by
frames, never by time. A stream that drops is reopened (a limited number of times) into a new
recording segment.
"""

from __future__ import annotations

import contextlib
import enum
import errno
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


@dataclass
class CaptureStats:
    """What the capture saw: frames received and dropped, reconnects, recording segments, error."""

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
        # Counted from the stream's start in whole ticks (see io.video.VideoReader): a camera that
        # stamps its frames from the Unix epoch must not put them 56 years in, nor lose precision.
        start_pts: int | None = stream.start_time
        try:
            for packet in container.demux(stream):
                if self._halt.is_set():
                    break
                frames = packet.decode()
                if out is not None and packet.dts is not None:
                    packet.stream = out_stream
                    out.mux(packet)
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
