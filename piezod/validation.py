"""Checks of single values that every entry point needs: numbers that must be finite."""

from __future__ import annotations

import math

import numpy as np

from piezod.errors import InputError


def finite_number(value: object, name: str, error: type[InputError] = InputError) -> float:
    """``value`` as a float, or ``error`` naming ``name`` if it is not a finite number.

    Booleans are refused: ``True`` is an int in Python but never a coordinate.
    """
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise error(f"{name} must be a number, not {type(value).__name__}", field=name)
    number = float(value)
    if not math.isfinite(number):
        raise error(f"{name} must be finite, not {number}", field=name)
    return number
