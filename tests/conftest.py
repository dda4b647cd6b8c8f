"""Shared fixtures: rendered scenes cached by content, the small 720p scene, the real photos.

A render is the slow part of most tests. :func:`rendered` makes each distinct scene once, in a
folder shared by the pytest-xdist workers (a lock makes the first worker that needs it render
it; the others wait), and keeps it for the next run: by default in ``.cache/renders/`` of the
repository (gitignored), or in ``STATION_RENDER_CACHE`` when that is set (an empty value: this
run's temporary folder only, as on CI's fresh clone). Renders sit in one folder per version of
the renderer (its source, the station's modules it imports but the analysis's, the libraries'
versions), so a change to the renderer renders again; the folders of other versions unused for
a week are deleted at the start of a run.

Tests that render scenes of their own (marked ``slow``) are scheduled first, so that they
overlap the small scene's render instead of waiting behind it.
"""

from __future__ import annotations

import ast
import fcntl
import hashlib
import inspect
import json
import os
import pickle
import shutil
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

from station.app.lens import calibrate_camera
from station.io.records import to_plain
from station.io.targetfile import load_board
from station.synth.render import RenderedScene, load_rendered, render_scene
from station.synth.scene import CalibrationClipSpec, ImagingSpec, ProtocolSpec, RobotSpec, SceneSpec
from station.vision.lens import LensCalibration

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = REPO.parent / "shared" / "real_data"
RENDERER_SOURCES = sorted((REPO / "station" / "synth").glob("*.py"))
DEFAULT_RENDER_CACHE = REPO / ".cache" / "renders"
KEEP_OTHER_RENDERERS_S = 7 * 24 * 3600

Render = Callable[[SceneSpec], RenderedScene]
# The tests' scenes are encoded as a camera's own encoder would (H.264 baseline, deblocked:
# io.video.CAMERA_PRESET, a third of libx264's veryfast time); the samples and the bench keep medium.
TEST_PRESET = "camera"


def brisk(robot: RobotSpec | None = None) -> RobotSpec:
    """A robot twice as quick as the default (400 mm/s, 120 deg/s): the same runs in half the
    frames, for the tests whose scenes are measured at their rests and in the wheel log."""
    return replace(robot or RobotSpec(), speed_mm_s=400.0, accel_mm_s2=600.0, turn_speed_deg_s=120.0)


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


# Modules of the analysis that the renderer reaches only for a type or through io.config's
# validation (a rest's dataclass, the floor model, the tape solver, the lens bundle): what they
# compute never reaches a pixel or a truth file, so a change to them must not render everything
# again (a segmentation change would otherwise cost a developer the cold suite).
NOT_RENDERING = {REPO / "station" / "core" / f"{name}.py"
                 for name in ("segment", "floor", "tape", "bundle", "projection", "odometry")}


def _imported_sources(sources: list[Path], skip: frozenset[Path] | set[Path] = frozenset()) -> list[Path]:
    """``sources`` and every module of the station they import, directly or not, but those in
    ``skip`` (whose imports are not followed either)."""
    seen: set[Path] = set()
    todo = list(sources)
    while todo:
        path = todo.pop()
        if path in seen or path in skip:
            continue
        seen.add(path)
        for node in ast.walk(ast.parse(path.read_bytes())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and node.module and not node.level else []
            for name in names:
                if name == "station" or name.startswith("station."):
                    base = REPO.joinpath(*name.split("."))
                    found = [f for f in (base.with_suffix(".py"), base / "__init__.py") if f.is_file()]
                    todo.extend(found[:1])
    return sorted(seen)


def renderer_key() -> str:
    """The renderer's source, with the station's modules it uses (the lens model, the video
    writer, the markers) and the libraries that make the pixels: equal keys render equal files."""
    import av
    import cv2
    import numpy as np

    h = hashlib.sha256(f"{np.__version__} {cv2.__version__} {av.__version__}".encode())
    boards = sorted((REPO / "calibration_targets").glob("*.toml"))   # the clip's board is one
    for source in [*_imported_sources(RENDERER_SOURCES, NOT_RENDERING), *boards]:
        h.update(str(source.relative_to(REPO)).encode())
        h.update(source.read_bytes())
    return h.hexdigest()[:16]


def scene_key(spec: SceneSpec) -> str:
    """The scene's content: within one renderer's folder, equal keys render equal files."""
    return hashlib.sha256(json.dumps(to_plain(spec), sort_keys=True, default=str).encode()).hexdigest()[:20]


def render_root(run_folder: Path) -> Path:
    """This renderer's folder of the cache (see the module's docstring), old versions' pruned."""
    setting = os.environ.get("STATION_RENDER_CACHE")
    cache = DEFAULT_RENDER_CACHE if setting is None else Path(setting) if setting else run_folder
    root = cache / f"renderer-{renderer_key()}"
    root.mkdir(parents=True, exist_ok=True)
    (root / "used").touch()   # its age says when a run last used this version
    for other in cache.glob("renderer-*"):
        stamp = other / "used"
        try:
            stale = other != root and time.time() - stamp.stat().st_mtime > KEEP_OTHER_RENDERERS_S
        except FileNotFoundError:   # pruned by another worker just now, or not ours
            continue
        if stale:
            shutil.rmtree(other, ignore_errors=True)
    return root


def _cost(item: pytest.Item) -> float:
    """A ``slow`` test's rough cost in seconds (``slow(cost)``), for packing the workers."""
    mark = item.get_closest_marker("slow")
    return 0.0 if mark is None else float(mark.args[0] if mark.args else 1.0)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # The same stable order in every worker. First the first test of the shared small scene, so
    # that its render and lens calibration start at once (nearly every test waits on them); then
    # the scenes of their own, the longest first (a long chain started last is what the run waits
    # for at its end); then the rest. `make test` has pytest-xdist hand the tests out a couple
    # at a time in this order (--maxschedchunk=1), not in chunks of a quarter of the suite, which
    # would put every scene of its own in one worker, one after another.
    items.sort(key=lambda item: (0, -_cost(item)) if item.get_closest_marker("slow") else (1, 0.0))
    shared = next((i for i, item in enumerate(items) if "scene_lens" in getattr(item, "fixturenames", ())),
                  None)
    if shared is not None:
        items.insert(0, items.pop(shared))


@pytest.fixture(scope="session")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Render:
    """A function that renders a scene, or hands back the render already made of it.

    The folder is shared: a test must not write into it (copy what it changes).
    """
    base = tmp_path_factory.getbasetemp()
    # Under pytest-xdist the parent of each worker's temporary folder belongs to this run only.
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    root = render_root(shared / "renders")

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


def derived(scene: RenderedScene, name: str, make: Callable[[Path], None]) -> Path:
    """A file made from a rendered scene by ``make`` (a re-encoded or altered copy of its video),
    made once for all the workers and kept beside the render for as long as the test module that
    makes it is unchanged: a re-encode is most of such a test's time. ``make`` writes the path
    it is given (``name``'s suffix kept)."""
    source = Path(inspect.getfile(make)).read_bytes() + inspect.getsource(make).encode()
    key = hashlib.sha256(source).hexdigest()[:12]
    folder = scene.out_dir / "derived"
    folder.mkdir(exist_ok=True)
    out = folder / f"{key}-{name}"
    with (folder / f"{key}-{name}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not out.exists():
            part = folder / f"{key}-part-{name}"
            make(part)
            part.rename(out)   # whole or not at all: a killed run leaves no half file under the name
    return out


def station_key() -> str:
    """Everything the small scene's lens calibration depends on but its input: the source of
    station.app.lens and of every module of the station it imports (with the C kernel), and the
    libraries that compute it. A result made under an equal key is the result it would make now;
    a change elsewhere in the station does not calibrate again."""
    import cv2
    import numpy as np
    import scipy

    h = hashlib.sha256(f"{cv2.__version__} {np.__version__} {scipy.__version__}".encode())
    kernel = sorted((REPO / "station" / "vision").glob("_edges.c"))
    for source in [*_imported_sources([REPO / "station" / "app" / "lens.py"]), *kernel]:
        if source.is_file():
            h.update(str(source.relative_to(REPO)).encode())
            h.update(source.read_bytes())
    return h.hexdigest()[:16]


@pytest.fixture(scope="session")
def scene_lens(scene: RenderedScene,
               tmp_path_factory: pytest.TempPathFactory) -> tuple[LensCalibration, Path]:
    """The small scene's lens as the station calibrates it from the clip, and its camera file.

    Calibrated once per run for all the workers, and kept beside the render for as long as the
    station's source is unchanged (a change to it calibrates again: the tests are of that code).
    """
    assert scene.calibration_clip is not None
    kept = scene.out_dir / f"lens-{station_key()}"
    with (scene.out_dir / "lens.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (kept / "lens.pickle").exists():
            kept.mkdir(exist_ok=True)
            board = load_board(scene.out_dir / "calibration" / "board.toml")
            cal = calibrate_camera(scene.calibration_clip, board, kept / "camera.toml")
            (kept / "lens.pickle.part").write_bytes(pickle.dumps(cal))
            (kept / "lens.pickle.part").rename(kept / "lens.pickle")
    out = tmp_path_factory.mktemp("lens")
    for f in kept.iterdir():
        if f.name != "lens.pickle":
            shutil.copy2(f, out / f.name)
    cal = pickle.loads((kept / "lens.pickle").read_bytes())
    assert isinstance(cal, LensCalibration)
    return cal, out / "camera.toml"


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not REAL_DATA.is_dir():
        pytest.skip("../shared/real_data is not here")
    return REAL_DATA
