"""The subset of ROS 2's XML launch format that ``flexjoint bringup`` reads: node specs, no ROS.

``ros2 launch flexjoint paper.launch.xml`` runs the shipped launch files in a Jazzy install;
bring-up parses the same files with :func:`load_launch` and starts the nodes itself. Supported
(anything else is a :class:`LaunchError` naming the file, line, element or attribute):

- ``<launch>`` (the root);
- ``<arg name default description/>``: a launch argument; a value given by the caller wins,
  one without default and value is an error;
- ``<let name value/>``: a variable, from there on;
- ``<node pkg exec name namespace output args>`` with children ``<param name value/>``,
  ``<param from="FILE"/>`` (a ROS parameter file) and ``<env name value/>``;
- ``<group scoped>`` with ``<push-ros-namespace namespace/>`` inside (variables set in a
  scoped group, the default, stay inside);
- ``<include file>`` with ``<arg name value/>`` children (the included file sees the
  including file's variables and these);
- substitutions in attribute values: ``$(var NAME)``, ``$(find-pkg-share PKG)``,
  ``$(env NAME [DEFAULT])``, nested or not.

A node's ROS arguments are what ``launch_ros`` gives it: ``-r __node:=NAME``, ``-r __ns:=NS``,
then the parameters in the order written (``--params-file FILE`` or ``-p NAME:=VALUE``: later
ones win).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat

__all__ = ["LaunchError", "NodeSpec", "Param", "load_launch", "package_share"]

PACKAGE = "flexjoint"


class LaunchError(ValueError):
    """Launch syntax bring-up does not support, or a launch file it cannot read (one line)."""


@dataclass(frozen=True)
class Param:
    """``<param name= value=/>`` (``file`` empty) or ``<param from=FILE/>``."""

    name: str = ""
    value: str = ""
    file: str = ""

    def ros_args(self) -> list[str]:
        if self.file:
            return ["--params-file", self.file]
        return ["-p", f"{self.name}:={self.value or repr('')}"]  # '' : rcl's YAML empty string


@dataclass(frozen=True)
class NodeSpec:
    """One ``<node>`` with every substitution done."""

    package: str
    executable: str
    name: str  # the node name (``exec`` when the file gives none)
    namespace: str  # absolute ("/arm"), "" for none
    args: tuple[str, ...] = ()
    params: tuple[Param, ...] = ()
    env: tuple[tuple[str, str], ...] = ()
    output: str = ""
    source: str = ""  # FILE:LINE of the element

    def ros_args(self) -> list[str]:
        """``--ros-args`` and what follows: remappings of name and namespace, parameters."""
        out = ["--ros-args", "-r", f"__node:={self.name}"]
        if self.namespace:
            out += ["-r", f"__ns:={self.namespace}"]
        for p in self.params:
            out += p.ros_args()
        return out


@dataclass
class _Element:
    tag: str
    attrs: dict[str, str]
    line: int
    children: list[_Element] = field(default_factory=list)


_ALLOWED: dict[str, tuple[set[str], set[str]]] = {  # tag -> (required, optional) attributes
    "launch": (set(), {"version"}),
    "arg": ({"name"}, {"default", "description", "value"}),
    "let": ({"name", "value"}, set()),
    "node": ({"pkg", "exec"}, {"name", "namespace", "output", "args"}),
    "param": (set(), {"name", "value", "from"}),
    "env": ({"name", "value"}, set()),
    "group": (set(), {"scoped"}),
    "push-ros-namespace": ({"namespace"}, set()),
    "include": ({"file"}, set()),
}
_CHILDREN = {
    "launch": {"arg", "let", "node", "group", "include"},
    "group": {"arg", "let", "node", "group", "include", "push-ros-namespace"},
    "node": {"param", "env"},
    "include": {"arg"},
}


def _parse(path: Path) -> _Element:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LaunchError(f"{path}: cannot read the launch file: {exc.strerror}") from None
    parser = expat.ParserCreate()
    stack: list[_Element] = []
    root: list[_Element] = []

    def start(tag: str, attrs: dict[str, str]) -> None:
        el = _Element(tag, attrs, parser.CurrentLineNumber)
        (stack[-1].children if stack else root).append(el)
        stack.append(el)

    parser.StartElementHandler = start
    parser.EndElementHandler = lambda tag: stack.pop()
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        raise LaunchError(f"{path}:{exc.lineno}: not well-formed XML: "
                          f"{expat.ErrorString(exc.code)}") from None  # fmt: skip
    if not root or root[0].tag != "launch":
        where = f"{path}:{root[0].line}" if root else str(path)
        raise LaunchError(f"{where}: the root element must be <launch>")
    return root[0]


def package_share(package: str) -> Path:
    """``$(find-pkg-share PKG)``: this checkout for flexjoint when it holds launch/, else the
    ament index (a colcon or ROS install), else ``sys.prefix/share/PKG``."""
    if package == PACKAGE:
        checkout = Path(__file__).resolve().parents[1]
        if (checkout / "launch").is_dir() and (checkout / "package.xml").is_file():
            return checkout
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(package))
    except Exception:
        pass
    prefix = Path(sys.prefix) / "share" / package
    if (prefix / "package.xml").is_file():
        return prefix
    raise LookupError(f"package {package!r} not found (ament index, {prefix})")


class _Context:
    """Variables, the namespace and where we are, for one file (or a scoped group)."""

    def __init__(self, path: Path, variables: dict[str, str], namespace: str,
                 env: Mapping[str, str], find: Callable[[str], Path], depth: int) -> None:
        self.path = path
        self.vars = variables
        self.namespace = namespace
        self.env = env
        self.find = find
        self.depth = depth

    def child(self, path: Path | None = None) -> _Context:
        return _Context(path or self.path, dict(self.vars), self.namespace, self.env, self.find,
                        self.depth + (path is not None))  # fmt: skip

    def error(self, el: _Element, what: str) -> LaunchError:
        return LaunchError(f"{self.path}:{el.line}: <{el.tag}>: {what}")

    # -- substitutions --------------------------------------------------------------------------
    def subst(self, el: _Element, attr: str) -> str:
        text = el.attrs[attr]
        return self._expand(text, 0, el, attr, top=True)[0]

    def _expand(self, text: str, i: int, el: _Element, attr: str, top: bool) -> tuple[str, int]:
        """Expand from ``i`` up to the end (top) or the ``)`` closing a substitution."""
        out: list[str] = []
        while i < len(text):
            if text.startswith("$(", i):
                value, i = self._substitution(text, i + 2, el, attr)
                out.append(value)
            elif not top and text[i] == ")":
                return "".join(out), i
            else:
                out.append(text[i])
                i += 1
        if not top:
            raise self.error(el, f"{attr}: unterminated substitution in {text!r}")
        return "".join(out), i

    def _substitution(self, text: str, i: int, el: _Element, attr: str) -> tuple[str, int]:
        body, end = self._expand(text, i, el, attr, top=False)
        words = body.split()
        if not words:
            raise self.error(el, f"{attr}: empty substitution $() in {text!r}")
        kind, rest = words[0], words[1:]
        if kind == "var" and len(rest) == 1:
            if rest[0] not in self.vars:
                raise self.error(el, f"{attr}: $(var {rest[0]}): no such launch argument or "
                                 "variable")  # fmt: skip
            return self.vars[rest[0]], end + 1
        if kind == "find-pkg-share" and len(rest) == 1:
            try:
                return str(self.find(rest[0])), end + 1
            except LookupError as exc:
                raise self.error(el, f"{attr}: $(find-pkg-share {rest[0]}): {exc}") from None
        if kind == "env" and len(rest) in (1, 2):
            value = self.env.get(rest[0], rest[1] if len(rest) == 2 else None)
            if value is None:
                raise self.error(el, f"{attr}: $(env {rest[0]}): not set and no default")
            return value, end + 1
        raise self.error(el, f"{attr}: unsupported substitution $({body}) (bring-up supports "
                         "$(var NAME), $(find-pkg-share PKG), $(env NAME [DEFAULT]))")  # fmt: skip


def _check(ctx: _Context, el: _Element, parent: str) -> None:
    if el.tag not in _ALLOWED or el.tag not in _CHILDREN.get(parent, set()):
        allowed = ", ".join(f"<{t}>" for t in sorted(_CHILDREN.get(parent, set())))
        raise ctx.error(el, f"unsupported element inside <{parent}> (bring-up supports "
                        f"{allowed or 'nothing'} there)")  # fmt: skip
    required, optional = _ALLOWED[el.tag]
    for attr in el.attrs:
        if attr not in required | optional:
            known = ", ".join(sorted(required | optional)) or "none"
            raise ctx.error(el, f"unsupported attribute {attr!r} (bring-up supports: {known})")
    for attr in sorted(required - set(el.attrs)):
        raise ctx.error(el, f"missing attribute {attr!r}")


def _join_ns(base: str, ns: str) -> str:
    """ROS namespace composition: an absolute ``ns`` replaces, a relative one is appended."""
    ns = ns.strip()
    if ns.startswith("/"):
        out = ns
    elif ns:
        out = f"{base.rstrip('/')}/{ns}"
    else:
        out = base
    out = "/" + "/".join(p for p in out.split("/") if p) if out else ""
    return "" if out == "/" else out


def _node(ctx: _Context, el: _Element) -> NodeSpec:
    s = {a: ctx.subst(el, a) for a in el.attrs}
    params: list[Param] = []
    env: list[tuple[str, str]] = []
    for child in el.children:
        _check(ctx, child, "node")
        c = {a: ctx.subst(child, a) for a in child.attrs}
        if child.tag == "env":
            env.append((c["name"], c["value"]))
        elif "from" in c:
            if "name" in c or "value" in c:
                raise ctx.error(child, "either from= or name= and value=, not both")
            params.append(Param(file=c["from"]))
        elif "name" in c and "value" in c:
            params.append(Param(name=c["name"], value=c["value"]))
        else:
            raise ctx.error(child, "needs from= or name= and value=")
    return NodeSpec(
        package=s["pkg"], executable=s["exec"], name=s.get("name") or s["exec"],
        namespace=_join_ns(ctx.namespace, s.get("namespace", "")),
        args=tuple(s.get("args", "").split()), params=tuple(params), env=tuple(env),
        output=s.get("output", ""), source=f"{ctx.path}:{el.line}",
    )  # fmt: skip


def _walk(ctx: _Context, el: _Element, given: Mapping[str, str], out: list[NodeSpec]) -> None:
    for child in el.children:
        _check(ctx, child, el.tag)
        tag = child.tag
        if tag == "arg":
            if "value" in child.attrs:
                raise ctx.error(child, "value= belongs to an <arg> inside <include>; declare "
                                "with default=")  # fmt: skip
            name = child.attrs["name"]
            if name in given:
                ctx.vars[name] = given[name]
            elif name in ctx.vars:  # set by an including file (ros2 launch does the same)
                pass
            elif "default" in child.attrs:
                ctx.vars[name] = ctx.subst(child, "default")
            else:
                raise ctx.error(child, f"launch argument {name!r} is required (no default)")
        elif tag == "let":
            ctx.vars[child.attrs["name"]] = ctx.subst(child, "value")
        elif tag == "node":
            out.append(_node(ctx, child))
        elif tag == "push-ros-namespace":
            ctx.namespace = _join_ns(ctx.namespace, ctx.subst(child, "namespace"))
        elif tag == "group":
            scoped = child.attrs.get("scoped", "true")
            if scoped not in ("true", "false"):
                raise ctx.error(child, f"scoped must be true or false, got {scoped!r}")
            inner = ctx.child() if scoped == "true" else ctx
            saved_ns = ctx.namespace
            _walk(inner, child, given, out)
            ctx.namespace = saved_ns if scoped == "true" else inner.namespace
        elif tag == "include":
            _include(ctx, child, out)


def _include(ctx: _Context, el: _Element, out: list[NodeSpec]) -> None:
    if ctx.depth >= 10:
        raise ctx.error(el, "includes nest deeper than 10 files")
    target = Path(ctx.subst(el, "file"))
    if not target.is_absolute():
        target = ctx.path.parent / target
    if not target.is_file():
        raise ctx.error(el, f"file: no such launch file {target}")
    inner = ctx.child(target)
    args: dict[str, str] = {}
    for child in el.children:
        _check(ctx, child, "include")
        if "value" not in child.attrs or "default" in child.attrs:
            raise ctx.error(child, "an <arg> inside <include> takes name= and value=")
        args[child.attrs["name"]] = ctx.subst(child, "value")
    inner.vars.update(args)
    _walk(inner, _parse(target), {}, out)


def load_launch(
    path: Path | str,
    args: Mapping[str, str] | None = None,
    *,
    env: Mapping[str, str] | None = None,
    find: Callable[[str], Path] = package_share,
) -> list[NodeSpec]:
    """The nodes of a launch file, in file order, with launch arguments ``args`` (NAME: value).

    An argument the file does not declare is an error, as for ``ros2 launch`` (which ignores
    it silently: here a typo would go unnoticed)."""
    path = Path(path)
    given = {k: str(v) for k, v in (args or {}).items()}
    root = _parse(path)
    ctx = _Context(path, {}, "", os.environ if env is None else env, find, 0)
    required, optional = _ALLOWED["launch"]
    for attr in root.attrs:
        if attr not in required | optional:
            raise ctx.error(root, f"unsupported attribute {attr!r}")
    out: list[NodeSpec] = []
    _walk(ctx, root, given, out)  # syntax errors first
    declared = _declared(root)
    unknown = sorted(set(given) - declared)
    if unknown:
        raise LaunchError(f"{path}: no launch argument {', '.join(map(repr, unknown))} "
                          f"(declared: {', '.join(sorted(declared)) or 'none'})")  # fmt: skip
    names = [f"{n.namespace}/{n.name}" for n in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise LaunchError(f"{path}: two nodes named {dup[0]}")
    return out


def _declared(root: _Element) -> set[str]:
    """Arguments declared at top level or in groups (not those of included files)."""
    found: set[str] = set()
    stack = [root]
    while stack:
        el = stack.pop()
        for child in el.children:
            if child.tag == "arg" and "name" in child.attrs and el.tag != "include":
                found.add(child.attrs["name"])
            if child.tag == "group":
                stack.append(child)
    return found
