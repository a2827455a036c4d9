"""Whether this period's setpoint goes out, and why (pure): the companion's failsafe.

The one rule behind every case is the design's "no stale setpoints": a setpoint is sent
only right after it was computed from inputs younger than the timeouts; otherwise the
stream stops and the autopilot's own offboard-loss failsafe takes over (PX4 after
``COM_OF_LOSS_T``, ArduPilot after ``GUID_TIMEOUT``). :func:`decide` takes what the
companion knows this period and answers with a :class:`Decision`:

* SILENT -- nothing is sent and nothing is said: not streaming (not engaged, or
  released), autopilot link lost, our own position stale or not yet known, a peer
  never heard of, or no local altitude to hold yet;
* HOLD -- send the hold setpoint: the point of the checked path where the vehicle
  is (``emission.PathPoint``), moving with the formation's reference velocity (a multirotor
  whose reference velocity is zero holds its position). It is safe even if it is the
  last setpoint the vehicle ever gets, which "fly on" is not. Held when:

  - this companion is **late** (``late_s``, the larger of how late this tick ran
    against its period and how long it took from reading its inputs to sending, is
    over ``max_late_s``): health LATE;
  - an **input is old** (``input_age_s``, the oldest of its own position and the
    states of its fresh peers, is over ``max_input_age_s``): health INPUT_STALE;
  - the autopilot's **link is back** after a loss, the vehicle was engaged and its
    last HEARTBEAT said OFFBOARD, and no HEARTBEAT has come since (1 Hz): the
    autopilot may still fly OFFBOARD and then leaves it after ``COM_OF_LOSS_T`` (1 s)
    without a setpoint. Measured (docs/faults.md): the simulator's thread starved for
    1.2 wall s, every companion declared its link lost, and when the simulator ran on
    every vehicle fell to its offboard-loss loiter at once while the companions waited
    for the mode -- in mid-swap the loiter circles, begun on different headings, crossed
    (164.4 m against d_s 650 m). The hold keeps the vehicle on its path until the mode
    is heard (OFFBOARD: engaged again; another: released, and PX4 ignores the setpoints
    outside OFFBOARD);
  - mid-plan (transition or restoration), a peer is stale, or a peer says it holds
    (its FCFCA_STATUS health): a peer that goes stale or holds has stopped somewhere on
    its path, where the others' remaining legs were checked against a vehicle that
    moves on: flying on hit it (docs/faults.md). Everyone holds together.

  The hold does not use the guidance command, so it goes out even when the command
  is not finite or the loop stalled between reading and sending;
* SKIP -- a setpoint was due but is not sent, and the event log says why: the
  command is not finite, or the loop stalled between reading its inputs and sending
  (for less than ``max_late_s``; beyond it the companion holds);
* FLY -- send the guidance command.

``hold`` is whether the hold rule is in force this period (``None`` when the rule was
not reached: the companion says "hold" / "hold released" only on a change it saw);
``health`` the FCFCA_HEALTH_FLAGS bits of this period (0 when not reached). The
companion resumes on its own once every bound has been met for :data:`RESUME_S`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum


from fcfca_uav.core.guidance import Phase
from fcfca_uav.mavlink.formation import HealthFlag

#: A companion resumes only when its bounds have been met for this long (formation s).
RESUME_S = 0.5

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
    health: HealthFlag = HealthFlag(0)

    @property
    def sends(self) -> bool:
        return self.action in (Action.FLY, Action.HOLD)


def decide(*, streaming: bool, link_ok: bool, own_position_fresh: bool, formation_known: bool,
           altitude_known: bool, stale_peers: bool, phase: Phase, command_finite: bool,
           inputs_fresh: bool, late_s: float = 0.0, input_age_s: float = 0.0,
           max_late_s: float = math.inf, max_input_age_s: float = math.inf,
           peer_holding: bool = False, recent_health: HealthFlag = HealthFlag(0),
           link_back_unconfirmed: bool = False) -> Decision:
    """This period's setpoint decision (see the module docstring for the rules).
    ``recent_health``: the health flags raised within the last :data:`RESUME_S`; they
    still hold (a starved loop flaps between late and on time several times a second,
    and holds that start and end at different moments on different vehicles bend the
    relative paths the plan checked). ``link_back_unconfirmed``: the autopilot's link is
    back after a loss, the vehicle was engaged and last said OFFBOARD, and no HEARTBEAT
    has told its mode since: the companion streams the hold (``streaming`` counts as
    true) until the mode decides (module docstring)."""
    if not own_position_fresh:
        return Decision(Action.SILENT, "own position stale or unknown")
    if not formation_known:
        return Decision(Action.SILENT, "a formation vehicle never heard of")
    if not streaming and not link_back_unconfirmed:
        return Decision(Action.SILENT, "not streaming")
    if not link_ok:
        return Decision(Action.SILENT, "autopilot link lost")
    if not altitude_known:
        return Decision(Action.SILENT, "no local altitude yet")
    health = HealthFlag(0)
    if not late_s <= max_late_s:                       # nan counts as late
        health |= HealthFlag.LATE
    if not input_age_s <= max_input_age_s:
        health |= HealthFlag.INPUT_STALE
    recent = HealthFlag(recent_health) & ~health
    health |= recent
    mid_plan = phase in HOLD_PHASES
    why = []
    if recent:
        why.append(f"resuming {RESUME_S:g} s after {'+'.join(f.name.lower() for f in HealthFlag if f & recent)}")
    if health & HealthFlag.LATE:
        why.append(f"late {late_s:.3g} s > {max_late_s:g} s")
    if health & HealthFlag.INPUT_STALE:
        why.append(f"input {input_age_s:.3g} s old > {max_input_age_s:g} s")
    if stale_peers and mid_plan:
        why.append("peer stale mid-plan")
    if peer_holding and mid_plan:
        why.append("peer holding mid-plan")
    if link_back_unconfirmed:
        why.append("autopilot link back, its mode not heard yet")
    hold = bool(why)
    if hold:
        return Decision(Action.HOLD, "; ".join(why), hold, health)
    if not command_finite:
        return Decision(Action.SKIP, "non-finite command", hold, health)
    if not inputs_fresh:
        return Decision(Action.SKIP, "inputs older than one period (loop stalled)", hold, health)
    return Decision(Action.FLY, "", hold, health)
