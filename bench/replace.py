"""Host segment replacement on the real firmware in simavr (issue 18, item 3).

One simavr session (exo.avrsim, UART trace on), 3 joints, telemetry at
100 Hz, 115200 baud, the harness at real time (speed 1: the host's own work,
its fits and its way through the OS, costs board time as it would against a
real board). exo.replan.Replanner streams seeded hand targets (where joint
angles within a few degrees of the start put the hand) as Cartesian
minimum-jerk replans, each one REPLACE plus the SEGMENTs that finish it.

1. Throughput, at the default tick: replans back to back (the next planned
   as soon as the last one's REPLACE is acknowledged, while its SEGMENTs are
   on the line, and sent after their ACKs) for THROUGHPUT_S board
   seconds: replacement segments accepted (REPLACE and its SEGMENTs) per
   board second, with where the time went (the line, the board's replies,
   the host).
2. Late ticks, at tick_hz 1000: one replan every 50 ms of board time (20 Hz)
   for STREAM_S board seconds; TELEMETRY.overruns over the run, FAULT events.
3. Latency: REPLACE request to ACK in the throughput run (the 1 kHz run's in
   words), from the harness's UART trace (cycle of the request's closing
   delimiter to the cycle of the reply's first byte).

Alone: python bench/replace.py (about half a minute; it is wall-clock bound,
so run it on an idle machine)."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import Result, Spec, ensure_build  # noqa: E402

TICK_HZ = 1000           # the late-tick run's rate (the throughput run keeps the default)
TELEMETRY_HZ = 100
STREAM_HZ = 20
STREAM_S = 10.0           # board s of the 20 Hz stream
THROUGHPUT_S = 10.0       # board s of back-to-back replans
SPEED = 1.0               # simulated s per wall s
START_DEG = (-28.6, 40.1, 57.3)   # the hand well off the shoulder-rotation axis
TARGET_BOX_RAD = 0.05     # hand targets where joints within +- this of the start put it
BAUD = 115200
WIRE_BITS = 11            # bits simavr's UART spends on each byte
HOST_TIMEOUT_MS = 5000
WALL = 120.0
FAULT_EVENT = 2

FIGURES = {
    "replace_throughput": Spec("Host stream throughput: replacement segments accepted per second, 3 joints, "
                               "115200 baud, telemetry at 100 Hz", "segments/s", (">=", 50), fmt="{:.1f}"),
    "replace_late_ticks": Spec("Late ticks at 1 kHz (3 joints) while streaming replacements at 20 Hz", "ticks",
                               ("<=", 0), fmt="{:.0f}"),
    "replace_ack_median": Spec("REPLACE request to ACK, 3 joints, default tick, median", "ms", fmt="{:.2f}"),
    "replace_ack_worst": Spec("REPLACE request to ACK, 3 joints, default tick, worst", "ms", fmt="{:.2f}"),
}


class Counter:
    """Wraps Link.request: requests sent and their outcomes (ACK or the NAK's status), by name."""

    def __init__(self, link) -> None:
        self.inner, self.counts = link.request, {}
        link.request = self

    def __call__(self, name, **kw):
        try:
            reply = self.inner(name, **kw)
            key = (name, "ACK")
            return reply
        except Exception as e:
            key = (name, getattr(e, "status", type(e).__name__))
            raise
        finally:
            self.counts[key] = self.counts.get(key, 0) + 1

    def take(self) -> dict:
        out, self.counts = self.counts, {}
        return out


def _targets(arm, q0: np.ndarray, rng) -> "iter":
    while True:
        yield arm.fk(q0 + rng.uniform(-TARGET_BOX_RAD, TARGET_BOX_RAD, 3))


def _stream(lk, rp, targets, board_s: float, interval_s: float | None) -> dict:
    """Replans for board_s board seconds, one every interval_s (None: back to back)."""
    from exo.planning import PlanningError
    t0 = lk.wait_telemetry(lambda t: True, WALL)
    over0 = t0["overruns"]
    sent = segs = skipped = 0
    skipped_s = 0.0          # wall s spent on targets no replan reached (their fits)
    work = []
    slot = t0["t_us"]
    while lk.last_telemetry["t_us"] - t0["t_us"] < board_s * 1e6:
        if interval_s is not None:
            slot += int(interval_s * 1e6)
            lk.wait_telemetry(lambda t: t["t_us"] >= slot, WALL)
        p = next(targets)
        started = time.monotonic()
        try:
            plan = rp.send(p)
        except PlanningError:
            skipped += 1
            skipped_s += time.monotonic() - started
            continue
        work.append(rp.work_s)
        sent += 1
        segs += len(plan.segments)
    rp.wait()                # the last plan's SEGMENTs acknowledged
    t1 = lk.wait_telemetry(lambda t: True, WALL)
    return {"replans": sent, "segments": segs, "skipped": skipped, "skipped_s": skipped_s, "span_s": (t1["t_us"] - t0["t_us"]) / 1e6,
            "overruns": t1["overruns"] - over0, "fit_s_median": float(np.median(work)) if work else None,
            "state_end": t1["state"]}


def run_group(ctx: dict) -> dict[str, Result]:
    from exo import avrsim
    from exo import protocol as P
    from exo.kinematics import Exo3
    from exo.link import Link
    from exo.replan import Replanner
    trace = ensure_build() / "replace_trace.txt"
    arm = Exo3()
    rng = np.random.default_rng(18)
    faults = []
    with avrsim.start(speed=SPEED, seed=11, trace=trace, start_deg=START_DEG) as board:
        with Link(board.port, heartbeat=0.04) as lk:
            lk.wait_telemetry(lambda t: t["state"] == 1, WALL)
            lk.param_set("host_timeout_ms", HOST_TIMEOUT_MS)
            lk.param_set("telemetry_hz", TELEMETRY_HZ)
            lk.on_event(lambda e: faults.append(P.fault_names(e["faults"])) if e["kind"] == FAULT_EVENT else None)
            q0 = np.array(lk.wait_telemetry(lambda t: t["state"] == 1, WALL)["q_ref"])
            targets = _targets(arm, q0, rng)
            counter = Counter(lk)
            fast = _stream(lk, Replanner(lk, arm, rate=SPEED), targets, THROUGHPUT_S, None)
            fast["requests"] = {f"{k[0]} {k[1]}": v for k, v in counter.take().items()}
            fast["tick_hz"] = lk.info()["tick_hz"]
            lk.stop()
            lk.wait_telemetry(lambda t: t["state"] in (1, 5), WALL)
            lk.param_set("tick_hz", TICK_HZ)
            lk.hello()                                       # INFO with the new rate
            lk.wait_telemetry(lambda t: t["state"] == 1, WALL)   # the reference after it
            counter.take()
            late = _stream(lk, Replanner(lk, arm, rate=SPEED), targets, STREAM_S, 1.0 / STREAM_HZ)
            late["requests"] = {f"{k[0]} {k[1]}": v for k, v in counter.take().items()}
            lk.stop()
            lk.wait_telemetry(lambda t: t["state"] in (1, 5), WALL)
        board.command("quit")
    replies = avrsim.trace_replies(trace)
    trace.unlink(missing_ok=True)
    lat = [ms for req, reply, ms in replies if req == "REPLACE" and reply == "ACK"]
    seg_lat = [ms for req, reply, ms in replies if req == "SEGMENT" and reply == "ACK"]
    n_fast = fast["requests"].get("REPLACE ACK", 0)        # the throughput run's come first in the trace
    fast_lat, fast_seg = lat[:n_fast], seg_lat[:fast["segments"] - fast["replans"]]
    res: dict[str, Result] = {}
    fault_text = f"; FAULTs: {faults}" if faults else "; no FAULT"
    ctx["note"] = (f"The firmware ELF in simavr (exo.avrsim) at real time, 3 joints, telemetry {TELEMETRY_HZ} Hz, "
                   f"115200 baud (simavr's UART: {WIRE_BITS} bits a byte); exo.replan.Replanner streams seeded hand "
                   f"targets (joints within ±{np.degrees(TARGET_BOX_RAD):.1f}° of the start) as Cartesian "
                   f"minimum-jerk replans, each a REPLACE and the SEGMENTs that finish it; throughput at the "
                   f"default tick ({fast['tick_hz']} Hz), late ticks at {TICK_HZ} Hz. Wall-clock bound: the "
                   f"host's fits count.")
    res["replace_late_ticks"] = Result(
        late["overruns"], f"TELEMETRY.overruns over {late['span_s']:.1f} board s, one replan every "
        f"{1000 // STREAM_HZ} ms of board time at tick_hz {TICK_HZ} ({late['replans']} replans, "
        f"{late['segments']} segments, {late['skipped']} targets no replan reached; requests "
        f"{late['requests']}){fault_text}", detail=late)
    if fast["span_s"] > 0 and fast["replans"]:
        per = fast["span_s"] / fast["replans"]
        seg_per = fast["segments"] / fast["replans"]
        line = (88 + 1 + (seg_per - 1) * (84 + 1) + 12 * seg_per) * WIRE_BITS / BAUD
        board_ms = (np.median(fast_lat) + (seg_per - 1) * np.median(fast_seg)) / 1e3 if fast_lat and fast_seg \
            else 0.0
        host = per - line - board_ms
        fast["per_replan_s"], fast["line_s"], fast["board_s"], fast["host_s"] = per, line, board_ms, host
        res["replace_throughput"] = Result(
            fast["segments"] / fast["span_s"],
            f"{fast['segments']} segments ({fast['replans']} replans, {seg_per:.2f} segments each) accepted in "
            f"{fast['span_s']:.1f} board s at tick_hz {fast['tick_hz']}, back to back ({fast['skipped']} targets "
            f"no replan reached, each a few fits lost); per replan {per * 1e3:.1f} ms: the line "
            f"{line * 1e3:.1f} ms (requests and ACKs), the board's replies {board_ms * 1e3:.1f} ms (trace "
            f"medians of this run), the host {host * 1e3:.1f} ms (what the line does not hide of its fit, median {fast['fit_s_median'] * 1e3:.1f} ms "
            f"wall; the fits of targets no replan reached, {fast['skipped_s'] * SPEED / fast['replans'] * 1e3:.1f} ms; "
            f"its way through the OS); requests {fast['requests']}; {fast['overruns']} late ticks"
            + fault_text, baseline="issue 18: ~20 segments a second (SEGMENT checked in 43.7 ms)", detail=fast)
    if fast_lat:
        slow = lat[n_fast:]
        how = (f"{len(fast_lat)} REPLACEs acknowledged in the throughput run, tick_hz {fast['tick_hz']}, telemetry "
               f"{TELEMETRY_HZ} Hz (an ACK can wait behind a telemetry frame); harness UART trace cycles at 16 MHz; "
               f"SEGMENT in the same run median {np.median(fast_seg):.2f} ms, worst {max(fast_seg):.2f} ms "
               f"({len(fast_seg)})" if fast_seg else f"{len(fast_lat)} REPLACEs")
        if slow:
            how += (f"; at tick_hz {TICK_HZ} (the late-tick run) median {np.median(slow):.2f} ms, worst "
                    f"{max(slow):.2f} ms ({len(slow)})")
        res["replace_ack_median"] = Result(float(np.median(fast_lat)), how, detail={"replace_ms": lat})
        res["replace_ack_worst"] = Result(max(fast_lat), how)
    return res


if __name__ == "__main__":     # one group alone: python bench/replace.py
    for k, r in run_group({}).items():
        print(f"{k}: {r.value}  ({r.method})")
