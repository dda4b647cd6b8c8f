"""Printable target sheets at exact physical scale: PDF (vector) and PNG (300 dpi).

Each sheet carries a 100 mm scale bar and says what is on it (dictionary, ids, sizes), so a
lab can print at 100 % ("actual size") and check the print with a ruler before trusting it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrow, Polygon, Rectangle

from station.core.targets import CharucoSpec, MarkerSet, PlacedMarker, RobotTargetSpec
from station.errors import ConfigError, InputFileError, StationError
from station.io.atomic import output_folder, replacing
from station.io.targetfile import load_target, targets_dir
from station.vision.targets import charuco_board, marker_cells

ISO_A_MM = [(841.0, 1189.0), (594.0, 841.0), (420.0, 594.0), (297.0, 420.0), (210.0, 297.0)]
MARGIN_MM = 12.0
TEXT_MM = 30.0     # room below the target for the text and the scale bar


class TargetTooLargeError(StationError):
    """A target that no ISO A sheet holds at true scale."""


def paper_for(width_mm: float, height_mm: float) -> tuple[str, float, float]:
    """The smallest ISO A sheet (either orientation) that holds the content."""
    for i, (w, h) in reversed(list(enumerate(ISO_A_MM))):
        for pw, ph in ((w, h), (h, w)):
            if width_mm + 2 * MARGIN_MM <= pw and height_mm + 2 * MARGIN_MM + TEXT_MM <= ph:
                return f"A{i}", pw, ph
    raise TargetTooLargeError(f"a {width_mm:.0f} x {height_mm:.0f} mm target with its margins is larger "
                              "than A0, the largest sheet this prints on")


def _cells(ax: Axes, cells: np.ndarray, x0: float, top: float, cell_mm: float) -> None:
    for row, col in zip(*np.nonzero(~cells), strict=True):
        ax.add_patch(Rectangle((x0 + col * cell_mm, top - (row + 1) * cell_mm), cell_mm, cell_mm,
                               facecolor="black", edgecolor="none", linewidth=0, antialiased=False))


def _page(paper: tuple[str, float, float]) -> tuple[Figure, Axes]:
    _, w, h = paper
    fig = Figure(figsize=(w / 25.4, h / 25.4))   # no pyplot: no global backend, nothing to close
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0, w)
    ax.set_ylim(0, h)
    ax.set_aspect("equal")
    ax.axis("off")
    return fig, ax


def _scale_bar(ax: Axes, x0: float, y0: float) -> None:
    ax.add_patch(Rectangle((x0, y0), 100.0, 1.0, facecolor="black", edgecolor="none"))
    for mm in range(0, 101, 10):
        tick = 4.0 if mm % 50 == 0 else 2.5
        ax.add_patch(Rectangle((x0 + mm - 0.15, y0), 0.3, tick, facecolor="black", edgecolor="none"))
    ax.text(x0 + 103, y0, "100 mm: check with a ruler", fontsize=7, va="bottom")


def _save(fig: Figure, out: Path, stem: str) -> list[Path]:
    paths = [out / f"{stem}.pdf", out / f"{stem}.png"]
    for path, dpi in zip(paths, (None, 300), strict=True):
        with replacing(path) as tmp:
            fig.savefig(tmp, dpi=dpi or "figure")
    return paths


def marker_sheets(spec: MarkerSet, out: Path) -> list[Path]:
    """One sheet per marker of ``spec``, at true size; the PDF and PNG paths written."""
    written: list[Path] = []
    sheet_mm = spec.size_mm + 2 * spec.quiet_zone_mm
    paper = paper_for(sheet_mm, sheet_mm)
    for marker_id in spec.ids:
        fig, ax = _page(paper)
        _, w, h = paper
        x0 = (w - spec.size_mm) / 2
        top = h - MARGIN_MM - spec.quiet_zone_mm
        cells = marker_cells(spec.dictionary, marker_id)
        _cells(ax, cells, x0, top, spec.size_mm / cells.shape[0])
        # A thin grey cut line round the quiet zone.
        ax.add_patch(Rectangle((x0 - spec.quiet_zone_mm, top - spec.size_mm - spec.quiet_zone_mm),
                               sheet_mm, sheet_mm, fill=False, edgecolor="0.6", linewidth=0.3,
                               linestyle=(0, (4, 4))))
        y_text = top - spec.size_mm - spec.quiet_zone_mm - 7
        ax.text(MARGIN_MM, y_text, f"{spec.name}: ArUco {spec.dictionary} id {marker_id}", fontsize=10,
                va="top")
        ax.text(MARGIN_MM, y_text - 6, f"marker {spec.size_mm:g} mm across the black border; white "
                f"quiet zone {spec.quiet_zone_mm:g} mm. Print at 100 % ({paper[0]}). The top edge "
                "(corners 0-1) faces the robot's forward.", fontsize=6.5, va="top")
        _scale_bar(ax, MARGIN_MM, y_text - 18)
        written += _save(fig, out, f"{spec.name}_id{marker_id}")
    return written


def board_sheet(spec: CharucoSpec, out: Path) -> list[Path]:
    """The ChArUco board on one sheet, at true size; the PDF and PNG paths written."""
    bw, bh = spec.size_mm
    paper = paper_for(bw + 2 * spec.margin_mm, bh + 2 * spec.margin_mm)
    fig, ax = _page(paper)
    _, w, h = paper
    x0, top = (w - bw) / 2, h - MARGIN_MM - spec.margin_mm
    board = charuco_board(spec)
    sq = spec.square_mm
    has_marker = np.zeros((spec.squares_y, spec.squares_x), dtype=bool)
    for corners, marker_id in zip(board.getObjPoints(), np.asarray(board.getIds()).ravel(), strict=True):
        c = np.asarray(corners, dtype=np.float64).reshape(4, 3)[:, :2]
        centre = c.mean(axis=0)
        has_marker[int(centre[1] // sq), int(centre[0] // sq)] = True
        cells = marker_cells(spec.dictionary, int(marker_id))
        _cells(ax, cells, x0 + c[0, 0], top - c[0, 1], spec.marker_mm / cells.shape[0])
    for j, i in zip(*np.nonzero(~has_marker), strict=True):
        ax.add_patch(Rectangle((x0 + i * sq, top - (j + 1) * sq), sq, sq, facecolor="black",
                               edgecolor="none", linewidth=0, antialiased=False))
    y_text = top - bh - spec.margin_mm - 7
    ax.text(MARGIN_MM, y_text, f"{spec.name}: ChArUco {spec.squares_x} x {spec.squares_y} squares, "
            f"{spec.dictionary}", fontsize=10, va="top")
    ax.text(MARGIN_MM, y_text - 6, f"squares {sq:g} mm, markers {spec.marker_mm:g} mm"
            f"{', legacy pattern' if spec.legacy_pattern else ''}. Print at 100 % ({paper[0]}), "
            "glue flat to a rigid board.", fontsize=6.5, va="top")
    _scale_bar(ax, MARGIN_MM, y_text - 18)
    return _save(fig, out, spec.name)


def _placed(ax: Axes, dictionary: str, m: PlacedMarker, origin: tuple[float, float]) -> None:
    """A marker at its place in the robot frame; the page's up is the robot's forward."""
    cells = marker_cells(dictionary, m.id)
    n, h = cells.shape[0], m.size_mm / 2
    s = m.size_mm / n
    c, sn = np.cos(np.radians(m.yaw_deg)), np.sin(np.radians(m.yaw_deg))

    def page(f: float, left: float) -> tuple[float, float]:   # marker frame -> page (mm)
        fwd, lft = m.forward_mm + c * f - sn * left, m.left_mm + sn * f + c * left
        return origin[0] - lft, origin[1] + fwd

    for row, col in zip(*np.nonzero(~cells), strict=True):
        f0, l0 = h - row * s, h - col * s
        ax.add_patch(Polygon([page(f0, l0), page(f0, l0 - s), page(f0 - s, l0 - s), page(f0 - s, l0)],
                             closed=True, facecolor="black", edgecolor="none", linewidth=0,
                             antialiased=False))


def robot_target_sheet(spec: RobotTargetSpec, out: Path) -> list[Path]:
    """The robot's target on one sheet at true size, with its axle midpoint and forward marked,
    and the ``[robot_marker]`` lines that describe it; the PDF and PNG paths written."""
    reach = [m.size_mm / 2 ** 0.5 + spec.quiet_zone_mm for m in spec.markers]
    placed = list(zip(spec.markers, reach, strict=True))
    xs = [v for m, r in placed for v in (-m.left_mm - r, -m.left_mm + r, 0.0)]
    ys = [v for m, r in placed for v in (m.forward_mm - r, m.forward_mm + r, 0.0)]
    width, height = max(xs) - min(xs), max(ys) - min(ys)
    text_mm = TEXT_MM + 4.0 * (len(spec.markers) + 6)
    paper = paper_for(width, height + text_mm - TEXT_MM)
    fig, ax = _page(paper)
    _, w, h = paper
    origin = ((w - width) / 2 - min(xs), h - MARGIN_MM - max(ys))
    for m in spec.markers:
        _placed(ax, spec.dictionary, m, origin)
    # The axle midpoint: where the robot frame's origin goes (over the wheels' axis, between them).
    ox, oy = origin
    for dx, dy in ((8.0, 0.0), (0.0, 8.0)):
        ax.plot([ox - dx, ox + dx], [oy - dy, oy + dy], color="0.3", linewidth=0.4)
    ax.add_patch(FancyArrow(ox, oy, 0.0, 30.0, width=0.4, head_width=4.0, head_length=5.0, color="0.3"))
    ax.text(ox + 3, oy - 4, "axle midpoint (omni, mecanum: centre); arrow: forward", fontsize=6, va="top",
            color="0.3")
    y_text = oy + min(ys) - 7
    first, others = spec.markers[0], spec.markers[1:]
    lines = [f"{spec.name}: {len(spec.markers)} ArUco {spec.dictionary} markers, one rigid target. Print at "
             f"100 % ({paper[0]}) and glue the sheet flat on the top plate, the cross over the axle "
             "midpoint.", "In station.toml (height_mm: the plate's height above the floor):",
             f"  [robot_marker]  id = {first.id}, size_mm = {first.size_mm:g}, forward_mm = "
             f"{first.forward_mm:g}, left_mm = {first.left_mm:g}, yaw_deg = {first.yaw_deg:g}, "
             f"quiet_zone_mm = {spec.quiet_zone_mm:g}, dictionary = \"{spec.dictionary}\""]
    lines += [f"  [[robot_marker.others]]  id = {m.id}, size_mm = {m.size_mm:g}, forward_mm = "
              f"{m.forward_mm:g}, left_mm = {m.left_mm:g}, yaw_deg = {m.yaw_deg:g}" for m in others]
    for i, line in enumerate(lines):
        ax.text(MARGIN_MM, y_text - 5.0 * i, line, fontsize=6.5 if i else 8, va="top",
                family="monospace" if line.startswith("  ") else None)
    _scale_bar(ax, MARGIN_MM, y_text - 5.0 * len(lines) - 8)
    return _save(fig, out, spec.name)


def render_sheets(defs: Path | None, out: Path,
                  progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Sheets for one target file or every ``*.toml`` in a folder (default: calibration_targets);
    ``progress(done, total)``: told each target file done (an A3 board at 300 dpi takes seconds)."""
    source = defs if defs is not None else targets_dir()
    if not source.exists():
        raise InputFileError(source, "not found")
    files = sorted(source.glob("*.toml")) if source.is_dir() else [source]
    if not files:
        raise InputFileError(source, "holds no target definitions (*.toml)")
    output_folder(out)
    written: list[Path] = []
    for done, f in enumerate(files, 1):
        spec = load_target(f)
        try:
            if isinstance(spec, CharucoSpec):
                written += board_sheet(spec, out)
            elif isinstance(spec, RobotTargetSpec):
                written += robot_target_sheet(spec, out)
            else:
                written += marker_sheets(spec, out)
        except TargetTooLargeError as err:
            raise ConfigError(f, f"{err}: make it smaller") from err
        if progress is not None:
            progress(done, len(files))
    return written
