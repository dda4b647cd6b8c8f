"""The one exception hierarchy of the station.

Every message says what was wrong, where (file, frame, marker id) and what was expected.
Expected failures (a frame without the marker) are values, not exceptions.
"""

from __future__ import annotations

from pathlib import Path


class StationError(Exception):
    """Base of every error the station raises on bad input or bad configuration."""


class InputFileError(StationError):
    """A file is missing, unreadable or not what it claims to be."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ConfigError(InputFileError):
    """A configuration or definition file has an unknown key, a missing field or a bad value."""


class VideoError(InputFileError):
    """A video cannot be opened or decoded."""


class CalibrationError(StationError):
    """The lens calibration cannot be trusted (too few views, poor coverage, no board)."""


class SurveyError(StationError):
    """The floor survey cannot be solved (too few markers, inconsistent positions)."""


__all__ = [
    "CalibrationError",
    "ConfigError",
    "InputFileError",
    "OutputError",
    "ServeError",
    "StationError",
    "SurveyError",
    "VideoError",
]


class OutputError(StationError):
    """A result cannot be written where it was asked for (no such folder, read-only, disk full).

    Nothing half-written is left behind: the station writes beside the target and renames.
    """

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ServeError(StationError):
    """A web view cannot listen where it was asked to (the port is taken, the address is not
    this machine's, a token is missing for an address beyond this machine)."""
