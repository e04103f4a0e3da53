"""A session with the arm (Arm): its lifetime, telemetry and events, the board's
state in words, requests with the API's errors, and the motions it starts. Following
a motion lives in exo.motion, streaming targets in exo.streaming."""
from __future__ import annotations

import collections
import math
import os
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np

from . import protocol as P
from . import sessions
from .arm import DEFAULT_ARM3, DEFAULT_ARM5, ArmSpec
from .arm_model import Kinematics, kinematics_for, read_model
from .errors import (ExoError, FaultError, LinkLostError, NotResponding, Refused, Unreachable, VersionError,
                     latched_words)
from .fitting import Plan, hermite_coeffs, poly_bounds, poly_eval
from .kinematics import Exo3, HumanArm5, UnreachableError
from .link import Link, LinkError, LinkLost, LinkTimeout, Nak, VersionMismatch
from .motion import (DISABLED, EV_CLEARED, EV_FAULT, FAULT, HOLDING, IDLE, MOVING, STOPPING, Clock, Motion,
                     MotionResult, Progress, Tracker, follow)
from .planning import PlanningError, plan_joints, plan_reach
from .streaming import Streamer, StreamTarget, attach_goal, hand_target

MIN_HEARTBEAT = 0.002   # wall s: no faster, however fast a simulator runs
HEARTBEAT = 0.15         # wall s between heartbeats at real time (board host timeout: 0.5 s by default)


@dataclass
class Status:
    """The arm as the latest telemetry frame shows it (SI units)."""
    state: str
    faults: list[str]
    t: float                 # board time, s
    q: np.ndarray            # filtered measured angles, rad
    q_ref: np.ndarray        # reference angles, rad
    u: np.ndarray            # commands: servo us or linear duty per mille
    force: np.ndarray        # cuff forces, N
    queue_depth: int
    overruns: int
    hand: np.ndarray | None = None       # fk(q), m (3-joint arm)
    hand_ref: np.ndarray | None = None   # fk(q_ref), m
    fault: str | None = None             # the latest fault event in words

    def to_dict(self) -> dict[str, Any]:
        d = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        return d



def _joint_names(n: int) -> list[str]:
    if n == DEFAULT_ARM3.n:
        return list(DEFAULT_ARM3.names)
    if n == DEFAULT_ARM5.n:
        return list(DEFAULT_ARM5.names)
    return [f"q{i + 1}" for i in range(n)]


class Arm:
    """A session with the arm; make one with `exo.connect`. Thread-safe enough for one
    controlling thread plus telemetry/event callbacks (run in the reader thread)."""

    def __init__(self, link: Link, *, kinematics: Exo3 | None = None, stop_on_close: bool = True,
                 wait_ready: float = 1.0, scale_host_timeout: bool = True) -> None:
        self.link = link
        info = dict(link.info())
        names = _joint_names(info["n_joints"])
        for j, name in zip(info["joints"], names):
            j.setdefault("name", name)
        self.info: dict[str, Any] = info
        self.spec: ArmSpec = ArmSpec.from_info(info)
        self.n = self.spec.n
        # the board's kinematic model and segment lengths (its parameters) pick the kinematics
        self.model = read_model(link.param_get, self.n)
        self.kin: Kinematics | None = kinematics if kinematics is not None else kinematics_for(self.model, self.spec)
        self.stop_on_close = stop_on_close
        self.clock = Clock()
        self.events: list[dict] = []           # every event this session, with 'host_time'
        self._event_cbs: list[Callable[[dict], None]] = []
        self._logs: list[Any] = []
        self._lock = threading.Lock()
        self.stop_requested_at = 0.0
        self._closed = False
        self._recent: collections.deque = collections.deque(maxlen=500)   # telemetry frames
        self._trackers: list[Tracker] = []
        self._frames_lock = threading.Lock()
        self.notes: list[str] = []             # what this session changed and why (copied to logs)
        self._restore: list[tuple[str, float]] = []
        self._started_motion = False           # this Arm sent a motion (a shared session: stop only those)
        self.shared = bool(getattr(link, "shared", False))   # through `exo serve`, beside other clients
        welcome = getattr(link, "welcome", {}) if self.shared else {}
        self.notes.extend(welcome.get("notes", []))
        self._session_configured: dict[str, float] = dict(welcome.get("configured", {}))
        link.subscribe(self._on_telemetry)
        link.on_event(self._on_event)
        link.on_frame(self._on_frame)
        self._wait_ready(wait_ready)
        if not self.shared:
            self._restore_left_behind()
        if scale_host_timeout and not self.shared:
            self._scale_host_timeout()

    # -- lifetime
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self.stop_on_close and self._owns_motion() and self._moving():
                self.stop()
            for name, value in self._restore:
                self.link.param_set(name, value)
            if self._restore:
                sessions.forget_configured(self.link.device)
        except (ExoError, LinkError, Nak, OSError):
            pass
        finally:
            for lg in list(self._logs):
                lg.close()
            self.link.close()

    def __enter__(self) -> "Arm":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and not self._closed:
            try:
                if self._owns_motion() and self._moving():
                    self.stop()     # leaving on an error (Ctrl-C included): stop smoothly first
            except (ExoError, LinkError):
                pass
        self.close()

    def _owns_motion(self) -> bool:
        """Whether a motion under way is this Arm's to stop when it leaves: on its own port
        any motion is; in a shared session only one this Arm started."""
        return not self.shared or self._started_motion

    @property
    def configured(self) -> dict[str, float]:
        """Parameters this session runs with a temporary value: {name: the configured
        value}, put back when the session ends (e.g. the simulator's host timeout)."""
        if self.shared:
            return dict(self._session_configured)
        return {name: value for name, value in self._restore}

    def release_control(self) -> None:
        """In a shared session (`exo serve`): let another client move the arm. Control
        is taken by the first motion request and kept until release or disconnect."""
        if self.shared:
            self.link.release_control()
            self._started_motion = False

    def _restore_left_behind(self) -> None:
        """A session that was killed before it put its temporary parameters back left a
        note in the runtime directory: restore them, if the board still has the values
        that session set (a board reset since then already did)."""
        try:
            left = sessions.left_behind(self.link.device)
        except OSError:
            return
        if left is None:
            return
        params, pid = left
        for name, (configured, session_value) in params.items():
            try:
                now = float(self.link.param_get(name))
                if abs(now - session_value) <= 1e-6 * max(1.0, abs(session_value)):
                    self.link.param_set(name, configured)
                    self.notes.append(f"{name} restored from {now:g} to its configured {configured:g}: a session "
                                      f"(pid {pid}) ended without putting it back")
            except (LinkError, Nak):
                return
        sessions.forget_configured(self.link.device)

    def _wait_ready(self, timeout: float) -> None:
        """Telemetry flowing, the board/wall time ratio measured, the arm enabled."""
        if not self.info.get("telemetry_hz"):
            return
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            t = self.link.last_telemetry
            if self.clock.known and t is not None and t["state"] != DISABLED:
                return
            time.sleep(0.005)

    def _scale_host_timeout(self) -> None:
        """On a simulator running r times faster than real time, the board's host-silence
        timeout (simulated ms) is multiplied by r, so the host keeps the wall-clock allowance
        it has on the real board; a loaded computer cannot heartbeat r times as often.
        Restored on close. A real board runs at r = 1 and is never changed."""
        r = self.clock.rate if self.clock.known else 1.0
        if r < 1.5:
            return
        try:
            base = float(self.link.param_get("host_timeout_ms"))
        except (LinkError, Nak):
            return
        if base <= 0:
            return
        scaled = float(min(P.PARAMS["host_timeout_ms"]["max"], round(base * r)))
        if scaled > base:
            try:
                sessions.remember_configured(self.link.device, "host_timeout_ms", base, scaled)
            except OSError:
                pass            # no runtime directory: restored on close all the same
            try:
                self.link.param_set("host_timeout_ms", scaled)
            except (LinkError, Nak):
                return
            self._restore.append(("host_timeout_ms", base))
            same = "the same wall-clock allowance" if scaled >= base * r * 0.999 else \
                f"{scaled / r:.0f} ms of wall clock: the parameter's maximum"
            self.notes.append(f"simulator at {r:.1f}x real time: host_timeout_ms raised from {base:g} to "
                              f"{scaled:g} simulated ms for this session ({same})")

    # -- callbacks (reader thread)
    def _on_frame(self, fr: Any, host_time: float) -> None:
        if fr is None:                  # the link is lost: the logs say so, with the last frame seen
            for lg in list(self._logs):
                lg.record_loss(str(self.link.lost), self.link.last_telemetry)

    def link_lost(self, during: str = "", fraction: float | None = None) -> LinkLostError:
        """The error for a lost link: what was under way, how far, the board as last seen."""
        t = self.link.last_telemetry
        seen = "no telemetry received"
        if t is not None:
            seen = (f"{P.state_name(t['state'])}, q " + " ".join(f"{math.degrees(a):.2f}" for a in t["q_ref"])
                    + f" deg, board time {t['t_us'] * 1e-6:.3f} s")
        where = f"link lost at {fraction:.0%} of the {during}" if fraction is not None else \
            f"link lost during {during}" if during else "link lost"
        return LinkLostError(f"{where} (board state last seen: {seen}): {self.link.lost}")

    def _on_telemetry(self, tel: dict) -> None:
        with self._frames_lock:
            self._recent.append(tel)
            for tr in self._trackers:
                tr(tel)
        self.clock.update(tel)
        if self.clock.known and self.link.heartbeat:
            self.link.heartbeat = max(HEARTBEAT / self.clock.rate, MIN_HEARTBEAT)
        for lg in list(self._logs):
            lg.write(tel)

    def _on_event(self, ev: dict) -> None:
        ev = dict(ev, host_time=time.monotonic())
        with self._lock:
            self.events.append(ev)
        for lg in list(self._logs):
            lg.event(ev)
        for cb in list(self._event_cbs):
            cb(ev)

    def on_event(self, callback: Callable[[dict], None]) -> Callable[[], None]:
        """callback(event dict with 'text' in words) for each EVENT; returns an unsubscriber."""
        self._event_cbs.append(callback)
        return lambda: self._event_cbs.remove(callback)

    def on_session_note(self, callback: Callable[[str], None]) -> Callable[[], None]:
        """In a shared session: callback(text) for what other clients did (a STOP, a HOLD,
        who took control); never called on a port of its own."""
        if not self.shared:
            return lambda: None
        return self.link.on_note(callback)

    def on_telemetry(self, callback: Callable[[dict], None]) -> Callable[[], None]:
        """callback(telemetry dict) for each frame, from the reader thread (keep it short)."""
        return self.link.subscribe(callback)

    # -- telemetry
    def telemetry(self, timeout: float | None = None, max_queue: int = 10000) -> Iterator[dict]:
        """Telemetry frames as they arrive, from now on: dicts with seq, t_us, state, faults,
        queue_depth, overruns, q_meas, q_ref (rad), u, force (N), host_time. Ends when
        no frame came for `timeout` wall seconds (None: waits for ever)."""
        q: queue.Queue = queue.Queue(maxsize=max_queue)

        def put(t: dict) -> None:
            try:
                q.put_nowait(t)
            except queue.Full:
                pass
        unsubscribe = self.link.subscribe(put)
        try:
            while True:
                try:
                    yield q.get(timeout=timeout)
                except queue.Empty:
                    return
        finally:
            unsubscribe()

    def latest(self, fresh: bool = True, timeout: float = 1.0) -> dict:
        """The newest telemetry frame (fresh: one that arrives after this call)."""
        if not fresh and self.link.last_telemetry is not None:
            return self.link.last_telemetry
        try:
            return self.link.wait_telemetry(lambda t: True, timeout)
        except LinkTimeout:
            raise NotResponding(f"no telemetry from {self.link.port} within {timeout:g} s: is the board "
                                "running, and telemetry on (exo params get telemetry_hz)?") from None

    def status(self) -> Status:
        t = self.latest()
        q, qr = np.array(t["q_meas"], float), np.array(t["q_ref"], float)
        st = Status(P.state_name(t["state"]), P.fault_names(t["faults"]), t["t_us"] * 1e-6, q, qr,
                    np.array(t["u"], float), np.array(t["force"], float), t["queue_depth"], t["overruns"])
        if self.kin is not None and np.all(np.isfinite(q)):
            st.hand = self.kin.fk(q)
        if self.kin is not None and np.all(np.isfinite(qr)):
            st.hand_ref = self.kin.fk(qr)
        if t["state"] == FAULT:
            faults = self._latched_events()
            st.fault = "; ".join(map(self._fault_words, faults)) if faults else latched_words(t["faults"])
        return st

    @property
    def q(self) -> np.ndarray:
        """Measured joint angles, rad (latest frame)."""
        return np.array(self.latest(fresh=False)["q_meas"], float)

    @property
    def q_ref(self) -> np.ndarray:
        return np.array(self.latest(fresh=False)["q_ref"], float)

    # -- words for faults
    def describe_fault(self, since: float = 0.0, tel: Mapping[str, Any] | None = None) -> FaultError:
        """A FaultError for the latched faults: the FAULT events since `since` (host
        monotonic) in words, joint named, or the telemetry's fault bits if the events were lost."""
        with self._lock:
            evs = [e for e in self.events if e["kind"] == EV_FAULT and e["host_time"] >= since]
            if not evs:
                evs = [e for e in self.events if e["kind"] == EV_FAULT][-1:]
        tel = tel or self.link.last_telemetry or {}
        names = P.fault_names(tel.get("faults", 0)) if tel else []
        if evs:
            msg = "; ".join(self._fault_words(e) for e in evs)
            names = names or P.fault_names(evs[-1]["faults"])
        else:
            msg = latched_words(tel.get("faults", 0))
        return FaultError(msg + ". The arm is latched in FAULT: remove the cause, then clear it "
                          "(exo clear, or arm.clear())", names, evs)

    def _latched_events(self) -> list[dict]:
        """The FAULT events since the last CLEARED one, first cause first."""
        with self._lock:
            out: list[dict] = []
            for e in self.events:
                if e["kind"] == EV_CLEARED:
                    out = []
                elif e["kind"] == EV_FAULT:
                    out.append(e)
        return out

    def _fault_words(self, ev: Mapping[str, Any]) -> str:
        text = ev.get("text") or P.describe_event(ev)
        if text.startswith("fault "):
            text = text[len("fault "):]
        j = ev.get("joint", P.NO_JOINT)
        if j != P.NO_JOINT and j < self.n:
            text = text.replace(f"on joint {j + 1}", f"on joint {j + 1} ({self.spec.joints[j].name})")
        return text

    def _check_can_move(self) -> dict:
        t = self.latest(fresh=False) if self.link.last_telemetry else self.latest()
        if t["state"] == FAULT:
            raise self.describe_fault(tel=t)
        if t["state"] == DISABLED:
            raise ExoError("the arm is still disabled: the board enables it after hello once its sensors "
                           "read plausibly; check the encoders (exo status) and reconnect")
        return t

    def _moving(self) -> bool:
        t = self.link.last_telemetry
        return t is not None and t["state"] in (MOVING, STOPPING)

    # -- requests with the API's errors
    def request(self, what: str, fn: Callable[[], Any]) -> Any:
        """fn() (a link request named `what`), its link errors turned into the API's."""
        try:
            return fn()
        except (LinkError, Nak) as e:
            raise self.convert_error(what, e) from None

    def convert_error(self, what: str, e: Exception) -> Exception:
        """The API's error for a link error raised by request `what`."""
        if isinstance(e, Nak):
            t = self.link.last_telemetry
            if t is not None and t["state"] == FAULT and e.status == P.ST["BAD_STATE"]:
                return self.describe_fault(tel=t)
            if e.status == P.ST["FAULT_ACTIVE"]:
                err = self.describe_fault()
                return FaultError(f"cannot clear, the cause is still present: {err}", err.faults, err.events)
            return Refused(str(e), e)
        if isinstance(e, VersionMismatch):
            return VersionError(str(e))
        if isinstance(e, LinkLost):
            return self.link_lost(what)
        if getattr(e, "refusal", False):           # a shared session: another client has control
            return Refused(str(e))
        if isinstance(e, LinkTimeout):
            return NotResponding(f"{what}: {e}")
        if isinstance(e, ExoError):
            return e
        return ExoError(f"{what}: {e}")

    # -- motion
    def joint_target(self, q: Sequence[float]) -> np.ndarray:
        """q (rad) as an array once it has n finite angles within the joint limits (Unreachable otherwise)."""
        a = np.asarray(q, float)
        if a.shape != (self.n,) or not np.all(np.isfinite(a)):
            raise Unreachable(f"a joint target needs {self.n} finite angles (rad), got {q!r}")
        lo, hi = self.spec.q_min, self.spec.q_max
        for j in range(self.n):
            if not lo[j] - 1e-9 <= a[j] <= hi[j] + 1e-9:
                js = self.spec.joints[j]
                raise Unreachable(f"target {math.degrees(a[j]):.3f} deg for joint {j + 1} ({js.name}) is "
                                  f"outside its limits {math.degrees(js.q_min):.3f} .. {math.degrees(js.q_max):.3f} deg")
        return a

    def plan_move(self, q: Sequence[float], duration: float | None = None,
                  start: Sequence[float] | None = None) -> Plan:
        """The minimum angle jerk plan the board will run for move(q) from rest at start
        (default: the current reference)."""
        target = self.joint_target(q)
        q0 = self.q_ref if start is None else np.asarray(start, float)
        try:
            return plan_joints(q0, target, duration=duration, spec=self.spec)
        except (PlanningError, UnreachableError) as e:
            raise Unreachable(str(e)) from None

    def plan_reach(self, p: Sequence[float], duration: float | None = None, method: str = "spline",
                   start: Sequence[float] | None = None, swivel: float | None = None,
                   wrist: float | None = None) -> Plan:
        """The minimum hand jerk plan from the current reference (or joint angles `start`) to p (m).
        On the 5-DOF arm (exo.reach5): the wrist to p at swivel angle `swivel` (rad, default
        seed 001's 155 deg; "auto" keeps the present one), joint 5 at `wrist` (rad; None: held)."""
        if isinstance(self.kin, HumanArm5):
            from .reach5 import plan_for_arm
            return plan_for_arm(self, hand_target(p), duration, method, start, swivel, wrist)
        if swivel is not None or wrist is not None:
            raise Unreachable("a swivel angle and wrist rotation apply to the 5-DOF arm only")
        if self.kin is None:
            raise ExoError(f"reach needs the 3-joint exoskeleton's kinematics; this arm has {self.n} joints")
        q0 = self.q_ref if start is None else np.asarray(start, float)
        p = hand_target(p)
        try:
            plan = plan_reach(self.kin.fk(q0), p, duration=duration, method=method, arm=self.kin)
            if method == "paper":
                plan = self._bridged(plan, q0, self.kin.ik(np.asarray(p, float), q_ref=plan.end))
            return plan
        except (PlanningError, UnreachableError) as e:
            raise Unreachable(str(e)) from None

    def _bridged(self, plan: Plan, q_start: np.ndarray, q_goal: np.ndarray) -> Plan:
        """Seed 000's single least-squares quintic misses both ends (by about a milliradian)
        and does not start or end at rest, which the board refuses. Join it to the present
        reference and to the goal with one short quintic each (continuous in position,
        velocity and acceleration), leaving the paper's segment itself as it is."""
        (T, c), = plan.segments
        s0 = (poly_eval(c, 0.0), poly_eval(c, 0.0, 1) / T, poly_eval(c, 0.0, 2) / T ** 2)
        s1 = (poly_eval(c, 1.0), poly_eval(c, 1.0, 1) / T, poly_eval(c, 1.0, 2) / T ** 2)
        zero = np.zeros(self.n)
        T0, c0 = self._join((np.asarray(q_start, float), zero, zero), s0)
        T1, c1 = self._join(s1, (np.asarray(q_goal, float), zero, zero))
        info = dict(plan.info, bridges=[T0, T1], paper_start_miss=float(np.max(np.abs(s0[0] - q_start))),
                    paper_end_miss=float(np.max(np.abs(s1[0] - q_goal))))
        return Plan(plan.joints, [(T0, c0), (T, c), (T1, c1)], info)

    def _join(self, a: tuple, b: tuple) -> tuple[float, np.ndarray]:
        """The shortest joining quintic (state a to state b: q, v, acc) within 90 % of the speeds."""
        spec = self.spec
        T = max(0.25, 2 * self.rest_duration(a[0], b[0]))
        for _ in range(16):
            c = hermite_coeffs(a[0], a[1] * T, a[2] * T * T, b[0], b[1] * T, b[2] * T * T)
            lo, hi = poly_bounds(c, 0)
            vlo, vhi = poly_bounds(c, 1)
            if (np.all(np.maximum(-vlo, vhi) / T <= 0.9 * spec.v_max) and np.all(lo >= spec.q_min)
                    and np.all(hi <= spec.q_max)):
                return T, c
            T *= 1.4 if np.any(np.maximum(-vlo, vhi) / T > 0.9 * spec.v_max) else 0.7
        raise Unreachable("the paper method's quintic cannot be joined to the arm's present state within the "
                          "joint limits and speeds; use --method spline")

    def move(self, q: Sequence[float], duration: float | None = None, *, wait: bool = True,
             progress: Callable[[Progress], None] | None = None, timeout: float | None = None):
        """Minimum angle jerk to joint angles q (rad), planned on the board. duration None:
        the shortest the speed limits allow (with the host's 3 % margin). From rest the
        host checks the plan first; while moving the board replans from its current
        reference state (continuous position, velocity, acceleration)."""
        t = self._check_can_move()
        target = self.joint_target(q)
        plan = None
        if t["state"] in (MOVING, STOPPING):
            dur = float(duration) if duration else 0.0
        else:
            q_ref = np.array(t["q_ref"], float)
            if np.max(np.abs(target - q_ref)) < 1e-6 and duration is None:
                dur = 0.0                       # already there: the board's shortest move
            else:
                plan = self.plan_move(target, duration, start=q_ref)
                dur = plan.duration
                target = plan.end
        ack = self.send_move(target, dur)
        motion = Motion("move", target, plan, dur or None, time.monotonic(), ack_seq=ack.seq)
        self.record_motion(motion)
        return self.wait(motion, progress=progress, timeout=timeout) if wait else motion

    def reach(self, p: Sequence[float], duration: float | None = None, method: str = "spline", *,
              wait: bool = True, progress: Callable[[Progress], None] | None = None,
              timeout: float | None = None, swivel: float | str | None = None, wrist: float | None = None):
        """Minimum hand jerk along the straight line to hand position p (m): planned and
        fitted here (method "spline": exact joint spline, "paper": seed 000's single
        quintic), streamed to the board as segments. The arm must be at rest."""
        t = self._check_can_move()
        if t["state"] != IDLE or t["queue_depth"]:
            raise ExoError(f"reach starts from rest; the arm is {P.state_name(t['state'])}: wait for it, "
                           "or stop it first")
        plan = self.plan_reach(p, duration, method, start=t["q_ref"], swivel=swivel, wrist=wrist)
        return self.run_plan(plan, kind="reach", target_p=np.asarray(p, float), wait=wait,
                             progress=progress, timeout=timeout)

    def run_plan(self, plan: Plan, *, kind: str = "plan", target_p: np.ndarray | None = None,
                 wait: bool = True, progress: Callable[[Progress], None] | None = None,
                 timeout: float | None = None):
        """Stream a plan's segments (exo.fitting.Plan starting at the current reference, at
        rest) and start it; segments beyond the board's queue follow as it drains."""
        self._check_can_move()
        cap = int(self.info.get("queue_capacity", 1))
        segs = plan.segments
        first, rest = segs[:cap], segs[cap:]
        with attach_goal(self.link, q=plan.end, hand=target_p):   # what a session's other clients see
            self.request("SEGMENT", lambda: self.link.send_plan(first, start=False))
        ack = self.request("START", self.link.start)
        self._started_motion = True
        motion = Motion(kind, plan.end, plan, plan.duration, time.monotonic(), target_p, ack_seq=ack.seq)
        self.record_motion(motion)
        if rest:
            def send_rest() -> None:
                try:
                    self.link.send_plan(rest, start=False,
                                        timeout=plan.duration / self.clock.rate + 10.0)
                except Exception as e:            # reported by wait()
                    motion.send_error.append(e)
            motion.sender = threading.Thread(target=send_rest, name="exo-plan-sender", daemon=True)
            motion.sender.start()
        return self.wait(motion, progress=progress, timeout=timeout) if wait else motion

    def send_move(self, q: np.ndarray, duration: float = 0.0) -> Any:
        """One board MOVE to q (rad) in duration s (0: the board's shortest); its ACK.
        No host-side plan or wait: the building block of move() and the Streamer."""
        ack = self.request("MOVE", lambda: self.link.move(q, float(duration)))
        self._started_motion = True
        return ack

    def last_frame(self) -> dict | None:
        """The newest telemetry frame received, without waiting (None before the first)."""
        return self.link.last_telemetry

    def record_motion(self, motion: Motion) -> None:
        """Add a motion (its plan, its start) to every open log."""
        for lg in list(self._logs):
            lg.add_motion(motion, self.clock)

    def wait(self, motion: Motion, progress: Callable[[Progress], None] | None = None,
             timeout: float | None = None, progress_interval: float = 0.05) -> MotionResult:
        """Follow a motion until the arm rests: MotionResult on arrival; FaultError if a
        fault latched, MotionIncomplete if it stopped short, NotResponding if telemetry
        stopped. timeout: board seconds beyond the planned duration (default: goal time
        allowance + 5 s); holding does not count."""
        tr = Tracker(motion)
        with self._frames_lock:             # every frame after the ACK, none twice
            for t in self._recent:
                tr(t)
            self._trackers.append(tr)
        try:
            return follow(self, motion, tr, progress, timeout, progress_interval)
        finally:
            with self._frames_lock:
                self._trackers.remove(tr)

    _goal_time: float | None = None

    def rest_duration(self, q_from: np.ndarray, q_to: np.ndarray) -> float:
        """Shortest rest-to-rest minimum-jerk duration (s): peak speed 1.875 D / T per joint."""
        return float(np.max(1.875 * np.abs(np.asarray(q_to) - np.asarray(q_from)) / self.spec.v_max))

    def settings_goal_time(self) -> float:
        """The board's goal_time parameter, s (asked once per session)."""
        if self._goal_time is None:
            try:
                self._goal_time = float(self.link.param_get("goal_time"))
            except Exception:
                self._goal_time = 2.0
        return self._goal_time

    def stream(self, targets: Iterable[Any], min_interval: float = 0.2, duration: float | None = None,
               on_target: Callable[["StreamTarget"], None] | None = None, wait: bool = True,
               method: str = "move") -> "Streamer":
        """Send targets as they come (an iterable of joint targets {"q": rad...}, hand
        targets {"p": m...} or (x, y, z) tuples; see Streamer.target), then wait for the
        arm to rest. method "spline": hand targets as minimum hand jerk replans (REPLACE).
        Returns the Streamer with its counts."""
        s = Streamer(self, min_interval=min_interval, duration=duration, on_target=on_target, method=method)
        try:
            for tg in targets:
                s.target(tg)
        finally:
            s.close(wait=wait)
        return s

    def streamer(self, min_interval: float = 0.2, duration: float | None = None,
                 on_target: Callable[["StreamTarget"], None] | None = None, method: str = "move") -> "Streamer":
        return Streamer(self, min_interval=min_interval, duration=duration, on_target=on_target, method=method)

    # -- simple requests
    def stopped_by(self, since: float) -> str:
        """In a shared session: who sent the STOP that ended a motion started at `since`
        (host monotonic), in words; "" if none did (or on a port of its own)."""
        if not self.shared:
            return ""
        stops = [text for t, req, text in self.link.session_notes if req == "STOP" and t >= since]
        return stops[-1] if stops else ""

    def stop(self, wait: bool = True, timeout: float = 5.0) -> None:
        """Decelerate smoothly to rest and drop the queue (always accepted)."""
        self.stop_requested_at = time.monotonic()
        self.request("STOP", self.link.stop)
        if wait:
            self._wait_state(lambda t: t["state"] in (IDLE, FAULT, HOLDING) and t["queue_depth"] == 0, timeout,
                             "the arm did not come to rest after STOP")

    def hold(self) -> None:
        """Freeze the reference where it is; the queue stays (resume continues)."""
        self.request("HOLD", self.link.hold)

    def resume(self, wait: bool = False, progress: Callable[[Progress], None] | None = None):
        """Continue after hold. wait=True follows the motion to rest (MotionResult; the
        target is whatever the board's queue ends in)."""
        ack = self.request("RESUME", self.link.resume)
        self._started_motion = True
        if not wait:
            return None
        motion = Motion("resume", None, None, None, time.monotonic(), ack_seq=ack.seq)
        return self.wait(motion, progress=progress)

    def clear(self) -> None:
        """Leave FAULT once no cause persists (FaultError naming the cause otherwise)."""
        self.request("CLEAR", self.link.clear)
        self._wait_state(lambda t: t["state"] != FAULT, 2.0, "the arm stayed in FAULT after CLEAR")

    def _wait_state(self, pred: Callable[[dict], bool], timeout: float, what: str) -> dict:
        """Wait (board seconds) for a telemetry frame satisfying pred, sent after now."""
        now = time.monotonic()
        try:
            return self.link.wait_telemetry(lambda t: t["host_time"] > now and pred(t),
                                            timeout / self.clock.rate + 0.5)
        except LinkTimeout:
            raise ExoError(what) from None

    def param(self, name: str, joint: int | None = None) -> float:
        """A parameter's value (joint 0-based for per-joint parameters)."""
        return self.request("PARAM_GET", lambda: self.link.param_get(name, joint))

    def set_param(self, name: str, value: float, joint: int | None = None) -> None:
        try:
            self.request("PARAM_SET", lambda: self.link.param_set(name, value, joint))
        except Refused as e:
            spec = P.PARAMS.get(name)
            if spec is None or e.nak is None or e.nak.status != P.ST["PARAM_RANGE"]:
                raise
            # what the rule is, so the caller can pick a value the board takes
            raise Refused(f"{e} ({name} = {value:g}; allowed {spec['min']:g} to {spec['max']:g} {spec['unit']}: "
                          f"{spec['doc']}; why this range: {spec.get('safe', '')})", e.nak) from None
        self.params_changed(name)

    def params(self) -> list[dict]:
        """Every parameter: dicts with name, joint (0-based or None), value, unit, doc."""
        out = []
        for p in P.PARAMS.values():
            joints = range(self.n) if p["per_joint"] else [None]
            for j in joints:
                out.append({"name": p["name"], "joint": j, "value": self.param(p["name"], j),
                            "unit": p["unit"], "doc": p["doc"]})
        return out

    def save_params(self) -> None:
        self.request("PARAM_SAVE", self.link.params_save)

    def default_params(self) -> None:
        self.request("PARAM_DEFAULTS", self.link.params_defaults)
        self.params_changed(None)

    def params_changed(self, name: str | None) -> None:
        """After a PARAM_SET of `name` (None: PARAM_DEFAULTS), here or by a client of this
        session: a value set on purpose stays (it is no longer put back at the end); after
        the defaults, the session's temporary changes are made again from the new values."""
        if name == "goal_time" or name is None:
            self._goal_time = None
        if name is not None:
            if any(r[0] == name for r in self._restore):
                self._restore = [r for r in self._restore if r[0] != name]
                if not self._restore:
                    sessions.forget_configured(self.link.device)
            return
        if self._restore:
            self._restore = []
            sessions.forget_configured(self.link.device)
            self._scale_host_timeout()

    def stats(self) -> dict:
        """The board's link counters and the host's (lost frames, decoder counters)."""
        board = self.request("GET_STATS", self.link.stats)
        board = {k: v for k, v in board.items() if k != "req_seq"}
        out = {"board": board, "host": dict(self.link.decoder.counters, lost_frames=self.link.lost_frames,
                                            frames_received=self.link.frames_received,
                                            telemetry_dropped=self.link.telemetry_dropped)}
        if self.shared:           # the session's own link, and what this client missed behind it
            out["session"] = self.request("session stats", self.link.session_stats)
        return out

    # -- logging
    def log(self, path: str | os.PathLike, **meta: Any):
        """A telemetry log (exo.log.TelemetryLog) recording from now until the with-block
        (or close()) ends: one CSV row per frame, sidecar JSON with the device info, the
        motions' plans, events and lost frames."""
        from .log import TelemetryLog
        lg = TelemetryLog(path, info=self.info, port=str(self.link.port), meta=dict(meta, notes=self.notes),
                          lost_frames=lambda: self.link.lost_frames, kinematics=self.kin)
        lg._detach = lambda: self._logs.remove(lg) if lg in self._logs else None
        self._logs.append(lg)
        return lg
