"""The goal notice of `exo serve` (exo.serve_goal): every client is told where the
controlling client sends the arm, with the hand position from the host's kinematics
(checked against seed 000's forward kinematics in numpy), who sent it and its label,
and told again when the motion ends or is stopped. Unit tests of the rules on board
sequence numbers, then a session on the native simulator with two clients."""
from __future__ import annotations

import math
import os
import select
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import exo
from exo.gaze.intent import GazeEvent
from exo.gaze.run import GAZE_LABEL, GazeRun
from exo.kinematics import Exo3
from exo.motion import FAULT, IDLE, MOVING
from exo.serve_goal import Goals, segment_end

ROOT = Path(__file__).resolve().parent.parent
SPEED = 4.0
WAIT = 60.0            # s: generous, the machine is shared


def fk_ref(q) -> np.ndarray:
    """Seed 000 Table I forward kinematics (DH: a2 0.27, a3 0.18, d1 0.1, alpha1 +90 deg), in numpy."""
    q1, q2, q3 = q
    r = 0.27 * math.cos(q2) + 0.18 * math.cos(q2 + q3)
    h = 0.27 * math.sin(q2) + 0.18 * math.sin(q2 + q3)
    return np.array([r * math.cos(q1), r * math.sin(q1), 0.1 + h])


# ------------------------------------------------------------- the rules, no board

def test_a_move_sets_the_goal_with_the_hand_and_the_motion_ending_clears_it():
    g = Goals(Exo3(), 3)
    q = [0.1, 0.6, 0.9]
    n = g.accepted("MOVE", {"duration": 0.0, "q": q}, None, 2, "client 2 (exo move, pid 7)", seq=100, state=IDLE)
    assert n["op"] == "goal" and n["why"] == "sent"
    goal = n["goal"]
    assert goal["q"] == pytest.approx(q) and goal["hand"] == pytest.approx(fk_ref(q), abs=1e-6)
    assert (goal["label"], goal["client"], goal["request"], goal["seq"]) == ("joint target", 2, "MOVE", 100)
    for seq, state in [(99, MOVING), (99, IDLE), (101, IDLE)]:    # before the ACK, or not moved yet
        g.on_telemetry({"seq": seq, "state": state})
    assert g.check() is None and g.current is not None
    g.on_telemetry({"seq": 102, "state": MOVING})
    g.on_telemetry({"seq": 103, "state": MOVING})
    assert g.check() is None
    g.on_telemetry({"seq": 104, "state": IDLE})
    assert g.check() == {"op": "goal", "goal": None, "why": "motion ended"} and g.current is None


def test_frames_read_before_the_ack_was_handled_still_count():
    g = Goals(Exo3(), 3)
    for seq, state in [(51, MOVING), (52, IDLE)]:               # the whole motion, then its ACK handled
        g.on_telemetry({"seq": seq, "state": state})
    assert g.check() is None
    assert g.accepted("MOVE", {"q": [0, 0.5, 0.5]}, None, 1, "c1", seq=50, state=IDLE) is None
    assert g.current is None


def test_queued_segments_are_announced_at_start_with_the_client_s_label_and_target():
    g = Goals(Exo3(), 3)
    c = [[0.0, 0.1, 0, 0, 0, 0], [0.5, 0.2, 0, 0, 0, 0], [0.5, -0.1, 0, 0, 0, 0]]
    assert segment_end(c) == pytest.approx([0.1, 0.7, 0.4])
    assert g.accepted("SEGMENT", {"duration": 1.0, "c": c}, None, 1, "c1", seq=10, state=IDLE) is None
    n = g.accepted("START", {}, None, 1, "c1", seq=11, state=IDLE)
    assert n["goal"]["q"] == pytest.approx([0.1, 0.7, 0.4]) and n["goal"]["label"] == "plan"
    assert n["goal"]["seq"] == 11
    # a replan: REPLACE ends short of the final target the client attached; its further
    # segments carry the same attachment and tell nothing new
    meta = {"label": "gaze fixation", "hand": [0.3, 0.1, 0.25], "q": [0.2, 0.8, 0.6], "gaze": [0.31, 0.1, 0.26]}
    n = g.accepted("REPLACE", {"t_us": 0, "duration": 0.5, "c": c}, meta, 1, "c1", seq=20, state=MOVING)
    assert n["goal"]["q"] == pytest.approx(meta["q"]) and n["goal"]["hand"] == pytest.approx(meta["hand"])
    assert n["goal"]["label"] == "gaze fixation" and n["goal"]["gaze"] == pytest.approx(meta["gaze"])
    assert g.accepted("SEGMENT", {"duration": 0.5, "c": c}, meta, 1, "c1", seq=21, state=MOVING) is None
    assert g.cleared("client 2 sent STOP") == {"op": "goal", "goal": None, "why": "client 2 sent STOP"}
    assert g.cleared("again") is None


def test_a_client_s_malformed_attachment_is_ignored_and_a_fault_ends_the_goal():
    g = Goals(Exo3(), 3)
    bad = {"label": 7, "hand": [1, "x"], "q": [math.nan, 0, 0], "gaze": "here"}
    n = g.accepted("MOVE", {"q": [0.0, 0.5, 0.5]}, bad, 1, "c1", seq=5, state=IDLE)
    assert n["goal"]["q"] == pytest.approx([0, 0.5, 0.5]) and n["goal"]["label"] == "joint target"
    assert n["goal"]["hand"] == pytest.approx(fk_ref([0, 0.5, 0.5]), abs=1e-6) and "gaze" not in n["goal"]
    assert g.accepted("MOVE", {"q": [0.0, 0.5]}, None, 1, "c1", seq=6, state=IDLE) is None   # wrong length
    g.on_telemetry({"seq": 7, "state": FAULT})
    assert g.check()["why"] == "fault"
    assert Goals(None, 3).accepted("MOVE", {"q": [0, 0, 0]}, None, 1, "c1", 1, IDLE)["goal"]["hand"] is None


def test_the_gaze_loop_labels_its_targets_with_the_fixation():
    got = []

    class Streamer:
        _error = None

        def target(self, obj):
            got.append(obj)

    class Source:
        def read(self, timeout):
            return [type("S", (), {"t": 0.0, "p": np.zeros(3)})()]

    class Intent:
        current = None

        def feed(self, t, p):
            return [GazeEvent("target", t, "t", p=np.array([0.3, 0.0, 0.2]), gaze=np.array([0.5, 0.0, 0.2]),
                              projected=True)]

    GazeRun(None, Source(), Intent(), Streamer()).step()
    assert got == [{"p": [0.3, 0.0, 0.2], "label": GAZE_LABEL + " (projected into reach)", "gaze": [0.5, 0.0, 0.2]}]


# ------------------------------------------------- a session, two clients

@pytest.fixture
def served(tmp_path, monkeypatch):
    """`exo serve --sim` on the native simulator, in a private runtime directory."""
    monkeypatch.setenv("EXO_RUNTIME_DIR", str(tmp_path / "run"))
    monkeypatch.delenv("EXO_PORT", raising=False)
    monkeypatch.delenv("EXO_SESSION", raising=False)
    proc = subprocess.Popen([sys.executable, "-m", "exo.cli", "serve", "--sim", "--speed", str(SPEED)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ),
                            cwd=ROOT)
    ready, _, _ = select.select([proc.stdout], [], [], WAIT)
    if not (ready and proc.stdout.readline().strip()):
        proc.kill()
        raise AssertionError(f"exo serve printed no socket: {proc.communicate(timeout=10)[1]}")
    yield proc
    proc.send_signal(signal.SIGINT)
    try:
        proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


class Notices:
    """A client's goal notices, waited for."""

    def __init__(self, arm) -> None:
        self.items: list[dict] = []
        self.cond = threading.Condition()
        arm.link.on_goal(self._add)

    def _add(self, n: dict) -> None:
        with self.cond:
            self.items.append(n)
            self.cond.notify_all()

    def wait(self, pred, what: str) -> dict:
        with self.cond:
            if not self.cond.wait_for(lambda: any(pred(n) for n in self.items), WAIT):
                raise AssertionError(f"no goal notice {what}; got {self.items}")
            return next(n for n in self.items if pred(n))


@pytest.mark.sim
def test_a_second_client_is_told_the_first_one_s_goal_until_it_ends_or_is_stopped(served):
    with exo.connect(session=True) as watcher, exo.connect(session=True) as mover:
        seen = Notices(watcher)
        mover_no = mover.link.welcome["client"]
        target = mover.q_ref + np.radians([12.0, 8.0, -10.0])
        motion = mover.move(target, wait=False)
        n = seen.wait(lambda n: n["goal"] is not None, "for the move")
        assert n["why"] == "sent" and n["goal"]["request"] in ("MOVE", "START")
        assert n["goal"]["q"] == pytest.approx(motion.target_q, abs=1e-5)
        assert n["goal"]["hand"] == pytest.approx(fk_ref(motion.target_q), abs=1e-5)
        assert n["goal"]["client"] == mover_no and f"client {mover_no} " in n["goal"]["by"]
        mover.wait(motion)
        assert seen.wait(lambda n: n["goal"] is None, "clearing it")["why"] == "motion ended"
        assert watcher.link.goal is None

        # a labelled stream target, stopped by the other client midway
        seen.items.clear()
        p = fk_ref(mover.q_ref + np.radians([-15.0, 10.0, 10.0]))
        s = mover.streamer(min_interval=0.0, duration=20.0)
        s.target({"p": p.tolist(), "label": "gaze fixation", "gaze": [0.6, 0.0, 0.3]})
        n = seen.wait(lambda n: n["goal"] is not None, "for the stream target")
        assert n["goal"]["label"] == "gaze fixation" and n["goal"]["gaze"] == pytest.approx([0.6, 0.0, 0.3])
        assert n["goal"]["hand"] == pytest.approx(p, abs=1e-6)
        assert fk_ref(n["goal"]["q"]) == pytest.approx(p, abs=1e-4)     # the IK's joint target
        watcher.link.wait_telemetry(lambda t: t["state"] == MOVING, WAIT)
        watcher.stop()
        why = seen.wait(lambda n: n["goal"] is None, "after STOP")["why"]
        assert why.endswith("sent STOP") and f"client {watcher.link.welcome['client']} " in why
        s.__exit__(RuntimeError, None, None)

        # a client that connects meanwhile is told the goal in its welcome
        watcher.link.wait_telemetry(lambda t: t["state"] == IDLE, WAIT)
        slow = mover.move(mover.q_ref + np.radians([5.0, 5.0, 5.0]), 60.0, wait=False)
        n = seen.wait(lambda n: n["goal"] is not None and n["goal"]["label"] == "joint target", "for a slow move")
        with exo.connect(session=True) as late:
            assert late.link.welcome["goal"] == n["goal"] == late.link.goal
        assert slow.target_q is not None
        mover.stop()


@pytest.mark.sim
def test_a_spline_stream_through_a_session_tells_one_goal_per_target(served):
    """A replan goes as REPLACE + SEGMENTs, the first ending short of the target: the
    others are told the target once, with the hand the streamer was given."""
    with exo.connect(session=True) as watcher, exo.connect(session=True) as mover:
        seen = Notices(watcher)
        p = fk_ref(mover.q_ref + np.radians([12.0, -8.0, 10.0]))
        s = mover.streamer(min_interval=0.0, method="spline")
        tg = s.target({"p": p.tolist(), "label": "gaze fixation"})
        s.close(wait=True)
        assert tg.status == "sent", tg.reason
        ended = seen.wait(lambda n: n["goal"] is None, "clearing it")
        assert ended["why"] == "motion ended"
        goals = [n["goal"] for n in seen.items if n["goal"] is not None]
        assert len(goals) == 1, goals
        assert goals[0]["request"] == "REPLACE" and goals[0]["label"] == "gaze fixation"
        assert goals[0]["hand"] == pytest.approx(p, abs=1e-6)
        assert goals[0]["q"] == pytest.approx(tg.q, abs=1e-5)
