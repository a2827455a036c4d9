"""ArduPlane SITL (ArduPilot's own flight code): readiness from boot to airborne in
GUIDED through its TAKEOFF mode; then what ArduPlane does with a velocity-only
SET_POSITION_TARGET_LOCAL_NED (nothing: measured) and how it follows the ArduPlane
strategy's course/speed/altitude commands, from its own GLOBAL_POSITION_INT and VFR_HUD."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from aploop import ApLoop, fly, latest
from conftest import binaries_or_skip, report, running, speedup

from fcfca_uav.companion.readiness import DEFAULT_TELEMETRY, Readiness, ReadinessConfig, State
from fcfca_uav.mavlink import setpoints as sp
from fcfca_uav.mavlink.codec import build, mav
from sitl_harness.ardupilot_sitl import Airframe, InstanceSpec, free_instances

pytestmark = [pytest.mark.e2e, pytest.mark.ardupilot]

TAKEOFF_ALT_M = 40.0
TELEMETRY = {n.name for n in DEFAULT_TELEMETRY}
LOITER_RAD_M = 80.0      # WP_LOITER_RAD in ArduPilot's plane.parm


@pytest.fixture(scope="module")
def plane():
    binaries_or_skip()
    k = speedup("plane", 4.0)
    lp = ApLoop(sysid=2, speedup=k)
    (inst,) = free_instances(1, start=30)
    spec = InstanceSpec(Airframe.PLANE, inst, sysid=2, serial0_udp_port=lp.port, speedup=k)
    try:
        with running([spec]) as fleet:
            lp.first_contact(60 * k, "ArduPlane SITL")
            before = {}
            for smp in lp.log:
                before[smp.msg.get_type()] = before.get(smp.msg.get_type(), 0) + 1 / 5.0   # Hz over 5 s
            r = Readiness(ReadinessConfig(vehicle="vehicle 1", takeoff_alt_m=TAKEOFF_ALT_M))
            events = []
            t_req = lp.now_s()
            lp.drive(r, lambda: r.state is State.READY, timeout_s=180,
                     on_tick=lambda: events.extend(r.take_events()))
            yield SimpleNamespace(lp=lp, r=r, events=events, before=before, t_req=t_req, fleet=fleet, speedup=k)
    finally:
        lp.close()


def _hb(lp):
    return [s.msg for s in lp.of_type("HEARTBEAT") if s.msg.get_srcComponent() == 1][-1]


def _ne(m, origin):
    """North/east metres of a GLOBAL_POSITION_INT from ``origin`` (lat, lon degE7), flat earth."""
    k = 0.011131884502145034
    return np.array([(m.lat - origin[0]) * k, (m.lon - origin[1]) * k * math.cos(math.radians(origin[0] / 1e7))])


def test_readiness_takes_a_fresh_arduplane_through_takeoff_mode_to_guided(plane):
    lp, r, ev = plane.lp, plane.r, plane.events
    # unlike ArduCopter (nothing), ArduPlane SITL streams about 0.6 Hz of each unasked;
    # what the companion needs arrives at its rate only after the request
    for name in TELEMETRY:
        asked = next(n.rate_hz for n in DEFAULT_TELEMETRY if n.name == name)
        assert plane.before.get(name, 0.0) < 0.25 * asked, (name, plane.before)
        assert r.stream_rate_hz(name, lp.now_s()) >= 0.6 * asked, name
    t_armed = next(s.t_s for s in lp.of_type("HEARTBEAT") if s.msg.get_srcComponent() == 1
                   and s.msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    arm_texts = [e for e in ev if e.kind == "autopilot_text" and e.details["autopilot_text"].startswith(
        ("Arm:", "PreArm:")) and e.t_s < t_armed]
    assert arm_texts and all(e.text.startswith("vehicle 1: ") for e in arm_texts)
    modes_seen = [s.msg.custom_mode for s in lp.of_type("HEARTBEAT") if s.msg.get_srcComponent() == 1]
    assert 13 in modes_seen                                  # through TAKEOFF
    hb = _hb(lp)
    assert hb.custom_mode == 15 and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED   # GUIDED, armed
    rel = latest(lp, "GLOBAL_POSITION_INT").relative_alt / 1000
    assert rel > TAKEOFF_ALT_M - 3.0
    t_ready = next(e.t_s for e in ev if e.kind == "ready")
    report("arduplane readiness", speedup=plane.speedup, clock_rate=round(lp.clock_rate(), 2),
           unasked_hz={n: round(plane.before.get(n, 0.0), 1) for n in sorted(TELEMETRY)},
           boot_to_armed_s=round(t_armed, 1), boot_to_ready_s=round(t_ready, 1),
           first_arm_text=repr(arm_texts[0].details["autopilot_text"]), rel_alt_m=round(rel, 1))


def test_arduplane_ignores_velocity_only_set_position_target(plane):
    lp, r = plane.lp, plane.r
    fly(lp, r, 10.0)                                         # settle into GUIDED's loiter
    g0 = latest(lp, "GLOBAL_POSITION_INT")
    origin = (g0.lat, g0.lon)
    t0 = lp.now_s()
    fly(lp, r, 20.0)                                         # 20 s of loiter, nothing sent
    idle = np.array([_ne(s.msg, origin) for s in lp.of_type("GLOBAL_POSITION_INT", since_s=t0)])
    t1 = lp.now_s()
    cmd = np.array([0.0, -20.0])                             # 20 m/s west: 400 m in 20 s if obeyed

    def step(now):
        return [build("SET_POSITION_TARGET_LOCAL_NED", time_boot_ms=int(now * 1000), target_system=2,
                      target_component=1, coordinate_frame=mav.MAV_FRAME_LOCAL_NED, type_mask=0x0DC7,
                      x=0.0, y=0.0, z=0.0, vx=float(cmd[0]), vy=float(cmd[1]), vz=0.0, afx=0.0, afy=0.0,
                      afz=0.0, yaw=0.0, yaw_rate=0.0)]

    fly(lp, r, 20.0, step)
    track = np.array([_ne(s.msg, origin) for s in lp.of_type("GLOBAL_POSITION_INT", since_s=t1)])
    vel = np.array([(s.msg.vx / 100, s.msg.vy / 100) for s in lp.of_type("GLOBAL_POSITION_INT", since_s=t1)])
    centre_idle, centre = idle.mean(axis=0), track.mean(axis=0)
    moved_along_cmd = float((centre - centre_idle) @ (cmd / np.linalg.norm(cmd)))
    mean_vel_along_cmd = float(vel.mean(axis=0) @ (cmd / np.linalg.norm(cmd)))
    radius = float(np.median(np.linalg.norm(track - centre, axis=1)))
    acks = [s for s in lp.of_type("COMMAND_ACK", since_s=t1)]
    texts = [s.msg.text for s in lp.of_type("STATUSTEXT", since_s=t1)]
    assert abs(moved_along_cmd) < 40.0                       # it kept loitering where it was
    assert abs(mean_vel_along_cmd) < 5.0                     # vs 20 m/s commanded
    assert radius < 2 * LOITER_RAD_M
    assert _hb(lp).custom_mode == 15
    assert not any("Change alt" in t for t in texts)
    report("arduplane velocity-only", speedup=plane.speedup, commanded_west_mps=20.0,
           loiter_centre_moved_west_m=round(moved_along_cmd, 1), mean_velocity_west_mps=round(mean_vel_along_cmd, 2),
           loiter_radius_m=round(radius, 1), acks=len(acks), texts=texts)


def test_arduplane_follows_course_speed_and_altitude_commands(plane):
    lp, r = plane.lp, plane.r
    lim = sp.AirframeLimits(max_speed_mps=28.0, min_speed_mps=14.0, max_accel_mps2=2.0, max_climb_mps=3.0,
                            lateral_accel_mps2=6.0)
    assert isinstance(sp.strategy_for(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_FIXED_WING, lim,
                                      target_system=2), sp.ArduPlaneGuided)
    results = {}
    t_first = lp.now_s()
    # legs 0 and 1: the commands alone (no pull onto the path: path_gain 0) -- the turn and
    # the airspeed ArduPlane flies for a course and a speed; leg 2: the strategy as the
    # companion uses it (path_gain 0.1), onto a path starting 60 m to the side
    legs = [(90.0, 18.0, 0.0, 0.0), (0.0, 24.0, 0.0, 0.0), (0.0, 22.0, 0.1, 60.0)]
    for leg, (course_deg, speed, gain, offset_m) in enumerate(legs):
        strat = sp.ArduPlaneGuided(lim, target_system=2, path_gain_per_s=gain)
        loc = latest(lp, "LOCAL_POSITION_NED")
        gpi = latest(lp, "GLOBAL_POSITION_INT")
        origin_amsl = gpi.alt / 1000 + loc.z
        v = speed * np.array([math.cos(math.radians(course_deg)), math.sin(math.radians(course_deg)), 0.0])
        t0 = lp.now_s()
        side = np.array([-math.sin(math.radians(course_deg)), math.cos(math.radians(course_deg)), 0.0])
        p0 = np.array([loc.x, loc.y, loc.z]) + offset_m * side
        asked = []                                            # (t, course deg, speed) commanded

        def step(now, p0=p0, v=v, t0=t0, origin_amsl=origin_amsl, asked=asked):
            lo = latest(lp, "LOCAL_POSITION_NED")
            vs = sp.VehicleState([lo.x, lo.y, lo.z], [lo.vx, lo.vy, lo.vz], origin_alt_amsl_m=origin_amsl)
            d = sp.Desired(v, p0 + v * (now - t0))
            asked.append((now, *strat.course_speed(d, vs)))
            return strat.commands(now, d, vs)

        fly(lp, r, 45.0, step)
        settle = t0 + 30.0

        def asked_at(t):
            return next(a for a in reversed(asked) if a[0] <= t)

        cog_err = np.array([((math.degrees(math.atan2(s.msg.vy, s.msg.vx)) - asked_at(s.t_s)[1] + 180.0) % 360.0)
                            - 180.0 for s in lp.of_type("LOCAL_POSITION_NED", since_s=settle)])
        as_err = np.array([s.msg.airspeed - asked_at(s.t_s)[2] for s in lp.of_type("VFR_HUD", since_s=settle)])
        yaw_rate_dps = max(abs(math.degrees(s.msg.yawspeed)) for s in lp.of_type("ATTITUDE", since_s=t0))
        t_turned = next((s.t_s - t0 for s in lp.of_type("LOCAL_POSITION_NED", since_s=t0)
                         if abs(((math.degrees(math.atan2(s.msg.vy, s.msg.vx)) - course_deg + 180) % 360) - 180)
                         < 10.0), math.inf)
        lo = latest(lp, "LOCAL_POSITION_NED")
        e = np.array([lo.x, lo.y]) - (p0 + v * (lp.now_s() - t0))[:2]
        u = v[:2] / speed
        cross_start = offset_m
        results[leg] = dict(course_deg=course_deg, speed_mps=speed, path_gain=gain, offset_m=offset_m,
                            cog_vs_command_median_deg=round(float(np.median(np.abs(cog_err))), 1),
                            airspeed_vs_command_median_mps=round(float(np.median(as_err)), 2),
                            within_10deg_of_course_after_s=round(t_turned, 1),
                            max_yaw_rate_dps=round(yaw_rate_dps, 1),
                            along_track_end_m=round(float(e @ u), 1),
                            cross_track_end_m=round(float(abs(e[0] * u[1] - e[1] * u[0])), 1),
                            below_path_alt_end_m=round(float(lo.z - p0[2]), 1))
        assert abs(np.median(as_err)) < 1.5, results[leg]
        assert abs(lo.z - p0[2]) < 15.0, results[leg]
        if gain == 0.0:
            assert np.median(np.abs(cog_err)) < 5.0, results[leg]
            assert t_turned < 30.0, results[leg]
        else:
            assert results[leg]["cross_track_end_m"] < 0.5 * cross_start, results[leg]
    acks = [s.msg for s in lp.of_type("COMMAND_ACK", since_s=t_first) if s.msg.command in (43000, 43001, 43002)]
    hbs = [(s.t_s, s.msg.custom_mode) for s in lp.of_type("HEARTBEAT", since_s=t_first - 5)
           if s.msg.get_srcComponent() == 1]
    # readiness stayed out of the way in flight: no mode, arm or take-off command
    assert not [m for t, m in lp.sent if t >= t_first and m.get_type() == "COMMAND_LONG" and m.command in (
        mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_TAKEOFF)]
    refused = [(round(s.t_s - t_first, 2), s.msg.command, s.msg.result,
                next((m for t, m in reversed(hbs) if t <= s.t_s), None))
               for s in lp.of_type("COMMAND_ACK", since_s=t_first) if s.msg.command in (43000, 43001, 43002)
               and s.msg.result != mav.MAV_RESULT_ACCEPTED]
    assert acks and not refused, (refused, len(acks), sorted({m for _, m in hbs}),
                                  [s.msg.text for s in lp.of_type("STATUSTEXT", since_s=t_first)])
    assert {a.command for a in acks} == {43000, 43001, 43002}
    report("arduplane course/speed/altitude", speedup=plane.speedup, clock_rate=round(lp.clock_rate(), 2),
           commands_acked=len(acks), **{f"leg{k}": v for k, v in results.items()})


def test_arduplane_after_the_companion_dies_keeps_the_last_course(plane):
    """What a dead companion leaves behind on ArduPlane: the GUIDED_CHANGE_HEADING target
    has no timeout in ArduPlane (``Plane::calc_nav_roll`` reads it while in GUIDED), so
    the plane flies the last course on, straight, until the pilot or a failsafe (fence,
    RC, GCS) acts. Measured here: 30 s with nothing sent after a north leg."""
    lp, r = plane.lp, plane.r
    lim = sp.AirframeLimits(max_speed_mps=28.0, min_speed_mps=14.0, max_accel_mps2=2.0, max_climb_mps=3.0,
                            lateral_accel_mps2=6.0)
    strat = sp.ArduPlaneGuided(lim, target_system=2, path_gain_per_s=0.0)
    loc = latest(lp, "LOCAL_POSITION_NED")
    oa = latest(lp, "GLOBAL_POSITION_INT").alt / 1000 + loc.z
    v = np.array([-20.0, 0.0, 0.0])                          # south at 20 m/s

    def step(now):
        lo = latest(lp, "LOCAL_POSITION_NED")
        return strat.commands(now, sp.Desired(v, [lo.x, lo.y, loc.z]),
                              sp.VehicleState([lo.x, lo.y, lo.z], [lo.vx, lo.vy, lo.vz], origin_alt_amsl_m=oa))

    fly(lp, r, 30.0, step)
    t_dead = lp.now_s()
    fly(lp, r, 30.0)
    cog = np.array([math.degrees(math.atan2(s.msg.vy, s.msg.vx)) % 360.0
                    for s in lp.of_type("LOCAL_POSITION_NED", since_s=t_dead)])
    a = latest(lp, "LOCAL_POSITION_NED")
    b = next(s.msg for s in lp.of_type("LOCAL_POSITION_NED", since_s=t_dead))
    run_m = math.hypot(a.x - b.x, a.y - b.y)
    assert _hb(lp).custom_mode == 15
    assert np.max(np.abs(((cog - 180.0 + 180.0) % 360.0) - 180.0)) < 10.0   # straight on, south
    assert run_m > 20.0 * 30.0 * 0.8
    report("arduplane dead companion", seconds=30, course_spread_deg=round(float(np.ptp(cog)), 1),
           straight_run_m=round(run_m, 1), mode="GUIDED")
