"""`exo info|status|move|reach|stop|hold|resume|clear|params|watch|stream|record`:
the arm from a terminal, over exo.api.

Every command takes --port PATH|auto|session:NAME (default $EXO_PORT, the
config file's port, else auto) and goes through an `exo serve` session when
one serves that port. Angles on the command line are degrees, positions
metres; --json output is SI. Exit status (docs/cli.md): 0 done; 1 motion
incomplete (stopped short, e.g. by another client's STOP) or another failure;
2 usage error, unreachable target, refused request, or a stream with skipped
targets; 3 fault raised (in words: joint, cause, value, bound); 4 board not
responding, port in use, or link lost; 5 protocol version mismatch; 130
interrupted (Ctrl-C: a moving arm is stopped smoothly first)."""
from __future__ import annotations

import argparse
import json
import math
import os
import select
import socket
import stat
import sys
import time
from typing import Any, Callable, Iterator
from urllib.parse import urlparse

import numpy as np

from . import protocol as P
from .streaming import parse_target
from .units import display_unit, shown_range
from .api import (Arm, ExoError, FaultError, LinkLostError, MotionIncomplete, NotResponding, PortInUse, Progress,
                  Refused, StreamTarget, Unreachable, UsageError, VersionError, connect)

EXIT_INTERRUPTED = 130
EXIT_SKIPPED = 2      # a stream with targets skipped or refused
LSL_HELP = "publish telemetry and events as LSL streams (exo-telemetry, exo-events; see docs/gaze.md)"
FAULT_TAIL = 1.0      # board s logged after a fault ended a motion
REASONS = [(UsageError, "usage"), (Unreachable, "unreachable target"), (FaultError, "fault raised"), (LinkLostError, ""),
           (PortInUse, "port in use"),
           (NotResponding, "board not responding"), (VersionError, "version mismatch"),
           (Refused, "refused"), (MotionIncomplete, "motion incomplete")]


# ------------------------------------------------------------------ helpers

def _err(args, msg: str) -> None:
    print(f"exo {args.command}: {' '.join(str(msg).split())}", file=sys.stderr, flush=True)


def _reason(e: ExoError) -> str:
    for cls, words in REASONS:
        if isinstance(e, cls):
            return f"{words}: {e}" if words else str(e)
    return str(e)


def _deg(a) -> str:
    return " ".join(f"{math.degrees(v):8.3f}" for v in a)


class Console:
    """stderr lines for events and a progress bar that redraws in place on a terminal."""

    def __init__(self, quiet: bool = False) -> None:
        self.tty = sys.stderr.isatty()
        self.quiet = quiet
        self._bar = False

    def line(self, text: str) -> None:
        if self._bar:
            sys.stderr.write("\r\x1b[2K")
            self._bar = False
        print(text, file=sys.stderr, flush=True)

    def event(self, ev: dict) -> None:
        if not self.quiet:
            self.line(f"  [{ev['t_us'] * 1e-6:9.3f} s] {ev['text']}")

    def progress(self, label: str, p: Progress) -> None:
        if self.quiet or not self.tty:
            return
        width = 24
        frac = p.fraction
        fill = int(round(frac * width))
        bar = "#" * fill + "." * (width - fill)
        dur = f"{p.duration:.1f}" if p.duration else "?"
        err = " ".join(f"{math.degrees(e):6.2f}" for e in p.error)
        state = "" if p.state == "MOVING" else f" {p.state}"
        sys.stderr.write(f"\r\x1b[2K{label} [{bar}] {frac:4.0%} {p.elapsed:6.1f}/{dur} s  err {err} deg{state}")
        sys.stderr.flush()
        self._bar = True

    def done(self) -> None:
        if self._bar:
            sys.stderr.write("\r\x1b[2K")
            sys.stderr.flush()
            self._bar = False


def _guard(fn: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """The API's errors as one stderr line and their exit status."""
    def run(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except ExoError as e:
            _err(args, _reason(e))
            return e.exit_status
        except BrokenPipeError:
            return quiet_broken_pipe()
        except ValueError as e:
            _err(args, f"usage: {e}")
            return 2
        except OSError as e:
            _err(args, e)
            return 2
        except KeyboardInterrupt:
            _err(args, "interrupted")
            return EXIT_INTERRUPTED
    return run


def quiet_broken_pipe() -> int:
    """stdout's reader left (`exo status | head -1`): end quietly with status 0, as `head` expects."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())     # the interpreter's last flush must not fail again
    except OSError:
        pass
    return 0


def _settings(args) -> dict:
    return getattr(args, "settings", None) or {}


def _port(args) -> str:
    """--port, else $EXO_PORT, else the config file's port, else auto."""
    return (getattr(args, "port", None) or os.environ.get("EXO_PORT") or _settings(args).get("port")
            or "auto")


def _connect(args) -> Arm:
    return connect(_port(args), timeout=getattr(args, "timeout", None) or 3.0)


def _interrupted(args, arm: Arm, console: Console) -> int:
    """Ctrl-C during a motion: stop smoothly, say where the arm came to rest."""
    console.done()
    console.line(f"exo {args.command}: interrupted: stopping the arm")
    try:
        arm.stop()
        st = arm.status()
        console.line(f"exo {args.command}: arm stopped ({st.state}) at{_deg(st.q)} deg")
    except ExoError as e:
        console.line(f"exo {args.command}: stopping failed: {_reason(e)}")
    return EXIT_INTERRUPTED


class _Session:
    """connect + event printing + optional log, as a context manager."""

    def __init__(self, args, console: Console, log: str | None = None) -> None:
        from .config import log_path
        self.args, self.console, self.log_path = args, console, log_path(log, _settings(args))
        self.arm: Arm | None = None
        self.log = None
        self.lsl = None

    def __enter__(self) -> Arm:
        self.arm = _connect(self.args)
        self.arm.on_event(self.console.event)
        self.arm.on_session_note(lambda text: self.console.line(f"  session: {text}"))
        if self.log_path:
            self.log = self.arm.log(self.log_path, command=" ".join(sys.argv[1:]) or self.args.command)
        if getattr(self.args, "lsl", False):
            from .gaze.lsl_out import publish
            self.lsl = publish(self.arm)
            self.console.line(f"lsl: publishing {self.lsl.describe()}")
        return self.arm

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.log is not None:
            if isinstance(exc, FaultError):
                self._record_tail(FAULT_TAIL)
            self.log.close()
            self.console.line(f"log: {self.log.path} ({self.log.frames} frames, "
                              f"{self.log.meta['lost_frames']} lost), sidecar {self.log.sidecar}")
        if self.lsl is not None:
            self.lsl.close()
        if self.arm is not None:
            self.arm.__exit__(exc_type, exc, tb)


    def _record_tail(self, seconds: float) -> None:
        """Keep logging a little after a fault, so the log shows the arm at rest:
        `seconds` of board time from the first row in FAULT (not from when the
        host got to it, which depends on how busy the host is)."""
        lg, arm = self.log, self.arm
        lg.stop_after = (lg.fault_t if lg.fault_t is not None else lg.elapsed) + seconds
        try:
            lg.full.wait(seconds / max(arm.clock.rate, 1.0) + 1.0)
        except KeyboardInterrupt:
            pass


def _summary(arm: Arm, res, as_json: bool) -> None:
    if as_json:
        d = {"kind": res.kind, "completed": res.completed, "duration": res.duration, "q": res.q.tolist(),
             "q_ref": res.q_ref.tolist(), "target_q": res.target_q.tolist(), "hand_error": res.hand_error,
             "lost_frames": res.lost_frames}
        print(json.dumps(d))
        return
    hand = f", hand error {res.hand_error * 1e3:.2f} mm" if res.hand_error is not None else ""
    print(f"{res.kind} done in {res.duration:.2f} s: q{_deg(res.q)} deg (target{_deg(res.target_q)}){hand}"
          + (f", {res.lost_frames} frames lost" if res.lost_frames else ""))


# ---------------------------------------------------------------- commands

@_guard
def cmd_info(args) -> int:
    with _connect(args) as arm:
        info = arm.info
        m = arm.model
        if args.json:
            print(json.dumps(dict(info, arm_model=None if m is None else
                                  {"name": m.name, "upper_arm": m.upper_arm, "forearm": m.forearm})))
            return 0
        print(f"firmware {info['firmware']} (build {info['build']}), protocol {info['protocol']}, "
              f"port {arm.link.port}")
        print(f"joints {info['n_joints']}, load cells {info['loadcells']}, queue {info['queue_capacity']} "
              f"segments, tick {info['tick_hz']} Hz, telemetry {info['telemetry_hz']} Hz")
        src = P.PARAM_SOURCES.get(info["params_source"], {"doc": "?"})["doc"]
        cause = ", ".join(info["reset_causes"]) or "unknown (a bootloader cleared it; docs/boot.md)"
        print(f"last reset {cause}; parameters {info['params_source_name']} ({src})")
        print("kinematics none for this joint count" if m is None else
              f"kinematics {m.name}, upper arm {m.upper_arm:.3f} m, forearm {m.forearm:.3f} m")
        print(f"{'joint':22s} {'actuator':8s} {'min deg':>9s} {'max deg':>9s} {'speed deg/s':>12s}")
        for js, j in zip(arm.spec.joints, info["joints"]):
            print(f"{js.name:22s} {j['actuator']:8s} {math.degrees(js.q_min):9.2f} {math.degrees(js.q_max):9.2f} "
                  f"{math.degrees(js.v_max):12.3f}")
    return 0


@_guard
def cmd_status(args) -> int:
    with _connect(args) as arm:
        st = arm.status()
        stats = arm.stats()
        if args.json:
            print(json.dumps(dict(st.to_dict(), stats=stats)))
            return 0
        print(f"state {st.state}, faults {'+'.join(st.faults) or 'none'}, queue {st.queue_depth}, "
              f"board time {st.t:.3f} s, overruns {st.overruns}")
        if st.fault:
            print(f"fault: {st.fault}")
        _joint_table(arm, st.q, st.q_ref, st.u)
        print("forces " + " ".join(f"{f:.1f}" for f in st.force) + " N")
        if st.hand is not None:
            print("hand " + " ".join(f"{v:.4f}" for v in st.hand) + " m")
        b = stats["board"]
        print(f"link: board received {b['rx_frames']} frames ({b['rx_bad_crc']} bad CRC, {b['rx_garbage']} garbage, "
              f"{b['rx_overflow']} lost to a full receive buffer), "
              f"sent {b['tx_frames']} ({b['tx_dropped']} dropped); host lost {stats['host']['lost_frames']}")
        if "session" in stats:
            ss = stats["session"]
            print(f"session {arm.link.session['name']} (pid {arm.link.session['pid']}): {ss['clients']} clients, "
                  f"control: {ss['controller'] or 'free'}; the session's link lost {ss['lost_frames']} frames, "
                  f"this client missed {ss['client_missed']}")
    return 0


def _joint_table(arm: Arm, q, q_ref, u) -> list[str]:
    lines = [f"{'joint':22s} {'q deg':>9s} {'ref deg':>9s} {'err deg':>9s} {'u':>7s}"]
    for js, a, r, c in zip(arm.spec.joints, q, q_ref, u):
        lines.append(f"{js.name:22s} {math.degrees(a):9.3f} {math.degrees(r):9.3f} "
                     f"{math.degrees(r - a):9.3f} {c:7.0f}")
    for ln in lines:
        print(ln)
    return lines


def _motion(args, run: Callable[[Arm, Callable[[Progress], None]], Any], label: str) -> int:
    console = Console(args.quiet)
    with _Session(args, console, args.log) as arm:
        try:
            res = run(arm, lambda p: console.progress(label, p))
        except KeyboardInterrupt:
            return _interrupted(args, arm, console)
        finally:
            console.done()
        _summary(arm, res, args.json)
    return 0


@_guard
def cmd_move(args) -> int:
    q = np.radians(args.q)

    def run(arm: Arm, progress):
        if len(q) != arm.n:
            raise UsageError(f"this arm has {arm.n} joints: give {arm.n} angles in degrees, got {len(q)}")
        if not np.all(np.isfinite(q)):
            raise UsageError(f"joint angles must be finite numbers of degrees, got {' '.join(map(str, args.q))}")
        return arm.move(q, duration=args.duration, progress=progress)
    return _motion(args, run, "move")


@_guard
def cmd_reach(args) -> int:
    def run(arm: Arm, progress):
        swivel = args.swivel if args.swivel in (None, "auto") else math.radians(float(args.swivel))
        wrist = None if args.wrist is None else math.radians(args.wrist)
        return arm.reach(args.p, duration=args.duration, method=args.method, progress=progress,
                         swivel=swivel, wrist=wrist)
    return _motion(args, run, "reach")


def _swivel_arg(text: str) -> str:
    if text != "auto":
        try:
            float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected degrees or 'auto', got {text!r}") from None
    return text


@_guard
def cmd_resume(args) -> int:
    return _motion(args, lambda arm, progress: arm.resume(wait=True, progress=progress), "resume")


def _simple(name: str) -> Callable[[argparse.Namespace], int]:
    @_guard
    def run(args) -> int:
        with _connect(args) as arm:
            getattr(arm, name)()
            if name == "hold":
                time.sleep(0.05 / max(arm.clock.rate, 1.0))
            st = arm.status()
            print(f"{name}: ok, state {st.state}, faults {'+'.join(st.faults) or 'none'}")
        return 0
    return run


@_guard
def cmd_params(args) -> int:
    args.rad = args.rad or _settings(args).get("units") == "rad"
    with _connect(args) as arm:
        action = args.action or "list"
        joint = None if args.joint is None else args.joint - 1
        if joint is not None and not 0 <= joint < arm.n:
            raise UsageError(f"--joint must be 1..{arm.n}, got {args.joint}")
        configured = arm.configured
        if action in ("list", "get"):
            if action == "list":
                rows = arm.params()
            else:
                spec = _param_spec(args.name)
                joints = [joint] if (spec["per_joint"] and joint is not None) else \
                    list(range(arm.n)) if spec["per_joint"] else [None]
                rows = [{"name": args.name, "joint": j, "value": arm.param(args.name, j), "unit": spec["unit"],
                         "doc": spec["doc"]} for j in joints]
            for r in rows:
                if r["name"] in configured and r["joint"] is None:
                    r["configured"] = configured[r["name"]]
            if args.json:
                print(json.dumps(rows if action == "list" or len(rows) > 1 else rows[0]))
            else:
                for r in rows:
                    _print_param(r, args.rad)
        elif action == "set":
            spec = _param_spec(args.name)
            if spec["per_joint"] and joint is None:
                raise UsageError(f"{args.name} is per joint: give --joint 1..{arm.n}")
            unit, k = display_unit(spec["unit"], args.rad)
            try:
                arm.set_param(args.name, args.value / k, joint)
            except Refused as e:
                if e.nak is None or e.nak.status != P.ST["PARAM_RANGE"]:
                    raise
                # the board's rule in the unit the value was given in
                raise Refused(f"{e.nak}: {args.name} = {args.value:g} {unit}; {shown_range(spec, args.rad)} "
                              f"({spec['doc']}): {spec.get('safe', '')}", e.nak) from None
            _print_param({"name": args.name, "joint": joint, "value": arm.param(args.name, joint),
                          "unit": spec["unit"], "doc": spec["doc"]}, args.rad)
        elif action == "save":
            arm.save_params()
            print("parameters saved to EEPROM")
        elif action == "defaults":
            arm.default_params()
            print("parameters reset to the firmware defaults (not saved: exo params save)")
    return 0


def _param_spec(name: str) -> dict:
    if name not in P.PARAMS:
        raise UsageError(f"unknown parameter '{name}'; known: {', '.join(P.PARAMS)}")
    return P.PARAMS[name]


def _print_param(r: dict, rad: bool = False) -> None:
    where = f"[{r['joint'] + 1}]" if r["joint"] is not None else ""
    unit, k = display_unit(r["unit"], rad)
    session = ""
    if "configured" in r:
        session = f" (this session; configured {r['configured'] * k:g}, put back when the session ends)"
    print(f"{r['name'] + where:20s} {r['value'] * k:12.6g} {unit:10s} {r['doc']}{session}")


@_guard
def cmd_watch(args) -> int:
    console = Console()
    with _Session(args, console) as arm:
        end = time.monotonic() + args.duration if args.duration else math.inf
        drawn = 0
        n = 0
        try:
            while time.monotonic() < end and (not args.count or n < args.count):
                st = arm.status()
                n += 1
                if args.json:
                    print(json.dumps(st.to_dict()), flush=True)
                else:
                    if sys.stdout.isatty() and drawn:
                        sys.stdout.write(f"\x1b[{drawn}F\x1b[J")
                    head = (f"t {st.t:10.3f} s  {st.state:8s} faults {'+'.join(st.faults) or 'none'}  "
                            f"queue {st.queue_depth}  forces " + " ".join(f"{f:.1f}" for f in st.force) + " N")
                    print(head)
                    drawn = 1 + len(_joint_table(arm, st.q, st.q_ref, st.u))
                    sys.stdout.flush()
                time.sleep(args.interval)
        except KeyboardInterrupt:
            return 0
    return 0


@_guard
def cmd_record(args) -> int:
    console = Console(args.quiet)
    session = _Session(args, console, args.file)
    with session as arm:
        lg = session.log
        lg.stop_after = args.duration
        try:
            frames = -1
            while not lg.full.wait(2.0):
                if lg.frames == frames:
                    raise NotResponding("telemetry stopped while recording")
                frames = lg.frames
        except KeyboardInterrupt:
            console.line(f"exo record: interrupted after {lg.elapsed:.2f} s")
    return 0


# -- stream
def _lines(spec: str, console: Console) -> Iterator[str]:
    """Target lines from stdin ('-') or UDP datagrams (udp://HOST:PORT; 'end' ends)."""
    if spec == "-":
        for line in sys.stdin:
            yield line
        return
    u = urlparse(spec)
    if u.scheme != "udp" or not u.port:
        raise ValueError(f"--input must be '-' or udp://HOST:PORT, got {spec!r}")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((u.hostname or "127.0.0.1", u.port))
        console.line(f"exo stream: listening on udp://{u.hostname or '127.0.0.1'}:{sock.getsockname()[1]}")
        while True:
            r, _, _ = select.select([sock], [], [], 0.2)
            if not r:
                continue
            data = sock.recv(65536).decode(errors="replace")
            for line in data.splitlines():
                if line.strip().lower() in ("end", "quit"):
                    return
                yield line
    finally:
        sock.close()


@_guard
def cmd_stream(args) -> int:
    console = Console(args.quiet)
    if args.input.startswith(("lsl:", "pupil:")):
        from .gaze.cli import stream_gaze
        return stream_gaze(args, _Session(args, console, args.log), console)

    def report(tg: StreamTarget) -> None:
        what = ("p " + " ".join(f"{v:.4f}" for v in tg.p) + " m") if tg.p is not None else ""
        q = f"q{_deg(tg.q)} deg" if tg.q is not None else ""
        text = f"target {tg.index + 1}: {tg.status}"
        if tg.status == "sent":
            text += f": {what + ' -> ' if what else ''}{q}"
        elif tg.reason:
            text += f": {tg.reason}"
        console.line(text)

    if args.waypoints:
        return _waypoints(args, console, report)
    if args.input == "-" and _stdin_is_a_file():
        console.line("exo stream: stdin is a file: only the newest target within --min-interval is kept; "
                     "--waypoints runs every line in order")
    with _Session(args, console, args.log) as arm:
        s = arm.streamer(min_interval=args.min_interval, duration=args.duration, on_target=report,
                         method=args.method)
        try:
            for line in _lines(args.input, console):
                if line.strip() and not line.lstrip().startswith("#"):
                    s.target(line)
            s.close(wait=True)
        except KeyboardInterrupt:
            s.__exit__(KeyboardInterrupt, None, None)
            return _interrupted(args, arm, console)
        c = s.counts
        st = arm.status()
        print(f"stream done: {c['sent']} sent, {c['skipped']} skipped, {c['superseded']} superseded, "
              f"{c['refused']} refused; arm {st.state} at{_deg(st.q)} deg")
    # targets that could not be run are a failure the caller must see (superseded ones are the design)
    return EXIT_SKIPPED if c["skipped"] or c["refused"] else 0


def _stdin_is_a_file() -> bool:
    try:
        return stat.S_ISREG(os.fstat(sys.stdin.fileno()).st_mode)
    except (OSError, ValueError):
        return False


def _waypoints(args, console: Console, report: Callable[[StreamTarget], None]) -> int:
    """--waypoints: each target in order, from rest to rest (reach for hand targets,
    move for joint targets); unreachable ones are skipped and said."""
    done = skipped = 0
    with _Session(args, console, args.log) as arm:
        try:
            for line in _lines(args.input, console):
                if not line.strip() or line.lstrip().startswith("#"):
                    continue
                tg = StreamTarget(done + skipped, None, None)
                try:
                    q, p, dur = parse_target(line, arm.n)
                    dur = dur if dur is not None else args.duration
                    if p is not None:
                        tg.p = p
                        res = arm.reach(p, duration=dur)
                    else:
                        res = arm.move(q, duration=dur)
                    tg.q, tg.status = res.q_ref, "sent"
                    done += 1
                except (ValueError, Unreachable, Refused) as e:
                    tg.status, tg.reason = "skipped", str(e)
                    skipped += 1
                report(tg)
        except KeyboardInterrupt:
            return _interrupted(args, arm, console)
        st = arm.status()
        print(f"waypoints done: {done} reached, {skipped} skipped; arm {st.state} at{_deg(st.q)} deg")
    return EXIT_SKIPPED if skipped else 0


# ---------------------------------------------------------------- parser

def register(subparsers) -> None:
    common = argparse.ArgumentParser(add_help=False)
    # SUPPRESS: given here it wins, not given it leaves the global option's value (exo --port P info)
    common.add_argument("--port", default=argparse.SUPPRESS, metavar="PATH|auto",
                        help="serial port, pyserial URL or session:NAME (default: $EXO_PORT, the config file's "
                             "port, else find the Mega on USB)")
    common.add_argument("--timeout", type=float, default=argparse.SUPPRESS, metavar="S",
                        help="seconds to wait for the board's first answer, bootloader included "
                             "(default: $EXO_HANDSHAKE_TIMEOUT, else 3)")
    motion = argparse.ArgumentParser(add_help=False)
    motion.add_argument("--duration", type=float, metavar="S",
                        help="duration, s (default: the shortest the joint speeds allow)")
    motion.add_argument("--log", metavar="FILE.csv", help="log telemetry to FILE.csv (+ FILE.json sidecar)")
    motion.add_argument("--json", action="store_true", help="print the result as JSON (SI units)")
    motion.add_argument("-q", "--quiet", action="store_true", help="no progress bar or event lines")
    motion.add_argument("--lsl", action="store_true", help=LSL_HELP)

    p = subparsers.add_parser("info", parents=[common], help="what the board reports (versions, joints, limits)")
    p.add_argument("--json", action="store_true", help="JSON output (SI units)")
    p.set_defaults(func=cmd_info)

    p = subparsers.add_parser("status", parents=[common], help="arm state, faults, joint angles, link counters")
    p.add_argument("--json", action="store_true", help="JSON output (SI units)")
    p.set_defaults(func=cmd_status)

    p = subparsers.add_parser("move", parents=[common, motion], help="minimum angle jerk move to joint angles (deg)")
    p.add_argument("q", nargs="+", type=float, metavar="Q", help="target joint angles Q1 Q2 Q3, deg")
    p.set_defaults(func=cmd_move)

    p = subparsers.add_parser("reach", parents=[common, motion],
                              help="minimum hand jerk straight line to a hand position (m)")
    p.add_argument("p", nargs=3, type=float, metavar="X", help="target hand position X Y Z, m")
    p.add_argument("--method", choices=("spline", "paper"), default="spline",
                   help="spline: exact joint spline (default); paper: seed 000's single quintic")
    p.add_argument("--swivel", type=_swivel_arg, metavar="DEG|auto",
                   help="5-DOF arm: swivel angle held over the reach, deg (default 155, seed 001); "
                        "auto: keep the present one")
    p.add_argument("--wrist", type=float, metavar="DEG",
                   help="5-DOF arm: forearm rotation (joint 5) at the end, deg (default: held)")
    p.set_defaults(func=cmd_reach)

    for name, text in (("stop", "decelerate smoothly to rest and drop the queue"),
                       ("hold", "freeze the reference where it is"),
                       ("clear", "leave FAULT once its cause is gone")):
        p = subparsers.add_parser(name, parents=[common], help=text)
        p.set_defaults(func=_simple(name))
    p = subparsers.add_parser("resume", parents=[common], help="continue after hold, following the motion to rest")
    p.add_argument("--log", metavar="FILE.csv", help="log telemetry to FILE.csv (+ FILE.json sidecar)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (SI units)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or event lines")
    p.set_defaults(func=cmd_resume)

    p = subparsers.add_parser("params", parents=[common], help="list, get, set, save or reset parameters")
    p.add_argument("action", nargs="?", choices=("list", "get", "set", "save", "defaults"),
                   help="default: list")
    p.add_argument("name", nargs="?", help="parameter name (get, set)")
    p.add_argument("value", nargs="?", type=float,
                   help="new value in the unit `exo params` shows (angles in degrees; --rad: radians)")
    p.add_argument("--rad", action="store_true", help="angles in radians (rad, rad/s) instead of degrees")
    p.add_argument("--joint", type=int, metavar="J", help="joint 1..N for per-joint parameters")
    p.add_argument("--json", action="store_true", help="JSON output")
    p.set_defaults(func=_params_checked)

    p = subparsers.add_parser("watch", parents=[common], help="live joint table")
    p.add_argument("--interval", type=float, default=0.2, metavar="S", help="refresh period, s (default %(default)g)")
    p.add_argument("--count", type=int, default=0, metavar="N", help="stop after N refreshes")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="stop after S wall seconds")
    p.add_argument("--json", action="store_true", help="one JSON status per line")
    p.set_defaults(func=cmd_watch)

    p = subparsers.add_parser("stream", parents=[common],
                              help="targets in real time (x y z m, or JSON), each replanned without a jump")
    p.add_argument("--input", default="-", metavar="-|udp://HOST:PORT|lsl:type=Gaze",
                   help="where targets come from: stdin (default), UDP datagrams ('end' ends), or an eye "
                        "tracker's LSL stream (gaze fixations; see docs/gaze.md)")
    p.add_argument("--min-interval", type=float, default=0.2, metavar="S",
                   help="debounce: at most one target per S wall seconds, the newest wins (default %(default)g)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="duration of each replanned move, s (default: the shortest the speeds allow)")
    p.add_argument("--method", choices=("move", "spline"), default="move",
                   help="move: each target a board MOVE (minimum angle jerk, default); spline: hand targets as "
                        "minimum hand jerk replans from the hand's state, fitted on the host and sent as REPLACE")
    p.add_argument("--log", metavar="FILE.csv", help="log telemetry to FILE.csv (+ FILE.json sidecar)")
    p.add_argument("-q", "--quiet", action="store_true", help="no event lines")
    p.add_argument("--waypoints", action="store_true",
                   help="run every target in order, each to rest (a file of waypoints), instead of newest-wins")
    p.add_argument("--lsl", action="store_true", help=LSL_HELP)
    from .gaze.cli import add_stream_options
    add_stream_options(p)
    p.set_defaults(func=cmd_stream)

    p = subparsers.add_parser("record", parents=[common], help="log telemetry for a duration")
    p.add_argument("file", metavar="FILE.csv")
    p.add_argument("--duration", type=float, required=True, metavar="S", help="board seconds to record")
    p.add_argument("-q", "--quiet", action="store_true", help="no event lines")
    p.add_argument("--lsl", action="store_true", help=LSL_HELP)
    p.set_defaults(func=cmd_record)


def _params_checked(args) -> int:
    need = {"get": ("name",), "set": ("name", "value")}.get(args.action or "list", ())
    for k in need:
        if getattr(args, k) is None:
            _err(args, f"params {args.action} needs {' and '.join(x.upper() for x in need)}")
            return 2
    return cmd_params(args)
