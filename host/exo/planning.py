"""Minimum-jerk plans that the board will accept.

- `plan_joints`: minimum angle jerk, joint space, rest to rest (seed 000, Eq. 5).
- `plan_reach`: minimum hand jerk (seed 000, Eqs. 1-4): a straight hand line
  with the minimum-jerk profile, executed in joint space through the exact
  spline fit (or, method="paper", seed 000's single least-squares quintic).
- `plan_wrist`: seed 001's 5-DOF arm, minimum-jerk wrist line (Eq. 9) at a
  constant swivel angle and wrist rotation.

Every plan is checked over whole segments with the firmware's own bound
(`fitting.poly_bounds`, as in segment_check.c): positions inside the limits,
speeds under SPEED_MARGIN * v_max. Without a duration the shortest one that
passes is chosen; all joints share it (they start and end together). Anything
else raises before a byte is sent: UnreachableError (out of the workspace) or
PlanningError (too fast, too close to a limit or singularity)."""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from .arm import DEFAULT_ARM3, ArmSpec
from .fitting import FitError, Plan, first_knots, fit_paper, fit_spline, position_speed_bounds
from .kinematics import (DEFAULT_SWIVEL, LIMIT_TOL, Exo3, HumanArm5, UnreachableError, _limit_messages,
                         _wrap_into)

# Plans aim under the speed limit by this factor: the board's check is a
# conservative bound evaluated in float, so a plan at exactly v_max could be refused.
SPEED_MARGIN = 0.97
# Plans stay this far inside the joint limits (rad, 0.001 deg): the board
# evaluates in float, and a segment ending exactly on a limit can round past it
# (measured: 4 % of such moves refused; none at 5e-6). Start and goal values
# within the margin of a limit are moved onto it (the hand moves < 10 um).
LIMIT_MARGIN = 2e-5
# Shortest segment sent (s): one tick even at the paper's 20 Hz (the board
# refuses segments shorter than its tick); longest the board accepts (planner.h).
MIN_SEGMENT_DURATION = 0.05
MAX_SEGMENT_DURATION = 600.0
# Hand line sampled this densely to refuse paths that leave the workspace.
PATH_SAMPLES = 257
# A joint turning more than this between two such samples means the line
# crosses a singularity (hand through the shoulder-rotation axis).
JUMP_RAD = 0.35
PAPER_SAMPLES = 101          # IK samples the paper-method fit uses
# duration_floor's relative shave: a recomputed path value may differ in its last bits.
FLOOR_SLACK = 1e-9
DEFAULT_TOLERANCE = 1e-4     # m, spline fit: hand path within 0.1 mm of the plan
METHODS = ("spline", "paper")


class PlanningError(ValueError):
    """A plan was refused; the message says why and what to change."""


def min_jerk(u: np.ndarray):
    """Normalised minimum-jerk profile s(u) = 10u^3 - 15u^4 + 6u^5 and its first two derivatives."""
    u = np.asarray(u, float)
    u2 = u * u
    s = min_jerk_s(u)
    ds = 30 * u2 * (1 - u) ** 2
    dds = 60 * u * (1 - u) * (1 - 2 * u)
    return s, ds, dds


def min_jerk_s(u: np.ndarray) -> np.ndarray:
    """s(u) of min_jerk alone (the fit's error check needs no derivatives)."""
    u = np.asarray(u, float)
    u2 = u * u
    return u2 * u * (10 - 15 * u + 6 * u2)


def _vec(x, n: int, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise PlanningError(f"{what} must be {n} finite numbers, got {x!r}")
    return a


def _deg(x: float) -> str:
    return f"{math.degrees(x):.3f} deg"


def _clamp_inside(spec: ArmSpec, q: np.ndarray, what: str) -> tuple[np.ndarray, bool]:
    """Joint values (N, n) moved LIMIT_MARGIN inside the limits; values
    past a limit (beyond rounding) are refused. Returns (q, changed)."""
    bad = (q < spec.q_min - LIMIT_TOL) | (q > spec.q_max + LIMIT_TOL)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        js = spec.joints[j]
        side, lim = ("below its minimum", js.q_min) if q[i, j] < js.q_min else ("above its maximum", js.q_max)
        raise PlanningError(f"{what} puts {js.name} at {_deg(q[i, j])}, {side} {_deg(lim)}")
    out = np.clip(q, spec.q_min + LIMIT_MARGIN, spec.q_max - LIMIT_MARGIN)
    return out, bool(np.any(out != q))


def _finish(spec: ArmSpec, coeffs: np.ndarray, u_knots: np.ndarray, duration: Optional[float],
            info: dict) -> Plan:
    """Check a normalised-time fit against the limits and speeds with the
    board's bound, choose or check the duration, return the Plan."""
    du = np.diff(u_knots)
    (lo_b, hi_b), (vlo, vhi) = position_speed_bounds(coeffs)
    lo, hi = spec.q_min + LIMIT_MARGIN / 2, spec.q_max - LIMIT_MARGIN / 2
    for b, over, side in ((lo_b, lo_b < lo, "minimum"), (hi_b, hi_b > hi, "maximum")):
        if over.any():
            k, j = np.argwhere(over)[0]
            js = spec.joints[j]
            lim = js.q_min if side == "minimum" else js.q_max
            raise PlanningError(
                f"the plan's segment {k + 1} can take {js.name} to {_deg(b[k, j])} (whole-segment bound, as the "
                f"board checks it), past its {side} {_deg(lim)}; move the goal or start further inside the limits")
    vb = np.maximum(-vlo, vhi)                                    # |dq/dtau| bound per segment, joint
    need = vb / (du[:, None] * SPEED_MARGIN * spec.v_max)         # total duration each needs, s
    t_min = float(need.max())
    t_short = MIN_SEGMENT_DURATION / float(du.min())  # so that no segment is shorter than a tick
    info = dict(info, min_duration=max(t_min, t_short), speed_margin=SPEED_MARGIN)
    if duration is None:
        if not t_min > 0:
            raise PlanningError("start and goal are the same: nothing to move (give a duration to hold still)")
        T = max(t_min, t_short)
    else:
        T = float(duration)
        if not (math.isfinite(T) and T > 0):
            raise PlanningError(f"duration must be a positive number of seconds, got {duration!r}")
        if T < t_min:
            k, j = np.unravel_index(int(np.argmax(need)), need.shape)
            js = spec.joints[j]
            v = vb[k, j] / (du[k] * T)
            raise PlanningError(
                f"duration {T:.3f} s is too short: {js.name} would reach {math.degrees(v):.3f} deg/s, over "
                f"{SPEED_MARGIN:.0%} of its maximum {math.degrees(js.v_max):.3f} deg/s; the shortest allowed "
                f"is {t_min:.3f} s (leave the duration out to get it)")
        if T < t_short:
            raise PlanningError(f"duration {T:.3f} s is too short: a segment would last less than "
                                f"{MIN_SEGMENT_DURATION * 1e3:.0f} ms; the shortest allowed is {t_short:.3f} s")
    longest = float(du.max()) * T
    if longest > MAX_SEGMENT_DURATION:
        raise PlanningError(f"a segment would last {longest:.1f} s, more than the board's "
                            f"{MAX_SEGMENT_DURATION:.0f} s; plan a shorter move")
    return Plan(spec.names, [(float(d * T), c) for d, c in zip(du, coeffs)], info)


def duration_floor(spec: ArmSpec, dq_knots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Durations (s) below which _finish refuses every fit_spline fit of a path,
    from the path's dq/du at first_knots() alone (dq_knots (..., knots, n)): the
    floor, and the joint and the knot index where it is reached, over the
    leading axes. Every fit keeps first_knots() as knots with the path's exact
    dq/du there; a segment that starts at such a knot has that value times its
    width as its tau-derivative at 0, and the whole-segment speed bound is at
    least that, so the plan needs at least |dq/du| / (SPEED_MARGIN v_max) s.
    Shaved by FLOOR_SLACK against the last bits of a recomputed path value."""
    need = np.abs(dq_knots[..., :-1, :]) / (SPEED_MARGIN * spec.v_max)   # the knots that start a segment
    flat = need.reshape(need.shape[:-2] + (-1,))
    i = flat.argmax(axis=-1)
    floor = np.take_along_axis(flat, i[..., None], axis=-1)[..., 0] * (1 - FLOOR_SLACK)
    knot, joint = np.divmod(i, need.shape[-1])
    return floor, joint, knot


def plan_joints(q_from, q_to, duration: Optional[float] = None, spec: ArmSpec = DEFAULT_ARM3) -> Plan:
    """Minimum angle jerk rest to rest from q_from to q_to (rad): one
    segment, every joint on the same profile, so the joint path is a straight
    line; limits hold along it since it stays between its ends."""
    q0, q1 = _vec(q_from, spec.n, "start"), _vec(q_to, spec.n, "goal")
    (q0,), moved0 = _clamp_inside(spec, q0[None], "the start")
    (q1,), moved1 = _clamp_inside(spec, q1[None], "the goal")
    D = q1 - q0
    c = np.zeros((spec.n, 6))
    c[:, 0] = q0
    c[:, 3], c[:, 4], c[:, 5] = 10 * D, -15 * D, 6 * D
    return _finish(spec, c[None], np.array([0.0, 1.0]), duration,
                   {"method": "min_angle_jerk", "moved_off_limit": moved0 or moved1})


def _line_samples(p0: np.ndarray, p1: np.ndarray, ik, n: int = PATH_SAMPLES):
    """IK at evenly spaced points of the hand line; refuse if it leaves the
    workspace or crosses a singularity."""
    s = np.linspace(0.0, 1.0, n)
    p = p0 + s[:, None] * (p1 - p0)
    try:
        q = ik(p)
    except UnreachableError as e:
        where = "the start" if e.index == 0 else "the goal" if e.index == n - 1 else \
            f"{s[e.index]:.0%} of the way"
        raise UnreachableError(f"the straight line leaves the workspace at {where}: {e}", e.index, e.point) from None
    return s, q


def _check_jumps(q: np.ndarray, s: np.ndarray, names) -> None:
    step = np.abs(np.diff(q, axis=0))
    if step.max() > JUMP_RAD:
        i, j = np.unravel_index(int(np.argmax(step)), step.shape)
        raise PlanningError(f"the line passes (nearly) through a singularity: {names[j]} turns by "
                            f"{_deg(step[i, j])} between {s[i]:.1%} and {s[i + 1]:.1%} of the way; "
                            "move the start or goal so the hand passes further from the shoulder-rotation axis")


def plan_reach(p_from, p_to, duration: Optional[float] = None, tolerance: float = DEFAULT_TOLERANCE,
               method: str = "spline", arm: Optional[Exo3] = None, max_segments: int = 64) -> Plan:
    """Minimum hand jerk from hand position p_from to p_to (m) for the 3-DOF
    exoskeleton. method="spline": joint-space quintic Hermite spline whose
    hand path stays within `tolerance` (m) of the minimum-jerk line at every
    instant, end point exact. method="paper": seed 000's single
    least-squares quintic per joint (misses the line and the ends)."""
    arm = arm or Exo3()
    spec = arm.spec
    p0, p1 = _vec(p_from, 3, "start position"), _vec(p_to, 3, "goal position")
    if method not in METHODS:
        raise PlanningError(f"unknown method {method!r}; use one of {METHODS}")
    s, qs = _line_samples(p0, p1, arm.ik)
    _check_jumps(qs, s, spec.names)
    delta = p1 - p0
    lo, hi = spec.q_min + LIMIT_MARGIN, spec.q_max - LIMIT_MARGIN
    info = {"method": method, "start": p0.tolist(), "goal": p1.tolist(),
            "moved_off_limit": bool(np.any((qs < lo) | (qs > hi)))}
    if method == "paper":
        u = np.linspace(0.0, 1.0, PAPER_SAMPLES)
        q = np.clip(arm.ik(p0 + min_jerk(u)[0][:, None] * delta), lo, hi)
        c = fit_paper(q, u)
        return _finish(spec, c[None], np.array([0.0, 1.0]), duration, info)

    def path(u):
        sg, ds, dds = min_jerk(u)
        q, dq, ddq = arm.ik_path(p0 + sg[:, None] * delta, ds[:, None] * delta, dds[:, None] * delta)
        return np.clip(q, lo, hi), dq, ddq

    def error(u, q):
        return np.linalg.norm(arm.fk(q) - (p0 + min_jerk_s(u)[:, None] * delta), axis=1)

    try:
        fit = fit_spline(path, error, tolerance, max_segments=max_segments)
    except FitError as e:
        raise PlanningError(str(e)) from None
    info.update(tolerance=tolerance, fit_error=fit.max_error)
    return _finish(spec, fit.coeffs, fit.u, duration, info)


def plan_wrist(arm: HumanArm5, spec: ArmSpec, w_from, w_to, swivel: float = DEFAULT_SWIVEL,
               wrist_rotation: float = 0.0, duration: Optional[float] = None,
               tolerance: float = DEFAULT_TOLERANCE, max_segments: int = 64) -> Plan:
    """Seed 001: minimum-jerk wrist line from w_from to w_to (m) at constant
    swivel angle and wrist rotation theta5 (rad), as a joint spline for the
    5 joints. spec gives their limits and speeds (the board's INFO)."""
    if spec.n != 5:
        raise PlanningError(f"plan_wrist needs a 5-joint spec, got {spec.n}")
    w0, w1 = _vec(w_from, 3, "start position"), _vec(w_to, 3, "goal position")
    delta = w1 - w0

    def ik(p):
        q = arm._ik_raw(np.atleast_2d(p), swivel, None)
        q[:, 4] = wrist_rotation
        q = _wrap_into(q, spec.q_min, spec.q_max)
        for i, m in enumerate(_limit_messages(spec, q)):
            if m:
                raise UnreachableError(f"wrist {np.round(p[i], 4).tolist()} m at swivel "
                                       f"{_deg(swivel)} is unreachable: {m}", i, p[i])
        return q

    s, qs = _line_samples(w0, w1, ik)
    _check_jumps(qs, s, spec.names)
    h = 1e-4
    lo, hi = spec.q_min + LIMIT_MARGIN, spec.q_max - LIMIT_MARGIN

    def path(u):
        sg, ds, dds = min_jerk(u)
        S = np.concatenate([sg - h, sg, sg + h])
        qa = ik(w0 + S[:, None] * delta)
        qm, q, qp = np.split(qa, 3)
        g1 = (qp - qm) / (2 * h)                      # dq/ds along the line
        g2 = (qp - 2 * q + qm) / (h * h)              # d2q/ds2
        return np.clip(q, lo, hi), ds[:, None] * g1, dds[:, None] * g1 + (ds ** 2)[:, None] * g2

    def error(u, q):
        return np.linalg.norm(arm.fk(q) - (w0 + min_jerk_s(u)[:, None] * delta), axis=1)

    try:
        fit = fit_spline(path, error, tolerance, max_segments=max_segments)
    except FitError as e:
        raise PlanningError(str(e)) from None
    info = {"method": "min_wrist_jerk", "swivel": swivel, "tolerance": tolerance, "fit_error": fit.max_error}
    return _finish(spec, fit.coeffs, fit.u, duration, info)
