"""What analyze writes beside the run log: file names that never overwrite one another."""

from __future__ import annotations

from pathlib import Path

from station.app.exports import output_stems


def test_videos_of_one_name_get_their_folders_in_their_outputs_names() -> None:
    # The README's own layout: before/session.mp4 and after/session.mp4 into one --tum folder.
    videos = [Path("/lab/before/session.mp4"), Path("/lab/after/session.mp4"), Path("/lab/after/extra.mp4")]
    assert output_stems(videos) == {videos[0]: "before_session", videos[1]: "after_session",
                                    videos[2]: "extra"}
    nested = [Path("x/s.mp4"), Path("y/x/s.mp4")]
    stems = output_stems(nested)
    assert len(set(stems.values())) == 2 and stems[nested[0]] == "x_s"
    assert output_stems([Path("session.mp4")]) == {Path("session.mp4"): "session"}
