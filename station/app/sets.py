"""Sets of runs in the run log, and what is made of them.

A set is read back with the config snapshots its runs were measured with (one robot, one
protocol, one calibration applied, or a clear refusal); :mod:`station.app.calibrate` and
:mod:`station.app.comparison` make their results of it, :mod:`station.app.setjson` their JSON,
and :func:`record_result` stores those beside the runs. Nothing here prints.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from station.core.calibrator import (
    AppliedCalibration,
    Estimate,
    Method,
    StraightCalibration,
    UMBmark,
)
from station.core.compare import Comparison
from station.core.endfit import EndFit
from station.core.kinematics import WheelModel
from station.core.measure import RunKind
from station.core.wheelfit import WheelFit
from station.errors import InputFileError, OutputError, StationError
from station.io.config import StoredConfig, read_snapshot
from station.io.runlog import RunLog, StoredRun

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


def load_set(db: Path, names: tuple[str, ...], *, trajectories: bool = False,
             flagged: bool = False) -> SetRuns:
    """The runs of the named sets (``trajectories``: with each run's, for the whole-trajectory
    fit; ``flagged``: with those of sources stored flagged, which are otherwise left out and
    named); refuses mixed protocols and mixed robots with a reason."""
    if not db.exists():
        raise InputFileError(db, "run log not found (station analyze or station import writes it)")
    runs: list[StoredRun] = []
    by_set: dict[str, list[dict[str, Any]]] = {}
    said: list[str] = []
    with RunLog(db) as log:
        for name in names:
            r, c = log.set_runs(name, trajectories=trajectories, flagged=flagged)
            marked = log.flagged_sources(name)
            said += flagged_notes(name, marked, taken=flagged)
            if not r:
                left = (f"; {len(marked)} flagged source(s) left out (--include-flagged takes them)"
                        if marked and not flagged else "")
                raise StationError(f"{db}: set {name!r} has no runs{left} (sets in this log: "
                                   f"{', '.join(log.sets()) or 'none'})")
            runs += r
            by_set[name] = c
    configs = [c for snaps in by_set.values() for c in snaps]
    label = "+".join(names)
    stored = [read_snapshot(c, f"{db}: a config snapshot of set {label!r}") for c in configs]
    geometry = {(s.robot.model(), s.protocol.length_mm) for s in stored}
    if len(geometry) != 1:
        raise StationError(f"{db}: the runs of set {label!r} were measured with different robots or "
                           f"lengths ({sorted(str(g) for g in geometry)}); re-analyse them with one config")
    applied = {s.applied_calibration for s in stored}
    if len(applied) != 1:
        raise StationError(f"{db}: the runs of set {label!r} ran with different calibrations; a set is "
                           "one robot in one state")
    model, length = next(iter(geometry))
    notes: tuple[str, ...] = ()
    if model.drive.holonomic:   # every kind of run goes into the one fit of its wheels
        kind = SetKind.WHEELS
        d_l = d_r = b = math.nan
    else:
        runs, kind, notes = _one_protocol(db, runs, stored, label)
        (d_l, d_r), b = model.diameters_mm, model.size_mm
    return SetRuns(names, runs, kind, d_l, d_r, b, length, next(iter(applied)), by_set, (*said, *notes),
                   model)


def flagged_notes(name: str, sources: list[tuple[str, str, int]], *, taken: bool) -> list[str]:
    """What a set's flagged sources are, and whether their runs were taken."""
    if not sources:
        return []
    runs = sum(n for _, _, n in sources)
    why = "; ".join(f"{Path(p).name}: {reason}" for p, reason, _ in sources)
    if taken:
        return [f"set {name!r}: {runs} run(s) of {len(sources)} flagged source(s) taken, as asked "
                f"(--include-flagged): {why}"]
    return [f"set {name!r}: {runs} run(s) of {len(sources)} flagged source(s) left out (--include-flagged "
            f"takes them): {why}"]


def _one_protocol(db: Path, runs: list[StoredRun], configs: list[StoredConfig],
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
    expected = {c.protocol.kind.value for c in configs}
    keep_squares = expected <= SQUARES if len(expected) == 1 else len(squares) > len(straight)
    kept, left = (squares, straight) if keep_squares else (straight, squares)
    what = ("squares", "straight runs") if keep_squares else ("straight runs", "squares")
    where = ", ".join(f"{r['video']} run {r['idx']}" for r in left)
    note = (f"set {label!r} holds {len(left)} {what[1]} beside its {len(kept)} {what[0]}: calibrated from "
            f"the {what[0]}, the {what[1]} left out ({where})")
    return kept, SetKind.SQUARE if keep_squares else SetKind.STRAIGHT, (note,)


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


def record_result(db: Path, table: str, key: dict[str, str], result: dict[str, Any]) -> str | None:
    """Store a result in the log; when the log cannot take it (an archive on a read-only share, a
    full disk), the result is still the answer: a warning saying so instead of an error."""
    try:
        with RunLog(db) as log:
            log.store_result(table, key, result)
    except OutputError as err:
        return f"the result was not recorded in the run log: {err}"
    return None


