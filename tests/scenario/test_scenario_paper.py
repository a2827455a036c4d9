"""The paper's two swaps and our three-way rotation, flown in process on the file's seed.

What is asserted is what the paper claims (and our design guarantees), computed from
the runs: FCFCA forms with no breach of d_s and no chain effect; the baseline breaches,
shows the repeated approach–retreat, takes longer and spends far more control effort. The numbers themselves are printed by ``fcfca scenario compare``.
"""

from dataclasses import replace

import numpy as np
import pytest

from fcfca_lab.scenario import compute, load_scenario, run
from fcfca_lab.scenario.compare import compare, rows

from scenario_paths import SCENARIOS


@pytest.fixture(scope="module")
def six():
    return compare(load_scenario(SCENARIOS / "six_missile_swap.toml"))


@pytest.fixture(scope="module")
def outfield():
    return compare(load_scenario(SCENARIOS / "outfield_swap.toml"))


def test_six_missile_fcfca_forms_without_breach_or_chain_effect(six):
    m = six.fcfca[1]
    assert m.forecast_pairs == ((2, 5),)                  # FC25 forecast at the event
    assert len(m.coordinated) == 3 and m.coordinated[0] == (2, 5)   # ... and a cascade of two more
    assert len(m.transition_m) == 3                       # three vehicles detour, as in the paper
    for v in m.transition_m.values():                     # laterally (lateral_only, heading north)
        assert v[0] == 0.0 and abs(v[1]) > 1000.0
    assert m.formed and not m.breaches and not m.chain
    assert m.min_distance_m > six.scenario.params.d_s_ij_m[0, 1]
    assert not m.pre_event_breaches


def test_six_missile_baseline_breaches_retreats_repeatedly_and_takes_longer(six):
    f, b = six.fcfca[1], six.baseline[1]
    assert b.pair_min_distance_m[(2, 5)] < 650.0 and b.breaches
    assert b.approach_retreat[(2, 5)] >= 2                # repeated approach–retreat
    assert b.chain_effect_count >= 1                      # new collisions from the avoidance manoeuvres
    assert (not b.formed) or b.forming_time_s > f.forming_time_s
    assert b.control_effort_mps > 2 * f.control_effort_mps
    # the table reports these very numbers
    table = {r[0]: r for r in rows(six)}
    assert table["forming time after the event (s)"][1] == f"{f.forming_time_s:.1f}"
    assert table["minimum d25 (m)"][2] == f"{b.pair_min_distance_m[(2, 5)]:.1f}"


def test_six_missile_both_runs_stay_inside_the_airframe_limits(six):
    for res, m in (six.fcfca, six.baseline):
        sp = np.linalg.norm(res.vel_mps, axis=-1)
        assert sp.min() >= 950.0 - 1e-6 and sp.max() <= 1100.0 + 1e-6
        assert m.peak_lateral_g <= 1.0 + 1e-6


def test_outfield_fcfca_goes_around_without_breach(outfield):
    m = outfield.fcfca[1]
    assert m.forecast_pairs == ((0, 1),)
    assert list(m.transition_m) == [1]                    # UAV1 goes around, as in the paper
    assert m.transition_m[1][0] == 0.0 and abs(m.transition_m[1][1]) > 26.0
    assert m.formed and not m.breaches and not m.chain
    assert m.pair_min_distance_m[(0, 1)] > 26.0


def test_outfield_baseline_cuts_inside_d_s_retreats_and_takes_longer(outfield):
    f, b = outfield.fcfca[1], outfield.baseline[1]
    assert b.breaches and b.pair_min_distance_m[(0, 1)] < 26.0
    assert b.approach_retreat[(0, 1)] >= 2                # draws closely, separately, again
    assert (not b.formed) or b.forming_time_s > 2 * f.forming_time_s
    assert b.control_effort_mps > 2 * f.control_effort_mps


def test_six_missile_fcfca_restores_early_and_forms_in_the_papers_time(six):
    """Early restoration (docs/core.md): the restore command comes well before the
    transition target is reached, and the swap forms within 15 % of the paper's 56.7 s."""
    res, m = six.fcfca
    ev = dict((e, t) for t, e, _ in res.guidance_events)
    plan_t, restore_t = ev["plan"], ev["restore"]
    assert abs(m.forming_time_s - 56.7) < 0.15 * 56.7
    late_res = run(replace(six.scenario, early_restoration=False), "fcfca")
    late = compute(late_res)
    assert late.formed and not late.breaches
    assert late.forming_time_s > m.forming_time_s + 10.0
    late_ev = dict((e, t) for t, e, _ in late_res.guidance_events)
    assert restore_t - plan_t < 0.8 * (late_ev["restore"] - plan_t)


def test_steer_baseline_is_kept_for_comparison_and_slides_around_at_once(outfield):
    """The stronger "steer" avoidance (docs/scenarios.md) keeps the part of the
    command perpendicular to the line of sight: it forms far sooner than the paper's
    priority rule, still cutting inside d_s."""
    steer = compute(run(replace(outfield.scenario, avoidance="steer"), "baseline"))
    prio = outfield.baseline[1]
    assert steer.formed and steer.breaches
    assert steer.forming_time_s < prio.forming_time_s


def test_three_way_rotation_cascade_reaches_more_than_the_movers():
    sc = load_scenario(SCENARIOS / "three_way_rotation.toml")
    cmp = compare(sc, duration_s=80.0)
    f, b = cmp.fcfca[1], cmp.baseline[1]
    assert len(f.forecast_pairs) >= 2
    assert set(f.transition_m) - {1, 5, 9}               # a vehicle that keeps its slot detours too
    assert f.formed and not f.breaches and not f.chain
    assert b.breaches


def test_same_seed_same_run_and_another_seed_another_run():
    sc = load_scenario(SCENARIOS / "quad_column_swap.toml")
    a, b, c = run(sc, seed=4), run(sc, seed=4), run(sc, seed=5)
    assert np.array_equal(a.pos_m, b.pos_m)
    assert not np.array_equal(a.pos_m, c.pos_m)
    assert compute(a).min_distance_m != compute(c).min_distance_m
