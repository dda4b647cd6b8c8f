"""The use cases' own errors: a measurement made, but not one to store as it is."""

from __future__ import annotations

from station.app.results import VideoAnalysis
from station.errors import CalibrationError


class WeakLensError(CalibrationError):
    """The lens error a run's end point inherits is above ``[lens] max_sigma_mm``: the video is not
    stored, but what was measured travels with the error (``analysis``) to be shown."""

    def __init__(self, analysis: VideoAnalysis, message: str) -> None:
        super().__init__(message)
        self.analysis = analysis
