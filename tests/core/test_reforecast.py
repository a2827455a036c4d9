"""Re-forecast in flight (core.reforecast, guidance.reforecast_step): the rest of the
agreed plan checked from the measured positions, and the corrected plan."""

from dataclasses import replace

import numpy as np
import pytest

from fcfca_uav.core import ParameterError
from fcfca_uav.core import guidance as g
from fcfca_uav.core.coordination import evaluate
from fcfca_uav.core.reforecast import remaining_legs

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
    cfg, pos, tgt = cfg_with_margin()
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
    cfg, pos, tgt = cfg_with_margin()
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
    assert cfg.trigger_m(75.0) == 37.5 and cfg.max_extra_margin_m == pytest.approx(250.0, rel=1e-3)
    for key, bad in (("reforecast", "yes"), ("reforecast_trigger_m", -1.0), ("reforecast_max_extra_m", np.inf),
                     ("reforecast_retry_s", 0.0)):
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
