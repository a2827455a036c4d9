"""Whether this period's setpoint goes out, and why (pure): the companion's failsafe.

The one rule behind every case is the design's "no stale setpoints": a setpoint is sent
only right after it was computed from inputs younger than the timeouts; otherwise the
stream stops and the autopilot's own offboard-loss failsafe takes over (PX4 after
``COM_OF_LOSS_T``, ArduPilot after ``GUID_TIMEOUT``). :func:`decide` takes what the
companion knows this period and answers with a :class:`Decision`:

* SILENT -- nothing is sent and nothing is said: not streaming (not engaged, or
  released), autopilot link lost, our own position stale or not yet known, a peer
  never heard of, or no local altitude to hold yet;
* HOLD -- a peer is stale during a transition or restoration: fly the reference
  velocity (no relative motion) until it is fresh again. A peer that goes stale has
  stopped on its own failsafe somewhere on its path, where the others' remaining legs
  were checked against a vehicle that moves on: flying on hit it (docs/faults.md);
* SKIP -- a setpoint was due but is not sent, and the event log says why: the
  command is not finite, or the loop stalled between reading its inputs and sending;
* FLY -- send the guidance command.

``hold`` is whether the hold rule is in force this period (``None`` when the rule was
not reached: the companion says "hold" / "hold released" only on a change it saw).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from fcfca_uav.core.guidance import Phase

#: Phases in which a stale peer makes everyone hold.
HOLD_PHASES = frozenset({Phase.TRANSITION, Phase.RESTORATION})


class Action(str, Enum):
    SILENT = "silent"
    HOLD = "hold"
    SKIP = "skip"
    FLY = "fly"


@dataclass(frozen=True)
class Decision:
    action: Action
    reason: str = ""
    hold: bool | None = None

    @property
    def sends(self) -> bool:
        return self.action in (Action.FLY, Action.HOLD)


def decide(*, streaming: bool, link_ok: bool, own_position_fresh: bool, formation_known: bool,
           altitude_known: bool, stale_peers: bool, phase: Phase, command_finite: bool,
           inputs_fresh: bool) -> Decision:
    """This period's setpoint decision (see the module docstring for the rules)."""
    if not own_position_fresh:
        return Decision(Action.SILENT, "own position stale or unknown")
    if not formation_known:
        return Decision(Action.SILENT, "a formation vehicle never heard of")
    if not streaming:
        return Decision(Action.SILENT, "not streaming")
    if not link_ok:
        return Decision(Action.SILENT, "autopilot link lost")
    if not altitude_known:
        return Decision(Action.SILENT, "no local altitude yet")
    hold = stale_peers and phase in HOLD_PHASES
    if not hold and not command_finite:
        return Decision(Action.SKIP, "non-finite command", hold)
    if not inputs_fresh:
        return Decision(Action.SKIP, "inputs older than one period (loop stalled)", hold)
    if hold:
        return Decision(Action.HOLD, "peer stale mid-plan", hold)
    return Decision(Action.FLY, "", hold)
