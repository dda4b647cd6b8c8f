"""What the station sees, drawn on the camera image: the floor markers with their survey
residuals, the working area where the lens is known well enough, the robot's marker, its pose
and heading, the current run's path and the station's state.

The scene (floor markers, working area) is fixed for a session and computed once; a frame adds
only the robot. Drawing works on a copy of the frame; the measurement never sees it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from station.core.camera import Camera
from station.core.observation import Observation, seen_quads
from station.vision.survey import SurveyResult

Array = NDArray[np.float64]


class ViewState(enum.Enum):
    """What the station makes of the robot right now (the segmentation decides the runs)."""

    SURVEYING = "surveying the floor"
    LOST = "marker lost"
    CARRIED = "carried"
    MOVING = "moving"
    REST = "at rest"


# BGR; the robot's colour is the one a test looks for on the page.
ROBOT_BGR = (0, 220, 255)        # amber
PATH_BGR = (255, 120, 0)         # blue
FLOOR_OK_BGR = (60, 200, 60)
FLOOR_BAD_BGR = (40, 40, 230)
AREA_BGR = (200, 200, 0)
ARROW_MM = 60.0                  # the heading arrow's length on the marker's plane
STATE_BGR = {ViewState.SURVEYING: (200, 200, 200), ViewState.LOST: (40, 40, 230),
             ViewState.CARRIED: (200, 0, 200), ViewState.MOVING: (255, 120, 0), ViewState.REST: (60, 200, 60)}


@dataclass(frozen=True, eq=False)
class OverlayScene:
    """The parts of the overlay that hold for the whole session, in pixels."""

    camera: Camera
    marker_height_mm: float
    floor_px: dict[int, Array]             # marker id -> (4, 2) surveyed corners, projected
    floor_residual_mm: dict[int, float]    # marker id -> its survey residual (nan: not seen)
    floor_used: dict[int, bool]
    working_area_px: tuple[NDArray[np.int32], ...]   # outlines where the lens is within its limit
    limit_mm: float


def overlay_scene(survey: SurveyResult, floor_corners_mm: dict[int, Array], marker_height_mm: float, *,
                  working_sigma_mm: tuple[Array, Array, Array] | None, limit_mm: float) -> OverlayScene:
    """The session's overlay: the surveyed floor markers as the camera sees them, and the
    outline of the image where the displacement error ``working_sigma_mm`` = (u grid, v grid,
    sigma (nv, nu)) is within ``limit_mm`` (none drawn when the lens was not refined)."""
    cam = survey.camera
    floor_px = {mid: cam.project(c) for mid, c in floor_corners_mm.items()}
    residual = {m.id: m.residual_mm for m in survey.markers}
    used = {m.id: m.used for m in survey.markers}
    outlines: tuple[NDArray[np.int32], ...] = ()
    if working_sigma_mm is not None:
        outlines = _outlines(*working_sigma_mm, limit_mm, cam.intrinsics.width_px, cam.intrinsics.height_px)
    return OverlayScene(cam, marker_height_mm, floor_px,
                        {mid: residual.get(mid, math.nan) for mid in floor_px},
                        {mid: used.get(mid, False) for mid in floor_px}, outlines, limit_mm)


def _outlines(u: Array, v: Array, sigma: Array, limit_mm: float, width: int, height: int,
              ) -> tuple[NDArray[np.int32], ...]:
    """Contours of {sigma <= limit} on the image, from the coarse grid of the lens map."""
    within = np.where(np.isfinite(sigma), sigma <= limit_mm, False).astype(np.uint8) * 255
    mask = cv2.resize(within, (width, height), interpolation=cv2.INTER_LINEAR)
    contours, _ = cv2.findContours((mask >= 128).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return tuple(np.asarray(c, dtype=np.int32) for c in contours)


def _text(img: NDArray[np.uint8], text: str, org: tuple[int, int], colour: tuple[int, int, int],
          scale: float) -> None:
    thick = max(1, round(scale * 2))
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thick, cv2.LINE_AA)


def draw_overlay(gray: NDArray[np.uint8], scene: OverlayScene | None, obs: Observation | None,
                 path_mm: Sequence[tuple[float, float]], state: ViewState, caption: str) -> NDArray[np.uint8]:
    """The frame in colour with the overlay; ``path_mm``: the current run's axle midpoints so far."""
    img: NDArray[np.uint8] = np.asarray(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    scale = max(0.6, img.shape[0] / 900)
    line = max(1, round(img.shape[0] / 500))
    if scene is not None:
        cv2.polylines(img, list(scene.working_area_px), True, AREA_BGR, line, cv2.LINE_AA)
        for mid, px in scene.floor_px.items():
            if not np.all(np.isfinite(px)):
                continue
            colour = FLOOR_OK_BGR if scene.floor_used[mid] else FLOOR_BAD_BGR
            cv2.polylines(img, [np.round(px).astype(np.int32)], True, colour, line, cv2.LINE_AA)
            r = scene.floor_residual_mm[mid]
            label = f"#{mid} " + ("unseen" if math.isnan(r) else f"{r:.2f} mm")
            x, y = np.round(px.min(axis=0)).astype(int)
            _text(img, label, (int(x), max(12, int(y) - 6)), colour, scale * 0.8)
        h = scene.marker_height_mm
        if len(path_mm) >= 2:
            pts = scene.camera.project(np.array([[x, y, h] for x, y in path_mm]))
            ok = np.all(np.isfinite(pts), axis=1)
            cv2.polylines(img, [np.round(pts[ok]).astype(np.int32)], False, PATH_BGR, line + 1, cv2.LINE_AA)
        if obs is not None and obs.seen:
            if obs.corners_px is not None:
                cv2.polylines(img, [np.round(q).astype(np.int32) for q in seen_quads(obs.corners_px)], True,
                              ROBOT_BGR, line + 2, cv2.LINE_AA)
            base = scene.camera.project(np.array([[obs.x_mm, obs.y_mm, h]]))[0]
            tip = scene.camera.project(np.array([[obs.x_mm + ARROW_MM * math.cos(obs.heading_rad),
                                                  obs.y_mm + ARROW_MM * math.sin(obs.heading_rad), h]]))[0]
            if np.all(np.isfinite(base)) and np.all(np.isfinite(tip)):
                b = (round(base[0]), round(base[1]))
                cv2.circle(img, b, line + 3, ROBOT_BGR, -1, cv2.LINE_AA)
                cv2.arrowedLine(img, b, (round(tip[0]), round(tip[1])), ROBOT_BGR, line + 1, cv2.LINE_AA,
                                tipLength=0.3)
    _text(img, state.value, (10, round(40 * scale)), STATE_BGR[state], scale * 1.3)
    _text(img, caption, (10, img.shape[0] - round(15 * scale)), (255, 255, 255), scale)
    return img
