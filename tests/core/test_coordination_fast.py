"""The planner's fast paths give the same bits as the general ones.

Small formations are checked and forecast in plain floats, a pair checker's single
point in plain floats, several movers' searches as one batch, one point's corridor
check in plain floats away from the edge. Each must agree with the numpy path it
replaces exactly (``array_equal`` and ``==`` on floats, not approximately): the
planner's plans are pinned to the bit (test_solver_pinned.py), and these fast paths
are why it is fast. Inputs include the degenerate ones: coincident relative
targets, vehicles sharing a Δc, pairs already inside d_s, a zero formed radius,
per-pair d_s, a margin.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fcfca_uav.core import FormationParams, evaluate
from fcfca_uav.core.coordination import (SCALAR_MAX_N, CheckMode, CheckTables, PairChecker, PairCheckers,
                                         _point_ok, worst_failing_pair)
from fcfca_uav.core.forecast import ForecastMode, forecast
from fcfca_uav.core.solver import SolverOptions, _Problem


def _case(seed: int, n: int | None = None):
    """A random small problem with degenerate corners, from one seed."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, SCALAR_MAX_N + 1)) if n is None else n
    side = int(np.ceil(np.sqrt(n)))
    cells = rng.permutation(side * side)[:n]
    pos = np.stack([-(cells // side) * 100.0, (cells % side) * 100.0], axis=1)
    pos = pos + rng.normal(0, 30.0, pos.shape) * (rng.random(pos.shape) < 0.7)
    if rng.random() < 0.5:
        tgt = pos[rng.permutation(n)] + rng.normal(0, 3.0, pos.shape) * (rng.random(pos.shape) < 0.5)
    else:
        tgt = pos.copy()
        tgt[rng.permutation(n)[:2]] += rng.normal(0, 150.0, (2, 2))
    if rng.random() < 0.3:
        tgt = pos.copy()                                   # nothing to do
    k_c = float(rng.choice([0.0, 1.0, 2.0]))
    sig = tuple(float(x) for x in rng.uniform(0.0, 6.0, n))
    d_s = 20.0 if rng.random() < 0.7 else [[0.0 if i == j else 18.0 + (i + j) % 3 for j in range(n)]
                                           for i in range(n)]
    par = FormationParams(sigma_m=sig, k_c=k_c, d_s_m=d_s, mu_m=60.0, t_c_s=0.02, k_qp=0.5,
                          lateral_only=bool(rng.random() < 0.5), heading_rad=float(rng.uniform(-1, 1)),
                          margin_m=float(rng.choice([0.0, 5.0])),
                          corridor_m=float(rng.uniform(50, 400)) if rng.random() < 0.5 else None,
                          corridor_center_m=(float(rng.normal(0, 50)), float(rng.normal(0, 50))))
    deltas = np.zeros((n, 2))
    movers = rng.permutation(n)[:int(rng.integers(0, n + 1))]
    deltas[movers] = rng.normal(0.0, 120.0, (len(movers), 2))
    if len(movers) > 1 and rng.random() < 0.5:
        deltas[movers[1]] = deltas[movers[0]]              # two vehicles carry one Δc
    if rng.random() < 0.2:
        deltas = -0.0 * deltas                              # negative zeros
    return pos, tgt, par, deltas, rng


def _numpy_evaluation(tables: CheckTables, deltas, mode=CheckMode.SAFE):
    ev, lam = tables._evaluate_numpy(np.asarray(deltas, float)[None], mode)
    return ev, lam[0]


def _same_evaluation(a, b, index=None):
    i = (lambda x: x) if index is None else (lambda x: x[index])
    assert np.array_equal(a.ok, i(b.ok))
    assert np.array_equal(a.transition_clearance_m, i(b.transition_clearance_m))
    assert np.array_equal(a.restoration_clearance_m, i(b.restoration_clearance_m))
    assert float(a.restoration_fraction) == float(i(b.restoration_fraction))
    assert np.array_equal(a.reached_m, i(b.reached_m))


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_plain_float_check_of_one_plan_is_the_numpy_check_to_the_bit(seed):
    pos, tgt, par, deltas, _ = _case(seed)
    tables = CheckTables(pos, tgt, par)
    assert tables.scalar
    chk = tables.check(deltas)
    ev, lam = _numpy_evaluation(tables, deltas)
    _same_evaluation(chk.evaluation, ev, 0)
    assert chk.all_ok == bool(ev.all_ok[0])
    ev0 = chk.evaluation
    assert chk.worst == worst_failing_pair(ev0)
    for m in range(len(pos)):                      # the fixed fractions, from both kinds of fractions
        assert tables.fixed_fraction(chk.fractions, m) == tables.fixed_fraction(lam, m)
    # and the public evaluate() is that check
    _same_evaluation(evaluate(pos, tgt, deltas, par), ev, 0)


def test_the_worst_failing_pair_is_the_smallest_clearance_then_the_lowest_pair():
    pos, tgt, par, _, _ = _case(3, n=6)
    found = 0
    for seed in range(200):
        rng = np.random.default_rng(seed)
        d = rng.normal(0, 150.0, (6, 2))
        ev = evaluate(pos, tgt, d, par)
        pair = worst_failing_pair(ev)
        iu = np.triu_indices(6, 1)
        bad = [(float(ev.clearance_m[i, j]), i, j) for i, j in zip(*iu) if not ev.ok[i, j]]
        assert pair == (min(bad)[1:] if bad else None)
        found += bool(bad)
    assert found > 50


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_a_checkers_single_point_and_its_fixed_fraction_are_its_batch_to_the_bit(seed):
    pos, tgt, par, base, rng = _case(seed)
    n = len(pos)
    tables = CheckTables(pos, tgt, par)
    q = pos[None] - pos[:, None]
    c = tgt[None] - tgt[:, None]
    for mover in range(n):
        lam = tables.fixed_fraction(tables.check(base).fractions, mover)
        ref = PairChecker(pos, tgt, base, mover, par, CheckMode.SAFE)        # its own fraction, from scratch
        assert ref.lam_fixed == lam
        fast = PairChecker(pos, tgt, base, mover, par, CheckMode.SAFE, lam_fixed=lam, tables=tables)
        pts = np.concatenate([base[(mover + 1) % n][None] + 0.0,
                              rng.normal(0.0, 150.0, (40, 2)), base[rng.integers(0, n, 8)]])
        for other in range(n):
            if other == mover:
                continue
            pair = (min(mover, other), max(mover, other))
            a = ref(pts, pair)
            assert np.array_equal(a, fast(pts, pair))
            assert [_point_ok(tgt, base, q, c, par, mover, lam, p, pair) for p in pts] == a.tolist()
            # the checker is evaluate()'s verdict of the pair where the mover is the pair's first
            if pair[0] == mover:
                plans = np.repeat(base[None], len(pts), axis=0)
                plans[:, mover] = pts
                assert np.array_equal(a, evaluate(pos, tgt, plans, par).ok[:, pair[0], pair[1]])


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_several_movers_checked_as_one_batch_are_each_checked_alone(seed):
    pos, tgt, par, base, rng = _case(seed)
    n = len(pos)
    if n < 3:
        return
    prob = _Problem(pos, tgt, par, CheckMode.SAFE, SolverOptions())
    k, l = sorted(rng.choice(n, 2, replace=False).tolist())
    movers = (k, l) if rng.random() < 0.5 else (l, k)
    joint = prob.joint_checker(base, movers)
    assert isinstance(joint, PairCheckers)
    sizes = tuple(int(x) for x in rng.integers(2, 40, len(movers)))
    news = [rng.normal(0.0, 150.0, (b, 2)) for b in sizes]
    got = joint(np.concatenate(news), sizes, (k, l))
    want = np.concatenate([prob.checker(base, m)(x, (k, l)) for m, x in zip(movers, news)])
    assert np.array_equal(got, want)
    if par.corridor_m is not None:
        rows = prob.in_corridor_rows(joint.targets_rows(sizes), np.concatenate(news))
        assert np.array_equal(rows, np.concatenate([prob.in_corridor_of(m, x) for m, x in zip(movers, news)]))


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_one_points_corridor_check_is_a_batchs_including_at_the_edge(seed):
    pos, tgt, par, _, rng = _case(seed)
    if par.corridor_m is None:
        return
    prob = _Problem(pos, tgt, par, CheckMode.SAFE, SolverOptions())
    v = int(rng.integers(0, len(pos)))
    u = par.lateral_unit
    centre = np.asarray(par.corridor_center_m)
    # points on the edge itself (to a few ulp, both sides of it) and anywhere
    base_lat = float((tgt[v] - centre) @ u)
    edge = [(side * (par.corridor_m + 1e-9) - base_lat) * u * scale
            for side in (1.0, -1.0) for scale in np.linspace(1.0 - 4e-15, 1.0 + 4e-15, 17)]
    pts = np.concatenate([np.array(edge), rng.normal(0.0, par.corridor_m, (30, 2))])
    batch = prob.in_corridor_of(v, pts)
    assert [prob.point_in_corridor(v, p) for p in pts] == batch.tolist()


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_plain_float_forecast_is_the_numpy_forecast_to_the_bit(seed):
    pos, tgt, par, _, _ = _case(seed)
    fmod = sys.modules["fcfca_uav.core.forecast"]
    a = forecast(pos, tgt, par)
    old = fmod.SCALAR_MAX_N
    try:
        fmod.SCALAR_MAX_N = 0                    # the numpy path
        b = forecast(pos, tgt, par)
    finally:
        fmod.SCALAR_MAX_N = old
    assert a.collisions == b.collisions and a.mode is b.mode is ForecastMode.SAFE
    assert np.array_equal(a.min_distance_m, b.min_distance_m)
    assert not a.min_distance_m.flags.writeable


@pytest.mark.parametrize("n", [SCALAR_MAX_N + 1, 40])
def test_larger_formations_take_the_numpy_path(n):
    pos, tgt, par, deltas, _ = _case(11, n=n)
    tables = CheckTables(pos, tgt, par)
    assert not tables.scalar
    _same_evaluation(tables.check(deltas).evaluation, _numpy_evaluation(tables, deltas)[0], 0)
