"""The TUM trajectory format (``timestamp x y z qx qy qz qw``, metres), read by evo and most SLAM tools."""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from station.core.observation import Observation
from station.io.atomic import output_folder, replacing


def write_tum(observations: Iterable[Observation], path: Path, *, source: str) -> Path:
    """The axle-midpoint track of the frames where the marker was seen; a yaw-only quaternion."""
    seen = [o for o in observations if o.seen]
    return write_poses(np.array([o.t_s for o in seen]), np.array([o.x_mm for o in seen]),
                       np.array([o.y_mm for o in seen]), np.array([o.heading_rad for o in seen]), path,
                       comment=f"station track of {source}: axle midpoint on the floor, metres")


def write_poses(t_s: NDArray[np.float64], x_mm: NDArray[np.float64], y_mm: NDArray[np.float64],
                heading_rad: NDArray[np.float64], path: Path, *, comment: str) -> Path:
    """Planar poses (mm, rad) at times (s) as a TUM file, the poses that are not NaN."""
    output_folder(path.parent)
    with replacing(path) as tmp, tmp.open("w", encoding="utf-8") as fh:
        fh.write(f"# {comment}\n")
        for t, x, y, h in zip(t_s, x_mm, y_mm, heading_rad, strict=True):
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(h)):
                continue
            half = h / 2.0
            fh.write(f"{t:.6f} {x / 1000:.6f} {y / 1000:.6f} 0.000000 "
                     f"0.000000 0.000000 {math.sin(half):.9f} {math.cos(half):.9f}\n")
    return path
