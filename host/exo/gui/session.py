"""The GUI's side of one arm session: everything the page shows and asks for,
through the public `exo.api` (an `Arm` from `exo.connect`), with no web code.

Telemetry arrives in the link's reader thread (200 Hz on the board, more on a
sped-up simulator); `take_frames` hands the web server the newest frame and a
decimated batch for the plots. Logs are never decimated: they are the API's
own `arm.log` files, written from every frame.

Through an `exo serve` session the page also shows the goal another client (a gaze
stream, a script, the CLI) sends the arm to: the session's goal notice
(exo.serve_goal), drawn where its hand position is."""
from __future__ import annotations

import collections
import itertools
import math
import re
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import protocol as P
from ..api import ExoError, FaultError, MotionIncomplete, Refused, Unreachable
from ..units import display_unit, shown_range

PLOT_POINTS_PER_PUSH = 4       # samples per joint sent to the plots with each update
PATH_POINTS = 60               # hand positions drawn along a planned motion
WORKSPACE_STEP_DEG = 8.0       # joint grid of the workspace cloud
STALE_PLAN_RAD = 1e-3          # a plan starting this far from the reference is stale
SAFE_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,80}$")
# the 5-DOF arm is drawn with these segment lengths (m) when the board reports
# 5 joints and the API has no kinematics for it: a picture, never used to plan
DRAW_ARM5 = (0.30, 0.25)


def drawing_kinematics(arm: Any):
    """Kinematics used to draw the arm: the API's own, or for a 5-joint board without
    them seed 001's arm model with typical segment lengths; None: nothing to draw."""
    if arm.kin is not None:
        return arm.kin
    if arm.n == 5:
        from ..kinematics import HumanArm5
        return HumanArm5(*DRAW_ARM5)
    return None


def chain_points(kin: Any, q: np.ndarray) -> list[list[float]] | None:
    """The points the arm's links join, base first, hand last (m)."""
    if kin is None or not np.all(np.isfinite(q)):
        return None
    pts = [np.zeros(3)]
    d1 = getattr(kin, "d1", 0.0)
    if d1:
        pts.append(np.array([0.0, 0.0, d1]))          # the shoulder post of the 3-DOF exoskeleton
    pts.append(kin.elbow(q))
    pts.append(kin.fk(q))
    return [[round(float(v), 5) for v in p] for p in pts]


def _r(a: Any, nd: int = 5) -> list[float]:
    return [round(float(v), nd) for v in a]


class PendingPlan:
    """A plan shown to the page, waiting for Go."""

    def __init__(self, pid: int, kind: str, plan: Any, target_q: np.ndarray, target_p: np.ndarray | None,
                 duration: float | None) -> None:
        self.id, self.kind, self.plan = pid, kind, plan
        self.target_q, self.target_p, self.duration = target_q, target_p, duration


class GuiSession:
    """One arm as the GUI sees it. Thread-safe: the web server calls it from its
    event loop (quick calls) and from worker threads (calls that talk to the board)."""

    def __init__(self, arm: Any, log_dir: str | Path, on_change: Callable[[], None] | None = None,
                 on_message: Callable[[dict], None] | None = None, compare_sim: bool = False) -> None:
        self.arm = arm
        self.compare_sim = compare_sim      # replay each motion on the native simulator and overlay it
        self.kin = drawing_kinematics(arm)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.on_change = on_change          # called from the reader thread when state or faults change
        self.on_message = on_message        # called with messages for every page (events, motion ends)
        self._lock = threading.Lock()
        self._frames: collections.deque = collections.deque(maxlen=20000)
        self._latest: dict | None = None
        self._prev_key: tuple | None = None
        self._t_board = 0.0
        self._prev_us: int | None = None
        self._frames_seen = 0
        self._plans: dict[int, PendingPlan] = {}
        self._plan_ids = itertools.count(1)
        self._motion_ids = itertools.count(1)
        self.sent: list[dict] = []          # every command this GUI sent to the board, in order
        self.motion: dict | None = None     # the motion in progress (started here)
        self.last_result: dict | None = None
        self.recording: Any = None
        self.recording_path: Path | None = None
        self.fault_shown: list[dict] = []   # pages' reports of when they showed a fault
        # board s from a frame's time stamp to the server hearing a page drew it (benchmarks)
        self.draw_latency: collections.deque = collections.deque(maxlen=10000)
        self._unsub = [arm.on_telemetry(self._on_telemetry), arm.on_event(self._on_event)]
        self._goal: dict | None = None      # another client's goal, as the page draws it
        on_goal = getattr(getattr(arm, "link", None), "on_goal", None)   # only through a session
        if on_goal is not None:
            self._on_goal({"goal": arm.link.goal, "why": "current"})
            self._unsub.append(on_goal(self._on_goal))

    def close(self) -> None:
        for u in self._unsub:
            try:
                u()
            except ValueError:
                pass
        self.stop_recording()

    # ------------------------------------------------------------- telemetry
    def _on_telemetry(self, tel: dict) -> None:
        """Reader thread, every frame: keep it short."""
        with self._lock:
            if self._prev_us is None:
                self._t_board = tel["t_us"] * 1e-6
            else:
                self._t_board += ((tel["t_us"] - self._prev_us) & 0xFFFFFFFF) * 1e-6
            self._prev_us = tel["t_us"]
            tel = dict(tel, t=self._t_board)
            self._frames.append(tel)
            self._latest = tel
            self._frames_seen += 1
            key = (tel["state"], tel["faults"])
            changed = key != self._prev_key
            self._prev_key = key
        if changed and self.on_change is not None:
            self.on_change()

    def _on_event(self, ev: dict) -> None:
        if self.on_message is not None:
            self.on_message({"type": "event", "text": ev.get("text") or P.describe_event(ev),
                             "kind": P.event_name(ev["kind"])})
        if self.on_change is not None:
            self.on_change()

    def _on_goal(self, notice: dict) -> None:
        """Reader thread: the session's goal changed (None: cleared). This GUI's own goals
        are not drawn again: the page shows its own target already."""
        g = notice.get("goal")
        own = getattr(self.arm.link, "welcome", {}).get("client")
        view = None if g is None or g.get("client") == own else self.goal_view(g)
        with self._lock:
            changed = (view is None) != (self._goal is None) or (view is not None and view != self._goal)
            self._goal = view
        if not changed:
            return
        if self.on_message is not None:
            text = (f"goal: {view['label']} at {' '.join(f'{v:.3f}' for v in view['hand'])} m from {view['by']}"
                    if view is not None and view["hand"] is not None
                    else f"goal: {view['label']} from {view['by']}" if view is not None
                    else f"goal cleared: {notice.get('why', '')}")
            self.on_message({"type": "event", "text": text, "kind": "GOAL"})
        if self.on_change is not None:
            self.on_change()

    def goal_view(self, g: dict) -> dict:
        """What the page draws of a goal notice: the hand (the session's, else this drawing's
        kinematics), the joint target in degrees, the label, who sent it, the gaze point."""
        q = np.asarray(g.get("q") or [], float)
        hand = g.get("hand")
        if hand is None and self.kin is not None and q.shape == (self.arm.n,):
            hand = self.kin.fk(q)
        return {"hand": None if hand is None else _r(hand), "q_deg": _r(np.degrees(q), 3),
                "label": str(g.get("label", "")), "by": str(g.get("by", "")), "client": g.get("client"),
                "gaze": _r(g["gaze"]) if g.get("gaze") is not None else None}

    def goal(self) -> dict | None:
        """Another client's current goal (goal_view), None when there is none."""
        with self._lock:
            return self._goal

    @property
    def board_time(self) -> float:
        """Board seconds of the newest frame (unwrapped)."""
        with self._lock:
            return self._t_board

    def latest(self) -> dict | None:
        with self._lock:
            return self._latest

    def take_frames(self) -> dict | None:
        """The page's update: the newest frame in full (drawn arm, state in words, link
        health) and at most PLOT_POINTS_PER_PUSH plot samples of the frames since the
        last call (evenly spaced: decimated for display only)."""
        with self._lock:
            frames = list(self._frames)
            self._frames.clear()
            tel = self._latest
            seen = self._frames_seen
        if tel is None:
            return None
        if len(frames) > PLOT_POINTS_PER_PUSH:
            idx = np.linspace(0, len(frames) - 1, PLOT_POINTS_PER_PUSH).round().astype(int)
            frames = [frames[i] for i in idx]
        q = np.array(tel["q_meas"], float)
        qr = np.array(tel["q_ref"], float)
        state = P.state_name(tel["state"])
        msg: dict[str, Any] = {
            "type": "tel", "t": round(tel["t"], 4), "seq": tel["seq"], "state": state,
            "state_doc": P.ARM_STATES[tel["state"]]["doc"] if tel["state"] in P.ARM_STATES else "",
            "faults": P.fault_names(tel["faults"]), "estop": bool(tel["faults"] & 1),
            "q": _r(np.degrees(q), 3), "q_ref": _r(np.degrees(qr), 3), "force": _r(tel["force"], 2),
            "u": _r(tel["u"], 1), "queue": tel["queue_depth"], "overruns": tel["overruns"],
            "arm": chain_points(self.kin, q), "arm_ref": chain_points(self.kin, qr),
            "lost": self._link("lost_frames", None), "age": round(time.monotonic() - tel["host_time"], 3),
            "frames": seen, "rate": round(self._rate(), 2),
            "samples": [[round(f["t"], 4)] + _r(np.degrees(f["q_meas"]), 3) + _r(np.degrees(f["q_ref"]), 3)
                        + _r(f["force"], 2) for f in frames],
        }
        if self.kin is not None and msg["arm"] is not None:
            msg["hand"], msg["hand_ref"] = msg["arm"][-1], msg["arm_ref"][-1] if msg["arm_ref"] else None
        if state == "FAULT":
            msg["fault_text"] = self._fault_words(tel)
        if self.motion is not None:
            msg["motion"] = {k: self.motion[k] for k in ("id", "kind", "plan_id")}
        msg["recording"] = self.recording_path.name if self.recording_path else None
        msg["goal"] = self.goal()
        return msg

    # Link figures and fault words: the Arm's own where it has them (a session shared
    # through another process may not), plain values otherwise.
    def _link(self, name: str, default: Any) -> Any:
        return getattr(getattr(self.arm, "link", None), name, default)

    def _rate(self) -> float:
        return float(getattr(getattr(self.arm, "clock", None), "rate", 1.0))

    def _fault_words(self, tel: dict) -> str:
        describe = getattr(self.arm, "describe_fault", None)
        if describe is not None:
            return str(describe(tel=tel))
        from ..api import latched_words
        return latched_words(tel["faults"])

    # ---------------------------------------------------------- configuration
    def config(self) -> dict:
        """What the page needs once: joints, limits, workspace, parameter table."""
        spec = self.arm.spec
        cfg: dict[str, Any] = {
            "n": self.arm.n, "names": list(spec.names), "firmware": self.arm.info.get("firmware"),
            "q_min": _r(np.degrees(spec.q_min), 3), "q_max": _r(np.degrees(spec.q_max), 3),
            "v_max": _r(np.degrees(spec.v_max), 3), "port": str(self._link("port", "")),
            "reach": self.arm.kin is not None,
            "drawn": None if self.kin is None else type(self.kin).__name__,
            "workspace": self.workspace(),
        }
        return cfg

    def workspace(self) -> list[list[float]]:
        if self.arm.kin is None or not hasattr(self.arm.kin, "workspace"):
            return []
        _, pts = self.arm.kin.workspace(WORKSPACE_STEP_DEG)
        return np.round(pts, 4).tolist()

    # ---------------------------------------------------------------- planning
    def plan(self, target: dict, duration: float | None = None, method: str = "spline") -> dict:
        """Plan a motion to {"p": [x, y, z] m} or {"q_deg": [...]} from the current reference,
        without sending anything. Returns what the page draws, or ok False with the reason."""
        try:
            if duration is not None:
                duration = float(duration)
                if not (math.isfinite(duration) and duration > 0):
                    raise Unreachable(f"duration must be a positive number of seconds, not {duration}")
            start = self.arm.q_ref
            if "p" in target:
                p = np.asarray(target["p"], float)
                if p.shape != (3,) or not np.all(np.isfinite(p)):
                    raise Unreachable(f"a hand target needs 3 finite numbers (m), got {target['p']!r}")
                if method not in ("spline", "paper"):
                    raise Unreachable(f"method must be 'spline' or 'paper', not {method!r}")
                plan = self.arm.plan_reach(p, duration, method, start=start)
                kind, target_p = "reach", p
            elif "q_deg" in target:
                q = np.radians(np.asarray(target["q_deg"], float))
                plan = self.arm.plan_move(q, duration, start=start)
                kind, target_p = "move", None
            else:
                raise Unreachable("a target needs 'p' (hand, m) or 'q_deg' (joint angles, deg)")
        except (ExoError, ValueError, TypeError) as e:
            return {"ok": False, "error": str(e)}
        pid = next(self._plan_ids)
        with self._lock:
            self._plans = {pid: PendingPlan(pid, kind, plan, plan.end, target_p, duration)}
        t = np.linspace(0.0, plan.duration, PATH_POINTS)
        qs, _, _ = plan.sample(t)
        out = {"ok": True, "plan_id": pid, "kind": kind, "duration": round(plan.duration, 4),
               "segments": len(plan.segments),
               "peak_deg_s": _r(np.degrees(plan.peak_speed()), 3), "v_max_deg_s": _r(np.degrees(self.arm.spec.v_max), 3),
               "end_q_deg": _r(np.degrees(plan.end), 3)}
        if self.kin is not None:
            out["path"] = np.round(self.kin.fk(qs), 5).tolist()
            out["end_p"] = _r(self.kin.fk(plan.end), 5)
        return out

    def go(self, plan_id: int) -> dict:
        """Send a plan shown before; the motion is followed in a thread to its end."""
        with self._lock:
            pp = self._plans.pop(plan_id, None)
        if pp is None:
            return {"ok": False, "error": "that plan is no longer current (a newer one was made, or it was sent): "
                                          "plan again"}
        t = self.latest()
        if t is None:
            return {"ok": False, "error": "no telemetry from the board yet"}
        if np.max(np.abs(np.array(t["q_ref"]) - pp.plan.start)) > STALE_PLAN_RAD:
            return {"ok": False, "error": "the arm moved since this plan was made: plan again"}
        if pp.kind == "reach" and (t["state"] != 1 or t["queue_depth"]):
            return {"ok": False, "error": f"a reach starts from rest; the arm is {P.state_name(t['state'])}"}
        log_path = self._new_path("motion", ".csv")
        lg = self.arm.log(log_path, source="exo gui", motion=pp.kind)
        try:
            if pp.kind == "reach":
                motion = self.arm.run_plan(pp.plan, kind="reach", target_p=pp.target_p, wait=False)
            else:
                motion = self.arm.move(pp.target_q, pp.duration, wait=False)
        except (ExoError, ValueError) as e:
            lg.close()
            self._remove_log(log_path)
            return {"ok": False, "error": str(e)}
        mid = next(self._motion_ids)
        self.sent.append({"cmd": pp.kind, "plan_id": pp.id, "target_q": pp.target_q.tolist()})
        self.motion = {"id": mid, "kind": pp.kind, "plan_id": pp.id, "log": log_path.name}
        threading.Thread(target=self._follow, args=(motion, mid, lg, log_path, pp), name="exo-gui-motion",
                         daemon=True).start()
        return {"ok": True, "motion_id": mid}

    def _follow(self, motion: Any, mid: int, lg: Any, log_path: Path, pp: PendingPlan) -> None:
        """Worker thread: wait for the motion's end, report it, plot it."""
        res: dict[str, Any] = {"type": "motion", "id": mid, "kind": motion.kind, "log": log_path.name}
        try:
            r = self.arm.wait(motion)
            if not r.completed:
                raise MotionIncomplete(f"the {motion.kind} stopped before its target (stopped after {r.duration:.2f} s)")
            res.update(ok=True, text=f"{motion.kind} arrived in {r.duration:.2f} s"
                       + (f", hand {r.hand_error * 1000:.2f} mm from the target" if r.hand_error is not None else ""),
                       duration=r.duration, hand_error=r.hand_error)
        except FaultError as e:
            res.update(ok=False, text=f"{motion.kind} ended in FAULT: {e}")
        except MotionIncomplete as e:
            res.update(ok=False, text=str(e))
        except ExoError as e:
            res.update(ok=False, text=f"{motion.kind}: {e}")
        finally:
            if self.motion is not None and self.motion["id"] == mid:
                self.motion = None
        self.last_result = res
        if self.on_message is not None:
            self.on_message(res)
        time.sleep(0.1 / max(1.0, self._rate()))   # a little of the rest after it
        lg.close()
        out: dict[str, Any] = {"type": "motion_plot", "id": mid, "kind": motion.kind, "text": res["text"]}
        try:
            from ..plots import plot_log
            png = plot_log(log_path, title=f"{motion.kind} {mid}: planned against measured")
            out["plot"] = png.name
        except Exception as e:        # matplotlib missing, or a log too short to plot
            out["error"] = f"no plot: {e}"
        res["plot"] = out.get("plot")
        if self.on_message is not None:
            self.on_message(out)
        if self.compare_sim and res.get("ok"):
            self._compare(mid, pp, log_path)

    def _compare(self, mid: int, pp: PendingPlan, log_path: Path) -> None:
        """The motion again on the native simulator, both measurements over the plan."""
        from .compare import plot_overlay, replay_on_simulator
        out: dict[str, Any] = {"type": "motion_compare", "id": mid, "kind": pp.kind}
        try:
            sim_log = replay_on_simulator(pp.kind, pp.plan, pp.target_q, pp.target_p, pp.duration,
                                          log_path.with_name(log_path.stem + "-sim.csv"))
            png = plot_overlay(log_path, sim_log, log_path.with_name(log_path.stem + "-vs-sim.png"),
                               title=f"{pp.kind} {mid}: board against the native simulator")
            out["plot"] = png.name
        except Exception as e:        # no compiler for the simulator, matplotlib missing
            out["error"] = f"no simulator comparison: {e}"
        if self.on_message is not None:
            self.on_message(out)

    def _new_path(self, prefix: str, suffix: str) -> Path:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        for i in itertools.count(1):
            p = self.log_dir / f"{prefix}-{stamp}-{i}{suffix}"
            if not p.exists():
                return p
        raise AssertionError

    def _remove_log(self, path: Path) -> None:
        from ..log import sidecar_path
        for p in (path, sidecar_path(path)):
            p.unlink(missing_ok=True)

    # ---------------------------------------------------------------- controls
    def stop(self) -> None:
        self.sent.append({"cmd": "stop"})
        self.arm.stop(wait=False)

    def hold(self) -> None:
        self.sent.append({"cmd": "hold"})
        self.arm.hold()

    def resume(self) -> None:
        self.sent.append({"cmd": "resume"})
        self.arm.resume()

    def clear(self) -> None:
        self.sent.append({"cmd": "clear"})
        self.arm.clear()

    def moving(self) -> bool:
        t = self.latest()
        return t is not None and P.state_name(t["state"]) in ("MOVING", "STOPPING", "HOLDING")

    # -------------------------------------------------------------- parameters
    def params(self) -> list[dict]:
        """The board's parameters (values read from it) with their units and ranges, angles
        in degrees as everywhere in the GUI and the CLI (exo.units)."""
        rows = []
        for r in self.arm.params():
            spec = P.PARAMS[r["name"]]
            unit, k = display_unit(spec["unit"])
            rows.append(dict(r, value=float(r["value"]) * k, unit=unit, min=spec["min"] * k, max=spec["max"] * k,
                             live=spec["live"], per_joint=spec["per_joint"],
                             joint_name=None if r["joint"] is None else self.arm.spec.names[r["joint"]]))
        return rows

    def set_param(self, name: str, value: Any, joint: int | None = None) -> dict:
        """Set one parameter, given in the unit params() shows (angles in degrees): refused
        here with its range when out of it, else by the board with its reason; the value
        read back from the board on success, in the same unit."""
        spec = P.PARAMS.get(name)
        if spec is None:
            return {"ok": False, "error": f"no parameter {name!r}"}
        try:
            shown = float(value)
        except (TypeError, ValueError):
            return {"ok": False, "error": f"{name}: {value!r} is not a number"}
        if spec["per_joint"] and (joint is None or not 0 <= int(joint) < self.arm.n):
            return {"ok": False, "error": f"{name} is per joint: give a joint 1 to {self.arm.n}"}
        if not spec["per_joint"]:
            joint = None
        unit, k = display_unit(spec["unit"])
        v = shown / k
        if not (math.isfinite(v) and spec["min"] <= v <= spec["max"]):
            return {"ok": False, "error": f"{name} = {value} {unit} refused: {shown_range(spec)} ({spec['doc']})"}
        try:
            self.arm.set_param(name, v, None if joint is None else int(joint))
            self.sent.append({"cmd": "set_param", "name": name, "joint": joint, "value": v})
            back = self.arm.param(name, None if joint is None else int(joint))
        except Refused as e:
            if e.nak is None or e.nak.status != P.ST["PARAM_RANGE"]:
                return {"ok": False, "error": str(e)}
            # the board's rule (a range, or another parameter it must agree with) in the unit shown
            return {"ok": False, "error": f"{e.nak}: {name} = {shown:g} {unit}; {shown_range(spec)} "
                                          f"({spec['doc']}): {spec.get('safe', '')}"}
        except ExoError as e:
            return {"ok": False, "error": str(e)}
        return {"ok": True, "name": name, "joint": joint, "value": float(back) * k, "unit": unit}

    def save_params(self) -> None:
        self.sent.append({"cmd": "save_params"})
        self.arm.save_params()

    def default_params(self) -> None:
        self.sent.append({"cmd": "default_params"})
        self.arm.default_params()

    # --------------------------------------------------------------- recording
    def start_recording(self, name: str | None = None) -> dict:
        if self.recording is not None:
            return {"ok": False, "error": f"already recording to {self.recording_path.name}"}
        if name:
            name = name if name.endswith(".csv") else name + ".csv"
            if not SAFE_NAME.match(name):
                return {"ok": False, "error": "a log name may hold letters, digits, '_', '-' and '.' only"}
            path = self.log_dir / name
            if path.exists():
                return {"ok": False, "error": f"{name} exists already: choose another name"}
        else:
            path = self._new_path("recording", ".csv")
        self.recording = self.arm.log(path, source="exo gui", recording=True)
        self.recording_path = path
        return {"ok": True, "log": path.name}

    def stop_recording(self) -> dict:
        if self.recording is None:
            return {"ok": False, "error": "not recording"}
        self.recording.close()
        name = self.recording_path.name
        self.recording, self.recording_path = None, None
        return {"ok": True, "log": name}

    def logs(self) -> list[dict]:
        """This session's files: logs (CSV), sidecars (JSON), plots (PNG), newest first."""
        out = []
        for p in sorted(self.log_dir.iterdir(), key=lambda p: p.stat().st_mtime, reverse=True):
            if p.suffix in (".csv", ".json", ".png") and SAFE_NAME.match(p.name):
                out.append({"name": p.name, "bytes": p.stat().st_size})
        return out

    def file(self, name: str) -> Path | None:
        """A file of this session's log directory by name (None if not one)."""
        if not SAFE_NAME.match(name):
            return None
        p = self.log_dir / name
        return p if p.is_file() else None
