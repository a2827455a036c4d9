"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, ``type_mask``
parsed, frames converted to local NED of home, range-checked, then accepted or
ignored as the profile's autopilot does."""

from __future__ import annotations

import math

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.frames import geodetic_to_ned_m
from fcfca_uav.mavlink.modes import FlightMode
from sitl_harness import dynamics as dyn
from sitl_harness.base import AutopilotBase, _Rejected, _Setpoint
from sitl_harness.spec import MAX_BELOW_GROUND_M, MAX_SETPOINT_POS_M, MAX_SETPOINT_SPEED_FACTOR

_TYPE_MASK_POS = 0b0000_0000_0111
_TYPE_MASK_VEL = 0b0000_0011_1000
_TYPE_MASK_ACC = 0b0001_1100_0000
_TYPE_MASK_FORCE = 0b0010_0000_0000
_TYPE_MASK_YAW = 0b0100_0000_0000
_TYPE_MASK_YAW_RATE = 0b1000_0000_0000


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
        if self.profile.setpoints_only_in_offboard and self.mode is not FlightMode.OFFBOARD:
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

    def _fly_setpoint(self, sp: _Setpoint) -> dyn.Command:
        """The command the dynamics fly for an accepted setpoint, as the profile's
        autopilot flies it on this airframe (:attr:`setpoint_rules`)."""
        return dyn.Command.goto(pos_ned_m=sp.pos_ned_m, vel_ned_mps=sp.vel_ned_mps, yaw_rad=sp.yaw_rad)
