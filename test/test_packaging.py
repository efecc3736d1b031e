"""Packaging proof: the repository builds with colcon as a ROS 2 ament_python package and every
console script resolves and runs the way ``ros2 run flexjoint <exe>`` would find it.

One colcon build (module fixture, about 2 s) of a temporary workspace whose ``src/flexjoint`` is
a copy of this checkout (git-tracked plus untracked-not-ignored files), built and installed under
``tmp_path`` (``--base-paths``, ``--build-base``, ``--install-base``, ``--log-base``), with the
venv's pinned setuptools (68.1.2, what Jazzy ships).  The environment of the installed package
is the one colcon's own ``install/local_setup.sh`` produces.

Also here: the package.xml contract (parsed as XML) and the Makefile/conftest test-run isolation
(ROS domain IDs, localhost discovery).
"""

from __future__ import annotations

import configparser
import json
import os
import re
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import pytest

try:  # test/ as a package or as a rootdir-relative directory
    from .conftest import SESSION_DOMAIN_ID, VALID_DOMAIN_IDS, DomainPool, domain_from_seed
except ImportError:
    from conftest import SESSION_DOMAIN_ID, VALID_DOMAIN_IDS, DomainPool, domain_from_seed

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "flexjoint"
TOP_LEVEL = ("flexjoint_common", "flexjoint_sim", "flexjoint_control")
PY_DIR = f"python{sys.version_info.major}.{sys.version_info.minor}"
REQUIRED_EXEC_DEPENDS = {
    "rclpy",
    "std_msgs",
    "sensor_msgs",
    "geometry_msgs",
    "std_srvs",
    "rosgraph_msgs",
    "diagnostic_msgs",
    "visualization_msgs",  # the markers node
    "ros2launch",  # launch/*.launch.xml
    "python3-numba",  # the compiled kernels
}
# variables an outer ROS/colcon environment could leak into the build or the installed scripts
_LEAKY_VARS = ("PYTHONPATH", "AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "CMAKE_PREFIX_PATH")


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in _LEAKY_VARS}
    env.update(extra)
    return env


def _copy_checkout(dest: Path) -> None:
    """Copy what a commit of this tree would hold: tracked + untracked-not-ignored files."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            check=True,
            capture_output=True,
            timeout=30,
        ).stdout
        files = [f for f in out.decode().split("\0") if f]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout (e.g. an sdist)
        shutil.copytree(
            ROOT,
            dest,
            ignore=shutil.ignore_patterns(
                ".git",
                ".venv",
                "build",
                "install",
                "log",
                "runs",
                "__pycache__",
                "*.egg-info",
                ".pytest_cache",
                ".ruff_cache",
            ),
        )
        return
    for rel in files:
        src = ROOT / rel
        if not src.is_file():  # tracked but deleted in the working tree
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, target)


def _declared_console_scripts(source: Path) -> dict[str, str]:
    """name -> 'module:function' for the console scripts setup.py declares (setup.py is run)."""
    code = (
        "import json, setuptools\n"
        "from distutils.core import run_setup\n"
        "dist = run_setup('setup.py', stop_after='init')\n"
        "print(json.dumps((dist.entry_points or {}).get('console_scripts', [])))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=source,
        env=_clean_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    scripts = {}
    for line in json.loads(proc.stdout.strip().splitlines()[-1]):
        name, _, target = line.partition("=")
        scripts[name.strip()] = target.strip()
    return scripts


def _sourced_env(setup_script: Path) -> dict[str, str]:
    """The environment after ``. install/local_setup.sh`` (what a user of the install gets)."""
    proc = subprocess.run(
        ["sh", "-c", '. "$1" && env -0', "sh", str(setup_script)],
        cwd=setup_script.parent,
        env=_clean_env(),
        capture_output=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr.decode()
    env = {}
    for item in proc.stdout.decode().split("\0"):
        key, sep, value = item.partition("=")
        if sep:
            env[key] = value
    return env


@dataclass(frozen=True)
class Workspace:
    source: Path
    install: Path
    prefix: Path  # install/flexjoint
    site_packages: Path
    colcon_log: str  # log/latest_build/logger_all.log
    build_output: str
    declared_scripts: dict[str, str]
    env: dict[str, str]  # after sourcing install/local_setup.sh


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Workspace:
    ws = tmp_path_factory.mktemp("colcon_ws")
    source = ws / "src" / PACKAGE
    _copy_checkout(source)
    colcon = Path(sys.executable).with_name("colcon")
    assert colcon.is_file(), f"colcon is not installed next to {sys.executable}"
    env = _clean_env(COLCON_HOME=str(ws / "colcon_home"))  # ignore any user defaults.yaml
    common = [str(colcon), "--log-base", str(ws / "log")]
    build = subprocess.run(
        [
            *common,
            "build",
            "--base-paths",
            str(ws / "src"),
            "--build-base",
            str(ws / "build"),
            "--install-base",
            str(ws / "install"),
            "--event-handlers",
            "console_direct+",
        ],
        cwd=ws,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    output = build.stdout + build.stderr
    assert build.returncode == 0, f"colcon build failed:\n{output[-6000:]}"
    install = ws / "install"
    prefix = install / PACKAGE
    return Workspace(
        source=source,
        install=install,
        prefix=prefix,
        site_packages=prefix / "lib" / PY_DIR / "site-packages",
        colcon_log=(ws / "log" / "latest_build" / "logger_all.log").read_text(),
        build_output=output,
        declared_scripts=_declared_console_scripts(source),
        env=_sourced_env(install / "local_setup.sh"),
    )


# ---- the build ----------------------------------------------------------------------------------


def test_setuptools_is_the_pinned_jazzy_version() -> None:
    pins = dict(
        line.split("==", 1)
        for line in (ROOT / "requirements.txt").read_text().splitlines()
        if "==" in line and not line.lstrip().startswith("#")
    )
    assert pins.get("setuptools") == "68.1.2"
    assert metadata.version("setuptools") == pins["setuptools"]


def test_colcon_builds_one_ament_python_package(workspace: Workspace) -> None:
    found = re.findall(
        r"Package '([^']*)' with type '([^']*)' and name '([^']*)'", workspace.colcon_log
    )
    assert found == [(str(workspace.source), "ros.ament_python", PACKAGE)], found
    assert f"Finished <<< {PACKAGE}" in workspace.build_output
    # the ament_python build task (colcon-ros), not the plain python one, adds this hook
    assert (workspace.prefix / "share" / PACKAGE / "hook" / "ament_prefix_path.dsv").is_file()


def test_install_layout(workspace: Workspace) -> None:
    share = workspace.prefix / "share"
    marker = share / "ament_index" / "resource_index" / "packages" / PACKAGE
    assert marker.is_file()
    source_xml = (workspace.source / "package.xml").read_bytes()
    assert (share / PACKAGE / "package.xml").read_bytes() == source_xml
    shipped = share / PACKAGE / "config" / "paper.yaml"
    assert shipped.read_bytes() == (workspace.source / "config" / "paper.yaml").read_bytes()
    for name in sorted(p.name for p in (workspace.source / "config").glob("*.yaml")):
        assert (share / PACKAGE / "config" / name).is_file(), f"config/{name} not installed"


def test_launch_files_are_installed_and_resolve_in_the_install(workspace: Workspace) -> None:
    """``ros2 launch flexjoint paper.launch.xml`` looks in share/flexjoint/launch; there,
    ``$(find-pkg-share flexjoint)`` is the install's share directory (the ament index), for the
    parameter file and the included control.launch.xml."""
    launch_src = sorted(p.name for p in (workspace.source / "launch").glob("*.launch.xml"))
    assert launch_src == ["control.launch.xml", "paper.launch.xml"]
    share = workspace.prefix / "share" / PACKAGE
    for name in launch_src:
        installed = share / "launch" / name
        assert installed.read_bytes() == (workspace.source / "launch" / name).read_bytes()
    probe = (
        "import json\n"
        "from ament_index_python.packages import get_package_share_directory as share\n"
        "from flexjoint_tools.launch_xml import load_launch\n"
        f"nodes = load_launch(share({PACKAGE!r}) + '/launch/paper.launch.xml')\n"
        "print(json.dumps([[n.executable, n.params[0].file, n.source] for n in nodes]))"
    )
    proc = subprocess.run([sys.executable, "-c", probe], cwd=workspace.install,
                          env=workspace.env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    nodes = json.loads(proc.stdout)
    assert [n[0] for n in nodes] == ["simulator", "supervisor", "controller", "markers"]
    assert {n[1] for n in nodes} == {str(share / "config" / "paper.yaml")}
    assert nodes[1][2].startswith(str(share / "launch" / "control.launch.xml"))
    # every executable a launch file names is a console script of the install
    assert {n[0] for n in nodes} <= set(workspace.declared_scripts)


def test_every_package_file_is_installed(workspace: Workspace) -> None:
    """A module missing from the install (e.g. a package dir without __init__.py, or a data file
    not declared as package_data) would still load in a dev venv through the editable install,
    so compare the file sets directly."""
    missing = []
    for top in TOP_LEVEL:
        for src in sorted(p for p in (workspace.source / top).rglob("*") if p.is_file()):
            rel = src.relative_to(workspace.source)
            if "__pycache__" in rel.parts or rel.suffix in (".pyc", ".pyo"):
                continue
            if not (workspace.site_packages / rel).is_file():
                missing.append(str(rel))
    assert not missing, f"not installed by colcon: {missing}"


def test_colcon_setup_script_environment(workspace: Workspace) -> None:
    env = workspace.env
    assert env.get("AMENT_PREFIX_PATH", "").split(os.pathsep)[0] == str(workspace.prefix)
    assert env.get("PYTHONPATH", "").split(os.pathsep)[0] == str(workspace.site_packages)
    probe = (
        "import json, importlib, importlib.metadata as m\n"
        f"mods = {{n: importlib.import_module(n).__file__ for n in {TOP_LEVEL!r}}}\n"
        f"dist = m.distribution({PACKAGE!r})\n"
        "print(json.dumps({'mods': mods, 'dist': str(dist._path),"
        " 'scripts': sorted(e.name for e in dist.entry_points if e.group == 'console_scripts')}))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=workspace.install,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    found = json.loads(proc.stdout)
    for name, file in found["mods"].items():
        assert Path(file).is_relative_to(workspace.site_packages), (name, file)
    # the console-script wrappers load their entry point from this distribution
    assert Path(found["dist"]).is_relative_to(workspace.site_packages), found["dist"]
    assert found["scripts"] == sorted(workspace.declared_scripts)


def test_built_metadata_declares_the_setup_py_console_scripts(workspace: Workspace) -> None:
    declared = workspace.declared_scripts
    assert declared, "setup.py declares no console_scripts"
    (egg_info,) = workspace.site_packages.glob(f"{PACKAGE}-*.egg-info")
    parser = configparser.ConfigParser()
    parser.read(egg_info / "entry_points.txt")
    built = {k: v.strip() for k, v in parser["console_scripts"].items()}
    assert built == declared
    version = ET.parse(workspace.source / "package.xml").getroot().findtext("version")
    py = f"{sys.version_info.major}.{sys.version_info.minor}"
    assert egg_info.name == f"{PACKAGE}-{version}-py{py}.egg-info"


def _ros2_run_resolve(package: str, executable: str) -> Path:
    """``ros2 run``'s lookup: the package's ament prefix, then ``lib/<package>/<executable>``."""
    from ament_index_python.packages import get_package_prefix

    path = Path(get_package_prefix(package)) / "lib" / package / executable
    assert path.is_file(), f"ros2 run {package} {executable}: no executable at {path}"
    assert os.access(path, os.X_OK), f"{path} is not executable"
    return path


def test_ros2_run_resolves_and_runs_every_console_script(
    workspace: Workspace, monkeypatch: pytest.MonkeyPatch, subtests
) -> None:
    monkeypatch.setenv("AMENT_PREFIX_PATH", workspace.env["AMENT_PREFIX_PATH"])
    scripts = sorted(workspace.declared_scripts)
    assert scripts
    resolved = {name: _ros2_run_resolve(PACKAGE, name) for name in scripts}
    for path in resolved.values():
        assert path.parent == workspace.prefix / "lib" / PACKAGE

    def run_help(path: Path) -> subprocess.CompletedProcess[str]:
        try:
            return subprocess.run(
                [str(path), "--help"],
                cwd=workspace.install,
                env=workspace.env,
                stdin=subprocess.DEVNULL,
                capture_output=True,
                text=True,
                timeout=45,
            )
        except subprocess.TimeoutExpired as exc:
            return subprocess.CompletedProcess(exc.cmd, -1, str(exc.stdout), f"timeout: {exc}")

    with ThreadPoolExecutor(max_workers=4) as pool:
        results = dict(zip(scripts, pool.map(run_help, resolved.values()), strict=True))
    for name in scripts:
        with subtests.test(msg=f"{name} --help"):
            proc = results[name]
            detail = f"{name} --help -> {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
            assert proc.returncode == 0, detail
            assert "usage" in proc.stdout.lower(), detail


# ---- package.xml --------------------------------------------------------------------------------


def test_package_xml_contract() -> None:
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.tag == "package"
    assert root.get("format") == "3"
    assert root.findtext("name") == PACKAGE
    assert [e.text for e in root.findall("export/build_type")] == ["ament_python"]
    exec_depends = {e.text.strip() for e in root.findall("exec_depend")}
    exec_depends |= {e.text.strip() for e in root.findall("depend")}
    missing = REQUIRED_EXEC_DEPENDS - exec_depends
    assert not missing, f"package.xml lacks exec_depend on {sorted(missing)}"
    assert (ROOT / "resource" / PACKAGE).is_file()


def test_package_xml_is_valid_for_catkin_pkg() -> None:
    """colcon-ros reads package.xml with catkin_pkg: it must validate (format 3 rules)."""
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(ROOT / "package.xml"))
    pkg.validate()
    assert pkg.package_format == 3
    assert pkg.name == PACKAGE
    assert {d.name for d in pkg.exec_depends} >= REQUIRED_EXEC_DEPENDS


# ---- test-run isolation (Makefile + conftest) ---------------------------------------------------


def _make(*args: str, **env: str) -> str:
    outer_make = ("MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKEOVERRIDES")
    base = {k: v for k, v in os.environ.items() if not k.startswith("ROS_") and k not in outer_make}
    base.update(env)
    proc = subprocess.run(
        ["make", "-s", "--no-print-directory", "-C", str(ROOT), *args],
        env=base,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def _make_ros_env(*args: str, **env: str) -> dict[str, str]:
    return dict(item.split("=", 1) for item in _make("ros-env", *args, **env).split())


@pytest.mark.parametrize("changed", ["requirements.txt", "setup.py", "setup.cfg", "package.xml"])
def test_make_test_refreshes_the_venv_when_packaging_changes(changed: str, tmp_path: Path) -> None:
    """``make -n -W FILE test``: what ``make test`` would run were FILE just edited, against an
    up-to-date install stamp (a stand-in dated an hour ahead, whatever the real .venv's state)."""
    stamp = tmp_path / "installed"
    stamp.touch()
    ahead = time.time() + 3600
    os.utime(stamp, (ahead, ahead))
    assert "pip install" not in _make("-n", "-W", ".gitignore", "test", f"STAMP={stamp}")
    lines = _make("-n", "-W", changed, "test", f"STAMP={stamp}").splitlines()

    def first(fragment: str) -> int:
        hits = [i for i, line in enumerate(lines) if fragment in line]
        assert hits, (
            f"`make test` after editing {changed} does not run {fragment!r}:\n" + "\n".join(lines)
        )
        return hits[0]

    assert first("-r requirements.txt") < first("-e .") < first("pytest")


@pytest.mark.parametrize("seed", [0, 1, 100, 101, 117, 118, 119, 4242, 32768])
def test_makefile_domain_mapping_matches_conftest(seed: int) -> None:
    got = _make_ros_env(f"ROS_DOMAIN_SEED={seed}")
    assert int(got["ROS_DOMAIN_ID"]) == domain_from_seed(seed)
    assert got["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_makefile_domain_default_and_override() -> None:
    derived = _make_ros_env()
    assert int(derived["ROS_DOMAIN_ID"]) in VALID_DOMAIN_IDS
    explicit = _make_ros_env(ROS_DOMAIN_ID="42", ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    assert explicit == {"ROS_DOMAIN_ID": "42", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def test_valid_domain_ids() -> None:
    assert len(VALID_DOMAIN_IDS) == len(set(VALID_DOMAIN_IDS)) == 119
    assert all(1 <= d <= 101 or 215 <= d <= 232 for d in VALID_DOMAIN_IDS)
    assert {domain_from_seed(s) for s in range(119)} == set(VALID_DOMAIN_IDS)


def test_session_domain_is_claimed() -> None:
    assert os.environ["ROS_DOMAIN_ID"] == str(SESSION_DOMAIN_ID)
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert SESSION_DOMAIN_ID in VALID_DOMAIN_IDS
    # another run on this machine cannot get it
    other = DomainPool()
    got = other.claim(SESSION_DOMAIN_ID)
    try:
        assert got != SESSION_DOMAIN_ID
    finally:
        other.release(got)


def test_domain_pool_distinct_and_skips_ids_held_elsewhere(tmp_path: Path) -> None:
    ours, theirs = DomainPool(tmp_path), DomainPool(tmp_path)  # flock: per open file
    first = ours.claim(1)
    assert first == 1
    assert theirs.claim(1) == 2  # 1 is held by "another run"
    seen = [first]
    for _ in range(5):  # successive claims (each released after use) never repeat
        d = ours.claim()
        ours.release(d)
        seen.append(d)
    assert len(set(seen)) == len(seen)
    assert 2 not in seen
    ours.release(first)
    assert theirs.claim(1) == 1  # released IDs are free again


def test_domain_pool_exhaustion(tmp_path: Path) -> None:
    pool = DomainPool(tmp_path)
    got = {pool.claim() for _ in VALID_DOMAIN_IDS}
    assert got == set(VALID_DOMAIN_IDS)
    with pytest.raises(RuntimeError, match="in use"):
        DomainPool(tmp_path).claim()
    pool.release(101)
    assert DomainPool(tmp_path).claim() == 101


def test_ros_domain_id_fixture_reaches_rclpy(ros_domain_id: int) -> None:
    assert ros_domain_id in VALID_DOMAIN_IDS
    assert ros_domain_id != SESSION_DOMAIN_ID
    assert os.environ["ROS_DOMAIN_ID"] == str(ros_domain_id)
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        assert context.get_domain_id() == ros_domain_id
    finally:
        rclpy.shutdown(context=context)
