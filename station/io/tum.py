"""The TUM trajectory format (``timestamp x y z qx qy qz qw``, metres), read by evo and most SLAM tools."""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

from station.core.observation import Observation
from station.io.atomic import output_folder, replacing


def write_tum(observations: Iterable[Observation], path: Path, *, source: str) -> Path:
    """The axle-midpoint track of the frames where the marker was seen; a yaw-only quaternion."""
    output_folder(path.parent)
    with replacing(path) as tmp, tmp.open("w", encoding="utf-8") as fh:
        fh.write(f"# station track of {source}: axle midpoint on the floor, metres\n")
        for o in observations:
            if not o.seen:
                continue
            half = o.heading_rad / 2.0
            fh.write(f"{o.t_s:.6f} {o.x_mm / 1000:.6f} {o.y_mm / 1000:.6f} 0.000000 "
                     f"0.000000 0.000000 {math.sin(half):.9f} {math.cos(half):.9f}\n")
    return path
