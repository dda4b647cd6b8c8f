"""Run a command of this project in this process and write its peak resident memory (kB).

    python bench/peak.py OUT station analyze ...      (the station command line)
    python bench/peak.py OUT bench/decode_only.py ...  (a script)

Why not the rusage that wait4 reports: Linux counts in a child's maximum resident size the
memory of the process it was forked from, up to its exec, so a child of a large bench process
looked hundreds of MB larger than it was. VmHWM, read here at the end, is this process's own.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path


def peak_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return 0


def main() -> None:
    out, command = Path(sys.argv[1]), sys.argv[2:]
    try:
        if command[0] == "station":
            from station.cli import main as station

            code = station(command[1:])
        else:
            sys.argv = command
            runpy.run_path(command[0], run_name="__main__")
            code = 0
    except SystemExit as done:
        code = done.code if isinstance(done.code, int) else 1
    finally:
        out.write_text(str(peak_kb()))
    sys.exit(code)


if __name__ == "__main__":
    main()
