"""Setpoint strategies: golden fields per strategy, limits, and the choice from HEARTBEAT.

What the real autopilots do with these messages is measured in tests/ardupilot.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcfca_uav.mavlink import setpoints as sp
from fcfca_uav.mavlink.codec import Encoder, decode_one, mav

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
