"""The C kernel of the edge refinement against its numpy reference: the same numbers, the
same refusals."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from station.core.camera import Intrinsics
from station.synth.raycast import background, ray_grid
from station.synth.render import true_camera
from station.synth.scene import SceneSpec
from station.vision import refine
from station.vision.detect import MarkerDetector

needs_kernel = pytest.mark.skipif(refine.KERNEL != "C", reason="the C kernel was not built here")


def test_the_kernel_is_built_wherever_a_compiler_is() -> None:
    # A failed build falls back on numpy silently at install (setup.py: optional): here, where
    # CI has a compiler, that must not pass unseen, or every frame costs ten times the CPU.
    if shutil.which("cc") is None and shutil.which("gcc") is None and os.environ.get("CI") != "true":
        pytest.skip("no C compiler on this machine")
    assert refine.KERNEL == "C"


def _floor_image(light: float = 235.0,
                 noise: float = 0.0) -> tuple[np.ndarray, Intrinsics, dict[int, np.ndarray]]:
    spec = SceneSpec()
    cam = true_camera(spec)
    mean = background(ray_grid(cam, 2), spec.floor).mean
    rng = np.random.default_rng(5)
    img = np.clip(mean * light + rng.normal(0, noise, mean.shape), 0, 255).astype(np.uint8)
    found = MarkerDetector(spec.floor.marker_dictionary).detect(img)
    return img, cam.intrinsics, {int(i): found.get(int(i)) for i in found.ids}


def _both(img: np.ndarray, c: np.ndarray, k: Intrinsics, **kw: float | None) -> tuple[object, object]:
    fast = refine.refine_marker_corners_ideal(img, c, k, **kw)  # type: ignore[arg-type]
    slow = refine.refine_marker_corners_numpy(img, c, k, **kw)  # type: ignore[arg-type]
    return fast, slow


def _agree(fast: object, slow: object) -> None:
    assert (fast is None) == (slow is None)
    if fast is not None and slow is not None:
        assert isinstance(fast, tuple) and isinstance(slow, tuple)
        np.testing.assert_allclose(fast[0], slow[0], rtol=0, atol=1e-9)     # px
        np.testing.assert_allclose(fast[1], slow[1], rtol=0, atol=1e-12)    # normalised


@needs_kernel
@pytest.mark.parametrize(("light", "noise"), [(235.0, 0.0), (15.0, 0.7)])
def test_kernel_and_numpy_agree_on_every_marker_and_many_starts(light: float, noise: float) -> None:
    img, k, found = _floor_image(light, noise)
    rng = np.random.default_rng(11)
    refined = 0
    for c in found.values():
        for quiet in (None, 0.1, 0.04):   # of the side: 5 px and 2 px on a 50 px marker
            for _ in range(8):
                start = c + rng.normal(0.0, 0.8, c.shape)
                fast, slow = _both(img, start, k, quiet_zone_sides=quiet)
                _agree(fast, slow)
                refined += fast is not None
    assert refined > 100   # the agreement was tested on refinements, not only on refusals


@needs_kernel
def test_kernel_and_numpy_refuse_alike() -> None:
    img, k, found = _floor_image()
    c = next(iter(found.values()))
    x0, y0 = c.min(axis=0).astype(int)
    x1, y1 = c.max(axis=0).astype(int)
    hidden = img.copy()
    hidden[y0 - 5: y1 + 5, (x0 + x1) // 2: x1 + 6] = 150        # a hand over half the marker
    for image, start in [(hidden, c), (img, c * 0.02), (img, c + 30.0)]:
        fast, slow = _both(image, start, k)
        assert fast is None and slow is None
    assert refine.refine_marker_corners_ideal(img, np.full((4, 2), np.nan), k) is None


@needs_kernel
def test_kernel_reads_frames_whose_rows_are_padded() -> None:
    # A decoder's Y plane is a view whose rows may be longer than the image (its line size).
    img, k, found = _floor_image()
    padded = np.zeros((img.shape[0], img.shape[1] + 64), np.uint8)
    padded[:, : img.shape[1]] = img
    view = padded[:, : img.shape[1]]
    assert not view.flags.c_contiguous
    for c in found.values():
        _agree(refine.refine_marker_corners_ideal(view, c, k), refine.refine_marker_corners_numpy(img, c, k))


@needs_kernel
def test_kernel_names_what_it_cannot_take() -> None:
    img, k, found = _floor_image()
    c = next(iter(found.values()))
    with pytest.raises(ValueError, match="samples_per_side"):
        refine.refine_marker_corners_ideal(img, c, k, samples_per_side=500)
    with pytest.raises(ValueError, match="search"):
        big = np.array([[0.0, 0.0], [2000.0, 0.0], [2000.0, 2000.0], [0.0, 2000.0]])   # a 2000 px marker
        refine.refine_marker_corners_ideal(img, big, k, search_px=1e6)


def test_without_the_kernel_the_numpy_version_answers(monkeypatch: pytest.MonkeyPatch) -> None:
    img, k, found = _floor_image()
    c = next(iter(found.values()))
    want = refine.refine_marker_corners_numpy(img, c, k)
    monkeypatch.setattr(refine, "_edges", None)
    got = refine.refine_marker_corners_ideal(img, c, k)
    _agree(got, want)
    assert got is not None


@needs_kernel
def test_kernel_and_numpy_give_the_samples_the_same_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """The bundled sample session analysed with the C kernel and with the numpy fallback: the
    same frames tracked, the same runs, the same millimetres (to rounding)."""
    from pathlib import Path

    from station.app.analyze import analyze_video
    from station.app.selfcal import LensSource
    from station.io.camerafile import load_camera
    from station.io.config import load_config

    samples = Path(__file__).resolve().parents[2] / "sample_videos"
    cfg = load_config(samples / "before" / "station.toml")
    k, report = load_camera(samples / "camera.toml")

    def analysed() -> tuple[list[tuple[float, ...]], list[tuple[float, ...]]]:
        a = analyze_video(samples / "before" / "session.mp4", cfg, k, set_name="before",
                          lens_source=LensSource.read(samples / "camera.toml", report))
        return ([(o.frame, o.x_mm, o.y_mm, o.heading_rad) for o in a.observations if o.seen],
                [(r.x_e_mm, r.y_e_mm, r.dtheta_rad, r.sigma_mm) for r in a.runs])

    frames_c, runs_c = analysed()
    monkeypatch.setattr(refine, "_edges", None)
    frames_numpy, runs_numpy = analysed()
    assert len(runs_c) == 5 and [f[0] for f in frames_c] == [f[0] for f in frames_numpy]
    np.testing.assert_allclose(np.array(frames_c), np.array(frames_numpy), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.array(runs_c), np.array(runs_numpy), rtol=0, atol=1e-6)
