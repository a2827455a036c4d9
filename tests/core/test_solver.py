import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fcfca_uav.core import FormationParams, PlanStatus, evaluate, plan
from fcfca_uav.core.coordination import evaluate_stages

from cases import outfield, six_missile

# analytic optimum of the six-missile swap: 1000·y/√(2000² + y²) = 650
Y_SIX = 650.0 * 2000.0 / np.sqrt(1000.0 ** 2 - 650.0 ** 2)
# and of the outfield swap: 60·y/√(160² + y²) = 26
Y_OUT = 26.0 * 160.0 / np.sqrt(60.0 ** 2 - 26.0 ** 2)


def test_six_missile_swap_reproduces_the_papers_cascade():
    p, pos, tgt = six_missile()
    pl = plan(pos, tgt, p)
    assert pl.status is PlanStatus.OK
    assert pl.forecast.collisions == ((1, 4),)                    # FC25
    assert [c.mover for c in pl.coordinated] == [1, 5, 2]         # v2, then v6, v3
    assert {c.pair for c in pl.coordinated} == {(1, 4), (1, 5), (1, 2)}   # FC25, FC62', FC32'
    for i in (1, 2, 5):
        assert pl.transition_m[i] == pytest.approx([0.0, Y_SIX], abs=0.01)
    for i in (0, 3, 4):
        assert np.all(pl.transition_m[i] == 0.0)
    assert Y_SIX == pytest.approx(1710.67, abs=0.01)                # the paper's GA: 1719.1
    assert pl.evaluation.clearance_m[1, 4] == pytest.approx(650.0, abs=0.01)
    assert bool(evaluate(pos, tgt, pl.transition_m, p).all_ok)


def test_outfield_swap_moves_uav1_sideways_by_the_analytic_minimum():
    p, pos, tgt = outfield()
    pl = plan(pos, tgt, p)
    assert pl.ok
    assert pl.coordinated[0].mover == 1
    assert pl.transition_m[1] == pytest.approx([0.0, Y_OUT], abs=0.01)
    assert np.all(pl.transition_m[0] == 0)
    assert pl.group_cost_m == pytest.approx(np.hypot(160, Y_OUT) + Y_OUT, abs=0.05)


def test_plans_are_deterministic():
    p, pos, tgt = six_missile()
    a, b = plan(pos, tgt, p), plan(pos, tgt, p)
    assert a.transition_m.tobytes() == b.transition_m.tobytes()
    g1, g2 = plan(pos, tgt, p, solver="ga", seed=3), plan(pos, tgt, p, solver="ga", seed=3)
    assert g1.transition_m.tobytes() == g2.transition_m.tobytes()


def test_default_solver_is_never_worse_than_ga_and_within_0p1_percent_of_grid():
    for case in (six_missile, outfield):
        p, pos, tgt = case()
        d = plan(pos, tgt, p)
        g = plan(pos, tgt, p, solver="grid")
        for seed in range(3):
            ga = plan(pos, tgt, p, solver="ga", seed=seed)
            if ga.ok:
                assert d.group_cost_m <= ga.group_cost_m + 1e-6
        assert d.group_cost_m <= g.group_cost_m * 1.001


def test_free_2d_solver_is_at_most_as_costly_as_lateral():
    for case in (six_missile, outfield):
        p, pos, tgt = case(lateral_only=True)
        pf, _, _ = case(lateral_only=False)
        lat, free = plan(pos, tgt, p), plan(pos, tgt, pf)
        assert free.ok and lat.ok
        assert free.group_cost_m <= lat.group_cost_m + 1e-6
        assert bool(evaluate(pos, tgt, free.transition_m, pf).all_ok)


def test_a_corridor_too_narrow_gives_a_typed_infeasible_result_not_an_unsafe_plan():
    p = FormationParams(sigma_m=(176.8,) * 6, k_c=1.0, d_s_m=650.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7,
                        corridor_m=1500.0, corridor_center_m=(-500.0, 0.0))
    _, pos, tgt = six_missile()
    pl = plan(pos, tgt, p)
    assert pl.status is PlanStatus.INFEASIBLE
    assert "pair" in pl.reason
    assert np.all(pl.transition_m == 0)


def test_no_collision_needs_no_transition():
    p, pos, _ = six_missile()
    pl = plan(pos, pos, p)
    assert pl.ok and not pl.needs_transition and pl.group_cost_m == 0.0


xy = st.floats(-4000, 4000, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(xy, xy), min_size=3, max_size=5, unique=True), st.randoms(use_true_random=False),
       st.booleans())
def test_every_plan_passes_the_exact_check_or_is_infeasible(points, rnd, lateral):
    pts = np.array(points)
    n = len(pts)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(n) * 1e9
    if d.min() < 800:      # targets must satisfy the design condition (750 m for these params)
        return
    perm = list(range(n))
    rnd.shuffle(perm)
    tgt = pts[perm]
    p = FormationParams(sigma_m=(176.8,) * n, k_c=1.0, d_s_m=500.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7,
                        lateral_only=lateral)
    pl = plan(pts, tgt, p)
    if pl.ok and not pl.multi_stage and pl.strategy.value in ("direct", "cascade", "backtracking"):
        assert bool(evaluate(pts, tgt, pl.transition_m, p).all_ok)
    if pl.ok:   # every plan, one transition or several stages, passes the exact check of what is flown
        assert evaluate_stages(pts, pl.stages_m, pl.targets_m, p).all_ok
    else:
        assert pl.reason


def test_margin_widens_the_detour_by_exactly_the_analytic_amount():
    p0, pos, tgt = outfield()
    p = FormationParams(sigma_m=(5.0, 5.0), k_c=1.0, d_s_m=26.0, mu_m=60.0, t_c_s=0.02, k_qp=0.4, margin_m=4.0)
    pl = plan(pos, tgt, p)
    y = 30.0 * 160.0 / np.sqrt(60.0 ** 2 - 30.0 ** 2)       # 60·y/√(160² + y²) = 30
    assert pl.transition_m[1] == pytest.approx([0.0, y], abs=0.01)
    assert pl.evaluation.clearance_m[0, 1] == pytest.approx(30.0, abs=0.01)
    # the forecast keeps Definition 3 (d <= d_s), the plan keeps d_s + margin
    assert plan(pos, tgt, p0).forecast.collisions == pl.forecast.collisions
