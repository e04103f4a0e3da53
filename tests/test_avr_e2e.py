"""End to end on the real AVR binary: the ELF `make firmware` builds runs in
simavr (firmware/sim/avr_harness.c) against the plant model, and the host
talks to it through exo.link over the harness's pty, as it would over USB.

simavr runs free (about 2-3x real time here), so every wait is on the
board's own clock (telemetry t_us), never on a wall-clock sleep. Moves are a
few degrees: the seed-000 joints are slow (5, 1.3, 3.6 deg/s)."""
from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import require_avr_toolchain  # noqa: E402

require_avr_toolchain()

from exo import avrsim                       # noqa: E402
from exo import protocol as P                # noqa: E402
from exo.kinematics import Exo3              # noqa: E402
from exo.link import Link, Nak               # noqa: E402
from exo.planning import plan_reach          # noqa: E402

DEG = np.pi / 180
DISABLED, IDLE, MOVING, HOLDING, STOPPING, FAULT = range(6)
WALL = 60.0                                  # generous wall-clock bound for any one wait


@pytest.fixture(scope="module")
def board():
    with avrsim.start(speed=0, seed=7) as b:
        yield b


def patient(link: Link) -> Link:
    """The board's host timeout raised to 5 s: simavr at speed 0 runs up to 6x real
    time on a fast machine, where 0.5 s is 80 ms of wall clock, and a busy host's
    heartbeat thread missed that once (HOST_SILENT). No test here is about silence."""
    link.param_set("host_timeout_ms", 5000)
    return link


@pytest.fixture(scope="module")
def link(board):
    with Link(board.port, heartbeat=0.04) as lk:
        lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        yield patient(lk)


@pytest.fixture
def arm(link):
    """An idle arm with no faults and a fresh telemetry queue."""
    t = link.last_telemetry
    if t["state"] == FAULT:
        link.clear()
    link.wait_telemetry(lambda t: t["state"] == IDLE and t["faults"] == 0, WALL)
    drain(link)
    return link


def drain(link: Link) -> None:
    while not link.telemetry.empty():
        link.telemetry.get_nowait()


def now_us(link: Link) -> int:
    return link.next_telemetry(WALL)["t_us"]


def collect(link: Link, until, sim_s: float) -> list[dict]:
    """Telemetry rows until until(row) holds (or sim_s of board time passed)."""
    rows = [link.next_telemetry(WALL)]
    t0 = rows[0]["t_us"]
    while not until(rows[-1]) and rows[-1]["t_us"] - t0 < sim_s * 1e6:
        rows.append(link.next_telemetry(WALL))
    return rows


def idle_after_motion(link: Link, sim_s: float = 20.0) -> list[dict]:
    """Rows from now until the motion just commanded has ended (frames queued
    before the command still show the arm idle, so first wait for it to move)."""
    seen = []

    def done(r):
        if r["state"] in (MOVING, STOPPING, HOLDING):
            seen.append(r)
        return bool(seen) and r["state"] not in (MOVING, STOPPING, HOLDING)
    rows = collect(link, done, sim_s)
    assert rows[-1]["state"] == IDLE, (rows[-1], P.fault_names(rows[-1]["faults"]))
    return rows


def test_handshake_and_info(board, link):
    info = link.info()
    assert info["n_joints"] == 3
    assert [j["actuator"] for j in info["joints"]] == ["servo", "linear", "linear"]
    # Table II as the board reports it
    np.testing.assert_allclose(np.degrees(info["q_min"]), [-70, 10, 0], atol=1e-4)
    np.testing.assert_allclose(np.degrees(info["q_max"]), [60, 70, 110], atol=1e-4)
    np.testing.assert_allclose(np.degrees(info["v_max"]), [5, 1.3, 3.6], atol=1e-4)
    assert info["params_source_name"] == "BLANK"      # simavr's EEPROM starts erased
    assert "WATCHDOG" not in info["reset_causes"]
    assert info["tick_hz"] >= 200
    # a second handshake mid-session answers the same, and reports the stack
    # high-water mark once the first scan (a slice per tick, about 1 s) is through
    t0 = now_us(link)
    while True:
        again = link.hello()
        if again["stack_peak"] or now_us(link) - t0 > 3e6:
            break
    assert again["tick_hz"] == info["tick_hz"]
    assert 100 < again["stack_peak"] <= 1536         # the stack budget, 1.5 KB


def test_joint_move_reaches_target(board, arm):
    q0 = np.array(arm.next_telemetry(WALL)["q_meas"])
    target = q0 + np.array([3.0, 1.0, 2.0]) * DEG
    arm.move(target.tolist(), duration=0)               # as fast as the speed limits allow
    rows = idle_after_motion(arm)
    assert any(r["state"] == MOVING for r in rows)
    last = rows[-1]
    assert last["faults"] == 0
    assert np.all(np.abs(np.array(last["q_meas"]) - target) < 1 * DEG), np.degrees(last["q_meas"] - target)
    truth = np.array(board.state()["q_deg"]) * DEG     # the plant's own angle, not the sensor's
    assert np.all(np.abs(truth - target) < 1 * DEG), np.degrees(truth - target)
    q, q_ref = np.array([r["q_meas"] for r in rows]), np.array([r["q_ref"] for r in rows])
    assert np.all(np.abs(q - q_ref) < 3 * DEG)          # inside the path tolerance all along
    assert arm.lost_frames == 0


def test_host_planned_multi_segment_reach(board, arm):
    ex = Exo3()
    # start the reach from a reference the host knows exactly: a joint move there first
    q_start = np.round(np.array(arm.next_telemetry(WALL)["q_ref"]) / DEG) * DEG
    arm.move(q_start.tolist(), duration=0)
    idle_after_motion(arm)
    p0 = ex.fk(q_start)
    plan = plan_reach(p0, p0 + np.array([0.008, 0.01, 0.0]))
    assert len(plan.segments) >= 2
    q_goal = np.polynomial.polynomial.polyval(1.0, plan.segments[-1][1].T)   # end of the last quintic
    drain(arm)
    assert arm.send_plan(plan) == len(plan.segments)
    rows = idle_after_motion(arm)
    last = rows[-1]
    assert last["faults"] == 0
    assert np.all(np.abs(np.array(last["q_meas"]) - q_goal) < 1 * DEG), np.degrees(last["q_meas"] - q_goal)
    hand = ex.fk(np.array(board.state()["q_deg"]) * DEG)
    assert np.linalg.norm(hand - ex.fk(q_goal)) < 0.005       # the real hand within 5 mm of the goal


@pytest.mark.parametrize("force", [20.0, -15.0])
def test_load_cells_read_through_the_hx711_lines(board, arm, force):
    """A force on the cuff travels plant -> HX711 bit stream -> bit-banged read -> N."""
    board.fault(f"force:{force}N")
    try:
        rows = collect(arm, lambda r: False, 0.3)           # 80 SPS: a new reading every 12.5 ms
        f = np.array(rows[-1]["force"])
        truth = np.array(board.state()["force_n"])
    finally:
        board.fault("force:0N")
    np.testing.assert_allclose(f, truth, atol=0.15)          # telemetry carries 0.1 N steps
    assert np.all(np.abs(f - force) < 1.0)
    assert board.stats()["cells"]["errors"] == 0


@pytest.mark.parametrize("rate", [100, 200])
def test_telemetry_at_the_configured_rate_without_loss(board, arm, rate):
    default = arm.param_get("telemetry_hz")
    tick_hz = arm.info()["tick_hz"]
    try:
        arm.param_set("telemetry_hz", rate)
        drain(arm)
        lost0, over0 = arm.lost_frames, arm.next_telemetry(WALL)["overruns"]
        rows = collect(arm, lambda r: False, 2.0)
        seqs = np.array([r["seq"] for r in rows])
        t = np.array([r["t_us"] for r in rows], dtype=float)
    finally:
        arm.param_set("telemetry_hz", default)
    assert np.all(np.diff(seqs) == 1), "a telemetry frame was lost or another frame came between"
    assert arm.lost_frames == lost0
    # frames on the board's tick grid at the requested rate
    measured = (len(t) - 1) / ((t[-1] - t[0]) * 1e-6)
    assert abs(measured - rate) < 0.01 * rate, measured
    assert np.all(np.abs(np.diff(t) - 1e6 / rate) <= 1e6 / tick_hz + 1), np.unique(np.diff(t))
    assert rows[-1]["overruns"] == over0                    # sending never delayed a tick


def test_hold_freezes_and_resume_completes(board, arm):
    q0 = np.array(arm.next_telemetry(WALL)["q_ref"])
    target = q0 + np.array([4.0, 0.0, 0.0]) * DEG           # servo joint, ~1.5 s
    arm.move(target.tolist(), duration=0)
    rows = collect(arm, lambda r: r["state"] == MOVING and abs(r["q_ref"][0] - q0[0]) > 1 * DEG, 5.0)
    arm.hold()
    held = collect(arm, lambda r: False, 0.6)
    frozen = [r for r in held if r["state"] == HOLDING]
    assert len(frozen) > 20
    refs = np.array([r["q_ref"] for r in frozen[2:]])
    assert np.ptp(refs, axis=0).max() <= 1e-4               # reference frozen (telemetry resolution)
    assert abs(refs[0][0] - target[0]) > 1 * DEG            # short of the goal
    assert np.all(np.abs(np.array(board.state()["q_deg"]) * DEG - refs[-1]) < 1 * DEG)
    arm.resume()
    last = idle_after_motion(arm)[-1]
    assert last["faults"] == 0
    assert np.all(np.abs(np.array(last["q_meas"]) - target) < 1 * DEG)


def test_stop_decelerates_smoothly_short_of_the_goal(board, arm):
    q0 = np.array(arm.next_telemetry(WALL)["q_ref"])
    target = q0 - np.array([4.0, 0.0, 0.0]) * DEG
    arm.move(target.tolist(), duration=0)
    collect(arm, lambda r: r["state"] == MOVING and abs(r["q_ref"][0] - q0[0]) > 1 * DEG, 5.0)
    arm.stop()
    rows = idle_after_motion(arm, 5.0)
    stopping = [r for r in rows if r["state"] == STOPPING]
    assert stopping, "STOP must pass through STOPPING"
    t = np.array([r["t_us"] for r in stopping]) * 1e-6
    assert t[-1] - t[0] <= arm.param_get("stop_time") + 0.05
    ref = np.array([r["q_ref"][0] for r in rows])
    assert np.all(np.diff(ref) <= 1e-4)                     # never turns back (moving negative)
    last = rows[-1]
    assert last["faults"] == 0 and abs(last["q_ref"][0] - target[0]) > 0.5 * DEG


def test_estop_cuts_the_drives_within_one_tick_and_latches(board, arm):
    tick_us = 1e6 / arm.info()["tick_hz"]
    q0 = np.array(arm.next_telemetry(WALL)["q_ref"])
    target = q0 + np.array([3.0, 1.0, 2.0]) * DEG
    arm.move(target.tolist(), duration=0)
    collect(arm, lambda r: r["state"] == MOVING and abs(r["q_ref"][0] - q0[0]) > 0.5 * DEG, 5.0)
    board.estop(True)
    rows = collect(arm, lambda r: r["state"] == FAULT, 2.0)
    assert rows[-1]["state"] == FAULT and "ESTOP" in P.fault_names(rows[-1]["faults"])
    s = board.state()
    assert s["drives_off"] and s["enable"] == 0
    assert 0 <= s["estop_latency_us"] <= tick_us, s["estop_latency_us"]   # from the pin edge to the last EN low
    # nothing moves while latched, even with the button released again
    board.estop(False)
    collect(arm, lambda r: False, 0.3)
    q_a = np.array(board.state()["q_deg"])
    with pytest.raises(Nak) as refused:
        arm.move(q0.tolist(), duration=0)
    assert refused.value.status_name == "BAD_STATE"
    rows = collect(arm, lambda r: False, 0.5)
    assert all(r["state"] == FAULT and "ESTOP" in P.fault_names(r["faults"]) for r in rows)
    assert all(r["u"] == [0, 0, 0] for r in rows)
    np.testing.assert_allclose(board.state()["q_deg"], q_a, atol=1e-3)
    # an explicit clear with the cause gone brings it back
    arm.clear()
    arm.wait_telemetry(lambda r: r["state"] == IDLE and r["faults"] == 0, WALL)
    arm.move(q0.tolist(), duration=0)
    assert idle_after_motion(arm)[-1]["faults"] == 0


def test_estop_held_refuses_clear(board, arm):
    board.estop(True)
    try:
        arm.wait_telemetry(lambda r: r["state"] == FAULT, WALL)
        with pytest.raises(Nak) as refused:
            arm.clear()
        assert refused.value.status_name == "FAULT_ACTIVE"
    finally:
        board.estop(False)
    collect(arm, lambda r: False, 0.1)
    arm.clear()
    arm.wait_telemetry(lambda r: r["state"] == IDLE, WALL)


def test_parameters_survive_a_reset_in_eeprom(tmp_path):
    ee = tmp_path / "eeprom.bin"
    with avrsim.start(speed=0, eeprom=ee) as b, Link(b.port, heartbeat=0.04) as lk:
        assert lk.info()["params_source_name"] == "BLANK"
        lk.param_set("telemetry_hz", 50)
        lk.param_set("kp", 3.5, joint=1)
        lk.params_save()
    image = ee.read_bytes()
    assert len(image) == 4096 and image[:4] != b"\xff" * 4
    with avrsim.start(speed=0, eeprom=ee) as b, Link(b.port, heartbeat=0.04) as lk:
        info = lk.info()
        assert info["params_source_name"] == "LOADED" and info["telemetry_hz"] == 50
        assert lk.param_get("kp", joint=1) == pytest.approx(3.5)
    bad = bytearray(image)
    bad[8] ^= 0x40                                         # one flipped bit in the blob
    ee.write_bytes(bytes(bad))
    with avrsim.start(speed=0, eeprom=ee) as b, Link(b.port, heartbeat=0.04) as lk:
        info = lk.info()
        assert info["params_source_name"] != "LOADED" and info["telemetry_hz"] == 100
        assert lk.param_get("kp", joint=1) == pytest.approx(2.0)


def test_hung_loop_is_reset_by_the_watchdog_and_reported():
    with avrsim.start(speed=0) as b, Link(b.port, heartbeat=0.04) as lk:
        lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        t_hang = b.hang()["t"]                       # the harness's own time of it
        deadline = time.monotonic() + WALL
        info = None
        while time.monotonic() < deadline:
            try:
                info = lk.hello(timeout=1.0)
                if "WATCHDOG" in info["reset_causes"]:
                    break
            except Exception:
                pass
        assert info is not None and "WATCHDOG" in info["reset_causes"], info
        # the 250 ms watchdog, counted from the hang in simulated time (how long the host's
        # polling took in it depends on how fast the simulator runs on this machine)
        assert 0.2 < b.stats()["reset_at"] - t_hang < 0.3
        tel = lk.wait_telemetry(lambda t: True, WALL)
        assert "WATCHDOG" in P.fault_names(tel["faults"])


def test_five_joint_build_drives_its_extra_slots():
    """The seed-001 build: joint 4 on OC4C and joint 5 on OC1B close the loop too."""
    with avrsim.start(speed=0, joints=5) as b, Link(b.port, heartbeat=0.04) as lk:
        patient(lk)
        info = lk.info()
        assert info["n_joints"] == 5
        assert [j["actuator"] for j in info["joints"]] == ["servo", "linear", "linear", "linear", "servo"]
        lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        drain(lk)
        q0 = np.array(lk.next_telemetry(WALL)["q_ref"])
        target = q0 + np.array([0.0, 0.0, 0.0, 3.0, 4.0]) * DEG
        lk.move(target.tolist(), duration=0)
        last = idle_after_motion(lk)[-1]
        assert last["faults"] == 0
        truth = np.array(b.state()["q_deg"]) * DEG
        assert np.all(np.abs(truth - target) < 1 * DEG), np.degrees(truth - target)


def test_commands_do_not_stall_the_control_tick():
    """A board move (analytic check), host segments (whole-segment check,
    which yields to due ticks at every step) and parameter changes (derived
    in core_rx, which yields between joints: in one piece, ~38k cycles, a tick
    waited up to half a period) leave no tick missed or late. Its own
    simulator: the harness's interval statistics cover the whole run."""
    with avrsim.start(speed=0, seed=7) as board, Link(board.port, heartbeat=0.04) as arm:
        patient(arm)
        arm.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        q0 = np.radians([-20.0, 30.0, 60.0])      # away from the limits the arm boots at
        arm.move(q0.tolist(), duration=0)
        idle_after_motion(arm, sim_s=60.0)
        over0 = arm.next_telemetry(WALL)["overruns"]
        arm.move((q0 + np.array([1.0, 0.5, 1.0]) * DEG).tolist(), duration=0)
        idle_after_motion(arm)
        p0 = Exo3().fk(q0 + np.array([1.0, 0.5, 1.0]) * DEG)
        plan = plan_reach(p0, p0 + np.array([0.006, 0.008, 0.0]))
        assert len(plan.segments) >= 2
        drain(arm)
        assert arm.send_plan(plan) == len(plan.segments)
        last = idle_after_motion(arm)[-1]
        assert last["faults"] == 0
        for i in range(30):        # live parameter changes at whatever phase of the period they land
            arm.param_set("telemetry_hz", 50 if i % 2 else 100)
            time.sleep(0.011)
        assert arm.next_telemetry(WALL)["overruns"] == over0, "ticks missed"
        assert board.stats()["tick_interval_cycles"]["max"] < 1.25 * 16e6 / arm.info()["tick_hz"]


def at_1khz(lk: Link) -> tuple[np.ndarray, int]:
    """tick_hz 1000 (the fastest 3 joints may choose) with 200 frames/s, the arm at
    rest away from its boot limits: that pose and the late-tick count there."""
    patient(lk).wait_telemetry(lambda t: t["state"] == IDLE, WALL)
    lk.param_set("tick_hz", 1000)
    lk.param_set("telemetry_hz", 200)
    q0 = np.radians([-20.0, 30.0, 60.0])
    lk.move(q0.tolist(), duration=0)
    idle_after_motion(lk, sim_s=60.0)
    return q0, lk.next_telemetry(WALL)["overruns"]


def test_a_1khz_tick_streams_segments_on_time():
    """At tick_hz 1000 (the fastest 3 joints may choose) the whole-segment
    checks of a streamed reach yield often enough that no tick is late by the
    4 periods that raise FAULT_OVERRUN (a stretch between yields took up to
    3.8 ms before; the reach was refused, the arm faulted)."""
    with avrsim.start(speed=0) as b, Link(b.port, heartbeat=0.04) as lk:
        _, over0 = at_1khz(lk)
        arm = Exo3()
        plan = plan_reach(arm.fk(np.array(lk.next_telemetry(WALL)["q_ref"])), arm.fk(np.radians([10, 40, 80])))
        assert len(plan.segments) >= 3
        drain(lk)
        assert lk.send_plan(plan) == len(plan.segments)
        last = idle_after_motion(lk, sim_s=60.0)[-1]
        assert last["faults"] == 0, P.fault_names(last["faults"])
        assert last["overruns"] - over0 <= 2, f"{last['overruns'] - over0} late ticks"


def test_a_1khz_tick_survives_a_move_back_at_speed():
    """At tick_hz 1000 a MOVE back while the arm moves at speed fits no single
    quintic: the board stops, then goes from rest. Built in one piece that took
    114k cycles, 7 periods, and the arm latched FAULT_OVERRUN; built between
    due ticks, the work still left ticks late (18 in 180 ticks, near the rule's
    20 in 200): a tick taken late now makes the work wait for the next one."""
    with avrsim.start(speed=0) as b, Link(b.port, heartbeat=0.04) as lk:
        q0, over0 = at_1khz(lk)
        lk.move((q0 + np.radians([8.0, 4.0, 8.0])).tolist(), duration=0)
        start = lk.wait_telemetry(lambda t: t["state"] == MOVING, WALL)
        lk.wait_telemetry(lambda t: t["t_us"] > start["t_us"] + 1e6, WALL)     # near its peak speed
        goal = q0 - np.radians([4.0, 2.0, 4.0])
        lk.move(goal.tolist(), duration=0)
        rows = idle_after_motion(lk, sim_s=60.0)
        assert rows[-1]["faults"] == 0, P.fault_names(rows[-1]["faults"])
        assert rows[-1]["overruns"] - over0 <= 2, f"{rows[-1]['overruns'] - over0} late ticks"
        assert np.abs(np.array(rows[-1]["q_ref"]) - goal).max() < 1e-3
        turned = [r for r in rows if r["state"] == MOVING]
        assert min(r["q_ref"][0] for r in turned) < q0[0] < max(r["q_ref"][0] for r in turned)


def test_real_time_pacing_and_duration():
    # Pacing holds the simulation back to real time: one simulated second
    # never ends in less wall time (free running, simavr does it in ~0.2 s).
    # No upper bound: a loaded machine may run it slower than real time.
    t0 = time.monotonic()
    with avrsim.start(speed=1.0, duration=1.0) as b:
        status = b.process.wait(WALL)
    wall = time.monotonic() - t0
    assert status == 0
    assert wall > 0.9, wall


def test_exo_sim_avr_prints_the_port_and_serves_until_stopped():
    p = subprocess.Popen([sys.executable, "-m", "exo.cli", "sim", "--avr", "--speed", "0"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = p.stdout.readline().strip()
        assert port.startswith("/dev/"), (port, p.stderr.read() if p.poll() is not None else "")
        with Link(port, heartbeat=0.04) as lk:
            assert lk.info()["n_joints"] == 3
        assert p.poll() is None
        p.send_signal(signal.SIGTERM)
        assert p.wait(WALL) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
