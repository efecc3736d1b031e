"""CONTRACT.md "Command semantics", rule by rule, on the pure CommandGate (no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexjoint_common.contract import DIAGNOSTIC_KEYS, FAULT, RUNNING, WAITING
from flexjoint_sim.command_gate import REJECT_REASONS, CommandGate

NAMES = ("joint1", "joint2")
LIMIT = (200.0, 100.0)
H_NS = 1_000_000  # 1 ms between samples


def make(max_missed: int = 20, **kw) -> CommandGate:
    return CommandGate(NAMES, LIMIT, max_missed, **kw)


def running_gate(max_missed: int = 20) -> tuple[CommandGate, int]:
    """A gate that has applied one on-time command for sample 0; returns (gate, next stamp)."""
    g = make(max_missed)
    assert g.offer(list(NAMES), [1.0, 2.0], stamp_ns=0).accepted
    a = g.tick(0)
    assert (a.brake, a.missed, a.state) == (False, False, RUNNING)
    return g, H_NS


def test_starts_waiting_with_brakes_and_counts_no_misses():
    g = make()
    for k in range(100):
        a = g.tick(k * H_NS)
        assert a.brake and not a.missed and a.state == WAITING
        np.testing.assert_array_equal(a.U, [0.0, 0.0])
    s = g.status()
    assert s["commands_missed"] == 0 and s["consecutive_missed"] == 0 and s["state"] == WAITING


def test_first_valid_command_enters_running_and_releases_brakes():
    g = make()
    g.tick(0)
    v = g.offer(["joint1", "joint2"], [3.0, -4.0], stamp_ns=0)
    assert v.accepted and v.reason == "" and not v.saturated
    assert g.state == RUNNING
    a = g.tick(0)
    assert not a.brake and not a.missed
    np.testing.assert_array_equal(a.U, [3.0, -4.0])


def test_zero_order_hold_applies_latest_valid_command():
    g, s = running_gate()
    g.offer(list(NAMES), [5.0, 6.0], stamp_ns=s)
    np.testing.assert_array_equal(g.tick(s).U, [5.0, 6.0])
    # a missed step reuses the held command
    a = g.tick(2 * s)
    assert a.missed
    np.testing.assert_array_equal(a.U, [5.0, 6.0])


def test_names_matched_in_any_order():
    g, s = running_gate()
    v = g.offer(["joint2", "joint1"], [7.0, -8.0], stamp_ns=s)
    assert v.accepted
    np.testing.assert_array_equal(g.tick(s).U, [-8.0, 7.0])


def test_accepts_array_array_effort_like_a_message():
    import array

    g, s = running_gate()
    assert g.offer(list(NAMES), array.array("d", [1.5, 2.5]), stamp_ns=s).accepted
    np.testing.assert_array_equal(g.tick(s).U, [1.5, 2.5])


@pytest.mark.parametrize(
    ("names", "effort", "pos", "vel", "reason"),
    [
        (["joint1", "joint2"], [1.0, math.nan], 0, 0, "non_finite"),
        (["joint1", "joint2"], [math.inf, 1.0], 0, 0, "non_finite"),
        (["joint1", "joint2"], [-math.inf, 1.0], 0, 0, "non_finite"),
        (["joint1", "joint2"], ["a", "b"], 0, 0, "non_finite"),
        (["joint1", "jointX"], [1.0, 2.0], 0, 0, "unknown_joint"),
        (["joint1", "joint2", "joint3"], [1.0, 2.0, 3.0], 0, 0, "unknown_joint"),
        (["joint1", "joint1"], [1.0, 2.0], 0, 0, "duplicate_joint"),
        (["joint1"], [1.0], 0, 0, "missing_joint"),
        ([], [], 0, 0, "missing_joint"),
        (["joint1", "joint2"], [1.0], 0, 0, "size_mismatch"),
        (["joint1", "joint2"], [1.0, 2.0, 3.0], 0, 0, "size_mismatch"),
        (["joint1", "joint2"], [[1.0, 2.0]], 0, 0, "size_mismatch"),
        (["joint1", "joint2"], [1.0, 2.0], 2, 0, "position_not_empty"),
        (["joint1", "joint2"], [1.0, 2.0], 0, 2, "velocity_not_empty"),
    ],
)
def test_invalid_command_rejected_whole_and_counted(names, effort, pos, vel, reason):
    assert reason in REJECT_REASONS
    g, s = running_gate()
    v = g.offer(names, effort, pos, vel, stamp_ns=s)
    assert not v.accepted and v.reason == reason and v.detail
    st = g.status()
    assert st["commands_rejected"] == 1 and st[f"rejected.{reason}"] == 1
    assert st["commands_received"] == 2
    assert reason in st["last_rejection"]
    # keeps running on the last valid command; the rejected one is not "the command for s"
    a = g.tick(s)
    assert a.state == RUNNING and a.missed and not a.brake
    np.testing.assert_array_equal(a.U, [1.0, 2.0])


def test_undecodable_command_rejected_as_malformed():
    g, _ = running_gate()
    v = g.offer_malformed("truncated CDR")
    assert not v.accepted and v.reason == "malformed"
    st = g.status()
    assert st["rejected.malformed"] == 1 and st["commands_rejected"] == 1
    assert st["commands_received"] == 2 and "truncated" in st["last_rejection"]
    g.latch_fault("x")
    assert g.offer_malformed("again").reason == "ignored_in_fault"


def test_rejected_command_does_not_leave_waiting():
    g = make()
    assert not g.offer(["joint1"], [1.0], stamp_ns=0).accepted
    assert g.state == WAITING
    assert g.tick(0).brake


def test_stale_stamp_rejected_equal_stamp_replaces():
    g, s = running_gate()
    assert g.offer(list(NAMES), [1.0, 1.0], stamp_ns=5 * s).accepted
    v = g.offer(list(NAMES), [9.0, 9.0], stamp_ns=5 * s - 1)
    assert not v.accepted and v.reason == "stale_stamp"
    v = g.offer(list(NAMES), [2.0, 3.0], stamp_ns=5 * s)
    assert v.accepted
    np.testing.assert_array_equal(g.tick(5 * s).U, [2.0, 3.0])
    assert g.status()["rejected.stale_stamp"] == 1


def test_saturation_clips_per_joint_and_counts_per_command():
    g, s = running_gate()
    v = g.offer(list(NAMES), [500.0, -150.0], stamp_ns=s)  # both joints beyond their limits
    assert v.accepted and v.saturated
    np.testing.assert_array_equal(v.U, [200.0, -100.0])
    np.testing.assert_array_equal(g.tick(s).U, [200.0, -100.0])
    assert g.status()["commands_saturated"] == 1  # one command, two clipped torques
    assert g.offer(list(NAMES), [200.0, -100.0], stamp_ns=2 * s).saturated is False
    assert g.status()["commands_saturated"] == 1


def test_deadline_late_command_counts_missed_then_is_held():
    g, s = running_gate()
    a = g.tick(s)  # the command for sample 1 did not arrive before this tick
    assert a.missed and g.status()["consecutive_missed"] == 1
    # it arrives late (stamp s), before the tick of sample 2: the step for sample 2 needs
    # stamp 2s, so it is missed too, but the late command becomes the held one
    assert g.offer(list(NAMES), [4.0, 4.0], stamp_ns=s).accepted
    a = g.tick(2 * s)
    assert a.missed
    np.testing.assert_array_equal(a.U, [4.0, 4.0])
    assert g.offer(list(NAMES), [5.0, 5.0], stamp_ns=3 * s).accepted
    a = g.tick(3 * s)
    assert not a.missed
    st = g.status()
    assert st["commands_missed"] == 2 and st["consecutive_missed"] == 0


def test_a_command_counts_for_one_tick_only():
    g, s = running_gate()
    g.offer(list(NAMES), [1.0, 1.0], stamp_ns=s)
    assert not g.tick(s).missed
    assert g.tick(2 * s).missed  # no new command: missed although the held one is recent


def test_fault_after_exactly_max_missed_consecutive_misses():
    g, s = running_gate(max_missed=20)
    g.offer(list(NAMES), [3.0, -3.0], stamp_ns=s)
    g.tick(s)
    for k in range(2, 21):  # 19 misses: still running, reusing U
        a = g.tick(k * s)
        assert a.missed and not a.brake and a.state == RUNNING
        np.testing.assert_array_equal(a.U, [3.0, -3.0])
    assert g.status()["consecutive_missed"] == 19
    a = g.tick(21 * s)  # the 20th miss latches the fault but still reuses U
    assert a.missed and not a.brake and a.state == FAULT
    np.testing.assert_array_equal(a.U, [3.0, -3.0])
    st = g.status()
    assert st["state"] == FAULT and "20 consecutive" in st["fault_reason"]
    assert st["commands_missed"] == 20 and st["consecutive_missed"] == 20
    a = g.tick(22 * s)  # brakes from the next step, misses no longer counted
    assert a.brake and not a.missed and a.state == FAULT
    np.testing.assert_array_equal(a.U, [0.0, 0.0])
    assert g.status()["commands_missed"] == 20


def test_skipped_periods_of_a_late_tick_count_as_missed_deadlines():
    """A tick that comes late (the arm's loop stalled) counts the periods it skipped: the held
    command is never applied more than max_missed_commands periods after its deadline."""
    g, s = running_gate(max_missed=20)
    g.offer(list(NAMES), [3.0, -3.0], stamp_ns=s)
    a = g.tick(s, skipped=5)  # on time for its sample, but 5 periods late
    assert a.missed and not a.brake and a.state == RUNNING
    assert g.status()["consecutive_missed"] == 5 and g.status()["commands_missed"] == 5
    g.offer(list(NAMES), [1.0, 1.0], stamp_ns=2 * s)
    assert not g.tick(2 * s).missed and g.status()["consecutive_missed"] == 0
    # 10 misses, then a tick 9 periods late and missed: 20 in all, the 20th still reuses U
    for k in range(3, 13):
        g.tick(k * s)
    a = g.tick(13 * s, skipped=9)
    assert a.state == FAULT and not a.brake
    np.testing.assert_array_equal(a.U, [1.0, 1.0])
    assert "9 of them skipped" in g.status()["fault_reason"]
    # beyond max_missed_commands in one late tick: braked at once, the command not applied
    g, s = running_gate(max_missed=20)
    g.offer(list(NAMES), [3.0, -3.0], stamp_ns=s)
    a = g.tick(s, skipped=100)
    assert a.state == FAULT and a.brake and a.missed
    np.testing.assert_array_equal(a.U, [0.0, 0.0])
    assert g.status()["consecutive_missed"] == 100


def test_an_on_time_command_resets_the_consecutive_count():
    g, s = running_gate(max_missed=3)
    g.tick(s)
    g.tick(2 * s)
    g.offer(list(NAMES), [0.0, 0.0], stamp_ns=3 * s)
    assert not g.tick(3 * s).missed
    g.tick(4 * s)
    g.tick(5 * s)
    assert g.state == RUNNING
    assert g.tick(6 * s).state == FAULT
    assert g.status()["commands_missed"] == 5


def test_commands_ignored_in_fault_until_reset_then_waiting():
    g, s = running_gate(max_missed=1)
    assert g.tick(s).state == FAULT
    v = g.offer(list(NAMES), [1.0, 1.0], stamp_ns=2 * s)
    assert not v.accepted and v.reason == "ignored_in_fault"
    assert not g.offer_array([1.0, 1.0]).accepted
    assert g.tick(2 * s).brake
    st = g.status()
    assert st["commands_ignored"] == 2 and st["commands_rejected"] == 0
    ok, msg = g.reset()
    assert ok and "cleared" in msg
    assert g.state == WAITING and g.status()["fault_reason"] == ""
    assert g.status()["consecutive_missed"] == 0
    a = g.tick(3 * s)
    assert a.brake and a.state == WAITING and not a.missed
    np.testing.assert_array_equal(a.U, [0.0, 0.0])
    # waiting again: the next valid command enters running
    assert g.offer(list(NAMES), [2.0, 2.0], stamp_ns=3 * s).accepted
    a = g.tick(3 * s)
    assert a.state == RUNNING and not a.brake
    np.testing.assert_array_equal(a.U, [2.0, 2.0])


def test_reset_keeps_the_stale_floor_and_drops_the_held_command():
    g, s = running_gate(max_missed=1)
    g.offer(list(NAMES), [1.0, 1.0], stamp_ns=10 * s)
    g.tick(10 * s)
    g.tick(11 * s)
    assert g.state == FAULT
    g.reset()
    np.testing.assert_array_equal(g.held, [0.0, 0.0])
    assert g.offer(list(NAMES), [1.0, 1.0], stamp_ns=9 * s).reason == "stale_stamp"
    assert g.state == WAITING


def test_reset_outside_fault():
    g = make()
    assert g.reset() == (True, "no fault latched; already waiting for a command")
    g, _ = running_gate()
    ok, msg = g.reset()
    assert not ok and "running" in msg and g.state == RUNNING


def test_offer_array_in_joints_parameter_order_judged_by_arrival():
    g = make(array_joints=("joint2", "joint1"))
    g.tick(0)
    v = g.offer_array([10.0, 20.0])
    assert v.accepted and g.state == RUNNING
    a = g.tick(0)
    assert not a.missed
    np.testing.assert_array_equal(a.U, [20.0, 10.0])
    # arrival between two ticks is on time, whatever the sample stamp
    g.offer_array([1.0, 2.0])
    assert not g.tick(123 * H_NS).missed
    assert g.tick(124 * H_NS).missed
    assert not g.offer_array([1.0]).accepted
    assert not g.offer_array([1.0, math.nan]).accepted
    assert g.offer_array([1e6, -1e6]).saturated
    st = g.status()
    assert st["rejected.size_mismatch"] == 1 and st["rejected.non_finite"] == 1
    assert st["commands_saturated"] == 1


def test_unstamped_commands_never_stale_stamped_ones_keep_the_floor():
    g, s = running_gate()
    g.offer(list(NAMES), [1.0, 1.0], stamp_ns=5 * s)
    assert g.offer_array([2.0, 2.0]).accepted
    assert g.offer_array([2.0, 2.0], stamp_ns=4 * s).reason == "stale_stamp"
    assert g.offer(list(NAMES), [1.0, 1.0], stamp_ns=4 * s).reason == "stale_stamp"


def test_command_ready_is_what_lockstep_waits_for():
    g = make()
    assert not g.command_ready(0)
    g.offer(list(NAMES), [0.0, 0.0], stamp_ns=0)
    assert g.command_ready(0) and not g.command_ready(H_NS)
    g.tick(0)
    assert not g.command_ready(0)


def test_applied_and_held_arrays_are_frozen_copies():
    g = make()
    effort = np.array([1.0, 2.0])
    g.offer(list(NAMES), effort, stamp_ns=0)
    effort[0] = 99.0  # the caller's array is neither held nor frozen
    a = g.tick(0)
    np.testing.assert_array_equal(a.U, [1.0, 2.0])
    with pytest.raises(ValueError):
        a.U[0] = 5.0


def test_status_has_the_contract_keys_first_and_overruns_fed_by_node():
    g = make()
    g.note_overrun()
    g.note_overrun(2)
    st = g.status(rate_hz=999.5)
    assert tuple(st)[: len(DIAGNOSTIC_KEYS)] == DIAGNOSTIC_KEYS
    assert st["overruns"] == 3 and st["rate_hz"] == 999.5 and st["state"] == WAITING


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"joint_names": ("a", "a"), "torque_limit": (1.0, 1.0)}, "unique"),
        ({"joint_names": (), "torque_limit": ()}, "unique"),
        ({"joint_names": ("a", "b"), "torque_limit": (1.0,)}, "torque_limit"),
        ({"joint_names": ("a", "b"), "torque_limit": (1.0, -1.0)}, "torque_limit"),
        ({"joint_names": ("a", "b"), "torque_limit": (1.0, math.nan)}, "torque_limit"),
        ({"joint_names": ("a", "b"), "torque_limit": (1, 1), "max_missed_commands": 0}, ">= 1"),
        ({"joint_names": ("a", "b"), "torque_limit": (1, 1), "array_joints": ("a",)}, "perm"),
    ],
)
def test_bad_construction_is_a_clear_error(kw, match):
    with pytest.raises(ValueError, match=match):
        CommandGate(**kw)


def test_latch_fault_from_outside_brakes_and_ignores_commands():
    g, s = running_gate()
    g.latch_fault("plant error")
    a = g.tick(s)
    assert a.brake and a.state == FAULT and g.status()["fault_reason"] == "plant error"
    assert g.offer(list(NAMES), [1.0, 1.0], stamp_ns=s).reason == "ignored_in_fault"
    assert g.reset()[0] and g.state == WAITING
