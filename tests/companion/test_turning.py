"""The formation's reference velocity while it flies far from cruise
(fcfca_uav/companion/turning.py): one step of a common turn, the cruise within the
tolerance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcfca_uav.companion import turning


def _heading_deg(v) -> float:
    return math.degrees(math.atan2(v[1], v[0]))


def test_within_the_tolerance_the_reference_is_the_cruise_velocity():
    cruise = np.array([1020.0, 0.0])
    r = turning.reference_velocity_ne([1010.0, 12.0], cruise, accel_mps2=8.0, tol_mps=20.0)
    assert np.array_equal(r, cruise)
    # a mean that is not finite (a state not yet known) gives the cruise, not nan
    r = turning.reference_velocity_ne([math.nan, 0.0], cruise, accel_mps2=8.0, tol_mps=20.0)
    assert np.array_equal(r, cruise)


def test_a_cruising_formation_turns_its_heading_one_step_towards_cruise():
    cruise = np.array([1020.0, 0.0])
    mean = 1020.0 * np.array([math.cos(math.radians(60.0)), math.sin(math.radians(60.0))])
    r = turning.reference_velocity_ne(mean, cruise, accel_mps2=8.0, tol_mps=20.0, min_speed_mps=960.0,
                                      max_speed_mps=1090.0, lead_s=2.0)
    # the heading turned by a * lead / v (16 m/s of 1020: 0.899 degrees), the speed kept
    assert _heading_deg(r) == pytest.approx(60.0 - math.degrees(16.0 / 1020.0), abs=1e-9)
    assert float(np.hypot(*r)) == pytest.approx(1020.0)
    # the other way round it turns the other way (the shorter way)
    r = turning.reference_velocity_ne(mean * [1, -1], cruise, accel_mps2=8.0, tol_mps=20.0)
    assert _heading_deg(r) == pytest.approx(-60.0 + math.degrees(8.0 * turning.LEAD_S / 1020.0), abs=1e-9)


def test_the_speed_moves_one_step_and_stays_inside_the_envelope():
    cruise = np.array([1020.0, 0.0])
    r = turning.reference_velocity_ne([900.0, 0.0], cruise, accel_mps2=8.0, tol_mps=20.0, lead_s=1.0)
    assert r == pytest.approx([908.0, 0.0])
    r = turning.reference_velocity_ne([900.0, 0.0], cruise, accel_mps2=8.0, tol_mps=20.0, lead_s=1.0,
                                      min_speed_mps=960.0)
    assert 960.0 < float(np.hypot(*r)) < 960.001


def test_a_formation_that_stops_steps_as_a_vector():
    # a multirotor formation whose cruise is a hover: no heading, a vector step
    r = turning.reference_velocity_ne([6.0, 8.0], [0.0, 0.0], accel_mps2=1.5, tol_mps=1.0, lead_s=2.0)
    assert r == pytest.approx([6.0 - 1.8, 8.0 - 2.4])
    # a last step lands on the cruise
    r = turning.reference_velocity_ne([1.2, 0.0], [0.0, 0.0], accel_mps2=1.5, tol_mps=1.0, lead_s=2.0)
    assert r == pytest.approx([0.0, 0.0])


def test_bad_parameters_are_refused_with_their_name():
    with pytest.raises(ValueError, match="accel_mps2"):
        turning.reference_velocity_ne([0.0, 0.0], [1.0, 0.0], accel_mps2=0.0, tol_mps=0.1)
    with pytest.raises(ValueError, match="lead_s"):
        turning.reference_velocity_ne([0.0, 0.0], [1.0, 0.0], accel_mps2=1.0, tol_mps=0.1, lead_s=math.nan)


@pytest.mark.e2e
def test_six_missiles_engaged_apart_mid_turn_turn_back_together_and_keep_d_s():
    """The missiles fly 52 degrees off their cruise heading (the simulated PX4's loiter)
    and v2's companion starts 0.8 s after the others (a starved machine engaged them
    0.39 s apart). Commanding the cruise at once, v2 turned back 0.8 s after the rest
    and came to 149.3 m of a neighbour (d_s 650 m). The formation turns together: no
    pair below d_s by the simulator's ground truth, and the swap commanded at 6 s is
    planned only once the formation flies its cruise (turned)."""
    from pathlib import Path

    from fcfca_lab.scenario.companions import Command, Stop, fly
    from fcfca_uav.companion.config import load_config
    from fcfca_uav.mavlink import formation as fm
    from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
    from sitl_harness import dynamics as dyn
    from sitl_harness.autopilot import VehicleSpec

    root = Path(__file__).resolve().parents[2]
    cfg = load_config(root / "scenarios/formations/companion_six_missile.toml")
    home = GeoPoint(30.0, 120.0, 0.0)
    specs = [VehicleSpec(profile="px4", limits=dyn.VehicleLimits.supersonic_missile(),
                         home=ned_to_geodetic((p[0], p[1], 0.0), home), pos_ned_m=(0.0, 0.0, -10000.0),
                         vel_ned_mps=(632.0, 806.0, 0.0), airborne=True) for p in cfg.formation.positions_m]
    swap = Command(6.0, fm.FormationCommand(1, fm.Command.SWAP, swap=(2, 5)))

    def control(f):
        started = f.of(1, "plan_started")
        return [Stop()] if started and f.now_s > started[0].t_s + 1.0 else ()

    r = fly(cfg, specs, duration_s=200.0, commands=[swap], seed=1, control=control, start_s={2: 0.8})
    engaged = {v: [e.t_s for e in r.of(v, "engage") if e.details["to"] == "engaged"][0] for v in cfg.ids}
    assert engaged[2] - max(t for v, t in engaged.items() if v != 2) > 0.5       # engaged apart, as meant
    turning_ev, turned = r.of(1, "formation_turning"), r.of(1, "formation_turned")
    steady_ev, started = r.of(1, "plan_steady"), r.of(1, "plan_started")
    assert turning_ev and turned and steady_ev and started
    assert turning_ev[0].details["mean_off_mps"] > 500
    assert started[0].t_s >= steady_ev[0].t_s >= turned[0].t_s
    t = np.asarray(r.truth_t_s)
    q = np.asarray(r.truth_ne_m)
    d = np.linalg.norm(q[:, :, None, :] - q[:, None, :, :], axis=-1)
    d[:, np.arange(6), np.arange(6)] = np.inf
    dmin = float(d.min())
    print(f"\nMEASURED engaged {engaged[2] - min(engaged.values()):.2f} s apart, 52 degrees off: turned in "
          f"{turned[0].t_s - turning_ev[0].t_s:.1f} s, min true distance {dmin:.1f} m (d_s 650 m)")
    assert dmin > 650.0, dmin
