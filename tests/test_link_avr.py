"""The serial receive path of the real AVR firmware in simavr (protocol/README.md,
section 3): frames that arrive while the board works on a request wait in its
256-byte receive ring and are all answered; frames sent faster than the board
handles them, once the ring is full, are lost and each counted once in
STATS.rx_overflow and in no other counter. Waits are on the board's replies,
never on wall-clock timing."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from conftest import require_avr_toolchain  # noqa: E402

pytestmark = pytest.mark.avr
require_avr_toolchain()

from exo import avrsim                       # noqa: E402
from exo import protocol as P                # noqa: E402
from exo.link import Link                    # noqa: E402

IDLE = 1
WALL = 60.0
RING = 256                    # bytes: firmware/board/board_uart.c RX_RING


class Replies:
    """Every ACK/NAK/STATS/PARAM_VALUE the board sends, in order."""

    def __init__(self, link: Link) -> None:
        self.got: list[P.Message] = []
        self.cond = threading.Condition()
        link.on_frame(self._on)

    def _on(self, fr, _t) -> None:
        if fr is not None and fr.version == P.VERSION and fr.type in (0x82, 0x83, 0x84, 0x87):
            with self.cond:
                self.got.append(P.decode(fr, 3))
                self.cond.notify_all()

    def wait_for(self, seq: int, timeout: float = WALL) -> P.Message:
        end = time.monotonic() + timeout
        with self.cond:
            while True:
                hit = [m for m in self.got if m["req_seq"] == seq]
                if hit:
                    return hit[0]
                left = end - time.monotonic()
                assert left > 0, f"no reply to seq {seq}"
                self.cond.wait(left)

    def of(self, seqs) -> list[P.Message]:
        with self.cond:
            return [m for m in self.got if m["req_seq"] in seqs]


def frame(name: str, seq: int, **fields) -> bytes:
    return b"\x00" + P.encode(name, seq=seq, n_joints=3, **fields)   # as exo.link sends it


@pytest.fixture(scope="module")
def board():
    # no heartbeats: every frame on the line is one the test sent and counts
    with avrsim.start(speed=0, seed=11) as b, Link(b.port, heartbeat=None) as lk:
        lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        lk.param_set("host_timeout_ms", 0)
        yield b, lk, Replies(lk)


def rest_q(lk: Link) -> list[float]:
    lk.stop()
    return list(lk.wait_telemetry(lambda t: t["state"] == IDLE and t["queue_depth"] == 0, WALL)["q_ref"])


def test_frames_back_to_back_are_all_answered(board):
    b, lk, rep = board
    q0 = rest_q(lk)
    before = lk.stats()
    seg = dict(duration=1.0, c=[[q, 0, 0, 0, 0, 0] for q in q0])
    # three SEGMENTs in one write: 255 bytes, the ring's worth, arrive while the
    # board checks the first; then short requests of every kind, back to back
    burst = [frame("SEGMENT", 3000 + k, **seg) for k in range(3)]
    assert sum(map(len, burst)) <= RING - 1
    lk.send_raw(b"".join(burst))
    rep.wait_for(3002)
    mixed = [frame("GET_STATS", 3010), frame("PARAM_GET", 3011, param=P.PARAMS["stop_time"]["id"], joint=255),
             frame("HEARTBEAT", 3012), frame("SEGMENT", 3013, **seg), frame("START", 3014),
             frame("HOLD", 3015), frame("RESUME", 3016), frame("STOP", 3017)]
    lk.send_raw(b"".join(mixed))
    rep.wait_for(3017)
    got = rep.of(range(3000, 3020))
    assert [m["req_seq"] for m in got] == [3000, 3001, 3002, 3010, 3011, 3013, 3014, 3015, 3016, 3017]
    assert all(m.name != "NAK" for m in got), [(m.name, m.fields) for m in got]
    after = lk.stats()
    for k in ("rx_overflow", "rx_garbage", "rx_bad_crc", "rx_truncated", "rx_oversize"):
        assert after[k] == before[k], k
    assert after["rx_frames"] - before["rx_frames"] >= 3 + len(mixed) + 1


@pytest.mark.parametrize("mix,lead", [("moves", b"\x00"), ("mixed", b"\x00"), ("mixed", b"")])
def test_frames_sent_faster_than_handled_are_counted_once(board, mix, lead):
    """lead: the host's delimiter before each frame (exo.link sends one; another
    implementation may not, and then a lost delimiter merges two frames)."""
    b, lk, rep = board
    q0 = np.array(rest_q(lk))
    with rep.cond:
        rep.got.clear()                               # seqs repeat across the cases
    before = lk.stats()
    # MOVEs take the board longer to plan than their 25 bytes take on the line:
    # sent back to back they pile up until the ring is full (mixed: every third
    # frame a GET_STATS or a SEGMENT in turn, the rest MOVEs)
    n = 60
    seqs = range(4000, 4000 + n)
    frames = []
    for k, s in enumerate(seqs):
        q = list(map(float, q0 + 0.04 * (-1) ** k))
        if mix == "mixed" and k % 3 == 1 and k % 2 == 0:
            frames.append(P.encode("GET_STATS", seq=s))
        elif mix == "mixed" and k % 3 == 1:
            frames.append(P.encode("SEGMENT", seq=s, n_joints=3, duration=1.0, c=[[x, 0, 0, 0, 0, 0] for x in q]))
        else:
            frames.append(P.encode("MOVE", seq=s, n_joints=3, duration=0.0, q=q))
    wire = b"".join(lead + f for f in frames)
    lk.send_raw(wire)
    # the burst takes well under 1 s of line time; on the board's clock 3 s
    # later it is long handled, and a request then is answered as usual
    t0 = lk.last_telemetry["t_us"]
    assert len(wire) / 11_520 < 1.0
    lk.wait_telemetry(lambda t: t["t_us"] - t0 > 3_000_000, WALL)
    stats = lk.stats()
    answered = [m["req_seq"] for m in rep.of(seqs)]
    assert answered == sorted(answered)
    lost = stats["rx_overflow"] - before["rx_overflow"]
    assert lost >= 1 and len(answered) < n
    # every frame answered or counted lost, once, and never also as a damaged chunk
    assert len(answered) + lost == n
    for k in ("rx_garbage", "rx_bad_crc", "rx_truncated", "rx_oversize"):
        assert stats[k] == before[k], k
    rest_q(lk)
