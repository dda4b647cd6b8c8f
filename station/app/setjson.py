"""A set's calibration and a comparison of two sets as JSON: what ``station calibrate --json``
and ``station compare --json`` print and the run log stores beside the runs, built here once."""

from __future__ import annotations

import math
from typing import Any

from station.app.sets import SetCalibration, SetComparison, SetRuns, factor_table, factors_of
from station.core.endfit import EndFit
from station.core.kinematics import WheelModel
from station.core.wheelfit import WheelFit
from station.io.records import to_plain


def wheels_json(fit: WheelFit) -> dict[str, Any]:
    m = fit.model
    out: dict[str, Any] = {
        "kinematics": m.drive.value, "wheel_diameters_mm": list(m.diameters_mm),
        "sd_wheel_diameters_mm": list(fit.sigma_diameters_mm), "size_mm": m.size_mm,
        "sd_size_mm": fit.sigma_size_mm, "size_fitted": fit.size_fitted,
        "d_per_size_mm": list(fit.d_per_size),
        "clock_offset_s": fit.clock_offset_s, "rms_mm": fit.rms_mm, "frames": fit.frames,
        "scale_sigma": fit.scale_sigma}
    if not m.drive.holonomic:   # a differential drive's by the names the seed and UMBmark use
        out |= {"wheel_diameter_left_mm": fit.d_left_mm, "wheel_diameter_right_mm": fit.d_right_mm,
                "wheel_separation_mm": fit.separation_mm, "sd_wheel_diameter_left_mm": fit.sigma_d_left_mm,
                "sd_wheel_diameter_right_mm": fit.sigma_d_right_mm,
                "sd_wheel_separation_mm": fit.sigma_separation_mm, "separation_fitted": fit.separation_fitted,
                "d_per_separation_mm": list(fit.d_per_separation)}
    return out


def end_fit_json(fit: EndFit, nominal: WheelModel) -> dict[str, Any]:
    """The end-point fit as JSON; its diameter factors are over the config's ``nominal`` wheels,
    as ``--toml`` writes them (the fit measures the wheels themselves)."""
    m = fit.model
    return {"kinematics": m.drive.value, "wheels": list(m.drive.wheel_names),
            "wheel_diameters_mm": list(m.diameters_mm), "sd_wheel_diameters_mm": list(fit.sigma_diameters_mm),
            "diameter_factors": list(m.factors_over(nominal)), "size_name": m.drive.size_name,
            "size_mm": m.size_mm,
            "sd_size_mm": fit.sigma_size_mm, "size_fitted": fit.size_fitted, "runs": fit.runs,
            "chi2_per_dof": fit.chi2_per_dof, "residual_mm": fit.residual_mm, "scale_sigma": fit.scale_sigma}


def calibration_json(sc: SetCalibration) -> dict[str, Any]:
    """The calibration as ``station calibrate --json`` prints it and the run log stores it."""
    sr = sc.set_runs
    nominal = ({"kinematics": sr.model.drive.value, "wheel_diameters_mm": list(sr.model.diameters_mm),
                "size_mm": sr.model.size_mm} if sr.model is not None and sr.model.drive.holonomic else
               {"wheel_diameter_left_mm": sr.d_left_mm, "wheel_diameter_right_mm": sr.d_right_mm,
                "wheel_separation_mm": sr.separation_mm})
    out: dict[str, Any] = {
        "set": sr.label, "method": sc.method.value, "n": len(sr.runs), "length_mm": sr.length_mm,
        "nominal": nominal,
        "theta_source": sc.theta_source.value, "warnings": list(sc.warnings),
        "applied_calibration": None if sr.applied is None else to_plain(sr.applied),
        "runs": [{"video": r["video"], "index": r["idx"], "kind": r["kind"], "x_e_mm": r["x_e_mm"],
                  "y_e_mm": r["y_e_mm"]} for r in sr.runs],
    }
    if sc.straight is not None:
        c = sc.straight
        est = {f.key: f.json() for f in factor_table(sc)}
        out |= {
            "lambda_deg": {"heading": est["lambda_heading_deg"], "chord": est["lambda_chord_deg"],
                           "used": c.lambda_used.value},
            "f_lat": est["F_lat"], "f_lon": est["F_lon"], "c_left": est["c_L"], "c_right": est["c_R"],
            "corrected_wheel_diameter_mm": {"left": c.wheel_diameter_left_mm,
                                            "right": c.wheel_diameter_right_mm},
        }
    if sc.umbmark is not None:
        out["umbmark"] = to_plain(sc.umbmark) | {"alpha_deg": math.degrees(sc.umbmark.alpha_rad),
                                                 "beta_deg": math.degrees(sc.umbmark.beta_rad)}
    if sc.wheels is not None:
        out["whole_trajectory"] = wheels_json(sc.wheels)
    if sc.end_fit is not None:
        assert sr.model is not None
        out["wheels"] = end_fit_json(sc.end_fit, sr.model)
    if sr.applied is not None and sc.end_fit is None:
        c_l, c_r = factors_of(sc)
        out["compounded"] = {"c_left": sr.applied.c_left * c_l, "c_right": sr.applied.c_right * c_r}
    return out


def comparison_json(sc: SetComparison) -> dict[str, Any]:
    """The comparison as ``station compare --json`` prints it and the run log stores it."""
    c = sc.comparison

    def side(sr: SetRuns, summary: Any) -> dict[str, Any]:
        return {"set": sr.label, **to_plain(summary),
                "applied_calibration": None if sr.applied is None else to_plain(sr.applied),
                "radial_mm": [math.hypot(r["x_e_mm"], r["y_e_mm"]) for r in sr.runs]}

    return {"before": side(sc.before, c.before), "after": side(sc.after, c.after),
            "improvement_pct": c.improvement_pct, "improvement_ci95": list(c.improvement_ci95),
            "welch_p": c.welch_p, "mann_whitney_p": c.mann_whitney_p, "significant": c.significant,
            "verdict": c.verdict, "warnings": list(sc.warnings)}
