"""ament_python package `flexjoint`: the packages flexjoint_common, flexjoint_bag, flexjoint_sim,
flexjoint_control and flexjoint_tools."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "flexjoint"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.xml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="flexjoint maintainers",
    maintainer_email="maintainers@users.noreply.flexjoint.example",
    description="Flexible-joint complementarity arm: Moreau-Jean simulator and passivity-based "
    "switching controller (Morarescu & Brogliato) as ROS 2 nodes.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "flexjoint = flexjoint_tools.cli:main",
            "simulator = flexjoint_sim.nodes.simulator:main",
            "controller = flexjoint_control.nodes.controller:main",
            "supervisor = flexjoint_control.nodes.supervisor:main",
            "replay = flexjoint_tools.nodes.replay:main",
            "markers = flexjoint_tools.nodes.markers:main",
        ],
    },
)
