"""Streamed hand-straight replans on the real AVR firmware in simavr (issue 18,
acceptance): a hand target every 100 ms of board time for 10 s, each one a
Cartesian minimum-jerk replan sent as REPLACE at a
fixed instant on the board's clock. After each switch the board's reference
hand path (TELEMETRY.q_ref through the forward kinematics) stays within 0.1 mm
of the minimum-jerk curve from the hand's state at the switch (position,
velocity, acceleration) to the new target, the straight line from rest; no
FAULT, no late tick. Then two refused replacements (the instant passed, a
state that does not join) carry their reason and change nothing.

Deterministic: the instants are fixed on the board's clock and each replan
(exo.replan.hand_replan, as exo.replan.Replanner makes them) is computed from
the plan before it, ahead of the stream, so nothing depends on how fast the
host or the simulator runs; each replacement goes at most two windows ahead,
while the board runs the ones before."""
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
from exo.planning import PlanningError       # noqa: E402
from exo.replan import hand_replan           # noqa: E402
from refs import hermite5_ref, quintic_ref   # noqa: E402

IDLE, MOVING, FAULT = 1, 2, 5
FAULT_EVENT = 2          # EVENT kind of a latched fault
WALL = 60.0
SPEED = 0.5              # board s per wall s: a loaded machine's host still sends each replan in time
START_DEG = (-28.6, 40.1, 57.3)   # the hand well off the shoulder-rotation axis
SWITCH_US = 100_000
SWITCHES = 100           # 10 s of board time
TARGET_BOX_RAD = 0.05    # hand targets where joints within +- this of the start put it
TOLERANCE_M = 1e-4       # the bound on the hand path
TEL_HALF_UNIT = 0.5e-4   # rad: TELEMETRY.q_ref is rounded to 1e-4 rad
FLOAT_Q = 2e-6           # rad: the board evaluates float32 coefficients
# s: how late a tick's micros() stamp may be (a request's stretch between yields, under a 1 kHz
# period); a REPLACE's instant counts from the last stamp, so the board's switch may come that early
STAMP_LATE_S = 1e-3
FD_H = 1e-3              # s: step of the test's own finite differences of the hand path


def plan_state(segments, t0_us: int, t_us: float) -> np.ndarray:
    """Joint position, velocity, acceleration (rows) of a plan (segments (duration s,
    coeffs (3, 6))) from board time t0_us, at t_us (at its end after it)."""
    t = (t_us - t0_us) * 1e-6
    for d, c in segments:
        if t <= d:
            return np.array([quintic_ref(cj, d, max(t, 0.0) / d) for cj in np.asarray(c)]).T
        t -= d
    return np.array([quintic_ref(cj, d, 1.0) for cj in np.asarray(c)]).T


def plan_q(segments, t0_us: int, t_us: float) -> np.ndarray:
    return plan_state(segments, t0_us, t_us)[0]


def hand_state_fd(arm: Exo3, segments, t0_us: int, t_us: int):
    """The hand's position, velocity, acceleration on a plan at t_us, by central
    differences of fk along the joint path (independent of exo.replan.hand_state)."""
    h_us = FD_H * 1e6
    p = [arm.fk(plan_q(segments, t0_us, t_us + k * h_us)) for k in (-1, 0, 1)]
    return p[1], (p[2] - p[0]) / (2 * FD_H), (p[2] - 2 * p[1] + p[0]) / FD_H ** 2


def min_jerk_curve(p0, v0, a0, p1, T: float, t: float) -> np.ndarray:
    """Cartesian minimum-jerk path from (p0, v0, a0) to p1 at rest in T, at t s
    (each coordinate the quintic of the 6x6 boundary system; at p1 after T)."""
    tau = min(max(t / T, 0.0), 1.0)
    return np.array([quintic_ref(hermite5_ref(p0[k], v0[k], a0[k], p1[k], 0, 0, T), T, tau)[0]
                     for k in range(3)])


def rounding_allowance(arm: Exo3, q, dq) -> float:
    """Bound on the hand displacement from rounding each joint by TEL_HALF_UNIT + FLOAT_Q
    and from a switch up to STAMP_LATE_S early (the joint velocity dq there)."""
    J = arm.jacobian(np.asarray(q, float))
    return float(np.linalg.norm(J, axis=0) @ (TEL_HALF_UNIT + FLOAT_Q + np.abs(dq) * STAMP_LATE_S))


def chain(arm: Exo3, q_rest, t0_us: int, rng) -> list:
    """The replans of the stream, each from the state of the one before at its
    instant: (instant us, target, segments, hand state there by the test's own means).
    Computed before they are sent, so the stream does not wait on the host's fits."""
    out = []
    for k in range(SWITCHES):
        at = t0_us + k * SWITCH_US
        if k == 0:
            q0, dq0, ddq0 = q_rest, np.zeros(3), np.zeros(3)
            state = (arm.fk(q_rest), np.zeros(3), np.zeros(3))
        else:
            q0, dq0, ddq0 = plan_state(out[-1][2], out[-1][0], at)
            state = hand_state_fd(arm, out[-1][2], out[-1][0], at)
        while True:          # the seeded sequence of targets, less any no replan reaches from here
            p1 = arm.fk(q_rest + rng.uniform(-TARGET_BOX_RAD, TARGET_BOX_RAD, 3))
            try:
                plan = hand_replan(arm, q0, dq0, ddq0, p1)
                break
            except PlanningError:
                continue
        out.append((at, p1, [(d, np.asarray(c, float)) for d, c in plan.segments], state))
    return out


def wait_board(lk: Link, t_us: int) -> None:
    while lk.last_telemetry["t_us"] < t_us:
        lk.wait_telemetry(lambda t: True, WALL)


def test_streamed_hand_replans_follow_the_minimum_jerk_curve_on_the_firmware():
    arm = Exo3()
    rng = np.random.default_rng(18)
    rows, faults = [], []
    with avrsim.start(speed=SPEED, seed=18, start_deg=START_DEG) as b, Link(b.port, heartbeat=0.04) as lk:
        lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        lk.param_set("host_timeout_ms", 5000)
        lk.param_set("telemetry_hz", 100)
        lk.on_event(lambda e: faults.append(e) if e["kind"] == FAULT_EVENT else None)
        period = 1e6 / lk.info()["tick_hz"]
        lk.subscribe(lambda t: rows.append((t["t_us"], np.array(t["q_ref"]), t["state"], t["overruns"])))
        tel = lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        q_rest = np.array(tel["q_ref"])
        p_rest = arm.fk(q_rest)
        switches = chain(arm, q_rest, 0, rng)
        t0 = lk.last_telemetry["t_us"] + 300_000          # the plans do not depend on when they start
        switches = [(at + t0, *rest) for at, *rest in switches]
        for k, (at, _, segs, _) in enumerate(switches):
            if k:
                wait_board(lk, switches[max(k - 2, 0)][0])   # at rest a second one would drop the first
            (d0, c0), rest = segs[0], segs[1:]
            try:
                lk.replace(at, d0, c0)
                for d, c in rest:
                    lk.segment(d, c)
            except Nak as e:
                raise AssertionError(f"replan {k} for {at} us refused at board time "
                                     f"{lk.last_telemetry['t_us']} us: {e}") from e
        last_at, _, last_segs, _ = switches[-1]
        wait_board(lk, last_at + 500_000)
        assert lk.last_telemetry["state"] == MOVING

        # refusals: the instant has passed; a start that does not join the state there
        d0, c0 = last_segs[0]
        with pytest.raises(Nak) as late:
            lk.replace(lk.last_telemetry["t_us"] - 10_000, d0, c0)
        assert late.value.status == P.ST["TOO_LATE"], late.value
        at = lk.last_telemetry["t_us"] + 300_000
        q, v, a = plan_state(last_segs, last_at, at)
        q[1] += 1e-3                                        # 10 x the position tolerance, joint 1
        bad = [hermite5_ref(q[j], v[j], a[j], q[j], 0, 0, 2.0) for j in range(3)]
        with pytest.raises(Nak) as off:
            lk.replace(at, 2.0, bad)
        assert off.value.status == P.ST["DISCONTINUOUS"] and off.value.joint == 1, off.value
        wait_board(lk, at + 500_000)                        # past the refused instant: the plan went on
        t_end = lk.last_telemetry["t_us"]
        lk.stop()

        # a switch from rest: the curve is the straight line to the target
        tel = lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        q_stop = np.array(tel["q_ref"])       # rounded: within the continuity tolerance of the board's
        p_far = arm.fk(q_stop + [0.08, 0.0, 0.0])   # shoulder rotation alone: an arc if planned in joints
        rest_plan = [(d, np.asarray(c, float)) for d, c in hand_replan(arm, q_stop, np.zeros(3), np.zeros(3),
                                                                       p_far).segments]
        at_rest = tel["t_us"] + 300_000
        lk.replace(at_rest, *rest_plan[0])
        for d, c in rest_plan[1:]:
            lk.segment(d, c)
        rest_window = int(sum(d for d, _ in rest_plan) * 1e6) + 200_000   # to the end, at rest
        wait_board(lk, at_rest + rest_window)

    # the board ran the host's plans: the reference at every frame, within the telemetry's rounding
    bounds = [s[0] for s in switches[1:]] + [t_end + period]   # the frame at t_end rounds onto the grid
    # a frame's t_us is micros() when its tick started, late by up to the stretch a request ran
    # before yielding; the reference is the plan at the tick's own instant, on the period grid, whose
    # phase is the circular mean of the stamps' (a plain median splits stamps that straddle 0 mod period)
    turns = np.exp(2j * np.pi * np.array([r[0] % period for r in rows]) / period)
    phase = float(np.angle(turns.mean()) % (2 * np.pi) / (2 * np.pi) * period)

    def on_grid(t):
        return int(round((t - phase) / period) * period + phase)
    run = [(on_grid(t), q, state, over) for t, q, state, over in rows if switches[0][0] - 200_000 <= t <= t_end]
    assert len(run) > 0.9 * (t_end - switches[0][0] + 200_000) / 10_000   # telemetry at 100 Hz throughout
    worst_q = 0.0
    for t, q, state, _ in run:
        if t <= switches[0][0]:
            want, dq = q_rest, np.zeros(3)
        else:
            k = int(np.searchsorted(bounds, t))             # the plan running at t: switch k < t <= switch k+1
            want, dq, _ = plan_state(switches[k][2], switches[k][0], t)
        over = np.abs(q - want) - np.abs(dq) * STAMP_LATE_S
        worst_q = max(worst_q, float(over.max()))
    assert worst_q <= TEL_HALF_UNIT + FLOAT_Q, f"reference {worst_q:.2e} rad from the plans sent"

    # after each switch: the Cartesian minimum-jerk curve from the hand's state there
    worst = worst_allow = 0.0
    moving_starts = 0
    for (at, p1, segs, (p0, v0, a0)), until in zip(switches, bounds):
        T = sum(d for d, _ in segs)
        moving_starts += np.linalg.norm(v0) > 1e-4
        window = [(t, q) for t, q, _, _ in run if at < t <= until]
        assert window, f"no telemetry after the switch at {at} us"
        for t, q in window:
            err = float(np.linalg.norm(arm.fk(q) - min_jerk_curve(p0, v0, a0, p1, T, (t - at) * 1e-6)))
            allow = rounding_allowance(arm, q, plan_state(segs, at, t)[1])
            assert err <= TOLERANCE_M + allow, \
                f"switch at {at} us: hand {err * 1e3:.3f} mm from the minimum-jerk curve at {t} us"
            worst, worst_allow = max(worst, err), max(worst_allow, allow)
        # the plan itself (no telemetry rounding), every ms of the window
        for t in np.arange(at, until, 1000.0):
            err = float(np.linalg.norm(arm.fk(plan_q(segs, at, t)) - min_jerk_curve(p0, v0, a0, p1, T, (t - at) * 1e-6)))
            assert err <= TOLERANCE_M + 2e-6, f"switch at {at} us: plan {err * 1e3:.3f} mm off at {t} us"
    travel = max(float(np.linalg.norm(arm.fk(q) - p_rest)) for _, q, _, _ in run)
    speed = min(float(np.linalg.norm(v0)) for _, _, _, (_, v0, _) in switches[1:])
    print(f"hand path (telemetry) at most {worst * 1e3:.3f} mm from the curves (allowed 0.1 + at most "
          f"{worst_allow * 1e3:.3f} mm of rounding), {travel * 1e3:.1f} mm travelled, "
          f"slowest switch {speed * 1e3:.2f} mm/s")
    assert travel > 5e-3                                   # the hand did go places
    assert moving_starts == SWITCHES - 1                   # every switch but the first takes over a moving hand
    # the first switch starts from rest: its curve is the straight line to the target
    at0, p1, segs0, _ = switches[0]
    line = (p1 - p_rest) / np.linalg.norm(p1 - p_rest)
    for t, q in [(t, q) for t, q, _, _ in run if at0 < t <= bounds[0]]:
        d = arm.fk(q) - p_rest
        allow = rounding_allowance(arm, q, plan_state(segs0, at0, t)[1])
        assert np.linalg.norm(d - line * (d @ line)) <= TOLERANCE_M + allow
    p_stop = arm.fk(q_stop)
    line = (p_far - p_stop) / np.linalg.norm(p_far - p_stop)
    T = sum(d for d, _ in rest_plan)
    from_rest = [(on_grid(t), q) for t, q, _, _ in rows if at_rest < t <= at_rest + rest_window]
    assert len(from_rest) > 0.9 * rest_window / 10_000
    for t, q in from_rest:
        d = arm.fk(q) - p_stop
        allow = rounding_allowance(arm, q, plan_state(rest_plan, at_rest, t)[1])
        assert np.linalg.norm(d - line * (d @ line)) <= TOLERANCE_M + allow, f"{t} us off the line"
        want = min_jerk_curve(p_stop, np.zeros(3), np.zeros(3), p_far, T, (t - at_rest) * 1e-6)
        assert np.linalg.norm(arm.fk(q) - want) <= TOLERANCE_M + allow, f"{t} us off the minimum-jerk line"
    assert np.linalg.norm(arm.fk(from_rest[-1][1]) - p_far) <= TOLERANCE_M + allow   # and arrived
    assert rows[-1][2] == IDLE

    # no FAULT, no late tick; the refusals changed nothing (the reference above followed the plan to t_end)
    assert not faults, faults
    assert all(state != FAULT for _, _, state, _ in rows)
    assert rows[-1][3] == run[0][3], f"{rows[-1][3] - run[0][3]} late ticks"
