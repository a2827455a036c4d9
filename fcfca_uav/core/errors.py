"""Typed errors of the core library.

Every error names what is wrong (a configuration key, a vehicle, a pair) so that a
user can fix the input without reading the code.
"""

from __future__ import annotations


class FcfcaError(Exception):
    """Base class of every error raised by :mod:`fcfca_uav.core`."""


class ParameterError(FcfcaError, ValueError):
    """An impossible or malformed parameter.

    ``key`` is the configuration key (for example ``"k_qp"`` or
    ``"vehicle[2].sigma_m"``) and ``reason`` says what is wrong with it.
    """

    def __init__(self, key: str, reason: str, line: int | None = None) -> None:
        self.key = key
        self.reason = reason
        self.line = line
        where = f" (line {line})" if line is not None else ""
        super().__init__(f"{key}{where}: {reason}")
