"""``station serve``: the run log in a browser, each report one click away, and the token."""

from __future__ import annotations

import urllib.error
import urllib.request
from pathlib import Path

import pytest
from browser import Browser
from helpers import store_set

from station.app.calibrate import calibrate_set
from station.app.comparison import compare_sets
from station.cli import main
from station.present.logview import serve_log
from station.present.web import access_for

BEFORE = [(9.0, 44.0), (10.5, 46.0), (10.0, 43.5), (9.5, 45.5), (11.0, 44.8)]
AFTER = [(1.0, -2.0), (-0.5, 1.5), (0.8, 2.2), (-1.2, -0.4), (0.3, 0.9)]


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("logview") / "station.db"
    store_set(path, "before", BEFORE)
    store_set(path, "after", AFTER, applied={"from_set": "before", "date": "2026-12-14", "c_left": 0.9947,
                                             "c_right": 1.0057, "f_lat": 1.011, "f_lon": 1.0003})
    calibrate_set(path, "before")
    compare_sets(path, "before", "after")
    return path


def _get(url: str) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(url, timeout=60) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as err:
        return err.code, err.read().decode()


def test_the_run_log_in_a_browser_with_each_report_one_click_away(db: Path) -> None:
    server = serve_log(db, access_for("127.0.0.1", 0, None))
    try:
        status, page = _get(server.url)
        assert status == 200
        for text in ("before", "after", "F_lat 1.0", "improvement", "report"):
            assert text in page
        with Browser(width=1100, height=900) as browser:
            tab = browser.open(server.url)
            tab.wait_loaded(server.url)
            # The comparison's report: one click from the index.
            tab.evaluate("[...document.querySelectorAll('a')]"
                         ".find(a => a.href.includes('/report/before/after/')).click()")
            tab.wait_loaded("/report/before/after/")
            assert tab.evaluate("document.title") == "Odometry calibration: set before against after"
            assert tab.evaluate("document.querySelectorAll('figure img').length") == 3
            # Its CSV, linked from the report page, is served beside it.
            csv_url = tab.evaluate("document.querySelector('a[href=\"runs.csv\"]').href")
            assert _get(csv_url)[1].startswith("tag,")
            tab.evaluate("history.back()")
            tab.wait_loaded(server.url)
            tab.evaluate("[...document.querySelectorAll('a')].find(a => a.textContent === 'before').click()")
            tab.wait_loaded("/set/before")
            assert tab.evaluate("document.querySelectorAll('tbody tr').length") == len(BEFORE)
        assert _get(server.url + "set/nope")[0] == 404
        status, page = _get(server.url + "report/nope/-/")
        assert status == 409 and "has no runs" in page
    finally:
        server.stop()


def test_on_loopback_a_page_answers_to_this_machines_names_only(db: Path) -> None:
    # DNS rebinding: another site's name made to resolve to 127.0.0.1 reaches a loopback server,
    # and the browser sends that name as the Host. Only this machine's own names may pass.
    server = serve_log(db, access_for("127.0.0.1", 0, None))
    try:
        port = server.server.port
        for host, code in ((f"127.0.0.1:{port}", 200), (f"localhost:{port}", 200),
                           (f"attacker.example:{port}", 403), ("192.168.1.20", 403)):
            request = urllib.request.Request(f"http://127.0.0.1:{port}/", headers={"Host": host})
            try:
                with urllib.request.urlopen(request, timeout=30) as r:
                    status = r.status
            except urllib.error.HTTPError as err:
                status = err.code
            assert status == code, host
    finally:
        server.stop()


def test_beyond_this_machine_the_run_log_needs_the_token(db: Path) -> None:
    access = access_for("0.0.0.0", 0, "lab-secret-token-1234")
    server = serve_log(db, access)
    try:
        port = server.server.port
        assert _get(f"http://127.0.0.1:{port}/")[0] == 403
        assert _get(f"http://127.0.0.1:{port}/report/before/-/")[0] == 403
        status, page = _get(f"http://127.0.0.1:{port}/?token=lab-secret-token-1234")
        assert status == 200 and "open to the network" in page
        # Its links carry the token, so a click works; and the page sets it as a cookie, so the
        # report's relative links (its CSV files) work too.
        assert "/report/before/after/?token=lab-secret-token-1234" in page
        with Browser() as browser:
            tab = browser.open(f"http://127.0.0.1:{port}/report/before/after/?token=lab-secret-token-1234")
            tab.wait_loaded("/report/before/after/")
            csv = tab.evaluate("fetch('runs.csv').then(r => r.status + ' ' + r.url)")
            assert csv.startswith("200 ") and "token" not in csv
    finally:
        server.stop()


def test_serve_names_a_missing_run_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--db", str(tmp_path / "none.db")]) == 2
    assert "none.db: no such run log" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["deleted", "garbage", "table dropped"])
def test_a_log_damaged_or_deleted_while_served_is_said_on_the_page(db: Path, tmp_path: Path,
                                                                   damage: str) -> None:
    """Not a 500 with a traceback, and a deleted log is not made again, empty, in its place."""
    import shutil
    import sqlite3

    copy = tmp_path / "station.db"
    shutil.copy(db, copy)
    server = serve_log(copy, access_for("127.0.0.1", 0, None))
    try:
        assert _get(server.url)[0] == 200
        if damage == "deleted":
            copy.unlink()
        elif damage == "garbage":
            copy.write_bytes(b"not a database " * 1000)
        else:
            with sqlite3.connect(copy) as con:
                con.execute("DROP TABLE comparisons")
            con.close()
        for path in ("", "set/before", "report/before/after/"):
            status, page = _get(server.url.split("?")[0].rstrip("/") + "/" + path)
            assert status in (409, 503), (path, status)
            assert "Traceback" not in page and str(copy) in page, page
        assert copy.exists() == (damage != "deleted")   # not recreated
    finally:
        server.stop()
