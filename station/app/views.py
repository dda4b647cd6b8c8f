"""Several cameras over one arena: what one camera's analysis says of another's.

Each camera is surveyed from the floor markers it sees, in the one floor frame the lab measured
them in, and tracks the robot on its own clock. Two recordings started by hand do not start
together: the offset between two cameras' clocks is found from the robot's motion where both
saw it (its speed and turn rate, in the floor frame, against time: :mod:`station.core.clocksync`,
as a robot's log is set on the camera's clock), carry-backs included, since both cameras see
the hand's motion alike.
"""

from __future__ import annotations

from station.app.results import VideoAnalysis
from station.app.steps import track_of
from station.core.clocksync import ClockOffset, Twists, find_offset, track_twists
from station.io.config import StationConfig


def views_offset(first: VideoAnalysis, other: VideoAnalysis, cfg: StationConfig, *,
                 guess_s: float | None = None, window_s: float | None = None) -> ClockOffset:
    """The offset of ``other``'s clock to ``first``'s (``first``'s time = ``other``'s +
    ``offset_s``), with its sigma. ``guess_s`` with ``window_s``: only offsets that near a typed
    one. Raises :class:`station.core.errors.NotEnoughDataError` when the views do not share
    enough of the robot's motion to tell (overlapping too little, or the robot hardly moving
    where both saw it), :class:`station.core.errors.IllPosedError` when another offset fits
    about as well."""
    return find_offset(_twists(first, cfg), _twists(other, cfg), guess_s=guess_s, window_s=window_s)


def _twists(a: VideoAnalysis, cfg: StationConfig) -> Twists:
    track = track_of(a.observations, a.survey, cfg)
    radius = cfg.robot.model().turn_radius_mm
    return track_twists(track.t_s, track.x_mm, track.y_mm, track.heading_rad, radius)
