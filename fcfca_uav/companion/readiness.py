"""Vehicle readiness: from a booting autopilot to "airborne and ready to join".

Pure protocol logic, no I/O and no clock (h11's shape): the companion feeds every
message from its autopilot to :meth:`Readiness.receive` with the receive time, calls
:meth:`Readiness.tick` at its loop rate and sends the MAVLink messages it returns
(built, not encoded: the companion's own :class:`~fcfca_uav.mavlink.codec.Encoder`
numbers and signs them), and reads :meth:`Readiness.take_events` for what a person
should see. Time ``now_s`` is the companion's clock (the formation clock: with
``--time-scale K`` against an autopilot at ``--speedup K`` the autopilot's rates hold).

What it does, in order:

1. **Finds the autopilot**: the first HEARTBEAT of a PX4 or ArduPilot vehicle fixes its
   system and component id, family and airframe (``modes.detect_autopilot`` and
   ``modes.vehicle_class_from_mav_type``); later messages from other systems are ignored.
2. **Requests its telemetry**: ``MAV_CMD_SET_MESSAGE_INTERVAL`` for each message of
   :attr:`ReadinessConfig.telemetry`, retried until acknowledged. A NACK
   (``MAV_RESULT_UNSUPPORTED``/``DENIED``/``FAILED``), or no answer and no message after
   ``fallback_after_tries`` requests, falls back to ``REQUEST_DATA_STREAM`` for the
   message's stream group (ArduPilot's ``MAVn_*`` groups; PX4 does not implement it,
   but it always implements SET_MESSAGE_INTERVAL). Why both: ArduPilot's stream rates
   default to 0 on a fresh vehicle (measured: only HEARTBEAT arrives until asked),
   older firmware and some routers know only REQUEST_DATA_STREAM.
3. **Checks each arrives at its rate** (arrivals in the last ``rate_window_s`` against
   ``min_rate_fraction`` of the rate asked) and says what it still waits for
   (:meth:`Readiness.waiting_for`, and a ``waiting`` event every ``report_every_s``).
   A stream that stops after it flowed (the autopilot rebooted: its rates are 0 again)
   is requested again.
4. **Echoes the autopilot's STATUSTEXT** (``PreArm: ...``, ``Arm: ...``, mode change
   refusals) as ``autopilot_text`` events, each distinct text at most once per
   ``text_repeat_s``.
5. With ``takeoff_alt_m`` set, **arms and takes off the way each autopilot does**
   (one plan per family and airframe, :data:`PLANS`):

   * ArduCopter: GUIDED, arm, ``MAV_CMD_NAV_TAKEOFF`` (param7 = metres above home),
     climb (ArduCopter/mode_guided.cpp, ``GCS_MAVLINK_Copter`` NAV_TAKEOFF);
   * ArduPlane: ``TKOFF_ALT`` (PARAM_SET, confirmed by PARAM_VALUE), TAKEOFF mode, arm,
     climb to TKOFF_ALT, then GUIDED (ArduPlane/mode_takeoff.cpp);
   * PX4 multirotor and fixed-wing: arm, ``MAV_CMD_NAV_TAKEOFF`` (param7 = AMSL
     altitude: home AMSL + ``takeoff_alt_m``), which puts PX4 in AUTO.TAKEOFF, climb;
     PX4 then holds (AUTO.LOITER). OFFBOARD is *not* requested here: PX4 refuses it
     until setpoints have streamed (COM_OF_LOSS_T; the companion's offboard warm-up
     does it), so "ready to join" on PX4 means airborne and holding.

   Without ``takeoff_alt_m`` it never arms or takes off: it waits for an airborne
   vehicle (armed and at least ``airborne_min_alt_m`` above home) and says so.

Decisions (and why):

* The takeoff plan starts once the *watch* telemetry (``GLOBAL_POSITION_INT``: altitude
  above home) arrives, not all of it: ArduPilot sends LOCAL_POSITION_NED only once its
  EKF has an origin, which is when arming becomes possible, and the pre-arm texts
  ("Arm: Need Position Estimate") are what a person wants to see meanwhile. READY
  needs every stream at its rate.
* Arming is attempted every ``arm_retry_s`` (each failed attempt makes the autopilot
  say why); a mode that reverts (ArduCopter drops a mode set before "ArduPilot Ready",
  measured) sends the plan back to the mode step.
* A vehicle already airborne when the altitude first arrives (a companion restarted in
  flight) skips the take-off plan: commanding ArduPlane's TAKEOFF mode or a
  NAV_TAKEOFF to a flying vehicle is never right.
* A vehicle that disarms after take-off (landed, crashed, pilot) is never launched
  again on the companion's own: the machine goes to WAITING_AIRBORNE and says so.
* Telemetry that falters never sends the machine back to the start of its plan: that
  would command ArduPlane's TAKEOFF mode again in flight after a 2 s dip in the
  position stream on a loaded machine (the ArduPlane suite once saw all three
  GUIDED_CHANGE_* refused at one instant, as they are outside GUIDED, with the first
  version of this table). READY falls back to CHECKING_TELEMETRY, and a take-off step
  pauses, sending nothing, until the altitude above home flows again.
* Messages from other system ids, and from the same system's other components than
  the autopilot's, are ignored (a GCS or a camera on the same sysid).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from ..mavlink import modes
from ..mavlink.codec import Message, build, mav, message_id

__all__ = [
    "State",
    "Trigger",
    "StreamNeed",
    "StreamState",
    "ReadinessConfig",
    "ReadinessEvent",
    "ReadinessError",
    "TransitionError",
    "Readiness",
    "PLANS",
    "DEFAULT_TELEMETRY",
    "STREAM_GROUP",
]


class ReadinessError(ValueError):
    """A configuration the readiness machine cannot work with; the message names the key."""


class TransitionError(RuntimeError):
    """An impossible (state, trigger) pair: a bug, never a vehicle's fault."""

    def __init__(self, state: "State", trigger: "Trigger") -> None:
        super().__init__(f"readiness: no transition from {state.value} on {trigger.value}")
        self.state = state
        self.trigger = trigger


class State(str, Enum):
    WAITING_HEARTBEAT = "waiting_heartbeat"
    REQUESTING_TELEMETRY = "requesting_telemetry"
    WAITING_AIRBORNE = "waiting_airborne"
    SETTING_TAKEOFF_ALT = "setting_takeoff_alt"
    SETTING_LAUNCH_MODE = "setting_launch_mode"
    ARMING = "arming"
    COMMANDING_TAKEOFF = "commanding_takeoff"
    CLIMBING = "climbing"
    SETTING_JOIN_MODE = "setting_join_mode"
    CHECKING_TELEMETRY = "checking_telemetry"
    READY = "ready"


class Trigger(str, Enum):
    HEARTBEAT = "heartbeat"
    WATCH_TELEMETRY = "watch_telemetry"      # GLOBAL_POSITION_INT arriving
    STEP_DONE = "step_done"
    MODE_LOST = "mode_lost"                  # the launch mode reverted before take-off
    DISARMED = "disarmed"
    AIRBORNE = "airborne"
    ALL_TELEMETRY = "all_telemetry"
    TELEMETRY_LOST = "telemetry_lost"
    LANDED = "landed"


_TAKEOFF_STEPS = (State.SETTING_TAKEOFF_ALT, State.SETTING_LAUNCH_MODE, State.ARMING,
                  State.COMMANDING_TAKEOFF, State.CLIMBING, State.SETTING_JOIN_MODE)

#: The take-off plan of each (family, airframe): the steps in the order that autopilot
#: wants them.
PLANS: dict[tuple[modes.AutopilotFamily, modes.VehicleClass], tuple[State, ...]] = {
    (modes.AutopilotFamily.ARDUPILOT, modes.VehicleClass.MULTIROTOR):
        (State.SETTING_LAUNCH_MODE, State.ARMING, State.COMMANDING_TAKEOFF, State.CLIMBING),
    (modes.AutopilotFamily.ARDUPILOT, modes.VehicleClass.FIXED_WING):
        (State.SETTING_TAKEOFF_ALT, State.SETTING_LAUNCH_MODE, State.ARMING, State.CLIMBING,
         State.SETTING_JOIN_MODE),
    (modes.AutopilotFamily.PX4, modes.VehicleClass.MULTIROTOR):
        (State.ARMING, State.COMMANDING_TAKEOFF, State.CLIMBING),
    (modes.AutopilotFamily.PX4, modes.VehicleClass.FIXED_WING):
        (State.ARMING, State.COMMANDING_TAKEOFF, State.CLIMBING),
}

#: (launch mode, join mode) of each plan that sets modes
_PLAN_MODES: dict[tuple[modes.AutopilotFamily, modes.VehicleClass], tuple[modes.FlightMode | None,
                                                                       modes.FlightMode | None]] = {
    (modes.AutopilotFamily.ARDUPILOT, modes.VehicleClass.MULTIROTOR): (modes.FlightMode.OFFBOARD, None),
    (modes.AutopilotFamily.ARDUPILOT, modes.VehicleClass.FIXED_WING):
        (modes.FlightMode.TAKEOFF, modes.FlightMode.OFFBOARD),
    (modes.AutopilotFamily.PX4, modes.VehicleClass.MULTIROTOR): (None, None),
    (modes.AutopilotFamily.PX4, modes.VehicleClass.FIXED_WING): (None, None),
}


def _transition_table(plan: tuple[State, ...] | None) -> dict[tuple[State, Trigger], State]:
    """The one table of the machine for a plan (None: no take-off, wait for airborne)."""
    S, T = State, Trigger
    t: dict[tuple[State, Trigger], State] = {
        (S.WAITING_HEARTBEAT, T.HEARTBEAT): S.REQUESTING_TELEMETRY,
        (S.CHECKING_TELEMETRY, T.ALL_TELEMETRY): S.READY,
        (S.READY, T.TELEMETRY_LOST): S.CHECKING_TELEMETRY,
        (S.CHECKING_TELEMETRY, T.LANDED): S.WAITING_AIRBORNE,
        (S.READY, T.LANDED): S.WAITING_AIRBORNE,
        (S.WAITING_AIRBORNE, T.AIRBORNE): S.CHECKING_TELEMETRY,
        # a companion started (or restarted) over a vehicle already flying: no take-off
        (S.REQUESTING_TELEMETRY, T.AIRBORNE): S.CHECKING_TELEMETRY,
    }
    if plan is None:
        t[(S.REQUESTING_TELEMETRY, T.WATCH_TELEMETRY)] = S.WAITING_AIRBORNE
        return t
    t[(S.REQUESTING_TELEMETRY, T.WATCH_TELEMETRY)] = plan[0]
    for a, b in zip(plan, plan[1:] + (S.CHECKING_TELEMETRY,)):
        t[(a, T.STEP_DONE)] = b
    before_climb = plan[:plan.index(S.CLIMBING)]
    if S.SETTING_LAUNCH_MODE in before_climb:
        for s in before_climb[before_climb.index(S.SETTING_LAUNCH_MODE) + 1:]:
            t[(s, T.MODE_LOST)] = S.SETTING_LAUNCH_MODE
    for s in before_climb[before_climb.index(S.ARMING) + 1:]:
        t[(s, T.DISARMED)] = S.ARMING          # e.g. ArduCopter's auto-disarm after 10 s
    for s in plan[plan.index(S.CLIMBING):]:
        t[(s, T.DISARMED)] = S.WAITING_AIRBORNE  # never launch again on our own
    return t


@dataclass(frozen=True)
class StreamNeed:
    """A message the companion needs, at ``rate_hz`` (the rate it asks for)."""

    name: str
    rate_hz: float

    def __post_init__(self) -> None:
        if not (isinstance(self.rate_hz, (int, float)) and math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ReadinessError(f"telemetry {self.name}: rate_hz must be > 0, got {self.rate_hz!r}")
        if self.name not in STREAM_GROUP:
            raise ReadinessError(f"telemetry {self.name}: no REQUEST_DATA_STREAM group known "
                                 f"(known: {', '.join(sorted(STREAM_GROUP))})")


#: ArduPilot's stream group of each message, for the REQUEST_DATA_STREAM fallback
#: (libraries/GCS_MAVLink/GCS_Common.cpp ``all_stream_entries`` / the vehicle's
#: ``GCS_MAVLINK_*::all_stream_entries``: STREAM_POSITION, STREAM_EXTRA1...).
STREAM_GROUP: dict[str, int] = {
    "GLOBAL_POSITION_INT": 6,   # MAV_DATA_STREAM_POSITION
    "LOCAL_POSITION_NED": 6,
    "ATTITUDE": 10,             # MAV_DATA_STREAM_EXTRA1
    "VFR_HUD": 11,              # MAV_DATA_STREAM_EXTRA2
    "SYS_STATUS": 2,            # MAV_DATA_STREAM_EXTENDED_STATUS
    "GPS_RAW_INT": 2,
    "EXTENDED_SYS_STATE": 2,
    "SYSTEM_TIME": 12,          # MAV_DATA_STREAM_EXTRA3
}

#: what the companion's guidance and the setpoint strategies read
DEFAULT_TELEMETRY: tuple[StreamNeed, ...] = (
    StreamNeed("GLOBAL_POSITION_INT", 10.0),
    StreamNeed("LOCAL_POSITION_NED", 10.0),
    StreamNeed("ATTITUDE", 10.0),
    StreamNeed("VFR_HUD", 4.0),
)

_WATCH = "GLOBAL_POSITION_INT"
_ACCEPTED_RESULTS = frozenset({0, 5})  # MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS


@dataclass(frozen=True)
class ReadinessConfig:
    """Settings of the readiness machine. ``vehicle`` names the vehicle in every event.

    ``takeoff_alt_m``: metres above home to take off to; None = never arm, wait for an
    airborne vehicle.
    """

    vehicle: str
    takeoff_alt_m: float | None = None
    telemetry: tuple[StreamNeed, ...] = DEFAULT_TELEMETRY
    command_retry_s: float = 1.0
    arm_retry_s: float = 3.0
    fallback_after_tries: int = 3
    rate_window_s: float = 2.0
    min_rate_fraction: float = 0.6
    rerequest_s: float = 5.0
    report_every_s: float = 5.0
    text_repeat_s: float = 10.0
    airborne_min_alt_m: float = 2.0
    climb_tolerance_m: float | None = None   # None: max(1 m, 5 % of takeoff_alt_m)

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle, str) or not self.vehicle:
            raise ReadinessError("vehicle: must name the vehicle")
        if self.takeoff_alt_m is not None and not (
                isinstance(self.takeoff_alt_m, (int, float)) and math.isfinite(self.takeoff_alt_m)
                and 0 < self.takeoff_alt_m <= 1000):
            raise ReadinessError(f"{self.vehicle}: takeoff_alt_m must be in (0, 1000] m, got {self.takeoff_alt_m!r}")
        for k in ("command_retry_s", "arm_retry_s", "rate_window_s", "rerequest_s", "report_every_s",
                  "text_repeat_s"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ReadinessError(f"{self.vehicle}: {k} must be > 0, got {v!r}")
        if not 0 < self.min_rate_fraction <= 1:
            raise ReadinessError(f"{self.vehicle}: min_rate_fraction must be in (0, 1], got {self.min_rate_fraction!r}")
        if not (isinstance(self.fallback_after_tries, int) and self.fallback_after_tries >= 1):
            raise ReadinessError(f"{self.vehicle}: fallback_after_tries must be an integer >= 1")
        if not self.airborne_min_alt_m >= 0:
            raise ReadinessError(f"{self.vehicle}: airborne_min_alt_m must be >= 0")
        names = [n.name for n in self.telemetry]
        if _WATCH not in names:
            raise ReadinessError(f"{self.vehicle}: telemetry must include {_WATCH} (altitude above home)")
        if len(set(names)) != len(names):
            raise ReadinessError(f"{self.vehicle}: telemetry lists a message twice: {names}")

    @property
    def climb_done_alt_m(self) -> float:
        assert self.takeoff_alt_m is not None
        tol = self.climb_tolerance_m if self.climb_tolerance_m is not None else max(1.0, 0.05 * self.takeoff_alt_m)
        return self.takeoff_alt_m - tol


@dataclass(frozen=True)
class ReadinessEvent:
    """Something a person should see: ``kind`` (``state``, ``telemetry_requested``,
    ``telemetry_fallback``, ``telemetry_ok``, ``telemetry_stopped``, ``autopilot_text``,
    ``command_result``, ``waiting``, ``ready``...), ``text`` (one line naming the
    vehicle), ``details``."""

    t_s: float
    vehicle: str
    kind: str
    text: str
    details: dict[str, Any] = field(default_factory=dict)


class StreamState(str, Enum):
    UNREQUESTED = "unrequested"
    REQUESTED = "requested"        # SET_MESSAGE_INTERVAL sent, no answer yet
    ACCEPTED = "accepted"          # acknowledged (or arriving at its rate)
    FALLBACK = "fallback"          # REQUEST_DATA_STREAM used instead


class _Stream:
    def __init__(self, need: StreamNeed, window_s: float) -> None:
        self.need = need
        self.state = StreamState.UNREQUESTED
        self.tries = 0
        self.sent_t = -math.inf
        self.arrivals: deque[float] = deque()
        self.window_s = window_s
        self.ok = False            # at its rate, last evaluated
        self.announced = False     # the first request was reported
        self.last_result: int | None = None

    def arrived(self, now_s: float) -> None:
        self.arrivals.append(now_s)
        self._trim(now_s)

    def _trim(self, now_s: float) -> None:
        while self.arrivals and self.arrivals[0] <= now_s - self.window_s:
            self.arrivals.popleft()

    def rate_hz(self, now_s: float) -> float:
        self._trim(now_s)
        return len(self.arrivals) / self.window_s

    def last_t(self) -> float:
        return self.arrivals[-1] if self.arrivals else -math.inf


@dataclass
class _Vehicle:
    """What the machine knows of the autopilot (mutable: it is the latest telemetry)."""

    sysid: int | None = None
    compid: int | None = None
    family: modes.AutopilotFamily | None = None
    vclass: modes.VehicleClass | None = None
    armed: bool = False
    mode: modes.FlightMode | None = None
    custom_mode: int = 0
    heartbeat_t: float = -math.inf
    rel_alt_m: float | None = None
    amsl_alt_m: float | None = None
    pos_t: float = -math.inf
    param_values: dict[str, float] = field(default_factory=dict)


class Readiness:
    """The readiness state machine of one vehicle (see the module docstring)."""

    def __init__(self, config: ReadinessConfig) -> None:
        self.cfg = config
        self._state = State.WAITING_HEARTBEAT
        self._table = _transition_table(None)   # replaced when the autopilot is known
        self.plan: tuple[State, ...] | None = None
        self.v = _Vehicle()
        self._streams = {n.name: _Stream(n, config.rate_window_s) for n in config.telemetry}
        self._fallback_groups_sent: dict[int, float] = {}
        self._events: list[ReadinessEvent] = []
        self._texts: dict[str, float] = {}
        self._step_sent_t = -math.inf
        self._report_t = -math.inf
        self._entered_t = 0.0
        self._now = 0.0
        self.transitions: list[tuple[float, State, Trigger, State]] = []
        #: the commands this machine has sent: only their refusals are its to report (the
        #: companion's setpoint strategy sends commands on the same link)
        self._sent_commands: set[int] = set()

    # ------------------------------------------------------------------ public
    @property
    def state(self) -> State:
        return self._state

    @property
    def ready(self) -> bool:
        return self._state is State.READY

    def take_events(self) -> list[ReadinessEvent]:
        out, self._events = self._events, []
        return out

    def stream_state(self, name: str) -> StreamState:
        return self._streams[name].state

    def stream_rate_hz(self, name: str, now_s: float) -> float:
        return self._streams[name].rate_hz(now_s)

    def waiting_for(self, now_s: float | None = None) -> list[str]:
        """What stands between the vehicle and READY, in words (empty when READY)."""
        now = self._now if now_s is None else now_s
        s = self._state
        out: list[str] = []
        if s is State.WAITING_HEARTBEAT:
            return ["a HEARTBEAT from a PX4 or ArduPilot autopilot"]
        for st in self._streams.values():
            if not st.ok:
                out.append(self._stream_wait_text(st, now))
        alt = self.cfg.takeoff_alt_m
        now_alt = "?" if self.v.rel_alt_m is None else f"{self.v.rel_alt_m:.1f}"
        if s is State.WAITING_AIRBORNE:
            out.append(f"an airborne vehicle (armed, at least {self.cfg.airborne_min_alt_m:g} m above home; "
                       f"this companion does not take off: takeoff_alt_m is not set)")
        elif s is State.SETTING_TAKEOFF_ALT:
            out.append(f"the autopilot to confirm TKOFF_ALT = {alt:g}")
        elif s is State.SETTING_LAUNCH_MODE:
            out.append(f"mode {self._mode_label(self._launch_mode())}")
        elif s is State.ARMING:
            out.append("arming (the autopilot's reasons are in its STATUSTEXT)")
        elif s is State.COMMANDING_TAKEOFF:
            out.append("MAV_CMD_NAV_TAKEOFF to be accepted")
        elif s is State.CLIMBING:
            out.append(f"the climb to {alt:g} m above home (now {now_alt} m)")
        elif s is State.SETTING_JOIN_MODE:
            out.append(f"mode {self._mode_label(self._join_mode())}")
        return out

    def receive(self, msg: Message, now_s: float) -> None:
        """One message from the autopilot link, received at ``now_s``."""
        self._now = now_s
        t = msg.get_type()
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if t == "HEARTBEAT":
            self._on_heartbeat(msg, now_s)
            return
        if self.v.sysid is None or src != self.v.sysid or comp != self.v.compid:
            return
        st = self._streams.get(t)
        if st is not None:
            st.arrived(now_s)
        if t == "GLOBAL_POSITION_INT":
            if msg.lat != 0 or msg.lon != 0:
                self.v.rel_alt_m = msg.relative_alt / 1000.0
                self.v.amsl_alt_m = msg.alt / 1000.0
                self.v.pos_t = now_s
        elif t == "COMMAND_ACK":
            self._on_ack(msg, now_s)
        elif t == "STATUSTEXT":
            self._on_text(msg, now_s)
        elif t == "PARAM_VALUE":
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            self.v.param_values[pid.rstrip("\x00")] = float(msg.param_value)

    def tick(self, now_s: float) -> list[Message]:
        """Advance the machine at ``now_s``; the messages to send to the autopilot now."""
        self._now = now_s
        out: list[Message] = []
        if self._state is State.WAITING_HEARTBEAT:
            return out
        out += self._tick_streams(now_s)
        self._evaluate(now_s)
        out += self._step_action(now_s)
        if self._state is not State.READY and now_s - self._report_t >= self.cfg.report_every_s:
            self._report_t = now_s
            waits = self.waiting_for(now_s)
            self._event(now_s, "waiting", f"{self.cfg.vehicle}: waiting for " + "; ".join(waits),
                        state=self._state.value, waiting_for=waits)
        return out

    # --------------------------------------------------------------- transitions
    def _fire(self, trigger: Trigger, now_s: float, **why: Any) -> None:
        key = (self._state, trigger)
        if key not in self._table:
            raise TransitionError(self._state, trigger)
        old, new = self._state, self._table[key]
        self._state = new
        self._entered_t = now_s
        self._step_sent_t = -math.inf
        self.transitions.append((now_s, old, trigger, new))
        self._event(now_s, "state", f"{self.cfg.vehicle}: {old.value} -> {new.value} ({trigger.value})",
                    old=old.value, new=new.value, trigger=trigger.value, **why)
        if new is State.READY:
            word = "airborne and ready to join"
            self._event(now_s, "ready", f"{self.cfg.vehicle}: {word} "
                        f"({self._mode_label(self.v.mode)}, {self.v.rel_alt_m:.1f} m above home)",
                        mode=self.v.mode.value if self.v.mode else None, rel_alt_m=self.v.rel_alt_m)

    def _can(self, trigger: Trigger) -> bool:
        return (self._state, trigger) in self._table

    # ------------------------------------------------------------------ inputs
    def _on_heartbeat(self, m: Message, now_s: float) -> None:
        fam = modes.detect_autopilot(m.autopilot)
        vc = modes.vehicle_class_from_mav_type(m.type)
        v = self.v
        if v.sysid is None:
            if fam is None or vc is None:
                return                      # a GCS, another companion, a camera
            v.sysid, v.compid, v.family, v.vclass = m.get_srcSystem(), m.get_srcComponent(), fam, vc
            key = (fam, vc)
            self.plan = PLANS[key] if self.cfg.takeoff_alt_m is not None else None
            self._table = _transition_table(self.plan)
            v.heartbeat_t = now_s
            self._update_hb(m)
            self._fire(Trigger.HEARTBEAT, now_s, autopilot=fam.value, airframe=vc.value,
                       sysid=v.sysid, compid=v.compid)
            return
        if m.get_srcSystem() != v.sysid or m.get_srcComponent() != v.compid:
            return
        v.heartbeat_t = now_s
        self._update_hb(m)

    def _update_hb(self, m: Message) -> None:
        v = self.v
        v.armed = bool(m.base_mode & modes.MAV_MODE_FLAG_SAFETY_ARMED)
        v.custom_mode = int(m.custom_mode)
        v.mode = modes.decode_mode(v.family, v.vclass, m.base_mode, m.custom_mode)

    def _on_ack(self, m: Message, now_s: float) -> None:
        cmd, res = int(m.command), int(m.result)
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            # the ACK does not say which message: it answers the oldest request not answered
            pending = sorted((s for s in self._streams.values() if s.state is StreamState.REQUESTED),
                             key=lambda s: s.sent_t)
            if not pending:
                return
            st = pending[0]
            st.last_result = res
            if res in _ACCEPTED_RESULTS:
                st.state = StreamState.ACCEPTED
                st.tries = 0
            else:
                self._fallback(st, now_s, f"SET_MESSAGE_INTERVAL refused ({_result_name(res)})")
            return
        if cmd not in self._sent_commands:
            return                      # another's command (the setpoint strategy's): not ours to say
        if res not in _ACCEPTED_RESULTS:
            self._event(now_s, "command_result", f"{self.cfg.vehicle}: autopilot answered {_cmd_name(cmd)} "
                        f"with {_result_name(res)}", command=cmd, result=res)
        elif cmd == mav.MAV_CMD_NAV_TAKEOFF and self._state is State.COMMANDING_TAKEOFF:
            self._fire(Trigger.STEP_DONE, now_s, command="NAV_TAKEOFF")

    def _on_text(self, m: Message, now_s: float) -> None:
        text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
        text = text.rstrip("\x00").strip()
        if not text:
            return
        last = self._texts.get(text, -math.inf)
        if now_s - last < self.cfg.text_repeat_s:
            return
        self._texts[text] = now_s
        self._event(now_s, "autopilot_text", f"{self.cfg.vehicle}: autopilot says: {text}",
                    severity=int(m.severity), autopilot_text=text)

    # ----------------------------------------------------------------- streams
    def _tick_streams(self, now_s: float) -> list[Message]:
        out: list[Message] = []
        c = self.cfg
        for st in self._streams.values():
            expected = max(1, math.floor(c.min_rate_fraction * st.need.rate_hz * c.rate_window_s))
            was_ok = st.ok
            st.ok = len(st.arrivals) >= expected and now_s - st.last_t() < 2.0 / st.need.rate_hz + 0.5 and \
                st.rate_hz(now_s) >= c.min_rate_fraction * st.need.rate_hz
            if st.ok and not was_ok:
                if st.state is StreamState.REQUESTED:
                    st.state = StreamState.ACCEPTED      # arriving: its ACK was lost
                self._event(now_s, "telemetry_ok", f"{self.cfg.vehicle}: {st.need.name} arriving at "
                            f"{st.rate_hz(now_s):.1f} Hz (asked {st.need.rate_hz:g} Hz)", message=st.need.name,
                            rate_hz=round(st.rate_hz(now_s), 2), method=st.state.value)
            elif was_ok and not st.ok:
                self._event(now_s, "telemetry_stopped", f"{self.cfg.vehicle}: {st.need.name} no longer at "
                            f"{st.need.rate_hz:g} Hz ({st.rate_hz(now_s):.1f} Hz)", message=st.need.name)
            if st.state is StreamState.UNREQUESTED:
                out.append(self._interval_request(st, now_s))
            elif st.state is StreamState.REQUESTED and now_s - st.sent_t >= c.command_retry_s:
                if st.tries >= c.fallback_after_tries and not st.arrivals:
                    self._fallback(st, now_s, f"no answer to {st.tries} SET_MESSAGE_INTERVAL requests")
                else:
                    out.append(self._interval_request(st, now_s))
            elif st.state is StreamState.ACCEPTED and not st.ok and now_s - st.sent_t >= c.rerequest_s:
                # accepted but not at its rate: ArduCopter forgets an interval set before
                # "ArduPilot Ready" (measured), and a rebooted autopilot starts at 0 again
                out.append(self._interval_request(st, now_s))
        for group in sorted({STREAM_GROUP[s.need.name] for s in self._streams.values()
                             if s.state is StreamState.FALLBACK and not s.ok}):
            if now_s - self._fallback_groups_sent.get(group, -math.inf) >= c.command_retry_s:
                self._fallback_groups_sent[group] = now_s
                rate = max(s.need.rate_hz for s in self._streams.values()
                           if s.state is StreamState.FALLBACK and STREAM_GROUP[s.need.name] == group)
                out.append(build("REQUEST_DATA_STREAM", target_system=self.v.sysid, target_component=self.v.compid,
                                 req_stream_id=group, req_message_rate=int(math.ceil(rate)), start_stop=1))
        return out

    def _interval_request(self, st: _Stream, now_s: float) -> Message:
        st.state = StreamState.REQUESTED
        st.tries += 1
        st.sent_t = now_s
        if not st.announced:
            st.announced = True
            self._event(now_s, "telemetry_requested", f"{self.cfg.vehicle}: requesting {st.need.name} at "
                        f"{st.need.rate_hz:g} Hz (SET_MESSAGE_INTERVAL)", message=st.need.name,
                        rate_hz=st.need.rate_hz)
        return self._command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(message_id(st.need.name)),
                             round(1e6 / st.need.rate_hz))

    def _fallback(self, st: _Stream, now_s: float, why: str) -> None:
        st.state = StreamState.FALLBACK
        self._event(now_s, "telemetry_fallback", f"{self.cfg.vehicle}: {st.need.name}: {why}; "
                    f"using REQUEST_DATA_STREAM {STREAM_GROUP[st.need.name]}", message=st.need.name,
                    stream_id=STREAM_GROUP[st.need.name], reason=why)

    def _stream_wait_text(self, st: _Stream, now_s: float) -> str:
        n, r = st.need.name, st.need.rate_hz
        if st.state is StreamState.REQUESTED and st.last_result is None:
            return f"{n} at {r:g} Hz (requested {st.tries}x, no answer yet)"
        if not st.arrivals:
            how = "REQUEST_DATA_STREAM" if st.state is StreamState.FALLBACK else "accepted"
            return f"{n} at {r:g} Hz ({how}, none received yet)"
        return f"{n} at {r:g} Hz (arriving at {st.rate_hz(now_s):.1f} Hz)"

    # ---------------------------------------------------------------- the plan
    def _launch_mode(self) -> modes.FlightMode | None:
        return _PLAN_MODES[(self.v.family, self.v.vclass)][0] if self.v.family else None

    def _join_mode(self) -> modes.FlightMode | None:
        return _PLAN_MODES[(self.v.family, self.v.vclass)][1] if self.v.family else None

    def _mode_label(self, mode: modes.FlightMode | None) -> str:
        if mode is None or self.v.family is None:
            return "?"
        try:
            return modes.mode_name(self.v.family, self.v.vclass, mode)
        except (modes.ModeError, ValueError, KeyError):
            return mode.value

    def _watch_ok(self, now_s: float) -> bool:
        return self._streams[_WATCH].ok and self.v.rel_alt_m is not None

    def _airborne(self) -> bool:
        return self.v.armed and self.v.rel_alt_m is not None and self.v.rel_alt_m >= self.cfg.airborne_min_alt_m

    def _all_ok(self) -> bool:
        return all(s.ok for s in self._streams.values())

    def _evaluate(self, now_s: float) -> None:
        """Fire at most a few triggers per tick from what the telemetry says."""
        for _ in range(4):
            trig = self._condition(now_s)
            if trig is None:
                return
            self._fire(trig, now_s)

    def _condition(self, now_s: float) -> Trigger | None:
        s, v = self._state, self.v
        watch = self._watch_ok(now_s)
        if s is State.REQUESTING_TELEMETRY:
            if not watch:
                return None
            return Trigger.AIRBORNE if self._airborne() else Trigger.WATCH_TELEMETRY
        if s is State.READY:
            if not v.armed:
                return Trigger.LANDED
            return None if self._all_ok() else Trigger.TELEMETRY_LOST
        if s is State.CHECKING_TELEMETRY:
            if not v.armed:
                return Trigger.LANDED
            return Trigger.ALL_TELEMETRY if self._all_ok() else None
        if s is State.WAITING_AIRBORNE:
            return Trigger.AIRBORNE if self._airborne() else None
        if not watch:
            return None      # a take-off step pauses, and sends nothing, while it cannot watch
        if not v.armed and self._can(Trigger.DISARMED):
            return Trigger.DISARMED
        launch = self._launch_mode()
        if launch is not None and v.mode is not launch and self._can(Trigger.MODE_LOST):
            return Trigger.MODE_LOST
        if s is State.SETTING_TAKEOFF_ALT:
            got = v.param_values.get("TKOFF_ALT")
            return Trigger.STEP_DONE if got is not None and abs(got - self.cfg.takeoff_alt_m) < 0.01 else None
        if s is State.SETTING_LAUNCH_MODE:
            return Trigger.STEP_DONE if v.mode is launch else None
        if s is State.ARMING:
            return Trigger.STEP_DONE if v.armed else None
        if s is State.CLIMBING:
            return Trigger.STEP_DONE if v.rel_alt_m is not None and v.rel_alt_m >= self.cfg.climb_done_alt_m else None
        if s is State.SETTING_JOIN_MODE:
            return Trigger.STEP_DONE if v.mode is self._join_mode() else None
        return None      # COMMANDING_TAKEOFF advances on its COMMAND_ACK

    def _step_action(self, now_s: float) -> list[Message]:
        s, v, c = self._state, self.v, self.cfg
        retry = c.arm_retry_s if s is State.ARMING else c.command_retry_s
        if s not in _TAKEOFF_STEPS or s is State.CLIMBING or now_s - self._step_sent_t < retry \
                or not self._watch_ok(now_s):
            return []
        self._step_sent_t = now_s
        if s is State.SETTING_TAKEOFF_ALT:
            return [build("PARAM_SET", target_system=v.sysid, target_component=v.compid, param_id=b"TKOFF_ALT",
                          param_value=float(c.takeoff_alt_m), param_type=mav.MAV_PARAM_TYPE_REAL32)]
        if s in (State.SETTING_LAUNCH_MODE, State.SETTING_JOIN_MODE):
            mode = self._launch_mode() if s is State.SETTING_LAUNCH_MODE else self._join_mode()
            p1, p2, p3 = modes.set_mode_params(v.family, v.vclass, mode, v.armed)
            return [self._command(mav.MAV_CMD_DO_SET_MODE, p1, p2, p3)]
        if s is State.ARMING:
            return [self._command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)]
        if s is State.COMMANDING_TAKEOFF:
            if v.family is modes.AutopilotFamily.PX4:
                # PX4: param7 is the AMSL altitude (home AMSL = alt - relative_alt)
                home_amsl = (v.amsl_alt_m or 0.0) - (v.rel_alt_m or 0.0)
                return [self._command(mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan,
                                      home_amsl + float(c.takeoff_alt_m))]
            return [self._command(mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(c.takeoff_alt_m))]
        return []

    def _command(self, command: int, *params: float) -> Message:
        p = list(params) + [0.0] * (7 - len(params))
        self._sent_commands.add(command)
        return build("COMMAND_LONG", target_system=self.v.sysid, target_component=self.v.compid, command=command,
                     confirmation=0, **{f"param{i + 1}": float(x) for i, x in enumerate(p)})

    def _event(self, now_s: float, kind: str, text: str, **details: Any) -> None:
        self._events.append(ReadinessEvent(now_s, self.cfg.vehicle, kind, text, details))


def _cmd_name(cmd: int) -> str:
    e = mav.enums["MAV_CMD"].get(cmd)
    return e.name if e is not None else str(cmd)


def _result_name(res: int) -> str:
    e = mav.enums["MAV_RESULT"].get(res)
    return e.name if e is not None else str(res)
