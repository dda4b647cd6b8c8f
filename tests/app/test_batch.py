"""``station batch``: re-analysis from cached detections, resumption, a corrupt video in the archive."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import pytest
from conftest import derived

from station.app.batch import plan, run_batch
from station.cli import main
from station.io.video import VideoReader, VideoWriter
from station.synth.render import RenderedScene


@pytest.fixture(scope="module")
def archive_made(scene: RenderedScene, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two sessions of one set: the rendered video, and a re-encoded copy (other content, same runs)."""
    root = tmp_path_factory.mktemp("archive") / "archive"
    (root / "before").mkdir(parents=True)
    shutil.copy(scene.out_dir / "station.toml", root / "station.toml")
    lens = scene.out_dir / "truth" / "camera_true.toml"
    text = (root / "station.toml").read_text()
    text = text.replace('camera_file = "camera.toml"', f'camera_file = "{lens}"')
    (root / "station.toml").write_text(text.replace('set = "test"\n', ""))
    shutil.copy(scene.video, root / "before" / "a.mp4")

    def reencode(path: Path) -> None:
        with VideoReader(scene.video) as r, VideoWriter(path, r.width_px, r.height_px, r.fps, crf=17) as w:
            for f in r:
                w.write(f.gray, f.t_s)

    shutil.copy(derived(scene, "b.mkv", reencode), root / "before" / "b.mkv")
    return root


@pytest.fixture
def archive(archive_made: Path, tmp_path: Path) -> Path:
    """A fresh copy of the archive for each test (batches write their log and cache into it)."""
    return Path(shutil.copytree(archive_made, tmp_path / "archive"))


def _runs(db: Path) -> list[tuple[str, int, float, float]]:
    with sqlite3.connect(db) as con:
        rows = con.execute("SELECT v.path, r.idx, r.x_e_mm, r.y_e_mm FROM runs r JOIN videos v "
                           "ON v.id = r.video_id ORDER BY v.path, r.idx").fetchall()
    con.close()
    return rows


def _pictures(db: Path) -> list[tuple[str, int, str, float, int]]:
    with sqlite3.connect(db) as con:
        rows = con.execute("SELECT v.path, p.idx, p.at, p.t_s, length(p.jpeg) FROM pictures p JOIN videos v "
                           "ON v.id = p.video_id ORDER BY v.path, p.idx, p.at").fetchall()
    con.close()
    return rows


def test_a_new_lens_is_applied_from_the_cache(archive: Path, scene: RenderedScene, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    db = archive / "station.db"
    assert main(["batch", str(archive), "--jobs", "2", "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["analysed"] == 2 and first["from_cache"] == 0 and first["failed"] == []
    assert len(_runs(db)) == 4
    pictures = _pictures(db)
    assert len(pictures) == 8   # each run's start and stop, in both videos
    # A "better" lens: 0.2 % longer focal length. The second batch re-maps the cached corners.
    lens = tmp_path / "lens.toml"
    lens.write_text((scene.out_dir / "truth" / "camera_true.toml").read_text().replace(
        "fx = 915.0", "fx = 916.83").replace("fy = 915.0", "fy = 916.83"))
    assert main(["batch", str(archive), "--camera", str(lens), "--jobs", "1", "--json"]) == 0
    second = json.loads(capsys.readouterr().out)
    assert second["from_cache"] == 2 and len(second["run_deltas"]) == 4
    assert _pictures(db) == pictures   # nothing decoded, nothing lost: the rests' pictures are kept
    assert any(abs(d["d_x_e_mm"]) > 0.01 for d in second["run_deltas"])
    assert set(second["factors"]["before"]) == {"F_lat", "F_lon"}
    # The same as decoding again with that lens.
    direct = tmp_path / "direct.db"
    assert main(["analyze", str(archive), "--camera", str(lens), "--db", str(direct), "--json"]) == 0
    for (_, _, xa, ya), (_, _, xb, yb) in zip(_runs(db), _runs(direct), strict=True):
        assert xa == pytest.approx(xb, abs=0.01) and ya == pytest.approx(yb, abs=0.01)


def test_a_killed_batch_resumes_and_counts_nothing_twice(archive: Path) -> None:
    items, db = plan(archive)
    assert items.problems == () and len(items.videos) == 2
    calls = []

    def die_after_one(done: int, total: int) -> None:
        calls.append(done)
        raise KeyboardInterrupt   # the operator's Ctrl-C after the first video

    with pytest.raises(KeyboardInterrupt):
        run_batch(items, db, cache_dir=None, jobs=1, progress=die_after_one)
    assert calls == [1] and len(_runs(db)) == 2
    report = run_batch(items, db, cache_dir=None, jobs=1)
    assert report.resumed_skipped == 1 and report.analysed == 1
    assert len(_runs(db)) == 4
    # Finished: the next batch starts afresh.
    assert run_batch(items, db, cache_dir=None, jobs=1).analysed == 2
    assert len(_runs(db)) == 4


def test_a_corrupt_video_is_listed_and_the_good_ones_are_kept(archive: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    (archive / "before" / "c.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(5000))
    assert main(["batch", str(archive), "--jobs", "2"]) == 2
    captured = capsys.readouterr()
    assert "re-analysed 2 of 3 video(s)" in captured.out
    assert "WARNING:" in captured.err and "c.mp4" in captured.err
    assert len(_runs(archive / "station.db")) == 4


def test_a_run_log_is_an_archive_too(archive: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["batch", str(archive), "--jobs", "1", "--json"]) == 0
    capsys.readouterr()
    db = archive / "station.db"
    assert main(["batch", str(db), "--jobs", "1", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["videos"] == 2 and again["from_cache"] == 2 and again["failed"] == []
    assert all(abs(d["d_x_e_mm"]) < 1e-9 for d in again["run_deltas"])   # same config: same numbers
    (archive / "before" / "b.mkv").unlink()   # an archived video that has gone
    assert main(["batch", str(db), "--jobs", "1"]) == 2
    assert "b.mkv: archived video not found" in capsys.readouterr().err


def test_a_batch_on_a_dask_cluster_is_the_plain_batch(archive: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("distributed")
    plain = tmp_path / "plain.db"
    assert main(["batch", str(archive), "--db", str(plain), "--jobs", "1", "--no-cache", "--json"]) == 0
    capsys.readouterr()
    db = tmp_path / "dask.db"
    assert main(["batch", str(archive), "--db", str(db), "--scheduler", "local", "--jobs", "2", "--no-cache",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["analysed"] == 2 and out["failed"] == []
    # The workers analysed, this process stored: the same runs, once each, and pictures with them.
    assert _runs(db) == _runs(plain) and len(_runs(db)) == 4
    assert len(_pictures(db)) == len(_pictures(plain)) == 8
    # Done again: each video's runs replaced, never added twice.
    assert main(["batch", str(archive), "--db", str(db), "--scheduler", "local", "--jobs", "2", "--no-cache",
                 "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["analysed"] == 2 and _runs(db) == _runs(plain)


def test_an_unreachable_scheduler_is_a_clear_error(archive: Path, capsys: pytest.CaptureFixture[str],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("distributed")
    from station.app import cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)   # the message, not the wait, is tested
    assert main(["batch", str(archive), "--scheduler", "tcp://127.0.0.1:9", "--no-cache"]) == 2
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err
