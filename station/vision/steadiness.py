"""Whether the camera held still in brightness and focus: auto exposure and autofocus.

A webcam settles its exposure and focus over the first second and hunts again later; while it
does, the marker's edges move (focus breathing moved one lab's marker by 3 px) and a rest
averaged through it is off. Each frame's mean brightness and sharpness are judged against
their median over the ``STEADY_S`` around it: the slow change of a lab's light, or a robot
driving through the view, is not a step; a camera settling is.

A video's own scatter sets how far a frame must stand out: a light that flickers all through
the recording, or a dark and noisy image whose sharpness is mostly noise, departs from its level
all the time, and that is no camera settling. A step must stand out from that scatter as well
as by ``EXPOSURE_STEP`` or ``FOCUS_STEP``.

Only a drop in sharpness is focus moving (the image blurs while the lens hunts). A frame
sharper than those around it is the encoder's: an H.264 keyframe carries a quarter more fine
detail than the predicted frames before it (measured on rendered video, every 250 frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

# Auto-exposure and autofocus settle or hunt within a second; a lit lab's brightness and a fixed
# focus stay well within these of their level over two seconds, a robot driving through included.
STEADY_S = 2.0
EXPOSURE_STEP = 0.04      # relative departure of the mean brightness from its level
FOCUS_STEP = 0.15         # relative departure of the image's sharpness from its level
# How many of the video's own robust standard deviations of departure a step must exceed: at 5,
# a 30-minute recording of Gaussian scatter has well under one frame beyond it.
SCATTER_SIGMAS = 5.0


def look(gray: NDArray[np.uint8]) -> tuple[float, float]:
    """The frame's mean grey level (0-255) and sharpness (the mean absolute Laplacian, which a
    blur of one pixel lowers by a fifth), over every fourth pixel of every fourth row.

    About 0.1 ms for a 720p frame: the frame is read once (each read of a frame the decoder
    wrote a while ago costs as much as the arithmetic), and the Laplacian is taken in 16-bit
    integers (float cost twice as much; averaging the image down first, four times). Analyze
    runs it on the decoding thread (:func:`station.io.video.read_ahead`).
    """
    small = np.ascontiguousarray(gray[::4, ::4])
    laplacian = np.abs(cv2.Laplacian(small, cv2.CV_16S))
    return float(cv2.mean(small)[0]), float(cv2.mean(laplacian)[0])


@dataclass(frozen=True)
class ImageSteps:
    """Per-frame brightness and sharpness, and the times of the frames that stand out."""

    t_s: NDArray[np.float64]
    brightness: NDArray[np.float64]
    sharpness: NDArray[np.float64]
    exposure_jumps_s: tuple[float, ...]
    focus_jumps_s: tuple[float, ...]
    unsteady: NDArray[np.bool_]          # per frame: its exposure or focus stands out

    @property
    def share(self) -> float:
        """The share of frames that stand out."""
        return float(self.unsteady.mean()) if self.unsteady.size else 0.0


def rolling_median(v: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """The median of each value's centred window of ``n`` (odd), shortened at the ends to the
    values there are."""
    h = n // 2
    if v.size <= 2 * h:
        return np.array([np.median(v[max(0, i - h): i + h + 1]) for i in range(v.size)])
    out = np.empty_like(v)
    out[h: v.size - h] = np.median(np.lib.stride_tricks.sliding_window_view(v, n), axis=1)
    for i in (*range(h), *range(v.size - h, v.size)):
        out[i] = np.median(v[max(0, i - h): i + h + 1])
    return out


def image_steps(t_s: NDArray[np.float64], bright: NDArray[np.float64],
                sharp: NDArray[np.float64]) -> ImageSteps:
    """The frames whose brightness or sharpness stands out from the frames within ``STEADY_S``
    of them (their median) by more than ``EXPOSURE_STEP`` or ``FOCUS_STEP``, and by more than
    ``SCATTER_SIGMAS`` times the whole video's robust scatter of that departure."""
    def outstanding(v: NDArray[np.float64], step: float, *, rises: bool = True) -> NDArray[np.bool_]:
        if v.size < 3:
            return np.zeros(v.size, dtype=bool)
        span = float(np.median(np.diff(t_s)))
        n = max(3, round(STEADY_S / max(span, 1e-6)) | 1)
        level = rolling_median(v, n)
        relative = (v - level) / np.maximum(level, 1e-9)
        # The median absolute deviation: a settling that lasts a few seconds of a session barely
        # moves it, a flicker or noise through the whole video sets it.
        scatter = 1.4826 * float(np.median(np.abs(relative - np.median(relative))))
        departure = relative if rises else np.minimum(relative, 0.0)
        return np.asarray(np.abs(departure) > max(step, SCATTER_SIGMAS * scatter))
    exposure, focus = outstanding(bright, EXPOSURE_STEP), outstanding(sharp, FOCUS_STEP, rises=False)
    return ImageSteps(t_s, bright, sharp, tuple(float(t) for t in t_s[exposure]),
                      tuple(float(t) for t in t_s[focus]), exposure | focus)
