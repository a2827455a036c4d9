"""Small validators shared by every frozen configuration in the project.

They raise :class:`~fcfca_uav.core.errors.ParameterError` (a ``ValueError``) whose
text starts with the key, so a message always names what is wrong.
"""

from __future__ import annotations

import math

from .errors import ParameterError


def finite_float(value: object, name: str) -> float:
    """``value`` as a finite float; booleans, non-numbers, NaN and ±inf are refused."""
    if isinstance(value, bool):
        raise ParameterError(name, f"must be a number, got {value!r}")
    try:
        f = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(name, f"must be a number, got {value!r}") from None
    if not math.isfinite(f):
        raise ParameterError(name, f"must be finite, got {f!r}")
    return f


def non_negative(value: object, name: str, allow_zero: bool = True) -> float:
    """A finite float ≥ 0 (or > 0 with ``allow_zero=False``)."""
    v = finite_float(value, name)
    if v < 0 or (v == 0 and not allow_zero):
        raise ParameterError(name, f"must be {'≥' if allow_zero else '>'} 0, got {v}")
    return v
