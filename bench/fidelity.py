"""Trajectory fidelity: random reaches inside the seed-000 workspace, planned
by the spline method and by the paper's single least-squares quintic, run
through the C core's planner compiled as for the board (float slow paths, the
tick's reference in fixed point) at the board's tick, as the board would
evaluate them. The executed hand path is
forward kinematics of that joint reference; its deviation from the straight
start-goal line and its end-point error are the figures."""
from __future__ import annotations

import numpy as np

from common import Result, Spec
from host_planning import random_reaches

N_REACHES = 300            # candidates; the ones the workspace refuses are left out for both methods
SEED = 11
IDLE = 0

FIGURES = {
    "fidelity_spline_line_worst": Spec("Spline reach: hand path off the straight line, worst", "mm",
                                       ("<=", 0.1), fmt="{:.4f}"),
    "fidelity_spline_line_median": Spec("Spline reach: hand path off the straight line, median of per-reach worst",
                                        "mm", fmt="{:.4f}"),
    "fidelity_spline_end_worst": Spec("Spline reach: end-point error, worst", "mm", ("<=", 0.01), fmt="{:.5f}"),
    "fidelity_spline_end_median": Spec("Spline reach: end-point error, median", "mm", fmt="{:.5f}"),
    "fidelity_paper_line_worst": Spec("Paper method: hand path off the straight line, worst", "mm", fmt="{:.2f}"),
    "fidelity_paper_line_median": Spec("Paper method: hand path off the straight line, median of per-reach worst",
                                       "mm", fmt="{:.2f}"),
    "fidelity_paper_end_worst": Spec("Paper method: end-point error, worst", "mm", fmt="{:.2f}"),
    "fidelity_paper_end_median": Spec("Paper method: end-point error, median", "mm", fmt="{:.2f}"),
    "fidelity_paper_refused": Spec("Paper method: reaches the board (or the host check) refuses", "reaches",
                                   fmt="{:.0f}"),
}


class BoardPlanner:
    """The core's planner (float slow paths, the tick's fixed point) driven the
    way the board drives it: segments appended while the queue has room, one
    planner_step per control tick."""

    def __init__(self) -> None:
        import cbuild
        self.m = cbuild.load_motion(real="float")
        self.ffi, self.lib = self.m.ffi, self.m.lib
        self.lib.joint_config_reset()
        self.lib.settings_reset()
        self.tick_us = int(round(1e6 / self.lib.settings.tick_hz))
        self.seg = self.ffi.new("segment_t *")
        self.bad = self.ffi.new("uint8_t *")
        self.v = self.ffi.new("int32_t[3]")

    def _append(self, dur: float, c: np.ndarray) -> int:
        self.seg.duration = dur
        for j in range(3):
            self.seg.c[j][0:6] = [float(x) for x in c[j]]
        return self.lib.planner_append(self.seg, self.bad)

    def execute(self, plan) -> tuple[np.ndarray | None, int]:
        """Joint reference at every tick (rad, in the tick's fixed point as the
        board has it) and the status of the first refused segment (0: all accepted)."""
        lib, ffi = self.lib, self.ffi
        lib.planner_init(ffi.new("real_t[]", [float(x) for x in plan.start]), self.tick_us)
        segs = plan.segments
        cap = lib.planner_capacity()
        k = 0
        while k < len(segs) and k < cap:
            st = self._append(*segs[k])
            if st:
                return None, st
            k += 1
        lib.planner_start()
        steps = int(plan.duration * 1e6 / self.tick_us) + 10
        buf = ffi.new("int32_t[]", 3 * steps)
        n = 0
        while n < steps:
            lib.planner_step(self.tick_us, buf + 3 * n, self.v)
            n += 1
            while k < len(segs) and lib.planner_depth() < cap:
                st = self._append(*segs[k])
                if st:
                    return None, st
                k += 1
            if lib.planner_mode() == IDLE:
                break
        q = np.frombuffer(ffi.buffer(buf, 4 * 3 * n), dtype=np.int32).reshape(n, 3)
        return q / float(1 << 24), 0      # fixed.h: rad * 2^24

    def evaluate(self, plan) -> np.ndarray:
        """A one-segment plan the planner refused, evaluated by the core's own
        quintic_eval (float) at every tick and at its end, as if it had run."""
        (dur, c), = plan.segments
        q, v, a = (self.ffi.new("real_t *") for _ in range(3))
        cs = [self.ffi.new("real_t[6]", [float(x) for x in c[j]]) for j in range(3)]
        t = np.append(np.arange(0.0, dur, self.tick_us * 1e-6), dur)
        out = np.empty((len(t), 3))
        for i, ti in enumerate(t):
            for j in range(3):
                self.lib.quintic_eval(cs[j], dur, min(ti / dur, 1.0), q, v, a)
                out[i, j] = q[0]
        return out


def _line_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    s = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * d), axis=1)


def run_group(ctx: dict) -> dict[str, Result]:
    from exo import protocol as P
    from exo.kinematics import Exo3, UnreachableError
    from exo.planning import PlanningError, plan_reach
    arm = Exo3()
    board = BoardPlanner()
    stats = {m: {"line": [], "end": [], "refused_board": {}, "refused_host": 0} for m in ("spline", "paper")}
    used = skipped = 0
    for a, b in random_reaches(N_REACHES, SEED):
        try:
            spline = plan_reach(a, b)
        except (UnreachableError, PlanningError):
            skipped += 1            # the line leaves the workspace or meets a singularity: no reach to compare
            continue
        used += 1
        plans = {"spline": spline}
        try:
            plans["paper"] = plan_reach(a, b, method="paper")
        except PlanningError:
            stats["paper"]["refused_host"] += 1
        for method, plan in plans.items():
            q, st = board.execute(plan)
            s = stats[method]
            if st:
                name = P.status_name(st)
                s["refused_board"][name] = s["refused_board"].get(name, 0) + 1
                if method == "spline":
                    continue
                q = board.evaluate(plan)      # the paper's one quintic, as the board would evaluate it
            p = arm.fk(q)
            s["line"].append(float(_line_distance(p, a, b).max()) * 1e3)
            s["end"].append(float(np.linalg.norm(p[-1] - b)) * 1e3)

    tick_hz = 1e6 / board.tick_us
    ctx["note"] = (f"{used} random reaches in the seed-000 workspace (start and goal: forward kinematics of joint "
                   f"angles drawn inside the limits; {skipped} of {N_REACHES} drawn left out for both methods "
                   f"because their straight line leaves the workspace or crosses a singularity). Each plan runs "
                   f"through the C core's planner compiled in float (tests/cbuild.py load_motion; the tick's "
                   f"reference is fixed point, rad * 2^24), as the board "
                   f"drives it: planner_append while the queue has room, planner_start, planner_step at the "
                   f"{tick_hz:.0f} Hz tick. The executed hand path is forward kinematics of every tick's "
                   f"reference; line deviation is its distance from the start-goal segment, end-point error "
                   f"|fk(q at the end) - goal|. 'Median' is the median over reaches of each reach's value.")
    res = {}
    for method in ("spline", "paper"):
        s = stats[method]
        n_ok = len(s["line"])
        refused = sum(s["refused_board"].values())
        how = f"{n_ok} {method} plans"
        if method == "paper" and refused:
            how += (f"; the board refuses {refused} of them (a least-squares quintic does not start at rest, "
                    f"so it is DISCONTINUOUS with the standing arm): those are evaluated by the core's "
                    f"quintic_eval in float at the same ticks, as if accepted")
        elif refused:
            how += f"; {refused} more refused by the board, left out"
        if s["refused_host"]:
            how += f"; {s['refused_host']} refused by the host's limit/speed check, left out"
        base = stats["paper"]
        if method == "spline" and base["line"]:
            bl = {"line_worst": f"paper method: {max(base['line']):.2f} mm",
                  "line_median": f"paper method: {np.median(base['line']):.2f} mm",
                  "end_worst": f"paper method: {max(base['end']):.2f} mm",
                  "end_median": f"paper method: {np.median(base['end']):.2f} mm"}
        else:
            bl = {}
        if not n_ok:
            continue
        res[f"fidelity_{method}_line_worst"] = Result(max(s["line"]), how, bl.get("line_worst"))
        res[f"fidelity_{method}_line_median"] = Result(float(np.median(s["line"])), how, bl.get("line_median"))
        res[f"fidelity_{method}_end_worst"] = Result(max(s["end"]), how, bl.get("end_worst"))
        res[f"fidelity_{method}_end_median"] = Result(float(np.median(s["end"])), how, bl.get("end_median"))
    p = stats["paper"]
    refused = sum(p["refused_board"].values())
    why = ", ".join(f"{v} {k}" for k, v in sorted(p["refused_board"].items())) or "none"
    res["fidelity_paper_refused"] = Result(
        refused + p["refused_host"],
        f"of {used} reaches: {refused} refused by the board's segment check (planner_append: {why}), "
        f"{p['refused_host']} by the host's whole-segment check before sending (plan_reach raises); the "
        f"spline plans: {sum(stats['spline']['refused_board'].values())} refused",
        detail={"board": p["refused_board"], "host": p["refused_host"], "reaches": used})
    return res
