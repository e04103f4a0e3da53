"""REPLACE through the whole C core (bytes in, bytes out): a host segment that
takes over the plan at a future instant on the board's time base, starting at
the reference state there. Accepted ones are followed from that instant on;
refused ones (the instant passed, the state does not join, the segment leaves
a limit) carry their reason and change nothing."""
import numpy as np
import pytest

from cbuild import load_core
from exo import protocol as P
from protocol_harness import Board, FAULT, HOLDING, IDLE, MOVING, N
from refs import hermite5_ref, quintic_ref
from test_protocol_commands import expect_nak, mj_segment

ST = P.ST
TOL_Q = 2e-6          # rad: the reference is fixed point (2^-24 rad) from a double build


@pytest.fixture(scope="module")
def m():
    return load_core()


@pytest.fixture
def ready(m):
    m.lib.persist_ram_erase()
    m.lib.persist_ram_fail_writes(0)
    b = Board(m)
    b.hello()
    return b


def plan_state(seg: dict, t_s: float):
    """q, v, a of a segment dict t_s seconds into it (numpy reference)."""
    T = seg["duration"]
    tau = min(max(t_s / T, 0.0), 1.0)
    out = np.array([quintic_ref(c, T, tau) for c in seg["c"]])
    return out[:, 0], out[:, 1], out[:, 2]


def start_plan(b: Board, q1, T: float):
    """Queue the minimum-jerk segment from the reference to q1 and start it;
    returns it and the board time its plan time 0 falls on (the START's tick)."""
    seg = mj_segment(list(b.qref()), list(q1), T)
    assert b.request("SEGMENT", **seg).name == "ACK"
    assert b.request("START").name == "ACK"
    return seg, b.s.now_us


def replan(seg: dict, t0: int, at_us: int, q2, T2: float) -> dict:
    """The quintic from the plan's state at board time at_us to q2 at rest."""
    q, v, a = plan_state(seg, (at_us - t0) * 1e-6)
    return dict(duration=T2, c=[list(hermite5_ref(q[j], v[j], a[j], q2[j], 0, 0, T2)) for j in range(N)])


def run(b: Board, ticks: int):
    """(board time, reference) after each of the next ticks."""
    out = []
    for _ in range(ticks):
        b.tick()
        out.append((b.s.now_us, b.qref()))
    return out


def test_replacement_is_followed_from_its_instant(ready):
    b = ready
    q0 = b.qref()
    seg, t0 = start_plan(b, q0 + [0.03, 0.01, 0.02], 2.0)
    b.tick(100)                                     # half way: moving, accelerating no more
    assert b.s.state == MOVING
    at = b.s.now_us + 3 * b.period
    q2 = q0 + [-0.02, 0.015, -0.01]                 # a new target the other way
    new = replan(seg, t0, at, q2, 2.5)
    r = b.request("REPLACE", t_us=at, **new)
    assert r.name == "ACK", P.status_name(r["status"]) if r.name == "NAK" else r
    assert r["queue_free"] == b.lib.planner_capacity() - b.lib.planner_depth()
    trace = run(b, 600)
    for t, q in trace:
        if t <= at:
            ref = plan_state(seg, (t - t0) * 1e-6)[0]
        else:
            ref = plan_state(new, (t - at) * 1e-6)[0]
        np.testing.assert_allclose(q, ref, atol=TOL_Q, err_msg=f"t = {t} us")
    assert not b.events(2)                          # no FAULT
    np.testing.assert_allclose(b.qref(), q2, atol=TOL_Q)
    # not the old plan's end: the test can tell them apart
    assert np.abs(b.qref() - (q0 + [0.03, 0.01, 0.02])).max() > 0.02
    assert b.s.state == IDLE and b.lib.planner_depth() == 0
    assert len(b.events(1)) == 1                    # one MOTION_DONE, at the new target


def test_replacement_from_rest_waits_for_its_instant_without_start(ready):
    b = ready
    q0 = b.qref()
    at = b.s.now_us + 10 * b.period
    seg = mj_segment(list(q0), list(q0 + [0.01, -0.005, 0.01]), 1.0)
    assert b.request("REPLACE", t_us=at, **seg).name == "ACK"
    for t, q in run(b, 250):
        np.testing.assert_allclose(q, plan_state(seg, (t - at) * 1e-6)[0], atol=TOL_Q)
        if t <= at:
            assert np.array_equal(q, q0)
    assert b.s.state == IDLE


def test_replacement_after_a_plan_that_ends_at_rest(ready):
    """The instant lies after the queue's end: the arm rests at the end until then."""
    b = ready
    q0 = b.qref()
    q1 = q0 + [0.005, 0.002, 0.004]
    seg, t0 = start_plan(b, q1, 0.5)
    at = t0 + 700_000                               # 0.2 s after the plan ends
    new = mj_segment(list(q1), list(q0), 0.5)
    assert b.request("REPLACE", t_us=at, **new).name == "ACK"
    for t, q in run(b, 300):
        ref = plan_state(seg, (t - t0) * 1e-6)[0] if t <= at else plan_state(new, (t - at) * 1e-6)[0]
        np.testing.assert_allclose(q, ref, atol=TOL_Q, err_msg=f"t = {t} us")
    assert len(b.events(1)) == 1                    # no MOTION_DONE while it waited


@pytest.mark.parametrize("ahead", [-1000, 0, "period-1"])
def test_instant_passed_is_refused_too_late(ready, ahead):
    b = ready
    q0 = b.qref()
    seg, t0 = start_plan(b, q0 + [0.03, 0.01, 0.02], 2.0)
    b.tick(50)
    d = b.period - 1 if ahead == "period-1" else ahead
    at = (b.s.now_us + d) & 0xFFFFFFFF
    new = replan(seg, t0, max(at, t0), q0, 2.0)
    expect_nak(b, "REPLACE", "TOO_LATE", t_us=at, **new)
    # nothing changed: the old plan goes on
    for t, q in run(b, 20):
        np.testing.assert_allclose(q, plan_state(seg, (t - t0) * 1e-6)[0], atol=TOL_Q)


@pytest.mark.parametrize("what,joint", [("q", 1), ("v", 2), ("a", 0)])
def test_state_that_does_not_join_is_refused_discontinuous(ready, what, joint):
    b = ready
    q0 = b.qref()
    seg, t0 = start_plan(b, q0 + [0.03, 0.01, 0.02], 2.0)
    b.tick(60)
    at = b.s.now_us + 4 * b.period
    q, v, a = plan_state(seg, (at - t0) * 1e-6)
    off = {"q": 5e-4, "v": 5e-3, "a": 5e-2}[what]
    {"q": q, "v": v, "a": a}[what][joint] += off
    new = dict(duration=2.0, c=[list(hermite5_ref(q[j], v[j], a[j], q0[j], 0, 0, 2.0)) for j in range(N)])
    expect_nak(b, "REPLACE", "DISCONTINUOUS", bad_joint=joint, t_us=at, **new)
    for t, qr in run(b, 20):
        np.testing.assert_allclose(qr, plan_state(seg, (t - t0) * 1e-6)[0], atol=TOL_Q)


def test_replacement_that_leaves_a_limit_or_speed_is_refused(ready):
    b = ready
    q0 = b.qref()
    over = list(q0)
    over[2] = b.cfg[2].q_max + 0.05                 # beyond joint 2's upper limit, slowly, from rest
    expect_nak(b, "REPLACE", "LIMIT", bad_joint=2, t_us=b.s.now_us + 4 * b.period,
               **mj_segment(list(q0), over, 60.0))
    seg, t0 = start_plan(b, q0 + [0.03, 0.01, 0.02], 2.0)
    b.tick(60)
    at = b.s.now_us + 4 * b.period
    fast = list(q0 + [0.0, 0.3, 0.0])               # joint 1 far, quickly
    expect_nak(b, "REPLACE", "SPEED", bad_joint=1, t_us=at, **replan(seg, t0, at, fast, 1.0))
    for t, q in run(b, 20):
        np.testing.assert_allclose(q, plan_state(seg, (t - t0) * 1e-6)[0], atol=TOL_Q)


def test_replacement_refused_while_holding_or_faulted(ready):
    b = ready
    q0 = b.qref()
    seg, t0 = start_plan(b, q0 + [0.03, 0.01, 0.02], 2.0)
    b.tick(40)
    at = b.s.now_us + 4 * b.period
    new = replan(seg, t0, at, q0, 2.0)
    assert b.request("HOLD").name == "ACK"
    b.tick()
    assert b.s.state == HOLDING
    expect_nak(b, "REPLACE", "BAD_STATE", t_us=b.s.now_us + 4 * b.period, **new)
    b.estop = 1
    b.tick(5)
    assert b.s.state == FAULT
    expect_nak(b, "REPLACE", "BAD_STATE", t_us=b.s.now_us + 4 * b.period, **new)


def test_bad_numbers_are_refused_first(ready):
    b = ready
    q = list(b.qref())
    at = b.s.now_us + 4 * b.period
    seg = mj_segment(q, q, 1.0)
    seg["c"][1][3] = float("nan")
    expect_nak(b, "REPLACE", "NOT_FINITE", bad_joint=1, t_us=at - 10 * b.period, **seg)
    expect_nak(b, "REPLACE", "BAD_DURATION", t_us=at, duration=0.0, c=mj_segment(q, q, 1.0)["c"])
    expect_nak(b, "REPLACE", "BAD_DURATION", t_us=b.s.now_us + 11_000_000, **mj_segment(q, q, 1.0))


def test_ticks_during_the_check_keep_the_instant(ready):
    """Due ticks run while the replacement is checked (the yield rule): the plan
    goes on meanwhile, the instant stays where the host put it."""
    b = ready
    q0 = b.qref()
    seg, t0 = start_plan(b, q0 + [0.03, 0.01, 0.02], 2.0)
    b.tick(80)
    at = b.s.now_us + 60 * b.period
    new = replan(seg, t0, at, q0 + [0.01, 0.0, 0.0], 2.0)
    before = b.s.now_us
    assert b.request_ticking("REPLACE", 2, t_us=at, **new).name == "ACK"
    assert b.s.now_us - before >= 4 * b.period      # ticks did run inside the request
    for t, q in run(b, 500):
        ref = plan_state(seg, (t - t0) * 1e-6)[0] if t <= at else plan_state(new, (t - at) * 1e-6)[0]
        np.testing.assert_allclose(q, ref, atol=TOL_Q, err_msg=f"t = {t} us")


def test_instant_passed_during_the_check_is_too_late(ready):
    b = ready
    q0 = b.qref()
    seg, t0 = start_plan(b, q0 + [0.03, 0.01, 0.02], 2.0)
    b.tick(80)
    at = b.s.now_us + 3 * b.period
    new = replan(seg, t0, at, q0, 2.0)
    r = b.request_ticking("REPLACE", 2, t_us=at, **new)   # more ticks than the 3 periods of lead
    assert r.name == "NAK" and r["status"] == ST["TOO_LATE"]
    assert b.lib.planner_depth() == 1 and b.s.state == MOVING
    for t, q in run(b, 20):
        np.testing.assert_allclose(q, plan_state(seg, (t - t0) * 1e-6)[0], atol=TOL_Q)


def test_refusals_at_rest_keep_the_queue_and_move_nothing(ready):
    """At rest an accepted REPLACE drops what is queued and not started; a refused one
    (the instant passed, a start that does not join) keeps it, and nothing moves."""
    b = ready
    q0 = b.qref()
    queued = mj_segment(list(q0), list(q0 + [0.01, 0.0, 0.005]), 1.0)
    assert b.request("SEGMENT", **queued).name == "ACK"
    away = mj_segment(list(q0), list(q0 + [0.0, 0.01, 0.0]), 1.0)
    expect_nak(b, "REPLACE", "TOO_LATE", t_us=b.s.now_us, **away)
    off = mj_segment(list(q0 + [0.0, 0.0, 5e-4]), list(q0 + [0.0, 0.01, 0.0]), 1.0)
    expect_nak(b, "REPLACE", "DISCONTINUOUS", bad_joint=2, t_us=b.s.now_us + 4 * b.period, **off)
    for _ in range(40):
        b.tick()
        assert np.array_equal(b.qref(), q0) and b.s.state == IDLE
    assert b.lib.planner_depth() == 1
    # the queued segment is intact: START runs it to its end
    assert b.request("START").name == "ACK"
    run(b, int(1.0e6 / b.period) + 5)
    np.testing.assert_allclose(b.qref(), q0 + [0.01, 0.0, 0.005], atol=TOL_Q)
