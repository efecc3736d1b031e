"""The middleware settings every flexjoint process starts rclpy with (flexjoint_common.ros.env)."""

from __future__ import annotations

import os
import subprocess
import sys

from flexjoint_common.ros.env import NODE_DEFAULTS, TOOL_DEFAULTS, apply_defaults


def test_defaults_fill_only_what_the_environment_leaves_unset() -> None:
    env = {"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"}
    assert apply_defaults(TOOL_DEFAULTS, env) == {
        "RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS",  # the user's choice wins
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
    }
    env = {}
    assert apply_defaults(NODE_DEFAULTS, env) == {"RMW_FASTRTPS_PUBLICATION_MODE": "SYNCHRONOUS"}
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE" not in env  # the nodes leave discovery alone


def test_init_ros_applies_them_before_rclpy_starts() -> None:
    """In a fresh process, as a node starts: the variable is in the environment rmw reads."""
    script = (
        "import os\n"
        "from flexjoint_common.ros.signals import init_ros\n"
        "init_ros(['probe'])\n"
        "import rclpy\n"
        "print(os.environ['RMW_FASTRTPS_PUBLICATION_MODE'])\n"
        "rclpy.shutdown()\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "RMW_FASTRTPS_PUBLICATION_MODE"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, check=True, timeout=60)  # fmt: skip
    assert out.stdout.strip() == "SYNCHRONOUS"


def test_a_teardown_that_hangs_with_the_gil_held_still_ends_the_process() -> None:
    """bound_teardown: a C call that never returns and holds the GIL (libc's sleep through
    ctypes.PyDLL, as a deadlocked middleware teardown) cannot keep the process alive past the
    grace; its stack is written to stderr, the exit status is 1."""
    import time

    code = ("from flexjoint_common.ros.signals import bound_teardown\n"
            "import ctypes\n"
            "bound_teardown(0.5)\n"
            "ctypes.PyDLL(None).sleep(60)\n")  # fmt: skip
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=30)  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    assert time.monotonic() - t0 < 30 and "Timeout" in proc.stderr, proc.stderr
