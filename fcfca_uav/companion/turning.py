"""The formation's reference velocity while the formation flies far from its cruise
velocity: it turns together, at one pace (pure, time passed in by the caller).

Measured (docs/faults.md, "Starved machine"): the missiles of the six-vehicle swap
loiter in the simulated PX4's HOLD (30 km circles at 1020 m/s, every circle the same,
so the formation keeps its shape) until their companions engage them; the formation
law then commands every vehicle the cruise velocity at once, and each airframe turns
back at its own lateral limit (4 g) from the moment its own autopilot switched to
OFFBOARD. Two congruent turns begun ``dt`` apart end ``|v_before - v_after| x dt``
apart: a 62-degree turn at 1020 m/s moves the later vehicle 1050 m per second of
skew. On a loaded machine the companions engaged 0.39 s apart and v2 closed on v3
from 1000 m to **118 m** (d_s 650 m) during the turn, before any plan; every
vehicle's acceleration went to the turn, none to the formation's corrections.

Decision: while the formation's mean velocity (every vehicle whose state is known and
not lost, engaged or not: a vehicle still in its autopilot's loiter is part of the
formation physically) is further from the cruise velocity than ``tol_mps``, the
formation law's reference velocity is not the cruise velocity but the mean moved
towards it by ``accel_mps2 x lead_s`` -- its heading turned and its speed changed,
each by at most that (a vector step for a formation that hovers or stops, where no
heading exists). Every vehicle is commanded the same reference and its own
correction, so a vehicle that engages early flies with the others (the mean still
loiters) instead of turning alone, a vehicle that lags is pulled to the others'
velocity, the turn goes at about ``accel_mps2`` (the acceleration every plan assumes
flyable, below the airframe's limit: the corrections keep authority) and every
companion computes about the same reference (the same states, a latency apart).
Within ``tol_mps`` (the steady-formation tolerance, :mod:`steady`) the reference is
the cruise velocity, as before; the turn begins only beyond :data:`START_FACTOR`
tolerances (the caller passes ``tol_mps`` x that while not turning). The price: the turn back is slower (measured in
docs/faults.md).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["LEAD_S", "START_FACTOR", "reference_velocity_ne"]

#: How far ahead of the mean the reference leads, in seconds of ``accel_mps2``.
LEAD_S = 2.0
#: The turn starts only when the mean is this many tolerances off cruise, and ends within
#: one (hysteresis): a formation cruising a few m/s off its reference (a fixed-wing pair
#: 3 m/s off at 27.5 m/s, measured) keeps the plain law, which removes that at once.
START_FACTOR = 10.0


def reference_velocity_ne(mean_vel_ne_mps, cruise_ne_mps, *, accel_mps2: float, tol_mps: float,
                          min_speed_mps: float = 0.0, max_speed_mps: float = math.inf,
                          lead_s: float = LEAD_S) -> np.ndarray:
    """The reference velocity (north, east m/s) for a formation whose mean velocity
    over ground is ``mean_vel_ne_mps`` and whose cruise velocity is ``cruise_ne_mps``
    (see the module docstring). The cruise velocity itself when the mean is within
    ``tol_mps`` of it, or not finite. A cruising formation's reference keeps a speed
    within [``min_speed_mps``, ``max_speed_mps``]."""
    if not (math.isfinite(accel_mps2) and accel_mps2 > 0):
        raise ValueError(f"accel_mps2: must be finite and > 0, got {accel_mps2!r}")
    if not (math.isfinite(lead_s) and lead_s > 0):
        raise ValueError(f"lead_s: must be finite and > 0, got {lead_s!r}")
    cruise = np.asarray(cruise_ne_mps, float)[:2]
    mean = np.asarray(mean_vel_ne_mps, float)[:2]
    if not np.all(np.isfinite(mean)) or not float(np.hypot(*(mean - cruise))) > tol_mps:
        return cruise.copy()
    step = accel_mps2 * lead_s
    s_mean, s_cruise = float(np.hypot(*mean)), float(np.hypot(*cruise))
    if s_cruise > 0 and s_mean > step:
        # a cruising formation turns: the heading towards the cruise heading, the speed
        # towards the cruise speed, each by at most one step
        h_mean, h_cruise = math.atan2(mean[1], mean[0]), math.atan2(cruise[1], cruise[0])
        dh = (h_cruise - h_mean + math.pi) % (2 * math.pi) - math.pi
        h = h_mean + float(np.clip(dh, -step / s_mean, step / s_mean))
        s = s_mean + float(np.clip(s_cruise - s_mean, -step, step))
        # inside the envelope, not on its edge (the configuration checks it with <=)
        s = min(max(s, min_speed_mps * (1 + 1e-9) + 1e-9), max_speed_mps * (1 - 1e-9))
        return np.array([s * math.cos(h), s * math.sin(h)])
    d = cruise - mean
    n = float(np.hypot(*d))
    return mean + d * min(1.0, step / n)
