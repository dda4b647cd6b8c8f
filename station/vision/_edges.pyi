# The C kernel of station.vision.refine (_edges.c): any buffers of the stated layout.
from typing import Any

from numpy.typing import NDArray

def refine(gray: NDArray[Any], corners: NDArray[Any], lens: bytes, samples_per_side: int, search_px: float,
           quiet_zone_sides: float, paired: bool, min_contrast: float, out: NDArray[Any], /) -> bool: ...
