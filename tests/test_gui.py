"""`exo gui` in a real browser: Debian's chromium, headless, driven by Playwright
(which uses the system browser and downloads none). The GUI server runs in this
process on a native simulator at SPEED times real time; the test's own checks go
to the board through the same `exo.api` session (PARAM_GET, telemetry), never
through the page. Screenshots go to build/gui/."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

import exo
from exo import protocol as P, sim
from exo.api import EV_FAULT
from exo.gui import GuiServer

pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[1]
SHOTS = ROOT / "build" / "gui"
SPEED = 10.0
START_DEG = (0.0, 35.0, 55.0)
CHROMIUM = os.environ.get("EXO_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1500, "height": 1000}
WAIT = 30_000   # ms: generous, the machine is shared


# ------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def board():
    with sim.start(speed=SPEED, start_deg=START_DEG) as h:
        with exo.connect(h.port) as arm:
            yield arm


@pytest.fixture(scope="module")
def gui(board, tmp_path_factory):
    with GuiServer(board, log_dir=tmp_path_factory.mktemp("gui-logs")) as g:
        yield g


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


def open_page(browser, url: str, controls: bool = True):
    page = browser.new_page(viewport=VIEWPORT)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors
    page.goto(url)
    page.wait_for_function("window.exo && exo.tel && exo.config && exo.framesDrawn > 2", timeout=WAIT)
    if controls:
        page.wait_for_function("exo.you === true", timeout=WAIT)
    return page


@pytest.fixture(scope="module")
def shared_page(browser, gui, board):
    pg = open_page(browser, gui.url)
    yield pg
    pg.close()


@pytest.fixture
def page(shared_page, gui, board):
    """The shared page, in control, the arm at rest, its last replies forgotten."""
    wait_rest(board)
    pg = shared_page
    if not pg.evaluate("exo.you"):
        assert pg.evaluate("exo.request('take')")["ok"]
        pg.wait_for_function("exo.you === true", timeout=WAIT)
    pg.evaluate("exo.replies = {}; exo.lastMotion = null; exo.plan = null")
    yield pg
    assert not pg.errors, pg.errors


def wait_controller_gone(gui, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while gui.controller is not None and time.monotonic() < end:
        time.sleep(0.02)


def wait_rest(arm, timeout: float = 30.0) -> dict:
    """The first frame at rest (IDLE, empty queue)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        t = arm.latest()
        if P.state_name(t["state"]) == "IDLE" and t["queue_depth"] == 0:
            return t
        if P.state_name(t["state"]) == "FAULT":
            raise AssertionError(f"the simulator is in FAULT: {arm.describe_fault(tel=t)}")
    raise AssertionError("the arm did not come to rest")


def wait_state(arm, name: str, timeout: float = 20.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        t = arm.latest()
        if P.state_name(t["state"]) == name:
            return t
    raise AssertionError(f"the arm never became {name}")


def shot(page, name: str) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / name), full_page=True)


def fk_ref(q) -> np.ndarray:
    """Seed 000 Table I forward kinematics (DH: a2 0.27, a3 0.18, d1 0.1, alpha1 +90 deg), in numpy."""
    q1, q2, q3 = q
    r = 0.27 * math.cos(q2) + 0.18 * math.cos(q2 + q3)
    h = 0.27 * math.sin(q2) + 0.18 * math.sin(q2 + q3)
    return np.array([r * math.cos(q1), r * math.sin(q1), 0.1 + h])


def plan_and_go_xyz(page, p) -> dict:
    for k, v in zip("xyz", p):
        page.fill(f"#{k}", f"{v:.4f}")
    page.click("#btn-plan-xyz")
    page.wait_for_function("exo.replies.plan && exo.replies.plan.ok", timeout=WAIT)
    page.wait_for_function("!document.getElementById('btn-go').disabled", timeout=WAIT)
    plan = page.evaluate("exo.plan")
    plan["motion_id"] = go(page)
    return plan


def go(page) -> int:
    """Click Go; the id of the motion the server started."""
    page.evaluate("exo.replies.go = null")
    page.click("#btn-go")
    page.wait_for_function("exo.replies.go", timeout=WAIT)
    r = page.evaluate("exo.replies.go")
    assert r["ok"], r
    return r["motion_id"]


def motion_end(page, mid: int) -> dict:
    page.wait_for_function(f"exo.lastMotion && exo.lastMotion.id === {mid}", timeout=WAIT)
    return page.evaluate("exo.lastMotion")


def long_move(page, board) -> np.ndarray:
    """Start a move of the shoulder rotation across most of its range; the target (rad)."""
    q = np.degrees(board.q_ref)
    target = q.copy()
    target[0] = 50.0 if q[0] < 0 else -60.0
    for j, v in enumerate(target):
        page.fill(f"#q{j + 1}", f"{v:.2f}")
    page.click("#btn-plan-q")
    page.wait_for_function("exo.replies.plan && exo.replies.plan.ok && !document.getElementById('btn-go').disabled",
                           timeout=WAIT)
    mid = go(page)
    wait_state(board, "MOVING")
    return np.radians(target), mid


# --------------------------------------------------------------------- tests

# first in the file: no other page is open yet to share the CPU with
def test_fault_appears_in_words_within_200_ms_of_board_time(browser, tmp_path):
    # The simulator runs at half speed: the bound is on board time, and on a shared,
    # loaded machine the browser's wall-clock delays are not the GUI's (bench/gui.py
    # measures the same latency at real time).
    fault_at = 5.0                      # simulated s: after the page has loaded
    with sim.start(speed=0.5, faults=[f"encoder2:rail@{fault_at}s"]) as h, exo.connect(h.port) as arm, \
            GuiServer(arm, log_dir=tmp_path) as g:
        pg = open_page(browser, g.url)
        assert arm.status().state == "IDLE", "the page loaded too slowly: the fault came first"
        pg.wait_for_function("exo.tel.state === 'FAULT' && !document.getElementById('fault').hidden", timeout=WAIT)
        text = pg.inner_text("#fault")
        assert "joint 2" in text and "rail" in text.lower()
        deadline = time.monotonic() + 10
        while not g.session.fault_shown and time.monotonic() < deadline:
            time.sleep(0.01)
        fault_ev = [e for e in arm.events if e["kind"] == EV_FAULT][0]
        raised = fault_ev["t_us"] * 1e-6
        assert abs(raised - fault_at) < 0.1
        shown = g.session.fault_shown[0]["board_t"]   # board time when the server heard the page had drawn it
        assert 0 <= shown - raised <= 0.2, f"fault shown {1000 * (shown - raised):.0f} ms of board time late"
        shot(pg, "fault.png")
        # the cause persists (the encoder is still at its rail): Clear is refused with it
        r = pg.evaluate("exo.request('clear')")
        assert not r["ok"] and "still present" in r["error"]
        assert arm.status().state == "FAULT"
        pg.close()


def test_page_shows_the_arm_at_the_simulators_pose(page, board):
    st = board.status()
    tel = page.evaluate("exo.tel")
    assert page.inner_text("#state") == "IDLE"
    assert np.allclose(tel["q"], np.degrees(st.q), atol=0.2)
    # what the scene draws: the links of the measured arm, hand last, from FK of the measured angles
    drawn = page.evaluate("exo.scene()")
    assert drawn["arm"] is not None and len(drawn["arm"]) == 4
    assert np.allclose(drawn["arm"][-1], fk_ref(st.q), atol=1e-3)
    assert np.allclose(drawn["arm"][1], [0, 0, 0.1], atol=1e-6)        # the shoulder post
    assert page.evaluate("exo.config.workspace.length") > 500
    assert page.evaluate("exo.plots.joints.length") == 3
    shot(page, "page.png")


def test_typed_reach_moves_the_arm_to_the_target(page, board):
    q_goal = np.radians([8.0, 38.0, 62.0])
    p = fk_ref(q_goal)
    plan = plan_and_go_xyz(page, p)
    assert plan["kind"] == "reach" and plan["duration"] > 0
    assert len(plan["path"]) > 10 and np.allclose(plan["path"][-1], p, atol=1e-4)
    assert all(pk <= vm for pk, vm in zip(plan["peak_deg_s"], plan["v_max_deg_s"]))
    info = page.inner_text("#plan-info")
    assert "reach in" in info and "peak joint speeds" in info
    assert page.evaluate("exo.scene().path") > 10
    assert motion_end(page, plan["motion_id"])["ok"]
    wait_rest(board)
    st = board.status()
    assert np.max(np.abs(np.degrees(st.q - q_goal))) < 1.0
    assert np.linalg.norm(fk_ref(st.q) - p) < 2e-3
    # the after-motion plot, made from the motion's own log, is shown
    page.wait_for_function(f"exo.lastPlot && exo.lastPlot.id === {plan['motion_id']}", timeout=WAIT)
    assert page.evaluate("exo.lastPlot.plot").endswith(".png")
    page.wait_for_function("document.getElementById('afterplot').naturalWidth > 100", timeout=WAIT)
    shot(page, "reach.png")


def test_unreachable_target_shows_its_reason_and_sends_nothing(page, board, gui):
    before = len(gui.session.sent)
    q_ref = board.q_ref
    for k, v in zip("xyz", (0.9, 0.0, 0.1)):
        page.fill(f"#{k}", str(v))
    page.click("#btn-plan-xyz")
    page.wait_for_function("exo.replies.plan && !exo.replies.plan.ok", timeout=WAIT)
    info = page.inner_text("#plan-info")
    assert info.startswith("Not sent:") and "reach" in info.lower()
    assert "bad" in page.get_attribute("#x", "class")
    assert page.is_disabled("#btn-go")
    # a joint target outside its limits: the limit is named
    page.fill("#q2", "95")
    page.click("#btn-plan-q")
    page.wait_for_function("exo.replies.plan && !exo.replies.plan.ok && exo.replies.plan.error.includes('limits')",
                           timeout=WAIT)
    assert "joint 2" in page.inner_text("#plan-info")
    # a stale or unknown plan id is refused by the server too
    r = page.evaluate("exo.request('go', {plan_id: 12345})")
    assert not r["ok"]
    shot(page, "unreachable.png")
    assert len(gui.session.sent) == before
    assert np.allclose(board.q_ref, q_ref, atol=1e-4)
    assert board.status().state == "IDLE"


def pick_ray(cam: dict, px: float, py: float, plane_point: np.ndarray) -> np.ndarray:
    """numpy: the point under pixel (px, py) on the plane through plane_point facing the camera."""
    pos, tgt, up = (np.array(cam[k], float) for k in ("position", "target", "up"))
    f = (tgt - pos) / np.linalg.norm(tgt - pos)
    r = np.cross(f, up); r /= np.linalg.norm(r)
    u = np.cross(r, f)
    th = math.tan(math.radians(cam["fov"]) / 2)
    aspect = cam["width"] / cam["height"]
    nx, ny = px / cam["width"] * 2 - 1, 1 - py / cam["height"] * 2
    d = f + nx * th * aspect * r + ny * th * u
    t = np.dot(plane_point - pos, f) / np.dot(d, f)
    return pos + t * d


def project(cam: dict, p: np.ndarray) -> tuple[float, float]:
    pos, tgt, up = (np.array(cam[k], float) for k in ("position", "target", "up"))
    f = (tgt - pos) / np.linalg.norm(tgt - pos)
    r = np.cross(f, up); r /= np.linalg.norm(r)
    u = np.cross(r, f)
    v = p - pos
    th = math.tan(math.radians(cam["fov"]) / 2)
    aspect = cam["width"] / cam["height"]
    nx = np.dot(v, r) / np.dot(v, f) / (th * aspect)
    ny = np.dot(v, u) / np.dot(v, f) / th
    return (nx + 1) / 2 * cam["width"], (1 - ny) / 2 * cam["height"]


def test_cursor_pick_at_a_pixel_becomes_the_world_point_and_a_reach(page, board):
    page.evaluate("exo.setView({position: [0.6, -0.9, 0.6], target: [0.15, 0.0, 0.3], fov: 45})")
    cam = page.evaluate("exo.camera()")
    hand = np.array(page.evaluate("exo.tel.hand"))
    # a pixel a little right of and above the hand's image, whose point is reachable
    hx, hy = project(cam, hand)
    for dx, dy in ((25, -15), (-25, -15), (25, 15), (-25, 15)):
        px, py = round(hx + dx), round(hy + dy)
        expected = pick_ray(cam, px, py, hand)
        if board.kin.reachable(expected):
            break
    else:
        pytest.fail("no reachable pick near the hand")
    box = page.locator("#view3d canvas").bounding_box()
    page.check("#pick")
    page.mouse.click(box["x"] + px, box["y"] + py)
    page.wait_for_function("exo.lastPick && exo.replies.plan", timeout=WAIT)
    picked = np.array(page.evaluate("exo.lastPick"))
    typed = np.array([float(page.input_value(f"#{k}")) for k in "xyz"])
    assert np.linalg.norm(picked - expected) < 1e-4
    assert np.linalg.norm(typed - expected) < 1e-4
    page.wait_for_function("exo.plan && !document.getElementById('btn-go').disabled", timeout=WAIT)
    assert np.allclose(page.evaluate("exo.scene().target"), expected, atol=1e-4)
    shot(page, "pick.png")
    end = motion_end(page, go(page))
    assert end["ok"], end["text"]
    wait_rest(board)
    assert np.linalg.norm(fk_ref(board.status().q) - expected) < 2e-3


def test_parameter_change_reaches_the_board_and_out_of_range_is_refused(page, board):
    kp0 = board.param("kp", 1)
    sel = "#params input[data-name=kp][data-joint='1']"
    page.wait_for_selector(sel, timeout=WAIT)
    assert float(page.input_value(sel)) == pytest.approx(kp0, rel=1e-5)
    new = round(kp0 + 1.25, 3)
    try:
        page.fill(sel, str(new))
        page.press(sel, "Enter")
        page.wait_for_function("exo.replies.set_param && exo.replies.set_param.ok", timeout=WAIT)
        assert board.param("kp", 1) == pytest.approx(new, rel=1e-5)        # PARAM_GET on the board
        page.evaluate("exo.replies.set_param = null")
        page.fill(sel, "500")
        page.press(sel, "Enter")
        page.wait_for_function("exo.replies.set_param && !exo.replies.set_param.ok", timeout=WAIT)
        msg = page.inner_text("#params-msg")
        rng = P.PARAMS["kp"]
        assert f"allowed {rng['min']:g} to {rng['max']:g}" in msg        # the board's range, from its table
        assert "bad" in page.get_attribute(sel, "class")
        assert board.param("kp", 1) == pytest.approx(new, rel=1e-5)
        shot(page, "params.png")
    finally:
        board.set_param("kp", kp0, 1)


def test_angle_parameters_are_shown_and_taken_in_degrees(page, board):
    """As on the command line: path_tol (rad on the board) reads, is set and is refused in deg."""
    tol0 = board.param("path_tol", 1)                               # rad, PARAM_GET on the board
    sel = "#params input[data-name=path_tol][data-joint='1']"
    page.wait_for_selector(sel, timeout=WAIT)
    assert float(page.input_value(sel)) == pytest.approx(math.degrees(tol0), rel=1e-4)
    cells = page.locator("#params tr", has=page.locator("input[data-name=path_tol]")).locator("td")
    rng = P.PARAMS["path_tol"]
    assert cells.nth(1).inner_text() == "deg"
    assert cells.nth(2).inner_text() == f"{math.degrees(rng['min']):.4g} .. {math.degrees(rng['max']):.4g}"
    new = round(math.degrees(tol0) + 0.5, 3)
    try:
        page.evaluate("exo.replies.set_param = null")
        page.fill(sel, str(new))
        page.press(sel, "Enter")
        page.wait_for_function("exo.replies.set_param && exo.replies.set_param.ok", timeout=WAIT)
        assert board.param("path_tol", 1) == pytest.approx(math.radians(new), rel=1e-5)
        assert float(page.input_value(sel)) == pytest.approx(new, rel=1e-5)   # read back, in deg
        assert "deg (read back from the board)" in page.inner_text("#params-msg")
        page.evaluate("exo.replies.set_param = null")
        too_big = math.degrees(rng["max"]) + 5                       # fine in rad, too much in deg
        page.fill(sel, f"{too_big:.3f}")
        page.press(sel, "Enter")
        page.wait_for_function("exo.replies.set_param && !exo.replies.set_param.ok", timeout=WAIT)
        msg = page.inner_text("#params-msg")
        assert f"allowed {math.degrees(rng['min']):.4g} to {math.degrees(rng['max']):.4g} deg" in msg, msg
        assert board.param("path_tol", 1) == pytest.approx(math.radians(new), rel=1e-5)
    finally:
        board.set_param("path_tol", tol0, 1)


@pytest.mark.parametrize("how", ["button", "space", "escape"])
def test_stop_stops_a_moving_arm(page, board, how):
    target, mid = long_move(page, board)
    if how == "button":
        page.click("#btn-stop")
    else:
        page.click("#plots")                                   # focus outside any input
        page.keyboard.press("Space" if how == "space" else "Escape")
    t = wait_rest(board)
    q_ref = np.array(t["q_ref"])
    assert abs(q_ref[0] - target[0]) > math.radians(5), "the move ran to its end: it was not stopped"
    end = motion_end(page, mid)
    assert not end["ok"] and "stopped before its target" in end["text"]


def test_hold_and_resume(page, board):
    target, mid = long_move(page, board)
    page.click("#btn-hold")
    t = wait_state(board, "HOLDING")
    page.wait_for_function("document.getElementById('state').textContent === 'HOLDING'", timeout=WAIT)
    held = np.array(t["q_ref"])
    assert np.allclose(board.latest()["q_ref"], held, atol=1e-4)        # the reference stays frozen
    page.click("#btn-resume")
    wait_state(board, "MOVING")
    page.click("#btn-stop")
    wait_rest(board)
    assert not motion_end(page, mid)["ok"]


def test_a_second_tab_views_only_and_is_told_who_controls(page, browser, gui, board):
    other = open_page(browser, gui.url + "?name=observer", controls=False)
    try:
        text = other.inner_text("#control")
        assert text.startswith("View only:") and "tab" in text
        r = other.evaluate("exo.request('hold')")
        assert not r["ok"] and "view only" in r["error"]
        assert board.status().state == "IDLE"
        shot(other, "viewonly.png")
    finally:
        other.close()


def test_closing_the_controlling_page_mid_move_stops_the_arm(page, browser, board, gui):
    assert page.evaluate("exo.request('release')")["ok"]
    own = open_page(browser, gui.url + "?name=closing")        # takes the free control
    target, _ = long_move(own, board)
    own.close()
    t = wait_rest(board)
    assert abs(t["q_ref"][0] - target[0]) > math.radians(5)
    wait_controller_gone(gui)
    assert gui.controller is None


def test_recording_is_listed_and_downloadable(page, board, gui):
    page.fill("#rec-name", "session-a")
    page.click("#rec-start")
    page.wait_for_function("exo.tel.recording === 'session-a.csv'", timeout=WAIT)
    page.wait_for_timeout(300)
    page.click("#rec-stop")
    page.wait_for_function("[...document.querySelectorAll('#logs a')].some(a => a.textContent === 'session-a.csv')",
                           timeout=WAIT)
    href = page.get_attribute("#logs a:text-is('session-a.csv')", "href")
    body = urllib.request.urlopen(gui.url.rstrip("/") + href, timeout=10).read().decode()
    lines = body.splitlines()
    assert lines[0].startswith("seq,t") and len(lines) > 5
    shot(page, "recording.png")


def test_serving_beyond_loopback_needs_a_token(board, tmp_path):
    r = subprocess.run([sys.executable, "-m", "exo.cli", "gui", "--host", "192.0.2.7", "--no-browser"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "token" in r.stderr
    with pytest.raises(ValueError, match="token"):
        GuiServer(board, host="192.0.2.7", log_dir=tmp_path)
    with GuiServer(board, token="s3cret", log_dir=tmp_path) as g:
        base = f"http://127.0.0.1:{g.port}/"
        for url in (base, base + "ws", base + "files/x.csv"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(url, timeout=10)
            assert e.value.code == 403
        assert urllib.request.urlopen(g.url, timeout=10).status == 200
        # a websocket opened by another site's page is refused, token or not
        req = urllib.request.Request(base + "ws?token=s3cret", headers={
            "Origin": "http://evil.example", "Connection": "Upgrade", "Upgrade": "websocket",
            "Sec-WebSocket-Version": "13", "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="})
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req, timeout=10)
        assert e.value.code == 403


def test_cli_gui_sim_serves_the_page(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "exo.cli", "gui", "--sim", "--sim-speed", "5", "--no-browser",
                             "--log-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:"), proc.stderr.read() if proc.poll() is not None else url
        page = urllib.request.urlopen(url, timeout=10).read().decode()
        assert "<title>exo gui</title>" in page
        assert urllib.request.urlopen(url + "static/vendor/three.min.js", timeout=10).status == 200
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0


def test_a_five_joint_board_draws_the_five_dof_arm(browser, tmp_path):
    with sim.start(speed=SPEED, joints=5) as h, exo.connect(h.port) as arm, GuiServer(arm, log_dir=tmp_path) as g:
        pg = open_page(browser, g.url)
        drawn = pg.evaluate("exo.scene()")
        assert pg.evaluate("exo.config.n") == 5 and pg.evaluate("exo.plots.joints.length") == 5
        assert drawn["arm"] is not None and len(drawn["arm"]) == 3          # shoulder, elbow, wrist
        # the board names its arm model (HumanArm5): wrist targets are planned like hand ones
        assert type(arm.kin).__name__ == "HumanArm5"
        assert not pg.is_disabled("#x") and not pg.is_disabled("#btn-plan-xyz")
        for j in range(5):
            assert pg.is_visible(f"#q{j + 1}")
        shot(pg, "five_joints.png")
        pg.close()


def test_each_motion_is_replayed_on_the_simulator_and_overlaid(browser, board, tmp_path):
    from exo.log import load
    wait_rest(board)
    with GuiServer(board, log_dir=tmp_path, compare_sim=True) as g:
        pg = open_page(browser, g.url)
        try:
            q = np.degrees(board.q_ref) + np.array([4.0, 1.0, -3.0])
            for j, v in enumerate(q):
                pg.fill(f"#q{j + 1}", f"{v:.2f}")
            pg.click("#btn-plan-q")
            pg.wait_for_function("exo.plan && !document.getElementById('btn-go').disabled", timeout=WAIT)
            mid = go(pg)
            assert motion_end(pg, mid)["ok"]
            pg.wait_for_function(f"exo.lastCompare && exo.lastCompare.id === {mid}", timeout=60_000)
            cmp = pg.evaluate("exo.lastCompare")
            assert cmp.get("plot", "").endswith("-vs-sim.png"), cmp
            pg.wait_for_function("document.getElementById('compareplot').naturalWidth > 100", timeout=WAIT)
            sim_log = load(tmp_path / cmp["plot"].replace("-vs-sim.png", "-sim.csv"))
            assert np.max(np.abs(np.degrees(sim_log.q[-1]) - q)) < 1.0       # the replay reached the same target
            shot(pg, "compare.png")
        finally:
            pg.close()


def test_malformed_requests_are_refused_and_send_nothing(board, tmp_path):
    import asyncio
    import concurrent.futures
    import aiohttp
    bad = [
        "not json", "[1, 2]", {"cmd": "plan"}, {"cmd": "plan", "target": "p"}, {"cmd": "plan", "target": {"p": [1, 2]}},
        {"cmd": "plan", "target": {"p": ["a", 0, 0]}}, {"cmd": "plan", "target": {"p": [float("nan"), 0, 0]}},
        {"cmd": "plan", "target": {"q_deg": [0, 0]}}, {"cmd": "plan", "target": {"q_deg": [0, 500, 0]}},
        {"cmd": "plan", "target": {"p": [0.2, 0, 0.4]}, "duration": -1},
        {"cmd": "plan", "target": {"p": [0.2, 0, 0.4]}, "method": "teleport"},
        {"cmd": "go", "plan_id": "x"}, {"cmd": "go", "plan_id": 999}, {"cmd": "go"},
        {"cmd": "set_param", "name": "kp", "joint": 0, "value": "nan"},
        {"cmd": "set_param", "name": "kp", "joint": 7, "value": 1},
        {"cmd": "set_param", "name": "kp", "joint": "one", "value": 1},
        {"cmd": "set_param", "name": "kp", "value": 1}, {"cmd": "set_param", "name": "warp", "value": 1},
        {"cmd": "set_param", "name": "stop_time", "value": 1e9}, {"cmd": "record_start", "name": "../../etc/x"},
        {"cmd": "teleport"}, {"cmd": None},
    ]
    wait_rest(board)
    q_ref = board.q_ref
    kp = board.param("kp", 0)
    with GuiServer(board, log_dir=tmp_path) as g:
        async def run() -> list[dict]:
            async with aiohttp.ClientSession() as http:
                async with http.ws_connect(f"http://127.0.0.1:{g.port}/ws") as ws:
                    replies = []
                    for i, req in enumerate(bad):
                        await ws.send_str(req if isinstance(req, str) else json.dumps(dict(req, id=i)))
                        while True:
                            m = json.loads((await ws.receive(timeout=30)).data)
                            if m["type"] == "reply":
                                replies.append(m)
                                break
                    return replies
        # in a thread of its own: Playwright's sync API keeps an event loop running in this one
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            replies = pool.submit(asyncio.run, run()).result(120)
        assert g.session.sent == []
    assert [r["ok"] for r in replies] == [False] * len(bad), [r for r in replies if r["ok"]]
    assert all(r["error"] for r in replies)
    assert np.allclose(board.q_ref, q_ref, atol=1e-4) and board.status().state == "IDLE"
    assert board.param("kp", 0) == kp
