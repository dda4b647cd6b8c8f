"""Whether the camera held still in brightness and focus: auto exposure and autofocus.

A webcam settles its exposure and focus over the first second and hunts again later; while it
does, the marker's edges move (focus breathing moved one lab's marker by 3 px) and a rest
averaged through it is off. Each frame's mean brightness and sharpness are judged against
their median over the ``STEADY_S`` around it: the slow change of a lab's light, or a robot
driving through the view, is not a step; a camera settling is.

Only a drop in sharpness is focus moving (the image blurs while the lens hunts). A frame
sharper than those around it is the encoder's: an H.264 keyframe carries a quarter more fine
detail than the predicted frames before it (measured on rendered video, every 250 frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd
from numpy.typing import NDArray

# Auto-exposure and autofocus settle or hunt within a second; a lit lab's brightness and a fixed
# focus stay well within these of their level over two seconds, a robot driving through included.
STEADY_S = 2.0
EXPOSURE_STEP = 0.04      # relative departure of the mean brightness from its level
FOCUS_STEP = 0.15         # relative departure of the image's sharpness from its level


def brightness(gray: NDArray[np.uint8]) -> float:
    """Mean grey level (0-255), over every fourth pixel of every fourth row."""
    return float(cv2.mean(np.ascontiguousarray(gray[::4, ::4]))[0])


def sharpness(gray: NDArray[np.uint8]) -> float:
    """Mean absolute Laplacian over every fourth pixel of every fourth row: a blur of one pixel
    lowers it by a fifth. About 0.1 ms for a 720p frame with :func:`brightness`, a few per cent
    of the tracking's time (averaging the image down first cost four times as much)."""
    small = np.ascontiguousarray(gray[::4, ::4]).astype(np.float32)
    return float(np.mean(np.abs(cv2.Laplacian(small, cv2.CV_32F))))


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


def image_steps(t_s: NDArray[np.float64], bright: NDArray[np.float64],
                sharp: NDArray[np.float64]) -> ImageSteps:
    """The frames whose brightness or sharpness stands out from the frames within ``STEADY_S``
    of them (their median) by more than ``EXPOSURE_STEP`` or ``FOCUS_STEP``."""
    def outstanding(v: NDArray[np.float64], step: float, *, rises: bool = True) -> NDArray[np.bool_]:
        if v.size < 3:
            return np.zeros(v.size, dtype=bool)
        span = float(np.median(np.diff(t_s)))
        n = max(3, round(STEADY_S / max(span, 1e-6)) | 1)
        level = pd.Series(v).rolling(n, center=True, min_periods=1).median().to_numpy()
        departure = (v - level) if rises else np.minimum(v - level, 0.0)
        return np.asarray(np.abs(departure) > step * np.maximum(level, 1e-9))
    exposure, focus = outstanding(bright, EXPOSURE_STEP), outstanding(sharp, FOCUS_STEP, rises=False)
    return ImageSteps(t_s, bright, sharp, tuple(float(t) for t in t_s[exposure]),
                      tuple(float(t) for t in t_s[focus]), exposure | focus)
