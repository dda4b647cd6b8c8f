"""Reading TOML files into validated values.

:class:`Table` wraps one TOML table, remembers which keys were read and refuses unknown ones,
so that a typo in a config (``heigth_mm``) is an error naming the file and the key path rather
than a silently ignored setting.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import tomli_w

from station.errors import ConfigError, InputFileError
from station.io.atomic import write_text

_MISSING: Any = object()


def load_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file; a missing file or a syntax error names the file."""
    try:
        raw = path.read_bytes()
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        raise ConfigError(path, f"line {line}: byte 0x{raw[err.start]:02x} is not UTF-8 text (saved in "
                                "another encoding? save it as UTF-8)") from err
    except FileNotFoundError as err:
        raise InputFileError(path, "file not found") from err
    except IsADirectoryError as err:
        raise InputFileError(path, "is a folder, expected a TOML file") from err
    except OSError as err:
        raise InputFileError(path, f"cannot read ({err.strerror})") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(path, f"not valid TOML: {err}") from err
    except RecursionError as err:   # tables or arrays nested thousands deep: no config is
        raise ConfigError(path, "not valid TOML for the station: nested too deep to read") from err


def dump_toml(data: Mapping[str, Any], path: Path, *, header: str = "") -> None:
    """Write ``data`` as TOML, with an optional comment header."""
    text = tomli_w.dumps(_plain(data))
    comment = "".join(f"# {line}\n" for line in header.splitlines())
    write_text(path, comment + ("\n" if comment else "") + text)


def _plain(value: Any) -> Any:
    """Turn numpy scalars/arrays and tuples into what tomli-w writes."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if hasattr(value, "tolist"):
        return _plain(value.tolist())
    if isinstance(value, Path):
        return str(value)
    return value


# No length, time, angle, speed or count a lab types reaches this in its unit (an encoder clock's
# offset in epoch seconds is 1.7e9; a terametre is not a lab): a number beyond it is a slip, and
# taken in it overflows what is computed from it far downstream, where no message can name the key.
MAX_MAGNITUDE = 1e12


class Table:
    """One TOML table being read: typed getters, and an error for every key never read."""

    def __init__(self, data: Mapping[str, Any], path: Path, where: str = "") -> None:
        self._data = dict(data)
        self._path = path
        self._where = where
        self._used: set[str] = set()

    @property
    def path(self) -> Path:
        return self._path

    def _key(self, key: str) -> str:
        return f"{self._where}.{key}" if self._where and key else self._where or key

    def error(self, key: str, problem: str) -> ConfigError:
        return ConfigError(self._path, f"[{self._key(key)}] {problem}")

    def __contains__(self, key: str) -> bool:
        return key in self._data

    def _raw(self, key: str, default: Any) -> Any:
        self._used.add(key)
        if key in self._data:
            return self._data[key]
        if default is _MISSING:
            raise ConfigError(self._path, f"missing required field [{self._key(key)}]")
        return default

    def get_float(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        min_value: float | None = None,
        max_value: float | None = None,
        positive: bool = False,
    ) -> float:
        value = self._raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"expected a number, got {value!r}")
        out = float(value)
        if not math.isfinite(out):
            raise self.error(key, f"expected a finite number, got {value!r}")
        if abs(out) > MAX_MAGNITUDE:
            raise self.error(key, f"{value!r} is beyond any measure a lab types (at most {MAX_MAGNITUDE:g} "
                                  "either way)")
        if positive and out <= 0:
            raise self.error(key, f"expected a positive number, got {value!r}")
        if min_value is not None and out < min_value:
            raise self.error(key, f"expected at least {min_value}, got {value!r}")
        if max_value is not None and out > max_value:
            raise self.error(key, f"expected at most {max_value}, got {value!r}")
        return out

    def get_int(self, key: str, default: Any = _MISSING, *, min_value: int | None = None) -> int:
        value = self._raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected a whole number, got {value!r}")
        if abs(value) > MAX_MAGNITUDE:
            raise self.error(key, f"{value!r} is beyond any count a lab types (at most {MAX_MAGNITUDE:g} "
                                  "either way)")
        if min_value is not None and value < min_value:
            raise self.error(key, f"expected at least {min_value}, got {value!r}")
        return value

    def get_bool(self, key: str, default: Any = _MISSING) -> bool:
        value = self._raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {value!r}")
        return value

    def get_str(self, key: str, default: Any = _MISSING, *, choices: tuple[str, ...] = ()) -> str:
        value = self._raw(key, default)
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {value!r}")
        if choices and value not in choices:
            raise self.error(key, f"expected one of {', '.join(choices)}; got {value!r}")
        return value

    def get_floats(self, key: str, default: Any = _MISSING, *, length: int | None = None) -> list[float]:
        value = self._raw(key, default)
        if not isinstance(value, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        ):
            raise self.error(key, f"expected a list of numbers, got {value!r}")
        if length is not None and len(value) != length:
            raise self.error(key, f"expected {length} numbers, got {len(value)}")
        return [float(v) for v in value]

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        return self._raw(key, default)

    def table(self, key: str, default: Any = _MISSING) -> Table:
        value = self._raw(key, {} if default is _MISSING else default)
        if default is _MISSING and key not in self._data:
            raise ConfigError(self._path, f"missing required table [{self._key(key)}]")
        if not isinstance(value, Mapping):
            raise self.error(key, "expected a table")
        return Table(value, self._path, self._key(key))

    def tables(self, key: str, *, required: bool = False) -> Iterator[Table]:
        value = self._raw(key, _MISSING if required else [])
        if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
            raise self.error(key, "expected an array of tables ([[...]])")
        for i, item in enumerate(value):
            yield Table(item, self._path, f"{self._key(key)}[{i}]")

    def finish(self) -> None:
        """Raise on keys that were never read: they are typos or settings we do not know."""
        self.check_known(self._used)

    def check_known(self, known: Iterable[str]) -> None:
        """Raise on keys outside ``known``, suggesting the nearest known key for a typo."""
        known = set(known)
        unknown = sorted(set(self._data) - known)
        if unknown:
            names = []
            for k in unknown:
                near = difflib.get_close_matches(k, sorted(known), n=1)
                names.append(self._key(k) + (f" (did you mean {near[0]}?)" if near else ""))
            raise ConfigError(self._path, f"unknown key(s): {', '.join(names)}")
