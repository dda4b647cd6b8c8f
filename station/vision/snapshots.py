"""Pictures of the robot at rest, kept while the video is tracked, for the report: what the
camera saw at each run's start and stop, with the detection drawn.

A run starts at the end of a rest and stops at the beginning of the next, and at rest every
frame shows the same thing. Which frames the segmentation will call a rest is known only at the
end, so each still stretch keeps pictures spread through it, at most ``PER_STRETCH`` (when it
has more, every other one is let go): memory grows with the number of rests, not with the
length of the video. A picture is a JPEG of the image round the marker (a few marker sides
across), in colour, with the refined corners outlined and the first corner marked, as the
tracker found them.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Protocol, TypeVar

import cv2
import numpy as np
from numpy.typing import NDArray

from station.core.observation import seen_quads

SAMPLE_EVERY_S = 0.2        # often enough for the shortest rest the segmentation accepts
STILL_PX = 0.5              # the corners' centre moves less than this between samples: still
PER_STRETCH = 16
CROP_SIDES = 5.0            # the picture is this many marker sides across
OUTLINE_BGR = (0, 220, 255)


@dataclass(frozen=True)
class Snapshot:
    """One picture: when, and the JPEG."""

    t_s: float
    frame: int
    jpeg: bytes = field(repr=False)


@dataclass
class _Stretch:
    pictures: list[Snapshot]
    every: int = 1     # keeps every ``every``-th sample
    seen: int = 0      # samples offered

    def add(self, snap: Snapshot) -> None:
        if self.seen % self.every == 0:
            self.pictures.append(snap)
            if len(self.pictures) > PER_STRETCH:
                self.pictures = self.pictures[::2]
                self.every *= 2
        self.seen += 1


def picture(gray: NDArray[np.uint8], corners_px: NDArray[np.float64], *, quality: int = 85) -> bytes:
    """The image round the target with each marker's detected outline, as JPEG bytes.

    ``corners_px``: (4 M, 2), NaN rows for a marker not seen."""
    quads = seen_quads(corners_px)
    every = np.concatenate(quads)
    centre = every.mean(axis=0)
    side = float(np.mean([np.linalg.norm(np.roll(q, -1, axis=0) - q, axis=1) for q in quads]))
    reach = float(np.max(np.abs(every - centre)))
    half = max(24, round(CROP_SIDES * side / 2), round(reach + side))
    h, w = gray.shape
    x0, y0 = max(0, round(centre[0]) - half), max(0, round(centre[1]) - half)
    x1, y1 = min(w, round(centre[0]) + half), min(h, round(centre[1]) + half)
    crop = cv2.cvtColor(np.ascontiguousarray(gray[y0:y1, x0:x1]), cv2.COLOR_GRAY2BGR)
    scale = max(1, round(240 / max(1, min(x1 - x0, y1 - y0))))   # small markers drawn legibly
    if scale > 1:
        crop = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    shift = 4   # cv2 draws with sub-pixel precision in fixed point
    for q in quads:
        fixed = np.round(((q - np.array([x0, y0]) + 0.5) * scale - 0.5) * (1 << shift)).astype(np.int32)
        cv2.polylines(crop, [fixed], True, OUTLINE_BGR, max(1, scale), cv2.LINE_AA, shift)
        first = (int(fixed[0][0]), int(fixed[0][1]))
        cv2.circle(crop, first, 3 * max(1, scale) << shift, OUTLINE_BGR, -1, cv2.LINE_AA, shift)
    ok, buf = cv2.imencode(".jpg", crop, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


class Timed(Protocol):
    @property
    def t_s(self) -> float: ...


P = TypeVar("P", bound=Timed)


def in_rest(pictures: Iterable[P], t_from_s: float, t_to_s: float, *, last: bool) -> P | None:
    """The last (or first) of ``pictures`` taken within a rest, t_from_s .. t_to_s."""
    within = sorted((p for p in pictures if t_from_s <= p.t_s <= t_to_s), key=lambda p: p.t_s)
    if not within:
        return None
    return within[-1] if last else within[0]


class RestSnapshots:
    """Fed every frame; keeps pictures spread through every still stretch."""

    def __init__(self, *, every_s: float = SAMPLE_EVERY_S, still_px: float = STILL_PX) -> None:
        self.every_s, self.still_px = every_s, still_px
        self.stretches: list[_Stretch] = []
        self._open = False
        self._last_t = -np.inf
        self._last_centre: NDArray[np.float64] | None = None

    def offer(self, frame: int, t_s: float, gray: NDArray[np.uint8], corners_px: NDArray[np.float64] | None,
              ) -> None:
        """One frame and the marker's corners in it (None: not seen, which ends a stretch)."""
        if corners_px is None:
            self._open, self._last_centre = False, None
            return
        if t_s - self._last_t < self.every_s:
            return
        self._last_t = t_s
        centre = np.nanmean(corners_px, axis=0)
        still = self._last_centre is not None and \
            float(np.linalg.norm(centre - self._last_centre)) < self.still_px
        self._last_centre = centre
        if not still:
            self._open = False
            return
        if not self._open:
            self.stretches.append(_Stretch([]))
            self._open = True
        stretch = self.stretches[-1]
        if stretch.seen % stretch.every == 0:   # only pictures it will keep are encoded
            stretch.add(Snapshot(t_s, frame, picture(gray, corners_px)))
        else:
            stretch.seen += 1

    @property
    def pictures(self) -> list[Snapshot]:
        """Every picture kept, in time order (pick a rest's with :func:`in_rest`)."""
        return [p for s in self.stretches for p in s.pictures]

    @property
    def bytes(self) -> int:
        return sum(len(p.jpeg) for s in self.stretches for p in s.pictures)
