"""One stage of `station analyze`'s decoding pipeline, as a process of its own, so that
bench/throughput.py can say what each stage adds to decoding alone:

    reader      the station's VideoReader (timestamps put in order, damaged packets skipped)
    read-ahead  the same through read_ahead's decoding thread and queue
    look        and each frame's brightness and sharpness on the decoding thread
    track       and the robot marker tracked in every frame (the survey first, as analyze does)

    .venv/bin/python bench/stages.py STAGE VIDEO [CONFIG CAMERA]   (CONFIG, CAMERA: for track)

Prints the number of frames, as bench/decode_only.py does.
"""

from __future__ import annotations

import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    stage, video = argv[0], Path(argv[1])
    from station.io.video import VideoReader, read_ahead

    frames = 0
    if stage == "reader":
        with VideoReader(video) as reader:
            for _ in reader:
                frames += 1
    elif stage in ("read-ahead", "look"):
        from station.vision.steadiness import look

        def nothing(_gray: object) -> None:
            return None

        with VideoReader(video) as reader:
            for _ in read_ahead(reader, look if stage == "look" else nothing):
                frames += 1
    elif stage == "track":
        from station.app.analyze import track_video
        from station.app.steps import SURVEY_FRAMES, floor_detections, solve_floor
        from station.io.camerafile import load_camera
        from station.io.config import load_config
        from station.io.frames import iter_source

        cfg, (intrinsics, _) = load_config(Path(argv[2])), load_camera(Path(argv[3]))
        floor = floor_detections(iter_source(video, max_frames=SURVEY_FRAMES), cfg, intrinsics)
        observations, _, _ = track_video(video, cfg, intrinsics, solve_floor(cfg, intrinsics, floor, video))
        frames = len(observations)
    else:
        raise SystemExit(f"unknown stage {stage!r}: reader, read-ahead, look or track")
    print(frames)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
