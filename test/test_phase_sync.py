"""The controller's phase replica kept in step with the supervisor
(flexjoint_control.task.phase_sync), without ROS, on the samples of a headless closed loop
(10.6 s: a round with every phase).

- snapshot → JSON → restore is complete: a machine restored at any transition continues with
  the supervisor's references and transitions bit for bit;
- a Replica that loses samples (every fifth, and the samples of the transitions themselves)
  disagrees, and after each of the supervisor's announcements its state is the supervisor's;
- a Replica that joins late takes the announced state at once; without losses nothing differs;
- a Replica that saw every sample keeps its own decisions when the supervisor lost samples.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from flexjoint_common.sample import Sample
from flexjoint_control.headless.runner import build_loop, load_run_config
from flexjoint_control.task.phase_machine import PhaseMachine
from flexjoint_control.task.phase_sync import (
    CONFIG_FIELDS,
    STATE_FIELDS,
    Announcement,
    Replica,
    restore,
    snapshot,
)

NS = 1_000_000_000
H_NS = 1_000_000


@pytest.fixture(scope="module")
def run():
    """(samples, per-sample p_d of the supervisor's machine, its announcements, loop)."""
    cfg = load_run_config("config/paper.yaml")
    loop = build_loop(cfg)
    m = loop.machine
    samples, p_d, announcements = [], [], []
    for k in range(10_600):
        s = loop.sample
        n = len(m.transitions)
        ref, cmd = loop.command(s)
        samples.append(s)
        p_d.append(ref.p_d.copy())
        state = json.loads(json.dumps(snapshot(m)))  # as the message carries it
        for ps in m.transitions[n:]:
            announcements.append((k, Announcement(
                k * H_NS, (ps.cycle, ps.phase.value, tuple(ps.active)), state)))  # fmt: skip
        loop.advance(cmd.U)
    assert {a.key[1] for _, a in announcements} >= {"approach", "impact", "constrained",
                                                    "detach", "free"}  # fmt: skip
    return samples, np.array(p_d), announcements, loop


def _fresh(loop) -> PhaseMachine:
    cc = loop.cfg.control
    return PhaseMachine(loop.machine.plan, cc.task, cc.control)


def _V_of(loop, s: Sample):
    law = loop.controller
    return lambda r: law.compute(s, r).V


def test_snapshot_covers_every_field_of_the_machine():
    names = {f.name for f in dataclasses.fields(PhaseMachine)}
    assert names == set(STATE_FIELDS) | set(CONFIG_FIELDS)


def test_a_restored_machine_continues_bit_for_bit(run):
    samples, p_d, announcements, loop = run
    for j in (2, 3, 5, len(announcements) - 2):  # after t_f (force blend), corner, detach
        k0, a = announcements[j]
        m = _fresh(loop)
        restore(m, a.state)
        assert json.loads(json.dumps(snapshot(m))) == a.state
        end = min(k0 + 1500, len(samples))
        for k in range(k0 + 1, end):
            s = samples[k]
            ref = m.update(s, _V_of(loop, s))
            assert np.array_equal(ref.p_d, p_d[k]), (j, k)
        later = [b.key for i, b in announcements if k0 < i < end]
        assert [(p.cycle, p.phase.value, tuple(p.active)) for p in m.transitions] == later


def _follow(run, drop, announcements=None) -> tuple[Replica, list[tuple[int, dict, dict]]]:
    """A Replica on the samples but those ``drop(k)`` says, each announcement delivered once the
    replica has seen a sample stamped at or after it; (replica, [(k, its state, supervisor's)])."""
    samples, _, run_announcements, loop = run
    announcements = run_announcements if announcements is None else announcements
    cc = loop.cfg.control
    texts: list[str] = []
    r = Replica(loop.machine.plan, cc.task, cc.control, 0, texts.append)
    start = Announcement(0, (0, "free", ()), snapshot(_fresh(loop)))
    assert not r.join(start)  # the task's start: nothing to take
    pending = list(announcements)
    after = []
    for k, s in enumerate(samples):
        if drop(k):
            continue
        r.update(s, k * H_NS, _V_of(loop, s))
        while pending and pending[0][0] <= k:
            _, a = pending.pop(0)
            r.announce(a)
            after.append((k, json.loads(json.dumps(snapshot(r.machine))), a.state))
    assert len(texts) == r.disagreements
    return r, after


def test_no_losses_no_disagreement(run):
    r, after = _follow(run, lambda k: False)
    assert r.disagreements == 0 and r.resyncs == 0 and r.agreements == len(after)
    assert all(mine == theirs for _, mine, theirs in after)


def test_lost_samples_resynchronised_at_each_announcement(run):
    _, _, announcements, _ = run
    at_transitions = {k for k, _ in announcements}
    r, after = _follow(run, lambda k: k % 5 == 3 or k in at_transitions)
    assert r.disagreements >= len(announcements) - 1 and r.resyncs >= 1
    # no disagreement survives the supervisor's next message: the replica's state is the
    # supervisor's right after each one
    for k, mine, theirs in after:
        assert mine == theirs, k


def test_late_join_takes_the_announced_state(run):
    samples, p_d, announcements, loop = run
    cc = loop.cfg.control
    k0, a = announcements[4]
    r = Replica(loop.machine.plan, cc.task, cc.control, 0)
    assert r.join(a) and r.resyncs == 1
    for k in range(k0 + 1, k0 + 500):
        ref = r.update(samples[k], k * H_NS, _V_of(loop, samples[k]))
        assert np.array_equal(ref.p_d, p_d[k])
    bad = dict(a.state, seg=dict(a.state["seg"], S=[7]))
    r2 = Replica(loop.machine.plan, cc.task, cc.control, 0, lambda text: None)
    with pytest.raises(ValueError, match="out of range"):
        restore(r2.machine, bad)
    assert r2.machine.phase.value == "free"  # unchanged


def test_a_replica_that_saw_every_sample_keeps_its_state_when_the_supervisor_lost_some(run):
    samples, _, announcements, loop = run
    sup = _fresh(loop)  # a supervisor that lost the samples of every transition but one
    lost = {k for k, _ in announcements[1:]} | {k + 1 for k, _ in announcements[1:]}
    theirs = []
    for k, s in enumerate(samples):
        if k in lost:
            continue
        n = len(sup.transitions)
        sup.update(s, _V_of(loop, s))
        state = json.loads(json.dumps(snapshot(sup)))
        for ps in sup.transitions[n:]:
            theirs.append((k, Announcement(k * H_NS, (ps.cycle, ps.phase.value,
                                                      tuple(ps.active)), state)))  # fmt: skip
    assert [a.stamp_ns for _, a in theirs] != [a.stamp_ns for _, a in announcements]
    r, _ = _follow(run, lambda k: False, theirs)
    assert r.disagreements > 0 and r.resyncs == 0 and not r.lost
    mine = [(p.cycle, p.phase.value, tuple(p.active)) for p in r.machine.transitions]
    assert mine == [a.key for _, a in announcements]  # its own, complete-sample decisions
