"""What a measurement tells a view of itself while it runs: the frames, the survey, the runs.

The use cases (analyze, live) hand each frame to a :class:`View` and never wait for it; what
draws and serves it (:class:`station.present.liveview.LiveView`) sits above them, so the use
cases know only this protocol.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from station.app.selfcal import SessionLens
from station.core.measure import RunResult
from station.core.observation import Observation
from station.io.config import StationConfig
from station.vision.survey import SurveyResult


@dataclass(frozen=True)
class ViewStatus:
    """The capture's side of the status line."""

    frames_dropped: int = 0
    recording_bytes: int = 0
    reconnects: int = 0
    source: str = ""


class View(Protocol):
    """A live view of a measurement. Every call returns at once (a viewer never slows it)."""

    finished: bool

    def begin(self, title: str, cfg: StationConfig) -> None:
        """The next video of a folder: its own config and survey; the runs table goes on."""

    def set_survey(self, survey: SurveyResult, lens: SessionLens | None) -> None:
        """The session's floor markers and, when the lens was refined, what it is worth."""

    @property
    def has_survey(self) -> bool: ...

    def show(self, t_s: float, gray: NDArray[np.uint8], obs: Observation | None) -> None:
        """One frame as the measurement saw it; ``obs`` None while the floor is being surveyed."""

    def run_ended(self, index: int, run: RunResult) -> None:
        """A run the station has measured."""

    def replace_runs(self, runs: list[RunResult]) -> None:
        """The session's final runs (the whole track segmented again, with the refined lens)."""

    def set_status(self, status: ViewStatus) -> None: ...

    def note(self, text: str) -> None: ...
