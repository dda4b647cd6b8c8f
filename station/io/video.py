"""Reading and writing video with PyAV: container timestamps, damaged files, H.264 output.

Frames come out as 8-bit grey images with their presentation time in seconds from the
container (dropped frames show up as gaps, not as a drift of index/fps). A file that stops
decoding half-way yields the frames before the fault and records where it stopped.
"""

from __future__ import annotations

import heapq
import logging
import queue
import threading
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import TypeVar

import av
import numpy as np
from numpy.typing import NDArray

from station.errors import VideoError

log = logging.getLogger(__name__)
T = TypeVar("T")

# Frames whose container times are weighed together when they are out of order: more than the
# frames any encoder holds back for B-frames (x264: 16 at most).
REORDER_DEPTH = 16
# Containers that store each frame's presentation time: their frames need no such window, and
# holding 16 decoded frames for it cost 50 MB at 1080p. Any other (AVI stores decoding order;
# raw streams store nothing) gets the window.
PRESENTATION_TIMED = frozenset({"mov", "mp4", "matroska", "webm", "mpegts"})
# What the decoding thread may have ready ahead of the analysis: enough frames to ride out a
# full-frame search (tens of ms), few enough that a 4K stream does not hold a gigabyte.
READ_AHEAD_BYTES = 32 * 2**20

VIDEO_SUFFIXES = (".mp4", ".mkv", ".avi", ".mov", ".ts", ".m4v", ".webm")


@dataclass(frozen=True)
class VideoFrame:
    """One decoded frame: its index, presentation time (s from the first frame) and grey image."""

    index: int          # decode order, 0-based
    t_s: float          # presentation time from the container
    gray: NDArray[np.uint8]


@dataclass(frozen=True)
class VideoInfo:
    """What a container says of its video stream: size (px), frame rate, frame count if known."""

    path: Path
    width_px: int
    height_px: int
    fps: float
    frames: int | None  # as the container claims; None when it does not say
    duration_s: float = 0.0   # as the container claims; 0 when it does not say

    @property
    def expected_frames(self) -> int:
        """The frames to expect: the container's count, or its duration at its rate (0: unknown)."""
        return self.frames or round(self.fps * self.duration_s)


def probe(path: Path) -> VideoInfo:
    """The video stream's size, rate and frame count, without decoding.

    Raises :class:`VideoError` naming the file when it is missing, a folder, or not a video.
    """
    with _open(path) as container:
        stream = container.streams.video[0]
        rate = stream.average_rate or stream.guessed_rate or 0
        return VideoInfo(path, stream.codec_context.width, stream.codec_context.height,
                         float(rate), stream.frames or None, _duration_s(container, stream))


def creation_time_s(path: Path) -> float | None:
    """When the recording was made, as its container says (``creation_time``; Unix s), or None:
    many cameras and recorders write it, on their own clock, often in local time taken as UTC."""
    from datetime import datetime

    try:
        with av.open(str(path)) as container:
            tags = {**dict(container.metadata), **dict(container.streams.video[0].metadata)}
    except (av.FFmpegError, OSError, IndexError):
        return None
    text = next((v for k, v in tags.items() if k.lower() == "creation_time"), None)
    if not text:
        return None
    try:
        return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()
    except ValueError:
        return None


def absent(path: Path) -> str:
    """Why a path the user named is not there: gone, or a link to nowhere (which exists() hides)."""
    if path.is_symlink():
        return "is a link that leads nowhere (its target is gone, or the links loop)"
    return "not found"


def _mp4_without_index(path: Path) -> bool:
    """Whether ``path`` is an MP4/QuickTime file whose top-level boxes hold a header (ftyp) but
    no index (moov): what a recording that was never closed looks like."""
    seen: set[bytes] = set()
    try:
        size_total = path.stat().st_size
        with path.open("rb") as fh:
            offset = 0
            while offset + 8 <= size_total and len(seen) < 64:
                fh.seek(offset)
                head = fh.read(16)
                size, kind = int.from_bytes(head[:4], "big"), head[4:8]
                if size == 1:
                    size = int.from_bytes(head[8:16], "big")
                elif size == 0:
                    size = size_total - offset
                if size < 8:
                    break
                seen.add(kind)
                offset += size
    except OSError:
        return False
    return b"ftyp" in seen and b"moov" not in seen


def _open(path: Path) -> av.container.InputContainer:
    if not path.exists():
        raise VideoError(path, absent(path))
    if path.is_dir():
        raise VideoError(path, "is a folder, expected a video file")
    try:
        container = av.open(str(path), "r")
    except (av.FFmpegError, OSError, ValueError) as err:
        if _mp4_without_index(path):
            raise VideoError(path, "the recording was cut off before it was closed: an MP4 writes its index "
                                   "last, and this one has none (the recorder was killed, the disk filled, "
                                   "the camera lost power). Tools such as untrunc rebuild it from a good "
                                   "recording of the same camera; station live records to Matroska (.mkv), "
                                   "which keeps what was written") from err
        raise VideoError(path, f"cannot be opened as a video ({err})") from err
    if not container.streams.video:
        container.close()
        raise VideoError(path, "holds no video stream")
    return container


def _duration_s(container: av.container.InputContainer, stream: av.VideoStream) -> float:
    """The stream's duration as the container declares it (s; 0 when it does not)."""
    if stream.duration is not None and stream.time_base is not None:
        return float(stream.duration * stream.time_base)
    if container.duration is not None:
        # Microseconds (FFmpeg's AV_TIME_BASE). A Matroska file whose times count from the epoch
        # (an IP camera's, ffmpeg -copyts) declares its end, not its length: 1.7e9 s.
        duration, start = container.duration, container.start_time or 0
        return (duration - start if 0 < start < duration else duration) / 1e6
    return 0.0


_PLANAR_YUV = {"yuv420p", "yuvj420p", "yuv422p", "yuvj422p", "yuv444p", "yuvj444p", "nv12", "gray"}


def luma(frame: av.VideoFrame) -> NDArray[np.uint8]:
    """The frame's brightness as an 8-bit image.

    For planar YUV the Y plane is that image already: a view of the decoder's buffer, with no
    colour conversion (which costs as much as the decoding). Its range may be 16..235 rather
    than 0..255; every consumer here judges edges relative to local contrast.
    """
    if frame.format.name in _PLANAR_YUV:
        plane = frame.planes[0]
        rows: NDArray[np.uint8] = np.frombuffer(memoryview(plane), dtype=np.uint8).reshape(
            plane.height, plane.line_size)
        return rows[:, : plane.width]
    return np.asarray(frame.to_ndarray(format="gray"), dtype=np.uint8)


class VideoReader:
    """Iterate a video's frames. After iteration, ``error`` says where decoding stopped, if it did."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.error: str | None = None
        self.frames_read = 0
        self._damaged: list[float] = []   # where a packet could not be decoded (the last frame's time)
        self._stopped: str | None = None  # why decoding stopped early
        self._container = _open(path)
        stream = self._container.streams.video[0]
        stream.thread_type = "AUTO"
        self.width_px = stream.codec_context.width
        self.height_px = stream.codec_context.height
        formats = set(self._container.format.name.split(","))
        self.reorder_depth = 0 if formats & PRESENTATION_TIMED else REORDER_DEPTH
        rate = stream.average_rate or stream.guessed_rate
        self.fps = float(rate) if rate else 0.0
        self.duration_s = _duration_s(self._container, stream)
        # Times count from the stream's own start: an IP camera or a recorder (or ffmpeg -copyts)
        # stamps frames from the Unix epoch, where a float second keeps only a tenth of a
        # microsecond and a session would seem to start 56 years in. The offset is subtracted in
        # whole ticks of the time base, exactly; ``start_s`` keeps where the stream's clock began.
        self._start_pts: int | None = stream.start_time
        self.start_s = 0.0 if stream.start_time is None or stream.time_base is None else \
            float(stream.start_time * stream.time_base)

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        self._container.close()

    def __iter__(self) -> Iterator[VideoFrame]:
        """Frames in the order the decoder gives them, which is presentation order, each with its
        presentation time. A container that stores decoding-order times (AVI with B-frames: 1, 3,
        4, 2, ...) hands the right times to the wrong frames; the set of times is right, so each
        frame takes the smallest time not yet given, over a window longer than any B-frame group.
        """
        pending: deque[tuple[int, float, NDArray[np.uint8]]] = deque()
        times: list[float] = []          # a heap of the pending frames' container times
        last = -np.inf
        reordered = made_up = 0
        frame_s = 1.0 / self.fps if self.fps else 0.1

        def timed(t: float) -> VideoFrame:
            nonlocal last, reordered, made_up
            index, own, gray = pending.popleft()
            if t <= last:                # a time given twice, or none usable: the nominal rate
                t, made_up = last + frame_s, made_up + 1
            elif t != own:
                reordered += 1
            last = t
            return VideoFrame(index, t, gray)

        for index, t, gray in self._decoded():
            pending.append((index, t, gray))
            heapq.heappush(times, t)
            if len(pending) > self.reorder_depth:
                yield timed(heapq.heappop(times))
        while pending:
            yield timed(heapq.heappop(times))
        problems = [self._stopped] if self._stopped else []
        if self._damaged:
            lo, hi = max(min(self._damaged), 0.0), max(*self._damaged, 0.0)
            span = f"at {lo:.2f} s" if hi - lo < 0.005 else f"between {lo:.2f} and {hi:.2f} s"
            problems.append(f"{len(self._damaged)} damaged packet(s) skipped {span}: the frames there are "
                            "missing or smeared (a run across them is kept only where its drive bridges the "
                            "gap), the runs on both sides are measured")
        if reordered:
            problems.append(f"{reordered} frame(s) came with another frame's timestamp (a container that "
                            "stores decoding order, as AVI does with B-frames, or a damaged packet): each "
                            "was given its presentation time")
        if made_up:
            problems.append(f"{made_up} frame(s) without a usable timestamp (repeated or missing): timed at "
                            f"the nominal {self.fps:g} frames/s from the frame before")
        # A cut file can simply end early: compare with the duration its header declares.
        if not self._stopped and self.duration_s and np.isfinite(last) and \
                last < self.duration_s - 2.5 * frame_s:
            problems.append(f"decoding stopped at {last:.2f} s of the {self.duration_s:.2f} s the file "
                            f"declares, after frame {self.frames_read} (truncated file?); the runs before it "
                            "are kept")
        if problems:
            self.error = "; ".join(problems)
            log.info("%s: %s", self.path, self.error)   # the caller reports it (analyze: once)

    def _decoded(self) -> Iterator[tuple[int, float, NDArray[np.uint8]]]:
        """(index, container time s, grey image) in the decoder's output order."""
        stream = self._container.streams.video[0]
        last_t = -np.inf
        self._damaged, self._stopped = [], None
        try:
            # Packet by packet: a damaged packet is skipped and decoding resumes with the next one
            # the decoder accepts (at the latest the next keyframe), as FFmpeg's own tools do; a
            # container that cannot be read further still stops it.
            for packet in self._container.demux(stream):
                try:
                    frames = packet.decode()
                except av.InvalidDataError:
                    self._damaged.append(last_t)
                    continue
                for frame in frames:
                    if frame.pts is not None and frame.time_base is not None:
                        if self._start_pts is None:   # no start declared: the first frame's
                            self._start_pts = frame.pts
                        t = float((frame.pts - self._start_pts) * frame.time_base)
                    else:  # no timestamps at all: fall back on the nominal rate
                        t = self.frames_read / self.fps if self.fps else float(self.frames_read)
                    last_t = t
                    yield self.frames_read, t, luma(frame)
                    self.frames_read += 1
        except (av.FFmpegError, OSError) as err:
            self._stopped = (f"decoding stopped after frame {self.frames_read}: {err}; the runs before it "
                             "are kept")


def read_ahead(reader: VideoReader, per_frame: Callable[[NDArray[np.uint8]], T],
               depth: int | None = None) -> Iterator[tuple[VideoFrame, T]]:
    """Decode in a thread while the caller works on earlier frames, at most ``depth`` ahead
    (default: as many as fit in ``READ_AHEAD_BYTES``, 4 to 16). Each frame comes with
    ``per_frame`` of its image, computed on the decoding thread while the frame is fresh in the
    cache: the caller's thread is the one that limits an analysis (the frame read there again,
    cold, cost 0.2 ms at 720p).

    FFmpeg decodes without the interpreter lock; a child process instead (shared-memory
    frames) was measured slower here, its copies and queues costing more than the lock.
    """
    if depth is None:   # a decoded frame holds its colour planes too: 1.5 bytes a pixel
        depth = int(np.clip(READ_AHEAD_BYTES // max(int(1.5 * reader.width_px * reader.height_px), 1), 4, 16))
    q: queue.Queue[tuple[VideoFrame, T] | BaseException | None] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def work() -> None:
        try:
            for f in reader:
                item = (f, per_frame(f.gray))
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(None)
        except BaseException as err:  # handed to the consumer, raised there
            q.put(err)

    thread = threading.Thread(target=work, name=f"decode {reader.path.name}", daemon=True)
    thread.start()
    try:
        while (got := q.get()) is not None:
            if isinstance(got, BaseException):
                raise got
            yield got
    finally:
        stop.set()
        thread.join(timeout=5)


X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower",
                "veryslow")
# What a camera's own hardware encoder writes: H.264 without B-frames or CABAC (the baseline
# profile of webcams and many IP cameras), a quick motion search, and the deblocking filter on
# (libx264's ultrafast with its deblocking put back): a third of veryfast's encoding time.
CAMERA_PRESET = "camera"
PRESETS = (*X264_PRESETS, CAMERA_PRESET)


class VideoWriter:
    """H.264 (libx264) writer with explicit timestamps, so that dropped frames leave gaps."""

    def __init__(self, path: Path, width_px: int, height_px: int, fps: float, *, crf: int = 20,
                 preset: str = "medium") -> None:
        """``preset``: one of libx264's (:data:`X264_PRESETS`) or :data:`CAMERA_PRESET`."""
        if preset not in PRESETS:
            raise ValueError(f"preset {preset!r} is not one of libx264's ({', '.join(X264_PRESETS)}) "
                             f"nor {CAMERA_PRESET!r}")
        self.path = path
        self.time_base = Fraction(1, 1000) if abs(fps - round(fps)) > 1e-9 else Fraction(1, round(fps))
        self.fps = fps
        self._container = av.open(str(path), "w")
        self._stream = self._container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
        self._stream.width, self._stream.height = width_px, height_px
        self._stream.pix_fmt = "yuv420p"
        self._stream.time_base = self.time_base
        self._stream.codec_context.time_base = self.time_base
        if preset == CAMERA_PRESET:
            self._stream.options = {"crf": str(crf), "preset": "ultrafast", "x264-params": "deblock=0,0"}
        else:
            self._stream.options = {"crf": str(crf), "preset": preset}

    def write(self, gray: NDArray[np.uint8], t_s: float) -> None:
        """Append a grey frame (H, W uint8) at presentation time ``t_s``; gaps stay gaps."""
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(gray), format="gray")
        frame.pts = round(t_s / self.time_base)
        frame.time_base = self.time_base
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def close(self) -> None:
        for packet in self._stream.encode(None):
            self._container.mux(packet)
        self._container.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
