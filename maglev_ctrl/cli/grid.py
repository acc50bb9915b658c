"""Parsing of speed grids given on the command line (``START:STOP:STEP``, km/h)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError

__all__ = ["parse_speeds"]


def parse_speeds(text: str, name: str = "--speeds", lo: float = 0.0, hi: float = 2000.0,
                 allow_zero: bool = False) -> np.ndarray:
    """``"100:700:5"`` -> 100, 105, ..., 700 (STOP included when on the grid); ``"300"`` -> 300.

    Raises ParameterError naming ``name``, the value and the allowed form/range.
    """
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
    low_ok = start >= lo if allow_zero else start > lo
    if not low_ok or stop > hi:
        raise ParameterError(f"{name} = {text!r} is out of range: speeds must be "
                             f"{'>=' if allow_zero else '>'} {lo:g} and <= {hi:g} km/h")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    if n > 100000:
        raise ParameterError(f"{name} = {text!r}: {n} speeds is too many (at most 100000)")
    return np.round(start + step * np.arange(n), 9)
