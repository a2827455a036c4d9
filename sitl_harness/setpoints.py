"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, ``type_mask``
parsed, frames converted to local NED of home, range-checked, then accepted or
ignored as the profile's autopilot does."""

from __future__ import annotations

import logging
import math

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.frames import geodetic_to_ned_m
from fcfca_uav.mavlink.modes import FlightMode
from sitl_harness import dynamics as dyn
from sitl_harness.base import AutopilotBase, GuidedOverrides, _Rejected, _Setpoint
from sitl_harness.profiles import SetpointFlight
from sitl_harness.spec import MAX_BELOW_GROUND_M, MAX_SETPOINT_POS_M, MAX_SETPOINT_SPEED_FACTOR

_TYPE_MASK_POS = 0b0000_0000_0111
_TYPE_MASK_VEL = 0b0000_0011_1000
_TYPE_MASK_ACC = 0b0001_1100_0000
_TYPE_MASK_FORCE = 0b0010_0000_0000
_TYPE_MASK_YAW = 0b0100_0000_0000
_TYPE_MASK_YAW_RATE = 0b1000_0000_0000


class _Ignored(_Rejected):
    """A well-formed setpoint the real autopilot ignores on this airframe (strict)."""


#: PX4 fixed-wing path following: cross-track gain (1/s) and the largest share of the
#: path speed spent on closing the cross-track error
_PATH_GAIN_1_S = 0.3
_PATH_MAX_CORRECTION = 0.7


class SetpointMixin(AutopilotBase):
    """Setpoint parsing and acceptance."""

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
            if self.setpoint_rules.flight is not SetpointFlight.DIRECT:
                # PX4 fixed-wing offboard and ArduPlane GUIDED: not supported, ignored
                raise _Ignored("acceleration_only")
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
        rules = self.setpoint_rules
        if vel is not None and pos is None and not rules.accepts_velocity_only:
            raise _Ignored("velocity_only")
        if vel is not None and pos is not None and not rules.uses_velocity_with_position:
            self.stats["setpoints_velocity_dropped"] += 1   # ArduPlane: position only
            vel = None
        if self.profile.setpoints_only_in_offboard and self.mode is not FlightMode.OFFBOARD:
            self.stats["setpoints_ignored_not_guided"] += 1
            return  # ArduPilot only takes targets in GUIDED
        self._setpoint = _Setpoint(pos, vel, yaw, self.state.t_s)
        self.stats["setpoints_accepted"] += 1

    def _on_sp_local(self, msg: codec.Message, link: str) -> None:
        self._on_sp(msg, "SET_POSITION_TARGET_LOCAL_NED", local=True)

    def _on_sp_global(self, msg: codec.Message, link: str) -> None:
        self._on_sp(msg, "SET_POSITION_TARGET_GLOBAL_INT", local=False)

    def _on_sp(self, msg: codec.Message, name: str, local: bool) -> None:
        """Either SET_POSITION_TARGET_* for this vehicle: the ArduPlane altitude-only rule,
        or the target read in its frame and accepted; an ignored or rejected one is
        counted and logged."""
        if not self._for_us(msg, name):
            return
        if not self.setpoint_rules.horizontal_targets:
            self._plane_sp(msg, local=local)
            return
        try:
            pos, vel, yaw = self._local_target(msg) if local else self._global_target(msg)
            self._accept_setpoint(pos, vel, yaw, name)
        except _Ignored as ig:
            self.stats[f"setpoints_ignored_{ig.reason}"] += 1
            self._reject("setpoints_ignored", f"{ig.reason} setpoint ignored "
                         f"({self.setpoint_rules.source})", count=False, level=logging.INFO)
        except _Rejected as r:
            self._reject("setpoint_rejected", r.reason)

    def _local_target(self, msg: codec.Message):
        """(pos, vel, yaw) of a SET_POSITION_TARGET_LOCAL_NED, local NED of home."""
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
        return pos, vel, yaw

    def _global_target(self, msg: codec.Message):
        """(pos, vel, yaw) of a SET_POSITION_TARGET_GLOBAL_INT, local NED of home."""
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
        return pos, vel, yaw

    # --- ArduPlane GUIDED (strict): SET_POSITION_TARGET_* change the altitude only -----

    def _plane_sp(self, msg: codec.Message, local: bool) -> None:
        """ArduPlane's ``handle_set_position_target_local_ned`` / ``_global_int``: only
        in GUIDED; LOCAL_NED only in frame LOCAL_OFFSET_NED, and then the target's
        altitude moves by ``-z`` (type_mask not read); GLOBAL_INT only the altitude
        (unless masked), in its frame. Horizontal position, velocity and acceleration
        are ignored and counted; a horizontal target comes from MAV_CMD_DO_REPOSITION."""
        if self.mode is not FlightMode.OFFBOARD:
            self.stats["setpoints_ignored_not_guided"] += 1
            return
        mask = int(msg.type_mask)
        if not mask & _TYPE_MASK_VEL == _TYPE_MASK_VEL:
            self.stats["setpoints_ignored_velocity"] += 1
        if not mask & 0b011 == 0b011:
            self.stats["setpoints_ignored_horizontal_position"] += 1
        try:
            if local:
                if int(msg.coordinate_frame) != mav.MAV_FRAME_LOCAL_OFFSET_NED:
                    self.stats["setpoints_ignored_frame"] += 1
                    return
                dz = float(msg.z)
                if not math.isfinite(dz):
                    raise _Rejected(f"altitude offset {dz!r}")
                sp = self._plane_guided_target()
                alt = -sp.pos_ned_m[2] - dz
            else:
                if mask & 0b100:
                    return
                alt = self._plane_alt_above_home(float(msg.alt), int(msg.coordinate_frame),
                                                 "SET_POSITION_TARGET_GLOBAL_INT")
            if not 0.0 < alt <= dyn.MAX_TAKEOFF_ALT_M:
                raise _Rejected(f"target altitude {alt:.1f} m above home out of range")
        except _Rejected as r:
            self._reject("setpoint_rejected", r.reason)
            return
        sp = self._plane_guided_target()
        n, e, _ = sp.pos_ned_m
        self._setpoint = _Setpoint((n, e, -alt), None, None, self.state.t_s)
        self.stats["setpoints_altitude_changes"] += 1

    def _plane_alt_above_home(self, z: float, frame: int, what: str) -> float:
        if not math.isfinite(z):
            raise _Rejected(f"{what} altitude {z!r}")
        if frame in (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT):
            return float(z - self.home.alt_m)
        if frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            return float(z)  # flat ground at home altitude
        raise _Rejected(f"{what} frame {frame} is not an altitude frame")

    def _plane_guided_target(self) -> _Setpoint:
        """The GUIDED target; ArduPlane enters GUIDED with the current location as its
        target, which the simulator makes explicit here on first use."""
        if self._setpoint is None or self._setpoint.pos_ned_m is None:
            p = self.state.pos_ned_m
            self._setpoint = _Setpoint((float(p[0]), float(p[1]), float(p[2])), None, None,
                                       self.state.t_s)
        return self._setpoint

    def _fly_setpoint(self, sp: _Setpoint) -> dyn.Command:
        """The command the dynamics fly for an accepted setpoint, as the profile's
        autopilot flies it on this airframe (:attr:`setpoint_rules`)."""
        flight = self.setpoint_rules.flight
        if flight is SetpointFlight.PATH and sp.pos_ned_m is not None and sp.vel_ned_mps is not None:
            return self._fly_path(sp.pos_ned_m, sp.vel_ned_mps)
        if flight is SetpointFlight.LOITER:
            g = self._guided
            if g.heading_rad is not None:
                return self._fly_heading(g, sp)
            pos = sp.pos_ned_m
            if pos is not None and g.alt_m is not None:
                pos = (pos[0], pos[1], -g.alt_m)
            # position only: the dynamics fly to it and loiter at the loiter radius
            return dyn.Command.goto(pos_ned_m=pos)
        return dyn.Command.goto(pos_ned_m=sp.pos_ned_m, vel_ned_mps=sp.vel_ned_mps, yaw_rad=sp.yaw_rad)

    def _fly_path(self, p: tuple[float, float, float], v: tuple[float, float, float]) -> dyn.Command:
        """PX4 fixed-wing offboard, position + velocity: follow the line through ``p``
        along the horizontal velocity, at the velocity's speed (within the airframe's
        limits), closing the cross-track error but not the along-track one; hold the
        altitude of ``p``. A velocity below the stall speed is no direction: fly to
        ``p`` and loiter."""
        L = self.limits
        speed = math.hypot(v[0], v[1])
        if speed < 1e-3:
            return dyn.Command.goto(pos_ned_m=p)
        ux, uy = v[0] / speed, v[1] / speed
        s = min(max(speed, L.min_speed_mps), L.max_speed_mps)
        x = self.state.pos_ned_m
        cross = -(x[0] - p[0]) * uy + (x[1] - p[1]) * ux     # left of the line > 0
        corr = max(-_PATH_MAX_CORRECTION, min(_PATH_MAX_CORRECTION, _PATH_GAIN_1_S * cross / s))
        along = math.sqrt(1.0 - corr * corr)
        nx, ny = uy, -ux                                      # unit normal pointing right
        vx = s * (along * ux + corr * nx)
        vy = s * (along * uy + corr * ny)
        vz = max(-L.max_climb_mps, min(L.max_descent_mps, L.alt_gain_1_s * (p[2] - x[2]) + v[2]))
        return dyn.Command.goto(vel_ned_mps=(vx, vy, vz))

    def _fly_heading(self, g: GuidedOverrides, sp: _Setpoint | None) -> dyn.Command:
        """ArduPlane GUIDED with a GUIDED_CHANGE_HEADING: fly the heading at the
        commanded airspeed (else cruise), climbing to the commanded altitude (else the
        target's, else the current one)."""
        L = self.limits
        s = g.speed_mps if g.speed_mps is not None else L.cruise_speed_mps
        s = min(max(s, L.min_speed_mps), L.max_speed_mps)
        alt = g.alt_m
        if alt is None:
            alt = -(sp.pos_ned_m if sp is not None and sp.pos_ned_m is not None
                    else self.state.pos_ned_m)[2]
        err = -alt - self.state.pos_ned_m[2]
        vz = max(-L.max_climb_mps, min(L.max_descent_mps, L.alt_gain_1_s * err))
        return dyn.Command.goto(vel_ned_mps=(s * math.cos(g.heading_rad), s * math.sin(g.heading_rad), vz))
