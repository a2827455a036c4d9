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
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Callable, Mapping

from fcfca_uav.mavlink.modes import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    AutopilotFamily,
    FlightMode,
    VehicleClass,
    px4_split_custom_mode,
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
    "Airframe",
    "AIRFRAMES",
    "SetpointFlight",
    "SetpointRules",
    "LENIENT_SETPOINTS",
    "ARDUPILOT_DATA_STREAMS",
]

#: ``param(name)`` of the vehicle's current table, ``None`` for a name it lacks
ParamLookup = Callable[[str], "float | None"]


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
    #: HEARTBEAT.base_mode flags set besides armed / custom-mode (ArduPilot sets
    #: STABILIZE and GUIDED in its GUIDED-capable modes)
    heartbeat_extra_base_flags: int = 0
    #: entering OFFBOARD/GUIDED starts from "hold here" (ArduPilot): old targets dropped
    offboard_entry_clears_setpoint: bool = False
    #: setpoints are taken only while in OFFBOARD/GUIDED (ArduPilot); PX4 takes the
    #: stream before the switch (it needs one to switch)
    setpoints_only_in_offboard: bool = False
    #: an OFFBOARD/GUIDED target on the ground does not start the motors (ArduPilot
    #: flies targets only once it has taken off)
    offboard_targets_wait_for_takeoff: bool = False
    #: modes in which arming is refused
    no_arming_in: frozenset[FlightMode] = frozenset()
    #: the mode MAV_CMD_DO_REPOSITION flies to its target in (PX4: Hold at the target;
    #: ArduPilot: a GUIDED target)
    reposition_mode: FlightMode = FlightMode.HOLD
    #: modes a HEARTBEAT shows as another (ArduCopter takes off inside GUIDED,
    #: ArduPlane lands as part of AUTO)
    announce_as: Mapping[FlightMode, FlightMode] = field(default_factory=dict)
    #: strict: telemetry streams are off at boot until a client asks for them
    #: (ArduPilot's SRn_* stream rates default to 0; PX4 starts its streams)
    streams_off_until_requested: bool = False

    def implemented(self, vehicle: VehicleClass) -> frozenset[FlightMode]:
        """Implemented modes that also have an encoding for this vehicle class."""
        return self.implemented_modes & supported_modes(self.family, vehicle)

    def announced_mode(self, vehicle: VehicleClass, mode: FlightMode) -> FlightMode:
        """The mode a HEARTBEAT shows while the autopilot is in ``mode``.

        ArduCopter takes off inside GUIDED; ArduPlane lands as part of AUTO.
        """
        if mode in supported_modes(self.family, vehicle):
            return mode
        shown = self.announce_as.get(mode)
        if shown is not None:
            return shown
        raise ProfileError(f"{self.name}: no way to announce {mode.value} on a {vehicle.value}")

    # --- behaviour that differs by family (overridden by each family's profile) -------

    def default_takeoff_alt_m(self, param: ParamLookup) -> float:
        """Takeoff altitude above home when the command gives none, m."""
        raise NotImplementedError

    def rtl_alt_m(self, param: ParamLookup) -> float:
        """Return altitude above home, m."""
        raise NotImplementedError

    def disarm_delay_s(self, param: ParamLookup, mode: FlightMode, took_off: bool) -> float | None:
        """Seconds on the ground before auto-disarm (None: never)."""
        raise NotImplementedError

    def takeoff_alt_m(self, airframe: "Airframe", mode: FlightMode, p7: float,
                      relative_frame: bool, home_alt_m: float, param: ParamLookup) -> float:
        """The altitude above home a MAV_CMD_NAV_TAKEOFF climbs to; raises
        :class:`TakeoffRefused` with the autopilot's reason."""
        raise NotImplementedError

    def set_mode_message_params(self, custom_mode: int) -> tuple[float, float]:
        """(param2, param3) of the DO_SET_MODE equivalent of a legacy SET_MODE."""
        raise NotImplementedError

    def param_rows(self, fw: bool, sysid: int, vmax: float, vmin: float, vcruise: float,
                   amax: float, climb: float, sink: float, loiter_r: float,
                   roll_lim_deg: float) -> list["ParamDef"]:
        """The parameter rows, real names and defaults (unsorted)."""
        raise NotImplementedError

    def setpoint_rules(self, airframe: "Airframe", strict: bool) -> "SetpointRules":
        """What the autopilot does with offboard setpoints on ``airframe``: with
        ``strict`` what the real one does, else the simulator's lenient default."""
        if not strict:
            return LENIENT_SETPOINTS
        return self._strict_setpoint_rules(airframe)

    def _strict_setpoint_rules(self, airframe: "Airframe") -> "SetpointRules":
        raise NotImplementedError


class TakeoffRefused(ValueError):
    """A MAV_CMD_NAV_TAKEOFF the autopilot refuses (the reason is its message)."""


class SetpointFlight(str, Enum):
    """How an accepted offboard setpoint is flown."""

    #: position, velocity or both go to the dynamics as they are (multirotors; the
    #: lenient default for every airframe)
    DIRECT = "direct"
    #: PX4 fixed-wing offboard: position + velocity is a path, the line through the
    #: position tangent to the velocity; position only: fly to it and loiter there
    PATH = "path"
    #: ArduPlane GUIDED: fly to the position and loiter around it at WP_LOITER_RAD;
    #: velocity is not a target
    LOITER = "loiter"


@dataclass(frozen=True)
class SetpointRules:
    """Which offboard setpoints an autopilot takes on one airframe, and how it flies
    them. What is not accepted is ignored and counted (``setpoints_ignored_<why>``),
    as the real autopilot ignores it."""

    flight: SetpointFlight
    accepts_velocity_only: bool = True
    #: the velocity of a position + velocity setpoint is used (else dropped, counted)
    uses_velocity_with_position: bool = True
    #: GUIDED_CHANGE_SPEED / _ALTITUDE / _HEADING are handled (ArduPlane)
    guided_change_commands: bool = False
    #: SET_POSITION_TARGET_* set a horizontal target (else they change the altitude
    #: only, as ArduPlane's handlers do; its horizontal target is DO_REPOSITION's)
    horizontal_targets: bool = True
    #: the source the behaviour follows (docs/sitl.md has the lines)
    source: str = ""


LENIENT_SETPOINTS = SetpointRules(SetpointFlight.DIRECT,
                                  source="the simulator's lenient default")


@dataclass(frozen=True)
class Airframe:
    """What differs between multirotors and fixed-wings, whatever the family."""

    vclass: VehicleClass
    #: HEARTBEAT.type (MAV_TYPE_QUADROTOR = 2, MAV_TYPE_FIXED_WING = 1)
    mav_type: int
    #: the mode every takeoff ends in on this airframe (None: the family's own)
    mode_after_takeoff: FlightMode | None
    #: RTL ends in a landing once over home (multirotors; fixed-wings loiter there)
    rtl_lands_over_home: bool
    #: LAND may be asked for on the ground (a fixed-wing on the ground refuses it)
    lands_from_ground: bool
    #: ArduPilot's takeoff altitude comes from param7 and must be > 0 (ArduCopter);
    #: ArduPlane falls back to TKOFF_ALT
    takeoff_needs_altitude: bool
    #: the family's "takes off only in OFFBOARD/GUIDED" rule applies (ArduCopter's
    #: NAV_TAKEOFF is a GUIDED command; ArduPlane has its own TAKEOFF mode)
    takeoff_in_offboard_rule_applies: bool


AIRFRAMES: dict[VehicleClass, Airframe] = {
    VehicleClass.MULTIROTOR: Airframe(VehicleClass.MULTIROTOR, 2, None, True, True, True, True),
    VehicleClass.FIXED_WING: Airframe(VehicleClass.FIXED_WING, 1, FlightMode.HOLD, False, False,
                                      False, False),
}


@dataclass(frozen=True)
class PX4Profile(Profile):
    """PX4's behaviour (v1.15)."""

    def default_takeoff_alt_m(self, param: ParamLookup) -> float:
        return param("MIS_TAKEOFF_ALT")

    def rtl_alt_m(self, param: ParamLookup) -> float:
        return param("RTL_RETURN_ALT")

    def disarm_delay_s(self, param: ParamLookup, mode: FlightMode, took_off: bool) -> float | None:
        v = param("COM_DISARM_LAND" if took_off else "COM_DISARM_PRFLT")
        if mode is FlightMode.TAKEOFF and not took_off:
            return None  # takeoff in progress from the ground
        return None if v < 0 else v

    def takeoff_alt_m(self, airframe, mode, p7, relative_frame, home_alt_m, param):
        if math.isfinite(p7):
            # PX4: param7 / z is AMSL, unless a COMMAND_INT says its frame is relative
            return p7 if relative_frame else p7 - home_alt_m
        return param("MIS_TAKEOFF_ALT")

    def set_mode_message_params(self, custom_mode: int) -> tuple[float, float]:
        main, sub = px4_split_custom_mode(int(custom_mode))
        return float(main), float(sub)

    def param_rows(self, fw: bool, sysid: int, vmax: float, vmin: float, vcruise: float,
                   amax: float, climb: float, sink: float, loiter_r: float,
                   roll_lim_deg: float) -> list[ParamDef]:
        """The parameter rows, real names and defaults (unsorted)."""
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
        return rows

    def _strict_setpoint_rules(self, airframe: Airframe) -> SetpointRules:
        if airframe.vclass is VehicleClass.FIXED_WING:
            return SetpointRules(
                SetpointFlight.PATH, accepts_velocity_only=False,
                source="PX4 FixedwingPositionControl (offboard): position, or position + "
                       "velocity as a path; velocity-only and acceleration-only unsupported")
        return SetpointRules(SetpointFlight.DIRECT, source="PX4 multicopter offboard")


@dataclass(frozen=True)
class ArduPilotProfile(Profile):
    """ArduPilot's behaviour (4.5: ArduCopter and ArduPlane)."""

    def default_takeoff_alt_m(self, param: ParamLookup) -> float:
        v = param("TKOFF_ALT")
        return 10.0 if v is None else v

    def rtl_alt_m(self, param: ParamLookup) -> float:
        cm = param("RTL_ALT")
        return cm / 100.0 if cm is not None else param("RTL_ALTITUDE")

    def disarm_delay_s(self, param: ParamLookup, mode: FlightMode, took_off: bool) -> float | None:
        if mode in (FlightMode.LAND, FlightMode.RTL) and took_off:
            return 1.0  # ArduPilot LAND disarms right after touchdown
        if mode is FlightMode.TAKEOFF:
            return None
        v = param("DISARM_DELAY")
        return None if v <= 0 else v

    def takeoff_alt_m(self, airframe, mode, p7, relative_frame, home_alt_m, param):
        if self.takeoff_requires_offboard_mode and airframe.takeoff_in_offboard_rule_applies:
            if mode is not FlightMode.OFFBOARD:
                raise TakeoffRefused("ArduCopter takes off only in GUIDED")
        given = math.isfinite(p7) and p7 > 0
        if airframe.takeoff_needs_altitude and not given:
            raise TakeoffRefused(f"takeoff altitude param7={p7!r} must be > 0")
        return p7 if given else self.default_takeoff_alt_m(param)

    def set_mode_message_params(self, custom_mode: int) -> tuple[float, float]:
        return float(custom_mode), 0.0

    def param_rows(self, fw: bool, sysid: int, vmax: float, vmin: float, vcruise: float,
                   amax: float, climb: float, sink: float, loiter_r: float,
                   roll_lim_deg: float) -> list[ParamDef]:
        """The parameter rows, real names and defaults (unsorted)."""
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
        return rows

    def _strict_setpoint_rules(self, airframe: Airframe) -> SetpointRules:
        if airframe.vclass is VehicleClass.FIXED_WING:
            return SetpointRules(
                SetpointFlight.LOITER, accepts_velocity_only=False,
                uses_velocity_with_position=False, guided_change_commands=True,
                horizontal_targets=False,
                source="ArduPlane: mode_guided.cpp navigate() = update_loiter(0) "
                       "(WP_LOITER_RAD); GCS_MAVLink_Plane.cpp: SET_POSITION_TARGET_* "
                       "change the altitude only; GUIDED_CHANGE_SPEED/_ALTITUDE/_HEADING")
        return SetpointRules(SetpointFlight.DIRECT, source="ArduCopter mode_guided.cpp")


PX4 = PX4Profile(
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

ARDUPILOT = ArduPilotProfile(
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
    heartbeat_extra_base_flags=16 | 8,  # MAV_MODE_FLAG_STABILIZE_ENABLED | _GUIDED_ENABLED
    offboard_entry_clears_setpoint=True,
    setpoints_only_in_offboard=True,
    offboard_targets_wait_for_takeoff=True,
    no_arming_in=frozenset({FlightMode.LAND}),
    reposition_mode=FlightMode.OFFBOARD,
    announce_as={FlightMode.TAKEOFF: FlightMode.OFFBOARD, FlightMode.LAND: FlightMode.MISSION},
    streams_off_until_requested=True,
)

#: ArduPilot's REQUEST_DATA_STREAM groups (MAV_DATA_STREAM id -> the messages of
#: that group this simulator produces), after the STREAM_*_msgs tables of
#: ArduCopter/GCS_Mavlink.cpp and ArduPlane/GCS_Mavlink.cpp; 0 (ALL) is every group.
ARDUPILOT_DATA_STREAMS: Mapping[int, frozenset[str]] = {
    2: frozenset({"SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE"}),  # EXTENDED_STATUS
    6: frozenset({"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"}),        # POSITION
    10: frozenset({"ATTITUDE"}),                                        # EXTRA1
    11: frozenset({"VFR_HUD"}),                                         # EXTRA2
    12: frozenset({"SYSTEM_TIME", "BATTERY_STATUS"}),                   # EXTRA3
}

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

    rows = profile.param_rows(fw, sysid, vmax=vmax, vmin=vmin, vcruise=vcruise, amax=amax,
                              climb=climb, sink=sink, loiter_r=loiter_r,
                              roll_lim_deg=roll_lim_deg)
    rows.sort(key=lambda r: r.name)
    names = [r.name for r in rows]
    if len(set(names)) != len(names):
        raise ProfileError(f"{profile.name}: duplicate parameter names in table")
    return tuple(rows)
