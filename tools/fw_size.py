#!/usr/bin/env python3
"""The firmware's flash and static RAM against the budgets, for `make firmware`
and the PlatformIO build (tools/pio_extra.py) alike.

    fw_size.py ELF [FLASH_MAX RAM_MAX]     (budgets default to mk/firmware.mk's)

Flash is .text + .data (the initial values live in flash), static RAM
.data + .bss + .noinit; the stack gets what is left of the 8 KB. Code and
constants (.text, where PROGMEM and __flash tables go) must also end in the
lower 64 KB of flash: near program-memory pointers (memcpy_P, __flash, LPM)
reach no further, whatever the flash budget. Prints one line and exits 1
when over budget. $AVR_SIZE names the avr-size to run (avr-objdump is taken
from the same place)."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RAM_TOTAL = 8192
NEAR_FLASH = 0x10000      # what a 16-bit program-memory pointer reaches


def budgets(mk: Path = ROOT / "mk" / "firmware.mk") -> tuple[int, int]:
    """(flash, static RAM) budgets in bytes, as mk/firmware.mk sets them."""
    text = mk.read_text()
    got = {}
    for name in ("FW_FLASH_MAX", "FW_RAM_MAX"):
        m = re.search(rf"^{name}\s*:?=\s*(\d+)\s*$", text, re.M)
        if not m:
            raise ValueError(f"{mk}: no {name} := <bytes> line")
        got[name] = int(m.group(1))
    return got["FW_FLASH_MAX"], got["FW_RAM_MAX"]


def sections(elf: str | os.PathLike, avr_size: str = "avr-size") -> dict[str, int]:
    """Section sizes of elf from `avr-size -A`."""
    out = subprocess.run([avr_size, "-A", os.fspath(elf)], check=True, capture_output=True, text=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes


def text_end(elf: str | os.PathLike, avr_size: str = "avr-size") -> int:
    """First flash address after .text (code and constants), from `avr-size -A`'s address column."""
    out = subprocess.run([avr_size, "-A", os.fspath(elf)], check=True, capture_output=True, text=True).stdout
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0] == ".text" and parts[1].isdigit() and parts[2].isdigit():
            return int(parts[2]) + int(parts[1])
    raise ValueError(f"{elf}: no .text section")


def constants_end(elf: str | os.PathLike, avr_objdump: str = "avr-objdump") -> int:
    """First flash address after the last data object kept in .text (PROGMEM, __flash), 0 if none."""
    out = subprocess.run([avr_objdump, "-t", os.fspath(elf)], check=True, capture_output=True, text=True).stdout
    end = 0
    for line in out.splitlines():
        # address, seven flag characters (the last: O for an object), section, size, name
        m = re.match(r"^([0-9a-f]+) (.{7}) (\S+)\s+([0-9a-f]+)\s", line)
        if m and m.group(2)[-1] == "O" and m.group(3) == ".text":
            end = max(end, int(m.group(1), 16) + int(m.group(4), 16))
    return end


def sibling_tool(avr_size: str, name: str) -> str:
    """The binutils tool name next to avr_size (same directory and prefix)."""
    head, sep, tail = avr_size.rpartition("size")
    return head + name + tail if sep else name


def usage(sizes: dict[str, int]) -> tuple[int, int]:
    """(flash, static RAM) in bytes."""
    flash = sizes.get(".text", 0) + sizes.get(".data", 0)
    ram = sizes.get(".data", 0) + sizes.get(".bss", 0) + sizes.get(".noinit", 0)
    return flash, ram


def check(elf: str | os.PathLike, flash_max: int, ram_max: int, avr_size: str = "avr-size") -> list[str]:
    """Print the usage line; return what is over budget or beyond the lower 64 KB (empty: all within)."""
    flash, ram = usage(sections(elf, avr_size))
    code = text_end(elf, avr_size)
    const = constants_end(elf, sibling_tool(avr_size, "objdump"))
    print(f"firmware {elf}: flash {flash} bytes (budget {flash_max}), static RAM {ram} bytes "
          f"(budget {ram_max}) of {RAM_TOTAL}; code ends at 0x{code:x}, constants at 0x{const:x} "
          f"(near pointers reach 0x{NEAR_FLASH:x})")
    over = []
    if flash > flash_max:
        over.append(f"flash over budget by {flash - flash_max} bytes")
    if ram > ram_max:
        over.append(f"static RAM over budget by {ram - ram_max} bytes")
    if code > NEAR_FLASH:
        over.append(f"code ends at 0x{code:x}, beyond the lower 64 KB (0x{NEAR_FLASH:x})")
    if const > NEAR_FLASH:
        over.append(f"flash constants end at 0x{const:x}, beyond the lower 64 KB (0x{NEAR_FLASH:x}) "
                    f"that near program-memory pointers (memcpy_P, __flash) reach")
    return over


def main(argv: list[str]) -> int:
    if len(argv) not in (1, 3):
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    flash_max, ram_max = (int(argv[1]), int(argv[2])) if len(argv) == 3 else budgets()
    over = check(argv[0], flash_max, ram_max, os.environ.get("AVR_SIZE") or "avr-size")
    for line in over:
        print(f"firmware: {line}")
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
