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
    # a plan in stages says how many ("recomputed: identical (4 stages)")
    legs = len(ann.legs_m)
    assert note == "recomputed: identical" + (f" ({legs} stages)" if legs > 1 else "") or not ann.flown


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


# ---------------------------------------------------------------- plans in stages, free assignment
def _grid9(assignment: str = "fixed"):
    """The 3x3 grid of scenarios/grid_rotation_180.toml as a companion would fly it."""
    from fcfca_uav.companion.config import parse_config
    from fcfca_uav.core.guidance import Algorithm
    from fcfca_lab.scenario.fullstack import companion_config
    from fcfca_lab.scenario.loader import load_scenario
    sc = load_scenario(ROOT / "scenarios/grid_rotation_180.toml")
    text = companion_config(sc, Algorithm.FCFCA, 15600, sc.slots_m if hasattr(sc, "slots_m") else
                            np.array([v.slot_m for v in sc.vehicles]))
    text = text.replace('assignment = "fixed"', f'assignment = "{assignment}"')
    cfg = parse_config(text, "grid9.toml")
    return cfg, sc.events[0].targets_m


#: a permutation of the 3x3 grid the planner flies in lanes (4 stages)
LANES_PERM = [4, 5, 2, 6, 3, 8, 7, 0, 1]


def _grid9_plan(assignment: str = "fixed", perm=None):
    cfg, targets = _grid9(assignment)
    if perm is not None:
        targets = cfg.initial_slots_m[perm]
    state = initial_state(cfg.initial_slots_m)
    g = cfg.guidance_config()
    out = cs.compute(state, g, epoch=2, coordinator=cfg.ids[0], ids=cfg.ids, positions_m=cfg.initial_slots_m,
                     targets_m=targets, stale=[False] * len(cfg.ids), t_snap_s=5.0, t_start_s=6.0)
    return cfg, g, state, out


def test_a_plan_in_stages_is_announced_with_every_leg_and_recomputed_bit_for_bit():
    cfg, g, state, (ann, st_, _) = _grid9_plan(perm=LANES_PERM)
    assert ann.status is cs.PlanStatus.TRANSITION and len(ann.legs_m) == 4 and len(ann.more_legs_m) == 3
    # the coordinator flies the float32 legs it announced
    assert len(st_.stages_m) == 4 and st_.stage == 0
    for a, b in zip(st_.stages_m, ann.stages_m):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(st_.transition_m, ann.deltas_m)
    assert ann.digest == cs.announcement_digest(ann)
    res, st2, note = cs.verify(state, g, ann, cfg.ids)
    assert res is cs.AckResult.ACCEPTED and note == "recomputed: identical (4 stages)"
    for a, b in zip(st2.stages_m, st_.stages_m):
        np.testing.assert_array_equal(a, b)
    # through the wire, in parts, and back
    from fcfca_uav.mavlink import formation as fm
    from fcfca_uav.mavlink.codec import Encoder, decode_one
    r = fm.Reassembly()
    outs = [r.feed(fm.decode(decode_one(Encoder(200, 191).encode(m)))) for m in fm.to_messages(ann.to_wire())]
    back = cs.Announcement.from_wire(outs[-1])
    assert cs.verify(state, g, back, cfg.ids)[0] is cs.AckResult.ACCEPTED and back.digest == ann.digest


def test_the_digest_covers_the_later_legs():
    cfg, g, state, (ann, _, _) = _grid9_plan(perm=LANES_PERM)
    moved = replace(ann, more_legs_m=ann.more_legs_m[:2] + (ann.more_legs_m[2] + 0.5,))
    assert cs.verify(state, g, moved, cfg.ids)[:1] == (cs.AckResult.MISMATCH,)
    assert "digest does not match" in cs.verify(state, g, moved, cfg.ids)[2]
    # a leg that differs from the receiver's, announced honestly: every leg is checked
    straight = replace(ann, deltas_m=np.zeros_like(ann.deltas_m), more_legs_m=())
    straight = replace(straight, digest=cs.announcement_digest(straight))
    res, st_, note = cs.verify(state, g, straight, cfg.ids)
    assert res is cs.AckResult.MISMATCH and st_ is None and "fails the exact check" in note
    # a different plan that passes the exact check on every leg is flown (its own stages)
    fin = ann.final_m
    t1 = ann.stages_m[0]
    twice = replace(ann, more_legs_m=(cs.f32(t1 - fin),) + ann.more_legs_m)
    twice = replace(twice, digest=cs.announcement_digest(twice))
    res, st_, note = cs.verify(state, g, twice, cfg.ids)
    assert res is cs.AckResult.ACCEPTED and "passes the exact check" in note and len(st_.stages_m) == 5


def test_a_free_assignment_is_the_snapshots_and_the_digest_covers_the_slots():
    # the grid turned 180 degrees is the same set of slots: with "free" nobody has to move
    cfg, g, state, (ann, st_, _) = _grid9_plan("free")
    assert g.assignment.value == "free"
    assert ann.status is cs.PlanStatus.DIRECT and ann.legs_m == ()
    assert ann.slots == tuple(range(8, -1, -1))                 # vehicle k takes the target row 8 - k
    np.testing.assert_array_equal(ann.final_m, cfg.initial_slots_m)
    np.testing.assert_array_equal(st_.targets_m, cfg.initial_slots_m)
    res, _, note = cs.verify(state, g, ann, cfg.ids)
    assert res is cs.AckResult.ACCEPTED and note == "recomputed: identical"
    other = replace(ann, slots=tuple(range(9)))                  # the slots changed, the digest not
    assert cs.verify(state, g, other, cfg.ids)[0] is cs.AckResult.MISMATCH
    twice = replace(ann, slots=(0,) * 9)
    res, _, note = cs.verify(state, g, twice, cfg.ids)
    assert res is cs.AckResult.BAD and "one slot" in note
    # a stale vehicle cannot be given another slot
    stale = [False] * 9
    stale[0] = True
    ann2, st2, _ = cs.compute(state, g, epoch=2, coordinator=2, ids=cfg.ids, positions_m=cfg.initial_slots_m,
                              targets_m=_grid9("free")[1], stale=stale, t_snap_s=5.0, t_start_s=6.0)
    assert ann2.status is cs.PlanStatus.REFUSED and st2 is None and "vehicle 1" in ann2.reason
