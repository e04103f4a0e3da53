"""Rules of protocol/README.md that the core settles (tests/test_protocol_rules.py),
played again on both boards over their serial line: the native simulator and
the real AVR firmware in simavr answer alike. Waits are on the board's replies
and telemetry, never on wall-clock timing."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from exo import protocol as P
from exo.link import Link, Nak

IDLE, MOVING, STOPPING = 1, 2, 4
WALL = 60.0


def raw_frame(type_id: int, seq: int, payload: bytes, version: int = P.VERSION) -> bytes:
    raw = bytes([version, type_id, seq & 0xFF, seq >> 8]) + payload
    crc = P.crc16(raw)
    return b"\x00" + P.cobs_encode(raw + bytes([crc & 0xFF, crc >> 8])) + b"\x00"


@pytest.fixture(scope="module", params=[pytest.param("native", marks=pytest.mark.sim),
                                        pytest.param("avr", marks=pytest.mark.avr)])
def link(request):
    if request.param == "avr":
        from conftest import require_avr_toolchain
        require_avr_toolchain()
        from exo import avrsim
        ctx = avrsim.start(speed=0, seed=5)
    else:
        from exo import sim
        ctx = sim.start(speed=20.0)
    with ctx as b, Link(b.port, heartbeat=0.04) as lk:
        lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        lk.param_set("host_timeout_ms", 5000)
        yield lk


def nak_to(lk: Link, wire: bytes, seq: int) -> P.Message:
    got: list[P.Message] = []
    done = threading.Event()

    def on(fr, _t):
        if fr is not None and fr.type == P.MSG["NAK"] and int.from_bytes(fr.payload[:2], "little") == seq:
            got.append(P.decode(fr, lk.n_joints))
            done.set()
    off = lk.on_frame(on)
    try:
        lk.send_raw(wire)
        assert done.wait(WALL), f"no NAK to seq {seq}"
    finally:
        off()
    return got[0]


def test_heartbeat_naks_and_counters(link):
    before = link.stats()
    r = nak_to(link, raw_frame(P.MSG["HEARTBEAT"], 5001, b"\x01"), 5001)
    assert r["status"] == P.ST["BAD_LENGTH"]
    r = nak_to(link, raw_frame(P.MSG["HEARTBEAT"], 5002, b"", version=P.VERSION + 1), 5002)
    assert r["status"] == P.ST["VERSION"]
    r = nak_to(link, raw_frame(0x3F, 5003, b"", version=P.VERSION + 1), 5003)
    assert r["status"] == P.ST["VERSION"]
    s = link.stats()
    assert s["rx_bad_version"] - before["rx_bad_version"] == 2
    assert s["rx_unknown_type"] == before["rx_unknown_type"]
    assert s["rx_bad_length"] - before["rx_bad_length"] == 1
    assert s["rx_overflow"] == 0


def test_start_on_a_queue_that_ends_moving_stops_by_itself(link):
    tel = link.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
    q0 = np.array(tel["q_ref"])
    d = 0.004
    assert link.segment(1.0, [[q, 0, 0, d, -d / 2, 0] for q in q0]).name == "ACK"
    assert link.start().name == "ACK"
    seen = []
    link.wait_telemetry(lambda t: seen.append(t["state"]) or (t["state"] == IDLE and STOPPING in seen), WALL)
    assert MOVING in seen and seen.index(STOPPING) > seen.index(MOVING)
    with pytest.raises(Nak) as e:
        link.start()                                   # nothing queued any more
    assert e.value.status == P.ST["BAD_STATE"]


def test_tau_zero_is_one_period_before_the_moving_event(link):
    """Telemetry's q_ref follows the segment with tau = 0 one tick period before
    the STATE MOVING event's t_us, and not a period earlier or later."""
    info = link.info()
    period_us = round(1e6 / info["tick_hz"])
    tel = link.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
    q0 = np.array(tel["q_ref"])
    j = int(np.argmax([jt["v_max"] for jt in info["joints"]]))
    jt = info["joints"][j]
    T = 1.0
    d = 0.8 * jt["v_max"] * T / 1.875
    d = d if q0[j] + d < jt["q_max"] - 0.01 else -d
    c = [[q, 0, 0, 0, 0, 0] for q in q0]
    c[j] = [q0[j], 0, 0, 10 * d, -15 * d, 6 * d]
    while not link.events.empty():
        link.events.get_nowait()
    rows = []
    off = link.subscribe(lambda t: rows.append((t["t_us"], t["q_ref"][j])))
    try:
        assert link.segment(T, c).name == "ACK"
        assert link.start().name == "ACK"
        seen = []
        link.wait_telemetry(lambda t: seen.append(t["state"]) or (t["state"] == IDLE and MOVING in seen), WALL)
    finally:
        off()
    moving = []
    while not link.events.empty():
        ev = link.events.get_nowait()
        if ev["kind"] == 3 and ev["detail"] == MOVING:
            moving.append(ev["t_us"])
    assert len(moving) == 1

    def rms(tau0_us):
        err = []
        for t, q in rows:
            tau = (t - tau0_us) * 1e-6 / T
            if 0 < tau < 1:
                err.append(q - (q0[j] + d * (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)))
        assert len(err) > 50
        return float(np.sqrt(np.mean(np.square(err))))

    doc = moving[0] - period_us
    errors = {k: rms(doc + k * period_us) for k in (-1, 0, 1)}
    assert errors[0] < 1e-4 and errors[0] < errors[-1] and errors[0] < errors[1], errors
