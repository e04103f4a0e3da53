"""`exo gui` through an `exo serve` session shows where another client sends the arm:
the session's goal notice drawn as its own marker (not the page's target sphere) at
the hand position of the target (seed 000's forward kinematics in numpy), labelled
with its source, gone when the motion ends or is stopped. Headless Debian chromium
driven by Playwright, as tests/test_gui.py; the session on the native simulator."""
from __future__ import annotations

import math
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import exo
from exo.gui import GuiServer
from exo.motion import IDLE, MOVING

pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[1]
SHOTS = ROOT / "build" / "gui"
SPEED = 5.0
CHROMIUM = os.environ.get("EXO_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
WAIT = 30_000   # ms: generous, the machine is shared


def fk_ref(q) -> np.ndarray:
    """Seed 000 Table I forward kinematics (DH: a2 0.27, a3 0.18, d1 0.1, alpha1 +90 deg), in numpy."""
    q1, q2, q3 = q
    r = 0.27 * math.cos(q2) + 0.18 * math.cos(q2 + q3)
    h = 0.27 * math.sin(q2) + 0.18 * math.sin(q2 + q3)
    return np.array([r * math.cos(q1), r * math.sin(q1), 0.1 + h])


@pytest.fixture
def served(tmp_path, monkeypatch):
    """`exo serve --sim` in a private runtime directory."""
    monkeypatch.setenv("EXO_RUNTIME_DIR", str(tmp_path / "run"))
    monkeypatch.delenv("EXO_PORT", raising=False)
    monkeypatch.delenv("EXO_SESSION", raising=False)
    proc = subprocess.Popen([sys.executable, "-m", "exo.cli", "serve", "--sim", "--speed", str(SPEED)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ),
                            cwd=ROOT)
    ready, _, _ = select.select([proc.stdout], [], [], 60)
    if not (ready and proc.stdout.readline().strip()):
        proc.kill()
        raise AssertionError(f"exo serve printed no socket: {proc.communicate(timeout=10)[1]}")
    yield proc
    proc.send_signal(signal.SIGINT)
    try:
        proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


def open_page(browser, url: str):
    page = browser.new_page(viewport={"width": 1500, "height": 1000})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors
    page.goto(url)
    page.wait_for_function("window.exo && exo.tel && exo.config && exo.framesDrawn > 2 && exo.you === true",
                           timeout=WAIT)
    return page


def wait_goal(page, pred_js: str) -> dict:
    page.wait_for_function(f"(() => {{ const s = exo.scene(); return {pred_js}; }})()", timeout=WAIT)
    return page.evaluate("exo.scene()")


def test_another_client_s_goal_is_drawn_labelled_and_cleared_on_stop(served, browser, tmp_path):
    with exo.connect(session=True) as gui_arm, GuiServer(gui_arm, log_dir=tmp_path / "logs") as gui, \
            exo.connect(session=True) as mover:
        page = open_page(browser, gui.url)
        try:
            # the page's own motion: its own target sphere, no goal marker
            p_own = fk_ref(gui_arm.q_ref + np.radians([8.0, 0.0, 0.0]))
            for k, v in zip("xyz", p_own):
                page.fill(f"#{k}", f"{v:.4f}")
            page.click("#btn-plan-xyz")
            page.wait_for_function("exo.replies.plan && exo.replies.plan.ok && "
                                   "!document.getElementById('btn-go').disabled", timeout=WAIT)
            page.click("#btn-go")
            page.wait_for_function("exo.lastMotion && exo.lastMotion.ok", timeout=WAIT)
            s = page.evaluate("exo.scene()")
            assert s["target"] is not None and s["goal"] is None and s["goalLabel"] is None
            gui_arm.release_control()
            page.evaluate("exo.plan = null")

            # another client's joint target: the marker at its hand position, labelled
            mover.link.wait_telemetry(lambda t: t["state"] == IDLE, 30)
            target = mover.q_ref + np.radians([-20.0, 10.0, 15.0])
            mover.move(target, 30.0, wait=False)
            s = wait_goal(page, "s.goal !== null")
            np.testing.assert_allclose(s["goal"], fk_ref(target), atol=1e-4)
            me = mover.link.welcome["client"]
            assert s["goalLabel"].startswith("joint target · ") and f"client {me} " in s["goalLabel"]
            assert s["goal"] != s["target"]
            readout = page.inner_text("#goal-readout")
            assert "going for: joint target" in readout and f"client {me} " in readout
            page.wait_for_function("exo.scene().goalLine === 2", timeout=WAIT)     # hand to goal
            box = page.locator("#goal-label").bounding_box()
            view = page.locator("#view3d").bounding_box()
            assert view["x"] <= box["x"] <= view["x"] + view["width"]
            assert view["y"] <= box["y"] + box["height"] / 2 <= view["y"] + view["height"]

            # a gaze fixation streamed by it replaces the goal, with the gaze point
            p = fk_ref(target + np.radians([10.0, -5.0, 5.0]))
            streamer = mover.streamer(min_interval=0.0, duration=30.0)
            streamer.target({"p": p.tolist(), "label": "gaze fixation", "gaze": (p + [0.05, 0, 0]).tolist()})
            s = wait_goal(page, "s.goalLabel && s.goalLabel.startsWith('gaze fixation')")
            np.testing.assert_allclose(s["goal"], p, atol=1e-4)
            np.testing.assert_allclose(s["gaze"], p + [0.05, 0, 0], atol=1e-4)
            mover.link.wait_telemetry(lambda t: t["state"] == MOVING, 30)
            SHOTS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(SHOTS / "goal-marker.png"))

            # Stop on the page: the marker goes
            page.click("#btn-stop")
            s = wait_goal(page, "s.goal === null")
            assert s["goalLabel"] is None and s["gaze"] is None and s["goalLine"] == 0
            assert page.locator("#goal-readout").is_hidden()
            streamer.__exit__(RuntimeError, None, None)
            assert not page.errors, page.errors
        finally:
            page.close()
