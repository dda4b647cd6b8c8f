"""The robot's clock against the camera's, from the motion both recorded: known offsets found
within their stated sigma, and refused where the motion cannot tell."""

from __future__ import annotations

import numpy as np
import pytest

from station.core.clocksync import find_offset, log_twists, track_twists
from station.core.errors import IllPosedError, NotEnoughDataError

EPOCH_S = 1_766_400_000.0
RADIUS_MM = 150.0
# (start s, duration s, turn rate rad/s): runs of different lengths, some turning.
RUNS = [(3.0, 5.0, 0.0), (14.0, 4.0, 0.3), (25.0, 6.0, -0.1), (40.0, 3.0, 0.0), (50.0, 5.0, 0.2)]


def _motion(runs: list[tuple[float, float, float]], end_s: float) -> tuple[np.ndarray, ...]:
    """Speed, turn rate and the integrated pose on a 1 ms grid from -3 s to ``end_s`` + 3."""
    t = np.arange(-3.0, end_s + 3.0, 0.001)
    speed, turn = np.zeros_like(t), np.zeros_like(t)
    for t0, dur, w in runs:
        inside = (t > t0) & (t < t0 + dur)
        ramp = np.clip(np.minimum(t[inside] - t0, t0 + dur - t[inside]) / 0.5, 0.0, 1.0)
        speed[inside], turn[inside] = 300.0 * ramp, w * ramp
    h = np.cumsum(turn) * 0.001
    x, y = np.cumsum(speed * np.cos(h)) * 0.001, np.cumsum(speed * np.sin(h)) * 0.001
    return t, x, y, h, np.cumsum(speed) * 0.001


def _records(runs: list[tuple[float, float, float]], offset_s: float, *, noise_mm: float, seed: int,
             video_s: tuple[float, float] = (0.0, 60.0), log_s: tuple[float, float] = (-2.0, 62.0),
             fps: float = 15.0) -> tuple[object, object]:
    rng = np.random.default_rng(seed)
    t, x, y, h, along = _motion(runs, max(video_s[1], log_s[1]))
    tv = np.arange(*video_s, 1 / fps)
    xs, ys, hs = (np.interp(tv, t, v) for v in (x, y, h))
    video = track_twists(tv, xs + rng.normal(0, noise_mm, tv.size), ys + rng.normal(0, noise_mm, tv.size),
                         hs + rng.normal(0, noise_mm / 100, tv.size), RADIUS_MM)
    tl = np.arange(*log_s, 0.02)
    tl = tl + rng.normal(0, 0.002, tl.size)
    body = np.stack([np.interp(tl, t, along), np.zeros(tl.size), np.interp(tl, t, h)], axis=1)
    return video, log_twists(tl - offset_s, body, RADIUS_MM)   # video time = log time + offset


def test_a_known_offset_is_found_within_its_sigma() -> None:
    """Over ten sessions of different noise, the error is within 3 sigma each time and the
    errors' scatter is about the sigmas' (the sigma is honest, not a mere formality)."""
    true = -(EPOCH_S + 3.217)
    ratios = []
    for seed in range(10):
        video, log = _records(RUNS, true, noise_mm=0.3 + 0.1 * seed, seed=seed)
        found = find_offset(video, log)   # type: ignore[arg-type]
        assert abs(found.offset_s - true) < 0.005   # the acceptance: within 5 ms
        ratios.append((found.offset_s - true) / found.sigma_s)
    print(f"offset error / sigma over ten sessions: {np.round(ratios, 2)}")
    assert np.max(np.abs(ratios)) < 3.0, ratios
    assert 0.25 < np.sqrt(np.mean(np.square(ratios))) < 2.0, ratios   # measured 0.38: a cautious sigma


def test_a_robot_that_never_moved_tells_nothing() -> None:
    video, log = _records([], 0.0, noise_mm=0.3, seed=1)
    with pytest.raises(NotEnoughDataError, match="hardly moved"):
        find_offset(video, log)   # type: ignore[arg-type]


def test_runs_at_one_rhythm_with_part_of_them_logged_need_a_first_guess() -> None:
    """Five identical runs every 12 s, the log covering the last three: one run later fits as
    well. Refused, naming both; with a typed guess and a window under the rhythm, found."""
    rhythm = [(2.0 + 12.0 * k, 5.0, 0.1) for k in range(5)]
    true = 7.5
    video, log = _records(rhythm, true, noise_mm=0.3, seed=2, log_s=(25.0, 62.0))
    with pytest.raises(IllPosedError, match=r"about as well at an offset of .* as at .*type the offset"):
        find_offset(video, log)   # type: ignore[arg-type]
    found = find_offset(video, log, guess_s=8.0, window_s=5.0)   # type: ignore[arg-type]
    assert abs(found.offset_s - true) < 0.005


@pytest.mark.parametrize("runs", [5, 12])
def test_runs_at_one_rhythm_with_the_log_covering_them_all_are_no_tie(runs: int) -> None:
    """Identical runs every 12 s, the log covering the whole video: one run later the run left
    over is matched by nothing, a whole run of motion unexplained, far more than noise leaves.
    (Scored on the overlap alone, the two fitted equally and the before sample was refused.)"""
    rhythm = [(2.0 + 12.0 * k, 5.0, 0.1) for k in range(runs)]
    end_s = 12.0 * runs + 2.0
    video, log = _records(rhythm, -3.217, noise_mm=0.5, seed=4, video_s=(0.0, end_s),
                          log_s=(-1.0, end_s + 1.0))
    found = find_offset(video, log)   # type: ignore[arg-type]
    assert abs(found.offset_s + 3.217) < 0.005


def test_logs_that_hardly_overlap_the_video_are_refused() -> None:
    video, log = _records(RUNS, 200.0, noise_mm=0.3, seed=3)
    with pytest.raises(NotEnoughDataError, match="overlap"):
        find_offset(video, log, guess_s=0.0, window_s=10.0)   # type: ignore[arg-type]


@pytest.mark.parametrize("fps", [8.0, 5.0, 3.0])
def test_a_slow_camera_whose_frames_are_further_apart_than_the_differencing_span(fps: float) -> None:
    """At 8, 5 or 3 fps the frames are further apart than the speed's differencing span: the
    frames either side are differenced instead, and the offset is found as at 15 fps."""
    true = -(EPOCH_S + 3.217)
    video, log = _records(RUNS, true, noise_mm=0.3, seed=4, fps=fps)
    found = find_offset(video, log)   # type: ignore[arg-type]
    error = abs(found.offset_s - true)
    assert error < 0.005 and error < 3 * found.sigma_s, (error, found.sigma_s)
