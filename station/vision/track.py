"""Per-frame tracking of the robot's target: detection, refinement, mapping to the floor.

Each marker is searched in a window around where it was last seen (sized from the fastest
motion the station accepts), with a full-frame search when it is lost and at intervals.
Each frame gives an :class:`Observation`: the axle-midpoint pose on the floor, or the reason
there is none. A frame without the target is an expected value, counted, never raised. A
target of several markers is one rigid body: its pose comes from every marker seen, and it
is tracked while any of them is.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from station.core.camera import Camera
from station.core.marker import RobotMarker, markers_of_corners, robot_poses_from_markers, target_pose
from station.core.observation import Miss, Observation, missing
from station.vision.detect import MarkerDetector, window_round
from station.vision.errors import VisionError
from station.vision.refine import refine_marker_corners_ideal

# A hand carrying the robot moves it this fast: how far a lost marker is looked for.
CARRY_SPEED_MM_S = 2500.0


class Rows:
    """Per-frame corners (or NaN where none), appended frame by frame into one array that
    doubles as it fills: a 30-minute session's in 3.5 MB, where a list of small arrays took 20."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self._rows = np.empty((1024, *shape))
        self.n = 0

    def append(self, row: NDArray[np.float64] | None) -> None:
        if self.n == len(self._rows):
            self._rows = np.concatenate([self._rows, np.empty_like(self._rows)])
        self._rows[self.n] = np.nan if row is None else row
        self.n += 1

    def array(self) -> NDArray[np.float64]:
        return self._rows[: self.n]

    def last(self) -> NDArray[np.float64]:
        return self._rows[self.n - 1: self.n]


class MarkerTracker:
    """Tracks one robot marker through a stream of grey frames."""

    def __init__(self, camera: Camera, marker: RobotMarker, detector: MarkerDetector, *,
                 max_speed_mm_s: float = 2500.0, lost_search_every_s: float = 0.25,
                 verify_every: int = 5) -> None:
        self.camera = camera
        self.marker = marker
        self.detector = detector
        self.max_speed = max_speed_mm_s
        # While a hand hides the marker a full-frame search on every frame would cost more than
        # decoding; searching a few times a second finds it again within a rest's first frames.
        self.lost_every = lost_search_every_s
        self._last_px: NDArray[np.float64] | None = None   # last corners, forgotten 1 s after a loss
        self._last_t = -np.inf                              # of the last sighting (kept while lost)
        self._velocity_px_s = np.zeros(2)                   # of the corners, from the last two sightings
        self._last_full_t = -np.inf
        self._seen_px: NDArray[np.float64] | None = None   # corners at the last sighting, kept while lost
        mm_px = camera.mm_per_px(marker.height_mm)
        self.mm_px = mm_px
        self.marker_px = marker.size_mm / mm_px
        self.quiet_px = marker.quiet_zone_mm / mm_px
        self.quiet_sides = marker.quiet_zone_mm / marker.size_mm
        self.full_searches = 0
        self.window_detector = detector.tuned_for(self.marker_px)
        # Between detections the marker is followed by refining its predicted corners; the
        # detector, which checks the marker's identity, runs every ``verify_every`` frames.
        self.verify_every = verify_every
        self._since_detection = 0
        self._refined_px: NDArray[np.float64] | None = None

    def _window(self, shape: tuple[int, int], t_s: float) -> tuple[int, int, int, int] | None:
        """A search window round the corners predicted at constant velocity.

        Its margin covers a change of speed of half the current speed (or a start from rest at
        a brisk 1 m/s^2), a turn of the marker, and the quiet zone the detector needs to see.
        """
        if self._last_px is None:
            return None
        dt = max(t_s - self._last_t, 1e-3)
        if dt > 0.5:
            return None
        mm_px = self.mm_px
        predicted = self._last_px + self._velocity_px_s * dt
        surprise = 0.5 * float(np.linalg.norm(self._velocity_px_s)) * dt + 0.5 * 1000.0 * dt * dt / mm_px
        reach = surprise + 0.25 * self.marker_px + self.quiet_px + 6
        x0, y0, x1, y1 = window_round(predicted, reach, shape)
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        return x0, y0, x1, y1

    def _find(self, gray: NDArray[np.uint8], t_s: float) -> NDArray[np.float64] | None:
        win = self._window(gray.shape, t_s)
        if win is not None:
            x0, y0, x1, y1 = win
            c = self.window_detector.detect(gray[y0:y1, x0:x1], (x0, y0)).get(self.marker.id)
            if c is not None:
                return c
        if t_s - self._last_full_t < self.lost_every:
            return None
        self._last_full_t = t_s
        self.full_searches += 1
        # The marker's size in pixels is known, so one adaptive-threshold pass suits it anywhere
        # in the image (a third less time than OpenCV's three).
        h, w = gray.shape
        x0, y0, x1, y1 = self._reach(gray.shape, t_s) or (0, 0, w, h)
        return self.window_detector.detect(gray[y0:y1, x0:x1], (x0, y0)).get(self.marker.id)

    def _reach(self, shape: tuple[int, int], t_s: float) -> tuple[int, int, int, int] | None:
        """The part of the image the marker can have reached since it was last seen, driven or
        carried (``max_speed_mm_s``, at least :data:`CARRY_SPEED_MM_S`), or None when that is
        most of the image: a lost marker is searched for there. A marker moved faster is found a
        search or two later, when the reach has grown."""
        if self._seen_px is None:
            return None
        h, w = shape
        speed = max(self.max_speed, CARRY_SPEED_MM_S)
        reach = speed * (t_s - self._last_t) / self.mm_px + 0.5 * self.marker_px + self.quiet_px + 6
        x0, y0, x1, y1 = window_round(self._seen_px, reach, shape)
        if x1 - x0 < 16 or y1 - y0 < 16 or (x1 - x0) * (y1 - y0) > 0.6 * w * h:
            return None
        return x0, y0, x1, y1

    def _follow(self, gray: NDArray[np.uint8], t_s: float) -> tuple[NDArray[np.float64],
                                                                      NDArray[np.float64]] | None:
        """Refine the corners predicted from the last refined ones; None if that is not safe."""
        if self._refined_px is None or self._since_detection >= self.verify_every:
            return None
        dt = t_s - self._last_t
        if not 0 < dt <= 0.2:
            return None
        predicted = self._refined_px + self._velocity_px_s * dt
        found = refine_marker_corners_ideal(gray, predicted, self.camera.intrinsics,
                                            quiet_zone_sides=self.quiet_sides)
        if found is None:
            return None
        refined, ideal = found
        # The edge search reaches about 2.5 px: a larger correction means the prediction was off.
        if np.max(np.linalg.norm(refined - predicted, axis=1)) > 1.5:
            return None
        return refined, ideal

    def locate(self, gray: NDArray[np.uint8],
               t_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]] | Miss:
        """The marker's refined corners (4, 2) px and their undistorted (normalised) twins in one
        grey frame, or why there are none."""
        followed = self._follow(gray, t_s)
        if followed is not None:
            self._since_detection += 1
            self._accept(*followed, t_s)
            return followed
        corners = self._find(gray, t_s)
        self._since_detection = 0
        if corners is None:
            self._refined_px = None
            self._last_px = None if t_s - self._last_t > 1.0 else self._last_px
            return Miss.NOT_FOUND
        # From a detector's corners: two passes (see refine_marker_corners_ideal).
        found = refine_marker_corners_ideal(gray, corners, self.camera.intrinsics,
                                            quiet_zone_sides=self.quiet_sides, passes=2)
        if found is None:
            self._refined_px = None
            self._update_motion(corners, t_s)
            return Miss.EDGES
        self._accept(*found, t_s)
        return found

    def _update_motion(self, corners: NDArray[np.float64], t_s: float) -> None:
        if self._last_px is not None and 0 < t_s - self._last_t <= 0.5:
            self._velocity_px_s = (corners - self._last_px).mean(axis=0) / (t_s - self._last_t)
        else:
            self._velocity_px_s = np.zeros(2)
        self._last_px, self._last_t = corners, t_s
        self._seen_px = corners

    def _accept(self, refined: NDArray[np.float64], ideal: NDArray[np.float64], t_s: float) -> None:
        self._update_motion(refined, t_s)
        self._refined_px = refined


class TargetTracker:
    """Tracks the robot's target, one :class:`MarkerTracker` per marker, as one rigid body."""

    def __init__(self, camera: Camera, target: RobotMarker, detector: MarkerDetector, *,
                 max_speed_mm_s: float = 2500.0) -> None:
        self.camera = camera   # what the corners are mapped with; may be set to a refined lens
        self.target = target
        self.trackers = [MarkerTracker(camera, m, detector, max_speed_mm_s=max_speed_mm_s)
                         for m in target.markers]

    def observe(self, frame: int, t_s: float, gray: NDArray[np.uint8]) -> Observation:
        """Track the target in one grey frame (H, W uint8) at time ``t_s``: the axle-midpoint pose
        in the floor frame, from every marker found, or an observation whose ``miss`` says why
        there is none (a frame is missed only when no marker is found); never raises for a frame
        without the target."""
        found = self.locate(gray, t_s)
        if isinstance(found, Miss):
            return missing(frame, t_s, found)
        refined, ideal_px = found
        ideal: NDArray[np.float64] | None = ideal_px
        # The corners are undistorted with the lens they were refined with; a camera given since
        # (``camera`` set to a lens the session refined) maps them with its own.
        if self.camera.intrinsics != self.trackers[0].camera.intrinsics:
            ideal = None
        return observation_from_corners(self.camera, self.target, frame, t_s, refined, ideal)

    def locate(self, gray: NDArray[np.uint8],
               t_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]] | Miss:
        """The target's refined corners (4 M, 2) px and their undistorted twins, NaN for a marker
        not seen, or why none was: what :meth:`observe` maps, for a caller that maps a whole
        session's frames at once (:func:`observations_of`)."""
        if len(self.trackers) == 1:
            return self.trackers[0].locate(gray, t_s)
        found = [t.locate(gray, t_s) for t in self.trackers]
        if all(isinstance(f, Miss) for f in found):
            return Miss.EDGES if Miss.EDGES in found else Miss.NOT_FOUND
        nan = np.full((4, 2), np.nan)
        return (np.concatenate([nan if isinstance(f, Miss) else f[0] for f in found]),
                np.concatenate([nan if isinstance(f, Miss) else f[1] for f in found]))


def observation_from_corners(camera: Camera, target: RobotMarker, frame: int, t_s: float,
                             refined: NDArray[np.float64],
                             ideal: NDArray[np.float64] | None = None) -> Observation:
    """The robot's pose from its target's refined corners (4 M, 2) px, NaN for a marker not
    seen; ``ideal``: the same undistorted (normalised), if known."""
    return observations_from_corners(camera, target, [frame], [t_s], refined[None],
                                     None if ideal is None else ideal[None])[0]


_CHUNK = 4096


def observations_from_corners(camera: Camera, target: RobotMarker, frames: Sequence[int],
                              t_s: Sequence[float], refined: NDArray[np.float64],
                              ideal: NDArray[np.float64] | None = None) -> list[Observation]:
    """:func:`observation_from_corners` of N frames at once: ``refined`` (N, 4 M, 2) px, each
    frame with at least one marker seen. A session's frames are mapped in a few array calls, a
    few thousand frames at a time (the undistortion's temporaries of a whole 30-minute session
    took 40 MB)."""
    n = len(frames)
    if n > _CHUNK:
        return [o for i in range(0, n, _CHUNK)
                for o in observations_from_corners(camera, target, frames[i:i + _CHUNK], t_s[i:i + _CHUNK],
                                                   refined[i:i + _CHUNK],
                                                   None if ideal is None else ideal[i:i + _CHUNK])]
    markers = target.markers
    refined = np.asarray(refined, dtype=np.float64).reshape(n, 4 * len(markers), 2)
    seen = ~np.isnan(refined[:, ::4, 0])                    # (N, M)
    if not np.all(seen.any(axis=1)):
        bad = frames[int(np.argmin(seen.any(axis=1)))]
        raise VisionError(f"frame {bad}: no marker's corners to take a pose from")
    planes = []
    for i, k in enumerate(markers):
        rows = seen[:, i]
        corners = np.full((n, 4, 2), np.nan)
        if rows.any():
            px = refined[rows, 4 * i:4 * i + 4].reshape(-1, 2)
            xy = camera.intrinsics.undistort(px) if ideal is None else \
                np.asarray(ideal, dtype=np.float64).reshape(n, -1, 2)[rows, 4 * i:4 * i + 4].reshape(-1, 2)
            corners[rows] = camera.normalized_to_plane(xy, k.height_mm).reshape(-1, 4, 2)
        planes.append((corners, markers_of_corners(corners)))
    first = markers[0]
    if len(markers) == 1:
        corners, m = planes[0]
        x, y, heading = robot_poses_from_markers(m.center_mm, m.heading_rad, forward_mm=first.forward_mm,
                                                 left_mm=first.left_mm, yaw_rad=np.radians(first.yaw_deg))
        ratio = m.side_mm / first.size_mm
        return [Observation(int(f), float(t), float(x[j]), float(y[j]), float(heading[j]),
                            float(m.center_mm[j, 0]), float(m.center_mm[j, 1]), float(ratio[j]),
                            float(m.skew[j]), corners_px=refined[j])
                for j, (f, t) in enumerate(zip(frames, t_s, strict=True))]
    out = []
    for j, (f, t) in enumerate(zip(frames, t_s, strict=True)):
        found = [(i, planes[i][1][j], planes[i][0][j]) for i in range(len(markers)) if seen[j, i]]
        fit = target_pose(markers, found)
        centre = found[0][1].center_mm
        out.append(Observation(int(f), float(t), fit.pose.x_mm, fit.pose.y_mm, fit.pose.heading_rad,
                               centre[0], centre[1], fit.size_ratio, fit.skew, corners_px=refined[j]))
    return out


def observations_of(camera: Camera, target: RobotMarker, frames: Sequence[int], t_s: Sequence[float],
                    corners_px: NDArray[np.float64], misses: Sequence[Miss],
                    ideal: NDArray[np.float64] | None = None) -> list[Observation]:
    """Every frame's observation from its corners (N, 4 M, 2) px and why a frame has none
    (``misses``, :attr:`Miss.NONE` where the target was seen); ``ideal``: the corners undistorted."""
    hit = [j for j, miss in enumerate(misses) if miss is Miss.NONE]
    seen = iter(observations_from_corners(camera, target, [frames[j] for j in hit], [t_s[j] for j in hit],
                                          np.asarray(corners_px, dtype=np.float64)[hit],
                                          None if ideal is None else np.asarray(ideal)[hit]) if hit else [])
    return [next(seen) if miss is Miss.NONE else missing(int(f), float(t), miss)
            for f, t, miss in zip(frames, t_s, misses, strict=True)]
