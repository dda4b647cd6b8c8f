"""Steadiness: the rolling level frames are judged against, and a camera settling found by it."""

from __future__ import annotations

import numpy as np
import pytest

from station.vision.steadiness import image_steps, rolling_median


@pytest.mark.parametrize(("size", "window"), [(1, 5), (4, 5), (5, 5), (6, 5), (200, 61), (61, 61), (100, 3)])
def test_the_rolling_median_is_each_centred_window_shortened_at_the_ends(size: int, window: int) -> None:
    v = np.random.default_rng(size).normal(size=size)
    h = window // 2
    want = [np.median(v[max(0, i - h): i + h + 1]) for i in range(size)]
    assert np.allclose(rolling_median(v, window), want, rtol=0, atol=0)


def test_a_drop_in_sharpness_is_focus_moving_and_a_rise_is_not() -> None:
    t = np.arange(300) / 30.0
    bright = np.full(t.size, 120.0)
    sharp = np.full(t.size, 8.0)
    sharp[100:110] = 5.0     # the lens hunts for a third of a second
    sharp[200] = 10.0        # an H.264 keyframe: sharper than the frames round it
    steps = image_steps(t, bright, sharp)
    assert steps.unsteady[100:110].all() and not steps.unsteady[200]
    assert steps.unsteady.sum() == 10 and steps.exposure_jumps_s == ()


def test_a_flicker_or_noise_through_the_whole_video_is_not_a_camera_settling() -> None:
    # A dark, noisy recording under a light that flickers slowly by 6 % all through it: its
    # brightness and its (mostly noise) sharpness depart from their level all the time.
    rng = np.random.default_rng(3)
    t = np.arange(900) / 30.0
    bright = 40.0 * (1.0 + 0.06 * np.sin(2 * np.pi * t / 3.1)) + rng.normal(0.0, 0.3, t.size)
    sharp = 12.0 * (1.0 + rng.normal(0.0, 0.04, t.size))
    sharp[::30] *= 1.25                       # keyframes
    steady = image_steps(t, bright, sharp)
    assert steady.share == 0.0, (steady.exposure_jumps_s, steady.focus_jumps_s)
    # A real auto-exposure step in the same video still stands out from that scatter.
    settling = bright.copy()
    settling[450:465] *= 1.35
    blurred = sharp.copy()
    blurred[600:606] *= 0.55
    jumped = image_steps(t, settling, blurred)
    assert jumped.unsteady[450:465].all() and jumped.unsteady[600:606].all()
    assert jumped.unsteady.sum() == 21
