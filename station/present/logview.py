"""``station serve``: the run log in a browser. Sessions, sets, runs, calibrations and
comparisons, newest first, with each set's and each comparison's report one click away (made
when asked for, from the log as it is then, exactly as ``station report`` makes it).

Pages are read-only: nothing here writes to the run log, so a batch or a live session can go on
writing to it while it is served.
"""

from __future__ import annotations

import html
import math
import mimetypes
import tempfile
import threading
from pathlib import Path
from typing import Any
from urllib.parse import quote

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, PlainTextResponse, Response
from starlette.routing import Route

from station.errors import InputFileError, StationError
from station.io.runlog import RunLog
from station.present.report import shown_path, write_report
from station.present.web import ASSETS, Access, WebServer, guarded, open_banner, query

NO_AFTER = "-"   # the report of one set, with no after set


def _e(value: Any) -> str:
    return html.escape("" if value is None else str(value))


def _table(head: list[str], rows: list[list[str]], left: int = 0, path: int | None = None) -> str:
    """An HTML table; the first ``left`` columns (names, paths) left-aligned, column ``path``
    (a file's path, a command) broken anywhere rather than widening the page."""
    cls = [(' class="l path"' if i == path else ' class="l"') if i < left else "" for i in range(len(head))]
    th = "".join(f"<th{c}>{h}</th>" for c, h in zip(cls, head, strict=True))
    body = "".join("<tr>" + "".join(f"<td{c}>{v}</td>" for c, v in zip(cls, row, strict=True)) + "</tr>"
                   for row in rows)
    return f'<table class="t"><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>'


def _page(title: str, access: Access, body: str) -> str:
    q = query(access)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
            f'<link rel="stylesheet" href="/style.css{q}"></head><body>'
            f'<p><a href="/{q}">run log</a></p><h1>{_e(title)}</h1>{open_banner(access)}{body}'
            "</body></html>\n")


def _link(path: str, access: Access, text: str) -> str:
    return f'<a href="{path}{query(access)}">{_e(text)}</a>'


def _report_path(before: str, after: str | None) -> str:
    return f"/report/{quote(before, safe='')}/{quote(after or NO_AFTER, safe='')}/"


def _number(v: Any, digits: int) -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def index_page(db: Path, access: Access) -> str:
    with RunLog(db, create=False) as log:
        sessions, sets = log.sessions(), log.set_summaries()
        calibrations, comparisons = log.results("calibrations"), log.results("comparisons")
    set_rows = [[_link(f"/set/{quote(s['set_name'], safe='')}", access, s["set_name"]), _e(s["kinds"]),
                 str(s["sources"]), str(s["runs"]), _e(s["analysed_utc"]),
                 _link(_report_path(s["set_name"], None), access, "report")] for s in sets]
    cal_rows = []
    for c in reversed(calibrations):
        r = c["result"]
        if "f_lat" in r:
            what = f"F_lat {r['f_lat']['value']:.5f}, F_lon {r['f_lon']['value']:.5f}"
        elif "umbmark" in r:
            what = f"E_d {r['umbmark']['e_d']:.6f}, E_b {r['umbmark']['e_b']:.6f}"
        else:
            what = ""
        name = c["set_name"]   # sets calibrated together ("a+b") have no report of their own
        report = "" if "+" in name else _link(_report_path(name, None), access, "report")
        cal_rows.append([_e(name), _e(c["method"]), _e(what), str(r.get("n", "")), _e(c["created_utc"]),
                         report])
    cmp_rows = [[_e(c["before_set"]), _e(c["after_set"]), _number(c["result"].get("improvement_pct"), 1),
                 _e(c["result"].get("verdict")), _e(c["created_utc"]),
                 _link(_report_path(c["before_set"], c["after_set"]), access, "report")]
                for c in reversed(comparisons)]
    ses_rows = [[str(s["id"]), _e(s["started_utc"]), _e(s["command"]), _e(s["station_version"]),
                 str(s["sources"]), str(s["runs"])] for s in sessions]
    comparisons_html = _table(["before", "after", "improvement (%)", "verdict", "when", ""], cmp_rows, 2) \
        if cmp_rows else "<p>none yet (station compare)</p>"
    calibrations_html = _table(["set", "method", "result", "runs", "when", ""], cal_rows, 3) \
        if cal_rows else "<p>none yet (station calibrate)</p>"
    body = (f"<p>{_e(db)}: {len(sessions)} sessions, {len(sets)} sets, "
            f"{sum(s['runs'] for s in sets)} runs.</p>"
            "<h2>Sets</h2>" + _table(["set", "kinds", "sources", "runs", "last analysed", ""], set_rows, 2)
            + "<h2>Comparisons</h2>" + comparisons_html + "<h2>Calibrations</h2>" + calibrations_html
            + "<h2>Sessions</h2>" + _table(["#", "started (UTC)", "command", "station", "sources", "runs"],
                                           ses_rows, 3, path=2))
    return _page("station run log", access, body)


def set_page(db: Path, name: str, access: Access) -> str | None:
    with RunLog(db, create=False) as log:
        if name not in log.sets():
            return None
        runs = log.runs(name)
    rows = [[_e(shown_path(r["video"], db)), str(r["idx"]), _e(r["kind"]),
             f"{r['t_start_s']:.1f}-{r['t_stop_s']:.1f}", _number(r["x_e_mm"], 2), _number(r["y_e_mm"], 2),
             _number(r["radial_mm"], 2), _number(math.degrees(r["dtheta_rad"]), 3), _number(r["sigma_mm"], 2)]
            for r in runs]
    body = (f"<p>{len(runs)} runs; {_link(_report_path(name, None), access, 'its report')}</p>"
            + _table(["source", "run", "kind", "t (s)", "x_e (mm)", "y_e (mm)", "radial (mm)",
                      "&Delta;&theta; (&deg;)", "&sigma; (mm)"], rows, 1, path=0))
    return _page(f"set {name}", access, body)


class Reports:
    """Reports made on demand into a folder of the server's own, remade when the log changed."""

    def __init__(self, db: Path) -> None:
        self.db = db
        self._dir = tempfile.TemporaryDirectory(prefix="station-reports-")
        self._made: dict[tuple[str, str | None], tuple[float, Path]] = {}
        self._lock = threading.Lock()

    def folder(self, before: str, after: str | None) -> Path:
        """The report's folder; raises :class:`StationError` when the sets cannot be reported."""
        try:
            stamp = self.db.stat().st_mtime
        except OSError as err:
            raise InputFileError(self.db, "no run log there any more (moved or deleted?)") from err
        with self._lock:
            made = self._made.get((before, after))
            if made is not None and made[0] == stamp:
                return made[1]
            out = Path(self._dir.name) / f"{len(self._made)}-{abs(hash((before, after, stamp)))}"
            write_report(self.db, before, after, out)
            self._made[(before, after)] = (stamp, out)
            return out

    def close(self) -> None:
        self._dir.cleanup()


def _unreadable(err: StationError, access: Access) -> Response:
    """A log that cannot be read (damaged, deleted while served): said on the page, not a 500."""
    page = _page("run log unreadable", access, f'<p class="warn">{_e(err)}</p>')
    return HTMLResponse(page, status_code=503)


def log_app(db: Path, access: Access, reports: Reports) -> Starlette:
    async def index(request: Request) -> Response:
        try:
            return HTMLResponse(index_page(db, access))
        except StationError as err:
            return _unreadable(err, access)

    async def one_set(request: Request) -> Response:
        try:
            page = set_page(db, request.path_params["name"], access)
        except StationError as err:
            return _unreadable(err, access)
        if page is None:
            return PlainTextResponse(f"no set {request.path_params['name']!r} in {db}", status_code=404)
        return HTMLResponse(page)

    async def report(request: Request) -> Response:
        p = request.path_params
        after = None if p["after"] == NO_AFTER else p["after"]
        name = p.get("file") or "index.html"
        try:
            folder = reports.folder(p["before"], after)
        except StationError as err:
            return HTMLResponse(_page("no report", access, f'<p class="warn">{_e(err)}</p>'), status_code=409)
        file = folder / name
        if "/" in name or not file.is_file():
            return PlainTextResponse(f"no {name} in this report", status_code=404)
        media = mimetypes.guess_type(name)[0] or "application/octet-stream"
        return Response(file.read_bytes(), media_type=media)

    return Starlette(routes=[
        Route("/", index), Route("/set/{name}", one_set), Route("/report/{before}/{after}/", report),
        Route("/report/{before}/{after}/{file}", report), *ASSETS])


def serve_log(db: Path, access: Access) -> LogServer:
    """The run log ``db`` in a browser, listening (started) on ``access``."""
    reports = Reports(db)
    return LogServer(WebServer(guarded(log_app(db, access, reports), access), access).start(), reports)


class LogServer:
    """A started run-log server and its reports' folder, stopped together."""

    def __init__(self, server: WebServer, reports: Reports) -> None:
        self.server, self.reports = server, reports

    @property
    def url(self) -> str:
        return self.server.url

    def stop(self) -> None:
        self.server.stop()
        self.reports.close()
