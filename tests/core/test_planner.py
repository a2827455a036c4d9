"""The planner beyond one transition: backtracking, plans in stages, free assignment.

Every plan is judged by what is flown: an independent brute-force iteration of
model (9) through its stages (tests/core/model9.py), and the guidance step flown on
point masses (tests/core/pointmass.py) or the in-process runner.
"""

import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fcfca_uav.core import FormationParams, ParameterError, PlanStatus, Strategy, plan
from fcfca_uav.core import guidance as g
from fcfca_uav.core.coordination import evaluate, evaluate_stages
from fcfca_uav.core.formation_file import parse_formation

from cases import outfield, six_missile
from dense import column_reversed, grid_params, grid_rotated_180, quad_params, random_permutation, square
from model9 import fly_stages
from pointmass import fly

ROOT = Path(__file__).resolve().parents[2]


def quad_config(p, n):
    return g.GuidanceConfig(p, max_speed_mps=(10.0,) * n, min_speed_mps=(0.0,) * n,
                            max_accel_mps2=(3.0,) * n, ref_velocity_mps=(5.0, 0.0))


def missile_config(p, n):
    return g.GuidanceConfig(p, max_speed_mps=(300.0,) * n, min_speed_mps=(100.0,) * n,
                            max_accel_mps2=(20.0,) * n, ref_velocity_mps=(200.0, 0.0))


def brute_force_min(pos, pl, p):
    return fly_stages(pos, pl.stages_m, pl.targets_m, p.formed_radius_m, p.t_c_s, p.k_qp)


# ---------------------------------------------------------------- the paper's cases


def test_paper_cases_keep_the_cascade_and_their_numbers():
    p, pos, tgt = six_missile()
    pl = plan(pos, tgt, p)
    assert pl.strategy is Strategy.CASCADE and not pl.multi_stage
    np.testing.assert_allclose(pl.transition_m[[1, 2, 5], 1], 1710.67, atol=0.05)
    assert np.all(pl.transition_m[[0, 3, 4]] == 0.0)
    assert len(pl.stages_m) == 1
    np.testing.assert_array_equal(pl.stages_m[0], tgt + pl.transition_m)
    p, pos, tgt = outfield()
    pl = plan(pos, tgt, p)
    assert pl.strategy is Strategy.CASCADE
    assert pl.transition_m[1, 1] == pytest.approx(76.9, abs=0.05)


def test_one_stage_check_is_the_transition_check():
    p, pos, tgt = six_missile()
    pl = plan(pos, tgt, p)
    ev = evaluate(pos, tgt, pl.transition_m, p)
    sev = evaluate_stages(pos, pl.stages_m, tgt, p)
    np.testing.assert_array_equal(sev.ok, ev.ok)
    np.testing.assert_allclose(sev.leg_clearance_m[0], ev.transition_clearance_m)
    np.testing.assert_allclose(sev.leg_clearance_m[1], ev.restoration_clearance_m)
    assert sev.fractions[0] == pytest.approx(float(ev.restoration_fraction))
    # no stages: the direct approach
    sev0 = evaluate_stages(pos, [], tgt, p)
    np.testing.assert_array_equal(sev0.ok, evaluate(pos, tgt, np.zeros_like(pos), p).ok)


def test_plan_digest_is_stable_and_names_the_stages():
    pos, tgt = square()
    p = quad_params(4)
    a, b = plan(pos, tgt, p), plan(pos, tgt, p)
    assert a.digest() == b.digest() and len(a.digest()) == 64
    c = plan(pos, tgt[[1, 2, 3, 0]], p)
    assert c.digest() != a.digest()
    assert a.canonical()["stages_m"] == [[[round(float(v), 3) for v in row] for row in s] for s in a.stages_m]


# ---------------------------------------------------------------- dense cases

DENSE = {"square": (square, 4), "grid180": (grid_rotated_180, 9), "column": (column_reversed, 8)}


@pytest.mark.parametrize("name", sorted(DENSE))
def test_dense_case_the_cascade_refused_gets_a_plan_that_flies_clear(name):
    make, n = DENSE[name]
    pos, tgt = make()
    p = quad_params(n)
    pl = plan(pos, tgt, p)
    assert pl.ok, pl.reason
    assert pl.strategy not in (Strategy.CASCADE, Strategy.DIRECT)
    clear = float(p.clearance_required_m.max())
    assert evaluate_stages(pos, pl.stages_m, tgt, p).all_ok
    dm = brute_force_min(pos, pl, p)
    assert dm.min() > clear - 1e-6                     # model (9), iterated: the margin holds
    st, dmin, t_formed, events = fly(quad_config(p, n), pos, pos, tgt)
    assert t_formed is not None
    assert dmin.min() > p.d_s_ij_m.max()               # flown by the guidance step: no breach
    assert not [e for e in events if e[0] == "infeasible"]


@pytest.mark.parametrize("n", [20, 50, pytest.param(100, marks=pytest.mark.e2e)])
def test_random_grid_permutations_are_planned_and_flown_clear(n):
    p = grid_params(n)
    for seed in range(2 if n < 100 else 1):
        pos, tgt = random_permutation(n, seed)
        pl = plan(pos, tgt, p)
        assert pl.ok, pl.reason
        assert evaluate_stages(pos, pl.stages_m, tgt, p).all_ok
        st, dmin, t_formed, events = fly(missile_config(p, n), pos, pos, tgt, dt_s=1.0, max_t_s=6000)
        assert t_formed is not None
        assert dmin.min() > p.d_s_ij_m.max()
        stages = [e for e in events if e[0] == "stage"]
        assert len(stages) == len(pl.stages_m) - 1        # every switch made, formation-wide


def test_random_permutation_of_100_in_free_2d_is_planned():
    p = grid_params(100, lateral_only=False)
    pos, tgt = random_permutation(100, 3)
    pl = plan(pos, tgt, p)
    assert pl.ok and evaluate_stages(pos, pl.stages_m, tgt, p).all_ok


def test_every_six_missile_swap_gets_a_plan_inside_the_corridor():
    p, pos, _ = six_missile()
    for a, b in itertools.combinations(range(6), 2):
        tgt = pos.copy()
        tgt[[a, b]] = tgt[[b, a]]
        pl = plan(pos, tgt, p)
        assert pl.ok, (a, b, pl.reason)
        assert evaluate_stages(pos, pl.stages_m, tgt, p).all_ok
        lat = (np.concatenate(pl.stages_m) - np.asarray(p.corridor_center_m)) @ p.lateral_unit
        assert np.all(np.abs(lat) <= p.corridor_m + 1e-6)
        assert brute_force_min(pos, pl, p).min() > p.d_s_ij_m.max()


# ---------------------------------------------------------------- properties

xy = st.floats(-3000, 3000, allow_nan=False)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(xy, xy), min_size=3, max_size=5, unique=True), st.randoms(use_true_random=False),
       st.booleans(), st.sampled_from([0.0, 100.0, 400.0]))
def test_random_reconfiguration_is_flown_clear_or_infeasible_for_a_reason_that_holds(points, rnd, lateral, margin):
    pts = np.array(points)
    n = len(pts)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(n) * 1e9
    if d.min() < 800:
        return
    perm = list(range(n))
    rnd.shuffle(perm)
    tgt = pts[perm]
    start = pts + np.array([rnd.uniform(-300, 300) for _ in range(2 * n)]).reshape(n, 2)
    if (np.linalg.norm(start[:, None] - start[None], axis=-1) + np.eye(n) * 1e9).min() < 760:
        return
    p = FormationParams(sigma_m=(176.8,) * n, k_c=1.0, d_s_m=500.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7,
                        lateral_only=lateral, margin_m=margin)
    pl = plan(start, tgt, p)
    clear = p.clearance_required_m
    dist = np.linalg.norm(tgt[:, None] - tgt[None], axis=-1)
    if pl.ok:
        dm = brute_force_min(start, pl, p)
        off = ~np.eye(n, dtype=bool)
        # the exact check's rule (coordination.evaluate_stages): every pair stays more
        # than d_s + margin apart, or, where it starts inside that, only opens; a pair
        # whose slots are commanded inside it (but beyond d_s) ends there (hypothesis:
        # three slots 800.1 m apart, d_s 500 m, margin 400 m)
        d0 = np.linalg.norm(start[:, None] - start[None], axis=-1)
        floor = np.minimum(clear, np.minimum(dist, d0))
        assert np.all(dm[off] > floor[off] - 1e-6)
        assert np.all(dm[off] > p.d_s_ij_m[off])
    else:
        # the reason holds: two targets no plan can reach apart (every plan ends at c_ij)
        assert "apart" in pl.reason
        off = ~np.eye(n, dtype=bool)
        assert np.any((dist <= clear) & off)
    # and the converse: when the targets are apart, a plan always exists (the fallback)
    if np.all((dist > clear) | np.eye(n, dtype=bool)):
        assert pl.ok


def test_infeasible_only_when_targets_sit_inside_the_margin():
    pos = np.array([[0.0, 0.0], [0.0, 1000.0], [-1000.0, 0.0]])
    tgt = pos[[1, 0, 2]]
    p = FormationParams(sigma_m=(50.0,) * 3, k_c=1.0, d_s_m=300.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7,
                        margin_m=750.0)
    pl = plan(pos, tgt, p)
    assert pl.status is PlanStatus.INFEASIBLE
    assert "1000.0 m apart" in pl.reason and "1050.0" in pl.reason


# ---------------------------------------------------------------- stage switches in the guidance


def test_stage_switch_waits_for_the_exact_check():
    pos, tgt = random_permutation(20, 0)
    p = grid_params(20)
    cfg = missile_config(p, 20)
    out = g.new_configuration(g.initial_state(pos), cfg, pos, 0.0, tgt)
    st0 = out.state
    assert st0.plan.multi_stage and st0.phase is g.Phase.TRANSITION
    # at the first stage, formed exactly: the rest passes and the switch is made
    x = np.asarray(st0.stages_m[0])
    o = g.step(st0, cfg, x, 0.0, 0.1)
    assert [e[0] for e in o.events] == ["stage"] and o.state.stage == 1
    np.testing.assert_allclose(o.state.active_targets_m, st0.stages_m[1], atol=1e-9)
    # formed, but the next stage (tampered: vehicles 0 and 1 exchange places in it)
    # fails the exact check from here: no switch; the formation keeps converging
    from dataclasses import replace
    nxt = np.array(st0.stages_m[1])
    nxt[[0, 1]] = nxt[[1, 0]]
    bad = replace(st0, stages_m=(st0.stages_m[0], nxt) + tuple(st0.stages_m[2:]))
    assert not evaluate_stages(x, bad.stages_m[1:], bad.targets_m, p).all_ok
    for k in range(3):
        o2 = g.step(bad, cfg, x, 0.1 * k, 0.1)
        assert not o2.events and o2.state.stage == 0 and o2.state.phase is g.Phase.TRANSITION
        bad = o2.state


def test_guidance_config_names_a_bad_mode_solver_or_assignment():
    p = quad_params(4)
    base = dict(max_speed_mps=(10.0,) * 4, min_speed_mps=(0.0,) * 4, max_accel_mps2=(3.0,) * 4)
    for key in ("mode", "solver", "assignment", "scaling"):
        with pytest.raises(ParameterError) as ei:
            g.GuidanceConfig(p, **base, **{key: "bogus"})
        assert ei.value.key == key
    cfg = g.GuidanceConfig(p, **base, mode="paper", solver="grid", assignment="free")
    assert cfg.mode.value == "paper" and cfg.solver.value == "grid" and cfg.assignment.value == "free"


# ---------------------------------------------------------------- free assignment


def test_free_assignment_takes_the_nearest_slots_and_skips_the_detour():
    p, pos, tgt = six_missile()
    fixed = plan(pos, tgt, p)
    free = plan(pos, tgt, p, assignment="free")
    assert fixed.needs_transition
    assert free.ok and free.strategy is Strategy.DIRECT
    np.testing.assert_array_equal(free.targets_m, pos)       # the slot set is the same: nobody moves
    assert sorted(free.slots) == list(range(6))


def test_free_assignment_minimises_the_sum_of_squared_distances():
    rng = np.random.default_rng(4)
    pos, tgt = random_permutation(20, 1)
    tgt = tgt + rng.uniform(-200, 200, tgt.shape)
    p = grid_params(20)
    pl = plan(pos, tgt, p, assignment="free")
    cost = float(np.sum((pos - pl.targets_m) ** 2))
    for _ in range(200):          # no random relabelling does better
        perm = rng.permutation(20)
        assert cost <= float(np.sum((pos - tgt[perm]) ** 2)) + 1e-6
    assert pl.ok


FORM = (ROOT / "scenarios" / "formations" / "square_diagonal_swap.toml").read_text()


def test_formation_file_assignment_key():
    f = parse_formation(FORM.replace("margin_m = 0.85", 'margin_m = 0.85\nassignment = "free"'))
    assert f.assignment == "free"
    text = FORM.replace("margin_m = 0.85", 'margin_m = 0.85\nassignment = "any"')
    with pytest.raises(ParameterError) as ei:
        parse_formation(text)
    assert ei.value.key == "params.assignment"
    assert ei.value.line == text.splitlines().index('assignment = "any"') + 1


def test_scenario_file_assignment_key():
    from fcfca_lab.scenario.loader import parse_scenario
    text = (ROOT / "scenarios" / "square_diagonal_swap.toml").read_text()
    sc = parse_scenario(text.replace("margin_m = 0.85", 'margin_m = 0.85\nassignment = "free"'))
    assert sc.assignment.value == "free"
    assert parse_scenario(text).assignment.value == "fixed"
    with pytest.raises(ParameterError) as ei:
        parse_scenario(text.replace("margin_m = 0.85", 'margin_m = 0.85\nassignment = "maybe"'))
    assert "formation.assignment" in str(ei.value) and "line" in str(ei.value)


# ---------------------------------------------------------------- the command line and the runner


def test_cli_json_carries_the_stages():
    path = ROOT / "scenarios" / "formations" / "column_reversal.toml"
    r = subprocess.run([sys.executable, "-m", "fcfca_lab.cli", "plan", str(path), "--json"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["status"] == "ok" and d["strategy"] == "rotation"
    assert len(d["stages_m"]) >= 1 and set(d["stages_m"][0]) == {str(i) for i in range(1, 9)}
    f = parse_formation(path.read_text())
    pl = plan(f.positions_m, f.targets_m, f.params)
    assert d["digest"] == pl.digest()
    np.testing.assert_allclose([d["stages_m"][-1][str(i + 1)] for i in range(8)], pl.stages_m[-1], atol=1e-3)
    np.testing.assert_allclose([d["transition_m"][str(i + 1)] for i in range(8)],
                               pl.stages_m[0] - f.targets_m, atol=1e-3)
    r = subprocess.run([sys.executable, "-m", "fcfca_lab.cli", "plan", str(path)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert "stage 1 targets" in r.stdout and "status: ok" in r.stdout


@pytest.mark.parametrize("name", ["square_diagonal_swap", "grid_rotation_180", "column_reversal"])
def test_runner_flies_the_dense_scenarios_without_a_breach(name):
    from fcfca_lab.scenario.loader import load_scenario
    from fcfca_lab.scenario.runner import run
    sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    r = run(sc)
    n = sc.n
    d = np.linalg.norm(r.pos_m[:, None] - r.pos_m[:, :, None], axis=-1)
    d[:, np.arange(n), np.arange(n)] = np.inf
    assert d.min() > sc.params.d_s_ij_m.max()
    names = [nm for _, nm, _ in r.guidance_events]
    assert "plan" in names and "formed" in names and "infeasible" not in names
    assert r.events[0].plan.ok and r.events[0].plan.strategy is not Strategy.CASCADE


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=4, max_size=4))
def test_component_segment_distance_equals_the_vector_form(v):
    from fcfca_uav.core.geometry import segment_min_distance, segment_min_distance_xy
    a = np.array(v[:2])
    b = np.array(v[2:])
    assert float(segment_min_distance_xy(a[0], a[1], b[0], b[1])) == pytest.approx(
        float(segment_min_distance(a, b)), rel=1e-12, abs=1e-9)


@pytest.mark.e2e
@pytest.mark.parametrize("pair", [(1, 2), (1, 6)])
def test_runner_flies_a_six_missile_swap_the_cascade_refused(pair):
    """Same-row and diagonal swaps of the paper's formation under its own noise and
    missile dynamics (the cascade has no lateral plan for them): flown in stages."""
    from fcfca_lab.scenario.loader import parse_scenario
    from fcfca_lab.scenario.runner import run
    text = (ROOT / "scenarios" / "six_missile_swap.toml").read_text()
    assert "swap = [2, 5]" in text
    sc = parse_scenario(text.replace("swap = [2, 5]", f"swap = [{pair[0]}, {pair[1]}]")
                        .replace("duration_s = 520.0", "duration_s = 600.0"))
    r = run(sc)
    d = np.linalg.norm(r.pos_m[:, None] - r.pos_m[:, :, None], axis=-1)
    d[:, np.arange(6), np.arange(6)] = np.inf
    assert d.min() > sc.params.d_s_ij_m.max()
    assert r.events[0].plan.multi_stage
    names = [nm for _, nm, _ in r.guidance_events]
    assert names.count("stage") == len(r.events[0].plan.stages_m) - 1 and "formed" in names


def test_the_announced_millimetre_plan_passes_the_exact_check_itself():
    """The plan's contract carries millimetres (``--json``, canonical, digest). A searched
    vector sits a fraction of a millimetre above the first safe radius, and rounded it
    failed the check it had passed (the paper's own six-missile plan by < 1 mm, a noisy
    swap by 0.25 mm): the planner puts the vectors on the millimetre grid only where
    the rounded plan passes, so what is announced is what was checked."""
    import itertools

    from fcfca_uav.core.coordination import evaluate
    from cases import six_missile

    p, pos, _ = six_missile()
    rng = np.random.default_rng(3)
    checked = 0
    for a, b in itertools.combinations(range(6), 2):
        start = pos + rng.normal(0.0, 58.9, pos.shape)
        tgt = pos.copy()
        tgt[[a, b]] = tgt[[b, a]]
        pl = plan(start, tgt, p)
        if not pl.ok or pl.multi_stage or not pl.needs_transition:
            continue
        mm = np.round(pl.transition_m, 3)
        assert np.array_equal(mm, pl.transition_m), (a, b)
        assert bool(evaluate(start, pl.targets_m, mm, p).all_ok), (a, b)
        checked += 1
    assert checked >= 5
