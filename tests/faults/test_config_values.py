"""Fault injection: every number of ``station.toml`` given a value that cannot be right.

A lab types its config by hand: a slip of the keyboard (1e308 for 1308), a sign, a zero, a yaw in
the wrong unit. Each case writes an otherwise good config with one value wrong and runs
``station analyze`` on it as a lab would: exit 2, one ``ERROR:`` line naming the file, the key
and the value, no traceback, and nothing measured (the config is refused before any video is
read). The values that a key may take (a zero offset, a negative yaw) are not faults and are not
listed; ``test_every_number_of_the_config_is_swept`` checks that no numeric key is left out.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest

from station.cli import EXIT_BAD_INPUT, main
from station.core.segment import SegmentParams
from station.io.config import EncoderConfig, FloorConfig, LensConfig, ProtocolConfig, RobotConfig, RobotMarker

GOOD = """camera_file = "camera.toml"

[robot_marker]
id = 0
size_mm = 100
height_mm = 225

[floor]
markers = [{ id = 10, x_mm = 0, y_mm = 0 }, { id = 11, x_mm = 500, y_mm = 0 }]

[robot]
wheel_diameter_left_mm = 100
wheel_diameter_right_mm = 100
wheel_separation_mm = 300

[protocol]

[analysis]

[lens]

[encoders]
suffix = ".encoders.csv"
"""

ABSURD = ("1e308", "-1e308", "1e13")   # beyond any measure a lab types
NOT_A_NUMBER = ("nan", "inf", "-inf", '"12"', "true")

# Per key: values beyond the absurd that it may not take (a side of zero, a negative duration).
WRONG: dict[tuple[str, str], tuple[str, ...]] = {
    ("robot_marker", "size_mm"): ("0", "-100"),
    ("robot_marker", "height_mm"): ("-1", "20000"),
    ("robot_marker", "yaw_deg"): ("400", "-720"),
    ("robot_marker", "quiet_zone_mm"): ("-2", "100"),
    ("robot_marker", "size_sigma_mm"): ("0", "-0.2", "50"),
    ("robot_marker", "height_sigma_mm"): ("0", "-1", "500"),
    ("robot_marker", "id"): ("-1", "50", "1000"),
    ("floor", "size_mm"): ("0", "-150", "20000"),
    ("floor", "z_mm"): ("20000", "-20000"),
    ("floor", "outlier_mm"): ("0", "-8"),
    ("floor", "position_sigma_mm"): ("0", "-0.5"),
    ("floor", "flatness_mm"): ("-1", "5000"),
    ("floor", "slope_mm_per_m"): ("-4", "5000"),
    ("floor", "heights_sigma_mm"): ("0", "-0.5"),
    ("floor", "distance_sigma_mm"): ("0", "-0.5"),
    ("robot", "wheel_diameter_left_mm"): ("0", "-100"),
    ("robot", "wheel_diameter_right_mm"): ("0", "-100"),
    ("robot", "wheel_separation_mm"): ("0", "-300"),
    ("protocol", "length_mm"): ("0", "-1500"),
    ("analysis", "window_s"): ("0", "-1"),
    ("analysis", "rest_speed_mm_s"): ("0", "-0.5"),
    ("analysis", "rest_turn_deg_s"): ("0", "-0.3"),
    ("analysis", "min_rest_s"): ("0", "-0.5"),
    ("analysis", "max_gap_s"): ("-0.5",),
    ("analysis", "max_dropped_s"): ("-2",),
    ("analysis", "lift_mm"): ("0", "-12"),
    ("analysis", "lateral_ratio"): ("0", "-0.25"),
    ("analysis", "lateral_min_mm_s"): ("-15",),
    ("analysis", "max_drive_speed_mm_s"): ("0", "-2500"),
    ("analysis", "min_travel_mm"): ("-5",),
    ("analysis", "settle_s"): ("-0.3",),
    ("lens", "max_sigma_mm"): ("0", "-1"),
    ("lens", "bootstrap"): ("5", "-10", "5000"),
    ("encoders", "ticks_per_rev"): ("0", "-2048"),
    ("encoders", "max_gap_s"): ("-0.25",),
    ("encoders", "offset_window_s"): ("0", "-5"),
}
# Numbers whose every finite value is a value (an offset, a position in the robot's frame) or that
# only another key's choice reads (an omni robot's geometry on a differential drive, the frame of
# a tape survey without distances): only the absurd and the non-numbers are faults there.
ANY_FINITE = {("robot_marker", "forward_mm"), ("robot_marker", "left_mm"), ("encoders", "time_offset_s"),
              ("protocol", "turn_deg"), ("robot", "wheel_distance_mm"), ("robot", "half_length_mm"),
              ("robot", "half_width_mm"), ("floor", "origin"), ("floor", "x_toward"), ("floor", "left")}
SECTIONS = {"robot_marker": RobotMarker, "floor": FloorConfig, "robot": RobotConfig,
            "protocol": ProtocolConfig, "analysis": SegmentParams, "lens": LensConfig,
            "encoders": EncoderConfig}
NUMBERS = (float, int, float | None, int | None)


def numeric_keys() -> list[tuple[str, str]]:
    """Every scalar number a lab can type in the config's sections."""
    out = []
    for section, cls in SECTIONS.items():
        hints = typing.get_type_hints(cls)
        out += [(section, f.name) for f in dataclasses.fields(cls) if hints[f.name] in NUMBERS]
    return out


def cases() -> list[tuple[str, str, str]]:
    out = []
    for section, key in numeric_keys():
        for value in (*ABSURD, *NOT_A_NUMBER, *WRONG.get((section, key), ())):
            if section == "robot_marker" and key == "id" and value == "1e13":
                continue   # the same whole-number check as 1e308 (TOML reads 1e13 as a float)
            out.append((section, key, value))
    return out


def with_value(section: str, key: str, value: str) -> str:
    """GOOD with ``key = value`` in ``[section]``, in place of the key's line if it has one."""
    head, _, rest = GOOD.partition(f"[{section}]\n")
    body, sep, tail = rest.partition("\n[")
    lines = [line for line in body.splitlines() if not line.startswith(f"{key} =")]
    if (section, key) == ("encoders", "ticks_per_rev"):
        lines.append('unit = "ticks"')   # where the count is read
    body = "\n".join([f"{key} = {value}", *lines]) + "\n"
    return f"{head}[{section}]\n{body}{sep}{tail}"


def test_every_number_of_the_config_is_swept() -> None:
    keys = set(numeric_keys())
    assert set(WRONG) | ANY_FINITE == keys, sorted(keys ^ (set(WRONG) | ANY_FINITE))
    assert len(cases()) >= 250


@pytest.mark.parametrize(("section", "key", "value"), cases())
def test_a_number_that_cannot_be_right_is_refused_naming_its_key(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], section: str, key: str, value: str) -> None:
    config = tmp_path / "station.toml"
    config.write_text(with_value(section, key, value), encoding="utf-8")
    video = tmp_path / "session.mp4"
    video.write_bytes(b"")   # never opened: the config is refused first
    code = main(["analyze", str(video), "--config", str(config), "--db", str(tmp_path / "station.db")])
    out, err = capsys.readouterr()
    assert code == EXIT_BAD_INPUT, (code, out, err)
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("ERROR:")]
    assert len(errors) == 1, err
    assert str(config) in errors[0] and key in errors[0], errors[0]
    assert not (tmp_path / "station.db").exists()   # nothing measured, nothing stored
