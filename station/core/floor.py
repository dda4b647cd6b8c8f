"""The floor as it is, and the lab's typed marker height: what they do to a rest. Pure.

The station maps a marker's pixels onto the plane z = h, h the marker's typed height above the
plane of the floor markers. Two of the lab's inputs decide whether that plane is the right one,
and neither is seen in the image (docs/floor.md has the derivation and the numbers):

- **The typed height.** Where the marker is dh higher than typed, its ray meets z = h at
  (p - c) dh / (Z - h) from where it should, c the camera's foot on the floor and Z its height:
  the whole mapping is scaled about c by dh / (Z - h). Every run of every video measured with
  that height is stretched alike, so its error never averages away: it is a relative scale,
  shared, like the printed size of a marker.
- **The floor.** Where the floor under the robot lies dz above the markers' plane, the marker
  is dz higher than the station takes it (the same radial shift, rest by rest), and the robot
  leans with the floor's slope g: its marker, h up, sits h g downhill of the axle. The operator
  puts the robot back at nearly the same start each time, so a bump under the start (or the
  stop) moves every run alike: the floor's share is counted as shared too.

Without surveyed floor heights the floor's part is an uncertainty from its stated flatness;
with them, :class:`FloorSurface` corrects each rest and only its residual stays. And the taped
survey: a run is measured in its own frame, so only the survey's scale reaches x_e and y_e
(:func:`survey_scale_sigma`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from station.core.errors import InvalidValueError, NotEnoughDataError
from station.core.measure import Spread
from station.core.segment import RestPose

Array = NDArray[np.float64]

# A bound a lab states (flatness, slope) says where the floor is, not how it is spread within it:
# read as the GUM reads a tolerance without more knowledge, a rectangular distribution, whose
# standard deviation is the bound over sqrt(3). The floor at a rest may be anywhere up to it.
BOUND_IN_SIGMAS = math.sqrt(3.0)
# A slope is a vector, and a bound on the steepest slope bounds its length in every direction: read
# the same way, spread evenly over the disc of that radius, each of its two components has a
# standard deviation of half the bound (the variance of x over a unit disc is 1/4).
SLOPE_BOUND_IN_SIGMAS = 2.0


@dataclass(frozen=True)
class FloorSurface:
    """Floor heights the lab measured (x, y, z mm; z from the level's datum), made a smooth
    surface: the thin-plate spline through them, the least-bent surface that holds every point
    (a plane for three).

    ``sigma_mm`` and ``slope_sigma``: how well it gives the height and the slope between the
    points (:meth:`_uncertainty`).
    """

    points_mm: tuple[tuple[float, float, float], ...]
    point_sigma_mm: float
    # The height, in the heights' own datum (a laser level's), that the station's z = 0 is: the
    # floor markers' mean height (:meth:`levelled`).
    zero_mm: float = 0.0

    def __post_init__(self) -> None:
        pts = np.asarray(self.points_mm, dtype=np.float64).reshape(-1, 3)
        if pts.shape[0] < 3:
            raise NotEnoughDataError(f"{pts.shape[0]} floor height(s): a floor surface needs three or more")
        centred = pts[:, :2] - pts[:, :2].mean(axis=0)
        if np.linalg.matrix_rank(centred, tol=1.0) < 2:
            raise NotEnoughDataError("the floor heights lie on one line: they do not span a surface")

    @cached_property
    def _fit(self) -> tuple[Callable[[Array], Array], float, float]:
        """The spline, its leave-one-out misfit (mm) and its smoothing, smoothed as much as
        predicts best: a level's scatter, interpolated exactly, would tilt the surface between
        the points, and the robot's lean is read from that tilt."""
        pts = np.asarray(self.points_mm, dtype=np.float64)
        xy_m = pts[:, :2] / 1000.0   # in metres the spline's kernel is of order one
        if pts.shape[0] <= 3:
            return _spline(xy_m, pts[:, 2], 0.0), 0.0, 0.0
        misfit, smoothing = min(((_loo_misfit_mm(xy_m, pts[:, 2], s), s) for s in SMOOTHING),
                                key=lambda m: m[0])
        return _spline(xy_m, pts[:, 2], smoothing), misfit, smoothing

    @property
    def misfit_mm(self) -> float:
        """The RMS of each height predicted by the surface through the others (0 with three)."""
        return self._fit[1]

    @cached_property
    def _uncertainty(self) -> tuple[float, float]:
        """(height sigma mm, slope sigma per axis) between the points: the level's scatter carried
        through the spline (refits of the heights redrawn with it, read between the points), and
        what the spline cannot follow there (the leave-one-out misfit beyond that scatter: the
        floor's shape finer than the points' spacing)."""
        pts = np.asarray(self.points_mm, dtype=np.float64)
        xy_m, spacing = pts[:, :2] / 1000.0, _spacing_mm(pts[:, :2])
        spline, misfit, smoothing = self._fit
        half = spacing / 2000.0
        # Read where the robot would be: at the points and between them, inside the area they cover.
        query = np.concatenate([xy_m + np.array(step) for step in ((0.0, 0.0), (half, 0.0), (0.0, half),
                                                                   (half, half))])
        lo, hi = xy_m.min(axis=0), xy_m.max(axis=0)
        query = query[np.all((query >= lo) & (query <= hi), axis=1)]
        base_z, base_g = spline(query), _gradient(spline, query)
        rng = np.random.default_rng(0)
        dz, dg = [], []
        for _ in range(20):
            redrawn = _spline(xy_m, pts[:, 2] + rng.normal(0.0, self.point_sigma_mm, len(pts)), smoothing)
            dz.append(redrawn(query) - base_z)
            dg.append(_gradient(redrawn, query) - base_g)
        noise_z = float(np.sqrt(np.mean(np.square(dz))))
        noise_g = float(np.sqrt(np.mean(np.square(dg))))
        # A point left out leaves a gap of twice the spacing, and a spline's error on a smooth floor
        # grows as the gap squared: between points it is a quarter of the leave-one-out excess.
        # Its slope, a ripple of that height and of wavelength twice the spacing: pi / sqrt(2) A / s RMS.
        shape = math.sqrt(max(misfit**2 - self.point_sigma_mm**2 - noise_z**2, 0.0)) / 4.0
        return math.hypot(noise_z, shape), math.hypot(noise_g, math.pi / math.sqrt(2.0) * shape / spacing)

    @property
    def sigma_mm(self) -> float:
        return self._uncertainty[0]

    @property
    def slope_sigma(self) -> float:
        return self._uncertainty[1]

    def levelled(self, centres_mm: Array) -> FloorSurface:
        """The surface measured from the floor markers' mean height (their centres ((N, 2) mm)
        read off it), not from the level's datum: the survey's z = 0 is the floor where its
        markers lie. Each marker keeps its own height (the survey is given it); a level set up
        40 mm up reads the same floor."""
        c = np.asarray(centres_mm, dtype=np.float64).reshape(-1, 2)
        if c.shape[0] == 0:
            return self
        out = replace(self, zero_mm=float(np.mean(self._fit[0](c / 1000.0))))
        out.__dict__["_fit"] = self._fit   # the same spline: not fitted again
        return out

    def height_mm(self, x_mm: float, y_mm: float) -> float:
        return float(self._fit[0](np.array([[x_mm, y_mm]]) / 1000.0)[0]) - self.zero_mm

    def slope(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        """(dz/dx, dz/dy) at a floor point, mm per mm."""
        gx, gy = _gradient(self._fit[0], np.array([[x_mm, y_mm]]) / 1000.0)[0]
        return float(gx), float(gy)


# The thin-plate spline's smoothing tried (coordinates in metres, heights in mm): from through
# every point to nearly a plane.
SMOOTHING = (0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)


def _spline(xy_m: Array, z_mm: Array, smoothing: float) -> Callable[[Array], Array]:
    from scipy.interpolate import RBFInterpolator

    spline: Callable[[Array], Array] = RBFInterpolator(xy_m, z_mm, kernel="thin_plate_spline", degree=1,
                                                       smoothing=smoothing)
    return spline


def _gradient(spline: Callable[[Array], Array], xy_m: Array) -> Array:
    """(dz/dx, dz/dy) in mm per mm at points (N, 2, metres): central differences over 10 mm."""
    h = 0.005
    dx, dy = np.array([h, 0.0]), np.array([0.0, h])
    gx = (spline(xy_m + dx) - spline(xy_m - dx)) / (2000.0 * h)
    gy = (spline(xy_m + dy) - spline(xy_m - dy)) / (2000.0 * h)
    return np.column_stack([gx, gy])


def _loo_misfit_mm(xy_m: Array, z_mm: Array, smoothing: float) -> float:
    """The RMS error of each height predicted by the spline through the others."""
    errors = []
    for i in range(z_mm.size):
        keep = np.arange(z_mm.size) != i
        if np.linalg.matrix_rank(xy_m[keep] - xy_m[keep].mean(axis=0), tol=1e-3) < 2:
            continue
        errors.append(float(_spline(xy_m[keep], z_mm[keep], smoothing)(xy_m[i : i + 1])[0]) - z_mm[i])
    return float(np.sqrt(np.mean(np.square(errors)))) if errors else 0.0


def _spacing_mm(xy: Array) -> float:
    """The points' typical distance to their nearest neighbour."""
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    return float(max(np.median(d.min(axis=1)), 1.0))


@dataclass(frozen=True)
class FloorModel:
    """What the station knows of the floor under the working area and of the marker's height.

    ``flatness_mm``: how far the floor may depart from the floor markers' plane, either way;
    ``slope_mm_per_m``: how steep it may be against that plane (both bounds, read as the GUM
    reads a tolerance: the height spread evenly within its bound, sigma = bound / sqrt 3; the
    slope, a vector, evenly over the disc of its bound, sigma = bound / 2 on each axis);
    ``surface``: measured heights, which replace both when given; ``height_sigma_mm``: how well
    the marker's height was measured (a ruler: 1).
    """

    flatness_mm: float
    slope_mm_per_m: float
    height_sigma_mm: float
    surface: FloorSurface | None = None

    def __post_init__(self) -> None:
        for name in ("flatness_mm", "slope_mm_per_m", "height_sigma_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidValueError(f"{name} = {value!r}: must be a finite number, zero or more")

    @property
    def height_sigma_of_floor_mm(self) -> float:
        return self.surface.sigma_mm if self.surface else self.flatness_mm / BOUND_IN_SIGMAS

    @property
    def slope_sigma(self) -> float:
        if self.surface:
            return self.surface.slope_sigma
        return self.slope_mm_per_m / 1000.0 / SLOPE_BOUND_IN_SIGMAS

    def scale_sigma(self, camera_height_mm: float, marker_height_mm: float) -> float:
        """The mapping's relative scale uncertainty that the typed height leaves (shared by all runs)."""
        return self.height_sigma_mm / _above_marker_mm(camera_height_mm, marker_height_mm)

    def rest(self, rest: RestPose, camera_centre_mm: Array,
             marker_height_mm: float) -> tuple[RestPose, Spread]:
        """The rest on this floor: (its position corrected for a surveyed floor, the floor's
        share of its position error).

        With a surface, the marker's plane at the rest is lifted by the floor's height there, and
        the lean undone (the axle sits h g uphill of the marker); without, the rest is as measured
        and the floor's share is its flatness's and slope's. The height's share lies along the
        ray from the camera's foot; the lean's, the slope's direction being unknown, in every
        direction alike."""
        c = np.asarray(camera_centre_mm, dtype=np.float64)
        above = _above_marker_mm(float(c[2]), marker_height_mm)
        share = (Spread.along_vector(rest.x_mm - c[0], rest.y_mm - c[1],
                                     self.height_sigma_of_floor_mm / above)
                 + Spread.isotropic(marker_height_mm * self.slope_sigma))
        if self.surface is None:
            return rest, share
        dz = self.surface.height_mm(rest.x_mm, rest.y_mm)
        gx, gy = self.surface.slope(rest.x_mm, rest.y_mm)
        # On the plane dz higher, the ray meets the marker nearer the camera's foot.
        k = 1.0 - dz / above
        x = c[0] + (rest.x_mm - c[0]) * k + marker_height_mm * gx
        y = c[1] + (rest.y_mm - c[1]) * k + marker_height_mm * gy
        return replace(rest, x_mm=float(x), y_mm=float(y)), share

    @property
    def correlation_length_mm(self) -> float:
        """How far apart two places of the floor may be and still rise and tilt together.

        A floor that may depart ``sigma_z`` from a plane but tilt only ``sigma_g`` does so over a
        distance of about sigma_z / sigma_g: read as a smooth random surface (a Gaussian
        covariance of that length; docs/floor.md), whose slope sigma per axis is sigma_z / L.
        The lab's two bounds give it, so no third number is asked for. inf: a floor that does
        not tilt (it can only be offset as a whole); 0: one whose height is not in doubt."""
        z, g = self.height_sigma_of_floor_mm, self.slope_sigma
        if g <= 0:
            return math.inf
        return z / g

    def between(self, start: RestPose, stop: RestPose, camera_centre_mm: Array,
                marker_height_mm: float) -> Spread:
        """The floor's share of where ``stop`` lies relative to ``start`` (mm^2, floor frame).

        Each rest's error is the height's, along the ray from the camera's foot, and the lean's,
        downhill (:meth:`rest`); two rests a metre apart stand on one floor, so their heights
        and slopes are drawn together: a rise under both moves them alike and cancels in the
        run, a dip between them tilts the two ends opposite ways and adds. Computed from the
        surface's covariance of :attr:`correlation_length_mm` between the two places (heights,
        slopes and their cross terms); far apart (or without a length) the ends are independent
        and this is the sum of their :meth:`rest` shares."""
        c = np.asarray(camera_centre_mm, dtype=np.float64)
        above = _above_marker_mm(float(c[2]), marker_height_mm)
        sz, sg, length = self.height_sigma_of_floor_mm, self.slope_sigma, self.correlation_length_mm
        h = marker_height_mm
        a_s = np.array([start.x_mm - c[0], start.y_mm - c[1]]) / above
        a_e = np.array([stop.x_mm - c[0], stop.y_mm - c[1]]) / above
        # The stop's error minus the start's, in (z_s, g_s, z_e, g_e): E = a z - h g at each end.
        m = np.zeros((2, 6))
        m[:, 0], m[:, 1:3], m[:, 3], m[:, 4:6] = -a_s, h * np.eye(2), a_e, -h * np.eye(2)
        cov = np.zeros((6, 6))
        cov[0, 0] = cov[3, 3] = sz**2
        cov[1, 1] = cov[2, 2] = cov[4, 4] = cov[5, 5] = sg**2
        if length > 0:
            cov[:3, 3:] = _cross_covariance(np.array([stop.x_mm - start.x_mm, stop.y_mm - start.y_mm]),
                                            sz, sg, length)
            cov[3:, :3] = cov[:3, 3:].T
        d = m @ cov @ m.T
        return Spread(float(d[0, 0]), float(d[0, 1]), float(d[1, 1]))


def _cross_covariance(r_mm: Array, sigma_z: float, sigma_g: float, length_mm: float) -> Array:
    """Cov((z, dz/dx, dz/dy) at p, (z, dz/dx, dz/dy) at p + r) of a surface with the Gaussian
    covariance sigma_z^2 exp(-|r|^2 / 2 L^2) (3 x 3). A floor that does not tilt (L infinite) is
    offset as a whole: its heights are one, its slopes nil."""
    out = np.zeros((3, 3))
    if math.isinf(length_mm):
        out[0, 0] = sigma_z**2
        return out
    u = r_mm / length_mm
    k = math.exp(-0.5 * float(u @ u))
    # The derivatives of the covariance: d/dq of C(q - p) at the stop, d/dp at the start.
    out[0, 0] = sigma_z**2 * k
    out[0, 1:] = -sigma_z * sigma_g * u * k
    out[1:, 0] = sigma_z * sigma_g * u * k
    out[1:, 1:] = sigma_g**2 * (np.eye(2) - np.outer(u, u)) * k
    return out


def survey_scale_sigma(centres_mm: Array, position_sigma_mm: float) -> float:
    """The relative scale uncertainty a taped survey leaves in the mapping: the floor markers'
    (or surveyed points') centres ((N, 2), mm), each off by ``position_sigma_mm`` in x and y.

    A run is measured in its own frame, so an error of the survey's rotation or origin turns and
    shifts its start and stop alike and leaves x_e, y_e as they are; its scale does not. A
    similarity fitted to N points with independent errors sigma knows its scale to
    sigma / sqrt(sum of the points' squared distances from their centroid)."""
    c = np.asarray(centres_mm, dtype=np.float64).reshape(-1, 2)
    spread = float(np.sum((c - c.mean(axis=0)) ** 2))
    if c.shape[0] < 2 or spread <= 0:
        raise NotEnoughDataError("a survey's scale needs two or more points apart")
    return position_sigma_mm / math.sqrt(spread)


def _above_marker_mm(camera_height_mm: float, marker_height_mm: float) -> float:
    above = camera_height_mm - marker_height_mm
    if not above > 0:
        raise InvalidValueError(f"the camera ({camera_height_mm:.0f} mm up) is not above the marker's plane "
                                f"({marker_height_mm:.0f} mm)")
    return above
