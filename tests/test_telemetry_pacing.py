"""Telemetry and replies on one line, through the whole C core: ticks that run
in the yields of a request's work owe their telemetry frame instead of queueing
it ahead of the reply, so the reply goes out first and every frame after it
shows a tick that ran after it. Owed frames go out one a tick afterwards: at the
default rates (telemetry every other tick) none is lost; where every tick is
due, the owed ones are skipped, never sent late out of order."""
import numpy as np
import pytest

from exo import protocol as P

from cbuild import load_core
from protocol_harness import Board, MOVING


@pytest.fixture(scope="module")
def m():
    return load_core()


def board(m, telemetry_hz: int) -> Board:
    m.lib.persist_ram_erase()
    m.lib.persist_ram_fail_writes(0)
    b = Board(m)
    b.hello()
    assert b.request("PARAM_SET", param=P.param_id("telemetry_hz"), joint=P.NO_JOINT, value=telemetry_hz).name == "ACK"
    return b


def moving_requests(b: Board, rounds: int, every: int) -> list[tuple[int, int, int, int]]:
    """While the arm moves, MOVEs to new targets whose builds run ticks in their
    yields: for each, (first inbox index of the request's output, index of its
    reply, board time of the last tick that ran before the reply, ticks that ran
    inside it)."""
    q0 = b.qref()
    targets = [q0 + d for d in ([0.03, -0.02, 0.025], [0.05, -0.03, 0.04])]
    assert b.request("MOVE", duration=0.0, q=list(targets[0])).name == "ACK"
    b.tick(10)
    out = []
    for i in range(rounds):
        assert b.s.state == MOVING
        start, ticks = len(b.inbox), b.s.ticks
        r = b.request_ticking("MOVE", every=every, duration=0.0, q=list(targets[(i + 1) % 2]))
        assert r.name == "ACK"
        k = next(i for i in range(start, len(b.inbox)) if b.inbox[i] is r)
        out.append((start, k, b.s.now_us, b.s.ticks - ticks))
        b.tick(4 + i % 4)                   # time for owed frames to go out
    return out


def telemetry(b: Board, since: int = 0) -> list:
    return [x for x in b.inbox[since:] if x.name == "TELEMETRY"]


@pytest.mark.parametrize("telemetry_hz", [100, 200])
def test_replies_go_before_telemetry_of_ticks_run_during_their_work(m, telemetry_hz):
    b = board(m, telemetry_hz)
    for start, k, now, inside in moving_requests(b, 6, 3):
        assert inside > 0
        during = b.inbox[start:k]
        assert not [x for x in during if x.name == "TELEMETRY"], "a frame went ahead of the reply"
        after = telemetry(b, k + 1)
        assert after and after[0]["t_us"] > now, "the first frame after the reply shows a tick before it"


def test_owed_frames_are_sent_later_at_the_default_rates(m):
    """Telemetry at 100 Hz on a 200 Hz tick: one frame per two ticks over the run,
    with ticks in every request's work, and the stamps strictly increasing."""
    b = board(m, 100)
    t0 = len(b.inbox)
    ticks0 = b.s.ticks
    inside = [r[3] for r in moving_requests(b, 8, 8)]
    assert 0 < max(inside) <= 3             # at most two frames owed at a time
    b.tick(4)                               # owed frames catch up, one a tick
    frames = telemetry(b, t0)
    ticks = b.s.ticks - ticks0
    assert abs(len(frames) - ticks / 2) <= 1, (len(frames), ticks)
    stamps = np.array([x["t_us"] for x in frames])
    assert np.all(np.diff(stamps) > 0)


def test_where_every_tick_is_due_the_owed_frames_are_skipped(m):
    """Telemetry at the tick rate: no tick is free to catch up, so a frame owed
    is skipped, not sent twice or out of order; frames of ticks outside the
    requests' work all go out."""
    b = board(m, 200)
    t0 = len(b.inbox)
    ticks0 = b.s.ticks
    inside = sum(r[3] for r in moving_requests(b, 8, 3))
    frames = telemetry(b, t0)
    ticks = b.s.ticks - ticks0
    stamps = np.array([x["t_us"] for x in frames])
    assert np.all(np.diff(stamps) > 0)
    assert len(frames) == ticks - inside, (len(frames), ticks, inside)
