"""From the guidance's command to the autopilot's setpoint: the path point, the
autopilot's local frame and the strategy of the autopilot heard (pure, time passed in).

The guidance step (:func:`fcfca_uav.core.guidance.step`) gives each vehicle a velocity
over ground. What the forecast and the transition check reason about is the path that
velocity flies: the relative paths of model (9), ``x(t) = x(t0) + integral of v``. The
companion therefore keeps a **path point** (:class:`PathPoint`): where the checked path
puts this vehicle now, the previous point moved on by the previous period's command.
Every setpoint carries the point and the velocity (position + velocity on the
multirotors and PX4 fixed-wings, the pull back onto the path in ArduPlane's course;
:mod:`fcfca_uav.mavlink.setpoints`), so the vehicle is held on the path that was checked
and the last setpoint a dead companion leaves behind points onto it.

Decisions (and why):

* The point starts (and restarts) at the vehicle's own position: at the first setpoint
  and after a gap in the stream longer than ``restart_after_s`` (a hold released, the
  link back). A point carried over a gap would pull the vehicle to where it would have
  been.
* The point never leads the vehicle by more than ``max_lead_m`` (it is pulled back
  along the line to the vehicle). A vehicle that cannot follow (a gust, a saturated
  airframe) would otherwise be chased by a point running away, and its autopilot would
  fly a catch-up the check never saw. The lead is counted (``clamped``) and the first
  clamp is an event of the core.
* The vertical is not the guidance's (it is planar): the point's z is the altitude the
  companion holds, its vertical velocity the altitude loop's.

:class:`LocalFrame` converts the formation frame (NED of the configuration's origin,
from GLOBAL_POSITION_INT) into the autopilot's own local NED (LOCAL_POSITION_NED:
metres from its EKF origin, which differs per vehicle): the offset between the two,
measured on samples of the same autopilot time (``time_boot_ms``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink import setpoints as sp

__all__ = ["PathPoint", "LocalFrame", "strategy_for_vehicle", "DEFAULT_MAX_LEAD_M"]

DEFAULT_MAX_LEAD_M = 10.0


class PathPoint:
    """The point of the checked path this vehicle is on (formation frame, north/east m)."""

    def __init__(self, max_lead_m: float = DEFAULT_MAX_LEAD_M, restart_after_s: float = 0.5) -> None:
        if not (math.isfinite(max_lead_m) and max_lead_m > 0):
            raise ValueError(f"max_lead_m: must be > 0, got {max_lead_m!r}")
        self.max_lead_m = max_lead_m
        self.restart_after_s = restart_after_s
        self._p: np.ndarray | None = None
        self._v = np.zeros(2)
        self._t = -math.inf
        self.clamped = 0
        self.restarts = 0

    @property
    def point_ne_m(self) -> np.ndarray | None:
        return None if self._p is None else self._p.copy()

    def advance(self, now_s: float, own_ne_m, vel_ne_mps) -> np.ndarray:
        """The path point at ``now_s`` for a vehicle at ``own_ne_m`` commanded
        ``vel_ne_mps`` from now on; returns a copy."""
        own = np.asarray(own_ne_m, float)[:2]
        v = np.asarray(vel_ne_mps, float)[:2]
        if self._p is None or now_s - self._t > self.restart_after_s or now_s < self._t:
            p = own.copy()
            self.restarts += 1
        else:
            p = self._p + self._v * (now_s - self._t)
            d = p - own
            lead = float(np.hypot(d[0], d[1]))
            if lead > self.max_lead_m:
                p = own + d * (self.max_lead_m / lead)
                self.clamped += 1
        self._p, self._v, self._t = p, v.copy(), now_s
        return p.copy()


@dataclass
class LocalFrame:
    """The offset ``local - formation`` (north, east m) of one autopilot's local NED."""

    offset_ne_m: np.ndarray | None = None
    _local: tuple[float, np.ndarray, np.ndarray] | None = None   # (boot s, pos, vel)

    def local_sample(self, boot_s: float, pos_ned_m, vel_ned_mps) -> None:
        self._local = (boot_s, np.asarray(pos_ned_m, float), np.asarray(vel_ned_mps, float))

    def global_sample(self, boot_s: float, pos_ne_m) -> None:
        """A GLOBAL_POSITION_INT in the formation frame at autopilot time ``boot_s``:
        the local sample moved to that time gives the offset."""
        if self._local is None:
            return
        t, p, v = self._local
        if abs(boot_s - t) > 1.0:
            return                          # samples too far apart (a reboot, a gap)
        local_ne = p[:2] + v[:2] * (boot_s - t)
        self.offset_ne_m = local_ne - np.asarray(pos_ne_m, float)[:2]

    @property
    def local_pos_ned_m(self) -> np.ndarray | None:
        return None if self._local is None else self._local[1].copy()

    @property
    def local_vel_ned_mps(self) -> np.ndarray | None:
        return None if self._local is None else self._local[2].copy()

    def to_local_ne(self, ne_m) -> np.ndarray | None:
        if self.offset_ne_m is None:
            return None
        return np.asarray(ne_m, float)[:2] + self.offset_ne_m


def strategy_for_vehicle(heartbeat_autopilot: int, heartbeat_type: int, *, max_speed_mps: float,
                         min_speed_mps: float, max_accel_mps2: float, max_climb_mps: float,
                         target_system: int, vehicle: str) -> sp.SetpointStrategy:
    """The setpoint strategy of the autopilot whose HEARTBEAT says ``autopilot`` and
    ``type``, within this vehicle's configured limits. :class:`~fcfca_uav.mavlink.setpoints.SetpointError`
    names the vehicle and the key when the limits do not fit the airframe (a fixed wing
    needs ``min_speed_mps`` > 0)."""
    vc = modes.vehicle_class_from_mav_type(heartbeat_type)
    if vc is modes.VehicleClass.FIXED_WING and not min_speed_mps > 0:
        raise sp.SetpointError(f"{vehicle}: min_speed_mps must be > 0 for a fixed wing (its stall margin), "
                               f"got {min_speed_mps!r}")
    lim = sp.AirframeLimits(max_speed_mps=max_speed_mps, max_accel_mps2=max_accel_mps2,
                            min_speed_mps=min_speed_mps if vc is modes.VehicleClass.FIXED_WING else 0.0,
                            max_climb_mps=max_climb_mps)
    try:
        return sp.strategy_for(heartbeat_autopilot, heartbeat_type, lim, target_system)
    except sp.SetpointError as exc:
        raise sp.SetpointError(f"{vehicle}: {exc}") from None
