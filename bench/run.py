"""Run every benchmark and write bench/results.json and bench/RESULTS.md.

    .venv/bin/python bench/run.py            # what `make bench` runs
    .venv/bin/python bench/run.py --quick    # a short link run and fewer samples, for trying things out
                                             # (writes to build/bench/, not bench/)

Order: host planning first, alone, since it is wall-clock time; then the
firmware builds and sizes, the native-simulator tracking run, the GUI and gaze
runs, the REPLACE stream on simavr at real time (the host's own work counts, so
it runs with nothing beside it); then the long
simavr link run starts in its own process while the CPU-bound groups (AVR
cycle counts, trajectory fidelity) run at a lower priority beside it. Every
figure in RESULTS.md comes from this run; a group that fails leaves its
figures marked "not run" with the reason."""
from __future__ import annotations

import argparse
import datetime
import json
import platform
import subprocess
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import avr_tick  # noqa: E402
import checks  # noqa: E402
import fidelity  # noqa: E402
import gaze  # noqa: E402
import gui  # noqa: E402
import host_planning  # noqa: E402
import link  # noqa: E402
import memory  # noqa: E402
import replace  # noqa: E402
import tracking  # noqa: E402
from common import BUILD, ROOT, Result, ensure_build, nice, status, target_text  # noqa: E402

# table sections: (title, group module, figure names in order); stack_peak is measured by the link run
SECTIONS = [
    ("AVR control tick (simavr cycle count, real core)", avr_tick, list(avr_tick.FIGURES)),
    ("Whole-segment check (oracle in double; simavr cycles)", checks, list(checks.FIGURES)),
    ("Memory", memory, list(memory.FIGURES) + ["stack_peak"]),
    ("Link (real firmware in simavr, 115200 baud)", link, [k for k in link.FIGURES if k != "stack_peak"]),
    ("Host segment replacement (REPLACE streamed to the real firmware in simavr)", replace, list(replace.FIGURES)),
    ("Host planning", host_planning, list(host_planning.FIGURES)),
    ("Trajectory fidelity (executed through the C core in float)", fidelity, list(fidelity.FIGURES)),
    ("Tracking in simulation (native simulator)", tracking, list(tracking.FIGURES)),
    ("GUI (exo gui in headless chromium, native simulator at real time)", gui, list(gui.FIGURES)),
    ("Gaze (synthetic LSL stream at 120 Hz, dwell to motion)", gaze, list(gaze.FIGURES)),
]
SPECS = {**avr_tick.FIGURES, **checks.FIGURES, **memory.FIGURES, **link.FIGURES, **replace.FIGURES,
         **host_planning.FIGURES,
         **fidelity.FIGURES, **tracking.FIGURES, **gui.FIGURES, **gaze.FIGURES}


class Runner:
    def __init__(self) -> None:
        self.results: dict[str, Result] = {}
        self.errors: dict[str, str] = {}       # figure name -> why it was not measured
        self.ctx: dict = {}
        self.notes: dict[str, str] = {}        # group module name -> how it measured, in words
        self.t0 = time.monotonic()

    def log(self, text: str) -> None:
        print(f"[{time.monotonic() - self.t0:6.1f} s] {text}", flush=True)

    def take(self, names, results: dict[str, Result]) -> None:
        for name in names:
            spec = SPECS[name]
            r = results.get(name)
            if r is None:
                self.fail([name], "the benchmark produced no value for it")
            elif r.value is None:                 # the group says why it could not measure this one
                self.fail([name], r.method)
            else:
                self.results[name] = r
                mark = status(spec, r.value)
                self.log(f"{spec.label}: {spec.fmt.format(r.value)} {spec.unit}  "
                         f"({mark}{', target ' + target_text(spec) if spec.target else ''})")

    def fail(self, names, why: str) -> None:
        for name in names:
            self.errors[name] = why
            self.log(f"{SPECS[name].label}: not run: {why[:150]}")

    def group(self, title: str, module, names) -> None:
        self.log(f"{title} ...")
        try:
            results = module.run_group(self.ctx)
            self.notes[module.__name__] = self.ctx.pop("note", "")
            self.take(names, results)
        except Exception as e:
            self.ctx.pop("note", None)
            traceback.print_exc(file=sys.stderr)
            self.fail(names, f"{type(e).__name__}: {str(e).strip().splitlines()[0][:300]}")


def _git() -> str:
    try:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no",
                                "firmware", "host", "bench"], capture_output=True, text=True).stdout.strip()
        return rev + (" with uncommitted changes in firmware/, host/ or bench/" if dirty else "")
    except OSError:
        return "unknown"


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def write(runner: Runner, out: Path, elapsed: float, sim_s: float) -> None:
    meta = {"notes": runner.notes, "generated": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "commit": _git(), "cpu": _cpu(), "python": platform.python_version(),
            "command": "make bench", "elapsed_s": round(elapsed, 1), "link_sim_s_requested": sim_s}
    figures = {}
    for name, spec in SPECS.items():
        r = runner.results.get(name)
        value = None if r is None else r.value
        figures[name] = {
            "label": spec.label, "value": value, "unit": spec.unit, "status": status(spec, value),
            "target": None if spec.target is None else {"op": spec.target[0], "value": spec.target[1]},
            "baseline": None if r is None else r.baseline,
            "method": runner.errors.get(name, "") if r is None else r.method,
            **({"detail": r.detail} if r is not None and r.detail else {}),
        }
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"meta": meta, "figures": figures}, indent=1, default=float) + "\n")

    def cell(s: str) -> str:
        return str(s).replace("|", "\\|").replace("\n", " ")

    lines = ["# Benchmark results", "",
             "Generated by `make bench` (`bench/run.py`); every value below comes from that run, none is typed "
             "in. Do not edit by hand: run `make bench` again.", "",
             f"- generated: {meta['generated']}, commit {meta['commit']}",
             f"- machine: {meta['cpu']}, Python {meta['python']}; `make bench` took {elapsed / 60:.1f} min",
             "- raw numbers, units and details: [`results.json`](results.json)", ""]
    summary = []
    before_file = ROOT / "bench" / "before.json"
    before = json.loads(before_file.read_text())["figures"] if before_file.exists() else {}
    lines[-1:-1] = [f"- before: [`before.json`](before.json), the figures before issue 18's changes"]
    for title, module, names in SECTIONS:
        lines += [f"## {title}", ""]
        if runner.notes.get(module.__name__):
            lines += [runner.notes[module.__name__], ""]
        lines += ["| figure | value | before | target | status | paper / baseline | how measured |",
                  "|---|---|---|---|---|---|---|"]
        for name in names:
            spec, f = SPECS[name], figures[name]
            value = "not run" if f["value"] is None else f"{spec.fmt.format(f['value'])} {spec.unit}"
            b = before.get(name)
            was = "—" if b is None else f"{spec.fmt.format(b['value'])} {spec.unit} ({b['from']})"
            lines.append(f"| {cell(spec.label)} | {cell(value)} | {cell(was)} | {cell(target_text(spec))} | "
                         f"{f['status']} | "
                         f"{cell(f['baseline'] or '—')} | {cell(f['method'])} |")
            if spec.target is not None or f["value"] is None:
                summary.append(f"- {f['status']}: {spec.label}: {value} (target {target_text(spec)})")
        lines.append("")
    lines += ["## Targets", ""] + summary + [""]
    (out / "RESULTS.md").write_text("\n".join(lines))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short link run (60 simulated s), output in build/bench/")
    ap.add_argument("--out", type=Path, help="where to write results.json and RESULTS.md (default bench/)")
    args = ap.parse_args()
    sim_s = 60.0 if args.quick else link.SIM_S
    out = args.out or (BUILD if args.quick else ROOT / "bench")
    ensure_build()
    r = Runner()
    r.log(f"benchmarks: results to {out}; the simavr link run covers {sim_s:.0f} simulated s")

    r.group("host planning (alone, wall-clock)", host_planning, list(host_planning.FIGURES))
    r.group("firmware build and sizes (make firmware)", memory, list(memory.FIGURES))
    r.group("tracking on the native simulator", tracking, list(tracking.FIGURES))
    r.group("the GUI in headless chromium", gui, list(gui.FIGURES))
    r.group("gaze from a synthetic LSL stream", gaze, list(gaze.FIGURES))
    r.group("host segment replacement on the firmware in simavr (real time)", replace, list(replace.FIGURES))

    link_names = list(link.FIGURES)
    link_out = BUILD / "link.json"
    link_out.unlink(missing_ok=True)
    r.log(f"link on the real firmware in simavr: {sim_s:.0f} simulated s in the background ...")
    proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("link.py")), str(link_out), str(sim_s),
                             json.dumps(r.ctx)], stdout=subprocess.DEVNULL, stderr=open(BUILD / "link.log", "w"))
    nice(10)   # the CPU-bound groups must not starve the link run's reader and heartbeat
    r.group("AVR tick cycles (simavr)", avr_tick, list(avr_tick.FIGURES))
    r.group("trajectory fidelity through the C core", fidelity, list(fidelity.FIGURES))
    r.group("whole-segment check against an oracle", checks, list(checks.FIGURES))
    r.log("waiting for the link run ...")
    proc.wait()
    try:
        data = json.loads(link_out.read_text())
    except (OSError, ValueError) as e:
        data = {"error": f"the link run wrote no results ({e}); see {BUILD / 'link.log'}"}
    if "error" in data:
        r.fail(link_names, data["error"].splitlines()[0][:300])
    else:
        r.notes["link"] = data.pop("_note", "")
        r.take(link_names, {k: Result(v["value"], v["method"], v["baseline"], v.get("detail") or {})
                            for k, v in data.items()})

    elapsed = time.monotonic() - r.t0
    write(r, out, elapsed, sim_s)
    missed = [n for n in SPECS if status(SPECS[n], r.results[n].value if n in r.results else None) == "missed"]
    r.log(f"wrote {out / 'results.json'} and {out / 'RESULTS.md'} in {elapsed / 60:.1f} min; "
          f"{len(missed)} targets missed, {len(r.errors)} figures not measured")
    return 0


if __name__ == "__main__":
    sys.exit(main())
