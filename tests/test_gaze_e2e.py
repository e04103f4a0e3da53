"""Gaze to arm, end to end on the native simulator: a synthetic LSL gaze outlet in
the test (loopback) plays a scripted session in the tracker's frame (mm, with a
confidence channel): fixations on three reachable targets joined by saccades,
jitter, blinks (NaN samples and missing samples), a glance shorter than the
dwell, a fixation out of reach, and at last a stream that disappears while the
arm moves. Gaze time runs in simulated terms: sample time stamps advance `SPEED`
times faster than the wall clock, as the simulator does, and every decision of
the pipeline is taken on those time stamps.

Also: the `--lsl` telemetry outlet's samples against the CSV log's rows, and
`exo gaze calibrate` collecting its correspondences from the gaze stream."""
from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import pylsl  # noqa: E402  (exo[gaze], which make test installs)
import pylsl.util  # noqa: E402  (LostError)

import exo
from exo import protocol as P, sim
from exo.gaze.calibrate import Transform
from exo.gaze.fixation import IDT
from exo.gaze.intent import Intent
from exo.gaze.run import GazeLost, GazeRun
from exo.gaze.source import LslSource
from exo.gaze.workspace import Workspace
from exo.kinematics import Exo3

pytestmark = pytest.mark.sim
ROOT = Path(__file__).resolve().parent.parent
SPEED = 10.0
RATE = 120.0                 # gaze samples per simulated second
KIN = Exo3()
MID = np.array([-5.0, 40.0, 55.0])          # the simulator's start, deg


def rot(axis: int, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


TRUE = Transform(rot(2, 30.0) @ rot(0, -10.0), np.array([0.1, -0.3, 0.05]))   # tracker -> exo


def to_tracker(p_exo) -> np.ndarray:
    return (np.asarray(p_exo, float) - TRUE.t) @ TRUE.R         # R^T (p - t)


def at(d_deg) -> np.ndarray:
    return KIN.fk(np.radians(MID + np.asarray(d_deg, float)))


class Player:
    """A gaze outlet playing a script; time stamps are script time (simulated s)."""

    def __init__(self, name: str = "TestGaze") -> None:
        info = pylsl.StreamInfo(name, "Gaze", 4, RATE, pylsl.cf_double64, f"{name}-{os.getpid()}")
        chans = info.desc().append_child("channels")
        for label, unit in (("gaze_point_3d_x", "millimeters"), ("gaze_point_3d_y", "millimeters"),
                            ("gaze_point_3d_z", "millimeters"), ("confidence", "normalized")):
            c = chans.append_child("channel")
            c.append_child_value("label", label)
            c.append_child_value("unit", unit)
        self.outlet = pylsl.StreamOutlet(info)
        self.rng = np.random.default_rng(11)
        self.t = 0.0
        self.base = pylsl.local_clock()
        self.wall0 = time.monotonic()
        self.here = to_tracker(at([0, 0, 0]))
        self.why = lambda: ""

    def _pace(self) -> None:
        while (time.monotonic() - self.wall0) * SPEED < self.t:
            time.sleep(0.002)

    def sample(self, p_tracker, conf: float = 0.95) -> None:
        v = [math.nan] * 3 if p_tracker is None else list(np.asarray(p_tracker) * 1e3)
        self.outlet.push_sample(v + [conf], self.base + self.t)
        self.t += 1.0 / RATE
        self._pace()

    def skip(self, seconds: float) -> None:
        """Missing samples: nothing at all for a while."""
        self.t += seconds
        self._pace()

    def eyes_closed(self, until) -> None:
        """No gaze (confidence 0) until until(): the stream goes on, no fixation can form."""
        deadline = time.monotonic() + 60.0
        while not until():
            self.sample(None, conf=0.0)
            assert time.monotonic() < deadline, f"never: {self.why()}"

    def saccade(self, p_exo) -> None:
        goal = to_tracker(p_exo)
        for k in range(1, 6):                      # 40 ms
            self.sample(self.here + (goal - self.here) * k / 6)
        self.here = goal

    def fixate(self, seconds: float, until=None, blink_at: float | None = None, missing_at: float | None = None):
        """Jittered samples at the current point for `seconds` (simulated), then on until
        until() is true (a wearer looking at the target until the hand gets there)."""
        t0 = self.t
        deadline = time.monotonic() + 20.0
        while True:
            dt = self.t - t0
            if blink_at is not None and blink_at <= dt < blink_at + 0.15:
                self.sample(None, conf=0.0)           # a blink: NaN, no confidence
                continue
            if missing_at is not None and missing_at <= dt < missing_at + 0.01:
                self.skip(0.1)                        # 100 ms without samples
                continue
            self.sample(self.here + self.rng.normal(0, 0.0015, 3))
            if dt >= seconds and (until is None or until()):
                return
            assert time.monotonic() < deadline, f"the arm never got there: {self.why()}"


def near(arm, p, tol=0.003) -> bool:
    return bool(np.linalg.norm(arm.kin.fk(arm.q_ref) - p) < tol and arm.latest(fresh=False)["state"] == 1)


@pytest.fixture(scope="module")
def arm_sim():
    with sim.start(speed=SPEED) as h:
        yield h


def test_gaze_drives_the_arm_to_fixated_targets_and_stops_when_the_stream_goes(arm_sim, tmp_path):
    A, B, C = at([20, 0, 0]), at([0, 6, 20]), at([-20, -3, 0])
    G = at([0, -5, -25])                      # a glance
    U = np.array([0.8, 0.0, 0.3])             # out of reach
    D = at([50, 0, 30])                       # a long move, cut short by the stream's end
    player = Player()
    tf = TRUE.save(tmp_path / "t.json")
    transform = Transform.load(tf)
    with exo.connect(arm_sim.port) as arm:
        source = LslSource("type=Gaze,name=TestGaze", lost_after=3.0)
        assert source.map.scale == 1e-3 and source.map.conf == 3
        ws = Workspace(arm.kin)
        intent = Intent(transform=transform, fixations=IDT(0.1, 0.03), dwell=0.6, check=ws.check)
        s = arm.streamer(min_interval=0.0)
        run = GazeRun(arm, source, intent, s)
        failure = []

        def loop():
            try:
                run.run()
            except Exception as e:           # GazeLost expected at the end
                failure.append(e)
        with arm.log(tmp_path / "gaze.csv") as lg:
            th = threading.Thread(target=loop, daemon=True)
            th.start()
            player.why = lambda: ([e.text for e in run.events], [(t.status, t.reason) for t in s.targets],
                                  failure, arm.kin.fk(arm.q_ref), arm.status().fault)
            player.fixate(0.3)                            # where the hand already is
            player.saccade(A)
            player.fixate(1.0, until=lambda: near(arm, A))
            player.saccade(G)
            player.fixate(0.3)                            # glance: shorter than the dwell
            player.saccade(B)
            player.fixate(1.0, until=lambda: near(arm, B), blink_at=0.25, missing_at=0.45)
            player.saccade(U)
            player.fixate(1.0)                            # out of reach
            player.saccade(C)
            player.fixate(1.0, until=lambda: near(arm, C), blink_at=0.3)
            player.saccade(D)
            player.fixate(1.0, until=lambda: arm.latest(fresh=False)["state"] == 2 and
                          np.linalg.norm(arm.kin.fk(arm.q_ref) - C) > 0.01)
            t_cut = lg.elapsed
            del player.outlet                             # the tracker goes away mid-move
            th.join(30)
            assert not th.is_alive()
            time.sleep(0.3)
    (err,) = failure
    assert isinstance(err, GazeLost) and "stopped smoothly mid-move" in str(err), err
    sent = [t for t in s.targets if t.status == "sent"]
    assert len(s.targets) == 4 and len(sent) == 4, [(t.status, t.reason) for t in s.targets]
    for tg, goal in zip(sent, (A, B, C, D)):
        assert np.linalg.norm(tg.p - goal) < 0.005         # the fixated point, through the transform
    for bad in (G, U):
        assert all(np.linalg.norm(t.p - bad) > 0.03 for t in s.targets)
    kinds = [e.kind for e in run.events]
    assert kinds.count("rejected") == 1 and "unreachable" in next(e.text for e in run.events if e.kind == "rejected")
    assert any(e.kind == "glance" and 0.2 < e.duration < 0.6 for e in run.events)
    # stopped short of D, at rest, and smoothly: the reference's speed never jumps
    rows = list(csv.DictReader(open(tmp_path / "gaze.csv")))
    t = np.array([float(r["t"]) for r in rows])
    q = np.array([[float(r[f"q{j}_ref"]) for j in (1, 2, 3)] for r in rows])
    assert rows[-1]["state"] == "IDLE" and np.linalg.norm(KIN.fk(q[-1]) - D) > 0.02
    k = np.arange(0, len(t) - 10, 10)                            # 0.1 s steps: above the CSV's 1e-4 rad
    v = (q[k + 10] - q[k]) / (t[k + 10] - t[k])[:, None]
    assert np.all(np.abs(v) <= np.radians([5.0, 1.3, 3.6]) * 1.03 + 0.003)
    assert np.max(np.abs(np.diff(v, axis=0))) < 0.02              # no step in speed, the stop included
    cut = (t[k] > t_cut) & (np.abs(v[:, 0]) > 0.01)
    assert cut.any()                                               # it was moving when the stream went
    side = json.loads((tmp_path / "gaze.json").read_text())
    assert [m["kind"] for m in side["motions"]] == ["stream"] * 4


def pull_until(inlet, done, limit: float = 20.0):
    """Samples from a live outlet until done(a chunk just pulled) (or `limit` wall s)."""
    data, stamps = [], []
    end = time.monotonic() + limit
    while time.monotonic() < end:
        d, ts = inlet.pull_chunk(timeout=0.1)
        data += d
        stamps += ts
        if d and done(d):
            break
    return np.array(data, dtype=object if data and isinstance(data[0][0], str) else float), np.array(stamps)


def complete_rows(log_csv) -> list[dict]:
    """The rows of a log being written, without a last line still half written."""
    text = Path(log_csv).read_text()
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    return list(csv.DictReader(lines))


def last_seq(log_csv) -> int:
    return int(complete_rows(log_csv)[-1]["seq"])


def check_against_log(data, stamps, log_csv, speed):
    """The outlet's samples are the log's rows: same frames, same values (to the CSV's
    rounding), board time offset by a constant, LSL stamps increasing at board pace."""
    rows = list(csv.DictReader(open(log_csv)))
    assert len(rows) > 50
    by_seq = {int(r[0]): k for k, r in enumerate(data)}
    assert len(by_seq) == len(data)                        # each frame once
    missing = [int(r["seq"]) for r in rows if int(r["seq"]) not in by_seq]
    assert not missing, (missing[:5], len(missing), len(rows), data[:3, 0], data[-3:, 0])
    k = [by_seq[int(r["seq"])] for r in rows]               # every row's frame was published
    d = data[k]
    assert np.all(np.diff(k) > 0)                           # in the same order
    off = d[:, 1] - np.array([float(r["t"]) for r in rows])
    assert np.ptp(off) < 2e-6
    for j in (1, 2, 3):
        assert np.allclose(d[:, 1 + j], [float(r[f"q{j}"]) for r in rows], atol=6e-5)
        assert np.allclose(d[:, 4 + j], [float(r[f"q{j}_ref"]) for r in rows], atol=6e-5)
        assert np.allclose(d[:, 7 + j], [float(r[f"u{j}"]) for r in rows], atol=0.51)
        assert np.allclose(d[:, 10 + j], [float(r[f"f{j}"]) for r in rows], atol=0.051)
    names = {v["name"]: c for c, v in P.ARM_STATES.items()}
    assert [names[r["state"]] for r in rows] == list(d[:, 14].astype(int))
    assert np.all(np.diff(stamps) > 0)
    ts = stamps[k]
    dboard = np.diff(d[:, 1])
    # board time mapped to LSL: steps of the board's pace (a few shorter where the offset was revised down)
    ratio = np.diff(ts) / (dboard / speed)
    assert abs(np.median(ratio) - 1) < 0.1 and np.mean(np.abs(ratio - 1) < 0.3) > 0.95


def test_the_telemetry_outlet_carries_the_log_rows(arm_sim, tmp_path):
    from exo.gaze.lsl_out import publish
    with exo.connect(arm_sim.port) as arm:
        pub = publish(arm, name="exo-test-api")
        (info,) = pylsl.resolve_bypred("name='exo-test-api-telemetry'", 1, 10.0)
        inlet = pylsl.StreamInlet(info, max_buflen=60, recover=False)
        full = inlet.info(5.0)
        from exo.gaze.source import stream_channels
        labels, units = stream_channels(full)
        assert labels[:5] == ["seq", "board_t", "q1", "q2", "q3"] and units[2] == "radians" and units[-5] == "newtons"
        assert full.nominal_srate() == pytest.approx(arm.info["telemetry_hz"] * SPEED, rel=0.1)
        inlet.open_stream(5.0)
        (minfo,) = pylsl.resolve_bypred("name='exo-test-api-events'", 1, 10.0)
        markers = pylsl.StreamInlet(minfo, recover=False)
        markers.open_stream(5.0)
        time.sleep(0.2)
        with arm.log(tmp_path / "m.csv"):
            arm.move(arm.q_ref + np.radians([3.0, 1.0, -2.0]))
        pub.marker("host says hello")
        end = last_seq(tmp_path / "m.csv")
        data, stamps = pull_until(inlet, lambda d: any(int(r[0]) == end for r in d))
        texts = [m[0] for m in pull_until(markers, lambda d: d[-1][0] == "host says hello")[0]]
        pub.close()
    check_against_log(data, stamps, tmp_path / "m.csv", arm.clock.rate)
    assert "host says hello" in texts and any("MOVING" in t for t in texts), texts


@pytest.mark.parametrize("method", ["move", "spline"])
def test_cli_stream_from_lsl_and_record_with_lsl(arm_sim, tmp_path, method):
    """exo stream --input lsl:... --transform --log --lsl: a fixation moves the arm (a
    board MOVE, or a minimum hand jerk replan sent as REPLACE), the stream's end is
    reported; the exo's outlet carries the log's rows."""
    A = at([20, 0, 0] if method == "move" else [-15, 5, 0])   # not where the other run left the hand
    player = Player("CliGaze")
    TRUE.save(tmp_path / "t.json")
    log = tmp_path / "s.csv"
    env = {k: v for k, v in os.environ.items() if k != "EXO_PORT"}
    proc = subprocess.Popen([sys.executable, "-m", "exo.cli", "stream", "--input", "lsl:name=CliGaze",
                             "--transform", str(tmp_path / "t.json"), "--log", str(log), "--lsl", "--lost-after", "3",
                             "--method", method,
                             "--port", arm_sim.port], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=ROOT)
    try:
        (info,) = pylsl.resolve_bypred("name='exo-telemetry'", 1, 30.0)
        inlet = pylsl.StreamInlet(info, max_buflen=60, recover=False)
        inlet.open_stream(5.0)

        def arrived() -> bool:
            try:
                rows = complete_rows(log)
            except OSError:
                return False
            if not rows:
                return False
            q = [float(rows[-1][f"q{j}_ref"]) for j in (1, 2, 3)]
            return rows[-1]["state"] == "IDLE" and np.linalg.norm(KIN.fk(q) - A) < 0.003
        player.fixate(0.3)
        player.saccade(A)
        player.fixate(1.0, until=arrived)
        player.fixate(0.3)
        end = last_seq(log)
        data, stamps = pull_until(inlet, lambda d: any(int(r[0]) == end for r in d))
        del player.outlet
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err
    assert "gaze from LSL stream 'CliGaze'" in err and "gaze_point_3d_x" in err and "(mm)" in err
    said = "\n".join(ln for ln in err.splitlines() if "INFO|" not in ln)      # liblsl's own log aside
    assert "target 1: sent" in err and "gaze stream lost" in err and "the arm was at rest" in err, said
    rows = list(csv.DictReader(open(log)))
    seqs = {int(r[0]) for r in data}
    kept = [r for r in rows if int(r["seq"]) in seqs]
    assert len(kept) > 50
    part = tmp_path / "part.csv"
    with open(part, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(kept)
    check_against_log(data, stamps, part, SPEED)


def test_calibrate_collects_fixations_and_fits(arm_sim, tmp_path):
    """exo gaze calibrate --input --targets --port: the hand goes to each point, the
    wearer looks at it when asked; the fit recovers the true transform."""
    pts = np.array([at(d) for d in ([0, 0, 0], [15, 0, 0], [0, 4, 15], [-15, -3, 0], [8, 3, -15])])
    np.savetxt(tmp_path / "targets.csv", pts, delimiter=",")
    player = Player("CalGaze")
    env = {k: v for k, v in os.environ.items() if k != "EXO_PORT"}
    proc = subprocess.Popen([sys.executable, "-m", "exo.cli", "gaze", "calibrate", "--input", "lsl:name=CalGaze",
                             "--targets", str(tmp_path / "targets.csv"), "--port", arm_sim.port,
                             "-o", str(tmp_path / "cal.json"), "--save-points", str(tmp_path / "pairs.csv")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    said = lambda text: any(text in ln for ln in lines) or proc.poll() is not None
    try:
        for k, p in enumerate(pts, 1):    # look at each point when asked, until it is taken
            player.eyes_closed(until=lambda: said(f"point {k}/{len(pts)}: look"))
            player.saccade(p)
            player.fixate(0.0, until=lambda: said(f"point {k}: gaze"))
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(5)
    assert proc.returncode == 0, "".join(lines)
    tr = Transform.load(tmp_path / "cal.json")
    assert np.allclose(tr.R, TRUE.R, atol=0.02) and np.allclose(tr.t, TRUE.t, atol=0.005)
    assert tr.rms < 0.003 and "RMS residual" in out and "worst point" in out
    pairs = np.loadtxt(tmp_path / "pairs.csv", delimiter=",", skiprows=1)
    assert np.allclose(pairs[:, 3:], pts, atol=1e-6)


def test_exo_gui_publishes_its_telemetry_on_lsl(tmp_path):
    """`exo gui --lsl NAME` publishes the board's telemetry while the page serves."""
    name = f"exo-test-gui-{os.getpid()}"
    p = subprocess.Popen([sys.executable, "-m", "exo.cli", "gui", "--sim", "--sim-speed", "5", "--no-browser",
                          "--lsl", name, "--log-dir", str(tmp_path)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        found = pylsl.resolve_bypred(f"name='{name}-telemetry'", 1, 60.0)   # a loaded machine starts slowly
        assert found, f"no {name}-telemetry stream"
        inlet = pylsl.StreamInlet(found[0], recover=False)
        sample, ts = inlet.pull_sample(timeout=10.0)
        assert sample is not None and ts > 0
        assert found[0].channel_count() == len(sample)
    finally:
        p.terminate()
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate()
            pytest.fail(f"exo gui did not exit within 60 s of SIGTERM:\n{err[-3000:]}")
