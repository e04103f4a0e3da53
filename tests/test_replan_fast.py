"""What makes the host's replans cheap (exo.replan): durations refused before
their fit (planning.duration_floor) change no plan, and a Replanner plans the
next target while the last plan's SEGMENTs are still on the line, without
breaking stop-and-wait."""
import threading
import time

import numpy as np
import pytest

import exo.replan as R
from exo.arm import DEFAULT_ARM3
from exo.kinematics import Exo3
from exo.link import Nak
from exo.planning import SPEED_MARGIN, PlanningError, duration_floor
from exo import protocol as P

START = np.radians([-28.6, 40.1, 57.3])   # the hand well off the shoulder-rotation axis


def moving_cases(n: int, seed: int = 5):
    """(q0, dq0, ddq0, p1): states along replans chained as a stream makes them, and targets."""
    arm, rng = Exo3(), np.random.default_rng(seed)
    sent, t_us, out = None, 0, []
    while len(out) < n:
        p1 = arm.fk(START + rng.uniform(-0.05, 0.05, 3))
        t_us += 44_000
        state = sent.state_at(t_us) if sent is not None and t_us < sent.end_us else \
            ((sent.state_at(t_us)[0] if sent else START), np.zeros(3), np.zeros(3))
        out.append((*state, p1))
        try:
            plan = R.hand_replan(arm, *state, p1)
            sent = R.SentPlan(t_us, list(plan.segments))
        except PlanningError:
            pass
    return out


def test_duration_floor_takes_the_fastest_knot_that_starts_a_segment():
    spec = DEFAULT_ARM3
    dq = np.zeros((2, 3, 3))                  # (paths, knots u = 0, 1/2, 1, joints)
    dq[0, 1, 2] = -2.0 * SPEED_MARGIN * spec.v_max[2]    # path 0: the elbow, at u = 1/2
    dq[1, 0, 0] = 0.5 * SPEED_MARGIN * spec.v_max[0]     # path 1: shoulder rotation at u = 0 ...
    dq[1, 2, 1] = 9.0 * SPEED_MARGIN * spec.v_max[1]     # ... the last knot starts no segment
    floor, joint, knot = duration_floor(spec, dq)
    np.testing.assert_allclose(floor, [2.0, 0.5], rtol=1e-8)
    assert floor[0] < 2.0 and floor[1] < 0.5            # shaved: never above the fit's own bound
    assert joint.tolist() == [2, 0] and knot.tolist() == [1, 0]


def test_refusing_durations_before_their_fit_changes_no_plan(monkeypatch):
    """The same plan (to the last bit) or the same refusal with and without the floor,
    and never a fitted duration below its floor."""
    arm = Exo3()
    cases = moving_cases(60)
    fits = {"with": 0, "without": 0}
    real_fit = R.fit_spline
    key = ["with"]

    def counting_fit(*a, **kw):
        fits[key[0]] += 1
        return real_fit(*a, **kw)
    monkeypatch.setattr(R, "fit_spline", counting_fit)

    def plans():
        out = []
        for q0, dq0, ddq0, p1 in cases:
            try:
                out.append([(d, c.tolist()) for d, c in R.hand_replan(arm, q0, dq0, ddq0, p1).segments])
            except PlanningError:
                out.append(None)
        return out
    floored = plans()
    monkeypatch.setattr(R, "_duration_floors", lambda arm_, curves, q_ref: (np.zeros(len(curves)),) * 3)
    key[0] = "without"
    unfloored = plans()
    assert floored == unfloored
    assert sum(p is None for p in floored) < len(cases) // 2           # mostly planned
    assert fits["with"] < 0.6 * fits["without"]                          # and far fewer fits
    # the duration each plan was fitted at lies above its curve's floor
    monkeypatch.undo()
    for plan, (q0, dq0, ddq0, p1) in zip(floored, cases):
        if plan is not None:
            T = sum(d for d, _ in plan)
            p0, v0, a0 = R.hand_state(arm, q0, dq0, ddq0)
            curve = R.hermite_coeffs(p0, v0 * T, a0 * T * T, p1, np.zeros(3), np.zeros(3))
            assert R._duration_floors(arm, curve[None], q0)[0][0] <= T * (1 + 1e-12)


def test_a_given_duration_too_short_at_the_first_knots_says_which_joint():
    arm = Exo3()
    q0, dq0, ddq0, p1 = moving_cases(3)[2]
    with pytest.raises(PlanningError, match=r"too short: \w+ needs at least [0-9.]+ s at (0|50)% of the curve"):
        R.hand_replan(arm, q0, dq0, ddq0, p1, duration=0.01)


class GatedLink:
    """A link whose SEGMENTs wait for a gate; it records requests in the order they go."""

    def __init__(self, q, t_us: int = 1_000_000) -> None:
        self.last_telemetry = {"t_us": t_us, "q_ref": list(q), "host_time": time.monotonic()}
        self.sent = []
        self.gate = threading.Event()
        self.refuse: Exception | None = None

    def info(self):
        return {"tick_hz": 200}

    def replace(self, t_us, d, c):
        self.sent.append(("REPLACE", t_us))

    def send_plan(self, segments, start=True):
        assert self.gate.wait(30)
        if self.refuse is not None:
            raise self.refuse
        self.sent += [("SEGMENT", None)] * len(segments)


def two_segment_targets(arm, q):
    """Hand targets whose replans (from rest at q) have at least two segments."""
    out = []
    for d in ([0.02, 0.0, 0.01], [0.0, 0.02, -0.01], [0.01, 0.01, 0.01], [-0.02, 0.0, 0.0]):
        p = arm.fk(q) + d
        if len(R.hand_replan(arm, q, np.zeros(3), np.zeros(3), p).segments) > 1:
            out.append(p)
    assert len(out) >= 2
    return out


def test_the_next_replan_is_planned_while_the_last_segments_are_on_the_line(monkeypatch):
    arm = Exo3()
    q = np.array([-0.5, 0.7, 1.0])
    lk = GatedLink(q)
    p1, p2 = two_segment_targets(arm, q)[:2]
    rp = R.Replanner(lk, arm)
    rp.send(p1)                                   # returns with its SEGMENTs held at the gate
    n1 = rp._tail_segments
    assert [k for k, _ in lk.sent] == ["REPLACE"]
    planned = noting_plans(monkeypatch)
    second = threading.Thread(target=rp.send, args=(p2,))
    second.start()
    assert planned.wait(30)                       # planned while the SEGMENTs wait ...
    time.sleep(0.05)
    assert [k for k, _ in lk.sent] == ["REPLACE"]  # ... but its REPLACE goes only after them
    lk.gate.set()
    second.join(30)
    rp.wait()
    n2 = rp._tail_segments
    assert [k for k, _ in lk.sent] == ["REPLACE"] + ["SEGMENT"] * n1 + ["REPLACE"] + ["SEGMENT"] * n2


def noting_plans(monkeypatch) -> threading.Event:
    """An event set once hand_replan has planned (in any thread)."""
    planned = threading.Event()
    real = R.hand_replan

    def noting(*a, **kw):
        try:
            return real(*a, **kw)
        finally:
            planned.set()
    monkeypatch.setattr(R, "hand_replan", noting)
    return planned


def test_a_refused_segment_is_raised_by_the_next_replan_which_sends_nothing():
    arm = Exo3()
    q = np.array([-0.5, 0.7, 1.0])
    lk = GatedLink(q)
    p1, p2 = two_segment_targets(arm, q)[:2]
    lk.refuse = Nak("SEGMENT 1 of 1", P.ST["SPEED"], 1)
    lk.gate.set()
    rp = R.Replanner(lk, arm)
    rp.send(p1)
    with pytest.raises(Nak, match="SEGMENT 1 of 1"):
        rp.send(p2)
    assert [k for k, _ in lk.sent] == ["REPLACE"]  # the second replan never went
    assert rp.sent is None                         # the board runs only part of the host's plan
    rp.wait()                                      # raised once


def test_the_lead_covers_the_segments_still_on_the_line(monkeypatch):
    """The REPLACE waits for the last plan's SEGMENTs: its instant is later by their
    estimated round trips, so it is still ahead when the board checks it."""
    arm = Exo3()
    q = np.array([-0.5, 0.7, 1.0])
    lk = GatedLink(q)
    p1, p2 = two_segment_targets(arm, q)[:2]
    rp = R.Replanner(lk, arm)
    rp.work_s, rp.reply_s, rp.segment_s = 0.0, 0.0, 0.3
    rp.send(p1)
    first, n_tail = lk.sent[0][1], rp._tail_segments
    rp.sent, rp.work_s = None, 0.0    # the second planned from rest too: only the lead differs
    planned = noting_plans(monkeypatch)
    second = threading.Thread(target=rp.send, args=(p2,))
    second.start()
    assert planned.wait(30)           # its instant chosen while the SEGMENTs wait
    lk.gate.set()
    second.join(30)
    replaces = [t for k, t in lk.sent if k == "REPLACE"]
    assert replaces[1] - first >= n_tail * 0.3e6


def test_the_lead_leaves_the_first_segment_its_round_trip():
    """The plan's own first SEGMENT is queued by the instant (a stall after the REPLACE
    still has the first segment's duration before the board's queue runs dry)."""
    arm = Exo3()
    q = np.array([-0.5, 0.7, 1.0])
    lk = GatedLink(q)
    lk.gate.set()
    rp = R.Replanner(lk, arm)
    rp.work_s, rp.reply_s, rp.segment_s = 0.0, 0.0, 0.3
    t_ask = lk.last_telemetry["t_us"] + (time.monotonic() - lk.last_telemetry["host_time"]) * 1e6
    rp.send(two_segment_targets(arm, q)[0])
    assert lk.sent[0][1] - t_ask >= 0.3e6 + rp.latency * 1e6


def test_a_stream_s_close_raises_the_last_replan_s_refused_segment():
    """exo's Streamer (method spline) waits for the last replan's SEGMENTs at close
    and raises their refusal as the API's Refused."""
    from types import SimpleNamespace

    from exo.errors import Refused
    from exo.session import Arm
    from exo.streaming import Streamer
    arm = Exo3()
    q = np.array([-0.5, 0.7, 1.0])
    lk = GatedLink(q)
    lk.refuse = Nak("SEGMENT 1 of 1", P.ST["SPEED"], 1)
    lk.last_telemetry["state"] = 2                      # moving
    fake = SimpleNamespace(kin=arm, n=3, spec=arm.spec, link=lk, q_ref=q, clock=SimpleNamespace(rate=1.0),
                           joint_target=lambda qt: np.asarray(qt), record_motion=lambda m: None,
                           _started_motion=False)
    fake.request = lambda what, fn: Arm.request(fake, what, fn)
    fake.convert_error = lambda what, e: Arm.convert_error(fake, what, e)
    s = Streamer(fake, min_interval=0.0, method="spline")
    tg = s.target(two_segment_targets(arm, q)[0].tolist())
    time.sleep(0.2)
    assert [k for k, _ in lk.sent] == ["REPLACE"]      # sent; its SEGMENT held at the gate
    lk.gate.set()
    with pytest.raises(Refused, match="SEGMENT 1 of 1"):
        s.close(wait=False)
    assert tg.status == "sent"
