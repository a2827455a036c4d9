"""Flight behaviour behind the protocol: takeoff, offboard setpoints, failsafes, landing,
airborne spawns, geodetic telemetry. Lockstep, in memory, numbers checked."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcfca_uav.mavlink.codec import mav
from fcfca_uav.mavlink.frames import GeoPoint, geodetic_to_ned_m, ned_to_geodetic
from fcfca_uav.mavlink.modes import FlightMode
from sitl_harness import dynamics as dyn
from fcfca_uav.mavlink.frames import FastGeodetic
from sitl_harness.autopilot import AutopilotError, VehicleSpec
from sitl_harness.fleet import DEFAULT_HOME, FleetConfig, FleetConfigError, PortConfig
from sitl_harness.profiles import PX4

from memgcs import MASK_POS, MASK_POS_VEL, MASK_VEL, NAN, MemGcs


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_offboard_velocity_moves_the_right_way_by_the_right_amount(profile):
    g = MemGcs.single(profile)
    g.arm_and_takeoff(5.0)
    g.setpoint(MASK_VEL, vel=(2.0, -1.0, 0.0))
    if profile == "px4":
        assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
    else:
        assert g.ap.mode is FlightMode.OFFBOARD  # ArduCopter stays in GUIDED after takeoff
    g.fly_setpoints(2.0, MASK_VEL, vel=(2.0, -1.0, 0.0))  # accelerate
    p0, t0 = g.ap.state.pos_ned_m.copy(), g.fleet.t_s
    g.fly_setpoints(5.0, MASK_VEL, vel=(2.0, -1.0, 0.0))
    d, dt = g.ap.state.pos_ned_m - p0, g.fleet.t_s - t0
    assert d[0] == pytest.approx(2.0 * dt, rel=0.02)
    assert d[1] == pytest.approx(-1.0 * dt, rel=0.02)
    assert abs(d[2]) < 0.2
    # what the ground station sees agrees with the truth
    lp = g.messages("LOCAL_POSITION_NED")[-1]
    assert lp.vx == pytest.approx(2.0, abs=0.05) and lp.vy == pytest.approx(-1.0, abs=0.05)
    gp = g.messages("GLOBAL_POSITION_INT")[-1]
    assert gp.vx == pytest.approx(200, abs=5) and gp.vy == pytest.approx(-100, abs=5)


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_offboard_position_setpoint_is_reached(profile):
    g = MemGcs.single(profile)
    g.arm_and_takeoff(5.0)
    if profile == "px4":
        g.setpoint(MASK_POS, pos=(10.0, -5.0, -8.0))
        assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
    g.fly_setpoints(20.0, MASK_POS, pos=(10.0, -5.0, -8.0), yaw=math.pi / 2)
    p = g.ap.state.pos_ned_m
    assert np.allclose(p, (10.0, -5.0, -8.0), atol=0.1)
    assert g.ap.state.yaw_rad == pytest.approx(math.pi / 2, abs=0.05)
    # position + velocity feed-forward (MAVSDK set_position_velocity_ned)
    g.fly_setpoints(3.0, MASK_POS_VEL, pos=(12.0, -5.0, -8.0), vel=(0.0, 0.0, 0.0))
    assert np.allclose(g.ap.state.pos_ned_m, (12.0, -5.0, -8.0), atol=0.3)


def test_px4_offboard_loss_holds_after_com_of_loss_t():
    g = MemGcs.single("px4")
    g.arm_and_takeoff(5.0)
    g.setpoint(MASK_VEL, vel=(3.0, 0.0, 0.0))
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
    g.fly_setpoints(3.0, MASK_VEL, vel=(3.0, 0.0, 0.0))
    t_last = g.fleet.t_s
    assert g.ap.mode is FlightMode.OFFBOARD
    g.run(0.9)
    assert g.ap.mode is FlightMode.OFFBOARD  # COM_OF_LOSS_T = 1 s not yet over
    g.run(0.3)
    assert g.ap.mode is FlightMode.HOLD and g.ap.stats["failsafe_offboard_loss"] == 1
    texts = [m.text for m in g.messages("STATUSTEXT", since=t_last)]
    assert any("offboard lost" in t for t in texts)
    g.run(8.0)
    v = g.ap.state.vel_ned_mps
    assert math.hypot(v[0], v[1]) < 0.05 and abs(g.ap.state.alt_m - 5.0) < 0.3
    hb = g.messages("HEARTBEAT")[-1]
    assert hb.custom_mode == (4 << 16) | (3 << 24)
    # OFFBOARD is refused without a fresh stream
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_DENIED


def test_px4_offboard_loss_action_land_when_configured():
    g = MemGcs.single("px4")
    g.send("PARAM_SET", target_system=1, target_component=1, param_id=b"COM_OBL_RC_ACT",
           param_value=float(np.frombuffer(np.int32(4).tobytes(), np.float32)[0]),
           param_type=mav.MAV_PARAM_TYPE_INT32)
    g.run(0.1)
    assert g.ap.param("COM_OBL_RC_ACT") == 4
    g.arm_and_takeoff(5.0)
    g.setpoint(MASK_VEL, vel=(1.0, 0.0, 0.0))
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
    g.fly_setpoints(1.0, MASK_VEL, vel=(1.0, 0.0, 0.0))
    g.run(2.0)
    assert g.ap.mode is FlightMode.LAND


def test_ardupilot_guided_velocity_times_out_after_3_s_and_stays_guided():
    g = MemGcs.single("ardupilot")
    g.arm_and_takeoff(5.0)
    g.fly_setpoints(3.0, MASK_VEL, vel=(2.0, 0.0, 0.0))
    g.run(2.9)
    assert g.ap.state.vel_ned_mps[0] == pytest.approx(2.0, abs=0.05)  # still flying the target
    g.run(0.3)
    assert g.ap.stats["failsafe_guided_velocity_timeout"] == 1
    g.run(6.0)
    assert abs(g.ap.state.vel_ned_mps[0]) < 0.05
    assert g.ap.mode is FlightMode.OFFBOARD
    assert g.messages("HEARTBEAT")[-1].custom_mode == 4  # GUIDED
    # a position target does not time out
    g.fly_setpoints(0.5, MASK_POS, pos=(0.0, 30.0, -5.0))
    g.run(25.0)
    assert np.allclose(g.ap.state.pos_ned_m, (0.0, 30.0, -5.0), atol=0.2)


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_land_then_auto_disarm(profile):
    g = MemGcs.single(profile)
    g.arm_and_takeoff(4.0)
    assert g.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, NAN) == mav.MAV_RESULT_ACCEPTED
    g.run(25.0)
    assert g.ap.state.on_ground and not g.ap.armed
    es = g.messages("EXTENDED_SYS_STATE")[-1]
    assert es.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert not g.messages("HEARTBEAT")[-1].base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_rtl_returns_home_and_lands():
    g = MemGcs.single("px4")
    g.arm_and_takeoff(5.0)
    g.setpoint(MASK_POS, pos=(20.0, 10.0, -5.0))
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
    g.fly_setpoints(10.0, MASK_POS, pos=(20.0, 10.0, -5.0))
    assert g.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mav.MAV_RESULT_ACCEPTED
    g.run(80.0)
    p = g.ap.state.pos_ned_m
    assert math.hypot(p[0], p[1]) < 1.5 and g.ap.state.on_ground and not g.ap.armed


def test_px4_preflight_auto_disarm_when_no_takeoff():
    g = MemGcs.single("px4")
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    g.run(9.5)
    assert g.ap.armed
    g.run(1.0)
    assert not g.ap.armed  # COM_DISARM_PRFLT = 10 s


def test_airborne_fixed_wings_spawn_cruising_and_loiter_on_hold():
    home = GeoPoint(30.0, 120.0, 50.0)
    specs = tuple(
        VehicleSpec(profile=PX4, limits=dyn.VehicleLimits.fixed_wing(), home=home,
                    pos_ned_m=(0.0, 60.0 * i, -100.0), vel_ned_mps=(27.5, 0.0, 0.0), airborne=True)
        for i in range(2))
    g = MemGcs(FleetConfig(vehicles=specs))
    g.run(1.0)
    for i in range(2):
        gp = [m for (_, j, lk, m) in g.log if j == i and m.get_type() == "GLOBAL_POSITION_INT"][-1]
        # HOLD is a loiter, so the heading starts turning at once; the speed does not change
        assert math.hypot(gp.vx, gp.vy) == pytest.approx(2750, abs=30)
        assert gp.relative_alt == pytest.approx(100000, abs=300)
        hb = [m for (_, j, lk, m) in g.log if j == i and m.get_type() == "HEARTBEAT"][-1]
        assert hb.type == mav.MAV_TYPE_FIXED_WING and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        vfr = [m for (_, j, lk, m) in g.log if j == i and m.get_type() == "VFR_HUD"][-1]
        assert vfr.airspeed == pytest.approx(27.5, abs=0.5)
    # the two vehicles share one home: 60 m apart in the shared frame
    gps = [[m for (_, j, lk, m) in g.log if j == i and m.get_type() == "GLOBAL_POSITION_INT"][-1]
           for i in range(2)]
    ned = [geodetic_to_ned_m(m.lat / 1e7, m.lon / 1e7, m.alt / 1e3, home) for m in gps]
    assert np.linalg.norm(ned[1] - ned[0]) == pytest.approx(60.0, abs=0.2)
    # hold = loiter: a fixed-wing never stops
    g.run(60.0)
    for ap in g.fleet.vehicles:
        assert math.hypot(*ap.state.vel_ned_mps[:2]) > ap.limits.min_speed_mps - 0.5
        assert ap.state.alt_m == pytest.approx(100.0, abs=5.0)


def test_supersonic_missiles_at_15_km():
    lim = dyn.VehicleLimits.supersonic_missile()
    specs = tuple(
        VehicleSpec(profile="px4", limits=lim, home=DEFAULT_HOME,
                    pos_ned_m=(0.0, 500.0 * i, -15000.0), airborne=True, mode=FlightMode.HOLD)
        for i in range(6))
    g = MemGcs(FleetConfig(vehicles=specs))
    g.run(2.0)
    lp = [m for (_, j, lk, m) in g.log if j == 5 and m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert math.hypot(lp.vx, lp.vy) == pytest.approx(lim.cruise_speed_mps, rel=0.01)
    assert lp.z == pytest.approx(-15000.0, abs=20.0)
    # GLOBAL_POSITION_INT carries int16 cm/s: it saturates at 327.67 m/s instead of wrapping
    gp = [m for (_, j, lk, m) in g.log if j == 5 and m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert max(abs(gp.vx), abs(gp.vy)) == 32767 or math.hypot(gp.vx, gp.vy) > 32000
    assert gp.relative_alt == pytest.approx(15_000_000, abs=20_000)


def test_fast_geodetic_matches_frames_to_a_millimetre():
    rng = np.random.default_rng(3)
    for origin in (DEFAULT_HOME, GeoPoint(-33.9, 151.2, 10.0), GeoPoint(69.6, 18.9, 300.0)):
        fg = FastGeodetic(origin)
        for ned in rng.uniform(-20000, 20000, size=(30, 3)):
            lat, lon, alt = fg.to_geodetic(*ned)
            ref = ned_to_geodetic(ned, origin)
            back = geodetic_to_ned_m(lat, lon, alt, origin)
            assert np.allclose(back, ned, atol=1e-3)
            assert abs(alt - ref.alt_m) < 1e-3


def test_global_int_setpoint_is_converted_through_the_home_frame():
    g = MemGcs.single("px4")
    g.arm_and_takeoff(5.0)
    home = g.ap.home
    target = ned_to_geodetic((15.0, 5.0, -10.0), home)
    for _ in range(int(20 * 20)):
        g.send("SET_POSITION_TARGET_GLOBAL_INT", link="api", time_boot_ms=0, target_system=1,
               target_component=1, coordinate_frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
               type_mask=MASK_POS, lat_int=round(target.lat_deg * 1e7), lon_int=round(target.lon_deg * 1e7),
               alt=10.0, vx=0, vy=0, vz=0, afx=0, afy=0, afz=0, yaw=0, yaw_rate=0)
        if g.ap.mode is not FlightMode.OFFBOARD:
            assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
        g.run(0.05)
    assert np.allclose(g.ap.state.pos_ned_m, (15.0, 5.0, -10.0), atol=0.1)


def test_body_frame_velocity_is_rotated_by_yaw():
    g = MemGcs.single("px4")
    g.arm_and_takeoff(5.0)
    g.setpoint(MASK_POS, pos=(0.0, 0.0, -5.0), yaw=math.pi / 2)  # face east
    assert g.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
    g.fly_setpoints(5.0, MASK_POS, pos=(0.0, 0.0, -5.0), yaw=math.pi / 2)
    p0 = g.ap.state.pos_ned_m.copy()
    mask = MASK_VEL | (1 << 10)  # ignore yaw too
    g.fly_setpoints(4.0, mask, vel=(1.5, 0.0, 0.0), frame=mav.MAV_FRAME_BODY_NED)
    d = g.ap.state.pos_ned_m - p0
    assert d[1] > 4.0 and abs(d[0]) < 0.3  # forward = east


def test_configuration_errors_name_the_key():
    with pytest.raises(AutopilotError, match="mode"):
        VehicleSpec(profile="ardupilot", limits=dyn.VehicleLimits.fixed_wing(), home=DEFAULT_HOME,
                    mode=FlightMode.BRAKE)
    with pytest.raises(AutopilotError, match="initial state"):
        VehicleSpec(profile="px4", limits=dyn.VehicleLimits.multirotor(), home=DEFAULT_HOME,
                    pos_ned_m=(0, 0, -10))  # in the air but not airborne
    with pytest.raises(AutopilotError, match="telemetry_hz"):
        VehicleSpec(profile="px4", limits=dyn.VehicleLimits.multirotor(), home=DEFAULT_HOME,
                    telemetry_hz={"NOPE": 1.0})
    with pytest.raises(FleetConfigError, match="tick_hz"):
        FleetConfig.uniform(1, tick_hz=33.0)
    with pytest.raises(FleetConfigError, match="ports.host"):
        PortConfig(host="0.0.0.0")
    with pytest.raises(FleetConfigError, match="faults"):
        FleetConfig.uniform(2, faults={5: None})
    with pytest.raises(FleetConfigError, match="collides"):
        FleetConfig.uniform(3, ports=PortConfig(gcs_local_base=14000, api_local_base=14001))
    with pytest.raises(Exception, match="profile"):
        FleetConfig.uniform(1, profile="inav")


def test_lockstep_is_deterministic_for_a_seed():
    def flight(seed):
        noise = dyn.NoiseConfig(position_sigma_m=0.5, gps_sigma_m=0.3)
        g = MemGcs(FleetConfig.uniform(2, "px4", noise=noise, airborne_alt_m=20.0, seed=seed))
        g.run(5.0)
        return [(m.lat, m.lon) for m in g.messages("GLOBAL_POSITION_INT")]
    assert flight(1) == flight(1)
    assert flight(1) != flight(2)


def test_cli_rejects_bad_arguments_naming_the_key(capsys):
    from sitl_harness.cli import main
    assert main(["--count", "0"]) == 2
    assert "count" in capsys.readouterr().err
    assert main(["--count", "12"]) == 2  # api remote ports would run into the gcs port 14550
    assert "api_remote_base" in capsys.readouterr().err
    assert main(["--loss", "1.5"]) == 2
    assert "loss" in capsys.readouterr().err


def test_cli_runs_for_a_duration_and_prints_parsable_endpoints(capsys):
    from sitl_harness.cli import main
    from sitl_harness.fleet import free_udp_ports
    g, a = free_udp_ports(2)
    rc = main(["--count", "2", "--speedup", "20", "--duration", "2", "--gcs-port", str(g),
               "--gcs-local-base", "0", "--api-local-base", "0", "--api-remote-base", str(a)])
    out = capsys.readouterr().out.splitlines()
    assert rc == 0 and out[-1] == "SITL_STOPPED"
    eps = [dict(kv.split("=", 1) for kv in ln.split()[1:]) for ln in out if ln.startswith("SITL_ENDPOINT")]
    assert [(e["sysid"], e["link"]) for e in eps] == [("1", "gcs"), ("1", "api"), ("2", "gcs"), ("2", "api")]
    assert all(e["listen"].startswith("127.0.0.1:") for e in eps)
    assert eps[3]["send_to"] == f"127.0.0.1:{a + 1}"
    stats = [ln for ln in out if ln.startswith("SITL_STATS")]
    assert [ln.split()[1] for ln in stats] == ["sysid=1", "sysid=2"]
    assert float(stats[0].split()[2].split("=")[1]) == pytest.approx(2.0, abs=0.06)


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_fixed_wing_takes_off_loiters_and_lands(profile):
    g = MemGcs.single(profile, "fixed-wing")
    assert g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    alt = (g.ap.home.alt_m + 40.0) if profile == "px4" else 40.0  # PX4 param7 is AMSL
    assert g.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, alt) == mav.MAV_RESULT_ACCEPTED
    assert g.messages("HEARTBEAT")[-1].custom_mode == ((4 << 16) | (2 << 24) if profile == "px4" else 13)
    g.run(30.0)
    assert g.ap.mode is FlightMode.HOLD and g.ap.state.alt_m == pytest.approx(40.0, abs=0.3)
    g.run(30.0)
    v = g.ap.state.vel_ned_mps
    assert math.hypot(v[0], v[1]) == pytest.approx(g.ap.limits.cruise_speed_mps, abs=0.5)  # loiters
    assert g.ap.state.alt_m == pytest.approx(40.0, abs=0.5)
    assert g.command(mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    g.run(60.0)
    assert g.ap.state.on_ground and not g.ap.armed


def test_fixed_wing_pair_spawned_in_offboard_flies_the_formation_setpoints():
    """The paper's outfield setup: two fixed-wings 60 m apart at 27.5 m/s, driven by
    velocity-only setpoints: the lenient simulator (a real fixed-wing ignores them; the
    strict default is tested in test_strict.py)."""
    home = GeoPoint(30.0, 120.0, 50.0)
    specs = tuple(
        VehicleSpec(profile=prof, limits=dyn.VehicleLimits.fixed_wing(), home=home,
                    pos_ned_m=(0.0, 60.0 * i, -120.0), vel_ned_mps=(27.5, 0.0, 0.0),
                    airborne=True, mode=FlightMode.OFFBOARD, strict=False)
        for i, prof in enumerate(("px4", "ardupilot")))
    g = MemGcs(FleetConfig(vehicles=specs, seed=3))
    assert [ap.mode for ap in g.fleet.vehicles] == [FlightMode.OFFBOARD] * 2
    for _ in range(20 * 20):  # 20 s of velocity setpoints at 20 Hz to both
        for i in range(2):
            g.setpoint(MASK_VEL, vel=(27.5, 0.0, 0.0), instance=i)
        g.run(0.05)
    a, b = (ap.state for ap in g.fleet.vehicles)
    assert a.pos_ned_m[0] == pytest.approx(27.5 * g.fleet.t_s, rel=0.01)
    assert b.pos_ned_m[1] - a.pos_ned_m[1] == pytest.approx(60.0, abs=0.5)
    assert abs(a.pos_ned_m[0] - b.pos_ned_m[0]) < 0.5
    assert [ap.mode for ap in g.fleet.vehicles] == [FlightMode.OFFBOARD] * 2
    hb = [[m for (_, j, lk, m) in g.log if j == i and m.get_type() == "HEARTBEAT"][-1] for i in range(2)]
    assert hb[0].custom_mode == 6 << 16 and hb[1].custom_mode == 15  # OFFBOARD, ArduPlane GUIDED


def test_configured_telemetry_rates_are_whole_ticks_and_are_honoured():
    with pytest.raises(FleetConfigError, match=r"vehicles\[0\].telemetry_hz.GLOBAL_POSITION_INT"):
        FleetConfig.uniform(1, telemetry_hz={"GLOBAL_POSITION_INT": 3.0})
    with pytest.raises(FleetConfigError, match="whole number of ticks"):
        FleetConfig.uniform(1, telemetry_hz={"ATTITUDE": 50.0})  # faster than the 20 Hz tick
    g = MemGcs(FleetConfig.uniform(1, telemetry_hz={"GLOBAL_POSITION_INT": 20.0, "ATTITUDE": 0.0,
                                                    "ATTITUDE_QUATERNION": 4.0}))
    g.run(5.0)
    n = len(g.messages("GLOBAL_POSITION_INT", since=0.0))
    assert abs(n - 100) <= 1
    assert not g.messages("ATTITUDE") and abs(len(g.messages("ATTITUDE_QUATERNION", since=0.0)) - 20) <= 1


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_do_reposition_flies_to_a_global_point_and_holds(profile):
    g = MemGcs.single(profile)
    g.arm_and_takeoff(5.0)
    target = ned_to_geodetic((25.0, -10.0, -12.0), g.ap.home)
    g.send("COMMAND_INT", target_system=1, target_component=1, frame=mav.MAV_FRAME_GLOBAL_INT,
           command=mav.MAV_CMD_DO_REPOSITION, current=0, autocontinue=0, param1=-1, param2=1,
           param3=0, param4=NAN, x=round(target.lat_deg * 1e7), y=round(target.lon_deg * 1e7),
           z=target.alt_m)
    acks = [m for m in g.run(0.1) if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [mav.MAV_RESULT_ACCEPTED]
    g.run(30.0)
    assert np.allclose(g.ap.state.pos_ned_m, (25.0, -10.0, -12.0), atol=0.1)
    assert g.ap.mode is (FlightMode.HOLD if profile == "px4" else FlightMode.OFFBOARD)
    # COMMAND_LONG carries degrees in float32 (about half a metre of resolution)
    t2 = ned_to_geodetic((0.0, 0.0, -6.0), g.ap.home)
    assert g.command(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, t2.lat_deg, t2.lon_deg,
                     t2.alt_m) == mav.MAV_RESULT_ACCEPTED
    g.run(30.0)
    assert np.allclose(g.ap.state.pos_ned_m, (0.0, 0.0, -6.0), atol=0.6)
    assert g.command(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, NAN, 8.0, 500.0) == mav.MAV_RESULT_DENIED
