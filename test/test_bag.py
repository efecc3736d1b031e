"""rosbag2 MCAP bag I/O without ROS (flexjoint_bag.bag), checked against independent readers.

What is a bag is decided by others' code: rosbags (``rosbags.rosbag2.Reader`` with the ROS 2
Jazzy typestore), the ``mcap`` library (``make_reader``, ``StreamReader`` validating CRCs),
mcap_ros2's decoder and encoder, rclpy's serializer, and the installed packages' type description
``.json`` files. Crash tests kill a real writer process with SIGKILL.
"""

from __future__ import annotations

import dataclasses
import json
import mmap
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2._dynamic import serialize_dynamic
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from flexjoint_bag import (
    BagError,
    BagReader,
    BagWriter,
    QosProfile,
    offered_qos,
    repair,
)
from flexjoint_common import contract, msgdefs
from flexjoint_common.msgdefs import cdr

ROOT = Path(__file__).resolve().parents[1]
SHARE = Path(sys.prefix) / "share"  # where the ROS wheels install share/<pkg>/msg/*.json
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
NS = 1_000_000_000
NAMES = ["joint1", "joint2"]


# ---- helpers ------------------------------------------------------------------------------------


def plain(obj: Any) -> Any:
    """A decoded message (rosbags dataclass, mcap_ros2 object) as dicts, lists and scalars."""
    if dataclasses.is_dataclass(obj):
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if f.name != "__msgtype__" and not f.name.isupper()}  # constants: not fields
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [plain(x) for x in obj]
    slots = getattr(type(obj), "__slots__", None)
    if slots and not isinstance(obj, (str, bytes, int, float)):
        return {k: plain(getattr(obj, k)) for k in slots}
    return obj


def absolute(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


def header(stamp_ns: int, frame_id: str = "") -> dict:
    return {"stamp": {"sec": stamp_ns // NS, "nanosec": stamp_ns % NS}, "frame_id": frame_id}


def joint_state(stamp_ns: int, names: list[str], pos, vel, eff) -> dict:
    return {"header": header(stamp_ns), "name": list(names), "position": list(pos),
            "velocity": list(vel), "effort": list(eff)}  # fmt: skip


def contract_messages(n: int = 40) -> list[tuple[str, int, int, dict]]:
    """(topic, log_ns, publish_ns, full message dict) for every contract topic, interleaved as
    a 1 kHz run publishes them: publish time = header stamp (log time where there is none), log
    times strictly increasing after the stamp (so every reader's order is the write order)."""
    rng = np.random.default_rng(7)
    out = []
    for k in range(n):
        t = 5 * NS + k * 1_000_000  # sample stamp
        q, dq, tau = rng.normal(size=2), rng.normal(size=2), rng.normal(size=2)
        step: list[tuple[str, bool, dict]] = [  # (topic, stamped, message)
            ("joint_states", True, joint_state(t, NAMES, q, dq, tau)),
            ("motor_states", True, joint_state(t, NAMES, q + 0.1, dq, tau)),
            ("constraint_states", True,
             joint_state(t, ["floor", "wall"], rng.random(2), dq, [0.0, 12.5 * k])),
            ("contact_wrench", True, {
                "header": header(t, "world"),
                "wrench": {"force": {"x": -float(k), "y": 0.5, "z": 0.0},
                           "torque": {"x": 0.0, "y": 0.0, "z": 0.0}}}),
            ("/clock", False, {"clock": header(t)["stamp"]}),
            ("motor_command", True, joint_state(t, NAMES, [], [], tau * 10)),
            ("lyapunov", False, {"data": float(q @ q)}),
            ("ee_reference", True, {"header": header(t, "world"),
                                    "point": {"x": float(q[0]), "y": float(q[1]), "z": 0.0}}),
            ("ee_nominal", True, {"header": header(t, "world"),
                                  "point": {"x": float(q[1]), "y": float(q[0]), "z": 0.0}}),
        ]  # fmt: skip
        if k % 20 == 0:
            step.append(("task_phase", False, {"data": json.dumps(
                {"cycle": k // 20, "phase": "free", "active": [], "stamp": t / NS})}))
            step.append(("diagnostics", True, {"header": header(t), "status": [{
                "level": 0, "name": "arm", "message": "ok", "hardware_id": "flexjoint_sim",
                "values": [{"key": "state", "value": "running"},
                           {"key": "rate_hz", "value": "1000.0"}]}]}))  # fmt: skip
        for i, (topic, stamped, msg) in enumerate(step):
            log = t + 100_000 + 10_000 * i  # receive time
            out.append((topic, log, t if stamped else log, msg))
    return out


def write_contract_bag(path: Path, messages: list, **kwargs: Any) -> None:
    with BagWriter(path, **kwargs) as writer:
        for topic, type_name in contract.TOPIC_TYPES.items():
            writer.create_topic(topic, type_name)
        for i, (topic, log, pub, msg) in enumerate(messages):
            if i % 2:  # half through write_msg (mapping -> CDR), half as raw CDR bytes
                writer.write_msg(topic, msg, log)
            else:
                writer.write(topic, cdr.encode_message(contract.TOPIC_TYPES[topic], msg), log, pub)


def read_with_rosbags(path: Path) -> list[tuple[str, int, dict]]:
    with RosbagsReader(path) as reader:
        return [(conn.topic, t, plain(TYPESTORE.deserialize_cdr(raw, conn.msgtype)))
                for conn, t, raw in reader.messages()]  # fmt: skip


def share_hash(type_name: str) -> str:
    pkg, _, name = type_name.split("/")
    doc = json.loads((SHARE / pkg / "msg" / f"{name}.json").read_text())
    return next(h["hash_string"] for h in doc["type_hashes"] if h["type_name"] == type_name)


def metadata(path: Path) -> dict:
    return yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


# ---- round trip ---------------------------------------------------------------------------------


def test_every_contract_topic_round_trips_through_rosbags_and_bagreader(tmp_path: Path) -> None:
    messages = contract_messages()
    bag = tmp_path / "run"
    write_contract_bag(bag, messages)

    expected = [(absolute(topic), log, msg) for topic, log, _, msg in messages]
    assert read_with_rosbags(bag) == expected

    reader = BagReader(bag)
    assert reader.complete and reader.problem == ""
    got = list(reader.messages())
    assert [(m.topic, m.log_time_ns, plain(m.msg)) for m in got] == expected
    # publish_time: the header stamp where there is one, else what the writer was given
    assert [m.publish_time_ns for m in got] == [pub for _, _, pub, _ in messages]
    raw = list(reader.messages("joint_states", raw=True))
    assert [m.msg for m in raw] == [cdr.encode_message(contract.TOPIC_TYPES["joint_states"], msg)
                                    for t, _, _, msg in messages if t == "joint_states"]
    assert set(reader.topics) == {absolute(t) for t in contract.TOPIC_TYPES}
    for topic, type_name in contract.TOPIC_TYPES.items():
        info = reader.topics[absolute(topic)]
        assert info.type == type_name
        assert info.count == sum(1 for t, *_ in messages if t == topic)
        assert info.qos == offered_qos(topic)
        assert info.type_hash == share_hash(type_name)
    # the .mcap file alone reads the same
    assert [m[:3] for m in BagReader(bag / "run_0.mcap").messages()] == [m[:3] for m in got]


def test_metadata_yaml_is_rosbag2_version_9(tmp_path: Path) -> None:
    messages = contract_messages()
    bag = tmp_path / "run"
    write_contract_bag(bag, messages, custom_data={"config": "paper.yaml"})
    meta = metadata(bag)
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert meta["ros_distro"] == "jazzy"
    assert meta["relative_file_paths"] == ["run_0.mcap"]
    assert meta["custom_data"] == {"config": "paper.yaml"}
    logs = [log for _, log, _, _ in messages]
    assert meta["message_count"] == len(messages)
    assert meta["starting_time"]["nanoseconds_since_epoch"] == min(logs)
    assert meta["duration"]["nanoseconds"] == max(logs) - min(logs)
    assert meta["files"] == [{
        "path": "run_0.mcap", "starting_time": {"nanoseconds_since_epoch": min(logs)},
        "duration": {"nanoseconds": max(logs) - min(logs)}, "message_count": len(messages)}]
    by_topic = {e["topic_metadata"]["name"]: e for e in meta["topics_with_message_count"]}
    assert set(by_topic) == {absolute(t) for t in contract.TOPIC_TYPES}
    for topic, type_name in contract.TOPIC_TYPES.items():
        entry = by_topic[absolute(topic)]
        tm = entry["topic_metadata"]
        assert entry["message_count"] == sum(1 for t, *_ in messages if t == topic)
        assert tm["type"] == type_name and tm["serialization_format"] == "cdr"
        assert tm["type_description_hash"] == share_hash(type_name)
        (qos,) = parse_qos(tm["offered_qos_profiles"])  # rosbags' v9 parser
        latched = topic == "task_phase"
        assert qos.history.name == "KEEP_LAST" and qos.depth == (1 if latched else 10)
        assert qos.reliability.name == "RELIABLE"
        assert qos.durability.name == ("TRANSIENT_LOCAL" if latched else "VOLATILE")
    # rosbags reads the same counts and start from metadata.yaml
    with RosbagsReader(bag) as reader:
        assert reader.message_count == len(messages)
        assert reader.start_time == min(logs)
        assert {c.topic: c.msgcount for c in reader.connections} == {
            t: e["message_count"] for t, e in by_topic.items()}


def test_mcap_file_is_ros2_profile_with_ros2msg_schemas(tmp_path: Path) -> None:
    bag = tmp_path / "run"
    write_contract_bag(bag, contract_messages(5))
    mcap_path = bag / "run_0.mcap"
    with open(mcap_path, "rb") as fh:
        records = list(StreamReader(fh, validate_crcs=True).records)  # chunk + data CRCs checked
    (head,) = [r for r in records if type(r).__name__ == "Header"]
    assert head.profile == "ros2"
    with open(mcap_path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 5 * 9 + 2
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == {absolute(t) for t in contract.TOPIC_TYPES}
        meta = {e["topic_metadata"]["name"]: e["topic_metadata"]
                for e in metadata(bag)["topics_with_message_count"]}  # fmt: skip
        for topic, channel in by_topic.items():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "cdr"
            assert schema.encoding == "ros2msg" and schema.name == meta[topic]["type"]
            assert schema.data.decode() == msgdefs.schema_text(schema.name)
            # channel metadata: the same QoS as metadata.yaml, as a YAML string; the type hash
            assert parse_qos(channel.metadata["offered_qos_profiles"]) == parse_qos(
                meta[topic]["offered_qos_profiles"])
            assert channel.metadata["topic_type_hash"] == meta[topic]["type_description_hash"]
        (rosbag2_record,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert yaml.safe_load(rosbag2_record.metadata["serialized_metadata"]) == metadata(bag)


def test_schema_text_is_rosbag2_concatenation() -> None:
    text = msgdefs.schema_text("diagnostic_msgs/msg/DiagnosticArray")
    parts = text.split("\n" + "=" * 80 + "\n")
    assert parts[0] == (SHARE / "diagnostic_msgs/msg/DiagnosticArray.msg").read_text()
    # dependencies sorted, depth first, each once: DiagnosticStatus -> KeyValue, then Header -> Time
    heads = [p.partition("\n")[0] for p in parts[1:]]
    assert heads == ["MSG: diagnostic_msgs/DiagnosticStatus", "MSG: diagnostic_msgs/KeyValue",
                     "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]  # fmt: skip
    for head, part in zip(heads, parts[1:], strict=True):
        pkg, name = head.removeprefix("MSG: ").split("/")
        assert part.partition("\n")[2] == (SHARE / pkg / "msg" / f"{name}.msg").read_text()


def test_vendored_definitions_match_installed_packages() -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "gen_msgdefs.py"), "--check"],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    for type_name in msgdefs.vendored_types():
        assert msgdefs.type_hash(type_name) == share_hash(type_name)
    # further types: from installed share (not vendored), and RIHS01 computed from definitions
    assert "nav_msgs/msg/Odometry" not in msgdefs.vendored_types()
    assert msgdefs.type_hash("nav_msgs/msg/Odometry") == share_hash("nav_msgs/msg/Odometry")
    for type_name in ("sensor_msgs/msg/JointState", "nav_msgs/msg/Odometry"):
        assert msgdefs._computed_hash(type_name) == share_hash(type_name)
    with pytest.raises(msgdefs.MsgDefError, match="no message definition for nope_msgs/msg/X"):
        msgdefs.schema_text("nope_msgs/msg/X")


# ---- CDR encoders -------------------------------------------------------------------------------

FAST_CASES: list[tuple[str, dict]] = [
    ("sensor_msgs/msg/JointState",
     joint_state(5 * NS + 7, NAMES, [1.5, -0.9], [0.1, 0.2], [3.0, 4.0])),
    ("sensor_msgs/msg/JointState", joint_state(0, [], [], [], [])),
    ("sensor_msgs/msg/JointState", joint_state(-3 * NS + 1, ["a"], [], [2.0], [])),
    ("sensor_msgs/msg/JointState", {
        **joint_state(12, ["ελατήριο", "j_2_long_name"], [1e300], [], [-0.0, 1.0, 2.0]),
        "header": header(12, "w")}),
    ("geometry_msgs/msg/WrenchStamped", {"header": header(3 * NS, "world"), "wrench": {
        "force": {"x": 1.0, "y": -2.0, "z": 3.0}, "torque": {"x": 4.0, "y": 5.0, "z": 6.0}}}),
    ("geometry_msgs/msg/WrenchStamped", {"header": header(1, "abc"), "wrench": {
        "force": {"x": 0.0, "y": 0.0, "z": 0.0}, "torque": {"x": 0.0, "y": 0.0, "z": 0.0}}}),
    ("geometry_msgs/msg/PointStamped", {"header": header(9, "world"),
                                        "point": {"x": 0.7, "y": 0.25, "z": -1.0}}),
    ("geometry_msgs/msg/PointStamped", {"header": header(9, ""),
                                        "point": {"x": 0.0, "y": 0.0, "z": 0.0}}),
    ("std_msgs/msg/Float64", {"data": 123.456}),
    ("std_msgs/msg/String", {"data": '{"cycle": 1, "phase": "impact"}'}),
    ("std_msgs/msg/String", {"data": ""}),
    ("rosgraph_msgs/msg/Clock", {"clock": {"sec": 60, "nanosec": 999_999_999}}),
    ("diagnostic_msgs/msg/DiagnosticArray", {"header": header(NS, "x"), "status": [
        {"level": 2, "name": "arm", "message": "fault", "hardware_id": "",
         "values": [{"key": "state", "value": "fault"}, {"key": "k", "value": ""}]},
        {"level": 0, "name": "b", "message": "", "hardware_id": "hw", "values": []}]}),
]  # fmt: skip


def mcap_ros2_encode(type_name: str, msg: dict) -> bytes:
    encoders = serialize_dynamic(type_name, msgdefs.schema_text(type_name))
    return encoders[type_name](msg)


# mcap_ros2 encodes builtin_interfaces/Time.sec as uint32: negative stamps only against rclpy
@pytest.mark.parametrize(("type_name", "msg"), [
    c for c in FAST_CASES if c[1].get("header", {}).get("stamp", {}).get("sec", 0) >= 0])
def test_fast_encoders_equal_mcap_ros2_byte_for_byte(type_name: str, msg: dict) -> None:
    ours = cdr.encode_message(type_name, msg)
    assert ours == mcap_ros2_encode(type_name, msg)
    assert plain(TYPESTORE.deserialize_cdr(ours, type_name)) == msg


def test_block_encoders_equal_single_message_encoders() -> None:
    rng = np.random.default_rng(3)
    n = 50
    stamps = np.sort(rng.integers(0, 100 * NS, n))
    a, b, c = rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), rng.normal(size=(n, 3))
    blocks = {
        "js": cdr.encode_joint_state_block(stamps, "", NAMES, a, b, a + b),
        "cmd": cdr.encode_joint_state_block(stamps, "", NAMES, effort=b),
        "wrench": cdr.encode_wrench_stamped_block(stamps, "world", c),
        "point": cdr.encode_point_stamped_block(stamps, "world", c),
        "f64": cdr.encode_float64_block(c[:, 0]),
        "clock": cdr.encode_clock_block(stamps),
    }
    for k in range(n):
        s = int(stamps[k])
        single = {
            "js": cdr.encode_joint_state(s, "", NAMES, a[k], b[k], a[k] + b[k]),
            "cmd": cdr.encode_joint_state(s, "", NAMES, effort=b[k]),
            "wrench": cdr.encode_wrench_stamped(s, "world", c[k]),
            "point": cdr.encode_point_stamped(s, "world", c[k]),
            "f64": cdr.encode_float64(float(c[k, 0])),
            "clock": cdr.encode_clock(s),
        }
        for key, data in single.items():
            assert blocks[key][k].tobytes() == data, (key, k)


def _padding(type_name: str, data: bytes) -> set[int]:
    """Byte positions of CDR alignment padding in ``data``, found by walking the message with
    its .msg definition (an independent reading of the XCDR1 rules)."""
    pad: set[int] = set()
    pos = 4
    sizes = {"float64": 8, "int64": 8, "uint64": 8, "float32": 4, "int32": 4, "uint32": 4,
             "int16": 2, "uint16": 2, "int8": 1, "uint8": 1, "byte": 1, "char": 1,
             "bool": 1}  # fmt: skip

    def align(n: int) -> None:
        nonlocal pos
        while (pos - 4) % n:
            pad.add(pos)
            pos += 1

    def walk(typ: str, pkg: str) -> None:
        nonlocal pos
        base, _, seq = typ.partition("[")
        if seq:
            align(4)
            (count,) = struct.unpack_from("<I", data, pos)
            pos += 4
            for _ in range(count):
                walk(base, pkg)
            return
        if base == "string":
            align(4)
            (n,) = struct.unpack_from("<I", data, pos)
            pos += 4 + n
        elif base in sizes:
            align(sizes[base])
            pos += sizes[base]
        else:
            full = base if "/" in base else f"{pkg}/{base}"
            name = f"{full.split('/')[0]}/msg/{full.split('/')[-1]}"
            for line in msgdefs.definition(name).splitlines():
                words = line.partition("#")[0].split()
                if len(words) >= 2 and "=" not in line.partition("#")[0]:
                    walk(words[0], name.split("/")[0])

    walk(type_name, type_name.split("/")[0])
    assert pos == len(data)
    return pad


def ros_message(type_name: str, data: dict) -> Any:
    """The rclpy message of ``type_name`` with the fields of ``data`` (nested dicts)."""
    import importlib

    pkg, _, name = type_name.split("/")
    cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
    msg = cls()
    for field, field_type in cls.get_fields_and_field_types().items():
        if field not in data:
            continue
        value = data[field]
        inner = field_type.removeprefix("sequence<").removesuffix(">")
        if "/" in inner:
            sub = inner.replace("/", "/msg/")
            if field_type.startswith("sequence<"):
                value = [ros_message(sub, v) for v in value]
            else:
                value = ros_message(sub, value)
        elif inner == "octet":
            value = bytes([value])
        setattr(msg, field, value)
    return msg


@pytest.mark.parametrize(("type_name", "msg"), FAST_CASES)
def test_fast_encoders_equal_rclpy_serialize_message(type_name: str, msg: dict) -> None:
    """Against the real rclpy serializer (Fast CDR). rclpy leaves its alignment padding
    uninitialised and returns a few bytes past the message, so those bytes are not compared;
    every data byte is, and rclpy must deserialize our bytes to the same message."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message, serialize_message

    ros_msg = ros_message(type_name, msg)
    cls = type(ros_msg)
    ours = cdr.encode_message(type_name, msg)
    theirs = serialize_message(ros_msg)
    assert len(theirs) >= len(ours)
    padding = _padding(type_name, ours)
    assert all(ours[i] == 0 for i in padding)
    assert [i for i in range(len(ours)) if i not in padding and ours[i] != theirs[i]] == []
    assert deserialize_message(ours, cls) == ros_msg
    assert cdr.encode_message(type_name, ros_msg) == ours  # rclpy message objects as input
    if type_name in ("std_msgs/msg/String", "diagnostic_msgs/msg/DiagnosticArray"):
        return
    # the columnar decoder reads what rclpy wrote (a recorder forwards those bytes)
    columns = cdr.decode_block(type_name, np.frombuffer(theirs, np.uint8)[None, :])
    stamp = msg.get("header", msg.get("clock", {})).get("stamp", msg.get("clock"))
    if stamp is not None:
        assert columns["stamp_ns"].tolist() == [stamp["sec"] * NS + stamp["nanosec"]]
    if type_name == "sensor_msgs/msg/JointState":
        assert columns["name"] == tuple(msg["name"])
        for field in ("position", "velocity", "effort"):
            assert columns[field].tolist() == [msg[field]]
    elif type_name == "geometry_msgs/msg/PointStamped":
        assert columns["point"].tolist() == [[msg["point"][c] for c in "xyz"]]
    elif type_name == "geometry_msgs/msg/WrenchStamped":
        for field in ("force", "torque"):
            assert columns[field].tolist() == [[msg["wrench"][field][c] for c in "xyz"]]
    elif type_name == "std_msgs/msg/Float64":
        assert columns["data"].tolist() == [msg["data"]]


def test_other_types_use_the_dynamic_encoder(tmp_path: Path) -> None:
    msg = {"layout": {"dim": [{"label": "joints", "size": 2, "stride": 2}], "data_offset": 0},
           "data": [1.5, -2.0]}  # fmt: skip
    bag = tmp_path / "cmd"
    with BagWriter(bag) as writer:
        writer.create_topic("effort_controller/commands", "std_msgs/msg/Float64MultiArray")
        writer.write_msg("effort_controller/commands", msg, 42)
    (topic, log, decoded), = read_with_rosbags(bag)
    assert (topic, log) == ("/effort_controller/commands", 42)
    assert decoded == msg
    assert metadata(bag)["topics_with_message_count"][0]["topic_metadata"][
        "type_description_hash"] == share_hash("std_msgs/msg/Float64MultiArray")


# ---- the fast path for many messages ------------------------------------------------------------


def test_write_block_gives_the_same_file_as_write(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    n = 700
    log = 10 * NS + np.cumsum(rng.integers(100_000, 2_000_000, n))
    stamp = log - 50_000
    q, f = rng.normal(size=(n, 2)), rng.normal(size=(n, 3))
    payloads = {
        "joint_states": cdr.encode_joint_state_block(stamp, "", NAMES, q, q, q),
        "contact_wrench": cdr.encode_wrench_stamped_block(stamp, "world", f),
        "lyapunov": cdr.encode_float64_block(q[:, 0]),
        "/clock": cdr.encode_clock_block(log),
    }
    stamped = {"joint_states", "contact_wrench"}
    # small chunks and a short duration so that cuts fall inside rows, on both criteria
    options = {"chunk_size": 3000, "chunk_duration_ns": 40_000_000}
    one, block = tmp_path / "one" / "bag", tmp_path / "block" / "bag"
    for path in (one, block):
        with BagWriter(path, **options) as writer:
            for topic in payloads:
                writer.create_topic(topic, contract.TOPIC_TYPES[topic])
            writer.write("lyapunov", cdr.encode_float64(-1.0), int(log[0]) - 5)
            if path == one:
                for k in range(n):
                    for topic, rows in payloads.items():
                        pub = int(stamp[k]) if topic in stamped else int(log[k])
                        writer.write(topic, rows[k].tobytes(), int(log[k]), pub)
            else:
                for a, b in ((0, 1), (1, 250), (250, 251), (251, n)):  # uneven blocks
                    writer.write_block(log[a:b], {
                        topic: (rows[a:b], stamp[a:b]) if topic in stamped else rows[a:b]
                        for topic, rows in payloads.items()})
    assert (one / "bag_0.mcap").read_bytes() == (block / "bag_0.mcap").read_bytes()
    assert (one / "metadata.yaml").read_text() == (block / "metadata.yaml").read_text()
    reader = BagReader(block)
    chunks = reader._scans[0][1].chunks
    assert len(chunks) > 20  # the cuts were exercised
    assert reader.message_count == 4 * n + 1
    assert len(read_with_rosbags(block)) == 4 * n + 1


def test_arrays_read_fixed_layout_topics_as_columns(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    n = 300
    log = 2 * NS + np.arange(n) * 1_000_000 + 1000
    stamp = log - 1000
    q, f = rng.normal(size=(n, 2)), rng.normal(size=(n, 3))
    bag = tmp_path / "run"
    with BagWriter(bag, chunk_size=5000) as writer:
        for topic in ("joint_states", "motor_command", "contact_wrench", "ee_reference",
                      "lyapunov", "/clock", "task_phase"):  # fmt: skip
            writer.create_topic(topic, contract.TOPIC_TYPES[topic])
        writer.write_msg("task_phase", {"data": "{}"}, int(log[0]))
        writer.write_block(log, {
            "joint_states": (cdr.encode_joint_state_block(stamp, "", NAMES, q, -q, 2 * q), stamp),
            "motor_command": (cdr.encode_joint_state_block(stamp, "", NAMES, effort=q), stamp),
            "contact_wrench": (cdr.encode_wrench_stamped_block(stamp, "world", f), stamp),
            "ee_reference": (cdr.encode_point_stamped_block(stamp, "world", f), stamp),
            "lyapunov": cdr.encode_float64_block(q[:, 1]),
            "/clock": cdr.encode_clock_block(log),
        })  # fmt: skip
    reader = BagReader(bag)
    js = reader.arrays("joint_states")
    assert js["name"] == tuple(NAMES) and js["frame_id"] == ""
    assert np.array_equal(js["position"], q) and np.array_equal(js["velocity"], -q)
    assert np.array_equal(js["effort"], 2 * q)
    assert np.array_equal(js["stamp_ns"], stamp) and np.array_equal(js["log_time_ns"], log)
    assert np.array_equal(js["publish_time_ns"], stamp)
    decoded = list(reader.messages("joint_states"))
    assert [list(m.msg.position) for m in decoded] == q.tolist()
    cmd = reader.arrays("motor_command")
    assert cmd["position"].shape == (n, 0) and np.array_equal(cmd["effort"], q)
    wrench = reader.arrays("contact_wrench")
    assert np.array_equal(wrench["force"], f) and not wrench["torque"].any()
    assert wrench["frame_id"] == "world"
    assert np.array_equal(reader.arrays("ee_reference")["point"], f)
    assert np.array_equal(reader.arrays("lyapunov")["data"], q[:, 1])
    assert np.array_equal(reader.arrays("clock")["stamp_ns"], log)
    with pytest.raises(BagError, match="no fixed layout"):
        reader.arrays("task_phase")
    # a topic whose joint names change is refused, not decoded wrongly
    bag2 = tmp_path / "renamed"
    with BagWriter(bag2) as writer:
        writer.create_topic("joint_states", contract.TOPIC_TYPES["joint_states"])
        writer.write("joint_states", cdr.encode_joint_state(1, "", ["a", "b"], [1.0, 2.0]), 1)
        writer.write("joint_states", cdr.encode_joint_state(2, "", ["a", "c"], [1.0, 2.0]), 2)
    with pytest.raises(BagError, match=r"do not share one layout \(name changes\)"):
        BagReader(bag2).arrays("joint_states")


def test_bagreader_reads_bags_of_other_writers(tmp_path: Path) -> None:
    """rosbags' rosbag2 writer (v9, mcap) and mcap_ros2's writer (zstd and lz4 chunks)."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer as McapRos2Writer
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    from rosbags.rosbag2 import StoragePlugin, Writer

    values = [joint_state(NS + k, NAMES, [k, -k], [0.5 * k, 1.0], [2.0, 3.0]) for k in range(30)]
    js_type = "sensor_msgs/msg/JointState"
    bag = tmp_path / "by_rosbags"
    forever = QosTime(9223372036, 854775807)
    qos = Qos(QosHistory.KEEP_LAST, 3, QosReliability.BEST_EFFORT, QosDurability.VOLATILE,
              forever, forever, QosLiveliness.AUTOMATIC, forever, False)  # fmt: skip
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/joint_states", js_type, typestore=TYPESTORE,
                                     offered_qos_profiles=[qos])  # fmt: skip
        cls = TYPESTORE.types[js_type]
        time_cls, header_cls = TYPESTORE.types["builtin_interfaces/msg/Time"], TYPESTORE.types[
            "std_msgs/msg/Header"]
        for k, v in enumerate(values):
            msg = cls(header=header_cls(stamp=time_cls(**v["header"]["stamp"]), frame_id=""),
                      name=v["name"], position=np.array(v["position"], float),
                      velocity=np.array(v["velocity"], float),
                      effort=np.array(v["effort"], float))  # fmt: skip
            writer.write(conn, 2 * NS + k, TYPESTORE.serialize_cdr(msg, js_type))
    reader = BagReader(bag)
    assert reader.complete
    info = reader.topics["/joint_states"]
    assert (info.type, info.count, info.type_hash) == (js_type, 30, share_hash(js_type))
    assert info.qos == QosProfile("best_effort", "volatile", "keep_last", 3)
    assert [plain(m.msg) for m in reader.messages()] == values
    assert [m.log_time_ns for m in reader.messages(raw=True)] == [2 * NS + k for k in range(30)]
    assert np.array_equal(reader.arrays("joint_states")["position"],
                          [v["position"] for v in values])  # fmt: skip

    for compression in (CompressionType.ZSTD, CompressionType.LZ4):
        path = tmp_path / f"by_mcap_ros2_{compression.name}.mcap"
        with open(path, "wb") as fh:
            writer = McapRos2Writer(fh, chunk_size=500, compression=compression)
            schema = writer.register_msgdef(js_type, msgdefs.schema_text(js_type))
            for k, v in enumerate(values):
                writer.write_message("/joint_states", schema, v, log_time=NS + k,
                                     publish_time=NS + k)  # fmt: skip
            writer.finish()
        reader = BagReader(path)
        assert reader.complete and reader.topics["/joint_states"].count == 30
        assert [plain(m.msg) for m in reader.messages()] == values
        assert np.array_equal(reader.arrays("/joint_states")["velocity"],
                              [v["velocity"] for v in values])  # fmt: skip


# ---- crash safety -------------------------------------------------------------------------------

_KILLED_WRITER = textwrap.dedent(
    """
    import mmap, sys, time
    from flexjoint_common.msgdefs import cdr
    from flexjoint_bag import BagWriter
    progress = open(sys.argv[2], "r+b")
    counter = mmap.mmap(progress.fileno(), 8)
    writer = BagWriter(sys.argv[1], chunk_size=int(sys.argv[3]))
    writer.create_topic("joint_states", "sensor_msgs/msg/JointState")
    k = 0
    while True:  # until SIGKILL
        for _ in range(50):
            t = 1_000_000_000 + k * 1_000_000
            writer.write("joint_states", cdr.encode_joint_state(t, "", ("j",), [float(k)]), t)
            k += 1
            counter[:8] = k.to_bytes(8, "little")  # after the write returned
        time.sleep(0.001)
    """
)


def _messages_per_chunk(chunk_size: int) -> int:
    record = 31 + len(cdr.encode_joint_state(0, "", ("j",), [0.0]))
    return -(-chunk_size // record)  # a chunk is written at the first message reaching the size


def test_sigkilled_writer_loses_at_most_the_open_chunk(tmp_path: Path) -> None:
    chunk_size = 8192
    bag = tmp_path / "crashed"
    progress = tmp_path / "progress"
    progress.write_bytes(bytes(8))
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILLED_WRITER, str(bag), str(progress), str(chunk_size)],
        cwd=ROOT, stderr=subprocess.PIPE,
    )  # fmt: skip
    mcap_path = bag / "crashed_0.mcap"
    try:
        deadline = time.monotonic() + 30
        while not (mcap_path.exists() and mcap_path.stat().st_size > 5 * chunk_size):
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "writer made no progress"
            time.sleep(0.005)
        time.sleep(0.013)  # land somewhere inside a chunk
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with open(progress, "rb") as fh:
        written = int.from_bytes(mmap.mmap(fh.fileno(), 8, access=mmap.ACCESS_READ)[:8], "little")
    per_chunk = _messages_per_chunk(chunk_size)

    def values(messages) -> list[float]:
        return [m.msg.position[0] for m in messages]

    reader = BagReader(bag)  # before repair: sequential scan, complete chunks only
    assert not reader.complete and "summary" in reader.problem
    before = values(reader.messages())
    assert len(before) >= 5 * per_chunk - per_chunk
    assert before == [float(k) for k in range(len(before))]  # nothing reordered or corrupt
    chunks = reader._scans[0][1].chunks
    assert [sum(c.counts.values()) for c in chunks] == [per_chunk] * len(chunks)  # whole chunks
    assert written - len(before) <= per_chunk + 1  # at most the open chunk (+ one in flight)

    # metadata.yaml, written at open and after chunks, never counts more than is on disk
    meta = metadata(bag)
    assert meta["version"] == 9 and meta["relative_file_paths"] == ["crashed_0.mcap"]
    assert [e["topic_metadata"]["name"] for e in meta["topics_with_message_count"]] == [
        "/joint_states"]
    assert 0 <= meta["message_count"] <= len(before)

    report = repair(bag)
    print(f"written {written}, readable before repair {len(before)}, {report}")
    assert not report.was_complete and report.messages >= len(before)
    after = read_with_rosbags(bag)
    assert [m["position"][0] for _, _, m in after] == [float(k) for k in range(len(after))]
    assert len(after) == report.messages and written - len(after) <= per_chunk + 1
    meta = metadata(bag)
    assert meta["message_count"] == len(after)
    assert meta["topics_with_message_count"][0]["message_count"] == len(after)
    assert BagReader(bag).complete
    with open(mcap_path, "rb") as fh:
        assert sum(1 for _ in StreamReader(fh, validate_crcs=True).records) > 0
    # repairing a repaired bag changes nothing in the MCAP file
    data = mcap_path.read_bytes()
    assert repair(bag).was_complete and mcap_path.read_bytes() == data


def test_repair_salvages_complete_messages_of_a_torn_chunk(tmp_path: Path) -> None:
    bag = tmp_path / "torn"
    n = 500
    with BagWriter(bag, chunk_size=4096) as writer:
        writer.create_topic("lyapunov", "std_msgs/msg/Float64")
        for k in range(n):
            writer.write("lyapunov", cdr.encode_float64(float(k)), NS + k)
    mcap_path = bag / "torn_0.mcap"
    chunks = BagReader(bag)._scans[0][1].chunks
    last = chunks[-2]  # a full chunk, torn in the middle of its 8th message record
    record = 31 + 12
    cut = last.offset + 9 + 28 + 4 + 8 + 7 * record + 20
    with open(mcap_path, "r+b") as fh:
        fh.truncate(cut)
    reader = BagReader(bag)
    assert not reader.complete and "cut off" in reader.problem
    kept = [m.msg.data for m in reader.messages()]
    in_chunks = sum(sum(c.counts.values()) for c in chunks[:-2])
    assert kept == [float(k) for k in range(in_chunks)]
    report = repair(bag)
    # dropped: the torn chunk's opening (record header 9 + chunk fields 40) and the partial record
    assert report.salvaged == 7 and report.dropped_bytes == 9 + 40 + 20
    assert report.messages == in_chunks + 7
    assert [m["data"] for _, _, m in read_with_rosbags(bag)] == [
        float(k) for k in range(in_chunks + 7)]


def test_close_from_a_signal_handler_during_writes_leaves_a_complete_bag(tmp_path: Path) -> None:
    bag = tmp_path / "interrupted"
    writer = BagWriter(bag, chunk_size=2048)
    writer.create_topic("joint_states", "sensor_msgs/msg/JointState")
    data = cdr.encode_joint_state(0, "", NAMES, [1.0, 2.0], [3.0, 4.0], [5.0, 6.0])
    previous = signal.signal(signal.SIGALRM, lambda *_: writer.close())
    signal.setitimer(signal.ITIMER_REAL, 0.02)
    written = 0
    try:
        with pytest.raises(BagError, match="is closed"):
            for k in range(10**8):
                writer.write("joint_states", data, NS + k)
                written += 1
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert writer.closed
    reader = BagReader(bag)
    assert reader.complete
    got = [m.log_time_ns for m in reader.messages(raw=True)]
    assert got == [NS + k for k in range(len(got))]
    assert written - 1 <= len(got) <= written + 1  # only the interrupted message may be missing
    assert metadata(bag)["message_count"] == len(got) == len(read_with_rosbags(bag))


# ---- bad input ----------------------------------------------------------------------------------


def test_existing_bag_and_unwritable_directory_are_refused(tmp_path: Path) -> None:
    bag = tmp_path / "run"
    write_contract_bag(bag, contract_messages(2))
    before = (bag / "run_0.mcap").read_bytes()
    with pytest.raises(BagError, match=r"run already exists .*overwrite=True"):
        BagWriter(bag)
    assert (bag / "run_0.mcap").read_bytes() == before  # untouched
    with BagWriter(bag, overwrite=True) as writer:  # a bag directory may be replaced
        writer.create_topic("lyapunov", "std_msgs/msg/Float64")
    assert BagReader(bag).message_count == 0
    other = tmp_path / "notes"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    with pytest.raises(BagError, match=r"refusing to overwrite .*thesis\.tex"):
        BagWriter(other, overwrite=True)
    assert (other / "thesis.tex").read_text() == "precious"
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(BagError, match=r"cannot create bag directory .*file/bag"):
        BagWriter(blocker / "bag")
    if os.geteuid() != 0:  # root ignores directory permissions
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(BagError, match="cannot create bag directory"):
            BagWriter(locked / "bag")


def test_close_is_idempotent_and_an_exception_keeps_the_data(tmp_path: Path) -> None:
    bag = tmp_path / "run"
    with pytest.raises(RuntimeError, match="controller crashed"):
        with BagWriter(bag) as writer:
            writer.create_topic("lyapunov", "std_msgs/msg/Float64")
            for k in range(10):
                writer.write_msg("lyapunov", {"data": float(k)}, NS + k)
            raise RuntimeError("controller crashed")
    assert writer.closed
    writer.close()
    writer.close()
    with pytest.raises(BagError, match="is closed"):
        writer.write("lyapunov", cdr.encode_float64(0.0), 1)
    with pytest.raises(BagError, match="is closed"):
        writer.create_topic("x", "std_msgs/msg/Float64")
    assert [m["data"] for _, _, m in read_with_rosbags(bag)] == [float(k) for k in range(10)]


def test_bad_messages_are_refused_without_damage(tmp_path: Path) -> None:
    bag = tmp_path / "run"
    writer = BagWriter(bag)
    writer.create_topic("joint_states", "sensor_msgs/msg/JointState")
    good = cdr.encode_joint_state(NS, "", NAMES, [1.0, 2.0])
    writer.write("joint_states", good, NS)
    bad_calls = [
        (lambda: writer.write("joint_state", good, NS), "'joint_state' was not created.*"
                                                        "/joint_states"),
        (lambda: writer.write("joint_states", good, -1), "log_time_ns must be in"),
        (lambda: writer.write("joint_states", good, 1.5), "log_time_ns must be integer"),
        (lambda: writer.write("joint_states", "text", NS), "data must be bytes-like"),
        (lambda: writer.write_msg("joint_states", {"position": ["a"]}, NS),
         r"position\[0\]: expected a float"),
        (lambda: writer.write_msg("joint_states", {"name": "joint1"}, NS), "single str"),
        (lambda: writer.write_msg("joint_states", {"header": {"stamp": {"sec": 1.5}}}, NS),
         r"header.stamp.sec: expected an int"),
        (lambda: writer.create_topic("bad topic", "std_msgs/msg/Float64"), "invalid topic name"),
        (lambda: writer.create_topic("x", "Float64"), "not a ROS 2 message type name"),
        (lambda: writer.create_topic("x", "nope_msgs/msg/Y"), "no message definition"),
        (lambda: writer.create_topic("joint_states", "std_msgs/msg/Float64"), "already exists"),
        (lambda: writer.write_block([NS, NS + 1], {"joint_states": np.zeros((3, 8), np.uint8)}),
         r"expected a \(2, size\) uint8 array"),
        (lambda: writer.write_block([NS + 1, NS], {"joint_states": np.zeros((2, 8), np.uint8)}),
         "non-decreasing"),
        (lambda: BagWriter(tmp_path / "c", chunk_size=0), "chunk_size"),
        (lambda: QosProfile(reliability="sometimes"), "reliability"),
    ]
    for call, message in bad_calls:
        with pytest.raises(BagError, match=message):
            call()
    writer.create_topic("joint_states", "sensor_msgs/msg/JointState")  # same again: no-op
    writer.write("joint_states", good, NS + 1)
    writer.close()
    assert [m[:2] for m in read_with_rosbags(bag)] == [("/joint_states", NS),
                                                       ("/joint_states", NS + 1)]
    with pytest.raises(BagError, match="has no topic /nope"):
        list(BagReader(bag).messages("nope"))
    with pytest.raises(BagError, match="no bag at"):
        BagReader(tmp_path / "missing")
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(BagError, match="not an MCAP file"):
        BagReader(tmp_path / "junk.mcap")


def test_qos_profile_yaml_forms_round_trip() -> None:
    for qos in (QosProfile(), QosProfile("best_effort", "transient_local", "keep_last", 1),
                offered_qos("/arm/task_phase", "best_effort")):  # fmt: skip
        text = QosProfile.dump_list([qos])
        assert QosProfile.parse_list(text) == (qos,)
        assert QosProfile.parse_list([qos.to_dict()]) == (qos,)
        (parsed,) = parse_qos(text)
        assert (parsed.reliability.name.lower(), parsed.durability.name.lower(), parsed.depth) == (
            qos.reliability, qos.durability, qos.depth)
    assert offered_qos("/arm/task_phase") == QosProfile(durability="transient_local", depth=1)
    # version-8 metadata stored the rmw enum integers
    v8 = {"history": 1, "depth": 5, "reliability": 2, "durability": 1}
    assert QosProfile.from_dict(v8) == QosProfile("best_effort", "transient_local", depth=5)
