"""The rules protocol/README.md states, each checked against the C core behind its
byte pipe (or against the table): frame sizes and worked examples, HEARTBEAT's
answers, counters that count a frame once, max_payload, a later fault's own
event, START on a queue that ends moving, when tau = 0 falls, which refusal
wins, NAK.joint for parameters, what the retry memory covers, the outcomes of
START / RESUME / CLEAR / HOLD / STOP in each state, and the layout id's recipe.
Where the document gives a number or a table, the test reads it from there."""
import binascii
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from cbuild import load_core
from exo import protocol as P
from exo import protocol_table as T
from protocol_harness import Board, FAULT, HOLDING, IDLE, MOVING, N, STOPPING

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "protocol" / "README.md").read_text()
TABLE = json.loads((ROOT / "protocol" / "messages.json").read_text())
ST = P.ST
ESTOP, FORCE = 1, 1024
EV_FAULT, EV_STATE = 2, 3
STATE_NAMES = ["DISABLED", "IDLE", "MOVING", "HOLDING", "STOPPING", "FAULT"]


@pytest.fixture(scope="module")
def m():
    return load_core()


@pytest.fixture
def board(m):
    m.lib.persist_ram_erase()
    return Board(m)


@pytest.fixture
def ready(board):
    board.hello()
    return board


def section(title: str) -> str:
    start = DOC.index(title)
    nxt = DOC.find("\n## ", start + 1)
    return DOC[start:nxt if nxt > 0 else None]


def flat(text: str) -> str:
    return re.sub(r"\s+", " ", text)


def rest_to_rest(q0, q1, T):
    return dict(duration=T, c=[[a, 0, 0, 10 * (b - a), -15 * (b - a), 6 * (b - a)] for a, b in zip(q0, q1)])


def still(q, T=1.0):
    return dict(duration=T, c=[[float(x), 0, 0, 0, 0, 0] for x in q])


def raw_frame(type_id: int, seq: int, payload: bytes, version: int = P.VERSION) -> bytes:
    """A frame of any payload length (the host encoder refuses what the board must drop)."""
    raw = bytes([version, type_id, seq & 0xFF, seq >> 8]) + payload
    crc = P.crc16(raw)
    return b"\x00" + P.cobs_encode(raw + bytes([crc & 0xFF, crc >> 8])) + b"\x00"


def replies(got):
    return [r for r in got if r.name not in ("TELEMETRY", "EVENT")]


# ------------------------------------------------------------ the document's numbers

def test_request_frame_sizes_in_section_3_match_the_table():
    text = flat(section("## 3. Requests"))
    m = re.search(r"at most (\d+) bytes on the wire for 3 joints \((\w+); (\d+) for 5; SEGMENT (\d+) and (\d+)\), "
                  r"its trailing delimiter included, plus its leading delimiter", text)
    assert m, "section 3 no longer states the request frame sizes"
    most3, name, most5, seg3, seg5 = int(m[1]), m[2], int(m[3]), int(m[4]), int(m[5])
    requests = [s for s in P.MESSAGES.values() if s.dir == "host"]
    assert most3 == max(P.wire_len(s.name, 3) for s in requests) == P.wire_len(name, 3)
    assert most5 == max(P.wire_len(s.name, 5) for s in requests) == P.wire_len(name, 5)
    assert (seg3, seg5) == (P.wire_len("SEGMENT", 3), P.wire_len("SEGMENT", 5))
    # the receive ring's claim: one request with both delimiters
    ring = re.search(r"one request \(at most (\d+) bytes with both delimiters\)", text)
    assert ring and int(ring[1]) == most5 + 1


def test_worked_examples_in_section_2_encode_as_shown():
    block = section("## 2. Frames").split("Worked examples (hex):")[1].split("```")[1]
    raws = re.findall(r"raw ([0-9A-F |]+)\n", block)
    wires = re.findall(r"wire ([0-9A-F ]+)\n", block)
    assert len(raws) == len(wires) == 3
    built = [P.encode("HELLO", seq=0),
             P.encode("ACK", seq=0x0102, req_seq=0x0304, req_type=8, queue_free=5),
             P.encode("MOVE", seq=1, n_joints=3, duration=2.0, q=[0, 0.5, 1.0])]
    for r, w, b in zip(raws, wires, built):
        raw = bytes.fromhex(r.replace("|", ""))
        wire = bytes.fromhex(w)
        assert raw[0] == P.VERSION
        assert P.crc16(raw[:-2]) == int.from_bytes(raw[-2:], "little")
        assert wire == P.cobs_encode(raw) + b"\x00" == b


def test_layout_id_follows_the_documented_recipe():
    sig = ";".join(f"{p['id']}:{p['name']}:{p['type']}:{1 if p['per_joint'] else 0}" for p in TABLE["params"])
    text = flat(section("## 7. Parameters"))
    head, tail = re.search(r"it begins `([^`]+)` and ends `([^`]+)`", text).groups()
    assert sig.startswith(head) and sig.endswith(tail)
    lid = binascii.crc_hqx(sig.encode(), 0xFFFF)
    assert lid == T.PARAMS_LAYOUT
    assert re.search(r"EEPROM blob layout id \(from the parameter list\): `0x([0-9A-F]{4})`", DOC)[1] == f"{lid:04X}"


def test_layout_id_changes_with_the_parameter_list(m, ready):
    """The id the board writes is the table's: a saved blob carries it at offset 2."""
    assert ready.request("PARAM_SAVE").name == "ACK"
    img = m.lib.persist_ram_image()
    assert int.from_bytes(bytes(ready.ffi.buffer(img, 4))[2:4], "little") == T.PARAMS_LAYOUT


# ------------------------------------------------------------ frames and counters

def test_heartbeat_unanswered_only_when_well_formed(ready):
    ready.now += 1000
    assert replies(ready.send(b"\x00" + P.encode("HEARTBEAT", seq=40))) == []
    assert ready.s.last_rx_us == ready.now
    r = replies(ready.send(raw_frame(P.MSG["HEARTBEAT"], 41, b"\x01")))
    assert len(r) == 1 and r[0].name == "NAK" and r[0]["status"] == ST["BAD_LENGTH"]
    fed = ready.s.last_rx_us
    ready.now += 1000
    r = replies(ready.send(raw_frame(P.MSG["HEARTBEAT"], 42, b"", version=P.VERSION + 1)))
    assert len(r) == 1 and r[0]["status"] == ST["VERSION"] and r[0]["req_seq"] == 42
    assert ready.s.last_rx_us == fed                  # another version does not feed the watchdog


def test_unknown_type_of_another_version_counts_once(ready):
    before = ready.request("GET_STATS").fields
    r = replies(ready.send(raw_frame(0x3F, 50, b"", version=P.VERSION + 1)))
    assert r[0]["status"] == ST["VERSION"]
    r = replies(ready.send(raw_frame(0x3F, 51, b"")))
    assert r[0]["status"] == ST["UNKNOWN_TYPE"]
    s = ready.request("GET_STATS").fields
    assert s["rx_bad_version"] - before["rx_bad_version"] == 1
    assert s["rx_unknown_type"] - before["rx_unknown_type"] == 1
    assert s["rx_overflow"] == 0                      # the core alone never loses a frame


def test_max_payload_is_what_the_receiver_takes_in(ready):
    info = ready.request("HELLO")
    assert info["max_payload"] == P.MAX_PAYLOAD == TABLE["max_payload"]
    before = ready.request("GET_STATS").fields
    r = replies(ready.send(raw_frame(P.MSG["SEGMENT"], 60, bytes(range(1, P.MAX_PAYLOAD + 1)))))
    assert r[0].name == "NAK" and r[0]["status"] == ST["BAD_LENGTH"]       # taken in, wrong length
    assert P.MESSAGES["SEGMENT"].payload_len(N) < P.MAX_PAYLOAD
    assert replies(ready.send(raw_frame(P.MSG["SEGMENT"], 61, bytes(range(1, P.MAX_PAYLOAD + 2))))) == []
    s = ready.request("GET_STATS").fields
    assert s["rx_oversize"] - before["rx_oversize"] == 1
    assert s["rx_bad_length"] - before["rx_bad_length"] == 1
    assert ready.lib.planner_depth() == 0


# ------------------------------------------------------------ faults and motion

def test_a_later_fault_gets_its_own_event(ready):
    ready.inbox.clear()
    ready.estop = 1
    ready.tick(2)
    first = ready.events(EV_FAULT)
    assert [e["detail"] for e in first] == [ESTOP] and first[0]["state"] == IDLE
    n_state = len(ready.events(EV_STATE))
    ready.lib.safety_raise(FORCE, 0xFF, 70.0, 50.0)
    ready.drain()
    later = ready.events(EV_FAULT)[-1]
    assert later["detail"] == FORCE and later["state"] == FAULT
    assert later["faults"] == ESTOP | FORCE and later["value"] == pytest.approx(70.0)
    assert len(ready.events(EV_STATE)) == n_state      # no STATE event: it was FAULT already
    ready.lib.safety_raise(FORCE, 0xFF, 80.0, 50.0)    # latched already: nothing new
    ready.drain()
    assert len(ready.events(EV_FAULT)) == 2


def test_start_accepts_a_queue_that_ends_moving_and_the_board_stops_by_itself(ready):
    q0 = ready.qref()
    d = 0.004                                          # rad: rest to a steady 0.006 rad/s at the end
    c = [[a, 0, 0, d, -d / 2, 0] for a in q0]         # q' (tau = 1) = 3d - 2d = d per duration
    assert ready.request("SEGMENT", duration=1.0, c=c).name == "ACK"
    r = ready.request("START")
    assert r.name == "ACK"
    states, qs = [], []
    for _ in range(400):
        ready.tick()
        states.append(ready.s.state)
        qs.append(ready.qref())
        if ready.s.state == IDLE and ready.lib.planner_depth() == 0:
            break
    assert MOVING in states and STOPPING in states and states[-1] == IDLE
    assert states.index(STOPPING) > states.index(MOVING)
    v = np.diff(np.array(qs), axis=0) / (ready.period * 1e-6)
    assert np.abs(np.diff(v, axis=0)).max() < 1e-3    # no step in speed where the stop joins
    assert np.abs(v[-1]).max() < 1e-6


def test_not_at_rest_is_never_sent():
    core = ROOT / "firmware" / "core"
    users = [p.name for p in core.glob("*.c") if "ST_NOT_AT_REST" in p.read_text()]
    assert users == []
    assert "not sent" in P.status_text(ST["NOT_AT_REST"])


@pytest.mark.parametrize("how", ["START", "MOVE"])
def test_tau_zero_is_one_period_before_the_moving_event(ready, how):
    q0 = ready.qref()
    q1 = q0 + 0.005
    T = 0.5
    ready.tick(3)
    if how == "START":
        assert ready.request("SEGMENT", **rest_to_rest(list(q0), list(q1), T)).name == "ACK"
        assert ready.request("START").name == "ACK"
    else:
        assert ready.request("MOVE", duration=T, q=list(q1)).name == "ACK"
    ready.inbox.clear()

    def ref(tau):
        return q0 + (q1 - q0) * (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)

    P_s = ready.period * 1e-6
    moving_at = None
    for k in range(1, 41):
        ready.tick()
        if moving_at is None:
            moving = [e for e in ready.events(EV_STATE) if e["detail"] == MOVING]
            assert len(moving) == 1, "the first tick after the request reports MOVING"
            moving_at = moving[0]["t_us"]
            assert moving_at == ready.now
        # tau counts from one period before the event's t_us
        tau = (ready.now - (moving_at - ready.period)) * 1e-6 / T
        assert tau == pytest.approx(k * P_s / T)
        assert np.allclose(ready.qref(), ref(tau), atol=2e-6, rtol=0), k
    # one tick either way would be told apart
    for off in (-1, 1):
        assert not np.allclose(ready.qref(), ref(tau + off * P_s / T), atol=2e-6, rtol=0)


# ------------------------------------------------------------ refusals

def test_which_refusal_wins(ready):
    lib = ready.lib
    q = ready.qref()
    hi = lib.joint_cfg[0].q_max + 0.2

    def nak(wire):
        r = replies(ready.send(wire))
        assert len(r) == 1 and r[0].name == "NAK"
        return P.status_name(r[0]["status"])

    assert nak(raw_frame(0x3F, 70, b"\x01", version=P.VERSION + 1)) == "VERSION"
    assert nak(raw_frame(0x3F, 71, b"\x01")) == "UNKNOWN_TYPE"
    # a SEGMENT one byte short and of NaN duration: the length first
    bad = P.encode_payload("SEGMENT", n_joints=N, duration=math.nan, **{"c": still(q)["c"]})
    assert nak(raw_frame(P.MSG["SEGMENT"], 72, bad[:-1])) == "BAD_LENGTH"
    # NaN duration and a coefficient off limits: the numbers first
    seg = rest_to_rest(list(q), [hi] + list(q[1:]), 60.0)
    assert nak(b"\x00" + P.encode("SEGMENT", seq=73, duration=math.nan, c=seg["c"])) == "NOT_FINITE"
    # off limits and not starting where the queue ends: LIMIT before DISCONTINUOUS
    elsewhere = list(q); elsewhere[1] += 0.05
    seg = rest_to_rest(elsewhere, [hi] + elsewhere[1:], 60.0)
    assert nak(b"\x00" + P.encode("SEGMENT", seq=74, **seg)) == "LIMIT"
    # a parameter: unknown id before a bad joint, a bad joint before the state
    assert nak(b"\x00" + P.encode("PARAM_SET", seq=75, param=99, joint=7, value=math.nan)) == "BAD_PARAM"
    for k in range(lib.planner_capacity()):
        assert ready.request("SEGMENT", **still(q, 5.0)).name == "ACK"
    # a full queue and a NaN duration: QUEUE_FULL first
    assert nak(b"\x00" + P.encode("SEGMENT", seq=76, **still(q, math.nan))) == "QUEUE_FULL"
    assert ready.request("START").name == "ACK"
    ready.tick(3)
    pid = P.PARAMS["v_max"]["id"]                      # not live: needs rest
    assert nak(b"\x00" + P.encode("PARAM_SET", seq=77, param=pid, joint=9, value=-1.0)) == "BAD_JOINT"
    assert nak(b"\x00" + P.encode("PARAM_SET", seq=78, param=pid, joint=0, value=math.nan)) == "BAD_STATE"
    # FAULT: the state before the numbers; the length before the state
    ready.estop = 1
    ready.tick(2)
    assert nak(b"\x00" + P.encode("MOVE", seq=79, duration=math.nan, q=[math.nan] * N)) == "BAD_STATE"
    assert nak(raw_frame(P.MSG["START"], 80, b"\x01")) == "BAD_LENGTH"


@pytest.mark.parametrize("req", ["PARAM_SET", "PARAM_GET"])
def test_nak_joint_of_parameter_refusals(ready, req):
    pid = {n: p["id"] for n, p in P.PARAMS.items()}

    def joint_of(param, joint, value=1.0):
        fields = dict(param=param, joint=joint)
        if req == "PARAM_SET":
            fields["value"] = value
        r = ready.request(req, **fields)
        assert r.name == "NAK"
        return P.status_name(r["status"]), r["joint"]

    assert joint_of(pid["stop_time"], 1) == ("BAD_JOINT", 1)           # a global one given a joint
    assert joint_of(pid["kp"], 7) == ("BAD_JOINT", 255)                # no such joint
    assert joint_of(pid["kp"], 255) == ("BAD_JOINT", 255)
    assert joint_of(99, 2) == ("BAD_PARAM", 2)
    if req == "PARAM_SET":
        assert joint_of(pid["kp"], 2, math.nan) == ("NOT_FINITE", 2)
        assert joint_of(pid["kp"], 1, 1e6) == ("PARAM_RANGE", 1)
        assert joint_of(pid["stop_time"], 255, 99.0) == ("PARAM_RANGE", 255)


# ------------------------------------------------------------ retries

def test_retry_memory_covers_the_last_acked_request_only(ready):
    q = ready.qref()
    dup0 = ready.request("GET_STATS")["rx_duplicate"]
    a = b"\x00" + P.encode("SEGMENT", seq=900, **still(q, 1.0))
    b = b"\x00" + P.encode("SEGMENT", seq=901, **still(q, 2.0))
    assert replies(ready.send(a))[0].name == "ACK"
    assert replies(ready.send(b))[0].name == "ACK"
    again = replies(ready.send(b))[0]                  # the last one: answered from memory
    assert again.name == "ACK" and again["queue_free"] == ready.lib.planner_capacity() - 2
    assert ready.lib.planner_depth() == 2
    replies(ready.send(a))                             # an earlier one: done again
    assert ready.lib.planner_depth() == 3
    # requests with no effect a repeat could double are answered afresh, not remembered
    for wire in (b"\x00" + P.encode("GET_STATS", seq=902),
                 b"\x00" + P.encode("PARAM_GET", seq=903, param=P.PARAMS["kp"]["id"], joint=0)):
        first, second = replies(ready.send(wire)), replies(ready.send(wire))
        assert first[0].name == second[0].name != "ACK"
    # a refused request is not remembered: its retry is evaluated again
    full = b"\x00" + P.encode("SEGMENT", seq=904, **still(q, 0.0))
    assert replies(ready.send(full))[0].name == replies(ready.send(full))[0].name == "NAK"
    # each covered request type: ACK again, not done again
    for k, (name, fields) in enumerate([("PARAM_SET", dict(param=P.PARAMS["kp"]["id"], joint=0, value=2.0)),
                                        ("HOLD", {}), ("STOP", {}), ("CLEAR", {})]):
        wire = b"\x00" + P.encode(name, seq=910 + k, n_joints=N, **fields)
        assert replies(ready.send(wire))[0].name == "ACK"
        before = ready.request("GET_STATS")["rx_duplicate"]
        # GET_STATS in between is not ACKed, so the memory still holds the request
        assert replies(ready.send(wire))[0].name == "ACK"
        assert ready.request("GET_STATS")["rx_duplicate"] == before + 1
    assert ready.request("GET_STATS")["rx_duplicate"] == dup0 + 1 + 4


# ------------------------------------------------------------ outcomes by state

def state_table():
    text = section("## 3. Requests").split("in each state** (")[1]
    lines = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    rows = {}
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        rows[cells[0]] = dict(zip(head[1:], cells[1:]))
    return head[1:], rows


def put_in(b: Board, where: str) -> None:
    if where == "DISABLED":
        return
    b.hello()
    q = b.qref()
    if where == "IDLE, queue empty":
        return
    assert b.request("SEGMENT", **rest_to_rest(list(q), list(q + 0.01), 2.0)).name == "ACK"
    if where == "IDLE, segments queued":
        return
    assert b.request("START").name == "ACK"
    b.tick(20)
    if where == "HOLDING":
        b.request("HOLD")
    elif where == "STOPPING":
        b.request("STOP")
    elif where.startswith("FAULT"):
        b.estop = 1
        b.tick(3)
        if where == "FAULT, no cause left":
            b.estop = 0
    b.tick(2)


def test_outcomes_in_each_state_are_as_the_table_says(m):
    requests, rows = state_table()
    assert requests == ["START", "RESUME", "CLEAR", "HOLD", "STOP"]
    assert len(rows) == 8
    for where, cells in rows.items():
        for req, cell in cells.items():
            m.lib.persist_ram_erase()
            b = Board(m)
            put_in(b, where)
            label = where.split(",")[0]
            assert STATE_NAMES[b.s.state] == label, where
            depth0 = b.lib.planner_depth()
            r = b.request(req)
            b.tick(2)
            now = STATE_NAMES[b.s.state]
            what = f"{req} in {where}: {cell}"
            if cell.startswith("NAK"):
                assert r.name == "NAK" and P.status_name(r["status"]) == cell.split()[1], what
                assert now == label, what
            else:
                assert r.name == "ACK", what
                after = re.search(r"\((\w+)\)", cell)
                assert now == (after[1] if after else label), what
                if "no effect" in cell:
                    assert b.lib.planner_depth() == depth0, what
                if "queue dropped" in cell:
                    assert b.lib.planner_depth() == 0, what


def test_resume_after_holding_a_stop_goes_on_with_the_stop(m):
    b = Board(m)
    put_in(b, "STOPPING")
    assert b.s.state == STOPPING
    assert b.request("HOLD").name == "ACK"
    b.tick(5)
    held = b.qref()
    assert b.s.state == HOLDING and np.array_equal(b.qref(), held)
    assert b.request("RESUME").name == "ACK"
    states = []
    for _ in range(400):
        b.tick()
        states.append(b.s.state)
        if b.s.state == IDLE:
            break
    assert states[0] == STOPPING and states[-1] == IDLE and MOVING not in states
    assert b.lib.planner_depth() == 0


def test_a_chunk_the_board_lost_bytes_of_is_dropped_uncounted(ready):
    """The board's receive ring dropped bytes of the chunk in progress
    (core_rx_discard): the decoder drops it whole and counts nothing; the
    frames lost are the board's count (core_note_rx_lost), in rx_overflow."""
    before = ready.request("GET_STATS").fields
    wire = b"\x00" + P.encode("START", seq=990)
    assert replies(ready.send(wire[:-1])) == []
    ready.lib.core_rx_discard()
    assert replies(ready.send(b"\x00")) == []          # a good CRC, but discarded: not acted on
    ready.lib.core_note_rx_lost(before["rx_overflow"] + 2)
    s = ready.request("GET_STATS").fields
    assert s["rx_overflow"] - before["rx_overflow"] == 2
    for k in ("rx_frames", "rx_garbage", "rx_truncated", "rx_bad_crc", "rx_oversize"):
        assert s[k] - before[k] == (1 if k == "rx_frames" else 0), k   # the GET_STATS
    assert replies(ready.send(wire))[0]["req_seq"] == 990   # the next chunk is taken as usual
