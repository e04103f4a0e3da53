"""The firmware core's modules form layers: no module depends, through the
symbols its object file uses, on a module that depends back on it. Built from
the object files themselves (nm), so an #include that hides a call cannot
fool it."""
from __future__ import annotations

import shutil
import subprocess
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CORE = ROOT / "firmware" / "core"


def symbol_graph(objects: dict[str, Path]) -> dict[str, set[str]]:
    """module -> modules whose symbols it uses."""
    defined, used = {}, defaultdict(set)
    for module, obj in objects.items():
        out = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            parts = line.split()
            if len(parts) == 3 and parts[1] in "TDBRC":
                defined[parts[2]] = module
            elif len(parts) == 2 and parts[0] == "U":
                used[module].add(parts[1])
    return {m: {defined[s] for s in used[m] if s in defined and defined[s] != m} for m in objects}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One dependency cycle, as the modules along it, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state and (c := visit(n)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


def build_objects(tmp_path: Path) -> dict[str, Path]:
    cc = shutil.which("gcc") or shutil.which("cc")
    assert cc, "no C compiler: run tools/install-deps.sh"
    objects = {}
    for src in sorted(CORE.glob("*.c")):
        obj = tmp_path / f"{src.stem}.o"
        subprocess.run([cc, "-c", "-O1", "-std=c99", "-DCORE_JOINTS=3", f"-I{CORE}", str(src), "-o", str(obj)],
                       check=True, capture_output=True, text=True)
        objects[src.stem] = obj
    return objects


@pytest.fixture(scope="module")
def graph(tmp_path_factory) -> dict[str, set[str]]:
    return symbol_graph(build_objects(tmp_path_factory.mktemp("core_objects")))


def test_find_cycle_sees_a_cycle_and_a_layering():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_core_modules_have_no_dependency_cycle(graph):
    cycle = find_cycle(graph)
    assert cycle is None, "dependency cycle in firmware/core: " + " -> ".join(cycle)


def test_receiving_sending_and_state_are_leaves_below_the_commands(graph):
    """comms (bytes in), txbuf (bytes out) and core_state use nothing that acts
    on requests; every outgoing message is built in report.c."""
    above = {"core", "commands", "safety", "report", "planner_queue", "board_move", "board_stop", "plan"}
    for leaf in ("comms", "txbuf", "core_state"):
        assert not graph[leaf] & above, (leaf, graph[leaf])
    senders = {m for m, deps in graph.items() if "txbuf" in deps} - {"core", "commands"}
    assert senders == {"report"}, senders
