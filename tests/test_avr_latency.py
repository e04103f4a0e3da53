"""MOVE request to ACK on the real firmware in simavr at the default rates (tick 200 Hz, telemetry
100 Hz, 3 joints), from the harness's cycle counter (the UART trace: every byte with its CPU cycle,
and each return of core_rx), so the bounds hold however loaded the machine is. Issue 18's targets:
from rest within 5 ms, in motion (onward and reversing) within 10 ms. The ACK waits in the send
path only for the telemetry frame on the wire: one a tick started just before the board read the
request (the frame goes out while the board works), never one made during the work."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import require_avr_toolchain  # noqa: E402

pytestmark = pytest.mark.avr
require_avr_toolchain()

from exo import avrsim                       # noqa: E402
from exo import protocol as P                # noqa: E402
from exo.kinematics import Exo3              # noqa: E402
from exo.link import Link, Nak               # noqa: E402
from exo.planning import plan_reach          # noqa: E402

IDLE, MOVING, FAULT = 1, 2, 5
WALL = 120.0
ROUNDS = 8                  # two MOVEs from rest each, and one mid-move: onward and reversing in turn
REST_WORST_MS = 5.0
IN_MOTION_WORST_MS = 10.0
IN_MOTION_WORK_MS = 7.5     # the board's share of it (ticks run in its yields included): the ladder's tries
SEGMENT_MEDIAN_MS, SEGMENT_WORST_MS = 5.0, 10.0
REACHES = [(-20, 30, 60), (10, 40, 80), (-30, 35, 45), (5, 45, 70)]   # deg: where the hand reaches to
TICK_MS = 1.2               # the firmware's whole tick, worst (bench: about 18k cycles with 5 joints)


def frame_ms(name: str, joints: int) -> float:
    """A frame's time on simavr's line (11 bits a byte at 115200 baud)."""
    return P.wire_len(name, joints) * avrsim.TRACE_BYTE_CYCLES / avrsim.F_CPU * 1e3


def moves(tmp_path, joints: int, rounds: int) -> list[tuple[str, float, float]]:
    """(kind, ms to the ACK, ms of the board's work) of each MOVE of a fixed set."""
    trace = tmp_path / f"trace_j{joints}.txt"
    rng = np.random.default_rng(11)
    kinds = []
    with avrsim.start(speed=0, seed=3, trace=trace, joints=joints) as board, \
            Link(board.port, heartbeat=0.04) as lk:
        lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        lk.param_set("host_timeout_ms", 5000)
        lim = lk.info()["joints"]
        lo = np.array([j["q_min"] for j in lim])
        hi = np.array([j["q_max"] for j in lim])
        for i in range(rounds):
            a, b = rng.uniform(0.3, 0.45, joints), rng.uniform(0.55, 0.7, joints)
            start, goal = (a, b) if i % 2 == 0 else (b, a)
            for q in (start, goal):
                lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
                lk.move(lo + (hi - lo) * q)
                kinds.append("rest")
            t_move = lk.wait_telemetry(lambda t: t["state"] == MOVING, WALL)["t_us"]
            into_us = int(rng.integers(20, 300)) * 1000
            lk.wait_telemetry(lambda t: (t["t_us"] - t_move) % 2**32 >= into_us, WALL)
            onward = i % 2 == 0
            beyond = goal + (goal - start) * 0.5 if onward else start
            try:
                lk.move(lo + (hi - lo) * np.clip(beyond, 0.05, 0.95))
            except Nak:
                pass
            kinds.append("onward" if onward else "reversing")
            lk.wait_telemetry(lambda t: t["state"] in (IDLE, FAULT), WALL)
        board.command("quit")
    replies = [r for r in avrsim.trace_replies(trace, split=True) if r[0] == "MOVE"]
    assert len(replies) == len(kinds)
    assert all(r[1] == "ACK" for r in replies), replies
    return [(k, r[2], r[3]) for k, r in zip(kinds, replies)]


def test_move_latency_within_the_targets(tmp_path):
    got = moves(tmp_path, 3, ROUNDS)
    on_wire = frame_ms("TELEMETRY", 3) + TICK_MS
    for kind, ms, work in got:
        assert ms - work <= on_wire, (kind, ms, work, "the ACK waited for more than the frame on the wire")
    rest = [ms for k, ms, _ in got if k == "rest"]
    assert len(rest) == 2 * ROUNDS
    assert max(rest) <= REST_WORST_MS, sorted(rest)
    for kind in ("onward", "reversing"):
        v = [ms for k, ms, _ in got if k == kind]
        assert len(v) == ROUNDS // 2
        assert max(v) <= IN_MOTION_WORST_MS, (kind, sorted(v))
        assert max(w for k, _, w in got if k == kind) <= IN_MOTION_WORK_MS, (kind, got)


def test_five_joint_move_from_rest_waits_only_for_the_frame_on_the_wire(tmp_path):
    """5 joints: the board's work from rest is about 2 ms, but a telemetry frame takes 5 ms on the
    line here, so the bound is that frame and a tick, not 5 ms."""
    got = moves(tmp_path, 5, 2)
    for kind, ms, work in got:
        if kind == "rest":
            assert work <= 3.0, (kind, ms, work)
        assert ms - work <= frame_ms("TELEMETRY", 5) + TICK_MS, (kind, ms, work)


def test_segment_latency_within_the_targets(tmp_path):
    """The segments of straight-line reaches (Cartesian minimum jerk, fitted by the host), each
    checked over its whole duration before its ACK: median within 5 ms, worst within 10."""
    trace = tmp_path / "trace_seg.txt"
    arm = Exo3()
    with avrsim.start(speed=0, seed=3, trace=trace) as board, Link(board.port, heartbeat=0.04) as lk:
        lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        lk.param_set("host_timeout_ms", 5000)
        for pose in REACHES:
            lk.stop()                                          # at rest: drops what was queued
            q = np.array(lk.wait_telemetry(lambda t: True, WALL)["q_ref"])
            for dur, c in plan_reach(arm.fk(q), arm.fk(np.radians(pose))).segments:
                try:
                    lk.segment(dur, c)
                except Nak:
                    break
        board.command("quit")
    seg = [r[2] for r in avrsim.trace_replies(trace) if r[0] == "SEGMENT" and r[1] == "ACK"]
    assert len(seg) >= 10, seg
    assert np.median(seg) <= SEGMENT_MEDIAN_MS, sorted(seg)
    assert max(seg) <= SEGMENT_WORST_MS, sorted(seg)
