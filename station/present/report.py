"""``station report``: one self-contained HTML page, its PNG figures and a CSV of every table.

The figures follow the seed paper's Figure 4: the stop points of the before (BF) and after (AF)
sets in the run frame, the commanded end point at the origin, each set's centroid and its
two-sigma spread ellipse, with the improvement figures written on the plot. The page embeds
the figures (it opens from a mail attachment) and names the config and station version
that produced every number.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from station import __version__
from station.app.calibrate import calibrate_set
from station.app.comparison import compare_sets
from station.app.setjson import calibration_json, comparison_json
from station.app.sets import SetCalibration, SetComparison, factor_table
from station.io.atomic import output_folder, replacing, write_text
from station.io.config import read_snapshot
from station.io.runlog import Picture, RunLog

COLOURS = {"before": "#c0392b", "after": "#1f5fa8"}


def write_report(db: Path, before: str, after: str | None, out: Path, *, flagged: bool = False) -> Path:
    """Write ``out/index.html`` with figures and CSV files for one set, or a before/after pair;
    ``flagged``: with the runs of sources stored flagged."""
    output_folder(out)
    # The page does not show the whole-trajectory fit (wheels=False).
    cal = calibrate_set(db, before, store=False, wheels=False, flagged=flagged, partial=True)
    cmp = compare_sets(db, before, after, store=False, flagged=flagged) if after is not None else None
    sets = [("BF", cal.set_runs)] + ([("AF", cmp.after)] if cmp is not None else [])
    figures = [_stop_points(sets, cmp, out / "stop_points.png"), _radial(sets, out / "radial_errors.png"),
               _floor_map(sets, out / "floor_map.png")]
    tables = {"runs": _runs_table(sets, db), "factors": _factors_table(cal)}
    if cmp is not None:
        tables["comparison"] = _comparison_table(cmp)
    for name, frame in tables.items():
        with replacing(out / f"{name}.csv") as tmp:
            frame.to_csv(tmp, index=False)
    configs = cal.set_runs.configs | ({} if cmp is None else cmp.after.configs)
    write_text(out / "report.json", json.dumps(
        {"calibration": calibration_json(cal), "comparison": None if cmp is None else comparison_json(cmp),
         "station_version": __version__}, indent=2))
    pictures = _pictures(sets, db)
    # The page last: an index.html that is there says the files it names are there too.
    return write_text(out / "index.html", _html(cal, cmp, figures, tables, configs, db, pictures))


def _runs(n: int) -> str:
    return f"{n} run" + ("" if n == 1 else "s")


def _ellipse(points: np.ndarray, k: float = 2.0) -> np.ndarray | None:
    """The k-sigma ellipse of a point cloud (needs 3 points), as a closed (n, 2) outline."""
    if len(points) < 3:
        return None
    cov = np.cov(points.T)
    values, vectors = np.linalg.eigh(cov)
    t = np.linspace(0.0, 2.0 * math.pi, 100)
    circle = np.stack([np.cos(t), np.sin(t)])
    axes = k * np.sqrt(np.maximum(values, 0.0))[:, None] * circle
    outline: np.ndarray = (points.mean(axis=0)[:, None] + vectors @ axes).T
    return outline


def _plotted(sr: Any) -> np.ndarray:
    """Stop points relative to the commanded end point: along the path (-x_e), and to its left."""
    x_e, y_e = sr.errors()
    return np.column_stack([-x_e, y_e])


def _stop_points(sets: list[tuple[str, Any]], cmp: SetComparison | None, path: Path) -> Path:
    fig = Figure(figsize=(7.5, 6.0), dpi=120)   # no pyplot: no global backend, nothing to close
    ax = fig.subplots()
    ax.axhline(0.0, color="0.8", lw=0.8)
    ax.axvline(0.0, color="0.8", lw=0.8)
    ax.plot(0, 0, marker="+", ms=16, mew=2, color="k", ls="none", label="commanded end point")
    for tag, sr in sets:
        colour = COLOURS["before" if tag == "BF" else "after"]
        pts = _plotted(sr)
        marker = "o" if tag == "BF" else "s"
        ax.plot(pts[:, 0], pts[:, 1], marker, color=colour, ms=7, mfc="none", mew=1.6,
                label=f"{tag}: set {sr.label!r}, {_runs(len(pts))}")
        c = pts.mean(axis=0)
        ax.plot(*c, marker="X", ms=11, color=colour, ls="none")
        ax.annotate(f"{tag} centroid ({c[0]:+.1f}, {c[1]:+.1f})", c, xytext=(8, 8),
                    textcoords="offset points", color=colour, fontsize=9)
        outline = _ellipse(pts)
        if outline is not None:
            ax.plot(outline[:, 0], outline[:, 1], color=colour, lw=1.0, ls="--")
    if len(sets) == 2:
        _zoom(ax, sets[0][1], sets[1][1])
    if cmp is not None:
        c = cmp.comparison
        text = (f"mean radial error  BF {c.before.mean_radial_mm:.1f} mm  ->  "
                f"AF {c.after.mean_radial_mm:.1f} mm\n"
                f"improvement index {c.improvement_pct:.1f} % (95 % {c.improvement_ci95[0]:.1f} to "
                f"{c.improvement_ci95[1]:.1f})\nMann-Whitney p = {c.mann_whitney_p:.3g}")
        ax.text(0.02, 0.02, text, transform=ax.transAxes, fontsize=9, va="bottom",
                bbox={"boxstyle": "round", "fc": "white", "ec": "0.7"})
    return _finished(fig, ax, path, "Stop points in the run frame (dashed: 2-sigma spread)",
                     "past the commanded end point, along the path  (-x_e, mm)",
                     "left of the path  (y_e, mm)", legend="best")


def _finished(fig: Figure, ax: Any, path: Path, title: str, xlabel: str, ylabel: str, *, legend: str) -> Path:
    """A map-like figure (equal axes) titled, labelled and saved."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(loc=legend, fontsize=8, framealpha=0.9)
    ax.grid(True, color="0.92")
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp)
    return path


def _zoom(ax: Any, before: Any, after: Any) -> None:
    """An inset on the after set when it is too small to read at the before set's scale."""
    pts = _plotted(after)
    extent = float(np.max(np.abs(pts))) if len(pts) else 0.0
    scale = float(np.max(np.hypot(*before.errors()))) if before.runs else 0.0
    if extent == 0.0 or extent > scale / 8:
        return
    inset = ax.inset_axes([0.62, 0.40, 0.36, 0.36])
    colour = COLOURS["after"]
    inset.plot(0, 0, marker="+", ms=12, mew=2, color="k")
    inset.plot(pts[:, 0], pts[:, 1], "s", color=colour, ms=6, mfc="none", mew=1.4)
    inset.plot(*pts.mean(axis=0), marker="X", ms=9, color=colour)
    outline = _ellipse(pts)
    if outline is not None:
        inset.plot(outline[:, 0], outline[:, 1], color=colour, lw=1.0, ls="--")
    reach = 1.3 * max(extent, float(np.max(np.abs(outline))) if outline is not None else extent)
    inset.set_xlim(-reach, reach)
    inset.set_ylim(-reach, reach)
    inset.set_aspect("equal")
    inset.set_title("AF, zoomed (mm)", fontsize=8)
    inset.tick_params(labelsize=7)
    inset.grid(True, color="0.92")


def _radial(sets: list[tuple[str, Any]], path: Path) -> Path:
    fig = radial_figure(sets)
    with replacing(path) as tmp:
        fig.savefig(tmp)
    return path


def radial_figure(sets: list[tuple[str, Any]]) -> Figure:
    """Each run's radial error as a bar, set beside set, with each set's mean."""
    fig = Figure(figsize=(7.5, 3.6), dpi=120)
    ax = fig.subplots()
    width = 0.8 / len(sets)
    for j, (tag, sr) in enumerate(sets):
        r = np.hypot(*sr.errors())
        colour = COLOURS["before" if tag == "BF" else "after"]
        # Runs numbered from 0, as the tables, the run log and analyze's output number them.
        x = np.arange(len(r)) + (j - (len(sets) - 1) / 2) * width
        # The mean in the legend, not written on the plot, where it lay over a bar.
        ax.bar(x, r, width=width * 0.95, color=colour, alpha=0.85,
               label=f"{tag} ({sr.label}): mean {r.mean():.1f} mm (dashed)")
        ax.axhline(r.mean(), color=colour, lw=1.2, ls="--")
    longest = max((len(sr.runs) for _, sr in sets), default=0)
    if longest <= 30:   # one tick a run: a run is not 1.4
        ax.set_xticks(np.arange(longest))
    ax.set_xlabel("run")
    ax.set_ylabel("radial error dr (mm)")
    ax.set_title("Radial end-point error per run, eq. (6)")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=len(sets), frameon=False)
    ax.grid(True, axis="y", color="0.92")
    fig.tight_layout()
    return fig


def _floor_map(sets: list[tuple[str, Any]], path: Path) -> Path:
    """Every run's path on the floor, its start (circle, heading drawn) and stop (square), and
    the floor markers the sets were surveyed with."""
    fig = Figure(figsize=(7.5, 6.0), dpi=120)
    ax = fig.subplots()
    layouts: dict[tuple[tuple[float, ...], ...], dict[int, np.ndarray]] = {}
    for _, sr in sets:
        for name, snaps in sr.configs.items():
            for snap in snaps:
                corners = read_snapshot(snap, f"config snapshot of set {name}").floor.corners_mm()
                layouts[tuple(tuple(np.round(c[:, :2].ravel(), 1)) for c in corners.values())] = corners
    for i, corners in enumerate(layouts.values()):
        for mid, c in corners.items():
            ax.fill(c[:, 0], c[:, 1], color="0.25", alpha=0.8, lw=0,
                    label="floor markers" if i == 0 and mid == min(corners) else None)
            ax.annotate(f"{mid}", c[:, :2].mean(axis=0), color="white", fontsize=7, ha="center", va="center")
    for tag, sr in sets:
        colour = COLOURS["before" if tag == "BF" else "after"]
        for k, r in enumerate(sr.runs):
            pts = np.array(json.loads(r["path"])) if r.get("path") else np.zeros((0, 2))
            if len(pts) >= 2:
                ax.plot(pts[:, 0], pts[:, 1], color=colour, lw=0.9, alpha=0.75,
                        label=f"{tag}: set {sr.label!r}, {_runs(len(sr.runs))}" if k == 0 else None)
            x0, y0, h0 = r["start_x_mm"], r["start_y_mm"], r["start_heading_rad"]
            ax.plot(x0, y0, "o", color=colour, ms=5, mfc="white", mew=1.3)
            ax.plot(r["stop_x_mm"], r["stop_y_mm"], "s", color=colour, ms=5, mew=1.3)
            tick = 60.0
            ax.plot([x0, x0 + tick * math.cos(h0)], [y0, y0 + tick * math.sin(h0)], color=colour, lw=1.4)
    ax.plot([], [], "o", color="k", mfc="white", ls="none", label="start (with its heading)")
    ax.plot([], [], "s", color="k", ls="none", label="stop")
    return _finished(fig, ax, path, "The runs on the floor, in the floor markers' frame", "floor x (mm)",
                     "floor y (mm)", legend="best")


def shown_path(video: str, db: Path) -> str:
    """A source's path as a table shows it: relative to the run log's folder when it lies below
    it, else its folder and name (absolute paths overflow the page and say nothing new)."""
    p = Path(video)
    if not p.is_absolute():
        return video
    try:
        return str(p.relative_to(db.resolve().parent))
    except ValueError:
        return str(Path(*p.parts[-2:]))


def _pictures(sets: list[tuple[str, Any]], db: Path) -> list[tuple[str, Any, Picture | None, Picture | None]]:
    """(tag, run, start picture, stop picture) for every run that has one."""
    out = []
    with RunLog(db, create=False) as log:
        cache: dict[int, dict[tuple[int, str], Picture]] = {}
        for tag, sr in sets:
            for r in sr.runs:
                pics = cache.setdefault(r["video_id"], log.pictures(r["video_id"]))
                start, stop = pics.get((r["idx"], "start")), pics.get((r["idx"], "stop"))
                if start is not None or stop is not None:
                    out.append((tag, r, start, stop))
    return out


def _runs_table(sets: list[tuple[str, Any]], db: Path) -> pd.DataFrame:
    rows = []
    for tag, sr in sets:
        for r in sr.runs:
            rows.append({"tag": tag, "set": sr.label, "video": shown_path(r["video"], db), "run": r["idx"],
                         "kind": r["kind"],
                         "t_start_s": round(r["t_start_s"], 2), "t_stop_s": round(r["t_stop_s"], 2),
                         "x_e_mm": round(r["x_e_mm"], 2), "y_e_mm": round(r["y_e_mm"], 2),
                         "radial_mm": round(math.hypot(r["x_e_mm"], r["y_e_mm"]), 2),
                         "dtheta_deg": round(math.degrees(r["dtheta_rad"]), 4),
                         "sigma_mm": round(r["sigma_mm"], 3)})
    return pd.DataFrame(rows)


def _factors_table(cal: SetCalibration) -> pd.DataFrame:
    return pd.DataFrame([{"factor": f.key, "value": f.estimate.value, "std_error": f.estimate.std_error,
                          "ci95_low": f.estimate.ci95[0], "ci95_high": f.estimate.ci95[1]}
                         for f in factor_table(cal)])


def _comparison_table(cmp: SetComparison) -> pd.DataFrame:
    c = cmp.comparison
    return pd.DataFrame([
        {"quantity": "mean radial error before (mm)", "value": c.before.mean_radial_mm},
        {"quantity": "mean radial error after (mm)", "value": c.after.mean_radial_mm},
        {"quantity": "SD radial error before (mm)", "value": c.before.sd_radial_mm},
        {"quantity": "SD radial error after (mm)", "value": c.after.sd_radial_mm},
        {"quantity": "improvement index (%)", "value": c.improvement_pct},
        {"quantity": "improvement 95 % low (%)", "value": c.improvement_ci95[0]},
        {"quantity": "improvement 95 % high (%)", "value": c.improvement_ci95[1]},
        {"quantity": "Welch t-test p (one-sided)", "value": c.welch_p},
        {"quantity": "Mann-Whitney U p (one-sided, exact)", "value": c.mann_whitney_p},
    ])  # fmt: skip


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(alt)}"><figcaption>' \
           f'{html.escape(alt)} (<a href="{path.name}">{path.name}</a>)</figcaption></figure>'


def _table(frame: pd.DataFrame, name: str) -> str:
    body = frame.to_html(index=False, float_format=lambda v: f"{v:.6g}", border=0, classes="t", na_rep="")
    return f'<h2 id="{name}">{name.capitalize()}</h2>\n<p><a href="{name}.csv">{name}.csv</a></p>\n{body}'


STYLE = """body{font:15px/1.45 system-ui,sans-serif;max-width:960px;margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ddd}
.summary{background:#f5f7fa;border:1px solid #dde3ea;padding:.8em 1em;border-radius:6px}
.warn{color:#9a5b00}table.t{border-collapse:collapse;font-size:13px}
table.t td,table.t th{padding:2px 6px;border-bottom:1px solid #eee;text-align:right;
overflow-wrap:anywhere}table.t th{font-weight:600;word-break:break-word}
figure{margin:1em 0}img{max-width:100%}pre{background:#f7f7f7;padding:.6em;font-size:12px;overflow:auto}
.pics{display:flex;flex-wrap:wrap;gap:.6em}.pic{font-size:12px;text-align:center;border:1px solid #e3e3e3;
padding:.3em;border-radius:4px}
.pic img{width:150px;height:150px;object-fit:contain;background:#222;margin:1px}"""


def _picture_html(pictures: list[tuple[str, Any, Picture | None, Picture | None]], db: Path) -> str:
    if not pictures:
        return ""
    e = html.escape
    cells = []
    for tag, r, start, stop in pictures:
        imgs = "".join(
            f'<img src="data:image/jpeg;base64,{base64.b64encode(p.jpeg).decode("ascii")}" '
            f'alt="{which} of run {r["idx"]}" title="{which}, t = {p.t_s:.2f} s">' if p is not None else
            f'<img alt="no picture of the {which}">' for which, p in (("start", start), ("stop", stop)))
        cells.append(f'<div class="pic">{imgs}<br>{e(tag)} {e(shown_path(r["video"], db))} run {r["idx"]}: '
                     f'start, stop</div>')
    return ('<h2 id="pictures">The camera at each start and stop</h2><p>The image round the robot\'s '
            "marker at the end of the rest a run started from and at the beginning of the rest it stopped "
            "in, with the marker's outline as the station found it (the dot: its first corner).</p>"
            f'<div class="pics">{"".join(cells)}</div>')


def _html(cal: SetCalibration, cmp: SetComparison | None, figures: list[Path],
          tables: dict[str, pd.DataFrame], configs: dict[str, list[dict[str, Any]]], db: Path,
          pictures: list[tuple[str, Any, Picture | None, Picture | None]]) -> str:
    e = html.escape
    summary = []
    if cal.straight is not None:
        s = cal.straight
        summary.append(f"<b>F_lat</b> {s.f_lat.text()}, <b>F_lon</b> {s.f_lon.text()}; "
                       f"wheel multipliers c_L {s.c_left.value:.5f}, c_R {s.c_right.value:.5f}")
    if cal.umbmark is not None:
        u = cal.umbmark
        summary.append(f"<b>UMBmark</b> E_d {u.e_d:.6f}, E_b {u.e_b:.6f}, "
                       f"E_max,syst {u.e_max_syst_mm:.2f} mm")
    if cmp is not None:
        c = cmp.comparison
        lo, hi = c.improvement_ci95
        summary.append(f"<b>Improvement index</b> {c.improvement_pct:.1f} % (95 % {lo:.1f} to {hi:.1f} %): "
                       f"{e(c.verdict)}")
    if not summary:   # too few runs for factors: what the page still holds
        summary.append(f"<b>{_runs(len(cal.set_runs.runs))}</b> of set {e(cal.set_runs.label)}, no factors "
                       "(below: why): the page shows the runs as measured")
    warnings = list(cal.warnings) + (list(cmp.warnings) if cmp is not None else [])
    title = f"Odometry calibration: set {cal.set_runs.label}" + (f" against {cmp.after.label}" if cmp else "")
    parts = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{e(title)}</title>"
             f"<style>{STYLE}</style></head><body>", f"<h1>{e(title)}</h1>",
             '<div class="summary">' + "<br>".join(summary) + "</div>",
             *(f'<p class="warn">Warning: {e(w)}</p>' for w in warnings),
             _img(figures[0], "Stop points of the before (BF) and after (AF) sets" if cmp else
                  "Stop points of the set (BF)"),
             _img(figures[1], "Radial errors per run"),
             _img(figures[2], "The runs on the floor: paths, starts and stops, floor markers"),
             *(_table(frame, name) for name, frame in tables.items()),
             _picture_html(pictures, db),
             "<h2>Provenance</h2>",
             f"<p>station {e(__version__)}; run log <code>{e(str(db))}</code>. The config snapshots that "
             "produced these runs:</p>"]
    for name, snaps in configs.items():
        for snap in snaps:
            text = json.dumps(snap, indent=1, sort_keys=True)
            # Folded: the page is for its figures; the snapshot is there for whoever asks.
            parts.append(f"<details><summary>set <b>{e(name)}</b>: its config snapshot "
                         f"({len(text.splitlines())} lines)</summary><pre>{e(text)}</pre></details>")
    parts.append("</body></html>\n")
    return "\n".join(parts)

