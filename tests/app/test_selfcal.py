"""The session's self-calibration inside ``analyze``: with the station's own lens from the clip,
with a lens of unknown quality, and switched off."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from station.app.analyze import analyze_video
from station.app.selfcal import LensSource, SessionLens, lens_warning, rests_of, session_changes_mm
from station.app.store import SessionWriter
from station.core.camera import plane_mapping_error
from station.core.measure import RunResult
from station.io.camerafile import load_camera, load_views
from station.io.config import LensConfig, LensRefinement, load_config
from station.io.runlog import RunLog
from station.present.lensmap import video_lens_map
from station.synth.render import RenderedScene
from station.vision.lens import LensCalibration


def _pose_errors(a_runs: list, scene: RenderedScene) -> list[float]:  # type: ignore[type-arg]
    truth = json.loads((scene.out_dir / "truth" / "truth.json").read_text())["runs"]
    return [float(np.hypot(getattr(r, e).x_mm - t[e]["x_mm"], getattr(r, e).y_mm - t[e]["y_mm"]))
            for r, t in zip(a_runs, truth, strict=True) for e in ("start", "stop")]


def test_the_clip_lens_is_refined_and_its_uncertainty_enters_every_run(
        scene: RenderedScene, scene_lens: tuple[LensCalibration, Path], tmp_path: Path) -> None:
    cal, camera_file = scene_lens
    assert len(load_views(camera_file)) == len(cal.views)   # kept beside camera.toml
    cfg = load_config(scene.out_dir / "station.toml")
    cfg = dataclasses.replace(cfg, lens=dataclasses.replace(cfg.lens, bootstrap=10))
    k, _ = load_camera(camera_file)
    a = analyze_video(scene.video, cfg, k, set_name="t", lens_source=LensSource.read(camera_file))
    assert a.lens is not None and a.lens.refined, a.lens
    # The bootstrap's refits: the stated figure is the larger of theirs and the covariance's.
    assert len(a.lens.replicas) >= 8
    parts = [a.lens.run_sigma_parts_mm(r.start, r.stop, cfg.robot_marker.height_mm) for r in a.runs]
    assert all(0 < boot < 5 * analytic for analytic, boot in parts), parts
    assert a.lens.working_sigma_mm >= a.lens.working_sigma_analytic_mm
    assert a.lens.corners["rest"] == 4 * len(rests_of(a.motions)) and a.lens.corners["floor"] >= 8
    assert 0.0 < a.lens.working_sigma_mm < cfg.lens.max_sigma_mm
    h = cfg.robot_marker.height_mm
    assert all(r.sigma_mm >= a.lens.run_sigma_mm(r.start, r.stop, h) > 0.0 for r in a.runs)
    # What limits a run: each of the lab's measurements made exact shrinks it, all three the most.
    budget = a.lens.budget_mm([(r.start, r.stop) for r in a.runs], h)
    assert set(budget) == {"now", "survey", "print", "lens", "all"}
    assert budget["all"] <= min(budget["survey"], budget["print"], budget["lens"]) <= budget["now"]
    assert budget["now"] == pytest.approx(np.median([a.lens.run_sigma_parts_mm(r.start, r.stop, h)[0]
                                                     for r in a.runs]))
    after = plane_mapping_error(a.lens.camera, scene.camera, h, margin=0.1)
    # A careful clip's lens is good already: refined, it stays within the target and within
    # what the session says of it.
    rms = float(np.sqrt(np.mean(after**2)))
    assert rms < 0.5 and rms < 2 * a.lens.working_sigma_mm, (rms, a.lens.working_sigma_mm)
    assert max(_pose_errors(a.runs, scene)) < 0.6
    # The run log keeps the camera each video was measured with.
    cfg_file = scene.out_dir / "station.toml"
    SessionWriter(tmp_path / "log.db", {cfg_file: {"robot": {}}}, "test").store(a, config=cfg_file, key="v")
    with RunLog(tmp_path / "log.db") as log:
        stored = log.lens_of("v")
    assert stored is not None and stored["refined"]
    assert stored["fx"] == pytest.approx(a.lens.camera.intrinsics.fx)
    assert stored["bootstrap_replicates"] == len(a.lens.replicas)
    # The map of what a run inherits: nothing at its reference point, more away from it, finite
    # over the working area; the advice names parts of the image or says none are needed.
    m = video_lens_map(a.lens, cfg, [e for r in a.runs for e in (r.start, r.stop)])
    assert m is not None
    work = m.map.sigma_mm[m.map.working_area]
    assert np.all(np.isfinite(work)) and work.max() > 3 * work.min() >= 0.0
    assert m.advice.startswith(("board views would help most at the image's", "the lens is known to"))


def test_a_lens_of_unknown_quality_is_taken_as_it_is(scene: RenderedScene) -> None:
    cfg = load_config(scene.out_dir / "station.toml")
    a = analyze_video(scene.video, cfg, scene.camera.intrinsics, set_name="t")
    assert a.lens is not None and not a.lens.refined and "neither its board views" in a.lens.note
    assert a.lens.camera is a.survey.camera


def test_refinement_can_be_switched_off(scene: RenderedScene,
                                        scene_lens: tuple[LensCalibration, Path]) -> None:
    _, camera_file = scene_lens
    cfg = load_config(scene.out_dir / "station.toml")
    off = dataclasses.replace(cfg, lens=LensConfig(refine=LensRefinement.OFF))
    k, _ = load_camera(camera_file)
    a = analyze_video(scene.video, off, k, set_name="t", lens_source=LensSource.read(camera_file))
    assert a.lens is not None and not a.lens.refined and a.lens.camera.intrinsics == k


def test_a_mapping_uncertainty_above_the_limit_is_refused(scene: RenderedScene,
                                                          scene_lens: tuple[LensCalibration, Path]) -> None:
    from station.errors import CalibrationError

    _, camera_file = scene_lens
    cfg = load_config(scene.out_dir / "station.toml")
    strict = dataclasses.replace(cfg, lens=LensConfig(max_sigma_mm=1e-4))
    k, _ = load_camera(camera_file)
    refused = r"session\.mp4: the lens .* mm of expected error in a run"
    with pytest.raises(CalibrationError, match=refused) as err:
        analyze_video(scene.video, strict, k, set_name="t", lens_source=LensSource.read(camera_file))
    # The measurement is not thrown away with the refusal: analyze shows it, says why, stores nothing.
    assert len(err.value.analysis.runs) == 2   # type: ignore[attr-defined]


def test_analyze_shows_a_refused_videos_runs_and_stores_them_flagged(
        scene: RenderedScene, scene_lens: tuple[LensCalibration, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    from station.app.sets import load_set
    from station.cli import main
    from station.errors import StationError

    _, camera_file = scene_lens
    config = tmp_path / "station.toml"
    config.write_text((scene.out_dir / "station.toml").read_text(encoding="utf-8")
                      + "\n[lens]\nmax_sigma_mm = 0.0001\n", encoding="utf-8")
    db = tmp_path / "l.db"
    assert main(["analyze", str(scene.video), "--config", str(config), "--camera", str(camera_file),
                 "--db", str(db), "--json"]) == 2
    out, err = capsys.readouterr()
    assert len(json.loads(out)["runs"]) == 2 and "ERROR: measured above the limit, stored flagged" in err
    # What the session contributed, said with the refusal and given per run.
    assert "the camera file's lens alone would have put x_e" in err
    assert len(json.loads(out)["lenses"][0]["camera_file_minus_session_mm"]) == 2
    # Nothing measured is lost: the runs are in the log, flagged with the reason, and left out of
    # what calibrates unless asked for.
    with RunLog(db) as log:
        assert len(log.runs()) == 2
        ((path, why, n),) = log.flagged_sources("test")
        assert n == 2 and path.endswith("session.mp4") and "max_sigma_mm = 0.0001" in why
    with pytest.raises(StationError, match=r"no runs; 1 flagged source\(s\) left out \(--include-flagged"):
        load_set(db, ("test",))
    taken = load_set(db, ("test",), flagged=True)
    assert len(taken.runs) == 2 and any("taken, as asked" in n for n in taken.notes)
    assert main(["compare", "test", "other", "--db", str(db)]) == 2
    assert "--include-flagged takes them" in capsys.readouterr().err
    # The refusal says which limit keeps these runs as they are; with it they are stored unflagged.
    limit = re.search(r"raise \[lens\] max_sigma_mm to ([0-9.e+-]+)", err)
    assert limit is not None
    config.write_text((scene.out_dir / "station.toml").read_text(encoding="utf-8")
                      + f"\n[lens]\nmax_sigma_mm = {limit.group(1)}\n", encoding="utf-8")
    assert main(["analyze", str(scene.video), "--config", str(config), "--camera", str(camera_file),
                 "--db", str(db), "--json"]) == 0
    with RunLog(db) as log:
        assert len(log.runs()) == 2 and log.flagged_sources("test") == []
    assert len(load_set(db, ("test",)).runs) == 2


def test_a_folded_lens_is_named() -> None:
    from station.core.camera import Intrinsics

    folded = Intrinsics(1280, 720, 914.0, 914.0, 644.0, 356.8, (-0.263, 0.374, 0.0004, 0.0005, -2.21))
    note = lens_warning(folded)
    assert note is not None and "k3 -2.210" in note and "corners of the image" in note
    assert lens_warning(dataclasses.replace(folded, dist=(-0.25, 0.08, 0.0006, -0.0004, -0.012))) is None


def test_a_live_session_ends_measured_with_the_refined_lens(
        scene: RenderedScene, scene_lens: tuple[LensCalibration, Path]) -> None:
    from station.app.live import LiveAnalysis
    from station.io.stream import Frame
    from station.io.video import VideoReader

    _, camera_file = scene_lens
    cfg = load_config(scene.out_dir / "station.toml")
    k, _ = load_camera(camera_file)
    reported: list[tuple[object, object]] = []   # each run as reported, and the lens it was measured with
    live = LiveAnalysis(cfg, k, lens_source=LensSource.read(camera_file),
                        on_run=lambda i, r: reported.append((r, live.lens)))
    with VideoReader(scene.video) as reader:
        for f in reader:
            live.add(Frame(f.t_s, f.gray))
            if live.tracker is not None and live.start_lens is None:
                live.settle()   # as if frames came at the camera's rate while the start's lens was refined
            if reported and live.lens is reported[0][1]:
                live.settle()   # as if the refinement after the first run had taken its time
    # The first run was reported with the lens the board views and the floor markers refined at
    # the start; after it the lens was refined again on a thread, with its two rests.
    first, lens = reported[0]
    assert live.start_lens is not None and lens is live.start_lens and "rest" not in lens.corners
    later = live.lens
    assert later is not live.start_lens and isinstance(later, SessionLens) and later.refined
    assert later.corners["rest"] >= 8    # two rests' four corners
    # The runs so far are measured again with it, and carry its uncertainty.
    assert live.survey is not None and live.survey.camera is later.camera and live.state.runs
    again = live.state.runs[0]
    assert isinstance(first, RunResult) and again.t_start_s == first.t_start_s
    assert again.common_sigma_mm != first.common_sigma_mm
    assert all(r.common_sigma_mm > live.survey.rms_mm for r in live.state.runs)
    # The motions kept since the last refinement are the whole track's, segmented with its lens.
    from station.app.steps import motions_of

    whole = motions_of(live.observations, live.survey, cfg)
    kept = live._motions_so_far()
    assert live._frozen and [m.reason for m in kept] == [m.reason for m in whole]
    for a, b in zip(kept, whole, strict=True):
        if a.stop is not None and b.stop is not None:
            assert (a.stop.x_mm, a.stop.y_mm) == pytest.approx((b.stop.x_mm, b.stop.y_mm), abs=0.02)
    final = live.finish(scene.video, "t", None)
    offline = analyze_video(scene.video, cfg, k, set_name="t", lens_source=LensSource.read(camera_file))
    assert final is not None and final.lens is not None and final.lens.refined
    assert len(final.runs) == len(offline.runs) == 2
    for a, b in zip(final.runs, offline.runs, strict=True):
        assert a.x_e_mm == pytest.approx(b.x_e_mm, abs=0.05) and a.y_e_mm == pytest.approx(b.y_e_mm, abs=0.05)


def test_analyze_draws_the_lens_map_and_says_where_board_views_would_help(
        scene: RenderedScene, scene_lens: tuple[LensCalibration, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    from station.cli import main

    _, camera_file = scene_lens
    maps = tmp_path / "maps"
    assert main(["analyze", str(scene.video), "--camera", str(camera_file), "--db", str(tmp_path / "l.db"),
                 "--lens-map", str(maps)]) == 0
    out = capsys.readouterr().out
    assert f"map: {maps / (scene.video.stem + '.lens_map.png')}" in out
    assert "board views would help most" in out or "no more board views needed" in out
    assert "a run's end point inherits" in out and "with the floor markers surveyed exactly" in out
    assert (maps / f"{scene.video.stem}.lens_map.png").read_bytes()[:4] == b"\x89PNG"


def test_survey_says_what_the_lens_is_worth_before_any_run(
        scene: RenderedScene, scene_lens: tuple[LensCalibration, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    from station.app.survey import survey_and_lens
    from station.cli import main

    _, camera_file = scene_lens
    cfg = load_config(scene.out_dir / "station.toml")
    done = survey_and_lens(cfg, scene.video, camera_file=camera_file)
    assert done.lens.refined and not done.lens.corners.get("rest") and done.lens.corners["board"] > 0
    assert 0.0 < done.lens.working_sigma_mm < 2.0
    # Over the floor markers' area, the refined lens maps the marker's plane as well as it says.
    err = plane_mapping_error(done.lens.camera, scene.camera, cfg.robot_marker.height_mm, margin=0.2)
    assert float(np.sqrt(np.mean(err**2))) < 2 * done.lens.working_sigma_mm
    png = tmp_path / "survey_map.png"
    assert main(["survey", str(scene.video), "--camera", str(camera_file), "--lens-map", str(png)]) == 0
    out = capsys.readouterr().out
    assert "expected mapping error" in out and "over the floor markers" in out and f"map: {png}" in out
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_the_session_says_what_it_changed_in_each_run(scene: RenderedScene,
                                                      scene_lens: tuple[LensCalibration, Path]) -> None:
    from station.app.checks import session_effect

    _, camera_file = scene_lens
    cfg = load_config(scene.out_dir / "station.toml")
    k, _ = load_camera(camera_file)
    # A camera file whose focal length and k1 are off: its own board views pull them back.
    k = dataclasses.replace(k, fx=k.fx * 1.005, fy=k.fy * 1.005, dist=(k.dist[0] + 0.01, *k.dist[1:]))
    source = LensSource.read(camera_file)
    refined = analyze_video(scene.video, cfg, k, set_name="t", lens_source=source)
    off = analyze_video(scene.video, dataclasses.replace(cfg, lens=LensConfig(refine=LensRefinement.OFF)), k,
                        set_name="t", lens_source=source)
    assert refined.lens is not None and refined.lens.refined and len(refined.runs) == len(off.runs) == 2
    # Measured with the camera file's lens alone, the runs are as the off analysis has them; the
    # session says how far its lens moved them.
    before = [r.x_e_mm for r in refined.camera_file_runs]
    assert before == pytest.approx([r.x_e_mm for r in off.runs], abs=1e-9)
    moved = session_changes_mm(refined.runs, refined.camera_file_runs)
    assert np.array(moved) == pytest.approx(np.array([(b.x_e_mm - a.x_e_mm, b.y_e_mm - a.y_e_mm)
                                                      for a, b in zip(refined.runs, off.runs, strict=True)]))
    assert max(abs(dx) for dx, _ in moved) > 0.2   # 0.5 % of fx and 0.01 of k1 do show
    said = session_effect(refined.lens, refined.runs, refined.camera_file_runs)
    assert said.startswith("the camera file's lens alone would have put x_e ") and "(2 run(s))" in said
    assert session_effect(off.lens, off.runs, off.camera_file_runs) == "" and not off.camera_file_runs
