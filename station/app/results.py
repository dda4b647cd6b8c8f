"""What a use case hands back: one video measured, a folder measured.

These values sit low in ``station.app`` so that the use cases (analyze, batch, live, doctor)
and what they feed (the run-log writer, the JSON rows, the demo) all depend on them, and
nothing here depends back on a use case.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from station.app.selfcal import SessionLens
from station.core.measure import RunResult
from station.core.observation import Observation
from station.core.odometry import EncoderLog
from station.core.segment import Motion
from station.vision.snapshots import RestSnapshots
from station.vision.steadiness import ImageSteps
from station.vision.survey import SurveyResult


@dataclass(frozen=True, eq=False)
class VideoAnalysis:
    """One video measured: its survey, every frame's observation, the motions and the runs.

    ``decode_error``: why decoding stopped early (the runs before it are kept); ``notes``: what
    the user should know about these results (an encoder log that does not cover a run).
    """

    path: Path
    set_name: str
    survey: SurveyResult
    observations: list[Observation]
    motions: list[Motion]
    runs: list[RunResult]
    decode_error: str | None
    notes: tuple[str, ...] = ()   # what a user should know about this video's results
    lens: SessionLens | None = None   # the camera it was measured with, and what the session said of it
    steps: ImageSteps | None = None   # each frame's brightness and sharpness (not from a detection cache)
    snapshots: RestSnapshots | None = None   # pictures of the rests (not from a detection cache)
    encoders: EncoderLog | None = None       # the robot's wheel log, when the config asks for one
    robot: str = ""               # which robot of the arena ([robot] name, [[robots]] name)
    # Why its runs are not to be used unless asked for (the lens's error in a run's end point is
    # above the limit): stored flagged with it.
    refused: str | None = None
    # Its runs as the camera file's lens alone measured them, when the session refined the lens.
    camera_file_runs: tuple[RunResult, ...] = ()
    # Video time minus the robot's log time, when the station found it from the motion (a bag's
    # clock): what puts the ground truth back on the robot's clock.
    clock_offset_s: float | None = None
    clock: str = ""               # what was found of the robot's clock, said beside the runs

    @property
    def frames(self) -> int:
        return len(self.observations)

    @property
    def frames_with_marker(self) -> int:
        return sum(o.seen for o in self.observations)

    @property
    def rejected(self) -> list[Motion]:
        return [m for m in self.motions if not m.is_run]


@dataclass
class SessionAnalysis:
    """What ``station analyze`` measured in a folder; ``problems``: warnings for the user;
    ``unstored``: why a video's runs, measured and shown, could not be stored in the run log;
    ``flagged``: why a video's runs were stored flagged (left out of calibrations unless asked)."""

    analyses: list[VideoAnalysis] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    unstored: list[str] = field(default_factory=list)
    flagged: list[str] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return sum(a.frames for a in self.analyses)

    @property
    def frames_with_marker(self) -> int:
        return sum(a.frames_with_marker for a in self.analyses)


