"""A floor frame from tape distances (core.tape): the positions back, a wrong distance named."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from station.core.errors import InvalidValueError, NotEnoughDataError
from station.core.tape import TapeDistance, TapeMisfitError, WallDistance, solve_tape

# Five markers laid by eye, no right angle among them (mm, a frame of the lab's own).
TRUE = {10: (-500.0, 650.0), 11: (760.0, 700.0), 12: (2000.0, 640.0), 13: (-480.0, -620.0),
        14: (760.0, -700.0)}


def taped(sigma_mm: float, seed: int = 0) -> list[TapeDistance]:
    rng = np.random.default_rng(seed)
    return [TapeDistance(a, b, math.dist(TRUE[a], TRUE[b]) + float(rng.normal(0.0, sigma_mm)))
            for a, b in itertools.combinations(sorted(TRUE), 2)]


def in_frame(origin: int, toward: int) -> dict[int, np.ndarray]:
    """The true positions in the frame the survey puts them in: origin at 0, +x toward ``toward``."""
    o = np.array(TRUE[origin])
    e = np.array(TRUE[toward]) - o
    e /= np.linalg.norm(e)
    rot = np.array([[e[0], e[1]], [-e[1], e[0]]])
    return {k: rot @ (np.array(p) - o) for k, p in TRUE.items()}


def test_exact_distances_give_the_positions_in_the_frame_asked_for() -> None:
    s = solve_tape(taped(0.0), origin=10, toward=12, left=11, sigma_mm=0.5)
    want = in_frame(10, 12)
    for k, p in s.positions_mm.items():
        assert np.allclose(p, want[k], atol=1e-6)
    assert s.positions_mm[11][1] > 0 and s.positions_mm[13][1] < 0     # +y on the side of "left"
    assert s.rms_mm < 1e-6


@pytest.mark.parametrize("wall", [False, True])
def test_a_tapes_errors_give_positions_within_their_stated_sigma(wall: bool) -> None:
    errors, sigmas = [], []
    for seed in range(40):
        s = solve_tape(taped(0.5, seed), origin=10, toward=12, left=11, sigma_mm=0.5,
                       wall=to_wall(0.5, seed + 100) if wall else ())
        want = in_frame(10, 12)
        for k in (11, 13, 14, 12):
            errors.append(float(np.linalg.norm(np.array(s.positions_mm[k]) - want[k])))
            sigmas.append(s.position_sigma_mm[k])
    ratio = float(np.sqrt(np.mean(np.square(np.array(errors) / np.array(sigmas)))))
    assert 0.75 < ratio < 1.3   # the stated sigma is the error's, neither far wider nor narrower


def test_a_distance_typed_wrong_is_named_with_what_the_others_say() -> None:
    wrong = [TapeDistance(d.a, d.b, d.mm + 12.0) if (d.a, d.b) == (11, 14) else d for d in taped(0.3)]
    with pytest.raises(TapeMisfitError, match=r"11-14 = 1412\.\d+ mm does not fit the others: they put those "
                                              r"markers 1(39|40)\d\.\d mm apart \(\+1[123]\.\d mm"):
        solve_tape(wrong, origin=10, toward=12, left=11, sigma_mm=0.5)


def test_too_few_distances_are_refused_with_how_many_are_needed() -> None:
    few = taped(0.0)[:7]   # 2 n - 3 = 7 fixes five markers, with none to spare
    with pytest.raises(NotEnoughDataError, match="at least 8 are needed"):
        solve_tape(few, origin=10, toward=12, left=11, sigma_mm=0.5)
    with pytest.raises(InvalidValueError, match="three different"):
        solve_tape(taped(0.0), origin=10, toward=12, left=12, sigma_mm=0.5)
    with pytest.raises(InvalidValueError, match="given twice"):
        solve_tape([*taped(0.0), TapeDistance(12, 10, 2500.0)], origin=10, toward=12, left=11, sigma_mm=0.5)


# A wall along y = 1000 in the lab's own frame, the markers below it.
WALL_Y = 1000.0


def to_wall(sigma_mm: float, seed: int = 1, ids: tuple[int, ...] = (10, 11, 12, 13)) -> list[WallDistance]:
    rng = np.random.default_rng(seed)
    return [WallDistance(k, WALL_Y - TRUE[k][1] + float(rng.normal(0.0, sigma_mm))) for k in ids]


def test_distances_to_a_wall_put_the_wall_where_it_is_and_steady_the_markers() -> None:
    s = solve_tape(taped(0.0), origin=10, toward=12, left=11, sigma_mm=0.5, wall=to_wall(0.0))
    want = in_frame(10, 12)
    for k, p in s.positions_mm.items():
        assert np.allclose(p, want[k], atol=1e-6)
    assert s.wall is not None and s.rms_mm < 1e-6
    # The line, back in the lab's frame: its normal points from the wall toward the markers (-y).
    e = np.array(TRUE[12]) - np.array(TRUE[10])
    frame_angle = math.atan2(e[1], e[0])
    normal = s.wall[0] + frame_angle
    assert math.cos(normal) == pytest.approx(0.0, abs=1e-9) and math.sin(normal) == pytest.approx(-1.0)
    # Taped with errors, the positions are known better with the wall than without it.
    with_wall = solve_tape(taped(0.5), origin=10, toward=12, left=11, sigma_mm=0.5, wall=to_wall(0.5))
    without = solve_tape(taped(0.5), origin=10, toward=12, left=11, sigma_mm=0.5)
    assert sum(with_wall.position_sigma_mm.values()) < 0.95 * sum(without.position_sigma_mm.values())
    assert set(with_wall.wall_residuals_mm) == {10, 11, 12, 13}


def test_a_distance_to_the_wall_typed_wrong_is_named() -> None:
    wrong = [WallDistance(w.marker, w.mm + 15.0) if w.marker == 13 else w for w in to_wall(0.3)]
    with pytest.raises(TapeMisfitError, match=r"from marker 13 to the wall = 163\d\.\d+ mm does not fit the "
                                              r"others: they put that marker 16[12]\d\.\d mm from it"):
        solve_tape(taped(0.3), origin=10, toward=12, left=11, sigma_mm=0.5, wall=wrong)
    with pytest.raises(NotEnoughDataError, match="at least 3 are needed"):
        solve_tape(taped(0.0), origin=10, toward=12, left=11, sigma_mm=0.5, wall=to_wall(0.0)[:2])
    with pytest.raises(NotEnoughDataError, match="marker 15 has a distance to the wall but none"):
        solve_tape(taped(0.0), origin=10, toward=12, left=11, sigma_mm=0.5,
                   wall=[*to_wall(0.0), WallDistance(15, 300.0)])
    with pytest.raises(InvalidValueError, match="given twice"):
        solve_tape(taped(0.0), origin=10, toward=12, left=11, sigma_mm=0.5,
                   wall=[*to_wall(0.0), WallDistance(10, 350.0)])
