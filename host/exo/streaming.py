"""Real-time targets (a gaze tracker, a joystick, a file of waypoints) turned into
board MOVEs: parsing a target, debouncing, skipping what cannot be reached."""
from __future__ import annotations

import contextlib
import json
import math
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np

from . import protocol as P
from .errors import ExoError, Refused, Unreachable, UsageError
from .kinematics import Exo3, HumanArm5, UnreachableError
from .planning import PlanningError
from .motion import MOVING, STOPPING, Motion

if TYPE_CHECKING:
    from .replan import Replanner
    from .session import Arm


# Streaming from a moving state: durations tried (times the rest-to-rest estimate) when
# the board's own shortest-duration search fails, and the board s before trying again.
STREAM_DURATION_FACTORS = (1.0, 0.8, 1.25, 0.65, 1.6, 0.5, 2.0)
RETRY_BOARD_S = 0.25
# move: each target a board MOVE (minimum angle jerk); spline: hand targets as minimum hand
# jerk replans from the hand's state (exo.replan, REPLACE).
STREAM_METHODS = ("move", "spline")
HAND_REACH_MAX = 2.0     # m: no coordinate of a hand target on a human arm is this far
STREAM_LABEL = "stream target"   # what a session's other clients are told a target is, unless it says


def hand_target(p: Sequence[float]) -> np.ndarray:
    """A hand position (m) as an array: three finite numbers, none over 2 m (millimetres
    given by mistake are refused with the hint)."""
    a = np.asarray(p, float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise UsageError(f"a hand target needs 3 finite coordinates in metres, got {p!r}")
    if np.max(np.abs(a)) > HAND_REACH_MAX:
        mm = " ".join(f"{v / 1000:g}" for v in a)
        raise UsageError(f"hand target {' '.join(f'{v:g}' for v in a)} has a coordinate over {HAND_REACH_MAX:g} m: "
                         f"positions are in metres (in millimetres by mistake? that is {mm} m)")
    return a


@dataclass
class StreamTarget:
    """One target offered to a Streamer and what became of it."""
    index: int
    q: np.ndarray | None            # rad (after IK for hand targets)
    p: np.ndarray | None            # m, hand targets
    status: str = "pending"         # "sent", "skipped", "superseded", "refused"
    reason: str = ""
    sent_at: float = 0.0            # host monotonic time the board acknowledged it
    label: str = STREAM_LABEL       # what it is, for a session's other clients ("gaze fixation")
    gaze: Any = None                # m: the gaze point behind it, if a gaze tracker gave it


def parse_target(obj: Any, n: int) -> tuple[np.ndarray | None, np.ndarray | None, float | None]:
    """(q rad, p m, duration s) from a target: a line "x y z" (m), a sequence of 3
    numbers (m), or a dict/JSON {"p": [x, y, z]} | {"x":, "y":, "z":} | {"q": [rad]} |
    {"q_deg": [deg]}, optionally with "duration" (s). A dict may also say what the
    target is: "label" ("gaze fixation") and "gaze" (the gaze point, m), which a
    session tells its other clients (Streamer.target)."""
    if isinstance(obj, (str, bytes)):
        text = obj.decode() if isinstance(obj, bytes) else obj
        text = text.strip()
        if text.startswith("{"):
            try:
                obj = json.loads(text)
            except json.JSONDecodeError as e:
                raise ValueError(f"bad JSON target {text!r}: {e.msg}") from None
        else:
            try:
                obj = [float(v) for v in text.replace(",", " ").split()]
            except ValueError:
                raise ValueError(f"bad target {text!r}: expected 'x y z' in metres or JSON") from None
    dur = None
    if isinstance(obj, Mapping):
        dur = obj.get("duration")
        if "q" in obj:
            return _numbers(obj["q"], n, "q"), None, dur
        if "q_deg" in obj:
            return np.radians(_numbers(obj["q_deg"], n, "q_deg")), None, dur
        if "p" in obj:
            return None, _numbers(obj["p"], 3, "p"), dur
        if all(k in obj for k in "xyz"):
            return None, _numbers([obj["x"], obj["y"], obj["z"]], 3, "x y z"), dur
        raise ValueError(f"target {dict(obj)!r} has none of 'p', 'x/y/z', 'q', 'q_deg'")
    return None, _numbers(obj, 3, "x y z"), dur


def _numbers(v: Any, n: int, what: str) -> np.ndarray:
    try:
        a = np.asarray(v, float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be {n} numbers, got {v!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be {n} finite numbers, got {v!r}")
    return a


def attach_goal(link: Any, **meta: Any) -> Any:
    """Tell a shared session what a target is (its goal notice, exo.serve_goal); nothing
    to tell on a port of one's own."""
    attach = getattr(link, "goal_meta", None)
    return attach(**meta) if attach is not None else contextlib.nullcontext()


class Streamer:
    """Real-time targets (a gaze tracker, a joystick): each accepted target becomes a
    board MOVE, replanned on the board from its current reference state, so position,
    velocity and acceleration stay continuous. Targets outside the workspace or the
    limits are skipped and never sent. Targets closer together than min_interval (wall
    s) are debounced: the newest waits and is sent when the interval is up; the ones it
    replaced are 'superseded'."""

    def __init__(self, arm: "Arm", min_interval: float = 0.2, duration: float | None = None,
                 on_target: Callable[[StreamTarget], None] | None = None, method: str = "move") -> None:
        if method not in STREAM_METHODS:
            raise UsageError(f"unknown stream method {method!r}: use one of {', '.join(STREAM_METHODS)}")
        if method == "spline" and not isinstance(arm.kin, Exo3):
            raise UsageError("--method spline streams minimum hand jerk replans: it needs the 3-joint exoskeleton "
                             "kinematics (use --method move on this arm)")
        self.arm = arm
        self.method = method
        self._replanner: "Replanner | None" = None
        self.min_interval = float(min_interval)
        self.duration = duration
        self.on_target = on_target
        self.targets: list[StreamTarget] = []
        self._pending: tuple[StreamTarget, float | None] | None = None
        self._last_sent = -math.inf
        self._cond = threading.Condition()
        self._closed = False
        self._error: Exception | None = None
        self._worker = threading.Thread(target=self._run, name="exo-streamer", daemon=True)
        self._worker.start()

    @property
    def counts(self) -> dict[str, int]:
        out = {"sent": 0, "skipped": 0, "superseded": 0, "refused": 0, "pending": 0}
        for t in self.targets:
            out[t.status] = out.get(t.status, 0) + 1
        return out

    def target(self, obj: Any) -> StreamTarget:
        """Offer one target (see parse_target). Returns its record; status 'skipped'
        with the reason when it is unreachable or malformed."""
        if self._error is not None:
            raise self._error
        tg = StreamTarget(len(self.targets), None, None)
        self.targets.append(tg)
        try:
            if isinstance(obj, Mapping):       # what the target is, for a session's other clients
                if isinstance(obj.get("label"), str) and obj["label"].strip():
                    tg.label = obj["label"]
                if obj.get("gaze") is not None:
                    tg.gaze = _numbers(obj["gaze"], 3, "gaze")
            q, p, dur = parse_target(obj, self.arm.n)
            if p is not None:
                if self.arm.kin is None:
                    raise Unreachable("hand targets need the 3-joint kinematics")
                tg.p = p = hand_target(p)
                try:
                    if isinstance(self.arm.kin, HumanArm5):   # the present swivel and forearm rotation kept
                        from .reach5 import ik_keep_swivel
                        q = ik_keep_swivel(self.arm.kin, p, self.arm.q_ref)
                    else:
                        q = self.arm.kin.ik(p, q_ref=self.arm.q_ref)
                except UnreachableError as e:
                    raise Unreachable(str(e)) from None
                q = np.clip(q, self.arm.spec.q_min, self.arm.spec.q_max)   # IK rounding at a limit
            tg.q = self.arm.joint_target(q)
        except (ValueError, ExoError) as e:
            tg.status, tg.reason = "skipped", str(e)
            self._report(tg)
            return tg
        with self._cond:
            if self._pending is not None:
                old = self._pending[0]
                old.status, old.reason = "superseded", f"replaced by target {tg.index + 1} within {self.min_interval:g} s"
                self._report(old)
            self._pending = (tg, dur if dur is not None else self.duration)
            self._cond.notify_all()
        return tg

    def _report(self, tg: StreamTarget) -> None:
        if self.on_target is not None:
            self.on_target(tg)

    def _run(self) -> None:
        retry_at = 0.0
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                if self._pending is None:
                    return
                wait = max(self._last_sent + self.min_interval, retry_at) - time.monotonic()
                if wait > 0:
                    self._cond.wait(wait)
                    continue
                tg, dur = self._pending
                self._pending = None
                self._last_sent = time.monotonic()
            try:
                with attach_goal(self.arm.link, label=tg.label, hand=tg.p, q=tg.q, gaze=tg.gaze):
                    ack = self._send(tg, dur)
                if ack is not None:
                    tg.status, tg.sent_at = "sent", time.monotonic()
                    self.arm.record_motion(Motion("stream", tg.q, None, dur, tg.sent_at, tg.p,
                                                  ack_seq=getattr(ack, "seq", None)))
                else:
                    with self._cond:        # not possible from this motion state yet: try again soon
                        if self._pending is None:
                            self._pending = (tg, dur)
                            retry_at = time.monotonic() + RETRY_BOARD_S / self.arm.clock.rate
                        else:
                            tg.status, tg.reason = "superseded", "replaced while waiting for a feasible replan"
                            self._report(tg)
                    continue
            except Refused as e:
                tg.status, tg.reason = "refused", str(e)
            except Unreachable as e:          # no replan fits, even from rest
                tg.status, tg.reason = "skipped", str(e)
            except ExoError as e:             # fault, link: ends the stream
                tg.status, tg.reason = "refused", str(e)
                self._error = e
            self._report(tg)
            if self._error is not None:
                return

    def _send_spline(self, tg: StreamTarget, dur: float | None) -> Any:
        """The Cartesian minimum-jerk replan from the hand's state a few ticks ahead to
        the target, as REPLACE + SEGMENTs (exo.replan); True once sent, None: no replan
        fits from the present state (retry)."""
        from .replan import Replanner
        if self._replanner is None:
            self._replanner = Replanner(self.arm.link, self.arm.kin, rate=self.arm.clock.rate)
        self._replanner.rate = self.arm.clock.rate
        try:
            self.arm.request("REPLACE", lambda: self._replanner.send(tg.p, dur))
        except PlanningError as e:
            t = self.arm.last_frame()
            if t is not None and t["state"] in (MOVING, STOPPING):
                return None             # from another moving state it may fit
            # from rest nothing changes by waiting (a duration too short for the speed
            # limits, a path out of reach): the target is skipped with the reason
            raise Unreachable(str(e)) from None
        except Refused as e:
            # moving on a plan the host did not make (a joint target's MOVE): its state is
            # unknown here, so wait until the arm rests
            if e.nak is not None and e.nak.status == P.ST["DISCONTINUOUS"] and self._replanner.sent is None:
                return None
            raise
        self.arm._started_motion = True
        return True

    def _send(self, tg: StreamTarget, dur: float | None) -> Any:
        """MOVE to the target; its ACK. The board picks the shortest duration; from a
        moving, accelerating state that search can fail (longer durations stretch the
        initial acceleration), so a few explicit durations around the rest-to-rest one
        are tried. None: not feasible from the present state (retry); Refused: never.
        Method spline: hand targets go as Cartesian minimum-jerk replans (_send_spline)."""
        if self.method == "spline" and tg.p is not None:
            return self._send_spline(tg, dur)
        if self._replanner is not None:     # the board's own MOVE: the host's plan no longer runs
            self.arm.request("SEGMENT", self._replanner.forget)
        if dur:
            return self.arm.send_move(tg.q, float(dur))
        try:
            return self.arm.send_move(tg.q, 0.0)
        except Refused as e:
            t = self.arm.last_frame()
            moving = t is not None and t["state"] in (MOVING, STOPPING)
            if not moving or e.nak is None or e.nak.status not in (P.ST["SPEED"], P.ST["LIMIT"]):
                raise
        base = max(self.arm.rest_duration(np.array(t["q_ref"], float), tg.q), 0.05)
        for f in STREAM_DURATION_FACTORS:
            try:
                return self.arm.send_move(tg.q, base * f)
            except Refused as e:
                if e.nak is None or e.nak.status not in (P.ST["SPEED"], P.ST["LIMIT"]):
                    raise
        return None

    def close(self, wait: bool = True, timeout: float | None = None) -> None:
        """Send the last pending target, then (wait) follow the arm to rest."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._worker.join()
        if self._error is not None:
            raise self._error
        if self._replanner is not None:     # the last replan's SEGMENTs acknowledged, or their refusal
            self.arm.request("SEGMENT", self._replanner.wait)
        if wait:
            sent = [t for t in self.targets if t.status == "sent"]
            if sent:
                last = sent[-1]
                motion = Motion("stream", last.q, None, None, last.sent_at, last.p)
                self.arm.wait(motion, timeout=timeout)

    def __enter__(self) -> "Streamer":
        return self

    def __exit__(self, exc_type, *exc: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            with self._cond:
                self._closed = True
                self._pending = None
                self._cond.notify_all()
