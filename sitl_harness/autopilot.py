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

The parts live in their own modules, one seam each, joined here as mixins of
:class:`Autopilot` (which owns the state they share):

=========================  ==========================================================
module                     holds
=========================  ==========================================================
``sitl_harness.spec``      :class:`VehicleSpec`, the limits on what is received
``sitl_harness.profiles``  what differs between PX4 and ArduPilot, multirotor and
                           fixed-wing: identity, parameters, and the behaviour rules
``sitl_harness.flightmodes``  mode changes, failsafes, the flight command per mode
``sitl_harness.commands``  COMMAND_LONG / COMMAND_INT handlers
``sitl_harness.setpoints``  SET_POSITION_TARGET_*
``sitl_harness.services``  parameters, mission, FTP, PING, TIMESYNC
``sitl_harness.telemetry``  message producers and streams
``sitl_harness.signing``   MAVLink 2 signing
``sitl_harness.base``      links, shared records, send / count / log plumbing
=========================  ==========================================================

The flight itself is :func:`sitl_harness.dynamics.step`, fed with one
:class:`~sitl_harness.dynamics.Command` derived from (armed, mode, setpoint).
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any, Callable

import numpy as np

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.frames import FastGeodetic
from fcfca_uav.mavlink.modes import AutopilotFamily, FlightMode, decode_mode, mode_name
from fcfca_uav.mavlink.signing import Verifier
from sitl_harness import dynamics as dyn
from sitl_harness.base import GuidedOverrides, _Cmd, _Link, _Rejected, _Setpoint, _Stream, log
from sitl_harness.commands import CommandMixin
from sitl_harness.flightmodes import FlightModeMixin
from sitl_harness.profiles import AIRFRAMES, ParamDef, param_table
from sitl_harness.services import ServicesMixin
from sitl_harness.setpoints import SetpointMixin
from sitl_harness.signing import SigningMixin
from sitl_harness.spec import (  # noqa: F401  (re-exported: other code imports them from here)
    DEFAULT_TELEMETRY_HZ,
    FROZEN_TELEMETRY,
    MAX_BELOW_GROUND_M,
    MAX_DATAGRAM_BYTES,
    MAX_SETPOINT_POS_M,
    MAX_SETPOINT_SPEED_FACTOR,
    STREAMABLE,
    AutopilotError,
    VehicleSpec,
)
from sitl_harness.telemetry import TelemetryMixin

__all__ = [
    "VehicleSpec",
    "Autopilot",
    "AutopilotError",
    "DEFAULT_TELEMETRY_HZ",
    "STREAMABLE",
]


class Autopilot(FlightModeMixin, CommandMixin, SetpointMixin, ServicesMixin, TelemetryMixin,
                SigningMixin):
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
        self.airframe = AIRFRAMES[self.vclass]
        #: honour the real autopilot where it is stricter than the lenient default
        #: (docs/sitl.md, "Strict mode")
        self.strict = spec.strict
        self.setpoint_rules = self.profile.setpoint_rules(self.airframe, spec.strict)
        self.limits = spec.limits
        self.noise = spec.noise
        self.home = spec.home
        self.uid = uid if uid is not None else (0xFCFCA << 40) | (self.sysid & 0xFFFF)
        self._rng = rng_dynamics
        self._rng_sensors = rng_sensors
        self._geo = FastGeodetic(spec.home)
        self.stats: Counter[str] = Counter()
        #: PX4: the speed of the last MAV_CMD_DO_CHANGE_SPEED, m/s (None: none yet)
        self.commanded_speed_mps: float | None = None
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
                    m: _Stream(1.0 / hz, t_s) for m, hz in rates.items()
                    if hz > 0 and (m == "HEARTBEAT" or not self._streams_off_at_boot())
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
        if self.family is AutopilotFamily.PX4:
            self._handlers[mav.MAV_CMD_DO_CHANGE_SPEED] = self._cmd_change_speed
        if self.setpoint_rules.guided_change_commands:
            self._handlers.update({
                mav.MAV_CMD_GUIDED_CHANGE_SPEED: self._cmd_guided_change_speed,
                mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE: self._cmd_guided_change_altitude,
                mav.MAV_CMD_GUIDED_CHANGE_HEADING: self._cmd_guided_change_heading,
            })
        self._guided = GuidedOverrides()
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
            "REQUEST_DATA_STREAM": (self._on_request_data_stream if self._streams_off_at_boot()
                                    else self._on_ignored),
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
        #: simulated Unix time of simulated time t: ``unix0_s + t * unix_per_sim_s``
        #: (SYSTEM_TIME.time_unix_usec, what GPS time is on a real vehicle); unset (0)
        #: until the fleet anchors it, as an autopilot without a GPS fix sends 0
        self.unix0_s = 0.0
        self.unix_per_sim_s = 1.0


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

    def _streams_off_at_boot(self) -> bool:
        """Strict ArduPilot: only HEARTBEAT until a client asks (SRn_* rates are 0)."""
        return self.strict and self.profile.streams_off_until_requested

    def _param_opt(self, name: str) -> float | None:
        """Current value of ``name``, None when the table has no such parameter."""
        i = self._param_index.get(name)
        return None if i is None else self._param_values[i]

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

    def _dispatch(self, msg: codec.Message, link: str) -> None:
        name = msg.get_type()
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
            # ArduPilot's rule (and PX4's), in both modes: only our own sysid *and* compid
            # is a loop; a companion shares its vehicle's sysid with compid 191 (MAVLink
            # convention), and its packets are for us
            self._reject("rx_own_sysid", f"{name} with our own sysid and compid ignored (loop?)")
            return
        handler = self._msg_handlers.get(name)
        if handler is None:
            self.stats["rx_unhandled_messages"] += 1
            return
        handler(msg, link)

    def mode_label(self) -> str:
        """The autopilot's own name of the announced mode (``AUTO.LOITER``, ``GUIDED``...)."""
        return mode_name(self.family, self.vclass, self.profile.announced_mode(self.vclass, self.mode))

    def announced(self) -> FlightMode | None:
        hb = self._msg_heartbeat()
        return decode_mode(self.family, self.vclass, hb.base_mode, hb.custom_mode)
