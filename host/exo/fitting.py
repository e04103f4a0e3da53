"""Joint-space quintic segments: the plan format on the wire, and the fits
that turn a joint path into it.

A segment is a quintic per joint in normalised time tau in [0, 1]:
q(tau) = sum c_k tau^k (rad), lasting `duration` seconds, so
dq/dt = q'(tau) / duration. That is what the firmware evaluates (quintic.h).

Fits work on a path parametrised by normalised time u in [0, 1] over the
whole move; scaling all segment durations by the move's duration T changes
speeds by 1/T and leaves the geometry alone, so the fit is done once and the
planner picks T afterwards.

- `fit_spline`: quintic Hermite pieces from q, dq/du, d2q/du2 at knots
  (continuous in position, velocity and acceleration by construction),
  knots added by bisection until the task-space error is under tolerance.
- `fit_paper`: seed 000's single least-squares quintic per joint through
  samples of the path (kept for comparison; it misses the ends)."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

# Every wire segment is a quintic: 6 coefficients per joint.
N_COEFFS = 6
_K = np.arange(N_COEFFS)
# _FAC[der][k - der] = k! / (k - der)!: the factor of c_k in the der-th derivative.
_FAC = [np.prod([_K[der:] - i for i in range(der)], axis=0).astype(float) for der in range(3)]


# -- polynomials in tau, coefficients along the last axis ----------------------
def poly_eval(c: np.ndarray, tau: np.ndarray, der: int = 0) -> np.ndarray:
    """Value (der=0) or tau-derivative (der=1, 2) of sum c_k tau^k (Horner).
    c (..., 6) and tau broadcast against c[..., 0]."""
    c = np.asarray(c, float)
    if der:
        c = c[..., der:] * _FAC[der]
    out = 0.0 * np.asarray(tau, float) + c[..., -1]   # the first Horner step from 0
    for k in range(c.shape[-1] - 2, -1, -1):
        out = out * tau + c[..., k]
    return out


def hermite_coeffs(q0, v0, a0, q1, v1, a1) -> np.ndarray:
    """Quintic from end values and tau-derivatives (already scaled to the
    segment); shapes broadcast, output (..., 6)."""
    q0, v0, a0, q1, v1, a1 = (np.asarray(x, float) for x in (q0, v0, a0, q1, v1, a1))
    out = np.empty(np.broadcast_shapes(q0.shape, v0.shape, a0.shape, q1.shape, v1.shape, a1.shape) + (6,))
    dq = q1 - q0
    out[..., 0], out[..., 1], out[..., 2] = q0, v0, a0 / 2
    out[..., 3] = 10 * dq - 6 * v0 - 4 * v1 - (3 * a0 - a1) / 2
    out[..., 4] = -15 * dq + 8 * v0 + 7 * v1 + (3 * a0 - 2 * a1) / 2
    out[..., 5] = 6 * dq - 3 * (v0 + v1) - (a0 - a1) / 2
    return out


def _hermite_cubic_range(f0, f1, d0, d1, h):
    """Exact range of the cubic Hermite interpolant on intervals of width h:
    H(s) = f0 + b s + c s^2 + d s^3, extremes at the roots of b + 2c s + 3d s^2
    (the stable quadratic formula: d is tiny on short spans)."""
    b = h * d0
    c = 3 * (f1 - f0) - 2 * h * d0 - h * d1
    d = 2 * (f0 - f1) + h * d0 + h * d1
    lo, hi = np.minimum(f0, f1), np.maximum(f0, f1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        disc = c * c - 3 * d * b
        real = disc >= 0
        qq = -(c + np.copysign(np.sqrt(np.where(real, disc, 0.0)), c))
        r1 = np.where(real, qq / (3 * d), np.nan)     # nan/inf when d = 0: not a root
        r2 = np.where(real, b / qq, np.nan)           # the root that survives d -> 0
    # Both roots in one pass (rows 0, 1); a root outside (0, 1) leaves the range as it is.
    s = np.stack([r1, r2])
    inside = (s > 0) & (s < 1)
    s = np.where(inside, s, 0.0)
    v = f0 + s * (b + s * (c + s * d))
    lo = np.minimum(lo, np.where(inside, v, lo).min(axis=0))
    hi = np.maximum(hi, np.where(inside, v, hi).max(axis=0))
    return lo, hi


def poly_bounds(c: np.ndarray, der: int = 0, samples: int = 65) -> tuple[np.ndarray, np.ndarray]:
    """Rigorous lower and upper bounds over tau in [0, 1] of the der-th
    derivative (0 or 1) of quintics c (..., 6): samples of the function and
    its derivative, exact range of the cubic Hermite between them, padded by
    h^4/384 max|f''''| (the firmware's method with more samples, so a plan
    that passes here passes on the board with margin)."""
    return _bounds(c, der, der + 1, samples)[0]


def position_speed_bounds(c: np.ndarray, samples: int = 65):
    """(poly_bounds(c, 0), poly_bounds(c, 1)), the same values computed in
    one pass: on a few segments numpy's per-call cost dominates."""
    return _bounds(c, 0, 2, samples)


def _bounds(c, first: int, stop: int, samples: int):
    """[(lo, hi) of derivative der for der in first..stop-1]."""
    c = np.asarray(c, float)
    t = np.linspace(0.0, 1.0, samples)
    h = 1.0 / (samples - 1)
    # Derivatives first..stop as zero-padded quintics (zeros on top leave Horner's values alone).
    dc = np.zeros((stop + 1 - first,) + c.shape)
    for i, der in enumerate(range(first, stop + 1)):
        dc[i, ..., :N_COEFFS - der] = c[..., der:] * _FAC[der]
    v = poly_eval(dc[..., None, :], t)                  # (stop + 1 - first, ..., samples)
    f, d = v[:-1], v[1:]
    lo, hi = _hermite_cubic_range(f[..., :-1], f[..., 1:], d[..., :-1], d[..., 1:], h)
    out = []
    for i, der in enumerate(range(first, stop)):
        if der == 0:
            m4 = np.maximum(np.abs(24 * c[..., 4]), np.abs(24 * c[..., 4] + 120 * c[..., 5]))
        else:
            m4 = np.abs(120 * c[..., 5])
        pad = h ** 4 / 384 * m4
        out.append((lo[i].min(axis=-1) - pad, hi[i].max(axis=-1) + pad))
    return out


# -- the plan ----------------------------------------------------------------
@dataclass
class Plan:
    """A multi-joint trajectory as the board receives it: segments of
    (duration s, coeffs (n_joints, 6) rad in normalised time). `info` holds
    the planner's own figures (not sent)."""
    joints: tuple[str, ...]
    segments: list[tuple[float, np.ndarray]]
    info: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        self.joints = tuple(self.joints)
        segs = []
        for d, c in self.segments:
            c = np.array(c, dtype=float)
            if c.shape != (len(self.joints), N_COEFFS):
                raise ValueError(f"segment coefficients must have shape ({len(self.joints)}, {N_COEFFS}), got {c.shape}")
            d = float(d)
            if not (math.isfinite(d) and d > 0):
                raise ValueError(f"segment duration must be positive and finite, got {d}")
            if not np.isfinite(c).all():
                raise ValueError("segment coefficients must be finite")
            segs.append((d, c))
        if not segs:
            raise ValueError("a plan needs at least one segment")
        self.segments = segs

    @property
    def duration(self) -> float:
        return float(sum(d for d, _ in self.segments))

    @property
    def durations(self) -> np.ndarray:
        return np.array([d for d, _ in self.segments])

    @property
    def coeffs(self) -> np.ndarray:
        """All coefficients, shape (n_segments, n_joints, 6)."""
        return np.stack([c for _, c in self.segments])

    @property
    def knot_times(self) -> np.ndarray:
        """Segment boundaries, s: 0, ..., duration (n_segments + 1)."""
        return np.concatenate([[0.0], np.cumsum(self.durations)])

    @property
    def start(self) -> np.ndarray:
        return self.segments[0][1][:, 0].copy()

    @property
    def end(self) -> np.ndarray:
        return self.segments[-1][1].sum(axis=1)

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q (rad), qd (rad/s), qdd (rad/s^2) at times t (s); shape (len(t), n)
        or (n,) for a scalar. Outside [0, duration] the plan holds its ends
        at rest."""
        ta = np.asarray(t, float)
        scalar = ta.ndim == 0
        ta = np.atleast_1d(ta)
        knots = self.knot_times
        durs = self.durations
        k = np.clip(np.searchsorted(knots, ta, side="right") - 1, 0, len(durs) - 1)
        tau = np.clip((ta - knots[k]) / durs[k], 0.0, 1.0)
        c = self.coeffs[k]                       # (M, n, 6)
        tt = tau[:, None]
        q = poly_eval(c, tt)
        qd = poly_eval(c, tt, 1) / durs[k][:, None]
        qdd = poly_eval(c, tt, 2) / (durs[k] ** 2)[:, None]
        outside = (ta < 0) | (ta > knots[-1])
        qd[outside] = 0.0
        qdd[outside] = 0.0
        if scalar:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd

    def scaled(self, duration: float) -> "Plan":
        """Same path over a new total duration (speeds scale by 1/factor)."""
        f = float(duration) / self.duration
        return Plan(self.joints, [(d * f, c) for d, c in self.segments], dict(self.info))

    def peak_speed(self) -> np.ndarray:
        """Rigorous bound of |dq/dt| per joint over the whole plan (rad/s)."""
        lo, hi = poly_bounds(self.coeffs, der=1)
        return (np.maximum(-lo, hi) / self.durations[:, None]).max(axis=0)

    def position_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Rigorous bounds of q per joint over the whole plan (rad)."""
        lo, hi = poly_bounds(self.coeffs, der=0)
        return lo.min(axis=0), hi.max(axis=0)

    def to_json(self) -> dict:
        return {"joints": list(self.joints), "duration": self.duration,
                "segments": [{"duration": d, "coeffs": c.tolist()} for d, c in self.segments]}

    def dumps(self, **kw) -> str:
        return json.dumps(self.to_json(), **kw)

    @classmethod
    def from_json(cls, obj) -> "Plan":
        """From the dict of to_json (or its JSON text)."""
        if isinstance(obj, (str, bytes)):
            obj = json.loads(obj)
        try:
            plan = cls(tuple(obj["joints"]), [(s["duration"], s["coeffs"]) for s in obj["segments"]])
        except (KeyError, TypeError) as e:
            raise ValueError(f"not a plan: {e!r}; expected {{'joints', 'duration', 'segments'}}") from None
        if "duration" in obj and abs(float(obj["duration"]) - plan.duration) > 1e-9 * max(1.0, plan.duration):
            raise ValueError(f"plan duration {obj['duration']} s does not match its segments ({plan.duration} s)")
        return plan


# -- fits ----------------------------------------------------------------------
PathFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
ErrorFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


class FitError(ValueError):
    """The path cannot be represented within tolerance by the allowed segments."""


@dataclass
class SplineFit:
    u: np.ndarray            # knots in normalised time, 0 ... 1
    coeffs: np.ndarray       # (n_segments, n_joints, 6)
    max_error: float         # worst task-space error found on the check grid
    checked: int             # check points evaluated


def _pieces(u0, u1, d0, d1):
    """Hermite quintics for knot data d = (q, dq/du, d2q/du2) at both ends."""
    w = (u1 - u0)[:, None]
    return hermite_coeffs(d0[0], d0[1] * w, d0[2] * w * w, d1[0], d1[1] * w, d1[2] * w * w)


def first_knots(initial_segments: int = 2) -> np.ndarray:
    """The knots fit_spline starts from: bisection only adds knots, so every fit
    keeps these (and the path's exact q, dq/du, d2q/du2 there)."""
    return np.linspace(0.0, 1.0, initial_segments + 1)


def fit_spline(path: PathFn, error: ErrorFn, tolerance: float, *, max_segments: int = 64,
               initial_segments: int = 2, check_points: int = 24,
               safety: float = 0.97) -> SplineFit:
    """Quintic Hermite spline through the path's q, dq/du, d2q/du2 at knots.

    path(u) -> (q, dq, ddq), each (len(u), n); error(u, q) -> (len(u),) the
    task-space distance of joint values q from where the path should be at u.
    Each segment is checked at `check_points` interior points and bisected
    until their error is under safety * tolerance (the grid can miss the
    peak between its points by about 1 %); FitError when more than
    max_segments would be needed."""
    if not tolerance > 0:
        raise ValueError(f"tolerance must be positive, got {tolerance}")
    u = first_knots(initial_segments)
    data = np.stack(path(u))                 # (3, knots, n): q, dq, ddq as one array, fewer numpy calls
    tau = (np.arange(check_points) + 0.5) / check_points
    done_u0: list[np.ndarray] = []
    done_c: list[np.ndarray] = []
    pending = (u[:-1], u[1:], data[:, :-1], data[:, 1:])
    worst, checked = 0.0, 0
    while True:
        u0, u1, d0, d1 = pending
        c = _pieces(u0, u1, d0, d1)                          # (m, n, 6)
        qs = poly_eval(c[:, None, :, :], tau[None, :, None])  # (m, P, n)
        us = u0[:, None] + (u1 - u0)[:, None] * tau[None, :]
        err = error(us.ravel(), qs.reshape(-1, qs.shape[-1])).reshape(us.shape).max(axis=1)
        checked += us.size
        good = err <= safety * tolerance
        if good.any():
            worst = max(worst, float(err[good].max()))
        done_u0.append(u0[good])
        done_c.append(c[good])
        bad = ~good
        if not bad.any():
            break
        n_total = sum(len(x) for x in done_u0) + 2 * int(bad.sum())
        if n_total > max_segments:
            i = int(np.argmax(np.where(bad, err, -np.inf)))
            raise FitError(f"the joint path needs more than {max_segments} segments to stay within "
                           f"{tolerance * 1e3:.3g} mm (error {err[i] * 1e3:.3g} mm between "
                           f"{u0[i]:.1%} and {u1[i]:.1%} of the move); it passes too close to a "
                           "singularity (arm straight, or hand on the shoulder-rotation axis) or a limit")
        um = 0.5 * (u0[bad] + u1[bad])
        dm = np.stack(path(um))
        pending = (np.concatenate([u0[bad], um]), np.concatenate([um, u1[bad]]),
                   np.concatenate([d0[:, bad], dm], axis=1), np.concatenate([dm, d1[:, bad]], axis=1))
    u0_all = np.concatenate(done_u0)
    c_all = np.concatenate(done_c)
    order = np.argsort(u0_all)
    u0_all, c_all = u0_all[order], c_all[order]
    return SplineFit(np.append(u0_all, 1.0), c_all, worst, checked)


def fit_paper(q_samples: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
    """Seed 000's fit: one least-squares quintic per joint through joint
    samples at normalised times u (default evenly spaced). Returns (n, 6)."""
    q = np.asarray(q_samples, float)
    if u is None:
        u = np.linspace(0.0, 1.0, len(q))
    V = np.asarray(u, float)[:, None] ** _K[None, :]
    coef, *_ = np.linalg.lstsq(V, q, rcond=None)
    return coef.T.copy()

