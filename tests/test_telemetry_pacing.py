"""Telemetry and replies on one line, through the whole C core: a tick that runs
in the yields of a request's work makes its telemetry frame but holds it until
the reply is queued, so the reply goes out first; the held frames follow it, in
the order of their ticks, and none is lost (up to the three a request holds)."""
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
    held = 0
    for start, k, now, inside in moving_requests(b, 6, 3):
        assert inside > 0
        after = b.inbox[k + 1:]
        during = [x for x in b.inbox[start:k] if x.name == "TELEMETRY"]
        assert not during, "a frame went ahead of the reply"
        made = [x for x in after if x.name == "TELEMETRY" and x["t_us"] <= now]
        # the frames of the ticks run in the work come right after the reply, in order
        assert [x.name for x in after[:len(made)]] == ["TELEMETRY"] * len(made)
        held += len(made)
    assert held > 0                           # some ticks in the work were due


@pytest.mark.parametrize("telemetry_hz", [100, 200])
def test_no_frame_is_lost_and_stamps_follow_the_ticks(m, telemetry_hz):
    """Every due tick's frame is sent once, in the order of the ticks, with ticks in
    every request's work; at telemetry_hz = tick_hz that is every tick."""
    b = board(m, telemetry_hz)
    t0, ticks0 = len(b.inbox), b.s.ticks
    inside = [r[3] for r in moving_requests(b, 8, 5)]
    assert 0 < max(inside) and max(inside) * telemetry_hz <= 3 * b.lib.settings.tick_hz   # at most 3 due
    frames = telemetry(b, t0)
    ticks = b.s.ticks - ticks0
    every = 200 // telemetry_hz
    assert abs(len(frames) - ticks / every) <= 1, (len(frames), ticks)
    stamps = np.array([x["t_us"] for x in frames])
    assert np.all(np.diff(stamps) == every * b.period), np.diff(stamps)
    seqs = np.array([x.seq for x in b.inbox[t0:]])
    assert np.all(np.diff(seqs) == 1)         # seq follows the wire: no gap, no reorder


def test_a_fourth_frame_held_in_one_request_is_dropped_and_counted(m):
    """Four due ticks in one request's work at telemetry_hz = tick_hz: three are held
    and sent, the fourth is dropped with its seq skipped (the host sees the gap) and
    counted in STATS tx_dropped."""
    b = board(m, 200)
    dropped0 = b.request("GET_STATS")["tx_dropped"]
    t0 = len(b.inbox)
    inside = [r[3] for r in moving_requests(b, 1, 3)]
    assert inside == [4]
    seqs = np.array([x.seq for x in b.inbox[t0:]])
    assert sorted(np.diff(seqs))[-1] == 2 and np.sum(np.diff(seqs) == 2) == 1
    assert b.request("GET_STATS")["tx_dropped"] == dropped0 + 1
