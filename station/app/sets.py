"""Sets of runs in the run log: ``station calibrate`` and ``station compare``.

Reads runs and the config snapshots that produced them, calls the pure calibrator and
comparison, stores what it found beside the runs, and hands back values; nothing prints.
"""

from __future__ import annotations

import datetime as dt
import enum
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from station.core.calibrator import (
    AppliedCalibration,
    Estimate,
    Method,
    StraightCalibration,
    UMBmark,
    calibrate_straight,
    umbmark,
)
from station.core.compare import Comparison, compare
from station.core.endfit import EndFit, EndRun, fit_end_points, program_of
from station.core.kinematics import Rotate, Step, WheelModel
from station.core.measure import RunKind
from station.core.wheelfit import RunTrack, WheelFit, fit_wheels
from station.errors import InputFileError, OutputError, StationError
from station.io.config import RobotConfig
from station.io.records import read_dataclass, to_plain
from station.io.runlog import RunLog, StoredRun
from station.io.tomlio import Table

SQUARES = {"square_cw", "square_ccw"}


class SetKind(enum.Enum):
    """What a set's runs can calibrate: the seed paper's straight runs, UMBmark's squares, or an
    omni or mecanum robot's wheels (translations, rotations and squares together)."""

    STRAIGHT = "straight"
    SQUARE = "square"        # CW and CCW squares together
    WHEELS = "wheels"        # an omni or mecanum robot's runs, every kind (core.endfit)


class ThetaSource(enum.Enum):
    """Where eq. (4)'s wheel rotations came from."""

    ENCODERS = "encoders"    # the robot's encoder log, run by run
    COMMANDED = "commanded"  # L / (D/2): what the robot was told to turn


@dataclass(frozen=True)
class SetRuns:
    """The runs of one or more sets, and the robot and protocol they were measured with."""

    names: tuple[str, ...]
    runs: list[StoredRun]
    kind: SetKind
    d_left_mm: float
    d_right_mm: float
    separation_mm: float
    length_mm: float
    applied: AppliedCalibration | None
    configs: dict[str, list[dict[str, Any]]]   # by set: the config snapshots its runs were measured with
    notes: tuple[str, ...] = ()                 # what was left out of it, and why
    model: WheelModel | None = None             # the nominal wheels (core.kinematics)

    @property
    def label(self) -> str:
        return "+".join(self.names)

    def errors(self) -> tuple[np.ndarray, np.ndarray]:
        """The runs' (x_e, y_e), mm, each an (N,) array: an omni or mecanum set's translations'
        (a rotation's x_e, y_e are its centre's stray, not its error)."""
        runs = [r for r in self.runs
                if self.kind is not SetKind.WHEELS or r["kind"] == RunKind.TRANSLATION.value]
        return np.array([r["x_e_mm"] for r in runs]), np.array([r["y_e_mm"] for r in runs])


@dataclass(frozen=True)
class SetCalibration:
    """A set's calibration: the seed paper's (straight runs) or UMBmark's (squares), and the
    warnings a person must read before using it.
    """

    set_runs: SetRuns
    method: Method
    straight: StraightCalibration | None
    umbmark: UMBmark | None
    theta_source: ThetaSource
    warnings: tuple[str, ...]
    wheels: WheelFit | None = None   # the whole-trajectory fit, when every run has its wheel angles
    end_fit: EndFit | None = None    # an omni or mecanum robot's wheels, from the runs' end points


@dataclass(frozen=True)
class SetComparison:
    """Two sets compared by eq. (6)-(7), with the warnings about what was compared."""

    before: SetRuns
    after: SetRuns
    comparison: Comparison
    warnings: tuple[str, ...]


def load_set(db: Path, names: tuple[str, ...], *, trajectories: bool = False) -> SetRuns:
    """The runs of the named sets (``trajectories``: with each run's, for the whole-trajectory
    fit); refuses mixed protocols and mixed robots with a reason."""
    if not db.exists():
        raise InputFileError(db, "run log not found (station analyze or station import writes it)")
    runs: list[StoredRun] = []
    by_set: dict[str, list[dict[str, Any]]] = {}
    with RunLog(db) as log:
        for name in names:
            r, c = log.set_runs(name, trajectories=trajectories)
            if not r:
                raise StationError(f"{db}: set {name!r} has no runs (sets in this log: "
                                   f"{', '.join(log.sets()) or 'none'})")
            runs += r
            by_set[name] = c
    configs = [c for snaps in by_set.values() for c in snaps]
    label = "+".join(names)
    geometry = {(_robot(c).model(), c.get("protocol", {}).get("length_mm", 1500.0)) for c in configs}
    if len(geometry) != 1:
        raise StationError(f"{db}: the runs of set {label!r} were measured with different robots or "
                           f"lengths ({sorted(str(g) for g in geometry)}); re-analyse them with one config")
    applied = {_applied(c) for c in configs}
    if len(applied) != 1:
        raise StationError(f"{db}: the runs of set {label!r} ran with different calibrations; a set is "
                           "one robot in one state")
    model, length = next(iter(geometry))
    notes: tuple[str, ...] = ()
    if model.drive.holonomic:   # every kind of run goes into the one fit of its wheels
        kind = SetKind.WHEELS
        d_l = d_r = b = math.nan
    else:
        runs, kind, notes = _one_protocol(db, runs, configs, label)
        (d_l, d_r), b = model.diameters_mm, model.size_mm
    return SetRuns(names, runs, kind, d_l, d_r, b, length, next(iter(applied)), by_set, notes, model)


def _robot(snapshot: dict[str, Any]) -> RobotConfig:
    """The ``[robot]`` of a config snapshot."""
    return read_dataclass(RobotConfig, Table(snapshot["robot"], Path("run log config snapshot"), "robot"))


def _one_protocol(db: Path, runs: list[StoredRun], configs: list[dict[str, Any]],
                  label: str) -> tuple[list[StoredRun], SetKind, tuple[str, ...]]:
    """The runs a calibration takes from a set: its straight runs or its squares (both
    directions). A set holding both (each run's kind is read from its path) keeps the kind its
    config's ``[protocol]`` expects, or the more numerous; the others are named and left out."""
    straight = [r for r in runs if r["kind"] == "straight"]
    squares = [r for r in runs if r["kind"] in SQUARES]
    others = sorted({r["kind"] for r in runs} - SQUARES - {"straight"})
    if others:
        raise StationError(f"{db}: set {label!r} holds runs of kind {', '.join(others)}, which no "
                           "calibration takes")
    if not straight:
        return squares, SetKind.SQUARE, ()
    if not squares:
        return straight, SetKind.STRAIGHT, ()
    expected = {c.get("protocol", {}).get("kind", "straight") for c in configs}
    keep_squares = expected <= SQUARES if len(expected) == 1 else len(squares) > len(straight)
    kept, left = (squares, straight) if keep_squares else (straight, squares)
    what = ("squares", "straight runs") if keep_squares else ("straight runs", "squares")
    where = ", ".join(f"{r['video']} run {r['idx']}" for r in left)
    note = (f"set {label!r} holds {len(left)} {what[1]} beside its {len(kept)} {what[0]}: calibrated from "
            f"the {what[0]}, the {what[1]} left out ({where})")
    return kept, SetKind.SQUARE if keep_squares else SetKind.STRAIGHT, (note,)


def _applied(snapshot: dict[str, Any]) -> AppliedCalibration | None:
    data = snapshot.get("applied_calibration")
    if data is None:
        return None
    return read_dataclass(AppliedCalibration, Table(data, Path("run log config snapshot"),
                                                    "applied_calibration"))


def calibrate_set(db: Path, names: str | tuple[str, ...], *, store: bool = True,
                  wheels: bool = True) -> SetCalibration:
    """The seed paper's factors for straight runs, UMBmark for CW and CCW squares; stored in the log.
    ``wheels``: fit the whole trajectories too, where the runs kept them (a fit over every frame:
    a caller that shows only the factors leaves it out)."""
    sr = load_set(db, (names,) if isinstance(names, str) else names, trajectories=wheels)
    warnings: list[str] = list(sr.notes)
    if sr.applied is not None:
        warnings.append(f"set {sr.label!r} ran with a calibration already (from set {sr.applied.from_set!r}, "
                        f"{sr.applied.date}): these factors are relative to it; the JSON's 'compounded' "
                        "gives the totals")
    try:
        straight = _straight(sr, warnings) if sr.kind is SetKind.STRAIGHT else None
        umb = _umbmark(sr, warnings) if sr.kind is SetKind.SQUARE else None
        end = _end_fit(sr, warnings) if sr.kind is SetKind.WHEELS else None
    except ValueError as err:
        raise StationError(f"{db}: set {sr.label!r}: {err}") from err
    theta = ThetaSource.ENCODERS if _has_encoders(sr) else ThetaSource.COMMANDED
    fit = _wheels(sr, warnings) if wheels else None
    method = Method.SEED if straight else Method.UMBMARK if umb else Method.WHEELS
    result = SetCalibration(sr, method, straight, umb, theta, tuple(warnings), fit, end)
    if not store:
        return result
    kept = _record(db, "calibrations", {"set_name": sr.label, "method": result.method.value},
                   calibration_json(result))
    return result if kept is None else replace(result, warnings=(*result.warnings, kept))


def _wheels(sr: SetRuns, warnings: list[str]) -> WheelFit | None:
    """The whole-trajectory fit over the set's runs, when each kept its track and wheel angles."""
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
    assert sr.model is not None
    try:
        fit = fit_wheels(runs, sr.model)
    except ValueError as err:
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
    )  # fmt: skip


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


@dataclass(frozen=True)
class Factor:
    """One figure of a calibration, with its interval where the method gives one."""

    key: str          # as the report's factors.csv names it
    estimate: Estimate

    def json(self) -> dict[str, Any]:
        """The estimate as JSON: value, std_error, ci95."""
        e = self.estimate
        return {"value": e.value, "std_error": e.std_error, "ci95": [e.ci95[0], e.ci95[1]]}


def factor_table(sc: SetCalibration) -> list[Factor]:
    """Every figure of a calibration: the seed's lambda (deg), F_lat, F_lon, c_L, c_R; UMBmark's."""
    rows: list[Factor] = []
    if sc.straight is not None:
        s, deg = sc.straight, math.degrees(1.0)
        rows += [Factor("lambda_heading_deg", s.lambda_heading.scaled(deg)),
                 Factor("lambda_chord_deg", s.lambda_chord.scaled(deg)), Factor("F_lat", s.f_lat),
                 Factor("F_lon", s.f_lon), Factor("c_L", s.c_left), Factor("c_R", s.c_right)]
    if sc.umbmark is not None:
        nan = math.nan
        rows += [Factor(name, Estimate(getattr(sc.umbmark, name), nan, (nan, nan)))
                 for name in ("e_max_syst_mm", "alpha_rad", "beta_rad", "e_d", "e_b", "wheel_separation_mm",
                              "c_left", "c_right")]
    if sc.end_fit is not None:
        f = sc.end_fit

        def normal(value: float, sd: float) -> Estimate:
            return Estimate(value, sd, (value - 1.96 * sd, value + 1.96 * sd))

        assert sc.set_runs.model is not None
        wheels = zip(f.model.diameters_mm, f.sigma_diameters_mm, sc.set_runs.model.diameters_mm, strict=True)
        for k, (d, sd, base) in enumerate(wheels):
            rows += [Factor(f"D_{k + 1}_mm", normal(d, sd)),
                     Factor(f"c_{k + 1}", normal(d / base, sd / base))]
        rows.append(Factor("size_mm", normal(f.model.size_mm, f.sigma_size_mm)))
    return rows


def factors_of(sc: SetCalibration) -> tuple[float, float]:
    """The wheel multipliers (c_L, c_R) the calibration gives, whichever method it used."""
    if sc.straight is not None:
        return sc.straight.c_left.value, sc.straight.c_right.value
    if sc.end_fit is not None:   # an omni or mecanum robot's are per wheel: applied_calibration's
        return 1.0, 1.0
    assert sc.umbmark is not None
    return sc.umbmark.c_left, sc.umbmark.c_right


def applied_calibration(sc: SetCalibration, date: dt.date | None = None,
                        method: Method | None = None) -> AppliedCalibration:
    """What the after set's station.toml records: the factors the robot will run with; by
    ``method`` (default: the set's own, the seed's or UMBmark's), or the whole-trajectory fit's.

    Raises :class:`StationError` when the set has no calibration of that method."""
    day = (date or dt.datetime.now(dt.UTC).date()).isoformat()
    if method is Method.TRAJECTORY:
        w = sc.wheels
        if w is None:
            raise StationError(f"set {sc.set_runs.label!r} has no whole-trajectory fit: it needs the robot's "
                               "encoder log beside every video ([encoders] in station.toml)")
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
    if method is not None and method is not sc.method:
        raise StationError(f"set {sc.set_runs.label!r} gives a {sc.method.value} calibration, not "
                           f"{method.value}")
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


def compare_sets(db: Path, before: str, after: str, *, store: bool = True) -> SetComparison:
    """Eq. (6)-(7) and the tests on two sets; stored in the run log."""
    if before == after:
        raise StationError(f"{db}: set {before!r} compared with itself: name the set measured before the "
                           "calibration and the one measured after it")
    b, a = load_set(db, (before,)), load_set(db, (after,))
    if (b.kind, b.length_mm) != (a.kind, a.length_mm):
        raise StationError(f"{db}: sets {before!r} ({b.kind.value}, {b.length_mm:g} mm) and {after!r} "
                           f"({a.kind.value}, {a.length_mm:g} mm) ran different protocols; they cannot be "
                           "compared")
    warnings = [*b.notes, *a.notes]
    if a.applied is None:
        warnings.append(f"set {after!r} records no calibration ([applied_calibration] in its station.toml): "
                        "nothing says what the robot ran with")
    elif a.applied.from_set != before:
        warnings.append(f"set {after!r} ran with the calibration from set {a.applied.from_set!r}, "
                        f"not from {before!r}")
    if b.applied is not None and a.applied is not None and b.applied == a.applied:
        warnings.append(f"sets {before!r} and {after!r} ran with the same calibration")
    try:
        cmp = compare(*b.errors(), *a.errors())
    except ValueError as err:
        raise StationError(f"{db}: {before!r} against {after!r}: {err}") from err
    result = SetComparison(b, a, cmp, tuple(warnings))
    if not store:
        return result
    kept = _record(db, "comparisons", {"before_set": before, "after_set": after}, comparison_json(result))
    return result if kept is None else replace(result, warnings=(*result.warnings, kept))


def _record(db: Path, table: str, key: dict[str, str], result: dict[str, Any]) -> str | None:
    """Store a result in the log; when the log cannot take it (an archive on a read-only share, a
    full disk), the result is still the answer: a warning saying so instead of an error."""
    try:
        with RunLog(db) as log:
            log.store_result(table, key, result)
    except OutputError as err:
        return f"the result was not recorded in the run log: {err}"
    return None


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
