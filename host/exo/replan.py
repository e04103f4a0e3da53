"""Minimum hand jerk replans from wherever the hand is, sent as REPLACE.

The host keeps the plan it sent (`SentPlan`: its segments and the board time
they started). For a new hand target it picks an instant a few ticks plus
the link's latency ahead of the board, evaluates its own plan there (joint
position, velocity, acceleration), turns that into the hand's state through
the kinematics and fits, as plan_reach does, the joint-space spline whose
hand path stays within the tolerance of the Cartesian minimum-jerk curve
from that state to the target at rest (the straight line when the hand
rests). The first segment goes as REPLACE at the instant, the rest are
appended as SEGMENTs from a worker thread while the caller plans its next
target (docs/replan.md, "How fast")."""
from __future__ import annotations

import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from . import protocol as P
from .fitting import FitError, Plan, first_knots, fit_spline, hermite_coeffs, poly_eval
from .kinematics import Exo3, UnreachableError
from .link import Nak
from .planning import DEFAULT_TOLERANCE, LIMIT_MARGIN, SPEED_MARGIN, PlanningError, _finish, duration_floor

LEAD_TICKS = 3                    # ticks of margin beyond the latency and the host's own work
LINK_LATENCY_S = 0.02             # s: one REPLACE frame at 115200 baud and its way through the OS
# The instant must still be ahead when the board has checked the REPLACE: the lead covers this
# many times the measured round trip (request to ACK), since a TOO_LATE costs a whole round trip.
REPLY_MARGIN = 1.5
# Durations tried, times the rest-to-rest estimate, shortest first: from a moving state a
# longer one is not always easier (the curve carries the hand further along its velocity).
DURATION_FACTORS = (0.7, 0.85, 1.0, 1.25, 1.6, 2.0, 2.6, 3.4)
TOO_LATE_RETRIES = 3
FD_STEP = 1e-4                    # rad-scale step of the second difference giving Jdot qdot


@dataclass
class SentPlan:
    """A plan the board runs: segments (duration s, coeffs (n, 6)) from board time t0_us."""
    t0_us: int
    segments: list

    @property
    def end_us(self) -> int:
        return self.t0_us + int(round(sum(d for d, _ in self.segments) * 1e6))

    def state_at(self, t_us: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q (rad), dq (rad/s), ddq (rad/s^2) at board time t_us; at rest after the end."""
        t = (t_us - self.t0_us) * 1e-6
        for d, c in self.segments:
            c = np.asarray(c, float)
            if t <= d:
                tau = max(t, 0.0) / d
                return (poly_eval(c, tau), poly_eval(c, tau, 1) / d, poly_eval(c, tau, 2) / d ** 2)
            t -= d
        return poly_eval(c, 1.0), np.zeros(len(c)), np.zeros(len(c))


def hand_state(arm: Exo3, q, dq, ddq) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hand position (m), velocity (m/s), acceleration (m/s^2) of joint state q, dq, ddq:
    v = J dq, a = J ddq + Jdot dq (Jdot dq as the second difference of fk along dq)."""
    q, dq, ddq = (np.asarray(x, float) for x in (q, dq, ddq))
    J = arm.jacobian(q)
    h = FD_STEP / max(float(np.abs(dq).max()), 1e-12)
    quad = (arm.fk(q + h * dq) - 2 * arm.fk(q) + arm.fk(q - h * dq)) / h ** 2 if np.any(dq) else np.zeros(3)
    return arm.fk(q), J @ dq, J @ ddq + quad


def hand_replan(arm: Exo3, q0, dq0, ddq0, p1, duration: Optional[float] = None,
                tolerance: float = DEFAULT_TOLERANCE, max_segments: int = 64) -> Plan:
    """Joint-space spline from joint state (q0, dq0, ddq0) whose hand follows, within
    tolerance (m), the Cartesian minimum-jerk curve from the hand's state there to p1
    at rest. duration None: the shortest of a ladder the speed limits allow."""
    spec = arm.spec
    p0, v0, a0 = hand_state(arm, q0, dq0, ddq0)
    p1 = np.asarray(p1, float)
    q1 = arm.ik(p1, q_ref=q0)
    lo, hi = spec.q_min + LIMIT_MARGIN, spec.q_max - LIMIT_MARGIN
    base = max(float(np.max(1.875 * np.abs(q1 - q0) / (SPEED_MARGIN * spec.v_max))), 0.2)
    tries = [float(duration)] if duration is not None else [base * f for f in DURATION_FACTORS]
    Ts = np.array(tries)[:, None]
    zero = np.zeros(3)
    curves = hermite_coeffs(p0, v0 * Ts, a0 * Ts * Ts, p1, zero, zero)   # (tries, 3, 6), normalised time
    floors = _duration_floors(arm, curves, q0)
    last: Exception | None = None
    for i, T in enumerate(tries):
        c = curves[i]
        if T < floors[0][i]:      # too fast at the fit's first knots: refused without the fit
            j, u = floors[1][i], first_knots()[floors[2][i]]
            last = PlanningError(f"duration {T:.3f} s is too short: {spec.names[j]} needs at least "
                                 f"{floors[0][i]:.3f} s at {u:.0%} of the curve (over {SPEED_MARGIN:.0%} of its "
                                 f"maximum speed)")
            continue

        def curve(u, der=0):
            return poly_eval(c, np.asarray(u, float)[:, None], der)     # (len(u), 3)

        def path(u):
            q, dq, ddq = arm.ik_path(curve(u), curve(u, 1), curve(u, 2), q_ref=q0)
            return np.clip(q, lo, hi), dq, ddq

        def error(u, q):
            return np.linalg.norm(arm.fk(q) - curve(u), axis=1)

        try:
            fit = fit_spline(path, error, tolerance, max_segments=max_segments)
            return _finish(spec, fit.coeffs, fit.u, T, {"method": "hand_replan", "goal": p1.tolist(),
                                                         "tolerance": tolerance, "fit_error": fit.max_error})
        except (FitError, PlanningError, ValueError) as e:
            last = e
    raise PlanningError(f"no minimum-jerk replan to {p1.tolist()} within the limits from the present state "
                        f"(tried {', '.join(f'{t:.2f}' for t in tries)} s): {last}")


def _duration_floors(arm: Exo3, curves: np.ndarray, q_ref: np.ndarray):
    """planning.duration_floor of the joint paths of hand curves (m, 3, 6), all in
    one pass; zero floors (every fit decides) when a knot is out of reach."""
    u = first_knots()[:, None]
    p, dp, ddp = (poly_eval(curves[:, None], u, der).reshape(-1, 3) for der in range(3))
    try:
        dq = arm.ik_path(p, dp, ddp, q_ref=q_ref)[1]
    except UnreachableError:
        m = len(curves)
        return np.zeros(m), np.zeros(m, int), np.zeros(m, int)
    return duration_floor(arm.spec, dq.reshape(len(curves), len(u), 3))


class Replanner:
    """Streams hand targets to a board as REPLACE + SEGMENTs (see the module doc).
    link: an open exo.link.Link after HELLO; arm: the Exo3 kinematics; rate: board
    seconds per wall second (a faster simulator)."""

    def __init__(self, link: Any, arm: Exo3, rate: float = 1.0, latency: float = LINK_LATENCY_S,
                 tolerance: float = DEFAULT_TOLERANCE) -> None:
        self.link, self.arm = link, arm
        self.rate, self.latency, self.tolerance = float(rate), float(latency), float(tolerance)
        self.tick_us = int(round(1e6 / link.info()["tick_hz"]))
        self.sent: SentPlan | None = None
        self.work_s = 0.05        # wall s the last replan took (its fit), kept as a running estimate
        self.reply_s = self.latency   # wall s from a REPLACE to its reply, a running estimate
        self.segment_s = self.latency  # wall s from a SEGMENT to its reply, a running estimate
        # The SEGMENTs that finish the last plan go from this thread while the next one is planned.
        self._sender = ThreadPoolExecutor(max_workers=1, thread_name_prefix="exo-replan")
        self._tail: Future | None = None
        self._tail_segments = 0

    def _board_now_us(self, tel: dict) -> int:
        return int(tel["t_us"] + (time.monotonic() - tel["host_time"]) * self.rate * 1e6)

    def _unwrap(self, t_us: int) -> int:
        """Board time near the sent plan's (t_us wraps at 2^32)."""
        if self.sent is None:
            return t_us
        ref = self.sent.t0_us
        return ref + ((t_us - ref + 2 ** 31) % 2 ** 32) - 2 ** 31

    def send(self, p1, duration: Optional[float] = None) -> Plan:
        """Replan to hand position p1 (m) from the hand's state a few ticks ahead and send
        it; the Plan sent. Returns once its REPLACE is acknowledged: the SEGMENTs that
        finish it go on in the background while the caller plans the next (the host
        knows what it sent); the next send, or wait(), waits for them and raises their
        refusal. Raises PlanningError (nothing sent) or the link's Nak."""
        for attempt in range(TOO_LATE_RETRIES + 1):
            tel = self.link.last_telemetry
            if tel is None:
                tel = self.link.next_telemetry(timeout=2.0)
            reach_s = max(self.latency, REPLY_MARGIN * self.reply_s)
            # The REPLACE goes after the last plan's SEGMENTs still on their way; and its own
            # first SEGMENT should be queued by the instant, so that a host stall then still
            # has the first segment's duration before the queue runs dry (a BAD_STATE).
            pending = self._tail_segments if self._tail is not None and not self._tail.done() else 0
            tail_s = (pending + 1) * self.segment_s
            lead_us = (LEAD_TICKS * self.tick_us
                       + (reach_s + tail_s + 2 * self.work_s * (1 + attempt)) * self.rate * 1e6)
            at = self._unwrap(self._board_now_us(tel)) + int(lead_us)
            if self.sent is not None:
                # not before the last switch: up to there the board runs a plan the host no longer keeps
                at = max(at, self.sent.t0_us)
            if self.sent is not None and at < self.sent.end_us:
                q0, dq0, ddq0 = self.sent.state_at(at)
            else:
                q0 = np.array(tel["q_ref"], float)
                dq0 = ddq0 = np.zeros(len(q0))
                if self.sent is not None:
                    q0 = self.sent.state_at(at)[0]
            started = time.monotonic()
            plan = hand_replan(self.arm, q0, dq0, ddq0, p1, duration, self.tolerance)
            self.work_s = 0.5 * self.work_s + 0.5 * (time.monotonic() - started)
            self.wait()           # stop-and-wait: the last plan's SEGMENTs first
            (d0, c0), rest = plan.segments[0], plan.segments[1:]
            sent_at = time.monotonic()
            try:
                self.link.replace(at & 0xFFFFFFFF, d0, c0)
            except Exception as e:
                status = getattr(e, "status", None)
                if status == P.ST["TOO_LATE"] and attempt < TOO_LATE_RETRIES:
                    continue
                if status == P.ST["DISCONTINUOUS"]:
                    self.sent = None    # the board no longer runs our plan (a stop, a MOVE): from its reference next
                raise
            finally:
                self.reply_s = 0.5 * self.reply_s + 0.5 * (time.monotonic() - sent_at)
            self.sent = SentPlan(at, list(plan.segments))
            if rest:
                running = threading.Event()
                self._tail, self._tail_segments = self._sender.submit(self._send_tail, rest, running), len(rest)
                # Until the sender runs: it then keeps the interpreter until it blocks writing its
                # first frame, which would otherwise wait for the caller's next fit to let it go.
                running.wait()
            return plan
        raise AssertionError("unreachable")   # the loop returns or raises

    def _send_tail(self, segments: list, running: threading.Event) -> None:
        running.set()
        started = time.monotonic()
        self.link.send_plan(segments, start=False)
        self.segment_s = 0.5 * self.segment_s + 0.5 * (time.monotonic() - started) / len(segments)

    def forget(self) -> None:
        """The board is given a plan the host did not make (a MOVE): the last plan's
        SEGMENTs are waited for (a refusal of theirs no longer matters) and the next
        replan starts from the board's reference."""
        try:
            self.wait()
        except Nak:
            pass
        self.sent = None

    def wait(self) -> None:
        """Until the SEGMENTs that finish the last plan are acknowledged. Raises the
        link's Nak (or error) for one of them: the board then runs only part of that
        plan, so the next replan starts from the board's reference."""
        tail, self._tail = self._tail, None
        if tail is None:
            return
        try:
            tail.result()
        except BaseException:
            self.sent = None
            raise
