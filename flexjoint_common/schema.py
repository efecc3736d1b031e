"""Validated parameter sections: frozen dataclasses built from ROS parameter-file YAML.

One schema serves the headless core and the ROS nodes. Each field carries its unit, bounds and
description in ``dataclasses.field`` metadata (our version of generate_parameter_library's
type/default/description/validation). ``build_section`` checks unknown keys, types, bounds and
sizes up front and raises :class:`ConfigError` naming the full key, e.g.
``arm.stiffness[1]: must be > 0, got -2000``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "ConfigError",
    "build_section",
    "param",
    "read_param_file",
    "section_to_dict",
]


class ConfigError(ValueError):
    """Invalid configuration: ``key`` is the full dotted key, ``reason`` says what is wrong."""

    def __init__(self, key: str, reason: str) -> None:
        self.key = key
        self.reason = reason
        super().__init__(f"{key}: {reason}" if key else reason)


def param(
    default: Any = dataclasses.MISSING,
    *,
    doc: str,
    unit: str = "",
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: tuple[str, ...] | None = None,
    min_len: int | None = None,
    max_len: int | None = None,
) -> Any:
    """A section field with its description, unit and bounds (bounds apply per element)."""
    meta = {
        "doc": doc,
        "unit": unit,
        "gt": gt,
        "ge": ge,
        "lt": lt,
        "le": le,
        "choices": choices,
        "min_len": min_len,
        "max_len": max_len,
    }
    if isinstance(default, (list, dict)):
        raise TypeError("mutable default; use a tuple")
    return dataclasses.field(default=default, metadata=meta)


def read_param_file(path: str | Path, node: str | None = None) -> dict[str, Any]:
    """Read a ROS 2 parameter file and return the ``ros__parameters`` mapping.

    The ``/**`` entry applies to every node; an entry named ``node`` (if given) is merged over it,
    as ``ros2 run ... --params-file`` does.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError("", f"cannot read configuration {path}: {exc.strerror}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError("", f"{path}: invalid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise ConfigError("", f"{path}: not a ROS parameter file (expected a mapping at top level)")
    params: dict[str, Any] = {}
    keys = ["/**"] + ([node, "/" + node] if node else [])
    found = False
    for key in keys:
        entry = doc.get(key)
        if entry is None:
            continue
        if not isinstance(entry, dict) or "ros__parameters" not in entry:
            raise ConfigError(key, "expected a mapping with 'ros__parameters'")
        found = True
        _deep_merge(params, entry["ros__parameters"] or {})
    if not found:
        raise ConfigError(
            "", f"{path}: no '/**: ros__parameters:' entry (ROS 2 parameter-file format)"
        )
    return params


def _deep_merge(dst: dict[str, Any], src: Mapping[str, Any]) -> None:
    for key, value in src.items():
        if isinstance(value, Mapping) and isinstance(dst.get(key), dict):
            _deep_merge(dst[key], value)
        else:
            dst[key] = value


def build_section(cls: type, data: Any, prefix: str) -> Any:
    """Build the frozen dataclass ``cls`` from ``data``, validating every field.

    Nested dataclass fields recurse with the key ``prefix.name``. A field whose dataclass defines
    a ``from_params(data, key)`` classmethod is built by it (sections with named entries).
    """
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(prefix, f"expected a mapping, got {_kind(data)}")
    hints = _type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(_join(prefix, str(key)), f"unknown key (known: {known})")
    values: dict[str, Any] = {}
    for name, fld in fields.items():
        key = _join(prefix, name)
        if name in data:
            values[name] = _convert(hints[name], data[name], key, fld.metadata)
        elif fld.default is not dataclasses.MISSING:
            values[name] = fld.default
        elif fld.default_factory is not dataclasses.MISSING:
            values[name] = fld.default_factory()
        else:
            tp = hints[name]
            if dataclasses.is_dataclass(tp):
                values[name] = _convert(tp, {}, key, fld.metadata)
            else:
                raise ConfigError(key, "missing required key")
    obj = cls(**values)
    check: Callable[[str], None] | None = getattr(obj, "validate", None)
    if check is not None:
        check(prefix)
    return obj


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """``typing.get_type_hints`` of a section, evaluated once (most of a section's build)."""
    return typing.get_type_hints(cls)


def _convert(tp: Any, value: Any, key: str, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        builder = getattr(tp, "from_params", None)
        if builder is not None:
            return builder(value, key)
        return build_section(tp, value, key)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, key, meta)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"expected a list, got {_kind(value)}")
        n = len(value)
        if meta.get("min_len") is not None and n < meta["min_len"]:
            raise ConfigError(key, f"expected at least {meta['min_len']} entries, got {n}")
        if meta.get("max_len") is not None and n > meta["max_len"]:
            raise ConfigError(key, f"expected at most {meta['max_len']} entries, got {n}")
        elem = args[0]
        return tuple(_scalar(elem, v, f"{key}[{i}]", meta) for i, v in enumerate(value))
    return _scalar(tp, value, key, meta)


def _scalar(tp: Any, value: Any, key: str, meta: Mapping[str, Any]) -> Any:
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"expected a number, got {_kind(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(key, f"must be finite, got {value}")
        _bounds(value, key, meta)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected an integer, got {_kind(value)}")
        _bounds(value, key, meta)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {_kind(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {_kind(value)}")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ConfigError(key, f"must be one of {', '.join(choices)}; got '{value}'")
        return value
    raise TypeError(f"{key}: unsupported schema type {tp!r}")


def _bounds(value: float, key: str, meta: Mapping[str, Any]) -> None:
    for name, op, word in (
        ("gt", float.__gt__, ">"),
        ("ge", float.__ge__, ">="),
        ("lt", float.__lt__, "<"),
        ("le", float.__le__, "<="),
    ):
        bound = meta.get(name)
        if bound is not None and not op(float(value), float(bound)):
            raise ConfigError(key, f"must be {word} {bound:g}, got {value:g}")


def _kind(value: Any) -> str:
    if isinstance(value, str):
        return f"'{value}'"
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, Mapping):
        return "a mapping"
    if value is None:
        return "nothing"
    return f"{type(value).__name__} {value!r}"


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def section_to_dict(obj: Any) -> dict[str, Any]:
    """The plain-data form of a section (lists instead of tuples), for YAML, JSON or bags."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            to_params = getattr(v, "to_params", None)
            if to_params is not None:
                return plain(to_params())
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(obj)
