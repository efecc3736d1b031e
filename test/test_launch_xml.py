"""The launch files and the subset of ROS 2's XML launch format bring-up reads
(flexjoint_tools/launch_xml.py): the shipped files give the graph with their arguments, and
launch syntax outside the subset is a one-line error naming file, line and element/attribute
(exit status 2 from ``flexjoint bringup``, before any node starts). No DDS here: the bring-up
tests (test_nodes_bringup.py) start every node from these files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from flexjoint_common.schema import ConfigError
from flexjoint_tools.bringup import MODULES, node_specs
from flexjoint_tools.launch_xml import LaunchError, Param, load_launch, package_share

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "launch" / "paper.launch.xml"
CONTROL = ROOT / "launch" / "control.launch.xml"
CONFIG = str(ROOT / "config" / "paper.yaml")


def test_paper_launch_file_defaults() -> None:
    nodes = load_launch(PAPER)
    assert [n.executable for n in nodes] == ["simulator", "supervisor", "controller", "markers"]
    assert {n.package for n in nodes} == {"flexjoint"}
    assert [n.name for n in nodes] == [n.executable for n in nodes]
    assert {n.namespace for n in nodes} == {""}
    for n in nodes:  # every node reads the shipped parameter file first
        assert n.params[0] == Param(file=CONFIG), n
        assert n.ros_args()[:3] == ["--ros-args", "-r", f"__node:={n.name}"]
        assert "__ns:=" not in " ".join(n.ros_args())
    by = {n.executable: n for n in nodes}
    assert Param("simulator.mode", "realtime") in by["simulator"].params
    assert by["supervisor"].params[1:] == (
        Param("simulator.mode", "realtime"), Param("bag", "''"), Param("duration", "0.0"),
    )  # fmt: skip
    assert by["supervisor"].ros_args()[-6:] == [
        "-p", "simulator.mode:=realtime", "-p", "bag:=''", "-p", "duration:=0.0",
    ]  # fmt: skip
    assert by["supervisor"].source == f"{CONTROL}:15"  # from the included file


def test_launch_arguments_reach_every_node_through_the_include(tmp_path: Path) -> None:
    cfg = str(tmp_path / "my_arm.yaml")
    args = {"params_file": cfg, "mode": "lockstep", "bag": "runs/x", "duration": "2.5",
            "namespace": "arm"}  # fmt: skip
    nodes = load_launch(PAPER, args)
    for n in nodes:
        assert n.namespace == "/arm"
        assert n.params[0] == Param(file=cfg)
        assert ["-r", "__ns:=/arm"] == n.ros_args()[3:5]
    sup = next(n for n in nodes if n.executable == "supervisor")
    assert Param("bag", "runs/x") in sup.params and Param("duration", "2.5") in sup.params
    assert all(Param("simulator.mode", "lockstep") in n.params
               for n in nodes if n.executable != "markers")  # fmt: skip


def test_control_launch_file_has_no_simulator() -> None:
    assert [n.executable for n in load_launch(CONTROL, {"mode": "lockstep"})] == [
        "supervisor", "controller", "markers",
    ]  # fmt: skip


def test_bringup_picks_the_launch_file_by_arm() -> None:
    args = {"params_file": CONFIG, "mode": "lockstep", "bag": "/tmp/b", "duration": "1.0",
            "namespace": ""}  # fmt: skip
    assert set(node_specs(None, "sim", args)) == set(MODULES)
    assert set(node_specs(None, "external", args)) == {"supervisor", "controller", "markers"}
    with pytest.raises(ConfigError, match="a simulator node, but the arm is external"):
        node_specs(PAPER, "external", args)


def test_find_pkg_share_is_this_checkout() -> None:
    assert package_share("flexjoint") == ROOT
    with pytest.raises(LookupError, match="no_such_package"):
        package_share("no_such_package")


def _write(tmp_path: Path, body: str, name: str = "t.launch.xml") -> Path:
    path = tmp_path / name
    path.write_text(body)
    return path


def test_group_namespace_let_env_and_nested_substitutions(tmp_path: Path) -> None:
    path = _write(tmp_path, """<launch>
  <arg name="ns" default="robots"/>
  <let name="cfg" value="$(env FLEXJOINT_TEST_CFG /x/$(var ns).yaml)"/>
  <group>
    <push-ros-namespace namespace="$(var ns)"/>
    <push-ros-namespace namespace="a"/>
    <let name="cfg" value="inner"/>
    <node pkg="flexjoint" exec="controller" name="c1" args="--x 1">
      <param from="$(var cfg)"/>
      <env name="RMW_X" value="$(var ns)"/>
    </node>
  </group>
  <node pkg="flexjoint" exec="controller" name="c2" namespace="/abs">
    <param from="$(var cfg)"/>
  </node>
</launch>""")
    c1, c2 = load_launch(path, env={})
    assert (c1.namespace, c1.params, c1.env, c1.args) == (
        "/robots/a", (Param(file="inner"),), (("RMW_X", "robots"),), ("--x", "1"),
    )  # fmt: skip
    assert (c2.namespace, c2.params) == ("/abs", (Param(file="/x/robots.yaml"),))  # scoped
    (_, c2) = load_launch(path, env={"FLEXJOINT_TEST_CFG": "/e.yaml"})
    assert c2.params == (Param(file="/e.yaml"),)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("<launch><executable cmd='ls'/></launch>",
         r"t.launch.xml:1: <executable>: unsupported element inside <launch>"),
        ("<launch>\n<node pkg='flexjoint' exec='controller' if='$(var x)'/></launch>",
         r"t.launch.xml:2: <node>: unsupported attribute 'if'"),
        ("<launch><node pkg='flexjoint' exec='controller'>\n\n<remap from='a' to='b'/>"
         "</node></launch>", r":3: <remap>: unsupported element inside <node>"),
        ("<launch><arg name='a' default=\"$(eval '1 + 1')\"/></launch>",
         r":1: <arg>: default: unsupported substitution \$\(eval '1 \+ 1'\)"),
        ("<launch><let name='a' value='$(var b)'/></launch>",
         r"<let>: value: \$\(var b\): no such launch argument"),
        ("<launch><let name='a' value='$(var b'/></launch>", r"unterminated substitution"),
        ("<launch><arg name='a'/></launch>", r"launch argument 'a' is required"),
        ("<launch><node exec='controller'/></launch>", r"<node>: missing attribute 'pkg'"),
        ("<launch><node pkg='flexjoint' exec='controller'><param name='x'/></node></launch>",
         r"<param>: needs from= or name= and value="),
        ("<launch>\n<node pkg='flexjoint' exec='controller'>\n</launch>",
         r"t.launch.xml:3: not well-formed XML: mismatched tag"),
        ("<robot/>", r"the root element must be <launch>"),
        ("<launch><include file='missing.launch.xml'/></launch>",
         r":1: <include>: file: no such launch file .*missing.launch.xml"),
        ("<launch><node pkg='flexjoint' exec='controller'/>"
         "<node pkg='flexjoint' exec='controller'/></launch>", r"two nodes named /controller"),
    ],
)  # fmt: skip
def test_unsupported_or_bad_launch_syntax_is_one_clear_line(
    tmp_path: Path, body: str, message: str
) -> None:
    path = _write(tmp_path, body)
    with pytest.raises(LaunchError, match=message) as info:
        load_launch(path)
    text = str(info.value)
    assert "\n" not in text and str(path.name) in text


def test_undeclared_launch_argument_is_an_error() -> None:
    with pytest.raises(LaunchError, match=r"no launch argument 'mdoe' \(declared: bag, duration"):
        load_launch(PAPER, {"mdoe": "lockstep"})


def test_bringup_rejects_bad_launch_files_before_starting_nodes(tmp_path: Path) -> None:
    args = "".join(f"<arg name='{a}' default=''/>"
                   for a in ("params_file", "mode", "bag", "duration", "namespace"))
    other = _write(tmp_path, f"<launch>{args}<node pkg='demo_nodes_py' exec='talker'/></launch>",
                   "other.launch.xml")  # fmt: skip
    undeclared = _write(tmp_path, "<launch><node pkg='flexjoint' exec='controller'/></launch>",
                        "undeclared.launch.xml")  # fmt: skip
    bad = _write(tmp_path, "<launch>\n<node pkg='flexjoint' exec='controller'>"
                 "<remap from='a' to='b'/></node></launch>", "bad.launch.xml")  # fmt: skip
    cases = [
        (other, "bring-up starts flexjoint's supervisor, simulator, controller, markers, not "
         "demo_nodes_py talker"),
        (bad, "bad.launch.xml:2: <remap>: unsupported element inside <node>"),
        (undeclared, "undeclared.launch.xml: no launch argument 'bag', 'duration', 'mode', "
         "'namespace', 'params_file' (declared: none)"),
    ]
    for path, message in cases:
        proc = subprocess.run(
            [sys.executable, "-m", "flexjoint_tools.cli", "bringup", "--launch", str(path),
             "--bag", str(tmp_path / f"bag_{path.stem}"), "--duration", "1"],
            capture_output=True, text=True, timeout=120, cwd=tmp_path,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], proc.stderr
        assert "Traceback" not in proc.stderr + proc.stdout
        assert not (tmp_path / f"bag_{path.stem}").exists()  # no node started
