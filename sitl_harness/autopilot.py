"""The simulated autopilot's MAVLink behaviour, one vehicle, no I/O.

``Autopilot`` takes datagrams in (:meth:`Autopilot.receive`), is advanced in
simulation time (:meth:`Autopilot.step`), and hands datagrams out per link
(:meth:`Autopilot.take_outgoing`). It never reads a clock and never touches a
socket: the fleet (``sitl_harness.fleet``) owns both. Time is the vehicle's
simulation time ``t_s``, which only :meth:`step` advances.

What it implements (see docs/sitl.md for the full list and what is left out):

* HEARTBEAT at 1 Hz with the profile's autopilot id, ``base_mode`` armed and
  custom-mode flags and the encoded mode; an extra HEARTBEAT right after every
  mode change;
* telemetry streams per link at configurable rates, changed by
  ``MAV_CMD_SET_MESSAGE_INTERVAL``, one-shot by ``MAV_CMD_REQUEST_MESSAGE``;
* COMMAND_LONG and COMMAND_INT: every one addressed to this vehicle gets a
  COMMAND_ACK (``UNSUPPORTED`` for what is not implemented); handlers are
  idempotent so client retries are harmless;
* the parameter protocol over the profile's real table, the mission protocol
  answering an empty mission, MAVLink FTP answered with NAK;
* SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT honouring ``type_mask``, with the
  profile's offboard-loss failsafe;
* rejection of garbage, bad CRC, messages for other systems, NaN or out-of-range
  setpoints: counted in :attr:`Autopilot.stats` and logged (rate-limited);
* MAVLink 2 signing as the profile's autopilot does it (docs/signing.md): a key from
  SETUP_SIGNING (refused while armed; with a key set only a signed one, or on
  ArduPilot's first channel) or from ``VehicleSpec.signing_key`` (the key stored on the
  vehicle); then every link signs its output and drops unsigned (except the profile's
  allowlist), wrongly signed, replayed and stale packets, counted per reason.

The flight itself is :func:`sitl_harness.dynamics.step`, fed with one
:class:`~sitl_harness.dynamics.Command` derived from (armed, mode, setpoint).
"""

from __future__ import annotations

import logging
import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.frames import FastGeodetic, GeoPoint, geodetic_to_ned_m
from fcfca_uav.mavlink.signing import SIGNING_EPOCH_UNIX_S, Verdict, Verifier
from fcfca_uav.mavlink.modes import (
    AutopilotFamily,
    FlightMode,
    ModeError,
    VehicleClass,
    decode_set_mode_params,
    encode_mode,
    mode_name,
    px4_split_custom_mode,
    decode_mode,
)
from sitl_harness import dynamics as dyn
from sitl_harness.profiles import ParamDef, ParamEncoding, ParamType, Profile, param_table

__all__ = [
    "VehicleSpec",
    "Autopilot",
    "AutopilotError",
    "DEFAULT_TELEMETRY_HZ",
    "STREAMABLE",
]

log = logging.getLogger("sitl_harness.autopilot")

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
}

#: Messages that can be streamed (all of them, and AUTOPILOT_VERSION, can be requested once).
STREAMABLE: frozenset[str] = frozenset(
    set(DEFAULT_TELEMETRY_HZ) | {"ATTITUDE_QUATERNION", "SYSTEM_TIME"}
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

_FORCE_MAGIC = 21196.0

_TYPE_MASK_POS = 0b0000_0000_0111
_TYPE_MASK_VEL = 0b0000_0011_1000
_TYPE_MASK_ACC = 0b0001_1100_0000
_TYPE_MASK_FORCE = 0b0010_0000_0000
_TYPE_MASK_YAW = 0b0100_0000_0000
_TYPE_MASK_YAW_RATE = 0b1000_0000_0000

_LANDED_UNDEFINED = 0
_LANDED_ON_GROUND = 1
_LANDED_IN_AIR = 2
_LANDED_TAKEOFF = 3
_LANDED_LANDING = 4

_FTP_ACK = 128
_FTP_NAK = 129
_FTP_ERR_FAIL = 1
_FTP_ERR_INVALID_SESSION = 4
_FTP_ERR_UNKNOWN_COMMAND = 7
_FTP_ERR_FILE_NOT_FOUND = 10

_SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)

_BATTERY_CELLS = 4
_BATTERY_ENDURANCE_S = 1800.0  # armed time from full to empty (linear model)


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


@dataclass
class _Stream:
    interval_s: float
    next_s: float


@dataclass
class _Link:
    name: str
    parser: codec.Parser
    encoder: codec.Encoder
    streams: dict[str, _Stream]
    out: list[bytes] = field(default_factory=list)


@dataclass(frozen=True)
class _Setpoint:
    """An accepted offboard target, local NED of home."""

    pos_ned_m: tuple[float, float, float] | None
    vel_ned_mps: tuple[float, float, float] | None
    yaw_rad: float | None
    t_s: float


class _Rejected(Exception):
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class _Cmd:
    """A COMMAND_LONG or COMMAND_INT in one shape (COMMAND_INT x/y are in p5/p6)."""

    command: int
    p: tuple[float, float, float, float, float, float, float]
    is_int: bool
    frame: int
    src_sys: int
    src_comp: int
    link: str


class Autopilot:
    """One simulated vehicle's autopilot: MAVLink in, MAVLink out, dynamics inside.

    ``instance`` is 0-based; the vehicle's sysid is ``instance + 1``, compid 1.
    ``links`` names the vehicle's MAVLink links (each has its own sequence
    numbers and its own telemetry rates, as PX4's MAVLink instances do).
    ``rng_dynamics`` drives the air, ``rng_sensors`` the GPS noise, so that
    telemetry requests cannot change the flight.
    """

    def __init__(
        self,
        spec: VehicleSpec,
        instance: int,
        rng_dynamics: np.random.Generator,
        rng_sensors: np.random.Generator,
        links: tuple[str, ...] = ("gcs", "api"),
        uid: int | None = None,
        t_s: float = 0.0,
    ) -> None:
        if not 0 <= instance <= 253:
            raise AutopilotError(f"instance: must be in 0..253 (sysid 1..254), got {instance}")
        if not links or len(set(links)) != len(links):
            raise AutopilotError(f"links: need distinct link names, got {links!r}")
        self.spec = spec
        self.instance = instance
        self.sysid = instance + 1
        self.compid = 1
        self.profile = spec.profile
        self.family = spec.profile.family
        self.vclass = spec.vehicle_class
        self.limits = spec.limits
        self.noise = spec.noise
        self.home = spec.home
        self.uid = uid if uid is not None else (0xFCFCA << 40) | (self.sysid & 0xFFFF)
        self._rng = rng_dynamics
        self._rng_sensors = rng_sensors
        self._geo = FastGeodetic(spec.home)
        self.stats: Counter[str] = Counter()
        self._log_next_s: dict[str, float] = {}
        self._log_suppressed: Counter[str] = Counter()
        self.state = dyn.initial_state(
            spec.limits, spec.pos_ned_m, spec.vel_ned_mps, spec.yaw_rad, spec.airborne, t_s
        )
        self.boot_t_s = t_s
        self.armed = bool(spec.airborne)
        default_mode = spec.mode or (FlightMode.HOLD if spec.airborne else self.profile.boot_mode)
        self.mode: FlightMode = default_mode
        self._setpoint: _Setpoint | None = None
        self._hold_target: tuple[float, float, float] | None = None  # PX4 DO_REPOSITION in HOLD
        self._sp_last_rx_s: float | None = None
        self._takeoff_alt_m: float | None = None
        self._armed_since_s: float | None = t_s if self.armed else None
        self._landed_since_s: float | None = None
        self._took_off = bool(spec.airborne)
        self._rtl_landing = False
        self._battery_used_s = 0.0
        self._prev_yaw = self.state.yaw_rad
        self._yaw_rate = 0.0
        self._tick_cache: dict[str, Any] = {}
        self._meas: tuple[float, float, float] | None = None
        self._params_def: tuple[ParamDef, ...] = param_table(
            self.profile, self.vclass, self.limits, self.sysid
        )
        self._param_index = {p.name: i for i, p in enumerate(self._params_def)}
        self._param_values = [p.default for p in self._params_def]
        self._statustext_queue: list[tuple[int, str]] = []
        rates = dict(DEFAULT_TELEMETRY_HZ)
        rates.update(spec.telemetry_hz)
        self._default_rates = rates
        self._links: dict[str, _Link] = {}
        for name in links:
            self._links[name] = _Link(
                name=name,
                parser=codec.Parser(),
                encoder=codec.Encoder(self.sysid, self.compid),
                streams={
                    m: _Stream(1.0 / hz, t_s) for m, hz in rates.items() if hz > 0
                },
            )
        self._producers: dict[str, Callable[[], codec.Message]] = {
            "HEARTBEAT": self._msg_heartbeat,
            "SYS_STATUS": self._msg_sys_status,
            "EXTENDED_SYS_STATE": self._msg_extended_sys_state,
            "BATTERY_STATUS": self._msg_battery_status,
            "GPS_RAW_INT": self._msg_gps_raw_int,
            "GLOBAL_POSITION_INT": self._msg_global_position_int,
            "LOCAL_POSITION_NED": self._msg_local_position_ned,
            "ATTITUDE": self._msg_attitude,
            "ATTITUDE_QUATERNION": self._msg_attitude_quaternion,
            "ALTITUDE": self._msg_altitude,
            "VFR_HUD": self._msg_vfr_hud,
            "HOME_POSITION": self._msg_home_position,
            "GPS_GLOBAL_ORIGIN": self._msg_gps_global_origin,
            "AUTOPILOT_VERSION": self._msg_autopilot_version,
            "SYSTEM_TIME": self._msg_system_time,
        }
        self._handlers: dict[int, Callable[[_Cmd], int]] = {
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mav.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mav.MAV_CMD_NAV_LAND: self._cmd_land,
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            mav.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mav.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            mav.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
        }
        self._msg_handlers: dict[str, Callable[[codec.Message, str], None]] = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_sp_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_sp_global,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_REQUEST_INT": self._on_mission_request_item,
            "MISSION_REQUEST": self._on_mission_request_item,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "SET_MODE": self._on_set_mode,
            "PING": self._on_ping,
            "TIMESYNC": self._on_timesync,
            "HEARTBEAT": self._on_heartbeat,
            "REQUEST_DATA_STREAM": self._on_ignored,
            "MISSION_ACK": self._on_ignored,
            "SYSTEM_TIME": self._on_ignored,
        }
        self._msg_handlers["SETUP_SIGNING"] = self._on_setup_signing
        self.gcs_heartbeats = 0
        self._heartbeat_pending = False
        # MAVLink 2 signing: one key and one replay state for all links (as both autopilots)
        self._sign_key: bytes | None = None
        self._sign_ts = 0                 # 10 us units since 2015; see _sign_unix_s
        self._verifier: Verifier | None = None
        self._rx_signed = False           # the packet being dispatched passed the check
        if spec.signing_key is not None:
            self._set_signing(bytes(spec.signing_key), spec.signing_timestamp)
        self._frozen: dict[str, codec.Message] | None = None

    # ------------------------------------------------------------------ public

    @property
    def t_s(self) -> float:
        return self.state.t_s

    @property
    def links(self) -> tuple[str, ...]:
        return tuple(self._links)

    def param(self, name: str) -> float:
        """Current value of parameter ``name`` (KeyError names it)."""
        try:
            return self._param_values[self._param_index[name]]
        except KeyError:
            raise KeyError(f"vehicle {self.sysid}: no parameter {name!r}") from None

    @property
    def param_count(self) -> int:
        return len(self._params_def)

    def stream_interval_s(self, link: str, msg_name: str) -> float | None:
        s = self._link(link).streams.get(msg_name)
        return None if s is None else s.interval_s

    def receive(self, link: str, data: bytes) -> None:
        """Handle one datagram that arrived on ``link`` at the current ``t_s``."""
        lk = self._link(link)
        self.stats["rx_datagrams"] += 1
        if len(data) > MAX_DATAGRAM_BYTES:
            self._reject("oversize_datagram", f"datagram of {len(data)} bytes dropped")
            return
        before = (lk.parser.stats.bad_crc, lk.parser.stats.garbage_bytes,
                  lk.parser.stats.unknown_msgid, lk.parser.stats.truncated_bytes,
                  lk.parser.stats.other_errors)
        if self._verifier is None:
            msgs = [(m, False) for m in lk.parser.feed_datagram(data)]
        else:
            msgs = self._verify_datagram(lk, data)
        st = lk.parser.stats
        for key, old, new in zip(
            ("rx_bad_crc", "rx_garbage_bytes", "rx_unknown_msgid", "rx_truncated_bytes", "rx_parse_errors"),
            before,
            (st.bad_crc, st.garbage_bytes, st.unknown_msgid, st.truncated_bytes, st.other_errors),
        ):
            if new != old:
                self.stats[key] += new - old
                self._reject(key, f"on link {link}: {'; '.join(lk.parser.last_errors)[:200]}",
                             count=False)
        for m, signed in msgs:
            self.stats["rx_messages"] += 1
            self._rx_signed = signed
            try:
                self._dispatch(m, link)
            except _Rejected as r:
                self._reject("rx_rejected", f"{m.get_type()}: {r.reason}")
            except Exception:  # a bug must not take the vehicle down; it is logged with context
                self.stats["rx_handler_errors"] += 1
                log.exception("vehicle %d: error handling %s on link %s", self.sysid, m.get_type(), link)
        self._flush_heartbeat()

    @property
    def signing_active(self) -> bool:
        """A signing key is set: output signed, input checked."""
        return self._sign_key is not None

    def _verify_datagram(self, lk: _Link, data: bytes) -> list[tuple[codec.Message, bool]]:
        """Split a datagram, check every packet's signature before decoding it.

        Accepted: signed with the key (new timestamp per stream), or unsigned when the
        profile lets it through (allowlisted message; ArduPilot's first link). The rest
        is counted as ``rx_signing_<reason>`` and never decoded."""
        packets, garbage, truncated = codec.split_packets(data)
        lk.parser.stats.garbage_bytes += garbage
        lk.parser.stats.truncated_bytes += truncated
        out: list[tuple[codec.Message, bool]] = []
        first_link = next(iter(self._links)) == lk.name
        for pkt in packets:
            verdict = self._verifier.check(pkt, self._sign_unix_s())
            signed = verdict is Verdict.OK
            if signed:
                self._sign_ts = max(self._sign_ts, int.from_bytes(pkt[-12:-6], "little"))
            elif verdict is Verdict.UNSIGNED and (
                    (first_link and self.profile.signing_first_link_unsigned)
                    or self._header_name(pkt) in self.profile.signing_unsigned_allowlist):
                self.stats["rx_signing_unsigned_accepted"] += 1
            else:
                self.stats[f"rx_signing_{verdict.value}"] += 1
                self._reject("rx_signing_rejected", f"{self._header_name(pkt) or '?'} on link {lk.name}: "
                                                    f"{verdict.value}")
                continue
            out.extend((m, signed) for m in lk.parser.feed_datagram(pkt))
        return out

    @staticmethod
    def _header_name(pkt: bytes) -> str | None:
        if pkt[0] == 0xFD and len(pkt) >= 10:
            return codec.message_name(int.from_bytes(pkt[7:10], "little"))
        if pkt[0] == 0xFE and len(pkt) >= 6:
            return codec.message_name(pkt[5])
        return None

    def _sign_unix_s(self) -> float:
        """The signing clock as a Unix time. The simulator has no wall clock (time is
        passed in as simulated seconds, which run faster than real time at a speedup),
        so the timestamp is kept as the MAVLink C library keeps it without GPS time:
        it starts at the stored / provisioned timestamp, rises to every accepted
        packet's timestamp, and each signed packet sent takes the next 10 us."""
        return SIGNING_EPOCH_UNIX_S + self._sign_ts / 100_000

    def _set_signing(self, key: bytes | None, timestamp: int) -> None:
        """Set (or, with None, remove) the key on every link, as both autopilots do."""
        self._sign_key = key
        self._sign_ts = timestamp
        self._verifier = Verifier(key, require_signed=True) if key is not None else None
        for i, lk in enumerate(self._links.values()):
            lk.encoder = codec.Encoder(self.sysid, self.compid, signing_key=key, link_id=i)

    def _encode(self, lk: _Link, msg: codec.Message) -> bytes:
        if self._sign_key is None:
            return lk.encoder.encode(msg)
        return lk.encoder.encode(msg, now_unix_s=self._sign_unix_s())

    def _on_setup_signing(self, msg: codec.Message, link: str) -> None:
        """SETUP_SIGNING as PX4 and ArduPilot take it (docs/signing.md): addressed to us
        or broadcast; refused while armed; with a key set only a signed one reaches this
        point (or an unsigned one on ArduPilot's first link); all-zero key and timestamp
        removes the key. The key is kept for the vehicle's life (no storage here)."""
        if not self._for_us(msg, "SETUP_SIGNING"):
            return
        if self.armed:
            self.stats["signing_setup_refused"] += 1
            self._statustext(mav.MAV_SEVERITY_WARNING, self.profile.signing_armed_text)
            return
        key = bytes(msg.secret_key)
        ts = int(msg.initial_timestamp)
        if len(key) != 32 or not 0 <= ts < 2 ** 48:
            self.stats["signing_setup_refused"] += 1
            self._reject("rx_rejected", f"SETUP_SIGNING with a {len(key)}-byte key / timestamp {ts}")
            return
        if key == bytes(32) and ts == 0:
            self._set_signing(None, 0)
            self.stats["signing_setup_disabled"] += 1
            log.warning("vehicle %d: signing key cleared via SETUP_SIGNING on link %s", self.sysid, link)
            return
        self._set_signing(key, ts)
        self.stats["signing_setup_accepted"] += 1
        log.warning("vehicle %d: signing key set via SETUP_SIGNING on link %s (%s)", self.sysid, link,
                    "signed" if self._rx_signed else "unsigned")

    def _flush_heartbeat(self) -> None:
        """An extra HEARTBEAT on every link once a mode or arming change is acknowledged."""
        if self._heartbeat_pending:
            self._heartbeat_pending = False
            self._send_all(self._msg_heartbeat())

    def step(self, dt_s: float) -> None:
        """Advance the vehicle by ``dt_s`` seconds of simulation time, then emit due telemetry."""
        prev = self.state
        self._update_before_step()
        self._flush_heartbeat()
        command = self._flight_command()
        self.state = dyn.step(prev, command, dt_s, self._rng, self.limits, self.noise)
        dyaw = math.remainder(self.state.yaw_rad - prev.yaw_rad, 2 * math.pi)
        self._yaw_rate = dyaw / dt_s
        if self.armed:
            self._battery_used_s += dt_s
        self._update_after_step()
        self._flush_heartbeat()
        self._emit_due()

    def take_outgoing(self, link: str) -> list[bytes]:
        """Datagrams queued for ``link`` since the last call (oldest first)."""
        lk = self._link(link)
        out, lk.out = lk.out, []
        return out

    # ---------------------------------------------------------------- internals

    def _link(self, name: str) -> _Link:
        try:
            return self._links[name]
        except KeyError:
            raise KeyError(f"vehicle {self.sysid}: no link {name!r} (links: {list(self._links)})") from None

    def _reject(self, key: str, detail: str, count: bool = True, level: int = logging.WARNING) -> None:
        """Count a rejection and log it, at most once per second of sim time per key."""
        if count:
            self.stats[key] += 1
        t = self.state.t_s
        if t >= self._log_next_s.get(key, -math.inf):
            extra = self._log_suppressed.pop(key, 0)
            more = f" (+{extra} more since last report)" if extra else ""
            log.log(level, "vehicle %d: %s: %s%s", self.sysid, key, detail, more)
            self._log_next_s[key] = t + 1.0
        else:
            self._log_suppressed[key] += 1

    def _send(self, link: str, msg: codec.Message) -> None:
        lk = self._link(link)
        lk.out.append(self._encode(lk, msg))

    def _send_all(self, msg: codec.Message) -> None:
        for lk in self._links.values():
            lk.out.append(self._encode(lk, msg))

    def _statustext(self, severity: int, text: str) -> None:
        self._send_all(codec.build("STATUSTEXT", severity=severity, text=text[:50].encode()))
        log.info("vehicle %d: %s", self.sysid, text)

    def _for_us(self, msg: codec.Message, what: str) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in (0, self.compid, mav.MAV_COMP_ID_ALL):
            # normal on a link shared by several vehicles: INFO, not WARNING
            self._reject("rx_for_other_system", f"{what} for {ts}/{tc} ignored", level=logging.INFO)
            return False
        return True

    def _dispatch(self, msg: codec.Message, link: str) -> None:
        name = msg.get_type()
        if msg.get_srcSystem() == self.sysid:
            self._reject("rx_own_sysid", f"{name} with our own sysid ignored (loop?)")
            return
        handler = self._msg_handlers.get(name)
        if handler is None:
            self.stats["rx_unhandled_messages"] += 1
            return
        handler(msg, link)

    # --- mode and flight logic -------------------------------------------------

    def _set_mode(self, mode: FlightMode, reason: str = "") -> None:
        if mode is self.mode:
            return
        old = self.mode
        self.mode = mode
        self._hold_target = None
        if mode is FlightMode.OFFBOARD and self.family is AutopilotFamily.ARDUPILOT:
            # entering GUIDED starts from "hold here": old targets do not carry over
            self._setpoint = None
        if mode is FlightMode.RTL:
            self._rtl_landing = False
        log.info("vehicle %d: mode %s -> %s%s", self.sysid, old.value, mode.value,
                 f" ({reason})" if reason else "")
        self._heartbeat_pending = True  # sent after the COMMAND_ACK, see _flush_heartbeat

    def _on_ground(self) -> bool:
        return self.state.on_ground

    def _alt_m(self) -> float:
        return -float(self.state.pos_ned_m[2])

    def _update_before_step(self) -> None:
        """Failsafes that depend on time: offboard loss."""
        t = self.state.t_s
        if self.mode is FlightMode.OFFBOARD and self._setpoint is not None:
            if self.profile.offboard_loss_leaves_mode:
                timeout = self.param("COM_OF_LOSS_T")
                if t - self._setpoint.t_s > timeout:
                    action = int(self.param("COM_OBL_RC_ACT"))
                    target = {4: FlightMode.LAND, 3: FlightMode.RTL}.get(action, FlightMode.HOLD)
                    if self._on_ground() and target is not FlightMode.HOLD:
                        target = FlightMode.HOLD
                    self.stats["failsafe_offboard_loss"] += 1
                    self._statustext(mav.MAV_SEVERITY_WARNING,
                                     f"Failsafe: offboard lost, {target.value.lower()}")
                    self._setpoint = None
                    self._set_mode(target, "offboard setpoints lost")
            elif self._setpoint.vel_ned_mps is not None and self._setpoint.pos_ned_m is None:
                timeout = self._guided_timeout_s()
                if t - self._setpoint.t_s > timeout:
                    self.stats["failsafe_guided_velocity_timeout"] += 1
                    self._statustext(mav.MAV_SEVERITY_WARNING, "Guided velocity timeout: stopping")
                    self._setpoint = None  # GUIDED without a target holds position

    def _guided_timeout_s(self) -> float:
        if "GUID_TIMEOUT" in self._param_index:
            return self.param("GUID_TIMEOUT")
        return 3.0

    def _takeoff_tolerance_m(self, target: float) -> float:
        # the takeoff ends (and HOLD anchors its altitude) this close to the target
        return 0.2

    def _update_after_step(self) -> None:
        t = self.state.t_s
        on_ground = self._on_ground()
        if not on_ground:
            self._took_off = True
            self._landed_since_s = None
        # takeoff complete
        if self.mode is FlightMode.TAKEOFF and self.armed and self._takeoff_alt_m is not None:
            if not on_ground and self._alt_m() >= self._takeoff_alt_m - self._takeoff_tolerance_m(
                self._takeoff_alt_m
            ):
                after = self.profile.mode_after_takeoff
                if self.vclass is VehicleClass.FIXED_WING:
                    after = FlightMode.HOLD
                self._setpoint = None
                self._set_mode(after, "takeoff complete")
        # RTL: multirotors land once over home
        if self.mode is FlightMode.RTL and not on_ground and self.vclass is VehicleClass.MULTIROTOR:
            p = self.state.pos_ned_m
            if math.hypot(p[0], p[1]) < 1.0 and math.hypot(self.state.vel_ned_mps[0], self.state.vel_ned_mps[1]) < 0.5:
                self._rtl_landing = True
        # auto-disarm
        if self.armed and on_ground:
            if self._landed_since_s is None:
                self._landed_since_s = t
            delay = self._disarm_delay_s()
            if delay is not None and t - self._landed_since_s >= delay:
                self.armed = False
                self._armed_since_s = None
                self.stats["auto_disarms"] += 1
                self._statustext(mav.MAV_SEVERITY_INFO, "Disarmed by auto-disarm")
                self._heartbeat_pending = True  # the mode stays what it was

    def _disarm_delay_s(self) -> float | None:
        landing = self.mode in (FlightMode.LAND, FlightMode.RTL) and self._took_off
        if self.family is AutopilotFamily.PX4:
            v = self.param("COM_DISARM_LAND" if self._took_off else "COM_DISARM_PRFLT")
            if self.mode is FlightMode.TAKEOFF and not self._took_off:
                return None  # takeoff in progress from the ground
            return None if v < 0 else v
        if landing:
            return 1.0  # ArduPilot LAND disarms right after touchdown
        if self.mode is FlightMode.TAKEOFF:
            return None
        v = self.param("DISARM_DELAY")
        return None if v <= 0 else v

    def _flight_command(self) -> dyn.Command:
        if not self.armed:
            return dyn.Command.idle()
        mode = self.mode
        on_ground = self._on_ground()
        if mode is FlightMode.TAKEOFF:
            if self._takeoff_alt_m is None:
                self._takeoff_alt_m = self._default_takeoff_alt_m()
            if on_ground or self._alt_m() < self._takeoff_alt_m:
                return dyn.Command.takeoff(self._takeoff_alt_m)
            return dyn.Command.hold()
        if mode is FlightMode.LAND:
            return dyn.Command.idle() if on_ground else dyn.Command.land()
        if mode is FlightMode.RTL:
            if on_ground:
                return dyn.Command.idle()
            if self._rtl_landing:
                return dyn.Command.land()
            alt = max(self._alt_m(), self._rtl_alt_m())
            return dyn.Command.goto(pos_ned_m=(0.0, 0.0, -alt))
        if mode is FlightMode.OFFBOARD:
            sp = self._setpoint
            if sp is None:
                return dyn.Command.idle() if on_ground else dyn.Command.hold()
            if on_ground and self.family is AutopilotFamily.ARDUPILOT:
                return dyn.Command.idle()  # ArduPilot ignores targets until it has taken off
            if on_ground and sp.pos_ned_m is not None and sp.pos_ned_m[2] >= -0.1 and sp.vel_ned_mps is None:
                return dyn.Command.idle()
            return dyn.Command.goto(pos_ned_m=sp.pos_ned_m, vel_ned_mps=sp.vel_ned_mps, yaw_rad=sp.yaw_rad)
        # HOLD, BRAKE and anything else
        if on_ground:
            return dyn.Command.idle()
        if mode is FlightMode.HOLD and self._hold_target is not None:
            return dyn.Command.goto(pos_ned_m=self._hold_target)
        return dyn.Command.hold()

    def _default_takeoff_alt_m(self) -> float:
        if self.family is AutopilotFamily.PX4:
            return self.param("MIS_TAKEOFF_ALT")
        if "TKOFF_ALT" in self._param_index:
            return self.param("TKOFF_ALT")
        return 10.0

    def _rtl_alt_m(self) -> float:
        if self.family is AutopilotFamily.PX4:
            return self.param("RTL_RETURN_ALT")
        if "RTL_ALT" in self._param_index:
            return self.param("RTL_ALT") / 100.0
        return self.param("RTL_ALTITUDE")

    # --- command protocol ----------------------------------------------------------

    def _on_command_long(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, f"COMMAND_LONG {msg.command}"):
            return
        cmd = _Cmd(
            command=int(msg.command),
            p=(msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7),
            is_int=False,
            frame=0,
            src_sys=msg.get_srcSystem(),
            src_comp=msg.get_srcComponent(),
            link=link,
        )
        self._run_command(cmd)

    def _on_command_int(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, f"COMMAND_INT {msg.command}"):
            return
        cmd = _Cmd(
            command=int(msg.command),
            p=(msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z),
            is_int=True,
            frame=int(msg.frame),
            src_sys=msg.get_srcSystem(),
            src_comp=msg.get_srcComponent(),
            link=link,
        )
        self._run_command(cmd)

    def _run_command(self, cmd: _Cmd) -> None:
        self.stats["commands"] += 1
        handler = self._handlers.get(cmd.command)
        follow_up: list[codec.Message] = []
        if handler is None:
            result = mav.MAV_RESULT_UNSUPPORTED
            self._reject("cmd_unsupported", f"command {cmd.command} not implemented")
        else:
            try:
                result, follow_up = self._unpack_result(handler(cmd))
            except _Rejected as r:
                result = mav.MAV_RESULT_DENIED
                self._reject("cmd_denied", f"command {cmd.command}: {r.reason}")
        if result == mav.MAV_RESULT_DENIED:
            self.stats["cmd_denied_total"] += 1
        ack = codec.build(
            "COMMAND_ACK",
            command=cmd.command,
            result=result,
            progress=0,
            result_param2=0,
            target_system=cmd.src_sys,
            target_component=cmd.src_comp,
        )
        self._send(cmd.link, ack)
        for m in follow_up:
            self._send(cmd.link, m)

    @staticmethod
    def _unpack_result(r: Any) -> tuple[int, list[codec.Message]]:
        if isinstance(r, tuple):
            return int(r[0]), list(r[1])
        return int(r), []

    def _cmd_arm_disarm(self, cmd: _Cmd) -> int:
        p1, p2 = cmd.p[0], cmd.p[1]
        if p1 == 1.0:
            if self.armed:
                return mav.MAV_RESULT_ACCEPTED
            if not self._on_ground():
                raise _Rejected("arming in the air")
            if self.mode is FlightMode.LAND and self.family is AutopilotFamily.ARDUPILOT:
                raise _Rejected("ArduPilot does not arm in LAND")
            self.armed = True
            self._armed_since_s = self.state.t_s
            self._landed_since_s = self.state.t_s
            self._took_off = False
            self._takeoff_alt_m = None if self.mode is not FlightMode.TAKEOFF else self._takeoff_alt_m
            self._statustext(mav.MAV_SEVERITY_INFO, "Armed")
            self._heartbeat_pending = True
            return mav.MAV_RESULT_ACCEPTED
        if p1 == 0.0:
            if not self.armed:
                return mav.MAV_RESULT_ACCEPTED
            if not self._on_ground():
                raise _Rejected(
                    "disarm in the air" + (" (forced kill is not simulated)" if p2 == _FORCE_MAGIC else "")
                )
            self.armed = False
            self._armed_since_s = None
            self._statustext(mav.MAV_SEVERITY_INFO, "Disarmed")
            self._heartbeat_pending = True
            return mav.MAV_RESULT_ACCEPTED
        raise _Rejected(f"param1={p1!r} is neither 0 (disarm) nor 1 (arm)")

    def _cmd_takeoff(self, cmd: _Cmd) -> int:
        if not self.armed:
            raise _Rejected("takeoff while disarmed")
        if self.mode is FlightMode.TAKEOFF:
            return mav.MAV_RESULT_ACCEPTED  # a retry, or already climbing
        if not self._on_ground():
            raise _Rejected("takeoff while already flying")
        p7 = cmd.p[6]
        relative_frame = cmd.is_int and cmd.frame in (
            mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        if self.family is AutopilotFamily.PX4:
            if math.isfinite(p7):
                # PX4: param7 / z is AMSL, unless a COMMAND_INT says its frame is relative
                alt = p7 if relative_frame else p7 - self.home.alt_m
            else:
                alt = self.param("MIS_TAKEOFF_ALT")
        else:
            if self.profile.takeoff_requires_offboard_mode and self.vclass is VehicleClass.MULTIROTOR:
                if self.mode is not FlightMode.OFFBOARD:
                    raise _Rejected("ArduCopter takes off only in GUIDED")
            alt = p7 if math.isfinite(p7) and p7 > 0 else self._default_takeoff_alt_m()
            if self.vclass is VehicleClass.MULTIROTOR and not (math.isfinite(p7) and p7 > 0):
                raise _Rejected(f"takeoff altitude param7={p7!r} must be > 0")
        if not (math.isfinite(alt) and 0.0 < alt <= dyn.MAX_TAKEOFF_ALT_M):
            raise _Rejected(f"takeoff altitude {alt!r} m out of range")
        self._takeoff_alt_m = float(alt)
        self._setpoint = None
        self._set_mode(FlightMode.TAKEOFF, f"takeoff to {alt:.1f} m")
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_land(self, cmd: _Cmd) -> int:
        if self.mode is FlightMode.LAND:
            return mav.MAV_RESULT_ACCEPTED
        if self.vclass is VehicleClass.FIXED_WING and self._on_ground():
            raise _Rejected("fixed-wing on the ground")
        self._set_mode(FlightMode.LAND, "land command")
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_rtl(self, cmd: _Cmd) -> int:
        if self.mode is FlightMode.RTL:
            return mav.MAV_RESULT_ACCEPTED
        if self._on_ground():
            raise _Rejected("return while on the ground")
        self._set_mode(FlightMode.RTL, "return command")
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_reposition(self, cmd: _Cmd) -> int:
        """Fly to a global position and hold there (PX4: HOLD; ArduPilot: a GUIDED target)."""
        if not self.armed or self._on_ground():
            raise _Rejected("reposition while not flying")
        alt, yaw = cmd.p[6], cmd.p[3]
        if cmd.is_int:
            lat, lon = cmd.p[4] / 1e7, cmd.p[5] / 1e7
        else:  # COMMAND_LONG: degrees in float32 params (about 0.5 m resolution), AMSL
            lat, lon = cmd.p[4], cmd.p[5]
        if not (math.isfinite(lat) and math.isfinite(lon)):
            raise _Rejected(f"DO_REPOSITION lat/lon {lat!r}/{lon!r} not finite")
        if not cmd.is_int or cmd.frame in (mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL):
            alt_amsl = alt
        elif cmd.frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            alt_amsl = alt + self.home.alt_m
        else:
            raise _Rejected(f"DO_REPOSITION frame {cmd.frame} not supported")
        if not math.isfinite(alt_amsl):  # NaN altitude: keep the current one
            alt_amsl = self.home.alt_m + self._alt_m()
        try:
            ned = geodetic_to_ned_m(lat, lon, alt_amsl, self.home)
        except ValueError as exc:
            raise _Rejected(f"DO_REPOSITION position: {exc}") from None
        pos = (float(ned[0]), float(ned[1]), float(ned[2]))
        if max(abs(c) for c in pos) > MAX_SETPOINT_POS_M or pos[2] > MAX_BELOW_GROUND_M:
            raise _Rejected(f"DO_REPOSITION target {pos!r} out of range")
        yaw_rad = yaw if math.isfinite(yaw) else None
        if self.family is AutopilotFamily.PX4:
            self._set_mode(FlightMode.HOLD, "reposition")
            self._hold_target = pos
        else:
            self._set_mode(FlightMode.OFFBOARD, "reposition")
            self._setpoint = _Setpoint(pos, None, yaw_rad, self.state.t_s)
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, cmd: _Cmd) -> int:
        try:
            mode = decode_set_mode_params(self.family, self.vclass, cmd.p[0], cmd.p[1], cmd.p[2])
        except ModeError as exc:
            raise _Rejected(str(exc)) from None
        return self._request_mode(mode)

    def _request_mode(self, mode: FlightMode) -> int:
        if mode is self.mode or (
            mode is self.profile.announced_mode(self.vclass, self.mode)
            and mode is FlightMode.OFFBOARD
            and self.mode is FlightMode.TAKEOFF
        ):
            return mav.MAV_RESULT_ACCEPTED  # retry, or ArduCopter GUIDED while taking off
        if mode not in self.profile.implemented(self.vclass):
            self._reject("mode_unsupported", f"mode {mode.value} is not simulated")
            return mav.MAV_RESULT_UNSUPPORTED
        on_ground = self._on_ground()
        if mode is FlightMode.OFFBOARD and self.profile.offboard_needs_stream:
            sp = self._setpoint
            if sp is None or self.state.t_s - sp.t_s > self.param("COM_OF_LOSS_T"):
                raise _Rejected("OFFBOARD needs a recent setpoint stream")
        if mode is FlightMode.RTL and on_ground:
            raise _Rejected("RTL on the ground")
        if mode is FlightMode.TAKEOFF:
            if not on_ground:
                raise _Rejected("TAKEOFF mode while flying")
            self._takeoff_alt_m = self._default_takeoff_alt_m()
        if mode is FlightMode.LAND and self.vclass is VehicleClass.FIXED_WING and on_ground:
            raise _Rejected("fixed-wing on the ground")
        self._set_mode(mode, "mode command")
        return mav.MAV_RESULT_ACCEPTED

    def _on_set_mode(self, msg: codec.Message, link: str) -> None:
        """Legacy SET_MODE message (MAVProxy uses it for ArduPilot)."""
        if msg.target_system not in (0, self.sysid):
            self._reject("rx_for_other_system", f"SET_MODE for {msg.target_system} ignored")
            return
        try:
            if self.family is AutopilotFamily.PX4:
                main, sub = px4_split_custom_mode(int(msg.custom_mode))
                mode = decode_set_mode_params(self.family, self.vclass, msg.base_mode | 1, main, sub)
            else:
                mode = decode_set_mode_params(self.family, self.vclass, msg.base_mode | 1,
                                              float(msg.custom_mode), 0.0)
            result = self._request_mode(mode)
        except (ModeError, _Rejected) as exc:
            result = mav.MAV_RESULT_DENIED
            self._reject("cmd_denied", f"SET_MODE: {exc}")
        self._send(link, codec.build(
            "COMMAND_ACK", command=11, result=result, target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent()))

    def _cmd_request_message(self, cmd: _Cmd):
        msg_id = cmd.p[0]
        if not (math.isfinite(msg_id) and msg_id == int(msg_id)):
            raise _Rejected(f"param1={msg_id!r} is not a message id")
        name = codec.message_name(int(msg_id))
        if name is None or name not in self._producers:
            self._reject("request_unsupported", f"REQUEST_MESSAGE {int(msg_id)} ({name}) not produced")
            return mav.MAV_RESULT_UNSUPPORTED
        return mav.MAV_RESULT_ACCEPTED, [self._producers[name]()]

    def _cmd_request_capabilities(self, cmd: _Cmd):
        return mav.MAV_RESULT_ACCEPTED, [self._msg_autopilot_version()]

    def _cmd_set_message_interval(self, cmd: _Cmd) -> int:
        msg_id, interval_us = cmd.p[0], cmd.p[1]
        if not (math.isfinite(msg_id) and msg_id == int(msg_id)) or not math.isfinite(interval_us):
            raise _Rejected(f"bad SET_MESSAGE_INTERVAL params {msg_id!r}, {interval_us!r}")
        name = codec.message_name(int(msg_id))
        if name is None or name not in self._producers or name == "AUTOPILOT_VERSION":
            self._reject("interval_unsupported", f"SET_MESSAGE_INTERVAL for {int(msg_id)} ({name})")
            return mav.MAV_RESULT_UNSUPPORTED
        lk = self._link(cmd.link)
        if interval_us == -1:
            lk.streams.pop(name, None)
        elif interval_us == 0:
            hz = self._default_rates.get(name, 0.0)
            if hz > 0:
                lk.streams[name] = _Stream(1.0 / hz, self.state.t_s)
            else:
                lk.streams.pop(name, None)
        elif interval_us > 0:
            interval = max(interval_us * 1e-6, 1.0 / dyn.PHYSICS_RATE_HZ)
            s = lk.streams.get(name)
            if s is None:
                lk.streams[name] = _Stream(interval, self.state.t_s)
            else:
                s.interval_s = interval
                s.next_s = min(s.next_s, self.state.t_s + interval)
        else:
            raise _Rejected(f"interval {interval_us!r} us")
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_get_message_interval(self, cmd: _Cmd):
        msg_id = cmd.p[0]
        if not (math.isfinite(msg_id) and msg_id == int(msg_id)):
            raise _Rejected(f"param1={msg_id!r}")
        name = codec.message_name(int(msg_id))
        if name is None or name not in self._producers:
            interval_us = 0
        else:
            s = self._link(cmd.link).streams.get(name)
            interval_us = -1 if s is None else int(round(s.interval_s * 1e6))
        return mav.MAV_RESULT_ACCEPTED, [
            codec.build("MESSAGE_INTERVAL", message_id=int(msg_id), interval_us=interval_us)
        ]

    # --- offboard setpoints --------------------------------------------------------

    def _check_vec(self, v: tuple[float, float, float], what: str, limit: float) -> None:
        for c in v:
            if not math.isfinite(c):
                raise _Rejected(f"{what} has a non-finite component {v!r}")
        if max(abs(c) for c in v) > limit:
            raise _Rejected(f"{what} {v!r} beyond {limit:g}")

    def _parse_mask(self, type_mask: int) -> tuple[bool, bool, bool]:
        pos_bits, vel_bits = type_mask & _TYPE_MASK_POS, type_mask & _TYPE_MASK_VEL
        acc_bits = type_mask & _TYPE_MASK_ACC
        if pos_bits not in (0, _TYPE_MASK_POS):
            raise _Rejected(f"type_mask 0x{type_mask:x}: partial position masks are not supported")
        if vel_bits not in (0, _TYPE_MASK_VEL):
            raise _Rejected(f"type_mask 0x{type_mask:x}: partial velocity masks are not supported")
        use_pos, use_vel = pos_bits == 0, vel_bits == 0
        if acc_bits != _TYPE_MASK_ACC and not (use_pos or use_vel):
            raise _Rejected(f"type_mask 0x{type_mask:x}: acceleration/force setpoints are not supported")
        if not (use_pos or use_vel):
            raise _Rejected(f"type_mask 0x{type_mask:x} ignores both position and velocity")
        use_yaw = not type_mask & _TYPE_MASK_YAW
        return use_pos, use_vel, use_yaw

    def _accept_setpoint(self, pos, vel, yaw, what: str) -> None:
        vmax = MAX_SETPOINT_SPEED_FACTOR * self.limits.max_speed_mps
        if pos is not None:
            self._check_vec(pos, f"{what} position", MAX_SETPOINT_POS_M)
            if pos[2] > MAX_BELOW_GROUND_M:
                raise _Rejected(f"{what} position {pos!r} is {pos[2]:.1f} m below the ground")
        if vel is not None:
            self._check_vec(vel, f"{what} velocity", vmax)
            if math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2) > vmax:
                raise _Rejected(f"{what} velocity {vel!r} faster than {vmax:g} m/s")
        if yaw is not None and not math.isfinite(yaw):
            raise _Rejected(f"{what} yaw {yaw!r} not finite")
        if self.family is AutopilotFamily.ARDUPILOT and self.mode is not FlightMode.OFFBOARD:
            self.stats["setpoints_ignored_not_guided"] += 1
            return  # ArduPilot only takes targets in GUIDED
        self._setpoint = _Setpoint(pos, vel, yaw, self.state.t_s)
        self.stats["setpoints_accepted"] += 1

    def _on_sp_local(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "SET_POSITION_TARGET_LOCAL_NED"):
            return
        try:
            use_pos, use_vel, use_yaw = self._parse_mask(int(msg.type_mask))
            frame = int(msg.coordinate_frame)
            pos = (float(msg.x), float(msg.y), float(msg.z)) if use_pos else None
            vel = (float(msg.vx), float(msg.vy), float(msg.vz)) if use_vel else None
            yaw = float(msg.yaw) if use_yaw else None
            cur = self.state.pos_ned_m
            if frame == mav.MAV_FRAME_LOCAL_NED:
                pass
            elif frame == mav.MAV_FRAME_LOCAL_OFFSET_NED:
                if pos is not None:
                    pos = (cur[0] + pos[0], cur[1] + pos[1], cur[2] + pos[2])
            elif frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED):
                c, s = math.cos(self.state.yaw_rad), math.sin(self.state.yaw_rad)
                if vel is not None:
                    vel = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2])
                if pos is not None:
                    if frame == mav.MAV_FRAME_BODY_NED:
                        raise _Rejected("BODY_NED position setpoints are not supported")
                    pos = (cur[0] + c * pos[0] - s * pos[1], cur[1] + s * pos[0] + c * pos[1], cur[2] + pos[2])
                if yaw is not None and math.isfinite(yaw):
                    yaw = self.state.yaw_rad + yaw
            else:
                raise _Rejected(f"coordinate_frame {frame} not supported")
            self._accept_setpoint(pos, vel, yaw, "SET_POSITION_TARGET_LOCAL_NED")
        except _Rejected as r:
            self._reject("setpoint_rejected", r.reason)

    def _on_sp_global(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "SET_POSITION_TARGET_GLOBAL_INT"):
            return
        try:
            use_pos, use_vel, use_yaw = self._parse_mask(int(msg.type_mask))
            frame = int(msg.coordinate_frame)
            pos = None
            if use_pos:
                lat, lon, alt = msg.lat_int / 1e7, msg.lon_int / 1e7, float(msg.alt)
                if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
                    raise _Rejected(f"position lat={lat} lon={lon} alt={alt} out of range")
                if frame in (mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL):
                    alt_amsl = alt
                elif frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                               mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT):
                    alt_amsl = alt + self.home.alt_m  # flat ground at home altitude
                else:
                    raise _Rejected(f"coordinate_frame {frame} not supported")
                try:
                    ned = geodetic_to_ned_m(lat, lon, alt_amsl, self.home)
                except ValueError as exc:
                    raise _Rejected(str(exc)) from None
                pos = (float(ned[0]), float(ned[1]), float(ned[2]))
            vel = (float(msg.vx), float(msg.vy), float(msg.vz)) if use_vel else None
            yaw = float(msg.yaw) if use_yaw else None
            self._accept_setpoint(pos, vel, yaw, "SET_POSITION_TARGET_GLOBAL_INT")
        except _Rejected as r:
            self._reject("setpoint_rejected", r.reason)

    # --- parameters ----------------------------------------------------------------

    def _wire_value(self, i: int) -> float:
        d = self._params_def[i]
        v = self._param_values[i]
        if d.ptype.is_integer and self.profile.param_encoding is ParamEncoding.BYTEWISE:
            fmt = {ParamType.UINT8: "<B", ParamType.INT8: "<b", ParamType.UINT16: "<H",
                   ParamType.INT16: "<h", ParamType.UINT32: "<I", ParamType.INT32: "<i"}[d.ptype]
            raw = struct.pack(fmt, int(v)).ljust(4, b"\0")
            return struct.unpack("<f", raw)[0]
        return float(v)

    def _from_wire(self, d: ParamDef, value: float) -> float:
        if d.ptype.is_integer and self.profile.param_encoding is ParamEncoding.BYTEWISE:
            raw = struct.pack("<f", value)
            fmt = {ParamType.UINT8: "<B", ParamType.INT8: "<b", ParamType.UINT16: "<H",
                   ParamType.INT16: "<h", ParamType.UINT32: "<I", ParamType.INT32: "<i"}[d.ptype]
            size = struct.calcsize(fmt)
            return float(struct.unpack(fmt, raw[:size])[0])
        return float(value)

    def _param_value_msg(self, i: int) -> codec.Message:
        d = self._params_def[i]
        return codec.build(
            "PARAM_VALUE",
            param_id=d.name.encode(),
            param_value=self._wire_value(i),
            param_type=int(d.ptype),
            param_count=len(self._params_def),
            param_index=i,
        )

    def _on_param_request_list(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "PARAM_REQUEST_LIST"):
            return
        for i in range(len(self._params_def)):
            self._send(link, self._param_value_msg(i))

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).split("\x00", 1)[0]

    def _on_param_request_read(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "PARAM_REQUEST_READ"):
            return
        idx = int(msg.param_index)
        if idx >= 0:
            if idx >= len(self._params_def):
                self._reject("param_unknown", f"PARAM_REQUEST_READ index {idx} out of range")
                return
        else:
            name = self._param_name(msg.param_id)
            if name not in self._param_index:
                self._reject("param_unknown", f"PARAM_REQUEST_READ of unknown {name!r}")
                return
            idx = self._param_index[name]
        self._send(link, self._param_value_msg(idx))

    def _on_param_set(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "PARAM_SET"):
            return
        name = self._param_name(msg.param_id)
        i = self._param_index.get(name)
        if i is None:
            self._reject("param_unknown", f"PARAM_SET of unknown {name!r}")
            return
        d = self._params_def[i]
        value = self._from_wire(d, float(msg.param_value))
        ok = math.isfinite(value) and d.min_value <= value <= d.max_value
        if ok and d.ptype.is_integer and value != int(value):
            ok = False
        if ok:
            self._param_values[i] = float(value)
            self.stats["param_sets"] += 1
        else:
            self._reject("param_rejected", f"PARAM_SET {name}={value!r} outside "
                         f"[{d.min_value:g}, {d.max_value:g}] or not a valid {d.ptype.name}")
        self._send_all(self._param_value_msg(i))  # the (possibly unchanged) current value

    # --- mission protocol (empty mission) ---------------------------------------------

    def _mission_type(self, msg: codec.Message) -> int:
        return int(getattr(msg, "mission_type", 0))

    def _on_mission_request_list(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "MISSION_REQUEST_LIST"):
            return
        self._send(link, codec.build(
            "MISSION_COUNT", target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent(),
            count=0, mission_type=self._mission_type(msg)))

    def _mission_ack(self, msg: codec.Message, link: str, result: int) -> None:
        self._send(link, codec.build(
            "MISSION_ACK", target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent(),
            type=result, mission_type=self._mission_type(msg)))

    def _on_mission_count(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "MISSION_COUNT"):
            return
        if int(msg.count) == 0:
            self._mission_ack(msg, link, mav.MAV_MISSION_ACCEPTED)
        else:
            self._reject("mission_upload_denied", f"mission upload of {msg.count} items (not simulated)")
            self._mission_ack(msg, link, mav.MAV_MISSION_DENIED)

    def _on_mission_clear_all(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "MISSION_CLEAR_ALL"):
            return
        self._mission_ack(msg, link, mav.MAV_MISSION_ACCEPTED)

    def _on_mission_request_item(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, msg.get_type()):
            return
        self._reject("mission_bad_seq", f"{msg.get_type()} seq {msg.seq} of an empty mission")
        self._mission_ack(msg, link, mav.MAV_MISSION_INVALID_SEQUENCE)

    # --- MAVLink FTP: NAK so ground stations fall back to the parameter protocol -----

    def _on_ftp(self, msg: codec.Message, link: str) -> None:
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, self.compid):
            self._reject("rx_for_other_system", "FILE_TRANSFER_PROTOCOL for another system")
            return
        payload = bytes(msg.payload)
        if len(payload) < 12:
            self._reject("ftp_malformed", f"FTP payload of {len(payload)} bytes")
            return
        seq, session, opcode = struct.unpack_from("<HBB", payload, 0)
        if opcode in (1, 8):  # TerminateSession, ResetSessions: nothing to do, ACK
            reply_op, size, data = _FTP_ACK, 0, b""
        else:
            err = {
                3: _FTP_ERR_FILE_NOT_FOUND,   # ListDirectory
                4: _FTP_ERR_FILE_NOT_FOUND,   # OpenFileRO
                6: _FTP_ERR_FILE_NOT_FOUND,   # CreateFile
                7: _FTP_ERR_FILE_NOT_FOUND,   # RemoveFile
                11: _FTP_ERR_FILE_NOT_FOUND,  # OpenFileWO
                12: _FTP_ERR_FILE_NOT_FOUND,  # TruncateFile
                13: _FTP_ERR_FILE_NOT_FOUND,  # Rename
                14: _FTP_ERR_FILE_NOT_FOUND,  # CalcFileCRC32
                5: _FTP_ERR_INVALID_SESSION,  # ReadFile
                15: _FTP_ERR_INVALID_SESSION,  # BurstReadFile
                9: _FTP_ERR_FAIL,             # CreateDirectory
                10: _FTP_ERR_FILE_NOT_FOUND,  # RemoveDirectory
            }.get(opcode, _FTP_ERR_UNKNOWN_COMMAND)
            reply_op, size, data = _FTP_NAK, 1, bytes([err])
            self.stats["ftp_naks"] += 1
        header = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, reply_op, size, opcode, 0, 0, 0)
        body = (header + data).ljust(251, b"\0")
        self._send(link, codec.build(
            "FILE_TRANSFER_PROTOCOL", target_network=0, target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent(), payload=list(body)))

    # --- small protocol bits -------------------------------------------------------------

    def _on_ping(self, msg: codec.Message, link: str) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            self._send(link, codec.build(
                "PING", time_usec=int(self.state.t_s * 1e6), seq=msg.seq,
                target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent()))

    def _on_timesync(self, msg: codec.Message, link: str) -> None:
        if msg.tc1 == 0:
            self._send(link, codec.build("TIMESYNC", tc1=int(self.state.t_s * 1e9), ts1=msg.ts1))

    def _on_heartbeat(self, msg: codec.Message, link: str) -> None:
        if msg.type == mav.MAV_TYPE_GCS:
            self.gcs_heartbeats += 1

    def _on_ignored(self, msg: codec.Message, link: str) -> None:
        self.stats["rx_ignored_messages"] += 1

    # --- telemetry -------------------------------------------------------------------------

    def freeze_telemetry(self) -> None:
        """Fault injection: from now on the navigation telemetry (:data:`FROZEN_TELEMETRY`)
        repeats, on every link and at its usual rate, the values of its first emission
        after this call -- ``time_boot_ms`` included, as from a hung estimator whose last
        output is re-sent -- while the vehicle keeps flying and HEARTBEAT, status and
        command handling go on. Counted in ``stats["telemetry_frozen"]``. Safe to call
        from another thread while the fleet runs (one attribute assignment)."""
        if self._frozen is None:
            self._frozen = {}

    def _emit_due(self) -> None:
        t = self.state.t_s + 1e-9
        frozen = self._frozen
        cache = self._tick_cache
        cache.clear()
        self._meas = None
        for lk in self._links.values():
            for name, s in lk.streams.items():
                if s.next_s <= t:
                    msg = cache.get(name)
                    if msg is None and frozen is not None and name in FROZEN_TELEMETRY:
                        msg = frozen.get(name)
                        if msg is None:
                            msg = frozen[name] = self._producers[name]()
                        cache[name] = msg
                    if msg is None:
                        msg = cache[name] = self._producers[name]()
                    if frozen is not None and name in FROZEN_TELEMETRY:
                        self.stats["telemetry_frozen"] += 1
                    lk.out.append(self._encode(lk, msg))
                    s.next_s += s.interval_s
                    if s.next_s <= t:
                        s.next_s = self.state.t_s + s.interval_s

    def _time_boot_ms(self) -> int:
        return int((self.state.t_s - self.boot_t_s) * 1000.0) & 0xFFFFFFFF

    def _measured(self) -> tuple[float, float, float]:
        if self._meas is None:
            p = dyn.measured_position_ned_m(self.state, self._rng_sensors, self.noise)
            self._meas = (float(p[0]), float(p[1]), float(p[2]))
        return self._meas

    def _geodetic_measured(self) -> tuple[float, float, float]:
        g = self._tick_cache.get("_geo")
        if g is None:
            n, e, d = self._measured()
            g = self._tick_cache["_geo"] = self._geo.to_geodetic(n, e, d)
        return g

    def _landed_state(self) -> int:
        if self.state.on_ground:
            return _LANDED_ON_GROUND
        if self.mode is FlightMode.TAKEOFF:
            return _LANDED_TAKEOFF
        if self.mode is FlightMode.LAND or (self.mode is FlightMode.RTL and self._rtl_landing):
            return _LANDED_LANDING
        return _LANDED_IN_AIR

    def _msg_heartbeat(self) -> codec.Message:
        announced = self.profile.announced_mode(self.vclass, self.mode)
        enc = encode_mode(self.family, self.vclass, announced, self.armed)
        mav_type = mav.MAV_TYPE_FIXED_WING if self.vclass is VehicleClass.FIXED_WING else mav.MAV_TYPE_QUADROTOR
        base = enc.base_mode
        if self.family is AutopilotFamily.ARDUPILOT:
            base |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
        return codec.build(
            "HEARTBEAT",
            type=mav_type,
            autopilot=self.profile.mav_autopilot,
            base_mode=base,
            custom_mode=enc.custom_mode,
            system_status=mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY,
            mavlink_version=3,
        )

    def _battery_fraction(self) -> float:
        return max(0.0, 1.0 - self._battery_used_s / _BATTERY_ENDURANCE_S)

    def _msg_sys_status(self) -> codec.Message:
        frac = self._battery_fraction()
        drops = 0
        rx = self.stats["rx_datagrams"]
        bad = self.stats["rx_bad_crc"] + self.stats["rx_parse_errors"]
        if rx:
            drops = min(10000, int(10000 * bad / rx))
        return codec.build(
            "SYS_STATUS",
            onboard_control_sensors_present=_SENSORS,
            onboard_control_sensors_enabled=_SENSORS,
            onboard_control_sensors_health=_SENSORS,
            load=150,
            voltage_battery=int(_BATTERY_CELLS * (3.5 + 0.7 * frac) * 1000),
            current_battery=1500 if self.armed else 50,
            battery_remaining=int(round(100 * frac)),
            drop_rate_comm=drops,
            errors_comm=min(0xFFFF, bad),
            errors_count1=0, errors_count2=0, errors_count3=0, errors_count4=0,
        )

    def _msg_battery_status(self) -> codec.Message:
        frac = self._battery_fraction()
        cell_mv = int((3.5 + 0.7 * frac) * 1000)
        voltages = [cell_mv] * _BATTERY_CELLS + [0xFFFF] * (10 - _BATTERY_CELLS)
        return codec.build(
            "BATTERY_STATUS",
            id=0, battery_function=mav.MAV_BATTERY_FUNCTION_ALL, type=mav.MAV_BATTERY_TYPE_LIPO,
            temperature=0x7FFF, voltages=voltages, current_battery=1500 if self.armed else 50,
            current_consumed=int(self._battery_used_s / _BATTERY_ENDURANCE_S * 5000),
            energy_consumed=-1, battery_remaining=int(round(100 * frac)),
            time_remaining=int((1 - (self._battery_used_s / _BATTERY_ENDURANCE_S)) * _BATTERY_ENDURANCE_S),
            charge_state=mav.MAV_BATTERY_CHARGE_STATE_OK, voltages_ext=[0, 0, 0, 0], mode=0, fault_bitmask=0,
        )

    def _msg_extended_sys_state(self) -> codec.Message:
        return codec.build("EXTENDED_SYS_STATE", vtol_state=mav.MAV_VTOL_STATE_UNDEFINED,
                           landed_state=self._landed_state())

    @staticmethod
    def _i16(x: float) -> int:
        return max(-32768, min(32767, int(round(x))))

    def _msg_gps_raw_int(self) -> codec.Message:
        lat, lon, alt = self._geodetic_measured()
        v = self.state.vel_ned_mps
        gs = math.hypot(v[0], v[1])
        cog = int(round(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100)) % 36000 if gs > 0.2 else 0xFFFF
        sigma = max(self.noise.gps_sigma_m, 0.01)
        return codec.build(
            "GPS_RAW_INT",
            time_usec=int(self.state.t_s * 1e6), fix_type=mav.GPS_FIX_TYPE_3D_FIX,
            lat=int(round(lat * 1e7)), lon=int(round(lon * 1e7)), alt=int(round(alt * 1000)),
            eph=100, epv=150, vel=min(0xFFFE, int(round(gs * 100))), cog=cog, satellites_visible=14,
            alt_ellipsoid=int(round(alt * 1000)), h_acc=int(sigma * 1000), v_acc=int(sigma * 1500),
            vel_acc=100, hdg_acc=0, yaw=0,
        )

    def _msg_global_position_int(self) -> codec.Message:
        lat, lon, alt = self._geodetic_measured()
        n, e, d = self._measured()
        v = self.state.vel_ned_mps
        hdg = int(round(math.degrees(self.state.yaw_rad) % 360.0 * 100)) % 36000
        return codec.build(
            "GLOBAL_POSITION_INT",
            time_boot_ms=self._time_boot_ms(),
            lat=int(round(lat * 1e7)), lon=int(round(lon * 1e7)), alt=int(round(alt * 1000)),
            relative_alt=int(round(-d * 1000)),
            vx=self._i16(v[0] * 100), vy=self._i16(v[1] * 100), vz=self._i16(v[2] * 100), hdg=hdg,
        )

    def _msg_local_position_ned(self) -> codec.Message:
        n, e, d = self._measured()
        v = self.state.vel_ned_mps
        return codec.build("LOCAL_POSITION_NED", time_boot_ms=self._time_boot_ms(),
                           x=n, y=e, z=d, vx=float(v[0]), vy=float(v[1]), vz=float(v[2]))

    def _msg_attitude(self) -> codec.Message:
        s = self.state
        return codec.build("ATTITUDE", time_boot_ms=self._time_boot_ms(), roll=s.roll_rad,
                           pitch=s.pitch_rad, yaw=s.yaw_rad, rollspeed=0.0, pitchspeed=0.0,
                           yawspeed=self._yaw_rate)

    def _msg_attitude_quaternion(self) -> codec.Message:
        s = self.state
        cr, sr = math.cos(s.roll_rad / 2), math.sin(s.roll_rad / 2)
        cp, sp = math.cos(s.pitch_rad / 2), math.sin(s.pitch_rad / 2)
        cy, sy = math.cos(s.yaw_rad / 2), math.sin(s.yaw_rad / 2)
        return codec.build(
            "ATTITUDE_QUATERNION", time_boot_ms=self._time_boot_ms(),
            q1=cr * cp * cy + sr * sp * sy, q2=sr * cp * cy - cr * sp * sy,
            q3=cr * sp * cy + sr * cp * sy, q4=cr * cp * sy - sr * sp * cy,
            rollspeed=0.0, pitchspeed=0.0, yawspeed=self._yaw_rate, repr_offset_q=[0.0] * 4)

    def _msg_altitude(self) -> codec.Message:
        lat, lon, alt = self._geodetic_measured()
        d = self._measured()[2]
        rel = -d
        return codec.build(
            "ALTITUDE", time_usec=int(self.state.t_s * 1e6), altitude_monotonic=alt,
            altitude_amsl=alt, altitude_local=rel, altitude_relative=rel,
            altitude_terrain=rel, bottom_clearance=rel)

    def _msg_vfr_hud(self) -> codec.Message:
        s = self.state
        v = s.vel_ned_mps
        gs = math.hypot(v[0], v[1])
        air = dyn.horizontal_airspeed_mps(s, self.noise)
        lat, lon, alt = self._geodetic_measured()
        return codec.build(
            "VFR_HUD", airspeed=air, groundspeed=gs,
            heading=int(round(math.degrees(s.yaw_rad) % 360.0)) % 360,
            throttle=(50 if self.armed and not s.on_ground else 0), alt=alt, climb=-float(v[2]))

    def _msg_home_position(self) -> codec.Message:
        la, lo, al = self.home.to_mavlink()
        return codec.build(
            "HOME_POSITION", latitude=la, longitude=lo, altitude=al, x=0.0, y=0.0, z=0.0,
            q=[1.0, 0.0, 0.0, 0.0], approach_x=0.0, approach_y=0.0, approach_z=0.0,
            time_usec=int(self.state.t_s * 1e6))

    def _msg_gps_global_origin(self) -> codec.Message:
        la, lo, al = self.home.to_mavlink()
        return codec.build("GPS_GLOBAL_ORIGIN", latitude=la, longitude=lo, altitude=al,
                           time_usec=int(self.state.t_s * 1e6))

    def _msg_system_time(self) -> codec.Message:
        return codec.build("SYSTEM_TIME", time_unix_usec=0, time_boot_ms=self._time_boot_ms())

    def _msg_autopilot_version(self) -> codec.Message:
        caps = (
            mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
            | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | (mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
               if self.profile.param_encoding is ParamEncoding.BYTEWISE
               else mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        )
        uid2 = list(self.uid.to_bytes(8, "little")) + [0] * 10
        return codec.build(
            "AUTOPILOT_VERSION", capabilities=caps, flight_sw_version=self.profile.flight_sw_version,
            middleware_sw_version=0, os_sw_version=0, board_version=0,
            flight_custom_version=list(b"fcfcasim"), middleware_custom_version=[0] * 8,
            os_custom_version=[0] * 8, vendor_id=self.profile.vendor_id,
            product_id=self.profile.product_id, uid=self.uid, uid2=uid2)

    # --- introspection for tests and the fleet ------------------------------------------------

    def mode_label(self) -> str:
        """The autopilot's own name of the announced mode (``AUTO.LOITER``, ``GUIDED``...)."""
        return mode_name(self.family, self.vclass, self.profile.announced_mode(self.vclass, self.mode))

    def announced(self) -> FlightMode | None:
        hb = self._msg_heartbeat()
        return decode_mode(self.family, self.vclass, hb.base_mode, hb.custom_mode)
