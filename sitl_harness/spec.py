"""How one simulated vehicle starts (:class:`VehicleSpec`), and the limits every
simulated autopilot applies to what it receives and sends."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

from fcfca_uav.mavlink.frames import GeoPoint
from fcfca_uav.mavlink.modes import FlightMode, VehicleClass
from sitl_harness import dynamics as dyn
from sitl_harness.profiles import Profile

__all__ = [
    "VehicleSpec",
    "AutopilotError",
    "DEFAULT_TELEMETRY_HZ",
    "STREAMABLE",
    "MAX_DATAGRAM_BYTES",
    "MAX_SETPOINT_POS_M",
    "MAX_SETPOINT_SPEED_FACTOR",
    "FROZEN_TELEMETRY",
    "MAX_BELOW_GROUND_M",
]

#: Default telemetry rates per link (Hz). Every rate divides the physics rate.
DEFAULT_TELEMETRY_HZ: Mapping[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "BATTERY_STATUS": 1.0,
    "GPS_RAW_INT": 5.0,
    "GLOBAL_POSITION_INT": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "ATTITUDE": 10.0,
    "ALTITUDE": 5.0,
    "VFR_HUD": 5.0,
    "HOME_POSITION": 0.5,
    "GPS_GLOBAL_ORIGIN": 0.2,
    "SYSTEM_TIME": 1.0,       # PX4's onboard link streams it at 1 Hz; the companions' clock
}

#: Messages that can be streamed (all of them, and AUTOPILOT_VERSION, can be requested once).
STREAMABLE: frozenset[str] = frozenset(
    set(DEFAULT_TELEMETRY_HZ) | {"ATTITUDE_QUATERNION"}
)

#: Datagram larger than this is rejected before parsing (MAVLink 2 max is 280).
MAX_DATAGRAM_BYTES = 65507
#: Setpoint components beyond these are out of range (rejected, not flown).
MAX_SETPOINT_POS_M = 1.0e7
MAX_SETPOINT_SPEED_FACTOR = 10.0  # x max_speed_mps
#: What :meth:`Autopilot.freeze_telemetry` freezes: every message that carries the
#: vehicle's position, velocity or attitude.
FROZEN_TELEMETRY: frozenset[str] = frozenset(
    {"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "GPS_RAW_INT", "ATTITUDE", "ATTITUDE_QUATERNION",
     "ALTITUDE", "VFR_HUD"})

#: A position setpoint this far (m) below the ground plane is rejected.
MAX_BELOW_GROUND_M = 0.5


class AutopilotError(ValueError):
    """Impossible vehicle configuration; the message names the vehicle and the key."""


def _vehicle_class(vt: dyn.VehicleType) -> VehicleClass:
    return VehicleClass.FIXED_WING if vt is dyn.VehicleType.FIXED_WING else VehicleClass.MULTIROTOR


@dataclass(frozen=True)
class VehicleSpec:
    """How one simulated vehicle starts.

    * ``profile``: :data:`sitl_harness.profiles.PX4` or ``ARDUPILOT`` (or a name).
    * ``limits`` / ``noise``: :class:`sitl_harness.dynamics.VehicleLimits` /
      ``NoiseConfig``; the vehicle type is ``limits.vehicle_type``.
    * ``home``: geodetic origin of the vehicle's local NED frame and its home.
    * ``pos_ned_m`` / ``vel_ned_mps`` / ``yaw_rad``: initial state, local NED of home.
    * ``airborne``: start in the air, armed (``pos_ned_m`` z < 0).
    * ``mode``: initial mode (default: the profile's boot mode on the ground,
      HOLD in the air; OFFBOARD in the air holds until setpoints arrive).
    * ``telemetry_hz``: overrides of :data:`DEFAULT_TELEMETRY_HZ` (0 disables).
    * ``signing_key`` / ``signing_timestamp``: a MAVLink 2 signing key the vehicle boots
      with (PX4's key file on the SD card, ArduPilot's key in its storage) and the
      stored timestamp (10 µs units since 2015-01-01); None: no key (signing off).
    * ``strict`` (default True): behave as the real autopilot (docs/sitl.md, "Strict
      mode"): setpoints a real fixed-wing ignores are ignored and counted, accepted ones
      flown as the real one flies them, ArduPilot's streams off until requested.
      ``strict=False`` is the lenient simulator (every airframe obeys velocity-only
      setpoints, streams on at boot), kept for comparison. The loop rule (drop only
      packets with the vehicle's own sysid and compid) holds in both.
    """

    profile: Profile
    limits: dyn.VehicleLimits
    home: GeoPoint
    noise: dyn.NoiseConfig = field(default_factory=dyn.NoiseConfig)
    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_ned_mps: tuple[float, float, float] | None = None
    yaw_rad: float = 0.0
    airborne: bool = False
    mode: FlightMode | None = None
    telemetry_hz: Mapping[str, float] = field(default_factory=dict)
    signing_key: bytes | None = None
    signing_timestamp: int = 0
    strict: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.profile, str):
            from sitl_harness.profiles import get_profile

            object.__setattr__(self, "profile", get_profile(self.profile))
        if not isinstance(self.profile, Profile):
            raise AutopilotError(f"profile: expected a Profile or name, got {self.profile!r}")
        if not isinstance(self.limits, dyn.VehicleLimits):
            raise AutopilotError(f"limits: expected a VehicleLimits, got {type(self.limits).__name__}")
        if not isinstance(self.noise, dyn.NoiseConfig):
            raise AutopilotError(f"noise: expected a NoiseConfig, got {type(self.noise).__name__}")
        if not isinstance(self.home, GeoPoint):
            raise AutopilotError(f"home: expected a GeoPoint, got {self.home!r}")
        try:
            pos = tuple(float(c) for c in self.pos_ned_m)
        except (TypeError, ValueError):
            raise AutopilotError(f"pos_ned_m: expected 3 numbers, got {self.pos_ned_m!r}") from None
        if len(pos) != 3 or not all(math.isfinite(c) for c in pos):
            raise AutopilotError(f"pos_ned_m: expected 3 finite numbers, got {self.pos_ned_m!r}")
        object.__setattr__(self, "pos_ned_m", pos)
        if self.vel_ned_mps is not None:
            vel = tuple(float(c) for c in self.vel_ned_mps)
            if len(vel) != 3 or not all(math.isfinite(c) for c in vel):
                raise AutopilotError(f"vel_ned_mps: expected 3 finite numbers, got {self.vel_ned_mps!r}")
            object.__setattr__(self, "vel_ned_mps", vel)
        if not math.isfinite(float(self.yaw_rad)):
            raise AutopilotError(f"yaw_rad: must be finite, got {self.yaw_rad!r}")
        if self.mode is not None:
            try:
                mode = FlightMode(self.mode)
            except ValueError:
                raise AutopilotError(f"mode: unknown flight mode {self.mode!r}") from None
            vc = _vehicle_class(self.limits.vehicle_type)
            if mode not in self.profile.implemented(vc):
                raise AutopilotError(
                    f"mode: {mode.value} is not implemented for {self.profile.name} "
                    f"{vc.value}; choose one of {sorted(m.value for m in self.profile.implemented(vc))}"
                )
            if mode in (FlightMode.TAKEOFF, FlightMode.LAND, FlightMode.RTL) and self.airborne is False:
                pass  # allowed: takes effect when armed
            object.__setattr__(self, "mode", mode)
        for name, hz in dict(self.telemetry_hz).items():
            if name not in STREAMABLE:
                raise AutopilotError(
                    f"telemetry_hz: unknown message {name!r}; streamable: {sorted(STREAMABLE)}"
                )
            hz = float(hz)
            if hz < 0 or not math.isfinite(hz):
                raise AutopilotError(f"telemetry_hz.{name}: must be >= 0, got {hz!r}")
        object.__setattr__(self, "telemetry_hz", dict(self.telemetry_hz))
        if self.signing_key is not None and (not isinstance(self.signing_key, (bytes, bytearray))
                                             or len(self.signing_key) != 32):
            raise AutopilotError("signing_key: must be 32 bytes or None")
        if not isinstance(self.strict, bool):
            raise AutopilotError(f"strict: must be true or false, got {self.strict!r}")
        ts = self.signing_timestamp
        if isinstance(ts, bool) or not isinstance(ts, int) or not 0 <= ts < 2 ** 48:
            raise AutopilotError(f"signing_timestamp: must be an integer in [0, 2**48), got {ts!r}")
        # the dynamics validate the initial state; surface its error with the key
        try:
            dyn.initial_state(
                self.limits, self.pos_ned_m, self.vel_ned_mps, self.yaw_rad, self.airborne
            )
        except ValueError as exc:
            raise AutopilotError(f"initial state: {exc}") from None

    @property
    def vehicle_class(self) -> VehicleClass:
        return _vehicle_class(self.limits.vehicle_type)

