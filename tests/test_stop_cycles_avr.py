"""The board's own plans in CPU cycles on the real core built for the
ATmega2560, counted by simavr (bench/avr/tick_bench.c through
bench/avr_tick.py, bench/avr/check_bench.c through bench/checks.py: the
figures `make bench` reports): a stop mid-move (a STOP, or a fault's stop
inside the tick), what the stop adds to the tick where a host stream runs
dry, the longest stretch between the core's yields while a MOVE, the
SEGMENTs and a REPLACE are checked at the fastest tick rate, and a MOVE
while the arm moves (onward past its goal and back to its start, the link
run's set, bench/link.py move_rounds: the board's own work, without the
ticks that run in its yields). Simulated cycles, not wall time."""
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
import avr_tick  # noqa: E402
import checks  # noqa: E402

pytestmark = pytest.mark.avr
TARGET = {3: 8000, 5: 12000}   # issue 18: a smooth stop built, any path
ONE_FAST_PERIOD = 16000        # cycles: one period of a 1 kHz tick at 16 MHz
# issue 18: request to ACK while moving <= 10 ms; the ticks run in the MOVE's yields and the line's
# time come on top of the planning's own cycles, which this budget bounds
MOVE_IN_MOTION_BUDGET = 64_000   # cycles: 4 ms


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("stop_cycles")
    cycles = avr_tick._cycles_tool(out)
    core = sorted(str(p) for p in (ROOT / "firmware/core").glob("*.c") if p.stem != "persist_ram")
    return cycles, core, out


@pytest.mark.parametrize("joints", [3, 5])
def test_a_stop_mid_move_is_built_within_its_cycle_budget(bench, joints):
    cycles, core, out = bench
    r = avr_tick._stop_cost(cycles, core, out, joints, avr_tick._tick_hz(joints))
    assert r.value is not None, r.method
    assert r.value <= TARGET[joints], r.method


@pytest.mark.parametrize("joints", [3, 5])
def test_the_stop_where_a_stream_runs_dry_adds_little_to_its_tick(bench, joints):
    cycles, core, out = bench
    r = avr_tick._dry_tick(cycles, core, out, joints, avr_tick._tick_hz(joints))
    assert r.value is not None, r.method
    assert r.value <= TARGET[joints], r.method


@pytest.mark.parametrize("joints", [3, 5])
def test_checks_yield_within_a_fast_tick_period_at_the_fastest_tick(bench, joints):
    """At CORE_TICK_HZ_MAX (1 kHz for 3 joints) the benchmark's MOVEs, SEGMENTs and REPLACE are all
    accepted (a refusal, or a wait for the board that ran out, leaves no figure) and no stretch
    between yields is as long as a 1 kHz period."""
    cycles, core, out = bench
    r = avr_tick._yield_stretch(cycles, core, out, joints)
    assert r.value is not None, r.method
    assert f"tick at {avr_tick._tick_hz(joints, 'CORE_TICK_HZ_MAX')} Hz" in r.method
    assert r.value < ONE_FAST_PERIOD, r.method


@pytest.mark.parametrize("kind", ["onward", "reversing"])
def test_a_move_while_moving_is_planned_within_its_cycle_budget(bench, kind):
    cycles, core, out = bench
    r = checks.move_cost(cycles, core, out, kind)
    assert r["ticks"] == 20 and not r["refused"] and not r["faulted"], r
    assert r["tick"]["worst"] <= MOVE_IN_MOTION_BUDGET, r
