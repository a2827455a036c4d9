"""Telemetry: one producer per message, per-link streams at their rates, and the
frozen-estimator fault (:meth:`TelemetryMixin.freeze_telemetry`)."""

from __future__ import annotations

import math

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.modes import FlightMode, encode_mode
from sitl_harness import dynamics as dyn
from sitl_harness.base import AutopilotBase
from sitl_harness.profiles import ARDUPILOT_DATA_STREAMS, ParamEncoding
from sitl_harness.spec import FROZEN_TELEMETRY

_LANDED_UNDEFINED = 0
_LANDED_ON_GROUND = 1
_LANDED_IN_AIR = 2
_LANDED_TAKEOFF = 3
_LANDED_LANDING = 4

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


class TelemetryMixin(AutopilotBase):
    """Message producers and the stream scheduler."""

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
        mav_type = self.airframe.mav_type
        base = enc.base_mode | self.profile.heartbeat_extra_base_flags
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
        unix_us = (int(round((self.unix0_s + self.state.t_s * self.unix_per_sim_s) * 1e6))
                   if self.unix0_s > 0 else 0)
        return codec.build("SYSTEM_TIME", time_unix_usec=unix_us, time_boot_ms=self._time_boot_ms())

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

    def _on_request_data_stream(self, msg: codec.Message, link: str) -> None:
        """REQUEST_DATA_STREAM as ArduPilot takes it (strict ArduPilot only; the lenient
        simulator reads and ignores it): ``req_stream_id`` names a group of messages
        (:data:`sitl_harness.profiles.ARDUPILOT_DATA_STREAMS`; 0 = all of them), sent
        on this link at ``req_message_rate`` Hz; ``start_stop`` 0 or a rate of 0 stops
        the group. No reply (ArduPilot sends none)."""
        if not self._for_us(msg, "REQUEST_DATA_STREAM"):
            return
        sid, hz = int(msg.req_stream_id), float(msg.req_message_rate)
        if sid == 0:
            names = frozenset().union(*ARDUPILOT_DATA_STREAMS.values())
        else:
            names = ARDUPILOT_DATA_STREAMS.get(sid)
            if names is None:
                self.stats["data_stream_unknown"] += 1
                return
        lk = self._link(link)
        self.stats["data_stream_requests"] += 1
        for name in names:
            if not msg.start_stop or hz <= 0:
                lk.streams.pop(name, None)
                continue
            lk.set_stream(name, 1.0 / hz, self.state.t_s)
