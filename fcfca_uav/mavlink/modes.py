"""PX4 and ArduPilot flight-mode encodings, and autopilot detection from HEARTBEAT.

Pure tables and functions, no I/O. The simulated autopilot uses them to announce
its mode and to decode ``MAV_CMD_DO_SET_MODE``; the companion uses the same
functions to find out what it is talking to and to command a mode.

PX4 (``src/modules/commander/px4_custom_mode.h``): ``custom_mode`` carries the
main mode in bits 16..23 and the sub mode in bits 24..31; ``DO_SET_MODE`` takes
``param1 = base_mode`` (with ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``),
``param2 = main mode``, ``param3 = sub mode``.

ArduPilot: ``custom_mode`` is the vehicle's mode number (Copter and Plane have
different numbering); ``DO_SET_MODE`` takes ``param2 = mode number``. Ground
stations decode ArduPilot numbers only when ``HEARTBEAT.autopilot`` is
``MAV_AUTOPILOT_ARDUPILOTMEGA`` (3); PX4 is ``MAV_AUTOPILOT_PX4`` (12).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum

__all__ = [
    "AutopilotFamily",
    "VehicleClass",
    "FlightMode",
    "Px4MainMode",
    "Px4AutoSubMode",
    "CopterMode",
    "PlaneMode",
    "ModeEncoding",
    "ModeError",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED",
    "MAV_AUTOPILOT_PX4",
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "px4_custom_mode",
    "px4_split_custom_mode",
    "detect_autopilot",
    "vehicle_class_from_mav_type",
    "encode_mode",
    "decode_mode",
    "set_mode_params",
    "decode_set_mode_params",
    "supported_modes",
    "mode_name",
]

# Values from the MAVLink common XML, repeated here so this table stays readable
# without the dialect (and checked against it in tests/mavlink/test_modes.py).
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_FIXED_WING = 1
MAV_TYPE_QUADROTOR = 2
_MULTIROTOR_MAV_TYPES = frozenset({2, 3, 4, 13, 14, 15, 29, 35})  # quad, coax, heli, hexa, octo, tri, dodeca, deca
_FIXED_WING_MAV_TYPES = frozenset({1, 16, 19, 20, 21, 22, 23, 24, 25})  # plane and VTOL types


class AutopilotFamily(str, Enum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class VehicleClass(str, Enum):
    MULTIROTOR = "multirotor"
    FIXED_WING = "fixed-wing"


class FlightMode(str, Enum):
    """Autopilot-neutral flight modes the project reasons about.

    ``OFFBOARD`` is PX4 OFFBOARD and ArduPilot GUIDED (external setpoints);
    ``HOLD`` is PX4 AUTO.LOITER ("Hold") and ArduPilot LOITER.
    """

    MANUAL = "MANUAL"
    STABILIZED = "STABILIZED"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    READY = "READY"
    TAKEOFF = "TAKEOFF"
    HOLD = "HOLD"
    BRAKE = "BRAKE"
    MISSION = "MISSION"
    RTL = "RTL"
    LAND = "LAND"
    OFFBOARD = "OFFBOARD"


class Px4MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoSubMode(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


class CopterMode(IntEnum):
    """ArduCopter mode numbers (``Copter::Mode::Number``)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21


class PlaneMode(IntEnum):
    """ArduPlane mode numbers (``Mode::Number``)."""

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    TRAINING = 3
    ACRO = 4
    FLY_BY_WIRE_A = 5
    FLY_BY_WIRE_B = 6
    CRUISE = 7
    AUTOTUNE = 8
    AUTO = 10
    RTL = 11
    LOITER = 12
    TAKEOFF = 13
    AVOID_ADSB = 14
    GUIDED = 15
    QSTABILIZE = 17
    QHOVER = 18
    QLOITER = 19
    QLAND = 20
    QRTL = 21


class ModeError(ValueError):
    """A mode has no encoding for this autopilot / vehicle class, or a number is unknown."""


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 ``custom_mode`` word: main mode in bits 16..23, sub mode in bits 24..31."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ModeError(f"PX4 main/sub mode out of range: main={main} sub={sub}")
    return (main << 16) | (sub << 24)


def px4_split_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 ``custom_mode`` word."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# --- the tables -------------------------------------------------------------

_PX4: dict[FlightMode, tuple[int, int]] = {
    FlightMode.MANUAL: (Px4MainMode.MANUAL, 0),
    FlightMode.STABILIZED: (Px4MainMode.STABILIZED, 0),
    FlightMode.ALTCTL: (Px4MainMode.ALTCTL, 0),
    FlightMode.POSCTL: (Px4MainMode.POSCTL, 0),
    FlightMode.READY: (Px4MainMode.AUTO, Px4AutoSubMode.READY),
    FlightMode.TAKEOFF: (Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF),
    FlightMode.HOLD: (Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
    FlightMode.MISSION: (Px4MainMode.AUTO, Px4AutoSubMode.MISSION),
    FlightMode.RTL: (Px4MainMode.AUTO, Px4AutoSubMode.RTL),
    FlightMode.LAND: (Px4MainMode.AUTO, Px4AutoSubMode.LAND),
    FlightMode.OFFBOARD: (Px4MainMode.OFFBOARD, 0),
}
_PX4_BY_PAIR = {(int(m), int(s)): mode for mode, (m, s) in _PX4.items()}

_COPTER: dict[FlightMode, int] = {
    FlightMode.STABILIZED: CopterMode.STABILIZE,
    FlightMode.ALTCTL: CopterMode.ALT_HOLD,
    FlightMode.POSCTL: CopterMode.POSHOLD,
    FlightMode.MISSION: CopterMode.AUTO,
    FlightMode.OFFBOARD: CopterMode.GUIDED,
    FlightMode.HOLD: CopterMode.LOITER,
    FlightMode.RTL: CopterMode.RTL,
    FlightMode.LAND: CopterMode.LAND,
    FlightMode.BRAKE: CopterMode.BRAKE,
}
_PLANE: dict[FlightMode, int] = {
    FlightMode.MANUAL: PlaneMode.MANUAL,
    FlightMode.STABILIZED: PlaneMode.STABILIZE,
    FlightMode.ALTCTL: PlaneMode.FLY_BY_WIRE_B,
    FlightMode.MISSION: PlaneMode.AUTO,
    FlightMode.RTL: PlaneMode.RTL,
    FlightMode.HOLD: PlaneMode.LOITER,
    FlightMode.TAKEOFF: PlaneMode.TAKEOFF,
    FlightMode.OFFBOARD: PlaneMode.GUIDED,
}
_ARDUPILOT = {VehicleClass.MULTIROTOR: _COPTER, VehicleClass.FIXED_WING: _PLANE}
_ARDUPILOT_BY_NUMBER = {
    vc: {int(num): mode for mode, num in table.items()} for vc, table in _ARDUPILOT.items()
}


@dataclass(frozen=True)
class ModeEncoding:
    """What a HEARTBEAT carries for a mode: ``base_mode`` flags and ``custom_mode``."""

    base_mode: int
    custom_mode: int


def detect_autopilot(heartbeat_autopilot: int) -> AutopilotFamily | None:
    """Autopilot family from ``HEARTBEAT.autopilot``; None for anything else."""
    if heartbeat_autopilot == MAV_AUTOPILOT_PX4:
        return AutopilotFamily.PX4
    if heartbeat_autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return AutopilotFamily.ARDUPILOT
    return None


def vehicle_class_from_mav_type(mav_type: int) -> VehicleClass | None:
    """Vehicle class from ``HEARTBEAT.type``; None for rovers, GCS, etc."""
    if mav_type in _MULTIROTOR_MAV_TYPES:
        return VehicleClass.MULTIROTOR
    if mav_type in _FIXED_WING_MAV_TYPES:
        return VehicleClass.FIXED_WING
    return None


def supported_modes(family: AutopilotFamily, vehicle: VehicleClass) -> frozenset[FlightMode]:
    """The modes that have an encoding for this autopilot and vehicle class."""
    if family is AutopilotFamily.PX4:
        return frozenset(_PX4)
    return frozenset(_ARDUPILOT[vehicle])


def _custom_mode(family: AutopilotFamily, vehicle: VehicleClass, mode: FlightMode) -> int:
    if family is AutopilotFamily.PX4:
        main, sub = _PX4[mode]
        return px4_custom_mode(main, sub)
    try:
        return int(_ARDUPILOT[vehicle][mode])
    except KeyError:
        raise ModeError(
            f"ArduPilot {'Copter' if vehicle is VehicleClass.MULTIROTOR else 'Plane'} "
            f"has no mode for {mode.value}"
        ) from None


def encode_mode(
    family: AutopilotFamily, vehicle: VehicleClass, mode: FlightMode, armed: bool
) -> ModeEncoding:
    """HEARTBEAT ``base_mode``/``custom_mode`` announcing ``mode``."""
    custom = _custom_mode(family, vehicle, mode)
    base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return ModeEncoding(base_mode=base, custom_mode=custom)


def decode_mode(
    family: AutopilotFamily, vehicle: VehicleClass, base_mode: int, custom_mode: int
) -> FlightMode | None:
    """The mode a HEARTBEAT announces, or None if not custom-mode or not in the table."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    if family is AutopilotFamily.PX4:
        main, sub = px4_split_custom_mode(custom_mode)
        if main != Px4MainMode.AUTO:
            sub = 0
        return _PX4_BY_PAIR.get((main, sub))
    return _ARDUPILOT_BY_NUMBER[vehicle].get(int(custom_mode))


def set_mode_params(
    family: AutopilotFamily, vehicle: VehicleClass, mode: FlightMode, armed: bool = False
) -> tuple[float, float, float]:
    """(param1, param2, param3) of ``MAV_CMD_DO_SET_MODE`` selecting ``mode``."""
    base = float(
        MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    )
    if family is AutopilotFamily.PX4:
        main, sub = _PX4[mode]
        return base, float(main), float(sub)
    return base, float(_custom_mode(family, vehicle, mode)), 0.0


def decode_set_mode_params(
    family: AutopilotFamily, vehicle: VehicleClass, param1: float, param2: float, param3: float
) -> FlightMode:
    """The mode a ``MAV_CMD_DO_SET_MODE`` asks for; raises :class:`ModeError`."""
    for name, p in (("param1", param1), ("param2", param2), ("param3", param3)):
        if p != p or p < 0 or p > 255 or p != int(p):
            if family is AutopilotFamily.ARDUPILOT and name == "param3":
                continue  # ArduPilot ignores param3
            raise ModeError(f"DO_SET_MODE {name}={p!r} is not a mode number")
    if not int(param1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        raise ModeError("DO_SET_MODE without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in param1")
    if family is AutopilotFamily.PX4:
        main, sub = int(param2), int(param3)
        if main != Px4MainMode.AUTO:
            sub = 0
        mode = _PX4_BY_PAIR.get((main, sub))
        if mode is None:
            raise ModeError(f"no PX4 mode with main={main} sub={sub}")
        return mode
    mode = _ARDUPILOT_BY_NUMBER[vehicle].get(int(param2))
    if mode is None:
        raise ModeError(f"no ArduPilot {vehicle.value} mode number {int(param2)} in the table")
    return mode


def mode_name(family: AutopilotFamily, vehicle: VehicleClass, mode: FlightMode) -> str:
    """The autopilot's own name for ``mode`` (``AUTO.LOITER``, ``GUIDED``...)."""
    if family is AutopilotFamily.PX4:
        main, sub = _PX4[mode]
        if main == Px4MainMode.AUTO:
            return f"AUTO.{Px4AutoSubMode(sub).name}"
        return Px4MainMode(main).name
    number = _custom_mode(family, vehicle, mode)
    enum = CopterMode if vehicle is VehicleClass.MULTIROTOR else PlaneMode
    return enum(number).name
