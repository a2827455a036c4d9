"""Autopilot profiles: what differs between the simulated PX4 and ArduPilot.

A :class:`Profile` is data (frozen): identity fields for HEARTBEAT and
AUTOPILOT_VERSION, which modes the simulation implements, how takeoff and the
offboard-loss failsafe behave, how parameter values travel in PARAM_VALUE, and a
builder of the parameter table with real parameter names and defaults.

Parameters marked ``live`` drive the simulated autopilot's behaviour; the others
are reported with values derived from the vehicle's limits (so a ground station
sees a plausible vehicle) and can be set, but do not change the dynamics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

from fcfca_uav.mavlink.modes import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    AutopilotFamily,
    FlightMode,
    VehicleClass,
    supported_modes,
)

__all__ = [
    "ParamType",
    "ParamDef",
    "ParamEncoding",
    "Profile",
    "PX4",
    "ARDUPILOT",
    "PROFILES",
    "get_profile",
    "param_table",
    "ProfileError",
]


class ProfileError(ValueError):
    """Unknown profile name or impossible profile combination."""


class ParamType(int, Enum):
    """MAV_PARAM_TYPE values used by the tables."""

    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    REAL32 = 9

    @property
    def is_integer(self) -> bool:
        return self is not ParamType.REAL32

    @property
    def int_range(self) -> tuple[int, int]:
        return {
            ParamType.UINT8: (0, 0xFF),
            ParamType.INT8: (-0x80, 0x7F),
            ParamType.UINT16: (0, 0xFFFF),
            ParamType.INT16: (-0x8000, 0x7FFF),
            ParamType.UINT32: (0, 0xFFFFFFFF),
            ParamType.INT32: (-0x80000000, 0x7FFFFFFF),
            ParamType.REAL32: (-(2**31), 2**31 - 1),
        }[self]


class ParamEncoding(str, Enum):
    """How integer parameters travel in the float ``param_value`` field.

    PX4 copies the integer's bytes into the float (``BYTEWISE``); ArduPilot
    converts the number (``C_CAST``). AUTOPILOT_VERSION.capabilities says which.
    """

    BYTEWISE = "bytewise"
    C_CAST = "c_cast"


@dataclass(frozen=True)
class ParamDef:
    """One parameter: name (<= 16 chars), MAV_PARAM_TYPE, default, allowed range."""

    name: str
    ptype: ParamType
    default: float
    min_value: float
    max_value: float
    live: bool = False
    doc: str = ""

    def __post_init__(self) -> None:
        if not 1 <= len(self.name) <= 16:
            raise ProfileError(f"parameter name {self.name!r} must have 1..16 characters")
        if not self.min_value <= self.default <= self.max_value:
            raise ProfileError(
                f"parameter {self.name}: default {self.default} outside "
                f"[{self.min_value}, {self.max_value}]"
            )
        if self.ptype.is_integer and self.default != int(self.default):
            raise ProfileError(f"parameter {self.name}: integer type with default {self.default}")


@dataclass(frozen=True)
class Profile:
    """Behaviour and identity of one simulated autopilot family."""

    name: str
    family: AutopilotFamily
    mav_autopilot: int
    flight_sw_version: int
    vendor_id: int
    product_id: int
    param_encoding: ParamEncoding
    #: modes the simulation implements (a subset of what the encoding knows)
    implemented_modes: frozenset[FlightMode]
    #: mode at boot, on the ground
    boot_mode: FlightMode
    #: PX4 needs a setpoint stream before it accepts OFFBOARD; ArduPilot GUIDED does not
    offboard_needs_stream: bool
    #: PX4 leaves OFFBOARD on setpoint loss; ArduPilot stays in GUIDED and stops
    offboard_loss_leaves_mode: bool
    #: ArduPilot Copter takes off only in GUIDED
    takeoff_requires_offboard_mode: bool
    #: the mode a multirotor ends a takeoff in (PX4 Hold; ArduPilot stays GUIDED)
    mode_after_takeoff: FlightMode
    #: MAVLink 2 signing once a key is set (docs/signing.md has the sources): the
    #: messages still accepted unsigned on every link
    signing_unsigned_allowlist: frozenset[str] = frozenset()
    #: ArduPilot accepts everything unsigned on its first MAVLink channel (channel 0,
    #: "assumed to be secure": USB on a flight controller); here the vehicle's first link
    signing_first_link_unsigned: bool = False
    #: the STATUSTEXT answering a SETUP_SIGNING while armed (both refuse it then)
    signing_armed_text: str = "signing: rejected while armed"

    def implemented(self, vehicle: VehicleClass) -> frozenset[FlightMode]:
        """Implemented modes that also have an encoding for this vehicle class."""
        return self.implemented_modes & supported_modes(self.family, vehicle)

    def announced_mode(self, vehicle: VehicleClass, mode: FlightMode) -> FlightMode:
        """The mode a HEARTBEAT shows while the autopilot is in ``mode``.

        ArduCopter takes off inside GUIDED; ArduPlane lands as part of AUTO.
        """
        if mode in supported_modes(self.family, vehicle):
            return mode
        if self.family is AutopilotFamily.ARDUPILOT:
            if mode is FlightMode.TAKEOFF:
                return FlightMode.OFFBOARD
            if mode is FlightMode.LAND:
                return FlightMode.MISSION
        raise ProfileError(f"{self.name}: no way to announce {mode.value} on a {vehicle.value}")


PX4 = Profile(
    name="px4",
    family=AutopilotFamily.PX4,
    mav_autopilot=MAV_AUTOPILOT_PX4,
    flight_sw_version=(1 << 24) | (15 << 16) | (0 << 8) | 0xFF,  # v1.15.0 official
    vendor_id=0x26AC,
    product_id=0x0032,
    param_encoding=ParamEncoding.BYTEWISE,
    implemented_modes=frozenset(
        {FlightMode.TAKEOFF, FlightMode.HOLD, FlightMode.LAND, FlightMode.OFFBOARD, FlightMode.RTL}
    ),
    boot_mode=FlightMode.HOLD,
    offboard_needs_stream=True,
    offboard_loss_leaves_mode=True,
    takeoff_requires_offboard_mode=False,
    mode_after_takeoff=FlightMode.HOLD,
    # PX4 docs (main, 2026): HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION
    signing_unsigned_allowlist=frozenset({"HEARTBEAT", "RADIO_STATUS", "ADSB_VEHICLE", "COLLISION"}),
    signing_first_link_unsigned=False,
    signing_armed_text="MAVLink signing: rejected while armed",
)

ARDUPILOT = Profile(
    name="ardupilot",
    family=AutopilotFamily.ARDUPILOT,
    mav_autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    flight_sw_version=(4 << 24) | (5 << 16) | (0 << 8) | 0xFF,  # v4.5.0 official
    vendor_id=0x1209,
    product_id=0x5740,
    param_encoding=ParamEncoding.C_CAST,
    implemented_modes=frozenset(
        {
            FlightMode.OFFBOARD,
            FlightMode.HOLD,
            FlightMode.BRAKE,
            FlightMode.LAND,
            FlightMode.TAKEOFF,
            FlightMode.RTL,
        }
    ),
    boot_mode=FlightMode.HOLD,
    offboard_needs_stream=False,
    offboard_loss_leaves_mode=False,
    takeoff_requires_offboard_mode=True,
    mode_after_takeoff=FlightMode.OFFBOARD,
    # GCS_Signing.cpp accept_unsigned_callback: RADIO_STATUS, RADIO; channel 0 always
    signing_unsigned_allowlist=frozenset({"RADIO_STATUS", "RADIO"}),
    signing_first_link_unsigned=True,
    signing_armed_text="ERROR: Won't setup signing when armed",
)

PROFILES: dict[str, Profile] = {PX4.name: PX4, ARDUPILOT.name: ARDUPILOT}


def get_profile(name: str) -> Profile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ProfileError(
            f"profile: unknown autopilot profile {name!r}; choose one of {sorted(PROFILES)}"
        ) from None


# --- parameter tables ----------------------------------------------------------

_BIG = 1e9
_F = ParamType.REAL32
_I32 = ParamType.INT32
_I16 = ParamType.INT16
_I8 = ParamType.INT8


def _p(name: str, ptype: ParamType, default: float, lo: float, hi: float, live: bool = False,
       doc: str = "") -> ParamDef:
    if ptype.is_integer:
        default = float(int(round(default)))
        tlo, thi = ptype.int_range
        lo, hi = max(lo, tlo), min(hi, thi)
        default = min(max(default, lo), hi)
    return ParamDef(name, ptype, float(default), float(lo), float(hi), live, doc)


def _limits_get(limits: Any, field: str, fallback: float) -> float:
    value = getattr(limits, field, fallback)
    try:
        value = float(value)
    except (TypeError, ValueError):
        return fallback
    return value if math.isfinite(value) else fallback


def param_table(
    profile: Profile, vehicle: VehicleClass, limits: Any, sysid: int
) -> tuple[ParamDef, ...]:
    """The parameter table of one vehicle, in index order (sorted by name, as PX4 does).

    ``limits`` is a ``sitl_harness.dynamics.VehicleLimits`` (read by attribute).
    """
    vmax = _limits_get(limits, "max_speed_mps", 12.0)
    vmin = _limits_get(limits, "min_speed_mps", 0.0)
    vcruise = _limits_get(limits, "cruise_speed_mps", min(vmax, 5.0))
    amax = _limits_get(limits, "max_accel_mps2", 3.0)
    climb = _limits_get(limits, "max_climb_mps", 3.0)
    sink = _limits_get(limits, "max_descent_mps", 1.5)
    lat_acc = _limits_get(limits, "max_lateral_accel_mps2", 9.81)
    loiter_r = _limits_get(limits, "loiter_radius_m", 80.0)
    roll_lim_deg = math.degrees(math.atan2(lat_acc, 9.80665))
    fw = vehicle is VehicleClass.FIXED_WING

    if profile.family is AutopilotFamily.PX4:
        rows = [
            _p("MAV_SYS_ID", _I32, sysid, 1, 250, doc="system id (instance + 1)"),
            _p("MAV_TYPE", _I32, 1 if fw else 2, 0, 50),
            _p("SYS_AUTOSTART", _I32, 17 if fw else 10016, 0, 9999999, doc="SITL airframe"),
            _p("SYS_HITL", _I32, 0, -1, 2),
            _p("CAL_ACC0_ID", _I32, 1310988, 0, 2**31 - 1),
            _p("CAL_GYRO0_ID", _I32, 1310988, 0, 2**31 - 1),
            _p("CAL_MAG0_ID", _I32, 197388, 0, 2**31 - 1),
            _p("COM_RC_IN_MODE", _I32, 4, 0, 4, doc="4 = no RC checks (SITL)"),
            _p("NAV_DLL_ACT", _I32, 0, 0, 6),
            _p("MIS_TAKEOFF_ALT", _F, 2.5, 0.0, 1e5, live=True,
               doc="takeoff altitude above home, m"),
            _p("COM_OF_LOSS_T", _F, 1.0, 0.0, 60.0, live=True,
               doc="offboard setpoint loss timeout, s"),
            _p("COM_OBL_RC_ACT", _I32, 0, 0, 7, live=True,
               doc="offboard loss action: 0-2,5 hold, 3 return, 4 land"),
            _p("COM_DISARM_LAND", _F, 2.0, -1.0, 20.0, live=True,
               doc="auto-disarm after landing, s (<0: never)"),
            _p("COM_DISARM_PRFLT", _F, 10.0, -1.0, 20.0, live=True,
               doc="auto-disarm if no takeoff after arming, s (<0: never)"),
            _p("RTL_RETURN_ALT", _F, 60.0, 0.0, 1e5, live=True, doc="return altitude, m"),
            _p("NAV_ACC_RAD", _F, 2.0 if not fw else 10.0, 0.05, 1e5),
            _p("BAT1_N_CELLS", _I32, 4, 1, 16),
        ]
        if fw:
            rows += [
                _p("FW_AIRSPD_MIN", _F, vmin, 0.0, _BIG),
                _p("FW_AIRSPD_TRIM", _F, vcruise, 0.0, _BIG),
                _p("FW_AIRSPD_MAX", _F, vmax, 0.0, _BIG),
                _p("FW_R_LIM", _F, roll_lim_deg, 0.0, 90.0),
                _p("FW_T_CLMB_MAX", _F, climb, 0.0, _BIG),
                _p("FW_T_SINK_MAX", _F, sink, 0.0, _BIG),
                _p("NAV_LOITER_RAD", _F, loiter_r, 0.0, _BIG),
            ]
        else:
            rows += [
                _p("MPC_XY_VEL_MAX", _F, vmax, 0.0, _BIG),
                _p("MPC_XY_CRUISE", _F, vcruise, 0.0, _BIG),
                _p("MPC_ACC_HOR_MAX", _F, amax, 0.0, _BIG),
                _p("MPC_Z_VEL_MAX_UP", _F, climb, 0.0, _BIG),
                _p("MPC_Z_VEL_MAX_DN", _F, sink, 0.0, _BIG),
                _p("MPC_LAND_SPEED", _F, min(0.7, sink), 0.0, _BIG),
                _p("MPC_TKO_SPEED", _F, min(1.5, climb), 0.0, _BIG),
            ]
    else:
        rows = [
            _p("SYSID_THISMAV", ParamType.INT16, sysid, 1, 255, doc="system id (instance + 1)"),
            _p("SYSID_MYGCS", ParamType.INT16, 255, 1, 255),
            _p("FORMAT_VERSION", _I16, 120 if not fw else 13, 0, 32767),
            _p("ARMING_CHECK", _I32, 1, 0, 2**31 - 1),
            _p("BATT_CAPACITY", _I32, 3300, 0, 2**31 - 1),
            _p("BATT_MONITOR", _I8, 4, 0, 127),
            _p("COMPASS_USE", _I8, 1, 0, 1),
            _p("FS_GCS_ENABLE", _I8, 0, 0, 7),
            _p("DISARM_DELAY", _I8, 10, 0, 127, live=True,
               doc="auto-disarm on the ground, s (0: never)"),
        ]
        if fw:
            rows += [
                _p("ARSPD_FBW_MIN", _I16, vmin, 0, 32767),
                _p("ARSPD_FBW_MAX", _I16, vmax, 0, 32767),
                _p("TRIM_ARSPD_CM", _I32, vcruise * 100.0, 0, 2**31 - 1),
                _p("ROLL_LIMIT_DEG", _F, roll_lim_deg, 0.0, 90.0),
                _p("TECS_CLMB_MAX", _F, climb, 0.0, _BIG),
                _p("TECS_SINK_MAX", _F, sink, 0.0, _BIG),
                _p("WP_LOITER_RAD", _I16, loiter_r, -32767, 32767),
                _p("TKOFF_ALT", _F, 50.0, 0.0, 1e5, live=True,
                   doc="takeoff altitude when NAV_TAKEOFF gives none, m"),
                _p("RTL_ALTITUDE", _F, 100.0, -1.0, 1e5, live=True, doc="return altitude, m"),
            ]
        else:
            rows += [
                _p("FRAME_CLASS", _I8, 1, 0, 127),
                _p("GUID_TIMEOUT", _F, 3.0, 0.1, 5.0, live=True,
                   doc="guided velocity target timeout, s"),
                _p("WPNAV_SPEED", _F, vcruise * 100.0, 0.0, _BIG),
                _p("WPNAV_SPEED_UP", _F, climb * 100.0, 0.0, _BIG),
                _p("WPNAV_SPEED_DN", _F, sink * 100.0, 0.0, _BIG),
                _p("WPNAV_ACCEL", _F, amax * 100.0, 0.0, _BIG),
                _p("LOIT_SPEED", _F, vmax * 100.0, 0.0, _BIG),
                _p("LAND_SPEED", _I16, min(50.0, sink * 100.0), 30, 200),
                _p("RTL_ALT", _I32, 1500, 200, 300000, live=True, doc="return altitude, cm"),
            ]
    rows.sort(key=lambda r: r.name)
    names = [r.name for r in rows]
    if len(set(names)) != len(names):
        raise ProfileError(f"{profile.name}: duplicate parameter names in table")
    return tuple(rows)
