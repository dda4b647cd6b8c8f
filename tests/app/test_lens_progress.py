"""``station calibrate-camera`` says how far it has read: every pass over the frames counts."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from station.app import lens
from station.core.targets import CharucoSpec
from station.vision.lens import SQUARE_PASSES


def test_the_progress_counts_every_pass_over_the_frames(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"view{i}.png"), np.full((40, 60), 128, np.uint8))
    passes: list[int] = []

    def fake(frames: Callable[[], Iterator[tuple[str, Any]]], board: CharucoSpec, **_: Any) -> str:
        for _ in range(1 + SQUARE_PASSES):   # the corners, then the squares' edges, again
            passes.append(sum(1 for _ in frames()))
        return "calibrated"

    monkeypatch.setattr(lens, "calibrate_from_frames", fake)
    said: list[tuple[int, int]] = []
    board = CharucoSpec(5, 7, 30.0, 22.0, "DICT_4X4_50")
    got = lens.calibrate_camera(tmp_path, board, None,
                                progress=lambda done, total: said.append((done, total)))
    assert got == "calibrated" and passes == [3] * (1 + SQUARE_PASSES)
    assert [d for d, _ in said] == list(range(1, 3 * (1 + SQUARE_PASSES) + 1))
    assert {t for _, t in said} == {3 * (1 + SQUARE_PASSES)}   # the whole known from the start
