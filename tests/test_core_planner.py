"""Planner of the C core: queue, board moves, stop, hold, replacement, validation."""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from cbuild import load_motion
from refs import hermite5_ref, quintic_ref

ST_OK, ST_NOT_FINITE, ST_BAD_DURATION, ST_LIMIT, ST_SPEED, ST_QUEUE_FULL, ST_DISCONTINUOUS, ST_BAD_STATE = range(8)
IDLE, RUNNING, STOPPING, HOLDING = range(4)
TICK_US = 2000
DT = TICK_US * 1e-6
FX = 2.0 ** 24  # fixed.h
# The tick's reference is fixed point: 2^-24 rad (6e-8) resolution plus the
# integer Horner's few units of 2^-28 * sum|c| (trajectory.c): the AVR float
# evaluation it replaced was good to ~1e-7 rad as well.
Q_TOL = 2e-7
# Its velocity takes 16 bits of tau (trajectory.c): within 1e-4 of the joint's
# maximum speed, a tenth of the linear actuator's per-mille duty step.
V_TOL = 1e-4
N = 3
DEG = math.pi / 180


@pytest.fixture(scope="module")
def m():
    return load_motion()


class Planner:
    def __init__(self, m, q0=None):
        self.m, self.ffi, self.lib = m, m.ffi, m.lib
        self.lib.joint_config_reset()
        self.lib.settings_reset()
        cfg = self.lib.joint_cfg
        self.qmin = np.array([cfg[j].q_min for j in range(N)])
        self.qmax = np.array([cfg[j].q_max for j in range(N)])
        self.vmax = np.array([cfg[j].v_max for j in range(N)])
        q0 = (self.qmin + self.qmax) / 2 if q0 is None else np.asarray(q0, float)
        self.lib.planner_init(self.ffi.new("real_t[]", list(q0)), TICK_US)

    def segment(self, T, coeffs):
        s = self.ffi.new("segment_t *")
        s.duration = T
        for j in range(N):
            for k in range(6):
                s.c[j][k] = coeffs[j][k]
        return s

    def append(self, T, coeffs):
        bad = self.ffi.new("uint8_t *", 0xFF)
        return self.lib.planner_append(self.segment(T, coeffs), bad), bad[0]

    def move(self, q, T):
        bad = self.ffi.new("uint8_t *", 0xFF)
        return self.lib.planner_move_to(self.ffi.new("real_t[]", list(q)), T, bad)

    def step(self, n=1):
        """The tick's reference: fixed point (fixed.h), in rad and rad/s here."""
        q, v = self.ffi.new("int32_t[]", N), self.ffi.new("int32_t[]", N)
        out_q, out_v = [], []
        for _ in range(n):
            self.lib.planner_step(TICK_US, q, v)
            out_q.append(list(q))
            out_v.append(list(v))
        return np.array(out_q) / FX, np.array(out_v) / FX

    def state(self):
        q, v, a = (self.ffi.new("real_t[]", N) for _ in range(3))
        self.lib.planner_state(q, v, a)
        return np.array(list(q)), np.array(list(v)), np.array(list(a))

    def run_until_idle(self, limit_s=400):
        qs, vs = [], []
        for _ in range(int(limit_s / DT)):
            q, v = self.step()
            qs.append(q[0])
            vs.append(v[0])
            if self.lib.planner_mode() == IDLE:
                break
        return np.array(qs), np.array(vs)


def assert_safe(p, qs):
    """Reference inside the limits and never faster than the maximum speed."""
    assert np.all(qs >= p.qmin - Q_TOL) and np.all(qs <= p.qmax + Q_TOL)
    if len(qs) > 1:
        speed = np.abs(np.diff(qs, axis=0)) / DT
        assert np.all(speed <= p.vmax * (1 + 1e-4) + 2 * Q_TOL / DT), speed.max(axis=0) / p.vmax


def assert_piecewise(p, qs, vs, pieces):
    """The executed reference (one row a tick from the start) equals the piecewise polynomial."""
    t = np.arange(1, len(qs) + 1) * DT
    edges = np.cumsum([0] + [T for T, _ in pieces])
    for j in range(N):
        ref, vref = np.empty(len(t)), np.empty(len(t))
        for i, (T, coeffs) in enumerate(pieces):
            sel = (t > edges[i] - 1e-9) & (t <= edges[i + 1] + 1e-9)
            ref[sel], vref[sel], _ = quintic_ref(coeffs[j], T, (t[sel] - edges[i]) / T)
        np.testing.assert_allclose(qs[:, j], ref, atol=Q_TOL)
        np.testing.assert_allclose(vs[:-1, j], vref[:-1], atol=V_TOL * p.vmax[j])   # the last: at rest


def test_board_move_reaches_target_in_given_time(m):
    p = Planner(m)
    target = p.qmin + 0.7 * (p.qmax - p.qmin)
    q0 = p.state()[0]
    T = float(np.max(1.875 * np.abs(target - q0) / p.vmax)) * 1.2
    assert p.move(target, T) == ST_OK
    qs, vs = p.run_until_idle()
    assert len(qs) == pytest.approx(T / DT, abs=2)
    np.testing.assert_allclose(qs[-1], target, atol=Q_TOL)
    assert_safe(p, qs)
    assert p.lib.planner_take_done() == 1
    # the executed reference is the minimum-jerk profile of every joint
    tau = np.arange(1, len(qs) + 1) * DT / T
    tau = np.minimum(tau, 1)
    for j in range(N):
        c = hermite5_ref(q0[j], 0, 0, target[j], 0, 0, T)
        q_ref, v_ref, _ = quintic_ref(c, T, tau)
        np.testing.assert_allclose(qs[:, j], q_ref, atol=Q_TOL)
        np.testing.assert_allclose(vs[:, j], v_ref, atol=V_TOL * p.vmax[j])


def test_shortest_move_respects_speed_and_synchronises(m):
    p = Planner(m)
    target = p.qmax - 0.01
    assert p.move(target, 0.0) == ST_OK
    qs, vs = p.run_until_idle()
    assert_safe(p, qs)
    # the slowest joint runs close to its maximum; all joints finish together
    peak = np.abs(vs).max(axis=0) / p.vmax
    assert peak.max() > 0.9
    moving = np.abs(np.diff(qs, axis=0)) > 1e-12
    last = [np.nonzero(moving[:, j])[0].max() for j in range(N)]
    assert max(last) - min(last) <= 2


def test_move_refuses_bad_targets_and_durations(m):
    p = Planner(m)
    mid = (p.qmin + p.qmax) / 2
    assert p.move(p.qmax + [0.01, 0, 0], 10) == ST_LIMIT
    assert p.move([math.nan, mid[1], mid[2]], 10) == ST_NOT_FINITE
    assert p.move(mid + 0.2, 0.5) == ST_SPEED   # far too fast for Table II speeds
    assert p.move(mid, math.nan) == ST_NOT_FINITE
    assert p.lib.planner_mode() == IDLE          # nothing started


def test_host_segments_run_back_to_back_continuously(m):
    p = Planner(m)
    q0 = p.state()[0]
    # three pieces through two via states with nonzero velocity and acceleration
    via = [q0 + [0.05, 0.02, 0.03], q0 + [0.1, 0.03, 0.05], q0 + [0.12, 0.04, 0.07]]
    vel = [np.array([0.03, 0.005, 0.02]), np.array([0.02, 0.004, 0.01]), np.zeros(3)]
    acc = [np.array([0.001, 0.0, -0.002]), np.array([-0.001, 0.0, 0.001]), np.zeros(3)]
    Ts = [3.0, 2.5, 4.0]
    prev = (q0, np.zeros(3), np.zeros(3))
    pieces = []
    for T, q1, v1, a1 in zip(Ts, via, vel, acc):
        coeffs = [hermite5_ref(prev[0][j], prev[1][j], prev[2][j], q1[j], v1[j], a1[j], T) for j in range(N)]
        assert p.append(T, coeffs) == (ST_OK, 0xFF)
        pieces.append((T, coeffs))
        prev = (q1, v1, a1)
    assert p.lib.planner_depth() == 3
    assert p.lib.planner_start() == ST_OK
    qs, vs = p.run_until_idle()
    assert_safe(p, qs)
    assert_piecewise(p, qs, vs, pieces)
    # continuity: no step in velocity anywhere (second difference bounded)
    assert np.abs(np.diff(vs, axis=0)).max() < 1e-3


def _yielding(p, fn):
    """Run fn at each of the core's yield points (where the board runs due ticks)."""
    cb = p.ffi.callback("void(void)", fn)
    p.lib.core_set_yield(cb)
    return cb


def _fault_at_first_yield(p):
    """A fault (the queue dropped, as safety does) in the tick run at the first yield;
    returns the list of yields seen and the callback to keep alive."""
    calls = []

    def fault():
        if not calls:
            p.lib.planner_abort()
        calls.append(1)
    return calls, _yielding(p, fault)


def test_segment_appended_while_ticks_cross_a_boundary(m):
    """Ticks run inside a SEGMENT's validation and conversion (the board's
    yields) and carry the running segment into the next: the new one still goes
    to the queue's end, and the whole path is the piecewise polynomial."""
    p = Planner(m)
    q0 = p.state()[0]
    via = [q0 + [0.02, 0.01, 0.015], q0 + [0.04, 0.02, 0.03], q0 + [0.05, 0.025, 0.04]]
    vel = [np.array([0.02, 0.01, 0.015]), np.array([0.01, 0.005, 0.01]), np.zeros(3)]
    Ts = [1.0, 1.5, 2.0]
    prev = (q0, np.zeros(3), np.zeros(3))
    pieces = []
    for T, q1, v1 in zip(Ts, via, vel):
        pieces.append((T, [hermite5_ref(prev[0][j], prev[1][j], 0, q1[j], v1[j], 0, T) for j in range(N)]))
        prev = (q1, v1, np.zeros(3))
    for T, coeffs in pieces[:2]:
        assert p.append(T, coeffs) == (ST_OK, 0xFF)
    assert p.lib.planner_start() == ST_OK
    qs, vs = p.step(int(round(0.96 / DT)))            # 20 ticks before the first boundary
    during = []
    cb = _yielding(p, lambda: during.append(p.step(8)))   # a slow board: several due ticks a yield
    try:
        assert p.append(*pieces[2]) == (ST_OK, 0xFF)
    finally:
        p.lib.core_set_yield(p.ffi.NULL)
    assert 8 * len(during) > 40                       # the boundary was crossed in the yields
    assert p.lib.planner_depth() == 2                 # piece 1 ran out, pieces 2 and 3 queued
    rest_q, rest_v = p.run_until_idle()
    qs = np.vstack([qs] + [d[0] for d in during] + [rest_q])
    vs = np.vstack([vs] + [d[1] for d in during] + [rest_v])
    del cb
    assert len(qs) * DT == pytest.approx(sum(Ts), abs=DT)
    assert_piecewise(p, qs, vs, pieces)


def test_queue_dropped_during_validation_refuses_the_segment(m):
    """A fault in a tick run inside a SEGMENT's validation drops the queue
    (safety holds the arm): the segment is refused as BAD_STATE and nothing is
    queued, even one that starts where the arm now rests."""
    p = Planner(m)
    q0 = p.state()[0]
    coeffs = [hermite5_ref(q0[j], 0, 0, q0[j] + 0.02, 0, 0, 5) for j in range(N)]
    calls, cb = _fault_at_first_yield(p)
    try:
        assert p.append(5, coeffs)[0] == ST_BAD_STATE
    finally:
        p.lib.core_set_yield(p.ffi.NULL)
    del cb
    assert calls and p.lib.planner_depth() == 0
    assert p.append(5, coeffs) == (ST_OK, 0xFF)       # the same segment, no fault: queued


def test_move_from_rest_is_made_in_one_piece_at_usual_tick_rates(m):
    """A MOVE from rest is closed form and short: at a tick period of 4 ms or more (board_move.c's
    REST_MOVE_ONE_PIECE_US) it is made without yielding, so no tick (and no telemetry frame it
    would make due) comes between the request and its reply."""
    p = Planner(m)
    q0 = p.state()[0]
    p.lib.planner_init(p.ffi.new("real_t[]", list(q0)), 4000)
    yields = []
    cb = _yielding(p, lambda: yields.append(1))
    try:
        assert p.move(q0 + [0.02, 0.01, 0.015], 1.0) == ST_OK
    finally:
        p.lib.core_set_yield(p.ffi.NULL)
    del cb
    assert yields == []


def test_move_from_rest_runs_due_ticks_at_fast_tick_rates(m):
    """At faster ticks the conversion lets due ticks run between joints (in one piece a tick at
    1 kHz came late): those ticks hold the arm where it rests, and the move then runs the
    minimum-jerk profile from there."""
    p = Planner(m)
    q0 = p.state()[0]
    target, T = q0 + [0.02, 0.01, 0.015], 1.0
    during = []
    cb = _yielding(p, lambda: during.append(p.step()))
    try:
        assert p.move(target, T) == ST_OK
    finally:
        p.lib.core_set_yield(p.ffi.NULL)
    del cb
    assert len(during) >= N
    for q, v in during:
        np.testing.assert_allclose(q[0], q0, atol=Q_TOL)
        assert not v.any()
    qs, vs = p.run_until_idle()
    assert len(qs) == pytest.approx(T / DT, abs=2)
    assert_piecewise(p, qs, vs, [(T, [hermite5_ref(q0[j], 0, 0, target[j], 0, 0, T) for j in range(N)])])


FAST_TICK_US = 1000   # CORE_TICK_HZ_MAX for 3 joints


def test_at_1khz_with_a_tick_in_every_yield_moves_segments_and_replace_are_accepted(m):
    """At a 1 kHz tick a due tick runs at each of the core's yields (more than the board runs): a
    shortest move from rest, host segments appended while the plan runs and a REPLACE 20 ms ahead
    in the last of them are all accepted, and every tick's reference, those inside the checks too,
    is the piecewise polynomial they make (the benchmark's requests, tick_bench.c)."""
    p = Planner(m)
    q0 = p.state()[0]
    p.lib.planner_init(p.ffi.new("real_t[]", list(q0)), FAST_TICK_US)
    dt = FAST_TICK_US * 1e-6
    qb, vb = p.ffi.new("int32_t[]", N), p.ffi.new("int32_t[]", N)
    trace = []

    def tick():
        p.lib.planner_step(FAST_TICK_US, qb, vb)
        trace.append((np.array(list(qb)) / FX, np.array(list(vb)) / FX, p.lib.planner_mode()))
    cb = _yielding(p, tick)
    try:
        target = q0 + 0.01
        assert p.move(target, 0) == ST_OK
        T_move = 1.875 * 0.01 / p.vmax.min()
        while p.lib.planner_mode() != IDLE and len(trace) < 10 / dt:
            tick()
        # the move from rest, to the tick: the ticks in its own yields held the arm at rest
        qs = np.array([q for q, _, _ in trace])
        moving = [mode != IDLE for _, _, mode in trace]
        start = moving.index(True)
        assert start >= N
        np.testing.assert_allclose(qs[:start], np.tile(q0, (start, 1)), atol=Q_TOL)
        t = (np.arange(len(qs) - start) + 1) * dt
        for j in range(N):
            ref = quintic_ref(hermite5_ref(q0[j], 0, 0, target[j], 0, 0, T_move), T_move, np.minimum(t / T_move, 1))[0]
            np.testing.assert_allclose(qs[start:, j], ref, atol=Q_TOL + p.vmax[j] * T_move * 1e-6 * 3)
        # the benchmark's host segments: via points at half speed, then rest
        pieces, q, v = [], target.copy(), np.zeros(N)
        for k in range(4):
            span, v1 = p.vmax * 0.2, (p.vmax * 0.5 if k < 3 else np.zeros(N))
            pieces.append((0.5, [hermite5_ref(q[j], v[j], 0, q[j] + span[j], v1[j], 0, 0.5) for j in range(N)]))
            q, v = q + span, v1
        begin = len(trace)
        for k, (T, coeffs) in enumerate(pieces):
            n = len(trace)
            assert p.append(T, coeffs) == (ST_OK, 0xFF), k
            assert len(trace) - n >= 2 * N                # ticks ran inside its checks
            if k == 1:
                assert p.lib.planner_start() == ST_OK    # the last two go in while it runs
                begin = len(trace)
        # a REPLACE 20 ms ahead, a fifth of the way into the last segment, to rest 0.5 s on
        while len(trace) - begin < 1.6 / dt:
            tick()
        ahead_us = 20000
        at = (len(trace) - begin) * dt + ahead_us * 1e-6 - 1.5
        T_rep = 0.5
        rep = []
        for j in range(N):
            qa, va, aa = quintic_ref(pieces[3][1][j], 0.5, at / 0.5)
            rep.append(hermite5_ref(qa, va, aa, qa + 0.3 * va * T_rep, 0, 0, T_rep))
        bad, n = p.ffi.new("uint8_t *", 0xFF), len(trace)
        assert p.lib.planner_replace(ahead_us, p.segment(T_rep, rep), bad) == ST_OK, bad[0]
        assert len(trace) - n >= 2 * N
        while p.lib.planner_mode() != IDLE and len(trace) - begin < 10 / dt:
            tick()
    finally:
        p.lib.core_set_yield(p.ffi.NULL)
    del cb
    assert p.lib.planner_mode() == IDLE
    qs = np.array([q for q, _, _ in trace[begin:]])
    vs = np.array([v for _, v, _ in trace[begin:]])
    assert np.all(qs >= p.qmin - Q_TOL) and np.all(qs <= p.qmax + Q_TOL)
    assert np.all(np.abs(np.diff(qs, axis=0)) / dt <= p.vmax * (1 + 1e-4) + 2 * Q_TOL / dt)
    # the executed plan: three segments, the fourth up to the instant, then the replacement
    t = (np.arange(len(qs)) + 1) * dt
    edges = [0, 0.5, 1.0, 1.5, 1.5 + at, 1.5 + at + T_rep]
    polys = [(0.5, c, 0.0) for _, c in pieces[:3]] + [(0.5, pieces[3][1], 0.0), (T_rep, rep, 1.5 + at)]
    for j in range(N):
        ref, vref = np.empty(len(t)), np.empty(len(t))
        for i, (T, coeffs, t0) in enumerate(polys):
            sel = (t > edges[i] + 1e-9) & (t <= edges[i + 1] + 1e-9)
            base = edges[i] if i < 4 else t0
            ref[sel], vref[sel], _ = quintic_ref(coeffs[j], T, (t[sel] - base) / T)
        sel = t > edges[-1] + 1e-9
        ref[sel], vref[sel] = quintic_ref(rep[j], T_rep, 1.0)[0], 0
        np.testing.assert_allclose(qs[:, j], ref, atol=2e-6)
        np.testing.assert_allclose(vs[:, j], vref, atol=V_TOL * p.vmax[j] + 1e-5)


def test_move_during_a_replacements_wait_with_ticks_in_its_yields_starts_at_its_beginning(m):
    """A REPLACE from rest waits for its instant on a dwell (running, at rest). A MOVE then, at a
    1 kHz tick with due ticks in its yields, is a move from rest: those ticks held the reference
    where the move starts, so the move runs from its beginning (not as many ticks in, a step in
    velocity that the continuity test refused for a short move) and is accepted."""
    p = Planner(m)
    q0 = p.state()[0]
    p.lib.planner_init(p.ffi.new("real_t[]", list(q0)), FAST_TICK_US)
    dt = FAST_TICK_US * 1e-6
    wait = [hermite5_ref(q0[j], 0, 0, q0[j] + 0.001, 0, 0, 1.0) for j in range(N)]
    bad = p.ffi.new("uint8_t *", 0xFF)
    assert p.lib.planner_replace(1000000, p.segment(1.0, wait), bad) == ST_OK
    qb, vb = p.ffi.new("int32_t[]", N), p.ffi.new("int32_t[]", N)
    for _ in range(10):
        p.lib.planner_step(FAST_TICK_US, qb, vb)
    assert p.lib.planner_mode() == RUNNING
    during = []

    def tick():
        p.lib.planner_step(FAST_TICK_US, qb, vb)
        during.append(np.array(list(qb)) / FX)
    cb = _yielding(p, tick)
    try:
        target, T = q0 + 1e-4, 0.01
        assert p.move(target, T) == ST_OK
    finally:
        p.lib.core_set_yield(p.ffi.NULL)
    del cb
    assert len(during) >= 2
    np.testing.assert_allclose(np.array(during), np.tile(q0, (len(during), 1)), atol=Q_TOL)
    qs, vs = [], []
    for _ in range(int(T / dt) + 5):
        p.lib.planner_step(FAST_TICK_US, qb, vb)
        qs.append(np.array(list(qb)) / FX)
        vs.append(np.array(list(vb)) / FX)
    tau = np.minimum((np.arange(len(qs)) + 1) * dt / T, 1)
    for j in range(N):
        ref, vref, _ = quintic_ref(hermite5_ref(q0[j], 0, 0, target[j], 0, 0, T), T, tau)
        np.testing.assert_allclose(np.array(qs)[:, j], ref, atol=Q_TOL)
        # a move this short outruns the velocity's 16 bits of tau (trajectory.c) a little
        np.testing.assert_allclose(np.array(vs)[:, j], vref, atol=1e-3 * np.abs(vref).max())
    assert p.lib.planner_mode() == IDLE


@settings(max_examples=25, deadline=None)
@given(a=st.lists(st.floats(0, 1), min_size=N, max_size=N), b=st.lists(st.floats(0, 1), min_size=N, max_size=N))
def test_shortest_move_from_rest_stays_inside_and_under_speed(m, a, b):
    """Property: the closed-form shortest move from rest (no whole-segment check), between any
    two poses inside the limits (the limits themselves included), keeps the reference inside
    them and under v_max (the tick's velocity too) within the whole-segment check's own slack
    (docs/segment-check.md), and lasts 1.875 D / v_max of its slowest joint."""
    p = Planner(m)
    qa = np.clip(p.qmin + (p.qmax - p.qmin) * np.array(a), p.qmin, p.qmax)   # the limits exactly at 0 and 1
    qb = np.clip(p.qmin + (p.qmax - p.qmin) * np.array(b), p.qmin, p.qmax)
    assert p.move(qa, 0) == ST_OK
    p.run_until_idle()
    assert p.move(qb, 0) == ST_OK
    qs, vs = p.run_until_idle()
    slack = 2e-6 + 2.0 ** -24 * (np.abs(qa) + 31 * np.abs(qb - qa))
    assert np.all(qs >= p.qmin - slack) and np.all(qs <= p.qmax + slack)
    assert np.all(np.abs(np.diff(qs, axis=0)) / DT <= p.vmax * (1 + 1e-5) + 2 * slack / DT)
    assert np.all(np.abs(vs) <= p.vmax * (1 + 1e-5))
    t0 = max(1.875 * np.max(np.abs(qb - qa) / p.vmax), 0.05)
    assert len(qs) - 1 == pytest.approx(t0 / DT, abs=2)


def test_fault_while_a_move_from_a_moving_state_is_checked_refuses_it(m):
    """A fault in a tick run inside the checks of a MOVE from a moving state drops the plan:
    the move is refused as BAD_STATE and the arm stays where the fault froze it."""
    p = Planner(m)
    q0 = p.state()[0]
    assert p.move(q0 + 0.05, 0) == ST_OK
    p.step(20)
    calls, cb = _fault_at_first_yield(p)
    try:
        assert p.move(q0 + 0.08, 0) == ST_BAD_STATE
    finally:
        p.lib.core_set_yield(p.ffi.NULL)
    del cb
    assert calls and p.lib.planner_mode() == IDLE and p.lib.planner_depth() == 0


LEAD = 20   # ticks: board_move.c's REPLAN_LEAD_US (40 ms) at TICK_US


def _first_move(p, ticks, by=0.01):
    """A shortest move of `by` rad a joint from the middle, `ticks` into it."""
    mid = p.state()[0]
    assert p.move(mid + by, 0) == ST_OK
    return mid, p.step(ticks)


def test_move_back_mid_move_stops_then_goes_from_40ms_on(m):
    """A MOVE back while at speed fits no single quintic: the board stops
    smoothly, then goes from rest. The two are built and converted with due
    ticks run meanwhile (in one piece, 114k cycles: at 1 kHz the arm latched
    FAULT_OVERRUN), so the stop starts where the plan is 40 ms on: until then
    the reference is the first move's, then it is continuous, safe, at the goal."""
    p = Planner(m)
    _, (untouched, _) = _first_move(p, 200)
    untouched = np.vstack([untouched, p.run_until_idle()[0]])
    p = Planner(m)
    mid, (qs, vs) = _first_move(p, 200)
    during, yields = [], []

    def tick_every_third_yield():   # a tick is due only now and then (each one here is 2 ms)
        yields.append(1)
        if len(yields) % 3 == 0:
            during.append(p.step())
    cb = _yielding(p, tick_every_third_yield)
    try:
        assert p.move(mid - 0.01, 0) == ST_OK
    finally:
        p.lib.core_set_yield(p.ffi.NULL)
    del cb
    assert during and p.lib.planner_depth() == 3                   # the first move, the stop, the move back
    lead = []
    while p.lib.planner_depth() == 3:                                 # the first move goes on a while
        lead.append(p.step())
    assert 1 <= len(lead) <= LEAD
    rest_q, rest_v = p.run_until_idle()
    qs = np.vstack([qs] + [d[0] for d in during + lead] + [rest_q])
    vs = np.vstack([vs] + [d[1] for d in during + lead] + [rest_v])
    n = 200 + len(during) + len(lead)
    np.testing.assert_allclose(qs[:n], untouched[:n], atol=Q_TOL)
    assert_safe(p, qs)
    assert np.abs(np.diff(vs, axis=0)).max() < 1e-3                   # no step in velocity
    assert (np.diff(qs[:, 1]) < 0).any()                              # it came back
    np.testing.assert_allclose(qs[-1], mid - 0.01, atol=Q_TOL)


def test_stop_then_go_refused_when_the_plan_outran_its_start(m):
    """Ticks in the yields carry the plan past the point the stop was built
    to start from: the MOVE is refused as BAD_STATE and the first move goes
    on unchanged, to its own goal."""
    p = Planner(m)
    _, (untouched, _) = _first_move(p, 2000, by=0.1)          # 8.3 s, at its peak speed
    untouched = np.vstack([untouched, p.run_until_idle()[0]])
    p = Planner(m)
    mid, (qs, _) = _first_move(p, 2000, by=0.1)
    during = []
    cb = _yielding(p, lambda: during.append(p.step(LEAD)[0]))
    try:
        assert p.move(mid - 0.01, 0) == ST_BAD_STATE
    finally:
        p.lib.core_set_yield(p.ffi.NULL)
    del cb
    assert LEAD * len(during) > LEAD
    assert p.lib.planner_depth() == 1
    qs = np.vstack([qs] + during + [p.run_until_idle()[0]])
    np.testing.assert_allclose(qs, untouched, atol=Q_TOL)


@pytest.mark.parametrize("at, lead, prepared", [(180, LEAD, True), (186, LEAD, True), (186, 2 * LEAD, False)])
def test_stop_then_go_from_inside_a_stream_of_short_segments(m, at, lead, prepared):
    """A shortest move of 0.01 rad streamed as host segments, 20 ms each around
    its peak speed, and a MOVE back `at` ticks in: the point 40 ms on lies
    segments ahead; the stream runs to it, then the stop and the move back,
    continuous, safe, to the goal. The stop is built in integers
    (board_stop_at), whose speed bound fits one even at the peak; where the
    preparation is stale it is built in float, whose looser bound fits none
    there (at the peak, still accelerating), so the stop starts 80 ms on. (No
    ticks in the yields here: a segment ending during the MOVE's checks
    refuses it, BAD_STATE.)"""
    p = Planner(m)
    if not prepared:   # a stop_time a float's last bit away: the same stops, the preparation stale
        p.lib.settings.stop_time = float(np.nextafter(np.float32(p.lib.settings.stop_time), np.float32(1)))
    q0 = p.state()[0]
    D = 0.01
    T = float(np.max(1.875 * D / p.vmax)) * (1 + 1e-6)
    cuts = [0.0, 0.35] + [0.35 + 0.02 * k for k in range(1, p.lib.planner_capacity())]
    pieces = [(b - a, [hermite5_ref(q0[j] + D * min_jerk(a / T), D / T * min_jerk(a / T, 1), D / T ** 2 * min_jerk(a / T, 2),
                                    q0[j] + D * min_jerk(b / T), D / T * min_jerk(b / T, 1), D / T ** 2 * min_jerk(b / T, 2),
                                    b - a) for j in range(N)])
              for a, b in zip(cuts, cuts[1:])]
    for piece in pieces:
        assert p.append(*piece) == (ST_OK, 0xFF)
    assert p.lib.planner_start() == ST_OK
    qs, vs = p.step(at)
    assert p.move(q0 - D, 0) == ST_OK
    ahead = []
    while p.lib.planner_depth() > 2:                                  # the stream goes on until the stop
        ahead.append(p.step())
    assert len(ahead) == lead
    qs = np.vstack([qs] + [r[0] for r in ahead])
    vs = np.vstack([vs] + [r[1] for r in ahead])
    assert_piecewise(p, qs, vs, pieces)
    rest_q, rest_v = p.run_until_idle()
    qs, vs = np.vstack([qs, rest_q]), np.vstack([vs, rest_v])
    assert_safe(p, qs)
    # no step in velocity (a short stop brakes hard: 2 rad/s^2 at the peak, so the second difference)
    assert np.abs(np.diff(vs, n=2, axis=0)).max() < 2.5e-3
    np.testing.assert_allclose(qs[-1], q0 - D, atol=Q_TOL)


def min_jerk(u, order=0):
    """The minimum-jerk profile 10u^3 - 15u^4 + 6u^5 on [0, 1], or its derivative of that order."""
    return [10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 - 60 * u**3 + 30 * u**4, 60 * u - 180 * u**2 + 120 * u**3][order]


def test_discontinuous_segment_refused(m):
    p = Planner(m)
    q0 = p.state()[0]
    coeffs = [hermite5_ref(q0[j] + 0.01, 0, 0, q0[j] + 0.02, 0, 0, 5) for j in range(N)]
    st_, bad = p.append(5, coeffs)
    assert st_ == ST_DISCONTINUOUS and bad == 0
    # a velocity jump is as bad as a position jump
    coeffs = [hermite5_ref(q0[j], 0.01, 0, q0[j] + 0.02, 0, 0, 5) for j in range(N)]
    assert p.append(5, coeffs)[0] == ST_DISCONTINUOUS
    assert p.lib.planner_depth() == 0


def test_queue_full_and_every_invalid_kind(m):
    p = Planner(m)
    q0 = p.state()[0]
    rest = [[q0[j], 0, 0, 0, 0, 0] for j in range(N)]
    for _ in range(p.lib.planner_capacity()):
        assert p.append(1.0, rest)[0] == ST_OK
    assert p.append(1.0, rest)[0] == ST_QUEUE_FULL
    p = Planner(m)
    assert p.append(0.0, rest)[0] == ST_BAD_DURATION
    assert p.append(-1.0, rest)[0] == ST_BAD_DURATION
    assert p.append(1e-4, rest)[0] == ST_BAD_DURATION   # shorter than one tick
    assert p.append(1e6, rest)[0] == ST_BAD_DURATION    # above the maximum
    assert p.append(math.inf, rest)[0] == ST_NOT_FINITE
    bad = [r[:] for r in rest]
    bad[2][3] = math.nan
    assert p.append(1.0, bad) == (ST_NOT_FINITE, 2)
    out = [r[:] for r in rest]
    out[1] = list(hermite5_ref(q0[1], 0, 0, p.qmax[1] + 0.05, 0, 0, 100))
    out[1][0] = q0[1]
    assert p.append(100.0, out)[0] == ST_LIMIT
    fast = [r[:] for r in rest]
    fast[0] = list(hermite5_ref(q0[0], 0, 0, q0[0], 0, 0, 1))
    fast[0][3] += 1.0; fast[0][4] -= 2.0; fast[0][5] += 1.0   # returns to start, but quickly
    assert p.append(1.0, fast) == (ST_SPEED, 0)
    assert p.lib.planner_depth() == 0


def test_stop_decelerates_without_velocity_step(m):
    p = Planner(m)
    target = p.qmin + 0.9 * (p.qmax - p.qmin)
    assert p.move(target, 0.0) == ST_OK
    q1, v1 = p.step(int(8 / DT))
    p.lib.planner_stop()
    assert p.lib.planner_mode() == STOPPING
    q2, v2 = p.run_until_idle()
    qs = np.vstack([q1, q2])
    vs = np.vstack([v1, v2])
    assert_safe(p, qs)
    assert np.abs(np.diff(vs, axis=0)).max() < p.vmax.max() * 0.05   # no step
    assert np.allclose(vs[-1], 0)
    assert len(q2) * DT <= 0.6
    # nor a step in acceleration where the stop begins (it starts from the true one)
    acc = np.diff(vs, axis=0) / DT
    k = len(v1) - 1
    assert np.abs(acc[k] - acc[k - 1]).max() < 0.02 * np.abs(acc[k - 1]).max() + 1e-3


def test_hold_freezes_then_resume_continues(m):
    p = Planner(m)
    target = p.qmin + 0.8 * (p.qmax - p.qmin)
    assert p.move(target, 0.0) == ST_OK
    p.step(int(5 / DT))
    p.lib.planner_hold()
    held, hv = p.step(200)
    assert np.ptp(held, axis=0).max() == 0 and np.all(hv == 0)
    assert p.lib.planner_resume() == ST_OK
    qs, _ = p.run_until_idle()
    np.testing.assert_allclose(qs[-1], target, atol=Q_TOL)
    assert np.abs(qs[0] - held[-1]).max() <= p.vmax.max() * DT * 1.01   # no jump at resume


def test_new_target_mid_motion_is_continuous(m):
    p = Planner(m)
    a = p.qmin + 0.8 * (p.qmax - p.qmin)
    b = p.qmin + 0.3 * (p.qmax - p.qmin)
    assert p.move(a, 0.0) == ST_OK
    q1, v1 = p.step(int(6 / DT))
    before = p.state()
    assert p.move(b, 0.0) == ST_OK
    after = p.state()
    for x, y in zip(before[:2], after[:2]):
        np.testing.assert_allclose(x, y, atol=1e-12)   # position, velocity kept
    # and the acceleration, as the slots' integers give it: the new segment's
    # own is its start value rounded to its mantissas
    np.testing.assert_allclose(before[2], after[2], rtol=1e-6, atol=1e-9)
    q2, v2 = p.run_until_idle()
    qs = np.vstack([q1, q2])
    assert_safe(p, qs)
    # the end within the mantissas' rounding: a 33 s move from speed has coefficients
    # near 2^5 rad, so 6 roundings of 2^-23 rad
    np.testing.assert_allclose(qs[-1], b, atol=4e-7)
    assert np.abs(np.diff(np.vstack([v1, v2]), axis=0)).max() < 1e-3


def test_queue_running_dry_away_from_rest_stops_smoothly(m):
    p = Planner(m)
    q0 = p.state()[0]
    v1 = p.vmax * 0.5
    coeffs = [hermite5_ref(q0[j], 0, 0, q0[j] + v1[j] * 1.0, v1[j], 0, 2.0) for j in range(N)]
    assert p.append(2.0, coeffs)[0] == ST_OK
    assert p.lib.planner_start() == ST_OK
    qs, vs = p.run_until_idle()
    assert_safe(p, qs)
    assert np.allclose(vs[-1], 0)
    assert np.abs(np.diff(vs, axis=0)).max() < p.vmax.max() * 0.05


wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-5, 5))


@settings(max_examples=150, deadline=None)
@given(ops=st.lists(st.tuples(st.integers(0, 6), st.lists(wild, min_size=4, max_size=4),
                              st.integers(1, 400)), max_size=12))
def test_no_call_sequence_leaves_limits_or_speed(m, ops):
    """Property: whatever is asked, the reference stays inside the limits and under v_max,
    also with ticks run inside a move's or a segment's checks (the board's yields)."""
    p = Planner(m)
    trace = [p.state()[0]]
    per_yield = [0]

    def in_yield():
        for _ in range(per_yield[0]):
            trace.extend(p.step()[0])
    cb = _yielding(p, in_yield)
    try:
        run_ops(p, ops, trace, per_yield)
    finally:
        p.lib.core_set_yield(p.ffi.NULL)
    del cb
    assert_safe(p, np.array(trace))


def run_ops(p, ops, trace, per_yield):
    for op, xs, ticks in ops:
        per_yield[0] = ticks % 3
        if op == 0:
            p.move(xs[:3], xs[3])
        elif op == 1:
            q0, v0, a0 = p.state()
            T = xs[3]
            coeffs = [[q0[j], v0[j] * T if math.isfinite(T) else 0, xs[j], xs[(j + 1) % 3], xs[j] * 2, -xs[j]]
                      for j in range(N)]
            p.append(T, coeffs)
        elif op == 2:
            p.lib.planner_start()
        elif op == 3:
            p.lib.planner_stop()
        elif op == 4:
            p.lib.planner_hold()
        elif op == 5:
            p.lib.planner_resume()
        else:
            p.lib.planner_abort()
        per_yield[0] = 0
        q, _ = p.step(ticks)
        trace.extend(q)


@pytest.mark.parametrize("t1,t2", [(3.0, 1.0), (6.0, 2.0), (10.0, 0.5), (2.0, 3.0)])
def test_retarget_from_an_accelerating_state_finds_a_duration(m, t1, t2):
    """Shortest-duration moves planned mid-motion: a longer move is not always
    slower (a large initial acceleration grows with T^2), so the planner must
    search both ways (a reproduction from the streaming CLI)."""
    p = Planner(m, q0=np.radians([-5, 40, 55]))
    a, b = np.radians([13.85, 32.06, 61.28]), np.radians([-8, 38, 62])
    assert p.move(a, 0.0) == ST_OK
    q1, _ = p.step(int(t1 / DT))
    assert p.move(b, 0.0) == ST_OK
    q2, _ = p.step(int(t2 / DT))
    assert p.move(a, 0.0) == ST_OK
    q3, _ = p.run_until_idle()
    qs = np.vstack([q1, q2, q3])
    assert_safe(p, qs)
    np.testing.assert_allclose(qs[-1], a, atol=Q_TOL)


def _to_rest(q0, v0, a0, q1, t):
    """board_move.c's to_rest in the same double operations."""
    h, V, A = q1 - q0, v0 * t, a0 * t * t
    return [q0, V, A / 2, 10 * h - 6 * V - 3 * A / 2, -15 * h + 8 * V + 3 * A / 2, 6 * h - 3 * V - A / 2]


def _ladder_duration(p, q1):
    """The shortest duration of a MOVE from the reference state: board_move.c's ladder of durations
    0.75 t0 ... 3.8 t0, each tried with the exact whole-segment check of every joint and nothing else;
    None where none passes (the board stops, then goes)."""
    q0, v0, a0 = p.state()
    f32 = lambda x: float(np.float32(x))   # noqa: E731  (the C's float literals)
    shortest = f32(0.05)
    t0 = max(max(1.875 * abs(q1[j] - q0[j]) / p.vmax[j] for j in range(N)), 0.0)
    t0 = max(t0, shortest)
    f = 0.75
    for _ in range(5):
        t = t0 * f
        if t >= shortest and t * 1e6 >= TICK_US and t <= 600:
            if all(p.lib.segment_check_joint(p.ffi.new("real_t[6]", _to_rest(q0[j], v0[j], a0[j], q1[j], t)), t,
                                             p.qmin[j], p.qmax[j], p.vmax[j]) == ST_OK for j in range(N)):
                return t
        f *= 1.5
    return None


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.05, 0.95), min_size=2 * N, max_size=2 * N), st.floats(0.02, 0.98))
def test_shortest_move_from_a_moving_state_takes_the_ladders_duration(m, fractions, into):
    """A MOVE mid-motion takes the shortest duration of the ladder whose segment passes the exact check:
    the cheap refusals the board makes on the way (a speed halfway surely over the maximum) skip only
    durations the check refuses. Speeds 20 x the defaults keep the moves short."""
    p = Planner(m)
    for j in range(N):
        p.lib.joint_cfg[j].v_max *= 20
    p.vmax = p.vmax * 20
    p.lib.planner_init(p.ffi.new("real_t[]", list((p.qmin + p.qmax) / 2)), TICK_US)
    f = np.array(fractions)
    a, b = p.qmin + f[:N] * (p.qmax - p.qmin), p.qmin + f[N:] * (p.qmax - p.qmin)
    assert p.move(a, 0) == ST_OK
    first = float(np.max(1.875 * np.abs(a - (p.qmin + p.qmax) / 2) / p.vmax))
    p.step(max(1, int(into * first / DT)))
    _, v0, a0 = p.state()
    assume(p.lib.planner_mode() == RUNNING and (np.any(v0 != 0) or np.any(a0 != 0)))   # else the move from rest
    expected = _ladder_duration(p, b)
    assert p.move(b, 0) == ST_OK
    qs, _ = p.run_until_idle()
    assert_safe(p, qs)
    np.testing.assert_allclose(qs[-1], b, atol=2e-6)   # within the mantissas' rounding (coefficients to 2^4 rad)
    if expected is not None:   # one segment of that duration (else a stop, then a move from rest)
        assert abs(len(qs) * DT - expected) <= 1.5 * DT, (len(qs) * DT, expected)
