"""Commands: COMMAND_LONG and COMMAND_INT in one shape, one handler per MAV_CMD, every
command addressed to this vehicle answered with a COMMAND_ACK (``UNSUPPORTED`` for what
is not implemented); handlers are idempotent so client retries are harmless."""

from __future__ import annotations

import math
from typing import Any

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.frames import geodetic_to_ned_m
from fcfca_uav.mavlink.modes import (
    FlightMode,
    ModeError,
    decode_set_mode_params,
)
from sitl_harness import dynamics as dyn
from sitl_harness.base import AutopilotBase, _Cmd, _Rejected, _Setpoint, _Stream
from sitl_harness.profiles import TakeoffRefused
from sitl_harness.spec import MAX_BELOW_GROUND_M, MAX_SETPOINT_POS_M

_FORCE_MAGIC = 21196.0


class CommandMixin(AutopilotBase):
    """The MAV_CMD handlers."""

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
            if self.mode in self.profile.no_arming_in:
                raise _Rejected(f"{self.profile.name} does not arm in {self.mode.value}")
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
        try:
            alt = self.profile.takeoff_alt_m(self.airframe, self.mode, p7, relative_frame,
                                             self.home.alt_m, self._param_opt)
        except TakeoffRefused as exc:
            raise _Rejected(str(exc)) from None
        if not (math.isfinite(alt) and 0.0 < alt <= dyn.MAX_TAKEOFF_ALT_M):
            raise _Rejected(f"takeoff altitude {alt!r} m out of range")
        self._takeoff_alt_m = float(alt)
        self._setpoint = None
        self._set_mode(FlightMode.TAKEOFF, f"takeoff to {alt:.1f} m")
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_land(self, cmd: _Cmd) -> int:
        if self.mode is FlightMode.LAND:
            return mav.MAV_RESULT_ACCEPTED
        if not self.airframe.lands_from_ground and self._on_ground():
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
        self._set_mode(self.profile.reposition_mode, "reposition")
        if self.profile.reposition_mode is FlightMode.OFFBOARD:
            self._setpoint = _Setpoint(pos, None, yaw_rad, self.state.t_s)
        else:
            self._hold_target = pos
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, cmd: _Cmd) -> int:
        try:
            mode = decode_set_mode_params(self.family, self.vclass, cmd.p[0], cmd.p[1], cmd.p[2])
        except ModeError as exc:
            raise _Rejected(str(exc)) from None
        return self._request_mode(mode)

    def _on_set_mode(self, msg: codec.Message, link: str) -> None:
        """Legacy SET_MODE message (MAVProxy uses it for ArduPilot)."""
        if msg.target_system not in (0, self.sysid):
            self._reject("rx_for_other_system", f"SET_MODE for {msg.target_system} ignored")
            return
        try:
            p2, p3 = self.profile.set_mode_message_params(int(msg.custom_mode))
            mode = decode_set_mode_params(self.family, self.vclass, msg.base_mode | 1, p2, p3)
            result = self._request_mode(mode)
        except (ModeError, _Rejected) as exc:
            result = mav.MAV_RESULT_DENIED
            self._reject("cmd_denied", f"SET_MODE: {exc}")
        self._send(link, codec.build(
            "COMMAND_ACK", command=11, result=result, target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent()))

    def _produced(self, param1: float) -> tuple[int, str | None]:
        """The message id in a command's ``param1`` and the name of that message if
        this autopilot produces it (else None); a param1 that is no whole number is
        rejected."""
        if not (math.isfinite(param1) and param1 == int(param1) and 0 <= param1 <= 0xFFFFFF):
            # MAVLink 2 message ids are 24-bit (MESSAGE_INTERVAL carries 16 of them)
            raise _Rejected(f"param1={param1!r} is not a message id")
        name = codec.message_name(int(param1))
        return int(param1), (name if name in self._producers else None)

    def _cmd_request_message(self, cmd: _Cmd):
        msg_id, name = self._produced(cmd.p[0])
        if name is None:
            self._reject("request_unsupported", f"REQUEST_MESSAGE {msg_id} ({codec.message_name(msg_id)}) not produced")
            return mav.MAV_RESULT_UNSUPPORTED
        return mav.MAV_RESULT_ACCEPTED, [self._producers[name]()]

    def _cmd_request_capabilities(self, cmd: _Cmd):
        return mav.MAV_RESULT_ACCEPTED, [self._msg_autopilot_version()]

    def _cmd_set_message_interval(self, cmd: _Cmd) -> int:
        msg_id, name = self._produced(cmd.p[0])
        interval_us = cmd.p[1]
        if not math.isfinite(interval_us):
            raise _Rejected(f"bad SET_MESSAGE_INTERVAL interval {interval_us!r} us")
        if name is None or name == "AUTOPILOT_VERSION":
            self._reject("interval_unsupported", f"SET_MESSAGE_INTERVAL for {msg_id} ({codec.message_name(msg_id)})")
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
            lk.set_stream(name, interval_us * 1e-6, self.state.t_s)
        else:
            raise _Rejected(f"interval {interval_us!r} us")
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_get_message_interval(self, cmd: _Cmd):
        msg_id, name = self._produced(cmd.p[0])
        if name is None:
            interval_us = 0
        else:
            s = self._link(cmd.link).streams.get(name)
            # an interval set beyond MESSAGE_INTERVAL's int32 microseconds is said as its largest
            interval_us = -1 if s is None else min(int(round(s.interval_s * 1e6)), 2**31 - 1)
        if msg_id > 0xFFFF:                 # not produced (every produced id fits); uint16 on the wire
            self._reject("interval_unsupported", f"GET_MESSAGE_INTERVAL for {msg_id}: beyond MESSAGE_INTERVAL's uint16")
            return mav.MAV_RESULT_UNSUPPORTED
        return mav.MAV_RESULT_ACCEPTED, [
            codec.build("MESSAGE_INTERVAL", message_id=int(msg_id), interval_us=interval_us)
        ]

    # --- ArduPlane GUIDED slew commands (strict ArduPlane only) ------------------------

    def _guided_slew_ok(self, cmd: _Cmd) -> int | None:
        """ArduPlane takes these as COMMAND_INT only, and only in GUIDED."""
        if not cmd.is_int:
            self._reject("cmd_unsupported", f"command {cmd.command} as COMMAND_LONG (ArduPlane: COMMAND_INT)")
            return mav.MAV_RESULT_UNSUPPORTED
        if self.mode is not FlightMode.OFFBOARD:
            return mav.MAV_RESULT_FAILED
        return None

    def _cmd_change_speed(self, cmd: _Cmd) -> int:
        """PX4's MAV_CMD_DO_CHANGE_SPEED (param1 speed type, param2 m/s, -1: no change):
        accepted and kept (``commanded_speed_mps``). In OFFBOARD the simulator flies the
        path setpoint's own speed (the companion's PX4 fixed-wing strategy sends the same
        speed in both), so the command changes nothing there; PX4 applies it to its
        mission and hold modes, which the simulator flies at cruise speed."""
        speed = cmd.p[1]
        if int(cmd.p[0]) not in (0, 1, 2, 3) or not math.isfinite(speed) or not (speed == -1.0 or speed > 0):
            raise _Rejected(f"DO_CHANGE_SPEED type {cmd.p[0]!r} speed {speed!r}")
        if speed > 0:
            self.commanded_speed_mps = float(speed)
        self.stats["change_speed"] += 1
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_guided_change_speed(self, cmd: _Cmd) -> int:
        """MAV_CMD_GUIDED_CHANGE_SPEED: param1 the speed type (airspeed 0 only), param2
        the target airspeed within [ARSPD_FBW_MIN, ARSPD_FBW_MAX], m/s."""
        bad = self._guided_slew_ok(cmd)
        if bad is not None:
            return bad
        if int(cmd.p[0]) != 0:
            raise _Rejected(f"GUIDED_CHANGE_SPEED speed type {cmd.p[0]!r} (only airspeed 0)")
        speed, lo, hi = cmd.p[1], self.param("ARSPD_FBW_MIN"), self.param("ARSPD_FBW_MAX")
        if not (math.isfinite(speed) and lo <= speed <= hi):
            raise _Rejected(f"GUIDED_CHANGE_SPEED {speed!r} m/s outside [{lo:g}, {hi:g}]")
        self._guided.speed_mps = float(speed)
        self.stats["guided_change_speed"] += 1
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_guided_change_altitude(self, cmd: _Cmd) -> int:
        """MAV_CMD_GUIDED_CHANGE_ALTITUDE: z the target altitude in the command's frame
        (GLOBAL: AMSL; GLOBAL_RELATIVE_ALT or TERRAIN_ALT: above home, flat ground);
        z = 0 or -1 refused."""
        bad = self._guided_slew_ok(cmd)
        if bad is not None:
            return bad
        z = cmd.p[6]
        if z in (0.0, -1.0) or not math.isfinite(z):
            raise _Rejected(f"GUIDED_CHANGE_ALTITUDE z={z!r}")
        alt = self._plane_alt_above_home(z, cmd.frame, "GUIDED_CHANGE_ALTITUDE")
        self._guided.alt_m = alt
        self._plane_guided_target()
        self.stats["guided_change_altitude"] += 1
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_guided_change_heading(self, cmd: _Cmd) -> int:
        """MAV_CMD_GUIDED_CHANGE_HEADING: param1 the heading type (0 course over ground,
        1 heading, both flown here as the course; 2 back to the target), param2 the
        heading in [0, 360) degrees."""
        bad = self._guided_slew_ok(cmd)
        if bad is not None:
            return bad
        kind, hdg = int(cmd.p[0]), cmd.p[1]
        if not (math.isfinite(hdg) and 0.0 <= hdg < 360.0):
            raise _Rejected(f"GUIDED_CHANGE_HEADING heading {hdg!r} deg outside [0, 360)")
        if kind == 2:
            self._guided.heading_rad = None
        elif kind in (0, 1):
            self._guided.heading_rad = math.radians(hdg)
        else:
            raise _Rejected(f"GUIDED_CHANGE_HEADING heading type {cmd.p[0]!r}")
        self.stats["guided_change_heading"] += 1
        return mav.MAV_RESULT_ACCEPTED
