"""Every message type encoded by Python and decoded by C, and encoded by C and
decoded by Python, field for field (C built in double so both sides quantise
with the same arithmetic; a float build is checked to one quantum)."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from cbuild import load_core
from exo import protocol as P

LIMITS = {"u8": (0, 255), "i8": (-128, 127), "u16": (0, 65535), "i16": (-32768, 32767),
          "u32": (0, 2**32 - 1), "i32": (-2**31, 2**31 - 1)}
CROSS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module", params=[3, 5], ids=["3joints", "5joints"])
def core(request):
    return load_core(joints=request.param), request.param


def value_strategy(f: P.FieldSpec):
    if f.type == "f32":
        return st.one_of(st.floats(width=32), st.floats(allow_nan=True, allow_infinity=True),
                         st.sampled_from([0.0, -0.0, 1e39, -1e39, 1e-45]))
    if f.scale is not None:
        lo, hi = LIMITS[f.type]
        span = (hi - lo) / f.scale
        return st.one_of(st.floats(-span, span), st.just(math.nan),
                         st.integers(lo + 1, hi).map(lambda r: r / f.scale),            # exact codes
                         st.integers(lo * 2, hi * 2).map(lambda r: (r + 0.5) / f.scale))  # halves
    lo, hi = LIMITS[f.type]
    return st.integers(lo, hi)


def message_strategy(spec: P.MessageSpec, joints: int):
    fields = {}
    for f in spec.fields:
        s = value_strategy(f)
        if f.count is None:
            fields[f.name] = s
        else:
            n = f.n(joints) // (f.inner or 1)
            row = st.lists(s, min_size=f.inner, max_size=f.inner) if f.inner else s
            fields[f.name] = st.lists(row, min_size=n, max_size=n)
    return st.fixed_dictionaries(fields)


def same(a, b) -> bool:
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b and (not isinstance(a, float) or math.copysign(1, a) == math.copysign(1, b) or a != 0)


def c_struct_to_dict(ffi, spec: P.MessageSpec, s, joints: int) -> dict:
    out = {}
    for f in spec.fields:
        v = getattr(s, f.name)
        if f.count is None:
            out[f.name] = v
        elif f.inner:
            out[f.name] = [[v[i][k] for k in range(f.inner)] for i in range(f.n(joints) // f.inner)]
        else:
            out[f.name] = [v[i] for i in range(f.n(joints))]
    return out


def fill_c_struct(s, spec: P.MessageSpec, values: dict) -> None:
    for f in spec.fields:
        v = values[f.name]
        if f.count is None:
            setattr(s, f.name, v)
        else:
            arr = getattr(s, f.name)
            for i, x in enumerate(v):
                if f.inner:
                    for k, y in enumerate(x):
                        arr[i][k] = y
                else:
                    arr[i] = x


def c_receive(m, wire: bytes):
    """Feed wire bytes to the C frame decoder; return (type, seq, payload) of each frame."""
    ffi, lib = m.ffi, m.lib
    d = ffi.new("frame_decoder_t *")
    lib.frame_decoder_init(d)
    got = []
    for b in wire:
        if lib.frame_rx(d, b) == lib.FRAME_READY:
            n = lib.frame_payload_len(d)
            got.append((lib.frame_type(d), lib.frame_seq(d), bytes(ffi.buffer(lib.frame_payload(d), n))))
    return got


def c_send(m, type_id: int, seq: int, payload_len: int, pack=None) -> bytes:
    ffi, lib = m.ffi, m.lib
    buf = ffi.new("uint8_t[]", 300)
    if pack:
        assert pack(buf + 5) == payload_len          # FRAME_PAYLOAD_AT
    n = lib.frame_seal(buf, P.VERSION, type_id, seq, payload_len)
    return bytes(ffi.buffer(buf, n))


ALL = sorted(P.MESSAGES)


@pytest.mark.parametrize("name", ALL)
def test_python_to_c(core, name):
    m, joints = core
    spec = P.MESSAGES[name]

    @CROSS
    @given(values=message_strategy(spec, joints), seq=st.integers(0, 65535))
    def run(values, seq):
        wire = P.encode(name, seq=seq, n_joints=joints, **values)
        (t, s, payload), = c_receive(m, wire)
        assert (t, s) == (spec.id, seq) and len(payload) == spec.payload_len(joints)
        assert m.lib.proto_payload_len(t) == len(payload)
        if not spec.fields:
            return
        cs = m.ffi.new(f"proto_{name.lower()}_t *")
        unpack = getattr(m.lib, f"proto_unpack_{name.lower()}")
        assert unpack(cs, payload, len(payload)) == 0
        got = c_struct_to_dict(m.ffi, spec, cs, joints)
        want = P.decode(P.decode_frame(wire[:-1]), joints).fields
        for f in spec.fields:
            assert same(want[f.name], got[f.name]), f"{name}.{f.name}: C {got[f.name]} Python {want[f.name]}"
        # one byte too many or too few: refused
        assert unpack(cs, payload + b"\0", len(payload) + 1) == P.ST["BAD_LENGTH"]
        if payload:
            assert unpack(cs, payload[:-1], len(payload) - 1) == P.ST["BAD_LENGTH"]

    run()


@pytest.mark.parametrize("name", ALL)
def test_c_to_python(core, name):
    m, joints = core
    spec = P.MESSAGES[name]

    @CROSS
    @given(values=message_strategy(spec, joints), seq=st.integers(0, 65535))
    def run(values, seq):
        if spec.fields:
            cs = m.ffi.new(f"proto_{name.lower()}_t *")
            fill_c_struct(cs, spec, values)
            pack = getattr(m.lib, f"proto_pack_{name.lower()}")
            wire = c_send(m, spec.id, seq, spec.payload_len(joints), lambda p: pack(cs, p))
        else:
            wire = c_send(m, spec.id, seq, 0)
        assert wire == P.encode_frame(spec.id, seq, P.encode_payload(name, joints, **values))
        (fr,) = P.StreamDecoder().feed(wire)
        msg = P.decode(fr)                             # joint count inferred from the length
        assert (msg.name, msg.seq) == (name, seq)
        want = spec.unpack(spec.pack(values, joints), joints)
        for f in spec.fields:
            assert same(want[f.name], msg[f.name]), f"{name}.{f.name}"

    run()


def test_float_build_quantises_within_one_step():
    """The board computes in float: its telemetry is within one quantum of the host's."""
    m = load_core(real="float")
    spec = P.MESSAGES["TELEMETRY"]
    cs = m.ffi.new("proto_telemetry_t *")
    vals = {"t_us": 5, "state": 2, "faults": 3, "queue_depth": 1, "overruns": 0,
            "q_meas": [0.12345, -1.23456, 3.0], "q_ref": [2.99999, -0.00005, 0.00015],
            "u": [1500.4, -999.5, 0.49], "force": [12.34, -0.05, 3276.6]}
    fill_c_struct(cs, spec, vals)
    wire = c_send(m, spec.id, 1, spec.payload_len(3), lambda p: m.lib.proto_pack_telemetry(cs, p))
    got = P.decode(P.StreamDecoder().feed(wire)[0]).fields
    for f in spec.fields:
        if f.scale:
            for a, b in zip(got[f.name], vals[f.name]):
                assert abs(a - b) <= 1.0 / f.scale + 1e-9
