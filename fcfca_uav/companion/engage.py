"""The offboard procedure of one companion as a table (pure).

States (:class:`Engage`) and triggers (:class:`Trigger`); :data:`TRANSITIONS` maps
each allowed (state, trigger) to the next state and :func:`transition` refuses every
other pair with an :class:`EngageError` that names both. Who fires which trigger when
is decided in :mod:`fcfca_uav.companion.core` (``_engage_step``), from what the
autopilot's heartbeat and telemetry say:

* WAITING -- no usable autopilot yet: heartbeat, position, armed, an altitude to hold
  and every peer heard (the vehicle-readiness check; a readiness sub-machine that
  requests telemetry and arms / takes off would fire READY_* when it is done);
* PX4 (READY_PX4): stream setpoints for ``offboard_warmup_s`` (WARMUP), then ask
  for OFFBOARD (REQUESTING); ArduPilot (READY_ARDUPILOT): ask for GUIDED at once;
* REQUESTING -> ENGAGED when the heartbeat shows the mode (MODE_SHOWN);
* ENGAGED -> RELEASED when the autopilot leaves it (pilot, failsafe: MODE_LEFT); a
  released companion never takes the vehicle back by itself;
* any state -> LOST when the autopilot's telemetry stops (LINK_LOST); when it comes
  back: WAITING if it was lost before anything started or during the warm-up (OFFBOARD
  not yet asked for), ENGAGED if the autopilot is still in OFFBOARD / GUIDED, RELEASED
  otherwise.
"""

from __future__ import annotations

from enum import Enum


class Engage(str, Enum):
    WAITING = "waiting"          # no usable autopilot yet (heartbeat, position, armed)
    WARMUP = "warmup"            # PX4: streaming before asking for OFFBOARD
    REQUESTING = "requesting"    # DO_SET_MODE sent, waiting for the heartbeat to show it
    ENGAGED = "engaged"          # autopilot in OFFBOARD / GUIDED, flying our setpoints
    RELEASED = "released"        # the autopilot left OFFBOARD (pilot, failsafe): we stop
    LOST = "lost"                # autopilot link lost


class Trigger(str, Enum):
    READY_PX4 = "ready_px4"                  # readiness met, PX4: warm the stream up first
    READY_ARDUPILOT = "ready_ardupilot"      # readiness met, ArduPilot: ask for GUIDED
    WARMED_UP = "warmed_up"                  # streamed longer than offboard_warmup_s
    MODE_SHOWN = "mode_shown"                # the heartbeat shows OFFBOARD / GUIDED
    MODE_LEFT = "mode_left"                  # the heartbeat no longer shows it
    LINK_LOST = "link_lost"                  # no autopilot telemetry within the timeout
    LINK_BACK_IDLE = "link_back_idle"        # back, and nothing had started before the loss
    LINK_BACK_OFFBOARD = "link_back_offboard"          # back, still in OFFBOARD / GUIDED
    LINK_BACK_NOT_OFFBOARD = "link_back_not_offboard"  # back, in another mode


#: The whole machine: (state, trigger) -> next state. Nothing else is allowed.
TRANSITIONS: dict[tuple[Engage, Trigger], Engage] = {
    (Engage.WAITING, Trigger.READY_PX4): Engage.WARMUP,
    (Engage.WAITING, Trigger.READY_ARDUPILOT): Engage.REQUESTING,
    (Engage.WARMUP, Trigger.WARMED_UP): Engage.REQUESTING,
    (Engage.REQUESTING, Trigger.MODE_SHOWN): Engage.ENGAGED,
    (Engage.ENGAGED, Trigger.MODE_LEFT): Engage.RELEASED,
    **{(s, Trigger.LINK_LOST): Engage.LOST for s in Engage if s is not Engage.LOST},
    (Engage.LOST, Trigger.LINK_BACK_IDLE): Engage.WAITING,
    (Engage.LOST, Trigger.LINK_BACK_OFFBOARD): Engage.ENGAGED,
    (Engage.LOST, Trigger.LINK_BACK_NOT_OFFBOARD): Engage.RELEASED,
}

#: States in which the companion streams setpoints.
STREAMING = frozenset({Engage.WARMUP, Engage.REQUESTING, Engage.ENGAGED})


class EngageError(RuntimeError):
    """A trigger the current state does not take (a bug in whoever fired it)."""

    def __init__(self, state: Engage, trigger: Trigger) -> None:
        super().__init__(f"engage: trigger {trigger.value} is not allowed in state {state.value}")
        self.state = state
        self.trigger = trigger


def transition(state: Engage, trigger: Trigger) -> Engage:
    """The state after ``trigger`` in ``state``; :class:`EngageError` if the table has no such pair."""
    try:
        return TRANSITIONS[(state, trigger)]
    except KeyError:
        raise EngageError(state, trigger) from None


def link_back_trigger(before_loss: Engage, offboard: bool) -> Trigger:
    """Which LINK_BACK_* fires when the autopilot's telemetry returns. A loss during the
    warm-up (the stream running, OFFBOARD not yet asked for) took nothing from the
    autopilot: unless it flies OFFBOARD after all, the procedure starts again (before,
    it released: on a starved machine a companion whose link dropped during its 1.5 s
    warm-up never engaged, docs/faults.md)."""
    if before_loss is Engage.WAITING or (before_loss is Engage.WARMUP and not offboard):
        return Trigger.LINK_BACK_IDLE
    return Trigger.LINK_BACK_OFFBOARD if offboard else Trigger.LINK_BACK_NOT_OFFBOARD
