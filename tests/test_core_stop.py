"""The smooth stops the board builds (firmware/core/board_stop.c): the stop's
own polynomial, read from the planner's queue, checked against a numpy
reference sampled densely (plus its exact stationary points) for the joint
limits and the speed bound, from random moving states, near the limits and
where a stream runs dry; and the integer build is the one taken."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st

from cbuild import MOTION_MODULES, load_core
from refs import hermite5_ref, quintic_ref

ST_OK = 0
IDLE, RUNNING, STOPPING, HOLDING = range(4)
TICK_US = 2000
DT = TICK_US * 1e-6
FX = 2.0 ** 24
N = 3
SPEED_SLACK = 1e-5        # the speed bound's relative slack (segment-check.md)


@pytest.fixture(scope="module", params=["double", "float"])
def m(request):
    return load_core(N, request.param, header="core_stop.h", modules=MOTION_MODULES)


class Arm:
    def __init__(self, m, q0=None):
        self.ffi, self.lib = m.ffi, m.lib
        self.lib.joint_config_reset()
        self.lib.settings_reset()
        cfg = self.lib.joint_cfg
        self.qmin = np.array([cfg[j].q_min for j in range(N)])
        self.qmax = np.array([cfg[j].q_max for j in range(N)])
        self.vmax = np.array([cfg[j].v_max for j in range(N)])
        self.q0 = (self.qmin + self.qmax) / 2 if q0 is None else np.asarray(q0, float)
        self.lib.planner_init(self.ffi.new("real_t[]", list(self.q0)), TICK_US)

    def append(self, T, coeffs):
        s = self.ffi.new("segment_t *")
        s.duration = T
        for j in range(N):
            for k in range(6):
                s.c[j][k] = coeffs[j][k]
        return self.lib.planner_append(s, self.ffi.new("uint8_t *"))

    def step(self, n=1):
        q, v = self.ffi.new("int32_t[]", N), self.ffi.new("int32_t[]", N)
        for _ in range(n):
            self.lib.planner_step(TICK_US, q, v)
        return np.array(list(q)) / FX, np.array(list(v)) / FX

    def reference(self):
        """The tick's reference now (fixed.h), rad and rad/s."""
        p = self.lib.plan
        return np.array([p.fx_q[j] for j in range(N)]) / FX, np.array([p.fx_v[j] for j in range(N)]) / FX

    def stop_slot(self):
        """The running stop as the tick evaluates it: coefficients (rad), duration (s)."""
        assert self.lib.planner_mode() == STOPPING and self.lib.planner_depth() == 1
        s = self.lib.plan.queue[self.lib.plan.head]
        c = np.array([[s.m[j][k] * 2.0 ** (s.e[j] - 28) for k in range(6)] for j in range(N)])
        mant = np.array([[s.m[j][k] for k in range(6)] for j in range(N)])
        return c, s.duration, mant


def integer_built(mant):
    """The integer build's pattern: [Q, 2v, 6a, -2v - 8a, v + 3a, 0] (the float build's quintic has
    other coefficients, c5 among them, from rounding)."""
    for q, v2, a6, c3, c4, c5 in mant.tolist():
        if c5 != 0 or v2 % 2 or a6 % 6 or c3 != -v2 - 8 * (a6 // 6) or c4 != v2 // 2 + 3 * (a6 // 6):
            return False
    return True


def extremes(c, order):
    """tau in [0, 1] where the polynomial's derivative of `order` may peak: a dense grid, the ends, and the
    real stationary points from numpy."""
    p = np.polynomial.Polynomial(c).deriv(order)
    taus = [np.linspace(0, 1, 20001), [0.0, 1.0]]
    r = p.deriv().roots()
    taus.append(r.real[(np.abs(r.imag) < 1e-9) & (r.real >= 0) & (r.real <= 1)])
    t = np.concatenate(taus)
    return p(t)


def assert_stop_safe(arm, c, T):
    for j in range(N):
        q = extremes(c[j], 0)
        assert q.min() >= arm.qmin[j] and q.max() <= arm.qmax[j], (j, q.min(), q.max(), arm.qmin[j], arm.qmax[j])
        speed = np.abs(extremes(c[j], 1)) / T
        assert speed.max() <= arm.vmax[j] * (1 + SPEED_SLACK) * (1 + 1e-9), (j, speed.max() / arm.vmax[j])
        # ends at rest (exactly for the integer build, whose structure is [Q, 2v, 6a, -2v - 8a, v + 3a, 0];
        # to the mantissas' rounding for the float build: a joint's coefficients share one exponent, so
        # each is a multiple of about 2^-28 of the largest, the position)
        quantum = 2.0 ** -27 * np.abs(c[j]).max()
        _, v1, a1 = quintic_ref(c[j], T, 1.0)
        assert abs(v1) < 1e-6 * arm.vmax[j] + 15 * quantum / T, (j, v1)
        assert abs(a1) < 1e-5 + 40 * quantum / T**2, (j, a1)


def moving_arm(m, span, v1, frac, T, q1=None, q_start=None):
    """An arm partway (frac of T) through a host segment from rest at mid-range by span (fractions of
    what each joint travels in T at 60 % of its maximum speed), or to q1, arriving at v1 (fractions of
    v_max); None where the segment check refuses it."""
    arm = Arm(m, q_start)
    if q1 is None:
        q1 = arm.q0 + np.asarray(span) * 0.6 * arm.vmax * T
    vend = np.asarray(v1) * arm.vmax
    coeffs = [hermite5_ref(arm.q0[j], 0, 0, q1[j], vend[j], 0, T) for j in range(N)]
    if arm.append(T, coeffs) != ST_OK:
        return None, None
    assert arm.lib.planner_start() == ST_OK
    arm.step(max(1, int(frac * T / DT)))
    return arm, coeffs


fractions = st.floats(-0.98, 0.98)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(span=st.tuples(fractions, fractions, fractions), v1=st.tuples(fractions, fractions, fractions),
       frac=st.floats(0.02, 0.98), T=st.floats(0.3, 3.0))
def test_a_stop_mid_move_stays_inside_limits_and_speed(m, span, v1, frac, T):
    arm, coeffs = moving_arm(m, span, v1, frac, T)
    assume(arm is not None)
    q_ref, v_ref = arm.reference()
    arm.lib.planner_stop()
    if arm.lib.planner_mode() == IDLE:        # no stop fits: the reference froze where it was
        np.testing.assert_allclose(arm.step()[1], 0, atol=1e-9)
        return
    c, T_stop, _ = arm.stop_slot()
    assert_stop_safe(arm, c, T_stop)
    for j in range(N):                         # it starts where the reference is, at its speed
        q0, v0, _ = quintic_ref(c[j], T_stop, 0.0)
        assert abs(q0 - q_ref[j]) < 1e-6 and abs(v0 - v_ref[j]) < 1e-4 * arm.vmax[j]


def test_the_integer_build_is_taken_and_starts_with_the_motion(m):
    """A stop mid-move, away from the limits: built in integers, continuous in position, velocity and
    acceleration with the move, at the longest stop time that fits (stop_time, 0.5 s)."""
    arm, coeffs = moving_arm(m, [0.3, -0.2, 0.25], [0.3, -0.2, 0.2], 0.4, 2.0)
    assert arm is not None
    q_ref, v_ref = arm.reference()
    t = arm.lib.plan.seg_us * 1e-6
    arm.lib.planner_stop()
    c, T_stop, mant = arm.stop_slot()
    assert integer_built(mant), mant
    assert T_stop == pytest.approx(arm.lib.settings.stop_time)
    for j in range(N):
        q0, v0, a0 = quintic_ref(c[j], T_stop, 0.0)
        q, v, a = quintic_ref(coeffs[j], 2.0, t / 2.0)
        assert abs(q0 - q_ref[j]) < 1e-6 and abs(v0 - v) < 1e-4 * arm.vmax[j]
        assert abs(a0 - a) < 1e-3 * max(1.0, abs(a))
    assert_stop_safe(arm, c, T_stop)


def test_a_stop_at_full_speed_still_accelerating_fits(m):
    """The peak of the shortest move: speed at the bound, accelerating a little. The speed bound
    V + A^2/(12 V) lets a stop fit where the looser V + 4/27 A froze the reference."""
    arm = Arm(m)
    D = 0.01
    T = float(np.max(1.875 * D / arm.vmax)) * (1 + 1e-6)
    goal = arm.q0 + D
    assert arm.lib.planner_move_to(arm.ffi.new("real_t[]", list(goal)), 0, arm.ffi.new("uint8_t *")) == ST_OK
    arm.step(int(0.49 * T / DT))
    arm.lib.planner_stop()
    c, T_stop, mant = arm.stop_slot()
    assert integer_built(mant)
    assert_stop_safe(arm, c, T_stop)


def near_limit(m, j, side, gap, speed, T=3.0):
    """An arm arriving, at speed (a fraction of v_max) towards joint j's limit on side (+1 the upper),
    gap rad short of it, after a segment from rest 0.3 v_max T away."""
    arm = Arm(m)
    limit = (arm.qmax if side > 0 else arm.qmin)[j]
    q1 = arm.q0.copy()
    q1[j] = limit - side * gap
    q_start = q1.copy()
    q_start[j] -= side * 0.3 * arm.vmax[j] * T
    v1 = np.zeros(N)
    v1[j] = side * speed
    return moving_arm(m, None, v1, 0.999, T, q1=q1, q_start=q_start)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(j=st.integers(0, N - 1), side=st.sampled_from([-1, 1]), gap=st.floats(1e-5, 0.02),
       speed=st.floats(0.02, 0.6))
def test_a_stop_near_a_limit_moving_towards_it(m, j, side, gap, speed):
    """Heading for a limit: shorter stops travel less; none that fits leaves the limit."""
    arm, _ = near_limit(m, j, side, gap, speed)
    assume(arm is not None)
    arm.lib.planner_stop()
    if arm.lib.planner_mode() == IDLE:
        return
    c, T_stop, _ = arm.stop_slot()
    assert_stop_safe(arm, c, T_stop)


@pytest.mark.parametrize("side", [-1, 1])
def test_near_a_limit_the_stop_is_shorter(m, side):
    """Where the full stop time would cross the limit, a shorter stop (stop_time / 2^i) that stays
    inside is built, in integers."""
    j = 2
    arm = Arm(m)
    speed = 0.5
    gap = 0.8 * speed * arm.vmax[j] * arm.lib.settings.stop_time / 2   # the full stop travels v0 T / 2
    arm, _ = near_limit(m, j, side, gap, speed)
    assert arm is not None
    arm.lib.planner_stop()
    c, T_stop, mant = arm.stop_slot()
    assert integer_built(mant)
    assert T_stop < arm.lib.settings.stop_time * 0.75
    assert_stop_safe(arm, c, T_stop)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(span=st.tuples(fractions, fractions, fractions), v1=st.tuples(fractions, fractions, fractions),
       T=st.floats(0.3, 3.0))
def test_the_stop_when_a_stream_runs_dry(m, span, v1, T):
    """A host segment that ends moving and nothing after it: the board stops from its end state."""
    assume(max(abs(x) for x in v1) > 0.05)
    arm, coeffs = moving_arm(m, span, v1, 0.0, T)
    assume(arm is not None)
    for _ in range(int(T / DT) + 2):
        arm.step()
        if arm.lib.planner_mode() != RUNNING:
            break
    if arm.lib.planner_mode() == IDLE:
        return
    c, T_stop, mant = arm.stop_slot()
    assert_stop_safe(arm, c, T_stop)
    for j in range(N):
        q1, v1_, a1 = quintic_ref(coeffs[j], T, 1.0)
        q0, v0, a0 = quintic_ref(c[j], T_stop, 0.0)
        assert abs(q0 - q1) < 1e-6 and abs(v0 - v1_) < 1e-4 * arm.vmax[j]
        assert abs(a0 - a1) < 1e-3 * max(1.0, abs(a1))


def run_dry(arm, T):
    for _ in range(int(T / DT) + 2):
        arm.step()
        if arm.lib.planner_mode() != RUNNING:
            return


def test_the_stop_kept_ready_is_the_one_run_when_a_stream_runs_dry(m):
    """The stop from a queued tail is built when the tail is queued, in the free slot after it: the
    tick where the stream runs dry only switches to it (head moves to that slot)."""
    arm, coeffs = moving_arm(m, [0.3, -0.2, 0.25], [0.3, -0.2, 0.2], 0.0, 1.0)
    run_dry(arm, 1.0)
    assert arm.lib.plan.head == 1            # the slot after the tail (slot 0)
    c, T_stop, mant = arm.stop_slot()
    assert integer_built(mant)
    assert_stop_safe(arm, c, T_stop)


def test_a_stop_kept_ready_for_an_old_configuration_is_not_used(m):
    """stop_time changed (and prepared) after the tail was queued: the tick builds the stop afresh."""
    arm, coeffs = moving_arm(m, [0.3, -0.2, 0.25], [0.3, -0.2, 0.2], 0.0, 1.0)
    arm.lib.settings.stop_time = 0.3
    arm.lib.planner_prepare()
    run_dry(arm, 1.0)
    c, T_stop, mant = arm.stop_slot()
    assert arm.lib.plan.head == 0 and T_stop == pytest.approx(0.3) and integer_built(mant)
    assert_stop_safe(arm, c, T_stop)


def test_a_full_queue_has_no_stop_kept_ready_and_stops_all_the_same(m):
    """With every slot taken there is nowhere to keep a stop: the tick builds it when the stream runs
    dry, from the tail's end state, safe and continuous."""
    arm = Arm(m)
    n = arm.lib.planner_capacity()
    T = 0.2
    q, v = arm.q0.copy(), np.zeros(N)
    pieces = []
    for k in range(n):
        q1, v1 = q + 0.3 * arm.vmax * T, 0.5 * arm.vmax
        coeffs = [hermite5_ref(q[j], v[j], 0, q1[j], v1[j], 0, T) for j in range(N)]
        assert arm.append(T, coeffs) == ST_OK
        pieces.append(coeffs)
        q, v = q1, v1
    assert arm.lib.planner_depth() == n
    assert arm.lib.planner_start() == ST_OK
    run_dry(arm, n * T)
    c, T_stop, mant = arm.stop_slot()
    assert integer_built(mant)
    assert_stop_safe(arm, c, T_stop)
    for j in range(N):
        q1, v1_, _ = quintic_ref(pieces[-1][j], T, 1.0)
        q0, v0, _ = quintic_ref(c[j], T_stop, 0.0)
        assert abs(q0 - q1) < 1e-6 and abs(v0 - v1_) < 1e-4 * arm.vmax[j]


def test_a_changed_stop_time_takes_the_float_build_until_prepared(m):
    """The prepared figures follow the configuration: stale ones are never used (the float build
    runs, safe all the same), and planner_prepare brings the integer build back."""
    for prepare in (False, True):
        arm, _ = moving_arm(m, [0.3, -0.2, 0.25], [0.3, -0.2, 0.2], 0.4, 2.0)
        arm.lib.settings.stop_time = 0.3
        if prepare:
            arm.lib.planner_prepare()
        arm.lib.planner_stop()
        c, T_stop, mant = arm.stop_slot()
        assert T_stop == pytest.approx(0.3)
        assert integer_built(mant) == prepare
        assert_stop_safe(arm, c, T_stop)


def test_the_executed_stop_matches_its_polynomial(m):
    """What the tick outputs while stopping is the stop's polynomial (within the fixed point's
    resolution), and it ends at rest where the polynomial ends."""
    arm, _ = moving_arm(m, [0.3, -0.2, 0.25], [0.3, -0.2, 0.2], 0.4, 2.0)
    arm.lib.planner_stop()
    c, T_stop, _ = arm.stop_slot()
    n = int(round(T_stop / DT))
    qs = np.array([arm.step()[0] for _ in range(n)])
    assert arm.lib.planner_mode() == IDLE
    tau = np.arange(1, n + 1) * DT / T_stop
    for j in range(N):
        ref, _, _ = quintic_ref(c[j], T_stop, tau)
        np.testing.assert_allclose(qs[:, j], ref, atol=2e-7)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(span=st.tuples(fractions, fractions, fractions), v1=st.tuples(fractions, fractions, fractions),
       frac=st.floats(0.0, 1.2), T=st.floats(0.3, 3.0))
def test_a_stop_from_any_queued_instant(m, span, v1, frac, T):
    """board_stop_at: the stop from a queued segment at any instant (or its end), for a plan that stops
    ahead; safe, and starting at the segment's state there."""
    arm, coeffs = moving_arm(m, span, v1, 0.0, T)
    assume(arm is not None)
    s = arm.lib.plan.queue[arm.lib.plan.head]
    us = int(frac * s.dur_us)
    d = arm.ffi.new("slot_t *")
    if not arm.lib.board_stop_at(arm.ffi.addressof(arm.lib.plan.queue, arm.lib.plan.head), us, d):
        return
    c = np.array([[d.m[j][k] * 2.0 ** (d.e[j] - 28) for k in range(6)] for j in range(N)])
    mant = np.array([[d.m[j][k] for k in range(6)] for j in range(N)])
    assert integer_built(mant) and d.rest_end == 1
    assert_stop_safe(arm, c, d.duration)
    tau = min(us / s.dur_us, 1.0)
    for j in range(N):
        q, v, _ = quintic_ref(coeffs[j], T, tau)
        q0, v0, _ = quintic_ref(c[j], d.duration, 0.0)
        assert abs(q0 - q) < 1e-6 and abs(v0 - v) < 1e-4 * arm.vmax[j]


@pytest.mark.parametrize("side", [-1, 1])
def test_a_stop_moving_away_from_a_limit_it_starts_at(m, side):
    """Just off a limit, moving away from it: the stop goes no further out than its start, so it is
    built in integers (no margin needed on that side) and stays inside."""
    j = 2
    probe = Arm(m)
    start = probe.q0.copy()
    start[j] = probe.qmin[j] if side < 0 else probe.qmax[j]
    T = 2.0
    q1 = start.copy()
    q1[j] -= side * 0.3 * probe.vmax[j] * T
    arm = Arm(m, start)
    coeffs = [hermite5_ref(start[k], 0, 0, q1[k], 0, 0, T) for k in range(N)]
    assert arm.append(T, coeffs) == ST_OK and arm.lib.planner_start() == ST_OK
    arm.step(1)
    arm.lib.planner_stop()
    c, T_stop, mant = arm.stop_slot()
    assert integer_built(mant)
    assert_stop_safe(arm, c, T_stop)
