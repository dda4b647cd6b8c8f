"""Before/after comparison of two sets of runs: the seed paper's eq. (6)-(7). Pure.

    dr_i = sqrt(x_e,i^2 + y_e,i^2)                          radial error of run i
    dr_m = (mean dr_b - mean dr_a) / mean dr_b * 100 %       mean error improvement index

With N = 5 runs a set, the index alone does not say whether the improvement is real, so
the comparison adds a bootstrap interval on it (both sets resampled independently) and two
one-sided two-sample tests of "after smaller than before": Welch's t-test, and the exact
Mann-Whitney U test, which assumes nothing about the error distribution and decides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from station.core.errors import NotEnoughDataError

SIGNIFICANCE = 0.05


@dataclass(frozen=True)
class SetSummary:
    """One set's end-point errors summarised: n, mean and SD of the radial error, mean x_e, y_e (mm)."""

    n: int
    mean_radial_mm: float
    sd_radial_mm: float
    mean_x_e_mm: float
    mean_y_e_mm: float
    sd_x_e_mm: float
    sd_y_e_mm: float

    @classmethod
    def of(cls, x_e_mm: ArrayLike, y_e_mm: ArrayLike) -> SetSummary:
        """The summary of one set's (x_e, y_e) errors, mm."""
        x, y = np.asarray(x_e_mm, float), np.asarray(y_e_mm, float)
        r = np.hypot(x, y)
        return cls(int(x.size), float(r.mean()), _sd(r), float(x.mean()), float(y.mean()), _sd(x), _sd(y))


def _sd(a: NDArray[np.float64]) -> float:
    return float(np.std(a, ddof=1)) if a.size > 1 else math.nan


@dataclass(frozen=True)
class Comparison:
    """Before against after: eq. (7)'s improvement index (%) with its bootstrap interval, and
    one-sided Welch and exact Mann-Whitney p-values for "after is smaller".
    """

    before: SetSummary
    after: SetSummary
    improvement_pct: float                  # eq. (7)
    improvement_ci95: tuple[float, float]   # bootstrap percentile interval
    welch_p: float                          # one-sided: mean after < mean before
    mann_whitney_p: float                   # one-sided, exact
    significant: bool                       # Mann-Whitney p below SIGNIFICANCE

    @property
    def verdict(self) -> str:
        if self.significant:
            return f"the improvement is real (Mann-Whitney p = {self.mann_whitney_p:.3g} < {SIGNIFICANCE})"
        return (f"the improvement is NOT established at these N (Mann-Whitney p = {self.mann_whitney_p:.3g}, "
                f"needs < {SIGNIFICANCE}); measure more runs")


def improvement_index(radial_before_mm: ArrayLike, radial_after_mm: ArrayLike) -> float:
    """Eq. (7) in %: positive when the after set ends closer to where it was sent."""
    b = float(np.mean(np.asarray(radial_before_mm, float)))
    a = float(np.mean(np.asarray(radial_after_mm, float)))
    return (b - a) / b * 100.0


def compare(before_x_e_mm: ArrayLike, before_y_e_mm: ArrayLike, after_x_e_mm: ArrayLike,
            after_y_e_mm: ArrayLike, *, bootstrap: int = 4000, seed: int = 0) -> Comparison:
    """Compare the end-point errors of a before set and an after set (each at least 2 runs)."""
    rb = np.hypot(np.asarray(before_x_e_mm, float), np.asarray(before_y_e_mm, float))
    ra = np.hypot(np.asarray(after_x_e_mm, float), np.asarray(after_y_e_mm, float))
    for name, r in (("before", rb), ("after", ra)):
        if r.size < 2:
            raise NotEnoughDataError(f"the {name} set has {r.size} run(s); a comparison needs at least 2 "
                                     "in each")
    if not rb.mean() > 0:
        raise NotEnoughDataError("the before set has no error to improve on (mean radial error 0)")
    rng = np.random.default_rng(seed)
    ib = rb[rng.integers(0, rb.size, (bootstrap, rb.size))].mean(axis=1)
    ia = ra[rng.integers(0, ra.size, (bootstrap, ra.size))].mean(axis=1)
    boot = (ib - ia) / ib * 100.0
    lo, hi = np.percentile(boot, [2.5, 97.5])
    from scipy import stats  # loads in a third of a second: only when sets are compared

    welch = stats.ttest_ind(ra, rb, equal_var=False, alternative="less")
    mw = stats.mannwhitneyu(ra, rb, alternative="less", method="exact")
    p_mw = float(mw.pvalue)
    return Comparison(
        SetSummary.of(before_x_e_mm, before_y_e_mm), SetSummary.of(after_x_e_mm, after_y_e_mm),
        improvement_index(rb, ra), (float(lo), float(hi)), float(welch.pvalue), p_mw, p_mw < SIGNIFICANCE,
    )
