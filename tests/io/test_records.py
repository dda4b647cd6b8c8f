"""Frozen dataclasses read from TOML tables by their type hints, and written back as plain data."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from station.errors import ConfigError
from station.io.records import read_dataclass, to_plain
from station.io.tomlio import Table


class Colour(enum.Enum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Leg:
    length_mm: float


@dataclass(frozen=True)
class Plan:
    name: str
    colour: Colour = Colour.RED
    start_mm: tuple[float, float] = (0.0, 0.0)
    legs: tuple[Leg, ...] = ()
    spare: Leg | None = None
    count: int = 1
    colours: tuple[Colour, ...] = ()
    notes: list[str] = field(default_factory=list, metadata={"toml": False})


def test_fields_by_type_with_defaults() -> None:
    data = {"name": "sq", "colour": "blue", "start_mm": [1.0, 2.0], "legs": [{"length_mm": 5.0}] * 2,
            "spare": {"length_mm": 1.0}, "colours": ["red", "blue", "red"]}
    plan = read_dataclass(Plan, Table(data, Path("p.toml")))
    assert plan == Plan("sq", Colour.BLUE, (1.0, 2.0), (Leg(5.0), Leg(5.0)), Leg(1.0),
                        colours=(Colour.RED, Colour.BLUE, Colour.RED))
    assert to_plain(plan) == {"name": "sq", "colour": "blue", "start_mm": [1.0, 2.0],
                              "legs": [{"length_mm": 5.0}, {"length_mm": 5.0}], "spare": {"length_mm": 1.0},
                              "count": 1, "colours": ["red", "blue", "red"], "notes": []}
    assert read_dataclass(Plan, Table({"name": "x"}, Path("p.toml"))) == Plan("x")


@pytest.mark.parametrize(("data", "message"), [
    ({}, r"missing required field \[name\]"),
    ({"name": "x", "colour": "green"}, r"\[colour\]"),
    ({"name": "x", "start_mm": [1.0]}, r"\[start_mm\] expected 2 numbers"),
    ({"name": "x", "legs": [{"length_mm": "far"}]}, r"\[legs\[0\]\.length_mm\] expected a number"),
    ({"name": "x", "notes": ["not from the file"]}, r"unknown key\(s\): notes"),
    ({"name": "x", "count": 2.5}, r"\[count\] expected a whole number"),
    ({"name": "x", "colours": ["red", "green"]}, r"\[colours\] expected a list of blue, red"),
])  # fmt: skip
def test_bad_values_name_the_file_and_the_key(data: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=r"p\.toml.*" + message):
        read_dataclass(Plan, Table(data, Path("p.toml")))
