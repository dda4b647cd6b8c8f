"""Fault injection: bad inputs and failing outputs, as a hostile but realistic lab user meets them.

Each case runs the command line as a lab would and checks: the exit code, one ``ERROR:`` line
that names the file and the problem, no traceback, and nothing already stored lost. The corpus
is made here (configs, logs, folders); none of it is bundled.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import derived
from helpers import remux_with_clock, runs_of_both, write_decode_order_avi

from station.cli import EXIT_BAD_INPUT, main
from station.io.runlog import SCHEMA_VERSION, RunLog
from station.synth.render import RenderedScene

CONFIG = """set = "before"
[robot]
wheel_diameter_left_mm = 100.0
wheel_diameter_right_mm = 100.0
wheel_separation_mm = 300.0
[protocol]
kind = "straight"
length_mm = 1000.0
"""


def _runs_csv(folder: Path, n: int = 4) -> Path:
    """Straight runs measured by another instrument: the cheapest way to fill a run log."""
    rows = ["protocol,start_x_mm,start_y_mm,start_heading_deg,stop_x_mm,stop_y_mm,stop_heading_deg"]
    for i in range(n):
        y = 8.0 + 0.5 * i
        rows.append(f"straight,0,{100 * i},0,{994.0 + i},{100 * i + y},{math.degrees(2 * y / 1000):.5f}")
    (folder / "station.toml").write_text(CONFIG, encoding="utf-8")
    csv = folder / "runs.csv"
    csv.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return csv


def _filled_log(folder: Path) -> Path:
    db = folder / "station.db"
    assert main(["import", str(_runs_csv(folder)), "--db", str(db)]) == 0
    return db


def _stored_runs(db: Path) -> int:
    with sqlite3.connect(db) as con:
        n: int = con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
    con.close()
    return n


def _refused(capsys: pytest.CaptureFixture[str], code: int, *names: str) -> str:
    """The one ERROR line, after checking the exit code and that it names ``names``."""
    out, err = capsys.readouterr()
    assert code == EXIT_BAD_INPUT, (code, out, err)
    assert "Traceback" not in err + out
    errors = [line for line in err.splitlines() if line.startswith("ERROR:")]
    assert len(errors) == 1, err
    for name in names:
        assert name in errors[0], (name, errors[0])
    return errors[0]


# Inputs ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(("make", "said"), [
    (lambda c: c.symlink_to(c.name), "a symbolic link that leads back to itself"),
    (lambda c: c.write_text("a = " + "[" * 3000 + "]" * 3000 + "\n"), "nested too deep"),
])
def test_a_config_that_cannot_be_read_to_its_end_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], make: Callable[[Path], object],
        said: str) -> None:
    # A link to itself (a config moved and linked back in haste), and a file nested thousands deep.
    config = tmp_path / "station.toml"
    make(config)
    video = tmp_path / "session.mp4"
    video.write_bytes(b"")
    code = main(["analyze", str(video), "--config", str(config), "--db", str(tmp_path / "l.db")])
    assert said in _refused(capsys, code, "station.toml")
    assert not (tmp_path / "l.db").exists()

def test_a_config_saved_in_another_encoding_names_the_file_and_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv = _runs_csv(tmp_path)
    (tmp_path / "station.toml").write_bytes(CONFIG.replace('"before"', '"vorher \xe4"').encode("latin-1"))
    line = _refused(capsys, main(["import", str(csv)]), "station.toml", "line 1", "not UTF-8")
    assert "0xe4" in line


def test_a_camera_file_saved_in_another_encoding_is_named(scene: RenderedScene, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    cam = tmp_path / "camera.toml"
    cam.write_bytes(b"# Kamera f\xfcr die Decke\n[intrinsics]\nfx = 900.0\n")
    _refused(capsys, main(["survey", str(scene.video), "--config", str(scene.out_dir / "station.toml"),
                           "--camera", str(cam)]), "camera.toml", "line 1", "not UTF-8")


@pytest.mark.parametrize("version", [0, -1, "one"])
def test_a_run_log_with_an_impossible_schema_version_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], version: object) -> None:
    db = _filled_log(tmp_path)
    capsys.readouterr()
    with sqlite3.connect(db) as con:
        con.execute("UPDATE schema_version SET version = ?", (version,))
    con.close()
    _refused(capsys, main(["calibrate", "before", "--db", str(db)]), "station.db", "schema version")
    assert _stored_runs(db) == 4


@pytest.mark.parametrize(("command", "damage", "said"), [
    ("report", "DROP TABLE runs", "without its table(s) runs"),
    ("report", "DROP TABLE pictures", "without its table(s) pictures"),
    ("calibrate", "ALTER TABLE runs DROP COLUMN x_e_mm", "cannot read the run log"),
    ("report", "ALTER TABLE videos DROP COLUMN set_name", "cannot read the run log"),
])
def test_a_run_log_edited_by_hand_is_named_under_every_command(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str, damage: str, said: str) -> None:
    # A table or a column dropped (a lab "cleaning" its log with a SQLite browser): report and
    # calibrate name the log and what is missing instead of raising sqlite's error.
    db = _filled_log(tmp_path)
    capsys.readouterr()
    with sqlite3.connect(db) as con:
        con.execute(damage)
    con.close()
    args = ["report", "before", "--db", str(db), "--out", str(tmp_path / "report")] if command == "report" \
        else ["calibrate", "before", "--db", str(db)]
    assert said in _refused(capsys, main(args), "station.db")


def test_a_run_log_that_claims_an_old_schema_it_does_not_have_is_left_as_it_was(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = _filled_log(tmp_path)
    capsys.readouterr()
    with sqlite3.connect(db) as con:
        con.execute("UPDATE schema_version SET version = 1")   # its columns are today's
    con.close()
    _refused(capsys, main(["calibrate", "before", "--db", str(db)]), "station.db", "from schema 1",
             "left as it was")
    assert _stored_runs(db) == 4


def test_a_log_a_failed_creation_left_empty_is_made_again(tmp_path: Path) -> None:
    db = tmp_path / "station.db"
    db.write_bytes(b"")
    assert main(["import", str(_runs_csv(tmp_path)), "--db", str(db)]) == 0
    assert _stored_runs(db) == 4


def test_a_file_that_is_not_a_run_log_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "notes.db"
    db.write_text("this is my lab notebook\n" * 100, encoding="utf-8")
    _refused(capsys, main(["calibrate", "before", "--db", str(db)]), "notes.db", "run log")
    assert db.read_text(encoding="utf-8").startswith("this is my lab notebook")


def _create_log(path: str) -> None:   # in a child process
    RunLog(Path(path)).close()


def test_processes_creating_one_run_log_at_once_all_succeed(tmp_path: Path) -> None:
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    for attempt in range(4):
        db = tmp_path / f"log{attempt}.db"
        procs = [ctx.Process(target=_create_log, args=(str(db),)) for _ in range(3)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(60)
        assert [p.exitcode for p in procs] == [0, 0, 0]
        with RunLog(db) as log:
            assert log.set_runs("before")[0] == []
        with sqlite3.connect(db) as con:
            assert con.execute("SELECT version FROM schema_version").fetchall() == [(SCHEMA_VERSION,)]
        con.close()


def test_a_recording_cut_off_before_it_was_closed_is_said_so(scene: RenderedScene, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "cut.mp4"
    data = scene.video.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])   # an MP4's index is written last
    if b"moov" in cut.read_bytes()[:4096]:
        pytest.skip("this MP4 keeps its index at the front (faststart): a cut leaves it whole")
    args = ["analyze", str(cut), "--config", str(scene.out_dir / "station.toml"), "--camera",
            str(scene.out_dir / "truth" / "camera_true.toml")]
    _refused(capsys, main(args), "cut.mp4", "cut off before it was closed", ".mkv")


@pytest.mark.parametrize("kind", ["loop", "dangling"])
def test_a_link_to_nowhere_is_named_as_such(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            kind: str) -> None:
    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    a.symlink_to(b)
    if kind == "loop":
        b.symlink_to(a)
    (tmp_path / "station.toml").write_text(CONFIG, encoding="utf-8")
    _refused(capsys, main(["analyze", str(a)]), "a.mp4", "a link that leads nowhere")


def test_metres_in_the_mm_columns_are_caught(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv = _runs_csv(tmp_path)
    lines = csv.read_text(encoding="utf-8").splitlines()
    rows = [r.split(",") for r in lines[1:]]   # x, y in mm -> m; headings (every third) stay
    metres = [lines[0]] + [",".join([f[0], *(f"{float(v) / 1000:g}" if i % 3 != 2 else v
                                             for i, v in enumerate(f[1:]))]) for f in rows]
    csv.write_text("\n".join(metres) + "\n", encoding="utf-8")
    _refused(capsys, main(["import", str(csv)]), "runs.csv", "in metres")
    assert not (tmp_path / "station.db").exists() or _stored_runs(tmp_path / "station.db") == 0


def test_the_length_an_import_csv_gives_is_the_one_its_set_is_calibrated_with(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    csv = _runs_csv(tmp_path)   # the config says 1000 mm; the instrument's CSV says 750
    lines = csv.read_text(encoding="utf-8").splitlines()
    text = "\n".join([lines[0] + ",length_mm"] + [r + ",750" for r in lines[1:]]) + "\n"
    csv.write_text(text, encoding="utf-8")
    db = tmp_path / "station.db"
    assert main(["import", str(csv), "--db", str(db)]) == 0
    capsys.readouterr()
    assert main(["calibrate", "before", "--db", str(db), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["length_mm"] == 750.0


def test_importing_a_file_into_another_set_is_refused_unless_asked(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = _filled_log(tmp_path)   # set "before"
    capsys.readouterr()
    csv = str(tmp_path / "runs.csv")
    _refused(capsys, main(["import", csv, "--db", str(db), "--set", "after"]), "runs.csv",
             "in set 'before'", "--move")
    with RunLog(db) as log:
        assert len(log.set_runs("before")[0]) == 4 and log.set_runs("after")[0] == []
    assert main(["import", csv, "--db", str(db), "--set", "after", "--move"]) == 0
    assert "was in set 'before'" in capsys.readouterr().out
    with RunLog(db) as log:
        assert len(log.set_runs("after")[0]) == 4 and log.set_runs("before")[0] == []


def test_a_set_compared_with_itself_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = _filled_log(tmp_path)
    capsys.readouterr()
    _refused(capsys, main(["compare", "before", "before", "--db", str(db)]), "'before' compared with itself")


# Outputs --------------------------------------------------------------------------------------

def test_analyze_checks_where_the_csv_goes_before_it_starts(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no" / "such" / "runs.csv"
    video = tmp_path / "v.mp4"
    video.write_bytes(b"\x00" * 64)
    (tmp_path / "station.toml").write_text(CONFIG, encoding="utf-8")
    _refused(capsys, main(["analyze", str(video), "--csv", str(missing)]), "runs.csv", "does not exist")
    assert not (tmp_path / "station.db").exists()   # refused before any work, nothing half made


@pytest.mark.parametrize(("target", "problem"), [
    (lambda d: d, "is a folder"),
    (lambda d: d / "missing" / "applied.toml", "does not exist"),
])
def test_calibrate_toml_target_that_cannot_be_written(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                      target: Callable[[Path], Path], problem: str) -> None:
    db = _filled_log(tmp_path)
    capsys.readouterr()
    _refused(capsys, main(["calibrate", "before", "--db", str(db), "--toml", str(target(tmp_path))]), problem)
    assert _stored_runs(db) == 4


def test_report_into_a_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = _filled_log(tmp_path)
    capsys.readouterr()
    taken = tmp_path / "report"
    taken.write_text("not a folder", encoding="utf-8")
    _refused(capsys, main(["report", "before", "--db", str(db), "--out", str(taken)]), "report")
    assert taken.read_text(encoding="utf-8") == "not a folder"


def _child(setup: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """The command line in a child process, after the Python ``setup`` (the fault it meets)."""
    code = f"import sys\n{setup}\nfrom station.cli import main\nsys.exit(main({args!r}))\n"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=300,
                          check=False, env=env)


def _limited(args: list[str], limit_bytes: int, cwd: Path) -> subprocess.CompletedProcess[str]:
    """The command line with files limited to ``limit_bytes``: a full disk, as far as the process
    can tell (writes fail with EFBIG instead of ENOSPC), on any machine and without root."""
    return _child("import resource, signal\n"
                  "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
                  f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit_bytes}, {limit_bytes}))", args, cwd)


# SIGKILL where it hurts most: inside the run log's transaction, after the old runs were deleted
# and before all the new ones are in; and between a file's temporary and its rename.
_KILL_IN_STORE = """import os, signal
import station.io.runlog as runlog
_cells, _calls = runlog._cells, [0]
def _dying(*a, **k):
    _calls[0] += 1
    if _calls[0] == 4:
        os.kill(os.getpid(), signal.SIGKILL)
    return _cells(*a, **k)
runlog._cells = _dying"""

_KILL_IN_TRACKING = """import os, signal
import station.io.video as video
_luma, _frames = video.luma, [0]
def _dying(frame):
    _frames[0] += 1
    if _frames[0] == 120:   # past the survey's frames, in the middle of the tracking
        os.kill(os.getpid(), signal.SIGKILL)
    return _luma(frame)
video.luma = _dying"""

_KILL_AT_RENAME = """import os, signal, pathlib
pathlib.Path.replace = lambda self, target: os.kill(os.getpid(), signal.SIGKILL)"""


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL is POSIX")
def test_a_process_killed_while_storing_leaves_the_log_as_it_was(tmp_path: Path) -> None:
    db = _filled_log(tmp_path)
    with RunLog(db) as log:
        before = [r["x_e_mm"] for r in log.set_runs("before")[0]]
    killed = _child(_KILL_IN_STORE, ["import", str(tmp_path / "runs.csv"), "--db", str(db)], tmp_path)
    assert killed.returncode == -9, killed.stderr
    with RunLog(db) as log:   # the journal rolls the half-done replacement back
        assert [r["x_e_mm"] for r in log.set_runs("before")[0]] == before
    assert main(["import", str(tmp_path / "runs.csv"), "--db", str(db)]) == 0
    assert _stored_runs(db) == 4


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL is POSIX")
def test_a_process_killed_before_its_rename_leaves_the_old_file_whole(tmp_path: Path) -> None:
    db = _filled_log(tmp_path)
    out = tmp_path / "cal.toml"
    out.write_text("# the calibration written last week\n", encoding="utf-8")
    killed = _child(_KILL_AT_RENAME, ["calibrate", "before", "--db", str(db), "--toml", str(out)], tmp_path)
    assert killed.returncode == -9, killed.stderr
    assert out.read_text(encoding="utf-8") == "# the calibration written last week\n"
    assert main(["calibrate", "before", "--db", str(db), "--toml", str(out)]) == 0
    assert "[applied_calibration]" in out.read_text(encoding="utf-8")


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL is POSIX")
def test_an_analysis_killed_midway_is_simply_run_again(scene: RenderedScene, tmp_path: Path) -> None:
    import json

    db, camera = tmp_path / "station.db", str(scene.out_dir / "truth" / "camera_true.toml")
    assert main(["import", str(_runs_csv(tmp_path)), "--db", str(db)]) == 0   # what was there before
    args = ["analyze", str(scene.video), "--camera", camera, "--db", str(db), "--json", "--csv",
            str(tmp_path / "runs_out.csv")]
    killed = _child(_KILL_IN_TRACKING, args, tmp_path)
    assert killed.returncode == -9, killed.stderr
    assert _stored_runs(db) == 4 and not (tmp_path / "runs_out.csv").exists()
    again = _child("", args, tmp_path)
    assert again.returncode == 0, again.stderr
    assert len(json.loads(again.stdout)["runs"]) == 2 and _stored_runs(db) == 6





def _read_only(folder: Path, args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """The command line with ``folder`` read-only: bind-mounted read-only in a mount namespace
    of its own (as root, for whom permissions do not bite), else by its permission bits."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    command = [sys.executable, "-c", f"import sys\nfrom station.cli import main\nsys.exit(main({args!r}))\n"]
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in [folder, *folder.rglob("*")]}
        for p in modes:
            p.chmod(0o555 if p.is_dir() else 0o444)
        try:
            return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=120, check=False,
                                  env=env)
        finally:
            for p, mode in modes.items():
                p.chmod(mode)
    script = 'mount --bind "$0" "$0" && mount -o remount,ro,bind "$0" "$0" && exec "$@"'
    probe = subprocess.run(["unshare", "-m", "sh", "-c", script, str(folder), "true"], capture_output=True,
                           check=False)
    if probe.returncode != 0:
        pytest.skip("running as root, and this machine gives no mount namespace to make a folder read-only")
    return subprocess.run(["unshare", "-m", "sh", "-c", script, str(folder), *command], cwd=cwd,
                          capture_output=True, text=True, timeout=120, check=False, env=env)


@pytest.fixture
def archived(tmp_path: Path) -> Path:
    """A run log with a before and an after set, in a folder that will be read-only."""
    folder = tmp_path / "archive"
    folder.mkdir()
    db = _filled_log(folder)
    after = folder / "after.csv"
    rows = (folder / "runs.csv").read_text(encoding="utf-8").splitlines()
    after.write_text("\n".join([rows[0]] + [r.replace(",99", ",100") for r in rows[1:]]) + "\n",
                     encoding="utf-8")
    (folder / "after.toml").write_text(CONFIG.replace('"before"', '"after"') + _APPLIED, encoding="utf-8")
    assert main(["import", str(after), "--db", str(db), "--config", str(folder / "after.toml")]) == 0
    return db


_APPLIED = """[applied_calibration]
from_set = "before"
date = "2026-12-01"
c_left = 1.002
c_right = 0.998
"""


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX permissions and mount namespaces")
@pytest.mark.parametrize(("args", "code", "said"), [
    (["import", "{d}/runs.csv", "--db", "{db}", "--set", "other", "--move"], EXIT_BAD_INPUT,
     ("ERROR:", "station.db", "read-only", "what was stored before is kept")),
    (["calibrate", "before", "--db", "{db}"], 0, ("F_lat", "WARNING:", "not recorded in the run log")),
    (["compare", "before", "after", "--db", "{db}"], 0, ("WARNING:", "not recorded in the run log")),
    (["calibrate", "before", "--db", "{db}", "--toml", "{d}/cal.toml"], EXIT_BAD_INPUT,
     ("ERROR:", "cal.toml", "read-only")),
    (["report", "before", "--db", "{db}", "--out", "{d}/report"], EXIT_BAD_INPUT, ("ERROR:", "report")),
], ids=["import", "calibrate", "compare", "calibrate --toml", "report --out"])
def test_an_archive_on_a_read_only_share(archived: Path, tmp_path: Path, args: list[str], code: int,
                                         said: tuple[str, ...]) -> None:
    folder = archived.parent
    stored = _stored_runs(archived)
    done = _read_only(folder, [a.format(d=folder, db=archived) for a in args], tmp_path)
    text = done.stdout + done.stderr
    assert done.returncode == code, text
    assert "Traceback" not in text and all(s in text for s in said), text
    assert done.stderr.count("ERROR:") == (1 if code else 0), text
    assert _stored_runs(archived) == stored


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX permissions and mount namespaces")
def test_analyze_into_a_read_only_log_stops_before_the_work(archived: Path, scene: RenderedScene,
                                                            tmp_path: Path) -> None:
    stored = _stored_runs(archived)
    done = _read_only(archived.parent, ["analyze", str(scene.video), "--camera",
                                        str(scene.out_dir / "truth" / "camera_true.toml"), "--db",
                                        str(archived)], tmp_path)
    assert done.returncode == EXIT_BAD_INPUT, done.stderr
    assert done.stderr.count("ERROR:") == 1 and "station.db" in done.stderr and "read-only" in done.stderr
    assert "Traceback" not in done.stderr and _stored_runs(archived) == stored


@pytest.mark.skipif(sys.platform == "win32", reason="RLIMIT_FSIZE is POSIX")
def test_a_full_disk_while_creating_the_run_log_leaves_no_half_made_log(tmp_path: Path) -> None:
    csv = _runs_csv(tmp_path)
    db = tmp_path / "station.db"
    full = _limited(["import", str(csv), "--db", str(db)], 6000, tmp_path)
    assert full.returncode == EXIT_BAD_INPUT, full.stderr
    assert "Traceback" not in full.stderr and "station.db" in full.stderr and "ERROR:" in full.stderr
    # Space again: the same command works, nothing left behind refuses it.
    assert main(["import", str(csv), "--db", str(db)]) == 0
    assert _stored_runs(db) == 4


@pytest.mark.skipif(sys.platform == "win32", reason="RLIMIT_FSIZE is POSIX")
def test_a_full_disk_while_writing_the_report_leaves_no_truncated_page(tmp_path: Path) -> None:
    db = _filled_log(tmp_path)
    out = tmp_path / "report"
    full = _limited(["report", "before", "--db", str(db), "--out", str(out)], 20000, tmp_path)
    assert full.returncode == EXIT_BAD_INPUT, full.stderr
    assert "Traceback" not in full.stderr and "ERROR:" in full.stderr
    assert not (out / "index.html").exists()
    assert not [p for p in out.iterdir() if ".part" in p.name]   # no temporary left either
    assert _stored_runs(db) == 4


@pytest.mark.skipif(sys.platform == "win32", reason="RLIMIT_FSIZE is POSIX")
def test_a_full_disk_at_the_run_log_stops_before_the_work_and_keeps_what_was_stored(
        scene: RenderedScene, tmp_path: Path) -> None:
    db = tmp_path / "station.db"
    camera = str(scene.out_dir / "truth" / "camera_true.toml")
    args = ["analyze", str(scene.video), "--camera", camera, "--db", str(db)]
    assert main(args) == 0
    stored = _stored_runs(db)
    full = _limited(args, 4096, tmp_path)   # no room for a write's journal
    assert full.returncode == EXIT_BAD_INPUT, full.stderr
    assert "Traceback" not in full.stderr
    assert "station.db: cannot store into the run log" in full.stderr
    assert "what was stored before is kept" in full.stderr
    assert _stored_runs(db) == stored


def test_runs_measured_but_not_stored_are_shown_and_said(scene: RenderedScene, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from station.errors import OutputError

    def full_disk(self: RunLog, *args: object, **kwargs: object) -> int:
        raise OutputError(self.path, "cannot store into the run log (database or disk is full)")

    monkeypatch.setattr(RunLog, "store_video", full_disk)   # the disk fills during the analysis
    db = tmp_path / "station.db"
    code = main(["analyze", str(scene.video), "--camera", str(scene.out_dir / "truth" / "camera_true.toml"),
                 "--db", str(db), "--json"])
    out, err = capsys.readouterr()
    assert code == EXIT_BAD_INPUT and "Traceback" not in err
    assert "ERROR: measured but not stored" in err and "station.db" in err
    assert len(json.loads(out)["runs"]) == 2   # the measurement is not lost with the log


def test_a_copy_of_a_video_in_the_folder_is_measured_once(scene: RenderedScene, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    import json
    import shutil

    folder = tmp_path / "before"
    folder.mkdir()
    shutil.copy(scene.video, folder / "take1.mp4")
    shutil.copy(scene.video, folder / "take1 (copy).mp4")
    shutil.copy(scene.out_dir / "station.toml", folder / "station.toml")
    db = tmp_path / "station.db"
    assert main(["analyze", str(folder), "--camera", str(scene.out_dir / "truth" / "camera_true.toml"),
                 "--db", str(db), "--json"]) == 0
    out, err = capsys.readouterr()
    assert len(json.loads(out)["runs"]) == _stored_runs(db) == 2
    assert "WARNING:" in err and "the same video as" in err and "measured once" in err


# Cheap inputs, one table: (what the user did, what must be named) -------------------------------

HEADER = "protocol,start_x_mm,start_y_mm,start_heading_deg,stop_x_mm,stop_y_mm,stop_heading_deg"


def _import_of(text: str) -> Callable[[Path], list[str]]:
    def build(d: Path) -> list[str]:
        csv = _runs_csv(d)
        csv.write_text(text, encoding="utf-8")
        return ["import", str(csv)]
    return build


def _with_config(text: str) -> Callable[[Path], list[str]]:
    def build(d: Path) -> list[str]:
        csv = _runs_csv(d)
        (d / "station.toml").write_text(text, encoding="utf-8")
        return ["import", str(csv)]
    return build


def _log_is_a_folder(d: Path) -> list[str]:
    (d / "log.db").mkdir()
    return ["import", str(_runs_csv(d)), "--db", str(d / "log.db")]


def _no_videos(d: Path) -> list[str]:
    (d / "videos").mkdir()
    return ["analyze", str(d / "videos")]


def _floorless(d: Path) -> list[str]:
    (d / "station.toml").write_text(CONFIG, encoding="utf-8")   # as a clip from another team comes
    (d / "session.mp4").write_bytes(b"x")
    return ["analyze", str(d / "session.mp4"), "--config", str(d / "station.toml")]


CHEAP: list[tuple[str, Callable[[Path], list[str]], tuple[str, ...]]] = [
    ("an import CSV with a word where a number goes", _import_of(f"{HEADER}\nstraight,0,0,0,one,0,0\n"),
     ("runs.csv", "line 2", "stop_x_mm")),
    ("an import CSV without runs", _import_of(f"{HEADER}\n"), ("runs.csv", "no runs")),
    ("an import CSV with a misspelt column",
     _import_of(f"{HEADER},lenght_mm\nstraight,0,0,0,990,5,0.5,1000\n"), ("runs.csv", "lenght_mm")),
    ("an import CSV whose length is not a length",
     _import_of(f"{HEADER},length_mm\nstraight,0,0,0,990,5,0.5,-1000\n"),
     ("runs.csv", "-1000 mm", "length_mm")),
    ("an import CSV whose length is another protocol's",
     _import_of(f"{HEADER},length_mm\nstraight,0,0,0,990,5,0.5,4000\n"),
     ("runs.csv", "line 2", "travelled 990 mm", "4000 mm")),
    ("an import CSV whose square side is implausibly small",
     _import_of(f"{HEADER},length_mm\nsquare_cw,0,0,0,40,-25,1.5,3\n"),
     ("runs.csv", "line 2", "return error is 47 mm", "side of 3 mm")),
    ("an import CSV with an unknown protocol", _import_of(f"{HEADER}\nzigzag,0,0,0,990,5,0.5\n"),
     ("runs.csv", "line 2", "zigzag")),
    ("an import CSV that is not there",
     lambda d: ["import", str(d / "gone.csv"), "--config", str(_runs_csv(d).parent / "station.toml")],
     ("gone.csv",)),
    ("a config key misspelt", _with_config(CONFIG.replace("length_mm", "lenght_mm")),
     ("station.toml", "lenght_mm")),
    ("a config that is not TOML", _with_config("[robot\nwheel = 1\n"), ("station.toml", "not valid TOML")),
    ("a run log that is a folder", _log_is_a_folder, ("log.db",)),
    ("calibrate a set the log does not hold",
     lambda d: ["calibrate", "nosuchset", "--db", str(_filled_log(d))], ("nosuchset",)),
    ("report a set the log does not hold",
     lambda d: ["report", "nosuchset", "--db", str(_filled_log(d)), "--out", str(d / "r")], ("nosuchset",)),
    ("compare against a set the log does not hold",
     lambda d: ["compare", "before", "nosuchset", "--db", str(_filled_log(d))], ("nosuchset",)),
    ("a folder without videos", _no_videos, ("videos",)),
    ("a config without [floor], for footage without floor markers", _floorless,
     ("station.toml", "missing required table [floor]", "[[floor.points]]", "station survey IMAGE")),
    ("a file that is not a video at all", lambda d: ["analyze", str(_runs_csv(d))],
     ("runs.csv", "not a video file")),
]


@pytest.mark.parametrize(("build", "names"), [c[1:] for c in CHEAP], ids=[c[0] for c in CHEAP])
def test_a_bad_input_gets_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          build: Callable[[Path], list[str]], names: tuple[str, ...]) -> None:
    args = build(tmp_path)
    capsys.readouterr()
    _refused(capsys, main(args), *names)


@pytest.mark.parametrize(("content", "problem"), [(b"", "cannot be opened"),
                                                  (b"meeting notes\n" * 50, "cannot be opened as a video")],
                         ids=["empty", "text"])
def test_a_file_named_mp4_that_is_no_video_is_named(scene: RenderedScene, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str], content: bytes,
                                                    problem: str) -> None:
    video = tmp_path / "take.mp4"
    video.write_bytes(content)
    args = ["analyze", str(video), "--config", str(scene.out_dir / "station.toml"), "--camera",
            str(scene.out_dir / "truth" / "camera_true.toml"), "--db", str(tmp_path / "l.db")]
    _refused(capsys, main(args), "take.mp4", problem)


def test_a_damaged_video_is_read_past_the_damage_and_said_once(scene: RenderedScene, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    import json

    import numpy as np

    data = bytearray(scene.video.read_bytes())
    at = int(len(data) * 0.55)
    data[at: at + 40_000] = np.random.default_rng(1).integers(0, 256, 40_000, dtype=np.uint8).tobytes()
    video = tmp_path / "damaged.mp4"
    video.write_bytes(bytes(data))
    code = main(["analyze", str(video), "--config", str(scene.out_dir / "station.toml"), "--camera",
                 str(scene.out_dir / "truth" / "camera_true.toml"), "--db", str(tmp_path / "l.db"), "--json"])
    out, err = capsys.readouterr()
    assert code == 0 and "Traceback" not in err
    assert err.count("damaged packet(s) skipped") == 1, err
    assert json.loads(out)["frames"] >= 0.95 * scene.frames


def test_in_a_folder_a_videos_problem_names_the_video_first(scene: RenderedScene, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    true_lens = (scene.out_dir / "truth" / "camera_true.toml").read_text(encoding="utf-8")
    wide = true_lens.replace("width_px = 1280", "width_px = 1920")   # a lens for another image size
    for name, lens in (("good", true_lens), ("other", wide)):
        folder = tmp_path / "set" / name
        folder.mkdir(parents=True)
        shutil.copy(scene.video, folder / f"{name}.mp4")
        (folder / "camera.toml").write_text(lens, encoding="utf-8")
        shutil.copy(scene.out_dir / "station.toml", folder / "station.toml")
    video = tmp_path / "set" / "other" / "other.mp4"
    video.write_bytes(video.read_bytes() + b"\0")   # not the same content as good.mp4
    assert main(["analyze", str(tmp_path / "set"), "--db", str(tmp_path / "l.db")]) == 0
    err = capsys.readouterr().err
    (warning,) = [line for line in err.splitlines() if "1920x720" in line]
    assert warning.startswith(f"WARNING: {tmp_path / 'set' / 'other' / 'other.mp4'}: ")


def test_runs_across_frames_the_recording_dropped_are_kept_and_said(
        scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import csv

    from station.io.video import VideoReader, VideoWriter

    with (scene.out_dir / "truth" / "frames.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    gaps = []   # 0.53 s without frames in the middle of every run, as a stalling recorder leaves
    for run in {r["run"] for r in rows if r["phase"] == "run"}:
        t = [float(r["t_s"]) for r in rows if r["phase"] == "run" and r["run"] == run]
        mid = (t[0] + t[-1]) / 2
        gaps.append((mid - 0.265, mid + 0.265))

    def stall(video: Path) -> None:
        with VideoReader(scene.video) as src, VideoWriter(video, src.width_px, src.height_px, 15.0) as out:
            for f in src:
                if not any(a <= f.t_s < b for a, b in gaps):
                    out.write(f.gray, f.t_s)

    whole, runs, err = runs_of_both(scene, derived(scene, "stalled.mp4", stall), tmp_path, capsys)
    assert len(runs) == len(whole) == 2, err
    for a, b in zip(runs, whole, strict=True):
        assert a["x_e_mm"] == pytest.approx(b["x_e_mm"], abs=0.3)
    assert "Traceback" not in err and err.count("without frames") == 1, err


def test_a_nearly_black_video_gives_its_runs(scene: RenderedScene, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:

    import numpy as np

    from station.io.video import VideoReader, VideoWriter

    # An unlit lab: a sixth of the light, the sensor's noise floor on top; white is ~30 levels.
    def darken(video: Path) -> None:
        rng = np.random.default_rng(2)
        with VideoReader(scene.video) as src, VideoWriter(video, src.width_px, src.height_px, 15.0,
                                                          crf=23) as out:
            for f in src:
                dim = f.gray.astype(np.float32) * 0.15 + 3.0 + rng.normal(0.0, 1.0, f.gray.shape)
                out.write(np.clip(dim, 0, 255).astype(np.uint8), f.t_s)

    lit, runs, _ = runs_of_both(scene, derived(scene, "dark.mp4", darken), tmp_path, capsys)
    assert len(runs) == len(lit) == 2
    for a, b in zip(runs, lit, strict=True):   # noisier, and honestly said so
        assert abs(a["x_e_mm"] - b["x_e_mm"]) < 3 * a["sigma_mm"]
        assert abs(a["y_e_mm"] - b["y_e_mm"]) < 3 * a["lateral_sigma_mm"]
        assert a["sigma_mm"] > b["sigma_mm"]


@pytest.mark.parametrize(("typed", "said"), [("96.0", r"4\.[0-3]% larger"), ("104.0", r"3\.[7-9]% smaller")])
def test_a_marker_size_typed_wrong_still_gives_the_runs_and_is_said(
        scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str], typed: str,
        said: str) -> None:
    import json

    text = (scene.out_dir / "station.toml").read_text(encoding="utf-8")
    assert "size_mm = 100.0" in text   # the printed marker's true side
    config = tmp_path / "station.toml"
    config.write_text(text.replace("size_mm = 100.0", f"size_mm = {typed}", 1), encoding="utf-8")
    code = main(["analyze", str(scene.video), "--config", str(config), "--camera",
                 str(scene.out_dir / "truth" / "camera_true.toml"), "--db", str(tmp_path / "l.db"), "--json"])
    out, err = capsys.readouterr()
    assert code == 0 and "Traceback" not in err
    assert len(json.loads(out)["runs"]) == 2
    import re

    assert err.count("WARNING:") == 1 and re.search(f"robot marker looks {said} at rest", err), err
    assert "the printed side again" in err and "station.toml" in err
    assert re.search(r"or size_mm = (99\.9\d|100\.0\d)\)", err), err   # the side that would fit: the true one


@pytest.mark.parametrize("command", ["analyze", "doctor"])
def test_a_marker_height_above_the_camera_is_named_not_a_traceback(
        scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str) -> None:
    """Only the survey knows how high the camera is: a height typed in cm or from the ceiling
    (3000 mm under a camera about 2.4 m up) used to fail deep in the detector."""
    text = (scene.out_dir / "station.toml").read_text(encoding="utf-8")
    config = tmp_path / "station.toml"
    assert "height_mm = 225.0" in text
    config.write_text(text.replace("height_mm = 225.0", "height_mm = 3000.0", 1), encoding="utf-8")
    args = [command, str(scene.video), "--config", str(config), "--camera",
            str(scene.out_dir / "truth" / "camera_true.toml")]
    code = main([*args, "--db", str(tmp_path / "l.db")] if command == "analyze" else args)
    if command == "analyze":
        _refused(capsys, code, str(config), "height_mm = 3000 (marker 0)", "at or above the camera")
    else:
        out, err = capsys.readouterr()
        assert code == EXIT_BAD_INPUT and "Traceback" not in out + err
        assert "PROBLEM analysis" in out and "height_mm = 3000 (marker 0)" in out and "at or above" in out


@pytest.mark.parametrize("start_s", [1.7e9, 1e8])
def test_a_clock_that_starts_far_from_zero_gives_the_same_runs(scene: RenderedScene, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str],
                                                               start_s: float) -> None:
    # Recorders and IP cameras stamp frames from the Unix epoch: the runs must be those of the
    # same packets on a clock from zero, to the last digit, with no run split or lost.
    zero, late = tmp_path / "zero.mkv", tmp_path / "epoch.mkv"
    remux_with_clock(scene.video, zero, 0.0)
    remux_with_clock(scene.video, late, start_s)
    own, runs, err = runs_of_both(scene, zero, tmp_path, capsys)
    _, shifted, err_late = runs_of_both(scene, late, tmp_path / "late", capsys)

    def measured(rows: list[dict[str, object]]) -> list[dict[str, object]]:
        return [{k: v for k, v in r.items() if k != "video"} for r in rows]

    assert len(own) == len(runs) == 2 and measured(shifted) == measured(runs), (runs, shifted)
    assert "Traceback" not in err + err_late
    # Matroska declares such a file's end, not its length: no false "truncated file".
    assert "WARNING" not in err_late, err_late


def test_an_avi_with_decoding_order_timestamps_is_measured(scene: RenderedScene, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:


    from station.io.video import VideoReader

    def as_xvid(video: Path) -> None:
        with VideoReader(scene.video) as src:
            frames = [f.gray.copy() for f in src]
        write_decode_order_avi(video, frames, 15)

    mp4, runs, err = runs_of_both(scene, derived(scene, "xvid.avi", as_xvid), tmp_path, capsys)
    assert len(runs) == len(mp4) == 2
    for a, b in zip(runs, mp4, strict=True):
        assert a["t_start_s"] == pytest.approx(b["t_start_s"], abs=0.07)
        assert a["x_e_mm"] == pytest.approx(b["x_e_mm"], abs=0.3)
    assert err.count("another frame's timestamp") == 1 and "Traceback" not in err, err


def test_footage_without_floor_markers_is_shown_the_way_to_typed_points(
        scene: RenderedScene, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A config with floor points but no markers: analyze says the points hold for one image and
    names the survey that uses them; done that way, the runs are the markers' runs."""
    import cv2
    import numpy as np
    from helpers import config_with_true_lens

    from station.io.config import load_config
    from station.io.video import VideoReader
    from station.synth.render import load_rendered

    marked = config_with_true_lens(scene, tmp_path)
    markers = load_config(marked).floor.markers
    camera = load_rendered(scene.out_dir).camera
    text = marked.read_text(encoding="utf-8")
    start = text.index("markers = [")
    text = text[:start] + text[text.index("]\n", start) + 2:]
    pixels = camera.project(np.array([[m.x_mm, m.y_mm, 0.0] for m in markers]))
    for m, (u, v) in zip(markers, pixels, strict=True):
        text += f"[[floor.points]]\nx_mm = {m.x_mm}\ny_mm = {m.y_mm}\nu_px = {u:.3f}\nv_px = {v:.3f}\n"
    typed = tmp_path / "points.toml"
    typed.write_text(text, encoding="utf-8")
    error = _refused(capsys, main(["analyze", str(scene.video), "--config", str(typed), "--db",
                                   str(tmp_path / "p.db")]), str(scene.video))
    assert f"its {len(markers)} points ([[floor.points]])" in error and "station survey IMAGE" in error
    assert "--survey survey.toml" in error
    with VideoReader(scene.video) as r:
        cv2.imwrite(str(tmp_path / "frame.png"), next(iter(r)).gray)
    assert main(["survey", str(tmp_path / "frame.png"), "--config", str(typed), "--out",
                 str(tmp_path / "survey.toml")]) == 0
    capsys.readouterr()
    runs = []
    surveyed = ["--config", str(typed), "--survey", str(tmp_path / "survey.toml")]
    for args in (["--config", str(marked)], surveyed):
        assert main(["analyze", str(scene.video), *args, "--db", str(tmp_path / "a.db"), "--json"]) == 0
        runs.append(json.loads(capsys.readouterr().out)["runs"])
    assert len(runs[0]) == len(runs[1]) > 0
    for a, b in zip(*runs, strict=True):
        assert b["x_e_mm"] == pytest.approx(a["x_e_mm"], abs=0.3)
        assert b["y_e_mm"] == pytest.approx(a["y_e_mm"], abs=0.3)
