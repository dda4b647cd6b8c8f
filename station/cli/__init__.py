"""The ``station`` command line: thin glue over the use cases in :mod:`station.app`.

:mod:`~station.cli.parser` builds the arguments, :mod:`~station.cli.commands` calls the use
case and prints, :mod:`~station.cli.text` renders results as lines. Bad input or config prints
one ``ERROR:`` line naming the file and the problem and exits with 2, without a traceback.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence

from station.cli.commands import EXIT_BAD_INPUT
from station.cli.parser import build_parser
from station.errors import StationError

__all__ = ["EXIT_BAD_INPUT", "build_parser", "main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; ``argv`` without the program name (default: the process's arguments)."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(args_list)
    args.argv = args_list
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s: %(message)s")
    try:
        code: int = args.func(args)
    except StationError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return code
