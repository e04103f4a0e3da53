"""The units people see. The board and the API speak SI (rad, rad/s); the CLI
and the GUI show and take angles in degrees (rad/s -> deg/s, us/rad -> us/deg),
or SI as it is where the user asks for radians (`exo params --rad`)."""
from __future__ import annotations

import math


def display_unit(unit: str, rad: bool = False) -> tuple[str, float]:
    """The unit a parameter is shown in and the factor from SI to it: angles in
    degrees (rad/s -> deg/s, us/rad -> us/deg), or SI as it is with rad."""
    if rad or "rad" not in unit:
        return unit, 1.0
    if unit.startswith("rad"):
        return "deg" + unit[3:], math.degrees(1.0)
    return unit.replace("/rad", "/deg"), math.radians(1.0)


def shown_range(spec: dict, rad: bool = False) -> str:
    """A parameter's allowed range (protocol.PARAMS entry) in the unit it is shown in."""
    unit, k = display_unit(spec["unit"], rad)
    return f"allowed {spec['min'] * k:.4g} to {spec['max'] * k:.4g} {unit}"
