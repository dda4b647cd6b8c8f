"""``station track``: ground truth through any motion, from a config with no robot and no
protocol, every pose where the truth has it to within what the station states."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import config_with_true_lens

from station.cli import main
from station.synth.render import RenderedScene


def test_a_marker_is_tracked_without_robot_or_protocol(scene: RenderedScene, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    cfg = config_with_true_lens(scene, tmp_path)
    text = cfg.read_text()
    cfg.write_text(text[:text.index("[robot]\n")])   # the marker and the floor only
    assert "[protocol]" not in cfg.read_text()
    assert main(["track", str(scene.video), "--config", str(cfg), "--tum", str(tmp_path / "tum"), "--csv",
                 str(tmp_path / "frames.csv"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    (video,) = out["videos"]
    assert video["frames"] == len(pd.read_csv(scene.out_dir / "truth" / "frames.csv"))
    frames = pd.read_csv(tmp_path / "frames.csv").dropna(subset=["x_mm"])
    truth = pd.read_csv(scene.out_dir / "truth" / "frames.csv").set_index("frame")
    # Frames on the floor (not lifted by the hand): where the truth puts the axle midpoint.
    floor = frames[truth.loc[frames["frame"], "lift_mm"].to_numpy() == 0]
    true = truth.loc[floor["frame"]]
    err = np.hypot(*(floor[k].to_numpy() - true[k].to_numpy() for k in ("x_mm", "y_mm")))
    rms = float(np.sqrt(np.mean(err**2)))
    with capsys.disabled():
        print(f"{len(floor)} poses on the floor: {rms:.3f} mm RMS from the truth, stated "
              f"{video['sigma_position_mm']:.3f}")
    assert len(floor) > 0.6 * video["frames"]
    assert rms < 1.0 and rms < 2 * video["sigma_position_mm"]
    tum = (tmp_path / "tum" / f"{scene.video.stem}.tum").read_text().splitlines()
    assert len([line for line in tum if not line.startswith("#")]) == video["frames_with_marker"]
    assert not (tmp_path / "station.db").exists()   # no run log: nothing to calibrate
