"""Any rosbag2 bag (issue 14): `report`, `simulate` and `replay` on bags of other writers, and
their one-line refusals (exit status 2) of what they cannot read.

The foreign bags hold the messages of one of our runs, rewritten by rosbags (sqlite3 storage;
mcap storage with zstd chunks; sqlite3 with rosbag2's message compression) and by the ``mcap``
package's writer (zstd and lz4 chunks): the commands' results must equal those on our bag.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

from flexjoint_bag import BagReader
from flexjoint_common import msgdefs
from flexjoint_common.msgdefs import cdr
from flexjoint_tools.cli import main
from flexjoint_tools.nodes import replay
from flexjoint_tools.report import summarize
from flexjoint_tools.run_arrays import read_run_arrays

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
DURATION = 1.2  # free motion, the approach and the first impact


@pytest.fixture(scope="module")
def ours(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("ours") / "run"
    assert main(["run", "--duration", str(DURATION), "--bag", str(bag), "--quiet"]) == 0
    return bag


def _by_rosbags(src: Path, dst: Path, plugin: StoragePlugin, mode=None,
                types: dict[str, str] | None = None) -> Path:  # fmt: skip
    reader = BagReader(src)
    writer = Writer(dst, version=9, storage_plugin=plugin)
    if mode is not None:
        writer.set_compression(mode, CompressionFormat.ZSTD)
    with writer:
        conns = {topic: writer.add_connection(topic, (types or {}).get(topic, info.type),
                                              typestore=TYPESTORE)
                 for topic, info in reader.topics.items()}  # fmt: skip
        for m in reader.messages(raw=True):
            writer.write(conns[m.topic], m.log_time_ns, m.msg)
    return dst


def _by_mcap(src: Path, dst: Path, compression: CompressionType,
             twice: frozenset[str] = frozenset()) -> Path:  # fmt: skip
    """A bare .mcap file (no metadata.yaml) by the mcap package's writer; the first message of
    each topic in ``twice`` written twice (an arm republishing its sample)."""
    reader = BagReader(src)
    dst.mkdir()
    with open(dst / "recorded.mcap", "wb") as fh:
        writer = McapWriter(fh, chunk_size=256 * 1024, compression=compression)
        writer.start(profile="ros2", library="mcap-python test")
        schemas, channels = {}, {}
        for topic, info in reader.topics.items():
            if info.type not in schemas:
                schemas[info.type] = writer.register_schema(
                    info.type, "ros2msg", msgdefs.schema_text(info.type).encode())
            channels[topic] = writer.register_channel(topic, "cdr", schemas[info.type])
        seen: set[str] = set()
        for seq, m in enumerate(reader.messages(raw=True)):
            for _ in range(2 if m.topic in twice and m.topic not in seen else 1):
                writer.add_message(channels[m.topic], m.log_time_ns, m.msg, m.publish_time_ns, seq)
            seen.add(m.topic)
        writer.finish()
    return dst


FOREIGN = {
    "sqlite3": lambda s, d: _by_rosbags(s, d, StoragePlugin.SQLITE3),
    "sqlite3, zstd messages": lambda s, d: _by_rosbags(s, d, StoragePlugin.SQLITE3,
                                                       CompressionMode.MESSAGE),
    "mcap by rosbags, zstd chunks": lambda s, d: _by_rosbags(s, d, StoragePlugin.MCAP,
                                                             CompressionMode.STORAGE),
    "mcap package, zstd chunks": lambda s, d: _by_mcap(s, d, CompressionType.ZSTD),
    "mcap package, lz4 chunks": lambda s, d: _by_mcap(s, d, CompressionType.LZ4),
}  # fmt: skip


def _summary(bag: Path, out: Path) -> dict:
    assert main(["report", str(bag), "--out", str(out)]) == 0
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def our_results(ours, tmp_path_factory):
    root = tmp_path_factory.mktemp("our_results")
    assert main(["simulate", "--torques", str(ours), "--bag", str(root / "sim")]) == 0
    return _numbers(ours), BagReader(root / "sim")


def _numbers(bag: Path) -> dict:
    """What the report's summary.json holds, without its figures."""
    return json.loads(json.dumps(summarize(*read_run_arrays(bag))))


@pytest.mark.parametrize("kind", list(FOREIGN))
def test_foreign_bag_gives_our_report_and_simulation(kind, ours, our_results, tmp_path):
    bag = FOREIGN[kind](ours, tmp_path / "foreign")
    reader, mine = BagReader(bag), BagReader(ours)
    assert {t: i.count for t, i in reader.topics.items()} == {
        t: i.count for t, i in mine.topics.items()}
    for topic in ("joint_states", "motor_command", "constraint_states"):
        a, b = reader.arrays(topic), mine.arrays(topic)
        for field in ("stamp_ns", "position", "effort"):
            assert np.array_equal(a[field], b[field]), (kind, topic, field)
    summary, sim = our_results
    if kind == "sqlite3":  # the whole report (figures: seconds); the others, its numbers
        assert _summary(bag, tmp_path / "report") == summary
    else:
        assert _numbers(bag) == summary
    assert main(["simulate", "--torques", str(bag), "--bag", str(tmp_path / "sim")]) == 0
    theirs = BagReader(tmp_path / "sim")
    for topic in ("joint_states", "motor_states", "constraint_states"):
        for field in ("stamp_ns", "position", "velocity", "effort"):
            assert np.array_equal(theirs.arrays(topic)[field], sim.arrays(topic)[field])
    # replay's checks (plan, first messages deserialized by rclpy) pass on the same bytes
    plan = replay.make_plan(reader)
    replay.check_first_messages(reader, plan)
    assert plan.names == replay.make_plan(mine).names
    first = next(reader.messages(["joint_states"], raw=True))
    assert first.msg == next(mine.messages(["joint_states"], raw=True)).msg


def test_a_republished_sample_counts_once(ours, our_results, tmp_path):
    """An arm that republishes its sample while it waits for a command (our simulator in
    lockstep, on a slow start) records each arm topic's first sample twice, same stamp: the
    report is that of the bag without the copies (no sample left without its motor state)."""
    arm = frozenset({"/joint_states", "/motor_states", "/constraint_states", "/contact_wrench"})
    dst = _by_mcap(ours, tmp_path / "republished", CompressionType.ZSTD, twice=arm)
    reader = BagReader(ours)
    assert BagReader(dst).topics["/joint_states"].count == reader.topics["/joint_states"].count + 1
    summary, _ = our_results
    assert _numbers(dst) == summary


# ---- refusals: exit status 2, one line, no traceback ---------------------------------------------
def _missing(tmp: Path, ours: Path) -> Path:
    return tmp / "nowhere"


def _empty(tmp: Path, ours: Path) -> Path:
    (tmp / "empty").mkdir()
    return tmp / "empty"


def _not_mcap(tmp: Path, ours: Path) -> Path:
    (tmp / "text").mkdir()
    (tmp / "text" / "text_0.mcap").write_text("joint_states: [1.5, -0.9]\n")
    return tmp / "text"


def _torn(tmp: Path, ours: Path) -> Path:
    bag = tmp / "torn"
    shutil.copytree(ours, bag)
    file = bag / f"{ours.name}_0.mcap"
    data = file.read_bytes()
    file.write_bytes(data[: len(data) // 2])  # cut inside a chunk
    return bag


def _no_contract(tmp: Path, ours: Path) -> Path:
    bag = tmp / "chatter"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=TYPESTORE)
        writer.write(conn, 1, cdr.encode_string("hello"))
    return bag


def _other_types(tmp: Path, ours: Path) -> Path:
    bag = tmp / "strings"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        for k, topic in enumerate(("/joint_states", "/motor_command")):
            conn = writer.add_connection(topic, "std_msgs/msg/String", typestore=TYPESTORE)
            writer.write(conn, k + 1, cdr.encode_string("q = [1.5, -0.9]"))
    return bag


CASES = {
    "no such directory": (_missing, {"*": "no such file or directory"}),
    "empty directory": (_empty, {"*": "the directory is empty"}),
    "not MCAP": (_not_mcap, {"*": "is not an MCAP file"}),
    "torn": (_torn, {"*": "flexjoint bag-repair"}),
    "no contract topic": (_no_contract, {"report": "no joint_states topic",
                                         "simulate": "no motor_command topic",
                                         "replay": "/chatter is not a topic of the contract"}),
    "other message types": (_other_types, {
        "report": "/joint_states has type std_msgs/msg/String; the contract's is sensor_msgs",
        "simulate": "motor_command has type std_msgs/msg/String",
        "replay": "/joint_states has type std_msgs/msg/String; the contract's is sensor_msgs"}),
}  # fmt: skip
COMMANDS = {
    "report": lambda bag, tmp: ["report", str(bag), "--out", str(tmp / "out")],
    "simulate": lambda bag, tmp: ["simulate", "--torques", str(bag), "--bag", str(tmp / "o")],
    "replay": lambda bag, tmp: ["replay", str(bag)],
}


@pytest.mark.parametrize("case", list(CASES))
def test_commands_refuse_unreadable_bags_in_one_line(case, ours, tmp_path, capsys):
    make, messages = CASES[case]
    bag = make(tmp_path, ours)
    for command, argv in COMMANDS.items():
        capsys.readouterr()
        assert main(argv(bag, tmp_path)) == 2, (case, command)
        err = capsys.readouterr().err
        expected = messages.get(command, messages.get("*"))
        assert err.count("\n") == 1 and expected in err, (case, command, err)
        assert "Traceback" not in err
