"""The real AVR firmware in simavr at its fastest tick (tick_hz 1000, CORE_TICK_HZ_MAX for
3 joints), where a MOVE from rest lets due ticks run between its joints: a short MOVE while a
REPLACE from rest waits for its instant (the plan running, at rest) is accepted and moves the arm
to its target. Waits are on the board's clock."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import require_avr_toolchain  # noqa: E402

pytestmark = pytest.mark.avr
require_avr_toolchain()

from exo import avrsim                       # noqa: E402
from exo.link import Link                    # noqa: E402

IDLE, MOVING = 1, 2
WALL = 60.0
TEL_TOL = 1.5e-4      # rad: telemetry's 1e-4 resolution and the board's float evaluation
TRIES = 6             # at different tick phases: whether a tick comes due inside the move varies


def test_short_move_during_a_replacements_wait_at_1khz_is_accepted():
    with avrsim.start(speed=0, seed=3) as b, Link(b.port, heartbeat=0.04) as lk:
        lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
        lk.param_set("host_timeout_ms", 5000)
        lk.param_set("tick_hz", 1000)
        assert lk.param_get("tick_hz") == 1000
        for k in range(TRIES):
            tel = lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
            q0 = np.array(tel["q_ref"])
            wait = [[q0[j], 0, 0, 0.01, -0.015, 0.006] for j in range(3)]   # 1e-3 rad in 10 s, later
            assert lk.replace(tel["t_us"] + 3_000_000, 10.0, wait).name == "ACK"
            goal = q0 + 1e-4 * (-1) ** k
            assert lk.move(goal, 0.01 + 0.001 * k).name == "ACK", k        # 10-15 ticks long
            tel = lk.wait_telemetry(lambda t: t["state"] == IDLE, WALL)
            np.testing.assert_allclose(tel["q_ref"], goal, atol=TEL_TOL)
