import numpy as np
import pytest

from fcfca_uav.core import FormationParams, ParameterError
from fcfca_uav.core import guidance as g

from cases import outfield, six_missile
from kinematic import fly


def missile_cfg(scaling="common", algorithm="fcfca", **kw):
    p, pos, tgt = six_missile()
    cfg = g.GuidanceConfig(p, (1100.0,) * 6, (940.0,) * 6, (40.0,) * 6, ref_velocity_mps=(1020.0, 0.0),
                           scaling=scaling, algorithm=algorithm, **kw)
    return cfg, pos, tgt


def test_common_scaling_flies_the_six_missile_plan_at_the_forecast_clearance():
    cfg, pos, tgt = missile_cfg()
    r = fly(cfg, pos, tgt, t_end_s=200.0)
    assert r["formed_at"] is not None
    kinds = [e for e, _ in r["events"]]
    assert kinds[:2] == ["forecast", "plan"] and "restore" in kinds and "formed" in kinds
    planned = r["state"].plan.evaluation.clearance_m
    off = ~np.eye(6, dtype=bool)
    # what is flown under the limits is what was checked: every pair at or above its
    # predicted clearance (to 0.5 %), v2–v5 at d_s = 650 m
    assert np.all(r["dmin"][off] >= planned[off] * 0.999)
    assert r["dmin"][1, 4] == pytest.approx(650.0, abs=3.0)
    assert np.all(r["speeds"] <= 1100.0 + 1e-6) and np.all(r["speeds"] >= 940.0 - 1e-6)


def test_independent_saturation_bends_the_paths_and_breaches_d_s():
    # the literal form, flown as planned (no re-forecast: that would correct the bend)
    cfg, pos, tgt = missile_cfg(scaling="independent", reforecast=False)
    r = fly(cfg, pos, tgt, t_end_s=200.0)
    assert r["dmin"][1, 4] < 650.0 - 10.0


def test_baseline_breaches_and_approaches_repeatedly():
    cfg, pos, tgt = missile_cfg(algorithm="baseline")
    r = fly(cfg, pos, tgt, t_end_s=300.0, noise_m=0.2, seed=2)
    assert r["dmin"][1, 4] < 650.0


def test_outfield_swap_flown_by_fixed_wings_keeps_26_m():
    p, pos, tgt = outfield()
    cfg = g.GuidanceConfig(p, (35.0, 35.0), (18.0, 18.0), (4.0, 4.0), ref_velocity_mps=(27.5, 0.0))
    r = fly(cfg, pos, tgt, t_end_s=200.0)
    assert r["formed_at"] is not None
    assert r["dmin"][0, 1] >= 26.0 * 0.995


def test_infeasible_plan_is_reported_and_not_flown():
    p = FormationParams(sigma_m=(176.8,) * 6, k_c=1.0, d_s_m=650.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7,
                        corridor_m=1500.0, corridor_center_m=(-500.0, 0.0))
    _, pos, tgt = six_missile()
    cfg = g.GuidanceConfig(p, (1100.0,) * 6, (940.0,) * 6, (40.0,) * 6, ref_velocity_mps=(1020.0, 0.0))
    st = g.initial_state(pos)
    out = g.new_configuration(st, cfg, pos, 0.0, tgt)
    assert [e for e, _ in out.events] == ["forecast", "infeasible"]
    assert out.state.phase is g.Phase.FORMED
    assert np.array_equal(out.state.targets_m, pos)       # keeps its slots


def test_infeasible_configuration_mid_transition_keeps_flying_the_checked_plan():
    cfg, pos, tgt = missile_cfg()
    st = g.new_configuration(g.initial_state(pos), cfg, pos, 0.0, tgt).state
    assert st.phase is g.Phase.TRANSITION
    narrow = g.GuidanceConfig(
        FormationParams(sigma_m=(176.8,) * 6, k_c=1.0, d_s_m=650.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7,
                        corridor_m=900.0, corridor_center_m=(-500.0, 0.0)),
        (1100.0,) * 6, (940.0,) * 6, (40.0,) * 6, ref_velocity_mps=(1020.0, 0.0))
    # the same swap again, under a corridor (1800 m) too narrow for any detour
    out = g.new_configuration(st, narrow, pos, 0.0, tgt)
    assert [e for e, _ in out.events] == ["forecast", "infeasible"]
    assert out.state.phase is g.Phase.TRANSITION
    assert np.array_equal(out.state.transition_m, st.transition_m)
    assert np.array_equal(out.state.targets_m, st.targets_m)


def test_phase_table_refuses_impossible_changes():
    with pytest.raises(g.PhaseError):
        g._advance(g.Phase.FORMED, g.Phase.RESTORATION)
    with pytest.raises(g.PhaseError):
        g._advance(g.Phase.TRANSITION, g.Phase.FORMED)


def test_cruise_speed_outside_an_envelope_is_refused_naming_the_vehicle():
    p, _, _ = outfield()
    with pytest.raises(ParameterError) as ei:
        g.GuidanceConfig(p, (35.0, 25.0), (18.0, 18.0), (4.0, 4.0), ref_velocity_mps=(27.5, 0.0))
    assert ei.value.key == "vehicle[1].max_speed_mps"


def test_step_rejects_non_finite_positions():
    p, pos, _ = outfield()
    cfg = g.GuidanceConfig(p, (35.0, 35.0), (18.0, 18.0), (4.0, 4.0), ref_velocity_mps=(27.5, 0.0))
    with pytest.raises(ParameterError):
        g.step(g.initial_state(pos), cfg, np.array([[0, 0], [np.nan, 0]]), 0.0, 0.05)


@pytest.mark.parametrize("early", [True, False])
def test_early_restoration_keeps_the_clearance_and_forms_sooner(early):
    cfg, pos, tgt = missile_cfg()
    cfg = g.GuidanceConfig(**{**cfg.__dict__, "early_restoration": early})
    r = fly(cfg, pos, tgt, t_end_s=200.0)
    assert r["formed_at"] is not None
    off = ~np.eye(6, dtype=bool)
    assert np.all(r["dmin"][off] >= 650.0 - 0.5)
    ratio = r["state"].restore_ratio
    assert (ratio > 3.0) if early else (ratio == 1.0)
    if early:
        late = fly(g.GuidanceConfig(**{**cfg.__dict__, "early_restoration": False}), pos, tgt, t_end_s=200.0)
        assert r["formed_at"] < late["formed_at"] - 5.0


def test_path_tracking_halves_what_an_unseen_drift_takes_off_the_clearance():
    """v5 drifts east at 3 m/s (wind, a biased autopilot) through the whole swap.
    Target seeking alone lets the drift carry the pair 14–15 m inside the checked
    650 m; tracking the checked leg holds it to about half of that."""
    cfg, pos, tgt = missile_cfg()
    drift = np.zeros((6, 2))
    drift[4] = (0.0, 3.0)
    lost = {}
    for gain in (0.0, None):
        # path tracking alone (the re-forecast, tests/core/test_reforecast.py, is off)
        c = g.GuidanceConfig(**{**cfg.__dict__, "track_gain_per_s": gain, "reforecast": False})
        r = fly(c, pos, tgt, t_end_s=200.0, drift_mps=drift)
        assert r["formed_at"] is not None
        lost[gain] = 650.0 - r["dmin"][1, 4]
    assert lost[0.0] > 10.0
    assert 0.0 < lost[None] < 0.6 * lost[0.0]


def test_track_gain_default_and_validation():
    cfg, _, _ = missile_cfg()
    # min(k_qp, sqrt(a_min / (4 k_c sigma_max))) = sqrt(40 / 1000)
    assert cfg.track_gain == pytest.approx(0.2, rel=1e-3)
    with pytest.raises(ParameterError, match="track_gain_per_s"):
        g.GuidanceConfig(**{**cfg.__dict__, "track_gain_per_s": float("nan")})


def test_path_tracking_does_not_depend_on_the_reference_point():
    """The companion re-anchors the reference at mean(q − a) every step: shifting the
    positions and the leg's origin by any translations must not change a command."""
    from fcfca_uav.core.guidance import path_tracking

    rng = np.random.default_rng(7)
    vmin, vmax = np.full(6, 900.0), np.full(6, 1100.0)
    cmd = np.tile([1000.0, 0.0], (6, 1))
    for _ in range(20):
        a, x0 = rng.normal(size=(6, 2)) * 1000, rng.normal(size=(6, 2)) * 1000
        x = x0 + rng.uniform() * (a - x0) + rng.normal(size=(6, 2)) * 30
        u = path_tracking(a, x0, x, 0.2, cmd, vmin, vmax)
        moved = path_tracking(a, x0 + rng.normal(size=2) * 500, x + rng.normal(size=2) * 500, 0.2, cmd, vmin, vmax)
        np.testing.assert_allclose(moved, u, atol=1e-9)
        assert np.abs(u).max() > 0.1            # there is a deviation to correct
        # on the nominal leg (any common progress, any translation) there is nothing to correct
        f = rng.uniform()
        on_leg = a - f * (a - x0) + rng.normal(size=2) * 100
        np.testing.assert_allclose(path_tracking(a, x0, on_leg, 0.2, cmd, vmin, vmax), 0.0, atol=1e-9)


def test_a_restoration_switched_from_outside_tracks_the_leg_from_where_the_formation_is():
    """A companion following a peer's restoration replaces the phase itself: the leg it
    then tracks must start at the positions of its next step, not at the plan's
    snapshot (that leg is the straight path the forecast flagged)."""
    from dataclasses import replace

    cfg, pos, tgt = missile_cfg()
    st = g.new_configuration(g.initial_state(pos), cfg, pos, 0.0, tgt).state
    assert st.phase is g.Phase.TRANSITION
    np.testing.assert_array_equal(st.leg_origin_m, pos)
    here = pos + st.transition_m * 0.4
    switched = replace(st, phase=g.Phase.RESTORATION, scale=0.0, leg_origin_m=None)
    out = g.step(switched, cfg, here, 0.0, 0.02)
    np.testing.assert_allclose(out.state.leg_origin_m, here)
    # ... so at that point there is nothing to correct: the command is the plain law's
    plain = g.step(switched, g.GuidanceConfig(**{**cfg.__dict__, "track_gain_per_s": 0.0}), here, 0.0, 0.02)
    np.testing.assert_allclose(out.velocity_cmd_mps, plain.velocity_cmd_mps, atol=1e-9)
