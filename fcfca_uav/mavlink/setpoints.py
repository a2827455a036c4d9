"""Setpoint strategies: the guidance's desired velocity, as each autopilot accepts it.

Pure mapping, no I/O, time passed in. One strategy object per autopilot family and
airframe, chosen from the HEARTBEAT by :func:`strategy_for` (a table, not branches in
the caller). Every strategy takes the same input each guidance step,

* ``desired.vel_ned_mps``: the guidance's desired velocity (NED, m/s);
* ``desired.path_pos_ned_m``: where the checked path puts this vehicle *now*, in the
  autopilot's own local NED frame (LOCAL_POSITION_NED: metres from its EKF origin;
  the caller converts from the formation frame with the offset it measures between
  the two);
* ``vehicle``: the vehicle's latest local position and velocity (LOCAL_POSITION_NED);

and returns the MAVLink messages to send now (built, not encoded), within
:class:`AirframeLimits`. What each autopilot does with them, with the sources read
(PX4 and ArduPilot master, 2025), is in docs/real-autopilot.md.

* :class:`ArduCopterGuided`, :class:`Px4MultirotorOffboard`: SET_POSITION_TARGET_LOCAL_NED,
  frame LOCAL_NED, position **and** velocity (type_mask 0x0DC0). The velocity is the
  guidance's; the position is the point on the checked path. Both autopilots track the
  position with the velocity as feed-forward (ArduCopter ``ModeGuided::set_destination_posvel``;
  PX4 ``MulticopterPositionControl`` with both set). Why not velocity alone: when the
  companion dies, the last setpoint stays. Velocity-only leaves the vehicle flying its
  last velocity until the autopilot's own timeout (ArduCopter GUID_TIMEOUT, 3 s; PX4
  COM_OF_LOSS_T), 7-13 m off the checked path in the project's fault matrix, and a
  vehicle off its path stays off it. With a position on the path, ArduCopter moves
  the last target on along the velocity until GUID_TIMEOUT, then zeroes the velocity
  and holds: the vehicle stops *on the path line*, GUID_TIMEOUT x speed past the last
  point (measured in tests/ardupilot: 9.0 m past it at 3 m/s, 0.02 m off the line;
  velocity-only kept a 4 m offset from the path).
* :class:`Px4FixedWingOffboard`: SET_POSITION_TARGET_LOCAL_NED with position + velocity
  (PX4 fixed-wing offboard flies the path through the position tangent to the
  velocity; velocity-only is not supported: PX4 user guide, Offboard mode, Fixed-wing),
  and the speed as MAV_CMD_DO_CHANGE_SPEED (airspeed) when it changes.
* :class:`ArduPlaneGuided`: ArduPlane GUIDED ignores SET_POSITION_TARGET_LOCAL_NED
  except an altitude change in frame LOCAL_OFFSET_NED
  (``GCS_MAVLINK_Plane::handle_set_position_target_local_ned``; measured in
  tests/ardupilot). It takes MAV_CMD_GUIDED_CHANGE_HEADING (course over ground),
  _SPEED (airspeed) and _ALTITUDE as COMMAND_INT
  (``GCS_MAVLINK_Plane::handle_command_int_guided_slew_commands``). The course and speed
  are those of ``v_des + path_gain_per_s * (path_pos - pos)``: the desired velocity
  with a pull back onto the checked path, so a plane that drifts off it returns.

Fixed wings cannot fly slower than ``min_speed_mps``: a slower desired velocity keeps
its direction at the minimum speed (and a near-zero one keeps the vehicle's course).
Ground speed is taken for airspeed (no wind estimate here): in wind the plane's ground
speed differs by the wind, which the path pull-back then corrects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from . import modes
from .codec import Message, build, mav

__all__ = [
    "AirframeLimits",
    "Desired",
    "VehicleState",
    "SetpointStrategy",
    "SetpointError",
    "ArduCopterGuided",
    "Px4MultirotorOffboard",
    "Px4FixedWingOffboard",
    "ArduPlaneGuided",
    "STRATEGIES",
    "strategy_for",
    "POS_VEL_TYPE_MASK",
]

#: position + velocity; acceleration, yaw and yaw rate ignored
POS_VEL_TYPE_MASK = (mav.POSITION_TARGET_TYPEMASK_AX_IGNORE | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
                     | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                     | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


class SetpointError(ValueError):
    """Input a strategy cannot turn into a setpoint; the message names the field."""


def _vec3(x: object, name: str) -> np.ndarray:
    v = np.asarray(x, dtype=np.float64)
    if v.shape != (3,):
        raise SetpointError(f"{name}: must have shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise SetpointError(f"{name}: must be finite, got {v.tolist()}")
    return v


@dataclass(frozen=True)
class AirframeLimits:
    """What the airframe can do. ``min_speed_mps`` > 0 for fixed wings (stall margin);
    ``lateral_accel_mps2`` bounds the turn (ArduPlane's GUIDED_CHANGE_HEADING takes it
    as its bank limit, atan(a/g))."""

    max_speed_mps: float
    max_accel_mps2: float
    min_speed_mps: float = 0.0
    max_climb_mps: float = 3.0
    lateral_accel_mps2: float = 5.0

    def __post_init__(self) -> None:
        for k in ("max_speed_mps", "max_accel_mps2", "max_climb_mps", "lateral_accel_mps2"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SetpointError(f"{k}: must be > 0, got {v!r}")
        if not (math.isfinite(self.min_speed_mps) and 0 <= self.min_speed_mps < self.max_speed_mps):
            raise SetpointError(f"min_speed_mps: must be in [0, max_speed_mps={self.max_speed_mps}), "
                                f"got {self.min_speed_mps!r}")


@dataclass(frozen=True)
class Desired:
    """One guidance step's output for this vehicle (autopilot-local NED)."""

    vel_ned_mps: np.ndarray
    path_pos_ned_m: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "vel_ned_mps", _vec3(self.vel_ned_mps, "vel_ned_mps"))
        object.__setattr__(self, "path_pos_ned_m", _vec3(self.path_pos_ned_m, "path_pos_ned_m"))


@dataclass(frozen=True)
class VehicleState:
    """The vehicle's latest LOCAL_POSITION_NED. ``home_alt_amsl_m``: home's altitude
    above mean sea level (GLOBAL_POSITION_INT ``alt - relative_alt``), which ArduPlane's
    altitude command needs; ``origin_alt_amsl_m``: the EKF origin's (local z = 0)."""

    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    origin_alt_amsl_m: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_ned_m", _vec3(self.pos_ned_m, "pos_ned_m"))
        object.__setattr__(self, "vel_ned_mps", _vec3(self.vel_ned_mps, "vel_ned_mps"))
        if not math.isfinite(self.origin_alt_amsl_m):
            raise SetpointError(f"origin_alt_amsl_m: must be finite, got {self.origin_alt_amsl_m!r}")


class SetpointStrategy(Protocol):
    name: str

    def commands(self, now_s: float, desired: Desired, vehicle: VehicleState) -> list[Message]:
        """The messages to send now."""


def _clip_horizontal(v: np.ndarray, lim: AirframeLimits, fallback_course_rad: float) -> np.ndarray:
    """``v`` with its horizontal speed in [min, max] and its vertical speed within the
    climb limit. Below 0.1 m/s a fixed wing keeps ``fallback_course_rad``."""
    out = v.copy()
    h = math.hypot(v[0], v[1])
    if h > lim.max_speed_mps:
        out[:2] *= lim.max_speed_mps / h
    elif h < lim.min_speed_mps:
        if h < 0.1:
            out[0] = lim.min_speed_mps * math.cos(fallback_course_rad)
            out[1] = lim.min_speed_mps * math.sin(fallback_course_rad)
        else:
            out[:2] *= lim.min_speed_mps / h
    out[2] = float(np.clip(v[2], -lim.max_climb_mps, lim.max_climb_mps))
    return out


def _pos_vel_target(now_s: float, target: tuple[int, int], pos: np.ndarray, vel: np.ndarray) -> Message:
    return build("SET_POSITION_TARGET_LOCAL_NED", time_boot_ms=int(now_s * 1000) & 0xFFFFFFFF,
                 target_system=target[0], target_component=target[1], coordinate_frame=mav.MAV_FRAME_LOCAL_NED,
                 type_mask=POS_VEL_TYPE_MASK, x=float(pos[0]), y=float(pos[1]), z=float(pos[2]),
                 vx=float(vel[0]), vy=float(vel[1]), vz=float(vel[2]), afx=0.0, afy=0.0, afz=0.0,
                 yaw=0.0, yaw_rate=0.0)


class _MultirotorPosVel:
    """Position on the checked path + the guidance's velocity, every step."""

    name = "multirotor position+velocity"

    def __init__(self, limits: AirframeLimits, target_system: int, target_component: int = 1) -> None:
        self.limits = limits
        self.target = (target_system, target_component)

    def commands(self, now_s: float, desired: Desired, vehicle: VehicleState) -> list[Message]:
        v = _clip_horizontal(desired.vel_ned_mps, self.limits, 0.0)
        return [_pos_vel_target(now_s, self.target, desired.path_pos_ned_m, v)]


class ArduCopterGuided(_MultirotorPosVel):
    """ArduCopter GUIDED: position + velocity (feed-forward) targets."""

    name = "ArduCopter GUIDED position+velocity"


class Px4MultirotorOffboard(_MultirotorPosVel):
    """PX4 multirotor OFFBOARD: position + velocity (feed-forward) setpoints."""

    name = "PX4 multirotor OFFBOARD position+velocity"


class Px4FixedWingOffboard:
    """PX4 fixed-wing OFFBOARD: a path through the path point tangent to the velocity,
    and the airspeed by MAV_CMD_DO_CHANGE_SPEED when it changes by ``speed_step_mps``
    (or every ``refresh_s``)."""

    name = "PX4 fixed-wing OFFBOARD path"

    def __init__(self, limits: AirframeLimits, target_system: int, target_component: int = 1,
                 speed_step_mps: float = 0.5, refresh_s: float = 2.0) -> None:
        if limits.min_speed_mps <= 0:
            raise SetpointError("min_speed_mps: a fixed wing needs a minimum speed > 0")
        self.limits = limits
        self.target = (target_system, target_component)
        self.speed_step_mps = speed_step_mps
        self.refresh_s = refresh_s
        self._speed_sent: float | None = None
        self._speed_t = -math.inf

    def commands(self, now_s: float, desired: Desired, vehicle: VehicleState) -> list[Message]:
        course = math.atan2(vehicle.vel_ned_mps[1], vehicle.vel_ned_mps[0])
        v = _clip_horizontal(desired.vel_ned_mps, self.limits, course)
        out = [_pos_vel_target(now_s, self.target, desired.path_pos_ned_m, v)]
        speed = math.hypot(v[0], v[1])
        if (self._speed_sent is None or abs(speed - self._speed_sent) >= self.speed_step_mps
                or now_s - self._speed_t >= self.refresh_s):
            self._speed_sent, self._speed_t = speed, now_s
            out.append(build("COMMAND_LONG", target_system=self.target[0], target_component=self.target[1],
                             command=mav.MAV_CMD_DO_CHANGE_SPEED, confirmation=0,
                             param1=float(mav.SPEED_TYPE_AIRSPEED), param2=float(speed), param3=-1.0,
                             param4=0.0, param5=0.0, param6=0.0, param7=0.0))
        return out


class ArduPlaneGuided:
    """ArduPlane GUIDED: course, airspeed and altitude commands (COMMAND_INT).

    Course and speed are those of ``v_des + path_gain_per_s * (path_pos - pos)``
    (horizontal), within the limits. Each command is sent when it changes by its step
    (``course_step_deg``, ``speed_step_mps``, ``alt_step_m``) or every ``refresh_s``:
    each is acknowledged, and 20 Hz of three commands would flood a telemetry radio.
    The altitude is the path point's, sent as AMSL (frame GLOBAL), climbing at most
    ``max_climb_mps``.
    """

    name = "ArduPlane GUIDED heading/speed/altitude"

    def __init__(self, limits: AirframeLimits, target_system: int, target_component: int = 1,
                 path_gain_per_s: float = 0.1, course_step_deg: float = 2.0, speed_step_mps: float = 0.5,
                 alt_step_m: float = 1.0, refresh_s: float = 2.0) -> None:
        if limits.min_speed_mps <= 0:
            raise SetpointError("min_speed_mps: a fixed wing needs a minimum speed > 0")
        if not (math.isfinite(path_gain_per_s) and path_gain_per_s >= 0):
            raise SetpointError(f"path_gain_per_s: must be >= 0, got {path_gain_per_s!r}")
        self.limits = limits
        self.target = (target_system, target_component)
        self.gain = path_gain_per_s
        self.course_step_deg = course_step_deg
        self.speed_step_mps = speed_step_mps
        self.alt_step_m = alt_step_m
        self.refresh_s = refresh_s
        self._last: dict[str, tuple[float, float]] = {}   # what -> (value, t_s)

    def _due(self, what: str, value: float, step: float, now_s: float, angle: bool = False) -> bool:
        last = self._last.get(what)
        if last is not None:
            d = value - last[0]
            if angle:
                d = (d + 180.0) % 360.0 - 180.0
            if abs(d) < step and now_s - last[1] < self.refresh_s:
                return False
        self._last[what] = (value, now_s)
        return True

    def _cmd(self, command: int, frame: int, p1: float, p2: float, p3: float, z: float = 0.0) -> Message:
        return build("COMMAND_INT", target_system=self.target[0], target_component=self.target[1], frame=frame,
                     command=command, current=0, autocontinue=0, param1=float(p1), param2=float(p2),
                     param3=float(p3), param4=0.0, x=0, y=0, z=float(z))

    def course_speed(self, desired: Desired, vehicle: VehicleState) -> tuple[float, float]:
        """(course over ground deg in [0, 360), speed m/s) this step commands."""
        v = desired.vel_ned_mps.copy()
        v[:2] += self.gain * (desired.path_pos_ned_m[:2] - vehicle.pos_ned_m[:2])
        course_now = math.atan2(vehicle.vel_ned_mps[1], vehicle.vel_ned_mps[0])
        v = _clip_horizontal(v, self.limits, course_now)
        course = math.degrees(math.atan2(v[1], v[0])) % 360.0
        if course >= 360.0:
            course = 0.0
        return course, math.hypot(v[0], v[1])

    def commands(self, now_s: float, desired: Desired, vehicle: VehicleState) -> list[Message]:
        course, speed = self.course_speed(desired, vehicle)
        out: list[Message] = []
        if self._due("course", course, self.course_step_deg, now_s, angle=True):
            out.append(self._cmd(mav.MAV_CMD_GUIDED_CHANGE_HEADING, mav.MAV_FRAME_GLOBAL,
                                 mav.HEADING_TYPE_COURSE_OVER_GROUND, course, self.limits.lateral_accel_mps2))
        if self._due("speed", speed, self.speed_step_mps, now_s):
            out.append(self._cmd(mav.MAV_CMD_GUIDED_CHANGE_SPEED, mav.MAV_FRAME_GLOBAL,
                                 mav.SPEED_TYPE_AIRSPEED, speed, self.limits.max_accel_mps2))
        alt_amsl = vehicle.origin_alt_amsl_m - float(desired.path_pos_ned_m[2])
        if self._due("alt", alt_amsl, self.alt_step_m, now_s):
            out.append(self._cmd(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, mav.MAV_FRAME_GLOBAL, 0.0, 0.0,
                                 self.limits.max_climb_mps, z=alt_amsl))
        return out


#: (family, airframe) -> strategy class
STRATEGIES: dict[tuple[modes.AutopilotFamily, modes.VehicleClass], type] = {
    (modes.AutopilotFamily.ARDUPILOT, modes.VehicleClass.MULTIROTOR): ArduCopterGuided,
    (modes.AutopilotFamily.PX4, modes.VehicleClass.MULTIROTOR): Px4MultirotorOffboard,
    (modes.AutopilotFamily.PX4, modes.VehicleClass.FIXED_WING): Px4FixedWingOffboard,
    (modes.AutopilotFamily.ARDUPILOT, modes.VehicleClass.FIXED_WING): ArduPlaneGuided,
}


def strategy_for(heartbeat_autopilot: int, heartbeat_type: int, limits: AirframeLimits, target_system: int,
                 target_component: int = 1, **options: float) -> SetpointStrategy:
    """The strategy for the vehicle whose HEARTBEAT has ``autopilot`` and ``type``."""
    fam = modes.detect_autopilot(heartbeat_autopilot)
    vc = modes.vehicle_class_from_mav_type(heartbeat_type)
    if fam is None or vc is None:
        raise SetpointError(f"no setpoint strategy for HEARTBEAT autopilot={heartbeat_autopilot} "
                            f"type={heartbeat_type}: only PX4 and ArduPilot multirotors and fixed wings")
    return STRATEGIES[(fam, vc)](limits, target_system, target_component, **options)
