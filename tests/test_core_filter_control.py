"""Average filter, controllers and the joint table of the C core."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cbuild import load_motion
from refs import moving_average_ref

WINDOW = 8  # CORE_FILTER_WINDOW default
DEG = math.pi / 180
FX = 2.0 ** 24  # fixed.h: rad and rad/s scaled by 2^24


@pytest.fixture(scope="module")
def m():
    mod = load_motion()
    mod.lib.joint_config_reset()
    mod.lib.core_config_changed()
    mod.lib.core_config_derive()
    return mod


def fx(x):
    return int(round(x * FX))


@settings(max_examples=200, deadline=None)
@given(samples=st.lists(st.integers(0, 1023), min_size=1, max_size=60))
def test_filter_is_moving_average(m, samples):
    f = m.ffi.new("avg_filter_t *")
    m.lib.filter_reset(f)
    out = [m.lib.filter_update(f, s) for s in samples]
    # the mean scaled to a whole window's sum, rounded (exact once the window is full)
    want = np.asarray(moving_average_ref(samples, WINDOW)) * WINDOW
    assert np.abs(np.asarray(out) - want).max() <= 0.5
    assert out[WINDOW - 1:] == [round(x) for x in want[WINDOW - 1:]]


def test_joint_table_is_seed000_table_ii(m):
    rows = [(-70, 60, 5.0, 0), (10, 70, 1.3, 1), (0, 110, 3.6, 1)]
    for j, (lo, hi, v, kind) in enumerate(rows):
        c = m.lib.joint_cfg[j]
        assert c.q_min == pytest.approx(lo * DEG)
        assert c.q_max == pytest.approx(hi * DEG)
        assert c.v_max == pytest.approx(v * DEG)
        assert c.actuator == kind


def test_host_defaults_match_firmware(m):
    from exo.arm import DEFAULT_ARM3
    for j, spec in enumerate(DEFAULT_ARM3.joints):
        c = m.lib.joint_cfg[j]
        assert spec.q_min == pytest.approx(c.q_min, rel=1e-6)
        assert spec.q_max == pytest.approx(c.q_max, rel=1e-6)
        assert spec.v_max == pytest.approx(c.v_max, rel=1e-6)
        assert spec.actuator == ("servo" if c.actuator == 0 else "linear")


def servo(m, q_fx):
    return m.lib.control_servo_pulse(m.ffi.addressof(m.lib.joint_cfg, 0), m.ffi.addressof(m.lib.joint_fx, 0),
                                     q_fx)


@settings(max_examples=200, deadline=None)
@given(q=st.floats(-3, 3))
def test_servo_pulse_calibration_and_clamp(m, q):
    j = m.lib.joint_cfg[0]
    us = servo(m, fx(q))
    expect = min(max(j.servo_center_us + j.servo_us_per_rad * q, j.servo_min_us), j.servo_max_us)
    assert abs(us - expect) <= 0.5 + 1e-4      # rounding, plus the fixed-point product (< 1e-4 us)


def test_servo_pulse_saturated_reference_is_clamped(m):
    # a NaN reference converts to INT32_MIN (fixed.h); nothing overflows into a wild pulse
    j = m.lib.joint_cfg[0]
    assert servo(m, m.lib.fx_from_real(math.nan)) in (j.servo_min_us, j.servo_max_us)
    assert servo(m, -2**31) in (j.servo_min_us, j.servo_max_us)
    assert servo(m, 2**31 - 1) in (j.servo_min_us, j.servo_max_us)


@settings(max_examples=300, deadline=None)
@given(qr=st.floats(-1, 2), vr=st.floats(-0.1, 0.1), qm=st.floats(-1, 2))
def test_linear_controller(m, qr, vr, qm):
    jp = m.ffi.addressof(m.lib.joint_fx, 1)
    j = m.lib.joint_cfg[1]
    vcmd = m.ffi.new("int32_t *")
    duty = m.lib.control_linear_duty(jp, fx(qr), fx(vr), fx(qm), vcmd)
    err = (fx(qr) - fx(qm)) / FX
    if abs(err) < j.deadband:
        err = 0.0
    v = min(max(vr + j.kp * err, -j.v_max), j.v_max)
    # fixed point: inputs to 2^-25, the product to 3 units of 2^-24, the deadband edge aside
    if abs(abs(err) - j.deadband) > 1e-6:
        assert vcmd[0] / FX == pytest.approx(v, abs=(j.kp + 4) / FX)
        assert abs(duty - 1000 * v / j.v_max) <= 0.5 + 1e-3
    assert -1000 <= duty <= 1000


def test_linear_controller_gain_changes_at_run_time(m):
    jp = m.ffi.addressof(m.lib.joint_fx, 2)
    old = m.lib.joint_cfg[2].kp
    try:
        m.lib.joint_cfg[2].kp = 0.5
        m.lib.core_config_changed()
        m.lib.core_config_derive()
        v = m.ffi.new("int32_t *")
        m.lib.control_linear_duty(jp, fx(0.51), 0, fx(0.5), v)
        assert v[0] / FX == pytest.approx(0.005, abs=1e-7)
    finally:
        m.lib.joint_cfg[2].kp = old
        m.lib.core_config_changed()
        m.lib.core_config_derive()


@pytest.mark.parametrize("q_ref,v_ref,q_meas", [(-2**31, 0, 2**31 - 1), (2**31 - 1, 2**31 - 1, -2**31),
                                               (2**30, -2**31, -2**30), (0, 2**31 - 1, 0)])
def test_linear_controller_extreme_inputs_stay_in_bounds(m, q_ref, v_ref, q_meas):
    # saturating arithmetic: no overflow turns a huge error into the opposite command
    jp = m.ffi.addressof(m.lib.joint_fx, 1)
    v = m.ffi.new("int32_t *")
    duty = m.lib.control_linear_duty(jp, q_ref, v_ref, q_meas, v)
    vmax = m.lib.joint_fx[1].v_max
    assert -vmax <= v[0] <= vmax and -1000 <= duty <= 1000
    clip = lambda x: min(max(x, -32.0), 32.0)      # each term saturates at 32 rad/s (control.c)
    push = clip((q_ref - q_meas) * m.lib.joint_cfg[1].kp / FX) + clip(v_ref / FX)
    if abs(push) > 1:
        assert (duty > 0) == (push > 0)
