"""The run log: a SQLite file of sessions, videos, runs, rejected motions and config snapshots.

One DDL constant and a schema-version table; a log written by a newer station is refused
rather than half-understood, an older one is migrated in place. Sources (videos, and CSV files
of runs imported from another instrument) are keyed by their content hash, so re-analysing the
same video replaces its runs instead of adding them again. Calibrations and comparisons are
stored with the result JSON they printed.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NotRequired, TypedDict, cast

from station.errors import InputFileError, OutputError

SCHEMA_VERSION = 8

DDL = """
CREATE TABLE schema_version (version INTEGER NOT NULL);
CREATE TABLE configs (
    id INTEGER PRIMARY KEY,
    sha256 TEXT NOT NULL UNIQUE,
    snapshot TEXT NOT NULL               -- JSON of the validated station.toml
);
CREATE TABLE sessions (
    id INTEGER PRIMARY KEY,
    started_utc TEXT NOT NULL,
    station_version TEXT NOT NULL,
    command TEXT NOT NULL,
    config_id INTEGER REFERENCES configs(id)
);
CREATE TABLE videos (
    id INTEGER PRIMARY KEY,
    sha256 TEXT NOT NULL UNIQUE,
    path TEXT NOT NULL,
    set_name TEXT NOT NULL,
    frames INTEGER NOT NULL,
    frames_with_marker INTEGER NOT NULL,
    decode_error TEXT,
    survey_rms_mm REAL,
    source TEXT NOT NULL DEFAULT 'video',   -- video | import
    lens TEXT,                               -- JSON: the camera it was measured with (self-calibration)
    flagged TEXT,                            -- why its runs are left out unless asked for (its uncertainty)
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    config_id INTEGER NOT NULL REFERENCES configs(id),
    analysed_utc TEXT NOT NULL
);
CREATE TABLE runs (
    id INTEGER PRIMARY KEY,
    video_id INTEGER NOT NULL REFERENCES videos(id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,
    kind TEXT NOT NULL,
    t_start_s REAL NOT NULL, t_stop_s REAL NOT NULL,
    start_x_mm REAL NOT NULL, start_y_mm REAL NOT NULL, start_heading_rad REAL NOT NULL,
    stop_x_mm REAL NOT NULL, stop_y_mm REAL NOT NULL, stop_heading_rad REAL NOT NULL,
    x_s_mm REAL NOT NULL, y_s_mm REAL NOT NULL,
    x_e_mm REAL NOT NULL, y_e_mm REAL NOT NULL, radial_mm REAL NOT NULL,
    dtheta_rad REAL NOT NULL, chord_rad REAL, turned_rad REAL,
    sigma_mm REAL NOT NULL,
    theta_left_rad REAL, theta_right_rad REAL,               -- wheel rotations, from an encoder log
    odo_x_s_mm REAL, odo_y_s_mm REAL, odo_dtheta_rad REAL,   -- the robot's own odometry, run frame
    common_sigma_mm REAL,                    -- the part of sigma_mm all the video's runs share
    lateral_sigma_mm REAL,                   -- of y_e (sigma_mm is of x_e)
    path TEXT,                               -- JSON [[x_mm, y_mm], ...]: the axle midpoint on the way
    trajectory TEXT,                         -- JSON: tracked poses and wheel angles, for wheelfit
    direction_deg REAL,                      -- a translation's commanded direction, robot frame
    turn_deg REAL,                           -- a rotation's commanded turn
    heading_sigma_rad REAL,                  -- of dtheta
    waypoints TEXT,                          -- JSON [[x_s_mm, y_s_mm, turned_rad], ...]: stops on the way
    lateral_common_sigma_mm REAL,            -- the part of lateral_sigma_mm all the video's runs share
    UNIQUE (video_id, idx)
);
CREATE TABLE rejected (
    id INTEGER PRIMARY KEY,
    video_id INTEGER NOT NULL REFERENCES videos(id) ON DELETE CASCADE,
    t_start_s REAL NOT NULL, t_stop_s REAL NOT NULL,
    reason TEXT NOT NULL
);
CREATE INDEX runs_by_video ON runs(video_id);
CREATE TABLE pictures (
    video_id INTEGER NOT NULL REFERENCES videos(id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,                -- the run's index in its source
    at TEXT NOT NULL,                    -- start | stop
    t_s REAL NOT NULL,
    jpeg BLOB NOT NULL,                  -- the camera image round the marker, the detection drawn
    PRIMARY KEY (video_id, idx, at)
);
CREATE TABLE calibrations (
    id INTEGER PRIMARY KEY,
    set_name TEXT NOT NULL,
    method TEXT NOT NULL,
    created_utc TEXT NOT NULL,
    result TEXT NOT NULL                 -- JSON, as `station calibrate --json` prints it
);
CREATE TABLE comparisons (
    id INTEGER PRIMARY KEY,
    before_set TEXT NOT NULL,
    after_set TEXT NOT NULL,
    created_utc TEXT NOT NULL,
    result TEXT NOT NULL                 -- JSON, as `station compare --json` prints it
);
CREATE TABLE batches (
    id INTEGER PRIMARY KEY,
    key TEXT NOT NULL,                   -- the videos and configs it re-analyses
    started_utc TEXT NOT NULL,
    finished_utc TEXT
);
CREATE TABLE batch_items (
    batch_id INTEGER NOT NULL REFERENCES batches(id) ON DELETE CASCADE,
    sha256 TEXT NOT NULL,
    done_utc TEXT,
    error TEXT,
    PRIMARY KEY (batch_id, sha256)
);
"""
# Every table the schema makes: a log without one of them was damaged or edited.
TABLES = tuple(line.split()[2] for line in DDL.splitlines() if line.startswith("CREATE TABLE"))

def _statements(script: str) -> list[str]:
    """The SQL statements of a script, one by one (executescript would commit each)."""
    return [s for s in script.split(";") if s.strip()]


# Statements that bring a log of version k - 1 to version k.
MIGRATIONS: dict[int, tuple[str, ...]] = {
    2: (
        "ALTER TABLE videos ADD COLUMN source TEXT NOT NULL DEFAULT 'video'",
        *(f"ALTER TABLE runs ADD COLUMN {c} REAL" for c in
          ("theta_left_rad", "theta_right_rad", "odo_x_s_mm", "odo_y_s_mm", "odo_dtheta_rad")),
        *_statements(DDL[DDL.index("CREATE TABLE calibrations"):]),
    ),
    3: ("ALTER TABLE videos ADD COLUMN lens TEXT",),
    4: tuple(f"ALTER TABLE runs ADD COLUMN {c} REAL" for c in ("common_sigma_mm", "lateral_sigma_mm")),
    5: ("ALTER TABLE runs ADD COLUMN path TEXT", "ALTER TABLE runs ADD COLUMN trajectory TEXT",
        *_statements(DDL[DDL.index("CREATE TABLE pictures"):DDL.index("CREATE TABLE calibrations")])),
    6: (*(f"ALTER TABLE runs ADD COLUMN {c} REAL"
          for c in ("direction_deg", "turn_deg", "heading_sigma_rad")),
        "ALTER TABLE runs ADD COLUMN waypoints TEXT"),
    7: ("ALTER TABLE videos ADD COLUMN flagged TEXT",),
    8: ("ALTER TABLE runs ADD COLUMN lateral_common_sigma_mm REAL",),
}

RUN_COLUMNS = ("idx", "kind", "t_start_s", "t_stop_s", "start_x_mm", "start_y_mm", "start_heading_rad",
               "stop_x_mm", "stop_y_mm", "stop_heading_rad", "x_s_mm", "y_s_mm", "x_e_mm", "y_e_mm",
               "radial_mm", "dtheta_rad", "chord_rad", "turned_rad", "sigma_mm")
OPTIONAL_RUN_COLUMNS = ("theta_left_rad", "theta_right_rad", "odo_x_s_mm", "odo_y_s_mm", "odo_dtheta_rad",
                        "common_sigma_mm", "lateral_sigma_mm", "path", "trajectory", "direction_deg",
                        "turn_deg", "heading_sigma_rad", "waypoints", "lateral_common_sigma_mm")


def _run_columns(*, trajectories: bool) -> str:
    """The runs table's columns for a SELECT over ``runs r``: a run's trajectory (tens of kB of
    JSON) only when asked for, since only the whole-trajectory fit reads it."""
    names = ("id", "video_id", *RUN_COLUMNS, *OPTIONAL_RUN_COLUMNS)
    return ", ".join(f"r.{n}" for n in names if trajectories or n != "trajectory")


class RunRow(TypedDict):
    """One run as the run log stores it: floor and run frames, mm and rad (docs/conventions.md, "Frames")."""

    idx: int
    kind: str
    t_start_s: float
    t_stop_s: float
    start_x_mm: float
    start_y_mm: float
    start_heading_rad: float
    stop_x_mm: float
    stop_y_mm: float
    stop_heading_rad: float
    x_s_mm: float
    y_s_mm: float
    x_e_mm: float
    y_e_mm: float
    radial_mm: float
    dtheta_rad: float
    chord_rad: float | None
    turned_rad: float | None
    sigma_mm: float
    theta_left_rad: NotRequired[float | None]     # from an encoder log, when there is one
    theta_right_rad: NotRequired[float | None]
    odo_x_s_mm: NotRequired[float | None]
    odo_y_s_mm: NotRequired[float | None]
    odo_dtheta_rad: NotRequired[float | None]
    common_sigma_mm: NotRequired[float | None]    # None: a log from before it was kept
    lateral_sigma_mm: NotRequired[float | None]   # of y_e; None: before it was kept (sigma_mm then)
    path: NotRequired[str | None]                 # JSON [[x_mm, y_mm], ...]; None: not kept (imports)
    trajectory: NotRequired[str | None]           # JSON (app.store.run_trajectory); None: no encoder log
    direction_deg: NotRequired[float | None]      # a translation's commanded direction (omni, mecanum)
    turn_deg: NotRequired[float | None]           # a rotation's commanded turn
    heading_sigma_rad: NotRequired[float | None]  # of dtheta; None: before it was kept
    waypoints: NotRequired[str | None]            # JSON of RunResult.waypoints; None: none kept
    lateral_common_sigma_mm: NotRequired[float | None]  # of y_e; None: before it was kept (common then)


class StoredRun(RunRow):
    """A run read back from the log, with the source it came from."""

    id: int
    video_id: int
    video: str                       # the source's path
    set_name: NotRequired[str]
    config_id: NotRequired[int]


class ArchivedVideo(TypedDict):
    """A video the log has analysed: its content hash, path, set and the config it was measured with."""

    sha256: str
    path: str
    set_name: str
    config: dict[str, Any]


def _reason(err: BaseException) -> str:
    """What sqlite or the OS said, with the two a lab meets most spelled out."""
    text = str(err)
    if "readonly" in text or "read-only" in text:
        return f"{text}: the file or its folder is read-only; copy the log somewhere writable"
    if "disk is full" in text or "No space" in text:
        return f"{text}: free some space and run again (nothing stored before was lost)"
    return text


def file_sha256(path: Path, *, chunk: int = 1 << 20) -> str:
    """The file's SHA-256 (hex): the key of a source in the run log and the detection cache."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class VideoRecord:
    """What the run log keeps of a source besides its runs."""

    sha256: str
    path: str
    set_name: str
    frames: int
    frames_with_marker: int
    decode_error: str | None
    survey_rms_mm: float | None
    source: str = "video"
    lens: str | None = None     # JSON of the camera the video was measured with, and how it was refined
    flagged: str | None = None  # why its runs are not to be used unless asked for (measured, kept)


@dataclass(frozen=True)
class Picture:
    """The camera's picture of a run's start or stop (JPEG)."""

    idx: int
    at: str          # start | stop
    t_s: float
    jpeg: bytes = field(repr=False)


# The key a live session stores its runs under until it has its recording (app.live).
PROVISIONAL = "live:"


def record_key(key: str, robot: str | None) -> str:
    """The run log's key of a source's runs: the source's own, or with several robots in the
    arena (``robot`` given) the source's and the robot's name."""
    return key if robot is None else f"{key}#{robot}"


def robot_of_key(key: str) -> str:
    """The robot a run log key names (:func:`record_key`); empty for a robot alone."""
    return key.partition("#")[2]


class RunLog:
    """An open run log. Use as a context manager; every write is one transaction."""

    def __init__(self, path: Path, *, create: bool = True) -> None:
        """``create``: make the log when there is none; a reader (the report, the log's web
        page) says it is gone instead of making an empty one in its place."""
        self.path = path
        new = not path.exists()
        if new and not create:
            raise InputFileError(path, "no run log there any more (moved or deleted?)")
        try:
            if new:
                path.parent.mkdir(parents=True, exist_ok=True)
            # A writer waits for another (a batch beside a live session) rather than failing; a
            # reader opens the file only as it is (mode=rw: a log deleted meanwhile is not remade).
            target: str | Path = path if create else f"{path.resolve().as_uri()}?mode=rw"
            self._db = sqlite3.connect(target, timeout=60.0, uri=not create)
            self._db.execute("PRAGMA foreign_keys = ON")
        except (sqlite3.Error, OSError) as err:
            raise InputFileError(path, f"cannot open the run log ({_reason(err)})") from err
        try:
            self._create_or_check()
        except BaseException:
            self._db.close()
            if new and path.exists() and path.stat().st_size == 0:
                path.unlink(missing_ok=True)   # nothing was made: leave no empty log behind
            raise

    def _create_or_check(self) -> None:
        """Make the schema in one exclusive transaction when the file holds none (a new log, or
        one a failed creation left empty), else check and migrate it. Two processes creating the
        same log: the second waits for the first, then finds its schema."""
        db = self._db
        level = db.isolation_level
        db.isolation_level = None   # explicit transactions: executescript would commit each statement
        try:
            db.execute("BEGIN EXCLUSIVE")
            tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not tables:
                for statement in _statements(DDL):
                    db.execute(statement)
                db.execute("INSERT INTO schema_version VALUES (?)", (SCHEMA_VERSION,))
            db.execute("COMMIT")
        except sqlite3.Error as err:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise InputFileError(self.path, f"cannot create or open the run log ({_reason(err)})") from err
        finally:
            db.isolation_level = level
        if tables:
            self._check_schema()

    def _check_schema(self) -> None:
        try:
            row = self._db.execute("SELECT version FROM schema_version").fetchone()
        except sqlite3.DatabaseError as err:
            raise InputFileError(self.path, f"not a station run log ({err})") from err
        if row is None:
            raise InputFileError(self.path, "run log has no schema version")
        if not isinstance(row[0], int) or row[0] < 1:
            raise InputFileError(self.path, f"schema version {row[0]!r} is not one a station writes (1 to "
                                 f"{SCHEMA_VERSION}): the log was edited or damaged; restore it from a copy")
        if row[0] > SCHEMA_VERSION:
            raise InputFileError(self.path, f"run log written by a newer station (schema {row[0]}; "
                                 f"this station reads up to {SCHEMA_VERSION}): upgrade station")
        if row[0] < SCHEMA_VERSION:
            self._migrate(int(row[0]))
        have = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        missing = sorted(set(TABLES) - have)
        if missing:   # a table dropped by hand, or a log cut short: every query would fail later
            raise InputFileError(self.path, f"run log without its table(s) {', '.join(missing)}: it was "
                                 "edited or damaged; restore it from a copy")

    def _migrate(self, version: int) -> None:
        # One explicit transaction (sqlite3 would autocommit each ALTER): a failed migration
        # leaves the log as it was.
        self._db.execute("BEGIN")
        try:
            for v in range(version + 1, SCHEMA_VERSION + 1):
                for statement in MIGRATIONS[v]:
                    self._db.execute(statement)
            self._db.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION,))
        except sqlite3.Error as err:
            self._db.rollback()
            raise InputFileError(self.path, f"cannot bring the run log from schema {version} to "
                                 f"{SCHEMA_VERSION} ({_reason(err)}); it is left as it was") from err
        except BaseException:
            self._db.rollback()
            raise
        self._db.commit()

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        # A full disk or a read-only file fails the write as a whole (sqlite rolls it back): said
        # with the log's name, and what was stored before is untouched.
        try:
            with self._db:
                yield self._db
        except sqlite3.OperationalError as err:
            raise OutputError(self.path, f"cannot store into the run log ({_reason(err)}); nothing of this "
                                         "write was stored, what was stored before is kept") from err

    def add_config(self, snapshot: Mapping[str, Any]) -> int:
        """Store a config snapshot once (by its content); its id."""
        text = json.dumps(snapshot, sort_keys=True)
        digest = hashlib.sha256(text.encode()).hexdigest()
        with self._tx() as db:
            db.execute("INSERT OR IGNORE INTO configs (sha256, snapshot) VALUES (?, ?)", (digest, text))
            row = db.execute("SELECT id FROM configs WHERE sha256 = ?", (digest,)).fetchone()
        return int(row[0])

    def start_session(self, command: str, config_id: int, version: str) -> int:
        """A new session (one command's run), its id."""
        with self._tx() as db:
            cur = db.execute("INSERT INTO sessions (started_utc, station_version, command, config_id) "
                             "VALUES (?, ?, ?, ?)", (_now(), version, command, config_id))
        return int(cur.lastrowid or 0)

    def store_video(self, video: VideoRecord, runs: Sequence[RunRow],
                    rejected: list[tuple[float, float, str]], *, session_id: int, config_id: int,
                    pictures: Sequence[Picture] = ()) -> int:
        """Insert or replace a video's results (and its runs' pictures), all in one transaction."""
        with self._tx() as db:
            row = db.execute("SELECT id FROM videos WHERE sha256 = ?", (video.sha256,)).fetchone()
            values = (video.path, video.set_name, video.frames, video.frames_with_marker, video.decode_error,
                      video.survey_rms_mm, video.source, video.lens, video.flagged, session_id, config_id,
                      _now())
            if row is None:
                cur = db.execute(
                    "INSERT INTO videos (sha256, path, set_name, frames, frames_with_marker, decode_error, "
                    "survey_rms_mm, source, lens, flagged, session_id, config_id, analysed_utc) "
                    "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)",
                    (video.sha256, *values))
                vid = int(cur.lastrowid or 0)
            else:
                vid = int(row[0])
                db.execute("DELETE FROM runs WHERE video_id = ?", (vid,))
                db.execute("DELETE FROM rejected WHERE video_id = ?", (vid,))
                db.execute("DELETE FROM pictures WHERE video_id = ?", (vid,))
                db.execute("UPDATE videos SET path=?, set_name=?, frames=?, frames_with_marker=?, "
                           "decode_error=?, survey_rms_mm=?, source=?, lens=?, flagged=?, session_id=?, "
                           "config_id=?, analysed_utc=? WHERE id=?", (*values, vid))
            columns = RUN_COLUMNS + OPTIONAL_RUN_COLUMNS
            marks = ", ".join("?" for _ in columns)
            db.executemany(f"INSERT INTO runs (video_id, {', '.join(columns)}) VALUES (?, {marks})",
                           [(vid, *(_cells(r, RUN_COLUMNS, required=True)),
                             *_cells(r, OPTIONAL_RUN_COLUMNS, required=False)) for r in runs])
            db.executemany("INSERT INTO rejected (video_id, t_start_s, t_stop_s, reason) VALUES (?,?,?,?)",
                           [(vid, *rej) for rej in rejected])
            db.executemany("INSERT INTO pictures (video_id, idx, at, t_s, jpeg) VALUES (?,?,?,?,?)",
                           [(vid, p.idx, p.at, p.t_s, p.jpeg) for p in pictures])
        return vid

    def pictures_of(self, sha256: str) -> list[Picture]:
        """The pictures of a source, by its content hash (none when it is not stored)."""
        cur = self._db.execute("SELECT p.idx, p.at, p.t_s, p.jpeg FROM pictures p JOIN videos v ON "
                               "v.id = p.video_id WHERE v.sha256 = ? ORDER BY p.t_s", (sha256,))
        return [Picture(int(i), str(at), float(t), bytes(j)) for i, at, t, j in cur]

    def pictures(self, video_id: int) -> dict[tuple[int, str], Picture]:
        """A source's pictures, by (run index, 'start' or 'stop')."""
        cur = self._db.execute("SELECT idx, at, t_s, jpeg FROM pictures WHERE video_id = ?", (video_id,))
        return {(int(i), str(at)): Picture(int(i), str(at), float(t), bytes(j)) for i, at, t, j in cur}

    def provisional_keys(self, path: str, robot: str) -> list[str]:
        """The keys a live session gave ``path``'s runs before it had the file's hash
        (:data:`PROVISIONAL` and a uuid, :func:`record_key`): ``robot``'s, not another's."""
        rows = self._db.execute("SELECT sha256 FROM videos WHERE sha256 LIKE ? AND path = ?",
                                (f"{PROVISIONAL}%", path))
        return [str(k) for (k,) in rows if robot_of_key(str(k)) == robot]

    def delete_video(self, sha256: str) -> None:
        """Forget a source and its runs (a live session's provisional record, once it has its file)."""
        with self._tx() as db:
            db.execute("DELETE FROM videos WHERE sha256 = ?", (sha256,))

    def runs(self, set_name: str | None = None) -> list[StoredRun]:
        """Every run (of one set, if given), ordered by source and index; without trajectories."""
        sql = (f"SELECT v.path AS video, v.set_name AS set_name, {_run_columns(trajectories=False)} "
               "FROM runs r JOIN videos v ON v.id = r.video_id"
               + (" WHERE v.set_name = ?" if set_name is not None else "") + " ORDER BY v.path, r.idx")
        return cast(list[StoredRun], self._rows(sql, (set_name,) if set_name is not None else ()))

    def set_runs(self, set_name: str, *, trajectories: bool = False, flagged: bool = False,
                 ) -> tuple[list[StoredRun], list[dict[str, Any]]]:
        """The runs of a set (``trajectories``: with each run's; ``flagged``: those of flagged
        sources too), and the distinct config snapshots that produced them."""
        runs = cast(list[StoredRun], self._rows(
            f"SELECT v.path AS video, v.config_id AS config_id, {_run_columns(trajectories=trajectories)} "
            "FROM runs r JOIN videos v ON v.id = r.video_id WHERE v.set_name = ? "
            + ("" if flagged else "AND v.flagged IS NULL ") + "ORDER BY v.path, r.idx", (set_name,)))
        ids = sorted({r["config_id"] for r in runs})
        sql = "SELECT snapshot FROM configs WHERE id = ?"
        configs = [json.loads(self._db.execute(sql, (i,)).fetchone()[0]) for i in ids]
        return runs, configs

    def flagged_sources(self, set_name: str) -> list[tuple[str, str, int]]:
        """The flagged sources of a set: (path, why, how many runs) each."""
        cur = self._db.execute("SELECT v.path, v.flagged, COUNT(r.id) FROM videos v LEFT JOIN runs r ON "
                               "r.video_id = v.id WHERE v.set_name = ? AND v.flagged IS NOT NULL "
                               "GROUP BY v.id ORDER BY v.path", (set_name,))
        return [(str(p), str(why), int(n)) for p, why, n in cur]

    def store_result(self, table: str, keys: Mapping[str, str], result: Mapping[str, Any]) -> int:
        """Keep a calibration or comparison beside the runs it came from."""
        if table not in {"calibrations", "comparisons"}:
            raise ValueError(table)
        cols = [*keys, "created_utc", "result"]
        with self._tx() as db:
            marks = ", ".join("?" for _ in cols)
            cur = db.execute(f"INSERT INTO {table} ({', '.join(cols)}) VALUES ({marks})",
                             (*keys.values(), _now(), json.dumps(result, sort_keys=True)))
        return int(cur.lastrowid or 0)

    def results(self, table: str, **where: str) -> list[dict[str, Any]]:
        """Stored calibrations or comparisons, oldest first, each with its parsed ``result``."""
        if table not in {"calibrations", "comparisons"} or not set(where) <= {"set_name", "before_set",
                                                                             "after_set", "method"}:
            raise ValueError(table)
        sql = f"SELECT * FROM {table}" + ("".join(
            f" {'WHERE' if i == 0 else 'AND'} {k} = ?" for i, k in enumerate(where))) + " ORDER BY id"
        rows = self._rows(sql, tuple(where.values()))
        for r in rows:
            r["result"] = json.loads(r["result"])
        return rows

    def open_batch(self, key: str, items: list[str]) -> tuple[int, set[str]]:
        """The unfinished batch with this key (and the items it has done), or a new one."""
        row = self._db.execute("SELECT id FROM batches WHERE key = ? AND finished_utc IS NULL "
                               "ORDER BY id DESC", (key,)).fetchone()
        if row is not None:
            done = {r[0] for r in self._db.execute(
                "SELECT sha256 FROM batch_items WHERE batch_id = ? AND done_utc IS NOT NULL", (row[0],))}
            return int(row[0]), done
        with self._tx() as db:
            cur = db.execute("INSERT INTO batches (key, started_utc) VALUES (?, ?)", (key, _now()))
            bid = int(cur.lastrowid or 0)
            db.executemany("INSERT OR IGNORE INTO batch_items (batch_id, sha256) VALUES (?, ?)",
                           [(bid, s) for s in items])
        return bid, set()

    def batch_item_done(self, batch_id: int, sha256: str, error: str | None = None) -> None:
        with self._tx() as db:
            db.execute("UPDATE batch_items SET done_utc = ?, error = ? WHERE batch_id = ? AND sha256 = ?",
                       (_now(), error, batch_id, sha256))

    def finish_batch(self, batch_id: int) -> None:
        with self._tx() as db:
            db.execute("UPDATE batches SET finished_utc = ? WHERE id = ?", (_now(), batch_id))

    def videos(self) -> list[ArchivedVideo]:
        """Every analysed video (not imports), with its set and the config it was analysed with."""
        cur = self._db.execute("SELECT v.sha256, v.path, v.set_name, c.snapshot FROM videos v JOIN configs c "
                               "ON c.id = v.config_id WHERE v.source = 'video' ORDER BY v.path")
        return [ArchivedVideo(sha256=s, path=p, set_name=n, config=json.loads(c)) for s, p, n, c in cur]

    def set_of(self, sha256: str) -> str | None:
        """The set a source (by its content hash) is stored in; None when it is not stored."""
        row = self._db.execute("SELECT set_name FROM videos WHERE sha256 = ?", (sha256,)).fetchone()
        return None if row is None else str(row[0])

    def sources_at(self, path: str, source: str) -> list[tuple[str, str]]:
        """(content hash, set) of every stored source of kind ``source`` ('video', 'import') at
        ``path``: what an earlier version of the same file left."""
        cur = self._db.execute("SELECT sha256, set_name FROM videos WHERE path = ? AND source = ? "
                               "ORDER BY id", (path, source))
        return [(str(s), str(n)) for s, n in cur]

    def runs_of(self, sha256: str) -> list[StoredRun]:
        """The runs of one source, by its content hash; without trajectories."""
        return cast(list[StoredRun], self._rows(f"SELECT {_run_columns(trajectories=False)} FROM runs r "
                                                "JOIN videos v ON v.id = r.video_id WHERE v.sha256 = ? "
                                                "ORDER BY r.idx", (sha256,)))

    def lens_of(self, sha256: str) -> dict[str, Any] | None:
        """The camera a source was measured with (its self-calibration), when one was stored."""
        row = self._db.execute("SELECT lens FROM videos WHERE sha256 = ?", (sha256,)).fetchone()
        return None if row is None or row[0] is None else dict(json.loads(row[0]))

    def sessions(self) -> list[dict[str, Any]]:
        """Every session, newest first: when, what ran, the station's version, its sources and runs."""
        return self._rows(
            "SELECT s.id, s.started_utc, s.command, s.station_version, COUNT(DISTINCT v.id) AS sources, "
            "COUNT(r.id) AS runs FROM sessions s LEFT JOIN videos v ON v.session_id = s.id "
            "LEFT JOIN runs r ON r.video_id = v.id GROUP BY s.id ORDER BY s.id DESC")

    def set_summaries(self) -> list[dict[str, Any]]:
        """Every set: its sources, runs, run kinds and when it was last analysed."""
        return self._rows(
            "SELECT v.set_name AS set_name, COUNT(DISTINCT v.id) AS sources, COUNT(r.id) AS runs, "
            "GROUP_CONCAT(DISTINCT r.kind) AS kinds, MAX(v.analysed_utc) AS analysed_utc FROM videos v "
            "LEFT JOIN runs r ON r.video_id = v.id GROUP BY v.set_name ORDER BY v.set_name")

    def _rows(self, sql: str, params: tuple[Any, ...] = ()) -> list[dict[str, Any]]:
        """A query's rows as dicts by column name."""
        try:
            cur = self._db.execute(sql, params)
        except sqlite3.DatabaseError as err:   # a column dropped by hand, a page damaged since it opened
            raise InputFileError(self.path, f"cannot read the run log ({_reason(err)}): it was edited or "
                                 "damaged; restore it from a copy") from err
        names = [d[0] for d in cur.description]
        return [dict(zip(names, row, strict=True)) for row in cur.fetchall()]

    def sets(self) -> list[str]:
        """The set names in the log."""
        return [r["set_name"] for r in self._rows("SELECT DISTINCT set_name FROM videos ORDER BY set_name")]

    def count(self, table: str) -> int:
        """The number of rows of one table (for tests and reports)."""
        if table not in {"runs", "rejected", "videos", "sessions", "configs", "calibrations", "comparisons"}:
            raise ValueError(table)
        return int(self._db.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0])


def _cells(row: Mapping[str, Any], columns: tuple[str, ...], *, required: bool) -> list[Any]:
    return [row[c] if required else row.get(c) for c in columns]


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")
