"""``station report``: files, tables that match the run log, and the page in a real browser."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from browser import Browser, chromium
from helpers import config_with_true_lens, store_set

from station.cli import main
from station.io.runlog import RunLog
from station.present.report import COLOURS
from station.synth.render import RenderedScene

BEFORE = [(9.0, 44.0), (10.5, 46.0), (10.0, 43.5), (9.5, 45.5), (11.0, 44.8)]
AFTER = [(1.0, -2.0), (-0.5, 1.5), (0.8, 2.2), (-1.2, -0.4), (0.3, 0.9)]


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("report")
    db = root / "log.db"
    store_set(db, "before", BEFORE)
    store_set(db, "after", AFTER, applied={"from_set": "before", "date": "2026-12-14", "c_left": 0.9947,
                                           "c_right": 1.0057, "f_lat": 1.011, "f_lon": 1.0003})
    assert main(["report", "before", "after", "--db", str(db), "--out", str(root / "out")]) == 0
    return root / "out"


def test_the_report_writes_its_figures_and_tables(report: Path) -> None:
    for name in ("index.html", "stop_points.png", "radial_errors.png", "runs.csv", "factors.csv",
                 "comparison.csv", "report.json"):
        assert (report / name).stat().st_size > 0, name
    runs = pd.read_csv(report / "runs.csv")
    assert list(runs["tag"]) == ["BF"] * 5 + ["AF"] * 5
    assert np.allclose(runs["radial_mm"], np.round(np.hypot(*np.array(BEFORE + AFTER).T), 2))
    factors = pd.read_csv(report / "factors.csv").set_index("factor")
    assert {"F_lat", "F_lon", "c_L", "c_R"} <= set(factors.index)
    f_lat = factors.loc["F_lat"]
    assert f_lat["ci95_low"] <= f_lat["value"] <= f_lat["ci95_high"]
    page = (report / "index.html").read_text(encoding="utf-8")
    assert page.count("data:image/png;base64,") == 3 and "Improvement index" in page
    assert (report / "floor_map.png").stat().st_size > 0
    assert "&quot;wheel_separation_mm&quot;: 300.0" in page   # the config snapshot is on the page,
    assert page.count("<details><summary>set <b>") == 2          # folded, one a set


def test_no_label_of_the_radial_figure_lies_over_a_bar(report: Path) -> None:
    """Each set's mean was written at the last run's bar, over it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    from station.app.calibrate import calibrate_set
    from station.app.comparison import compare_sets
    from station.present.report import radial_figure

    db = report.parent / "log.db"
    cal = calibrate_set(db, "before", store=False, wheels=False, partial=True)
    cmp = compare_sets(db, "before", "after", store=False)
    fig = radial_figure([("BF", cal.set_runs), ("AF", cmp.after)])
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    bars = [b.get_window_extent(renderer) for b in fig.axes[0].patches]
    assert len(bars) == len(BEFORE) + len(AFTER)
    texts = [t for t in fig.findobj(Text) if t.get_text() and t.get_visible()]
    assert any("mean" in t.get_text() for t in texts)   # the means are still said
    for t in texts:
        box = t.get_window_extent(renderer)
        assert not any(box.overlaps(b) for b in bars), t.get_text()


def test_a_single_set_has_a_report_too(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE)
    assert main(["report", "before", "--db", str(db), "--out", str(tmp_path / "one")]) == 0
    assert not (tmp_path / "one" / "comparison.csv").exists()
    assert "F_lat" in (tmp_path / "one" / "index.html").read_text(encoding="utf-8")


def test_a_set_of_one_run_has_a_report_of_its_run_and_says_why_no_factors(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE[:1])
    out = tmp_path / "one"
    assert main(["report", "before", "--db", str(db), "--out", str(out)]) == 0
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "<b>1 run</b> of set before, no factors" in page
    assert "no factors: a calibration needs at least 2 runs; this set has 1" in page
    assert "F_lat" not in page and "after (AF)" not in page   # one set: no after set named
    assert len(pd.read_csv(out / "runs.csv")) == 1
    assert json.loads((out / "report.json").read_text())["calibration"]["n"] == 1
    # calibrate itself still refuses: there are no factors to give the robot.
    assert main(["calibrate", "before", "--db", str(db)]) != 0
    with RunLog(db) as log:
        assert not log.results("calibrations")   # nothing stored for it


def _hex(colour: str) -> np.ndarray:
    return np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)], dtype=float)


def test_the_page_renders_in_headless_chromium(report: Path, tmp_path: Path) -> None:
    browser = chromium()
    shot = tmp_path / "page.png"
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    f"--screenshot={shot}", "--window-size=1000,1800", (report / "index.html").as_uri()],
                   check=True, capture_output=True, timeout=120)
    import cv2

    image = cv2.imread(str(shot))[:, :, ::-1].astype(float)
    # The embedded figures were decoded and drawn: both sets' colours are on the screen.
    for colour in COLOURS.values():
        close = np.linalg.norm(image - _hex(colour), axis=2) < 40
        assert close.sum() > 200, colour


def test_a_measured_set_shows_its_paths_and_pictures_in_a_table_that_fits(scene: RenderedScene,
                                                                          tmp_path: Path) -> None:
    # A lab's folders: deep and long-named, the run log beside the videos.
    session = tmp_path / ("robotics-lab-odometry-calibration-campaign-" * 3) / "session-2026-12-15"
    session.mkdir(parents=True)
    video = session / "session.mp4"
    shutil.copy(scene.video, video)
    cfg = config_with_true_lens(scene, session)
    db = session / "station.db"
    assert main(["analyze", str(video), "--config", str(cfg), "--db", str(db), "--set", "before"]) == 0
    out = tmp_path / "report"
    assert main(["report", "before", "--db", str(db), "--out", str(out)]) == 0
    assert list(pd.read_csv(out / "runs.csv")["video"]) == ["session.mp4"] * 2   # relative to the log
    with RunLog(db) as log:
        runs = log.runs("before")
        pictures = log.pictures(runs[0]["video_id"])
    assert sorted(pictures) == [(0, "start"), (0, "stop"), (1, "start"), (1, "stop")]
    truth = json.loads((scene.out_dir / "truth" / "truth.json").read_text(encoding="utf-8"))["runs"]
    for r, true_run in zip(runs, truth, strict=True):
        path = np.array(json.loads(r["path"]))
        # Every frame's pose at least 2 mm from the last kept one: the whole way of a 400 mm run.
        assert len(path) > 20
        assert np.sum(np.hypot(*np.diff(path, axis=0).T)) == pytest.approx(
            np.hypot(r["stop_x_mm"] - r["start_x_mm"], r["stop_y_mm"] - r["start_y_mm"]), rel=0.02)
        # The path runs from the start rest to the stop rest.
        assert np.hypot(*(path[0] - (r["start_x_mm"], r["start_y_mm"]))) < 10
        assert np.hypot(*(path[-1] - (r["stop_x_mm"], r["stop_y_mm"]))) < 10
        # The pictures show the robot at its rests: before it set off, after it stopped.
        assert pictures[(r["idx"], "start")].t_s <= true_run["t_start_s"]
        assert pictures[(r["idx"], "stop")].t_s >= true_run["t_stop_s"]
    page = (out / "index.html").read_text(encoding="utf-8")
    assert page.count("data:image/jpeg;base64,") == 4
    with Browser(width=1000, height=900) as browser:
        tab = browser.open((out / "index.html").as_uri())
        tab.wait_loaded("index.html")
        assert tab.evaluate("document.documentElement.scrollWidth <= window.innerWidth")
        assert tab.evaluate("[...document.querySelectorAll('.pic img')].every(i => i.naturalWidth > 0)")
        assert tab.evaluate("document.querySelectorAll('.pic img').length") == 4
