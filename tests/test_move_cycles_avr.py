"""The board's MOVE while the arm moves in CPU cycles on the real core built
for the ATmega2560, counted by simavr (bench/avr/check_bench.c through
bench/checks.py, the figures `make bench` reports): the shortest MOVE sent
20 to 300 ms into a shortest move, onward past its goal and back to its
start, over the link run's set (bench/link.py move_rounds). The board's own
work, without the ticks that run in its yields. Simulated cycles, not wall
time."""
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
import avr_tick  # noqa: E402
import checks  # noqa: E402

pytestmark = pytest.mark.avr
# issue 18: request to ACK while moving <= 10 ms at 16 MHz, worst over the set; the ticks in the yields (one
# or two at 200 Hz, 12,000 to 18,000 cycles each) and the link's own work come on top of the planning's
BUDGET = 64_000   # cycles: 4 ms


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("move_cycles")
    cycles = avr_tick._cycles_tool(out)
    core = sorted(str(p) for p in (ROOT / "firmware/core").glob("*.c") if p.stem != "persist_ram")
    return cycles, core, out


@pytest.mark.parametrize("kind", ["onward", "reversing"])
def test_a_move_while_moving_is_planned_within_its_cycle_budget(bench, kind):
    cycles, core, out = bench
    r = checks.move_cost(cycles, core, out, kind)
    assert r["ticks"] == 20 and not r["refused"] and not r["faulted"], r
    assert r["tick"]["worst"] <= BUDGET, r
