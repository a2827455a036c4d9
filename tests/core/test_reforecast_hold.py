"""Re-forecast in flight: where a hold keeps the formation (reforecast.hold_point) and
what a corrected plan keeps from the plan at the event (immovable vehicles)."""

from dataclasses import replace

import numpy as np
import pytest

from fcfca_uav.core import guidance as g
from fcfca_uav.core.coordination import evaluate
from fcfca_uav.core.forecast import pairwise
from fcfca_uav.core.geometry import segment_min_distance
from fcfca_uav.core.reforecast import DeviationEstimate, hold_point, hold_slack

from cases import six_missile


def dist(p):
    return np.linalg.norm(pairwise(np.asarray(p, float)), axis=-1)


def three_on_a_line():
    """v0 at east 0 and v2 at east 1900 keep their places; v1 flies east 1000 → 600,
    closing on v0 and opening from v2. Halfway (v1 at 800 m) the pair v0-v1 is at 800 m."""
    x0 = np.array([[0.0, 0.0], [0.0, 1000.0], [0.0, 1900.0]])
    a = np.array([[0.0, 0.0], [0.0, 600.0], [0.0, 1900.0]])
    x = x0 + 0.5 * (a - x0)
    return x0, a, x


def test_the_hold_point_goes_back_along_the_leg_to_where_every_pair_keeps_d_s_plus_its_tail():
    """Required 850 m for every pair (d_s 650 + a 200 m tail). Where the formation is,
    v0-v1 has 800 m: 50 m short. Back along the leg v0-v1 opens (600 + 400 f) and v1-v2
    closes (1300 − 400 f); the most room for both is at f = 7/8: 950 m each, 100 m of
    slack, and v1-v2 never comes below 950 m on the way there."""
    x0, a, x = three_on_a_line()
    req = np.full((3, 3), 850.0)
    assert hold_slack(x, req) == (pytest.approx(-50.0), (0, 1))        # stop where you are: 50 m short
    hp = hold_point(a, x0, x, req)
    assert hp.fraction == pytest.approx(0.875)
    assert hp.slack_m == pytest.approx(100.0) and hp.safe
    d = dist(hp.point_m)
    assert d[0, 1] == pytest.approx(950.0) and d[1, 2] == pytest.approx(950.0) and d[0, 2] == pytest.approx(1900.0)
    assert np.all(d[np.triu_indices(3, 1)] >= 850.0)
    # the way back is the straight relative segment: v1-v2, which it brings closer, keeps
    # 950 m on it; v0-v1 and v0-v2 only open from where they are
    way = segment_min_distance(pairwise(x), pairwise(hp.point_m))
    assert way[1, 2] == pytest.approx(950.0) and way[0, 1] == pytest.approx(800.0)
    # holding translates nothing: the formation's mean stays where it is
    assert hp.point_m.mean(axis=0) == pytest.approx(x.mean(axis=0))
    # the leg's own points: v0 and v2 stay, v1 at east 600 + 400 f
    assert hp.point_m - hp.point_m.mean(0) == pytest.approx(
        np.array([[0.0, 0.0], [0.0, 950.0], [0.0, 1900.0]]) - np.array([0.0, 950.0]))


def test_the_hold_point_takes_the_most_room_even_where_the_present_point_would_do():
    """A tail of 100 m (required 750 m): here v0-v1 keeps 800 m (50 m of room); back along
    the leg the most room for both pairs is again at f = 7/8, 200 m (the tail is an
    estimate over 60 s of a deviation correlated over minutes: room beyond it is kept)."""
    x0, a, x = three_on_a_line()
    req = np.full((3, 3), 750.0)
    assert hold_slack(x, req)[0] == pytest.approx(50.0)
    hp = hold_point(a, x0, x, req)
    assert hp.fraction == pytest.approx(0.875) and hp.slack_m == pytest.approx(200.0)
    # without a leg there is nothing to go back along: the present point
    here = hold_point(a, None, x, req)
    assert here.fraction == pytest.approx(1.0) and here.point_m - here.point_m.mean(0) == pytest.approx(x - x.mean(0))
    assert here.slack_m == pytest.approx(50.0)


def test_the_way_back_counts_a_pair_that_already_passed_its_closest_approach():
    """v1 flies north from −1000 to +1000 at 700 m east of v0 and is now at +500
    (860.2 m from v0, its closest approach, 700 m, behind it).
    Required 750 m: the origin alone would leave 1220.7 − 750 = 470.7 m, but the way
    there passes 700 m: the hold stays where the formation is (110.2 m)."""
    x0 = np.array([[0.0, 0.0], [-1000.0, 700.0]])
    a = np.array([[0.0, 0.0], [1000.0, 700.0]])
    x = np.array([[0.0, 0.0], [500.0, 700.0]])
    req = np.full((2, 2), 750.0)
    hp = hold_point(a, x0, x, req)
    assert hp.fraction == pytest.approx(0.25)
    assert hp.slack_m == pytest.approx(np.hypot(500.0, 700.0) - 750.0)
    assert dist(x0)[0, 1] - 750.0 == pytest.approx(470.7, abs=0.05)


def test_a_hold_from_the_guidance_keeps_every_pair_d_s_plus_its_tail_at_the_hold_point():
    """Six-missile swap 60 % of the way along its checked leg, tail 80 m per vehicle and
    axis (452.5 m: no plan covers it): the guidance holds at the point of the leg with
    the most room, every pair there keeps d_s + its tail (or the event says it could
    not: ``safe``), and the hold point is the one ``hold_point`` gives."""
    p, pos, tgt = six_missile()
    p = replace(p, margin_m=75.0)
    cfg = g.GuidanceConfig(p, (1100.0,) * 6, (940.0,) * 6, (40.0,) * 6, ref_velocity_mps=(1020.0, 0.0),
                           reforecast=True)
    st = g.new_configuration(g.initial_state(pos), cfg, pos, 0.0, tgt).state
    assert st.phase is g.Phase.TRANSITION
    x = st.leg_origin_m + 0.6 * st.transition_m          # 60 % along the leg (x0 + 0.6 (a − x0), x0 = slots)
    st = replace(st, deviation=DeviationEstimate(np.full(6, 2.0 * 80.0 ** 2), 1.0))
    tail = g.deviation_tail_m(st, cfg)
    req = p.d_s_ij_m + tail
    here_slack, _ = hold_slack(x, req)
    braking, _ = g.reforecast_step(replace(st, scale=0.5), cfg, x, 1.0, 0.1)
    held, events = g.reforecast_step(braking, cfg, x, braking.brake_until_s, 0.1)
    (kind, info), = events
    assert kind == "hold" and held.holds == 1
    expect = hold_point(st.active_targets_m, st.leg_origin_m, x, req)
    assert held.hold_m == pytest.approx(expect.point_m)
    assert info["hold_slack_m"] == pytest.approx(expect.slack_m) and info["safe"] is expect.safe
    assert info["hold_fraction"] == pytest.approx(expect.fraction) and expect.fraction > 0.4
    assert expect.slack_m >= here_slack        # never less room than where the verdict came
    d = dist(held.hold_m)
    off = ~np.eye(6, dtype=bool)
    assert np.all((d - req)[off] >= expect.slack_m - 1e-6)


def test_a_corrected_plan_keeps_the_immovable_vehicles_of_the_plan_at_the_event():
    """Six-missile swap without the corridor, v3 (index 2) immovable at the event; a
    measured 25 m per axis (tail 141.4 m) calls for a corrected plan. Without the
    immovable set the corrected plan moves v3 (movers v2, v3, v6); with it, the corrected
    plan never moves v3 (movers v1, v2, v4) and passes the exact check with the raised margin."""
    p, pos, tgt = six_missile(corridor=False)
    p = replace(p, margin_m=75.0)
    cfg = g.GuidanceConfig(p, (1100.0,) * 6, (940.0,) * 6, (40.0,) * 6, ref_velocity_mps=(1020.0, 0.0),
                           reforecast=True)
    dev = DeviationEstimate(np.full(6, 2.0 * 25.0 ** 2), 1.0)
    movers = {}
    for imm in ((), (2,)):
        st = g.new_configuration(g.initial_state(pos), cfg, pos, 0.0, tgt, immovable=imm).state
        assert st.immovable == imm
        st = replace(st, deviation=dev, scale=0.5)
        braking, _ = g.reforecast_step(st, cfg, pos, 1.0, 0.1)
        new, events = g.reforecast_step(braking, cfg, pos, braking.brake_until_s, 0.1)
        (kind, info), = events
        assert kind == "replan" and new.immovable == imm
        movers[imm] = tuple(int(i) for i in np.flatnonzero(np.abs(new.transition_m).sum(axis=1) > 0))
        raised = replace(p, margin_m=75.0 + info["extra_margin_m"])
        assert bool(evaluate(pos, new.targets_m, new.transition_m, raised).all_ok)
    assert movers[()] == (1, 2, 5)
    assert movers[(2,)] == (0, 1, 3)
