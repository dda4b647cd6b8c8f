"""``station compare``: a before set against an after set, eq. (6)-(7) and the tests."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from station.app.setjson import comparison_json
from station.app.sets import SetComparison, load_set, record_result
from station.core.compare import compare
from station.core.errors import CoreError
from station.errors import StationError


def compare_sets(db: Path, before: str, after: str, *, store: bool = True,
                 flagged: bool = False) -> SetComparison:
    """Eq. (6)-(7) and the tests on two sets; stored in the run log. ``flagged``: take the runs
    of sources stored flagged too."""
    if before == after:
        raise StationError(f"{db}: set {before!r} compared with itself: name the set measured before the "
                           "calibration and the one measured after it")
    b, a = load_set(db, (before,), flagged=flagged), load_set(db, (after,), flagged=flagged)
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
    except CoreError as err:
        raise StationError(f"{db}: {before!r} against {after!r}: {err}") from err
    result = SetComparison(b, a, cmp, tuple(warnings))
    if not store:
        return result
    kept = record_result(db, "comparisons", {"before_set": before, "after_set": after},
                         comparison_json(result))
    return result if kept is None else replace(result, warnings=(*result.warnings, kept))
