"""The lost-vehicle model (fcfca_uav/core/recovery.py) against the simulated autopilots:
a vehicle whose setpoints stop mid-flight stays inside the model's disk, every sample,
from its last setpoint until long after (lockstep, in memory).

PX4 multirotor: OFFBOARD, COM_OF_LOSS_T 1 s, then Hold; ArduCopter: GUIDED,
GUID_TIMEOUT 3 s, then it stops; PX4 fixed-wing: Hold, a loiter at the airframe's
radius (120 m for the library's small fixed-wing).
"""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.core.recovery import FailsafeModel, LostKind, LostVehicle
from fcfca_uav.mavlink.frames import GeoPoint
from fcfca_uav.mavlink.modes import FlightMode
from sitl_harness import dynamics as dyn
from sitl_harness.autopilot import VehicleSpec
from sitl_harness.fleet import FleetConfig

from memgcs import MASK_POS_VEL, MASK_VEL, MemGcs


def fly_then_lose(spec: VehicleSpec, vel, stream_s: float, after_s: float, with_position: bool = False):
    """Stream velocity setpoints (the farthest a multirotor goes on), or, for a
    fixed-wing, a point on the path with the velocity (the setpoint a PX4 fixed-wing
    accepts: velocity-only is ignored, as on the real one), then stop."""
    g = MemGcs(FleetConfig(vehicles=(spec,), seed=5))
    p0 = np.array(spec.pos_ned_m, float)
    for k in range(int(stream_s * 20)):
        if with_position:
            g.setpoint(MASK_POS_VEL, pos=tuple(p0 + np.array(vel, float) * (k + 1) * 0.05), vel=vel)
        else:
            g.setpoint(MASK_VEL, vel=vel)
        g.run(0.05)
    st = g.ap.state
    t_last = g.fleet.t_s
    last = (float(st.pos_ned_m[0]), float(st.pos_ned_m[1])), (float(st.vel_ned_mps[0]), float(st.vel_ned_mps[1]))
    track = []
    for _ in range(int(after_s * 20)):
        g.run(0.05)
        track.append((g.fleet.t_s, float(g.ap.state.pos_ned_m[0]), float(g.ap.state.pos_ned_m[1])))
    return g, t_last, last, np.array(track)


def inside(lv: LostVehicle, track: np.ndarray) -> np.ndarray:
    """Per sample: distance to the disk's centre minus its radius (<= 0: inside)."""
    return np.array([np.hypot(n - lv.center_m(t)[0], e - lv.center_m(t)[1]) - lv.radius_m(t) for t, n, e in track])


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_a_multirotor_whose_setpoints_stop_stays_in_the_disk(profile):
    spec = VehicleSpec(profile=profile, limits=dyn.VehicleLimits.multirotor(), home=GeoPoint(30.0, 120.0, 0.0),
                       pos_ned_m=(0.0, 0.0, -50.0), vel_ned_mps=(0.0, 0.0, 0.0), airborne=True,
                       mode=FlightMode.OFFBOARD)
    g, t_last, (p, v), track = fly_then_lose(spec, (3.0, 1.0, 0.0), 4.0, 60.0)
    assert np.hypot(*v) == pytest.approx(np.hypot(3.0, 1.0), rel=0.05)
    lv = LostVehicle(1, LostKind.MULTIROTOR, t_last, p, v)
    margin = inside(lv, track)
    assert margin.max() <= 0.0, (profile, margin.max())
    moved = np.hypot(track[-1, 1] - p[0], track[-1, 2] - p[1])
    assert moved > 2.0                                  # it did fly on before its failsafe
    assert np.hypot(*g.ap.state.vel_ned_mps[:2]) < 0.3  # and stopped
    # the disk is not absurdly loose: its bound is within 2.5x of how far it went
    assert lv.bound_radius_m() < 2.5 * max(moved, 1.0) + FailsafeModel().drift_max_m


def test_a_px4_fixed_wing_whose_setpoints_stop_loiters_inside_the_disk():
    lim = dyn.VehicleLimits.fixed_wing()
    spec = VehicleSpec(profile="px4", limits=lim, home=GeoPoint(30.0, 120.0, 50.0),
                       pos_ned_m=(0.0, 0.0, -120.0), vel_ned_mps=(27.5, 0.0, 0.0), airborne=True,
                       mode=FlightMode.OFFBOARD)
    g, t_last, (p, v), track = fly_then_lose(spec, (27.5, 0.0, 0.0), 4.0, 120.0, with_position=True)
    assert g.ap.mode is FlightMode.HOLD
    lv = LostVehicle(0, LostKind.FIXED_WING, t_last, p, v, FailsafeModel(loiter_radius_m=lim.loiter_radius_m))
    margin = inside(lv, track)
    assert margin.max() <= 0.0, margin.max()
    # it circles: it comes back towards where it was, and keeps flying (it cannot stop)
    d = np.hypot(track[:, 1] - p[0], track[:, 2] - p[1])
    assert d[-600:].min() < lim.loiter_radius_m and d.max() > lim.loiter_radius_m
    assert np.hypot(*g.ap.state.vel_ned_mps[:2]) > 15.0
