"""The companion's failsafe as one pure decision: every rule, and which wins."""

from __future__ import annotations

import pytest

from fcfca_uav.companion.failsafe import Action, decide
from fcfca_uav.mavlink.formation import HealthFlag
from fcfca_uav.core.guidance import Phase

OK = dict(streaming=True, link_ok=True, own_position_fresh=True, formation_known=True, altitude_known=True,
          stale_peers=False, phase=Phase.FORMED, command_finite=True, inputs_fresh=True)


@pytest.mark.parametrize("over,action,reason,hold", [
    ({}, Action.FLY, "", False),
    ({"own_position_fresh": False}, Action.SILENT, "own position stale", None),
    ({"formation_known": False}, Action.SILENT, "never heard of", None),
    ({"streaming": False}, Action.SILENT, "not streaming", None),
    ({"link_ok": False}, Action.SILENT, "autopilot link lost", None),
    ({"altitude_known": False}, Action.SILENT, "no local altitude", None),
    ({"command_finite": False}, Action.SKIP, "non-finite command", False),
    ({"inputs_fresh": False}, Action.SKIP, "loop stalled", False),
    # a stale peer holds only mid-plan; in FORMED / FORECAST the formation flies on
    ({"stale_peers": True}, Action.FLY, "", False),
    ({"stale_peers": True, "phase": Phase.FORECAST}, Action.FLY, "", False),
    ({"stale_peers": True, "phase": Phase.TRANSITION}, Action.HOLD, "peer stale mid-plan", True),
    ({"stale_peers": True, "phase": Phase.RESTORATION}, Action.HOLD, "peer stale mid-plan", True),
    # holding flies the reference velocity: the guidance command is not used, finite or not
    ({"stale_peers": True, "phase": Phase.TRANSITION, "command_finite": False}, Action.HOLD, "", True),
    # and a stalled loop still sends the hold (it does not depend on the stale inputs)
    ({"stale_peers": True, "phase": Phase.TRANSITION, "inputs_fresh": False}, Action.HOLD, "peer stale", True),
    # silence wins over everything else
    ({"link_ok": False, "stale_peers": True, "phase": Phase.TRANSITION, "command_finite": False},
     Action.SILENT, "link lost", None),
])
def test_decision(over, action, reason, hold):
    d = decide(**{**OK, **over})
    assert d.action is action and reason in d.reason and d.hold == hold
    assert d.sends == (action in (Action.FLY, Action.HOLD))


B = dict(max_late_s=0.25, max_input_age_s=0.5)


@pytest.mark.parametrize("over,action,reason,health", [
    # within the bounds: fly
    ({"late_s": 0.25, "input_age_s": 0.5}, Action.FLY, "", HealthFlag(0)),
    # late (a tick late, or slow from read to send) -> hold, in any phase
    ({"late_s": 0.3}, Action.HOLD, "late 0.3 s > 0.25 s", HealthFlag.LATE),
    ({"late_s": 0.3, "phase": Phase.TRANSITION}, Action.HOLD, "late", HealthFlag.LATE),
    ({"late_s": float("nan")}, Action.HOLD, "late", HealthFlag.LATE),
    # an input older than the bound -> hold
    ({"input_age_s": 0.6}, Action.HOLD, "input 0.6 s old > 0.5 s", HealthFlag.INPUT_STALE),
    ({"input_age_s": 0.6, "late_s": 1.0}, Action.HOLD, "late", HealthFlag.LATE | HealthFlag.INPUT_STALE),
    # the hold needs no guidance command and no fresh read
    ({"late_s": 0.3, "command_finite": False, "inputs_fresh": False}, Action.HOLD, "late", HealthFlag.LATE),
    # a stalled read within the bound still skips (the command is stale, the hold is not due)
    ({"late_s": 0.2, "inputs_fresh": False}, Action.SKIP, "loop stalled", HealthFlag(0)),
    # a peer that holds makes everyone hold mid-plan, not while formed
    ({"peer_holding": True, "phase": Phase.TRANSITION}, Action.HOLD, "peer holding", HealthFlag(0)),
    ({"peer_holding": True, "phase": Phase.RESTORATION}, Action.HOLD, "peer holding", HealthFlag(0)),
    ({"peer_holding": True}, Action.FLY, "", HealthFlag(0)),
    # the timeouts beyond the hold still stop the stream: silence wins
    ({"late_s": 1.0, "own_position_fresh": False}, Action.SILENT, "own position stale", HealthFlag(0)),
    ({"input_age_s": 1.0, "link_ok": False}, Action.SILENT, "link lost", HealthFlag(0)),
])
def test_lateness_and_input_age_hold(over, action, reason, health):
    d = decide(**{**OK, **B, **over})
    assert d.action is action and reason in d.reason and d.health == health
    assert d.hold is (None if action is Action.SILENT else action is Action.HOLD)


def test_a_recent_health_flag_keeps_the_hold_until_resume_s_passed():
    d = decide(**{**OK, **B, "recent_health": HealthFlag.LATE})
    assert d.action is Action.HOLD and d.health == HealthFlag.LATE and "resuming 0.5 s after late" in d.reason
    d = decide(**{**OK, **B, "recent_health": HealthFlag(0)})
    assert d.action is Action.FLY and d.health == 0
