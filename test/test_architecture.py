"""Architecture rules, checked on the source tree so new modules are covered automatically.

The packages by role (README "Layout"): flexjoint_common <- flexjoint_bag, flexjoint_sim,
flexjoint_control <- flexjoint_tools. The rules are stated by package and folder, never by a list
of file names:

1. The core imports no ROS: every module other than the ``nodes`` and ``ros`` subpackages
   (flexjoint_common.ros; found with pkgutil, without importing anything) imports in a
   subprocess where ``rclpy`` and the message packages are ``None`` in ``sys.modules`` and any
   other ROS-looking top-level import raises.
2. Dependencies point one way (:data:`ALLOWED`): each package imports only the packages below
   it, statically (ast, including imports inside functions and ``importlib.import_module("...")``
   literals); inside flexjoint_control only the ``headless`` folder (the headless wiring of plant,
   law and phases) imports flexjoint_sim, and the folders follow :data:`CONTROL_FOLDERS`.
3. The nodes of flexjoint_control work against a hardware driver: no module of
   ``flexjoint_control/nodes/`` reaches flexjoint_sim, neither directly nor through the project
   modules it imports (static closure), and each imports with ``flexjoint_sim`` blocked.
4. The import graph of the project's modules (explicit imports at module level) has no cycle.
"""

from __future__ import annotations

import ast
import json
import pkgutil
import subprocess
import sys
import textwrap
from collections import deque
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = (
    "flexjoint_common", "flexjoint_bag", "flexjoint_sim", "flexjoint_control", "flexjoint_tools"
)
ROS_PACKAGES = (
    "rclpy",
    "std_msgs",
    "sensor_msgs",
    "geometry_msgs",
    "std_srvs",
    "rosgraph_msgs",
    "diagnostic_msgs",
    "builtin_interfaces",
)
#: package -> the project packages it may import (besides itself)
ALLOWED = {
    "flexjoint_common": set(),
    "flexjoint_bag": {"flexjoint_common"},
    "flexjoint_sim": {"flexjoint_common"},
    "flexjoint_control": {"flexjoint_common", "flexjoint_bag", "flexjoint_sim"},
    "flexjoint_tools": {
        "flexjoint_common", "flexjoint_bag", "flexjoint_sim", "flexjoint_control"
    },
}
#: the only folder of flexjoint_control that may import flexjoint_sim (the headless wiring)
SIM_WIRING_FOLDER = "headless"
#: folder of flexjoint_control -> the folders of it that it may import ("" = the package's own
#: top-level modules: its configuration)
CONTROL_FOLDERS = {
    "": set(),
    "law": {""},
    "task": {"", "law"},
    "headless": {"", "law", "task"},
    "nodes": {"", "law", "task"},
}


# ---- discovery (no import) ----------------------------------------------------------------------


def _excluded(name: str) -> bool:
    parts = name.split(".")[1:]
    return "nodes" in parts or "ros" in parts


def discover(root: Path, packages: tuple[str, ...], *, core_only: bool) -> list[str]:
    """Dotted names of the packages' modules, by pkgutil over the directories (nothing imported).

    ``core_only`` leaves out ``nodes`` and ``ros`` subpackages (and everything below them).
    """
    found: list[str] = []

    def walk(directory: Path, prefix: str) -> None:
        for info in pkgutil.iter_modules([str(directory)]):
            name = f"{prefix}.{info.name}"
            if core_only and _excluded(name):
                continue
            found.append(name)
            if info.ispkg:
                walk(directory / info.name, name)

    for pkg in packages:
        assert (root / pkg / "__init__.py").is_file(), f"{pkg} is not a package under {root}"
        found.append(pkg)
        walk(root / pkg, pkg)
    return found


_HARNESS = textwrap.dedent(
    """
    import importlib, importlib.abc, json, sys, traceback

    BLOCKED = json.loads(sys.argv[1])
    ROS_PATTERNS = json.loads(sys.argv[3])  # also refuse any ROS-looking top-level name
    for name in BLOCKED:
        sys.modules[name] = None  # `import name` (and name.anything) raises ImportError

    def ros_like(name):
        top = name.partition(".")[0]
        return top in BLOCKED or (ROS_PATTERNS and (
            top.startswith(("rcl", "rosidl", "rmw"))
            or top.endswith(("_msgs", "_srvs", "_interfaces"))))

    class BlockRos(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if ros_like(name):
                raise ImportError(f"ROS import blocked by test_architecture: {name}")
            return None

    sys.meta_path.insert(0, BlockRos())
    results = {}
    for name in json.loads(sys.argv[2]):
        try:
            module = importlib.import_module(name)
            results[name] = {"ok": True, "file": getattr(module, "__file__", None)}
        except BaseException:
            results[name] = {"ok": False, "error": traceback.format_exc(limit=-6)}
    leaked = sorted(k for k, v in sys.modules.items() if v is not None and ros_like(k))
    print(json.dumps({"results": results, "leaked": leaked}))
    """
)


def import_without_ros(
    root: Path, modules: list[str], blocked: tuple[str, ...] = ROS_PACKAGES, ros_patterns=True
) -> dict:
    """Import ``modules`` (from ``root``) in a fresh interpreter with ``blocked`` unimportable."""
    args = [json.dumps(list(blocked)), json.dumps(modules), json.dumps(ros_patterns)]
    proc = subprocess.run(
        [sys.executable, "-c", _HARNESS, *args],
        cwd=root,  # '' first on sys.path: the source tree, not an installed copy
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---- static import graph ------------------------------------------------------------------------


def _module_name(root: Path, path: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(root).with_suffix("").parts)
    is_pkg = parts[-1] == "__init__"
    if is_pkg:
        parts.pop()
    return ".".join(parts), is_pkg


def imports_of(root: Path, path: Path) -> set[str]:
    """Every absolute dotted name a module imports (anywhere in it), relative ones resolved.

    ``from a.b import c`` yields both ``a.b`` and ``a.b.c`` (``c`` may be a submodule).
    """
    name, is_pkg = _module_name(root, path)
    package = name if is_pkg else name.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            out.add(target)
            out.update(f"{target}.{alias.name}" for alias in node.names if alias.name != "*")
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and (
                (
                    isinstance(node.func, ast.Name)
                    and node.func.id in ("__import__", "import_module")
                )
                or (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
            )
        ):
            out.add(node.args[0].value)
    return out


def source_files(root: Path, package: str) -> list[Path]:
    return sorted(p for p in (root / package).rglob("*.py") if "__pycache__" not in p.parts)


def _imports_package(names: set[str], package: str) -> list[str]:
    return sorted(n for n in names if n == package or n.startswith(package + "."))


def import_graph(root: Path, packages: tuple[str, ...]) -> tuple[dict[str, set[str]], dict]:
    """module -> project modules it makes Python execute (incl. parent packages' __init__)."""
    files = {_module_name(root, p)[0]: p for pkg in packages for p in source_files(root, pkg)}
    raw = {name: imports_of(root, path) for name, path in files.items()}
    graph: dict[str, set[str]] = {}
    for name, targets in raw.items():
        edges: set[str] = set()
        for target in targets:
            parts = target.split(".")
            for i in range(1, len(parts) + 1):  # a.b.c runs a, a.b, a.b.c
                prefix = ".".join(parts[:i])
                if prefix in files and prefix != name:
                    edges.add(prefix)
        # importing a.b.c runs a/__init__ and a/b/__init__ first
        parts = name.split(".")
        edges.update(".".join(parts[:i]) for i in range(1, len(parts)) if ".".join(parts[:i]))
        graph[name] = edges
    return graph, raw


def path_to(graph: dict[str, set[str]], raw: dict, start: str, package: str) -> list[str] | None:
    """The shortest chain of project imports from ``start`` to a module importing ``package``."""
    queue, parent = deque([start]), {start: None}
    while queue:
        name = queue.popleft()
        hit = _imports_package(raw.get(name, set()), package)
        if hit or name.split(".")[0] == package:
            chain = [hit[0]] if hit else []
            while name is not None:
                chain.append(name)
                name = parent[name]
            return chain[::-1]
        for nxt in sorted(graph.get(name, ())):
            if nxt not in parent:
                parent[nxt] = name
                queue.append(nxt)
    return None


# ---- the rules on this repository ---------------------------------------------------------------


def test_core_modules_import_without_ros() -> None:
    modules = discover(ROOT, PACKAGES, core_only=True)
    assert {"flexjoint_common.model", "flexjoint_bag.writer", "flexjoint_tools.cli"} <= set(modules)
    report = import_without_ros(ROOT, modules)
    failures = {n: r["error"] for n, r in report["results"].items() if not r["ok"]}
    assert not failures, "core modules need ROS:\n" + "\n".join(
        f"--- {n}\n{e}" for n, e in failures.items()
    )
    for name, result in report["results"].items():  # the source tree, not some installed copy
        assert Path(result["file"]).resolve().is_relative_to(ROOT), (name, result["file"])
    assert report["leaked"] == []


def _folder(path: Path, package: str) -> str:
    """The first folder below ``package`` of a module's path ('' for the package's own modules)."""
    parts = path.relative_to(ROOT / package).parts
    return parts[0] if len(parts) > 1 else ""


def test_packages_import_only_downwards() -> None:
    offenders = {}
    for package, allowed in ALLOWED.items():
        for path in source_files(ROOT, package):
            names = imports_of(ROOT, path)
            hits = [h for other in PACKAGES if other != package and other not in allowed
                    for h in _imports_package(names, other)]
            if package == "flexjoint_control" and _folder(path, package) != SIM_WIRING_FOLDER:
                hits += _imports_package(names, "flexjoint_sim")
            if hits:
                offenders[path.relative_to(ROOT).as_posix()] = hits
    assert not offenders, f"imports against the layout's direction: {offenders}"


def test_control_folders_import_only_downwards() -> None:
    offenders = {}
    for path in source_files(ROOT, "flexjoint_control"):
        folder = _folder(path, "flexjoint_control")
        assert folder in CONTROL_FOLDERS, f"new folder {folder!r}: give it a CONTROL_FOLDERS entry"
        for name in _imports_package(imports_of(ROOT, path), "flexjoint_control"):
            parts = name.split(".")
            target = parts[1] if len(parts) > 2 and parts[1] in CONTROL_FOLDERS else ""
            if len(parts) == 2 and parts[1] in CONTROL_FOLDERS:  # from flexjoint_control import law
                target = parts[1]
            if target != folder and target not in CONTROL_FOLDERS[folder]:
                offenders.setdefault(path.relative_to(ROOT).as_posix(), []).append(name)
    assert not offenders, f"flexjoint_control folders importing upwards: {offenders}"


def module_level_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """module -> project modules it imports at module level (explicit imports only)."""
    files = {_module_name(root, p)[0]: p for pkg in packages for p in source_files(root, pkg)}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        is_pkg = path.name == "__init__.py"
        package = name if is_pkg else name.rpartition(".")[0]
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        edges: set[str] = set()
        for node in tree.body:  # module level only: imports inside functions run later
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join([*up, node.module] if node.module else up)
                # `from a import b`: the submodule a.b where there is one, else a itself
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base
                           for a in node.names]
            else:
                continue
            edges.update(t for t in targets if t in files and t != name)
        graph[name] = edges
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of nodes (first == last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt):], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_import_graph_has_no_cycle() -> None:
    cycle = find_cycle(module_level_graph(ROOT, PACKAGES))
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_cycle_finder_finds_cycles(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "pkg/__init__.py": "from pkg.a import x\n",
            "pkg/a.py": "from pkg import b\n",
            "pkg/b.py": "def f():\n    from pkg import a\n",  # inside a function: no edge
            "pkg/c.py": "from .d import y\n",
            "pkg/d.py": "import pkg.c\n",
        },
    )
    graph = module_level_graph(root, ("pkg",))
    assert graph["pkg.b"] == set()
    assert find_cycle(graph) == ["pkg.c", "pkg.d", "pkg.c"]
    graph["pkg.d"] = set()
    assert find_cycle(graph) is None


def _node_modules() -> list[str]:
    return [m for m in discover(ROOT, ("flexjoint_control",), core_only=False) if ".nodes" in m]


def test_nodes_do_not_reach_sim_statically() -> None:
    nodes = _node_modules()
    if not nodes:
        pytest.skip("flexjoint_control has no nodes subpackage yet")
    graph, raw = import_graph(ROOT, PACKAGES)
    chains = {n: path_to(graph, raw, n, "flexjoint_sim") for n in nodes}
    chains = {n: c for n, c in chains.items() if c}
    assert not chains, "controller nodes reach flexjoint_sim: " + "; ".join(
        " -> ".join(c) for c in chains.values()
    )


def test_nodes_import_with_sim_blocked() -> None:
    nodes = _node_modules()
    if not nodes:
        pytest.skip("flexjoint_control has no nodes subpackage yet")
    report = import_without_ros(ROOT, nodes, blocked=("flexjoint_sim",), ros_patterns=False)
    failures = {n: r["error"] for n, r in report["results"].items() if not r["ok"]}
    assert not failures, "nodes need flexjoint_sim:\n" + "\n".join(failures.values())


# ---- the checkers catch what they must (synthetic trees) ----------------------------------------


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return root


def test_ros_blocking_harness_catches_ros_imports(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "fake_core/__init__.py": "",
            "fake_core/good.py": "import json\n",
            "fake_core/msgs.py": "from sensor_msgs.msg import JointState\n",
            "fake_core/lazy_ok.py": "def f():\n    import rclpy\n",
            "fake_core/deep/__init__.py": "",
            "fake_core/deep/uses_ros.py": "import rclpy.node\n",
            "fake_core/deep/other.py": (
                "import importlib\nimportlib.import_module('nav_msgs.msg')\n"
            ),
            "fake_core/ros/__init__.py": "import rclpy\n",
            "fake_core/ros/io.py": "import rclpy\n",
            "fake_core/nodes/__init__.py": "import rclpy\n",
            "fake_core/nodes/sim_node.py": "import rclpy\n",
        },
    )
    modules = discover(root, ("fake_core",), core_only=True)
    assert sorted(modules) == [
        "fake_core",
        "fake_core.deep",
        "fake_core.deep.other",
        "fake_core.deep.uses_ros",
        "fake_core.good",
        "fake_core.lazy_ok",
        "fake_core.msgs",
    ]
    results = import_without_ros(root, modules)["results"]
    bad = sorted(n for n, r in results.items() if not r["ok"])
    assert bad == ["fake_core.deep.other", "fake_core.deep.uses_ros", "fake_core.msgs"]
    assert "sensor_msgs" in results["fake_core.msgs"]["error"]
    # the same harness with only flexjoint_sim blocked (the nodes rule) lets ROS through
    root2 = _tree(
        tmp_path / "two",
        {
            "pkg/__init__.py": "",
            "pkg/node.py": "import rclpy\n",
            "pkg/wired.py": "import flexjoint_sim\n",
        },
    )
    results = import_without_ros(
        root2, ["pkg.node", "pkg.wired"], blocked=("flexjoint_sim",), ros_patterns=False
    )["results"]
    assert results["pkg.node"]["ok"], results["pkg.node"]
    assert not results["pkg.wired"]["ok"]


def test_static_checks_catch_direct_and_transitive_sim_imports(tmp_path: Path) -> None:
    root = _tree(
        tmp_path,
        {
            "flexjoint_sim/__init__.py": "",
            "flexjoint_sim/plant.py": "",
            "flexjoint_control/__init__.py": "",
            "flexjoint_control/runner.py": "from flexjoint_sim import plant\n",
            "flexjoint_control/law.py": "def f():\n    from flexjoint_sim.plant import x\n",
            "flexjoint_control/helper.py": "from .runner import run\n",
            "flexjoint_control/nodes/__init__.py": "",
            "flexjoint_control/nodes/ok.py": "from ..law2 import g\n",
            "flexjoint_control/law2.py": "import math\n",
            "flexjoint_control/nodes/bad.py": "from flexjoint_control import helper\n",
            "flexjoint_control/nodes/dyn.py": "import importlib\n"
            "importlib.import_module('flexjoint_sim.plant')\n",
        },
    )
    law = imports_of(root, root / "flexjoint_control/law.py")
    assert "flexjoint_sim.plant" in law
    assert imports_of(root, root / "flexjoint_control/nodes/ok.py") == {
        "flexjoint_control.law2",
        "flexjoint_control.law2.g",
    }
    graph, raw = import_graph(root, ("flexjoint_sim", "flexjoint_control"))
    assert path_to(graph, raw, "flexjoint_control.nodes.ok", "flexjoint_sim") is None
    assert path_to(graph, raw, "flexjoint_control.nodes.bad", "flexjoint_sim") == [
        "flexjoint_control.nodes.bad",
        "flexjoint_control.helper",
        "flexjoint_control.runner",
        "flexjoint_sim",
    ]
    assert path_to(graph, raw, "flexjoint_control.nodes.dyn", "flexjoint_sim") == [
        "flexjoint_control.nodes.dyn",
        "flexjoint_sim.plant",
    ]
