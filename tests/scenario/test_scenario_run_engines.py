"""``fcfca scenario run`` flies companion cores in process; the guidance step stays
available (``--engine guidance``).

The companion engine (fcfca_lab.scenario.companion_run) flies the scenario with one
companion core per vehicle and simulated PX4 autopilots over the simulator's in-memory
links: the scenario's faults go through the simulator's fault model on the formation
network, the metrics are the same function of the record. The quick tests fly the
three-multirotor column (30 s); the paper's two cases are e2e for their length (the
six missiles: 520 s of six cores, about a minute of CPU).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fcfca_lab.cli import main
from fcfca_lab.scenario import compute, load_scenario, parse_scenario, run
from fcfca_lab.scenario.companion_run import companion_formation, run_companions, scenario_faults
from fcfca_lab.scenario.runner import guidance_config
from fcfca_uav.core.guidance import Algorithm
from fcfca_lab.scenario.companions import NetFault, _ScheduledPipe, compose
from fcfca_uav.core import ParameterError
from sitl_harness.link import LinkFaults

from scenario_paths import SCENARIOS
from test_same_guidance import SHIPPED, assert_same

QUAD = SCENARIOS / "quad_column_swap.toml"


def with_faults(*faults: str) -> str:
    return QUAD.read_text() + "".join(f"\n[[fault]]\n{f}\n" for f in faults)


@pytest.fixture(scope="module")
def quad():
    sc = load_scenario(QUAD)
    res = run_companions(sc)
    return sc, res, compute(res)


def test_the_column_swap_flown_by_companion_cores(quad):
    sc, res, m = quad
    assert res.engine == "companions" and res.engaged_s is not None and res.engaged_s < sc.events[0].t_s
    # the record starts where the file puts the vehicles, on the guidance period
    np.testing.assert_allclose(res.pos_m[0], [v.position_m for v in sc.vehicles], atol=1e-6)
    np.testing.assert_allclose(np.diff(res.t_s), 1.0 / sc.rate_hz)
    assert res.t_s[-1] == pytest.approx(sc.duration_s)
    # the same forecast as the guidance step, one plan flown by every companion, no breach
    ref = compute(run(sc))
    assert m.forecast_pairs == ref.forecast_pairs == ((1, 2), (1, 3), (2, 3))
    assert m.formed and not m.breaches and not m.chain and not m.infeasible
    assert m.min_distance_m > float(sc.params.d_s_ij_m[0, 1])
    assert sorted(m.transition_m) == [1, 3] and all(v[0] == 0.0 and abs(v[1]) > 4.0 for v in m.transition_m.values())
    assert m.coordinated and m.group_cost_m > 0.0                 # the core's plan object, as flown
    names = [nm for _, nm, _ in res.guidance_events]
    assert names.index("plan_announced") < names.index("plan_started") < names.index("restore") \
        < names.index("formed")
    # the dynamics' own record: speeds inside the airframe's envelope, the commands sent
    assert np.linalg.norm(res.vel_mps, axis=-1).max() <= sc.vehicles[0].limits.max_speed_mps + 1e-6
    assert np.abs(res.cmd_mps[res.t_s > res.engaged_s]).max() > 0.0
    assert set(res.phase.tolist()) >= {0, 2, 3}                    # formed, transition, restoration


@pytest.mark.parametrize("alg", list(Algorithm))
@pytest.mark.parametrize("name", SHIPPED)
def test_the_companion_engine_flies_the_guidance_configuration_of_the_file(name, alg):
    sc = load_scenario(SCENARIOS / name)
    cfg = companion_formation(sc, alg)
    assert_same(guidance_config(sc, alg), cfg.guidance_config(), name)
    assert cfg.companion.rate_hz == sc.rate_hz and cfg.companion.time_scale == 1.0
    np.testing.assert_array_equal(cfg.initial_slots_m, sc.slots_m)


def test_the_same_seed_flies_the_same_run(quad):
    sc, res, _ = quad
    again = run_companions(sc, duration_s=5.0)
    k = len(again.t_s)
    assert np.array_equal(again.pos_m, res.pos_m[:k])


def test_scenario_faults_become_formation_network_windows_and_stops():
    sc = parse_scenario(with_faults('kind = "packet_loss"\nvehicles = [3]\nstart_s = 2.0\nend_s = 10.0\n'
                                    'probability = 0.3',
                                    'kind = "latency"\nlatency_s = 0.2',
                                    'kind = "dropout"\nvehicles = [2]\nstart_s = 5.0'), "q.toml")
    windows, kills = scenario_faults(sc, sc.duration_s)
    assert windows == [NetFault(LinkFaults(loss=0.3), frozenset({3}), 2.0, 10.0),
                       NetFault(LinkFaults(latency_s=0.2), frozenset({1, 2, 3}), 0.0, 30.0)]
    assert [(k.vehicle_id, k.t_s) for k in kills] == [(2, 5.0)]


def test_a_dropout_that_would_end_mid_run_is_refused_naming_the_fault():
    sc = parse_scenario(with_faults('kind = "latency"\nlatency_s = 0.2',
                                    'kind = "dropout"\nvehicles = [2]\nstart_s = 5.0\nend_s = 8.0'), "q.toml")
    with pytest.raises(ParameterError, match=r"fault\[1\]\.end_s.*v2.*8 s.*--engine guidance"):
        run_companions(sc)
    run(sc)                                                       # the guidance step models the restart


def test_an_event_before_the_companions_engage_is_refused():
    sc = parse_scenario(QUAD.read_text().replace("t_s = 3.0", "t_s = 1.0"), "q.toml")
    with pytest.raises(ParameterError, match=r"before the companions engaged"):
        run_companions(sc, duration_s=6.0)


def test_a_window_delays_only_what_is_sent_inside_it_on_its_vehicles_links():
    w = [NetFault(LinkFaults(latency_s=0.3), frozenset({1}), 1.0, 2.0)]
    rng = np.random.default_rng(0)
    p12 = _ScheduledPipe([x for x in w if x.applies(1, 2)], rng, 100.0)
    p23 = _ScheduledPipe([x for x in w if x.applies(2, 3)], rng, 100.0)
    for t in (100.5, 101.5, 102.5):
        p12.push(b"%g" % t, t)
        p23.push(b"%g" % t, t)
    assert [d for _, _, d in p12.pop_due_keyed(101.6)] == [b"100.5"]           # 101.5 is 0.3 s late
    assert [d for _, _, d in p12.pop_due_keyed(101.8)] == [b"101.5"]
    assert [d for _, _, d in p23.pop_due_keyed(102.6)] == [b"100.5", b"101.5", b"102.5"]
    assert [d for _, _, d in p12.pop_due_keyed(102.6)] == [b"102.5"]
    assert not NetFault(LinkFaults(loss=0.1), frozenset({1})).applies("gcs", 2)
    assert NetFault(LinkFaults(loss=0.1)).applies("gcs", 2)


def test_overlapping_windows_compose_into_one_fault():
    f = compose([LinkFaults(loss=0.5, latency_s=0.1), LinkFaults(loss=0.2, jitter_s=0.05),
                 LinkFaults(cut_windows=((3.0, 4.0),))])
    assert f.loss == pytest.approx(1 - 0.5 * 0.8) and f.latency_s == pytest.approx(0.1)
    assert f.jitter_s == pytest.approx(0.05) and f.cut_windows == ((3.0, 4.0),)
    assert compose([]) == LinkFaults()
    # loss 0.5 on [0, 10) only: about half of the 1000 sent then is lost, none of the 1000 after
    p = _ScheduledPipe([NetFault(LinkFaults(loss=0.5), None, 0.0, 10.0)], np.random.default_rng(1), 0.0)
    for k in range(2000):
        p.push(b"%d" % k, k * 0.01)
    assert 400 < p.dropped_loss < 600
    got = [int(d) for _, _, d in p.pop_due_keyed(100.0)]
    assert len(got) == 2000 - p.dropped_loss and got == sorted(got)
    assert set(range(1000, 2000)) <= set(got)


def test_loss_on_the_formation_network_still_forms_without_breach(quad):
    sc, clean, _ = quad
    lossy = run_companions(parse_scenario(with_faults('kind = "packet_loss"\nprobability = 0.3'), "q.toml"),
                           duration_s=20.0)
    m = compute(lossy)
    assert m.formed and not m.breaches
    assert not np.array_equal(lossy.pos_m, clean.pos_m[:len(lossy.t_s)])   # the losses changed the flight


def test_a_dropped_companion_leaves_its_vehicle_to_the_autopilots_failsafe():
    sc = parse_scenario(with_faults('kind = "dropout"\nvehicles = [3]\nstart_s = 2.0'), "q.toml")
    res = run_companions(sc, duration_s=15.0)
    # PX4 without setpoints: the offboard failsafe holds the multirotor where it is, while
    # the formation cruises on at 5 m/s
    behind = res.rel_m[-1, 2, 0] - res.rel_m[0, 2, 0]
    assert behind < -5.0 * (res.t_s[-1] - 2.0) * 0.6
    assert np.linalg.norm(res.vel_mps[-1, 2]) < 0.5
    m = compute(res)
    assert m.infeasible and "vehicle 3" in m.infeasible          # the swap would move the stopped one


def test_run_says_which_engine_flew_it(capsys):
    assert main(["scenario", "run", str(QUAD), "--engine", "guidance"]) == 0
    out = capsys.readouterr().out
    assert "guidance step in process" in out and "companions engaged" not in out
    assert main(["scenario", "run", str(QUAD), "--json", "--duration", "20"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["engine"] == "companions" and d["engaged_s"] < 3.0 and d["formed"] and d["breaches"] == []
    assert main(["scenario", "run", str(QUAD), "--engine", "guidance", "--full-stack"]) == 2
    assert "--engine" in capsys.readouterr().err


# --- the paper's reference numbers through the companion cores (e2e: minutes of CPU)


@pytest.fixture(scope="module")
def six():
    sc = load_scenario(SCENARIOS / "six_missile_swap.toml")
    out = {}
    for alg in ("fcfca", "baseline"):
        r = run_companions(sc, alg)
        out[alg] = (r, compute(r))
    return sc, out


@pytest.mark.e2e
def test_six_missiles_through_companion_cores_fcfca_forms_cleanly_and_the_baseline_does_not(six):
    sc, out = six
    (fr, f), (br, b) = out["fcfca"], out["baseline"]
    print(f"\ncompanion cores: FCFCA formed after {f.forming_time_s:.1f} s, min {f.min_distance_m:.1f} m, effort "
          f"{f.control_effort_mps:.0f} m/s ({fr.wall_s:.0f} s wall); baseline formed after {b.forming_time_s} s, "
          f"min d25 {b.pair_min_distance_m[(2, 5)]:.1f} m, {len(b.breaches)} breaches, chain {b.chain_effect_count}, "
          f"approach-retreat {b.approach_retreat[(2, 5)]}, effort {b.control_effort_mps:.0f} m/s ({br.wall_s:.0f} s wall)")
    assert f.forecast_pairs == ((2, 5),) and len(f.coordinated) == 3 and len(f.transition_m) == 3
    for v in f.transition_m.values():
        assert v[0] == 0.0 and abs(v[1]) > 1000.0
    assert f.formed and not f.breaches and not f.chain and not f.pre_event_breaches
    assert f.min_distance_m > 650.0
    assert b.pair_min_distance_m[(2, 5)] < 650.0 and b.breaches and b.approach_retreat[(2, 5)] >= 2
    assert b.chain_effect_count >= 1
    assert (not b.formed) or b.forming_time_s > f.forming_time_s
    assert b.control_effort_mps > 2 * f.control_effort_mps
    for res, m in out.values():
        sp = np.linalg.norm(res.vel_mps, axis=-1)
        assert sp.min() >= 950.0 - 1e-6 and sp.max() <= 1100.0 + 1e-6
        assert m.peak_lateral_g <= 1.0 + 1e-6


@pytest.mark.e2e
def test_six_missiles_form_sooner_through_companion_cores_because_their_reference_is_anchored(six):
    """The companions form the swap about 11 s sooner than the guidance step with its
    fixed reference; the guidance step with the companions' anchored reference
    (``run(..., anchored=True)``) forms within a few seconds of them: the anchor, not
    the setpoint path or the noise, makes the difference (docs/scenarios.md)."""
    sc, out = six
    f = out["fcfca"][1]
    fixed = compute(run(sc, "fcfca"))
    anchored = compute(run(sc, "fcfca", anchored=True))
    assert fixed.formed and anchored.formed and not anchored.breaches
    assert f.forming_time_s < fixed.forming_time_s - 5.0
    assert abs(f.forming_time_s - anchored.forming_time_s) < 3.0


@pytest.mark.e2e
def test_outfield_swap_through_companion_cores_keeps_d_s():
    sc = load_scenario(SCENARIOS / "outfield_swap.toml")
    f = compute(run_companions(sc, "fcfca"))
    assert f.forecast_pairs == ((0, 1),) and list(f.transition_m) == [1]
    assert f.transition_m[1][0] == 0.0 and abs(f.transition_m[1][1]) > 26.0
    assert f.formed and not f.breaches and not f.chain
    assert f.pair_min_distance_m[(0, 1)] > 26.0
    b = compute(run_companions(sc, "baseline"))
    assert b.breaches and b.pair_min_distance_m[(0, 1)] < 26.0
    assert (not b.formed) or b.forming_time_s > f.forming_time_s
    assert math.isfinite(b.control_effort_mps) and b.control_effort_mps > f.control_effort_mps


def test_compare_flies_both_algorithms_through_companion_cores_when_asked(capsys):
    assert main(["scenario", "compare", str(QUAD), "--engine", "companions", "--duration", "18", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    f, b = d["fcfca"], d["baseline"]
    assert f["formed"] and f["breaches"] == [] and f["chain_effect"] == []
    assert b["breaches"] and min(x["min_distance_m"] for x in b["breaches"]) < 4.0
