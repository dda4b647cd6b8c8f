"""Files are written whole or not at all."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from station.errors import OutputError
from station.io.atomic import replacing, write_text


def test_a_write_that_fails_half_way_keeps_the_previous_file(tmp_path: Path) -> None:
    target = tmp_path / "applied.toml"
    target.write_text("old = 1\n", encoding="utf-8")
    with pytest.raises(RuntimeError, match="figure failed"), replacing(target) as tmp:
        tmp.write_text("new = ", encoding="utf-8")
        raise RuntimeError("figure failed")
    assert target.read_text(encoding="utf-8") == "old = 1\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["applied.toml"]
    write_text(target, "new = 2\n")
    assert target.read_text(encoding="utf-8") == "new = 2\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["applied.toml"]


def test_the_temporary_keeps_the_suffix_tools_go_by(tmp_path: Path) -> None:
    with replacing(tmp_path / "map.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"x")


def test_an_impossible_target_names_the_file_asked_for(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match=r"runs\.csv: the folder .*missing does not exist"):
        write_text(tmp_path / "missing" / "runs.csv", "")
    with pytest.raises(OutputError, match="is a folder"):
        write_text(tmp_path, "")


def test_a_link_is_written_through_and_stays_a_link(tmp_path: Path) -> None:
    target = tmp_path / "real" / "runs.csv"
    target.parent.mkdir()
    target.write_text("old\n", encoding="utf-8")
    link = tmp_path / "runs.csv"
    link.symlink_to(target)
    write_text(link, "new\n")
    assert link.is_symlink() and target.read_text(encoding="utf-8") == "new\n"
    dangling = tmp_path / "later.csv"
    dangling.symlink_to(tmp_path / "real" / "later.csv")
    write_text(dangling, "made\n")
    assert dangling.is_symlink() and (tmp_path / "real" / "later.csv").read_text(encoding="utf-8") == "made\n"


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_a_device_or_a_pipe_is_never_replaced_by_a_file(tmp_path: Path, kind: str) -> None:
    if kind == "fifo":
        node = tmp_path / "pipe.csv"
        os.mkfifo(node)
    else:
        node = Path("/dev/null")
    with pytest.raises(OutputError, match="is not a regular file"):
        write_text(node, "x\n")
    assert not node.is_file() and (node.is_fifo() or node.is_char_device())
