"""Before/after comparison: eq. (6)-(7) and its tests on two sets of end-point errors."""

from __future__ import annotations

import numpy as np
import pytest

from station.core.compare import compare, improvement_index
from station.core.errors import NotEnoughDataError


def test_improvement_index_is_eq_7() -> None:
    assert improvement_index([40.0, 60.0], [4.0, 6.0]) == pytest.approx(90.0)
    assert improvement_index([10.0], [20.0]) == pytest.approx(-100.0)


def test_a_clear_improvement_is_real_and_noise_is_not() -> None:
    rng = np.random.default_rng(3)
    bx, by = 10 + rng.normal(0, 1, 5), 45 + rng.normal(0, 2, 5)
    ax, ay = rng.normal(0, 1.5, 5), rng.normal(0, 1.5, 5)
    c = compare(bx, by, ax, ay)
    assert c.improvement_pct == pytest.approx(improvement_index(np.hypot(bx, by), np.hypot(ax, ay)))
    assert c.improvement_ci95[0] <= c.improvement_pct <= c.improvement_ci95[1]
    assert c.improvement_ci95[0] > 80.0
    # Five against five, all after below all before: the exact one-sided U test gives 1/252.
    assert c.mann_whitney_p == pytest.approx(1 / 252) and c.significant and "real" in c.verdict
    assert c.before.n == 5 and c.before.mean_y_e_mm == pytest.approx(by.mean())
    # Two draws of the same robot: no improvement is claimed.
    same = compare(bx, by, 10 + rng.normal(0, 1, 5), 45 + rng.normal(0, 2, 5))
    assert not same.significant and "NOT established" in same.verdict


def test_a_comparison_needs_two_runs_a_side() -> None:
    with pytest.raises(NotEnoughDataError, match="after set has 1 run"):
        compare([1.0, 2.0], [0.0, 0.0], [1.0], [0.0])
