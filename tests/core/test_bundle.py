"""Session self-calibration on synthetic evidence with a known answer.

A lens calibrated from a board held near the image centre is biased (fx 1.5 % low, the
principal point 9 px off); the session's floor markers and the robot marker's rests on a second
plane must bring it back, and the reported uncertainty must cover what is left.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from station.core.bundle import (
    INTRINSIC_NAMES,
    BoardView,
    Evidence,
    FloorMarkerSeen,
    RestSeen,
    _Problem,
    bootstrap,
    holds,
    refine,
    spread_of_displacement_mm,
)
from station.core.camera import Camera, Intrinsics, Pose, plane_mapping_error
from station.core.errors import NotEnoughDataError
from station.core.marker import marker_corners_xy

TRUE = Camera(Intrinsics(1280, 720, 915.0, 915.0, 643.7, 356.4, (-0.25, 0.08, 0.0006, -0.0004, -0.012)),
              Pose.look_at(np.array([100.0, -150.0, 2600.0]), np.array([0.0, 0.0, 0.0])))
HEIGHT, SIZE = 225.0, 100.0


def _lazy_lens() -> Intrinsics:
    k = TRUE.intrinsics
    return replace(k, fx=k.fx * 0.985, fy=k.fy * 0.986, cx=k.cx + 8.0, cy=k.cy - 4.0,
                   dist=(-0.235, *k.dist[1:]))


def _pnp(k: Intrinsics, obj: np.ndarray, px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ok, rvec, tvec = cv2.solvePnP(obj, px, k.matrix, k.dist_array, flags=cv2.SOLVEPNP_SQPNP)
    assert ok
    return rvec.ravel(), tvec.ravel()


def _evidence(rng: np.random.Generator, k: Intrinsics, *, rests: bool = True, noise_px: float = 0.15,
              tape_mm: float = 0.3) -> tuple[Evidence, Camera]:
    # Eight floor markers across the floor, surveyed to tape accuracy.
    floor, obj, img = [], [], []
    for i, (x, y) in enumerate((x, y) for x in (-1300.0, -450.0, 450.0, 1300.0) for y in (-650.0, 650.0)):
        true_xy = marker_corners_xy(x, y, 0.1 * i, 150.0)
        typed = true_xy + rng.normal(0, tape_mm, 2)
        px = TRUE.project(np.column_stack([true_xy, np.zeros(4)])) + rng.normal(0, noise_px / 5, (4, 2))
        floor.append(FloorMarkerSeen(i, np.column_stack([typed, np.zeros(4)]), px, 25))
        obj.append(np.column_stack([typed, np.zeros(4)]))
        img.append(px)
    rvec, tvec = _pnp(k, np.concatenate(obj), np.concatenate(img))
    start = Camera(k, Pose.from_rvec_tvec(rvec, tvec))
    # The robot's rests along its runs, on the plane z = h.
    seen = []
    for x in np.linspace(-1100.0, 1100.0, 12):
        for y in (-250.0, 250.0):
            corners = marker_corners_xy(x, y, rng.uniform(-0.3, 0.3), SIZE)
            px = TRUE.project(np.column_stack([corners, np.full(4, HEIGHT)]))
            seen.append(RestSeen(px + rng.normal(0, noise_px / 6, (4, 2)), 40))
    # Six views of a board held near the image centre, barely tilted: the lazy clip.
    grid = np.array([[i * 30.0, j * 30.0, 0.0] for j in range(6) for i in range(9)])
    views = []
    for _ in range(6):
        rot = Pose.look_at(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])).rotation
        tilt = cv2.Rodrigues(rng.normal(0, 0.15, 3))[0]
        r_board = tilt @ rot.T @ rot   # near fronto-parallel
        t_board = np.array([rng.uniform(-80, 80) - 120, rng.uniform(-60, 60) - 75, rng.uniform(700, 900)])
        cam_pts = grid @ r_board.T + t_board
        px = Camera(TRUE.intrinsics, Pose(np.eye(3), np.zeros(3))).project(cam_pts)
        px += rng.normal(0, noise_px, px.shape)
        views.append(BoardView(grid, px, *_pnp(k, grid, px)))
    ev = Evidence(tuple(views), tuple(floor), tuple(seen) if rests else (), SIZE, HEIGHT,
                  floor_sigma_mm=tape_mm)
    return ev, start


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_session_brings_a_lazy_lens_back(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ev, start = _evidence(rng, _lazy_lens())
    before = plane_mapping_error(start, TRUE, HEIGHT, margin=0.1)
    result = refine(ev, start)
    k, t = result.camera.intrinsics, TRUE.intrinsics
    after = plane_mapping_error(result.camera, TRUE, HEIGHT, margin=0.1)
    rms_before, rms_after = np.sqrt(np.mean(before**2)), np.sqrt(np.mean(after**2))
    assert rms_before > 2.0            # the lazy lens is millimetres off
    # What is left is mostly the camera's lateral position, which the lazy views' principal
    # point leaves loose (each rest has its own pose, so rests cannot pin it): the uncertainty
    # reported says so (next test).
    assert rms_after < 1.0 and rms_after < rms_before / 2, (k, rms_after)
    # f and the camera's height trade along the ambiguity one plane leaves: the robot marker's
    # size is a soft prior (its print is known to 0.2 %), so fx is held loosely; the mapping at
    # the marker's height, which is what a run measures, is asserted above.
    assert k.fx == pytest.approx(t.fx, rel=1e-2) and k.fy == pytest.approx(t.fy, rel=1e-2)
    assert abs(k.cx - t.cx) < 3.0 and abs(k.cy - t.cy) < 3.0
    assert set(result.n) == {"board", "floor", "rest"}
    assert result.sigma_px["board"] == pytest.approx(0.15, rel=0.3)   # each source's noise, estimated


def test_the_reported_mapping_uncertainty_covers_the_error() -> None:
    inside, total = 0, 0
    for seed in range(4):
        rng = np.random.default_rng(100 + seed)
        ev, start = _evidence(rng, _lazy_lens())
        result = refine(ev, start)
        us, vs = np.meshgrid(np.arange(200.0, 1080.0, 80.0), np.arange(120.0, 600.0, 80.0))
        px = np.column_stack([us.ravel(), vs.ravel()])
        got, want = result.camera.pixels_to_plane(px, HEIGHT), TRUE.pixels_to_plane(px, HEIGHT)
        err = np.linalg.norm(got - want, axis=1)
        sigma = result.mapping_sigma_mm(px, HEIGHT)
        assert np.all(sigma > 0) and np.all(sigma < 2.0)
        inside += int(np.sum(err <= 2 * sigma))
        total += err.size
    assert inside / total >= 0.9, inside / total


def test_a_second_plane_pins_the_focal_length_down() -> None:
    rng = np.random.default_rng(7)
    ev, start = _evidence(rng, _lazy_lens())
    with_rests = refine(ev, start)
    floor_only = refine(replace(ev, rests=()), start)
    assert with_rests.std("fx") < floor_only.std("fx")


def test_too_little_evidence_is_refused() -> None:
    ev = Evidence(floor=(FloorMarkerSeen(0, np.zeros((4, 3)), np.zeros((4, 2)), 1),))
    with pytest.raises(NotEnoughDataError, match="equations for"):
        refine(ev, TRUE)


def test_without_board_views_the_lens_prior_carries_what_the_session_cannot() -> None:
    rng = np.random.default_rng(11)
    ev, start = _evidence(rng, TRUE.intrinsics)
    # The true lens, stated to within 0.3 % and 2 px: the floor and the rests must not pull it off.
    prior = (3.0, 3.0, 2.0, 2.0, 0.01, 0.01, 0.001, 0.001, 0.01)
    result = refine(replace(ev, views=(), lens_sigma=prior), start, free=("fx", "fy", "cx", "cy", "k1", "k2"))
    err = plane_mapping_error(result.camera, TRUE, HEIGHT, margin=0.1)
    assert np.sqrt(np.mean(err**2)) < 0.3
    assert result.std("cx") < 2.0   # the prior bounds what the session leaves loose


def test_the_bootstrap_agrees_with_the_covariance_when_the_noise_is_what_the_model_says() -> None:
    # Independent corner noise, as the analytic covariance assumes: the spread of the resampled
    # fits must then tell the same story (it is the check of the model on real video, where the
    # noise is not independent).
    rng = np.random.default_rng(21)
    ev, start = _evidence(rng, _lazy_lens(), noise_px=0.3)
    fit = refine(ev, start)
    ends = fit.camera.project(np.array([[x, y, HEIGHT] for x, y in ((-900, -200), (100, 200), (-400, 0))]))
    stops = fit.camera.project(np.array([[x, y, HEIGHT] for x, y in ((100, -200), (1100, 200), (600, 0))]))
    analytic = fit.displacement_sigma_mm(ends, stops, HEIGHT)
    cameras = bootstrap(ev, fit, replicates=25, seed=1)
    assert len(cameras) == 25
    spread = spread_of_displacement_mm(cameras, fit.camera, ends, stops, HEIGHT)
    assert np.all(spread > 0)
    ratio = spread / analytic
    assert np.all((ratio > 0.5) & (ratio < 2.0)), (analytic, spread)


def test_frames_of_one_held_board_pose_are_one_hold() -> None:
    grid = np.array([[i * 30.0, j * 30.0, 0.0] for j in range(3) for i in range(4)])
    rng = np.random.default_rng(0)
    views = []
    for place in (np.array([0.0, 0.0, 800.0]), np.array([150.0, 0.0, 800.0]), np.array([0.0, 0.0, 800.0])):
        for _ in range(3):   # a hand's tremor: a millimetre and a fraction of a degree
            tremor = rng.normal(0, 0.005, 3), place + rng.normal(0, 1.0, 3)
            views.append(BoardView(grid, np.zeros((12, 2)), *tremor))
    views.append(BoardView(grid, np.zeros((12, 2)), np.array([0.2, 0.0, 0.0]), np.array([0.0, 0.0, 800.0])))
    assert holds(views) == [[0, 1, 2, 6, 7, 8], [3, 4, 5], [9]]


def _held(ev: Evidence, k: Intrinsics, rng: np.random.Generator, *, frames: int, own_px: float,
          shared_px: float) -> Evidence:
    """``ev`` with each board view held for ``frames`` frames: a hand's tremor moves the board a
    millimetre, each frame has its own corner noise and the hold's frames share more of it."""
    camera = Camera(TRUE.intrinsics, Pose(np.eye(3), np.zeros(3)))
    views = []
    for v in ev.views:
        rot, t = cv2.Rodrigues(np.asarray(v.rvec, dtype=np.float64))[0], np.ravel(v.tvec_mm)
        shared = rng.normal(0, shared_px, v.pixels.shape)
        for _ in range(frames):
            t_frame = t + rng.normal(0, 0.3, 3)
            own = rng.normal(0, own_px, v.pixels.shape)
            px = camera.project(v.points_mm @ rot.T + t_frame) + shared + own
            views.append(BoardView(v.points_mm, px, *_pnp(k, v.points_mm, px)))
    return replace(ev, views=tuple(views))


def test_a_holds_frames_count_as_what_they_share_not_as_independent_views() -> None:
    # Six holds of eight frames, each frame with 0.04 px of its own noise and 0.06 px its hold
    # shares: the fit tells the two apart, and the lens is as uncertain as six views with the
    # noise of a hold's mean, not as 48 independent views.
    rng = np.random.default_rng(5)
    ev, start = _evidence(rng, _lazy_lens())
    held = _held(ev, start.intrinsics, rng, frames=8, own_px=0.04, shared_px=0.06)
    assert [len(h) for h in holds(held.views)] == [8] * 6
    fit = refine(held, start)
    assert fit.sigma_px["board"] == pytest.approx(0.04, rel=0.25)
    assert fit.sigma_px["board_hold"] == pytest.approx(0.06, rel=0.35)
    naive = refine(held, start, sigma_px={**fit.sigma_px, "board": fit.rms_px["board"], "board_hold": 0.0})
    mean_px = float(np.hypot(0.06, 0.04 / 8**0.5))   # the noise of a hold's mean
    one_each = _held(ev, start.intrinsics, rng, frames=1, own_px=0.0, shared_px=mean_px)
    single = refine(one_each, start, sigma_px={**fit.sigma_px, "board": mean_px, "board_hold": 0.0})
    for name in ("fx", "cx", "k1"):
        assert fit.std(name) == pytest.approx(single.std(name), rel=0.3), name
    assert fit.std("fx") > 1.5 * naive.std("fx")


def test_what_a_run_would_inherit_with_better_knowledge_is_what_a_refit_with_it_gives() -> None:
    # The what-ifs are read off the one fit's Jacobian (a prior's rows weighted as exact; the
    # pose given the intrinsics): they must be what fitting again with that knowledge says.
    rng = np.random.default_rng(31)
    ev, start = _evidence(rng, _lazy_lens(), tape_mm=0.0)
    ev = replace(ev, floor_sigma_mm=0.5)   # surveyed exactly, stated as a tape's: the refit may know better
    fit = refine(ev, start)
    ends = fit.camera.project(np.array([[x, y, HEIGHT] for x, y in ((-900, -200), (100, 200), (-400, 0))]))
    stops = fit.camera.project(np.array([[x, y, HEIGHT] for x, y in ((100, -200), (1100, 200), (600, 0))]))
    now = fit.displacement_sigma_mm(ends, stops, HEIGHT)
    refits = {"survey": refine(replace(ev, floor_sigma_mm=1e-4), fit.camera, sigma_px=fit.sigma_px),
              "print": refine(replace(ev, marker_size_sigma=1e-7), fit.camera, sigma_px=fit.sigma_px),
              "lens": refine(ev, fit.camera, free=(), sigma_px=fit.sigma_px)}
    for knowledge, refit in refits.items():
        said = fit.had(knowledge).displacement_sigma_mm(ends, stops, HEIGHT)
        assert np.all(said < now), knowledge
        np.testing.assert_allclose(said, refit.displacement_sigma_mm(ends, stops, HEIGHT), rtol=0.02,
                                   err_msg=knowledge)
    every = fit.had("all").displacement_sigma_mm(ends, stops, HEIGHT)
    singles = [fit.had(k).displacement_sigma_mm(ends, stops, HEIGHT) for k in refits]
    assert np.all(every <= np.min(singles, axis=0))


@pytest.mark.parametrize("with_views", [True, False])
def test_the_analytic_jacobian_is_the_residuals_differences(with_views: bool) -> None:
    rng = np.random.default_rng(41)
    ev, start = _evidence(rng, _lazy_lens())
    free: tuple[str, ...] = INTRINSIC_NAMES
    if not with_views:   # the session alone: fewer free terms, a prior on them
        ev = replace(ev, views=ev.views[:0], lens_sigma=(3.0, 3.0, 2.0, 2.0, 0.01, 0.01, 0.001, 0.001, 0.01))
        free = ("fx", "fy", "cx", "cy", "k1", "k2")
    problem = _Problem(ev, start, free)
    x = problem.x0() + rng.normal(0, 1e-3, problem.n_params)   # away from any symmetric point
    analytic = problem.jacobian(x).toarray()
    assert analytic.shape == (problem.n_rows, problem.n_params) == (problem.residuals(x).size, x.size)
    h = 1e-6 * np.maximum(np.abs(x), 1.0)
    for i in range(x.size):
        up, down = x.copy(), x.copy()
        up[i] += h[i]
        down[i] -= h[i]
        num = (problem.residuals(up) - problem.residuals(down)) / (2 * h[i])
        np.testing.assert_allclose(analytic[:, i], num, rtol=1e-5, atol=1e-6 * max(np.abs(num).max(), 1.0),
                                   err_msg=f"column {i}")
