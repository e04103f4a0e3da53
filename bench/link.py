"""The link on the real firmware in simavr (exo.avrsim: the ELF `make firmware`
builds, UART0 bridged to a pty at the firmware's baud rate, the plant closing
the loop), with exo.link on the host side.

1. Latency: a short run with the harness's UART trace (every byte with its CPU
   cycle): from the harness handing a request's last byte (its delimiter) to
   UART0 to the firmware writing the reply's first byte to UDR0, simulated time.
2. Throughput: telemetry at 200 Hz for `sim_s` simulated seconds while the arm
   moves (reaches streamed as SEGMENTs, board MOVEs), frames counted by their
   sequence numbers; then INFO's stack high-water mark and the harness's
   cycle statistics of the whole firmware tick.
3. The fastest tick each build accepts (CORE_TICK_HZ_MAX: 1 kHz, the rate the
   tick targets budget for, for 3 joints; 500 Hz for 5), telemetry at 200 Hz
   (150 for 5 joints), board MOVEs (and for 3 joints streamed reaches): the
   CPU load while moving (time not asleep, from two harness snapshots) and the
   late ticks.

Runs as its own process (python bench/link.py OUT.json [SIM_S]) so the
driver can do CPU-bound groups meanwhile without starving its reader thread."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import BUILD, Result, Spec, ensure_build, percentile  # noqa: E402

F_CPU = 16e6
TELEMETRY_HZ = 200
SIM_S = 600.0
LATENCY_REQUESTS = 120
# rounds of the MOVE latency runs: two moves from rest each, and one sent mid-move, onward and reversing in
# turn; so 3 joints: 80 from rest, 20 onward, 20 reversing; 5 joints: 20 from rest. They run at the default
# telemetry rate; a shorter 3-joint run at TELEMETRY_HZ shows the line 80 % full
MOVE_ROUNDS = {3: 40, 5: 10}
MOVE_ROUNDS_FULL_LINE = 10
DEFAULT_RATES = {3: "tick 200 Hz, telemetry 100 Hz", 5: "tick and telemetry 100 Hz: every tick sends a frame"}
HEARTBEAT = 0.04          # wall s
# simulated ms: simavr at speed 0 ran 6x real time here, where the board's 0.5 s is 80 ms of wall clock
# and a busy host's heartbeat missed it once in a 10-minute run (HOST_SILENT); no figure is about silence
HOST_TIMEOUT_MS = 5000
WALL = 120.0              # generous wall bound for any one wait
IDLE, MOVING, HOLDING, STOPPING, FAULT = 1, 2, 3, 4, 5
DEG = np.pi / 180
# poses the throughput run moves between (deg): joint moves to them, straight-line reaches between them
POSES = [(-20, 30, 60), (10, 40, 80), (-30, 35, 45), (5, 45, 70)]

FIGURES = {
    "link_telemetry_rate": Spec("Telemetry frames per second sustained, 3 joints, 115200 baud", "frames/s",
                                (">=", 200), fmt="{:.2f}"),
    "link_lost_frames": Spec("Board frames lost (sequence gaps) over the run", "frames", ("<=", 0), fmt="{:.0f}"),
    "link_run_sim_s": Spec("Simulated time of the throughput run", "s", (">=", 600), fmt="{:.0f}"),
    "link_ack_latency_median": Spec("Request last byte to reply first byte, GET_STATS (no work), median", "ms",
                                    fmt="{:.2f}"),
    "link_ack_latency_segment_median": Spec("Request last byte to ACK first byte, SEGMENT (checked on the "
                                            "board), median", "ms", ("<=", 5), fmt="{:.2f}"),
    "link_ack_latency_max": Spec("Request last byte to reply first byte, worst of all requests", "ms",
                                 fmt="{:.2f}"),
    "stack_peak": Spec("Stack high-water mark during the moves (INFO.stack_peak)", "bytes",
                       ("<=", 1536), fmt="{:,.0f}"),
    "firmware_tick_median": Spec("Whole firmware tick in closed loop (board layer + core), median", "cycles",
                                 fmt="{:,.0f}"),
    "rate_fast_load_j3": Spec("CPU load at a 1 kHz tick while moving, 3 joints (whole firmware)", "%",
                              fmt="{:.0f}"),
    "rate_fast_late_j3": Spec("Late ticks at a 1 kHz tick while moving, 3 joints", "per 1,000 ticks", fmt="{:.2f}"),
    "rate_fast_load_j5": Spec("CPU load at a 500 Hz tick (the fastest 5 joints accept) while moving, 5 joints "
                              "(whole firmware)", "%", fmt="{:.0f}"),
    "rate_fast_late_j5": Spec("Late ticks at a 500 Hz tick while moving, 5 joints", "per 1,000 ticks",
                              fmt="{:.2f}"),
    "link_ack_latency_segment_worst": Spec("Request last byte to ACK first byte, SEGMENT, worst", "ms",
                                           ("<=", 10), fmt="{:.2f}"),
    "link_move_rest_j3_worst": Spec("MOVE request to ACK from rest, 3 joints, worst", "ms", ("<=", 5),
                                    fmt="{:.2f}"),
    "link_move_rest_full_line_j3_worst": Spec(f"MOVE request to ACK from rest, 3 joints, worst, telemetry at "
                                              f"{TELEMETRY_HZ} Hz", "ms", fmt="{:.2f}"),
    "link_move_rest_j5_worst": Spec("MOVE request to ACK from rest, 5 joints, worst", "ms", ("<=", 5),
                                    fmt="{:.2f}"),
    "link_move_onward_j3_worst": Spec("MOVE request to ACK while moving, onward target, 3 joints, worst", "ms",
                                      ("<=", 10), fmt="{:.2f}"),
    "link_move_reversing_j3_worst": Spec("MOVE request to ACK while moving, reversing, 3 joints, worst", "ms",
                                         ("<=", 10), fmt="{:.2f}"),
    "firmware_tick_max": Spec("Whole firmware tick in closed loop (board layer + core), worst", "cycles",
                              fmt="{:,.0f}"),
}


def _latencies(trace: Path) -> dict[str, list[float]]:
    """Request name -> ms from its last byte to the reply's first (INFO and heartbeats aside)."""
    from exo import avrsim
    out: dict[str, list[float]] = {}
    for req, reply, ms in avrsim.trace_replies(trace):
        if reply != "INFO" and req not in ("HELLO", "HEARTBEAT"):
            out.setdefault(req, []).append(ms)
    return out


def _latency_run() -> dict:
    from exo import avrsim
    from exo.kinematics import Exo3
    from exo.link import Link, Nak
    from exo.planning import plan_reach
    trace = ensure_build() / "link_trace.txt"
    arm = Exo3()
    with avrsim.start(speed=0, seed=3, trace=trace) as board:
        with Link(board.port, heartbeat=HEARTBEAT) as lk:
            lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
            lk.param_set("host_timeout_ms", HOST_TIMEOUT_MS)
            lk.param_set("telemetry_hz", TELEMETRY_HZ)
            n = 0
            k = 0
            while n < LATENCY_REQUESTS:
                lk.request("GET_STATS")
                n += 1
                q = np.array(lk.wait_telemetry(lambda t: True, WALL)["q_ref"])
                plan = plan_reach(arm.fk(q), arm.fk(np.radians(POSES[k % len(POSES)])))
                k += 1
                for dur, c in plan.segments:
                    try:
                        lk.segment(dur, c)
                    except Nak:
                        break
                    n += 1
                lk.stop()                  # at rest: drops the queue, the reference stays
                n += 2
        board.command("quit")
    lat = _latencies(trace)
    trace.unlink(missing_ok=True)
    return lat


def move_rounds(joints: int, rounds: int, lo, hi) -> list[dict]:
    """The MOVE latency run's rounds (also bench/checks.py's AVR cycle count of the same MOVEs): a move from
    rest between two poses 30-70 % of each joint's range (lo, hi: the limits), and one sent `frames` 5 ms
    periods (20 to 300 ms, ticks at the default 200 Hz) into it, alternately onward to half the move again beyond its goal and
    back to its start, as poses (rad)."""
    rng = np.random.default_rng(joints)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)

    def pose(f):
        return lo + (hi - lo) * np.asarray(f)
    out = []
    for i in range(rounds):
        a = rng.uniform(0.3, 0.45, joints)
        b = rng.uniform(0.55, 0.7, joints)
        start, goal = (a, b) if i % 2 == 0 else (b, a)
        frames = int(rng.integers(4, 60))   # 20 to 300 ms at 200 Hz
        onward = i % 4 < 2
        beyond = goal + (goal - start) * 0.5 if onward else start
        out.append({"start": pose(start), "goal": pose(goal), "frames": frames,
                    "kind": "MOVE_onward" if onward else "MOVE_reversing", "then": pose(np.clip(beyond, 0.05, 0.95))})
    return out


def _move_latency_run(joints: int, rounds: int, telemetry_hz: int | None = None
                      ) -> dict[str, list[tuple[float, float]]]:
    """Board MOVEs with the harness's UART trace: from rest to a new pose, and while the arm moves
    (`rounds` of them, move_rounds): by kind, (request to ACK, the board's work on it) in ms
    (avrsim.trace_replies with split: the rest is the ACK waiting in the send path).
    telemetry_hz: None keeps the board's default."""
    from exo import avrsim
    from exo.link import Link, Nak
    trace = ensure_build() / f"move_trace_j{joints}.txt"
    kinds = []
    with avrsim.start(speed=0, seed=3, trace=trace, joints=joints) as board:
        with Link(board.port, heartbeat=HEARTBEAT) as lk:
            lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
            lk.param_set("host_timeout_ms", HOST_TIMEOUT_MS)
            if telemetry_hz:
                lk.param_set("telemetry_hz", min(telemetry_hz, lk.param_get("tick_hz")))
            lim = lk.info()["joints"]
            for r in move_rounds(joints, rounds, [j["q_min"] for j in lim], [j["q_max"] for j in lim]):
                lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
                lk.move(r["start"])
                kinds.append("MOVE_rest")
                lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL * 2)
                lk.move(r["goal"])
                kinds.append("MOVE_rest")
                lk.wait_telemetry(lambda t: t["state"] == MOVING, WALL)
                t_move = lk.next_telemetry(WALL)["t_us"]
                into_us = r["frames"] * 5000
                lk.wait_telemetry(lambda t: (t["t_us"] - t_move) % 2**32 >= into_us, WALL)
                try:
                    lk.move(r["then"])
                except Nak:
                    pass
                kinds.append(r["kind"])
                lk.wait_telemetry(lambda t: t["state"] in (IDLE, FAULT), WALL * 2)
        board.command("quit")
    moves = [(r[2], r[3]) for r in avrsim.trace_replies(trace, split=True) if r[0] == "MOVE"]
    trace.unlink(missing_ok=True)
    out: dict[str, list[tuple[float, float]]] = {}
    for kind, ms in zip(kinds, moves):
        out.setdefault(kind, []).append(ms)
    return out


def _move_how(v: list[tuple[float, float]]) -> str:
    """The set's size, median, and where the time went: the board's work and the wait in its send path."""
    total = np.array([t for t, _ in v])
    work = np.array([w for _, w in v])
    wait = total - work
    return (f"{len(v)} MOVEs, median {np.median(total):.2f} ms; the board's work on the request median "
            f"{np.median(work):.2f}, worst {work.max():.2f} ms, the ACK's wait behind frames queued or on the "
            f"wire median {np.median(wait):.2f}, worst {wait.max():.2f} ms ({100 * wait.sum() / total.sum():.0f} % "
            f"of the time)")


def _wait_motion(lk, started_before: int) -> dict:
    """Until telemetry shows the arm left IDLE after the command and came back (or faulted)."""
    seen = []

    def done(t):
        if t["state"] in (MOVING, STOPPING, HOLDING):
            seen.append(1)
        return t["state"] == FAULT or (bool(seen) and t["state"] == IDLE)
    return lk.wait_telemetry(done, WALL * 5)


def _throughput_run(sim_s: float) -> dict:
    from exo import avrsim
    from exo.kinematics import Exo3
    from exo.link import Link, LinkError
    from exo.planning import PlanningError, plan_reach
    stats_path = ensure_build() / "link_stats.json"
    arm = Exo3()
    tel = {"n": 0, "t0": None, "t1": None, "gaps": 0, "over0": 0, "over1": 0}
    period = 1e6 / TELEMETRY_HZ

    def on_tel(t):
        if tel["t0"] is None:
            tel["t0"], tel["over0"] = t["t_us"], t["overruns"]
        elif t["t_us"] - tel["t1"] > 1.5 * period:     # a frame later than one period: ticks were merged
            tel["gaps"] += 1
        tel["t1"], tel["over1"] = t["t_us"], t["overruns"]
        tel["n"] += 1

    faults, refusals, motions = [], [], 0
    wall0 = time.monotonic()
    with avrsim.start(speed=0, seed=5, stats=stats_path) as board:
        with Link(board.port, heartbeat=HEARTBEAT) as lk:
            lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
            lk.param_set("host_timeout_ms", HOST_TIMEOUT_MS)
            lk.param_set("telemetry_hz", TELEMETRY_HZ)
            lk.wait_telemetry(lambda t: True, WALL)
            time.sleep(0.1)                       # frames of the old rate still in flight
            lost0 = lk.lost_frames
            lk.subscribe(on_tel)
            k = 0
            while tel["t0"] is None or (tel["t1"] - tel["t0"]) / 1e6 < sim_s:
                pose = np.radians(POSES[k % len(POSES)])
                try:
                    if k % 2 == 0:
                        lk.move(pose.tolist(), duration=0)
                    else:
                        q = np.array(lk.last_telemetry["q_ref"])
                        lk.send_plan(plan_reach(arm.fk(q), arm.fk(pose)))
                    t = _wait_motion(lk, tel["n"])
                    motions += 1
                    if t["state"] == FAULT:
                        faults.append(t["faults"])
                        lk.clear()
                except (LinkError, PlanningError) as e:
                    refusals.append(str(e))
                k += 1
            lost = lk.lost_frames - lost0
            board_stats = lk.stats()
            info = lk.hello()
            wall = time.monotonic() - wall0
        harness = board.stats()
        board.command("quit")
    span = (tel["t1"] - tel["t0"]) / 1e6
    return {"frames": tel["n"], "span_s": span, "rate": round((tel["n"] - 1) / span, 2), "time_gaps": tel["gaps"],
            "overruns": tel["over1"] - tel["over0"],
            "lost": lost, "board_tx_dropped": board_stats["tx_dropped"], "stack_peak": info["stack_peak"],
            "tick_hz": info["tick_hz"],
            "harness": harness, "faults": faults, "refusals": refusals, "motions": motions, "wall_s": wall}


RATE_HZ = {3: 1000, 5: 500}   # CORE_TICK_HZ_MAX
RATE_MOTIONS = 4
RATE_TELEMETRY_HZ = {3: TELEMETRY_HZ, 5: 150}   # 5 joints' frames fit 181 a second on the line


def _rate_run(joints: int) -> dict:
    """RATE_MOTIONS motions at tick_hz RATE_HZ[joints]: 3 joints alternate board MOVEs and streamed reaches between
    POSES (as the throughput run), 5 joints board MOVEs 0.1 rad back and forth."""
    from exo import avrsim
    from exo.kinematics import Exo3
    from exo.link import Link
    from exo.planning import plan_reach
    arm = Exo3()
    with avrsim.start(speed=0, seed=7, joints=joints) as board:
        with Link(board.port, heartbeat=HEARTBEAT) as lk:
            lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
            lk.param_set("host_timeout_ms", HOST_TIMEOUT_MS)
            lk.param_set("tick_hz", RATE_HZ[joints])
            lk.param_set("telemetry_hz", RATE_TELEMETRY_HZ[joints])
            t0 = lk.wait_telemetry(lambda t: True, WALL)
            s0 = board.stats()
            q0 = np.array(t0["q_ref"])
            faults = []
            for k in range(RATE_MOTIONS):
                if joints == 3:
                    pose = np.radians(POSES[k % len(POSES)])
                    if k % 2 == 0:
                        lk.move(pose.tolist(), duration=0)
                    else:
                        lk.send_plan(plan_reach(arm.fk(np.array(lk.last_telemetry["q_ref"])), arm.fk(pose)))
                else:
                    lk.move((q0 + (0.1 if k % 2 == 0 else 0.0)).tolist(), duration=0)
                t1 = _wait_motion(lk, 0)
                if t1["state"] == FAULT:
                    faults.append(t1["faults"])
                    lk.clear()
            s1 = board.stats()
            tick_hz = lk.param_get("tick_hz")
        board.command("quit")
    busy = s1["cpu_load"] * s1["sim_s"] - s0["cpu_load"] * s0["sim_s"]
    span = s1["sim_s"] - s0["sim_s"]
    late = t1["overruns"] - t0["overruns"]
    return {"tick_hz": tick_hz, "span_s": span, "load": 100 * busy / span, "late": late,
            "late_per_1000": 1000 * late / (span * RATE_HZ[joints]), "faults": faults,
            "core_tick_median": s1["core_tick_cycles"]["median"], "core_tick_max": s1["core_tick_cycles"]["max"]}


def _rate_results(joints: int) -> dict[str, Result]:
    r = _rate_run(joints)
    what = ("board MOVEs and streamed reaches" if joints == 3 else "board MOVEs") + \
        f", {RATE_MOTIONS} motions, {r['span_s']:.1f} simulated s at tick_hz {r['tick_hz']:.0f}, telemetry " \
        f"{RATE_TELEMETRY_HZ[joints]} Hz; core_tick median {r['core_tick_median']:,}, worst {r['core_tick_max']:,} cycles" + \
        (f"; FAULTs: {r['faults']}" if r["faults"] else "")
    return {f"rate_fast_load_j{joints}": Result(round(r["load"], 1), "harness cpu_load (time not asleep, "
                                                 "the UART interrupts included) between two snapshots: " + what +
                                                 ("; reported only: its < 20 % target went with the retired tick "
                                                  "cycle targets (issue 18)" if joints == 3 else ""),
                                                 detail=r),
            f"rate_fast_late_j{joints}": Result(round(r["late_per_1000"], 2), f"{r['late']} late ticks "
                                                 f"(TELEMETRY.overruns) over the same run: " + what)}


def run_group(ctx: dict, sim_s: float = SIM_S) -> dict[str, Result]:
    lat = _latency_run()
    th = _throughput_run(sim_s)
    h = th["harness"]
    uart = h["uart"]
    res: dict[str, Result] = {}
    ctx["note"] = (f"The firmware ELF `make firmware` builds, in simavr at 16 MHz (exo.avrsim, "
                   f"firmware/sim/avr_harness.c) against the plant model, UART0 bridged to a pty at the "
                   f"firmware's 115200 baud (simavr frames each byte with 11 bits, so its line is about 9 % "
                   f"slower than the chip's 10-bit frames), exo.link on the host side. Throughput run: "
                   f"telemetry_hz {TELEMETRY_HZ} (tick {th['tick_hz']} Hz), {th['motions']} motions alternating board "
                   f"MOVEs "
                   f"and streamed spline reaches, {th['span_s']:.0f} simulated s in {th['wall_s']:.0f} wall s "
                   f"(simavr free-running). Latency run: a separate short run with the harness's UART trace "
                   f"(every byte with its CPU cycle): from the cycle the request's closing delimiter enters "
                   f"UART0 to the cycle the reply's first byte is written to UDR0, telemetry at "
                   f"{TELEMETRY_HZ} Hz for the requests of the spline reaches (a reply can wait behind the "
                   f"telemetry frame on the wire); the MOVE runs at the default rates (3 joints: "
                   f"{DEFAULT_RATES[3]}; 5: {DEFAULT_RATES[5]}), and once more from rest at {TELEMETRY_HZ} Hz. "
                   f"The host sends each MOVE from rest when telemetry shows the arm idle, so it tends to "
                   f"arrive just after a frame: tests/test_avr_latency.py bounds the worst phase.")
    extra = ""
    if th["faults"] or th["refusals"]:
        extra = f"; {len(th['faults'])} motions ended in FAULT, {len(th['refusals'])} refused"
    res["link_telemetry_rate"] = Result(
        th["rate"], f"{th['frames']:,} telemetry frames in {th['span_s']:.2f} s of board time (to 0.01 "
        f"frames/s: the frames' own micros() stamps jitter by a few us); {th['time_gaps']} steps between "
        f"stamps over 1.5 periods, {th['overruns']} late ticks (TELEMETRY.overruns: a late tick runs once for "
        f"the periods it missed, so their frames are never made)" + extra,
        baseline="paper: 20 Hz loop, angle read every 50 ms", detail=th)
    res["link_lost_frames"] = Result(
        th["lost"], f"exo.link's count of gaps in the board's frame sequence numbers (telemetry, ACKs, "
        f"events); board STATS tx_dropped {th['board_tx_dropped']}, harness pty overflow "
        f"{uart['pty_overflow']} bytes, UART bytes dropped {uart['tx_dropped']}")
    res["link_run_sim_s"] = Result(th["span_s"], f"board time from the first to the last telemetry frame "
                                   f"counted, {th['wall_s']:.0f} s of wall time")
    all_lat = [x for v in lat.values() for x in v]
    per = "; ".join(f"{k} median {np.median(v):.2f} ms, worst {max(v):.2f} ms ({len(v)})"
                    for k, v in sorted(lat.items()))
    if lat.get("GET_STATS"):
        res["link_ack_latency_median"] = Result(
            float(np.median(lat["GET_STATS"])), f"{len(lat['GET_STATS'])} GET_STATS", detail=lat)
    if lat.get("SEGMENT"):
        res["link_ack_latency_segment_median"] = Result(
            float(np.median(lat["SEGMENT"])), f"{len(lat['SEGMENT'])} SEGMENTs (the spline reaches' own "
            f"segments; the board checks each over its whole duration before the ACK)")
        res["link_ack_latency_segment_worst"] = Result(
            max(lat["SEGMENT"]), f"{len(lat['SEGMENT'])} SEGMENTs, as the median")
    for joints in (3, 5):
        mv = _move_latency_run(joints, MOVE_ROUNDS[joints])
        if mv.get("MOVE_rest"):
            res[f"link_move_rest_j{joints}_worst"] = Result(
                max(t for t, _ in mv["MOVE_rest"]), f"{_move_how(mv['MOVE_rest'])}: shortest moves between poses "
                f"30-70 % of each joint's range, the default rates ({DEFAULT_RATES[joints]})", detail=mv)
        if joints == 3:
            for kind in ("onward", "reversing"):
                v = mv.get(f"MOVE_{kind}")
                if v:
                    res[f"link_move_{kind}_j3_worst"] = Result(
                        max(t for t, _ in v), f"{_move_how(v)}, default rates: sent 20 to 300 ms into a "
                        f"shortest move, "
                        + ("to a target half the move again beyond its goal" if kind == "onward"
                           else "back to where the move started (the board stops, then goes)"), detail=mv)
    full = _move_latency_run(3, MOVE_ROUNDS_FULL_LINE, TELEMETRY_HZ).get("MOVE_rest")
    if full:
        res["link_move_rest_full_line_j3_worst"] = Result(
            max(t for t, _ in full), f"{_move_how(full)}: as the row above with the line 80 % full of "
            f"telemetry: a reply nearly always meets a frame on the wire (42 bytes, 3.9 ms at simavr's 11 bits "
            f"a byte)", detail={"MOVE_rest": full})
    if all_lat:
        res["link_ack_latency_max"] = Result(max(all_lat), f"{len(all_lat)} requests: {per}")
    static = ctx.get("static_ram_j3")
    free = f"; static RAM {static:,} + stack {th['stack_peak']:,} leaves {8192 - static - th['stack_peak']:,} " \
           f"of 8,192 bytes" if static else ""
    res["stack_peak"] = Result(
        th["stack_peak"], f"board_stack.c paints the RAM above .bss at reset and scans a slice per tick for the "
        f"lowest overwritten byte; read from INFO after the link run's moves and SEGMENT streaming" + free)
    ct = h["tick_cycles"]
    how_t = (f"harness GPIOR0 marks around run_tick() in main.cpp (ADC, load cells, core_tick, actuator output, "
             f"stack scan), {ct['n']:,} ticks of the throughput run (moving, telemetry at {TELEMETRY_HZ} Hz); "
             f"core_tick alone median "
             f"{h['core_tick_cycles']['median']:,}, worst {h['core_tick_cycles']['max']:,}; CPU load "
             f"{h['cpu_load']:.0%} (time not asleep)")
    res["firmware_tick_median"] = Result(ct["median"], how_t)
    res["firmware_tick_max"] = Result(ct["max"], how_t)
    for joints in (3, 5):
        res.update(_rate_results(joints))
    return res


def main() -> int:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else BUILD / "link.json"
    sim_s = float(sys.argv[2]) if len(sys.argv) > 2 else SIM_S
    ctx = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
    try:
        res = run_group(ctx, sim_s)
        data = {k: {"value": r.value, "method": r.method, "baseline": r.baseline, "detail": r.detail}
                for k, r in res.items()}
        data["_note"] = ctx.get("note", "")
    except Exception as e:            # the driver reports it in the table
        data = {"error": f"{type(e).__name__}: {e}"}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
