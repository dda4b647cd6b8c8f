"""What the pure maths cannot make of the values it was given.

Raised where the problem arises, with a message that says what was wrong and what was expected;
the use cases add where (the run log, the set) and the command line prints one ``ERROR:`` line.
"""

from __future__ import annotations

from station.errors import StationError


class CoreError(StationError):
    """Base of the core's errors."""


class InvalidValueError(CoreError, ValueError):
    """A value that cannot be right (a negative time window, a wheel factor of 3), refused where
    the value is made. It is a ValueError too, so that io, reading a file into such a value,
    names the file and the key (:func:`station.io.records.read_dataclass`)."""


class NotEnoughDataError(CoreError):
    """Too few runs, directions or equations for what was asked: a calibration of one run,
    UMBmark without squares both ways, a fit with more unknowns than numbers."""


class IllPosedError(CoreError):
    """Enough data, but not the kind that pins the answer down (runs that cannot tell the
    wheels apart, a camera looking straight along the direction meant as up)."""


__all__ = ["CoreError", "IllPosedError", "InvalidValueError", "NotEnoughDataError"]
