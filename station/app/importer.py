"""``station import``: runs measured by another instrument (motion capture, a total station).

One CSV row per run, floor frame, mm and degrees:

    protocol            straight | square_cw | square_ccw
    start_x_mm, start_y_mm, start_heading_deg      the true start pose
    stop_x_mm, stop_y_mm, stop_heading_deg         the true stop pose
    length_mm           optional; default [protocol] length_mm of the config
    odo_stop_x_mm, odo_stop_y_mm, odo_stop_heading_deg
                        optional: the stop pose the robot's own odometry computed, started
                        from the true start pose (UMBmark's return error is truth minus this)
    theta_left_rad, theta_right_rad   optional: wheel rotations during the run
    t_start_s, t_stop_s, sigma_mm     optional: times, and the instrument's uncertainty

The robot's nominal geometry (and, for an after set, ``[applied_calibration]``) come from a
station.toml; only its ``[robot]``, ``[protocol]``, ``[applied_calibration]`` tables are read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pandas as pd

from station.app.store import SessionWriter
from station.core.calibrator import AppliedCalibration
from station.core.measure import RunKind, RunResult, in_run_frame, measure_run
from station.core.odometry import OdometryRun
from station.core.segment import RestPose
from station.errors import InputFileError
from station.io.config import ProtocolConfig, RobotConfig
from station.io.records import read_dataclass, to_plain
from station.io.runlog import RunLog, VideoRecord, file_sha256
from station.io.tomlio import Table, load_toml

POSE = ("x_mm", "y_mm", "heading_deg")
REQUIRED = ("protocol", *(f"{e}_{k}" for e in ("start", "stop") for k in POSE))
OPTIONAL = ("length_mm", *(f"odo_stop_{k}" for k in POSE), "theta_left_rad", "theta_right_rad", "t_start_s",
            "t_stop_s", "sigma_mm", "run")


@dataclass(frozen=True)
class ImportConfig:
    """The part of station.toml that imported runs need."""

    robot: RobotConfig
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    applied_calibration: AppliedCalibration | None = None
    set: str = ""


def load_import_config(path: Path) -> ImportConfig:
    """The ``[robot]``, ``[protocol]``, ``[applied_calibration]`` and ``set`` of a station.toml."""
    data = load_toml(path)
    keys = ("robot", "protocol", "applied_calibration", "set")
    return read_dataclass(ImportConfig, Table({k: data[k] for k in keys if k in data}, path))


def import_snapshot(cfg: ImportConfig) -> dict[str, Any]:
    """The config snapshot stored with imported runs (marked ``source = "import"``)."""
    data = {k: v for k, v in to_plain(cfg).items() if v not in (None, "")}
    return data | {"source": "import"}


@dataclass(frozen=True)
class Imported:
    """What an import stored; ``moved_from``: the set the same file's runs were in before."""

    runs: list[RunResult]
    moved_from: str | None = None
    replaced: int = 0     # runs of an earlier version of the same file, replaced by these


def import_runs(db: Path, path: Path, cfg: ImportConfig, set_name: str, command: str,
                config_path: Path, *, move: bool = False) -> Imported:
    """Store the runs of an import CSV in the run log ``db`` as one source; importing it again
    replaces them, and so does importing a corrected version of it from the same place (the
    runs of a file are the file's, whatever was changed in it). A file whose runs are in another
    set is refused unless ``move`` (then
    ``moved_from`` says which set they left): a before set quietly emptied into an after set
    would compare the robot with itself. Raises :class:`InputFileError` naming the CSV's line
    for a bad row."""
    runs, length_mm = read_runs(path, cfg)
    sha = file_sha256(path)
    where = str(path.resolve())
    with RunLog(db) as log:
        earlier = [(s, n) for s, n in log.sources_at(where, "import") if s != sha]
        before = log.set_of(sha) or next((n for _, n in earlier), None)
        replaced = sum(len(log.runs_of(s)) for s, _ in earlier)
    moved_from = before if before not in (None, set_name) else None
    if moved_from is not None and not move:
        raise InputFileError(path, f"its runs are in set {moved_from!r} of {db} already; import it with "
                             f"--set {moved_from} to replace them there, or with --move to take them into "
                             f"{set_name!r}")
    # The CSV's length is the one its runs were measured against: the snapshot says so, or the
    # calibration would take the config's (a 750 mm square computed as 1500 mm halves alpha).
    cfg = replace(cfg, protocol=replace(cfg.protocol, length_mm=length_mm))
    writer = SessionWriter(db, {config_path: import_snapshot(cfg)}, command)
    record = VideoRecord(sha, where, set_name, 0, 0, None, None, source="import")
    if len(earlier) > 1:   # a log from before imports were known by place may hold several
        with RunLog(db) as log:
            for old, _ in earlier[:-1]:
                log.delete_video(old)
    writer.store_runs(record, runs, [], config=config_path, replaces=earlier[-1][0] if earlier else None)
    return Imported(runs, moved_from, replaced)


def read_runs(path: Path, cfg: ImportConfig) -> tuple[list[RunResult], float]:
    """The runs of an import CSV, measured in the run frame exactly as camera runs are, and the
    length they were measured against (the CSV's ``length_mm``, else the config's)."""
    try:
        table = pd.read_csv(path)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as err:
        raise InputFileError(path, f"cannot read the CSV ({err})") from err
    missing = [c for c in REQUIRED if c not in table.columns]
    if missing:
        raise InputFileError(path, f"missing column(s) {', '.join(missing)} (needs {', '.join(REQUIRED)})")
    unknown = [c for c in table.columns if c not in REQUIRED + OPTIONAL]
    if unknown:
        raise InputFileError(path, f"unknown column(s) {', '.join(map(str, unknown))} (known: "
                             f"{', '.join(REQUIRED + OPTIONAL)})")
    if table.empty:
        raise InputFileError(path, "holds no runs")
    lengths = set(table["length_mm"].dropna()) if "length_mm" in table else set()
    if len(lengths) > 1:
        raise InputFileError(path, f"runs of different lengths {sorted(lengths)}: import each length as its "
                             "own set")
    length = float(lengths.pop()) if lengths else cfg.protocol.length_mm
    where = "its length_mm column" if "length_mm" in table else "[protocol] length_mm of the config"
    if not math.isfinite(length) or length <= 0:
        raise InputFileError(path, f"a run length of {length:g} mm ({where}) is not a length")
    rows: list[dict[str, Any]] = [{str(k): v for k, v in r.items()} for r in table.to_dict("records")]
    runs = [_run(path, line, row, length) for line, row in enumerate(rows, start=2)]
    # Metres typed into the _mm columns would pass every other check and give errors a thousand
    # times too small; no lab's floor is a few millimetres wide for a run of this length.
    spread = max(max(abs(v) for v in (r.start.x_mm, r.start.y_mm, r.stop.x_mm, r.stop.y_mm)) for r in runs)
    reach = max(spread, *(math.hypot(r.x_s_mm, r.y_s_mm) for r in runs))
    if reach < length / 100:
        raise InputFileError(path, f"every pose lies within {reach:.3g} mm of the origin for runs of "
                             f"{length:g} mm: are the *_mm columns in metres? (multiply them by 1000)")
    for line, run in enumerate(runs, start=2):
        _check_length(path, line, run, length, where)
    return runs, length


def _check_length(path: Path, line: int, run: RunResult, length_mm: float, where: str) -> None:
    """Refuse a length the run itself belies: a straight run that travelled far from it, or a
    square whose return error is bigger than its side (odometry errors are a few per cent of the
    path; errors of the order of the length are a length of another protocol, or other units)."""
    if run.kind is RunKind.STRAIGHT:
        travelled = run.x_s_mm
        if abs(travelled - length_mm) > 0.5 * length_mm:
            raise InputFileError(path, f"line {line}: the run travelled {travelled:.0f} mm, but its length "
                                 f"is {length_mm:g} mm ({where}): a length of another protocol, or in other "
                                 "units?")
    elif run.radial_mm > length_mm:
        raise InputFileError(path, f"line {line}: the square's return error is {run.radial_mm:.0f} mm, more "
                             f"than its side of {length_mm:g} mm ({where}): a side of another protocol, or "
                             "in other units?")


def _num(path: Path, line: int, row: dict[str, Any], key: str, default: float | None = None) -> float:
    value = row.get(key, default)
    try:
        number = float(value) if value is not None else math.nan
    except (TypeError, ValueError):
        number = math.nan
    if math.isnan(number):
        if default is not None:
            return default
        raise InputFileError(path, f"line {line}: {key} must be a number, got {value!r}")
    return number


def _pose(path: Path, line: int, row: dict[str, Any], prefix: str, sigma_mm: float) -> RestPose:
    x, y, h = (_num(path, line, row, f"{prefix}_{k}") for k in POSE)
    return RestPose(x, y, math.radians(h), sigma_mm, 0.0, 1, 0.0, 0.0)


def _run(path: Path, line: int, row: dict[str, Any], length_mm: float) -> RunResult:
    choices = [k.value for k in RunKind]
    if row["protocol"] not in choices:
        raise InputFileError(path, f"line {line}: protocol {row['protocol']!r} is not one of {choices}")
    kind = RunKind(row["protocol"])
    sigma = _num(path, line, row, "sigma_mm", 0.0)
    start, stop = _pose(path, line, row, "start", 0.0), _pose(path, line, row, "stop", sigma)
    odometry = None
    has_odo = [not pd.isna(row.get(f"odo_stop_{k}")) for k in POSE]
    has_theta = [not pd.isna(row.get(k)) for k in ("theta_left_rad", "theta_right_rad")]
    if any(has_odo) and not all(has_odo):
        raise InputFileError(path, f"line {line}: give all of odo_stop_x_mm, odo_stop_y_mm, "
                             "odo_stop_heading_deg, or none")
    if any(has_odo) or any(has_theta):
        theta = [_num(path, line, row, k) if ok else None
                 for k, ok in zip(("theta_left_rad", "theta_right_rad"), has_theta, strict=True)]
        x_s = y_s = dth = math.nan
        if all(has_odo):
            odo = _pose(path, line, row, "odo_stop", 0.0)
            x_s, y_s = in_run_frame(start, odo)
            dth = math.remainder(odo.heading_rad - start.heading_rad, 2 * math.pi)
        odometry = OdometryRun(theta[0], theta[1], x_s, y_s, dth)
    t0 = _num(path, line, row, "t_start_s", 0.0)
    t1 = _num(path, line, row, "t_stop_s", t0)
    run = measure_run(kind, start, stop, t0, t1, length_mm=length_mm,
                      odometry=odometry if all(has_odo) else None)
    return replace(run, odometry=odometry)
