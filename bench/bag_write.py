"""Bag I/O cost: µs per message for the headless paper run's recording (9 topics at 1 kHz).

Writes the contract's 1 kHz topics (joint_states, motor_states, constraint_states,
contact_wrench, clock, motor_command, lyapunov, ee_reference, ee_nominal) for ``--seconds`` of
samples: ``write_rows`` of rows filled in place (``block_layout``, ``cdr.message_layout``),
``write_block`` of ``cdr.*_block`` payloads, ``cdr.encode_*`` + ``write``, ``write`` of
pre-encoded bytes (what the live recorder does), ``write_msg`` of mappings, and the headless
run's recorder (``BagSink``, told per chunk of samples with ``write_steps`` and per sample with
``write_step``: its nine topics plus task_phase and diagnostics). Then reads them back (raw,
decoded, ``arrays``). Prints the chunk period. Times are the thread's CPU time (best of
``--repeats``), which a busy shared machine inflates less than wall-clock time (the final fsync's
wait is not in them).

Usage: ``.venv/bin/python bench/bag_write.py [--seconds S] [--repeats R]``
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from flexjoint_bag import BagReader, BagWriter
from flexjoint_common import contract
from flexjoint_common.msgdefs import cdr
from flexjoint_control.headless.recording import BLOCK, BagSink

clock = time.thread_time
TOPICS = ("joint_states", "motor_states", "constraint_states", "contact_wrench", "/clock",
          "motor_command", "lyapunov", "ee_reference", "ee_nominal")  # fmt: skip
NAMES, CONSTRAINTS = ("joint1", "joint2"), ("floor", "wall")


def writer(path: Path) -> BagWriter:
    w = BagWriter(path)
    for topic in TOPICS:
        w.create_topic(topic, contract.TOPIC_TYPES[topic])
    return w


def run_block(path: Path, stamps: np.ndarray, q: np.ndarray, block: int = 1000) -> None:
    with writer(path) as w:
        for a in range(0, len(stamps), block):
            s, x = stamps[a : a + block], q[a : a + block]
            p = np.hstack([x, np.zeros((len(s), 1))])
            w.write_block(s, {
                "joint_states": (cdr.encode_joint_state_block(s, "", NAMES, x, x, x), s),
                "motor_states": (cdr.encode_joint_state_block(s, "", NAMES, x, x, x), s),
                "constraint_states": (cdr.encode_joint_state_block(s, "", CONSTRAINTS, x, x, x),
                                      s),
                "contact_wrench": (cdr.encode_wrench_stamped_block(s, "world", p), s),
                "/clock": cdr.encode_clock_block(s),
                "motor_command": (cdr.encode_joint_state_block(s, "", NAMES, effort=x), s),
                "lyapunov": cdr.encode_float64_block(x[:, 0]),
                "ee_reference": (cdr.encode_point_stamped_block(s, "world", p), s),
                "ee_nominal": (cdr.encode_point_stamped_block(s, "world", p), s),
            })  # fmt: skip


def run_rows(path: Path, stamps: np.ndarray, q: np.ndarray, block: int = 1000) -> None:
    layouts = {
        "joint_states": cdr.message_layout(cdr.JOINT_STATE, "", NAMES, 2, 2, 2),
        "motor_states": cdr.message_layout(cdr.JOINT_STATE, "", NAMES, 2, 2, 2),
        "constraint_states": cdr.message_layout(cdr.JOINT_STATE, "", CONSTRAINTS, 2, 2, 2),
        "contact_wrench": cdr.message_layout(cdr.WRENCH_STAMPED, "world"),
        "/clock": cdr.message_layout(cdr.CLOCK),
        "motor_command": cdr.message_layout(cdr.JOINT_STATE, "", NAMES, 0, 0, 2),
        "lyapunov": cdr.message_layout(cdr.FLOAT64),
        "ee_reference": cdr.message_layout(cdr.POINT_STAMPED, "world"),
        "ee_nominal": cdr.message_layout(cdr.POINT_STAMPED, "world"),
    }
    with writer(path) as w:
        layout = w.block_layout(layouts)
        rows = layout.new(block)  # the constants once; the fields block after block
        for a in range(0, len(stamps), block):
            s, x = stamps[a : a + block], q[a : a + block]
            r = rows[: len(s)]
            sec, nanosec = cdr.split_stamps(s)
            for topic in layouts:
                msg = r[topic]
                if topic != "lyapunov":
                    msg["sec"], msg["nanosec"] = sec, nanosec
                if topic in ("joint_states", "motor_states", "constraint_states"):
                    msg["position"] = msg["velocity"] = msg["effort"] = x
                elif topic == "motor_command":
                    msg["effort"] = x
                elif topic == "lyapunov":
                    msg["data"] = x[:, 0]
                elif topic != "/clock":
                    msg["values"][:, :2] = x
            w.write_rows(layout, r, s)


class _Phase:
    def as_json_dict(self) -> dict:
        return {"phase": "free", "cycle": 0}


def run_sink(path: Path, stamps: np.ndarray, q: np.ndarray, steps: bool) -> None:
    n = len(stamps)
    rows = {key: q for key in ("q", "dq", "tau", "theta", "dtheta", "U", "U_cmd", "gap", "dgap",
                               "lambda_", "wrench", "p_d", "p_nc")}  # fmt: skip
    rows["V"], rows["stamp"] = q[:, 0], stamps
    sink = BagSink(BagWriter(path), NAMES, CONSTRAINTS, 1000.0)
    sink.bind(rows)
    sink.write_step(0, int(stamps[0]), _Phase(), False)
    if steps:
        for a in range(1, n, 300):  # the compiled loop's chunks of samples
            sink.write_steps(a, min(n, a + 300))
    else:
        for k in range(1, n):
            sink.write_step(k, int(stamps[k]), None, False)
    sink.close()


def run_encode(path: Path, stamps: np.ndarray, q: np.ndarray) -> None:
    with writer(path) as w:
        for k in range(len(stamps)):
            t = int(stamps[k])
            x = q[k].tolist()
            p = (x[0], x[1], 0.0)
            w.write("joint_states", cdr.encode_joint_state(t, "", NAMES, x, x, x), t, t)
            w.write("motor_states", cdr.encode_joint_state(t, "", NAMES, x, x, x), t, t)
            w.write("constraint_states", cdr.encode_joint_state(t, "", CONSTRAINTS, x, x, x), t, t)
            w.write("contact_wrench", cdr.encode_wrench_stamped(t, "world", p), t, t)
            w.write("/clock", cdr.encode_clock(t), t)
            w.write("motor_command", cdr.encode_joint_state(t, "", NAMES, (), (), x), t, t)
            w.write("lyapunov", cdr.encode_float64(x[0]), t)
            w.write("ee_reference", cdr.encode_point_stamped(t, "world", p), t, t)
            w.write("ee_nominal", cdr.encode_point_stamped(t, "world", p), t, t)


def run_raw(path: Path, stamps: np.ndarray, payload: bytes) -> None:
    with writer(path) as w:
        write = w.write
        for t in stamps.tolist():
            for topic in TOPICS:
                write(topic, payload, t, t)


def run_write_msg(path: Path, stamps: np.ndarray, q: np.ndarray) -> None:
    with writer(path) as w:
        for k in range(len(stamps)):
            t = int(stamps[k])
            x = q[k].tolist()
            h = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": ""}
            js = {"header": h, "name": NAMES, "position": x, "velocity": x, "effort": x}
            pt = {"header": h, "point": {"x": x[0], "y": x[1]}}
            for topic in ("joint_states", "motor_states", "constraint_states"):
                w.write_msg(topic, js, t)
            w.write_msg("contact_wrench", {"header": h, "wrench": {"force": {"x": x[0]}}}, t)
            w.write_msg("/clock", {"clock": h["stamp"]}, t)
            w.write_msg("motor_command", {"header": h, "name": NAMES, "effort": x}, t)
            w.write_msg("lyapunov", {"data": x[0]}, t)
            w.write_msg("ee_reference", pt, t)
            w.write_msg("ee_nominal", pt, t)


def best(fn: Callable[[], object], repeats: int, cleanup: Callable[[], None]) -> float:
    times = []
    for _ in range(repeats):
        cleanup()
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds at 1 kHz")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    n = int(args.seconds * 1000)
    stamps = (10**9 + np.arange(n, dtype=np.int64) * 1_000_000)
    q = np.random.default_rng(0).normal(size=(n, 2))
    payload = cdr.encode_joint_state(0, "", NAMES, [1.0, 2.0], [3.0, 4.0], [5.0, 6.0])
    n_msgs = n * len(TOPICS)
    root = Path(tempfile.mkdtemp(prefix="flexjoint-bench-bag-"))
    bag = root / "run"
    try:
        def clean() -> None:
            shutil.rmtree(bag, ignore_errors=True)

        print(f"{n} samples x {len(TOPICS)} topics = {n_msgs} messages")
        cases = {
            "write_rows (in place)": lambda: run_rows(bag, stamps, q),
            "write_block (cdr.*_block)": lambda: run_block(bag, stamps, q),
            "cdr.encode_* + write": lambda: run_encode(bag, stamps, q),
            "write (pre-encoded bytes)": lambda: run_raw(bag, stamps, payload),
            "write_msg (mappings)": lambda: run_write_msg(bag, stamps, q),
        }
        for name, fn in cases.items():
            t = best(fn, args.repeats, clean)
            print(f"  {name:28s} {t / n_msgs * 1e6:6.2f} µs/msg   {t:6.3f} s total")
        print(f"headless run recorder (BagSink, blocks of {BLOCK} samples):")
        for name, steps in (("write_steps (300 samples)", True),
                            ("write_step per sample", False)):  # fmt: skip
            t = best(lambda steps=steps: run_sink(bag, stamps, q, steps), args.repeats, clean)
            print(f"  {name:28s} {t / n * 1e6:6.2f} µs/sample {t:6.3f} s total")
        clean()
        run_block(bag, stamps, q)
        reader = BagReader(bag)
        chunks = reader._scans[0][1].chunks
        size = (bag / "run_0.mcap").stat().st_size
        print(f"  file {size / 1e6:.1f} MB, {len(chunks)} chunks: one every "
              f"{args.seconds / len(chunks):.2f} s of data ({size / len(chunks) / 1024:.0f} KiB)")
        t0 = clock()
        count = sum(1 for _ in reader.messages(raw=True))
        t = clock() - t0
        print(f"  read raw                     {t / count * 1e6:6.2f} µs/msg")
        t0 = clock()
        count = sum(1 for _ in reader.messages("joint_states"))
        t = clock() - t0
        print(f"  read decoded (mcap_ros2)     {t / count * 1e6:6.2f} µs/msg")
        t0 = clock()
        count = len(reader.arrays("joint_states")["log_time_ns"])
        t = clock() - t0
        print(f"  read arrays (one topic)      {t / count * 1e6:6.2f} µs/msg   {t:6.3f} s")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
