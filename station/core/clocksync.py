"""The offset between the robot's clock and the camera's, found from the motion both recorded.

A robot's log (wheel angles from its joint states, or its own odometry) and the camera's track
see the same motion: its speed and its turn rate. The offset that makes them agree is found in
two steps:

1. **Search.** Both are resampled onto one grid (``GRID_S``) as body-frame twists: the speed
   along and across the robot and the turn rate times its turning radius, all in mm/s. The
   mean squared difference of the two, over the time they overlap, is computed at every lag of
   the grid at once (masked correlations by FFT). Its smallest value is the first answer.
2. **Refinement.** Gauss-Newton on the lag, the log's twist interpolated between its samples,
   from the search's lag. The offset's sigma is the least-squares one, widened by how far the
   residuals are correlated from one sample to the next (a smooth residual holds fewer
   independent samples than the grid has).

The motion must pin the offset down. A robot that did not move, or a log that overlaps the
video too briefly, tells nothing; runs repeated at a steady rhythm with the log covering part
of them may fit as well one run later. The search then refuses, naming the lags that fit about
equally (``AMBIGUITY_RATIO``), and a typed first guess (its window narrower than the rhythm)
decides. Video time = log time + offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from station.core.errors import IllPosedError, NotEnoughDataError

Array = NDArray[np.float64]

GRID_S = 0.02               # the grid both twists are resampled onto (50 Hz)
DIFF_S = 0.1                # half the span a speed is differenced over: smooths frame noise
MAX_DIFF_S = 0.5            # a slow camera's frames further apart than this tell no speed
SECOND_BEST_S = 1.0         # another answer is at least this far from the best, beyond its valley
AMBIGUITY_RATIO = 2.0       # another lag leaving at most this times the best's unexplained: ambiguous
MAX_UNEXPLAINED = 0.25      # the best lag leaving more of the motion unexplained: not the same motion
MIN_MOTION_MM_S = 10.0      # below this RMS twist over the overlap the robot hardly moved
MIN_OVERLAP_S = 5.0         # less overlap than this tells nothing reliable
OVERLAP_SHARE = 0.5         # of the shorter record, at least, must meet the other at an offset


@dataclass(frozen=True)
class Twists:
    """A body-frame twist against time: (samples, 3) of speed along, across (mm/s) and turn rate
    times the robot's turning radius (mm/s); NaN where unknown."""

    t_s: Array
    twist: Array

    def on_grid(self, t0_s: float, n: int) -> Array:
        """The twists at ``t0_s + k GRID_S``, ``k < n``, interpolated; NaN off the record and
        where a neighbour is unknown."""
        t = t0_s + GRID_S * np.arange(n)
        out = np.full((n, 3), np.nan)
        for c in range(3):
            ok = np.isfinite(self.twist[:, c])
            if ok.sum() < 2:
                continue
            out[:, c] = np.interp(t, self.t_s[ok], self.twist[ok, c], left=np.nan, right=np.nan)
            # Across a hole in the record (a hidden marker) the twist is unknown, not interpolated.
            gap = np.interp(t, self.t_s, np.isfinite(self.twist[:, c]).astype(float), left=0.0, right=0.0)
            out[gap < 0.999, c] = np.nan
        return out


def track_twists(t_s: Array, x_mm: Array, y_mm: Array, heading_rad: Array, radius_mm: float) -> Twists:
    """The body-frame twist of a tracked pose (NaN where unseen), differenced over ``2 DIFF_S``,
    or over the frames either side where a slow camera's are further apart (up to
    ``MAX_DIFF_S``: beyond, across a gap in the recording, the twist is unknown)."""
    h = heading_rad.copy()
    ok = np.isfinite(h)
    h[ok] = np.unwrap(h[ok])
    twist = np.full((t_s.size, 3), np.nan)
    i = np.arange(t_s.size)
    lo = np.searchsorted(t_s, t_s - DIFF_S)
    hi = np.minimum(np.searchsorted(t_s, t_s + DIFF_S, side="right") - 1, t_s.size - 1)
    before, after = np.maximum(i - 1, 0), np.minimum(i + 1, t_s.size - 1)
    lo = np.where((lo == i) & (t_s - t_s[before] <= MAX_DIFF_S), before, lo)
    hi = np.where((hi == i) & (t_s[after] - t_s <= MAX_DIFF_S), after, hi)
    dt = t_s[hi] - t_s[lo]
    good = (dt > 0.5 * DIFF_S) & ok[lo] & ok[hi]
    vx = np.where(good, (x_mm[hi] - x_mm[lo]) / np.where(good, dt, 1.0), np.nan)
    vy = np.where(good, (y_mm[hi] - y_mm[lo]) / np.where(good, dt, 1.0), np.nan)
    w = np.where(good, (h[hi] - h[lo]) / np.where(good, dt, 1.0), np.nan)
    c, s = np.cos(h), np.sin(h)
    twist[:, 0] = c * vx + s * vy
    twist[:, 1] = -s * vx + c * vy
    twist[:, 2] = w * radius_mm
    return Twists(t_s, twist)


def log_twists(t_s: Array, body_mm: Array, radius_mm: float) -> Twists:
    """The twist of a log's cumulative body motion (samples, 3: along, across in mm, turn in rad,
    each summed in the body frame of the moment), differenced over ``2 DIFF_S``."""
    lo = np.searchsorted(t_s, t_s - DIFF_S)
    hi = np.minimum(np.searchsorted(t_s, t_s + DIFF_S, side="right") - 1, t_s.size - 1)
    dt = np.where(hi > lo, t_s[hi] - t_s[lo], np.nan)
    twist = (body_mm[hi] - body_mm[lo]) / dt[:, None]
    twist[:, 2] *= radius_mm
    return Twists(t_s, twist)


@dataclass(frozen=True)
class ClockOffset:
    """The offset found (video time = log time + ``offset_s``), its sigma, the twists' RMS
    difference at it (mm/s), the overlap it was found over (s), and the next best lag with the
    share of the motion it leaves unexplained (the best leaves a few per cent at most)."""

    offset_s: float
    sigma_s: float
    rms_mm_s: float
    overlap_s: float
    unexplained: float            # the share of the motion the best lag leaves unexplained
    runner_up_s: float | None     # the best lag at least SECOND_BEST_S away (None: none overlapped)
    runner_up_unexplained: float | None   # the share of the motion that lag leaves unexplained


def find_offset(video: Twists, log: Twists, *, guess_s: float | None = None,
                window_s: float | None = None) -> ClockOffset:
    """The offset between ``log``'s clock and ``video``'s. ``guess_s`` with ``window_s``: search
    only offsets within ``window_s`` of it (a typed offset, or the video's creation time).

    Raises :class:`NotEnoughDataError` when the two do not overlap long enough or the robot did
    not move, :class:`IllPosedError` when another lag fits about as well."""
    from scipy.signal import correlate  # half a second to load: only when clocks are compared

    t0_v = float(video.t_s[0])
    t0_l = float(log.t_s[0])
    n_v = int((video.t_s[-1] - t0_v) / GRID_S) + 1
    n_l = int((log.t_s[-1] - t0_l) / GRID_S) + 1
    a = video.on_grid(t0_v, n_v)
    b = log.on_grid(t0_l, n_l)
    ma = np.all(np.isfinite(a), axis=1)
    mb = np.all(np.isfinite(b), axis=1)
    a0, b0 = np.where(ma[:, None], a, 0.0), np.where(mb[:, None], b, 0.0)
    fa, fb = ma.astype(float), mb.astype(float)
    # Lag k (samples): video sample i against log sample i - k, i.e. offset = t0_v - t0_l + k GRID_S.
    overlap = correlate(fa, fb, mode="full", method="fft")
    energy = (correlate((a0**2).sum(axis=1), fb, mode="full", method="fft")
              + correlate(fa, (b0**2).sum(axis=1), mode="full", method="fft"))
    sq = energy - 2 * sum(correlate(a0[:, c], b0[:, c], mode="full", method="fft") for c in range(3))
    lags = np.arange(-(n_l - 1), n_v)
    offsets = t0_v - t0_l + lags * GRID_S
    # The two records cover mostly the same time (a lab starts the bag with the camera): a lag
    # at which only a few seconds of them meet can match one run against another by chance.
    needed_s = max(MIN_OVERLAP_S, OVERLAP_SHARE * min(n_v, n_l) * GRID_S)
    enough = overlap * GRID_S >= needed_s - 1e-9
    if guess_s is not None and window_s is not None:
        enough &= np.abs(offsets - guess_s) <= window_s
    if not enough.any():
        raise NotEnoughDataError(f"the robot's log and the video overlap by less than {needed_s:.0f} s at "
                                 "any offset" + ("" if guess_s is None else
                                                 f" within {window_s:g} s of {guess_s:+.3f} s"))
    # The share of the motion's energy the difference leaves: 0 where the two agree, about 1
    # where they are unrelated; two rests agree at any lag, and say nothing (0/0 is 1 here).
    fit = np.where(enough & (energy > 0), np.maximum(sq, 0.0) / np.where(energy > 0, energy, 1.0), np.inf)
    # A lag is scored by what it leaves unexplained of the video's motion too: where the log does
    # not reach, the video's runs are not matched by anything. Without that, runs at one rhythm
    # with the log covering them all fit as well one run later (the run left over falls outside).
    video_energy = float((a0**2).sum())
    covered = correlate((a0**2).sum(axis=1), fb, mode="full", method="fft")
    missed = np.maximum(video_energy - covered, 0.0)
    error = np.maximum(sq, 0.0) + missed
    total = energy + missed
    unexplained = np.where(enough & (total > 0), error / np.where(total > 0, total, 1.0), np.inf)
    k = int(np.argmin(unexplained))
    offset_s, sigma_s, rms, motion, span_s = _refine(a, log, float(offsets[k]), t0_v)
    if motion < MIN_MOTION_MM_S:
        raise NotEnoughDataError(f"the robot hardly moved while both recorded (its twist {motion:.1f} mm/s "
                                 f"RMS over {span_s:.0f} s): nothing to tell the clocks' offset by")
    if fit[k] > MAX_UNEXPLAINED:
        raise IllPosedError(f"the robot's log matches the video's motion at no offset (the best, "
                            f"{offset_s:+.3f} s, leaves {fit[k]:.0%} of it unexplained where both "
                            "recorded): a log of another session, or of another robot?")
    # Another answer is another valley of the curve, not a lag on the best one's slopes.
    lo, hi = k, k
    while lo > 0 and unexplained[lo - 1] >= unexplained[lo]:
        lo -= 1
    while hi < unexplained.size - 1 and unexplained[hi + 1] >= unexplained[hi]:
        hi += 1
    far = enough & (np.abs(offsets - offset_s) > SECOND_BEST_S)
    far[lo:hi + 1] = False
    runner_up = int(np.argmin(np.where(far, unexplained, np.inf))) if far.any() else None
    runner_s = None if runner_up is None else float(offsets[runner_up])
    # As good: another lag whose motion left unexplained (in energy, the noise's and the runs
    # unmatched) is within AMBIGUITY_RATIO of the best's. A whole run unmatched is far more than
    # noise; runs at one rhythm with the log covering part of them leave the same at both.
    if runner_up is not None and runner_s is not None and \
            error[runner_up] <= AMBIGUITY_RATIO * error[k] + 1e-9 * max(video_energy, 1.0):
        raise IllPosedError(f"the motion fits the robot's log about as well at an offset of {offset_s:+.3f} "
                            f"s as at {runner_s:+.3f} s (leaving {unexplained[k]:.1%} and "
                            f"{unexplained[runner_up]:.1%} of it unexplained): runs repeated at one rhythm, "
                            "or a log covering only part of them; type the offset to within half their "
                            "spacing as a first guess")
    return ClockOffset(offset_s, sigma_s, rms, span_s, float(unexplained[k]), runner_s,
                       None if runner_up is None else float(unexplained[runner_up]))


def _refine(a: Array, log: Twists, offset_s: float, t0_v: float) -> tuple[float, float, float, float, float]:
    """Gauss-Newton on the offset from ``offset_s``, the video's twists ``a`` on the grid from
    ``t0_v``: (offset, sigma, RMS difference, RMS twist of the video over the overlap, overlap s)."""
    n_v = a.shape[0]
    for _ in range(8):
        b = log.on_grid(t0_v - offset_s, n_v)
        ahead, behind = (log.on_grid(t0_v - offset_s + d, n_v) for d in (GRID_S / 2, -GRID_S / 2))
        db = (ahead - behind) / GRID_S
        ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1) & np.isfinite(db).all(axis=1)
        r = (a - b)[ok]
        # d(a - b(t - offset))/d offset = b'(t - offset)
        jac = db[ok]
        h = float(np.sum(jac**2))
        if h <= 0:
            break
        step = -float(np.sum(jac * r)) / h
        offset_s += step
        if abs(step) < 1e-6:
            break
    b = log.on_grid(t0_v - offset_s, n_v)
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    r = (a - b)[ok]
    n = r.size
    rms = float(np.sqrt(np.mean(r**2))) if n else math.inf
    motion = float(np.sqrt(np.mean(a[ok] ** 2))) if n else 0.0
    sigma = math.sqrt(float(np.mean(r**2)) * _correlated(r) / h) if n and h > 0 else math.inf
    return offset_s, sigma, rms, motion, int(ok.sum()) * GRID_S


def _correlated(r: Array) -> float:
    """How many grid samples one independent residual spans: 1 + 2 sum of the residuals'
    autocorrelation up to its first zero (each channel's, the largest)."""
    from scipy.signal import correlate  # half a second to load: only when clocks are compared

    worst = 1.0
    for c in range(r.shape[1]):
        x = r[:, c] - r[:, c].mean()
        var = float(np.dot(x, x))
        if var <= 0:
            continue
        acf = correlate(x, x, mode="full", method="fft")[x.size - 1:] / var
        stop = int(np.argmax(acf <= 0)) if (acf <= 0).any() else acf.size
        worst = max(worst, 1.0 + 2.0 * float(acf[1:stop].sum()))
    return worst


__all__ = ["ClockOffset", "Twists", "find_offset", "log_twists", "track_twists"]
