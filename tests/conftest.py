"""Shared fixtures: one small rendered scene (720p, two short runs, a calibration clip).

Rendered once per test run (about 75 s) into pytest's temporary folder, shared by the
pytest-xdist workers.
"""

from __future__ import annotations

import fcntl
import os
from dataclasses import replace
from pathlib import Path

import pytest

from station.synth.render import RenderedScene, load_rendered, render_scene
from station.synth.scene import CalibrationClipSpec, ImagingSpec, ProtocolSpec, SceneSpec

REAL_DATA = Path(__file__).resolve().parents[2] / "shared" / "real_data"


def small_scene() -> SceneSpec:
    """720p like the lab camera, but short: two 400 mm runs, a quick calibration clip."""
    base = SceneSpec(name="test")
    return replace(
        base,
        imaging=replace(ImagingSpec(), fps=15.0),
        protocol=replace(ProtocolSpec(), runs=2, length_mm=400.0, rest_before_s=1.0, rest_after_s=1.2,
                         hand_reach_s=0.5),
        calibration_clip=replace(CalibrationClipSpec(), poses=36, hold_s=0.4, move_s=0.3),
    )


@pytest.fixture(scope="session")
def scene(tmp_path_factory: pytest.TempPathFactory) -> RenderedScene:
    # Under pytest-xdist the workers share one render: the parent of each worker's temporary
    # folder belongs to this test run only, and a lock makes the first worker render it.
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    out = root / "scene"
    with (root / "scene.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (out / "complete").exists():
            render_scene(small_scene(), out)
            (out / "complete").touch()
    return load_rendered(out)


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not REAL_DATA.is_dir():
        pytest.skip("../shared/real_data is not here")
    return REAL_DATA
