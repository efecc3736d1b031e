"""ROS command-line and parameter-file handling shared by every node (no ROS import).

The nodes read their configuration with the core loader from the ``--params-file`` files that
ROS hands them, then merge the ``-p`` overrides; these helpers do the pure parts of that.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from flexjoint_common.config import default_config_path
from flexjoint_common.schema import ConfigError, read_param_file

__all__ = ["check_ros_types", "file_and_overrides", "merge_params", "nest_params", "non_ros_args",
           "params_files"]  # fmt: skip


def params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths among the ROS arguments of ``argv``, in order."""
    out: list[str] = []
    in_ros = False
    it = iter(argv)
    for arg in it:
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg == "--params-file":
            path = next(it, None)
            if path is not None:
                out.append(path)
    return out


def non_ros_args(argv: Sequence[str]) -> list[str]:
    """``argv`` without its ``--ros-args ... [--]`` sections."""
    out: list[str] = []
    in_ros = False
    for arg in argv:
        if arg == "--ros-args":
            in_ros = True
        elif in_ros and arg == "--":
            in_ros = False
        elif not in_ros:
            out.append(arg)
    return out


def nest_params(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b.c": v}`` -> ``{"a": {"b": {"c": v}}}`` (lists for ROS arrays)."""
    out: dict[str, Any] = {}
    for name, value in flat.items():
        parts = name.split(".")
        d = out
        for p in parts[:-1]:
            nxt = d.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(name, f"conflicts with the parameter {p!r}")
            d = nxt
        if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
            value = list(value)
        d[parts[-1]] = value
    return out


def merge_params(dst: dict[str, Any], src: Mapping[str, Any]) -> dict[str, Any]:
    for key, value in src.items():
        if isinstance(value, Mapping) and isinstance(dst.get(key), dict):
            merge_params(dst[key], value)
        else:
            dst[key] = value
    return dst


def file_and_overrides(
    config_file: Any, node_name: str, given: Mapping[str, Any]
) -> dict[str, Any]:
    """A node's parameters: those of the file ``config_file`` names for ``node_name`` (empty:
    the shipped default, unless the ``-p`` overrides carry the arm themselves, ``arm.*``), with
    the overrides ``given`` (flat, dotted names) merged on top."""
    if not isinstance(config_file, str):
        raise ConfigError("config_file", f"expected a path string, got {config_file!r}")
    if config_file:
        base = read_param_file(config_file, node_name)
    elif not any(n.startswith("arm.") for n in given):
        base = read_param_file(default_config_path(), node_name)
    else:
        base = {}
    return merge_params(base, nest_params(given))


def check_ros_types(params: Mapping[str, Any], prefix: str) -> None:
    """Refuse what rcl's parameter-file parser refuses, naming the key: mixed-type lists."""
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            check_ros_types(value, f"{name}.")
        elif isinstance(value, list) and value:
            kinds = {type(v).__name__ for v in value}
            if len(kinds) > 1:
                raise ConfigError(
                    name,
                    f"list mixes {' and '.join(sorted(kinds))} ({value}); a ROS parameter list "
                    "has one type: write 2000.0, not 2000, among floats",
                )
