"""A floor frame from tape distances between floor markers' centres: a survey a lab can make
without a right angle. Pure.

The lab measures distances between pairs of marker centres with a tape. Their positions follow
by least squares, up to where the frame is put: the origin at one marker, +x toward another,
and +y on the side of a third (the frame is right-handed, seen from above). Every distance is
checked against what the others say: with more distances than unknowns (2 n - 3 for n markers),
one typed or read wrong is found and named, not fitted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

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
class TapeSurvey:
    """Marker centres in the floor frame (mm), each distance's residual (measured minus solved,
    mm), and the 1-sigma uncertainty of each position that the distances' sigma leaves."""

    positions_mm: dict[int, tuple[float, float]]
    residuals_mm: dict[tuple[int, int], float]
    position_sigma_mm: dict[int, float]

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(np.square(list(self.residuals_mm.values())))))


class TapeMisfitError(InvalidValueError):
    """A distance that does not fit the others (named with what they put it at)."""

    def __init__(self, distance: TapeDistance, solved_mm: float, sigma_mm: float) -> None:
        self.distance, self.solved_mm = distance, solved_mm
        super().__init__(f"the distance {distance.a}-{distance.b} = {distance.mm:g} mm does not fit the "
                         f"others: they put those markers {solved_mm:.1f} mm apart "
                         f"({distance.mm - solved_mm:+.1f} mm, more than {OUTLIER_SIGMAS:g} times the tape's "
                         f"{sigma_mm:g} mm); measure it again")


def solve_tape(distances: Sequence[TapeDistance], *, origin: int, toward: int, left: int,
               sigma_mm: float) -> TapeSurvey:
    """The markers' centres from ``distances``: ``origin`` at (0, 0), ``toward`` on +x, ``left`` on
    the +y side. Raises NotEnoughDataError when the distances do not fix every marker (with one to
    spare, so that a wrong one is seen) and TapeMisfitError for one that does not fit."""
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
    unknowns = 2 * len(ids) - 3
    if len(distances) < unknowns + 1:
        raise NotEnoughDataError(f"{len(distances)} distances between {len(ids)} markers: at least "
                                 f"{unknowns + 1} are needed ({unknowns} fix them, one more tells a wrong "
                                 "one)")
    fit = _fit(distances, ids, origin, toward, left)
    residual = {p: d.mm - s for p, d, s in zip(pairs, distances, _lengths(fit, distances), strict=True)}
    # Each distance against the others: its residual over what the others leave it free to be
    # (studentized by the fit's leverage, 1 - h: a distance the others barely check has little
    # room), the worst refitted without it for the message.
    free = _free(ids, origin, toward)
    jac = _jacobian(fit, distances, free)
    normal_inv = np.linalg.pinv(jac.T @ jac)
    lever = np.diag(jac @ normal_inv @ jac.T)
    room = np.sqrt(np.clip(1.0 - lever, 1e-12, None))
    score = np.array([abs(residual[p]) for p in pairs]) / room
    worst = int(np.argmax(np.where(room > 1e-3, score, 0.0)))
    if score[worst] > OUTLIER_SIGMAS * sigma_mm and room[worst] > 1e-3:
        rest = [d for k, d in enumerate(distances) if k != worst]
        try:
            (solved,) = _lengths(_fit(rest, ids, origin, toward, left), [distances[worst]])
        except NotEnoughDataError:   # a distance the frame's placement needs: its residual says
            solved = distances[worst].mm - residual[pairs[worst]] / room[worst] ** 2
        raise TapeMisfitError(distances[worst], solved, sigma_mm)
    # Each position's 1-sigma uncertainty (both axes together) from the fit's covariance.
    var = dict.fromkeys(ids, 0.0)
    for i, (k, _) in enumerate(free):
        var[k] += float(normal_inv[i, i]) * sigma_mm**2
    return TapeSurvey({k: (float(x), float(y)) for k, (x, y) in fit.items()}, residual,
                      {k: math.sqrt(v) for k, v in var.items()})


def _lengths(at: dict[int, Array], distances: Sequence[TapeDistance]) -> list[float]:
    return [float(np.linalg.norm(at[d.a] - at[d.b])) for d in distances]


def _fit(distances: Sequence[TapeDistance], ids: list[int], origin: int, toward: int,
         left: int) -> dict[int, Array]:
    """Least squares from a start that places the markers one by one."""
    at = _place(distances, ids, origin, toward, left)
    free = _free(ids, origin, toward)
    x = np.array([at[k][axis] for k, axis in free])
    for _ in range(50):
        pos = _positions(x, free, ids)
        r = np.array([d.mm - s for d, s in zip(distances, _lengths(pos, distances), strict=True)])
        jac = _jacobian(pos, distances, free)
        step, *_ = np.linalg.lstsq(jac, r, rcond=None)
        x = x - step
        if np.max(np.abs(step)) < 1e-9:
            break
    return _positions(x, free, ids)


def _free(ids: list[int], origin: int, toward: int) -> list[tuple[int, int]]:
    """The unknowns: every coordinate but the origin's two and the y of the marker on +x."""
    return [(k, axis) for k in ids for axis in (0, 1) if k != origin and not (k == toward and axis == 1)]


def _positions(x: Array, free: list[tuple[int, int]], ids: list[int]) -> dict[int, Array]:
    pos = {k: np.zeros(2) for k in ids}
    for value, (k, axis) in zip(x, free, strict=True):
        pos[k][axis] = value
    return pos


def _jacobian(pos: dict[int, Array], distances: Sequence[TapeDistance], free: list[tuple[int, int]]) -> Array:
    """d(residual)/d(unknowns): the residual is measured minus solved length."""
    col = {u: i for i, u in enumerate(free)}
    jac = np.zeros((len(distances), len(free)))
    for row, d in enumerate(distances):
        v = pos[d.a] - pos[d.b]
        u = v / max(float(np.linalg.norm(v)), 1e-9)
        for k, sign in ((d.a, -1.0), (d.b, 1.0)):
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
