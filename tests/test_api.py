"""exo.api against the native simulator: connect, status, telemetry, move and reach
with progress, wait, streaming with debounce, logs, faults in words, leaving on
an exception stops the arm, and the README's script runs as printed."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import exo
from exo import link, sim
from exo import protocol as P
from exo.api import FaultError, Refused, Unreachable, connect
from conftest import SIM_SPEED

ROOT = Path(__file__).resolve().parent.parent
SPEED = SIM_SPEED      # arm_sim (conftest.py) runs at this speed


@pytest.fixture
def arm(arm_sim):
    with exo.connect(arm_sim.port) as a:
        yield a


def test_connect_info_status_and_clock(arm, arm_sim):
    assert arm.n == 3 and arm.spec.names == ("shoulder_rotation", "shoulder_elevation", "elbow_flexion")
    assert arm.info["protocol"] == P.VERSION and arm.info["n_joints"] == 3
    assert arm.clock.rate == pytest.approx(SPEED, rel=0.25)
    st = arm.status()
    assert st.state == "IDLE" and st.faults == [] and st.q.shape == (3,)
    assert np.allclose(st.hand, arm.kin.fk(st.q))
    d = st.to_dict()
    assert json.loads(json.dumps(d))["state"] == "IDLE"


def test_host_timeout_scaled_on_a_fast_simulator_and_restored(arm_sim):
    with connect(arm_sim.port) as a:
        assert a.param("host_timeout_ms") > 500 * SPEED * 0.7
        assert any("host_timeout_ms" in n for n in a.notes)
    with link.Link(arm_sim.port, heartbeat=0.01) as raw:
        assert raw.param_get("host_timeout_ms") == 500       # the board's own value again
    with connect(arm_sim.port, scale_host_timeout=False) as a:
        assert a.param("host_timeout_ms") == 500 and a.notes == []


def test_telemetry_iterator_yields_new_frames(arm):
    frames = []
    for tel in arm.telemetry(timeout=2.0):
        frames.append(tel)
        if len(frames) == 30:
            break
    seq = np.array([f["seq"] for f in frames])
    t_us = np.array([f["t_us"] for f in frames])
    assert np.all(np.diff(seq) >= 1) and np.all(np.diff(t_us) > 0)
    assert set(frames[0]) >= {"q_meas", "q_ref", "u", "force", "state", "faults", "queue_depth"}


def test_move_with_progress_and_log(arm, tmp_path):
    seen = []
    target = arm.q_ref + np.radians([6.0, -3.0, 5.0])
    with arm.log(tmp_path / "m.csv", note="api test") as lg:
        res = arm.move(target, duration=12.0, progress=seen.append)
    assert res.completed and np.allclose(res.q_ref, target, atol=2e-4)
    assert res.hand_error < 3e-3 and res.lost_frames == 0
    assert len(seen) > 6                                     # 12 board s = 0.6 wall s, every 0.05 s
    frac = [p.fraction for p in seen]
    assert frac[0] < 0.2 and frac[-1] > 0.8 and all(b >= a for a, b in zip(frac, frac[1:]))
    assert seen[len(seen) // 2].error.shape == (3,)
    n = lg.frames
    time.sleep(0.1)
    assert lg.frames == n                                    # closed with the block
    side = json.loads((tmp_path / "m.json").read_text())
    assert side["meta"]["note"] == "api test" and side["motions"][0]["kind"] == "move"
    assert side["frames"] == n > 50


def test_move_without_waiting_then_wait(arm):
    target = arm.q_ref + np.radians([-4.0, 2.0, 0.0])
    motion = arm.move(target, wait=False)
    assert arm.latest()["state"] in (2, 1)
    res = arm.wait(motion)
    assert res.completed and res.duration == pytest.approx(motion.duration, abs=0.05)


def test_reach_spline_and_paper(arm):
    p0 = arm.kin.fk(arm.q_ref)
    goal = p0 + np.array([0.02, -0.03, 0.015])
    res = arm.reach(goal)
    assert res.completed and np.linalg.norm(arm.kin.fk(res.q_ref) - goal) < 2e-4
    plan = arm.plan_reach(p0, method="paper")
    assert plan.info["method"] == "paper" and len(plan.segments) == 3      # bridged at both ends
    assert 1e-5 < plan.info["paper_start_miss"] < 5e-3
    back = arm.reach(p0, method="paper")
    assert back.completed and np.linalg.norm(arm.kin.fk(back.q_ref) - p0) < 2e-4


def test_refusals_before_sending(arm):
    q_before = arm.q_ref
    with pytest.raises(Unreachable, match="outside its limits"):
        arm.move([2.0, 0.5, 0.5])
    with pytest.raises(Unreachable, match="unreachable"):
        arm.reach([1.0, 1.0, 1.0])
    with pytest.raises(Unreachable, match="too short"):
        arm.move(q_before + 0.2, duration=0.5)
    with pytest.raises(Refused, match="BAD_STATE"):
        arm.resume()                                 # nothing held
    assert np.allclose(arm.q_ref, q_before) and arm.status().state == "IDLE"


def test_streamer_debounces_and_skips(arm):
    here = arm.q_ref
    reports = []
    s = arm.streamer(min_interval=0.4, on_target=reports.append)
    s.target({"q": (here + np.radians([3, 1, 2])).tolist()})    # sent at once
    time.sleep(0.05)
    s.target({"q": (here + np.radians([5, 1, 2])).tolist()})    # replaced by the next, within 0.4 s
    s.target({"p": [1.0, 1.0, 1.0]})                            # unreachable: skipped, never sent
    s.target({"q_deg": list(np.degrees(here) + [-4, -1, 3])})  # the newest wins
    s.close()
    assert [t.status for t in s.targets] == ["sent", "superseded", "skipped", "sent"]
    assert "unreachable" in s.targets[2].reason
    assert np.allclose(arm.q_ref, here + np.radians([-4, -1, 3]), atol=2e-4)
    assert {t.index for t in reports} == {0, 1, 2, 3}


def test_fault_error_names_joint_value_and_bound():
    with sim.start(speed=4.0, faults=["encoder3:rail@5s"]) as h:
        with connect(h.port) as a:
            with pytest.raises(FaultError) as e:
                a.move(a.q_ref + np.radians([0, 5, -10]))
            err = e.value
            assert err.faults and "ENC_RAIL" in err.faults
            ev = err.events[0]
            assert ev["kind"] == 2 and ev["detail"] == 16 and ev["joint"] == 2 and "joint 3 (elbow_flexion)" in str(err)
            assert "counts" in str(err) and "clear" in str(err)
            assert a.status().state == "FAULT" and "ENC_RAIL" in a.status().fault
            with pytest.raises(FaultError, match="latched"):
                a.move(a.q_ref)                          # nothing moves while latched


def test_leaving_on_an_exception_stops_the_arm(arm_sim):
    def interrupt(p):
        if p.elapsed > 10.0:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        with connect(arm_sim.port) as a:
            start = a.q_ref
            target = start + np.radians([10, 5, -10])
            a.move(target, duration=60.0, progress=interrupt)
    with connect(arm_sim.port) as a:
        st = a.status()
        assert st.state == "IDLE" and st.faults == []
        moved = np.abs(st.q_ref - start)
        assert moved.max() > 1e-3 and np.abs(st.q_ref - target).max() > np.radians(5)


def test_readme_script_runs_against_exo_sim(arm_sim, tmp_path):
    text = (ROOT / "README.md").read_text()
    m = re.search(r"<!-- api-example -->\s*```python\n(.*?)```", text, re.S)
    assert m, "README.md has no api-example block"
    script = m.group(1)
    assert len(script.strip().splitlines()) <= 12
    env = dict(os.environ, EXO_PORT=arm_sim.port)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path,
                       env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip()


def test_spline_stream_skips_a_replan_no_duration_makes_feasible(arm):
    """From rest, a hand target whose replan cannot fit the asked duration is
    skipped with the planner's reason (waiting changes nothing), and close()
    returns instead of retrying for ever."""
    p0 = arm.kin.fk(arm.q_ref)
    s = arm.streamer(method="spline", duration=0.05)     # far too short for 5 cm
    s.target({"p": (p0 + [0.05, 0.0, 0.0]).tolist()})
    done = threading.Thread(target=s.close, daemon=True)
    done.start()
    done.join(60)
    assert not done.is_alive(), "close() never returned"
    assert [t.status for t in s.targets] == ["skipped"]
    assert "shortest" in s.targets[0].reason or "speed" in s.targets[0].reason, s.targets[0].reason
    assert arm.status().state == "IDLE"
