"""Reading frozen dataclasses from TOML tables, field by field, with typed errors.

A field's type hint decides how its value is checked: ``float``, ``int``, ``str``, ``bool``,
an Enum (by value), a fixed-length ``tuple[float, ...]`` (length from the default), a
``tuple[str, ...]`` of names, a nested dataclass (a sub-table) or ``tuple[SomeDataclass, ...]``
(an array of tables).
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from station.io.tomlio import Table

T = TypeVar("T")


def read_dataclass(cls: type[T], table: Table) -> T:
    """Build ``cls`` from ``table``; fields absent from the table keep their defaults."""
    hints = typing.get_type_hints(cls)
    table.check_known(f.name for f in dataclasses.fields(cls)  # type: ignore[arg-type]
                      if f.init and f.metadata.get("toml") is not False)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not f.init or f.metadata.get("toml") is False:
            continue
        has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        if f.name not in table:
            if not has_default:
                table.raw(f.name)  # raises "missing required field"
            continue
        values[f.name] = _read_field(table, f, hints[f.name])
    table.finish()
    try:
        return cls(**values)
    except ValueError as err:  # __post_init__ checks of a consistent whole
        raise table.error("", str(err)) from err


def _read_field(table: Table, f: dataclasses.Field[Any], hint: Any) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):
        inner = [a for a in args if a is not type(None)]
        if table.raw(f.name) is None:
            return None
        hint, origin, args = inner[0], typing.get_origin(inner[0]), typing.get_args(inner[0])
    if hint is float:
        return table.get_float(f.name)
    if hint is int:
        return table.get_int(f.name)
    if hint is bool:
        return table.get_bool(f.name)
    if hint is str:
        return table.get_str(f.name)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        choices = tuple(str(m.value) for m in hint)
        return hint(table.get_str(f.name, choices=choices))
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return read_dataclass(hint, table.table(f.name))
    if origin is tuple:
        item = args[0]
        if isinstance(item, type) and dataclasses.is_dataclass(item):
            return tuple(read_dataclass(item, t) for t in table.tables(f.name))
        if typing.get_origin(item) is tuple:  # e.g. corners: [[x, y], ...]
            raw = table.raw(f.name)
            width = len(typing.get_args(item))
            ok = isinstance(raw, list) and all(
                isinstance(r, list) and len(r) == width
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in r)
                for r in raw
            )
            if not ok:
                shape = ", ".join(["number"] * width)
                raise table.error(f.name, f"expected a list of [{shape}], got {raw!r}")
            return tuple(tuple(float(v) for v in r) for r in raw)
        if isinstance(item, type) and issubclass(item, enum.Enum):
            raw = table.raw(f.name)
            names = {str(m.value) for m in item}
            if not isinstance(raw, list) or not all(isinstance(v, str) and v in names for v in raw):
                raise table.error(f.name, f"expected a list of {', '.join(sorted(names))}, got {raw!r}")
            return tuple(item(v) for v in raw)
        if item is str:
            raw = table.raw(f.name)
            if not isinstance(raw, list) or not all(isinstance(v, str) for v in raw):
                raise table.error(f.name, f"expected a list of names (strings), got {raw!r}")
            return tuple(raw)
        if item is int:
            raw = table.raw(f.name)
            if not isinstance(raw, list) or not all(
                isinstance(v, int) and not isinstance(v, bool) for v in raw
            ):
                raise table.error(f.name, f"expected a list of whole numbers, got {raw!r}")
            return tuple(raw)
        fixed = None if args[-1] is Ellipsis else len(args)  # tuple[float, float] has a fixed length
        return tuple(table.get_floats(f.name, length=fixed))
    raise TypeError(f"read_dataclass cannot read a field of type {hint!r}")  # a bug, not input


def to_plain(value: Any, *, defaults: bool = True) -> Any:
    """A dataclass (nested) as plain TOML/JSON-ready dicts, lists and scalars; ``defaults``
    False leaves out every field that holds its default (what a person would have typed)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name), defaults=defaults) for f in dataclasses.fields(value)
                if defaults or not _holds_default(f, getattr(value, f.name))}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, Mapping):
        return {k: to_plain(v, defaults=defaults) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_plain(v, defaults=defaults) for v in value]
    return value


def _holds_default(f: dataclasses.Field[Any], value: Any) -> bool:
    if f.default is not dataclasses.MISSING:
        return bool(value == f.default)
    if f.default_factory is not dataclasses.MISSING:
        return bool(value == f.default_factory())
    return False
