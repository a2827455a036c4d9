import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fcfca_uav.core import FormationParams, forecast, forecast_reference, theorem1_paper
from fcfca_uav.core.geometry import formed_point, segment_min_distance

from model9 import iterate_pair

coord = st.floats(-2000, 2000, allow_nan=False)
vec = st.tuples(coord, coord).map(np.array)


def two(sigma=5.0, d_s=26.0, mu=60.0, k_qp=0.4):
    return FormationParams(sigma_m=(sigma, sigma), k_c=1.0, d_s_m=d_s, mu_m=mu, t_c_s=0.02, k_qp=k_qp)


@settings(max_examples=150, deadline=None)
@given(q=vec, c=vec)
def test_closed_form_minimum_matches_brute_force_iteration_of_model_9(q, c):
    r = 7.0
    pts = iterate_pair(q, c, r, t_c=0.02, k_qp=5.7)
    brute = float(np.linalg.norm(pts, axis=1).min())
    before_formed = float(np.linalg.norm(pts[:-1], axis=1).min()) if len(pts) > 1 else brute
    closed = float(segment_min_distance(q, formed_point(q, c, r)))
    step = 0.02 * 5.7 * float(np.linalg.norm(c - q))
    # Every iterate lies on the segment [q, c]; those before "formed" lie on [q, formed
    # point] (never below the closed form); the visited minimum is within one step of it.
    assert brute >= float(segment_min_distance(q, c)) - 1e-6
    assert before_formed >= closed - 1e-6
    assert brute <= closed + step + 1e-6


@settings(max_examples=150, deadline=None)
@given(q=vec, c=vec)
def test_safe_forecast_never_misses_a_collision_brute_force_finds(q, c):
    p = two(sigma=100.0, d_s=400.0, mu=1000.0, k_qp=5.7)
    if np.linalg.norm(c) - p.formed_radius_m[0, 1] <= p.d_s_ij_m[0, 1]:
        return  # such targets are refused by the design condition (check_targets)
    pts = iterate_pair(q, c, p.formed_radius_m[0, 1], t_c=0.02, k_qp=5.7)
    # a collision (Definition 3): inside d_s while not yet formed
    brute_hit = bool(np.any(np.linalg.norm(pts[:-1], axis=1) <= p.d_s_ij_m[0, 1])) if len(pts) > 1 else False
    fc = forecast(np.array([[0, 0], q]), np.array([[0, 0], c]), p, "safe")
    if brute_hit:
        assert fc.collisions == ((0, 1),)


@settings(max_examples=100, deadline=None)
@given(q=vec, c=vec)
def test_forecast_is_symmetric_in_the_pair(q, c):
    assert theorem1_paper(q, c, 7.0, 26.0) == theorem1_paper(-q, -c, 7.0, 26.0)
    assert segment_min_distance(q, c) == pytest.approx(segment_min_distance(-q, -c))


def test_head_on_swap_is_forecast_in_both_modes():
    p = two()
    pos = np.array([[0.0, 0.0], [-60.0, 0.0]])
    tgt = np.array([[0.0, 0.0], [100.0, 0.0]])
    for mode in ("safe", "paper"):
        assert forecast(pos, tgt, p, mode).collisions == ((0, 1),)
    assert forecast(pos, tgt, p).min_distance_m[0, 1] == pytest.approx(0.0)


def test_condition_I_is_missed_by_the_paper_theorem_and_caught_by_safe_mode():
    # Approach along y = 500 toward c = (0, 500): the closest point of the line is c
    # itself, beyond the formed point (250 m before it): Condition (I). This happens
    # with transition targets, which need not satisfy the design condition.
    q, c = np.array([-3000.0, 500.0]), np.array([0.0, 500.0])
    assert not theorem1_paper(q, c, 250.0, 650.0)
    formed = formed_point(q, c, 250.0)
    assert float(segment_min_distance(q, formed)) == pytest.approx(np.hypot(250.0, 500.0))
    assert float(segment_min_distance(q, formed)) < 650.0


def test_condition_II_inside_ds_is_missed_by_paper_and_caught_by_safe_mode():
    p = two()
    pos = np.array([[0.0, 0.0], [0.0, 20.0]])       # 20 m apart, d_s = 26 m
    tgt = np.array([[0.0, 0.0], [0.0, 80.0]])       # opening straight away
    assert forecast(pos, tgt, p, "paper").collisions == ()
    assert forecast(pos, tgt, p, "safe").collisions == ((0, 1),)


def test_vectorised_forecast_equals_per_pair_loop_on_random_formations():
    rng = np.random.default_rng(7)
    for n in (2, 6, 40):
        p = FormationParams(sigma_m=tuple(rng.uniform(5, 50, n)), k_c=1.0, d_s_m=150.0, mu_m=400.0,
                            t_c_s=0.02, k_qp=5.7)
        for _ in range(5):
            pos = rng.uniform(-3000, 3000, (n, 2))
            tgt = pos[rng.permutation(n)]
            for mode in ("safe", "paper"):
                assert forecast(pos, tgt, p, mode).collisions == forecast_reference(pos, tgt, p, mode)


def test_exact_forecast_distance_equals_hand_computation():
    # q = (−1000, 0), c = (1000, −1710.67): perpendicular distance of the line is 650 m
    q, c = np.array([-1000.0, 0.0]), np.array([1000.0, -1710.6744])
    assert float(segment_min_distance(q, c)) == pytest.approx(650.0, abs=1e-3)
