"""Pure vehicle dynamics of sitl_harness (sitl_harness.dynamics).

References used here are written independently of the module: closed-form solutions
(straight lines, first-order responses, the matrix exponential of the linear position
loop, v^2/a turn radii, OU statistics) and a re-implementation of the documented
recursions, fed with the same rng draws.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from sitl_harness import dynamics as dyn
from sitl_harness.dynamics import (
    PHYSICS_DT_S,
    PHYSICS_RATE_HZ,
    RANDOM_DRAWS_PER_SUBSTEP,
    Command,
    CommandKind,
    NoiseConfig,
    VehicleLimits,
    VehicleState,
    VehicleType,
    command_problem,
    horizontal_airspeed_mps,
    initial_state,
    lateral_accel_mps2,
    measured_position_ned_m,
    min_turn_radius_m,
    periods_per_tick,
    step,
    substeps,
)

QUIET = NoiseConfig()
MR = VehicleLimits.multirotor()
FW = VehicleLimits.fixed_wing()
MISSILE = VehicleLimits.supersonic_missile()


def fly(state, command, duration_s, limits, noise=QUIET, rng=None, dt_s=0.1):
    """Step ``command`` for ``duration_s``; returns the list of states after each step."""
    rng = rng if rng is not None else np.random.default_rng(0)
    out = []
    for _ in range(int(round(duration_s / dt_s))):
        state = step(state, command, dt_s, rng, limits, noise)
        out.append(state)
    return out


def hspeed(v):
    return math.hypot(v[0], v[1])


def fit_circle(p):
    """Least-squares circle through 2-D points: (centre, radius)."""
    a = np.c_[2 * p, np.ones(len(p))]
    b = (p**2).sum(axis=1)
    cx, cy, c = np.linalg.lstsq(a, b, rcond=None)[0]
    return np.array([cx, cy]), math.sqrt(c + cx * cx + cy * cy)


# ============================================================== configuration


def test_factories_build_valid_limits_with_the_documented_envelopes():
    assert MR.vehicle_type is VehicleType.MULTIROTOR and MR.min_speed_mps == 0.0
    assert 5.0 <= MR.cruise_speed_mps <= MR.max_speed_mps <= 15.0
    assert FW.vehicle_type is VehicleType.FIXED_WING
    assert (FW.min_speed_mps, FW.cruise_speed_mps, FW.max_speed_mps) == (18.0, 27.5, 35.0)
    assert FW.max_lateral_accel_mps2 == pytest.approx(dyn.GRAVITY_MPS2)  # 45 deg bank
    assert MISSILE.cruise_speed_mps == 1020.0
    assert MISSILE.max_speed_mps / MISSILE.min_speed_mps < 1.2  # narrow envelope
    assert 2 * dyn.GRAVITY_MPS2 <= MISSILE.max_lateral_accel_mps2 <= 6 * dyn.GRAVITY_MPS2
    assert VehicleLimits.multirotor(max_speed_mps=20.0).max_speed_mps == 20.0


@pytest.mark.parametrize(
    "factory, overrides, field",
    [
        (VehicleLimits.multirotor, dict(max_speed_mps=-1.0), "max_speed_mps"),
        (VehicleLimits.multirotor, dict(min_speed_mps=2.0), "min_speed_mps"),
        (VehicleLimits.multirotor, dict(max_accel_mps2=math.nan), "max_accel_mps2"),
        (VehicleLimits.multirotor, dict(max_climb_mps=0.0), "max_climb_mps"),
        (VehicleLimits.multirotor, dict(cruise_speed_mps=30.0), "cruise_speed_mps"),
        (VehicleLimits.multirotor, dict(vel_gain_1_s=150.0), "vel_gain_1_s"),
        (VehicleLimits.multirotor, dict(max_turn_rate_rad_s="fast"), "max_turn_rate_rad_s"),
        (VehicleLimits.multirotor, dict(vehicle_type="helicopter"), "vehicle_type"),
        (VehicleLimits.multirotor, dict(max_sped_mps=3.0), "max_sped_mps"),
        (VehicleLimits.fixed_wing, dict(min_speed_mps=0.0), "min_speed_mps"),
        (VehicleLimits.fixed_wing, dict(loiter_radius_m=50.0), "loiter_radius_m"),
        (VehicleLimits.fixed_wing, dict(max_lateral_accel_mps2=math.inf), "max_lateral_accel_mps2"),
        (VehicleLimits.supersonic_missile, dict(loiter_radius_m=20_000.0), "loiter_radius_m"),
    ],
)
def test_limits_reject_impossible_values_naming_the_field(factory, overrides, field):
    with pytest.raises(ValueError, match=field):
        factory(**overrides)


def test_vehicle_type_accepts_its_string_value():
    lim = dataclasses.replace(MR, vehicle_type="fixed-wing", min_speed_mps=5.0, loiter_radius_m=50.0)
    assert lim.vehicle_type is VehicleType.FIXED_WING


def test_min_turn_radius():
    assert min_turn_radius_m(FW, 27.5) == pytest.approx(27.5**2 / dyn.GRAVITY_MPS2)
    # a slow vehicle is turn-rate limited instead: v / omega
    assert min_turn_radius_m(FW, 1.0) == pytest.approx(1.0 / FW.max_turn_rate_rad_s)
    assert min_turn_radius_m(MISSILE, 1020.0) == pytest.approx(1020.0**2 / (4 * dyn.GRAVITY_MPS2))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(position_sigma_m=-1.0), "position_sigma_m"),
        (dict(position_tau_s=0.0), "position_tau_s"),
        (dict(gust_sigma_mps=math.nan), "gust_sigma_mps"),
        (dict(gust_tau_s=-2.0), "gust_tau_s"),
        (dict(gps_sigma_m=-0.1), "gps_sigma_m"),
        (dict(wind_ned_mps=(1.0, 2.0)), "wind_ned_mps"),
        (dict(wind_ned_mps=(1.0, math.inf, 0.0)), "wind_ned_mps"),
        (dict(wind_ned_mps=3.0), "wind_ned_mps"),
    ],
)
def test_noise_config_rejects_bad_values_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        NoiseConfig(**kwargs)


def test_command_structure_is_validated_but_non_finite_numbers_are_admitted():
    with pytest.raises(ValueError, match="kind"):
        Command("hover")
    with pytest.raises(ValueError, match="pos_ned_m"):
        Command(CommandKind.GOTO, pos_ned_m=(1.0, 2.0))
    with pytest.raises(ValueError, match="vel_ned_mps"):
        Command(CommandKind.GOTO, vel_ned_mps="fast")
    with pytest.raises(ValueError, match="yaw_rad"):
        Command(CommandKind.GOTO, pos_ned_m=(0, 0, 0), yaw_rad="north")
    c = Command("goto", pos_ned_m=[1, 2, math.nan])
    assert c.kind is CommandKind.GOTO and isinstance(c.pos_ned_m, tuple)
    assert command_problem(c) == "pos_ned_m: not finite"


@pytest.mark.parametrize(
    "command, reason",
    [
        (Command.goto(), "GOTO needs"),
        (Command.goto(pos_ned_m=(math.inf, 0, 0)), "pos_ned_m"),
        (Command.goto(pos_ned_m=(2e8, 0, 0)), "pos_ned_m"),
        (Command.goto(vel_ned_mps=(0, math.nan, 0)), "vel_ned_mps"),
        (Command.goto(vel_ned_mps=(0, 0, -1e6)), "vel_ned_mps"),
        (Command.goto(pos_ned_m=(0, 0, -5), yaw_rad=math.nan), "yaw_rad"),
        (Command(CommandKind.TAKEOFF), "takeoff_alt_m"),
        (Command.takeoff(-5.0), "takeoff_alt_m"),
        (Command.takeoff(math.nan), "takeoff_alt_m"),
        (Command.takeoff(1e9), "takeoff_alt_m"),
    ],
)
def test_command_problem_names_what_is_wrong(command, reason):
    assert reason in command_problem(command)


@pytest.mark.parametrize(
    "command",
    [Command.hold(), Command.idle(), Command.land(), Command.takeoff(10.0), Command.goto(vel_ned_mps=(50, 0, 0))],
)
def test_flyable_commands_have_no_problem(command):
    assert command_problem(command) is None


def test_state_arrays_are_read_only_copies_and_validated():
    pos = np.array([1.0, 2.0, -3.0])
    s = initial_state(MR, pos, airborne=True)
    pos[0] = 99.0
    assert s.pos_ned_m[0] == 1.0
    with pytest.raises(ValueError):
        s.pos_ned_m[0] = 5.0
    with pytest.raises(ValueError, match="vel_ned_mps"):
        dataclasses.replace(s, vel_ned_mps=(0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match="accel_ned_mps2"):
        dataclasses.replace(s, accel_ned_mps2=np.zeros(2))
    with pytest.raises(ValueError, match="on_ground"):
        dataclasses.replace(s, on_ground="yes")
    with pytest.raises(ValueError, match="t_s"):
        dataclasses.replace(s, t_s=math.inf)
    assert s.alt_m == 3.0


def test_initial_state_rules():
    with pytest.raises(ValueError, match="pos_ned_m"):
        initial_state(MR, (0, 0, -5))  # on the ground means z = 0
    with pytest.raises(ValueError, match="pos_ned_m"):
        initial_state(MR, (0, 0, 0), airborne=True)
    with pytest.raises(ValueError, match="vel_ned_mps"):
        initial_state(MR, vel_ned_mps=(1, 0, 0))  # on the ground starts at rest
    with pytest.raises(ValueError, match="vel_ned_mps"):
        initial_state(FW, (0, 0, -100), vel_ned_mps=(5, 0, 0), airborne=True)
    with pytest.raises(ValueError, match="vel_ned_mps"):
        initial_state(FW, (0, 0, -100), vel_ned_mps=(40, 0, 0), airborne=True)
    with pytest.raises(ValueError, match="vel_ned_mps"):
        initial_state(MR, (0, 0, -100), vel_ned_mps=(40, 0, 0), airborne=True)
    s = initial_state(FW, (0, 0, -100), yaw_rad=math.pi / 2, airborne=True)
    np.testing.assert_allclose(s.vel_ned_mps, [0.0, 27.5, 0.0], atol=1e-12)  # cruise along yaw
    s = initial_state(FW, (0, 0, -100), vel_ned_mps=(0, -20, 0), airborne=True)
    assert s.yaw_rad == pytest.approx(-math.pi / 2)  # fixed-wing yaw follows velocity
    g = initial_state(FW)
    assert g.on_ground and not np.any(g.vel_ned_mps) and g.mode is CommandKind.IDLE


# ================================================================= time grid


def test_substeps_and_rates():
    assert substeps(0.1) == (10, 0.0)
    assert substeps(0.01) == (1, 0.0)
    assert substeps(0.3) == (30, 0.0)
    n, rem = substeps(0.015)
    assert n == 1 and rem == pytest.approx(0.005)
    n, rem = substeps(0.004)
    assert n == 0 and rem == pytest.approx(0.004)
    for bad in (0.0, -0.1, math.nan, math.inf, dyn.MAX_STEP_S * 2):
        with pytest.raises(ValueError, match="dt_s"):
            substeps(bad)
    assert periods_per_tick(10) == 10 and periods_per_tick(PHYSICS_RATE_HZ) == 1
    assert periods_per_tick(4) == 25
    with pytest.raises(ValueError, match="rate_hz"):
        periods_per_tick(3)
    with pytest.raises(ValueError, match="rate_hz"):
        periods_per_tick(200)


def test_step_rejects_bad_dt_naming_it():
    s = initial_state(MR)
    for bad in (0.0, -0.01, math.nan):
        with pytest.raises(ValueError, match="dt_s"):
            step(s, Command.idle(), bad, np.random.default_rng(0), MR, QUIET)


def test_step_consumes_a_fixed_number_of_draws_per_physics_period():
    r1, r2 = np.random.default_rng(5), np.random.default_rng(5)
    step(initial_state(MR), Command.takeoff(5.0), 0.37, r1, MR, NoiseConfig(position_sigma_m=1.0))
    r2.standard_normal(37 * RANDOM_DRAWS_PER_SUBSTEP)
    assert r1.standard_normal() == r2.standard_normal()


# ================================================================ multirotor


def test_multirotor_idle_on_the_ground_stays_at_rest():
    s = initial_state(MR)
    for c in (Command.idle(), Command.hold(), Command.goto(pos_ned_m=(10, 0, -10)), Command.land()):
        for x in fly(s, c, 5.0, MR, NoiseConfig(position_sigma_m=3.0, wind_ned_mps=(5, 0, 0))):
            assert x.on_ground
            assert not np.any(x.pos_ned_m) and not np.any(x.vel_ned_mps)


def test_multirotor_takeoff_climbs_vertically_at_the_climb_limit_then_hovers():
    traj = fly(initial_state(MR, (3.0, -4.0, 0.0)), Command.takeoff(20.0), 15.0, MR)
    vz = np.array([x.vel_ned_mps[2] for x in traj])
    z = np.array([x.pos_ned_m[2] for x in traj])
    assert not traj[0].on_ground
    assert vz.min() == pytest.approx(-MR.max_climb_mps)  # full climb rate mid-climb
    assert np.all(vz >= -MR.max_climb_mps - 1e-12)
    assert z.min() > -20.05  # no real overshoot
    assert traj[-1].pos_ned_m == pytest.approx([3.0, -4.0, -20.0], abs=0.01)
    assert np.allclose([x.pos_ned_m[:2] for x in traj], [3.0, -4.0], atol=1e-12)
    # 20 m at 3 m/s is 6.7 s of climb plus the sqrt-profile flare
    t_reach = next(x.t_s for x in traj if x.pos_ned_m[2] < -19.5)
    assert 6.7 < t_reach < 9.0
    assert traj[-1].hold_center_ned_m.tolist() == [3.0, -4.0, -20.0]


def test_multirotor_hold_hovers_at_the_point_where_hold_began():
    s = fly(initial_state(MR, (0, 0, -10.0), airborne=True), Command.goto(vel_ned_mps=(4, 3, 0)), 4.0, MR)[-1]
    here = s.pos_ned_m.copy()
    traj = fly(s, Command.hold(), 20.0, MR)
    np.testing.assert_array_equal(traj[0].hold_center_ned_m, here)
    assert traj[-1].pos_ned_m == pytest.approx(here, abs=1e-3)
    assert hspeed(traj[-1].vel_ned_mps) < 1e-3
    # overshoot of a 5 m/s stop is bounded by the decel profile (sqrt controller)
    assert max(np.linalg.norm(x.pos_ned_m - here) for x in traj) < 5.0**2 / (2 * 0.5 * MR.max_accel_mps2)


def test_multirotor_position_loop_matches_the_analytic_linear_solution():
    """Unsaturated GOTO: p'' = kv (kp (target - p) - p'), solved with expm, and the
    documented discrete recursion re-implemented."""
    lim = VehicleLimits.multirotor(max_accel_mps2=50.0, max_lateral_accel_mps2=50.0, max_speed_mps=20.0)
    kp, kv = lim.pos_gain_1_s, lim.vel_gain_1_s
    target = 10.0
    s0 = initial_state(lim, (0.0, 0.0, -20.0), airborne=True)
    traj = fly(s0, Command.goto(pos_ned_m=(target, 0.0, -20.0)), 8.0, lim, dt_s=PHYSICS_DT_S)
    x = np.array([s.pos_ned_m[0] for s in traj])
    v = np.array([s.vel_ned_mps[0] for s in traj])
    t = np.array([s.t_s for s in traj])
    a_sys = np.array([[0.0, 1.0], [-kv * kp, -kv]])
    step_map = scipy.linalg.expm(a_sys * PHYSICS_DT_S)  # exact flow over one period
    exact, e = [], np.array([-target, 0.0])
    for _ in t:
        e = step_map @ e
        exact.append(e)
    exact = np.array(exact)
    assert t[-1] == pytest.approx(len(t) * PHYSICS_DT_S)
    # explicit velocity update: O(kv h) relative error, here 2 % of the peak speed
    assert np.max(np.abs((x - target) - exact[:, 0])) < 0.05
    assert np.max(np.abs(v - exact[:, 1])) < 0.03 * np.max(np.abs(exact[:, 1]))
    assert abs(x[-1] - target) < 0.01 and abs(exact[-1, 0]) < 0.01
    # the documented recursion: a = kv (kp e - v); v += a h; x += (v_old + v_new) h / 2
    xr, vr, ref = 0.0, 0.0, []
    for _ in t:
        a = kv * (kp * (target - xr) - vr)
        v_new = vr + a * PHYSICS_DT_S
        xr += 0.5 * (vr + v_new) * PHYSICS_DT_S
        vr = v_new
        ref.append((xr, vr))
    np.testing.assert_allclose(np.c_[x, v], np.array(ref), atol=1e-9)
    assert np.all(np.abs([s.pos_ned_m[1] for s in traj]) < 1e-12)
    assert np.all(np.abs([s.pos_ned_m[2] + 20.0 for s in traj]) < 1e-12)


def test_multirotor_velocity_step_is_first_order_and_constant_velocity_is_a_straight_line():
    kv = MR.vel_gain_1_s
    s0 = initial_state(MR, (0, 0, -30.0), airborne=True)
    traj = fly(s0, Command.goto(vel_ned_mps=(1.0, 0.0, 0.0)), 3.0, MR, dt_s=PHYSICS_DT_S)
    for s in traj[::20]:
        k = round(s.t_s / PHYSICS_DT_S)
        assert s.vel_ned_mps[0] == pytest.approx(1.0 - (1.0 - kv * PHYSICS_DT_S) ** k, abs=1e-12)
        assert s.vel_ned_mps[0] == pytest.approx(1.0 - math.exp(-kv * s.t_s), abs=0.01)
    # already at the commanded velocity: exactly a straight line at constant speed
    v = (6.0, -3.0, -1.0)
    s0 = initial_state(MR, (10.0, 20.0, -30.0), vel_ned_mps=v, airborne=True)
    for s in fly(s0, Command.goto(vel_ned_mps=v), 5.0, MR):
        np.testing.assert_allclose(s.pos_ned_m, np.array([10.0, 20.0, -30.0]) + np.array(v) * s.t_s, atol=1e-9)
        np.testing.assert_allclose(s.vel_ned_mps, v, atol=1e-12)


def test_multirotor_goto_far_target_respects_speed_and_accel_limits_and_arrives():
    s0 = initial_state(MR, (0, 0, -20.0), airborne=True)
    traj = fly(s0, Command.goto(pos_ned_m=(200.0, 100.0, -40.0)), 40.0, MR, dt_s=0.05)
    sp = [hspeed(s.vel_ned_mps) for s in traj]
    assert max(sp) == pytest.approx(MR.max_speed_mps)
    assert all(x <= MR.max_speed_mps + 1e-9 for x in sp)
    for s in traj:
        assert -MR.max_climb_mps - 1e-9 <= s.vel_ned_mps[2] <= MR.max_descent_mps + 1e-9
        assert abs(lateral_accel_mps2(s)) <= MR.max_lateral_accel_mps2 + 1e-9
        assert hspeed(s.accel_ned_mps2) <= math.hypot(MR.max_accel_mps2, MR.max_lateral_accel_mps2) + 1e-9
    assert traj[-1].pos_ned_m == pytest.approx([200.0, 100.0, -40.0], abs=0.02)
    # the stop was flown inside the decel budget: no overshoot past the target
    dist = [np.linalg.norm(s.pos_ned_m[:2] - [200.0, 100.0]) for s in traj]
    passed = [np.dot(s.pos_ned_m[:2] - [200.0, 100.0], [2.0, 1.0]) for s in traj]
    assert max(passed) < 0.05 and min(dist) < 0.02


def test_multirotor_velocity_feed_forward_tracks_a_moving_target_without_lag():
    v = np.array([5.0, 0.0, 0.0])
    s = initial_state(MR, (0.0, 0.0, -10.0), vel_ned_mps=v, airborne=True)
    rng = np.random.default_rng(0)
    dt = 0.05
    errs = []
    for k in range(200):
        # setpoint streamed at 20 Hz, for the middle of the period it is held over
        t_mid = s.t_s + 0.5 * dt
        s = step(s, Command.goto(pos_ned_m=(5.0 * t_mid, 0.0, -10.0), vel_ned_mps=tuple(v)), dt, rng, MR, QUIET)
        errs.append(s.pos_ned_m[0] - 5.0 * s.t_s)
    # on the moving point all along: the residual is the half physics period of
    # travel by which a held setpoint is sampled (v h / 2 = 2.5 cm)
    assert max(np.abs(errs)) <= 0.5 * 5.0 * PHYSICS_DT_S + 1e-6
    assert s.vel_ned_mps == pytest.approx(v, abs=0.01)
    # without the feed-forward the position loop alone lags by metres
    s = initial_state(MR, (0.0, 0.0, -10.0), vel_ned_mps=v, airborne=True)
    for k in range(200):
        t_mid = s.t_s + 0.5 * dt
        s = step(s, Command.goto(pos_ned_m=(5.0 * t_mid, 0.0, -10.0)), dt, rng, MR, QUIET)
    assert 5.0 * s.t_s - s.pos_ned_m[0] > 3.0


def test_multirotor_yaw_turns_at_the_rate_limit():
    s0 = initial_state(MR, (0, 0, -10.0), airborne=True)
    traj = fly(s0, Command.goto(pos_ned_m=(0, 0, -10.0), yaw_rad=math.pi / 2), 5.0, MR, dt_s=PHYSICS_DT_S)
    yaw = np.array([s.yaw_rad for s in traj])
    rate = np.diff(yaw) / PHYSICS_DT_S
    assert rate.max() == pytest.approx(MR.max_turn_rate_rad_s)
    assert np.all(rate <= MR.max_turn_rate_rad_s + 1e-9) and np.all(rate >= -1e-12)
    assert yaw[-1] == pytest.approx(math.pi / 2, abs=1e-3)


def test_multirotor_land_descends_at_limited_rate_and_rests_on_the_ground():
    s0 = fly(initial_state(MR, (5.0, 5.0, -30.0), airborne=True), Command.hold(), 1.0, MR)[-1]
    traj = fly(s0, Command.land(), 40.0, MR, dt_s=0.05)
    vz = np.array([s.vel_ned_mps[2] for s in traj])
    assert vz.max() == pytest.approx(MR.max_descent_mps)
    assert np.all(vz <= MR.max_descent_mps + 1e-12)
    low = [s.vel_ned_mps[2] for s in traj if -8.0 < s.pos_ned_m[2] < -0.5]
    assert low and max(low) == pytest.approx(MR.land_speed_mps, abs=1e-4)  # slow final
    assert low[-1] == pytest.approx(MR.land_speed_mps, abs=1e-9)
    end = traj[-1]
    assert end.on_ground and end.mode is CommandKind.LAND
    assert end.pos_ned_m == pytest.approx([5.0, 5.0, 0.0], abs=1e-6)
    assert not np.any(end.vel_ned_mps)
    first = next(s for s in traj if s.on_ground)
    assert first.pos_ned_m[2] == 0.0 and not np.any(first.vel_ned_mps)
    # and it can take off again
    again = fly(end, Command.takeoff(5.0), 5.0, MR)[-1]
    assert not again.on_ground and again.pos_ned_m[2] == pytest.approx(-5.0, abs=0.05)


def test_multirotor_rejects_constant_wind_and_still_respects_its_speed_limit():
    wind = NoiseConfig(wind_ned_mps=(6.0, -3.0, 0.0))
    s0 = initial_state(MR, (0, 0, -20.0), airborne=True)
    traj = fly(s0, Command.hold(), 20.0, MR, wind)
    assert traj[-1].pos_ned_m == pytest.approx([0.0, 0.0, -20.0], abs=0.01)
    np.testing.assert_allclose(traj[-1].air_vel_ned_mps, [-6.0, 3.0, 0.0], atol=1e-3)
    traj = fly(traj[-1], Command.goto(pos_ned_m=(300, 0, -20)), 10.0, MR, wind)
    assert all(hspeed(s.vel_ned_mps) <= MR.max_speed_mps + 1e-9 for s in traj)


# ================================================================ fixed-wing


def test_fixed_wing_turn_radius_equals_v_squared_over_lateral_accel():
    s0 = initial_state(FW, (0, 0, -100.0), airborne=True)  # cruise north
    traj = fly(s0, Command.goto(vel_ned_mps=(0.0, -27.5, 0.0)), 12.0, FW, dt_s=PHYSICS_DT_S)
    lat = np.array([lateral_accel_mps2(s) for s in traj])
    sat = np.abs(np.abs(lat) - FW.max_lateral_accel_mps2) < 1e-6
    assert sat.sum() > 200  # a long bank-limited arc
    p = np.array([s.pos_ned_m[:2] for s, k in zip(traj, sat) if k])
    centre, r = fit_circle(p)
    assert r == pytest.approx(27.5**2 / FW.max_lateral_accel_mps2, rel=1e-3)
    assert centre == pytest.approx([0.0, -r], abs=1.0)  # a left turn from the start point
    assert traj[-1].yaw_rad == pytest.approx(-math.pi / 2, abs=1e-3)
    assert np.all(np.abs(lat) <= FW.max_lateral_accel_mps2 * (1 + 1e-12))
    # the bank angle shown is the coordinated-turn one
    assert abs(traj[int(np.argmax(sat))].roll_rad) == pytest.approx(math.radians(45.0), abs=1e-6)


def test_fixed_wing_lateral_accel_from_the_flown_velocities_never_exceeds_the_limit():
    s0 = initial_state(FW, (0, 0, -100.0), airborne=True)
    traj = [s0]
    rng = np.random.default_rng(1)
    s = s0
    for cmd in (Command.goto(vel_ned_mps=(-30, 5, 0)), Command.goto(vel_ned_mps=(10, 30, 0)), Command.hold()):
        for _ in range(800):
            s = step(s, cmd, PHYSICS_DT_S, rng, FW, QUIET)
            traj.append(s)
    v = np.array([s.vel_ned_mps[:2] for s in traj])
    dv = np.diff(v, axis=0) / PHYSICS_DT_S
    u = v[1:] / np.linalg.norm(v[1:], axis=1, keepdims=True)
    lat = np.abs(-dv[:, 0] * u[:, 1] + dv[:, 1] * u[:, 0])
    assert lat.max() <= FW.max_lateral_accel_mps2 * (1 + 1e-9)
    assert lat.max() > 0.99 * FW.max_lateral_accel_mps2
    heading = np.unwrap([s.yaw_rad for s in traj])
    assert np.max(np.abs(np.diff(heading))) / PHYSICS_DT_S <= FW.max_turn_rate_rad_s + 1e-9


def test_fixed_wing_hold_loiters_on_its_radius_around_the_hold_point():
    s0 = initial_state(FW, (100.0, 50.0, -120.0), yaw_rad=0.7, airborne=True)
    traj = fly(s0, Command.hold(), 150.0, FW)
    centre = traj[0].hold_center_ned_m
    np.testing.assert_array_equal(centre, [100.0, 50.0, -120.0])
    late = np.array([s.pos_ned_m[:2] for s in traj[-600:]])  # the last minute
    r = np.linalg.norm(late - centre[:2], axis=1)
    assert r == pytest.approx(FW.loiter_radius_m, rel=0.01)
    assert all(abs(s.pos_ned_m[2] + 120.0) < 0.01 for s in traj)
    assert all(horizontal_airspeed_mps(s, QUIET) >= FW.min_speed_mps for s in traj)
    # clockwise seen from above: the bearing from the centre increases
    bearing = np.unwrap(np.arctan2(late[:, 1] - centre[1], late[:, 0] - centre[0]))
    assert np.all(np.diff(bearing) > 0)


def test_fixed_wing_goto_position_flies_there_then_loiters_around_it():
    s0 = initial_state(FW, (0, 0, -100.0), airborne=True)
    target = (-1500.0, 800.0, -150.0)
    traj = fly(s0, Command.goto(pos_ned_m=target), 200.0, FW)
    d = np.array([np.linalg.norm(s.pos_ned_m[:2] - target[:2]) for s in traj])
    arrive = int(np.argmax(d < 1.05 * FW.loiter_radius_m))
    assert arrive > 0
    assert traj[arrive].t_s < 1.3 * (math.hypot(1500.0, 800.0) / FW.cruise_speed_mps) + 20
    assert d[-300:] == pytest.approx(FW.loiter_radius_m, rel=0.02)
    assert traj[-1].pos_ned_m[2] == pytest.approx(-150.0, abs=0.01)
    assert all(-FW.max_climb_mps - 1e-9 <= s.vel_ned_mps[2] <= FW.max_descent_mps + 1e-9 for s in traj)
    np.testing.assert_array_equal(traj[-1].hold_center_ned_m, target)


def test_fixed_wing_velocity_commands_are_clamped_into_the_envelope_and_never_stall():
    s0 = initial_state(FW, (0, 0, -100.0), airborne=True)
    stop = fly(s0, Command.goto(vel_ned_mps=(0.0, 0.0, 0.0)), 20.0, FW)
    assert all(horizontal_airspeed_mps(s, QUIET) >= FW.min_speed_mps for s in stop)
    assert horizontal_airspeed_mps(stop[-1], QUIET) == pytest.approx(FW.min_speed_mps, abs=0.01)
    assert abs(stop[-1].yaw_rad) < 1e-12  # "stop" keeps the heading, at minimum speed
    slow = fly(s0, Command.goto(vel_ned_mps=(5.0, 5.0, 0.0)), 20.0, FW)
    assert slow[-1].yaw_rad == pytest.approx(math.pi / 4, abs=1e-3)  # direction kept
    assert horizontal_airspeed_mps(slow[-1], QUIET) == pytest.approx(FW.min_speed_mps, abs=0.01)
    fast = fly(s0, Command.goto(vel_ned_mps=(500.0, 0.0, -100.0)), 20.0, FW)
    assert all(horizontal_airspeed_mps(s, QUIET) <= FW.max_speed_mps for s in fast)
    assert horizontal_airspeed_mps(fast[-1], QUIET) == pytest.approx(FW.max_speed_mps, abs=0.01)
    assert fast[-1].vel_ned_mps[2] == pytest.approx(-FW.max_climb_mps, abs=1e-6)
    # along-track acceleration limit: 27.5 -> 35 m/s takes 7.5 / 3 = 2.5 s or more
    t35 = next(s.t_s for s in fast if horizontal_airspeed_mps(s, QUIET) > 34.99)
    assert t35 >= 2.5


def test_fixed_wing_tracks_a_moving_slot_with_feed_forward():
    """The outfield geometry: hold a slot 60 m behind a 27.5 m/s leader, then move to
    100 m ahead of it - the vehicle speeds up within its envelope and settles."""
    v = 27.5
    s = initial_state(FW, (-60.0, 0.0, -450.0), airborne=True)
    rng = np.random.default_rng(0)
    errs, speeds = [], []
    for k in range(1800):
        t = s.t_s + 0.05  # setpoint for the middle of the 0.1 s it is held
        slot = -60.0 if t < 20.0 else 100.0
        cmd = Command.goto(pos_ned_m=(v * t + slot, 0.0, -450.0), vel_ned_mps=(v, 0.0, 0.0))
        s = step(s, cmd, 0.1, rng, FW, QUIET)
        errs.append(s.pos_ned_m[0] - (v * s.t_s + slot))
        speeds.append(horizontal_airspeed_mps(s, QUIET))
    assert max(speeds) > v + 5.0  # it did sprint to the new slot...
    assert max(speeds) <= FW.max_speed_mps and min(speeds) >= FW.min_speed_mps  # ...inside the envelope
    assert abs(errs[150]) < 0.2  # holding the slot before the change
    assert abs(errs[-1]) < 0.2  # settled
    assert max(errs[200:]) < 0.02 * 160.0  # overshoot under 2 % of the 160 m step


def test_fixed_wing_takes_off_climbs_out_and_loiters():
    traj = fly(initial_state(FW, yaw_rad=0.3), Command.takeoff(60.0), 60.0, FW)
    lift = next(i for i, s in enumerate(traj) if not s.on_ground)
    # ground roll: from rest at max_accel to min speed takes min/accel seconds
    assert traj[lift].t_s == pytest.approx(FW.min_speed_mps / FW.max_accel_mps2, abs=0.11)
    for s in traj[:lift]:
        assert s.pos_ned_m[2] == 0.0 and s.yaw_rad == pytest.approx(0.3)
    for s in traj[lift:]:
        assert horizontal_airspeed_mps(s, QUIET) >= FW.min_speed_mps
        assert s.vel_ned_mps[2] >= -FW.max_climb_mps - 1e-9
    assert max(-s.vel_ned_mps[2] for s in traj) == pytest.approx(FW.max_climb_mps)
    end = traj[-1]
    assert end.hold_center_ned_m is not None and end.hold_center_ned_m[2] == -60.0
    assert end.pos_ned_m[2] == pytest.approx(-60.0, abs=0.5)
    later = fly(end, Command.takeoff(60.0), 60.0, FW)
    r = np.array([np.linalg.norm(s.pos_ned_m[:2] - end.hold_center_ned_m[:2]) for s in later[-200:]])
    assert r == pytest.approx(FW.loiter_radius_m, rel=0.02)


def test_fixed_wing_lands_along_its_heading_and_rolls_out_to_rest():
    s0 = initial_state(FW, (0.0, 0.0, -50.0), yaw_rad=-1.0, airborne=True)
    traj = fly(s0, Command.land(), 80.0, FW)
    touch = next(i for i, s in enumerate(traj) if s.on_ground)
    for s in traj[:touch]:
        assert horizontal_airspeed_mps(s, QUIET) >= FW.min_speed_mps
        assert s.vel_ned_mps[2] <= FW.max_descent_mps + 1e-9
        assert s.yaw_rad == pytest.approx(-1.0)
    assert traj[touch - 1].vel_ned_mps[2] == pytest.approx(FW.land_speed_mps, abs=1e-3)
    assert all(s.on_ground and s.pos_ned_m[2] == 0.0 for s in traj[touch:])
    roll = [hspeed(s.vel_ned_mps) for s in traj[touch:]]
    assert all(b <= a for a, b in zip(roll, roll[1:]))  # decelerating
    assert traj[-1].on_ground and not np.any(traj[-1].vel_ned_mps)


def test_fixed_wing_in_wind_keeps_its_airspeed_envelope_and_ground_referenced_loiter():
    noise = NoiseConfig(wind_ned_mps=(8.0, 0.0, 0.0))
    s0 = initial_state(FW, (0, 0, -200.0), airborne=True)
    traj = fly(s0, Command.hold(), 240.0, FW, noise)
    air = [horizontal_airspeed_mps(s, noise) for s in traj]
    assert min(air) >= FW.min_speed_mps and max(air) <= FW.max_speed_mps
    ground = [hspeed(s.vel_ned_mps) for s in traj]
    # loiter holds cruise airspeed and crabs: ground speed is 27.5 -/+ 8 m/s
    assert air[-600:] == pytest.approx([FW.cruise_speed_mps] * 600, abs=0.05)
    assert max(ground[-600:]) == pytest.approx(27.5 + 8.0, abs=0.3)
    assert min(ground[-600:]) == pytest.approx(27.5 - 8.0, abs=0.3)
    r = np.array([np.linalg.norm(s.pos_ned_m[:2]) for s in traj[-600:]])
    # the circle is over the ground, not drifting downwind; a wind of 30 % of the
    # airspeed squeezes it by a few metres
    assert r == pytest.approx(FW.loiter_radius_m, rel=0.08)
    assert np.mean(r) == pytest.approx(FW.loiter_radius_m, rel=0.01)


# ================================================================== missile


def _missile(alt_m=15_000.0):
    return initial_state(MISSILE, (0.0, 0.0, -alt_m), airborne=True)


def test_missile_turns_on_its_overload_radius():
    traj = fly(_missile(), Command.goto(vel_ned_mps=(0.0, 1020.0, 0.0)), 60.0, MISSILE)
    lat = np.array([lateral_accel_mps2(s) for s in traj])
    assert np.max(np.abs(lat)) <= MISSILE.max_lateral_accel_mps2 * (1 + 1e-12)
    sat = np.abs(lat - MISSILE.max_lateral_accel_mps2) < 1e-6
    centre, r = fit_circle(np.array([s.pos_ned_m[:2] for s, k in zip(traj, sat) if k]))
    assert r == pytest.approx(1020.0**2 / MISSILE.max_lateral_accel_mps2, rel=1e-3)
    assert traj[-1].yaw_rad == pytest.approx(math.pi / 2, abs=1e-4)
    assert all(abs(horizontal_airspeed_mps(s, QUIET) - 1020.0) < 1e-6 for s in traj)
    assert all(abs(s.pos_ned_m[2] + 15_000.0) < 1e-6 for s in traj)


def test_missile_speed_hold_and_change_inside_its_narrow_envelope():
    s = _missile()
    held = fly(s, Command.goto(vel_ned_mps=(1020.0, 0.0, 0.0)), 30.0, MISSILE)
    assert all(s.vel_ned_mps == pytest.approx([1020.0, 0.0, 0.0], abs=1e-9) for s in held)
    up = fly(held[-1], Command.goto(vel_ned_mps=(2000.0, 0.0, 0.0)), 60.0, MISSILE)
    sp = [horizontal_airspeed_mps(s, QUIET) for s in up]
    assert max(sp) == pytest.approx(MISSILE.max_speed_mps) and max(sp) <= MISSILE.max_speed_mps
    assert all(np.diff(sp) <= MISSILE.max_accel_mps2 * 0.1 + 1e-9)
    down = fly(up[-1], Command.goto(vel_ned_mps=(1.0, 0.0, 0.0)), 60.0, MISSILE)
    assert min(horizontal_airspeed_mps(s, QUIET) for s in down) == pytest.approx(MISSILE.min_speed_mps)


def test_missile_lateral_offset_of_1719_m_is_flown_stably():
    """The paper's transition vector (0, 1719.1) m, flown as a moving slot at 1020 m/s:
    converges without overshoot, inside the overload and speed limits."""
    s = _missile()
    rng = np.random.default_rng(0)
    ys, lats, speeds, along = [], [], [], []
    dt = 0.1
    for _ in range(1000):
        t_mid = s.t_s + 0.5 * dt  # setpoint for the middle of the period it is held
        cmd = Command.goto(pos_ned_m=(1020.0 * t_mid, 1719.1, -15_000.0), vel_ned_mps=(1020.0, 0.0, 0.0))
        s = step(s, cmd, dt, rng, MISSILE, QUIET)
        ys.append(s.pos_ned_m[1])
        lats.append(lateral_accel_mps2(s))
        speeds.append(horizontal_airspeed_mps(s, QUIET))
        along.append(s.pos_ned_m[0] - 1020.0 * s.t_s)
    ys = np.array(ys)
    assert np.max(np.abs(lats)) <= MISSILE.max_lateral_accel_mps2 * (1 + 1e-12)
    assert min(speeds) >= MISSILE.min_speed_mps and max(speeds) <= MISSILE.max_speed_mps
    assert ys.max() < 1719.1 + 1.0  # no overshoot
    assert np.all(np.diff(ys) > -1e-6)  # monotonic: no weaving
    assert ys[600 - 1] == pytest.approx(1719.1, abs=2.0)  # within 2 m after 60 s
    assert ys[-1] == pytest.approx(1719.1, abs=0.01)
    assert max(np.abs(along)) < 25.0  # the speed clamp costs a little along-track
    assert abs(along[-1]) <= 0.5 * 1020.0 * PHYSICS_DT_S + 0.01  # held-setpoint sampling
    assert s.pos_ned_m[2] == pytest.approx(-15_000.0, abs=0.01)


# ============================================================ noise and wind


def test_position_deviation_is_the_exact_ou_recursion_on_the_rng_draws():
    sigma, tau = 2.0, 1.0
    noise = NoiseConfig(position_sigma_m=sigma, position_tau_s=tau)
    s = initial_state(MR, (0, 0, -10.0), airborne=True)
    traj = fly(s, Command.hold(), 10.0, MR, noise, rng=np.random.default_rng(42), dt_s=0.05)
    rng = np.random.default_rng(42)
    e = math.exp(-PHYSICS_DT_S / tau)
    q = sigma * math.sqrt(1 - e * e)
    d = np.zeros(2)
    for k in range(1, len(traj) * 5 + 1):
        xi = rng.standard_normal(RANDOM_DRAWS_PER_SUBSTEP)
        d = d * e + q * xi[:2]
        if k % 5 == 0:
            st_ = traj[k // 5 - 1]
            np.testing.assert_allclose(st_.disturbance_ned_m, [d[0], d[1], 0.0], rtol=0, atol=1e-12)
            # truth = controller position + deviation; the controller holds exactly
            np.testing.assert_allclose(st_.pos_ned_m[:2] - d, [0.0, 0.0], atol=1e-9)


def test_position_deviation_has_std_sigma_per_axis_and_correlation_time_tau():
    sigma, tau = 3.0, 0.5
    noise = NoiseConfig(position_sigma_m=sigma, position_tau_s=tau)
    s = initial_state(MR, (0, 0, -10.0), airborne=True)
    s = step(s, Command.hold(), 5.0, np.random.default_rng(7), MR, noise)  # burn in 10 tau
    rng = np.random.default_rng(8)
    samples = []
    for _ in range(4000):
        s = step(s, Command.hold(), tau, rng, MR, noise)
        samples.append(s.pos_ned_m[:2] - s.nominal_pos_ned_m[:2])
    d = np.array(samples)
    std = d.std(axis=0)
    assert std == pytest.approx([sigma, sigma], rel=0.06)
    assert np.abs(d.mean(axis=0)).max() < 4 * sigma * math.sqrt(2.2 / len(d))
    rho = [np.corrcoef(d[:-1, i], d[1:, i])[0, 1] for i in (0, 1)]
    assert rho == pytest.approx([math.exp(-1.0)] * 2, abs=0.05)
    assert abs(np.corrcoef(d[:, 0], d[:, 1])[0, 1]) < 0.08  # independent axes


def test_two_vehicles_relative_distance_has_the_lemma_1_std():
    """sigma_ij^2 = sigma_i^2 + sigma_j^2 for the distance held by two vehicles."""
    s_i, s_j = 1.5, 2.0
    n_i = NoiseConfig(position_sigma_m=s_i, position_tau_s=0.25)
    n_j = NoiseConfig(position_sigma_m=s_j, position_tau_s=0.25)
    a = initial_state(MR, (0.0, 0.0, -20.0), airborne=True)
    b = initial_state(MR, (600.0, 800.0, -20.0), airborne=True)
    ra, rb = np.random.default_rng(1), np.random.default_rng(2)
    a = step(a, Command.hold(), 3.0, ra, MR, n_i)
    b = step(b, Command.hold(), 3.0, rb, MR, n_j)
    dist = []
    for _ in range(3000):
        a = step(a, Command.hold(), 0.25, ra, MR, n_i)
        b = step(b, Command.hold(), 0.25, rb, MR, n_j)
        dist.append(np.linalg.norm(a.pos_ned_m - b.pos_ned_m))
    dist = np.array(dist)
    assert dist.mean() == pytest.approx(1000.0, abs=0.3)
    assert dist.std() == pytest.approx(math.hypot(s_i, s_j), rel=0.07)


def test_no_position_deviation_on_the_ground_and_no_jump_at_touchdown():
    # a slow deviation (tau 200 s): it is large, but moves little per step
    noise = NoiseConfig(position_sigma_m=5.0, position_tau_s=200.0)
    rng = np.random.default_rng(3)
    s = initial_state(MR, (0, 0, -3.0), airborne=True)
    s = step(s, Command.hold(), 20.0, rng, MR, noise)
    assert np.linalg.norm(s.disturbance_ned_m) > 1.0
    prev = s
    for _ in range(200):
        s = step(s, Command.land(), 0.05, rng, MR, noise)
        if s.on_ground:
            break
        prev = s
    assert s.on_ground and not np.any(s.disturbance_ned_m)
    assert np.linalg.norm(s.pos_ned_m[:2] - prev.pos_ned_m[:2]) < 0.3  # no teleport
    rest = step(s, Command.idle(), 5.0, rng, MR, noise)
    np.testing.assert_array_equal(rest.pos_ned_m, s.pos_ned_m)


def test_gps_noise_is_on_the_report_not_on_truth():
    noise = NoiseConfig(gps_sigma_m=1.5)
    s = initial_state(MR, (10.0, 20.0, -30.0), airborne=True)
    rng = np.random.default_rng(11)
    m = np.array([measured_position_ned_m(s, rng, noise) for _ in range(5000)])
    assert m.mean(axis=0) == pytest.approx([10.0, 20.0, -30.0], abs=0.1)
    assert m.std(axis=0) == pytest.approx([1.5] * 3, rel=0.05)
    after = step(s, Command.hold(), 1.0, np.random.default_rng(0), MR, noise)
    np.testing.assert_allclose(after.pos_ned_m, s.pos_ned_m, atol=1e-12)
    assert np.all(measured_position_ned_m(s, rng, QUIET) == s.pos_ned_m)


def test_gusts_have_their_std_and_disturb_but_do_not_break_the_hover():
    noise = NoiseConfig(gust_sigma_mps=1.0, gust_tau_s=0.5, wind_ned_mps=(3.0, 0.0, 0.0))
    s = initial_state(MR, (0, 0, -50.0), airborne=True)
    rng = np.random.default_rng(4)
    s = step(s, Command.hold(), 5.0, rng, MR, noise)
    g, p = [], []
    for _ in range(3000):
        s = step(s, Command.hold(), 0.5, rng, MR, noise)
        g.append(s.gust_ned_mps)
        p.append(s.pos_ned_m)
        assert hspeed(s.vel_ned_mps - s.gust_ned_mps) <= MR.max_speed_mps + 1e-9
    assert np.array(g).std(axis=0) == pytest.approx([1.0] * 3, rel=0.07)
    p = np.array(p)
    assert 0.01 < p[:, 0].std() < 2.0  # pushed around, but held
    assert np.abs(p.mean(axis=0) - [0, 0, -50.0]).max() < 0.2


# ========================================= robustness, determinism, chunking


def _hold_equivalent(bad: Command, limits: VehicleLimits, start: VehicleState):
    noise = NoiseConfig(position_sigma_m=1.0, gust_sigma_mps=0.5)
    a = fly(start, bad, 5.0, limits, noise, rng=np.random.default_rng(9))
    b = fly(start, Command.hold(), 5.0, limits, noise, rng=np.random.default_rng(9))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.pos_ned_m, y.pos_ned_m)
        assert x.mode is CommandKind.HOLD
    return a


@pytest.mark.parametrize(
    "bad",
    [
        Command.goto(pos_ned_m=(math.nan, 0.0, -10.0)),
        Command.goto(pos_ned_m=(1e300, 1e300, -1e300)),
        Command.goto(vel_ned_mps=(math.inf, 0.0, 0.0)),
        Command.goto(pos_ned_m=(5.0, 5.0, -10.0), yaw_rad=math.nan),
        Command.takeoff(math.nan),
        Command.goto(),
    ],
)
@pytest.mark.parametrize("limits", [MR, FW], ids=["multirotor", "fixed-wing"])
def test_a_non_finite_or_absurd_command_is_flown_as_hold(bad, limits):
    start = initial_state(limits, (0.0, 0.0, -30.0), airborne=True)
    traj = _hold_equivalent(bad, limits, start)
    assert all(np.all(np.isfinite(s.pos_ned_m)) for s in traj)


def test_idle_in_the_air_is_hold():
    start = initial_state(FW, (0.0, 0.0, -30.0), airborne=True)
    _hold_equivalent(Command.idle(), FW, start)


def _scripted(limits, chunks, seed=5):
    noise = NoiseConfig(position_sigma_m=2.0, position_tau_s=1.0, gust_sigma_mps=1.0, wind_ned_mps=(2.0, 1.0, 0.0))
    rng = np.random.default_rng(seed)
    s = initial_state(limits)
    plan = [(Command.takeoff(30.0), 20.0), (Command.goto(pos_ned_m=(200.0, -80.0, -40.0)), 30.0),
            (Command.hold(), 10.0), (Command.goto(vel_ned_mps=(0.0, 20.0, 1.0)), 10.0), (Command.land(), 40.0)]
    out = []
    for cmd, duration in plan:
        n = int(round(duration / chunks))
        for _ in range(n):
            s = step(s, cmd, chunks, rng, limits, noise)
        out.append(s)
    return out


@pytest.mark.parametrize("limits", [MR, FW], ids=["multirotor", "fixed-wing"])
def test_chunking_time_in_whole_physics_periods_does_not_change_the_result(limits):
    fine = _scripted(limits, 0.01)
    coarse = _scripted(limits, 0.1)
    big = _scripted(limits, 1.0)
    for a, b, c in zip(fine, coarse, big):
        for name in ("pos_ned_m", "vel_ned_mps", "disturbance_ned_m", "gust_ned_mps", "accel_ned_mps2"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
            np.testing.assert_array_equal(getattr(a, name), getattr(c, name))
        assert a.on_ground == b.on_ground == c.on_ground and a.mode is b.mode is c.mode
        assert a.t_s == pytest.approx(b.t_s) == pytest.approx(c.t_s)
    assert fine[-1].on_ground  # the script really did fly and land


def test_same_seed_same_trajectory_and_another_seed_another():
    a = _scripted(FW, 0.1, seed=1)
    b = _scripted(FW, 0.1, seed=1)
    c = _scripted(FW, 0.1, seed=2)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.pos_ned_m, y.pos_ned_m)
    assert not np.array_equal(a[2].pos_ned_m, c[2].pos_ned_m)


def test_replacing_the_truth_position_is_honoured():
    s = initial_state(MR, (0.0, 0.0, -10.0), airborne=True)
    s = step(s, Command.hold(), 1.0, np.random.default_rng(0), MR, NoiseConfig(position_sigma_m=1.0))
    moved = dataclasses.replace(s, pos_ned_m=(50.0, 0.0, -10.0))
    after = step(moved, Command.goto(vel_ned_mps=(0.0, 0.0, 0.0)), 0.01, np.random.default_rng(0), MR, QUIET)
    assert after.pos_ned_m[0] == pytest.approx(50.0, abs=0.1)


# ==================================================================== properties

_num = st.one_of(
    st.floats(-2000.0, 2000.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0]),
)
_vec = st.one_of(st.none(), st.tuples(_num, _num, _num))
_commands = st.builds(
    Command,
    kind=st.sampled_from(list(CommandKind)),
    pos_ned_m=_vec,
    vel_ned_mps=_vec,
    yaw_rad=st.one_of(st.none(), _num),
    takeoff_alt_m=st.one_of(st.none(), _num),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    which=st.sampled_from(["multirotor", "fixed-wing", "missile"]),
    airborne=st.booleans(),
    plan=st.lists(st.tuples(_commands, st.sampled_from([0.01, 0.1, 0.37, 1.0, 3.0])), min_size=1, max_size=6),
    seed=st.integers(0, 2**32 - 1),
    noisy=st.booleans(),
)
@example(which="multirotor", airborne=False, noisy=True, seed=2,   # gust 2.13 m/s down while standing
         plan=[(Command(kind=CommandKind.IDLE), 0.01), (Command(kind=CommandKind.IDLE), 0.37),
               (Command(kind=CommandKind.IDLE), 3.0)])
def test_random_commands_never_break_limits_or_produce_nan(which, airborne, plan, seed, noisy):
    limits = {"multirotor": MR, "fixed-wing": FW, "missile": MISSILE}[which]
    fw = limits.vehicle_type is VehicleType.FIXED_WING
    noise = NoiseConfig(position_sigma_m=3.0, gust_sigma_mps=1.0) if noisy else QUIET
    s = initial_state(limits, (0.0, 0.0, -500.0 if airborne else 0.0), airborne=airborne)
    rng = np.random.default_rng(seed)
    for cmd, dt in plan:
        s = step(s, cmd, dt, rng, limits, noise)
        for name in ("pos_ned_m", "vel_ned_mps", "accel_ned_mps2", "disturbance_ned_m"):
            assert np.all(np.isfinite(getattr(s, name))), name
        assert math.isfinite(s.yaw_rad) and math.isfinite(s.roll_rad) and math.isfinite(s.pitch_rad)
        assert s.pos_ned_m[2] <= 0.0
        if s.on_ground:
            assert s.pos_ned_m[2] == 0.0 and not np.any(s.disturbance_ned_m)
        air = horizontal_airspeed_mps(s, noise)
        if fw and not s.on_ground:
            assert limits.min_speed_mps - 1e-9 <= air <= limits.max_speed_mps + 1e-9
            assert abs(lateral_accel_mps2(s)) <= limits.max_lateral_accel_mps2 * (1 + 1e-9)
        if not fw:  # the commanded part of the motion (gusts add on top in the air; on the
            # ground the vehicle stands still while the gust process runs on)
            v = s.vel_ned_mps - (0.0 if s.on_ground else s.gust_ned_mps)
            assert hspeed(v) <= limits.max_speed_mps + 1e-9
            assert -limits.max_climb_mps - 1e-9 <= v[2] <= limits.max_descent_mps + 1e-9
        if not noisy and fw and not s.on_ground:
            assert -limits.max_climb_mps - 1e-9 <= s.vel_ned_mps[2] <= limits.max_descent_mps + 1e-9
