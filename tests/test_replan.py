"""Cartesian minimum-jerk replans (exo.replan) sent as REPLACE through the
whole C core: after each switch the board's reference hand path stays within
0.1 mm of the minimum-jerk curve from the hand's state at the switch to the
new target, and the reference never jumps."""
import time

import numpy as np
import pytest

from cbuild import load_core
from exo.fitting import hermite_coeffs, poly_eval
from exo.kinematics import Exo3
from exo.replan import Replanner, SentPlan, hand_replan, hand_state
from protocol_harness import Board, IDLE, N

FX_TOL = 2e-6      # m: the board's fixed-point reference (2^-24 rad) through the arm's lever


@pytest.fixture(scope="module")
def m():
    return load_core()


@pytest.fixture
def ready(m):
    m.lib.persist_ram_erase()
    b = Board(m)
    b.hello()
    return b


def send(b: Board, at: int, plan) -> None:
    (d0, c0), rest = plan.segments[0], plan.segments[1:]
    r = b.request("REPLACE", t_us=at, duration=d0, c=np.asarray(c0).tolist())
    assert r.name == "ACK", r
    for d, c in rest:
        assert b.request("SEGMENT", duration=d, c=np.asarray(c).tolist()).name == "ACK"


def test_hand_state_matches_finite_differences_of_the_hand_path():
    arm = Exo3()
    q = np.array([-0.1, 0.7, 1.0])
    dq, ddq = np.array([0.03, -0.01, 0.02]), np.array([0.05, 0.02, -0.04])
    p, v, a = hand_state(arm, q, dq, ddq)
    h = 1e-3
    qt = lambda t: q + dq * t + ddq * t * t / 2          # noqa: E731
    np.testing.assert_allclose(v, (arm.fk(qt(h)) - arm.fk(qt(-h))) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(a, (arm.fk(qt(h)) - 2 * p + arm.fk(qt(-h))) / h ** 2, atol=1e-6)


def test_streamed_hand_replans_follow_the_minimum_jerk_curve(ready):
    b, arm = ready, Exo3()
    assert b.request("MOVE", duration=0.0, q=[-0.5, 0.7, 1.0]).name == "ACK"   # the hand off the q1 axis
    while b.s.state != IDLE or b.lib.planner_depth():
        b.tick()
    q_rest = b.qref()
    p_rest = arm.fk(q_rest)
    targets = [p_rest + d for d in ([0.02, 0.0, 0.01], [0.0, 0.02, -0.01], [-0.01, -0.01, 0.0],
                                    [0.01, 0.01, 0.01], [0.0, 0.0, 0.0])]
    sent, trace, switches = None, [], []
    for i, p1 in enumerate(targets):
        at = b.s.now_us + 3 * b.period
        if sent is None:
            q0, dq0, ddq0 = q_rest, np.zeros(N), np.zeros(N)
        else:
            q0, dq0, ddq0 = sent.state_at(at)
        plan = hand_replan(arm, q0, dq0, ddq0, p1)
        send(b, at, plan)
        sent = SentPlan(at, list(plan.segments))
        hp, hv, ha = hand_state(arm, q0, dq0, ddq0)
        T = plan.duration
        curve = hermite_coeffs(hp, hv * T, ha * T * T, p1, np.zeros(3), np.zeros(3))
        switches.append((at, T, curve, np.linalg.norm(hv)))
        ticks = 100 if i + 1 < len(targets) else int(T * 1e6 / b.period) + 20
        for _ in range(ticks):
            b.tick()
            trace.append((b.s.now_us, b.qref()))
    assert max(s[3] for s in switches[1:]) > 0.005      # switches from a moving hand, not from rest
    # after each switch until the next: the Cartesian minimum-jerk curve from the state there
    bounds = [s[0] for s in switches[1:]] + [10 ** 12]
    worst = 0.0
    for (at, T, curve, _), until in zip(switches, bounds):
        for t, q in trace:
            if at < t <= until:
                u = min((t - at) * 1e-6 / T, 1.0)
                want = np.array([poly_eval(curve[k], u) for k in range(3)])
                worst = max(worst, float(np.linalg.norm(arm.fk(q) - want)))
    assert worst < 1e-4 + FX_TOL, f"hand path {worst * 1e3:.3f} mm from the minimum-jerk curve"
    # continuity: no step in the reference beyond the speed limits
    qs = np.array([q for _, q in trace])
    vmax = np.array([c.v_max for c in b.cfg])
    assert np.all(np.abs(np.diff(qs, axis=0)) <= vmax * b.period * 1e-6 * 1.001)
    assert np.linalg.norm(arm.fk(b.qref()) - targets[-1]) < 2e-3
    assert b.s.state == IDLE and not b.events(2)


class FakeLink:
    """Records what a Replanner sends; the board's clock stands still at t_us."""

    def __init__(self, q, t_us: int = 1_000_000) -> None:
        self.last_telemetry = {"t_us": t_us, "q_ref": list(q), "host_time": time.monotonic()}
        self.sent = []

    def info(self):
        return {"tick_hz": 200}

    def replace(self, t_us, d, c):
        self.sent.append(("REPLACE", t_us, d))

    def send_plan(self, segments, start=True):
        self.sent += [("SEGMENT", None, d) for d, _ in segments]


def test_a_shorter_lead_never_switches_before_the_last_switch():
    """Up to the last switch the board runs the plan before it, which the host no
    longer keeps: an instant there would be planned from the wrong state."""
    arm = Exo3()
    q = np.array([-0.5, 0.7, 1.0])
    lk = FakeLink(q)
    rp = Replanner(lk, arm)
    rp.work_s = rp.reply_s = 0.2             # a slow round trip: a long lead
    rp.send(arm.fk(q) + [0.01, 0.0, 0.0])
    first = lk.sent[0][1]
    rp.work_s = rp.reply_s = 0.0             # now a short one: the lead alone would go before it
    rp.send(arm.fk(q) + [0.0, 0.01, 0.0])
    replaces = [t for kind, t, _ in lk.sent if kind == "REPLACE"]
    assert len(replaces) == 2 and first > lk.last_telemetry["t_us"] + 500_000
    assert replaces[1] == first


def test_the_lead_covers_the_measured_replace_round_trip():
    """A slow REPLACE round trip lengthens the lead of the next: its instant must still
    be ahead once the board has checked it (a TOO_LATE costs a whole round trip)."""
    arm = Exo3()
    q = np.array([-0.5, 0.7, 1.0])
    lk = FakeLink(q)
    slow = 0.2                                # s each REPLACE takes to be answered
    replace = lk.replace

    def slow_replace(t_us, d, c):
        time.sleep(slow)
        replace(t_us, d, c)
    lk.replace = slow_replace
    rp = Replanner(lk, arm)
    rp.send(arm.fk(q) + [0.01, 0.0, 0.0])
    assert rp.reply_s >= slow / 2            # the running estimate moved halfway towards it
    lk.sent.clear()
    rp.sent = None                           # the second from rest too: only the lead differs
    reply_s = rp.reply_s
    t_ask = lk.last_telemetry["t_us"] + (time.monotonic() - lk.last_telemetry["host_time"]) * 1e6
    rp.send(arm.fk(q) + [0.0, 0.01, 0.0])
    assert lk.sent[0][1] - t_ask >= 1.5 * reply_s * 1e6
