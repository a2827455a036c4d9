import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fcfca_uav.core import FormationParams, constraints_26_literal, evaluate, pair_cost

from cases import outfield, six_missile
from model9 import fly_plan


def test_group_cost_of_a_single_mover_is_transition_plus_norm_of_delta():
    p, pos, tgt = outfield()
    d = np.array([[0.0, 0.0], [0.0, 80.0]])
    q01, c01 = pos[1] - pos[0], tgt[1] - tgt[0]
    cp01 = c01 + d[1]
    assert float(pair_cost(q01, c01, cp01)) == pytest.approx(np.hypot(160.0, 80.0) + 80.0)


def test_literal_constraints_26_reject_the_papers_own_published_plans():
    # (26)(b) as printed needs c_ij·(c_ij − c_i'j) > k_cσ, which is 0 for any lateral Δc.
    p, pos, tgt = outfield()
    q, c = pos[1] - pos[0], tgt[1] - tgt[0]
    assert not constraints_26_literal(q, c, c + np.array([0.0, 50.0]), 7.07, 26.0)
    assert not constraints_26_literal(q, c, c + np.array([0.0, 500.0]), 7.07, 26.0)
    p6, pos6, tgt6 = six_missile()
    q, c = pos6[4] - pos6[1], tgt6[4] - tgt6[1]
    assert not constraints_26_literal(q, c, c - np.array([0.0, 1719.1]), 250.0, 650.0)


def test_papers_outfield_vector_is_not_enough_under_model_9():
    # Δc_1 = (0, 50): the straight relative path passes 17.9 m from UAV0 (< 26 m).
    p, pos, tgt = outfield()
    ev = evaluate(pos, tgt, np.array([[0.0, 0.0], [0.0, 50.0]]), p)
    assert not ev.ok[0, 1]
    assert ev.transition_clearance_m[0, 1] == pytest.approx(60 * 50 / np.hypot(160, 50), rel=1e-3)


def test_papers_six_missile_vectors_pass_the_exact_check():
    p, pos, tgt = six_missile()
    d = np.zeros((6, 2))
    d[[1, 2, 5]] = [0.0, 1719.1]
    ev = evaluate(pos, tgt, d, p)
    assert bool(ev.all_ok)
    assert ev.clearance_m[1, 4] > 650.0


def test_a_plan_paper_mode_accepts_breaches_d_s_when_flown_and_safe_mode_refuses_it():
    # Restoration really starts from the point reached (k_cσ short of c'_ij), not from
    # c'_ij as (26)(b) assumes; here that difference takes the pair inside d_s.
    p = FormationParams(sigma_m=(5, 5), k_c=1, d_s_m=26, mu_m=60, t_c_s=0.02, k_qp=0.4, lateral_only=False)
    pos = np.array([[0.0, 0.0], [-44.7, 12.0]])
    tgt = np.array([[0.0, 0.0], [91.8, -12.6]])
    d = np.array([[0.0, 0.0], [-112.4, -18.3]])
    assert evaluate(pos, tgt, d, p, "paper").ok[0, 1]
    safe = evaluate(pos, tgt, d, p, "safe")
    assert not safe.ok[0, 1]
    flown = fly_plan(pos, tgt, d, p.formed_radius_m, 0.02, 0.4)[0, 1]
    assert flown < 26.0
    assert flown == pytest.approx(float(safe.clearance_m[0, 1]), abs=0.1)


coord = st.floats(-300, 300, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(qx=coord, qy=coord, cx=coord, cy=coord, dx=coord, dy=coord)
def test_exact_check_clearance_equals_flying_model_9(qx, qy, cx, cy, dx, dy):
    p = FormationParams(sigma_m=(5, 5), k_c=1, d_s_m=26, mu_m=60, t_c_s=0.02, k_qp=0.4)
    pos = np.array([[0.0, 0.0], [qx, qy]])
    tgt = np.array([[0.0, 0.0], [cx, cy]])
    if np.hypot(cx, cy) < 40:
        return
    d = np.array([[0.0, 0.0], [dx, dy]])
    ev = evaluate(pos, tgt, d, p)
    flown = fly_plan(pos, tgt, d, p.formed_radius_m, 0.02, 0.4)[0, 1]
    step = 0.008 * (np.hypot(cx + dx - qx, cy + dy - qy) + np.hypot(dx, dy))
    # The discrete flight switches to restoration up to one step past the exact
    # restoration point, so it agrees with the closed form to within one step.
    assert flown == pytest.approx(float(ev.clearance_m[0, 1]), abs=step + 1e-6)


def test_batch_evaluation_equals_one_by_one():
    p, pos, tgt = six_missile()
    rng = np.random.default_rng(1)
    batch = rng.uniform(-2000, 2000, (20, 6, 2))
    ev = evaluate(pos, tgt, batch, p)
    for b in range(20):
        one = evaluate(pos, tgt, batch[b], p)
        assert np.array_equal(one.ok, ev.ok[b])
        assert np.allclose(one.clearance_m, ev.clearance_m[b])


def _brute_restoration_clear(pos, tgt, d, p, lam, samples=4001):
    """Independent check of the restoration legs from R(λ): sample each segment densely."""
    s = np.linspace(0.0, 1.0, samples)[:, None]
    n = len(tgt)
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            q, c = pos[j] - pos[i], tgt[j] - tgt[i]
            cp = (tgt[j] + d[j]) - (tgt[i] + d[i])
            r = cp - lam * (cp - q)
            dist = np.linalg.norm(r + s * (c - r), axis=1)
            if dist.min() <= p.clearance_required_m[i, j] and dist[1] < dist[0]:
                return False
    return True


@pytest.mark.parametrize("case", ["six", "outfield"])
def test_early_restoration_point_is_the_last_clear_one_of_the_checked_leg(case):
    from fcfca_uav.core.coordination import pair_restoration_fraction, restoration_ratio
    from fcfca_uav.core.forecast import pairwise
    from fcfca_uav.core.solver import plan

    p, pos, tgt = six_missile() if case == "six" else outfield()
    pl = plan(pos, tgt, p)
    d = pl.transition_m
    rho = restoration_ratio(pos, tgt, d, p)
    lam_r = float(pair_restoration_fraction(pairwise(pos), pairwise(tgt), pairwise(tgt + d),
                                            p.formed_radius_m).min())
    lam_e = rho * lam_r
    # far earlier than the transition target: most of the leg is saved
    assert rho > 3.0 and lam_e > 0.2
    for lam in np.linspace(lam_r, lam_e, 9):
        assert _brute_restoration_clear(pos, tgt, d, p, lam)
    # a little earlier than λ_e (2 % of the leg) the restoration is no longer clear
    assert not _brute_restoration_clear(pos, tgt, d, p, min(1.0, lam_e + 0.02))


def test_early_restoration_is_safe_mode_only_and_one_without_a_transition():
    from fcfca_uav.core.coordination import restoration_ratio

    p, pos, tgt = outfield()
    d = np.array([[0.0, 0.0], [0.0, 80.0]])
    assert restoration_ratio(pos, tgt, d, p, mode="paper") == 1.0
    assert restoration_ratio(pos, tgt, np.zeros((2, 2)), p) == 1.0
