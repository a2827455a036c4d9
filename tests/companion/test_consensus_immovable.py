"""The consensus passes its stale and lost vehicles to the planner as immovable: a
plan that must not move a stale vehicle is found (the others detour) instead of
refused, every receiver that sees the same vehicles stale recomputes it bit for bit,
and the refusal in ``_plan`` stays the last word."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fcfca_uav.companion import consensus as cs
from fcfca_uav.companion.config import load_config
from fcfca_uav.core.coordination import evaluate
from fcfca_uav.core.errors import ParameterError
from fcfca_uav.core.guidance import initial_state

ROOT = Path(__file__).resolve().parents[2]
SIX = load_config(ROOT / "scenarios/formations/companion_six_scaled.toml")


def _swap(stale):
    g = SIX.guidance_config()
    state = initial_state(SIX.initial_slots_m)
    x = SIX.initial_slots_m                                   # formed: the paper's cascade moves v2, v3, v6
    targets = cs.swap_targets(state.targets_m, SIX.ids, 2, 5)
    ann, st, _ = cs.compute(state, g, epoch=3, coordinator=1, ids=SIX.ids, positions_m=x, targets_m=targets,
                            stale=stale, t_snap_s=10.0, t_start_s=11.0)
    return g, state, ann, st


def test_the_swap_with_v3_stale_is_flown_around_it_where_it_was_refused():
    g, state, free, _ = _swap([False] * 6)
    assert np.any(free.deltas_m[2] != 0.0)                    # the paper's cascade moves v3 east
    g, state, ann, st = _swap([False, False, True, False, False, False])
    assert ann.status is cs.PlanStatus.TRANSITION and st is not None
    assert np.all(ann.deltas_m[2] == 0.0)                     # v3 exactly where it is
    np.testing.assert_array_equal(ann.targets_m[2], ann.positions_m[2])
    moved = [SIX.ids[i] for i in range(6) if np.any(ann.deltas_m[i] != 0.0)]
    assert moved == [1, 2, 4]                                 # v2, v1 and v4 detour west instead
    assert bool(evaluate(ann.positions_m, ann.final_m, ann.deltas_m, g.params).all_ok)
    # a receiver that sees v3 stale too recomputes the same digest
    res, st2, note = cs.verify(state, g, ann, SIX.ids, stale=[2])
    assert res is cs.AckResult.ACCEPTED and note == "recomputed: identical"
    np.testing.assert_array_equal(st2.transition_m, st.transition_m)
    # one that does not (a fresh view) plans otherwise, and flies the announced plan on the exact check
    res, st3, note = cs.verify(state, g, ann, SIX.ids)
    assert res is cs.AckResult.ACCEPTED and "passes the exact check" in note
    np.testing.assert_array_equal(st3.transition_m, ann.deltas_m)
    # a receiver that also sees v2 stale (the announcement moves it: not an obstacle of it) ignores v2
    res, _, note = cs.verify(state, g, ann, SIX.ids, stale=[1, 2])
    assert res is cs.AckResult.ACCEPTED and note == "recomputed: identical"


@pytest.mark.parametrize("k", [0, 2, 3, 5])
def test_any_one_stale_vehicle_that_keeps_its_slot_is_an_obstacle_of_a_flown_swap(k):
    stale = [i == k for i in range(6)]
    g, state, ann, _ = _swap(stale)
    assert ann.flown and np.all(ann.deltas_m[k] == 0.0)
    assert cs.verify(state, g, ann, SIX.ids, stale=[k])[2] == "recomputed: identical"


def test_a_command_that_moves_a_stale_vehicle_is_still_refused():
    _, _, ann, st = _swap([False, True, False, False, False, False])      # v2 swaps: it must move
    assert ann.status is cs.PlanStatus.REFUSED and st is None and "vehicle 2 is stale" in ann.reason


def test_a_refused_announcement_is_public_and_digested():
    x = SIX.initial_slots_m + 0.123
    ann = cs.refused(4, 1, 10.0, 11.0, SIX.ids, x, "vehicle 3 is not lost")
    assert ann.status is cs.PlanStatus.REFUSED and not ann.flown and ann.reason == "vehicle 3 is not lost"
    np.testing.assert_array_equal(ann.positions_m, cs.f32(x))
    np.testing.assert_array_equal(ann.targets_m, cs.f32(x))
    assert np.all(ann.deltas_m == 0.0) and ann.digest == cs.announcement_digest(ann)
    res, st, note = cs.verify(initial_state(SIX.initial_slots_m), SIX.guidance_config(), ann, SIX.ids)
    assert res is cs.AckResult.ACCEPTED and st is None and note == "plan refused: vehicle 3 is not lost"
    with pytest.raises(ParameterError, match="reason"):
        cs.refused(4, 1, 10.0, 11.0, SIX.ids, x, "")
