"""The board's whole-segment check (firmware/core/segment_check.c) against an
oracle in double, next to the check it replaced (the sampled cubic-Hermite
bound, taken from git at BEFORE_COMMIT), and what it costs on the AVR.

Quality: random quintics of two kinds, (a) the board's own moves from a moving
state to rest, (b) arbitrary coefficients; the oracle finds each one's true
position range and peak speed (numpy: the ends and every real stationary
point, plus 2,001 samples), then the limits are set a random margin (a fraction
of the coefficients' size, log-uniform from 1e-6 to 1e-1) inside or outside the
true extremes. A check must refuse every segment the oracle finds outside (a
violation accepted is a failure); of the segments inside, the share it refuses
is its false-refusal rate.

Cost: bench/avr/check_bench.c in simavr (cycles between GPIOR0 marks): the
check of one joint on a set of moves from moving states, planner_append
(conversion, check and continuity) of a host segment, 3 joints, and
planner_move_to of the link run's shortest MOVEs while the arm moves (the
same poses and instants, bench/link.py's move_rounds), onward and reversing,
the board's own work without the ticks that run in its yields."""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from common import ROOT, Result, Spec, ensure_build, run

BEFORE_COMMIT = "acd3bea"     # the last commit with the sampled cubic-Hermite check
SAMPLES = 20000
ST_OK = 0

FIGURES = {
    "check_violations_accepted": Spec("Segments accepted that leave a limit or the speed bound (oracle), "
                                      "new check", "segments", ("<=", 0), fmt="{:.0f}"),
    "check_false_refusals": Spec("False refusals: segments inside their bounds refused, new check", "%",
                                 fmt="{:.2f}"),
    "check_false_refusals_before": Spec("False refusals, the replaced check (sampled cubic Hermite)", "%",
                                        fmt="{:.2f}"),
    "check_violations_accepted_before": Spec("Segments accepted that leave a bound, the replaced check",
                                             "segments", fmt="{:.0f}"),
    "avr_check_joint_median": Spec("Whole-segment check of one joint on the AVR, median", "cycles",
                                   fmt="{:,.0f}"),
    "avr_check_joint_worst": Spec("Whole-segment check of one joint on the AVR, worst", "cycles",
                                  fmt="{:,.0f}"),
    "avr_move_onward_j3_worst": Spec("planner_move_to while moving, onward target, 3 joints, worst (no ticks in "
                                     "its yields)", "cycles", fmt="{:,.0f}"),
    "avr_move_reversing_j3_worst": Spec("planner_move_to while moving, reversing, 3 joints, worst (no ticks in its "
                                        "yields)", "cycles", fmt="{:,.0f}"),
    "avr_append_j3_median": Spec("planner_append of a host segment on the AVR (convert, check, continuity), "
                                 "3 joints, median", "cycles", fmt="{:,.0f}"),
}


def _old_check(out: Path):
    """The replaced check, built from git through cffi beside the current headers."""
    import cffi
    import importlib.util
    import sys
    src = out / "segment_check_before.c"
    src.write_text(subprocess.run(["git", "-C", str(ROOT), "show", f"{BEFORE_COMMIT}:firmware/core/segment_check.c"],
                                  check=True, capture_output=True, text=True).stdout)
    core = ROOT / "firmware" / "core"
    name = "_check_before"
    built = list(out.glob(f"{name}*.so"))
    if not built:
        ffi = cffi.FFI()
        ffi.cdef("unsigned char segment_check_joint(const double c[6], double duration, double q_min, "
                 "double q_max, double v_max);")
        ffi.set_source(name, '#include "core_config.h"\nunsigned char segment_check_joint(const double c[6], '
                       'double, double, double, double);',
                       sources=[str(src), str(core / "quintic.c"), str(core / "yield.c")],
                       include_dirs=[str(core)], define_macros=[("CORE_REAL_DOUBLE", "1"), ("CORE_JOINTS", "3")],
                       extra_compile_args=["-std=c99"], libraries=["m"])
        ffi.compile(tmpdir=str(out), verbose=False)
        built = list(out.glob(f"{name}*.so"))
    spec = importlib.util.spec_from_file_location(name, built[0])
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    sys.modules[name] = mod
    return mod


def _extremes(c, T):
    p = np.polynomial.Polynomial(c)
    dp = p.deriv()
    dense = np.linspace(0, 1, 2001)

    def crit(poly):
        poly = poly.trim(1e-13 * (np.abs(poly.coef).max() + 1e-300))
        pts = [0.0, 1.0]
        if poly.degree() > 0:
            pts += [r.real for r in poly.roots() if abs(r.imag) < 1e-9 and 0 <= r.real <= 1]
        return np.concatenate([pts, dense])
    tq, tv = crit(dp), crit(dp.deriv())
    return p(tq).min(), p(tq).max(), np.abs(dp(tv)).max() / T


def _cases(rng):
    """(coefficients, duration, q_min, q_max, v_max, inside) for SAMPLES segments."""
    from refs import hermite5_ref
    for i in range(SAMPLES):
        T = float(rng.uniform(0.1, 5))
        if i % 2 == 0:
            c = hermite5_ref(rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), rng.uniform(-2, 2),
                             rng.uniform(-1, 1), 0, 0, T)
        else:
            c = rng.uniform(-2, 2, 6)
        lo, hi, vpk = _extremes(c, T)
        size = float(np.abs(c).sum())
        margin = 10 ** rng.uniform(-6, -1) * size
        inside = rng.random() < 0.5
        which = rng.integers(3)        # the bound that is near: low, high, speed
        s = margin if inside else -margin - (2e-6 + 1.2e-7 * size)
        qmin, qmax, vmax = lo - 1, hi + 1, vpk * 2 + 1
        if which == 0:
            qmin = lo - s
        elif which == 1:
            qmax = hi + s
        else:
            vmax = vpk + s / T if inside else (vpk - margin / T) / (1 + 2e-5)
            if vmax <= 0:
                continue
        yield list(c), T, qmin, qmax, vmax, inside


def _quality(check) -> tuple[float, int, int]:
    rng = np.random.default_rng(18)
    refused_inside = n_inside = accepted_outside = 0
    for c, T, qmin, qmax, vmax, inside in _cases(rng):
        ok = check(c, T, qmin, qmax, vmax) == ST_OK
        if inside:
            n_inside += 1
            refused_inside += not ok
        else:
            accepted_outside += ok
    return 100.0 * refused_inside / n_inside, accepted_outside, n_inside


MOVE_ROUNDS = 40   # as bench/link.py's 3-joint MOVE run: 20 onward, 20 reversing


def write_move_cases(path: Path, joints: int = 3, rounds: int = MOVE_ROUNDS) -> None:
    """move_cases.h for check_bench.c: link.py's MOVE rounds as fractions of each joint's range."""
    from link import move_rounds
    rows = move_rounds(joints, rounds, [0.0] * joints, [1.0] * joints)

    def table(name, key):
        return (f"static const float {name}[][CORE_JOINTS] = {{\n"
                + ",\n".join("    {" + ", ".join(f"{x:.9g}f" for x in r[key]) + "}" for r in rows) + "\n};\n")
    path.write_text(f"/* written by bench/checks.py from bench/link.py's move_rounds */\n#define MOVE_CASES {len(rows)}\n"
                    + table("move_start", "start") + table("move_goal", "goal") + table("move_then", "then")
                    + "static const uint8_t move_frames[] = {" + ", ".join(str(r["frames"]) for r in rows) + "};\n"
                    + "static const uint8_t move_onward[] = {"
                    + ", ".join("1" if r["kind"] == "MOVE_onward" else "0" for r in rows) + "};\n")


def move_cost(cycles: Path, core: list[str], out: Path, kind: str, include: Path = ROOT / "firmware/core") -> dict:
    """check_bench.c's planner_move_to while moving (kind "onward" or "reversing") in simavr: cycles.c's figures.
    core: the sources, include: their headers (another commit's, for a before figure)."""
    from avr_tick import AVR_FLAGS, _measure
    write_move_cases(out / "move_cases.h")
    what = 3 if kind == "onward" else 4
    elf = out / f"check_bench{what}.elf"
    run(["avr-gcc", *AVR_FLAGS, "-DCORE_JOINTS=3", f"-DBENCH_CHECK_WHAT={what}", f"-I{include}",
         f"-I{out}", str(ROOT / "bench/avr/check_bench.c"), *core, "-Wl,--gc-sections", "-lm", "-o", str(elf)],
        f"building check_bench.c (MOVEs {kind})")
    return _measure(cycles, elf)


def run_group(ctx: dict) -> dict[str, Result]:
    from cbuild import load_motion
    out = ensure_build() / "checks"
    out.mkdir(parents=True, exist_ok=True)
    new = load_motion(real="double")
    old = _old_check(out)
    res = {}
    fr, bad, n = _quality(lambda c, *a: new.lib.segment_check_joint(new.ffi.new("real_t[6]", c), *a))
    fr0, bad0, _ = _quality(lambda c, *a: old.lib.segment_check_joint(old.ffi.new("double[6]", c), *a))
    how = (f"{SAMPLES:,} random quintics (half the board's moves from a moving state, half arbitrary), one bound "
           f"set 1e-6 to 1e-1 of the coefficients' size inside or outside the true extreme; {n:,} inside")
    res["check_violations_accepted"] = Result(bad, how + " (double build of the core)")
    res["check_false_refusals"] = Result(fr, how)
    res["check_false_refusals_before"] = Result(fr0, how + f"; the check at {BEFORE_COMMIT}")
    res["check_violations_accepted_before"] = Result(bad0, how + f"; the check at {BEFORE_COMMIT}")
    ctx["note"] = __doc__.split("\n\n", 1)[1].replace("\n", " ")

    from avr_tick import AVR_FLAGS, _cycles_tool, _measure
    avr = ensure_build() / "avr"
    avr.mkdir(parents=True, exist_ok=True)
    cycles = _cycles_tool(avr)
    core = sorted(str(p) for p in (ROOT / "firmware/core").glob("*.c") if p.stem != "persist_ram")
    for what, key in ((1, "check"), (2, "append")):
        elf = avr / f"check_bench{what}.elf"
        run(["avr-gcc", *AVR_FLAGS, "-DCORE_JOINTS=3", f"-DBENCH_CHECK_WHAT={what}",
             f"-I{ROOT / 'firmware/core'}", str(ROOT / "bench/avr/check_bench.c"), *core, "-Wl,--gc-sections",
             "-o", str(elf)], f"building check_bench.c ({key})")
        r = _measure(cycles, elf)
        if key == "check":
            m = f"bench/avr/check_bench.c: {r['ticks']} moves from moving states, one joint"
            res["avr_check_joint_median"] = Result(r["tick"]["median"], m, detail=r)
            res["avr_check_joint_worst"] = Result(r["tick"]["worst"], m, detail=r)
        else:
            res["avr_append_j3_median"] = Result(
                r["tick"]["median"], f"bench/avr/check_bench.c: {r['ticks']} host segments through via points, "
                f"worst {r['tick']['worst']:,}; no tick runs in its yields here", detail=r)
    for kind in ("onward", "reversing"):
        r = move_cost(cycles, core, avr, kind)
        res[f"avr_move_{kind}_j3_worst"] = Result(
            r["tick"]["worst"], f"bench/avr/check_bench.c: the link run's {r['ticks']} {kind} MOVEs (bench/link.py "
            f"move_rounds), median {r['tick']['median']:,} ({r['tick']['median'] / 16e3:.2f} ms at 16 MHz), worst "
            f"{r['tick']['worst'] / 16e3:.2f} ms; {'none' if not r['refused'] else 'some'} refused", detail=r)
    return res
