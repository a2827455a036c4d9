"""Whether a plan may start now: every vehicle flies the command the guidance gives it (pure).

The transition check (model (9)) proves the relative paths safe when every vehicle
follows its guidance command; the command asks each vehicle for at most half of its
acceleration limit (``core.guidance``). A vehicle whose velocity is far from its
command spends its acceleration removing that error first, and the relative paths it
flies meanwhile are not the checked ones. Measured (docs/companion.md "Starved"): a
fixed-wing formation engaged while still turning back from its autopilot's loiter (the
simulated PX4's HOLD, 30 km circles at 1020 m/s) was 50 degrees off its cruise heading
when the swap was commanded, every vehicle at its lateral limit; the swap flew 175 m
off the checked paths and came to 551 m against d_s 650 m. On a starved machine the
companions take longer to engage, so the turn is larger.

Decision: the coordinator plans a commanded transition only once every vehicle under
formation control (this one, and every fresh peer that streams) flies within
:func:`tolerance_mps` of the velocity the guidance commands it; until then the command
waits (the ``plan_waiting`` event and a STATUSTEXT name the vehicle and its error) and
is planned at the first period that meets it. The tolerance is the velocity error ``e``
that the vehicle removes within half of the plan's margin: ``e^2 / (2 a) <= margin / 2``,
so ``e = sqrt(a * margin)`` with ``a`` its ``max_accel_mps2`` and ``margin`` the
configuration's ``plan_margin_m``, and never below :data:`FLOOR_MPS` (velocity noise of a
hovering multirotor).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

__all__ = ["FLOOR_MPS", "tolerance_mps", "off_command"]

#: The tolerance is never below this (m/s): a hovering multirotor's velocity noise.
FLOOR_MPS = 1.0


def tolerance_mps(max_accel_mps2: float, plan_margin_m: float) -> float:
    """The largest velocity error (m/s) a vehicle may fly with when a plan starts."""
    return max(FLOOR_MPS, math.sqrt(max(0.0, max_accel_mps2) * max(0.0, plan_margin_m)))


def off_command(vel_ne_mps: Mapping[int, np.ndarray], cmd_ne_mps: Mapping[int, np.ndarray],
                tol_mps: Mapping[int, float]) -> dict[int, float]:
    """The vehicles (id -> horizontal velocity error, m/s) whose velocity over ground is
    further than their tolerance from their command; those without a command or a
    velocity are not judged. Empty: the plan may start."""
    out = {}
    for vid, v in vel_ne_mps.items():
        c = cmd_ne_mps.get(vid)
        if c is None or v is None:
            continue
        e = float(np.hypot(*(np.asarray(v, float)[:2] - np.asarray(c, float)[:2])))
        if not e <= tol_mps[vid]:
            out[vid] = e
    return out
