"""AVR control tick in CPU cycles, counted by simavr on the real core built for
the ATmega2560 (bench/avr/tick_bench.c: an ideal arm, a four-segment move;
bench/avr/cycles.c counts the cycles between GPIOR0 marks), and the float
Horner baseline (bench/avr/horner_bench.c) and the forward-difference floor
(bench/avr/fd_bench.c) measured the same way."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from common import BUILD, ROOT, Result, Spec, ensure_build, run

F_CPU = 16e6
AVR_FLAGS = ["-mmcu=atmega2560", "-DF_CPU=16000000L", "-Os", "-flto", "-ffunction-sections",
             "-fdata-sections", "-std=gnu99"]
TICK_HZ_TARGET = 1000      # the targets budget 20 % of a 1 kHz tick

FIGURES = {
    "avr_tick_j3_median": Spec("AVR control tick, 3 joints, median", "cycles", target_text="reported", fmt="{:,.0f}"),
    "avr_tick_j3_worst": Spec("AVR control tick, 3 joints, worst", "cycles", target_text="reported", fmt="{:,.0f}"),
    "avr_tick_j5_median": Spec("AVR control tick, 5 joints, median", "cycles", target_text="reported", fmt="{:,.0f}"),
    "avr_tick_j5_worst": Spec("AVR control tick, 5 joints, worst", "cycles", target_text="reported", fmt="{:,.0f}"),
    "avr_tick_dry_j3": Spec("Smooth stop built in the tick where a host stream runs dry while moving, 3 joints",
                            "cycles", ("<=", 8000), fmt="{:,.0f}"),
    "avr_tick_dry_j5": Spec("Smooth stop built in the tick where a host stream runs dry while moving, 5 joints",
                            "cycles", ("<=", 12000), fmt="{:,.0f}"),
    "avr_stop_j3": Spec("Smooth stop built mid-move (a STOP, or a fault's stop inside the tick), 3 joints",
                        "cycles", ("<=", 8000), fmt="{:,.0f}"),
    "avr_stop_j5": Spec("Smooth stop built mid-move (a STOP, or a fault's stop inside the tick), 5 joints",
                        "cycles", ("<=", 12000), fmt="{:,.0f}"),
    "avr_horner_float_per_joint": Spec("Baseline: float Horner position + velocity, one joint, median",
                                       "cycles", target_text="baseline", fmt="{:,.0f}"),
    "avr_yield_stretch_j3": Spec("Longest stretch between yields while a move or a segment is checked and queued, 3 joints",
                                 "cycles", ("<", 16000), fmt="{:,.0f}"),
    "avr_yield_stretch_j5": Spec("Longest stretch between yields while a move or a segment is checked and queued, 5 joints",
                                 "cycles", ("<", 16000), fmt="{:,.0f}"),
    "avr_telemetry_frame_j3": Spec("Telemetry frame encoding in the tick, 3 joints", "cycles", fmt="{:,.0f}"),
    "avr_telemetry_frame_j5": Spec("Telemetry frame encoding in the tick, 5 joints", "cycles", fmt="{:,.0f}"),
    "avr_fd_floor_per_joint": Spec("Floor: exact int64 forward differences of position + velocity, one joint",
                                   "cycles", target_text="floor", fmt="{:,.0f}"),
    "avr_tick_bound_j3": Spec("Lower bound of a 1 kHz tick, 3 joints: trajectory floor + telemetry at 200 frames/s",
                              "cycles", target_text="reported", fmt="{:,.0f}"),
    "avr_tick_bound_j5": Spec("Lower bound of a 1 kHz tick, 5 joints: trajectory floor + telemetry at 200 frames/s",
                              "cycles", target_text="reported", fmt="{:,.0f}"),
}
LINK_FRAMES_HZ = 200       # the link target's telemetry rate


def _tools() -> None:
    missing = [t for t in ("avr-gcc", "cc") if shutil.which(t) is None]
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        missing.append("simavr headers (libsimavr-dev)")
    if missing:
        raise RuntimeError("missing " + ", ".join(missing) + ": run tools/install-deps.sh")


def _cycles_tool(out: Path) -> Path:
    exe = out / "cycles"
    run(["cc", "-O2", "-o", str(exe), str(ROOT / "bench/avr/cycles.c"), "-lsimavr", "-lelf", "-lutil", "-lm"],
        "building the cycle counter")
    return exe


def _tick_hz(joints: int, name: str = "CORE_TICK_HZ") -> int:
    """CORE_TICK_HZ (the default rate) or CORE_TICK_HZ_MAX as core_config.h sets it for this joint count."""
    out = run(["avr-gcc", "-mmcu=atmega2560", "-E", "-dM", f"-DCORE_JOINTS={joints}", "-x", "c",
               str(ROOT / "firmware/core/core_config.h")], f"reading {name}")
    for line in out.splitlines():
        if line.startswith(f"#define {name} "):
            return int(line.split()[2])
    raise RuntimeError(f"core_config.h defines no {name}")


def _measure(cycles: Path, elf: Path) -> dict:
    return json.loads(run([str(cycles), str(elf)], f"simavr on {elf.name}", timeout=300).strip().splitlines()[-1])


# tick_bench.c's refused(): GPIOR2 ("count" in the harness's JSON) = what << 5 | status
REFUSED_WHAT = {1: "MOVE", 2: "SEGMENT", 3: "START", 4: "REPLACE", 5: "STOP (no stop was built)",
                6: "wait for the board (it ran out: the board still moved)"}


def _refusal(r: dict) -> str:
    """What tick_bench.c's first refusal was, from the harness's JSON (r["refused"] set)."""
    from exo.protocol import status_name
    what, st = r["count"] >> 5, r["count"] & 0x1F
    name = REFUSED_WHAT.get(what, f"request {what}")
    return f"the benchmark's {name}" + (f" was refused: {status_name(st)}" if st else "")


def _tick_variant(cycles: Path, core: list[str], elf: Path, joints: int, defines: list[str], what: str) -> dict:
    """tick_bench.c with the core for `joints` joints and extra -D defines, built and run in simavr."""
    run(["avr-gcc", *AVR_FLAGS, f"-DCORE_JOINTS={joints}", *defines, f"-I{ROOT / 'firmware/core'}",
         str(ROOT / "bench/avr/tick_bench.c"), *core, "-Wl,--gc-sections", "-o", str(elf)], f"building {what}")
    return _measure(cycles, elf)


def run_group(ctx: dict) -> dict[str, Result]:
    _tools()
    out = ensure_build() / "avr"
    out.mkdir(parents=True, exist_ok=True)
    cycles = _cycles_tool(out)
    core = sorted(str(p) for p in (ROOT / "firmware/core").glob("*.c") if p.stem != "persist_ram")

    ctx["note"] = ("The real core (firmware/core, all modules) built for the ATmega2560 with avr-gcc -Os -flto "
                   "into bench/avr/tick_bench.c: an ideal arm (encoders read the reference), four host segments "
                   "through via points, then rest. simavr counts the CPU cycles between GPIOR0 writes around each "
                   "core_tick (trajectory evaluation, filter, safety checks, controllers and the telemetry frame "
                   "encoding, which happens inside it at the default 100 Hz, i.e. every other tick; the UART copy "
                   "is outside). The count is deterministic: no noise, one run suffices.")
    res: dict[str, Result] = {}
    per_joint = None
    horner = out / "horner.elf"
    try:
        run(["avr-gcc", *AVR_FLAGS, str(ROOT / "bench/avr/horner_bench.c"), "-Wl,--gc-sections", "-o",
             str(horner)], "building the Horner baseline")
        h = _measure(cycles, horner)
        per_joint = h["tick"]["median"]
        res["avr_horner_float_per_joint"] = Result(
            per_joint,
            f"bench/avr/horner_bench.c, one joint: tau = t/T, q and v by Horner (derivative coefficients "
            f"precomputed), v scaled by 1/T, 11 float multiplications and 9 additions; {h['ticks']} evaluations "
            f"over a segment, worst {h['tick']['worst']:,} (ARCHITECTURE.md noted about 2,450 for a similar loop)",
            detail=h)
    except RuntimeError as e:
        res["avr_horner_float_per_joint"] = Result(None, _why(e))

    res["avr_fd_floor_per_joint"] = _fd_floor(cycles, out)

    for joints in (3, 5):
        try:
            r = _tick_variant(cycles, core, out / f"tick{joints}.elf", joints, [],
                              f"the {joints}-joint tick benchmark")
        except RuntimeError as e:
            for key in ("median", "worst"):
                res[f"avr_tick_j{joints}_{key}"] = Result(None, _why(e))
            continue
        if r["faulted"]:
            for key in ("median", "worst"):
                res[f"avr_tick_j{joints}_{key}"] = Result(
                    None, f"not measured: the arm faulted during the benchmark move (tick_bench.c), so the "
                          f"ticks were those of a held arm", detail=r)
            continue
        hz = _tick_hz(joints)
        base = f"{joints * per_joint:,} cycles ({joints} x float Horner)" if per_joint else "Horner baseline not run"
        for key in ("median", "worst"):
            c = r["amortised"][key]
            note = (f"CORE_JOINTS={joints}, {key} of {r['ticks']} ticks: {c / F_CPU * 1e6:,.0f} us at 16 MHz, "
                    f"{c / (F_CPU / TICK_HZ_TARGET):.0%} of a 1 kHz tick, {c / (F_CPU / hz):.0%} of the "
                    f"default {hz} Hz tick")
            if r["refused"]:
                note += f"; WARNING: {_refusal(r)}, so the move was not the benchmark's"
            res[f"avr_tick_j{joints}_{key}"] = Result(c, note, baseline=f"{base}; paper: 20 Hz loop", detail=r)
        res[f"avr_tick_dry_j{joints}"] = _dry_tick(cycles, core, out, joints, hz)
        res[f"avr_stop_j{joints}"] = _stop_cost(cycles, core, out, joints, hz)
        res[f"avr_yield_stretch_j{joints}"] = _yield_stretch(cycles, core, out, joints)
        res[f"avr_telemetry_frame_j{joints}"] = frame = _frame_cost(cycles, core, out, joints)
        res[f"avr_tick_bound_j{joints}"] = _bound(joints, res["avr_fd_floor_per_joint"], frame)
    return res


def _yield_stretch(cycles: Path, core: list[str], out: Path, joints: int) -> Result:
    """A board move from rest, then the benchmark's host segments and a REPLACE mid-motion, at the
    fastest tick a PARAM_SET may choose (CORE_TICK_HZ_MAX: 1 kHz for 3 joints, 500 Hz for 5; from
    250 Hz down a move from rest is built in one piece), with the marks around the stretches between
    the core's yields (where the board runs a due tick): under one 1 kHz period, no tick waits a
    period for a MOVE, a SEGMENT or a REPLACE."""
    hz = _tick_hz(joints, "CORE_TICK_HZ_MAX")
    try:
        r = _tick_variant(cycles, core, out / f"tick{joints}_yields.elf", joints, ["-DBENCH_YIELDS"],
                          f"the {joints}-joint yield benchmark")
    except RuntimeError as e:
        return Result(None, _why(e))
    if r["refused"]:
        return Result(None, f"not measured: {_refusal(r)}", detail=r)
    return Result(r["tick"]["worst"], f"tick_bench.c with BENCH_YIELDS, tick at {hz} Hz: {r['ticks']} stretches over a move "
                  f"from rest (build, conversion), the benchmark's segments (validation, continuity check, "
                  f"conversion) and a REPLACE in the last of them (the state at the instant, continuity, check), "
                  f"median {r['tick']['median']:,}; "
                  f"target: one period of a 1 kHz tick", detail=r)


def _frame_cost(cycles: Path, core: list[str], out: Path, joints: int) -> Result:
    """The benchmark move with a telemetry frame every tick and with none: the difference of the mean
    ticks is what one frame costs the tick (codes, CRC and COBS; the UART copy is outside)."""
    mean = {}
    try:
        for every in (0, 1):
            r = _tick_variant(cycles, core, out / f"tick{joints}_telemetry{every}.elf", joints,
                              [f"-DBENCH_TELEMETRY={every}"], f"the {joints}-joint telemetry benchmark")
            if r["faulted"] or r["refused"]:
                return Result(None, "not measured: the telemetry benchmark move faulted" if r["faulted"] else
                              f"not measured: {_refusal(r)}", detail=r)
            mean[every] = r["tick"]["mean"]
    except RuntimeError as e:
        return Result(None, _why(e))
    return Result(round(mean[1] - mean[0]), f"tick_bench.c with a frame every tick (BENCH_TELEMETRY=1, mean "
                  f"{mean[1]:,.0f}) minus none (BENCH_TELEMETRY=0, mean {mean[0]:,.0f})")


def _bound(joints: int, fd: Result, frame: Result) -> Result:
    """What a 1 kHz tick costs at least: each joint's trajectory by the cheapest exact method, and the
    link target's 200 frames/s spread over the ticks, with filter, safety and controllers free."""
    if fd.value is None or frame.value is None:
        return Result(None, "not measured: needs the forward-difference floor and the telemetry frame")
    share = frame.value * LINK_FRAMES_HZ / TICK_HZ_TARGET
    return Result(round(joints * fd.value + share),
                  f"{joints} x {fd.value:,} (forward-difference floor) + {frame.value:,} x {LINK_FRAMES_HZ}/"
                  f"{TICK_HZ_TARGET} (a frame every {TICK_HZ_TARGET // LINK_FRAMES_HZ}th tick), with the filter, "
                  f"safety checks and controllers counted as free: with this frame encoding no tick that evaluates the "
                  f"trajectory exactly can cost less")


def _dry_tick(cycles: Path, core: list[str], out: Path, joints: int, hz: int) -> Result:
    """What the smooth stop adds to the tick where a host stream runs dry while moving: the tick in which
    the benchmark's third segment ends, with nothing after it (the board builds its stop there) minus the
    same tick with a fourth segment queued (only the move on to it). Both runs are the same until then,
    telemetry phase included; the whole dry tick is in the note."""
    ticks = {}
    try:
        for n in (3, 4):
            r = _tick_variant(cycles, core, out / f"tick{joints}_end3_{n}.elf", joints,
                              [f"-DBENCH_SEGMENTS={n}", "-DBENCH_THIRD_END"],
                              f"the {joints}-joint dry-stream benchmark ({n} segments)")
            if r["faulted"] or r["refused"] or r["ticks"] != 1:
                why = ("faulted" if r["faulted"] else _refusal(r) if r["refused"] else
                       f"framed {r['ticks']} ticks instead of one")
                return Result(None, f"not measured: in the {n}-segment run {why}", detail=r)
            ticks[n] = r["tick"]["worst"]
    except RuntimeError as e:
        return Result(None, _why(e))
    c = ticks[3] - ticks[4]
    return Result(c, f"tick_bench.c with BENCH_THIRD_END: the tick where the stream runs dry, {ticks[3]:,} cycles "
                     f"({ticks[3] / (F_CPU / hz):.0%} of the default {hz} Hz tick), minus the same tick with the "
                     f"stream going on, {ticks[4]:,}", detail={"dry_tick": ticks[3], "next_segment_tick": ticks[4]})


def _stop_cost(cycles: Path, core: list[str], out: Path, joints: int, hz: int) -> Result:
    """planner_stop() halfway through a board move, at its peak speed: the acceleration evaluated, the
    stop fitted and built in integers (board_stop.c). In the tick (a fault's smooth stop) it adds to that
    tick. A planner_stop that builds no stop (the reference frozen) counts as refused, not measured."""
    try:
        r = _tick_variant(cycles, core, out / f"tick{joints}_stop.elf", joints, ["-DBENCH_STOP"],
                          f"the {joints}-joint stop benchmark")
    except RuntimeError as e:
        return Result(None, _why(e))
    if r["refused"] or r["faulted"]:
        return Result(None, "not measured: the arm faulted" if r["faulted"] else f"not measured: {_refusal(r)}",
                      detail=r)
    c = r["tick"]["worst"]
    fast = _tick_hz(joints, "CORE_TICK_HZ_MAX")
    return Result(c, f"tick_bench.c with BENCH_STOP: {c / F_CPU * 1e3:.1f} ms at 16 MHz, {c / (F_CPU / hz):.0%} of "
                     f"the default {hz} Hz tick, {c / (F_CPU / fast):.1f} periods at {fast} Hz", detail=r)


def _fd_floor(cycles: Path, out: Path) -> Result:
    """What the trajectory alone costs a joint with the cheapest exact method at a fixed tick, against the
    per-joint share of the tick targets: the measured case for why those targets are out of reach."""
    elf = out / "fd.elf"
    try:
        run(["avr-gcc", *AVR_FLAGS, str(ROOT / "bench/avr/fd_bench.c"), "-Wl,--gc-sections", "-o", str(elf)],
            "building the forward-difference floor")
        r = _measure(cycles, elf)
    except RuntimeError as e:
        return Result(None, _why(e))
    if r["faulted"]:
        return Result(None, "not measured: the forward differences disagreed with the polynomials", detail=r)
    c = r["tick"]["median"]
    return Result(c, f"bench/avr/fd_bench.c: 5 + 4 chained int64 additions in AVR assembly, the tick's q and v "
                     f"their high words, checked against the polynomials; trajectory only, already "
                     f"{3 * c / 2000:.0%} of the 3-joint target and {5 * c / 3000:.0%} of the 5-joint one",
                  detail=r)


def _why(e: Exception) -> str:
    """The failing command's first compiler error, short enough for the table."""
    text = str(e)
    errors = [line.strip() for line in text.splitlines() if "error" in line]
    return text.splitlines()[0].split(":")[0] + (": " + errors[0] if errors else "")
