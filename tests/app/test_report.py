"""``station report``: files, tables that match the run log, and the page in a real browser."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from browser import chromium
from helpers import store_set

from station.app.report import COLOURS
from station.cli import main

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
    assert page.count("data:image/png;base64,") == 2 and "Improvement index" in page
    assert "&quot;wheel_separation_mm&quot;: 300.0" in page   # the config snapshot is on the page


def test_a_single_set_has_a_report_too(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    store_set(db, "before", BEFORE)
    assert main(["report", "before", "--db", str(db), "--out", str(tmp_path / "one")]) == 0
    assert not (tmp_path / "one" / "comparison.csv").exists()
    assert "F_lat" in (tmp_path / "one" / "index.html").read_text(encoding="utf-8")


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
