-- A run log as station 0.1 (schema 1) wrote it: tests/test_runlog.py migrates it.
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
    UNIQUE (video_id, idx)
);
CREATE TABLE rejected (
    id INTEGER PRIMARY KEY,
    video_id INTEGER NOT NULL REFERENCES videos(id) ON DELETE CASCADE,
    t_start_s REAL NOT NULL, t_stop_s REAL NOT NULL,
    reason TEXT NOT NULL
);
CREATE INDEX runs_by_video ON runs(video_id);
INSERT INTO schema_version VALUES (1);
INSERT INTO configs VALUES (1, 'abc', '{"robot": {"wheel_diameter_left_mm": 100.0, "wheel_diameter_right_mm": 100.0, "wheel_separation_mm": 300.0}, "protocol": {"kind": "straight", "length_mm": 1500.0}}');
INSERT INTO sessions VALUES (1, '2026-12-01T10:00:00+00:00', '0.1.0', 'analyze', 1);
INSERT INTO videos VALUES (1, 'f00d', 'before/run.mp4', 'before', 300, 290, NULL, 0.4, 1, 1, '2026-12-01T10:00:00+00:00');
INSERT INTO runs (video_id, idx, kind, t_start_s, t_stop_s, start_x_mm, start_y_mm, start_heading_rad, stop_x_mm, stop_y_mm, stop_heading_rad, x_s_mm, y_s_mm, x_e_mm, y_e_mm, radial_mm, dtheta_rad, chord_rad, turned_rad, sigma_mm)
VALUES (1, 0, 'straight', 2.0, 10.0, 0, 0, 0, 1490, 40, 0.05, 1490, 40, 10, 40, 41.23, 0.05, 0.0536, NULL, 0.5);
