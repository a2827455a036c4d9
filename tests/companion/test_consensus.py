"""The plan-consistency scheme, pure: compute on the coordinator, verify on receivers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fcfca_uav.companion import consensus as cs
from fcfca_uav.companion.config import load_config
from fcfca_uav.core.errors import ParameterError
from fcfca_uav.core.guidance import GuidanceConfig, initial_state
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SIX = load_config(ROOT / "scenarios/formations/companion_six_scaled.toml")


def gcfg(cfg, **kw) -> GuidanceConfig:
    return GuidanceConfig(params=cfg.formation.params,
                          max_speed_mps=tuple(v.max_speed_mps for v in cfg.vehicles),
                          min_speed_mps=tuple(v.min_speed_mps for v in cfg.vehicles),
                          max_accel_mps2=tuple(v.max_accel_mps2 for v in cfg.vehicles),
                          ref_velocity_mps=cfg.companion.cruise_velocity_mps, **kw)


def six_plan(noise=None, stale=None):
    state = initial_state(SIX.initial_slots_m)
    x = SIX.initial_slots_m + (0 if noise is None else noise)
    targets = cs.swap_targets(state.targets_m, SIX.ids, 2, 5)
    return state, cs.compute(state, gcfg(SIX), epoch=3, coordinator=1, ids=SIX.ids, positions_m=x,
                             targets_m=targets, stale=stale or [False] * 6, t_snap_s=10.0, t_start_s=11.0)


def test_six_vehicle_swap_plan_is_the_cascade_and_verifies_bit_for_bit():
    state, (ann, st_, events) = six_plan()
    assert ann.status is cs.PlanStatus.TRANSITION and ann.epoch == 3 and st_.epoch == 3
    moved = [SIX.ids[i] for i in range(6) if np.any(ann.deltas_m[i] != 0)]
    assert moved == [2, 3, 6]
    assert [e[0] for e in events] == ["forecast", "plan"]
    res, st2, note = cs.verify(state, gcfg(SIX), ann, SIX.ids)
    assert res is cs.AckResult.ACCEPTED and note == "recomputed: identical"
    np.testing.assert_array_equal(st2.transition_m, st_.transition_m)
    np.testing.assert_array_equal(st2.targets_m, st_.targets_m)
    # the early-restoration point and the leg the path tracking holds are the same
    assert st2.restore_ratio == st_.restore_ratio > 1.0
    np.testing.assert_array_equal(st2.leg_origin_m, st_.leg_origin_m)
    # every wire value is float32-exact, so the message carries the plan exactly
    for a in (ann.positions_m, ann.targets_m, ann.deltas_m):
        np.testing.assert_array_equal(a, a.astype(np.float32).astype(np.float64))


@settings(max_examples=15, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=12, max_size=12))
def test_any_snapshot_recomputes_to_the_same_digest(noise):
    state, (ann, _, _) = six_plan(np.array(noise).reshape(6, 2))
    res, st2, note = cs.verify(state, gcfg(SIX), ann, SIX.ids)
    assert res is cs.AckResult.ACCEPTED
    assert (st2 is None) == (not ann.flown)
    assert note == "recomputed: identical" or not ann.flown


def test_verify_rejects_tampering_and_foreign_formations():
    state, (ann, _, _) = six_plan()
    bad = replace(ann, deltas_m=ann.deltas_m + np.array([[0.0, 1.0]] + [[0.0, 0.0]] * 5))
    assert cs.verify(state, gcfg(SIX), bad, SIX.ids)[0] is cs.AckResult.MISMATCH
    assert cs.verify(state, gcfg(SIX), ann, (1, 2, 3, 4, 5, 7))[0] is cs.AckResult.BAD


def test_a_different_but_safe_plan_is_flown_an_unsafe_one_is_not():
    """Another platform's numerics give other vectors: receivers fly the coordinator's
    only if they pass the exact check on the announced snapshot."""
    state, (ann, _, _) = six_plan()
    wider = ann.deltas_m * 1.02                    # a slightly wider detour, still safe (0.98 is not)
    other = replace(ann, deltas_m=cs.f32(wider), digest=cs.plan_digest(ann.epoch, ann.ids, ann.status,
                                                                       ann.positions_m, ann.targets_m, cs.f32(wider)))
    res, st2, note = cs.verify(state, gcfg(SIX), other, SIX.ids)
    assert res is cs.AckResult.ACCEPTED and "passes the exact check" in note
    np.testing.assert_array_equal(st2.transition_m, other.deltas_m)
    # restored early from the announced snapshot, tracking the announced leg
    from fcfca_uav.core.coordination import restoration_ratio
    assert st2.restore_ratio == restoration_ratio(other.positions_m, other.targets_m, other.deltas_m,
                                                  SIX.formation.params) > 1.0
    np.testing.assert_array_equal(st2.leg_origin_m, other.positions_m)
    zero = np.zeros_like(ann.deltas_m)              # straight through: the forecast collision
    unsafe = replace(ann, deltas_m=zero, digest=cs.plan_digest(ann.epoch, ann.ids, ann.status,
                                                               ann.positions_m, ann.targets_m, zero))
    assert cs.verify(state, gcfg(SIX), unsafe, SIX.ids)[0] is cs.AckResult.MISMATCH


def test_stale_vehicle_that_must_move_is_refused_one_that_may_stay_is_an_obstacle():
    stale = [False, True, False, False, False, False]          # vehicle 2 (must move in the swap)
    _, (ann, st_, _) = six_plan(stale=stale)
    assert ann.status is cs.PlanStatus.REFUSED and st_ is None
    assert "vehicle 2 is stale or uncontrolled" in ann.reason
    stale = [True, False, False, False, False, False]          # vehicle 1 (keeps its slot)
    _, (ann, st_, _) = six_plan(stale=stale)
    assert ann.flown and np.all(ann.deltas_m[0] == 0)
    np.testing.assert_array_equal(ann.targets_m[0], ann.positions_m[0])


def test_infeasible_is_reported_never_flown():
    cfg = replace(SIX, formation=replace(SIX.formation, params=replace(SIX.formation.params, margin_m=20.0)))
    state = initial_state(cfg.initial_slots_m)
    ann, st_, _ = cs.compute(state, gcfg(cfg), epoch=1, coordinator=1, ids=cfg.ids,
                             positions_m=cfg.initial_slots_m,
                             targets_m=cs.swap_targets(state.targets_m, cfg.ids, 2, 5), stale=[False] * 6,
                             t_snap_s=0.0, t_start_s=1.0)
    assert ann.status is cs.PlanStatus.INFEASIBLE and st_ is None and ann.reason
    assert np.all(ann.deltas_m == 0)


def test_swap_names_unknown_vehicle():
    with pytest.raises(ParameterError, match="vehicle id 9"):
        cs.swap_targets(SIX.initial_slots_m, SIX.ids, 2, 9)


def test_enums_match_the_dialect():
    from fcfca_uav.mavlink.codec import mav
    for s in cs.PlanStatus:
        assert getattr(mav, f"FCFCA_PLAN_{s.name}") == s.value
    for a in cs.AckResult:
        assert getattr(mav, f"FCFCA_ACK_{a.name}") == a.value
