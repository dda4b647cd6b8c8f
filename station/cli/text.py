"""What the station measured, as the lines a person reads in a terminal.

Each renderer returns lines; the commands print them (the demo indents them under its steps).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from station.app.budget import InputBudget
from station.app.checks import session_effect
from station.app.rows import RejectedJson, RunJson
from station.app.selfcal import SessionLens
from station.app.sets import SetCalibration, SetComparison
from station.core.bundle import WHAT_IF
from station.core.measure import RunResult
from station.vision.lens import LensCalibration
from station.vision.survey import SurveyResult


def lens_lines(cal: LensCalibration) -> list[str]:
    """The lens calibration: intrinsics, distortion, reprojection RMS, coverage, views dropped."""
    k = cal.intrinsics
    worst = max(cal.views, key=lambda v: v.rms_px)
    lines = [f"lens calibrated from {len(cal.views)} of {cal.candidates} views showing the board",
             f"  fx {k.fx:.2f}  fy {k.fy:.2f}  cx {k.cx:.2f}  cy {k.cy:.2f} px  ({k.width_px}x{k.height_px})",
             "  k1 {:+.5f}  k2 {:+.5f}  p1 {:+.6f}  p2 {:+.6f}  k3 {:+.5f}".format(*k.dist),
             f"  reprojection RMS {cal.rms_px:.3f} px (worst view {worst.source}: {worst.rms_px:.3f} px); "
             f"corners cover {cal.coverage:.0%} of the image"]
    if cal.square_corners:
        total = sum(v.corners for v in cal.views)
        lines.append(f"  {cal.square_corners} of {total} corners located again from the black squares' edges "
                     f"(reprojection RMS {cal.detector_rms_px:.3f} px on the detector's corners alone)")
    if cal.distinct_poses:
        lines.append(f"  the board was held at {cal.distinct_poses} distinct pose(s); "
                     + (f"no board corner reached the image's {', '.join(cal.uncovered)}" if cal.uncovered
                        else "its corners reached every ninth of the image"))
    if cal.dropped:
        lines.append(f"  dropped views: {', '.join(cal.dropped)}")
    return lines + [f"  WARNING: {w}" for w in cal.warnings]


def session_lens_lines(lens: SessionLens | None, name: str = "") -> list[str]:
    """How the session's own evidence bore on the lens it was measured with."""
    if lens is None:
        return []
    where = f" ({name})" if name else ""
    if not lens.refined:
        return [f"  lens{where}: the camera file's, as it is ({lens.note})"]
    k, k0 = lens.camera.intrinsics, lens.start.intrinsics
    used = ", ".join(f"{n} {c}" for n, c in lens.corners.items() if c)
    return [f"  lens{where}: refined with the session's evidence (corners: {used}): "
            f"fx {lens.focal_change:+.2%}, principal point ({k.cx - k0.cx:+.1f}, {k.cy - k0.cy:+.1f}) px; "
            f"expected mapping error {lens.working_sigma_mm:.2f} mm "
            f"{'where the robot rested' if lens.corners.get('rest') else 'over the floor markers'}"]


def measured_lens_lines(lens: SessionLens | None, runs: Sequence[RunResult], height_mm: float | None,
                        name: str = "", camera_file_runs: Sequence[RunResult] = ()) -> list[str]:
    """The lens a video's runs were measured with (:func:`session_lens_lines`), what the session
    changed in them (``camera_file_runs``: the runs as the camera file's lens measured them), and
    what limits them on their marker's plane, ``height_mm`` up (:func:`lens_budget_lines`; not
    said when the height is not known)."""
    if lens is None:
        return []
    budget = {} if height_mm is None else lens.budget_mm([(r.start, r.stop) for r in runs], height_mm)
    lengths = [math.hypot(r.stop.x_mm - r.start.x_mm, r.stop.y_mm - r.start.y_mm) for r in runs]
    effect = session_effect(lens, runs, camera_file_runs)
    return (session_lens_lines(lens, name) + ([f"    {effect}"] if effect else [])
            + lens_budget_lines(budget, max(lengths, default=None)))


def lens_budget_lines(budget: Mapping[str, float], length_mm: float | None = None) -> list[str]:
    """What limits a run's end point, from :meth:`SessionLens.budget_mm`: the lens's share now,
    and what it would be with each of the lab's measurements made exact. ``length_mm``: the
    runs' length, to say it per metre (F_lon's share: a run's length is its scale)."""
    if "now" not in budget:
        return []
    per = f" ({budget['now'] / length_mm:.1e} of its length, which F_lon inherits)" if length_mm else ""
    better = ", ".join(f"{budget[k]:.2f} with {text}" for k, text in WHAT_IF.items() if k in budget)
    return [f"    a run's end point inherits {budget['now']:.2f} mm from the lens and the survey{per}; "
            f"it would be {better}"]


ADVICE = {
    "floor": "say how flat it is ([floor] flatness_mm, slope_mm_per_m) or measure its heights "
             "([[floor.heights]])",
    "marker height": "measure the marker's height with a height gauge and say so ([robot_marker] "
                     "height_sigma_mm)",
    "lens and survey": "see the line above",
    "survey": "survey the floor markers more carefully and further apart, and say so ([floor] "
              "position_sigma_mm)",
}


def input_lines(b: InputBudget | None) -> list[str]:
    """What each of the lab's inputs leaves in a run's end point, shared by the video's runs,
    which of them is the largest, and what measuring it better would buy."""
    if b is None:
        return []
    parts = ", ".join(f"{k} {v:.2f}" for k, v in b.shares.items())
    assumed = " (assumed: [floor] says nothing of it)" if b.floor_assumed else ""
    return [f"    the runs share {b.total_mm:.2f} mm (1 sigma) of an end point: {parts} mm "
            f"({b.total_mm / b.length_mm:.1e} of a run's length, which F_lon inherits whole)",
            f"      marker height +- {b.height_sigma_mm:g} mm; floor {b.floor_said}{assumed}",
            f"      the {b.largest}'s is the largest: known exactly, the runs would share "
            f"{b.without_mm(b.largest):.2f} mm; {ADVICE[b.largest]}"]


def survey_lines(result: SurveyResult) -> list[str]:
    """The floor survey: the camera's centre, mm per pixel, and each marker's residual."""
    c = result.camera.pose.center_mm
    used = [m for m in result.markers if m.used]
    n_points = sum(m.id < 0 for m in used)
    what = f"{len(used) - n_points} floor markers" + (f" and {n_points} surveyed points" if n_points else "")
    lines = [f"camera pose solved from {what} over "
             f"{result.frames} frames: centre ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm, "
             f"{result.camera.mm_per_px(0.0):.3f} mm/px on the floor",
             f"  residual RMS {result.rms_mm:.3f} mm, {result.rms_px:.3f} px",
             "  marker  frames  residual_mm  residual_px"]
    for m in result.markers:
        note = "" if m.used else "   <- disagrees with the others: left out, check its position"
        name = f"{m.id:6d}" if m.id >= 0 else f"{'p' + str(-m.id):>6s}"
        lines.append(f"  {name}  {m.frames:6d}  {m.residual_mm:11.3f}  {m.residual_px:11.3f}{note}")
    if result.missing:
        lines.append(f"  not seen: {', '.join(map(str, result.missing))}")
    return lines


def _what(r: RunJson) -> str:
    """A run's kind as the table names it: a translation with its direction, a rotation its turn."""
    if r.get("direction_deg") is not None:
        return f"translation at {r['direction_deg']:g} deg"
    if r.get("turn_deg") is not None:
        return f"rotation {r['turn_deg']:+g} deg"
    return r["kind"]


def runs_lines(runs: Sequence[RunJson], rejected: Sequence[RejectedJson], frames: int, seen: int,
               db_path: Path) -> list[str]:
    """The runs table, and each motion that was not a run with its reason."""
    lines = [f"{len(runs)} run(s); marker seen in {seen} of {frames} frames; run log {db_path}"]
    kinds = any(r["kind"] != "straight" for r in runs)   # a column of what each run was
    if runs:
        lines.append(f"  {'set':8s} {'video':20s} {'#':>2s} {'t_start':>8s} {'t_stop':>8s} {'x_e mm':>8s} "
                     f"{'y_e mm':>8s} {'radial':>8s} {'dtheta':>8s} {'chord':>8s} {'sd x_e':>6s} "
                     f"{'sd y_e':>6s}" + ("  run" if kinds else ""))
    for r in runs:
        chord = "" if r["chord_deg"] is None else f"{r['chord_deg']:+8.3f}"
        lines.append(f"  {r['set'][:8]:8s} {Path(r['video']).name[:20]:20s} {r['index']:2d} "
                     f"{r['t_start_s']:8.2f} {r['t_stop_s']:8.2f} {r['x_e_mm']:+8.2f} {r['y_e_mm']:+8.2f} "
                     f"{r['radial_mm']:8.2f} {r['dtheta_deg']:+8.3f} {chord:>8s} {r['sigma_mm']:6.3f} "
                     f"{r['lateral_sigma_mm']:6.3f}" + (f"  {_what(r)}" if kinds else ""))
    if not runs:
        lines.append("  no run found")
    for j in rejected:
        span = f"{j['t_start_s']:.2f}-{j['t_stop_s']:.2f} s"
        lines.append(f"  not a run: {Path(j['video']).name} {span}: {j['reason']}")
    if runs:
        lines.append("  (angles in degrees; dtheta from the marker's heading, chord = 2 atan2(y_s, x_s); "
                     "sd: 1-sigma uncertainty, mm)")
    return lines


def calibration_lines(sc: SetCalibration) -> list[str]:
    """The factors with their intervals, and the warnings."""
    sr = sc.set_runs
    lines: list[str] = []
    if sc.straight is not None:
        c = sc.straight
        lam = c.lambda_chord if c.lambda_used.value == "chord" else c.lambda_heading
        h, ch = c.lambda_heading, c.lambda_chord
        lines += [
            f"set {sr.label!r}: {c.n} straight runs of {c.length_mm:g} mm; "
            f"wheel rotations {sc.theta_source.value}",
            f"  lambda {math.degrees(lam.value):+.4f} deg from the {c.lambda_used.value} "
            f"(heading {math.degrees(h.value):+.4f} +- {math.degrees(h.std_error):.4f}, "
            f"chord {math.degrees(ch.value):+.4f} +- {math.degrees(ch.std_error):.4f})",
            f"  F_lat {c.f_lat.text()}   F_lon {c.f_lon.text()}",
            f"  wheel command multipliers: c_L {c.c_left.text()}   c_R {c.c_right.text()}",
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
    if sc.end_fit is not None:
        f = sc.end_fit
        kinds = Counter(str(r["kind"]) for r in sr.runs)
        assert sr.model is not None   # factors of the config's nominal wheels, as --toml writes them
        m = f.model
        wheels = ", ".join(f"{name} {d:.3f} +- {sd:.3f} mm (x {c:.6f})" for name, d, sd, c in zip(
            m.drive.wheel_names, m.diameters_mm, f.sigma_diameters_mm, m.factors_over(sr.model), strict=True))
        size = (f"{f.model.size_mm:.2f} +- {f.sigma_size_mm:.2f} mm" if f.size_fitted
                else f"held at {f.model.size_mm:g} mm")
        lines += [
            f"set {sr.label!r}: {f.model.drive.value} robot, {f.runs} runs "
            f"({', '.join(f'{n} {k}' for k, n in sorted(kinds.items()))}); wheels fitted to the end points "
            f"(residual {f.residual_mm:.2f} mm RMS, chi2/dof {f.chi2_per_dof:.2f}; the intervals include the "
            f"mapping's scale, {f.scale_sigma:.1e})",
            f"  wheel diameters: {wheels}",
            f"  {f.model.drive.size_name}: {size}",
        ]
    if sc.wheels is not None:
        w = sc.wheels
        drive = w.model.drive
        if drive.holonomic:
            size_name = drive.size_name
            d = ", ".join(f"{name} {v:.3f} +- {sd:.3f}" for name, v, sd in zip(
                drive.wheel_names, w.model.diameters_mm, w.sigma_diameters_mm, strict=True))
        else:
            size_name = "separation"
            d = f"left {w.d_left_mm:.3f} +- {w.sigma_d_left_mm:.3f}, right {w.d_right_mm:.3f} +- " \
                f"{w.sigma_d_right_mm:.3f}"
        b = (f"{size_name} {w.model.size_mm:.2f} +- {w.sigma_size_mm:.2f} mm" if w.size_fitted
             else f"{size_name} held at {w.model.size_mm:g} mm")
        lines += [
            f"  whole-trajectory fit ({w.frames} frames, residual {w.rms_mm:.2f} mm RMS, encoder clock "
            f"{w.clock_offset_s * 1000:+.0f} ms): wheel diameters {d} mm; {b}",
        ]
    return lines + [f"  WARNING: {w}" for w in sc.warnings]


def comparison_lines(sc: SetComparison) -> list[str]:
    """Before against after: the sets' radial errors, the improvement index and its tests."""
    c = sc.comparison

    def side(name: str, s: Any) -> str:
        return (f"  {name:7s} {s.n} runs: radial error {s.mean_radial_mm:7.2f} mm mean, "
                f"{s.sd_radial_mm:6.2f} SD; x_e {s.mean_x_e_mm:+7.2f}, y_e {s.mean_y_e_mm:+7.2f} mm mean")

    lines = [f"before {sc.before.label!r} against after {sc.after.label!r}",
             side("before", c.before), side("after", c.after),
             f"  mean error improvement index {c.improvement_pct:.1f} % "
             f"(bootstrap 95 % {c.improvement_ci95[0]:.1f} to {c.improvement_ci95[1]:.1f} %)",
             f"  {c.verdict}; Welch's t-test p = {c.welch_p:.3g}"]
    if sc.after.applied is not None and sc.after.applied.wheel_factors:
        a = sc.after.applied
        factors = ", ".join(f"{c:.5f}" for c in a.wheel_factors)
        lines.append(f"  the after set ran with wheel factors {factors}, "
                     f"size {a.size_mm:g} mm ({a.method.value}, from set {a.from_set!r}, {a.date})")
    elif sc.after.applied is not None:
        a = sc.after.applied
        lines.append(f"  the after set ran with c_L {a.c_left:.5f}, c_R {a.c_right:.5f} "
                     f"({a.method.value}, from set {a.from_set!r}, {a.date})")
    return lines + [f"  WARNING: {w}" for w in sc.warnings]
