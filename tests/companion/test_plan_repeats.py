"""The coordinator's copies of its plan (fcfca_uav/companion/rates.py): to the peers
that have not acknowledged it, once a second to the ground stations, at an interval
that grows with the plan's parts; driven through one companion core with bytes and
formation time."""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.companion import consensus as cs
from fcfca_uav.companion import rates
from fcfca_uav.mavlink import formation as fm

from test_component import GCS, T0, Rig, engage, positions_at, command_new_configuration


def _plans_to(rig, dest) -> list:
    return [m for m, to in rig._net_out if dest in to and m.get_type() == "FCFCA_PLAN"]


def test_repeats_go_to_the_peers_that_have_not_acknowledged_and_to_ground_stations_once_a_second():
    rig = Rig(vid=0)
    t = engage(rig, T0)
    rig._net_out = []
    command_new_configuration(rig, t)
    rig.step(t, positions_at(t))
    ann = rig.comp.ann
    assert ann is not None and ann.coordinator == 0 and ann.status is cs.PlanStatus.TRANSITION
    # vehicle 2 acknowledges the first copy; vehicle 1's acknowledgements never arrive
    rig.send(2, "FCFCA_PLAN_ACK", t, digest=ann.digest, epoch=1, vehicle_id=2, result=int(cs.AckResult.ACCEPTED))
    t_end = ann.t_start_s + rates.PLAN_REPEAT_AFTER_START_S + 1.0
    while t < t_end:
        t += 0.05
        rig.step(t, positions_at(t))
    to1, to2, to_gcs = (_plans_to(rig, rig.addr[1]), _plans_to(rig, rig.addr[2]), _plans_to(rig, GCS))
    assert len(to2) == 1                               # the announcement only
    window = ann.t_start_s + rates.PLAN_REPEAT_AFTER_START_S - ann.t_snap_s
    # every 0.1 s to the peer that did not acknowledge (a one-part plan), for the whole window
    assert len(to1) == pytest.approx(window / rates.PLAN_REPEAT_S + 1, abs=1)
    assert len(to_gcs) == pytest.approx(window / rates.PLAN_GCS_REPEAT_S + 1, abs=1)
    assert {m.digest for m in to1 + to2 + to_gcs} == {ann.digest}
    # the coordinator's count of who holds the plan: itself and vehicle 2
    assert rig.comp.acks[1] == {0, 2}


def test_the_interval_grows_with_the_parts_and_keeps_the_paper_and_sixteen_vehicle_plans_at_a_tenth():
    assert rates.plan_repeat_s(1) == rates.plan_repeat_s(5) == rates.PLAN_REPEAT_S == 0.1
    assert rates.plan_repeat_s(28) == pytest.approx(0.56)
    with pytest.raises(ValueError, match="parts"):
        rates.plan_repeat_s(0)
    # the parts of the plans the formation flies: 16 vehicles in four stages is 5
    n = 16
    legs = (np.zeros((n, 2)),) * 3
    plan = fm.Plan(1, 1, 10.0, 11.0, cs.PlanStatus.TRANSITION, tuple(range(1, n + 1)), np.zeros((n, 2)),
                   np.zeros((n, 2)), np.zeros((n, 2)), 7, (), legs)
    assert len(fm.to_messages(plan)) == 5
    # 10 copies of one part and 12 of 28 leave a receiver without the plan as rarely (20 % loss)
    assert rates.incomplete_probability(1, 10, 0.2) == pytest.approx(1.024e-7, rel=1e-3)
    assert rates.incomplete_probability(28, 12, 0.2) == pytest.approx(1.147e-7, rel=1e-3)
    assert rates.incomplete_probability(28, 2, 0.2) > 0.6


def test_a_late_ack_stops_the_copies_to_that_peer():
    rig = Rig(vid=0)
    t = engage(rig, T0)
    command_new_configuration(rig, t)
    rig.step(t, positions_at(t))
    ann = rig.comp.ann
    for _ in range(5):
        t += 0.1
        rig.step(t, positions_at(t))
    assert len(_plans_to(rig, rig.addr[1])) >= 5 and len(_plans_to(rig, rig.addr[2])) >= 5
    for v in (1, 2):
        rig.send(v, "FCFCA_PLAN_ACK", t, digest=ann.digest, epoch=1, vehicle_id=v, result=int(cs.AckResult.ACCEPTED))
    rig._net_out = []
    for _ in range(10):
        t += 0.1
        rig.step(t, positions_at(t))
    assert not _plans_to(rig, rig.addr[1]) and not _plans_to(rig, rig.addr[2])
    assert len(_plans_to(rig, GCS)) == 1               # the ground station's once a second


def test_periodic_messages_keep_their_rate_under_tick_jitter():
    """Ticks 0.1 s apart, each late by a random 0-40 ms: a 10 Hz message goes out on
    every tick (against the exact interval it skipped a third of them)."""
    rng = np.random.default_rng(3)
    ticks = 1000.0 + 0.1 * np.arange(200) + rng.uniform(0.0, 0.04, 200)
    last, sent = -np.inf, 0
    for t in ticks:
        if rates.due(t, last, 0.1, 0.1):
            last, sent = t, sent + 1
    assert sent == 200
    exact = 0
    last = -np.inf
    for t in ticks:
        if t - last >= 0.1 - 1e-9:
            last, exact = t, exact + 1
    assert exact < 170                       # what it was
    # at 20 Hz ticks a 10 Hz message goes every other tick, never twice in a row
    ticks = 1000.0 + 0.05 * np.arange(400) + rng.uniform(0.0, 0.02, 400)
    last, when = -np.inf, []
    for k, t in enumerate(ticks):
        if rates.due(t, last, 0.1, 0.05):
            last = t
            when.append(k)
    assert len(when) == 200 and set(np.diff(when)) == {2}


def test_the_core_sends_its_peer_state_every_tick_when_the_rates_are_equal_despite_jitter():
    rig = Rig(vid=1)
    t = engage(rig, T0)
    rig._net_out = []
    rng = np.random.default_rng(5)
    period = rig.comp.period_s
    n = 100
    for k in range(n):
        now = t + period * k + rng.uniform(0.0, 0.4 * period)
        rig.step(now, positions_at(now))
    states = [m for m, to in rig._net_out if m.get_type() == "FCFCA_PEER_STATE" and rig.addr[0] in to]
    assert len(states) == pytest.approx(n * rig.cfg.companion.state_rate_hz * period, abs=1)
