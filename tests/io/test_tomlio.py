"""TOML tables: typed reads, bounds, unknown keys with a suggestion, and files that are not TOML."""

from __future__ import annotations

from pathlib import Path

import pytest

from station.errors import ConfigError, InputFileError
from station.io.tomlio import Table, dump_toml, load_toml


def test_typed_reads_and_their_errors_name_the_key() -> None:
    t = Table({"a": 1.5, "n": 3, "s": "x", "b": True, "v": [1, 2.5]}, Path("f.toml"), "sec")
    assert t.get_float("a", positive=True) == 1.5 and t.get_int("n", min_value=1) == 3
    assert t.get_str("s", choices=("x", "y")) == "x" and t.get_bool("b") is True
    assert t.get_floats("v", length=2) == [1.0, 2.5] and t.get_float("missing", 7.0) == 7.0
    with pytest.raises(ConfigError, match=r"f\.toml.*\[sec\.a\] expected at most 1"):
        t.get_float("a", max_value=1.0)
    with pytest.raises(ConfigError, match=r"\[sec\.n\] expected a whole number"):
        Table({"n": 1.5}, Path("f.toml"), "sec").get_int("n")
    with pytest.raises(ConfigError, match=r"missing required field \[sec\.zz\]"):
        t.get_float("zz")


def test_an_unread_key_is_refused_with_the_nearest_known_one() -> None:
    t = Table({"size_mm": 1.0, "heigth_mm": 2.0}, Path("station.toml"), "robot_marker")
    t.get_float("size_mm")
    with pytest.raises(ConfigError, match=r"heigth_mm \(did you mean height_mm\?\)"):
        t.check_known(["size_mm", "height_mm"])


def test_files_round_trip_and_bad_files_are_named(tmp_path: Path) -> None:
    path = tmp_path / "x.toml"
    dump_toml({"top": {"a": 1.25, "list": [1, 2]}}, path, header="a header")
    assert path.read_text().startswith("# a header")
    assert load_toml(path) == {"top": {"a": 1.25, "list": [1, 2]}}
    (tmp_path / "bad.toml").write_text("a = [1,\n")
    with pytest.raises(ConfigError, match=r"bad\.toml.*not valid TOML"):
        load_toml(tmp_path / "bad.toml")
    with pytest.raises(InputFileError, match=r"nothere\.toml.*not found"):
        load_toml(tmp_path / "nothere.toml")
    with pytest.raises(InputFileError, match="is a folder"):
        load_toml(tmp_path)
