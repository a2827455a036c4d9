"""The companion's failsafe as one pure decision: every rule, and which wins."""

from __future__ import annotations

import pytest

from fcfca_uav.companion.failsafe import Action, decide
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
    # but a stalled loop sends nothing, holding or not
    ({"stale_peers": True, "phase": Phase.TRANSITION, "inputs_fresh": False}, Action.SKIP, "loop stalled", True),
    # silence wins over everything else
    ({"link_ok": False, "stale_peers": True, "phase": Phase.TRANSITION, "command_finite": False},
     Action.SILENT, "link lost", None),
])
def test_decision(over, action, reason, hold):
    d = decide(**{**OK, **over})
    assert d.action is action and reason in d.reason and d.hold == hold
    assert d.sends == (action in (Action.FLY, Action.HOLD))
