"""Frames from a source a person points at: a video file, an image file or a folder of images."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from station.errors import InputFileError
from station.io.video import VIDEO_SUFFIXES, VideoReader, absent

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def is_video(path: Path) -> bool:
    """Whether ``path`` has a video file's suffix."""
    return path.suffix.lower() in VIDEO_SUFFIXES


def read_image(path: Path) -> NDArray[np.uint8]:
    """An image file as a grey (H, W) uint8 array; InputFileError when it cannot be read."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputFileError(path, "cannot be read as an image")
    return np.asarray(img, dtype=np.uint8)


def image_files(folder: Path) -> list[Path]:
    """The image files of a folder, sorted by name."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def iter_source(
    path: Path, *, max_frames: int | None = None, stride: int = 1
) -> Iterator[tuple[str, NDArray[np.uint8]]]:
    """(label, grey image) pairs from a video, an image or a folder of images."""
    if not path.exists():
        raise InputFileError(path, absent(path))
    if path.is_dir():
        files = image_files(path)
        if not files:
            raise InputFileError(path, f"folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
        for p in files[:max_frames]:
            yield p.name, read_image(p)
        return
    if is_video(path):
        with VideoReader(path) as reader:
            n = 0
            for frame in reader:
                if frame.index % stride:
                    continue
                yield f"frame {frame.index}", frame.gray
                n += 1
                if max_frames is not None and n >= max_frames:
                    break
            if reader.error and n == 0:
                raise InputFileError(path, reader.error)
            if reader.error:
                log.warning("%s: %s", path, reader.error)
        return
    yield path.name, read_image(path)
