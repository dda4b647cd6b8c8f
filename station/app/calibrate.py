"""``station calibrate``: a set's odometry calibration, by the method its runs allow.

The seed paper's F_lat and F_lon from straight runs, UMBmark from CW and CCW squares, an omni or
mecanum robot's wheels from its runs' end points, and the whole-trajectory fit over every frame
where the runs kept their tracks and wheel angles; then what the after set's robot runs with.
Reads the runs through :mod:`station.app.sets`, calls the pure calibrators, stores the result.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from station.app.setjson import calibration_json
from station.app.sets import (
    SQUARES,
    SetCalibration,
    SetKind,
    SetRuns,
    ThetaSource,
    factors_of,
    load_set,
    record_result,
)
from station.core.calibrator import (
    AppliedCalibration,
    Method,
    StraightCalibration,
    UMBmark,
    calibrate_straight,
    umbmark,
)
from station.core.endfit import EndFit, EndRun, fit_end_points, program_of
from station.core.errors import CoreError, NotEnoughDataError
from station.core.kinematics import Rotate, Step, WheelModel
from station.core.measure import RunKind
from station.core.wheelfit import RunTrack, WheelFit, dead_reckoned, fit_wheels
from station.errors import StationError
from station.io.records import to_plain
from station.io.runlog import StoredRun
from station.io.tomlio import dump_toml


def calibrate_set(db: Path, names: str | tuple[str, ...], *, store: bool = True,
                  wheels: bool = True, flagged: bool = False, partial: bool = False) -> SetCalibration:
    """The seed paper's factors for straight runs, UMBmark for CW and CCW squares; stored in the log.
    ``wheels``: fit the whole trajectories too, where the runs kept them (a fit over every frame:
    a caller that shows only the factors leaves it out); ``flagged``: take the runs of sources
    stored flagged too (app.sets.load_set); ``partial``: a set with too few runs to calibrate
    comes back without factors, why among its warnings (a report still shows its runs), and is
    not stored."""
    sr = load_set(db, (names,) if isinstance(names, str) else names, trajectories=wheels, flagged=flagged)
    warnings: list[str] = list(sr.notes)
    if sr.applied is not None:
        warnings.append(f"set {sr.label!r} ran with a calibration already (from set {sr.applied.from_set!r}, "
                        f"{sr.applied.date}): these factors are relative to it; the JSON's 'compounded' "
                        "gives the totals")
    try:
        straight = _straight(sr, warnings) if sr.kind is SetKind.STRAIGHT else None
        umb = _umbmark(sr, warnings) if sr.kind is SetKind.SQUARE else None
        end = _end_fit(sr, warnings) if sr.kind is SetKind.WHEELS else None
    except NotEnoughDataError as err:
        if not partial:
            raise StationError(f"{db}: set {sr.label!r}: {err}") from err
        warnings.append(f"no factors: {err}")
        straight = umb = end = None
    except CoreError as err:
        raise StationError(f"{db}: set {sr.label!r}: {err}") from err
    calibrated = straight is not None or umb is not None or end is not None
    theta = ThetaSource.ENCODERS if _has_encoders(sr) else ThetaSource.COMMANDED
    fit = _wheels(sr, warnings) if wheels and calibrated else None
    method = {SetKind.STRAIGHT: Method.SEED, SetKind.SQUARE: Method.UMBMARK}.get(sr.kind, Method.WHEELS)
    result = SetCalibration(sr, method, straight, umb, theta, tuple(warnings), fit, end)
    if not store or not calibrated:
        return result
    kept = record_result(db, "calibrations", {"set_name": sr.label, "method": result.method.value},
                         calibration_json(result))
    return result if kept is None else replace(result, warnings=(*result.warnings, kept))


def run_tracks(sr: SetRuns) -> list[RunTrack] | None:
    """Each run's stored track and wheel angles (app.store.run_trajectory), or None when a run
    has none (no encoder log)."""
    tracks = [r.get("trajectory") for r in sr.runs]
    if not all(tracks):
        return None
    runs = []
    for text in tracks:
        d = json.loads(str(text))   # a frame without the marker is null: NaN in the arrays
        arrays = {k: np.array(d[k], dtype=np.float64)
                  for k in ("t_s", "x_mm", "y_mm", "heading_rad", "log_t_s")}
        # Logs before schema 6 kept a differential drive's two wheels by name.
        wheels = d["log_wheels_rad"] if "log_wheels_rad" in d else [d["log_left_rad"], d["log_right_rad"]]
        x0, y0, h0 = (float(v) for v in d["start"])
        runs.append(RunTrack(**arrays, log_wheels_rad=np.array(wheels, dtype=np.float64).T,
                             start=(x0, y0, h0)))
    return runs


def _wheels(sr: SetRuns, warnings: list[str]) -> WheelFit | None:
    """The whole-trajectory fit over the set's runs, when each kept its track and wheel angles."""
    runs = run_tracks(sr)
    if runs is None:
        return None
    assert sr.model is not None
    try:
        fit = fit_wheels(runs, sr.model)
    except CoreError as err:
        warnings.append(f"no whole-trajectory fit: {err}")
        return None
    fit = fit.with_scale_sigma(_scale_sigma(sr))
    if not fit.size_fitted:
        moves = " and ".join(f"the {name} by {d:+.4f}" for name, d in zip(
            sr.model.drive.wheel_names, fit.d_per_size, strict=True))
        warnings.append(f"the whole-trajectory fit holds the {sr.model.drive.size_name} at its nominal "
                        "value: these runs do not turn on the spot, so they cannot tell it from the "
                        "diameters. Its intervals leave out what an error in the nominal value costs: each "
                        f"mm moves {moves} mm")
    return fit


def _has_encoders(sr: SetRuns) -> bool:
    return all(r["theta_left_rad"] is not None for r in sr.runs)


def _straight(sr: SetRuns, warnings: list[str]) -> StraightCalibration:
    theta = None
    if _has_encoders(sr):
        theta = np.array([r["theta_left_rad"] for r in sr.runs])
    elif any(r["theta_left_rad"] is not None for r in sr.runs):
        warnings.append("only some runs have encoder wheel rotations; all use the commanded L / (D/2)")
    x_e, y_e = sr.errors()
    return calibrate_straight(
        x_e, y_e, np.array([r["dtheta_rad"] for r in sr.runs]),
        np.array([r["chord_rad"] if r["chord_rad"] is not None else math.nan for r in sr.runs]),
        length_mm=sr.length_mm, d_left_mm=sr.d_left_mm, d_right_mm=sr.d_right_mm,
        separation_mm=sr.separation_mm, theta_left_rad=theta,
        sigma_mm=np.array([r["sigma_mm"] for r in sr.runs]),
        common_sigma_mm=np.array([r.get("common_sigma_mm") or 0.0 for r in sr.runs]),
        lateral_sigma_mm=np.array([r.get("lateral_sigma_mm") or r["sigma_mm"] for r in sr.runs]),
        lateral_common_sigma_mm=np.array([_first(r.get("lateral_common_sigma_mm"), r.get("common_sigma_mm"),
                                                 0.0) for r in sr.runs]),
    )  # fmt: skip


def _first(*values: float | None) -> float:
    """The first value that a log holds (older logs lack the newer columns)."""
    return next(v for v in values if v is not None)


def _end_fit(sr: SetRuns, warnings: list[str]) -> EndFit:
    """An omni or mecanum robot's wheels from its runs' end points (core.endfit), planned on the
    calibration it ran with, if any."""
    assert sr.model is not None
    planned = sr.model
    if sr.applied is not None and sr.applied.wheel_factors:
        planned = planned.scaled(sr.applied.wheel_factors, sr.applied.size_mm)
    runs, unmatched = [], 0
    for r in sr.runs:
        program = tuple(_program(r, sr.length_mm))
        stops = tuple(tuple(w) for w in json.loads(r.get("waypoints") or "[]"))
        if len(program) > 1 and len(stops) != len(program) - 1:
            unmatched += 1
        heading_sd = r.get("heading_sigma_rad") or HEADING_SIGMA_RAD
        runs.append(EndRun(program, r["x_s_mm"], r["y_s_mm"], _turned(r, sr.length_mm), r["sigma_mm"],
                           heading_sd, stops if len(stops) == len(program) - 1 else (),
                           sigma_start_heading_rad=heading_sd / math.sqrt(2)))   # the start rest's share
    if unmatched:
        warnings.append(f"{unmatched} run(s) of several steps did not stop once between each two of them: "
                        "their end points only, not their corners, went into the fit")
    kinds = {r["kind"] for r in sr.runs}
    directions = {round(r.get("direction_deg") or 0.0, 3) for r in sr.runs
                  if r["kind"] == RunKind.TRANSLATION.value}
    if len(directions) < 2 and not any(RunKind(k).square for k in kinds):
        ways = ", ".join(f"{d:g}" for d in sorted(directions))
        warnings.append(f"the translations all went one way ({ways} "
                        "deg): the wheels are told apart only by runs in two directions or more")
    if RunKind.ROTATION.value not in kinds and not kinds & SQUARES:
        warnings.append(f"no rotations on the spot: the {sr.model.drive.size_name} is held at its nominal "
                        "value")
    return fit_end_points(runs, planned).with_scale_sigma(_scale_sigma(sr))


def _scale_sigma(sr: SetRuns) -> float:
    """How well the mapping's scale is known, relative: the error the runs share (the lens's and
    the survey's, 1 sigma at each run's ends) over the runs' length. It stretches every run alike,
    so no fit over them can see it, and it belongs in every diameter's interval."""
    shared = [r.get("common_sigma_mm") or 0.0 for r in sr.runs]
    return float(np.median(shared)) / sr.length_mm if shared else 0.0


HEADING_SIGMA_RAD = 1e-3   # a run's heading change, when its log predates keeping its uncertainty


def _program(r: StoredRun, length_mm: float) -> list[Step]:
    """What a run of the log was told to drive."""
    return program_of(RunKind(r["kind"]), length_mm, direction_deg=r.get("direction_deg") or 0.0,
                      turn_deg=r.get("turn_deg") or 0.0)


def _turned(r: StoredRun, length_mm: float) -> float:
    """A run's heading change, unwrapped: the commanded turn plus the measured error (under half a
    turn either way)."""
    commanded = math.radians(sum(s.angle_deg for s in _program(r, length_mm) if isinstance(s, Rotate)))
    return commanded + math.remainder(r["dtheta_rad"] - commanded, 2 * math.pi)


def _umbmark(sr: SetRuns, warnings: list[str]) -> UMBmark:
    eps = {k: np.array([[r["x_e_mm"], r["y_e_mm"]] for r in sr.runs if r["kind"] == k]) for k in SQUARES}
    for k, e in eps.items():
        if 0 < len(e) < 5:
            warnings.append(f"{len(e)} {k} run(s); UMBmark asks for 5 in each direction")
    if not all(r["odo_x_s_mm"] is not None for r in sr.runs):
        warnings.append("not every run has an odometry end pose (encoder log): those runs' return error is "
                        "the stop minus the start, right for a robot that closed the square on its own "
                        "odometry")
    return umbmark(eps["square_cw"], eps["square_ccw"], side_mm=sr.length_mm, separation_mm=sr.separation_mm)


def calibrated_model(sc: SetCalibration, method: Method | None = None) -> WheelModel | None:
    """The robot's geometry as ``method`` (default: the set's own) corrects it: the seed's
    corrected diameters, UMBmark's diameter factors and wheelbase, or the whole-trajectory fit's
    wheels; None for a method that gives none (an omni or mecanum robot's end-point fit gives
    its own model too)."""
    nominal = sc.set_runs.model
    if nominal is None:
        return None
    method = method or sc.method
    if method is Method.TRAJECTORY and sc.wheels is not None:
        return sc.wheels.model
    if sc.end_fit is not None:
        return sc.end_fit.model
    if method is Method.SEED and sc.straight is not None:
        c = sc.straight
        return nominal.scaled([c.wheel_diameter_left_mm / nominal.diameters_mm[0],
                               c.wheel_diameter_right_mm / nominal.diameters_mm[1]])
    if method is Method.UMBMARK and sc.umbmark is not None:
        u = sc.umbmark
        return nominal.scaled([u.c_left, u.c_right], u.wheel_separation_mm)
    return None


@dataclass(frozen=True)
class OdometryTracks:
    """One run's truth and the robot's dead reckoning with the nominal and the calibrated
    geometry, from the run's start pose, as TUM files, and how far each strays from the truth."""

    video: str
    index: int
    files: dict[str, Path]              # truth, nominal, calibrated
    nominal_rms_mm: float
    calibrated_rms_mm: float


Pose = tuple[np.ndarray, np.ndarray, np.ndarray]   # x mm, y mm, heading rad at a run's frames


def _odometries(sc: SetCalibration, method: Method | None) -> list[tuple[StoredRun, RunTrack, Pose, Pose]]:
    """Each run with its stored track and the robot's dead reckoning from the run's start pose
    with the nominal and with the calibrated geometry. Raises :class:`StationError` when the
    runs kept no wheel angles or the method gives no geometry."""
    runs = run_tracks(sc.set_runs)
    model = calibrated_model(sc, method)
    nominal = sc.set_runs.model
    if runs is None or model is None or nominal is None:
        raise StationError(f"set {sc.set_runs.label!r}: no run kept the robot's wheel angles ([encoders] in "
                           "station.toml), so there is no odometry to write")
    return [(stored, run, dead_reckoned(run, nominal), dead_reckoned(run, model))
            for stored, run in zip(sc.set_runs.runs, runs, strict=True)]


def write_odometry_tracks(sc: SetCalibration, folder: Path,
                          method: Method | None = None) -> list[OdometryTracks]:
    """Each run's truth, nominal and calibrated odometry (``<set>_<video>.run<i>.<which>.tum``)
    into ``folder``, for evo to show what the calibration changed. Raises :class:`StationError`
    when the runs kept no wheel angles or the method gives no geometry."""
    from station.app.exports import output_stems
    from station.io.tum import write_poses

    odometries = _odometries(sc, method)
    stems = output_stems([Path(r["video"]) for r in sc.set_runs.runs])
    out = []
    for stored, run, nominal, calibrated in odometries:
        stem = f"{sc.set_runs.label}_{stems[Path(stored['video'])]}.run{stored['idx']}"
        where = f"run {stored['idx']} of {stored['video']}"
        files = {"truth": write_poses(run.t_s, run.x_mm, run.y_mm, run.heading_rad,
                                      folder / f"{stem}.truth.tum", comment=f"station: {where}, tracked")}
        rms = {}
        for which, (x, y, h) in (("nominal", nominal), ("calibrated", calibrated)):
            files[which] = write_poses(run.t_s, x, y, h, folder / f"{stem}.{which}.tum",
                                       comment=f"station: {where}, dead-reckoned with the {which} geometry")
            d = np.hypot(x - run.x_mm, y - run.y_mm)
            rms[which] = float(np.sqrt(np.nanmean(d**2)))
        out.append(OdometryTracks(str(stored["video"]), int(stored["idx"]), files, rms["nominal"],
                                  rms["calibrated"]))
    return out


def write_odometry_bag(sc: SetCalibration, folder: Path, method: Method | None = None) -> Path:
    """One bag of the set's runs (``<set>.odometry``, MCAP): ``/ground_truth`` (every tracked
    pose of every run), ``/odom_nominal`` and ``/odom_calibrated`` (each run's dead reckoning from
    its start pose with either geometry), on the video's clock, the runs one after another; for
    ``evo_ape bag BAG /odom_calibrated /ground_truth`` over all of them at once."""
    from station.io.atomic import output_folder
    from station.io.rosbag import write_poses_bag

    odometries = _odometries(sc, method)
    output_folder(folder)
    topics: dict[str, list[np.ndarray]] = {"/ground_truth": [], "/odom_nominal": [], "/odom_calibrated": []}
    for _, run, nominal, calibrated in odometries:
        for topic, (x, y, h) in (("/ground_truth", (run.x_mm, run.y_mm, run.heading_rad)),
                                 ("/odom_nominal", nominal), ("/odom_calibrated", calibrated)):
            topics[topic].append(np.column_stack([run.t_s, x, y, h]))
    return write_poses_bag(folder / f"{sc.set_runs.label}.odometry",
                           {k: np.concatenate(v) for k, v in topics.items()}, frame_id="floor")


def require_method(sc: SetCalibration, method: Method | None) -> None:
    """Refuse a calibration ``method`` the set cannot give (UMBmark asked of straight runs, the
    whole-trajectory fit without encoder logs), so that no figure of another method passes for
    it; None: the set's own."""
    if method is None or method is sc.method:
        return
    if method is Method.TRAJECTORY:
        if sc.wheels is None:
            raise StationError(f"set {sc.set_runs.label!r} has no whole-trajectory fit: it needs the robot's "
                               "encoder log beside every video ([encoders] in station.toml)")
        return
    raise StationError(f"set {sc.set_runs.label!r} gives a {sc.method.value} calibration, not "
                       f"{method.value} (its runs are {sc.set_runs.kind.value} runs)")


def applied_calibration(sc: SetCalibration, date: dt.date | None = None,
                        method: Method | None = None) -> AppliedCalibration:
    """What the after set's station.toml records: the factors the robot will run with; by
    ``method`` (default: the set's own, the seed's or UMBmark's), or the whole-trajectory fit's.

    Raises :class:`StationError` when the set has no calibration of that method."""
    day = (date or dt.datetime.now(dt.UTC).date()).isoformat()
    require_method(sc, method)
    if method is Method.TRAJECTORY:
        w = sc.wheels
        assert w is not None
        # Absolute diameters: whatever the robot ran with, the fit measured its wheels themselves.
        nominal = sc.set_runs.model
        if nominal is not None and nominal.drive.holonomic:
            factors = tuple(round(c, 6) for c in w.model.factors_over(nominal))
            return AppliedCalibration(sc.set_runs.label, day, 1.0, 1.0, Method.TRAJECTORY,
                                      wheel_factors=factors, size_mm=round(w.model.size_mm, 3))
        d = (sc.set_runs.d_left_mm + sc.set_runs.d_right_mm) / 2
        return AppliedCalibration(sc.set_runs.label, day, round(w.d_left_mm / d, 6),
                                  round(w.d_right_mm / d, 6), Method.TRAJECTORY,
                                  wheel_separation_mm=round(w.separation_mm, 3))
    if sc.end_fit is not None:
        # Absolute: the fit measured the wheels themselves, whatever the robot planned with.
        f, nominal = sc.end_fit, sc.set_runs.model
        assert nominal is not None
        factors = tuple(round(c, 6) for c in f.model.factors_over(nominal))
        return AppliedCalibration(sc.set_runs.label, day, 1.0, 1.0, Method.WHEELS, wheel_factors=factors,
                                  size_mm=round(f.model.size_mm, 3))
    c_l, c_r = factors_of(sc)
    applied = sc.set_runs.applied
    if applied is not None:   # calibrating an after set: the robot needs the totals
        c_l, c_r = applied.c_left * c_l, applied.c_right * c_r
    # Six decimals, as a person types them into firmware: 1e-6 of 1.5 m is 1.5 um.
    c_l, c_r = round(c_l, 6), round(c_r, 6)
    if sc.straight is not None:
        return AppliedCalibration(sc.set_runs.label, day, c_l, c_r, Method.SEED,
                                  round(sc.straight.f_lat.value, 6), round(sc.straight.f_lon.value, 6))
    assert sc.umbmark is not None
    return AppliedCalibration(sc.set_runs.label, day, c_l, c_r, Method.UMBMARK,
                              wheel_separation_mm=round(sc.umbmark.wheel_separation_mm, 3))


def write_applied_calibration(sc: SetCalibration, path: Path, *, method: Method | None = None) -> Path:
    """The ``[applied_calibration]`` table the robot runs with (:func:`applied_calibration`), as a
    file to append to the after set's station.toml."""
    applied = applied_calibration(sc, method=method)
    table = {k: v for k, v in to_plain(applied).items() if v is not None}
    dump_toml({"applied_calibration": table}, path, header=(
        f"The calibration from set {sc.set_runs.label!r}, for the robot to run with. Append this\n"
        "table to the after set's station.toml, so that its results say what the robot ran with."))
    return path
