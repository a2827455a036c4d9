"""ArduCopter SITL (ArduPilot's own flight code): readiness from boot to airborne in
GUIDED, then the multirotor setpoint strategy flown for real, measured from the
vehicle's own LOCAL_POSITION_NED."""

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

TAKEOFF_ALT_M = 10.0
TELEMETRY = {n.name for n in DEFAULT_TELEMETRY}


@pytest.fixture(scope="module")
def copter():
    binaries_or_skip()
    k = speedup("copter", 2.0)
    lp = ApLoop(sysid=1, speedup=k)
    (inst,) = free_instances(1, start=20)
    spec = InstanceSpec(Airframe.COPTER, inst, sysid=1, serial0_udp_port=lp.port, speedup=k)
    try:
        with running([spec]) as fleet:
            # listen only (our HEARTBEAT, no request) for 5 s of autopilot time after its first HEARTBEAT
            lp.first_contact(60, "ArduCopter SITL")
            before = {s.msg.get_type() for s in lp.log}
            r = Readiness(ReadinessConfig(vehicle="vehicle 0", takeoff_alt_m=TAKEOFF_ALT_M))
            events = []
            t_req = lp.now_s()
            lp.drive(r, lambda: r.state is State.READY, timeout_s=180,
                     on_tick=lambda: events.extend(r.take_events()))
            yield SimpleNamespace(lp=lp, r=r, events=events, before=before, t_req=t_req, fleet=fleet,
                                  speedup=k)
    finally:
        lp.close()


def _armed_t(lp: ApLoop) -> float:
    return next(s.t_s for s in lp.of_type("HEARTBEAT") if s.msg.get_srcComponent() == 1
                and s.msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


def test_readiness_takes_a_fresh_arducopter_from_boot_to_airborne_in_guided(copter):
    lp, r, ev = copter.lp, copter.r, copter.events
    # ArduPilot's stream rates are 0 on a fresh vehicle: none of our telemetry came unasked
    assert copter.before & TELEMETRY == set(), copter.before
    assert "HEARTBEAT" in copter.before
    for name in TELEMETRY:
        first = lp.of_type(name)[0].t_s
        assert first > copter.t_req
        assert r.stream_rate_hz(name, lp.now_s()) >= 0.6 * next(n.rate_hz for n in DEFAULT_TELEMETRY
                                                               if n.name == name), name
    # the autopilot's pre-arm refusals were echoed, naming the vehicle, while it waited
    t_armed = _armed_t(lp)
    arm_texts = [e for e in ev if e.kind == "autopilot_text" and e.details["autopilot_text"].startswith(
        ("Arm:", "PreArm:")) and e.t_s < t_armed]
    assert arm_texts and all(e.text.startswith("vehicle 0: autopilot says: ") for e in arm_texts)
    assert any(e.kind == "waiting" and "arming" in e.text for e in ev)
    # airborne in GUIDED at the take-off altitude
    hb = [s.msg for s in lp.of_type("HEARTBEAT") if s.msg.get_srcComponent() == 1][-1]
    assert hb.custom_mode == 4 and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    rel = latest(lp, "GLOBAL_POSITION_INT").relative_alt / 1000
    assert abs(rel - TAKEOFF_ALT_M) < 1.5
    t_ready = next(e.t_s for e in ev if e.kind == "ready")
    report("arducopter readiness", speedup=copter.speedup, clock_rate=round(lp.clock_rate(), 2),
           boot_to_armed_s=round(t_armed, 1), boot_to_ready_s=round(t_ready, 1),
           first_arm_text=repr(arm_texts[0].details["autopilot_text"]), rel_alt_m=round(rel, 2))


def _track(lp: ApLoop, t0: float, t1: float, path) -> tuple[np.ndarray, np.ndarray]:
    """(along, cross) errors (m) of LOCAL_POSITION_NED samples in [t0, t1] against path(t)."""
    along, cross = [], []
    for s in lp.of_type("LOCAL_POSITION_NED", since_s=t0):
        if s.t_s > t1:
            break
        p = np.array([s.msg.x, s.msg.y])
        ref, v = path(s.t_s)
        u = v / np.linalg.norm(v)
        e = p - ref
        along.append(float(e @ u))
        cross.append(float(abs(e[0] * u[1] - e[1] * u[0])))
    return np.array(along), np.array(cross)


def test_arducopter_follows_position_plus_velocity_and_stops_on_the_path_when_the_companion_dies(copter):
    lp, r = copter.lp, copter.r
    strat = sp.strategy_for(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, mav.MAV_TYPE_QUADROTOR,
                            sp.AirframeLimits(max_speed_mps=8.0, max_accel_mps2=3.0), target_system=1)
    assert isinstance(strat, sp.ArduCopterGuided)
    lp0 = latest(lp, "LOCAL_POSITION_NED")
    v = np.array([0.0, 3.0])                       # east at 3 m/s
    t0 = lp.now_s()
    p0 = np.array([lp0.x + 4.0, lp0.y])            # the checked path runs 4 m north of the vehicle
    z = lp0.z

    def path(t):
        return p0 + v * (t - t0), v

    sent = []

    def step(now):
        ref, _ = path(now)
        vs = sp.VehicleState(np.array([0.0, 0.0, z]), np.zeros(3))
        out = strat.commands(now, sp.Desired([v[0], v[1], 0.0], [ref[0], ref[1], z]), vs)
        sent.append((now, ref))
        return out

    fly(lp, r, 20.0, step)
    t_stop = lp.now_s()
    along, cross = _track(lp, t0 + 12.0, t_stop, path)
    assert np.max(cross) < 1.0, cross                 # pulled onto the path line
    assert np.max(np.abs(along)) < 2.0, along
    vel = latest(lp, "LOCAL_POSITION_NED")
    assert math.hypot(vel.vx - v[0], vel.vy - v[1]) < 0.5
    # the companion dies: no more setpoints. ArduCopter keeps moving the last target along
    # its velocity until GUID_TIMEOUT (3 s), then stops there, on the path line.
    fly(lp, r, 12.0)
    last_ref = sent[-1][1]
    end = latest(lp, "LOCAL_POSITION_NED")
    e = np.array([end.x, end.y]) - last_ref
    u = v / np.linalg.norm(v)
    stop_along = float(e @ u)
    stop_cross = float(abs(e[0] * u[1] - e[1] * u[0]))
    assert stop_cross < 1.0
    assert math.hypot(end.vx, end.vy) < 0.3           # stopped
    assert 0.0 < stop_along < 3.0 * 3.0 + 3.0          # at most the timeout's worth past the last point

    # the same leg velocity-only (what the companion streams today): the offset stays
    lp1 = latest(lp, "LOCAL_POSITION_NED")
    w = -v
    t1 = lp.now_s()
    q0 = np.array([lp1.x + 4.0, lp1.y])

    def path_back(t):
        return q0 + w * (t - t1), w

    def step_vel(now):
        return [build("SET_POSITION_TARGET_LOCAL_NED", time_boot_ms=int(now * 1000), target_system=1,
                      target_component=1, coordinate_frame=mav.MAV_FRAME_LOCAL_NED, type_mask=0x0DC7,
                      x=0.0, y=0.0, z=0.0, vx=float(w[0]), vy=float(w[1]), vz=0.0, afx=0.0, afy=0.0, afz=0.0,
                      yaw=0.0, yaw_rate=0.0)]

    fly(lp, r, 15.0, step_vel)
    t_stop_vel = lp.now_s()
    _, cross_vel = _track(lp, t1 + 8.0, t_stop_vel, path_back)
    at_stop = latest(lp, "LOCAL_POSITION_NED")
    fly(lp, r, 12.0)
    end_vel = latest(lp, "LOCAL_POSITION_NED")
    coast_vel = float((np.array([end_vel.x, end_vel.y]) - np.array([at_stop.x, at_stop.y])) @ (w / np.linalg.norm(w)))
    assert np.min(cross_vel) > 3.0                    # velocity alone never returns to the path
    report("arducopter setpoints", speedup=copter.speedup, clock_rate=round(lp.clock_rate(), 2),
           posvel_cross_max_m=round(float(np.max(cross)), 2), posvel_cross_median_m=round(float(np.median(cross)), 2),
           posvel_along_median_m=round(float(np.median(along)), 2), posvel_along_max_m=round(float(np.max(np.abs(along))), 2),
           dead_companion_posvel_stop_past_last_point_m=round(stop_along, 2),
           dead_companion_posvel_stop_off_path_m=round(stop_cross, 2),
           velonly_cross_median_m=round(float(np.median(cross_vel)), 2),
           dead_companion_velonly_coast_m=round(coast_vel, 2))
