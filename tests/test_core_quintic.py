"""Quintic segments of the C core against numpy references."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cbuild import load_motion
from refs import hermite5_ref, min_jerk_ref, quintic_ref

finite = st.floats(-3, 3, allow_nan=False)
durations = st.floats(0.01, 60.0)


@pytest.fixture(scope="module", params=["double", "float"])
def core(request):
    return load_motion(real=request.param), request.param


def c_eval(m, c, T, tau):
    ffi, lib = m.ffi, m.lib
    cc = ffi.new("real_t[6]", list(c))
    q, v, a = ffi.new("real_t *"), ffi.new("real_t *"), ffi.new("real_t *")
    lib.quintic_eval(cc, T, tau, q, v, a)
    return q[0], v[0], a[0]


def c_build(m, q0, v0, a0, q1, v1, a1, T):
    cc = m.ffi.new("real_t[6]")
    m.lib.quintic_from_boundary(q0, v0, a0, q1, v1, a1, T, cc)
    return np.array(list(cc))


@settings(max_examples=300, deadline=None)
@given(c=st.lists(st.floats(-3, 3), min_size=6, max_size=6), T=durations, tau=st.floats(0, 1))
def test_eval_matches_numpy(core, c, T, tau):
    m, real = core
    q, v, a = c_eval(m, c, T, tau)
    rq, rv, ra = quintic_ref(c, T, tau)
    # double build: 1e-6 rad is the acceptance figure (it does far better);
    # float (the board's precision): rounding of float32 Horner, relative to the coefficients
    tol = 1e-9 if real == "double" else 4e-7 * (1 + sum(abs(x) for x in c))
    assert abs(q - rq) <= max(tol, 1e-12)
    assert abs(v - rv) <= tol / T * 5 + 1e-12
    assert abs(a - ra) <= tol / T**2 * 20 + 1e-12


@settings(max_examples=300, deadline=None)
@given(q0=finite, v0=st.floats(-1, 1), a0=st.floats(-1, 1), q1=finite, v1=st.floats(-1, 1),
       a1=st.floats(-1, 1), T=st.floats(0.05, 30))
def test_boundary_conditions(core, q0, v0, a0, q1, v1, a1, T):
    m, real = core
    c = c_build(m, q0, v0, a0, q1, v1, a1, T)
    ref = hermite5_ref(q0, v0, a0, q1, v1, a1, T)
    scale = 1 + np.abs(ref).sum()
    tol = 1e-9 if real == "double" else 3e-6
    np.testing.assert_allclose(c, ref, atol=tol * scale)
    if real == "double":
        for tau, (q, v, a) in ((0.0, (q0, v0, a0)), (1.0, (q1, v1, a1))):
            cq, cv, ca = c_eval(m, c, T, tau)
            assert cq == pytest.approx(q, abs=1e-9)
            assert cv == pytest.approx(v, abs=1e-9)
            assert ca == pytest.approx(a, abs=1e-8)


@settings(max_examples=100, deadline=None)
@given(x0=finite, x1=finite, T=st.floats(0.1, 60))
def test_rest_to_rest_is_minimum_jerk(core, x0, x1, T):
    m, real = core
    c = c_build(m, x0, 0, 0, x1, 0, 0, T)
    tau = np.linspace(0, 1, 101)
    q = np.array([c_eval(m, c, T, t)[0] for t in tau])
    tol = 1e-12 if real == "double" else 2e-6
    np.testing.assert_allclose(q, min_jerk_ref(x0, x1, tau), atol=tol * (1 + abs(x0) + abs(x1)))
    D = x1 - x0
    # the ends are rounded to the build's precision before D is formed, so a
    # small move far from zero has a relative error of D of eps * |x| / |D|
    ends = tol * (abs(x0) + abs(x1))
    _, vmid, _ = c_eval(m, c, T, 0.5)
    assert vmid == pytest.approx(1.875 * D / T, rel=1e-5, abs=1e-9 + 2 * ends / T)
    # peak acceleration 5.7735 D/T^2 at tau = 1/2 - sqrt(3)/6
    _, _, apk = c_eval(m, c, T, 0.5 - math.sqrt(3) / 6)
    assert apk == pytest.approx(10 / math.sqrt(3) * D / T**2, rel=1e-4, abs=1e-9 + 6 * ends / T**2)
