"""Setpoint strategies: golden fields per strategy, limits, and the choice from HEARTBEAT.

What the real autopilots do with these messages is measured in tests/ardupilot.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcfca_uav.mavlink import setpoints as sp
from fcfca_uav.mavlink.codec import Encoder, decode_one, mav
from paper_params import PAPER_PARAMS_TOML

COPTER_LIM = sp.AirframeLimits(max_speed_mps=10.0, max_accel_mps2=3.0, max_climb_mps=2.0)
PLANE_LIM = sp.AirframeLimits(max_speed_mps=30.0, min_speed_mps=20.0, max_accel_mps2=2.0, max_climb_mps=3.0,
                              lateral_accel_mps2=6.0)


def wire(m):
    """Through the encoder and back: the fields as the autopilot reads them."""
    return decode_one(Encoder(1, 191).encode(m))


def still(pos=(0.0, 0.0, -10.0), vel=(0.0, 0.0, 0.0), origin_alt=584.0):
    return sp.VehicleState(np.array(pos), np.array(vel), origin_alt_amsl_m=origin_alt)


@pytest.mark.parametrize("cls", [sp.ArduCopterGuided, sp.Px4MultirotorOffboard])
def test_multirotor_sends_the_path_point_with_the_velocity(cls):
    s = cls(COPTER_LIM, target_system=3)
    (m,) = s.commands(12.5, sp.Desired([3.0, -4.0, 0.5], [10.0, 20.0, -15.0]), still())
    m = wire(m)
    assert m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (m.target_system, m.target_component, m.coordinate_frame) == (3, 1, mav.MAV_FRAME_LOCAL_NED)
    assert m.type_mask == 0x0DC0 == sp.POS_VEL_TYPE_MASK
    assert (m.x, m.y, m.z) == (10.0, 20.0, -15.0)
    assert (m.vx, m.vy, m.vz) == (3.0, -4.0, 0.5)
    assert m.time_boot_ms == 12500


def test_multirotor_velocity_is_clipped_to_the_airframe_keeping_its_direction():
    s = sp.ArduCopterGuided(COPTER_LIM, target_system=1)
    (m,) = s.commands(0.0, sp.Desired([30.0, 40.0, -9.0], [0.0, 0.0, -10.0]), still())
    assert math.hypot(m.vx, m.vy) == pytest.approx(10.0)
    assert m.vy / m.vx == pytest.approx(40.0 / 30.0)
    assert m.vz == -2.0


def test_px4_fixed_wing_path_setpoint_and_airspeed_command():
    s = sp.Px4FixedWingOffboard(PLANE_LIM, target_system=2)
    out = [wire(m) for m in s.commands(1.0, sp.Desired([0.0, 25.0, 0.0], [5.0, 100.0, -50.0]),
                                        still(vel=(0.0, 24.0, 0.0)))]
    pos, spd = out
    assert pos.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and pos.type_mask == 0x0DC0
    assert (pos.x, pos.y, pos.z, pos.vx, pos.vy) == (5.0, 100.0, -50.0, 0.0, 25.0)
    assert spd.get_type() == "COMMAND_LONG" and spd.command == mav.MAV_CMD_DO_CHANGE_SPEED
    assert (spd.param1, spd.param2, spd.param3) == (mav.SPEED_TYPE_AIRSPEED, 25.0, -1.0)
    # the same speed again: no new speed command until it changes or refresh_s passes
    assert [m.get_type() for m in s.commands(1.05, sp.Desired([0.0, 25.2, 0.0], [5.0, 101.0, -50.0]),
                                              still())] == ["SET_POSITION_TARGET_LOCAL_NED"]
    assert len(s.commands(1.1, sp.Desired([0.0, 27.0, 0.0], [5.0, 102.0, -50.0]), still())) == 2
    assert len(s.commands(3.2, sp.Desired([0.0, 27.0, 0.0], [5.0, 103.0, -50.0]), still())) == 2


def test_fixed_wing_never_commands_below_its_minimum_speed():
    s = sp.Px4FixedWingOffboard(PLANE_LIM, target_system=1)
    pos, spd = s.commands(0.0, sp.Desired([0.0, 5.0, 0.0], [0.0, 0.0, -50.0]), still())
    assert (pos.vx, pos.vy) == pytest.approx((0.0, 20.0))
    assert spd.param2 == pytest.approx(20.0)
    # a velocity of zero keeps the vehicle's own course at the minimum speed
    pos, *_ = sp.Px4FixedWingOffboard(PLANE_LIM, target_system=1).commands(
        0.0, sp.Desired([0.0, 0.0, 0.0], [0.0, 0.0, -50.0]), still(vel=(-22.0, 0.0, 0.0)))
    assert (pos.vx, pos.vy) == pytest.approx((-20.0, 0.0), abs=1e-9)


def test_arduplane_course_speed_altitude_commands_golden():
    s = sp.ArduPlaneGuided(PLANE_LIM, target_system=4, path_gain_per_s=0.0)
    out = [wire(m) for m in s.commands(0.0, sp.Desired([0.0, 25.0, 0.0], [0.0, 0.0, -60.0]),
                                        still(origin_alt=584.0))]
    assert [m.get_type() for m in out] == ["COMMAND_INT"] * 3
    hdg, spd, alt = out
    assert hdg.command == mav.MAV_CMD_GUIDED_CHANGE_HEADING == 43002
    assert (hdg.param1, hdg.param2, hdg.param3) == (mav.HEADING_TYPE_COURSE_OVER_GROUND, 90.0, 6.0)
    assert spd.command == mav.MAV_CMD_GUIDED_CHANGE_SPEED == 43000
    assert (spd.param1, spd.param2, spd.param3) == (mav.SPEED_TYPE_AIRSPEED, 25.0, 2.0)
    assert alt.command == mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE == 43001
    assert (alt.frame, alt.z, alt.param3) == (mav.MAV_FRAME_GLOBAL, 644.0, 3.0)
    assert all((m.target_system, m.target_component) == (4, 1) for m in out)


def test_arduplane_course_is_in_0_360_and_pulls_back_onto_the_path():
    s = sp.ArduPlaneGuided(PLANE_LIM, target_system=1, path_gain_per_s=0.1)
    # flying north at 25 m/s, the path point 50 m east: the course turns east of north
    course, speed = s.course_speed(sp.Desired([25.0, 0.0, 0.0], [0.0, 50.0, -50.0]), still())
    assert course == pytest.approx(math.degrees(math.atan2(5.0, 25.0)))
    assert speed == pytest.approx(math.hypot(25.0, 5.0))
    course, _ = s.course_speed(sp.Desired([25.0, -0.01, 0.0], [0.0, 0.0, -50.0]), still())
    assert 0.0 <= course < 360.0 and course == pytest.approx(360.0 - math.degrees(math.atan2(0.01, 25)))
    course, speed = s.course_speed(sp.Desired([-100.0, 0.0, 0.0], [0.0, 0.0, -50.0]), still())
    assert (course, speed) == (180.0, 30.0)


def test_arduplane_sends_a_command_again_only_when_it_changes_or_is_due():
    s = sp.ArduPlaneGuided(PLANE_LIM, target_system=1, path_gain_per_s=0.0, refresh_s=2.0)
    d = sp.Desired([0.0, 25.0, 0.0], [0.0, 0.0, -60.0])
    assert len(s.commands(0.0, d, still())) == 3
    assert s.commands(0.05, d, still()) == []
    out = s.commands(0.1, sp.Desired([5.0, 25.0, 0.0], [0.0, 0.0, -60.0]), still())
    assert [m.command for m in out] == [mav.MAV_CMD_GUIDED_CHANGE_HEADING]
    assert len(s.commands(2.2, d, still())) == 3


@pytest.mark.parametrize("autopilot, mav_type, cls", [
    (mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_QUADROTOR, sp.ArduCopterGuided),
    (mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_HEXAROTOR, sp.ArduCopterGuided),
    (mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_QUADROTOR, sp.Px4MultirotorOffboard),
    (mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_FIXED_WING, sp.Px4FixedWingOffboard),
    (mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_FIXED_WING, sp.ArduPlaneGuided),
])
def test_strategy_chosen_from_the_heartbeat(autopilot, mav_type, cls):
    lim = PLANE_LIM if cls in (sp.Px4FixedWingOffboard, sp.ArduPlaneGuided) else COPTER_LIM
    assert type(sp.strategy_for(autopilot, mav_type, lim, target_system=1)) is cls


def test_no_strategy_for_an_unknown_vehicle_or_a_fixed_wing_without_minimum_speed():
    with pytest.raises(sp.SetpointError, match="autopilot=0 type=10"):
        sp.strategy_for(0, 10, COPTER_LIM, target_system=1)
    with pytest.raises(sp.SetpointError, match="min_speed_mps"):
        sp.strategy_for(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_FIXED_WING, COPTER_LIM, target_system=1)


@pytest.mark.parametrize("bad, match", [
    (dict(vel_ned_mps=[1.0, math.nan, 0.0], path_pos_ned_m=[0, 0, 0]), "vel_ned_mps: must be finite"),
    (dict(vel_ned_mps=[1.0, 0.0], path_pos_ned_m=[0, 0, 0]), r"vel_ned_mps: must have shape \(3,\)"),
    (dict(vel_ned_mps=[1.0, 0.0, 0.0], path_pos_ned_m=[0, math.inf, 0]), "path_pos_ned_m"),
])
def test_bad_input_is_refused_naming_the_field(bad, match):
    with pytest.raises(sp.SetpointError, match=match):
        sp.Desired(**bad)


def test_limits_are_validated():
    with pytest.raises(sp.SetpointError, match="min_speed_mps"):
        sp.AirframeLimits(max_speed_mps=10.0, max_accel_mps2=1.0, min_speed_mps=12.0)
    with pytest.raises(sp.SetpointError, match="max_accel_mps2"):
        sp.AirframeLimits(max_speed_mps=10.0, max_accel_mps2=0.0)


# ---------------------------------------------------------------- wired into the companion core
from fcfca_uav.companion import emission  # noqa: E402
from fcfca_uav.companion.config import parse_config  # noqa: E402
from fcfca_uav.companion.core import CompanionCore, Link  # noqa: E402
from fcfca_uav.mavlink import modes  # noqa: E402
from fcfca_uav.mavlink.codec import Parser  # noqa: E402
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic  # noqa: E402

ORIGIN = GeoPoint(30.0, 120.0, 0.0)


def two_vehicle_config(cruise=(27.5, 0.0), vmin=21.0, vmax=33.0, extra="") -> str:
    return f"""
{PAPER_PARAMS_TOML}[origin]
lat_deg = 30.0
lon_deg = 120.0
[companion]
cruise_velocity_mps = [{cruise[0]}, {cruise[1]}]
max_speed_mps = {vmax}
min_speed_mps = {vmin}
max_accel_mps2 = 1.5
{extra}
[network]
base_port = 14700
[[vehicle]]
id = 0
position_m = [0.0, 0.0]
target_m = [0.0, 0.0]
[[vehicle]]
id = 1
position_m = [-60.0, 0.0]
target_m = [100.0, 0.0]
"""


class Vehicle:
    """The test as vehicle 0's autopilot (``family``/``mav_type``, sysid 1) and as vehicle 1's companion.

    The autopilot's local NED frame is offset from the formation frame by ``local_offset_ne``
    (its EKF origin elsewhere), as a real one is."""

    def __init__(self, family, mav_type, cfg_text, local_offset_ne=(100.0, -50.0), alt=450.0):
        self.cfg = parse_config(cfg_text)
        self.core = CompanionCore(self.cfg, 0)
        self.family, self.mav_type = family, mav_type
        self.vc = modes.vehicle_class_from_mav_type(mav_type)
        self.ap = Encoder(1, 1)
        self.peer = Encoder(2, 191)
        self.off = np.asarray(local_offset_ne, float)
        self.alt = alt
        self.mode = modes.FlightMode.OFFBOARD
        self.parser = Parser()
        self.out = []

    def feed(self, now, pos_ne, vel_ne):
        ap = mav.MAV_AUTOPILOT_PX4 if self.family is modes.AutopilotFamily.PX4 else mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        enc = modes.encode_mode(self.family, self.vc, self.mode, armed=True)
        lat, lon, alt_mm = ned_to_geodetic((pos_ne[0], pos_ne[1], -self.alt), ORIGIN).to_mavlink()
        tb = int(now * 1000) % 2**32
        loc = self.off + np.asarray(pos_ne)
        for data in (
                self.ap.message("HEARTBEAT", type=self.mav_type, autopilot=ap, base_mode=enc.base_mode,
                                custom_mode=enc.custom_mode, system_status=4, mavlink_version=3),
                self.ap.message("LOCAL_POSITION_NED", time_boot_ms=tb, x=float(loc[0]), y=float(loc[1]),
                                z=-(self.alt - 50.0), vx=float(vel_ne[0]), vy=float(vel_ne[1]), vz=0.0),
                self.ap.message("GLOBAL_POSITION_INT", time_boot_ms=tb, lat=lat, lon=lon, alt=alt_mm,
                                relative_alt=50_000, vx=int(vel_ne[0] * 100), vy=int(vel_ne[1] * 100), vz=0, hdg=0)):
            self.core.receive(Link.AUTOPILOT, data, now)
        lat, lon, alt_mm = ned_to_geodetic((pos_ne[0] - 60.0, pos_ne[1], -self.alt), ORIGIN).to_mavlink()
        self.core.receive(Link.NETWORK, self.peer.message(
            "FCFCA_PEER_STATE", time_usec=int(now * 1e6), lat=lat, lon=lon, alt=alt_mm, vn=float(vel_ne[0]),
            ve=float(vel_ne[1]), vd=0.0, epoch=0, vehicle_id=1, phase=0, flags=7), now, ("127.0.0.1", 14701))
        self.core.tick(now)
        for o in self.core.take_outgoing():
            if o.link is Link.AUTOPILOT:
                self.out += [(now, m) for m in self.parser.feed_datagram(o.data)]

    def fly(self, t0, seconds, vel_ne=(27.5, 0.0), pos0=(0.0, 0.0), lag_s=0.0):
        t = t0
        while t < t0 + seconds - 1e-9:
            p = np.asarray(pos0) + np.asarray(vel_ne) * (t - t0 - lag_s)
            self.feed(t, p, vel_ne)
            t = round(t + 0.05, 6)
        return t

    def sent(self, name, command=None):
        return [(t, m) for t, m in self.out if m.get_type() == name
                and (command is None or m.command == command)]


def test_arducopter_gets_position_on_the_checked_path_and_velocity_in_its_own_local_frame():
    v = Vehicle(modes.AutopilotFamily.ARDUPILOT, mav.MAV_TYPE_QUADROTOR,
                two_vehicle_config(cruise=(3.0, 0.0), vmin=0.0, vmax=8.0))
    v.fly(100.0, 6.0, vel_ne=(3.0, 0.0))
    assert v.core.setpoints.name.startswith("ArduCopter GUIDED")
    sps = v.sent("SET_POSITION_TARGET_LOCAL_NED")
    assert len(sps) > 40
    assert all(m.type_mask == sp.POS_VEL_TYPE_MASK for _, m in sps)
    # every velocity the cruise, every point the checked path: on the vehicle (it flies it
    # exactly here), in the autopilot's local frame (offset 100, -50), at the held altitude
    for t, m in sps[5:]:
        assert (m.vx, m.vy) == pytest.approx((3.0, 0.0), abs=0.05)
        assert m.x == pytest.approx(100.0 + 3.0 * (t - 100.0), abs=0.2)
        assert m.y == pytest.approx(-50.0, abs=0.2)
        assert m.z == pytest.approx(-400.0, abs=0.01)
    # the telemetry it reads was requested first
    assert {int(m.param1) for _, m in v.sent("COMMAND_LONG", mav.MAV_CMD_SET_MESSAGE_INTERVAL)} == {32, 33}


def test_the_path_point_is_the_integrated_command_not_the_vehicle_and_never_runs_away():
    v = Vehicle(modes.AutopilotFamily.ARDUPILOT, mav.MAV_TYPE_QUADROTOR,
                two_vehicle_config(cruise=(3.0, 0.0), vmin=0.0, vmax=8.0))
    t = v.fly(100.0, 4.0, vel_ne=(3.0, 0.0))
    n0 = len(v.sent("SET_POSITION_TARGET_LOCAL_NED"))
    # the vehicle stops (a gust holds it): the point goes on along the path, at most 10 m ahead
    for k in range(120):
        v.feed(t + 0.05 * k, (3.0 * (t - 100.0), 0.0), (0.0, 0.0))
    later = [m for _, m in v.sent("SET_POSITION_TARGET_LOCAL_NED")[n0:]]
    stuck_x = 100.0 + 3.0 * (t - 100.0)
    leads = [m.x - stuck_x for m in later]
    assert max(leads) == pytest.approx(10.0, abs=1e-6)       # companion.path_lead_max_m
    assert leads[5] > 0.5                                    # it did run on before the clamp
    assert all(abs(m.y + 50.0) < 1e-6 for m in later)
    assert v.core.path.clamped > 0


def test_arduplane_gets_heading_speed_altitude_as_command_int_and_never_a_local_target():
    v = Vehicle(modes.AutopilotFamily.ARDUPILOT, mav.MAV_TYPE_FIXED_WING, two_vehicle_config())
    v.fly(100.0, 4.0)
    assert not v.sent("SET_POSITION_TARGET_LOCAL_NED")
    cmds = {m.command for _, m in v.sent("COMMAND_INT")}
    assert cmds == {mav.MAV_CMD_GUIDED_CHANGE_HEADING, mav.MAV_CMD_GUIDED_CHANGE_SPEED,
                    mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE}
    (_, hdg), *_ = v.sent("COMMAND_INT", mav.MAV_CMD_GUIDED_CHANGE_HEADING)[-1:]
    (_, spd), *_ = v.sent("COMMAND_INT", mav.MAV_CMD_GUIDED_CHANGE_SPEED)[-1:]
    (_, alt), *_ = v.sent("COMMAND_INT", mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE)[-1:]
    assert hdg.param2 == pytest.approx(0.0, abs=1.0) or hdg.param2 == pytest.approx(360.0, abs=1.0)
    assert spd.param2 == pytest.approx(27.5, abs=0.3)
    assert alt.z == pytest.approx(450.0, abs=0.5)              # AMSL: the altitude it holds


def test_px4_fixed_wing_gets_a_path_and_the_airspeed():
    v = Vehicle(modes.AutopilotFamily.PX4, mav.MAV_TYPE_FIXED_WING, two_vehicle_config())
    v.fly(100.0, 4.0)
    sps = [m for _, m in v.sent("SET_POSITION_TARGET_LOCAL_NED")]
    assert sps and all(m.type_mask == sp.POS_VEL_TYPE_MASK for m in sps)
    assert v.sent("COMMAND_LONG", mav.MAV_CMD_DO_CHANGE_SPEED)


def test_a_fixed_wing_without_a_minimum_speed_is_said_and_nothing_is_streamed():
    v = Vehicle(modes.AutopilotFamily.PX4, mav.MAV_TYPE_FIXED_WING,
                two_vehicle_config(cruise=(10.0, 0.0), vmin=0.0, vmax=30.0))
    v.fly(100.0, 3.0, vel_ne=(10.0, 0.0))
    assert "vehicle 0: min_speed_mps must be > 0" in v.core.setpoint_error
    assert not v.sent("SET_POSITION_TARGET_LOCAL_NED") and not v.sent("COMMAND_INT")
    assert v.core.setpoints_sent == 0


def test_path_point_restarts_on_the_vehicle_after_a_gap_and_validates():
    p = emission.PathPoint(max_lead_m=5.0, restart_after_s=0.5)
    assert p.advance(0.0, (1.0, 2.0), (1.0, 0.0)).tolist() == [1.0, 2.0]
    assert p.advance(0.1, (1.0, 2.0), (1.0, 0.0)).tolist() == pytest.approx([1.1, 2.0])
    assert p.advance(2.0, (7.0, 7.0), (1.0, 0.0)).tolist() == [7.0, 7.0]     # a gap: on the vehicle again
    assert p.restarts == 2
    with pytest.raises(ValueError, match="max_lead_m"):
        emission.PathPoint(max_lead_m=0.0)


def test_local_frame_offset_is_measured_on_one_autopilot_time():
    f = emission.LocalFrame()
    assert f.to_local_ne((0.0, 0.0)) is None
    f.local_sample(10.0, (100.0, 0.0, -5.0), (20.0, 0.0, 0.0))
    f.global_sample(10.1, (30.0, 5.0))          # the local sample moved on 0.1 s at 20 m/s
    assert f.offset_ne_m.tolist() == pytest.approx([72.0, -5.0])
    assert f.to_local_ne((0.0, 0.0)).tolist() == pytest.approx([72.0, -5.0])
