"""Decode a video and touch each frame's Y plane, nothing else: the yardstick `station analyze`
is measured against (bench/throughput.py), run as a process of its own.

PyAV as a user would call it: the decoder's own threads on (FFmpeg's choice of their number),
the brightness plane read without a colour conversion.
"""

from __future__ import annotations

import sys

import av
import numpy as np


def main(paths: list[str]) -> int:
    frames = 0
    for path in paths:
        with av.open(path) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            for frame in container.decode(stream):
                plane = frame.planes[0]
                np.frombuffer(memoryview(plane), dtype=np.uint8)
                frames += 1
    print(frames)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
