"""The board's planning latency and its receive path on the real firmware in simavr: requests
answered within bounds taken from the harness's cycle counter (the UART trace: every byte with
its CPU cycle), so they hold however loaded the machine is; frames that arrive while the board
checks a segment are not lost."""
from __future__ import annotations


import numpy as np
import pytest

from conftest import require_avr_toolchain  # noqa: E402

pytestmark = pytest.mark.avr
require_avr_toolchain()

from exo import avrsim                       # noqa: E402
from exo import protocol as P                # noqa: E402
from exo.kinematics import Exo3              # noqa: E402
from exo.link import Link                    # noqa: E402
from exo.planning import plan_reach          # noqa: E402

IDLE, MOVING = 1, 2
WALL = 60.0
SEGMENT_WORST_MS = 10.0       # request's last byte to the ACK's first byte (issue 18's target)
MOVE_FROM_REST_WORST_MS = 10.0


def test_back_to_back_segments_all_answered_in_time(tmp_path):
    """Three SEGMENTs written in one go (each arrives while the board checks the one before):
    three ACKs, no frame lost or corrupted, each within SEGMENT_WORST_MS of board time; then a MOVE
    from rest within its bound."""
    trace = tmp_path / "trace.txt"
    arm = Exo3()
    with avrsim.start(speed=0, seed=5, trace=trace) as board, Link(board.port, heartbeat=0.04) as lk:
        lk.param_set("host_timeout_ms", 5000)
        t = lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        q = np.array(t["q_ref"])
        q0 = q + np.radians([-20, 30, 60]) - q        # a pose away from the limits
        lk.move(q0.tolist())
        lk.wait_telemetry(lambda t: t["state"] == MOVING, WALL)
        lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        q0 = np.array(lk.wait_telemetry(lambda t: True, WALL)["q_ref"])
        plan = plan_reach(arm.fk(q0), arm.fk(np.radians([10, 40, 80])))
        assert len(plan.segments) >= 3
        before = lk.stats()
        wire = b"".join(b"\x00" + P.encode("SEGMENT", seq=60000 + i, duration=float(d),
                                           c=[[float(x) for x in row] for row in c])
                        for i, (d, c) in enumerate(plan.segments[:3]))
        lk.send_raw(wire)
        deadline = lk.next_telemetry(WALL)["t_us"] + 2_000_000
        while lk.next_telemetry(WALL)["t_us"] < deadline:    # two board seconds for the answers
            pass
        after = lk.stats()
        lk.stop()
        lk.move(q0.tolist())                                  # at rest: a MOVE from rest
        board.command("quit")
    got = [r for r in avrsim.trace_replies(trace) if r[1] in ("ACK", "NAK")]
    seg = [r for r in got if r[0] == "SEGMENT"]
    assert [r[1] for r in seg] == ["ACK"] * 3, seg
    for k in ("rx_bad_crc", "rx_garbage", "rx_truncated", "rx_oversize"):
        assert after[k] == before[k], (k, before[k], after[k])
    assert max(r[2] for r in seg) <= SEGMENT_WORST_MS, seg
    moves = [r for r in got if r[0] == "MOVE"]
    assert moves and all(r[1] == "ACK" for r in moves)
    assert moves[-1][2] <= MOVE_FROM_REST_WORST_MS, moves
