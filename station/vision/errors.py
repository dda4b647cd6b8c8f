"""What the image side cannot make of the pictures it was given."""

from __future__ import annotations

from station.errors import StationError


class VisionError(StationError):
    """Base of the vision layer's errors."""


class ImageMismatchError(VisionError):
    """Two images that should show the same view differ in size (a reference image from another
    camera or resolution)."""


__all__ = ["ImageMismatchError", "VisionError"]
