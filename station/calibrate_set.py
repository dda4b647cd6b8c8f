"""``station calibrate SET``: the odometry calibrator on a set of runs from the run log."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from station.calibrator import StraightCalibration, calibrate_straight
from station.errors import InputFileError, StationError
from station.io.runlog import RunLog


@dataclass(frozen=True)
class SetCalibration:
    set_name: str
    runs: list[dict[str, Any]]
    calibration: StraightCalibration
    nominal: dict[str, float]


def calibrate_set(db: Path, set_name: str) -> SetCalibration:
    """Straight-run factors of ``set_name``; the nominal robot comes from the runs' own config."""
    if not db.exists():
        raise InputFileError(db, "run log not found (station analyze writes it)")
    with RunLog(db) as log:
        runs, configs = log.set_runs(set_name)
        known = log.sets()
    if not runs:
        sets = ", ".join(known) or "none"
        raise StationError(f"{db}: set {set_name!r} has no runs (sets in this log: {sets})")
    kinds = sorted({r["kind"] for r in runs})
    if kinds != ["straight"]:
        raise StationError(f"{db}: set {set_name!r} mixes or lacks straight runs ({', '.join(kinds)}); the "
                           "seed paper's factors need straight runs of one commanded length")
    geometry = {(c["robot"]["wheel_diameter_left_mm"], c["robot"]["wheel_diameter_right_mm"],
                 c["robot"]["wheel_separation_mm"], c.get("protocol", {}).get("length_mm", 1500.0))
                for c in configs}
    if len(geometry) != 1:
        raise StationError(f"{db}: the runs of set {set_name!r} were analysed with different robots or "
                           f"lengths ({sorted(geometry)}); re-analyse them with one config")
    d_l, d_r, b, length = next(iter(geometry))
    cal = calibrate_straight(
        np.array([r["x_e_mm"] for r in runs]), np.array([r["y_e_mm"] for r in runs]),
        np.array([r["dtheta_rad"] for r in runs]),
        np.array([r["chord_rad"] if r["chord_rad"] is not None else math.nan for r in runs]),
        length_mm=length, d_left_mm=d_l, d_right_mm=d_r, separation_mm=b,
    )  # fmt: skip
    return SetCalibration(set_name, runs, cal, {"wheel_diameter_left_mm": d_l, "wheel_diameter_right_mm": d_r,
                                                "wheel_separation_mm": b, "length_mm": length})


def to_json(sc: SetCalibration) -> dict[str, Any]:
    c = sc.calibration

    def est(e: Any, scale: float = 1.0) -> dict[str, float]:
        return {"value": e.value * scale, "std_error": e.std_error * scale,
                "ci95": [e.ci95[0] * scale, e.ci95[1] * scale]}

    return {
        "set": sc.set_name, "n": c.n, "length_mm": c.length_mm, "nominal": sc.nominal,
        "lambda_deg": {"heading": est(c.lambda_heading, math.degrees(1)),
                       "chord": est(c.lambda_chord, math.degrees(1)), "used": c.lambda_used.value},
        "f_lat": est(c.f_lat), "f_lon": est(c.f_lon), "c_left": est(c.c_left), "c_right": est(c.c_right),
        "corrected_wheel_diameter_mm": {"left": c.wheel_diameter_left_mm, "right": c.wheel_diameter_right_mm},
        "runs": [{"video": r["video"], "index": r["idx"], "x_e_mm": r["x_e_mm"], "y_e_mm": r["y_e_mm"]}
                 for r in sc.runs],
    }


def summary_lines(sc: SetCalibration) -> list[str]:
    c = sc.calibration

    def fmt(e: Any, digits: int = 5) -> str:
        return f"{e.value:.{digits}f} (95 % {e.ci95[0]:.{digits}f} to {e.ci95[1]:.{digits}f})"

    lam = c.lambda_chord if c.lambda_used.value == "chord" else c.lambda_heading
    h, ch = c.lambda_heading, c.lambda_chord
    return [
        f"set {sc.set_name!r}: {c.n} straight runs of {c.length_mm:g} mm",
        f"  lambda {math.degrees(lam.value):+.4f} deg from the {c.lambda_used.value} "
        f"(heading {math.degrees(h.value):+.4f} +- {math.degrees(h.std_error):.4f}, "
        f"chord {math.degrees(ch.value):+.4f} +- {math.degrees(ch.std_error):.4f})",
        f"  F_lat {fmt(c.f_lat)}   F_lon {fmt(c.f_lon)}",
        f"  wheel command multipliers: c_L {fmt(c.c_left)}   c_R {fmt(c.c_right)}",
        f"  corrected wheel diameters: left {c.wheel_diameter_left_mm:.3f} mm, "
        f"right {c.wheel_diameter_right_mm:.3f} mm",
    ]
