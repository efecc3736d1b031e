"""``flexjoint view BAG`` (flexjoint_tools/view.py): the foxglove-sdk WebSocket server, driven
by a real WebSocket client (``websockets``) speaking the Foxglove protocol: it advertises the
bag's topics with their ros2msg schemas, plays the recorded bytes in order with their log
times once a client subscribes, gives a late subscriber of a latched topic (robot_description)
its message (during the playback or the linger after it), and ends on SIGINT with exit status
0; a directory that is no bag is a one-line error, 2. No DDS: the bag is written here with
BagWriter (robot_description, arm_markers)."""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
from pathlib import Path

from flexjoint_bag import BagReader, BagWriter, QosProfile
from flexjoint_common import msgdefs
from flexjoint_common.arm_markers import arm_markers
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.msgdefs.cdr import encode_string
from flexjoint_common.msgdefs.marker_cdr import MARKER_ARRAY, encode_marker_array
from flexjoint_common.urdf import arm_urdf
from flexjoint_control.config import load_control_config

ROOT = Path(__file__).resolve().parents[1]
N = 30  # arrays, 20 ms apart: 0.6 s of bag


def _bag(path: Path) -> tuple[bytes, list[tuple[int, bytes]]]:
    cfg = load_control_config(ROOT / "config" / "paper.yaml")
    planes = HalfPlaneSet.from_params(cfg.constraints)
    urdf = encode_string(arm_urdf(cfg.arm))
    arrays = []
    with BagWriter(path) as w:
        latched = QosProfile(durability="transient_local", depth=1)  # as robot_state_publisher
        w.create_topic("robot_description", "std_msgs/msg/String", qos=latched)
        w.create_topic("arm_markers", MARKER_ARRAY)
        t0 = 1_000_000_000
        w.write("robot_description", urdf, t0)
        for k in range(N):
            t = t0 + k * 20_000_000
            data = encode_marker_array(arm_markers(cfg.arm, planes, (1.5 - 0.01 * k, -0.9), t))
            w.write("arm_markers", data, t)
            arrays.append((t, data))
    return urdf, arrays


def _view(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "flexjoint_tools.cli", "view", *args], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def test_view_serves_a_bag_to_a_websocket_client(tmp_path: Path) -> None:
    from websockets.sync.client import connect

    urdf, arrays = _bag(tmp_path / "bag")
    assert BagReader(tmp_path / "bag").complete
    # the linger keeps the server up (answering the late subscriber) however slow the machine
    proc = _view(str(tmp_path / "bag"), "--port", "0", "--rate", "2", "--linger", "60")
    try:
        line = proc.stdout.readline()
        assert "ws://127.0.0.1:" in line, line + proc.stderr.read()
        port = int(line.split("ws://127.0.0.1:")[1].split()[0])
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                     open_timeout=30) as ws:  # fmt: skip
            info = json.loads(ws.recv(timeout=30))
            assert info["op"] == "serverInfo" and "time" in info["capabilities"]
            advertised = {}
            while len(advertised) < 2:
                msg = json.loads(ws.recv(timeout=30))
                if msg["op"] == "advertise":
                    advertised.update({c["topic"]: c for c in msg["channels"]})
            for topic, type_name in (("/arm_markers", MARKER_ARRAY),
                                     ("/robot_description", "std_msgs/msg/String")):  # fmt: skip
                c = advertised[topic]
                assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == (
                    "cdr", type_name, "ros2msg")
                assert c["schema"] == msgdefs.schema_text(type_name)
            # arm_markers first: playback starts; robot_description, played already, later
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": advertised["/arm_markers"]["id"]}]}))  # fmt: skip
            got: dict[int, list[tuple[int, bytes]]] = {1: [], 2: []}
            while len(got[1]) < N or not got[2]:
                frame = ws.recv(timeout=30)
                if isinstance(frame, str):
                    continue
                if frame[0] == 2:  # time (the bag's, broadcast)
                    assert struct.unpack_from("<Q", frame, 1)[0] >= arrays[0][0]
                    continue
                assert frame[0] == 1  # message data
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                got[sub].append((log_time, bytes(frame[13:])))
                if sub == 1 and len(got[1]) == 1:
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": 2, "channelId": advertised["/robot_description"]["id"]}]}))
        assert got[1] == arrays  # every array, in order, the recorded bytes and log times
        assert got[2] == [(1_000_000_000, urdf)]
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert f"{N + 1} messages served" in out and "Traceback" not in err


def test_view_of_no_bag_is_a_one_line_error(tmp_path: Path) -> None:
    proc = _view(str(tmp_path), "--port", "0")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert len(err.strip().splitlines()) == 1 and "flexjoint view" in err
    assert "Traceback" not in err + out
