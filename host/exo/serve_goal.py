"""Where the controlling client of `exo serve` is sending the arm: the goal notice
every client is told, so a GUI can show what a gaze stream or a script is going for.

A motion request the board accepted (MOVE, SEGMENT, REPLACE, START after queued
segments) sets the goal: its joint target (the request's end point, or the one the
client attached), the hand position there (the client's, else the host's forward
kinematics), which client sent it and a label ("gaze fixation", "stream target",
"joint target", "plan"). The goal is cleared when the motion ends (the board rests
or faults after moving towards it), on any client's STOP, and on CLEAR.

Telemetry reaches this class from the link's reader thread (on_telemetry); the rest
runs in the session's event loop. Board sequence numbers order the two: only frames
sent after the request's ACK can end its goal."""
from __future__ import annotations

import collections
import math
from typing import Any

import numpy as np

from .motion import FAULT, HOLDING, MOVING, STOPPING

GOAL_REQUESTS = ("MOVE", "SEGMENT", "REPLACE", "START")
DEFAULT_LABELS = {"MOVE": "joint target", "SEGMENT": "plan", "REPLACE": "replan", "START": "plan"}
LABEL_MAX = 80                      # characters of a client's label kept
RUNNING = (MOVING, HOLDING, STOPPING)
RECENT_FRAMES = 256                 # telemetry states kept to judge a goal set after they arrived


def segment_end(c: Any) -> list[float]:
    """Joint angles (rad) at the end of a SEGMENT/REPLACE: q_j(1) = sum_k c[j][k]."""
    return [float(sum(row)) for row in c]


def _numbers(v: Any, n: int) -> list[float] | None:
    """n finite numbers as floats, None if v is not that (a client's attachment is never trusted)."""
    try:
        out = [float(x) for x in v]
    except (TypeError, ValueError):
        return None
    return out if len(out) == n and all(math.isfinite(x) for x in out) else None


def _newer(seq: int, than: int) -> bool:
    """Board seq `seq` was sent after `than` (16-bit, wrapping)."""
    return 0 < (seq - than) & 0xFFFF < 0x8000


class Goals:
    """The session's current goal and the notices that tell clients about it."""

    def __init__(self, kin: Any, n_joints: int) -> None:
        self.kin = kin
        self.n = n_joints
        self.current: dict[str, Any] | None = None
        self._pending: dict[str, Any] | None = None   # queued segments' end, announced at START
        self._moved = False                            # the arm ran after the goal's ACK
        self._incoming: collections.deque = collections.deque()
        self._recent: collections.deque = collections.deque(maxlen=RECENT_FRAMES)

    # -- the notice (the only place it is built)
    def _goal(self, name: str, q: list[float], meta: dict[str, Any], client: int, by: str, seq: int) -> dict:
        hand = _numbers(meta.get("hand"), 3)
        if hand is None and self.kin is not None:
            try:
                hand = [float(v) for v in self.kin.fk(np.asarray(q, float))]
            except (ValueError, TypeError):
                hand = None
        label = meta.get("label")
        label = str(label)[:LABEL_MAX] if isinstance(label, str) and label.strip() else DEFAULT_LABELS[name]
        goal = {"q": [round(v, 6) for v in q], "hand": None if hand is None else [round(v, 6) for v in hand],
                "label": label, "client": client, "by": by, "request": name, "seq": seq}
        gaze = _numbers(meta.get("gaze"), 3)
        if gaze is not None:
            goal["gaze"] = [round(v, 6) for v in gaze]
        return goal

    @staticmethod
    def notice(goal: dict[str, Any] | None, why: str) -> dict[str, Any]:
        """The message every client gets: {"op": "goal", "goal": goal or None, "why": text}."""
        return {"op": "goal", "goal": goal, "why": why}

    # -- what changes the goal
    def accepted(self, name: str, fields: dict[str, Any], meta: Any, client: int, by: str, seq: int,
                 state: int | None) -> dict[str, Any] | None:
        """The board ACKed motion request `name` (fields as sent, meta the client's attachment,
        seq the ACK's board seq, state the arm's last telemetry state): the notice, or None."""
        meta = meta if isinstance(meta, dict) else {}
        if name == "START":
            pending, self._pending = self._pending, None
            return self._set(dict(pending, seq=seq), "started") if pending else None
        if (name == "SEGMENT" and not meta and state in RUNNING and self.current is not None
                and self.current["client"] == client):
            return None     # the rest of the plan under way (a replan's or a long reach's later segments)
        if name == "MOVE":
            end = _numbers(fields.get("q"), self.n)
        else:
            end = _numbers(segment_end(fields.get("c") or []), self.n)
        q = _numbers(meta.get("q"), self.n) or end
        if q is None:
            return None
        goal = self._goal(name, q, meta, client, by, seq)
        if name == "SEGMENT" and state not in RUNNING:
            self._pending = goal            # queued: the arm goes for it at START
            return None
        return self._set(goal, "sent")

    def _set(self, goal: dict[str, Any], why: str) -> dict[str, Any] | None:
        same = self.current is not None and all(self.current[k] == goal[k] for k in ("q", "hand", "label", "client"))
        if same:
            return None                     # the same goal sent on (a replan's further segments)
        self.current, self._moved = goal, False
        for seq, state in list(self._recent):   # frames that came before the ACK was handled here
            if self._see(seq, state):
                return None                 # already over: nothing worth telling
        return self.notice(goal, why)

    def cleared(self, why: str) -> dict[str, Any] | None:
        """STOP or CLEAR accepted: no goal any more (the notice, None if there was none)."""
        self._pending = None
        if self.current is None:
            return None
        self.current = None
        return self.notice(None, why)

    # -- telemetry
    def on_telemetry(self, tel: dict[str, Any]) -> None:
        """Reader thread: keep the frame's seq and state for check()."""
        self._incoming.append((tel["seq"], tel["state"]))

    def check(self) -> dict[str, Any] | None:
        """Event loop, after each batch of frames: the clearing notice once the arm ran towards
        the goal and then rests (or faults), else None."""
        out = None
        while self._incoming:
            seq, state = self._incoming.popleft()
            self._recent.append((seq, state))
            why = self._see(seq, state)
            if why:
                out = self.notice(None, why)
        return out

    def _see(self, seq: int, state: int) -> str | None:
        """One frame's state against the goal: why it ended the goal, None if it did not."""
        g = self.current
        if g is None or not _newer(seq, g["seq"]):
            return None
        if state in RUNNING:
            self._moved = True
            return None
        if state == FAULT or self._moved:
            self.current = None
            return "fault" if state == FAULT else "motion ended"
        return None

