"""exo.units: the units the CLI and the GUI show parameters in (angles in degrees)."""
import math

import pytest

from exo import protocol as P
from exo.units import display_unit, shown_range


@pytest.mark.parametrize("unit,shown,k", [
    ("rad", "deg", math.degrees(1)), ("rad/s", "deg/s", math.degrees(1)),
    ("us/rad", "us/deg", math.radians(1)), ("1/s", "1/s", 1.0), ("ms", "ms", 1.0)])
def test_angles_are_shown_in_degrees(unit, shown, k):
    assert display_unit(unit) == (shown, pytest.approx(k))
    assert display_unit(unit, rad=True) == (unit, 1.0)


def test_a_range_is_given_in_the_unit_shown():
    spec = P.PARAMS["v_max"]
    lo, hi = math.degrees(spec["min"]), math.degrees(spec["max"])
    assert shown_range(spec) == f"allowed {lo:.4g} to {hi:.4g} deg/s"
    assert shown_range(spec, rad=True) == f"allowed {spec['min']:.4g} to {spec['max']:.4g} rad/s"
