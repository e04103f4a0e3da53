"""Host planning time: plan + fit + encode a Cartesian reach (exo.planning.plan_reach,
spline method, every segment encoded as a SEGMENT frame by exo.protocol) and
a joint move (plan_joints, its one segment encoded); IK throughput of the
vectorised Exo3.ik. Wall-clock time on this machine, run before anything else
is started so nothing competes for the CPU."""
from __future__ import annotations

import os
import platform
import time

import numpy as np

from common import Result, Spec, percentile

REACHES = 200          # timed reaches (the first that plan; refusals are not timed)
PASSES = 3             # each plan is timed this often and its fastest time kept (other load on the machine)
JOINT_MOVES = 200
IK_POINTS = 100_000
IK_REPEATS = 5

FIGURES = {
    "plan_reach_median": Spec("Plan + fit + encode a Cartesian reach (spline), median", "ms", ("<", 5.0),
                              fmt="{:.2f}"),
    "plan_reach_p95": Spec("Plan + fit + encode a Cartesian reach (spline), 95th percentile", "ms",
                           target_text="—", fmt="{:.2f}"),
    "plan_joints_median": Spec("Plan + encode a joint move, median", "ms", fmt="{:.3f}"),
    "plan_joints_p95": Spec("Plan + encode a joint move, 95th percentile", "ms", fmt="{:.3f}"),
    "ik_throughput": Spec("IK throughput (Exo3.ik, vectorised)", "points/s", fmt="{:,.0f}"),
    "python_speed_ref": Spec("Machine speed reference: Python sum(range(10**6)), fastest of 5", "ms",
                             fmt="{:.1f}"),
}


def _python_speed_ref() -> float:
    """A fixed pure-Python loop, ms: the host figures above scale with it, so
    runs on different machines can be compared (a ~20 ms machine is typical)."""
    best = []
    for _ in range(5):
        t0 = time.perf_counter()
        sum(range(10**6))
        best.append(time.perf_counter() - t0)
    return min(best) * 1e3


def random_reaches(n: int, seed: int):
    """Hand start and goal points of the seed-000 workspace: forward kinematics of
    joint angles drawn uniformly inside the limits (0.01 rad in from each)."""
    from exo.arm import DEFAULT_ARM3 as S
    from exo.kinematics import Exo3
    arm = Exo3()
    rng = np.random.default_rng(seed)
    lo, hi = S.q_min + 0.01, S.q_max - 0.01
    return [(arm.fk(lo + (hi - lo) * rng.random(3)), arm.fk(lo + (hi - lo) * rng.random(3))) for _ in range(n)]


def _encode(plan) -> list[bytes]:
    from exo import protocol as P
    return [P.encode("SEGMENT", seq=i, n_joints=3, duration=d, c=c) for i, (d, c) in enumerate(plan.segments)]


def _time_reaches(method: str, reaches) -> tuple[list[float], int, list[int]]:
    """Fastest of PASSES timings of each of the first REACHES reaches that plan."""
    from exo.kinematics import UnreachableError
    from exo.planning import PlanningError, plan_reach
    best: dict[int, float] = {}
    refused, segs = 0, {}
    for k in range(PASSES):
        for i, (a, b) in enumerate(reaches):
            if k and i not in best:
                continue
            t0 = time.perf_counter()
            try:
                plan = plan_reach(a, b, method=method)
            except (UnreachableError, PlanningError):
                refused += k == 0
                continue
            wires = _encode(plan)
            dt = time.perf_counter() - t0
            best[i] = min(best.get(i, dt), dt)
            segs[i] = len(wires)
            if k == 0 and len(best) == REACHES:
                break
    return list(best.values()), refused, list(segs.values())


def run_group(ctx: dict) -> dict[str, Result]:
    from exo.arm import DEFAULT_ARM3 as S
    from exo.kinematics import Exo3
    from exo.planning import plan_joints
    load = os.getloadavg()[0]
    machine = (f"{platform.machine()}, Python {platform.python_version()}, 1-min load average {load:.2f} at the "
               f"start on {os.cpu_count()} CPUs (other work on the machine slows these)")
    ctx["note"] = (f"Wall-clock time.perf_counter on this machine ({machine}), run first and alone; "
                   f"single-threaded Python and numpy, after a warm-up; each plan timed {PASSES} times and its "
                   f"fastest kept. Random reaches: forward kinematics of joint angles drawn inside the seed-000 "
                   f"limits, start and goal each.")
    reaches = random_reaches(REACHES * 2, seed=2024)
    _time_reaches("spline", reaches[:5])                 # warm-up (imports, caches)
    spline, refused, segs = _time_reaches("spline", reaches)
    paper, _, _ = _time_reaches("paper", reaches)
    ms = [t * 1e3 for t in spline]
    pms = [t * 1e3 for t in paper]
    how = (f"{len(ms)} random reaches ({refused} more refused as leaving the workspace or crossing a "
           f"singularity, not timed): plan_reach(method='spline') plus exo.protocol.encode of every SEGMENT "
           f"({np.median(segs):.0f} segments median, {max(segs)} max)")
    res = {
        "plan_reach_median": Result(float(np.median(ms)), how,
                                    baseline=f"paper method (one least-squares quintic): {np.median(pms):.2f} ms"),
        "plan_reach_p95": Result(percentile(ms, 95), how,
                                 baseline=f"paper method: {percentile(pms, 95):.2f} ms"),
    }

    rng = np.random.default_rng(7)
    jt = []
    for _ in range(JOINT_MOVES):
        q0, q1 = S.q_min + (S.q_max - S.q_min) * rng.random((2, 3))
        dts = []
        for _ in range(PASSES):
            t0 = time.perf_counter()
            _encode(plan_joints(q0, q1))
            dts.append(time.perf_counter() - t0)
        jt.append(min(dts) * 1e3)
    how = (f"{JOINT_MOVES} random joint moves inside the limits, plan_joints (minimum angle jerk, shortest "
           f"duration, whole-segment limit and speed check) plus encoding its SEGMENT")
    res["plan_joints_median"] = Result(float(np.median(jt)), how)
    res["plan_joints_p95"] = Result(percentile(jt, 95), how)

    arm = Exo3()
    q = S.q_min + (S.q_max - S.q_min) * rng.random((IK_POINTS, 3))
    p = arm.fk(q)
    best = []
    for _ in range(IK_REPEATS):
        t0 = time.perf_counter()
        arm.ik(p)
        best.append(time.perf_counter() - t0)
    res["ik_throughput"] = Result(
        IK_POINTS / min(best),
        f"Exo3.ik on {IK_POINTS:,} reachable points at once (forward kinematics of random joint angles), "
        f"fastest of {IK_REPEATS} runs")
    res["python_speed_ref"] = Result(
        _python_speed_ref(),
        "a fixed pure-Python loop on this machine: the host timings above scale with it, so a missed time "
        "can be told from a slow machine")
    return res
