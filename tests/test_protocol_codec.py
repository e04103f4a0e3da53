"""CRC and COBS on both sides: the standard check value, the twelve standard
COBS examples (Cheshire & Baker 1999, as tabulated on Wikipedia, plus the
empty packet), and random round trips C <-> Python."""
import pytest
from hypothesis import given, settings, strategies as st

from cbuild import load_core
from exo import protocol as P


def seq(a, b):
    return bytes(range(a, b + 1))


# (decoded, encoded without the delimiter)
COBS_EXAMPLES = [
    (b"", b"\x01"),
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (seq(0x01, 0xFE), b"\xff" + seq(0x01, 0xFE)),
    (seq(0x00, 0xFE), b"\x01\xff" + seq(0x01, 0xFE)),
    (seq(0x01, 0xFF), b"\xff" + seq(0x01, 0xFE) + b"\x02\xff"),
    (seq(0x02, 0xFF) + b"\x00", b"\xff" + seq(0x02, 0xFF) + b"\x01\x01"),
    (seq(0x03, 0xFF) + b"\x00\x01", b"\xfe" + seq(0x03, 0xFF) + b"\x02\x01"),
]


@pytest.fixture(scope="module")
def m():
    return load_core()


def c_encode(m, data: bytes) -> bytes:
    out = m.ffi.new("uint8_t[]", len(data) + len(data) // 254 + 2)
    n = m.lib.cobs_encode(data, len(data), out, len(out))
    assert n > 0
    return bytes(m.ffi.buffer(out, n))


def c_decode(m, data: bytes):
    out = m.ffi.new("uint8_t[]", len(data) + 1)
    n = m.lib.cobs_decode(data, len(data), out, len(out))
    return None if n < 0 else bytes(m.ffi.buffer(out, n))


def test_crc_check_value_both_sides(m):
    assert P.crc16(b"123456789") == 0x29B1
    assert m.lib.crc16(m.lib.CRC16_INIT, b"123456789", 9) == 0x29B1 == m.lib.CRC16_CHECK
    crc = m.lib.CRC16_INIT
    for b in b"123456789":
        crc = m.lib.crc16_update(crc, b)
    assert crc == 0x29B1


@given(st.binary(max_size=300))
def test_crc_agrees(m, data):
    assert m.lib.crc16(0xFFFF, data, len(data)) == P.crc16(data)


def test_twelve_cobs_examples_count():
    assert len(COBS_EXAMPLES) == 12


@pytest.mark.parametrize("raw,enc", COBS_EXAMPLES, ids=[f"ex{i + 1}" for i in range(12)])
def test_cobs_examples_both_sides(m, raw, enc):
    assert P.cobs_encode(raw) == enc
    assert P.cobs_decode(enc) == raw
    assert c_encode(m, raw) == enc
    assert c_decode(m, enc) == raw


def test_cobs_in_place_encoding(m):
    """frame_seal encodes in place with the output one byte before the input."""
    raw = bytes([0, 5, 0, 0, 7, 8, 9, 0]) + bytes(range(1, 200))
    buf = m.ffi.new("uint8_t[]", len(raw) + 2)
    m.ffi.memmove(buf + 1, raw, len(raw))
    n = m.lib.cobs_encode(buf + 1, len(raw), buf, len(raw) + 1)
    assert bytes(m.ffi.buffer(buf, n)) == P.cobs_encode(raw)


@pytest.mark.parametrize("bad", [b"\x00", b"\x03\x01", b"\x05\x11\x22", b"\x02\x00\x01"])
def test_invalid_cobs_refused_both_sides(m, bad):
    assert c_decode(m, bad) is None
    with pytest.raises(P.CobsError):
        P.cobs_decode(bad)


def test_cobs_encode_refuses_a_small_buffer(m):
    out = m.ffi.new("uint8_t[]", 4)
    assert m.lib.cobs_encode(b"\x11\x22\x33\x44", 4, out, 4) == 0


@settings(max_examples=300)
@given(st.binary(max_size=700))
def test_cobs_round_trip_c_python_and_reference(m, data):
    enc = P.cobs_encode(data)
    assert 0 not in enc and len(enc) <= len(data) + len(data) // 254 + 1
    assert c_encode(m, data) == enc
    assert c_decode(m, enc) == data == P.cobs_decode(enc)
    try:
        from cobs import cobs as ref   # PyPI cobs, an independent implementation, when installed
    except ImportError:
        return
    assert ref.encode(data) == enc


def test_frame_layout_by_hand():
    """One frame spelled out byte by byte, as protocol/README.md shows it."""
    wire = P.encode("ACK", seq=0x0102, req_seq=0x0304, req_type=0x08, queue_free=5)
    raw = bytes([P.VERSION, 0x82, 0x02, 0x01, 0x04, 0x03, 0x08, 0x05])
    crc = P.crc16(raw)
    assert wire == P.cobs_encode(raw + bytes([crc & 0xFF, crc >> 8])) + b"\x00"
    assert P.decode_frame(wire[:-1]) == P.Frame(P.VERSION, 0x82, 0x0102, raw[4:])
