"""Shared fixtures: rendered scenes cached by content, the small 720p scene, the real photos.

A render is the slow part of most tests. :func:`rendered` makes each distinct scene once per
test run, in a folder shared by the pytest-xdist workers (a lock makes the first worker that
needs it render it; the others wait). Set ``STATION_RENDER_CACHE`` to a folder to keep renders
between runs on a developer's machine; the key includes the renderer's own source, so a change
to the renderer renders again.

Tests that render scenes of their own (marked ``slow``) are scheduled first, so that they
overlap the small scene's render instead of waiting behind it.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

from station.app.lens import calibrate_camera
from station.io.records import to_plain
from station.io.targetfile import load_board
from station.synth.render import RenderedScene, load_rendered, render_scene
from station.synth.scene import CalibrationClipSpec, ImagingSpec, ProtocolSpec, SceneSpec
from station.vision.lens import LensCalibration

REAL_DATA = Path(__file__).resolve().parents[2] / "shared" / "real_data"
RENDERER_SOURCES = sorted((Path(__file__).resolve().parents[1] / "station" / "synth").glob("*.py"))

Render = Callable[[SceneSpec], RenderedScene]
# The tests' scenes are encoded as a camera's fast encoder would (a third of libx264's medium
# time); the samples and the bench keep medium.
TEST_PRESET = "veryfast"


def small_scene() -> SceneSpec:
    """720p like the lab camera, but short: two 400 mm runs, a quick calibration clip."""
    base = SceneSpec(name="test")
    return replace(
        base,
        imaging=replace(ImagingSpec(), fps=15.0, preset=TEST_PRESET),
        protocol=replace(ProtocolSpec(), runs=2, length_mm=400.0, rest_before_s=1.0, rest_after_s=1.2,
                         hand_reach_s=0.5),
        calibration_clip=replace(CalibrationClipSpec(), poses=36, hold_s=0.4, move_s=0.3),
    )


def scene_key(spec: SceneSpec) -> str:
    """The scene's content and the renderer's source: equal keys render equal files."""
    h = hashlib.sha256(json.dumps(to_plain(spec), sort_keys=True, default=str).encode())
    for source in RENDERER_SOURCES:
        h.update(source.read_bytes())
    return h.hexdigest()[:20]


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # The same stable order in every worker: scenes of their own first, then the rest.
    items.sort(key=lambda item: 0 if item.get_closest_marker("slow") else 1)


@pytest.fixture(scope="session")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Render:
    """A function that renders a scene, or hands back the render already made of it.

    The folder is shared: a test must not write into it (copy what it changes).
    """
    base = tmp_path_factory.getbasetemp()
    # Under pytest-xdist the parent of each worker's temporary folder belongs to this run only.
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    root = Path(os.environ.get("STATION_RENDER_CACHE") or shared / "renders")
    root.mkdir(parents=True, exist_ok=True)

    def render(spec: SceneSpec) -> RenderedScene:
        key = scene_key(spec)
        out = root / f"{spec.name}-{key}"
        with (root / f"{key}.lock").open("w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not (out / "complete").exists():
                render_scene(spec, out)
                (out / "complete").touch()
        return load_rendered(out)

    return render


@pytest.fixture(scope="session")
def scene(rendered: Render) -> RenderedScene:
    return rendered(small_scene())


@pytest.fixture(scope="session")
def scene_lens(scene: RenderedScene,
               tmp_path_factory: pytest.TempPathFactory) -> tuple[LensCalibration, Path]:
    """The small scene's lens as the station calibrates it from the clip, and its camera file."""
    assert scene.calibration_clip is not None
    out = tmp_path_factory.mktemp("lens") / "camera.toml"
    board = load_board(scene.out_dir / "calibration" / "board.toml")
    return calibrate_camera(scene.calibration_clip, board, out), out


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not REAL_DATA.is_dir():
        pytest.skip("../shared/real_data is not here")
    return REAL_DATA
