"""Build the portable firmware core natively and load it through cffi.

Every test that touches C goes through `load_core`. The build lands in
build/cffi/<hash>/, keyed by the sources and flags, so concurrent test runs
and edits never share a stale module."""
from __future__ import annotations

import fcntl
import hashlib
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import cffi

ROOT = Path(__file__).resolve().parent.parent
CORE = ROOT / "firmware" / "core"
SIM = ROOT / "firmware" / "sim"
TESTS = ROOT / "tests"
BUILD = ROOT / "build" / "cffi"
WARN = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O1", "-fPIC"]
_cache: dict[str, object] = {}


def core_sources() -> list[Path]:
    return sorted(CORE.glob("*.c"))


def _cdef(defines: list[str], header: Path) -> str:
    """The public API as cffi's cdef wants it: preprocessed, without libc."""
    out = subprocess.run(
        ["cc", "-E", "-P", "-nostdinc", f"-I{TESTS / 'fake_libc'}", f"-I{CORE}", f"-I{SIM}",
         *defines, str(header)],
        check=True, capture_output=True, text=True).stdout
    return out


MOTION_MODULES = ("joint_config", "settings", "quintic", "segment_check", "trajectory", "plan", "planner_queue",
                  "board_move", "board_stop", "filter", "control",
                  "yield", "fixed", "joint_fx")


def load_core(joints: int = 3, real: str = "double", extra_defines: tuple[str, ...] = (),
              extra_sources: tuple[Path, ...] = (), header: str = "core_all.h",
              modules: tuple[str, ...] | None = None):
    """Compile firmware/core (plus extra_sources) with CORE_JOINTS=joints; return the module
    (use .ffi and .lib). real: "double" or "float" (the board's precision).
    modules: only these core modules (by file stem), with a header declaring just them."""
    defines = [f"-DCORE_JOINTS={joints}", "-DCORE_NATIVE=1", *extra_defines]
    if real == "double":
        defines.append("-DCORE_REAL_DOUBLE=1")
    hdr = TESTS / header
    core = core_sources() if modules is None else [CORE / f"{m}.c" for m in modules]
    sources = core + [Path(p) for p in extra_sources]
    h = hashlib.sha256()
    for p in sorted(set(sources) | set(CORE.glob("*.h")) | set(SIM.glob("*.h")) | {hdr}):
        h.update(str(p).encode())
        h.update(p.read_bytes())
    h.update(" ".join(defines + WARN).encode())
    key = h.hexdigest()[:16]
    if key in _cache:
        return _cache[key]
    name = f"_core_{key}"  # unique per build, so one process can hold several
    out = BUILD / key
    out.mkdir(parents=True, exist_ok=True)
    with open(BUILD / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        built = list(out.glob(f"{name}*.so"))
        if not built:
            # Our sources compile with -Werror on their own; cffi's glue does not have to.
            objs = []
            for src in sources:
                obj = out / (src.stem + ".o")
                subprocess.run(["cc", "-c", *WARN, *defines, f"-I{CORE}", f"-I{SIM}",
                                str(src), "-o", str(obj)], check=True)
                objs.append(str(obj))
            ffi = cffi.FFI()
            ffi.cdef(_cdef(defines, hdr))
            ffi.set_source(name, f'#include "{header}"',
                           include_dirs=[str(TESTS), str(CORE), str(SIM)],
                           extra_compile_args=defines, extra_objects=objs,
                           libraries=["m"])
            ffi.compile(tmpdir=str(out), verbose=False)
            built = list(out.glob(f"{name}*.so"))
    spec = importlib.util.spec_from_file_location(name, built[0])
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    sys.modules[name] = mod
    _cache[key] = mod
    return mod


def load_motion(joints: int = 3, real: str = "double"):
    """The motion modules alone (quintic, segment check, planner, filter, controllers)."""
    return load_core(joints, real, header="core_motion.h", modules=MOTION_MODULES)
