"""Metrics on hand-made trajectories whose answers are known in closed form."""

import numpy as np
import pytest

from fcfca_uav.core.forecast import forecast
from fcfca_uav.core.guidance import Algorithm
from fcfca_lab.scenario import compute, parse_scenario
from fcfca_lab.scenario.metrics import G0, _approach_retreat, segment_min
from fcfca_lab.scenario.runner import EventRecord, RunResult

from test_scenario_loader import MINI

THREE = MINI.replace("swap = [1, 2]", 'targets = { "2" = [0.0, -18.0] }').replace(
    "[[event]]", "[[vehicle]]\nid = 3\nposition_m = [6.5, 0.0]\n\n[[event]]")


def synthetic():
    """v1 holds (0, -6); v2 goes from (0, 6) to its new slot (0, -18), 3 m to the side of
    v1's line: q12(t) = (3, 12 - 2.4 (t - 5)) for t in [5, 15], then the 3 m close by t = 16.
    v3 holds (6.5, 0), so v2 passes it at 3.5 m < d_s: a collision nobody forecast."""
    sc = parse_scenario(THREE, "three.toml")
    t = np.round(np.arange(0, 301) * 0.1, 10)
    n = 3
    rel = np.zeros((len(t), n, 2))
    rel[:, 0] = (0.0, -6.0)
    rel[:, 2] = (6.5, 0.0)
    y = np.where(t < 5, 6.0, np.where(t < 15, 6.0 - 2.4 * (t - 5), -18.0))
    x = np.where(t < 5, 0.0, np.where(t < 15, 3.0, np.clip(3.0 * (16 - t), 0.0, 3.0)))
    rel[:, 1, 0], rel[:, 1, 1] = x, y
    acc = np.zeros_like(rel)
    acc[(t >= 5 - 1e-9) & (t <= 15 + 1e-9), 1] = (1.0, 0.0)
    lat = np.zeros((len(t), n))
    lat[120, 1] = -2.0 * G0
    ev = sc.events[0]
    fc = forecast(rel[50], ev.targets_m, sc.params)
    rec = EventRecord(5.0, ev.label, ev.targets_m, rel[50], fc.collisions)
    res = RunResult(sc, Algorithm.BASELINE, 0, t, rel.copy(), rel, np.zeros_like(rel), acc, lat,
                    np.zeros_like(rel), np.zeros(len(t), np.int8), np.repeat(ev.targets_m[None], len(t), 0),
                    np.repeat(ev.targets_m[None], len(t), 0), [rec])
    return sc, res


def test_metrics_of_a_known_trajectory():
    sc, res = synthetic()
    m = compute(res)
    assert m.forecast_pairs == ((1, 2),)                 # head-on: Theorem 1 forecasts FC12
    assert m.pair_min_distance_m[(1, 2)] == pytest.approx(3.0, abs=1e-9)
    # v2 passes v3 at (3, 0) vs (6.5, 0): 3.5 m
    assert m.pair_min_distance_m[(2, 3)] == pytest.approx(3.5, abs=1e-9)
    assert m.min_distance_m == pytest.approx(3.0, abs=1e-9) and m.min_pair == (1, 2)
    assert m.min_t_s == pytest.approx(10.0, abs=1e-9)
    # d12 < 4 while |y| < sqrt(16 - 9): t in 10 -+ sqrt(7) / 2.4
    b12 = [b for b in m.breaches if b.pair == (1, 2)]
    assert len(b12) == 1
    half = np.sqrt(7.0) / 2.4
    assert b12[0].start_s == pytest.approx(10 - half, abs=0.1)
    assert b12[0].end_s == pytest.approx(10 + half, abs=0.1)
    assert b12[0].depth_m == pytest.approx(1.0, abs=1e-9)
    # the unforecast pair (2, 3) collided: one chain-effect pair
    assert m.chain_effect_count == 1 and m.chain[0].pair == (2, 3)
    assert m.chain[0].min_distance_m == pytest.approx(3.5, abs=1e-9)
    # formed when |x| = 3 (16 - t) <= k_c sigma_12 = 0.6 sqrt 2, i.e. from t = 15.8 on
    r = float(sc.params.formed_radius_m[0, 1])
    assert r == pytest.approx(0.6 * np.sqrt(2))
    assert m.formed and m.formed_at_s == pytest.approx(np.ceil((16 - r / 3) * 10) / 10, abs=1e-9)
    assert m.forming_time_s == pytest.approx(m.formed_at_s - 5.0)
    # ∫|a| dt from the event: 1 m/s^2 on the samples 5.0 .. 15.0, trapezoid: 10 s plus the half period after
    assert m.control_effort_mps == pytest.approx(10.05, abs=1e-9)
    assert m.peak_lateral_g == pytest.approx(2.0) and m.peak_lateral_vehicle == 2


def test_a_formation_that_leaves_the_band_again_has_not_formed_then():
    sc, res = synthetic()
    res.rel_m[200:210, 1, 0] = 2.0          # a 1 s excursion at t = 20 s (longer than formed_gap_s)
    m = compute(res)
    assert m.formed_at_s == pytest.approx(21.0)
    res.rel_m[200:210, 1, 0] = 0.0
    res.rel_m[200:205, 1, 0] = 2.0          # 0.5 s: shorter than formed_gap_s = 1 s, tolerated
    assert compute(res).formed_at_s == pytest.approx(15.8)
    res.rel_m[285:, 1, 0] = 2.0             # leaves for the last 1.5 s of the run: not formed
    assert not compute(res).formed


def test_segment_minimum_finds_a_closest_approach_between_samples():
    d, s = segment_min(np.array([[-5.0, 2.0]]), np.array([[5.0, 2.0]]))
    assert d[0] == pytest.approx(2.0) and s[0] == pytest.approx(0.5)


def test_approach_retreat_counts_dips_and_ignores_wiggles():
    t = np.linspace(0, 60, 601)
    d = 700 + 300 * np.cos(2 * np.pi * t / 20)           # three dips to 400 m, rises of 600 m
    assert _approach_retreat(d, 650.0, 250.0) == 3
    wiggle = 1000 + 20 * np.sin(t)                         # never near d_s, never 250 m
    assert _approach_retreat(wiggle, 650.0, 250.0) == 0
