"""The live view's model: the latest frame and what the station made of it, for any number of
viewers.

The measurement hands each frame over in constant time (a reference and a few numbers, under a
lock) and never waits for a viewer. The overlay is drawn and JPEG-encoded only when a viewer
asks, at most ``max_fps`` times a second however many viewers there are; frames the page had
no time for are simply never drawn. Nothing here knows of HTTP (:mod:`station.present.web` serves it).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from station.app.selfcal import SessionLens
from station.app.view import ViewStatus
from station.core.measure import RunResult
from station.core.observation import Observation
from station.io.config import StationConfig
from station.present.lensmap import video_lens_map
from station.present.overlay import OverlayScene, ViewState, draw_overlay, overlay_scene
from station.vision.survey import SurveyResult

MAX_PATH_POINTS = 20_000    # a run of several minutes at 60 fps; older points are let go


class LiveView:
    """See the module docstring. ``title``: what the page is of (a camera, a file)."""

    def __init__(self, cfg: StationConfig, *, title: str, max_fps: float = 10.0,
                 jpeg_quality: int = 80) -> None:
        self.cfg, self.title = cfg, title
        self.max_fps, self.jpeg_quality = max_fps, jpeg_quality
        self._lock = threading.Lock()
        self._gray: NDArray[np.uint8] | None = None
        self._obs: Observation | None = None
        self._t_s = 0.0
        self._state = ViewState.SURVEYING
        self._version = 0
        self._jpeg: tuple[int, bytes] = (-1, b"")
        self._rendered_at = -math.inf
        self._scene: OverlayScene | None = None
        self._camera_z_mm = math.nan
        self._path: deque[tuple[float, float]] = deque(maxlen=MAX_PATH_POINTS)
        self._recent: deque[tuple[float, float, float, float]] = deque()   # (t, x, y, heading)
        self._arrivals: deque[float] = deque(maxlen=120)   # wall-clock times of frames shown
        self._lost = 0                    # frames without the marker
        self._runs: list[dict[str, Any]] = []
        self._status = ViewStatus()
        self._notes: list[str] = []
        self.finished = False

    # ---- the measurement's side: cheap, never blocks on a viewer ----

    def begin(self, title: str, cfg: StationConfig) -> None:
        """The next video of a folder: its own config and survey; the runs table goes on."""
        with self._lock:
            self.title, self.cfg = title, cfg
            self._scene, self._obs = None, None
            self._path.clear()
            self._recent.clear()
            self._state = ViewState.SURVEYING

    def set_survey(self, survey: SurveyResult, lens: SessionLens | None) -> None:
        """The session's floor markers and, when the lens was refined, its working area."""
        h = self.cfg.robot_marker.height_mm
        m = video_lens_map(lens, self.cfg, [])   # no rests yet: about the floor markers' middle
        grid = None if m is None else (m.map.u_px, m.map.v_px, m.map.sigma_mm)
        scene = overlay_scene(survey, self.cfg.floor_corners_mm(), h, working_sigma_mm=grid,
                              limit_mm=self.cfg.lens.max_sigma_mm)
        with self._lock:
            self._scene = scene
            self._camera_z_mm = float(survey.camera.pose.center_mm[2])

    @property
    def has_survey(self) -> bool:
        return self._scene is not None

    def show(self, t_s: float, gray: NDArray[np.uint8], obs: Observation | None) -> None:
        """One frame as the measurement saw it; ``obs`` None while the floor is being surveyed."""
        now = time.monotonic()
        with self._lock:
            self._gray, self._obs, self._t_s = gray, obs, t_s
            self._version += 1
            self._arrivals.append(now)
            state = self._judge(t_s, obs)
            if state is ViewState.MOVING and self._state is ViewState.REST:
                self._path.clear()   # a new motion: the last run's path stays up until then
            if state in (ViewState.MOVING, ViewState.CARRIED) and obs is not None:
                self._path.append((obs.x_mm, obs.y_mm))
            self._state = state
            self._lost += state is ViewState.LOST

    def _judge(self, t_s: float, obs: Observation | None) -> ViewState:
        """Rest, moving, carried or lost, from the last ``window_s`` of poses: a display's
        judgement with the segmentation's thresholds; the runs are decided by the segmentation."""
        a = self.cfg.analysis
        if self._scene is None or obs is None:
            return ViewState.SURVEYING
        if not obs.seen:
            return ViewState.LOST
        lift_mm = (self._camera_z_mm - self._scene.marker_height_mm) * (1.0 - 1.0 / obs.size_ratio)
        if lift_mm > a.lift_mm:
            return ViewState.CARRIED
        self._recent.append((t_s, obs.x_mm, obs.y_mm, obs.heading_rad))
        while self._recent and self._recent[0][0] < t_s - a.window_s:
            self._recent.popleft()
        _, x0, y0, h0 = self._recent[0]
        # Half a pixel on the marker's plane, or half a degree, over the window: more than the
        # corners' noise reaches at rest.
        still_mm = max(a.rest_speed_mm_s * a.window_s, 0.5 * self._scene.camera.mm_per_px(
            self._scene.marker_height_mm))
        still_deg = max(a.rest_turn_deg_s * a.window_s, 0.5)
        turned_deg = abs(math.degrees(math.remainder(obs.heading_rad - h0, 2 * math.pi)))
        if math.hypot(obs.x_mm - x0, obs.y_mm - y0) > still_mm or turned_deg > still_deg:
            return ViewState.MOVING
        return ViewState.REST

    def run_ended(self, index: int, run: RunResult) -> None:
        """A run the station has measured: it joins the page's table at once."""
        # Numbered from 0, as the report, the run log and analyze number them.
        row = {"video": self.title, "run": index, "kind": run.kind.value,
               "t_start_s": round(run.t_start_s, 2), "t_stop_s": round(run.t_stop_s, 2),
               "x_e_mm": round(run.x_e_mm, 2), "y_e_mm": round(run.y_e_mm, 2),
               "dtheta_deg": round(math.degrees(run.dtheta_rad), 3), "sigma_mm": round(run.sigma_mm, 2),
               "reported_unix_ms": round(time.time() * 1000)}
        with self._lock:
            self._runs.append(row)

    def replace_runs(self, runs: list[RunResult]) -> None:
        """The session's final runs (the whole track segmented again, with the refined lens)."""
        with self._lock:
            self._runs.clear()
        for i, r in enumerate(runs):
            self.run_ended(i, r)

    def set_status(self, status: ViewStatus) -> None:
        with self._lock:
            self._status = status

    def note(self, text: str) -> None:
        with self._lock:
            self._notes.append(text)

    # ---- the viewers' side ----

    def jpeg(self) -> tuple[int, bytes]:
        """(frame number, JPEG) of the latest frame with its overlay; the same bytes for every
        viewer that asks within 1 / max_fps."""
        with self._lock:
            if self._gray is None:
                return self._jpeg
            if self._jpeg[0] == self._version or time.monotonic() - self._rendered_at < 1.0 / self.max_fps:
                return self._jpeg
            gray, obs, state, version = self._gray, self._obs, self._state, self._version
            scene, path, t_s = self._scene, list(self._path), self._t_s
            self._rendered_at = time.monotonic()
        caption = f"{self.title}  t = {t_s:.2f} s"
        img = draw_overlay(gray, scene, obs, path, state, caption)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if ok:
            with self._lock:
                if version > self._jpeg[0]:
                    self._jpeg = (version, buf.tobytes())
        return self._jpeg

    def state_json(self) -> dict[str, Any]:
        """The status line, the state counts and the runs table, as the page polls them."""
        with self._lock:
            arrivals = list(self._arrivals)
            fps = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) if len(arrivals) > 2 and \
                arrivals[-1] > arrivals[0] else 0.0
            s, obs = self._status, self._obs
            robot_px = None if obs is None or obs.corners_px is None else \
                [round(float(v), 1) for v in np.nanmean(obs.corners_px, axis=0)]
            return {"title": self.title, "t_s": round(self._t_s, 2), "frames": self._version,
                    "fps": round(fps, 1), "state": self._state.value,
                    "frames_dropped": s.frames_dropped, "recording_bytes": s.recording_bytes,
                    "reconnects": s.reconnects, "source": s.source,
                    "lost_frames": self._lost, "runs": list(self._runs),
                    "notes": list(self._notes), "finished": self.finished,
                    "working_area": self._scene is not None and bool(self._scene.working_area_px),
                    "limit_mm": self.cfg.lens.max_sigma_mm, "robot_px": robot_px}
