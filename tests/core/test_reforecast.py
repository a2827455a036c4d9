"""Re-forecast in flight (core.reforecast, guidance.reforecast_step): the rest of the
agreed plan checked from the measured positions, and the corrected plan."""

from dataclasses import replace

import numpy as np
import pytest

from fcfca_uav.core import ParameterError
from fcfca_uav.core import guidance as g
from fcfca_uav.core.coordination import evaluate
from fcfca_uav.core.reforecast import DeviationEstimate, leg_deviation, remaining_legs

from cases import six_missile
from kinematic import fly


def cfg_with_margin(margin_m=75.0, **kw):
    kw.setdefault("reforecast", True)          # off by default (docs/core.md)
    p, pos, tgt = six_missile()
    p = replace(p, margin_m=margin_m)
    cfg = g.GuidanceConfig(p, (1100.0,) * 6, (940.0,) * 6, (40.0,) * 6, ref_velocity_mps=(1020.0, 0.0), **kw)
    return cfg, pos, tgt


def started(cfg, pos, tgt):
    st = g.new_configuration(g.initial_state(pos), cfg, pos, 0.0, tgt).state
    assert st.phase is g.Phase.TRANSITION
    return st


def forecast_of(st, cfg, x):
    m = cfg.params.margin_m + st.extra_margin_m
    return remaining_legs(x, st.active_targets_m, st.stages_m[st.stage + 1:], st.targets_m,
                          replace(cfg.params, margin_m=m), st.restore_ratio, st.phase is g.Phase.TRANSITION,
                          cfg.trigger_m(m))


def test_the_plan_as_planned_keeps_its_clearance_and_triggers_nothing():
    cfg, pos, tgt = cfg_with_margin()
    st = started(cfg, pos, tgt)
    rem = forecast_of(st, cfg, pos)
    assert not rem.triggered and rem.pairs == ()
    # the remaining legs from the event positions are the plan's own legs: d_s + margin kept
    assert rem.worst_m >= 725.0 - 1e-3
    out = g.step(st, cfg, pos, 0.0, 0.1)
    assert not [e for e, _ in out.events if e in ("replan", "reforecast")]


def test_a_pair_pushed_toward_each_other_is_forecast_named_and_corrected():
    """v5 (index 4) displaced 120 m east, toward v2's detour: the rest of the plan from
    there passes v2-v5 well inside d_s + margin; the re-forecast names the pair and
    flies a corrected plan that passes the exact check from the measured positions with
    the margin raised by twice what was lost."""
    cfg, pos, tgt = cfg_with_margin(reforecast_trigger_m=37.5)
    st = started(cfg, pos, tgt)
    x = pos.copy()
    x[4] += (0.0, 120.0)
    rem = forecast_of(st, cfg, x)
    assert (1, 4) in rem.pairs
    lost = 725.0 - rem.worst_m
    assert lost > cfg.trigger_m(75.0)
    # first the relative motion stops (β → 0 for the braking time) ...
    braking, events = g.reforecast_step(replace(st, scale=0.5), cfg, x, 1.0, 0.1)
    (kind, info), = events
    assert kind == "brake" and [1, 4] in info["pairs"] and braking.scale == 0.0
    assert braking.brake_until_s == pytest.approx(1.0 + info["brake_s"]) and info["brake_s"] > 0.2
    assert np.array_equal(braking.transition_m, st.transition_m)          # the agreed plan, still
    out = g.step(braking, cfg, x + cfg.reference_m(1.05)[None], 1.05, 0.1)
    assert out.state.scale == 0.0 and not out.events
    assert g.reforecast_step(braking, cfg, x, 1.05, 0.1) == (braking, [])
    # ... then, from rest, a corrected plan
    t = braking.brake_until_s
    new, events = g.reforecast_step(braking, cfg, x, t, 0.1)
    (kind, info), = events
    assert kind == "replan" and [1, 4] in info["pairs"]
    assert new.phase is g.Phase.TRANSITION and new.epoch == st.epoch and new.corrections == 1
    assert info["extra_margin_m"] in (pytest.approx(min(2.0 * lost, cfg.max_extra_margin_m)), 0.0)
    raised = replace(cfg.params, margin_m=75.0 + info["extra_margin_m"])
    assert bool(evaluate(x, new.targets_m, new.transition_m, raised).all_ok)
    assert not forecast_of(new, cfg, x).triggered
    # deterministic: the same view gives the same corrected plan, byte for byte
    again, _ = g.reforecast_step(braking, cfg, x, t, 0.1)
    assert again.plan.digest() == new.plan.digest()
    # one reaction per retry period: the next period does nothing new
    later, ev2 = g.reforecast_step(new, cfg, x + 1.0, t + 0.1, 0.1)
    assert ev2 == [] and later is new


def test_after_braking_a_forecast_that_clears_resumes_the_agreed_plan():
    cfg, pos, tgt = cfg_with_margin(reforecast_trigger_m=37.5)
    st = started(cfg, pos, tgt)
    x = pos.copy()
    x[4] += (0.0, 120.0)
    braking, _ = g.reforecast_step(replace(st, scale=0.5), cfg, x, 1.0, 0.1)
    back, events = g.reforecast_step(braking, cfg, pos, braking.brake_until_s, 0.1)
    assert [e for e, _ in events] == ["resume"]
    assert np.array_equal(back.transition_m, st.transition_m) and back.plan is st.plan


def test_reforecast_off_flies_the_plan_as_made_at_the_event():
    cfg, pos, tgt = cfg_with_margin(reforecast=False)
    st = started(cfg, pos, tgt)
    x = pos.copy()
    x[4] += (0.0, 120.0)
    out = g.step(st, cfg, x, 1.0, 0.1)
    assert not [e for e, _ in out.events if e in ("replan", "reforecast")]
    assert np.array_equal(out.state.transition_m, st.transition_m)


def test_reforecast_settings_are_validated_by_name():
    p, _, _ = six_missile()
    assert g.GuidanceConfig(p, (1100.0,) * 6, (940.0,) * 6, (40.0,) * 6,
                            ref_velocity_mps=(1020.0, 0.0)).reforecast is False     # off by default
    cfg, _, _ = cfg_with_margin()
    assert cfg.trigger_m(75.0) == 75.0 and cfg.max_extra_margin_m == pytest.approx(250.0, rel=1e-3)
    assert cfg.reforecast_tail_sigmas == 4.0 and cfg.reforecast_window_s == 60.0
    for key, bad in (("reforecast", "yes"), ("reforecast_trigger_m", -1.0), ("reforecast_max_extra_m", np.inf),
                     ("reforecast_retry_s", 0.0), ("reforecast_tail_sigmas", 0.0), ("reforecast_window_s", -5.0),
                     ("reforecast_tail_sigmas", "4")):
        with pytest.raises(ParameterError) as e:
            cfg_with_margin(**{key: bad})
        assert e.value.key == key


def test_an_unseen_drift_takes_less_off_the_clearance_with_the_reforecast():
    """v5 drifts east at 8 m/s through the swap (a biased autopilot), the plan keeps a
    20 m margin. Flown as made at the event, the pair comes down to d_s (the drift eats
    the whole margin); with the re-forecast the formation brakes, re-plans from rest
    with a wider margin, and the pair keeps more than d_s + margin (measured: 650.0 m
    and 672.9 m)."""
    drift = np.zeros((6, 2))
    drift[4] = (0.0, 8.0)
    dmin = {}
    for on in (False, True):
        cfg, pos, tgt = cfg_with_margin(margin_m=20.0, reforecast=on)
        r = fly(cfg, pos, tgt, t_end_s=300.0, drift_mps=drift)
        assert r["formed_at"] is not None
        dmin[on] = r["dmin"][1, 4]
        kinds = [e for e, _ in r["events"]]
        assert (("brake" in kinds and "replan" in kinds) if on else not {"brake", "replan"} & set(kinds))
    assert dmin[False] < 655.0
    assert dmin[True] > 670.0


# --- the measured tail (the deviation the vehicles really fly) against the plan's margin ---

def measured(st, per_axis_m):
    """The state with a deviation estimate of ``per_axis_m`` per vehicle and axis
    (mean ‖δ‖² = 2 s², full weight): every pair's relative σ is √2 s."""
    n = len(st.targets_m)
    return replace(st, deviation=DeviationEstimate(np.full(n, 2.0 * per_axis_m ** 2), 1.0))


def test_the_deviation_estimate_is_unbiased_from_the_first_sample_and_centred_on_the_legs():
    est = DeviationEstimate.empty(3)
    dev = np.array([[30.0, 40.0], [0.0, 0.0], [0.0, 0.0]])
    one = est.update(dev, 0.1, 60.0)
    assert one.weight == pytest.approx(1.0 - np.exp(-0.1 / 60.0))
    sig = one.pair_sigma_m()
    assert sig[0, 1] == pytest.approx(np.sqrt(2500.0 / 2.0)) and sig[1, 2] == 0.0    # 35.36 m, 0 m
    # three vehicles, two flying 100 m east, one holding: 30 % along the legs is no deviation
    x0 = np.array([[0.0, 0.0], [1000.0, 0.0], [2000.0, 0.0]])
    a = x0 + np.array([[0.0, 100.0], [0.0, 100.0], [0.0, 0.0]])
    x = x0 + 0.3 * (a - x0)
    assert np.abs(leg_deviation(a, x0, x)).max() < 1e-9
    assert np.abs(leg_deviation(a, x0, x + (500.0, -70.0))).max() < 1e-9     # a common shift is none
    x[2] += (60.0, 0.0)                                       # the holding one pushed 60 m north
    assert leg_deviation(a, x0, x) == pytest.approx(np.array([[-20.0, 0.0], [-20.0, 0.0], [40.0, 0.0]]))
    # without a leg (FORMED): the centred offset from the slots
    assert leg_deviation(a, None, a + (0.0, 9.0)) == pytest.approx(np.zeros((3, 2)))


def test_a_measured_tail_that_crosses_the_clearance_triggers_and_the_corrected_plan_passes_the_exact_check():
    """Measured 25 m per vehicle and axis: every pair's relative σ is 35.36 m, its 4σ tail
    141.4 m, more than the plan's 75 m margin: the swap's closing pairs are named, the
    formation brakes, and from rest flies a corrected plan whose margin covers the tail
    (75 + 67.4 m) and which passes the exact check with it."""
    cfg, pos, tgt = cfg_with_margin()
    st = measured(started(cfg, pos, tgt), 25.0)
    tail = g.deviation_tail_m(st, cfg)
    assert tail[1, 4] == pytest.approx(4.0 * np.sqrt(2.0) * 25.0)      # 141.42 m
    braking, events = g.reforecast_step(replace(st, scale=0.5), cfg, pos, 1.0, 0.1)
    (kind, info), = events
    assert kind == "brake" and [1, 4] in info["pairs"] and info["tail_m"] == pytest.approx(141.42, abs=0.01)
    assert info["clearance_on_leg_m"] == pytest.approx(725.0, abs=0.01)     # the plan itself: d_s + 75 m
    new, events = g.reforecast_step(braking, cfg, pos, braking.brake_until_s, 0.1)
    (kind, info), = events
    assert kind == "replan"
    assert info["extra_margin_m"] == pytest.approx(141.42 + 1.0 - 75.0, abs=0.01)     # 67.4 m
    raised = replace(cfg.params, margin_m=75.0 + info["extra_margin_m"])
    if new.stages_m:
        from fcfca_uav.core.coordination import evaluate_stages
        assert evaluate_stages(pos, new.stages_m, new.targets_m, raised).all_ok
    else:
        assert bool(evaluate(pos, new.targets_m, new.transition_m, raised).all_ok)
    assert new.deviation is st.deviation and new.corrections == 1
    # the corrected plan covers the tail: the next verdict is clear
    assert g.reforecast_step(replace(new, replan_after_s=-np.inf), cfg, pos, 2.0, 0.1) == \
        (replace(new, replan_after_s=-np.inf), [])


def test_a_measured_tail_inside_the_margin_does_not_trigger():
    """12 m per vehicle and axis: tail 4·√2·12 = 67.9 m < 75 m: nothing happens."""
    cfg, pos, tgt = cfg_with_margin()
    st = measured(started(cfg, pos, tgt), 12.0)
    assert g.deviation_tail_m(st, cfg)[1, 4] == pytest.approx(67.88, abs=0.01)
    moving = replace(st, scale=0.5)
    assert g.reforecast_step(moving, cfg, pos, 1.0, 0.1) == (moving, [])


def test_a_tail_no_plan_can_cover_holds_the_formation_where_it_is_and_resumes_when_it_clears():
    """80 m per vehicle and axis: tail 452.5 m; covering it needs 378.5 m more margin, more
    than reforecast_max_extra_m (250 m): hold (event ``hold``, counted), at the points on
    the legs, with the formed law; a displaced vehicle is pulled back to its hold point.
    When the measured tail comes back inside the margin, the agreed plan resumes."""
    cfg, pos, tgt = cfg_with_margin()
    st = measured(started(cfg, pos, tgt), 80.0)
    braking, _ = g.reforecast_step(replace(st, scale=0.5), cfg, pos, 1.0, 0.1)
    held, events = g.reforecast_step(braking, cfg, pos, braking.brake_until_s, 0.1)
    (kind, info), = events
    assert kind == "hold" and "reforecast_max_extra_m" in info["reason"] and held.holds == 1
    assert np.allclose(held.hold_m - held.hold_m.mean(0), pos - pos.mean(0))
    assert held.brake_until_s == pytest.approx(braking.brake_until_s + 1.0)
    assert np.array_equal(held.transition_m, st.transition_m)        # the agreed plan is kept
    t = braking.brake_until_s + 0.1
    x = pos.copy()
    x[4] += (0.0, 50.0)                                              # v5 pushed east
    ref = cfg.reference_m(t)
    cmd = None
    s = held
    for _ in range(20):
        out = g.step(s, cfg, x + ref[None], t, 0.1)
        s = out.state
        cmd = out.velocity_cmd_mps - np.asarray(cfg.ref_velocity_mps)
    assert cmd[4, 1] < -1.0 and abs(cmd[4, 0]) < 1e-6               # back west, toward its hold point
    assert s.phase is g.Phase.TRANSITION and s.hold_m is not None
    # the tail clears (measured 10 m): the hold ends and the agreed plan goes on
    calm = replace(measured(s, 10.0), brake_until_s=t + 0.05, replan_after_s=t + 0.05)
    out = g.step(calm, cfg, pos + cfg.reference_m(t + 0.1)[None], t + 0.1, 0.1)
    assert "resume" in [e for e, _ in out.events] and out.state.hold_m is None


def test_while_held_the_verdict_is_rechecked_every_second_but_the_planner_every_five():
    """Held with a tail that a plan could cover (31 m per axis: tail 175.4 m, 101.4 m more
    margin, inside the 250 m cap): before ``reforecast_hold_replan_s`` the hold is
    renewed without a planner call (no plan in the state, the reason says when)."""
    cfg, pos, tgt = cfg_with_margin()
    st = measured(started(cfg, pos, tgt), 31.0)
    held = replace(st, hold_m=pos.copy(), hold_replan_s=4.0, brake_until_s=1.0, replan_after_s=1.0, holds=1)
    again, events = g.reforecast_step(held, cfg, pos, 1.0, 0.1)
    (kind, info), = events
    assert kind == "hold" and "reforecast_hold_replan_s" in info["reason"]
    assert again.plan is st.plan and again.holds == 1 and again.hold_replan_s == 4.0
    assert again.brake_until_s == pytest.approx(2.0)
    assert info["tail_m"] == pytest.approx(4.0 * np.sqrt(2.0) * 31.0)
