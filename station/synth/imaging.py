"""What a real camera adds to the ideal luminance: vignetting, flicker, blur and noise."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from station.synth.scene import ImagingSpec


class Sensor:
    """Turns linear luminance frames (0..1) into 8-bit grey frames."""

    def __init__(self, spec: ImagingSpec, shape: tuple[int, int], *, seed: int) -> None:
        self.spec = spec
        h, w = shape
        yy, xx = np.mgrid[0:h, 0:w]
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        self.gain = (1.0 - spec.vignetting * r2).astype(np.float32) * np.float32(235.0 * spec.brightness)
        self.rng = np.random.default_rng(seed)
        self.flicker_phase = float(self.rng.uniform(0, 2 * np.pi))
        # Each frame's noise is a window of one long bank of normal samples, at an offset drawn
        # anew: drawing a frame's worth costs two thirds of its exposure, a window nothing. Two
        # frames put the same sample on the same pixel only when their offsets agree (one in a
        # frame's worth of pixels); a rest's frames average as independent noise does.
        self.pixels = h * w
        self.bank = self.rng.standard_normal(2 * self.pixels, dtype=np.float32)

    def expose(self, luminance: NDArray[np.float32], t_s: float) -> NDArray[np.uint8]:
        spec = self.spec
        # Mains flicker aliased by the frame rate: a slow beat of the overall brightness.
        flicker = 1.0 + spec.flicker * np.sin(2 * np.pi * 1.7 * t_s + self.flicker_phase)
        # In place, in the order of the plain expressions (gain * flicker first), so that each
        # frame comes out bit for bit as they give it: a frame is 15 ms of the renderer's time.
        img = np.multiply(self.gain, np.float32(flicker))
        np.multiply(luminance, img, out=img)
        if spec.optics_blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), spec.optics_blur_px)
        sigma = np.maximum(img, np.float32(0.0))
        sigma *= np.float32(spec.shot_noise**2)
        sigma += np.float32(spec.noise_sigma**2)
        np.sqrt(sigma, out=sigma)
        offset = int(self.rng.integers(0, self.pixels + 1))
        sigma *= self.bank[offset:offset + self.pixels].reshape(img.shape)
        img += sigma   # the noise now
        np.rint(img, out=img)
        np.clip(img, 0, 255, out=img)
        out: NDArray[np.uint8] = img.astype(np.uint8)
        return out
