"""Per-frame detections cached on disk, so that re-analysis need not decode a video again.

What is kept is what the image alone decides: for every frame its time and the robot
marker's refined corners in pixels (or why there are none), and the floor markers' refined
corners in the frames the survey uses. A new lens, floor survey, marker offset or segmentation
threshold is then applied to these without decoding (the file's key, what decides whether a
cache still holds: :func:`station.app.steps.cache_file`). A new lens re-maps the cached
corners; it does not refit their edges, which moves a corner by far less than its noise.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from station.core.observation import Miss, Observation
from station.io.atomic import replacing

FORMAT = 1


@dataclass(frozen=True)
class CachedDetections:
    """A video's cached detections (see the module docstring)."""

    frame: NDArray[np.int64]
    t_s: NDArray[np.float64]
    corners_px: NDArray[np.float64]              # (n, 4 M, 2) for M markers, NaN where one was not seen
    miss: list[Miss]
    floor: list[dict[int, NDArray[np.float64]]]  # per survey frame: marker id -> (4, 2) pixels
    decode_error: str | None
    size_px: tuple[int, int]                     # the video's width and height


def save(path: Path, observations: list[Observation], floor: list[dict[int, NDArray[np.float64]]],
         decode_error: str | None, size_px: tuple[int, int]) -> None:
    """Cache the robot marker's corners of every frame and the floor markers' of the survey frames."""
    rows = next((o.corners_px.shape[0] for o in observations if o.corners_px is not None), 4)
    corners = np.full((len(observations), rows, 2), np.nan)
    for i, o in enumerate(observations):
        if o.corners_px is not None:
            corners[i] = o.corners_px
    floor_json = json.dumps([{str(k): v.tolist() for k, v in d.items()} for d in floor])
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path) as tmp, tmp.open("wb") as fh:   # a killed batch leaves no half cache
        np.savez_compressed(fh, frame=np.array([o.frame for o in observations], dtype=np.int64),
                            t_s=np.array([o.t_s for o in observations]), corners_px=corners,
                            miss=np.array([o.miss.value for o in observations]),
                            floor=np.array(floor_json), decode_error=np.array(decode_error or ""),
                            size_px=np.array(size_px, dtype=np.int64))


def load(path: Path) -> CachedDetections | None:
    """The cached detections, or None when there are none (or they cannot be read)."""
    try:
        # Opened here, not by np.load, which leaves the file open when the zip is damaged.
        with path.open("rb") as fh, np.load(fh, allow_pickle=False) as z:
            floor = [{int(k): np.asarray(v, dtype=np.float64) for k, v in d.items()}
                     for d in json.loads(str(z["floor"]))]
            error = str(z["decode_error"]) or None
            return CachedDetections(z["frame"].astype(np.int64), z["t_s"].astype(np.float64),
                                    z["corners_px"].astype(np.float64), [Miss(m) for m in z["miss"].tolist()],
                                    floor, error, (int(z["size_px"][0]), int(z["size_px"][1])))
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):   # a damaged cache is a miss
        return None
