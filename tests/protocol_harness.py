"""The whole C core behind its byte pipe, driven with the host codec, for the
protocol tests: an ideal arm (the measurement follows the reference) and a
host that encodes requests with exo.protocol and decodes what comes back."""
from __future__ import annotations

import numpy as np

from exo import protocol as P

N = 3
DISABLED, IDLE, MOVING, HOLDING, STOPPING, FAULT = range(6)


class Board:
    def __init__(self, m, reset_cause: int = 1, joints: int = N):
        self.ffi, self.lib = m.ffi, m.lib
        self.n = joints
        self.now = 0
        self.lib.core_init(self.now, reset_cause)
        self.period = self.lib.core_tick_period_us()
        self.cfg = [self.lib.joint_cfg[j] for j in range(joints)]
        self.q = np.array([(c.q_min + c.q_max) / 2 for c in self.cfg])   # true arm position
        self.inp = self.ffi.new("core_inputs_t *")
        self.inp.cells_fresh = 0b111          # healthy load cells: a reading every tick
        self.out = self.ffi.new("core_outputs_t *")
        self.txbuf = self.ffi.new("uint8_t[512]")
        self.dec = P.StreamDecoder()
        self.seq = 100
        self.inbox: list[P.Message] = []     # everything the board sent, in order
        self.estop = 0
        self.heartbeat_us = 100_000           # the host's heartbeat period; None: a silent host
        self._last_beat = 0

    @property
    def s(self):
        return self.lib.core_state

    def qref(self) -> np.ndarray:
        return np.array([self.lib.core_q_ref(j) for j in range(self.n)])

    def raw(self, j: int, q: float) -> int:
        c = self.lib.joint_cfg[j]
        return int(round((q - c.enc_offset) / c.enc_scale))

    def drain(self) -> list[P.Message]:
        out = []
        while True:
            k = self.lib.core_tx(self.txbuf, 512)
            if not k:
                break
            for fr in self.dec.feed(bytes(self.ffi.buffer(self.txbuf, k))):
                out.append(P.decode(fr, self.n))
        self.inbox += out
        return out

    def tick(self, n: int = 1) -> list[P.Message]:
        out = []
        for _ in range(n):
            self.now += self.period
            for j in range(self.n):
                self.inp.enc_raw[j] = self.raw(j, self.q[j])
            self.inp.estop = self.estop
            self.lib.core_tick(self.now, self.inp, self.out)
            if self.out.enable:
                self.q = self.qref()
            out += self.drain()
            if self.heartbeat_us and self.now - self._last_beat >= self.heartbeat_us:
                self._last_beat = self.now
                self.seq = (self.seq + 1) & 0xFFFF
                out += self.send(b"\x00" + P.encode("HEARTBEAT", seq=self.seq))
        return out

    def send(self, wire: bytes) -> list[P.Message]:
        self.lib.core_rx(wire, len(wire), self.now)
        return self.drain()

    def request(self, name: str, seq: int | None = None, version: int = P.VERSION, **fields) -> P.Message:
        """Send one request; return its one reply (ACK, NAK, INFO, ...)."""
        if seq is None:
            self.seq = (self.seq + 1) & 0xFFFF
            seq = self.seq
        got = self.send(b"\x00" + P.encode(name, seq=seq, n_joints=self.n, version=version, **fields))
        replies = [m for m in got if m.name not in ("TELEMETRY", "EVENT")]
        assert len(replies) == 1, f"expected one reply to {name}, got {replies}"
        assert replies[0]["req_seq"] == seq
        return replies[0]

    def request_ticking(self, name: str, ticks: int = 1, every: int = 1, **fields) -> P.Message:
        """A request during whose work `ticks` ticks run at every `every`-th of the
        core's yield points (a slow board with due ticks); the host sends
        nothing meanwhile (no heartbeat)."""
        beat, self.heartbeat_us = self.heartbeat_us, None
        calls = [0]

        def maybe_tick() -> None:
            calls[0] += 1
            if calls[0] % every == 0:
                self.tick(ticks)
        cb = self.ffi.callback("void(void)", maybe_tick)
        self.lib.core_set_yield(cb)
        try:
            return self.request(name, **fields)
        finally:
            self.lib.core_set_yield(self.ffi.NULL)
            self.heartbeat_us = beat

    def hello(self) -> P.Message:
        info = self.request("HELLO")
        for _ in range(50):
            self.tick()
            if self.s.state == IDLE:
                break
        assert self.s.state == IDLE
        return info

    def events(self, kind: int | None = None) -> list[P.Message]:
        return [m for m in self.inbox if m.name == "EVENT" and (kind is None or m["kind"] == kind)]
