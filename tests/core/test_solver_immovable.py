"""The planner told which vehicles may not move (``plan(..., immovable=...)``): a lost
or uncontrolled vehicle is an obstacle where it is, never a mover, never another slot,
never another stage target; the others detour around it and the exact check passes."""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.core import FormationParams, PlanStatus, evaluate, plan
from fcfca_uav.core.coordination import evaluate_stages
from fcfca_uav.core.errors import ParameterError
from fcfca_uav.core.guidance import GuidanceConfig, initial_state, new_configuration
from fcfca_uav.core.solver import Strategy

from cases import six_missile

# the analytic optimum of the six-missile swap (tests/core/test_solver.py)
Y_SIX = 650.0 * 2000.0 / np.sqrt(1000.0 ** 2 - 650.0 ** 2)


def test_the_papers_cascade_moves_v3_and_with_v3_immovable_the_mirror_plan_leaves_it_exactly_in_place():
    p, pos, tgt = six_missile()
    free = plan(pos, tgt, p)
    assert [c.mover for c in free.coordinated] == [1, 5, 2]          # the paper: v2, v6, v3 east
    pl = plan(pos, tgt, p, immovable=(2,))
    assert pl.status is PlanStatus.OK and pl.strategy is Strategy.CASCADE
    assert [c.mover for c in pl.coordinated] == [1, 3, 0]            # v2, v4, v1 west instead
    assert np.all(pl.transition_m[2] == 0.0)                          # exactly zero, not small
    for i in (0, 1, 3):
        assert pl.transition_m[i] == pytest.approx([0.0, -Y_SIX], abs=0.01)
    for i in (2, 4, 5):
        assert np.all(pl.transition_m[i] == 0.0)
    assert pl.group_cost_m == pytest.approx(free.group_cost_m, abs=0.01)   # the mirror costs the same
    assert bool(evaluate(pos, tgt, pl.transition_m, p).all_ok)
    assert pl.evaluation.clearance_m[1, 4] == pytest.approx(650.0, abs=0.01)
    assert len(pl.stages_m) == 1 and np.all(pl.stages_m[0][2] == tgt[2])


@pytest.mark.parametrize("k", [0, 2, 3, 5])
def test_every_vehicle_that_keeps_its_slot_may_be_the_immovable_one(k):
    p, pos, tgt = six_missile()
    pl = plan(pos, tgt, p, immovable=(k,))
    assert pl.ok and np.all(pl.transition_m[k] == 0.0) and pl.needs_transition
    assert pl.slots == tuple(range(6))
    assert all(c.mover != k for c in pl.coordinated)
    assert bool(evaluate(pos, tgt, pl.transition_m, p).all_ok)
    for s in pl.stages_m:
        assert np.all(s[k] == tgt[k])


def test_two_immovable_vehicles_both_stay():
    p, pos, tgt = six_missile()
    pl = plan(pos, tgt, p, immovable=(2, 5))
    assert pl.ok and np.all(pl.transition_m[[2, 5]] == 0.0)
    assert bool(evaluate(pos, tgt, pl.transition_m, p).all_ok)


def test_the_default_is_the_planner_unchanged():
    p, pos, tgt = six_missile()
    a, b = plan(pos, tgt, p), plan(pos, tgt, p, immovable=())
    assert a.digest() == b.digest() and a.coordinated == b.coordinated


def _params(n: int, **kw) -> FormationParams:
    base = dict(sigma_m=(7.072,) * n, k_c=1.0, d_s_m=26.0, mu_m=40.0, t_c_s=0.02, k_qp=0.5, lateral_only=False)
    base.update(kw)
    return FormationParams(**base)


def test_a_failing_pair_of_two_immovable_vehicles_is_infeasible_and_the_reason_names_both():
    # vehicles 0 and 1 may not move; their targets sit 0.5 mm closer than they are, so
    # their relative path closes, 37 m apart where the check needs d_s + margin = 41 m
    p = _params(3, margin_m=15.0)
    pos = np.array([[0.0, 0.0], [0.0, 37.0], [-300.0, 0.0]])
    tgt = pos.copy()
    tgt[1, 1] -= 0.0005
    assert not bool(evaluate(pos, tgt, np.zeros((3, 2)), p).ok[0, 1])
    pl = plan(pos, tgt, p, immovable=(0, 1))
    assert pl.status is PlanStatus.INFEASIBLE and np.all(pl.transition_m == 0.0)
    assert pl.reason.startswith("targets of vehicles 0 and 1 are 37.0 m apart (vehicles 0 and 1 are immovable: "
                                "neither may move)"), pl.reason
    # the cascade says the same where it meets such a pair
    from fcfca_uav.core.coordination import CheckMode
    from fcfca_uav.core.solver import SolverKind, _plan_single
    single = _plan_single(pos, tgt, p, CheckMode.SAFE, SolverKind.DEFAULT, 0, None, frozenset({0, 1}))
    assert single.reason.startswith("pair (0, 1) is forecast to collide and neither may move: vehicles 0 and 1 "
                                    "are immovable"), single.reason
    # only one of them immovable: still no plan (the targets are too close), said plainly
    assert "immovable" not in plan(pos, tgt, p, immovable=(0,)).reason


def test_free_assignment_never_gives_an_immovable_vehicle_another_slot():
    p = _params(3, lateral_only=False)
    pos = np.array([[0.0, 0.0], [0.0, 100.0], [0.0, -100.0]])
    tgt = np.array([[0.0, 0.0], [0.0, 200.0], [0.0, 50.0]])
    # the least sum of squares moves vehicle 0 to slot 2 and vehicle 2 to slot 0
    assert plan(pos, tgt, p, assignment="free").slots == (2, 1, 0)
    pl = plan(pos, tgt, p, assignment="free", immovable=(0,))
    assert pl.slots == (0, 1, 2) and pl.ok
    assert np.all(pl.targets_m[0] == pos[0]) and np.all(pl.transition_m[0] == 0.0)
    assert bool(evaluate(pos, pl.targets_m, pl.transition_m, p).all_ok)


def test_a_plan_in_stages_keeps_an_immovable_vehicle_where_it_is_on_every_stage():
    from pathlib import Path
    from fcfca_lab.scenario.loader import load_scenario
    sc = load_scenario(Path(__file__).resolve().parents[2] / "scenarios/grid_rotation_180.toml")
    pos = np.array([v.slot_m for v in sc.vehicles])
    tgt = pos[[4, 5, 2, 6, 3, 8, 7, 0, 1]]          # vehicle 2 keeps its slot; the cascade gives up
    free = plan(pos, tgt, sc.params)
    assert free.strategy is Strategy.LANES and any(np.any(s[2] != tgt[2]) for s in free.stages_m)
    pl = plan(pos, tgt, sc.params, immovable=(2,))
    assert pl.ok and pl.multi_stage and pl.strategy is Strategy.LANES
    for s in pl.stages_m:
        assert np.all(s[2] == tgt[2]) and np.all(s[2] == pos[2])
    assert bool(evaluate_stages(pos, list(pl.stages_m), tgt, sc.params).all_ok)


def test_bad_immovable_input_is_refused_naming_the_vehicle():
    p, pos, tgt = six_missile()
    with pytest.raises(ParameterError, match="immovable.*vehicle 1 may not move.*1000.000 m from its position"):
        plan(pos, tgt, p, immovable=(1,))                  # v2 swaps: its target is not where it is
    with pytest.raises(ParameterError, match="immovable.*index 6 is not in a formation of 6"):
        plan(pos, tgt, p, immovable=(6,))
    with pytest.raises(ParameterError, match="immovable.*index True"):
        plan(pos, tgt, p, immovable=(True,))


def test_new_configuration_passes_the_immovable_vehicles_to_the_planner():
    p, pos, tgt = six_missile()
    cfg = GuidanceConfig(params=p, max_speed_mps=(400.0,) * 6, min_speed_mps=(0.0,) * 6,
                         max_accel_mps2=(50.0,) * 6)
    st0 = initial_state(pos)
    moved = new_configuration(st0, cfg, pos, 0.0, tgt).state
    assert np.any(moved.transition_m[2] != 0.0)
    st = new_configuration(st0, cfg, pos, 0.0, tgt, immovable=(2,)).state
    assert np.all(st.transition_m[2] == 0.0) and st.plan.ok
    assert st.transition_m[1] == pytest.approx([0.0, -Y_SIX], abs=0.01)
