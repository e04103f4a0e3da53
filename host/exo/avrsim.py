"""The real AVR firmware in simavr, with the plant model closing the loop.

`start()` builds the firmware ELF and the simavr harness (``make firmware
avr-harness``, Debian's gcc-avr and Arduino core) when their sources changed,
runs the harness and returns a handle whose ``.port`` is the pty the board's
UART0 is bridged to::

    from exo import avrsim
    with avrsim.start(speed=0) as board:
        link = Link(board.port)
        ...
        board.estop(True)           # the e-stop input, as a wire would drive it
        print(board.state())        # the plant's true angles, the drives the pins show
        print(board.stats())        # CPU cycles per control tick, link counters

``exo.sim.start(avr=True)`` and ``exo sim --avr`` come here. The harness takes
one command per line on stdin and answers each with one JSON line; it exits
when stdin closes, so it never outlives the Python process that started it.
"""
from __future__ import annotations

import bisect
import fcntl
import json
import os
import selectors
import shutil
import subprocess
import time
from pathlib import Path
from typing import IO, Any, Iterable, Sequence

from . import sim
from .sim import SimError, SimHandle

ROOT = sim.ROOT
BUILD = ROOT / "build" / "avr"
DEBIAN_DEPS = "gcc-avr avr-libc binutils-avr arduino-core-avr simavr libsimavr-dev libelf-dev"
# The Mega 2560's stk500v2 bootloader as Debian's arduino-core-avr ships it.
BOOTLOADER = Path("/usr/share/arduino/hardware/arduino/avr/bootloaders/stk500v2/stk500boot_v2_mega2560.hex")


def _check_tools() -> None:
    missing = [t for t in ("make", "avr-gcc", "cc") if shutil.which(t) is None]
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        missing.append("simavr headers")
    if not Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino").is_dir():
        missing.append("Arduino AVR core")
    if missing:
        raise SimError(f"cannot build the AVR firmware and its simulator: missing {', '.join(missing)}. "
                       f"Run tools/install-deps.sh (Debian: sudo apt install {DEBIAN_DEPS})")
    if not (ROOT / "mk" / "firmware.mk").exists():
        raise SimError(f"firmware build rules not found under {ROOT}: run from a clone of the "
                       "repository (editable install) or set EXO_ROOT to it")


def build(joints: int = 3) -> tuple[Path, Path]:
    """Build the firmware for `joints` joints and the harness if needed; return (elf, harness)."""
    if joints not in (3, 5):
        raise ValueError(f"the board is wired for 3 or 5 joints, not {joints}")
    _check_tools()
    BUILD.mkdir(parents=True, exist_ok=True)
    cmd = ["make", "-s", "-C", str(ROOT), "firmware", "avr-harness", f"JOINTS={joints}"]
    with open(BUILD / f"j{joints}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)    # concurrent test workers build once
        r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SimError("building the AVR firmware or the simavr harness failed:\n"
                       + " ".join(cmd) + "\n" + (r.stdout + r.stderr).strip()[-4000:])
    out = BUILD / f"j{joints}"
    return out / "exo.elf", out / "avr_harness"


class AvrSimHandle(SimHandle):
    """A running harness: `.port`, `stop()`, and the harness's own controls."""

    def __init__(self, h: SimHandle) -> None:
        super().__init__(h.process, h.port, h.log_path)
        h.hand_over()               # this handle takes over stopping it
        self._buf = b""

    def command(self, line: str, timeout: float = 5.0) -> dict[str, Any]:
        """Send one command line to the harness; return its JSON reply."""
        if not self.running:
            raise SimError(f"the simavr harness is not running (status {self.process.poll()}):\n"
                           f"{self.log().strip()}")
        self.process.stdin.write((line.strip() + "\n").encode())
        self.process.stdin.flush()
        fd = self.process.stdout.fileno()
        deadline = time.monotonic() + timeout
        with selectors.DefaultSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            while b"\n" not in self._buf:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    raise SimError(f"the simavr harness did not answer {line!r} within {timeout:g} s")
                chunk = os.read(fd, 4096)
                if not chunk:
                    raise SimError(f"the simavr harness exited while answering {line!r}:\n"
                                   f"{self.log().strip()}")
                self._buf += chunk
        reply, self._buf = self._buf.split(b"\n", 1)
        msg = json.loads(reply)
        if "error" in msg:
            raise SimError(f"simavr harness: {msg['error']}")
        return msg

    def estop(self, asserted: bool = True) -> dict[str, Any]:
        """Press (True) or release (False) the e-stop at the board's input pin."""
        return self.command(f"estop {1 if asserted else 0}")

    def fault(self, spec: str) -> dict[str, Any]:
        """Inject a fault now (times in the spec count from now), e.g. "encoder2:rail"."""
        return self.command(f"fault {spec}")

    def state(self) -> dict[str, Any]:
        """The plant's true state and the drives read from the pins: t (s), q_deg,
        v_deg_s, force_n, enable, servo_us, duty (per mille), estop, drives_off,
        estop_latency_us (time from the e-stop edge to all drives off, -1 before)."""
        return self.command("state")

    def stats(self) -> dict[str, Any]:
        """CPU cycles per control tick (core_tick_cycles: core_tick alone; tick_cycles:
        with the board's sampling and output), cpu_load, UART and HX711 counters."""
        return self.command("stats")

    def hang(self) -> dict[str, Any]:
        """Stop the control tick as a hung loop would; the watchdog must reset the chip."""
        return self.command("hang")


def start(speed: float = 1.0, faults: Iterable[str] = (), seed: int | None = None,
          noise: float = 0.0, eeprom: str | os.PathLike | None = None,
          start_deg: Sequence[float] | None = None, stderr: IO | None = None,
          timeout: float = 60.0, joints: int = 3, duration: float | None = None,
          stats: str | os.PathLike | None = None, trace: str | os.PathLike | None = None,
          elf: str | os.PathLike | None = None, bootloader: str | os.PathLike | None = None,
          erased: bool = False, reset_on_open: bool = False) -> AvrSimHandle:
    """Run the firmware in simavr against the plant; return its handle.

    speed: simulated seconds per wall second (0: as fast as possible; simavr
    manages roughly 2-5x real time). faults, seed, noise, eeprom, start_deg
    as for exo.sim.start. duration: stop after this many simulated seconds.
    stats: write the cycle and link statistics there as JSON at exit. trace:
    log every UART byte with its CPU cycle. elf: run this ELF instead of
    building one (it must be built for `joints` joints).

    The boot path (docs/boot.md): bootloader (an Intel hex, e.g. BOOTLOADER)
    makes the chip start in it, and a host opening the port resets the chip as
    on a Mega (also reset_on_open without a bootloader). erased: no
    application in flash, for an upload through the bootloader (avrdude
    -c wiring on the port)."""
    if speed < 0:
        raise ValueError(f"speed must be >= 0 (0: as fast as possible), not {speed}")
    faults = [faults] if isinstance(faults, str) else list(faults)
    built_elf, harness = build(joints)
    argv = sim.sim_argv(harness, speed, faults, seed, noise, eeprom, start_deg, joints, "--q0")
    if duration is not None:
        argv += ["--duration", repr(float(duration))]
    if stats is not None:
        argv += ["--stats", os.fspath(stats)]
    if trace is not None:
        argv += ["--trace", os.fspath(trace)]
    if bootloader is not None:
        if not Path(bootloader).is_file():
            raise SimError(f"bootloader {bootloader} not found (Debian: sudo apt install arduino-core-avr)")
        argv += ["--bootloader", os.fspath(bootloader)]
    elif erased:
        raise ValueError("erased flash needs a bootloader to upload through")
    if reset_on_open:
        argv.append("--reset-on-open")
    if not erased:
        argv.append(os.fspath(elf) if elf is not None else str(built_elf))
    return AvrSimHandle(sim.launch(argv, timeout=timeout, stderr=stderr, what="simavr harness"))


F_CPU = 16e6    # the ATmega2560's clock, Hz: the harness's cycle counts are of it
# one byte on the line as simavr paces it (11 bits) at the firmware's 115200 baud (U2X, UBRR 16)
TRACE_BYTE_CYCLES = 17 * 8 * 11


def _timed_frames(stream: list[tuple[int, int]]):
    """(first cycle, last cycle, Frame) of each decodable frame in [(cycle, byte)]."""
    from . import protocol as P
    out, chunk, first = [], bytearray(), None
    for cyc, b in stream:
        if b == 0:
            if chunk:
                try:
                    out.append((first, cyc, P.decode_frame(bytes(chunk))))
                except P.ProtocolError:
                    pass
            chunk, first = bytearray(), None
        else:
            first = cyc if first is None else first
            chunk.append(b)
    return out


def _read_trace(trace: str | os.PathLike) -> tuple[list, list, list]:
    """A harness trace's received and sent bytes [(cycle, byte)] and its core_rx returns [cycle]."""
    rx, tx, done = [], [], []
    for line in Path(trace).read_text().splitlines():
        f = line.split()
        if f[0] in ("R", "T"):
            (rx if f[0] == "R" else tx).append((int(f[1]), int(f[2], 16)))
        elif f[0] == "D":
            done.append(int(f[1]))
    return rx, tx, done


def trace_replies(trace: str | os.PathLike, split: bool = False) -> list[tuple]:
    """From a harness trace (start(trace=...)): each reply the board sent to a request,
    as (request name, reply name, ms of board time from the request's last byte to the
    reply's first). Telemetry and events are not replies. With split, each also gets the
    part of those ms the board spent on the request: up to the last return of core_rx
    (a "D" line) before the reply's first byte, if one came one byte time or more after the
    request's last byte entered the line (the firmware reads a byte one byte time after it
    enters; an earlier return handled an earlier chunk of the request); the rest the reply
    waited in the board's send path (behind frames queued or on the wire). A frame from the
    host handled while the reply waits moves that wait into the work."""
    rx, tx, done = _read_trace(trace)
    sent: dict[int, tuple[int, str]] = {}
    for _, end, fr in _timed_frames(rx):
        if fr.type < 0x80 and fr.seq not in sent:
            sent[fr.seq] = (end, fr.name)
    out: list[tuple] = []
    for start, _, fr in _timed_frames(tx):
        if fr.name not in ("TELEMETRY", "EVENT") and len(fr.payload) >= 2:
            req = int.from_bytes(fr.payload[:2], "little")
            if req in sent:
                end, name = sent.pop(req)
                ms = (start - end) / F_CPU * 1e3
                if not split:
                    out.append((name, fr.name, ms))
                    continue
                i = bisect.bisect_right(done, start) - 1
                work = (done[i] - end) / F_CPU * 1e3 if i >= 0 and done[i] >= end + TRACE_BYTE_CYCLES else ms
                out.append((name, fr.name, ms, work))
    return out
