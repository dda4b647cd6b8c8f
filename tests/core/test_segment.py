"""Run extraction on synthetic tracks whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from station.core.errors import InvalidValueError
from station.core.segment import SegmentParams, Track, extract_motions

NOISE_MM = 0.05


# Where the camera's foot is on the floor, and how far above the marker's plane the camera is: a
# marker lifted by L is mapped onto its plane (p - foot) L / (ABOVE_MM - L) further out.
FOOT_MM = np.array([-700.0, -300.0])
ABOVE_MM = 2375.0


def _track(pieces: list[tuple[float, str, float]], *, fps: float = 30.0, seed: int = 0) -> Track:
    """pieces: (duration_s, what, value): rest; drive at value mm/s along x; lift to value mm
    (seen as the station sees it: moved away from the camera's foot as well as larger); side at
    value mm/s along y; lost for the duration."""
    rng = np.random.default_rng(seed)
    t, x, y, lift = [], [], [], []
    pos = np.zeros(2)
    now = 0.0
    for duration, what, value in pieces:
        n = round(duration * fps)
        for _ in range(n):
            now += 1 / fps
            step = value / fps
            if what == "drive":
                pos = pos + np.array([step, 0.0])
            elif what == "side":
                pos = pos + np.array([0.0, step])
            t.append(now)
            lost = what == "lost"
            seen = pos + (pos - FOOT_MM) * value / (ABOVE_MM - value) if what == "lift" else pos
            x.append(np.nan if lost else seen[0] + rng.normal(0, NOISE_MM))
            y.append(np.nan if lost else seen[1] + rng.normal(0, NOISE_MM))
            lift.append(value if what == "lift" else rng.normal(0, 0.5))
    heading = np.where(np.isnan(x), np.nan, rng.normal(0, 1e-4, len(x)))
    return Track(np.array(t), np.array(x), np.array(y), heading, np.array(lift))


@pytest.mark.parametrize(("speed_mm_s", "fps"), [(2.0, 30.0), (2.0, 10.0), (200.0, 30.0), (2000.0, 30.0)])
def test_a_run_is_found_from_the_seed_robot_speed_to_2_m_s(speed_mm_s: float, fps: float) -> None:
    duration = 150.0 if speed_mm_s < 10 else 0.75
    tr = _track([(3.0, "rest", 0), (duration, "drive", speed_mm_s), (3.0, "rest", 0)], fps=fps)
    length = round(duration * fps) * speed_mm_s / fps
    motions = extract_motions(tr, SegmentParams())
    assert len(motions) == 1 and motions[0].is_run, motions
    m = motions[0]
    assert m.start is not None and m.stop is not None
    assert m.stop.x_mm - m.start.x_mm == pytest.approx(length, abs=0.1)
    assert m.start.sigma_mm < 0.02
    assert 2.0 < m.t_start_s < 3.6


def test_rest_with_noise_is_not_motion() -> None:
    tr = _track([(20.0, "rest", 0)])
    assert extract_motions(tr, SegmentParams()) == []


@pytest.mark.parametrize(("middle", "reason"), [
    ([(0.5, "lift", 80.0), (2.0, "lost", 0), (0.5, "lift", 80.0)], "carry-back: lifted"),
    ([(2.0, "side", 150.0)], "carry-back: moved sideways"),
    ([(1.0, "drive", 3000.0)], "faster than a drive"),
    ([(2.0, "drive", 200.0), (1.0, "lost", 0), (2.0, "drive", 200.0)], "marker lost mid-run for 1.0"),
    ([(3.0, "lost", 0)], "carry-back: marker hidden"),
])
def test_motions_that_are_not_runs_say_why(middle: list[tuple[float, str, float]], reason: str) -> None:
    tr = _track([(3.0, "rest", 0), *middle, (3.0, "rest", 0)])
    motions = extract_motions(tr, SegmentParams())
    assert len(motions) == 1 and not motions[0].is_run
    assert reason in motions[0].reason


def test_a_rest_little_longer_than_the_window_is_found_whole() -> None:
    # The windowed speed sees a robot as moving for half a window after it stops: of a 1.2 s rest
    # with a 1 s window it would leave 0.2 s, under min_rest_s. The frames say it stood still.
    tr = _track([(3.0, "rest", 0), (2.0, "drive", 200.0), (1.2, "rest", 0), (2.0, "drive", -200.0),
                 (3.0, "rest", 0)], seed=3)
    motions = extract_motions(tr, SegmentParams(window_s=1.0))
    assert [m.is_run for m in motions] == [True, True], [m.reason for m in motions]
    first, second = motions
    assert first.stop is not None and second.start is not None
    assert first.stop.t_to_s - first.stop.t_from_s > 0.45         # the rest, less its settling
    assert first.stop.t_from_s == pytest.approx(5.0 + 0.3, abs=0.05)   # from the stop, less settle_s
    assert second.start.t_to_s == pytest.approx(6.2 - 0.3, abs=0.05)


def test_a_track_that_breathes_with_a_flickering_light_still_rests() -> None:
    # A flickering light moves a dim marker's edges, and its tracked position by some 0.3 mm,
    # slowly (a beat under a hertz): over a 1 s window a robot standing still seems to move at
    # up to 1 mm/s, above rest_speed_mm_s, while second differences see only the frame jitter.
    tr = _track([(3.0, "rest", 0), (2.0, "drive", 200.0), (2.5, "rest", 0), (2.0, "drive", -200.0),
                 (3.0, "rest", 0)], seed=5)
    breath = 0.3 * np.sin(2 * np.pi * 0.7 * tr.t_s)
    tr = Track(tr.t_s, tr.x_mm + breath, tr.y_mm + 0.6 * breath, tr.heading_rad, tr.lift_mm)
    motions = extract_motions(tr, SegmentParams())
    assert [m.is_run for m in motions] == [True, True], [m.reason for m in motions]


def test_one_frame_that_looks_lifted_does_not_make_a_run_a_carry() -> None:
    # A dim or blurred frame can make the marker look 0.5 % larger: 12 mm of lift at 2.4 m.
    tr = _track([(3.0, "rest", 0), (2.0, "drive", 200.0), (3.0, "rest", 0)])
    lift = tr.lift_mm.copy()
    lift[np.flatnonzero(tr.t_s > 4.0)[0]] = 20.0
    (motion,) = extract_motions(Track(tr.t_s, tr.x_mm, tr.y_mm, tr.heading_rad, lift), SegmentParams())
    assert motion.is_run, motion.reason


@pytest.mark.parametrize("where", ["start", "stop"])
def test_a_rest_whose_marker_reads_large_is_a_rest_and_its_run_is_kept(where: str) -> None:
    # A dark video's encoder gives the first second (or a stretch before a refresh) a marker 0.6 %
    # larger than the others: 15 mm of apparent lift, held, while the robot stands on the floor,
    # and into the first frames of the drive out of it. That is not a hand: nothing rose.
    tr = _track([(1.5, "rest", 0), (2.0, "drive", 200.0), (2.0, "rest", 0), (2.0, "drive", 200.0),
                 (1.5, "rest", 0)])
    lift = tr.lift_mm.copy()
    biased = tr.t_s < 1.8 if where == "start" else tr.t_s > tr.t_s[-1] - 1.8
    lift[biased] += 15.0
    motions = extract_motions(Track(tr.t_s, tr.x_mm, tr.y_mm, tr.heading_rad, lift), SegmentParams())
    assert [m.is_run for m in motions] == [True, True], [m.reason for m in motions]
    # The same 15 mm, risen mid-drive and held to the next rest, is a lift: a hand raised it.
    carried = tr.lift_mm.copy()
    carried[(tr.t_s > 2.6) & (tr.t_s < 3.5)] += 40.0
    first, _ = extract_motions(Track(tr.t_s, tr.x_mm, tr.y_mm, tr.heading_rad, carried), SegmentParams())
    assert not first.is_run and "carry-back: lifted about 40 mm" in first.reason


def test_too_short_a_rest_is_not_a_run() -> None:
    tr = _track([(3.0, "rest", 0), (2.0, "drive", 200.0), (2.0, "rest", 0), (2.0, "drive", 200.0),
                 (3.0, "rest", 0)])
    assert [m.is_run for m in extract_motions(tr, SegmentParams())] == [True, True]
    motions = extract_motions(tr, SegmentParams(min_rest_s=2.5))
    assert [m.is_run for m in motions] == [False, False]
    assert all("too short" in m.reason for m in motions)


def test_params_are_checked() -> None:
    with pytest.raises(InvalidValueError, match="window_s must be positive"):
        SegmentParams(window_s=0)


def test_frames_missing_from_the_video_are_named_as_such() -> None:
    tr = _track([(3.0, "rest", 0), (2.0, "drive", 200.0), (1.0, "lost", 0), (2.0, "drive", 200.0),
                 (3.0, "rest", 0)])
    keep = ~np.isnan(tr.x_mm) | (tr.t_s < 4.0)   # the lost second's frames were never recorded
    dropped = Track(tr.t_s[keep], tr.x_mm[keep], tr.y_mm[keep], tr.heading_rad[keep], tr.lift_mm[keep])
    (m,) = extract_motions(dropped, SegmentParams(max_gap_s=0.5))
    assert not m.is_run and "the video has no frames for 1.0" in m.reason and "dropped frames" in m.reason


def _without_frames(tr: Track, t0: float, t1: float) -> Track:
    keep = (tr.t_s < t0) | (tr.t_s >= t1)
    return Track(tr.t_s[keep], tr.x_mm[keep], tr.y_mm[keep], tr.heading_rad[keep], tr.lift_mm[keep])


@pytest.mark.parametrize("gap_s", [0.53, 1.5])
def test_a_drive_across_frames_the_recording_dropped_is_still_a_run(gap_s: float) -> None:
    whole = _track([(3.0, "rest", 0), (5.0, "drive", 200.0), (3.0, "rest", 0)])
    (truth,) = extract_motions(whole, SegmentParams())
    (m,) = extract_motions(_without_frames(whole, 5.0, 5.0 + gap_s), SegmentParams())
    assert m.is_run, m.reason
    assert m.bridged_s == pytest.approx(gap_s, abs=0.05)
    assert m.stop is not None and truth.stop is not None and m.stop.x_mm == truth.stop.x_mm
    assert truth.bridged_s == 0.0


def test_a_robot_that_comes_out_of_a_frame_gap_off_its_path_is_not_bridged() -> None:
    tr = _track([(3.0, "rest", 0), (2.0, "drive", 200.0), (0.5, "side", 300.0), (2.0, "drive", 200.0),
                 (3.0, "rest", 0)])
    (m,) = extract_motions(_without_frames(tr, 5.0, 5.5), SegmentParams())
    assert not m.is_run and "dropped frames" in m.reason
    assert "from where its drive would have taken it" in m.reason


def test_a_frame_gap_longer_than_can_be_bridged_is_said_so() -> None:
    tr = _track([(3.0, "rest", 0), (8.0, "drive", 200.0), (3.0, "rest", 0)])
    (m,) = extract_motions(_without_frames(tr, 5.0, 7.5), SegmentParams())
    assert not m.is_run and "max_dropped_s = 2" in m.reason


def test_a_robot_turned_round_in_a_frame_gap_is_not_bridged() -> None:
    tr = _without_frames(_track([(3.0, "rest", 0), (5.0, "drive", 200.0), (3.0, "rest", 0)]), 5.0, 5.5)
    turned = np.where(tr.t_s >= 5.5, tr.heading_rad + np.radians(8.0), tr.heading_rad)
    (m,) = extract_motions(Track(tr.t_s, tr.x_mm, tr.y_mm, turned, tr.lift_mm), SegmentParams())
    assert not m.is_run and "the heading came out of it 8.0 deg off" in m.reason


def test_a_noisy_marker_size_is_not_taken_for_a_lift_but_a_carry_still_is() -> None:
    tr = _track([(3.0, "rest", 0), (3.0, "drive", 200.0), (3.0, "rest", 0)])
    noisy = np.random.default_rng(5).normal(0, 4.0, tr.t_s.size)   # a dark image's size scatter
    (m,) = extract_motions(Track(tr.t_s, tr.x_mm, tr.y_mm, tr.heading_rad, noisy), SegmentParams())
    assert m.is_run, m.reason
    carried = _track([(3.0, "rest", 0), (0.5, "lift", 80.0), (2.0, "lost", 0), (0.5, "lift", 80.0),
                      (3.0, "rest", 0)])
    lift = carried.lift_mm + np.random.default_rng(6).normal(0, 4.0, carried.t_s.size)
    (c,) = extract_motions(Track(carried.t_s, carried.x_mm, carried.y_mm, carried.heading_rad, lift),
                           SegmentParams())
    assert not c.is_run and "carry-back: lifted" in c.reason


def test_a_marker_printed_larger_than_typed_still_tells_runs_from_carries() -> None:
    # 4 % larger than size_mm at 3 m: about 110 mm of apparent lift on the floor already.
    def on_floor(tr: Track) -> Track:
        return Track(tr.t_s, tr.x_mm, tr.y_mm, tr.heading_rad, tr.lift_mm + 110.0)
    (run,) = extract_motions(on_floor(_track([(3.0, "rest", 0), (3.0, "drive", 200.0), (3.0, "rest", 0)])),
                             SegmentParams())
    assert run.is_run, run.reason
    (carry,) = extract_motions(on_floor(_track([(3.0, "rest", 0), (0.5, "lift", 80.0), (2.0, "lost", 0),
                                                (0.5, "lift", 80.0), (3.0, "rest", 0)])), SegmentParams())
    assert not carry.is_run and "lifted about 80 mm" in carry.reason


def _jumped(tr: Track, at_s: float, dx_mm: float) -> Track:
    """The track with everything from ``at_s`` on moved by ``dx_mm``: two recordings joined."""
    x = np.where(tr.t_s >= at_s, tr.x_mm + dx_mm, tr.x_mm)
    return Track(tr.t_s, x, tr.y_mm, tr.heading_rad, tr.lift_mm)


def test_a_jump_between_two_frames_is_a_cut_not_a_run() -> None:
    tr = _jumped(_track([(3.0, "rest", 0), (3.0, "rest", 0)]), 3.0, -1500.0)
    (motion,) = extract_motions(tr, SegmentParams())
    assert not motion.is_run and "jumped 1500 mm" in motion.reason and "cut in the video" in motion.reason


def test_a_cut_in_frames_without_the_marker_is_still_a_cut() -> None:
    # Recordings joined, the marker found again only 0.4 s after the join (under max_gap_s): no two
    # adjacent frames show the jump.
    tr = _jumped(_track([(3.0, "rest", 0), (0.4, "lost", 0), (3.0, "rest", 0)]), 3.2, -1500.0)
    (motion,) = extract_motions(tr, SegmentParams())
    assert not motion.is_run and "1500 mm away when next seen" in motion.reason
    assert "cut in the video" in motion.reason
    # A drive across the same hidden frames is a run: the gap is bridged at a drive's speed.
    (run,) = extract_motions(_track([(3.0, "rest", 0), (1.0, "drive", 200.0), (0.4, "lost", 0),
                                     (1.0, "drive", 200.0), (3.0, "rest", 0)]), SegmentParams())
    assert run.is_run, run.reason


def test_one_frame_of_a_run_off_its_path_does_not_make_it_a_cut() -> None:
    tr = _track([(3.0, "rest", 0), (2.0, "drive", 300.0), (3.0, "rest", 0)])
    glitch = np.flatnonzero(tr.t_s > 4.0)[0]
    x = tr.x_mm.copy()
    x[glitch] += 150.0          # one frame 150 mm off: 4500 mm/s out and back
    (motion,) = extract_motions(Track(tr.t_s, x, tr.y_mm, tr.heading_rad, tr.lift_mm), SegmentParams())
    assert motion.is_run, motion.reason


def test_an_omni_robot_drives_sideways_but_is_still_carried_when_lifted() -> None:
    side = _track([(3.0, "rest", 0), (2.0, "side", 150.0), (3.0, "rest", 0)])
    (m,) = extract_motions(side, SegmentParams(), holonomic=True)
    assert m.is_run, m.reason
    lifted = _track([(3.0, "rest", 0), (0.5, "lift", 80.0), (2.0, "side", 150.0), (0.5, "lift", 80.0),
                     (3.0, "rest", 0)])
    (m,) = extract_motions(lifted, SegmentParams(), holonomic=True)
    assert "carry-back: lifted" in m.reason
    fast = _track([(3.0, "rest", 0), (1.0, "side", 3000.0), (3.0, "rest", 0)])
    assert "faster than a drive" in extract_motions(fast, SegmentParams(), holonomic=True)[0].reason


def test_the_stops_on_the_way_of_a_run_are_found_and_its_end_rests_are_not() -> None:
    """Two legs with a 0.5 s pause between them, as a square's corner: one stop, where the first
    leg ended; the rests before and after the run are not stops on its way."""
    tr = _track([(3.0, "rest", 0), (2.0, "drive", 200.0), (0.5, "rest", 0), (2.0, "side", 150.0),
                 (3.0, "rest", 0)])
    (m,) = extract_motions(tr, SegmentParams(), holonomic=True)
    assert m.is_run, m.reason
    (stop,) = m.pauses
    assert stop[:2] == pytest.approx((400.0, 0.0), abs=0.2)
    one_leg = _track([(3.0, "rest", 0), (2.0, "drive", 200.0), (3.0, "rest", 0)])
    assert extract_motions(one_leg, SegmentParams())[0].pauses == ()


def test_a_noisy_track_at_rest_is_one_rest_not_many() -> None:
    # A dark, noisy 10 fps video: 0.5 mm of jitter a frame moves the windowed speed of a robot
    # standing still by ~0.8 mm/s, above the clean threshold (0.5 mm/s) one frame in two.
    from dataclasses import replace

    from station.core.segment import jitter_limits

    tr = _track([(2.0, "rest", 0), (2.5, "drive", 200.0), (2.5, "rest", 0), (2.5, "drive", 200.0),
                 (2.5, "rest", 0)], fps=10.0)
    rng = np.random.default_rng(3)
    noisy = replace(tr, x_mm=tr.x_mm + rng.normal(0.0, 0.5, tr.t_s.size),
                    y_mm=tr.y_mm + rng.normal(0.0, 0.5, tr.t_s.size))
    p = SegmentParams()
    v_rest, _ = jitter_limits(noisy, p.window_s)
    assert 2.0 < v_rest < 6.0                      # 4 sigma of 0.5 * sqrt(2) / (0.1 * 9.1) mm/s
    motions = extract_motions(noisy, p)
    assert [m.is_run for m in motions] == [True, True], [m.reason for m in motions]


def _breathing(tr: Track, amplitude_mm: float, hz: float = 1.7) -> Track:
    """The track under a flickering light: the marker's edges breathe with it, and its centre
    sways by ``amplitude_mm`` along x at the flicker's beat."""
    from dataclasses import replace

    return replace(tr, x_mm=tr.x_mm + amplitude_mm * np.sin(2 * np.pi * hz * tr.t_s))


def test_a_rest_that_sways_with_a_flickering_light_is_one_rest() -> None:
    pieces = [(2.0, "rest", 0), (2.5, "drive", 200.0), (2.5, "rest", 0), (2.5, "drive", 200.0),
              (2.5, "rest", 0)]
    tr = _breathing(_track(pieces, fps=15.0), 0.5)
    motions = extract_motions(tr, SegmentParams())
    assert [m.is_run for m in motions] == [True, True], [m.reason for m in motions]


def test_a_nudge_still_splits_a_rest() -> None:
    # The operator knocks the resting robot 3 mm sideways: two rests, and no run between them.
    pieces = [(2.0, "rest", 0), (0.2, "side", 15.0), (2.0, "rest", 0)]
    (m,) = extract_motions(_track(pieces, fps=15.0), SegmentParams())
    assert not m.is_run and "nudge" in m.reason
