"""MAVSDK (the C++ library behind the ``mavsdk`` 4.x binding, in this process) flies the
simulated vehicles over real UDP on loopback, in real time with a small speedup."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import pytest

from fcfca_uav.mavlink.frames import geodetic_to_ned_m, ned_to_geodetic
from sitl_harness.fleet import Fleet, FleetConfig, PortConfig, free_udp_ports

from mavsdk import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
from mavsdk.plugins.action.action import Action
from mavsdk.plugins.offboard.offboard import Offboard, PositionNedYaw, VelocityNedYaw
from mavsdk.plugins.telemetry.telemetry import FlightMode, Telemetry

pytestmark = pytest.mark.e2e

SPEEDUP = 4.0


def ned_of(tel) -> tuple[float, float, float]:
    q = tel.position_velocity_ned().position
    return (q.north_m, q.east_m, q.down_m)


def wait_for(pred, timeout_s: float, what: str, *, fleet: Fleet):
    """``pred()`` within ``timeout_s`` x SPEEDUP simulated seconds, on the fleet's clock (a
    starved machine flies slower than SPEEDUP: the wait stretches with it). The wall
    ceiling, ten times the nominal one, is a safety net against a stopped fleet."""
    t_end_sim = fleet.t_s + timeout_s * SPEEDUP
    ceiling = time.monotonic() + 10.0 * timeout_s + 10.0
    while fleet.t_s < t_end_sim and time.monotonic() < ceiling:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    v = pred()
    if v:
        return v
    raise AssertionError(f"timed out after {timeout_s * SPEEDUP:g} simulated s waiting for {what} "
                         f"(fleet at {fleet.achieved_speedup():.2f}x)")


def sleep_sim(fleet: Fleet, sim_s: float) -> None:
    """Wait until the fleet has flown ``sim_s`` more simulated seconds."""
    end = fleet.t_s + sim_s
    ceiling = time.monotonic() + 10.0 * sim_s / SPEEDUP + 10.0
    while fleet.t_s < end:
        assert time.monotonic() < ceiling, f"the fleet did not fly {sim_s} s"
        time.sleep(0.01)


class Rig:
    """A fleet in a background thread and a MAVSDK listening on the vehicles' gcs port."""

    def __init__(self, count: int, profile: str) -> None:
        (gport,) = free_udp_ports(1)
        cfg = FleetConfig.uniform(count, profile, seed=11, ports=PortConfig(
            gcs_local_base=0, api_local_base=0, gcs_remote_port=gport, api_remote_base=0))
        if profile == "ardupilot":
            # MAVSDK asks ArduPilot for no streams, and a fresh ArduPilot (strict, the
            # default) sends only HEARTBEAT until asked: with MAVSDK an operator sets the
            # link's MAVn_* stream rates, which the lenient simulator stands for
            cfg = lenient(cfg)
        self.fleet = Fleet(cfg)
        self.fleet.start_background(SPEEDUP)
        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self.mavsdk.add_any_connection_with_handle(f"udpin://127.0.0.1:{gport}")

    def systems(self, n: int):
        systems = wait_for(lambda: (s := self.mavsdk.get_systems()) and len(s) >= n and s,
                           10.0, f"{n} systems", fleet=self.fleet)
        return sorted(systems, key=lambda s: s.get_system_id())

    def close(self) -> None:
        self.mavsdk.destroy()
        self.fleet.close()


def lenient(cfg: FleetConfig) -> FleetConfig:
    return replace(cfg, vehicles=tuple(replace(v, strict=False) for v in cfg.vehicles))


@pytest.fixture
def rig_factory():
    rigs = []

    def make(count, profile):
        r = Rig(count, profile)
        rigs.append(r)
        return r
    yield make
    for r in rigs:
        r.close()


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_mavsdk_full_flight(rig_factory, profile):
    rig = rig_factory(1, profile)
    (system,) = rig.systems(1)
    assert system.get_system_id() == 1
    # MAVSDK reports GENERIC/UNKNOWN until it has processed a HEARTBEAT of the autopilot
    expected = Autopilot.PX4 if profile == "px4" else Autopilot.ARDUPILOT
    wait_for(lambda: system.autopilot_type() == expected, 5.0, f"autopilot type {expected.name}", fleet=rig.fleet)
    wait_for(lambda: system.vehicle_type() == Vehicle.MULTICOPTER, 5.0, "vehicle type", fleet=rig.fleet)
    tel, act, off = Telemetry(system), Action(system), Offboard(system)
    ap = rig.fleet.vehicles[0]

    # telemetry: position, velocity, armed, mode, health
    h = wait_for(lambda: (x := tel.health()).is_armable and x.is_home_position_ok and x, 10.0, "health", fleet=rig.fleet)
    assert h.is_global_position_ok and h.is_local_position_ok and h.is_gyrometer_calibration_ok
    pos = wait_for(lambda: math.isfinite((p := tel.position()).latitude_deg) and p, 5.0, "position", fleet=rig.fleet)
    assert pos.latitude_deg == pytest.approx(ap.home.lat_deg, abs=1e-6)
    assert pos.longitude_deg == pytest.approx(ap.home.lon_deg, abs=1e-6)
    assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.05)
    v = tel.velocity_ned()
    assert abs(v.north_m_s) + abs(v.east_m_s) + abs(v.down_m_s) < 0.05
    assert tel.armed() is False
    assert tel.flight_mode() == FlightMode.HOLD

    # arm and take off (PX4: MAVSDK writes MIS_TAKEOFF_ALT through the parameter protocol)
    act.set_takeoff_altitude(5.0)
    if profile == "px4":
        assert ap.param("MIS_TAKEOFF_ALT") == 5.0
    act.arm()
    wait_for(tel.armed, 3.0, "armed telemetry", fleet=rig.fleet)
    act.takeoff()
    wait_for(lambda: tel.position().relative_altitude_m > 4.8, 10.0, "takeoff to 5 m", fleet=rig.fleet)
    wait_for(lambda: tel.flight_mode() in (FlightMode.HOLD, FlightMode.OFFBOARD), 5.0, "post-takeoff mode", fleet=rig.fleet)

    # offboard with a velocity setpoint: north 1.5 m/s, east -0.5 m/s
    off.set_velocity_ned(VelocityNedYaw(1.5, -0.5, 0.0, 0.0))
    off.start()
    wait_for(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 3.0, "OFFBOARD mode", fleet=rig.fleet)
    wait_for(lambda: tel.velocity_ned().north_m_s > 1.45, 5.0, "velocity reached", fleet=rig.fleet)
    p0, t0 = tel.position_velocity_ned().position, rig.fleet.t_s
    sleep_sim(rig.fleet, 5.0)  # 5 s of simulated flight
    p1, t1 = tel.position_velocity_ned().position, rig.fleet.t_s
    dt = t1 - t0
    assert dt > 3.0
    assert (p1.north_m - p0.north_m) == pytest.approx(1.5 * dt, rel=0.1, abs=0.3)
    assert (p1.east_m - p0.east_m) == pytest.approx(-0.5 * dt, rel=0.1, abs=0.3)
    assert abs(p1.down_m - p0.down_m) < 0.3

    # offboard with a position setpoint
    target = (p1.north_m + 6.0, p1.east_m + 4.0, -8.0)
    off.set_position_ned(PositionNedYaw(*target, 90.0))
    wait_for(lambda: math.dist(ned_of(tel), target) < 0.3, 15.0, "position target", fleet=rig.fleet)
    assert tel.attitude_euler().yaw_deg == pytest.approx(90.0, abs=3.0)
    gp = tel.position()
    ned = geodetic_to_ned_m(gp.latitude_deg, gp.longitude_deg, gp.absolute_altitude_m, ap.home)
    assert math.dist(ned, target) < 0.5  # the global position says the same

    # offboard stop -> hold, the vehicle stops
    off.stop()
    wait_for(lambda: tel.flight_mode() == FlightMode.HOLD, 3.0, "HOLD after offboard stop", fleet=rig.fleet)
    wait_for(lambda: math.hypot(tel.velocity_ned().north_m_s, tel.velocity_ned().east_m_s) < 0.1,
             5.0, "stopped", fleet=rig.fleet)

    # goto_location (MAV_CMD_DO_REPOSITION): 8 m north of here, 6 m above home
    here = tel.position_velocity_ned().position
    goal_ned = (here.north_m + 8.0, here.east_m, -6.0)
    goal = ned_to_geodetic(goal_ned, ap.home)
    act.goto_location(goal.lat_deg, goal.lon_deg, goal.alt_m, 0.0)
    wait_for(lambda: math.dist(ned_of(tel), goal_ned) < 0.5, 15.0, "goto_location", fleet=rig.fleet)

    # land -> disarmed on the ground
    act.land()
    wait_for(lambda: tel.flight_mode() == FlightMode.LAND, 3.0, "LAND mode", fleet=rig.fleet)
    wait_for(lambda: not tel.armed(), 20.0, "disarmed after landing", fleet=rig.fleet)
    assert tel.position().relative_altitude_m == pytest.approx(0.0, abs=0.05)
    assert ap.stats["rx_handler_errors"] == 0


def test_mavsdk_three_vehicles_with_distinct_sysids(rig_factory):
    rig = rig_factory(3, "px4")
    systems = rig.systems(3)
    assert [s.get_system_id() for s in systems] == [1, 2, 3]
    tels = [Telemetry(s) for s in systems]
    positions = [wait_for(lambda t=t: math.isfinite((p := t.position()).latitude_deg) and p, 5.0, "position", fleet=rig.fleet)
                 for t in tels]
    home0 = rig.fleet.vehicles[0].home
    easts = [geodetic_to_ned_m(p.latitude_deg, p.longitude_deg, p.absolute_altitude_m, home0)[1]
             for p in positions]
    assert easts == pytest.approx([0.0, 5.0, 10.0], abs=0.05)  # spawned 5 m apart
    Action(systems[1]).arm()  # only vehicle 2
    wait_for(tels[1].armed, 3.0, "vehicle 2 armed", fleet=rig.fleet)
    sleep_sim(rig.fleet, 2.0)
    assert [t.armed() for t in tels] == [False, True, False]
    assert [ap.armed for ap in rig.fleet.vehicles] == [False, True, False]


def test_mavsdk_airborne_fixed_wing_offboard():
    """A PX4 fixed-wing spawned cruising: MAVSDK sees it armed in the air, then turns it east
    with velocity-only offboard setpoints: the lenient simulator (real PX4 fixed-wing
    offboard ignores them, as the strict default does: tests/sitl/test_strict.py)."""
    (gport,) = free_udp_ports(1)
    cfg = lenient(FleetConfig.uniform(1, "px4", "fixed-wing", airborne_alt_m=100.0, seed=2, ports=PortConfig(
        gcs_local_base=0, api_local_base=0, gcs_remote_port=gport, api_remote_base=0)))
    fleet = Fleet(cfg)
    fleet.start_background(SPEEDUP)
    with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
        try:
            m.add_any_connection_with_handle(f"udpin://127.0.0.1:{gport}")
            system = wait_for(lambda: (s := m.get_systems()) and s[0], 10.0, "system", fleet=fleet)
            wait_for(lambda: system.vehicle_type() == Vehicle.FIXED_WING, 5.0, "fixed-wing type", fleet=fleet)
            tel, off = Telemetry(system), Offboard(system)
            wait_for(tel.armed, 5.0, "armed", fleet=fleet)
            wait_for(tel.in_air, 5.0, "in air", fleet=fleet)
            assert tel.flight_mode() == FlightMode.HOLD
            v = tel.velocity_ned()
            assert math.hypot(v.north_m_s, v.east_m_s) == pytest.approx(27.5, abs=0.5)
            off.set_velocity_ned(VelocityNedYaw(0.0, 27.5, 0.0, 0.0))
            off.start()
            wait_for(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 3.0, "OFFBOARD", fleet=fleet)
            wait_for(lambda: (q := tel.velocity_ned()).east_m_s > 27.0 and abs(q.north_m_s) < 1.0,
                     15.0, "flying east at 27.5 m/s", fleet=fleet)
            assert tel.position().relative_altitude_m == pytest.approx(100.0, abs=3.0)
            off.stop()
        finally:
            m.destroy()
            fleet.close()
