"""Strict mode (``VehicleSpec.strict`` / ``fcfca-sitl --strict``): the simulator as strict
as the real autopilots (docs/sitl.md, "Strict mode", has the sources).

pymavlink's generated ``ardupilotmega`` dialect is the client here: it encodes what a
companion or ground station sends and decodes what comes back, independently of the
project's codec. The fleet runs on its in-memory lockstep transport, so every test waits
in simulated time.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from fcfca_uav.mavlink.frames import ned_to_geodetic
from fcfca_uav.mavlink.modes import FlightMode
from sitl_harness.fleet import Fleet, FleetConfig

IGNORE_POS = 0b111
IGNORE_VEL = 0b111 << 3
IGNORE_ACC = 0b111 << 6
IGNORE_YAW = 1 << 10
IGNORE_YAW_RATE = 1 << 11
MASK_VEL = IGNORE_POS | IGNORE_ACC | IGNORE_YAW | IGNORE_YAW_RATE
MASK_POS = IGNORE_VEL | IGNORE_ACC | IGNORE_YAW | IGNORE_YAW_RATE
MASK_POS_VEL = IGNORE_ACC | IGNORE_YAW | IGNORE_YAW_RATE
MASK_ACC = IGNORE_POS | IGNORE_VEL | IGNORE_YAW | IGNORE_YAW_RATE


class Client:
    """A pymavlink client (sysid 255 unless told) on link ``api`` of vehicle 0."""

    def __init__(self, profile: str, vehicle_type: str, strict: bool, airborne_alt_m=None,
                 mode=None, sysid: int = 255, compid: int = 190) -> None:
        cfg = FleetConfig.uniform(1, profile, vehicle_type, airborne_alt_m=airborne_alt_m, mode=mode)
        cfg = replace(cfg, vehicles=tuple(replace(v, strict=strict) for v in cfg.vehicles))
        self.fleet = Fleet(cfg, transport="memory")
        self.mav = apm.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.rx = apm.MAVLink(None)
        self.rx.robust_parsing = True
        self.got: list = []

    @property
    def ap(self):
        return self.fleet.vehicles[0]

    def send(self, msg, link: str = "api") -> None:
        self.fleet.send(0, link, msg.pack(self.mav))

    def run(self, seconds: float, each_tick=None) -> list:
        new = []
        for _ in range(max(1, int(round(seconds / self.fleet.tick_s)))):
            if each_tick is not None:
                each_tick()
            self.fleet.advance(self.fleet.tick_s)
            for d in self.fleet.received(0, "api"):
                for m in self.rx.parse_buffer(d) or []:
                    if m.get_type() != "BAD_DATA":
                        new.append(m)
        self.fleet.received(0, "gcs")
        self.got += new
        return new

    def sp_local(self, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)):
        return apm.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, apm.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc, 0.0, 0.0)

    def command_int(self, command: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0,
                    frame=apm.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        return apm.MAVLink_command_int_message(1, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)

    def acks(self, msgs, command: int) -> list[int]:
        return [m.result for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == command]


def _stream(c: Client, msg, seconds: float, hz: float = 10.0) -> None:
    every = max(1, int(round(1.0 / (hz * c.fleet.tick_s))))
    n = [0]

    def tick():
        if n[0] % every == 0:
            c.send(msg)
        n[0] += 1
    c.run(seconds, tick)


# --- PX4 fixed-wing offboard -------------------------------------------------------

@pytest.mark.parametrize("strict", [False, True])
def test_px4_fixed_wing_velocity_only_setpoints(strict):
    """PX4 fixed-wing offboard does not support velocity-only setpoints: strict ignores
    and counts them and the plane keeps loitering; lenient flies them."""
    c = Client("px4", "fixed-wing", strict, airborne_alt_m=60.0, mode=FlightMode.OFFBOARD)
    _stream(c, c.sp_local(MASK_VEL, vel=(0.0, 25.0, 0.0)), 30.0)
    st, p = c.ap.stats, c.ap.state.pos_ned_m
    if strict:
        assert st["setpoints_ignored_velocity_only"] >= 250
        assert st["setpoints_accepted"] == 0
        assert math.hypot(p[0], p[1]) < 3 * c.ap.limits.loiter_radius_m  # still near its start
    else:
        assert st["setpoints_ignored_velocity_only"] == 0 and st["setpoints_accepted"] >= 250
        assert p[1] > 400.0  # flew east


def test_px4_fixed_wing_acceleration_only_is_ignored_and_counted():
    c = Client("px4", "fixed-wing", True, airborne_alt_m=60.0, mode=FlightMode.OFFBOARD)
    _stream(c, c.sp_local(MASK_ACC, acc=(1.0, 0.0, 0.0)), 2.0)
    assert c.ap.stats["setpoints_ignored_acceleration_only"] >= 15
    assert c.ap.stats["setpoint_rejected"] == 0


def test_px4_fixed_wing_position_velocity_is_a_path_through_the_position():
    """Position + velocity: the line through the position along the velocity, followed
    past the position (no along-track pull back), at the setpoint's altitude."""
    c = Client("px4", "fixed-wing", True, airborne_alt_m=60.0, mode=FlightMode.OFFBOARD)
    # the line north = 300 m, eastwards; the point on it is at east = 0
    _stream(c, c.sp_local(MASK_POS_VEL, pos=(300.0, 0.0, -80.0), vel=(0.0, 25.0, 0.0)), 90.0)
    p, v = c.ap.state.pos_ned_m, c.ap.state.vel_ned_mps
    assert abs(p[0] - 300.0) < 10.0          # on the line
    assert p[1] > 800.0                      # far past the point on it: a path, not a target
    assert v[1] > 20.0 and abs(v[0]) < 5.0   # along the velocity's direction
    assert abs(-p[2] - 80.0) < 3.0           # at the setpoint's altitude
    assert c.ap.stats["setpoints_accepted"] > 800


def test_px4_fixed_wing_position_only_flies_there_and_loiters():
    c = Client("px4", "fixed-wing", True, airborne_alt_m=60.0, mode=FlightMode.OFFBOARD)
    _stream(c, c.sp_local(MASK_POS, pos=(600.0, 0.0, -60.0)), 120.0)
    r = c.ap.limits.loiter_radius_m
    ds = []
    for _ in range(20):
        _stream(c, c.sp_local(MASK_POS, pos=(600.0, 0.0, -60.0)), 1.0)
        p = c.ap.state.pos_ned_m
        ds.append(math.hypot(p[0] - 600.0, p[1]))
    assert c.ap.mode is FlightMode.OFFBOARD
    assert all(0.6 * r < d < 1.4 * r for d in ds), ds


# --- ArduPlane GUIDED ------------------------------------------------------------------

def _reposition(c: Client, north_m: float, east_m: float, alt_rel_m: float):
    g = ned_to_geodetic((north_m, east_m, 0.0), c.ap.home)
    return c.command_int(apm.MAV_CMD_DO_REPOSITION, p1=-1, p2=1, x=int(round(g.lat_deg * 1e7)),
                         y=int(round(g.lon_deg * 1e7)), z=alt_rel_m)


def test_arduplane_guided_loiters_around_its_target_at_wp_loiter_rad():
    """The horizontal target comes from DO_REPOSITION; SET_POSITION_TARGET_GLOBAL_INT
    changes only its altitude, its horizontal position and velocity ignored and counted."""
    c = Client("ardupilot", "fixed-wing", True, airborne_alt_m=60.0, mode=FlightMode.OFFBOARD)
    c.send(_reposition(c, 500.0, 0.0, 60.0))
    assert c.acks(c.run(1.0), apm.MAV_CMD_DO_REPOSITION) == [apm.MAV_RESULT_ACCEPTED]
    g = ned_to_geodetic((0.0, 2000.0, 0.0), c.ap.home)
    sp = apm.MAVLink_set_position_target_global_int_message(
        0, 1, 1, apm.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MASK_POS_VEL,
        int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)), 90.0, 0.0, 25.0, 0.0,
        0, 0, 0, 0, 0)
    _stream(c, sp, 80.0)
    st = c.ap.stats
    assert st["setpoints_ignored_velocity"] >= 750
    assert st["setpoints_ignored_horizontal_position"] >= 750
    assert st["setpoints_altitude_changes"] >= 750
    r = c.ap.param("WP_LOITER_RAD")
    ds = []
    for _ in range(20):
        c.run(1.0)     # ArduPilot GUIDED keeps its target without a stream
        p = c.ap.state.pos_ned_m
        ds.append(math.hypot(p[0] - 500.0, p[1]))
    assert all(0.6 * r < d < 1.4 * r for d in ds), (r, ds)
    assert abs(-c.ap.state.pos_ned_m[2] - 90.0) < 3.0


def test_arduplane_guided_ignores_velocity_targets():
    c = Client("ardupilot", "fixed-wing", True, airborne_alt_m=60.0, mode=FlightMode.OFFBOARD)
    _stream(c, c.sp_local(MASK_VEL, vel=(0.0, 25.0, 0.0)), 20.0)
    st = c.ap.stats
    assert st["setpoints_ignored_velocity"] >= 190
    assert st["setpoints_ignored_frame"] >= 190        # LOCAL_NED: only LOCAL_OFFSET_NED is read
    assert st["setpoints_accepted"] == 0
    p = c.ap.state.pos_ned_m
    assert math.hypot(p[0], p[1]) < 3 * c.ap.param("WP_LOITER_RAD")   # loitering where it was


def test_arduplane_local_offset_moves_the_target_altitude():
    c = Client("ardupilot", "fixed-wing", True, airborne_alt_m=60.0, mode=FlightMode.OFFBOARD)
    c.send(apm.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, apm.MAV_FRAME_LOCAL_OFFSET_NED, MASK_POS, 0, 0, -20.0, 0, 0, 0, 0, 0, 0, 0, 0))
    c.run(40.0)
    assert c.ap.stats["setpoints_altitude_changes"] == 1
    assert abs(-c.ap.state.pos_ned_m[2] - 80.0) < 3.0


def test_arduplane_guided_change_heading_speed_and_altitude():
    c = Client("ardupilot", "fixed-wing", True, airborne_alt_m=60.0, mode=FlightMode.OFFBOARD)
    c.send(c.command_int(apm.MAV_CMD_GUIDED_CHANGE_HEADING, p1=0, p2=90.0, p3=5.0))
    c.send(c.command_int(apm.MAV_CMD_GUIDED_CHANGE_SPEED, p1=0, p2=22.0, p3=2.0))
    c.send(c.command_int(apm.MAV_CMD_GUIDED_CHANGE_ALTITUDE, p3=2.0, z=90.0))
    c.send(c.command_int(apm.MAV_CMD_GUIDED_CHANGE_SPEED, p1=0, p2=50.0))      # beyond ARSPD_FBW_MAX
    c.send(c.command_int(apm.MAV_CMD_GUIDED_CHANGE_HEADING, p1=0, p2=360.0))   # outside [0, 360)
    got = c.run(60.0)
    for cmd in (apm.MAV_CMD_GUIDED_CHANGE_HEADING, apm.MAV_CMD_GUIDED_CHANGE_SPEED):
        assert c.acks(got, cmd) == [apm.MAV_RESULT_ACCEPTED, apm.MAV_RESULT_DENIED]
    assert c.acks(got, apm.MAV_CMD_GUIDED_CHANGE_ALTITUDE) == [apm.MAV_RESULT_ACCEPTED]
    v, p = c.ap.state.vel_ned_mps, c.ap.state.pos_ned_m
    course = math.degrees(math.atan2(v[1], v[0]))
    assert abs(course - 90.0) < 5.0
    assert abs(math.hypot(v[0], v[1]) - 22.0) < 1.5
    assert abs(-p[2] - 90.0) < 3.0


def test_arduplane_guided_change_commands_need_guided_and_command_int():
    c = Client("ardupilot", "fixed-wing", True, airborne_alt_m=60.0)   # HOLD (LOITER)
    c.send(c.command_int(apm.MAV_CMD_GUIDED_CHANGE_HEADING, p2=90.0))
    c.send(apm.MAVLink_command_long_message(1, 1, apm.MAV_CMD_GUIDED_CHANGE_SPEED, 0,
                                            0, 22.0, 0, 0, 0, 0, 0))
    got = c.run(1.0)
    assert c.acks(got, apm.MAV_CMD_GUIDED_CHANGE_HEADING) == [apm.MAV_RESULT_FAILED]
    assert c.acks(got, apm.MAV_CMD_GUIDED_CHANGE_SPEED) == [apm.MAV_RESULT_UNSUPPORTED]
    # lenient: the commands are not implemented at all
    lenient = Client("ardupilot", "fixed-wing", False, airborne_alt_m=60.0, mode=FlightMode.OFFBOARD)
    lenient.send(lenient.command_int(apm.MAV_CMD_GUIDED_CHANGE_HEADING, p2=90.0))
    assert lenient.acks(lenient.run(1.0), apm.MAV_CMD_GUIDED_CHANGE_HEADING) == [
        apm.MAV_RESULT_UNSUPPORTED]


def test_arducopter_strict_keeps_velocity_targets():
    c = Client("ardupilot", "multirotor", True, airborne_alt_m=20.0, mode=FlightMode.OFFBOARD)
    _stream(c, c.sp_local(MASK_VEL, vel=(0.0, 3.0, 0.0)), 10.0)
    assert c.ap.stats["setpoints_accepted"] >= 95
    assert c.ap.state.vel_ned_mps[1] > 2.5


# --- ArduPilot telemetry streams ----------------------------------------------------

def _types(msgs) -> set[str]:
    return {m.get_type() for m in msgs}


def test_ardupilot_strict_streams_only_heartbeat_until_requested():
    c = Client("ardupilot", "multirotor", True)
    first = c.run(5.0)
    assert _types(first) == {"HEARTBEAT"}
    c.send(apm.MAVLink_request_data_stream_message(1, 1, apm.MAV_DATA_STREAM_POSITION, 4, 1))
    pos = [m for m in c.run(10.0) if m.get_type() == "GLOBAL_POSITION_INT"]
    assert 38 <= len(pos) <= 42            # 4 Hz for 10 s
    assert "ATTITUDE" not in _types(c.got)
    c.send(apm.MAVLink_command_long_message(1, 1, apm.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            apm.MAVLINK_MSG_ID_ATTITUDE, 100_000, 0, 0, 0, 0, 0))
    att = [m for m in c.run(5.0) if m.get_type() == "ATTITUDE"]
    assert 48 <= len(att) <= 52            # 10 Hz
    c.send(apm.MAVLink_request_data_stream_message(1, 1, apm.MAV_DATA_STREAM_POSITION, 0, 0))
    c.run(0.5)
    assert "GLOBAL_POSITION_INT" not in _types(c.run(3.0))


@pytest.mark.parametrize("profile,strict", [("ardupilot", False), ("px4", True)])
def test_streams_start_at_boot_when_not_strict_ardupilot(profile, strict):
    c = Client(profile, "multirotor", strict)
    assert {"GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS"} <= _types(c.run(2.0))


# --- loop rule ------------------------------------------------------------------------

@pytest.mark.parametrize("strict", [False, True])
def test_loop_rule_drops_only_own_sysid_and_compid_in_both_modes(strict):
    """A companion with the vehicle's sysid and compid 191 is heard in both modes (the
    companion sends under its vehicle's sysid); a packet with the vehicle's own sysid
    and compid is a loop and dropped in both."""
    comp = Client("px4", "multirotor", strict, sysid=1, compid=191)
    arm = apm.MAVLink_command_long_message(1, 1, apm.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                           1, 0, 0, 0, 0, 0, 0)
    comp.send(arm)
    acks = comp.acks(comp.run(0.5), apm.MAV_CMD_COMPONENT_ARM_DISARM)
    assert acks == [apm.MAV_RESULT_ACCEPTED]
    assert comp.ap.armed is True
    assert comp.ap.stats["rx_own_sysid"] == 0
    loop = Client("px4", "multirotor", strict, sysid=1, compid=1)
    loop.send(arm)
    assert loop.acks(loop.run(0.5), apm.MAV_CMD_COMPONENT_ARM_DISARM) == []
    assert loop.ap.stats["rx_own_sysid"] == 1 and not loop.ap.armed


def test_px4_accepts_do_change_speed_and_keeps_it():
    """The companion's PX4 fixed-wing strategy sends the airspeed as MAV_CMD_DO_CHANGE_SPEED:
    acknowledged ACCEPTED and kept; a nonsense speed is refused."""
    c = Client("px4", "fixed-wing", True)
    ok = apm.MAVLink_command_long_message(1, 1, apm.MAV_CMD_DO_CHANGE_SPEED, 0, 0, 24.0, -1, 0, 0, 0, 0)
    c.send(ok)
    assert c.acks(c.run(0.3), apm.MAV_CMD_DO_CHANGE_SPEED) == [apm.MAV_RESULT_ACCEPTED]
    assert c.ap.commanded_speed_mps == 24.0 and c.ap.stats["change_speed"] == 1
    bad = apm.MAVLink_command_long_message(1, 1, apm.MAV_CMD_DO_CHANGE_SPEED, 0, 0, float("nan"), -1, 0, 0, 0, 0)
    c.send(bad)
    assert c.acks(c.run(0.3), apm.MAV_CMD_DO_CHANGE_SPEED) != [apm.MAV_RESULT_ACCEPTED]
    assert c.ap.commanded_speed_mps == 24.0
