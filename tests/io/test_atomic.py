"""Files are written whole or not at all."""

from __future__ import annotations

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
