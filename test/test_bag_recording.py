"""Recording like rosbag2 (issue 14): zstd chunk compression and splitting by size or duration,
read back by rosbags, by the mcap package and by our reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zstandard
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import Reader as RosbagsReader

from flexjoint_bag import BagError, BagReader, BagWriter
from flexjoint_common.msgdefs import cdr
from flexjoint_tools.cli import main

NS = 10**9
MS = 10**6


def _chunks(bag: Path) -> list[tuple[int, int, str, bytes]]:
    """(start, end, compression, decompressed records) of every chunk, by the mcap package."""
    out = []
    for file in sorted(bag.glob("*.mcap")):
        with open(file, "rb") as fh:
            for rec in StreamReader(fh, emit_chunks=True, validate_crcs=True).records:
                if isinstance(rec, Chunk):
                    data = rec.data
                    if rec.compression == "zstd":
                        data = zstandard.ZstdDecompressor().decompress(
                            data, max_output_size=rec.uncompressed_size)
                    assert len(data) == rec.uncompressed_size
                    out.append((rec.message_start_time, rec.message_end_time, rec.compression,
                                data))  # fmt: skip
    return out


def _rosbags_messages(bag: Path) -> list[tuple[str, int, bytes]]:
    with RosbagsReader(bag) as r:
        return [(c.topic, t, bytes(d)) for c, t, d in r.messages()]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The headless recorder (pre-laid-out rows, write_rows): plain, zstd, split by duration."""
    root = tmp_path_factory.mktemp("recorded")
    variants = {"plain": [], "zstd": ["--bag-compression", "zstd"],
                "split": ["--max-bag-duration", "0.4", "--bag-compression", "zstd"]}
    for name, extra in variants.items():
        assert main(["run", "--duration", "1.0", "--bag", str(root / name), "--quiet",
                     *extra]) == 0  # fmt: skip
    return {name: root / name for name in variants}


def test_compressed_chunks_hold_the_uncompressed_writers_bytes(runs):
    plain, packed = _chunks(runs["plain"]), _chunks(runs["zstd"])
    assert {c[2] for c in plain} == {""} and {c[2] for c in packed} == {"zstd"}
    assert [c[:2] for c in packed] == [c[:2] for c in plain]  # the same cuts
    assert [c[3] for c in packed] == [c[3] for c in plain]  # byte for byte, once decompressed
    size = {k: sum(p.stat().st_size for p in b.glob("*.mcap")) for k, b in runs.items()}
    assert size["zstd"] < size["plain"] / 2
    # every reader gets the same messages
    theirs = _rosbags_messages(runs["zstd"])
    assert theirs == _rosbags_messages(runs["plain"])
    ours = [(m.topic, m.log_time_ns, m.msg) for m in BagReader(runs["zstd"]).messages(raw=True)]
    assert sorted(ours) == sorted(theirs)


def test_split_by_duration_lists_every_file_and_loses_nothing(runs):
    bag = runs["split"]
    reader = BagReader(bag)
    names = [p.name for p in reader.files]
    assert names == [f"split_{k}.mcap" for k in range(len(names))] and len(names) == 3
    meta = reader.metadata
    assert meta["relative_file_paths"] == names
    assert [f["path"] for f in meta["files"]] == names
    assert sum(f["message_count"] for f in meta["files"]) == reader.message_count
    assert reader.complete
    plain = BagReader(runs["plain"])
    assert {t: i.count for t, i in reader.topics.items()} == {
        t: i.count for t, i in plain.topics.items()}
    for topic in ("joint_states", "motor_command", "task_phase"):
        a = [(m.log_time_ns, m.msg) for m in reader.messages([topic], raw=True)]
        assert a == [(m.log_time_ns, m.msg) for m in plain.messages([topic], raw=True)]
    assert sorted(_rosbags_messages(bag)) == sorted(_rosbags_messages(runs["plain"]))
    # each file spans at most 0.4 s of log time (it ends with the first message at the limit)
    for f in meta["files"]:
        assert f["duration"]["nanoseconds"] <= 400 * MS
    assert "split_0.mcap" in (bag / "metadata.yaml").read_text()


def _write(bag: Path, n: int, **options) -> BagWriter:
    with BagWriter(bag, chunk_size=20_000, **options) as w:
        w.create_topic("joint_states", "sensor_msgs/msg/JointState")
        w.create_topic("lyapunov", "std_msgs/msg/Float64")
        for k in range(n):
            t = NS + k * MS
            w.write("joint_states", cdr.encode_joint_state(t, "", ("a", "b"), [k, 1.0]), t)
            if k % 10 == 0:
                w.write("lyapunov", cdr.encode_float64(float(k)), t)
    return w


def test_split_by_size_message_by_message(tmp_path):
    w = _write(tmp_path / "sized", 3000, max_bag_size=50_000, compression="zstd")
    sizes = [p.stat().st_size for p in w.files]
    assert len(sizes) >= 3
    # closed after the chunk that takes a file to the limit: at most one chunk more
    assert all(50_000 <= s <= 50_000 + 20_000 + 4096 for s in sizes[:-1]), sizes
    reader = BagReader(tmp_path / "sized")
    js = reader.arrays("joint_states")
    assert np.array_equal(js["position"][:, 0], np.arange(3000.0))
    assert np.array_equal(reader.arrays("lyapunov")["data"], np.arange(0.0, 3000.0, 10.0))
    theirs = _rosbags_messages(tmp_path / "sized")
    assert len(theirs) == 3300 and [t for _, t, _ in theirs] == sorted(t for _, t, _ in theirs)


def test_split_by_duration_message_by_message(tmp_path):
    w = _write(tmp_path / "timed", 2500, max_bag_duration_ns=1 * NS)
    reader = BagReader(tmp_path / "timed")
    assert len(w.files) == 3 and len(reader.files) == 3
    # file k spans [1 + k, 2 + k] s: the first message at the limit (joint_states at 2 s)
    # closes file 0, the next (lyapunov at 2 s) opens file 1
    files = reader.metadata["files"]
    assert [f["starting_time"]["nanoseconds_since_epoch"] for f in files] == [NS, 2 * NS, 3 * NS]
    assert [f["duration"]["nanoseconds"] for f in files] == [NS, NS, 499 * MS]
    assert [f["message_count"] for f in files] == [1001 + 100, 1000 + 100, 499 + 50]
    assert reader.message_count == 2750


@pytest.mark.parametrize(
    ("options", "message"),
    [({"compression": "lzma"}, "compression: must be one of"),
     ({"compression": "zstd", "compression_level": 40}, "zstd levels are"),
     ({"max_bag_size": -1}, "must be >= 0"), ({"max_bag_duration_ns": 0.5}, "must be an int")],
)  # fmt: skip
def test_bad_recording_options_are_refused(tmp_path, options, message):
    with pytest.raises(BagError, match=message):
        BagWriter(tmp_path / "b", **options)


def test_cli_refuses_a_negative_split(tmp_path, capsys):
    assert main(["run", "--duration", "0.1", "--bag", str(tmp_path / "b"),
                 "--max-bag-size", "-5"]) == 2  # fmt: skip
    assert "--max-bag-size" in capsys.readouterr().err
    assert main(["bringup", "--bag", str(tmp_path / "c"), "--max-bag-duration", "-1"]) == 2
    assert "--max-bag-duration: must be >= 0" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()  # refused before any node started


def test_bag_repair_of_a_split_bag_with_a_torn_last_file(tmp_path, capsys):
    bag = tmp_path / "killed"
    last = _write(bag, 2500, max_bag_duration_ns=NS).files[-1]
    data = last.read_bytes()
    last.write_bytes(data[: len(data) * 2 // 3])  # a recorder killed in the middle of a chunk
    assert not BagReader(bag).complete
    assert main(["report", str(bag)]) == 2 and "bag-repair" in capsys.readouterr().err
    assert main(["bag-repair", str(bag)]) == 0
    reader = BagReader(bag)
    assert reader.complete and len(reader.files) == 3
    counts = [f["message_count"] for f in reader.metadata["files"]]
    assert counts[:2] == [1101, 1100] and 0 < counts[2] < 549  # the closed files are intact
    assert sum(counts) == reader.message_count == len(_rosbags_messages(bag))
    js = reader.arrays("joint_states")["position"][:, 0]
    assert np.array_equal(js, np.arange(len(js), dtype=float))


def test_supervisor_passes_its_recording_parameters_to_the_writer(tmp_path, ros_domain_id):
    """The live recorder's parameters (bringup's --bag-compression / --max-bag-*) reach its
    BagWriter: a zstd bag split by duration, as the headless run's options give."""
    import rclpy
    from rclpy.parameter import Parameter

    from flexjoint_control.nodes.supervisor import SupervisorNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = SupervisorNode(context=ctx, parameter_overrides=[
            Parameter("bag", value=str(tmp_path / "live")),
            Parameter("bag_compression", value="zstd"),
            Parameter("max_bag_duration", value=0.25)])  # fmt: skip
        w = node.writer
        for k in range(600):  # 0.6 s of one topic, as the recorder writes it
            t = NS + k * MS
            w.write("joint_states", cdr.encode_joint_state(t, "", ("joint1", "joint2"),
                                                           [0.0, 0.0]), t)  # fmt: skip
        w.close()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    reader = BagReader(tmp_path / "live")
    assert [p.name for p in reader.files] == [f"live_{k}.mcap" for k in range(3)]
    assert {c[2] for c in _chunks(tmp_path / "live")} == {"zstd"}
    assert reader.topics["/joint_states"].count == 600
