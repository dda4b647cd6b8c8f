"""From a pose track to test runs: rest and motion, runs, and motions that are not runs.

Rest and motion are decided over a time window, never frame to frame: the seed's robot moves
0.06 mm a frame, below the per-frame noise. Over a window of ``window_s`` a local straight-line
fit gives the velocity; a robot is at rest when that speed is below ``rest_speed_mm_s`` (and
the heading rate below ``rest_turn_deg_s``), and the robot is visible and not lifted.

A run is rest, motion, rest. A motion is not a run, and is reported with the reason, when the
marker was lifted above its height (a carry: the apparent marker grows), moved sideways (a
differential drive cannot), moved faster than ``max_drive_speed_mm_s`` (over the window, or
from one sighting to the next: a jump is two recordings joined, not a motion), or was lost for more
than ``max_gap_s``; or when a rest around it was shorter than ``min_rest_s``. Frames missing
from the recording altogether (dropped by the camera or the recorder) are bridged, up to
``max_dropped_s``, when the robot reappears where its drive on both sides of the gap puts it:
only the rests measure a run, and a carry cannot hide in a gap and come out on the drive's
path at the drive's speed. A rest is
counted over the frames classified at rest, which is about ``window_s`` shorter than the
robot's stop when motion lies on both sides.

Pure: arrays in, values out.
"""

from __future__ import annotations

import enum
import itertools
import math
import warnings
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from station.core.camera import wrap_angle
from station.core.errors import InvalidValueError
from station.core.protocol import PathShape, Shape, path_shape

Array = NDArray[np.float64]

# How far a drive's heading wanders off its trend in a fraction of a second (caster shimmy, a
# floor seam): a heading off by more across a gap without frames is not the drive going on.
_HEADING_WOBBLE_RAD = np.radians(2.0)


class State(enum.IntEnum):
    """What a frame is, judged over the time window round it."""

    LOST = 0
    REST = 1
    MOTION = 2
    LIFTED = 3


@dataclass(frozen=True)
class SegmentParams:
    """The ``[analysis]`` thresholds, in physical units: mm, mm/s, deg/s, s.

    Rest and motion are decided over ``window_s``; a motion is a run only when it starts and
    ends in rests of ``min_rest_s``, stays within ``max_gap_s`` of lost frames, is never lifted
    more than ``lift_mm``, and drives forward rather than sideways (``lateral_ratio``). Frames
    missing from the video for up to ``max_dropped_s`` are bridged when the drive before and
    after the gap agrees with where the robot reappears.
    """

    window_s: float = 1.0
    rest_speed_mm_s: float = 0.5
    rest_turn_deg_s: float = 0.3
    min_rest_s: float = 0.5           # frames classified at rest (beyond the window) on each side
    max_gap_s: float = 0.5
    max_dropped_s: float = 2.0        # frames the recording lacks, bridged when the drive agrees
    lift_mm: float = 12.0             # apparent lift above the marker's height that means "carried"
    lateral_ratio: float = 0.25       # sideways speed / speed above which it is not driving
    lateral_min_mm_s: float = 15.0
    max_drive_speed_mm_s: float = 2500.0
    min_travel_mm: float = 5.0        # less net motion than this is a nudge, not a run
    settle_s: float = 0.3             # left out of each end of a rest when averaging

    def __post_init__(self) -> None:
        # Written "not > 0" so that NaN is refused too. A fastest drive of 0 mm/s would call every
        # run a carry; a lateral ratio of 0, every run sideways.
        for name in ("window_s", "rest_speed_mm_s", "rest_turn_deg_s", "min_rest_s", "lift_mm",
                     "lateral_ratio", "max_drive_speed_mm_s"):
            if not getattr(self, name) > 0:
                raise InvalidValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("max_gap_s", "max_dropped_s", "lateral_min_mm_s", "min_travel_mm", "settle_s"):
            if not getattr(self, name) >= 0:
                raise InvalidValueError(f"{name} must be zero or more, got {getattr(self, name)}")


@dataclass(frozen=True, eq=False)
class Track:
    """Per-frame observations of one video; NaN where the marker was not seen."""

    t_s: Array
    x_mm: Array
    y_mm: Array
    heading_rad: Array
    lift_mm: Array            # height above the marker plane implied by the apparent size

    @property
    def seen(self) -> NDArray[np.bool_]:
        return np.isfinite(self.x_mm)


@dataclass(frozen=True)
class RestPose:
    """The pose averaged over a rest (the median of its frames after ``settle_s`` at each end).

    mm and rad in the floor frame; ``sigma_mm`` is the standard uncertainty of the mean
    position from the frames' scatter (a median absolute deviation), not the survey's.
    """

    x_mm: float
    y_mm: float
    heading_rad: float
    sigma_mm: float           # standard uncertainty of the mean position (scatter only)
    sigma_heading_rad: float
    frames: int
    t_from_s: float
    t_to_s: float


@dataclass(frozen=True)
class Motion:
    """A stretch between two rests: a run, or rejected with a reason."""

    t_start_s: float
    t_stop_s: float
    start: RestPose | None
    stop: RestPose | None
    turned_rad: float          # unwrapped heading change through the motion
    reason: str = ""           # empty for a run
    bridged_s: float = 0.0     # time without frames (dropped from the recording) the run crosses
    shape: PathShape | None = None   # what its path was (core.protocol); None when not read
    # Where a run stopped on its way (between the steps of a square, say): (x_mm, y_mm, floor
    # frame; the heading turned since the start rest, unwrapped, rad) each, in order.
    pauses: tuple[tuple[float, float, float], ...] = ()

    @property
    def is_run(self) -> bool:
        return not self.reason


def local_velocity(t: Array, v: Array, window_s: float) -> tuple[Array, Array]:
    """Slope of a straight-line fit over a centred window at each sample, and its sample count.

    NaN samples are left out of the fits; slope is NaN where fewer than 3 samples remain.
    """
    ok = np.isfinite(v)
    tt, vv = np.where(ok, t, 0.0), np.where(ok, v, 0.0)
    n_c = np.concatenate([[0], np.cumsum(ok)])
    s_t = np.concatenate([[0.0], np.cumsum(tt)])
    s_v = np.concatenate([[0.0], np.cumsum(vv)])
    s_tt = np.concatenate([[0.0], np.cumsum(tt * tt)])
    s_tv = np.concatenate([[0.0], np.cumsum(tt * vv)])
    lo = np.searchsorted(t, t - window_s / 2, side="left")
    hi = np.searchsorted(t, t + window_s / 2, side="right")
    n = n_c[hi] - n_c[lo]
    st, sv = s_t[hi] - s_t[lo], s_v[hi] - s_v[lo]
    stt, stv = s_tt[hi] - s_tt[lo], s_tv[hi] - s_tv[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = n * stt - st * st
        slope = (n * stv - st * sv) / denom
    slope = np.where((n >= 3) & (denom > 0), slope, np.nan)
    return slope, n


def classify(track: Track, p: SegmentParams) -> tuple[NDArray[np.int8], Array, Array, float, float, Array]:
    """Per-frame state, speed (mm/s) and sideways speed (mm/s); the apparent lift of the robot
    on the floor and the lift above it that means carried (mm, :func:`lift_reference`); and each
    frame's lift as held (:func:`held_lift`)."""
    t = track.t_s
    vx, _ = local_velocity(t, track.x_mm, p.window_s)
    vy, _ = local_velocity(t, track.y_mm, p.window_s)
    heading = track.heading_rad.copy()
    seen = track.seen
    heading[seen] = np.unwrap(heading[seen])
    w, _ = local_velocity(t, heading, p.window_s)
    speed = np.hypot(vx, vy)
    c, s = np.cos(track.heading_rad), np.sin(track.heading_rad)
    lateral = np.abs(-s * vx + c * vy)
    state = np.full(t.size, State.MOTION, dtype=np.int8)
    at_rest = (speed < p.rest_speed_mm_s) & (np.abs(w) < np.radians(p.rest_turn_deg_s))
    # A dark or noisy video's own jitter moves the windowed speed of a robot standing still by
    # more than the thresholds of a clean one: a rest would break into pieces too short to count.
    # Then the thresholds are raised to what that jitter allows (its measured size at rest).
    v_rest, w_rest = jitter_limits(track, p.window_s)
    v_slow, w_slow = wander_limits(speed, w, p)
    v_rest, w_rest = max(v_rest, v_slow), max(w_rest, w_slow)
    if v_rest > p.rest_speed_mm_s or w_rest > np.radians(p.rest_turn_deg_s):
        turn = max(np.radians(p.rest_turn_deg_s), w_rest)
        at_rest = (speed < max(p.rest_speed_mm_s, v_rest)) & (np.abs(w) < turn)
    state[at_rest] = State.REST
    state[~seen | ~np.isfinite(speed)] = State.LOST
    floor_mm, threshold_mm = lift_reference(track, state == State.REST, p)
    held = held_lift(track)
    # A robot that stands still is on the floor, whatever its marker's size reads. A marker that
    # rises is mapped onto its plane further from the camera's foot (by the lift times its distance
    # from the foot over the camera's height above it: 80 mm up, 300 mm out, 10 mm), so a robot
    # lifted anywhere but straight under the camera moves while it rises; one that reads larger
    # while it stands is its image (a dark frame's edges, the encoder's first frames), not a hand.
    state[seen & (state != State.REST) & (held - floor_mm > threshold_mm)] = State.LIFTED
    return state, speed, lateral, floor_mm, threshold_mm, held


# An operator's lift holds the robot up for longer than this. One frame of a dim, noisy or blurred
# marker can read a lift of 10 mm or more (its size is 0.5 % off), and one such frame must not
# make a run a carry: the lift is read as the median over this span around each frame.
LIFT_SPAN_S = 0.3


def held_lift(track: Track) -> Array:
    """The apparent lift (mm) as held over LIFT_SPAN_S: the median of the frames seen within
    half the span either side of each frame (NaN where the marker was not seen)."""
    lift = np.full(track.t_s.size, np.nan)
    ok = track.seen & np.isfinite(track.lift_mm)
    t, v = track.t_s[ok], track.lift_mm[ok]
    if t.size == 0:
        return lift
    lo = np.searchsorted(t, t - LIFT_SPAN_S / 2.0, side="left")
    hi = np.searchsorted(t, t + LIFT_SPAN_S / 2.0, side="right")
    # Every frame's window at once: the widest window's columns, NaN past each one's own end.
    idx = lo[:, None] + np.arange(int(np.max(hi - lo)))
    windows = np.where(idx < hi[:, None], v[np.minimum(idx, v.size - 1)], np.nan)
    lift[ok] = np.nanmedian(windows, axis=1)
    return lift


# A robot standing still is called moving when its windowed speed is this many of its jitter's
# standard deviations: one frame in some 15 000 at rest.
JITTER_SIGMAS = 4.0


def jitter_limits(track: Track, window_s: float) -> tuple[float, float]:
    """The speed (mm/s) and turn rate (rad/s) that the track's own frame-to-frame jitter gives a
    robot standing still, over ``window_s``: JITTER_SIGMAS of the windowed slope's standard
    deviation. The jitter is read from second differences of consecutive frames, which a rest
    and a drive at constant speed both leave at zero (the accelerations and carries are a
    minority a median passes over): 1.4826 MAD / sqrt 6 per frame."""
    sigmas = frame_jitter(track)
    if sigmas is None:
        return 0.0, 0.0
    dt = float(np.median(np.diff(track.t_s)))
    n = max(window_s / dt, 3.0)
    # A least-squares slope over n frames dt apart: sigma / (dt sqrt(n (n^2 - 1) / 12)).
    per_slope = 1.0 / (dt * math.sqrt(n * (n * n - 1.0) / 12.0))
    position = math.hypot(sigmas[0], sigmas[1]) * per_slope
    return JITTER_SIGMAS * position, JITTER_SIGMAS * sigmas[2] * per_slope


def wander_limits(speed: Array, turn_rate: Array, p: SegmentParams) -> tuple[float, float]:
    """The windowed speed (mm/s) and turn rate (rad/s) a robot standing still shows when its
    track wanders slowly as well as jittering (a flickering light breathes the marker's edges at
    a beat of a hertz or two, which second differences do not see): JITTER_SIGMAS times the
    Rayleigh scale of the speeds of the frames within twice the rest thresholds (nearly all of
    them at rest: the slowest robot a lab drives, 2 mm/s, is above), read off their median
    (1.1774 of the scale). Zero with fewer than ten such frames."""
    turn_limit = 2.0 * np.radians(p.rest_turn_deg_s)
    slow = np.isfinite(speed) & (speed < 2.0 * p.rest_speed_mm_s) & (np.abs(turn_rate) < turn_limit)
    if np.count_nonzero(slow) < 10:
        return 0.0, 0.0
    scale = float(np.median(speed[slow])) / math.sqrt(2.0 * math.log(2.0))
    # A turn rate is one component: its scale is 1.4826 MAD.
    turn = 1.4826 * float(np.median(np.abs(turn_rate[slow])))
    return JITTER_SIGMAS * scale, JITTER_SIGMAS * turn


def frame_jitter(track: Track) -> tuple[float, float, float] | None:
    """One frame's scatter in x, y (mm) and heading (rad), from the second differences of
    consecutive frames (1.4826 MAD / sqrt 6); None with fewer than ten such triples."""
    seen = track.seen
    ok = seen[:-2] & seen[1:-1] & seen[2:]
    if ok.sum() < 10:
        return None
    heading = np.unwrap(np.where(np.isfinite(track.heading_rad), track.heading_rad, 0.0))
    sigmas = []
    for v in (track.x_mm, track.y_mm, heading):
        d2 = (v[2:] - 2.0 * v[1:-1] + v[:-2])[ok]
        sigmas.append(1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6.0))
    return sigmas[0], sigmas[1], sigmas[2]


def lift_reference(track: Track, at_rest: NDArray[np.bool_], p: SegmentParams) -> tuple[float, float]:
    """The apparent lift of the robot on the floor, and the lift above it that means carried.

    On the floor: the median over the frames at rest (a marker printed larger than ``size_mm``
    says, or a wrong ``height_mm``, would otherwise have every frame lifted). Carried: above
    ``lift_mm``, or five times the lift's own scatter at rest when that is more; the lift is read
    off the marker's size, which a dark, noisy or small marker gives less exactly (at 2 m, 0.5 %
    of size is 10 mm of lift).
    """
    lift = track.lift_mm[at_rest & track.seen]
    lift = lift[np.isfinite(lift)]
    if lift.size < 10:
        return 0.0, p.lift_mm
    floor = float(np.median(lift))
    scatter = 1.4826 * float(np.median(np.abs(lift - floor)))
    return floor, max(p.lift_mm, 5.0 * scatter)


def _runs_of(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """(start, stop) index pairs, stop exclusive, of the True stretches of ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def rest_pose(track: Track, i0: int, i1: int, settle_s: float) -> RestPose:
    """Robust average over frames [i0, i1), less ``settle_s`` at each end."""
    t = track.t_s
    sel = np.arange(i0, i1)
    inner = sel[(t[sel] >= t[i0] + settle_s) & (t[sel] <= t[i1 - 1] - settle_s)]
    sel = inner if inner.size >= 5 else sel
    sel = sel[track.seen[sel]]
    x, y, h = track.x_mm[sel], track.y_mm[sel], track.heading_rad[sel]
    mx, my = float(np.median(x)), float(np.median(y))
    # Median absolute deviation, scaled to a standard deviation, keeps a stray frame out.
    sx = 1.4826 * float(np.median(np.abs(x - mx)))
    sy = 1.4826 * float(np.median(np.abs(y - my)))
    mh = float(np.angle(np.mean(np.exp(1j * h))))
    dh = wrap_angle(h - mh)
    sh = 1.4826 * float(np.median(np.abs(dh)))
    n = sel.size
    heading = float(wrap_angle(mh + float(np.median(dh))))
    return RestPose(mx, my, heading, float(np.hypot(sx, sy) / np.sqrt(n)), sh / np.sqrt(n), int(n),
                    float(t[sel[0]]), float(t[sel[-1]]))


def extract_motions(track: Track, p: SegmentParams, *, wheel_separation_mm: float | None = None,
                    holonomic: bool = False) -> list[Motion]:
    """Every motion between rests, each a run or rejected with its reason. With the robot's
    ``wheel_separation_mm`` (its span, for an omni or mecanum robot), each motion's path shape is
    read too (:mod:`station.core.protocol`), and an arc is not a run, nor a rotation in place
    unless the robot is ``holonomic`` (whose calibration turns on the spot). A holonomic robot
    drives sideways: only a lift, a speed beyond driving or a hidden marker make it a carry."""
    state, speed, lateral, floor_mm, threshold_mm, held = classify(track, p)
    t = track.t_s
    rests = _runs_of(state == State.REST)
    # Rests separated by nothing but a short loss of the marker are one rest; so are rests a
    # moment of "motion" splits where the robot is where it was (a flickering light breathes the
    # marker's edges, and the windowed speed with them: no operator's nudge leaves no trace).
    merged: list[tuple[int, int]] = []
    for a, b in rests:
        between = state[merged[-1][1]:a] if merged else state[:0]
        short = bool(merged) and t[a] - t[merged[-1][1] - 1] <= p.max_gap_s
        if short and not np.any(between == State.LIFTED) and (
                not np.any(between == State.MOTION) or _same_rest(track, merged[-1], (a, b), p)):
            merged[-1] = (merged[-1][0], b)
        else:
            merged.append((a, b))
    grown = _grown(track, merged, state, p)
    motions: list[Motion] = []
    for ((a0, a1), (b0, b1)), ((_, m0), (m1, _)) in zip(itertools.pairwise(grown), itertools.pairwise(merged),
                                                        strict=True):
        motion = _judge(track, p, state, speed, None if holonomic else lateral, held - floor_mm,
                        threshold_mm, (a0, a1), (b0, b1), (m0, m1))
        if wheel_separation_mm is not None:
            motion = _with_shape(track, motion, m0 - 1, m1 + 1, wheel_separation_mm, holonomic)
        if motion.is_run:
            motion = replace(motion, pauses=pauses_within(track, m0 - 1, m1 + 1, p))
        motions.append(motion)
    return motions


def _grown(track: Track, rests: list[tuple[int, int]], state: NDArray[np.int8],
           p: SegmentParams) -> list[tuple[int, int]]:
    """The rests, each grown over the frames next to it in which the robot is where the rest
    has it: within JITTER_SIGMAS of one frame's scatter (:func:`frame_jitter`) in x, in y and
    in heading: a frame of a robot standing still strays that far once in some ten thousand.

    The windowed speed that finds a rest sees a robot that has just stopped (or is about to
    start) as moving for up to half a window, so a rest is found that much shorter at each end:
    of a 1.2 s rest with a 1 s window, a few tenths are left, and a little noise makes it too
    short to count. The frames themselves say whether the robot stood still."""
    jitter = frame_jitter(track)
    grown: list[tuple[int, int]] = []
    for k, (a, b) in enumerate(rests):
        lo = grown[-1][1] if grown else 0
        hi = rests[k + 1][0] if k + 1 < len(rests) else track.t_s.size
        rest = rest_pose(track, a, b, p.settle_s)
        if rest.frames < 3 or jitter is None:
            grown.append((a, b))
            continue
        # The track's jitter, or the rest's own scatter where that is more (sigma_mm is of the mean,
        # in 2D: sqrt(frames / 2) of it is one axis's per frame).
        own = rest.sigma_mm * math.sqrt(rest.frames / 2.0)
        sx, sy = (JITTER_SIGMAS * max(own, s) for s in jitter[:2])
        limits = (sx, sy, JITTER_SIGMAS * max(rest.sigma_heading_rad * math.sqrt(rest.frames), jitter[2]))
        while a > lo and _stands_at(track, state, a - 1, rest, limits):
            a -= 1
        while b < hi and _stands_at(track, state, b, rest, limits):
            b += 1
        grown.append((a, b))
    return grown


def _stands_at(track: Track, state: NDArray[np.int8], i: int, rest: RestPose,
               limits: tuple[float, float, float]) -> bool:
    """Whether frame ``i`` has the robot where ``rest`` has it, within ``limits`` (x mm, y mm,
    heading rad). The frame is judged by the median of it and its neighbours seen: one frame's
    glitch is not a move, a robot that moved stays moved."""
    if not track.seen[i] or state[i] == State.LIFTED:
        return False
    near = [j for j in (i - 1, i, i + 1) if 0 <= j < track.t_s.size and track.seen[j]]
    x, y = float(np.median(track.x_mm[near])), float(np.median(track.y_mm[near]))
    dh = float(np.median(wrap_angle(track.heading_rad[near] - rest.heading_rad)))
    return abs(x - rest.x_mm) <= limits[0] and abs(y - rest.y_mm) <= limits[1] and abs(dh) <= limits[2]


def _same_rest(track: Track, first: tuple[int, int], second: tuple[int, int], p: SegmentParams) -> bool:
    """Whether two rests are the robot standing in one place: their poses agree within three
    times their frames' own scatter (per frame, not of the mean: the jitter of one rest is
    correlated from frame to frame, and a nudge moves the robot by millimetres, not tenths)."""
    if not (np.any(track.seen[first[0]:first[1]]) and np.any(track.seen[second[0]:second[1]])):
        return False
    a, b = rest_pose(track, *first, p.settle_s), rest_pose(track, *second, p.settle_s)
    if max(a.frames, b.frames) < 3:
        return False
    # A piece of a few frames says little of its own scatter: the larger of the two stands for both.
    spread = math.sqrt(2.0) * max(a.sigma_mm * math.sqrt(a.frames), b.sigma_mm * math.sqrt(b.frames))
    turn = math.sqrt(2.0) * max(a.sigma_heading_rad * math.sqrt(a.frames),
                                b.sigma_heading_rad * math.sqrt(b.frames))
    moved = math.hypot(b.x_mm - a.x_mm, b.y_mm - a.y_mm)
    turned = abs(float(wrap_angle(b.heading_rad - a.heading_rad)))
    return moved <= 3.0 * spread and turned <= 3.0 * turn


PAUSE_WINDOW_S = 0.3      # a stop on the way is judged over this window (the steps' pauses: 0.5 s)
PAUSE_SPEED_MM_S = 3.0    # slower than this, and turning slower than PAUSE_TURN_DEG_S: stopped
PAUSE_TURN_DEG_S = 1.0


def pauses_within(track: Track, i0: int, i1: int,
                  p: SegmentParams) -> tuple[tuple[float, float, float], ...]:
    """Where the robot stopped between frames i0 and i1 (its start rest's last frame and its stop
    rest's first): the median position, and turn since frame i0, of each stretch of at least two
    frames in which, over ``PAUSE_WINDOW_S``, it neither moved nor turned. A drive that
    decelerates into a stop and accelerates out of it passes through zero speed in a moment,
    which no window holds."""
    t = track.t_s[i0:i1]
    x, y = track.x_mm[i0:i1], track.y_mm[i0:i1]
    heading = track.heading_rad[i0:i1].copy()
    ok = np.isfinite(heading)
    if ok.sum() < 3:
        return ()
    heading[ok] = np.unwrap(heading[ok])
    heading = heading - heading[ok][0]   # turned since the start rest's last frame
    vx, _ = local_velocity(t, x, PAUSE_WINDOW_S)
    vy, _ = local_velocity(t, y, PAUSE_WINDOW_S)
    w, _ = local_velocity(t, heading, PAUSE_WINDOW_S)
    still = (np.hypot(vx, vy) < max(PAUSE_SPEED_MM_S, p.rest_speed_mm_s)) & \
        (np.abs(w) < np.radians(PAUSE_TURN_DEG_S)) & ok
    ends = [(float(x[e]), float(y[e]), float(heading[e])) for e in (0, t.size - 1)
            if ok[e] and np.isfinite(x[e])]
    out = []
    for a, b in _runs_of(still):
        pose = (float(np.median(x[a:b])), float(np.median(y[a:b])), float(np.median(heading[a:b])))
        # The rests at either end are no stop on the way (the window reaches into the motion there).
        if b - a >= 2 and not any(_same_place(pose, e, p.min_travel_mm) for e in ends):
            out.append(pose)
    return tuple(out)


def _same_place(a: tuple[float, float, float], b: tuple[float, float, float], travel_mm: float) -> bool:
    """Whether two poses are one stop: within ``travel_mm`` and a degree of each other."""
    return math.hypot(a[0] - b[0], a[1] - b[1]) < travel_mm and abs(a[2] - b[2]) < math.radians(1.0)


def _with_shape(track: Track, motion: Motion, i0: int, i1: int, wheel_separation_mm: float,
                holonomic: bool) -> Motion:
    """The motion with its path's shape; a run that is an arc is not a run, nor a rotation in
    place for a differential drive (no calibration of it uses them, and measured as the config's
    kind they would be nonsense)."""
    shape = path_shape(track.x_mm[i0:i1], track.y_mm[i0:i1], track.heading_rad[i0:i1],
                       wheel_separation_mm=wheel_separation_mm, holonomic=holonomic)
    motion = replace(motion, shape=shape)
    not_runs = (Shape.ARC,) if holonomic else (Shape.ROTATION, Shape.ARC)
    if motion.is_run and shape.shape in not_runs:
        return replace(motion, reason=f"not a test run: {shape.describe()}")
    return motion


def _judge(track: Track, p: SegmentParams, state: NDArray[np.int8], speed: Array, lateral: Array | None,
           lifted_mm: Array, threshold_mm: float, rest_a: tuple[int, int], rest_b: tuple[int, int],
           span: tuple[int, int]) -> Motion:
    """The motion from ``rest_a`` to ``rest_b``, a run or rejected with its reason. ``lifted_mm``:
    each frame's held lift above the robot's on the floor (:func:`classify`), a carry beyond
    ``threshold_mm`` above both rests (a rest whose marker reads large, and the first frames of
    the motion out of it, are not raised above it). ``span``: the
    frames between the two rests as the windowed speed found them, before they were grown over
    the frames in which the robot stood still (:func:`_grown`): the motion's times are those the
    window gives (a frame's noise does not move them), and a cut, a lift or a gap is looked for
    there, with a frame of either rest beside it. The rests' poses and lengths are the grown ones."""
    t = track.t_s
    a0, a1 = rest_a
    b0, b1 = rest_b
    m0, m1 = span
    start = rest_pose(track, a0, a1, p.settle_s)
    stop = rest_pose(track, b0, b1, p.settle_s)
    seen = track.seen[m0:m1]
    heading = track.heading_rad[a0:b1].copy()
    ok = np.isfinite(heading)
    heading[ok] = np.unwrap(heading[ok])
    turned = float(heading[ok][-1] - heading[ok][0]) if ok.sum() >= 2 else float("nan")
    motion = Motion(float(t[m0 - 1]), float(t[m1]), start, stop, turned)

    def reject(reason: str) -> Motion:
        return Motion(motion.t_start_s, motion.t_stop_s, start, stop, turned, reason)

    st = state[m0:m1]
    if np.any(st == State.LIFTED):
        with warnings.catch_warnings():   # a rest without a size read: NaN, taken as the floor
            warnings.simplefilter("ignore", RuntimeWarning)
            levels = [float(np.nanmedian(lifted_mm[i0:i1])) for i0, i1 in (rest_a, rest_b)]
        base = max([0.0, *(v for v in levels if math.isfinite(v))])
        top = float(np.nanmax(lifted_mm[m0:m1])) - base
        if top > threshold_mm:
            return reject(f"carry-back: lifted about {top:.0f} mm above the marker's height")
    jump = _jump(track, m0 - 1, m1 + 1)
    if jump is not None and jump[2] > p.max_drive_speed_mm_s:
        at_s, step_mm, v, _ = jump
        return reject(f"the marker jumped {step_mm:.0f} mm from one frame to the next at {at_s:.2f} s "
                      f"({v:.0f} mm/s, faster than a drive): a cut in the video (recordings joined?), "
                      "not a motion")
    longest = longest_gap_s(t, track.seen, m0 - 1, m1)
    moving = st == State.MOTION
    if moving.any():
        v = speed[m0:m1][moving]
        if np.nanmax(v) > p.max_drive_speed_mm_s:
            return reject(f"carry-back: moved at {np.nanmax(v):.0f} mm/s, faster than a drive "
                          f"({p.max_drive_speed_mm_s:.0f} mm/s)")
        lat = None if lateral is None else lateral[m0:m1][moving]   # None: it may drive sideways
        if lat is not None and np.count_nonzero(lat > np.maximum(p.lateral_min_mm_s, p.lateral_ratio * v)) \
                * _dt(t) > p.window_s / 2:
            return reject(f"carry-back: moved sideways at up to {np.nanmax(lat):.0f} mm/s "
                          "(a differential drive cannot)")
    if longest > p.max_gap_s:
        share = 1.0 - float(seen.mean()) if seen.size else 1.0
        if share > 0.5:
            return reject(f"carry-back: marker hidden for {longest:.1f} s (a hand over the robot?)")
        gaps = _dropped_gaps(t, track.seen, m0 - 1, m1, p.max_gap_s)
        if gaps is None:
            return reject(f"marker lost mid-run for {longest:.2f} s (at most {p.max_gap_s:g} s)")
        for i, j in gaps:
            why = _unbridged(track, p, i, j)
            if why:
                return reject(f"the video has no frames for {t[j] - t[i]:.2f} s mid-run (dropped frames?) "
                              f"and {why}; at most {p.max_gap_s:g} s without the marker ([analysis] "
                              "max_gap_s) unless the drive bridges the gap")
        motion = replace(motion, bridged_s=float(sum(t[j] - t[i] for i, j in gaps)))
    # A cut can fall in frames without the marker: the tracker looks for a lost marker only as far as
    # a hand can have carried it, so one that jumped across the image is found again a few frames
    # late, and the step from the last sighting to the next spans the gap. The carry-backs above
    # are judged first, so that a hand that hid the marker is still named as one.
    leap = _jump(track, m0 - 1, m1 + 1, across_gaps=True)
    if leap is not None and leap[2] > p.max_drive_speed_mm_s:
        at_s, step_mm, v, gap_s = leap
        return reject(f"the marker was {step_mm:.0f} mm away when next seen, {gap_s:.2f} s later at "
                      f"{at_s:.2f} s ({v:.0f} mm/s, faster than a drive): a cut in the video (recordings "
                      "joined?), not a motion")
    if np.hypot(stop.x_mm - start.x_mm, stop.y_mm - start.y_mm) < p.min_travel_mm and abs(turned) < 0.05:
        return reject(f"no net motion (under {p.min_travel_mm:g} mm): a nudge, not a run")
    for name, (i0, i1) in (("before", rest_a), ("after", rest_b)):
        dur = float(t[i1 - 1] - t[i0])
        if dur < p.min_rest_s:
            return reject(f"rest {name} the run too short ({dur:.1f} s, at least {p.min_rest_s:g} s)")
    return motion


def _jump(track: Track, i0: int, i1: int, *,
          across_gaps: bool = False) -> tuple[float, float, float, float] | None:
    """The fastest step between consecutive frames i0..i1 that both saw the marker (with
    ``across_gaps``: between consecutive sightings, frames without the marker between them), as
    (time s, step mm, speed mm/s, time between the two s); None without three such steps. The
    positions are the median of three sightings first: a tracking glitch in one frame is not a
    step, the robot being elsewhere is."""
    t, x, y, seen = track.t_s[i0:i1], track.x_mm[i0:i1], track.y_mm[i0:i1], track.seen[i0:i1]
    idx = np.flatnonzero(seen)
    both = idx[:-1] if across_gaps else np.flatnonzero(seen[:-1] & seen[1:])
    nxt = idx[1:] if across_gaps else both + 1
    if both.size < 3:
        return None
    def smooth(v: Array) -> Array:
        out = v.copy()
        out[idx[1:-1]] = np.median(np.stack([v[idx[:-2]], v[idx[1:-1]], v[idx[2:]]]), axis=0)
        return out
    xs, ys = smooth(x), smooth(y)
    step = np.hypot(xs[nxt] - xs[both], ys[nxt] - ys[both])
    dt = np.maximum(t[nxt] - t[both], 1e-6)
    k = int(np.argmax(step / dt))
    return float(t[nxt[k]]), float(step[k]), float(step[k] / dt[k]), float(dt[k])


def longest_gap_s(t: Array, seen: NDArray[np.bool_], i0: int, i1: int) -> float:
    """Longest time without the marker between frames i0 and i1 (both seen), in seconds."""
    idx = np.flatnonzero(seen[i0:i1 + 1]) + i0
    return float(np.max(np.diff(t[idx]))) if idx.size >= 2 else float(t[i1] - t[i0])


def _dropped_gaps(t: Array, seen: NDArray[np.bool_], i0: int, i1: int,
                  max_gap_s: float) -> list[tuple[int, int]] | None:
    """The gaps longer than ``max_gap_s`` between seen frames i0 and i1, as (before, after) index
    pairs, when every one of them is frames missing from the video; None when any is a marker the
    tracker lost in frames that are there."""
    idx = np.flatnonzero(seen[i0:i1 + 1]) + i0
    long = np.flatnonzero(np.diff(t[idx]) > max_gap_s)
    gaps = [(int(idx[k]), int(idx[k + 1])) for k in long]
    # Frames there but without the marker count against the gap; a few at its edges are allowed.
    if any(j - i > 1 and t[j] - t[i] - float(np.max(np.diff(t[i:j + 1]))) > max_gap_s for i, j in gaps):
        return None
    return gaps


def _step_across(t: Array, values: Array, after: NDArray[np.bool_], t_from: float, t_to: float
                 ) -> tuple[Array, Array, Array]:
    """A smooth cubic in time through samples on both sides of a gap, plus a step at the gap.

    ``values``: (n, k) samples, ``after``: which lie after the gap. Returns the step (k), what
    the smooth part changes by from ``t_from`` to ``t_to`` (k), and the residuals' standard
    deviation (k). The step is how far the samples after the gap are off the drive's path.
    """
    mid, half = 0.5 * (t[0] + t[-1]), max(0.5 * float(t[-1] - t[0]), 1e-9)
    u = (t - mid) / half
    design = np.column_stack([np.ones_like(u), u, u**2, u**3, after.astype(np.float64)])
    coef, *_ = np.linalg.lstsq(design, values, rcond=None)
    resid = values - design @ coef
    ua, ub = (t_from - mid) / half, (t_to - mid) / half
    smooth = (ub - ua) * coef[1] + (ub**2 - ua**2) * coef[2] + (ub**3 - ua**3) * coef[3]
    dof = max(t.size - design.shape[1], 1)
    return coef[4], smooth, np.sqrt(np.sum(resid**2, axis=0) / dof)


def _unbridged(track: Track, p: SegmentParams, i: int, j: int) -> str:
    """Why the gap without frames between seen frames i and j is not the drive going on ("" when
    it is): too long, too few frames either side to follow the drive, or the robot reappearing off
    the path a smooth drive through ``window_s`` either side gives, by more than ``min_travel_mm``
    or ``lateral_ratio`` of the way (the share of the speed the sideways test allows)."""
    t = track.t_s
    gap = float(t[j] - t[i])
    if gap > p.max_dropped_s:
        return f"that is longer than can be bridged ([analysis] max_dropped_s = {p.max_dropped_s:g})"
    seen = track.seen
    sel = np.flatnonzero(seen & (t >= t[i] - p.window_s) & (t <= t[j] + p.window_s))
    after = t[sel] >= t[j]
    if np.count_nonzero(after) < 3 or np.count_nonzero(~after) < 3 or sel.size < 8:
        return "too few frames on one side of it to follow the drive across"
    heading = np.unwrap(track.heading_rad[sel])
    step, smooth, sd = _step_across(t[sel], np.column_stack([track.x_mm[sel], track.y_mm[sel], heading]),
                                    after, float(t[i]), float(t[j]))
    off_mm = float(np.hypot(step[0], step[1]))
    allowed_mm = max(p.min_travel_mm, p.lateral_ratio * float(np.hypot(smooth[0], smooth[1])))
    if off_mm > allowed_mm:
        return (f"the robot came out of it {off_mm:.0f} mm from where its drive would have taken it "
                f"(at most {allowed_mm:.0f} mm)")
    allowed_rad = max(5 * float(sd[2]), p.lateral_ratio * abs(float(smooth[2])), _HEADING_WOBBLE_RAD)
    if abs(float(step[2])) > allowed_rad:
        return (f"the heading came out of it {np.degrees(abs(float(step[2]))):.1f} deg off the turn the "
                f"drive on both sides gives (at most {np.degrees(allowed_rad):.1f} deg)")
    return ""


def _dt(t: Array) -> float:
    return float(np.median(np.diff(t))) if t.size > 1 else 0.0
