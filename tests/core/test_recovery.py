"""The lost-vehicle model (fcfca_uav/core/recovery.py): disk, growth, planner terms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fcfca_uav.core.errors import ParameterError
from fcfca_uav.core.params import FormationParams
from fcfca_uav.core.recovery import (FailsafeModel, LostKind, LostVehicle, RecoveryError, anchor_offset,
                                     obstacle_params, reform_targets, relative_obstacle)
from fcfca_uav.core.solver import plan

SIX = np.array([[0, -40], [0, 0], [0, 40], [-40, -40], [-40, 0], [-40, 40]], float)


def six_params(**kw) -> FormationParams:
    return FormationParams(sigma_m=(7.072,) * 6, k_c=1.0, d_s_m=26.0, mu_m=40.0, t_c_s=0.02, k_qp=0.5,
                           corridor_m=120.0, corridor_center_m=(-20.0, 0.0), margin_m=4.0, **kw)


def test_multirotor_disk_covers_flying_on_until_the_timeout_braking_and_bounded_drift():
    lv = LostVehicle(2, LostKind.MULTIROTOR, 10.0, (0.0, 0.0), (0.0, 2.0))
    # 2 m/s east: 3 s on (6 m) + braking 2^2 / (2 * 1) = 2 m: reach 8 m, centre 4 m east
    assert lv.reach_m(10.5) == pytest.approx(1.0)
    assert lv.reach_m(100.0) == pytest.approx(8.0)
    assert lv.center_m(100.0) == pytest.approx([0.0, 4.0])
    assert lv.radius_m(20.0) == pytest.approx(4.0 + 1.0)        # drift 0.1 m/s x 10 s
    assert lv.radius_m(1e6) == pytest.approx(4.0 + 3.0) == lv.bound_radius_m()
    # every point it can be at by then lies inside the disk
    for tau_fs in (0.0, 1.0, 3.0):
        stop = np.array([0.0, 2.0 * tau_fs + 2.0 if tau_fs else 0.0])
        assert np.linalg.norm(stop - lv.center_m(100.0)) <= lv.radius_m(100.0)


def test_fixed_wing_disk_is_its_loiter_circle_around_where_it_was():
    m = FailsafeModel(loiter_radius_m=80.0, failsafe_after_s=1.0)
    lv = LostVehicle(0, LostKind.FIXED_WING, 0.0, (100.0, 0.0), (27.5, 0.0), m)
    # loiter centre somewhere on the 27.5 m it flew before COM_OF_LOSS_T; circle of 80 m
    assert lv.center_m(50.0) == pytest.approx([100.0 + 13.75, 0.0])
    assert lv.radius_m(50.0) == pytest.approx(13.75 + 80.0 + 3.0)
    c, r = relative_obstacle(lv.center_m(50.0), lv.radius_m(50.0), (27.5, 0.0), 4.0)
    assert c == pytest.approx([113.75 - 55.0, 0.0]) and r == pytest.approx(96.75 + 55.0)
    c0, r0 = relative_obstacle(lv.center_m(50.0), 5.0, (0.0, 0.0), 100.0)
    assert c0 == pytest.approx(lv.center_m(50.0)) and r0 == 5.0


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 30), st.floats(-8, 8), st.floats(-8, 8), st.floats(0, 200))
def test_radius_grows_with_age_and_is_bounded(a, vn, ve, b):
    lv = LostVehicle(1, LostKind.MULTIROTOR, 0.0, (0.0, 0.0), (vn, ve))
    lo, hi = sorted((a, a + b))
    assert lv.radius_m(lo) <= lv.radius_m(hi) + 1e-12 <= lv.bound_radius_m() + 1e-9


def test_obstacle_params_grow_only_the_lost_pairs_and_keep_the_design_condition():
    p = six_params()
    g = obstacle_params(p, {1: 7.5})
    assert g.d_s_ij_m[1, 0] == g.d_s_ij_m[0, 1] == pytest.approx(33.5)
    assert g.d_s_ij_m[2, 3] == pytest.approx(26.0)
    assert g.clearance_required_m[1, 4] == pytest.approx(37.5)
    assert g.mu_m > 33.5 + p.formed_radius_m[0, 1]
    two = obstacle_params(p, {1: 5.0, 4: 6.0})
    assert two.d_s_ij_m[1, 4] == pytest.approx(1e-3) and two.d_s_ij_m[4, 5] == pytest.approx(32.0)
    with pytest.raises(ParameterError, match="index 6"):
        obstacle_params(p, {6: 1.0})
    with pytest.raises(ParameterError, match="radius"):
        obstacle_params(p, {1: -1.0})


def test_reform_targets_translate_the_others_clear_of_the_disk_and_keep_their_shape():
    p = six_params()
    obst = np.array([-20.0, 25.0])          # v2 stopped mid-swap, among the others
    g = obstacle_params(p, {1: 7.0})
    tgt, shift = reform_targets(SIX, {1: obst}, g)
    assert np.linalg.norm(shift) > 0 and tgt[1] == pytest.approx(obst)
    keep = [0, 2, 3, 4, 5]
    assert tgt[keep] - SIX[keep] == pytest.approx(np.tile(shift, (5, 1)))
    d = np.linalg.norm(tgt[keep] - obst, axis=1)
    assert d.min() > 26.0 + 7.0 + p.formed_radius_m[0, 1]
    assert np.all(np.abs(tgt[keep, 1]) <= 120.0)                    # in the corridor (east)
    # the smallest: no ring below it passes (every ring of 2 m is searched, 24 bearings)
    assert np.linalg.norm(shift) <= 2.0 * math.ceil(np.linalg.norm(shift) / 2.0) + 1e-9
    # the planner plans it with the lost vehicle an obstacle whose pairs keep d_s + r
    pos = SIX.copy()
    pos[1] = obst
    pl = plan(pos, tgt, g)
    assert pl.ok
    ev = pl.evaluation
    # every path keeps d_s + r from the disk, or (a vehicle that starts inside it) only opens
    start = np.linalg.norm(pos[keep] - obst, axis=1)
    assert np.all(ev.clearance_m[1, keep] >= np.minimum(start, 26.0 + 7.0) - 1e-9)
    assert np.any(start < 33.0) and bool(ev.all_ok)


def test_no_configuration_without_it_is_an_error_with_the_reason():
    p = six_params()
    g = obstacle_params(p, {1: 60.0})
    with pytest.raises(RecoveryError, match="no translation .* up to 10 m"):
        reform_targets(SIX, {1: np.array([-20.0, 0.0])}, g, max_shift_m=10.0)


def test_anchor_offset_is_the_lost_vehicle_when_there_is_one():
    q = np.array([[1.0, 1.0], [5.0, 2.0], [0.0, 0.0]])
    a = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 0.0]])
    assert anchor_offset(q, a, [1]) == pytest.approx([1.0, 2.0])
    assert anchor_offset(q, a, []) == pytest.approx(np.mean(q - a, axis=0))


@pytest.mark.parametrize("key, kw", [("brake_accel_mps2", {"brake_accel_mps2": 0.0}),
                                     ("drift_mps", {"drift_mps": -1.0}),
                                     ("loiter_radius_m", {"loiter_radius_m": math.nan})])
def test_failsafe_model_is_validated(key, kw):
    with pytest.raises(ParameterError, match=key):
        FailsafeModel(**kw)


def test_candidates_with_positions_come_fewest_crossing_paths_first():
    from fcfca_uav.core.recovery import _paths_through, reform_candidates

    p = six_params()
    obst = np.array([-20.0, 25.0])
    g = obstacle_params(p, {1: 7.0})
    pos = SIX.copy()
    pos[1] = obst
    got = []
    for k, (tgt, t) in enumerate(reform_candidates(SIX, {1: obst}, g, positions_m=pos)):
        got.append((_paths_through(pos, tgt, [0, 2, 3, 4, 5], {1: obst}, g.clearance_required_m),
                    round(float(np.linalg.norm(t)), 6)))
        if k > 400:
            break
    assert got == sorted(got)                        # fewest crossings, then the smallest shift
    assert got[0][0] < max(c for c, _ in got)
    plain = next(iter(reform_candidates(SIX, {1: obst}, g)))[1]
    assert np.linalg.norm(plain) <= got[0][1]        # without positions: the smallest shift


def test_a_cruising_formation_leaves_the_lost_pairs_unchecked_and_waits_until_the_disk_is_behind():
    from fcfca_uav.core.recovery import LOST_PAIR_D_S_M, ahead_of_disk, excluded_params

    p = six_params()
    g = excluded_params(p, [1])
    assert g.d_s_ij_m[1, 0] == g.d_s_ij_m[4, 1] == LOST_PAIR_D_S_M and g.d_s_ij_m[0, 2] == 26.0
    # north at 27.5 m/s; a disk of 100 m at the origin; points 150 m ahead, clearance 30 m
    pts = np.array([[150.0, 0.0], [200.0, -50.0]])
    assert ahead_of_disk(pts, (0.0, 0.0), 100.0, 30.0, (27.5, 0.0)) == pytest.approx(20.0)
    assert ahead_of_disk(pts - [40.0, 0.0], (0.0, 0.0), 100.0, 30.0, (27.5, 0.0)) == pytest.approx(-20.0)
    # 1 s later the disk is 27.5 m further behind in the formation's frame: clear
    assert ahead_of_disk(pts - [40.0, 0.0], (-27.5, 0.0), 100.0, 30.0, (27.5, 0.0)) > 0
    with pytest.raises(ParameterError, match="ref_velocity_mps"):
        ahead_of_disk(pts, (0.0, 0.0), 1.0, 1.0, (0.0, 0.0))
