"""Camera files: lens intrinsics (``camera.toml``), the board views they were fitted to
(``camera.views.npz`` beside it, which a session's self-calibration uses again), and the
camera's floor pose (``survey.toml``)."""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from station.core.bundle import BoardView
from station.core.camera import Intrinsics, Pose
from station.errors import ConfigError
from station.io.atomic import replacing
from station.io.tomlio import Table, dump_toml, load_toml


def intrinsics_to_dict(k: Intrinsics) -> dict[str, Any]:
    return {"width_px": k.width_px, "height_px": k.height_px, "fx": k.fx, "fy": k.fy,
            "cx": k.cx, "cy": k.cy, "dist": list(k.dist)}


def read_intrinsics(t: Table) -> Intrinsics:
    """The ``[camera]`` table: size (px), fx, fy, cx, cy (px) and OpenCV's five distortion coefficients."""
    w, h = t.get_int("width_px", min_value=1), t.get_int("height_px", min_value=1)
    fx, fy = t.get_float("fx", positive=True), t.get_float("fy", positive=True)
    cx, cy = t.get_float("cx"), t.get_float("cy")
    dist = t.get_floats("dist", length=5)
    if not (0 <= cx < w and 0 <= cy < h):
        raise t.error("cx", f"principal point ({cx}, {cy}) lies outside the {w}x{h} image")
    t.finish()
    return Intrinsics(w, h, fx, fy, cx, cy, (dist[0], dist[1], dist[2], dist[3], dist[4]))


def save_camera(path: Path, k: Intrinsics, calibration: dict[str, Any] | None = None) -> None:
    """Write a camera file: the intrinsics and, beside them, how they were obtained."""
    data: dict[str, Any] = {"camera": intrinsics_to_dict(k)}
    if calibration:
        data["calibration"] = calibration
    dump_toml(data, path, header="Lens intrinsics written by station (OpenCV model: k1 k2 p1 p2 k3).")


def load_camera(path: Path) -> tuple[Intrinsics, dict[str, Any]]:
    """Read a camera file; returns the intrinsics and the (unvalidated) calibration report."""
    root = Table(load_toml(path), path)
    k = read_intrinsics(root.table("camera"))
    report = root.raw("calibration", {})
    if not isinstance(report, dict):
        raise ConfigError(path, "[calibration] must be a table")
    root.finish()
    return k, report


def pose_to_dict(pose: Pose) -> dict[str, Any]:
    return {"rvec": pose.rvec.tolist(), "tvec_mm": pose.translation_mm.tolist(),
            "center_mm": pose.center_mm.tolist()}


def read_pose(t: Table) -> Pose:
    """A camera pose from ``rvec`` and ``tvec_mm`` (OpenCV's world-to-camera convention)."""
    rvec = t.get_floats("rvec", length=3)
    tvec = t.get_floats("tvec_mm", length=3)
    t.get_floats("center_mm", [], length=None)  # derived; written for people, not read back
    t.finish()
    return Pose.from_rvec_tvec(np.array(rvec), np.array(tvec))


def views_file(camera_file: Path) -> Path:
    """Where the board views of a camera file are kept: ``camera.views.npz`` beside ``camera.toml``."""
    return camera_file.with_suffix(".views.npz")


def save_views(camera_file: Path, views: tuple[BoardView, ...]) -> Path:
    """Keep the board views a lens was fitted to, so that a session can fit them again.

    All views' corners in one array and their counts beside it: a file member per view (as v0.2
    wrote them, and still read) cost 0.1 s to read for a clip's 143 views, each run of analyze.
    """
    path = views_file(camera_file)
    arrays = {"counts": np.array([v.points_mm.shape[0] for v in views], dtype=np.int64),
              "points": np.concatenate([v.points_mm for v in views]) if views else np.zeros((0, 3)),
              "pixels": np.concatenate([v.pixels for v in views]) if views else np.zeros((0, 2)),
              "rvecs": np.array([np.ravel(v.rvec) for v in views]).reshape(-1, 3),
              "tvecs": np.array([np.ravel(v.tvec_mm) for v in views]).reshape(-1, 3)}
    with replacing(path) as tmp, tmp.open("wb") as fh:
        np.savez_compressed(fh, allow_pickle=False, **arrays)
    return path


def load_views(camera_file: Path) -> tuple[BoardView, ...]:
    """The board views kept beside a camera file; none when there is no such file.

    Raises :class:`ConfigError` naming the file when it is there but cannot be read.
    """
    path = views_file(camera_file)
    if not path.exists():
        return ()
    try:
        with path.open("rb") as fh, np.load(fh, allow_pickle=False) as z:
            if "counts" not in z:   # one member per view (v0.2)
                return tuple(BoardView(*(z[f"{key}_{i}"].astype(np.float64)
                                         for key in ("points", "pixels", "rvec", "tvec")))
                             for i in range(int(z["count"])))
            counts = z["counts"].astype(np.int64)
            points, pixels = z["points"].astype(np.float64), z["pixels"].astype(np.float64)
            rvecs, tvecs = z["rvecs"].astype(np.float64), z["tvecs"].astype(np.float64)
        if points.shape != (int(counts.sum()), 3) or pixels.shape != (points.shape[0], 2) \
                or rvecs.shape != (len(counts), 3) or tvecs.shape != rvecs.shape:
            raise ValueError(f"{len(counts)} views of {int(counts.sum())} corners, but arrays of "
                             f"{points.shape}, {pixels.shape}, {rvecs.shape}, {tvecs.shape}")
        ends = np.cumsum(counts)
        return tuple(BoardView(points[e - n: e], pixels[e - n: e], rvecs[i], tvecs[i])
                     for i, (n, e) in enumerate(zip(counts, ends, strict=True)))
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:   # a truncated copy
        raise ConfigError(path, f"cannot read the board views ({err}); calibrate the lens again") from err
