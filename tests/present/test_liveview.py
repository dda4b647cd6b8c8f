"""The live view in a real browser: the overlay on the camera image, runs in the table as they
are reported, several viewers at once, and the token beyond this machine."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from browser import Browser
from helpers import config_with_true_lens, free_port

from station.app.analyze import analyze_plan
from station.app.session import plan_folder
from station.core.observation import Miss, Observation, missing
from station.io.config import load_config
from station.present.liveview import LiveView
from station.present.overlay import ROBOT_BGR
from station.present.web import access_for, serve_live
from station.synth.render import RenderedScene
from station.vision.survey import SurveyResult

ROBOT_RGB = np.array(ROBOT_BGR[::-1], dtype=float)


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}), timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as err:
        return err.code, err.read()


def _state(base: str) -> dict[str, Any] | None:
    try:
        return dict(json.loads(_get(base + "state.json")[1]))
    except (OSError, ValueError):
        return None


def _robot_on_screen(tab: Any) -> tuple[np.ndarray, float] | None:
    """Where the overlay's robot colour is on the camera image, in image pixels, and how many
    screen pixels have it; None before the image has any."""
    rect = tab.evaluate("(() => { const i = document.getElementById('view');"
                        " const r = i.getBoundingClientRect();"
                        " return [r.left, r.top, r.width, r.height, drawn.width]; })()")
    left, top, width, height, natural = rect
    if not natural:
        return None
    shot = tab.screenshot()
    view = shot[round(top):round(top + height), round(left):round(left + width)].astype(float)
    amber = np.linalg.norm(view - ROBOT_RGB, axis=2) < 60
    if amber.sum() < 20:
        return None
    v, u = np.nonzero(amber)
    scale = natural / width
    return np.array([u.mean(), v.mean()]) * scale, float(amber.sum())


def test_the_live_page_shows_the_overlay_and_each_run_within_a_second(scene: RenderedScene,
                                                                     tmp_path: Path) -> None:
    cfg = config_with_true_lens(scene, tmp_path)
    port = free_port()
    base = f"http://127.0.0.1:{port}/"
    with Browser() as browser:
        proc = subprocess.Popen(
            [sys.executable, "-m", "station.cli", "live", "--source", str(scene.video), "--realtime",
             "--config", str(cfg), "--db", str(tmp_path / "live.db"), "--no-record", "--serve", "--port",
             str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
            env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[2])})
        try:
            deadline = time.monotonic() + 90
            while _state(base) is None:
                assert time.monotonic() < deadline and proc.poll() is None, "the live view did not start"
                time.sleep(0.1)
            tab = browser.open(base)
            tab.wait_loaded(base)
            # From the first frame the station tracked (the page shows only the floor before that).
            while (s := _state(base)) is not None and s["robot_px"] is None:
                time.sleep(0.05)
            tracked = time.monotonic()
            found = None
            while found is None and time.monotonic() - tracked < 5.0:
                found = _robot_on_screen(tab)
                s = _state(base)
            delay = time.monotonic() - tracked
            assert found is not None, "no overlay on the page 5 s after the marker was tracked"
            assert s is not None and s["robot_px"] is not None
            # The amber outline is where the station sees the marker (it moves at most a few
            # marker sides between the screenshot and the state read just after).
            assert np.linalg.norm(found[0] - np.array(s["robot_px"])) < 150, (found, s["robot_px"])
            out, _ = proc.communicate(timeout=120)
            assert tab.evaluate("document.documentElement.scrollWidth <= window.innerWidth")   # fits
            rows = tab.evaluate("[...document.querySelectorAll('#runs tbody tr')].map(tr => "
                                "[tr.dataset.key, +tr.dataset.reported, +tr.dataset.seen])")
            # The station has stopped listening: the page keeps its last image, runs and state.
            time.sleep(1.5)
            assert tab.evaluate("document.getElementById('view').naturalWidth") > 0
            assert tab.evaluate("document.querySelectorAll('#runs tbody tr').length") == 2
            assert "session ended" in tab.evaluate("document.getElementById('status').textContent")
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, out
    assert " 0 dropped by a busy analysis" in out   # the page took no frame from the measurement
    assert [key for key, _, _ in rows] == [f"{scene.video}#0", f"{scene.video}#1"]   # numbered as the report
    late = [seen - reported for _, reported, seen in rows]
    print(f"overlay {delay:.2f} s after the first tracked frame; runs on the page {late} ms after reported")
    assert all(0 <= d <= 1000 for d in late), late


def test_three_viewers_do_not_change_the_runs(scene: RenderedScene, tmp_path: Path) -> None:
    cfg_path = config_with_true_lens(scene, tmp_path)
    plan = plan_folder(scene.video, config=cfg_path, camera=None, set_name=None)
    plain = analyze_plan(plan, tmp_path / "plain.db", command="test")
    view = LiveView(load_config(cfg_path), title=scene.video.name)
    server = serve_live(view, access_for("127.0.0.1", 0, None))
    try:
        with Browser() as browser:
            tabs = [browser.open(server.url) for _ in range(3)]
            for tab in tabs:   # every page is up and asking for frames before the analysis
                tab.wait_loaded(server.url)
            served = analyze_plan(plan, tmp_path / "served.db", command="test", view=view)
            deadline = time.monotonic() + 5.0   # the pages' next polls (on a loaded machine)
            while True:
                rows = [tab.evaluate("document.querySelectorAll('#runs tbody tr').length") for tab in tabs]
                if rows == [2, 2, 2] or time.monotonic() > deadline:
                    break
                time.sleep(0.1)
            drawn = [tab.evaluate("drawn") for tab in tabs]
    finally:
        server.stop()
    # Each viewer was shown the camera's frames (how many depends on the machine's load: a page
    # takes what the measurement leaves).
    assert all(d["frames"] >= 1 and d["width"] == scene.camera.intrinsics.width_px for d in drawn), drawn
    assert rows == [2, 2, 2]
    (a,), (b,) = plain.analyses, served.analyses
    assert [(r.x_e_mm, r.y_e_mm, r.dtheta_rad, r.sigma_mm) for r in a.runs] == \
        [(r.x_e_mm, r.y_e_mm, r.dtheta_rad, r.sigma_mm) for r in b.runs]
    assert [o.x_mm for o in a.observations] == pytest.approx([o.x_mm for o in b.observations], nan_ok=True,
                                                             abs=0.0)


def test_beyond_this_machine_every_request_needs_the_token(scene: RenderedScene, tmp_path: Path) -> None:
    view = LiveView(load_config(config_with_true_lens(scene, tmp_path)), title="camera 0")
    access = access_for("0.0.0.0", 0, None)
    assert access.token is not None and len(access.token) >= 20
    server = serve_live(view, access)
    try:
        base = f"http://127.0.0.1:{server.port}/"
        for path in ("", "state.json", "frame.jpg", "stream.mjpg", "live.js", "style.css"):
            status, body = _get(base + path)
            assert status == 403 and b"token" in body, path
            assert _get(base + path + "?token=wrong")[0] == 403
        assert _get(base + f"state.json?token={access.token}")[0] == 200
        assert _get(base + "state.json", {"Authorization": f"Bearer {access.token}"})[0] == 200
        status, page = _get(base + f"?token={access.token}")
        assert status == 200 and b"open to the network" in page
        with Browser() as browser:
            tab = browser.open(base)
            tab.wait_loaded(base)
            assert "403" in tab.evaluate("document.body.innerText")
            tab = browser.open(server.url)
            tab.wait_loaded(server.url)
            time.sleep(0.5)   # its first poll
            assert "open to the network" in tab.evaluate("document.body.innerText")
            assert tab.evaluate("document.getElementById('status').textContent").startswith("surveying")
    finally:
        server.stop()
    assert "open to the network" not in _get_page_on_loopback(view)


def _get_page_on_loopback(view: LiveView) -> str:
    server = serve_live(view, access_for("127.0.0.1", 0, None))
    try:
        status, page = _get(server.url)
        assert status == 200
        return page.decode()
    finally:
        server.stop()


def _seen(t_s: float, x_mm: float, *, ratio: float = 1.0) -> Observation:
    return Observation(int(t_s * 30), t_s, x_mm, 0.0, 0.0, x_mm, 0.0, ratio, 0.0)


def test_the_view_tells_rest_motion_carry_and_loss_and_keeps_the_last_path(scene: RenderedScene,
                                                                           tmp_path: Path) -> None:
    cfg = load_config(config_with_true_lens(scene, tmp_path))
    view = LiveView(cfg, title="t")
    view.show(0.0, np.zeros((8, 8), np.uint8), None)
    assert view.state_json()["state"] == "surveying the floor"
    view.set_survey(SurveyResult(scene.camera, (), (), 0.3, 0.2, 30), None)
    frames = [(i / 30, 0.0) for i in range(60)]                              # 2 s at rest
    frames += [(2 + i / 30, 400.0 * i / 60) for i in range(1, 61)]           # 400 mm in 2 s
    frames += [(4 + i / 30, 400.0) for i in range(1, 61)]                    # at rest again
    states = []
    for t, x in frames:
        view.show(t, np.zeros((8, 8), np.uint8), _seen(t, x))
        states.append(view.state_json()["state"])
    assert states[59] == "at rest" and states[90] == "moving" and states[-1] == "at rest"
    path = list(view._path)
    assert len(path) > 40 and path[-1][0] == pytest.approx(400.0, abs=20)
    view.show(6.1, np.zeros((8, 8), np.uint8), missing(183, 6.1, Miss.NOT_FOUND))
    assert view.state_json()["state"] == "marker lost"
    assert list(view._path) == path   # the run's path stays up through a hand over the marker
    # Lifted 5 % closer to the camera: well above [analysis] lift_mm.
    view.show(6.2, np.zeros((8, 8), np.uint8), _seen(6.2, 400.0, ratio=1.05))
    assert view.state_json()["state"] == "carried"
