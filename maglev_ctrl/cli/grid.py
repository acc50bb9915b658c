"""Parsing of speed grids given on the command line (``START:STOP:STEP``, km/h)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError

__all__ = ["parse_speeds", "MAX_SPEEDS"]

#: most speeds of one grid
MAX_SPEEDS = 100000


def parse_speeds(text: str, name: str = "--speeds", lo: float | None = None,
                 hi: float | None = None, allow_zero: bool = False) -> np.ndarray:
    """``"100:700:5"`` -> 100, 105, ..., 700 (STOP included when on the grid); ``"300"`` -> 300.

    The speeds of runs are in the range of ``simulation.speed_kmh`` (1-2000 km/h);
    ``allow_zero``: speeds of linearisations, 0 (standstill) to 2000 km/h. ``lo``, ``hi``
    (km/h) override the range. Raises ParameterError naming ``name``, the value and the
    allowed form/range.
    """
    from ..physics.parameters import field_metadata

    md = field_metadata("simulation.speed_kmh")
    lo = (0.0 if allow_zero else md["lo"]) if lo is None else lo
    hi = md["hi"] if hi is None else hi
    parts = str(text).split(":")
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        raise ParameterError(f"{name} = {text!r}: expected START:STOP:STEP or one speed, km/h") from None
    if len(nums) == 1:
        nums = [nums[0], nums[0], 1.0]
    if len(nums) != 3 or not all(math.isfinite(x) for x in nums):
        raise ParameterError(f"{name} = {text!r}: expected START:STOP:STEP or one speed, km/h")
    start, stop, step = nums
    if step <= 0 or stop < start:
        raise ParameterError(f"{name} = {text!r}: needs STEP > 0 and STOP >= START")
    if not (start >= lo and stop <= hi):
        raise ParameterError(f"{name} = {text!r} is out of range: speeds must be >= {lo:g} "
                             f"and <= {hi:g} km/h")
    count = (stop - start) / step
    if not math.isfinite(count) or count + 1 > MAX_SPEEDS:
        raise ParameterError(f"{name} = {text!r}: too many speeds (at most {MAX_SPEEDS})")
    n = math.floor(count + 1e-9) + 1
    return np.round(start + step * np.arange(n), 9)
