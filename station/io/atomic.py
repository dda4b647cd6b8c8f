"""Writing a file whole or not at all: into a temporary file beside it, renamed over it at the end.

A killed process, a full disk or a failed figure then leaves the previous file (or none), never
a truncated one; a rename within one folder is atomic on every file system the station meets.
An OSError (no such folder, read-only, disk full) becomes an :class:`OutputError` naming the
file the user asked for, not the temporary one.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from station.errors import OutputError


@contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """A temporary path to write ``path``'s new content to (same folder, same suffix, so tools
    that go by the suffix write the right format); renamed over ``path`` when the block ends
    without an exception, removed when it does not."""
    path = check_target(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.part{path.suffix}")
    try:
        yield tmp
        tmp.replace(path)
    except OSError as err:
        raise OutputError(path, f"cannot be written ({err.strerror or err})") from err
    finally:
        # On a read-only file system even removing a file that is not there fails (EROFS).
        with suppress(OSError):
            tmp.unlink(missing_ok=True)


def write_text(path: Path, text: str) -> Path:
    """``path`` with ``text`` (UTF-8), whole or not at all."""
    with replacing(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


def output_folder(folder: Path) -> Path:
    """``folder``, created if need be; an :class:`OutputError` naming it when that cannot be."""
    if folder.exists() and not folder.is_dir():
        raise OutputError(folder, "is a file, not a folder: give a folder to write into")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(folder, f"cannot be created ({err.strerror or err})") from err
    if not folder.is_dir():
        raise OutputError(folder, "is not a folder")
    return folder


def check_target(path: Path) -> Path:
    """Fail before the work, not after it: an :class:`OutputError` when ``path`` could not be
    written (a folder, in a folder that does not exist, or in one that is read-only, or anything
    but a regular file, such as a device). A symbolic link is written through: the path returned
    is its target's, so the link stays and what it points at is what changes."""
    given = Path(path)
    path = Path(os.path.realpath(given)) if given.is_symlink() else given
    if path.exists() and not path.is_dir() and not path.is_file():
        raise OutputError(given, "is not a regular file (a device, a pipe or a socket): give a file name "
                                 "to write")
    if path.is_dir():
        raise OutputError(path, "is a folder; give a file name to write")
    if not path.parent.is_dir():
        raise OutputError(path, f"the folder {path.parent} does not exist")
    if not os.access(path.parent, os.W_OK):
        raise OutputError(path, f"the folder {path.parent} is read-only (for this user, or on a read-only "
                          "file system)")
    return path
