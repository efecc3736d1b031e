"""The bag's in-place block path: cdr.message_layout, BagWriter.block_layout / write_rows, and
the headless recorder built on them (BagSink.write_step / write_steps).

Every fast path is checked against the slow one it replaces, byte for byte: the per-message
encoders (and mcap_ros2's and rclpy's serializers), BagWriter.write message by message, and a
message-by-message recording of a headless run written here from the sink's documented order.
The bags are read back by rosbags and by BagReader.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import Reader as RosbagsReader
from test_bag import _padding, mcap_ros2_encode, ros_message

from flexjoint_bag import BagError, BagReader, BagWriter
from flexjoint_common import contract
from flexjoint_common.msgdefs import cdr
from flexjoint_control.headless import recording
from flexjoint_control.headless.recording import TOPIC_TYPES, BagSink

NS = 1_000_000_000
NAMES = ("joint1", "joint2")
JS, WRENCH, POINT = cdr.JOINT_STATE, cdr.WRENCH_STAMPED, cdr.POINT_STAMPED
FLOAT64, CLOCK = cdr.FLOAT64, cdr.CLOCK
SPECIAL = [np.nan, -0.0, np.inf, -np.inf, 5e-324, -1.5e300, 0.0]  # NaN, negative zero, ...


def special_values(n: int, width: int, seed: int) -> np.ndarray:
    """(n, width) floats, the first rows the awkward ones (NaN, -0.0, inf, subnormal)."""
    out = np.random.default_rng(seed).normal(size=(n, width)) * 10.0
    flat = out.reshape(-1)
    flat[: len(SPECIAL)] = SPECIAL[: flat.shape[0]]
    return out


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.astype("<f8").tobytes() == b.astype("<f8").tobytes()


# ---- message layouts: the encoders' bytes ------------------------------------------------------


@pytest.mark.parametrize("sizes", [(2, 2, 2), (0, 0, 2), (1, 0, 3), (0, 0, 0)])
def test_joint_state_layout_gives_the_encoders_bytes(sizes: tuple[int, int, int]) -> None:
    n = 12
    stamps = np.array([0, 1, NS - 1, NS, 5 * NS + 7, 2**31 * NS - 1] * 2, dtype=np.int64)
    names = NAMES if sizes != (1, 0, 3) else ("j",)
    layout = cdr.message_layout(JS, "base", names, *sizes)
    rows = np.empty(n, dtype=layout.dtype)
    rows.view(np.uint8).reshape(n, layout.size)[...] = layout.template
    sec, nanosec = cdr.split_stamps(stamps)
    rows["sec"], rows["nanosec"] = sec, nanosec
    cols = [special_values(n, k, seed) for seed, k in enumerate(sizes)]
    for field, col in zip(("position", "velocity", "effort"), cols, strict=True):
        if col.shape[1]:
            rows[field] = col
        else:
            assert field not in layout.dtype.names
    block = cdr.encode_joint_state_block(stamps, "base", names, *cols)
    for k in range(n):
        one = cdr.encode_joint_state(int(stamps[k]), "base", names, *(c[k] for c in cols))
        assert rows[k].tobytes() == one == block[k].tobytes(), k
    decoded = cdr.decode_block(JS, rows.view(np.uint8).reshape(n, layout.size))
    assert decoded["stamp_ns"].tolist() == stamps.tolist()
    for field, col in zip(("position", "velocity", "effort"), cols, strict=True):
        assert same_bits(decoded[field], col)


def test_stamped_and_scalar_layouts_give_the_encoders_bytes() -> None:
    n = 9
    stamps = np.arange(n, dtype=np.int64) * 333_333_333 + 3
    v6, v3, v1 = special_values(n, 6, 1), special_values(n, 3, 2), special_values(n, 1, 3)[:, 0]
    sec, nanosec = cdr.split_stamps(stamps)
    out = {}
    for type_name, frame, values in ((WRENCH, "world", v6), (POINT, "tool", v3),
                                     (FLOAT64, "", v1), (CLOCK, "", None)):  # fmt: skip
        layout = cdr.message_layout(type_name, frame)
        rows = np.empty(n, dtype=layout.dtype)
        rows.view(np.uint8).reshape(n, layout.size)[...] = layout.template
        if "sec" in layout.dtype.names:
            rows["sec"], rows["nanosec"] = sec, nanosec
        if values is not None:
            rows["data" if type_name == FLOAT64 else "values"] = values
        out[type_name] = rows
    for k in range(n):
        s = int(stamps[k])
        assert out[WRENCH][k].tobytes() == cdr.encode_wrench_stamped(s, "world", v6[k, :3],
                                                                     v6[k, 3:])  # fmt: skip
        assert out[POINT][k].tobytes() == cdr.encode_point_stamped(s, "tool", v3[k])
        assert out[FLOAT64][k].tobytes() == cdr.encode_float64(float(v1[k]))
        assert out[CLOCK][k].tobytes() == cdr.encode_clock(s)
    block = cdr.encode_point_stamped_block(stamps, "tool", v3)
    assert out[POINT].tobytes() == block.tobytes()
    with pytest.raises(cdr.CdrError, match="no fixed layout"):
        cdr.message_layout("std_msgs/msg/String")
    with pytest.raises(cdr.CdrError, match="single str"):
        cdr.message_layout(JS, "", "joint1", 1)
    with pytest.raises(cdr.CdrError, match="int32 seconds"):
        cdr.split_stamps([2**31 * NS])


def test_layout_rows_equal_mcap_ros2_and_rclpy() -> None:
    """A few rows with NaN, -0.0 and empty arrays against the other serializers (rclpy leaves
    its padding uninitialised: those bytes are not compared)."""
    cases = [
        (cdr.message_layout(JS, "", NAMES, 2, 0, 2),
         {"position": [np.nan, -0.0], "effort": [1.5, -2.0]},
         {"header": {"stamp": {"sec": 7, "nanosec": 123}, "frame_id": ""}, "name": list(NAMES),
          "position": [np.nan, -0.0], "velocity": [], "effort": [1.5, -2.0]}),
        (cdr.message_layout(JS, "", (), 0, 0, 0), {},
         {"header": {"stamp": {"sec": 7, "nanosec": 123}, "frame_id": ""}, "name": [],
          "position": [], "velocity": [], "effort": []}),
        (cdr.message_layout(POINT, "world"), {"values": [-0.0, np.inf, 3.0]},
         {"header": {"stamp": {"sec": 7, "nanosec": 123}, "frame_id": "world"},
          "point": {"x": -0.0, "y": np.inf, "z": 3.0}}),
    ]  # fmt: skip
    type_names = [JS, JS, POINT]
    for (layout, fields, msg), type_name in zip(cases, type_names, strict=True):
        row = np.empty(1, dtype=layout.dtype)
        row.view(np.uint8)[...] = layout.template
        row["sec"], row["nanosec"] = 7, 123
        for field, value in fields.items():
            row[field] = [value]
        ours = row.tobytes()
        theirs = mcap_ros2_encode(type_name, msg)
        assert ours[:4] == theirs[:4] and np.array_equal(  # NaN != NaN: compare the bits
            np.frombuffer(ours, np.uint8), np.frombuffer(theirs, np.uint8))
        try:
            from rclpy.serialization import deserialize_message, serialize_message
        except ImportError:
            continue
        ros_msg = ros_message(type_name, msg)
        rclpy_bytes = serialize_message(ros_msg)
        padding = _padding(type_name, ours)
        assert [i for i in range(len(ours)) if i not in padding and ours[i] != rclpy_bytes[i]] == []
        back = deserialize_message(ours, type(ros_msg))
        assert cdr.encode_message(type_name, back) == ours


# ---- write_rows: the file of write() -----------------------------------------------------------

ROW_TOPICS = {  # topic -> layout; a mix of headed, scalar and raw payloads
    "joint_states": cdr.message_layout(JS, "", NAMES, 2, 2, 2),
    "contact_wrench": cdr.message_layout(WRENCH, "world"),
    "motor_command": cdr.message_layout(JS, "", NAMES, 0, 0, 2),
    "/clock": cdr.message_layout(CLOCK),
    "lyapunov": cdr.message_layout(FLOAT64),
}


def _row_payloads(n: int, stamps: np.ndarray) -> dict[str, np.ndarray]:
    q, f = special_values(n, 2, 4), special_values(n, 6, 5)
    return {
        "joint_states": cdr.encode_joint_state_block(stamps, "", NAMES, q, -q, 2 * q),
        "contact_wrench": cdr.encode_wrench_stamped_block(stamps, "world", f[:, :3], f[:, 3:]),
        "motor_command": cdr.encode_joint_state_block(stamps, "", NAMES, effort=q),
        "/clock": cdr.encode_clock_block(stamps),
        "lyapunov": cdr.encode_float64_block(q[:, 0]),
    }


def _events(n: int) -> list[tuple[int, str, bytes, int, int]]:
    """task_phase / diagnostics messages before rows 0, 1, a few in the middle, and after the
    last row."""
    out = []
    for i in (0, 0, 1, 37, 38, 38, 250, 251, n - 1, n):
        t = 10 * NS + i * 1_000_000 + 17
        out.append((i, "task_phase", cdr.encode_string(json.dumps({"row": i})), t, t))
    out.append((n, "diagnostics", cdr.encode_diagnostic_array(11 * NS, "", []), 11 * NS, 5))
    return out


def _writer(path: Path, **options: Any) -> BagWriter:
    w = BagWriter(path, **options)
    topics = (*ROW_TOPICS, "task_phase", "diagnostics")
    w.create_topics({t: contract.TOPIC_TYPES[t] for t in topics})
    return w


@pytest.mark.parametrize("options", [
    {"chunk_size": 2500, "chunk_duration_ns": 30_000_000},  # cuts inside rows, both criteria
    {"chunk_size": 1, "chunk_duration_ns": 1},  # a chunk per message
    {},  # the defaults: one chunk
], ids=["small_chunks", "chunk_per_message", "defaults"])  # fmt: skip
def test_write_rows_gives_the_file_of_write(tmp_path: Path, options: dict) -> None:
    n = 600
    rng = np.random.default_rng(9)
    log = 10 * NS + np.cumsum(rng.integers(0, 2_000_000, n))  # repeated log times included
    stamps = log - 40_000
    payloads = _row_payloads(n, stamps)
    events = _events(n)
    pub = {"joint_states": stamps, "contact_wrench": stamps - 1}

    one = tmp_path / "one" / "bag"
    with _writer(one, **options) as w:
        w.write("lyapunov", cdr.encode_float64(-1.0), int(log[0]) - 5)  # an open chunk first
        by_row: dict[int, list] = {}
        for e in events:
            by_row.setdefault(e[0], []).append(e)
        for k in range(n + 1):
            for _, topic, data, lt, pt in by_row.get(k, []):
                w.write(topic, data, lt, pt)
            if k == n:
                break
            for topic, rows in payloads.items():
                p = pub[topic][k] if topic in pub else log[k]
                w.write(topic, rows[k].tobytes(), int(log[k]), int(p))

    rows_bag = tmp_path / "rows" / "bag"
    with _writer(rows_bag, **options) as w:
        w.write("lyapunov", cdr.encode_float64(-1.0), int(log[0]) - 5)
        layout = w.block_layout(ROW_TOPICS)
        for a, b in ((0, 1), (1, 250), (250, 251), (251, n)):  # uneven blocks
            rows = layout.new(b - a)
            for topic in ROW_TOPICS:  # the payload bytes, through the layout's own dtype
                rows[topic] = payloads[topic][a:b].view(layout.dtype[topic])[:, 0]
            mine = [(i - a, *rest) for i, *rest in events if a < i <= b or (a == 0 and i == 0)]
            w.write_rows(layout, rows, log[a:b], {t: p[a:b] for t, p in pub.items()},
                         events=mine)  # fmt: skip

    assert (one / "bag_0.mcap").read_bytes() == (rows_bag / "bag_0.mcap").read_bytes()
    assert (one / "metadata.yaml").read_text() == (rows_bag / "metadata.yaml").read_text()
    reader = BagReader(rows_bag)
    assert reader.complete and reader.message_count == 5 * n + len(events) + 1
    assert [m.log_time_ns for m in reader.messages(raw=True)] == [
        m.log_time_ns for m in BagReader(one).messages(raw=True)]
    with RosbagsReader(rows_bag) as rb:
        assert sum(1 for _ in rb.messages()) == reader.message_count
    with open(rows_bag / "bag_0.mcap", "rb") as fh:
        assert sum(1 for _ in StreamReader(fh, validate_crcs=True).records) > 0


def test_write_block_and_write_rows_agree(tmp_path: Path) -> None:
    n = 333
    log = 3 * NS + np.arange(n, dtype=np.int64) * 1_000_000
    payloads = _row_payloads(n, log)
    a, b = tmp_path / "a" / "bag", tmp_path / "b" / "bag"
    with _writer(a, chunk_size=4000) as w:
        w.write_block(log, payloads)
    with _writer(b, chunk_size=4000) as w:
        layout = w.block_layout([(t, payloads[t].shape[1]) for t in ROW_TOPICS])  # raw bytes
        rows = layout.new(n)
        for topic in ROW_TOPICS:
            rows[topic] = payloads[topic]
        w.write_rows(layout, rows, log)
    assert (a / "bag_0.mcap").read_bytes() == (b / "bag_0.mcap").read_bytes()


def test_write_rows_refuses_bad_input_without_damage(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    w = _writer(bag)
    other = _writer(tmp_path / "other")
    layout = w.block_layout(ROW_TOPICS)
    log = np.array([NS, NS + 1])
    good = layout.new(2)
    bad_calls = [
        (lambda: w.block_layout({"nope": 8}), "'nope' was not created"),
        (lambda: w.block_layout([("lyapunov", 8), ("/lyapunov", 8)]), "given twice"),
        (lambda: w.block_layout({"lyapunov": "8"}), "expected a byte size"),
        (lambda: w.write_rows(other.block_layout(ROW_TOPICS), good, log), "this writer's"),
        (lambda: w.write_rows(layout, layout.new(3), log), r"expected \(2,\) rows"),
        (lambda: w.write_rows(layout, np.zeros(2, np.uint8), log), "rows of layout"),
        (lambda: w.write_rows(layout, good, log[::-1]), "non-decreasing"),
        (lambda: w.write_rows(layout, good, log, {"task_phase": log}), "not in the layout"),
        (lambda: w.write_rows(layout, good, log, {"lyapunov": -log}), ">= 0"),
        (lambda: w.write_rows(layout, good, log, events=[(0, "lyapunov", b"", 1, 1)]),
         "one of the layout's"),
        (lambda: w.write_rows(layout, good, log, events=[(1, "task_phase", b"", 1, 1),
                                                         (0, "task_phase", b"", 1, 1)]),
         "non-decreasing in 0..2"),
        (lambda: w.write_rows(layout, good, log, events=[(3, "task_phase", b"", 1, 1)]),
         "non-decreasing in 0..2"),
    ]  # fmt: skip
    for call, message in bad_calls:
        with pytest.raises(BagError, match=message):
            call()
    other.close()
    assert w.message_count == 0
    w.write_rows(layout, good, log, events=[(2, "task_phase", cdr.encode_string("x"), 2, 2)])
    w.close()
    assert BagReader(bag).message_count == 2 * len(ROW_TOPICS) + 1


def test_close_from_a_signal_handler_during_write_rows_leaves_a_complete_bag(
    tmp_path: Path,
) -> None:
    bag = tmp_path / "interrupted"
    w = BagWriter(bag, chunk_size=3000)
    w.create_topics({"joint_states": JS, "lyapunov": FLOAT64})
    layout = w.block_layout({"joint_states": cdr.message_layout(JS, "", NAMES, 2, 0, 0),
                             "lyapunov": cdr.message_layout(FLOAT64)})  # fmt: skip
    n = 7
    previous = signal.signal(signal.SIGALRM, lambda *_: w.close())
    signal.setitimer(signal.ITIMER_REAL, 0.05)
    k = 0
    try:
        with pytest.raises(BagError, match="is closed"):
            for _ in range(10**7):
                log = NS + (k + np.arange(n)) * 1000
                rows = layout.new(n)
                rows["joint_states"]["sec"], rows["joint_states"]["nanosec"] = 1, log - NS
                rows["joint_states"]["position"] = np.stack([log, log], axis=1)
                rows["lyapunov"]["data"] = log
                w.write_rows(layout, rows, log)
                k += n
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    reader = BagReader(bag)
    assert reader.complete
    got = [m.log_time_ns for m in reader.messages(raw=True)]
    want = [NS + i * 1000 for i in range(k + n) for _ in range(2)]
    assert got == want[: len(got)] and k * 2 - 2 * n <= len(got) <= (k + n) * 2
    js = reader.arrays("joint_states")
    assert js["position"][:, 0].tolist() == (js["log_time_ns"]).astype(float).tolist()
    with RosbagsReader(bag) as rb:
        assert sum(1 for _ in rb.messages()) == len(got)


def test_create_topics_gives_the_file_of_create_topic(tmp_path: Path) -> None:
    a, b = tmp_path / "a" / "bag", tmp_path / "b" / "bag"
    with BagWriter(a) as w:
        for topic, type_name in TOPIC_TYPES.items():
            w.create_topic(topic, type_name)
    with BagWriter(b) as w:
        w.create_topics(TOPIC_TYPES)
        w.create_topics(TOPIC_TYPES)  # again: nothing
    assert (a / "bag_0.mcap").read_bytes() == (b / "bag_0.mcap").read_bytes()
    assert (a / "metadata.yaml").read_text() == (b / "metadata.yaml").read_text()


# ---- the headless recorder ---------------------------------------------------------------------


class _Phase:
    def __init__(self, k: int) -> None:
        self.k = k

    def as_json_dict(self) -> dict:
        return {"phase": f"p{self.k}", "cycle": self.k}


def _run_rows(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A headless run's bound arrays (2 joints, 2 constraints), with NaN and -0.0 in them."""
    rng = np.random.default_rng(seed)
    rows = {key: special_values(n, 2, seed + i) for i, key in enumerate(
        ("q", "dq", "tau", "theta", "dtheta", "U", "U_cmd", "gap", "dgap", "lambda_", "wrench",
         "p_d", "p_nc"))}  # fmt: skip
    rows["V"] = special_values(n, 1, seed + 20)[:, 0]
    rows["stamp"] = np.arange(n, dtype=np.int64) * 1_000_000 + rng.integers(0, 1000)
    return rows


def _sink(path: Path) -> BagSink:
    return BagSink(BagWriter(path), NAMES, ("floor", "wall"), 1000.0)


def _reference_bag(path: Path, rows: dict, changes: set[int], saturated: int) -> None:
    """The recording written message by message with the per-message encoders, in the sink's
    documented order: per sample the headed topics, then clock and lyapunov; after sample k,
    task_phase at a change (and after the first sample), diagnostics when 1 s has passed."""
    n = rows["stamp"].shape[0]
    with BagWriter(path) as w:
        w.create_topics(TOPIC_TYPES)
        next_diag = 0
        for k in range(n):
            t = int(rows["stamp"][k])
            r = {key: v[k] for key, v in rows.items()}

            def xyz(v: np.ndarray) -> list:
                return [float(v[0]), float(v[1]), 0.0]

            w.write(contract.JOINT_STATES, cdr.encode_joint_state(t, "", NAMES, r["q"], r["dq"],
                                                                  r["tau"]), t, t)
            w.write(contract.MOTOR_STATES, cdr.encode_joint_state(
                t, "", NAMES, r["theta"], r["dtheta"], r["U"]), t, t)
            w.write(contract.CONSTRAINT_STATES, cdr.encode_joint_state(
                t, "", ("floor", "wall"), r["gap"], r["dgap"], r["lambda_"]), t, t)
            w.write(contract.CONTACT_WRENCH, cdr.encode_wrench_stamped(
                t, contract.WORLD_FRAME, xyz(r["wrench"])), t, t)
            w.write(contract.MOTOR_COMMAND, cdr.encode_joint_state(t, "", NAMES, effort=r["U_cmd"]),
                    t, t)
            w.write(contract.EE_REFERENCE, cdr.encode_point_stamped(
                t, contract.WORLD_FRAME, xyz(r["p_d"])), t, t)
            w.write(contract.EE_NOMINAL, cdr.encode_point_stamped(
                t, contract.WORLD_FRAME, xyz(r["p_nc"])), t, t)
            w.write(contract.CLOCK, cdr.encode_clock(t), t)
            w.write(contract.LYAPUNOV, cdr.encode_float64(float(r["V"])), t)
            if k == 0 or k in changes:
                w.write(contract.TASK_PHASE,
                        cdr.encode_string(json.dumps(_Phase(k).as_json_dict())), t)
            if t >= next_diag:
                values = {"state": contract.RUNNING, "fault_reason": "", "rate_hz": "1000.0",
                          "overruns": 0, "commands_received": k + 1, "commands_rejected": 0,
                          "commands_saturated": saturated, "commands_missed": 0,
                          "consecutive_missed": 0}  # fmt: skip
                w.write(contract.DIAGNOSTICS, cdr.encode_diagnostic_array(
                    t, "", [recording.diagnostic_status(values)]), t, t)
                next_diag = t + NS


@pytest.mark.parametrize("mode", ["write_step", "write_steps", "mixed"])
def test_sink_gives_the_message_by_message_recording(tmp_path: Path, mode: str) -> None:
    n = 3456
    rows = _run_rows(n)
    changes = {1, 2, 500, 999, 1000, 1001, 2999, n - 1}
    ref = tmp_path / "ref" / "bag"
    _reference_bag(ref, rows, changes, saturated=3)

    bag = tmp_path / mode / "bag"
    sink = _sink(bag)
    sink.bind(rows)
    sink.saturated = 3
    rng = np.random.default_rng(2)
    k = 0
    while k < n:
        if k == 0 or k in changes or mode == "write_step":
            sink.write_step(k, int(rows["stamp"][k]), _Phase(k), k in changes)
            k += 1
            continue
        stop = min([c for c in changes if c > k] + [n])
        if mode == "mixed":
            stop = min(stop, k + int(rng.integers(1, 700)))
        sink.write_steps(k, stop)
        k = stop
    assert sink.samples == n
    sink.close()
    sink.close()  # idempotent
    assert (ref / "bag_0.mcap").read_bytes() == (bag / "bag_0.mcap").read_bytes()
    assert (ref / "metadata.yaml").read_text() == (bag / "metadata.yaml").read_text()
    reader = BagReader(bag)
    js = reader.arrays(contract.JOINT_STATES)
    assert same_bits(js["position"], rows["q"]) and same_bits(js["effort"], rows["tau"])
    assert js["stamp_ns"].tolist() == js["log_time_ns"].tolist() == rows["stamp"].tolist()
    assert same_bits(reader.arrays(contract.LYAPUNOV)["data"], rows["V"])
    with RosbagsReader(bag) as rb:
        assert sum(1 for _ in rb.messages()) == reader.message_count == 9 * n + 1 + len(
            changes) + 4  # task_phase at sample 0 and at the changes; diagnostics at 0..3 s


def test_sink_blocks_bound_what_a_kill_loses(tmp_path: Path) -> None:
    """A block is handed to the writer every BLOCK samples, without waiting for an event."""
    rows = _run_rows(3000)
    sink = _sink(tmp_path / "bag")
    sink.bind(rows)
    sink.write_step(0, int(rows["stamp"][0]), _Phase(0), False)
    sink.write_steps(1, recording.BLOCK - 1)
    assert sink.writer.message_count == 0  # the first block is being filled
    sink.write_steps(recording.BLOCK - 1, recording.BLOCK)
    assert sink.writer.message_count == 9 * recording.BLOCK + 2  # + task_phase, diagnostics
    sink.write_steps(recording.BLOCK, 2 * recording.BLOCK + 5)
    assert sink.writer.message_count == 2 * (9 * recording.BLOCK + 1) + 1
    sink.close()
    assert BagReader(tmp_path / "bag").message_count == 9 * (2 * recording.BLOCK + 5) + 4


def test_write_steps_needs_the_first_sample_from_write_step(tmp_path: Path) -> None:
    sink = _sink(tmp_path / "bag")
    sink.bind(_run_rows(10))
    with pytest.raises(ValueError, match="first sample"):
        sink.write_steps(0, 5)
    sink.write_steps(3, 3)  # nothing
    sink.close()
    assert BagReader(tmp_path / "bag").message_count == 0


def test_write_block_of_many_rows_gives_the_file_of_small_blocks(tmp_path: Path) -> None:
    n = 9000  # more rows than a layout keeps its index columns for
    log = NS + np.arange(n, dtype=np.int64) * 100_000
    payloads = {"lyapunov": cdr.encode_float64_block(special_values(n, 1, 8)[:, 0]),
                "/clock": cdr.encode_clock_block(log)}  # fmt: skip
    a, b = tmp_path / "a" / "bag", tmp_path / "b" / "bag"
    for path, step in ((a, n), (b, 700)):
        with _writer(path) as w:
            for i in range(0, n, step):
                w.write_block(log[i : i + step], {t: p[i : i + step] for t, p in payloads.items()})
    assert (a / "bag_0.mcap").read_bytes() == (b / "bag_0.mcap").read_bytes()
    assert BagReader(a).arrays("clock")["stamp_ns"].tolist() == log.tolist()
