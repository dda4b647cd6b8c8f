"""Reading a robot's encoder log: CSV of time and each wheel's angle or ticks.

    t_s,left,right            (a header row; any names; time, then one column per wheel)
    0.00,0,0
    0.01,12,12

A differential drive logs left and right; an omni or mecanum robot one column per wheel, in
the order its kinematics names them (core.kinematics.Drive.wheel_names).

Angles in ``rad``, ``deg`` or ``ticks`` (with ticks per revolution), increasing when the wheel
drives forward. Time must increase and have no gap longer than ``max_gap_s``: a gap or a step
back in time is an error naming the row, never silently interpolated across.
"""

from __future__ import annotations

import csv
import enum
import math
from pathlib import Path

import numpy as np

from station.core.odometry import EncoderLog, time_fault
from station.errors import InputFileError


class AngleUnit(enum.Enum):
    """The unit of an encoder log's wheel columns."""

    RAD = "rad"
    DEG = "deg"
    TICKS = "ticks"


def read_encoder_log(path: Path, *, unit: AngleUnit = AngleUnit.RAD, ticks_per_rev: float | None = None,
                     time_offset_s: float = 0.0, max_gap_s: float = 0.25, wheels: int = 2) -> EncoderLog:
    """The log of a robot of ``wheels`` wheels on the video's clock: video time = log time +
    ``time_offset_s``."""
    columns = 1 + wheels
    if unit is AngleUnit.TICKS and not (ticks_per_rev and ticks_per_rev > 0):
        raise InputFileError(path, "encoder log in ticks needs a positive ticks_per_rev in [encoders]")
    try:
        # The numbers are ASCII; a header a logger wrote in Latin-1 ("Zeit (µs)") must not stop
        # the reading, so what is not UTF-8 there is replaced, not refused.
        with path.open(newline="", encoding="utf-8", errors="replace") as fh:
            rows = list(csv.reader(fh))
    except OSError as err:
        raise InputFileError(path, f"cannot read the encoder log ({err.strerror})") from err
    if len(rows) < 3:
        raise InputFileError(path, "encoder log needs a header row and at least two samples")
    values, lines = [], []
    for line, row in enumerate(rows[1:], start=2):
        if not row or not "".join(row).strip():
            continue
        lines.append(line)
        what = "time, left, right" if wheels == 2 else f"time and {wheels} wheels"
        try:
            values.append([float(v) for v in row[:columns]])
        except ValueError:
            raise InputFileError(path, f"line {line}: expected {columns} numbers ({what}), "
                                 f"got {row[:columns]}") from None
        if len(values[-1]) < columns or not all(math.isfinite(v) for v in values[-1]):
            raise InputFileError(path, f"line {line}: expected {columns} finite numbers ({what}), got {row}")
    data = np.asarray(values, dtype=np.float64)
    t = data[:, 0]
    fault = time_fault(t, max_gap_s)
    if fault is not None:
        kind, i = fault
        if kind == "back":
            raise InputFileError(path, f"time does not increase at line {lines[i + 1]} ({t[i]:.4f} s then "
                                 f"{t[i + 1]:.4f} s); the log must be in time order without repeats")
        raise InputFileError(path, f"gap of {t[i + 1] - t[i]:.3f} s after {t[i]:.3f} s (line "
                             f"{lines[i + 1]}); at most {max_gap_s:g} s allowed, the wheels' motion in a "
                             "gap is unknown")
    scale = {AngleUnit.RAD: 1.0, AngleUnit.DEG: math.pi / 180.0,
             AngleUnit.TICKS: 2.0 * math.pi / (ticks_per_rev or 1.0)}[unit]
    return EncoderLog(t + time_offset_s, data[:, 1:columns] * scale)
