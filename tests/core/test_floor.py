"""The floor and the typed marker height (core.floor): what they do to a rest, checked against a
camera that sees a robot standing on a known floor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from station.core.camera import Camera, Intrinsics, Pose
from station.core.errors import InvalidValueError, NotEnoughDataError
from station.core.floor import FloorModel, FloorSurface
from station.core.measure import RunKind, measure_run
from station.core.segment import RestPose

K = Intrinsics(1280, 720, 915.0, 915.0, 640.0, 360.0, (-0.25, 0.08, 0.0, 0.0, -0.01))
CAMERA = Camera(K, Pose.look_at(np.array([750.0, 30.0, 2600.0]), np.array([760.0, 0.0, 0.0])))
H = 225.0


def floor_z(x: float, y: float) -> float:
    """A floor with a dip and a rise, in mm (a quadratic: a spline through samples of it is near exact)."""
    return -2.0 + 2.5e-3 * x + 1.0e-3 * y - 1.5e-6 * (x - 500.0) ** 2 + 0.8e-6 * x * y


def floor_slope(x: float, y: float) -> tuple[float, float]:
    return 2.5e-3 - 3.0e-6 * (x - 500.0) + 0.8e-6 * y, 1.0e-3 + 0.8e-6 * x


def seen_rest(x: float, y: float, z: float | None = None,
              slope: tuple[float, float] | None = None) -> RestPose:
    """Where the station puts a robot's axle that stands at (x, y) on ``floor_z`` (or on a floor
    of height ``z`` and ``slope`` there): its marker, H up along the floor's normal, mapped onto
    the plane z = H."""
    gx, gy = floor_slope(x, y) if slope is None else slope
    up = np.array([-gx, -gy, 1.0]) / math.sqrt(1 + gx * gx + gy * gy)
    marker = np.array([x, y, floor_z(x, y) if z is None else z]) + H * up
    px = CAMERA.project(marker[None, :])
    p = CAMERA.pixels_to_plane(px, H)[0]
    return RestPose(float(p[0]), float(p[1]), 0.0, 0.05, 1e-4, 30, 0.0, 1.0)


def grid_surface(sigma_mm: float = 0.1) -> FloorSurface:
    pts = [(x, y, floor_z(x, y)) for x in np.arange(-600.0, 2201.0, 200.0)
           for y in (-600.0, -300.0, 0.0, 300.0, 600.0)]
    return FloorSurface(tuple(pts), sigma_mm)


@pytest.mark.parametrize("where", [(0.0, 0.0), (1500.0, 0.0), (300.0, -450.0), (1900.0, 500.0)])
def test_measured_heights_put_a_rest_back_where_the_robot_stands(where: tuple[float, float]) -> None:
    x, y = where
    seen = seen_rest(x, y)
    off = math.hypot(seen.x_mm - x, seen.y_mm - y)
    model = FloorModel(3.0, 4.0, 1.0, grid_surface())
    fixed, share = model.rest(seen, CAMERA.pose.center_mm, H)
    assert off > 0.2                                       # the floor moved the marker
    assert math.hypot(fixed.x_mm - x, fixed.y_mm - y) < 0.05 * off + 0.02
    # Along the ray from the camera's foot, the surface's height sigma and the lean's; across it,
    # the lean's alone.
    along, across = share.in_frame(math.atan2(y - 30.0, x - 750.0))
    lean = H * model.surface.slope_sigma                   # type: ignore[union-attr]
    assert along == pytest.approx(math.hypot(
        math.hypot(x - 750.0, y - 30.0) * model.surface.sigma_mm / (2600.0 - H), lean), rel=0.02)  # type: ignore[union-attr]
    assert across == pytest.approx(lean, rel=0.02)
    assert share.largest_mm == pytest.approx(along, rel=1e-6)


def test_without_heights_the_flatness_covers_what_the_floor_does() -> None:
    # A floor within 3 mm of the plane and 4 mm/m: its rests' errors are inside their stated share.
    model = FloorModel(3.0, 4.0, 1.0)
    ratios = []
    for x in np.linspace(-400.0, 2000.0, 9):
        for y in (-500.0, 0.0, 500.0):
            seen = seen_rest(float(x), y)
            same, share = model.rest(seen, CAMERA.pose.center_mm, H)
            assert same == seen
            ratios.append(math.hypot(seen.x_mm - x, seen.y_mm - y) / share.largest_mm)
    assert max(ratios) < 2.5 and 0.2 < float(np.sqrt(np.mean(np.square(ratios)))) < 1.5


class RandomFloor:
    """A smooth random floor of the covariance FloorModel assumes (sigma_z^2 exp(-r^2 / 2 L^2)),
    drawn as a sum of random waves whose wave vectors have that covariance's spectrum."""

    def __init__(self, rng: np.random.Generator, sigma_z: float, length_mm: float, waves: int = 400) -> None:
        self.w = rng.normal(0.0, 1.0 / length_mm, (waves, 2))
        self.phase = rng.uniform(0.0, 2.0 * math.pi, waves)
        self.a = sigma_z * math.sqrt(2.0 / waves)

    def at(self, x: float, y: float) -> tuple[float, tuple[float, float]]:
        arg = self.w @ np.array([x, y]) + self.phase
        g = -self.a * (self.w * np.sin(arg)[:, None]).sum(axis=0)
        return float(self.a * np.cos(arg).sum()), (float(g[0]), float(g[1]))


@pytest.mark.parametrize(("stop_xy", "heading"), [((1000.0, 60.0), 0.0), ((0.0, 600.0), math.pi / 2),
                                                  ((30.0, 20.0), 0.0)])
def test_two_rests_on_one_floor_share_its_rises_and_tilts(stop_xy: tuple[float, float],
                                                          heading: float) -> None:
    # Many floors within 3 mm and 4 mm/m; a run from (0, 0): the spread of its stop point relative
    # to its start is what FloorModel.between states, along the run and across it, and (the ends a
    # metre or less apart on one floor) not what two independent rests would give.
    model = FloorModel(3.0, 4.0, 1.0)
    start_xy = (0.0, 0.0)
    rng = np.random.default_rng(7)
    diffs = []
    for _ in range(300):
        f = RandomFloor(rng, model.height_sigma_of_floor_mm, model.correlation_length_mm)
        a, b = (seen_rest(x, y, *f.at(x, y)) for x, y in (start_xy, stop_xy))
        diffs.append((b.x_mm - stop_xy[0] - (a.x_mm - start_xy[0]),
                      b.y_mm - stop_xy[1] - (a.y_mm - start_xy[1])))
    d = np.array(diffs)
    c, s = math.cos(heading), math.sin(heading)
    along, across = d @ np.array([c, s]), d @ np.array([-s, c])
    centre = CAMERA.pose.center_mm
    ends = [RestPose(x, y, heading, 0.05, 1e-4, 30, 0.0, 1.0) for x, y in (start_xy, stop_xy)]
    said = model.between(*ends, centre, H).in_frame(heading)
    assert float(np.std(along)) == pytest.approx(said[0], rel=0.15)
    assert float(np.std(across)) == pytest.approx(said[1], rel=0.15)
    alone = (model.rest(ends[0], centre, H)[1] + model.rest(ends[1], centre, H)[1]).in_frame(heading)
    assert said[1] < 0.85 * alone[1]


def test_a_floor_without_tilt_or_without_doubt_in_height_has_independent_or_shared_ends() -> None:
    ends = [RestPose(x, 0.0, 0.0, 0.05, 1e-4, 30, 0.0, 1.0) for x in (0.0, 1000.0)]
    centre = CAMERA.pose.center_mm
    tilt_only = FloorModel(0.0, 4.0, 1.0)
    alone = tilt_only.rest(ends[0], centre, H)[1] + tilt_only.rest(ends[1], centre, H)[1]
    assert tilt_only.between(*ends, centre, H).in_frame(0.3) == pytest.approx(alone.in_frame(0.3))
    # A floor that only sits higher or lower as a whole: the run is scaled about the camera's foot.
    offset = FloorModel(3.0, 0.0, 1.0)
    along = offset.between(*ends, centre, H).in_frame(0.0)[0]
    assert along == pytest.approx(1000.0 * offset.height_sigma_of_floor_mm / (2600.0 - H), rel=1e-9)


def test_a_typed_height_scales_every_run_by_what_its_sigma_says() -> None:
    model = FloorModel(0.0, 0.0, 1.0)
    k = model.scale_sigma(2600.0, H)
    assert k == pytest.approx(1.0 / (2600.0 - H))
    # Map the same two marker positions with the height typed 1 mm off: the run stretches by k.
    a, b = np.array([[-200.0, 40.0, H]]), np.array([[1300.0, 60.0, H]])
    pa, pb = (CAMERA.pixels_to_plane(CAMERA.project(p), H + 1.0)[0] for p in (a, b))
    stretch = np.linalg.norm(pb - pa) / np.linalg.norm(b[0, :2] - a[0, :2]) - 1.0
    assert stretch == pytest.approx(-k, rel=0.01)


def test_the_scale_is_shared_and_stretches_a_run_along_itself() -> None:
    start = RestPose(0.0, 0.0, 0.0, 0.1, 0.0, 30, 0.0, 1.0)
    stop = RestPose(1500.0, 30.0, 0.0, 0.1, 0.0, 30, 5.0, 6.0)
    plain = measure_run(RunKind.STRAIGHT, start, stop, 1.0, 5.0, length_mm=1500.0)
    scaled = measure_run(RunKind.STRAIGHT, start, stop, 1.0, 5.0, length_mm=1500.0, scale_sigma=4e-4)
    assert scaled.sigma_mm == pytest.approx(math.hypot(plain.sigma_mm, 1500.0 * 4e-4))
    assert scaled.lateral_sigma_mm == pytest.approx(math.hypot(plain.lateral_sigma_mm, 30.0 * 4e-4))
    # Shared, each axis by its own length: x_e by x_s times the scale, y_e by y_s times it.
    assert scaled.common_sigma_mm == pytest.approx(1500.0 * 4e-4)
    assert scaled.lateral_common_sigma_mm == pytest.approx(30.0 * 4e-4)


def test_a_surface_needs_points_that_span_it() -> None:
    with pytest.raises(NotEnoughDataError, match="three or more"):
        FloorSurface(((0.0, 0.0, 1.0), (100.0, 0.0, 1.0)), 0.5)
    with pytest.raises(NotEnoughDataError, match="one line"):
        FloorSurface(tuple((float(x), 2.0 * x, 0.0) for x in range(5)), 0.5)
    with pytest.raises(InvalidValueError, match="flatness_mm"):
        FloorModel(-1.0, 4.0, 1.0)


def test_a_surface_smooths_a_levels_scatter_and_says_how_well_it_knows_the_floor() -> None:
    rng = np.random.default_rng(4)
    exact = grid_surface()
    pts = [(x, y, z + float(rng.normal(0.0, 0.4))) for x, y, z in exact.points_mm]
    noisy = FloorSurface(tuple(pts), 0.4)
    errors = [noisy.height_mm(x, y) - floor_z(x, y) for x in np.linspace(-500, 2100, 14)
              for y in (-450.0, 150.0)]
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert rms < 0.4                          # better than a single reading between the points
    assert exact.misfit_mm < 0.05


@pytest.mark.parametrize("noise_mm", [0.1, 0.4])
def test_a_surfaces_stated_sigmas_are_its_errors_between_the_points(noise_mm: float) -> None:
    z_err, g_err, z_sd, g_sd = [], [], [], []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        pts = [(x, y, floor_z(x, y) + float(rng.normal(0.0, noise_mm)))
               for x, y, _ in grid_surface().points_mm]
        s = FloorSurface(tuple(pts), noise_mm)
        for x, y in zip(rng.uniform(-500, 2100, 20), rng.uniform(-500, 500, 20), strict=True):
            z_err.append(s.height_mm(x, y) - floor_z(x, y))
            g_err += list(np.subtract(s.slope(x, y), floor_slope(x, y)))
        z_sd.append(s.sigma_mm)
        g_sd.append(s.slope_sigma)
    z_ratio = float(np.sqrt(np.mean(np.square(z_err)))) / float(np.mean(z_sd))
    g_ratio = float(np.sqrt(np.mean(np.square(g_err)))) / float(np.mean(g_sd))
    assert 0.6 < z_ratio < 1.6 and 0.6 < g_ratio < 1.6, (z_ratio, g_ratio)


def test_heights_from_a_levels_datum_are_measured_from_the_markers_mean_height() -> None:
    # A laser level 40 mm up: the same floor, read from another datum.
    markers = np.array([[-500.0, 650.0], [760.0, 700.0], [2000.0, 640.0], [-480.0, -620.0],
                        [760.0, -700.0]])
    plain = grid_surface().levelled(markers)
    raised = tuple((x, y, 40.0 + z) for x, y, z in grid_surface().points_mm)
    levelled = FloorSurface(raised, 0.1).levelled(markers)
    for x, y in ((0.0, 0.0), (1500.0, 300.0), (600.0, -400.0)):
        assert levelled.height_mm(x, y) == pytest.approx(plain.height_mm(x, y), abs=1e-6)
        assert levelled.slope(x, y) == pytest.approx(plain.slope(x, y), abs=1e-8)
        assert plain.slope(x, y) == pytest.approx(grid_surface().slope(x, y), abs=1e-8)   # not tilted
    # The floor markers lie at z = 0 on average; each keeps its own height.
    at = [plain.height_mm(x, y) for x, y in markers]
    assert abs(np.mean(at)) < 1e-6 and np.ptp(at) > 1.0
