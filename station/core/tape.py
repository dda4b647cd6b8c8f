"""A floor frame from tape distances between floor markers' centres: a survey a lab can make
without a right angle. Pure.

The lab measures distances between pairs of marker centres with a tape. Their positions follow
by least squares, up to where the frame is put: the origin at one marker, +x toward another,
and +y on the side of a third (the frame is right-handed, seen from above). Every distance is
checked against what the others say: with more distances than unknowns (2 n - 3 for n markers),
one typed or read wrong is found and named, not fitted.

Optionally the lab also tapes each of some markers' perpendicular distance to one straight line
(a wall's foot, a chalk line): the line's direction and place are solved with the markers, and
the distances to it check and steady their positions as the distances between them do (a wall
is straight where a tape between far markers sags).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from station.core.errors import InvalidValueError, NotEnoughDataError

Array = NDArray[np.float64]

# A distance this many of its sigmas from where the others put its markers is refused.
OUTLIER_SIGMAS = 4.0


@dataclass(frozen=True)
class TapeDistance:
    """The distance between the centres of floor markers ``a`` and ``b``, mm."""

    a: int
    b: int
    mm: float


@dataclass(frozen=True)
class WallDistance:
    """The perpendicular distance from floor marker ``marker``'s centre to the straight line, mm."""

    marker: int
    mm: float


@dataclass(frozen=True)
class TapeSurvey:
    """Marker centres in the floor frame (mm), each distance's residual (measured minus solved,
    mm), and the 1-sigma uncertainty of each position that the distances' sigma leaves. With
    distances to a line: each one's residual by marker, and the line, as the direction of its
    normal toward the markers (rad, in the floor frame) and its distance from the origin (mm)."""

    positions_mm: dict[int, tuple[float, float]]
    residuals_mm: dict[tuple[int, int], float]
    position_sigma_mm: dict[int, float]
    wall_residuals_mm: dict[int, float] = field(default_factory=dict)
    wall: tuple[float, float] | None = None

    @property
    def rms_mm(self) -> float:
        every = [*self.residuals_mm.values(), *self.wall_residuals_mm.values()]
        return float(np.sqrt(np.mean(np.square(every))))


class TapeMisfitError(InvalidValueError):
    """A distance that does not fit the others (named with what they put it at)."""

    def __init__(self, distance: TapeDistance | WallDistance, solved_mm: float, sigma_mm: float) -> None:
        self.distance, self.solved_mm = distance, solved_mm
        if isinstance(distance, WallDistance):
            what = f"the distance from marker {distance.marker} to the wall"
            put = f"they put that marker {solved_mm:.1f} mm from it"
        else:
            what = f"the distance {distance.a}-{distance.b}"
            put = f"they put those markers {solved_mm:.1f} mm apart"
        super().__init__(f"{what} = {distance.mm:g} mm does not fit the others: {put} "
                         f"({distance.mm - solved_mm:+.1f} mm, more than {OUTLIER_SIGMAS:g} times the tape's "
                         f"{sigma_mm:g} mm); measure it again")


# At least this many distances to the line: two fix it, one more tells a wrong one.
WALL_DISTANCES_NEEDED = 3


def solve_tape(distances: Sequence[TapeDistance], *, origin: int, toward: int, left: int,
               sigma_mm: float, wall: Sequence[WallDistance] = ()) -> TapeSurvey:
    """The markers' centres from ``distances``: ``origin`` at (0, 0), ``toward`` on +x, ``left`` on
    the +y side; ``wall``: distances from some of them to one straight line, solved with them.
    Raises NotEnoughDataError when the distances do not fix every marker (with one to spare, so
    that a wrong one is seen) and TapeMisfitError for one that does not fit."""
    ids = sorted({d.a for d in distances} | {d.b for d in distances})
    for d in distances:
        if d.a == d.b or not (math.isfinite(d.mm) and d.mm > 0):
            raise InvalidValueError(f"the distance {d.a}-{d.b} = {d.mm:g} mm is not a distance between two "
                                    "markers")
    pairs = [(min(d.a, d.b), max(d.a, d.b)) for d in distances]
    if len(set(pairs)) != len(pairs):
        twice = sorted({p for p in pairs if pairs.count(p) > 1})
        raise InvalidValueError(f"the distance(s) {', '.join(f'{a}-{b}' for a, b in twice)} are given twice")
    for name, k in (("origin", origin), ("x_toward", toward), ("left", left)):
        if k not in ids:
            raise NotEnoughDataError(f"the frame's {name} marker {k} has no measured distance")
    if len({origin, toward, left}) < 3:
        raise InvalidValueError("the frame's origin, x_toward and left markers must be three different "
                                "markers")
    _check_wall(wall, ids)
    unknowns = 2 * len(ids) - 3
    if len(distances) < unknowns + 1:
        raise NotEnoughDataError(f"{len(distances)} distances between {len(ids)} markers: at least "
                                 f"{unknowns + 1} are needed ({unknowns} fix them, one more tells a wrong "
                                 "one)")
    obs: list[TapeDistance | WallDistance] = [*distances, *wall]
    fit, line = _fit(distances, wall, ids, origin, toward, left)
    solved = _predicted(fit, line, obs)
    residual = np.array([o.mm for o in obs]) - solved
    # Each distance against the others: its residual over what the others leave it free to be
    # (studentized by the fit's leverage, 1 - h: a distance the others barely check has little
    # room), the worst refitted without it for the message.
    free = _free(ids, origin, toward)
    jac = _jacobian(fit, line, obs, free)
    normal_inv = np.linalg.pinv(jac.T @ jac)
    lever = np.diag(jac @ normal_inv @ jac.T)
    room = np.sqrt(np.clip(1.0 - lever, 1e-12, None))
    score = np.abs(residual) / room
    worst = int(np.argmax(np.where(room > 1e-3, score, 0.0)))
    if score[worst] > OUTLIER_SIGMAS * sigma_mm and room[worst] > 1e-3:
        raise TapeMisfitError(obs[worst], _without(obs, worst, residual[worst] / room[worst] ** 2,
                                                   ids, origin, toward, left), sigma_mm)
    # Each position's 1-sigma uncertainty (both axes together) from the fit's covariance.
    var = dict.fromkeys(ids, 0.0)
    for i, (k, _) in enumerate(free):
        var[k] += float(normal_inv[i, i]) * sigma_mm**2
    n = len(distances)
    return TapeSurvey({k: (float(x), float(y)) for k, (x, y) in fit.items()},
                      {p: float(r) for p, r in zip(pairs, residual[:n], strict=True)},
                      {k: math.sqrt(v) for k, v in var.items()},
                      {w.marker: float(r) for w, r in zip(wall, residual[n:], strict=True)},
                      None if line is None else (float(line[0]), float(line[1])))


def _check_wall(wall: Sequence[WallDistance], ids: list[int]) -> None:
    if not wall:
        return
    for w in wall:
        if not (math.isfinite(w.mm) and w.mm >= 0):
            raise InvalidValueError(f"the distance from marker {w.marker} to the wall = {w.mm:g} mm is not a "
                                    "distance (zero or more)")
        if w.marker not in ids:
            raise NotEnoughDataError(f"marker {w.marker} has a distance to the wall but none to another "
                                     "marker")
    marked = [w.marker for w in wall]
    if len(set(marked)) != len(marked):
        twice = sorted({k for k in marked if marked.count(k) > 1})
        raise InvalidValueError(f"the distance(s) to the wall of marker(s) {', '.join(map(str, twice))} are "
                                "given twice")
    if len(wall) < WALL_DISTANCES_NEEDED:
        raise NotEnoughDataError(f"{len(wall)} distance(s) to the wall: at least {WALL_DISTANCES_NEEDED} are "
                                 "needed (two fix the line, one more tells a wrong one)")


def _without(obs: list[TapeDistance | WallDistance], worst: int, fallback: float, ids: list[int],
             origin: int, toward: int, left: int) -> float:
    """What the other distances put the ``worst`` one at (for the message)."""
    rest = [o for k, o in enumerate(obs) if k != worst]
    dists = [o for o in rest if isinstance(o, TapeDistance)]
    walls = [o for o in rest if isinstance(o, WallDistance)]
    try:
        if len(walls) < 2:   # the line is no longer fixed: fit without it
            walls = []
        fit, line = _fit(dists, walls, ids, origin, toward, left)
        if isinstance(obs[worst], WallDistance) and line is None:
            return obs[worst].mm - fallback
        return float(_predicted(fit, line, [obs[worst]])[0])
    except NotEnoughDataError:   # a distance the frame's placement needs: its residual says
        return obs[worst].mm - fallback


def _normal(angle_rad: float) -> Array:
    return np.array([math.cos(angle_rad), math.sin(angle_rad)])


def _predicted(at: dict[int, Array], line: Array | None, obs: Sequence[TapeDistance | WallDistance]) -> Array:
    """Each distance as the solution puts it: between two markers, or from a marker to the line
    (its normal's angle and offset: n . p - c)."""
    out = []
    for o in obs:
        if isinstance(o, WallDistance):
            assert line is not None
            out.append(float(_normal(line[0]) @ at[o.marker] - line[1]))
        else:
            out.append(float(np.linalg.norm(at[o.a] - at[o.b])))
    return np.array(out)


def _fit(distances: Sequence[TapeDistance], wall: Sequence[WallDistance], ids: list[int], origin: int,
         toward: int, left: int) -> tuple[dict[int, Array], Array | None]:
    """Least squares from a start that places the markers one by one (and the line through them)."""
    at = _place(distances, ids, origin, toward, left)
    line = _first_line(at, wall) if wall else None
    free = _free(ids, origin, toward)
    obs: list[TapeDistance | WallDistance] = [*distances, *wall]
    x = np.array([at[k][axis] for k, axis in free] + ([] if line is None else list(line)))
    measured = np.array([o.mm for o in obs])
    for _ in range(50):
        pos, line = _positions(x, free, ids), (None if line is None else x[len(free):])
        r = measured - _predicted(pos, line, obs)
        step, *_ = np.linalg.lstsq(_jacobian(pos, line, obs, free), r, rcond=None)
        x = x - step
        if np.max(np.abs(step)) < 1e-9:
            break
    return _positions(x, free, ids), (None if line is None else x[len(free):])


def _first_line(at: dict[int, Array], wall: Sequence[WallDistance]) -> Array:
    """A first line: the normal's direction (every half degree) whose offsets n . p - d agree best."""
    p = np.array([at[w.marker] for w in wall])
    d = np.array([w.mm for w in wall])
    angles = np.radians(np.arange(0.0, 360.0, 0.5))
    offsets = np.cos(angles)[:, None] * p[:, 0] + np.sin(angles)[:, None] * p[:, 1] - d
    best = int(np.argmin(offsets.var(axis=1)))
    return np.array([angles[best], offsets[best].mean()])


def _free(ids: list[int], origin: int, toward: int) -> list[tuple[int, int]]:
    """The unknowns: every coordinate but the origin's two and the y of the marker on +x."""
    return [(k, axis) for k in ids for axis in (0, 1) if k != origin and not (k == toward and axis == 1)]


def _positions(x: Array, free: list[tuple[int, int]], ids: list[int]) -> dict[int, Array]:
    pos = {k: np.zeros(2) for k in ids}
    for value, (k, axis) in zip(x[:len(free)], free, strict=True):   # the line's unknowns follow
        pos[k][axis] = value
    return pos


def _jacobian(pos: dict[int, Array], line: Array | None, obs: Sequence[TapeDistance | WallDistance],
              free: list[tuple[int, int]]) -> Array:
    """d(residual)/d(unknowns): the residual is measured minus solved length; the line's two
    unknowns (its normal's angle, its offset) come after the markers'."""
    col = {u: i for i, u in enumerate(free)}
    jac = np.zeros((len(obs), len(free) + (0 if line is None else 2)))
    for row, o in enumerate(obs):
        if isinstance(o, WallDistance):
            assert line is not None
            n = _normal(line[0])
            for axis in (0, 1):
                if (o.marker, axis) in col:
                    jac[row, col[(o.marker, axis)]] = -n[axis]
            jac[row, len(free)] = -(np.array([-n[1], n[0]]) @ pos[o.marker])
            jac[row, len(free) + 1] = 1.0
            continue
        v = pos[o.a] - pos[o.b]
        u = v / max(float(np.linalg.norm(v)), 1e-9)
        for k, sign in ((o.a, -1.0), (o.b, 1.0)):
            for axis in (0, 1):
                if (k, axis) in col:
                    jac[row, col[(k, axis)]] = sign * u[axis]
    return jac


def _place(distances: Sequence[TapeDistance], ids: list[int], origin: int, toward: int,
           left: int) -> dict[int, Array]:
    """A first placement: the frame's three markers, then each marker with distances to three
    placed ones (two circles give two places; the third distance picks one)."""
    d = {(min(t.a, t.b), max(t.a, t.b)): t.mm for t in distances}

    def dist(a: int, b: int) -> float | None:
        return d.get((min(a, b), max(a, b)))

    d_ot, d_ol, d_tl = dist(origin, toward), dist(origin, left), dist(toward, left)
    if d_ot is None or d_ol is None or d_tl is None:
        raise NotEnoughDataError("the distances between the frame's three markers (origin, x_toward, left) "
                                 "are all needed")
    at = {origin: np.zeros(2), toward: np.array([d_ot, 0.0])}
    at[left] = _circles(at[origin], d_ol, at[toward], d_tl)[1]   # the +y one
    todo = [k for k in ids if k not in at]
    while todo:
        for k in todo:
            known = [(j, r) for j in at if (r := dist(k, j)) is not None]
            if len(known) >= 3:
                (j1, r1), (j2, r2) = known[0], known[1]
                options = _circles(at[j1], r1, at[j2], r2)
                misfit = [sum((np.linalg.norm(p - at[j]) - r) ** 2 for j, r in known) for p in options]
                at[k] = options[int(np.argmin(misfit))]
                todo.remove(k)
                break
        else:
            raise NotEnoughDataError(f"marker(s) {', '.join(map(str, todo))} need distances to three "
                                     "markers already placed")
    return at


def _circles(c1: Array, r1: float, c2: Array, r2: float) -> tuple[Array, Array]:
    """Where two circles meet: (the point right of c1 -> c2, the point left of it); where they
    do not quite (tape errors on a near-straight line), the nearest point on the line."""
    v = c2 - c1
    base = float(np.linalg.norm(v))
    if base <= 0:
        raise NotEnoughDataError("two markers of the frame are at one place")
    e = v / base
    along = (base**2 + r1**2 - r2**2) / (2 * base)
    across = math.sqrt(max(r1**2 - along**2, 0.0))
    n = np.array([-e[1], e[0]])
    return c1 + along * e - across * n, c1 + along * e + across * n
