"""Calibrations and comparisons as the lines a person reads in a terminal."""

from __future__ import annotations

import math
from typing import Any

from station.calibrator import Estimate
from station.sets import SetCalibration, SetComparison


def estimate_text(e: Estimate, digits: int = 5) -> str:
    """A value with its bootstrap 95 % interval."""
    return f"{e.value:.{digits}f} (95 % {e.ci95[0]:.{digits}f} to {e.ci95[1]:.{digits}f})"


def calibration_lines(sc: SetCalibration) -> list[str]:
    sr = sc.set_runs
    lines: list[str] = []
    if sc.straight is not None:
        c = sc.straight
        lam = c.lambda_chord if c.lambda_used.value == "chord" else c.lambda_heading
        h, ch = c.lambda_heading, c.lambda_chord
        lines += [
            f"set {sr.label!r}: {c.n} straight runs of {c.length_mm:g} mm; wheel rotations {sc.theta_source}",
            f"  lambda {math.degrees(lam.value):+.4f} deg from the {c.lambda_used.value} "
            f"(heading {math.degrees(h.value):+.4f} +- {math.degrees(h.std_error):.4f}, "
            f"chord {math.degrees(ch.value):+.4f} +- {math.degrees(ch.std_error):.4f})",
            f"  F_lat {estimate_text(c.f_lat)}   F_lon {estimate_text(c.f_lon)}",
            f"  wheel command multipliers: c_L {estimate_text(c.c_left)}   c_R {estimate_text(c.c_right)}",
            f"  corrected wheel diameters: left {c.wheel_diameter_left_mm:.3f} mm, "
            f"right {c.wheel_diameter_right_mm:.3f} mm",
        ]
    if sc.umbmark is not None:
        u = sc.umbmark
        lines += [
            f"set {sr.label!r}: UMBmark, {u.n_cw} CW and {u.n_ccw} CCW squares of {sr.length_mm:g} mm",
            f"  centres of gravity: CW ({u.x_cg_cw_mm:+.2f}, {u.y_cg_cw_mm:+.2f}) mm, "
            f"CCW ({u.x_cg_ccw_mm:+.2f}, {u.y_cg_ccw_mm:+.2f}) mm; E_max,syst {u.e_max_syst_mm:.2f} mm",
            f"  alpha {math.degrees(u.alpha_rad):+.4f} deg   beta {math.degrees(u.beta_rad):+.4f} deg",
            f"  E_d = D_R/D_L {u.e_d:.6f}   E_b {u.e_b:.6f}: wheelbase {u.wheel_separation_mm:.2f} mm",
            f"  odometry diameter factors: c_L {u.c_left:.6f}   c_R {u.c_right:.6f}",
        ]
    return lines + [f"  WARNING: {w}" for w in sc.warnings]


def comparison_lines(sc: SetComparison) -> list[str]:
    c = sc.comparison

    def side(name: str, s: Any) -> str:
        return (f"  {name:7s} {s.n} runs: radial error {s.mean_radial_mm:7.2f} mm mean, "
                f"{s.sd_radial_mm:6.2f} SD; x_e {s.mean_x_e_mm:+7.2f}, y_e {s.mean_y_e_mm:+7.2f} mm mean")

    lines = [f"before {sc.before.label!r} against after {sc.after.label!r}",
             side("before", c.before), side("after", c.after),
             f"  mean error improvement index {c.improvement_pct:.1f} % "
             f"(bootstrap 95 % {c.improvement_ci95[0]:.1f} to {c.improvement_ci95[1]:.1f} %)",
             f"  {c.verdict}; Welch's t-test p = {c.welch_p:.3g}"]
    if sc.after.applied is not None:
        a = sc.after.applied
        lines.append(f"  the after set ran with c_L {a.c_left:.5f}, c_R {a.c_right:.5f} "
                     f"({a.method.value}, from set {a.from_set!r}, {a.date})")
    return lines + [f"  WARNING: {w}" for w in sc.warnings]
