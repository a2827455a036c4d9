"""The companion of one UAV with no I/O: bytes and time in, bytes and events out.

:class:`CompanionCore` is everything the companion decides; the daemon
(:mod:`fcfca_uav.companion.daemon`) only owns the sockets, the loop, the clock and the
files, and feeds it (h11's ``Connection`` is the model)::

    core.receive(Link.AUTOPILOT, datagram, now_s)          # what the autopilot sent
    core.receive(Link.NETWORK, datagram, now_s, addr=src)  # a peer or a ground station
    core.tick(now_s)                                       # one guidance period
    for out in core.take_outgoing(): ...                   # datagrams, each with its link
    for ev in core.take_events(): ...                      # what happened, for the event log

Every period (``rate_hz`` on the formation clock) :meth:`tick` runs the core guidance
step for the whole formation on the freshest positions and queues **this** vehicle's
setpoint for its autopilot, if :func:`fcfca_uav.companion.failsafe.decide` lets it go
out. Time is passed in: ``now_s`` is formation time; the MAVLink signing time is
``now_s / time_scale`` (the formation clock is ``time_scale x`` Unix time, see
:mod:`fcfca_uav.companion.clock`).

Pieces:

* :mod:`fcfca_uav.companion.engage` -- the offboard procedure as one table;
* :mod:`fcfca_uav.companion.failsafe` -- stream, hold or stop, and why;
* :mod:`fcfca_uav.companion.consensus` -- one plan for everyone;
* :mod:`fcfca_uav.mavlink.formation` -- the formation messages as typed values;
* :mod:`fcfca_uav.mavlink.setpoints` -- how the command becomes the messages this
  autopilot accepts, one strategy per autopilot family and airframe, chosen from its
  HEARTBEAT; :mod:`fcfca_uav.companion.emission` -- the point on the checked path each
  setpoint carries with the velocity, and the autopilot's local frame
  (:meth:`CompanionCore.emit_setpoint` is the one emission point);
* the shared frame: positions from GLOBAL_POSITION_INT against the one formation
  origin of the configuration; the formation reference point is anchored every step
  at the mean offset ``mean(q_i - a_i)`` and moves at the cruise velocity (relative
  paths, which are what the forecast checks, do not depend on the anchor).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from fcfca_uav.core.guidance import Algorithm, GuidanceConfig, Phase, flying_state, initial_state, step
from fcfca_uav.core.recovery import RecoveryError, ahead_of_disk, anchor_offset, reform_candidates
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink import setpoints as sp
from fcfca_uav.mavlink.codec import Encoder, Message, Parser, mav
from fcfca_uav.mavlink.frames import geodetic_to_ned_m
from fcfca_uav.mavlink.signing import Verifier

from . import consensus as cs
from . import emission
from . import readiness as rd
from . import failsafe
from . import offloop
from . import steady
from . import turning
from . import provisioning as prov
from . import rates
from .clock import SampleTimer
from .config import CompanionConfig
from .engage import STREAMING, Engage, EngageError, Trigger, link_back_trigger, transition
from .lost import LostPeers

__all__ = ["CompanionCore", "Link", "Outgoing", "Event", "Track", "SetpointStrategy",
           "Engage", "EngageError", "Trigger", "COMPID", "companion_sysid"]

COMPID = 191                   # MAV_COMP_ID_ONBOARD_COMPUTER
PLAN_REPEAT_S = rates.PLAN_REPEAT_S                        # the plan's repeats: rates.py
PLAN_REPEAT_AFTER_START_S = rates.PLAN_REPEAT_AFTER_START_S
MODE_RETRY_S = 1.0
#: Off-loop plans of one epoch that may come back too late (after their start plus
#: plan_lead_s) before the coordinator plans that epoch in its loop
PLAN_LATE_TRIES = 2
#: After a link loss, telemetry without a HEARTBEAT for this long (s) leaves the mode unknown
LINK_BACK_MODE_WAIT_S = 3.0
MAX_CLIMB_MPS = 3.0
WAITING_REPORT_S = 5.0
# A silent peer is dead-reckoned from its last state for at most this long, then held
# there: with its stream stopped its autopilot's own failsafe stops it (PX4 after
# COM_OF_LOSS_T = 1 s, ArduPilot after GUID_TIMEOUT = 3 s). Extrapolated without a bound,
# the formation chased the ghost and flew into the stopped vehicle (docs/faults.md).
STALE_PREDICT_S = 3.0
#: A re-formation without a lost vehicle plans at most this many of the translated
#: configurations (core/recovery.py's order) before it is reported infeasible.
REFORM_TRIES = 8
# A peer state this much older than the last one is not a reordered datagram (the network
# does not hold one that long) but the peer's clock stepping back to its autopilot's time.
PEER_CLOCK_STEP_S = 5.0
#: what the guidance and the setpoint strategies read, at the rate the readiness
#: machine asks for (ArduPilot's streams are off until asked)
TELEMETRY = (rd.StreamNeed("GLOBAL_POSITION_INT", 10.0), rd.StreamNeed("LOCAL_POSITION_NED", 10.0))
#: readiness events also said on the formation network (STATUSTEXT, for the ground station)
READINESS_SAID = {"ready": 6, "waiting": 6, "autopilot_text": 5, "command_result": 4}

PHASE_CODE = {Phase.FORMED: fm.Phase.FORMED, Phase.FORECAST: fm.Phase.FORECAST,
              Phase.TRANSITION: fm.Phase.TRANSITION, Phase.RESTORATION: fm.Phase.RESTORATION}
F = fm.StateFlag


def _plan_shape(ann: cs.Announcement) -> dict:
    """The event-log fields of a plan in stages or with a free assignment (none for the
    paper's single transition with fixed slots)."""
    out: dict = {}
    if len(ann.legs_m) > 1:
        out["stages_m"] = [s for s in ann.stages_m]
    if ann.slots:
        out["slots"] = list(ann.slots)
        out["final_m"] = ann.final_m
    return out


def companion_sysid(index: int, configured: int | None = None) -> int:
    """The MAVLink system id the companion of the ``index``-th vehicle of the file sends
    under before its autopilot is heard: the ``[[vehicle]] sysid`` configured, else
    ``index + 1`` (the numbering of the fleets this project starts). Once the autopilot
    is heard the companion takes its sysid (with compid 191, MAV_COMP_ID_ONBOARD_COMPUTER):
    the MAVLink convention for a component of the same vehicle. ArduPilot, and our
    simulator, drop as loops only packets carrying their own sysid *and* compid."""
    return configured if configured is not None else index + 1


class Link(str, Enum):
    AUTOPILOT = "autopilot"
    NETWORK = "network"


@dataclass(frozen=True)
class Outgoing:
    """One datagram to send: on the autopilot link, or on the formation network to each
    address of ``to`` (the peers and ground stations it is for)."""

    link: Link
    data: bytes
    to: tuple[tuple[str, int], ...] = ()


@dataclass(frozen=True)
class Event:
    """One thing that happened, at formation time ``t_s`` (the event log's line)."""

    t_s: float
    name: str
    details: dict = field(default_factory=dict)


@dataclass
class Track:
    """Latest state of one vehicle in the shared frame (formation clock times)."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    lat_e7: int = 0
    lon_e7: int = 0
    alt_mm: int = 0
    epoch: int = 0
    phase: int = int(fm.Phase.IDLE)
    flags: int = 0

    def predict_ne(self, t_s: float, horizon_s: float = math.inf) -> np.ndarray:
        return self.pos_ned_m[:2] + self.vel_ned_mps[:2] * min(max(0.0, t_s - self.t_s), horizon_s)


SetpointStrategy = sp.SetpointStrategy


KeyStore = Callable[[bytes | None], None]


def _no_cpu_clock() -> float:
    return 0.0


class CompanionCore:
    """The companion of vehicle ``vehicle_id`` of the formation in ``cfg`` (no I/O).

    ``key``: the formation key (sign everything on the formation network, accept only
    signed input there); ``autopilot_key``: the autopilot was provisioned, sign our
    setpoints and accept only its signed packets; ``autopilot_stream``: the autopilot
    link is a byte stream (TCP, serial), not datagrams. ``key_store(key | None)`` stores
    a key accepted by SETUP_SIGNING (None: remove it) and raises OSError when it cannot;
    ``cpu_clock`` measures the guidance loop's latency (the daemon passes
    ``time.perf_counter``; without it latencies read 0). ``background(fn, *args)``
    runs a job off the loop (the daemon's :class:`~fcfca_uav.companion.offloop.LowPriorityWorker`):
    a received plan is then accepted on its exact check and recomputed there
    (:mod:`fcfca_uav.companion.offloop`); without it, verified in full at once.
    ``planner(fn, *args)`` likewise runs the coordinator's planning off the loop
    (the daemon's normal-priority :class:`~fcfca_uav.companion.offloop.Worker`).
    """

    def __init__(self, cfg: CompanionConfig, vehicle_id: int, *, gcfg: GuidanceConfig | None = None,
                 extra_gcs: tuple[tuple[str, int], ...] = (), key: bytes | None = None,
                 key_file: str | None = None, accept_provisioning: bool = False,
                 autopilot_key: bytes | None = None, autopilot_stream: bool = False,
                 key_store: KeyStore | None = None, cpu_clock: Callable[[], float] | None = None,
                 setpoints: SetpointStrategy | None = None,
                 unix_clock: Callable[[], float] | None = None,
                 background: Callable[..., offloop.Job] | None = None,
                 planner: Callable[..., offloop.Job] | None = None) -> None:
        self.cfg = cfg
        #: the signing clock (Unix s): the daemon passes the wall clock, since the formation
        #: clock follows the autopilot's time and lags real time under a starved simulator
        #: (signatures a ground station must not find stale); None: ``now_s / time_scale``
        self.unix_clock = unix_clock
        self.id = vehicle_id
        self.index = cfg.index_of(vehicle_id)
        self.ids = cfg.ids
        self.n = len(self.ids)
        s = cfg.companion
        self.s = s
        self.time_scale = s.time_scale
        self.period_s = 1.0 / s.rate_hz
        self.gcfg = gcfg if gcfg is not None else cfg.guidance_config()
        self.state = initial_state(cfg.initial_slots_m)
        self.sysid = companion_sysid(self.index, cfg.vehicles[self.index].sysid)
        self._sysid_mismatch_logged: set[int] = set()
        host = cfg.network.host
        self.peer_addrs = [(host, v.network_port) for v in cfg.vehicles if v.id != vehicle_id]
        self._peer_addr = {(host, v.network_port): v.id for v in cfg.vehicles}
        self.gcs: list[tuple[str, int]] = []
        for a in list(cfg.network.gcs) + list(extra_gcs):
            if a not in self.gcs and a not in self.peer_addrs:
                self.gcs.append(a)
        self.autopilot_stream = autopilot_stream
        self.key = key
        self.ap_key = autopilot_key
        self.ap_parser = Parser(signing=Verifier(autopilot_key, require_signed=True)
                                if autopilot_key is not None else None)
        self.net_parser = Parser(signing=Verifier(key, require_signed=True) if key is not None else None)
        self.ap_enc = Encoder(self.sysid, COMPID, signing_key=autopilot_key, link_id=self.index & 0xFF)
        self.net_enc = Encoder(self.sysid, COMPID, signing_key=key, link_id=self.index & 0xFF)
        self.key_file = key_file
        self.key_store = key_store
        self.accept_provisioning = accept_provisioning
        self.cpu_clock = cpu_clock or _no_cpu_clock
        #: the setpoint strategy: given, or chosen from the autopilot's HEARTBEAT
        self.setpoints: sp.SetpointStrategy | None = setpoints
        self._setpoints_given = setpoints is not None
        self.setpoint_error: str | None = None      # no strategy fits this autopilot (why)
        me = cfg.vehicles[self.index]
        #: from a booting autopilot to "airborne and ready to join" (companion/readiness.py)
        self.readiness = rd.Readiness(rd.ReadinessConfig(vehicle=f"vehicle {vehicle_id}",
                                                         takeoff_alt_m=me.takeoff_alt_m, telemetry=TELEMETRY))
        self.path = emission.PathPoint(s.path_lead_max_m)
        self.local_frame = emission.LocalFrame()
        self._path_clamp_logged = 0
        self.provisioning = {"accepted": 0, "refused": 0}
        self._rejected_base = 0             # counted by verifiers a key change replaced
        self._rejected_base_by: dict[str, int] = {}
        self._prov_log_t = -math.inf
        self._rejected_logged = 0
        self._rejected_log_t = -math.inf
        self._rejected_from: str | None = None
        self.rx_rejected: dict[str, int] = {}       # impossible values dropped on receive, by kind
        self._rx_rejected_log_t: dict[str, float] = {}
        # autopilot
        self.family: modes.AutopilotFamily | None = None
        self.vclass: modes.VehicleClass | None = None
        self.ap_sysid: int | None = None
        self.ap_mode: modes.FlightMode | None = None
        self.ap_armed = False
        self.ap_last_rx_s: float | None = None
        self.own: Track | None = None
        self.local_z_m: float | None = None
        self.local_vel: tuple[float, np.ndarray] | None = None
        self.sample_timer = SampleTimer()
        self.z_target_m: float | None = None
        self.engage = Engage.WAITING
        self._engage_t: float | None = None         # set by the first call that passes the time
        self._waiting_logged = False
        self._before_loss = Engage.WAITING
        self._lost_t = -math.inf             # when the autopilot link was declared lost
        self._late_plans: dict[int, int] = {}    # epoch -> off-loop plans that came back too late
        self._link_back_t: float | None = None   # when its telemetry came back
        self.ap_mode_t = -math.inf           # when the autopilot's mode was last heard (HEARTBEAT)
        self._mode_sent_t = -math.inf
        # formation
        self.peers: dict[int, Track] = {}
        self.peer_epoch: dict[int, int] = {}      # the newest flown epoch each peer reported
        self._behind_said = False
        self.commands: dict[int, dict] = {}        # epoch -> decoded command
        self.max_cmd_epoch = 0
        self.ann: cs.Announcement | None = None    # newest plan held (received or own)
        self.pending: tuple[cs.Announcement, object] | None = None
        self.acks: dict[int, set[int]] = {}
        self.reassembly = fm.Reassembly()          # commands and plans of more than one message
        self.recomputes = offloop.Recomputes(background) if background is not None else None
        self.planning = offloop.Planning(planner) if planner is not None else None
        self._planner_warmed = False
        self._last = {"hb": -math.inf, "state": -math.inf, "status": -math.inf, "plan": -math.inf,
                      "plan_gcs": -math.inf}
        self._plan_msgs: list[Message] = []        # the plan announced, as its messages (parts)
        self.min_distance_m = math.inf
        self.loop_dt_ms = 0.0
        self.latencies_ms: deque[float] = deque(maxlen=200_000)
        self.setpoints_sent = 0
        self.stale_ids: set[int] = set()
        self.lost = LostPeers(cfg)                # lost peers, the re-formation without them (lost.py)
        self._pending_rf = None                   # what the pending plan was built on (lost peers)
        self._reform_retry_t = -math.inf          # a cruising re-formation waits for the circle to be behind
        self._reform_waiting_logged = False
        self.decision: failsafe.Decision | None = None   # this period's setpoint decision
        self._cmd_mps: np.ndarray | None = None   # the last guidance step's commands (n, 2)
        self._plan_wait: tuple[int, float] | None = None   # (epoch, since) a command waits (steady.py)
        self._tick_no = 0
        self._holding = False                     # a peer is stale during a transition: hold
        self._turning = False                     # the reference turns with the formation (turning.py)
        self._mean_vel = np.zeros(2)
        self._hold_why: tuple[int, frozenset] | None = None     # (health, stale) of the hold said
        self._own_stale = False                   # our autopilot's position stopped updating
        # lateness and input age (failsafe.decide): health flags, the hold's entry point
        self.health = fm.HealthFlag(0)
        self.peer_health: dict[int, tuple[float, fm.HealthFlag]] = {}   # vid -> (rx time, flags)
        self.hold_periods = 0
        self.late_s = 0.0                         # this period's lateness (tick or read-to-send)
        self._latency: Callable[[], float] | None = None
        self._health_text_t = -math.inf
        self._health_said = False                 # the last health STATUSTEXT said "holding"
        self._health_seen: dict[fm.HealthFlag, float] = {}             # flag -> last time raised
        self.time_samples: list[tuple[int | None, int]] = []            # (unix us | None, boot ms)
        self._out: list[Outgoing] = []
        self._events: list[Event] = []

    # ------------------------------------------------------------------ the interface
    def take_outgoing(self) -> list[Outgoing]:
        """The datagrams queued since the last call, in order."""
        out, self._out = self._out, []
        return out

    def take_time_samples(self) -> list[tuple[int | None, int]]:
        """The autopilot's time samples since the last call, for the daemon's clock
        (:class:`~fcfca_uav.companion.clock.FormationClock`): (SYSTEM_TIME
        ``time_unix_usec`` or None, ``time_boot_ms``)."""
        out, self.time_samples = self.time_samples, []
        return out

    def take_events(self) -> list[Event]:
        """The events since the last call, in order."""
        out, self._events = self._events, []
        return out

    def unix_s(self, now_s: float) -> float:
        """The Unix time for signing timestamps at formation time ``now_s``: the wall clock
        when the daemon gave one (:attr:`unix_clock`), else ``now_s / time_scale``."""
        return self.unix_clock() if self.unix_clock is not None else now_s / self.time_scale

    def receive(self, link: Link, data: bytes, now_s: float, addr: tuple[str, int] | None = None) -> None:
        """One datagram (or stream chunk) from ``link`` at formation time ``now_s``;
        ``addr`` is the sender's address on the formation network."""
        if self._engage_t is None:
            self._engage_t = now_s
        if link is Link.AUTOPILOT:
            unix = self.unix_s(now_s) if self.ap_key is not None else None
            msgs = self.ap_parser.feed(data) if self.autopilot_stream else self.ap_parser.feed_datagram(data, unix)
            for m in msgs:
                self._on_autopilot(m, now_s)
            return
        if addr is None:
            raise ValueError("receive(Link.NETWORK, ...) needs the sender's addr")
        if self.key is None:
            msgs = self.net_parser.feed_datagram(data)
        else:
            msgs = self._feed_signed(data, addr, now_s)
        for m in msgs:
            self._on_network(m, addr, now_s)
        if self.key is not None:
            self._log_rejections(now_s)

    def boot_heartbeat(self, now_s: float) -> None:
        """Queue the HEARTBEAT (MAV_STATE_BOOT) the daemon repeats while it waits for the autopilot."""
        self._send_ap(now_s, "HEARTBEAT", type=mav.MAV_TYPE_ONBOARD_CONTROLLER, autopilot=mav.MAV_AUTOPILOT_INVALID,
                      base_mode=0, custom_mode=0, system_status=mav.MAV_STATE_BOOT, mavlink_version=3)

    # ------------------------------------------------------------------ output helpers
    def _event(self, t_s: float, name: str, /, **details) -> None:
        self._events.append(Event(t_s, name, details))

    def _send_ap(self, now: float, name: str, **fields) -> None:
        data = self.ap_enc.message(name, now_unix_s=self.unix_s(now) if self.ap_key is not None else None, **fields)
        self._out.append(Outgoing(Link.AUTOPILOT, data))

    def _send_ap_msg(self, now: float, msg: Message) -> None:
        data = self.ap_enc.encode(msg, now_unix_s=self.unix_s(now) if self.ap_key is not None else None)
        self._out.append(Outgoing(Link.AUTOPILOT, data))

    def _send_net_data(self, data: bytes, to) -> None:
        self._out.append(Outgoing(Link.NETWORK, data, tuple(to)))

    def _send_net(self, now: float, msg: Message, to=None) -> None:
        data = self.net_enc.encode(msg, now_unix_s=self.unix_s(now) if self.key is not None else None)
        self._send_net_data(data, self.peer_addrs + self.gcs if to is None else to)

    def _send_net_named(self, now: float, name: str, **fields) -> None:
        data = self.net_enc.message(name, now_unix_s=self.unix_s(now) if self.key is not None else None, **fields)
        self._send_net_data(data, self.peer_addrs + self.gcs)

    def _statustext(self, now: float, text: str, severity: int = 6) -> None:
        self._send_net_named(now, "STATUSTEXT", severity=severity, text=text[:50].encode(), id=0, chunk_seq=0)

    def _fire(self, trigger: Trigger, now: float, **why) -> None:
        new = transition(self.engage, trigger)
        self._event(now, "engage", frm=self.engage.value, to=new.value, **why)
        self.engage = new
        self._engage_t = now
        self._send_status(now, link_ok=new is not Engage.LOST)     # report every change at once

    # ------------------------------------------------------------------ receive
    def _feed_signed(self, data: bytes, addr, now: float) -> list:
        before = self.net_parser.stats.signing_rejected
        vst = self.net_parser.signing.stats
        counts = (vst.unsigned, vst.bad_signature, vst.replayed, vst.stale, vst.malformed)
        msgs = self.net_parser.feed_datagram(data, self.unix_s(now))
        if self.net_parser.stats.signing_rejected != before:
            self._rejected_from = f"{addr[0]}:{addr[1]}"
            if prov.setup_signing_packets(data):
                # a dropped SETUP_SIGNING is a refused provisioning attempt (logged as one)
                now_counts = (vst.unsigned, vst.bad_signature, vst.replayed, vst.stale, vst.malformed)
                verdicts = [name for name, a, b in zip(("unsigned", "bad_signature", "replayed", "stale",
                                                        "malformed"), counts, now_counts) if b != a]
                why = (prov.Refusal.UNSIGNED_ROTATION if self.accept_provisioning
                       else prov.Refusal.NOT_ENABLED).value
                self._provisioning_refused(now, addr, f"SETUP_SIGNING failed the signing check "
                                           f"({', '.join(verdicts)}): {why}")
        return msgs

    @property
    def signing_rejected(self) -> int:
        """Formation-network packets dropped by the signing check so far."""
        return self._rejected_base + (self.net_parser.signing.stats.rejected
                                      if self.net_parser.signing is not None else 0)

    def _log_rejections(self, now: float) -> None:
        n = self.signing_rejected
        if n == self._rejected_logged or now - self._rejected_log_t < 1.0:
            return                          # at most one line a second under a flood
        st = vars(self.net_parser.signing.stats)
        by = {k: st[k] + self._rejected_base_by.get(k, 0)
              for k in ("unsigned", "bad_signature", "replayed", "stale", "malformed")}
        self._rejected_logged, self._rejected_log_t = n, now
        self._event(now, "signing_rejected", last_from=self._rejected_from, total=n, **by)

    def _on_autopilot(self, m, now: float) -> None:
        t = m.get_type()
        if t != "HEARTBEAT" and self.ap_sysid is not None and m.get_srcSystem() == self.ap_sysid:
            self.readiness.receive(m, now)
        if t == "HEARTBEAT":
            fam = modes.detect_autopilot(m.autopilot)
            if fam is None:
                return                      # a GCS or another component on the link
            vc = modes.vehicle_class_from_mav_type(m.type)
            if vc is None:
                return
            if self.ap_sysid is not None and m.get_srcSystem() != self.ap_sysid:
                return                      # another vehicle heard on the link: not ours
            want = self.cfg.vehicles[self.index].sysid
            if want is not None and m.get_srcSystem() != want:
                src = m.get_srcSystem()
                if src not in self._sysid_mismatch_logged:
                    self._sysid_mismatch_logged.add(src)
                    self._event(now, "autopilot_ignored", sysid=src, reason=f"vehicle[{self.index}].sysid is {want}")
                    self._statustext(now, f"FCFCA v{self.id}: autopilot sysid {src} is not {want}", 4)
                return
            if self.family is None:
                self.family, self.vclass, self.ap_sysid = fam, vc, m.get_srcSystem()
                self._event(now, "autopilot_detected", autopilot=fam.value, vehicle=vc.value, sysid=self.ap_sysid)
                self._adopt_sysid(self.ap_sysid, now)
                self._choose_setpoints(m, now)
            self.readiness.receive(m, now)
            self.ap_armed = bool(m.base_mode & modes.MAV_MODE_FLAG_SAFETY_ARMED)
            mode = modes.decode_mode(self.family, self.vclass, m.base_mode, m.custom_mode)
            if mode != self.ap_mode:
                self._event(now, "autopilot_mode", mode=mode.value if mode else None, armed=self.ap_armed)
                self.ap_mode = mode
            self.ap_mode_t = now
            self.ap_last_rx_s = now
        elif t == "GLOBAL_POSITION_INT":
            if self.ap_sysid is not None and m.get_srcSystem() != self.ap_sysid:
                return
            if m.lat == 0 and m.lon == 0:
                return                      # no fix yet (ArduPilot before its EKF has an origin)
            if not fm.on_globe(m.lat, m.lon):
                self._rx_reject(now, "autopilot GLOBAL_POSITION_INT", f"lat/lon {m.lat}/{m.lon} off the globe")
                return
            ned = geodetic_to_ned_m(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, self.cfg.origin)
            vel = np.array([m.vx, m.vy, m.vz], float) * 0.01
            # the two samples' own boot times, not their receipt: a receipt time is the
            # formation clock, which runs on while a starved autopilot is silent (the
            # saturated int16 velocity then made a 1020 m/s missile a 327 m/s one)
            if self.local_vel is not None and abs(m.time_boot_ms * 1e-3 - self.local_vel[0]) <= 0.5:
                # LOCAL_POSITION_NED carries float m/s; GLOBAL_POSITION_INT's int16 cm/s
                # saturate at 327.67 m/s (the paper's missiles fly at ~1000 m/s)
                vel = self.local_vel[1]
            self.time_samples.append((None, int(m.time_boot_ms)))
            t_sample = self.sample_timer.observe(now, m.time_boot_ms * 1e-3)
            self.own = Track(t_sample, np.asarray(ned, float), vel, m.lat, m.lon, m.alt)
            self.local_frame.global_sample(m.time_boot_ms * 1e-3, ned)
            self.ap_last_rx_s = now
            me = self.cfg.vehicles[self.index]
            if self.z_target_m is None and self.local_z_m is not None and (
                    me.altitude_m is not None or self.readiness.ready):
                # the altitude at start is the one the vehicle is ready at (after its take-off)
                alt_target = me.altitude_m if me.altitude_m is not None else m.alt * 1e-3
                self.z_target_m = self.local_z_m + (m.alt * 1e-3 - alt_target)
                self._event(now, "altitude_hold", alt_amsl_m=round(alt_target, 2), z_local_m=round(self.z_target_m, 2))
        elif t == "LOCAL_POSITION_NED":
            if self.ap_sysid is not None and m.get_srcSystem() != self.ap_sysid:
                return
            if not all(math.isfinite(x) for x in (m.z, m.vx, m.vy, m.vz)):
                self._rx_reject(now, "autopilot LOCAL_POSITION_NED", "non-finite z/vx/vy/vz")
                return
            self.local_z_m = float(m.z)
            self.local_vel = (m.time_boot_ms * 1e-3, np.array([m.vx, m.vy, m.vz], float))
            if math.isfinite(m.x) and math.isfinite(m.y):
                self.local_frame.local_sample(m.time_boot_ms * 1e-3, (m.x, m.y, m.z), self.local_vel[1])
        elif t == "SYSTEM_TIME":
            if self.ap_sysid is not None and m.get_srcSystem() == self.ap_sysid:
                self.time_samples.append((int(m.time_unix_usec), int(m.time_boot_ms)))
        elif t == "COMMAND_ACK":
            self._event(now, "autopilot_ack", command=m.command, result=m.result)
        elif t == "STATUSTEXT":
            txt = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            self._event(now, "autopilot_text", text=txt.rstrip("\x00"))

    def _rx_reject(self, now: float, what: str, reason: str) -> None:
        """Count an input with impossible values (dropped, nothing changed); one event
        line per kind a second at most, so a flood cannot fill the log."""
        total = self.rx_rejected[what] = self.rx_rejected.get(what, 0) + 1
        if now - self._rx_rejected_log_t.get(what, -math.inf) >= 1.0:
            self._rx_rejected_log_t[what] = now
            self._event(now, "input_rejected", what=what, reason=reason, total=total)

    def _on_network(self, m, addr, now: float) -> None:
        t = m.get_type()
        if addr not in self._peer_addr and t in ("HEARTBEAT", "FCFCA_FORMATION_COMMAND"):
            if addr not in self.gcs and addr not in self.peer_addrs:
                self.gcs.append(addr)
                self._event(now, "gcs_added", addr=f"{addr[0]}:{addr[1]}")
        if t == "SETUP_SIGNING":
            self._on_setup_signing(m, addr, now)
            return
        x = self.reassembly.feed(fm.decode(m))
        if x is None:
            return                          # not a formation message, or a part of one still incomplete
        if isinstance(x, fm.Rejected):
            self._on_rejected(x, now)
        elif isinstance(x, fm.PeerState):
            self._on_peer_state(x, now)
        elif isinstance(x, fm.FormationCommand):
            self._on_command(x, m, now)
        elif isinstance(x, fm.Plan):
            self._on_plan(x, now)
        elif isinstance(x, fm.Status):
            self._on_peer_status(x, now)
        elif isinstance(x, fm.PlanAck):
            self._on_plan_ack(x, now)

    def _on_rejected(self, x: fm.Rejected, now: float) -> None:
        """A formation message that is not one (see :func:`fcfca_uav.mavlink.formation.decode`):
        dropped; counted and said when it was meant for this formation."""
        if x.name == "FCFCA_FORMATION_COMMAND":
            if x.epoch is not None and x.epoch not in self.commands and x.epoch > self.state.epoch:
                self._event(now, "command_rejected", epoch=x.epoch, reason=x.reason)
                self._statustext(now, f"FCFCA v{self.id} cmd {x.epoch}: {x.reason}"[:50], 4)
            return
        vid = x.vehicle_id
        if vid is not None and (vid == self.id or vid not in self.ids):
            return                          # not another vehicle of the formation
        what = f"{x.name} of vehicle {vid}" if vid is not None else x.name
        self._rx_reject(now, what, x.reason)

    def _on_peer_state(self, x: fm.PeerState, now: float) -> None:
        vid = x.vehicle_id
        if vid == self.id or vid not in self.ids:
            return
        prev = self.peers.get(vid)
        if prev is not None and prev.t_s - PEER_CLOCK_STEP_S < x.t_s <= prev.t_s:
            return                      # reordered or duplicate (far older: its clock stepped back
                                        # onto its autopilot's time, clock.FormationClock)
        self.peer_epoch[vid] = max(self.peer_epoch.get(vid, 0), int(x.epoch))
        ned = geodetic_to_ned_m(x.lat_e7 * 1e-7, x.lon_e7 * 1e-7, x.alt_mm * 1e-3, self.cfg.origin)
        self.peers[vid] = Track(min(x.t_s, now), np.asarray(ned, float), np.array(x.vel_ned_mps, float),
                                x.lat_e7, x.lon_e7, x.alt_mm, x.epoch, int(x.phase), int(x.flags))

    def _on_plan_ack(self, x: fm.PlanAck, now: float) -> None:
        if self.ann is not None and x.epoch == self.ann.epoch and x.digest == self.ann.digest \
                and x.result is fm.AckResult.ACCEPTED and x.vehicle_id in self.ids:
            got = self.acks.setdefault(x.epoch, set())
            if x.vehicle_id not in got:
                got.add(x.vehicle_id)
                self._event(now, "plan_ack", epoch=x.epoch, vehicle=x.vehicle_id)
        elif x.result is not fm.AckResult.ACCEPTED:
            self._event(now, "plan_nack", epoch=x.epoch, vehicle=x.vehicle_id, result=int(x.result))

    # ------------------------------------------------------------------ provisioning
    def _on_setup_signing(self, m, addr, now: float) -> None:
        """SETUP_SIGNING: decided by :func:`provisioning.decide` (policy in its docstring);
        with a key set, only packets that passed the verifier get here (signed with it)."""
        key = bytes(m.secret_key)
        if len(key) != 32:
            self._provisioning_refused(now, addr, f"secret_key of {len(key)} bytes")
            return
        req = prov.Request(key, int(m.initial_timestamp), int(m.target_system), int(m.target_component),
                           from_peer=addr in self._peer_addr, signed_with_current=self.key is not None)
        in_manoeuvre = self.state.phase is not Phase.FORMED or self.pending is not None
        d = prov.decide(req, prov.State(self.accept_provisioning, self.key_file, self.key, self.sysid,
                                        in_manoeuvre))
        if not d.accepted:
            self._provisioning_refused(now, addr, d.refusal.value)
            return
        new = None if d.action is prov.Action.DISABLE else key
        try:
            if self.key_store is None:
                raise OSError("no key store")
            self.key_store(new)
        except OSError as exc:
            self._provisioning_refused(now, addr, f"cannot store the key in {self.key_file}: {exc.strerror or exc}")
            return
        old = self.net_parser.signing
        if old is not None:                 # the counts go on across a key change
            self._rejected_base += old.stats.rejected
            for k, v in vars(old.stats).items():
                self._rejected_base_by[k] = self._rejected_base_by.get(k, 0) + v
        self.key = new
        self.net_parser = Parser(signing=Verifier(new, require_signed=True) if new is not None else None)
        self.net_enc = Encoder(self.sysid, COMPID, signing_key=new, link_id=self.index & 0xFF)
        self.provisioning["accepted"] += 1
        fp = prov.fingerprint(new) if new is not None else None
        self._event(now, "provisioning_accepted", action=d.action.value, by=f"{addr[0]}:{addr[1]}",
                    key_file=self.key_file, key_fingerprint=fp)
        self._statustext(now, f"FCFCA v{self.id}: signing key {d.action.value}", 5)
        self._send_status(now, self._link_ok(now))

    def _provisioning_refused(self, now: float, addr, reason: str) -> None:
        """Counted always; logged at most once a second (a flood must not flood the log)."""
        self.provisioning["refused"] += 1
        if now - self._prov_log_t < 1.0:
            return
        self._prov_log_t = now
        self._event(now, "provisioning_refused", by=f"{addr[0]}:{addr[1]}", reason=reason,
                    total=self.provisioning["refused"])

    def _on_peer_status(self, x: fm.Status, now: float) -> None:
        """Restoration is one formation-wide switch: the first companion whose view says
        ρ <= 1 announces RESTORATION at once (FCFCA_STATUS) and the others on the same
        epoch follow it, so the switch happens within a network latency everywhere
        instead of whenever each companion's own (noisy, delayed) view crosses 1."""
        if x.vehicle_id == self.id or x.vehicle_id not in self.ids:
            return
        self.peer_health[x.vehicle_id] = (now, x.health)
        self.peer_epoch[x.vehicle_id] = max(self.peer_epoch.get(x.vehicle_id, 0), int(x.epoch))
        if (self.state.phase is Phase.TRANSITION and x.epoch == self.state.epoch
                and x.phase is fm.Phase.RESTORATION):
            # the restoration leg begins where the vehicles are now: the next guidance
            # step takes it from the positions it sees (leg_origin_m=None)
            self.state = replace(self.state, phase=Phase.RESTORATION, scale=0.0, leg_origin_m=None)
            self._event(now, "restore", epoch=self.state.epoch, t_s=now, by=x.vehicle_id)
        elif (self.state.phase is Phase.TRANSITION and x.epoch == self.state.epoch
                and x.phase is fm.Phase.TRANSITION and self.state.stage < x.stage < len(self.state.stages_m)):
            # a stage switch is formation-wide in the same way: follow the first
            self._follow_stage(x.stage, x.vehicle_id, now)

    def _on_command(self, x: fm.FormationCommand, m: Message, now: float) -> None:
        e = x.epoch
        if e in self.commands or e <= self.state.epoch:
            return
        cmd: dict = {"epoch": e, "command": int(x.command)}
        if x.command is fm.Command.NEW_CONFIGURATION:
            ids = list(x.vehicle_ids)
            if sorted(ids) != sorted(self.ids):
                self._event(now, "command_rejected", epoch=e,
                            reason=f"vehicle ids {ids} do not match the formation {list(self.ids)}")
                self._statustext(now, f"FCFCA v{self.id} cmd {e}: ids do not match", 4)
                return
            tgt = np.zeros((self.n, 2))
            for row, vid in enumerate(ids):
                tgt[self.ids.index(vid)] = x.targets_m[row]
            cmd["targets_m"] = tgt
        elif x.command is fm.Command.REFORM_WITHOUT:
            k = x.swap[0]
            why = self.lost.refuse_reason(k, self.id)
            if why:
                self._event(now, "command_rejected", epoch=e, reason=f"reform without {k}: {why}")
                self._statustext(now, f"FCFCA v{self.id} cmd {e}: {why}"[:50], 4)
                return
            cmd["reform_without"] = k
        else:
            a, b = x.swap
            if a not in self.ids or b not in self.ids:
                self._event(now, "command_rejected", epoch=e,
                            reason=f"swap {a}<->{b}: not two vehicles of the formation")
                return
            cmd["swap"] = (a, b)
        self.commands[e] = cmd
        self.max_cmd_epoch = max(self.max_cmd_epoch, e)
        kind = ("reform_without" if "reform_without" in cmd else "swap" if "swap" in cmd else "new_configuration")
        self._event(now, "command", epoch=e, command=kind,
                    **{k: cmd[k] for k in ("swap", "targets_m", "reform_without") if k in cmd})
        # relay once to the peers (the GCS's packet to one of them may have been lost);
        # with a key the relay is signed by us, and only a verified command is relayed
        # (a command in parts is relayed whole, re-encoded: its values are float32-exact)
        for msg in fm.to_messages(x):
            self._send_net(now, msg, to=self.peer_addrs)

    def _on_plan(self, x: fm.Plan, now: float) -> None:
        ann = cs.Announcement.from_wire(x)
        held = self.ann
        if held is not None and held.epoch == ann.epoch and held.digest == ann.digest:
            self._ack(now, ann, cs.AckResult.ACCEPTED)       # a repeat: ack again (acks get lost too)
            return
        if held is not None and (ann.epoch < held.epoch or
                                 (ann.epoch == held.epoch and ann.coordinator >= held.coordinator)):
            if ann.epoch < held.epoch:
                self._ack(now, ann, cs.AckResult.OLD_EPOCH)
            return
        if ann.epoch <= self.state.epoch:
            self._ack(now, ann, cs.AckResult.OLD_EPOCH)
            return
        gc, rf = self.lost.config_for(self.gcfg, ann.t_start_s)          # lost peers: grown d_s
        seen_stale = [k for k, vid in enumerate(self.ids) if not self.controlled(vid, now)]   # immovable, as planned
        # with a worker, accepted on the exact check and recomputed off the loop (offloop.py)
        result, st, note = cs.verify(self.state, gc, ann, self.ids, stale=seen_stale,
                                     recompute=self.recomputes is None)
        if self.recomputes is not None and result is cs.AckResult.ACCEPTED and st is not None \
                and not note.startswith("recomputed"):
            self.recomputes.start(self.state, gc, ann, self.ids, now, stale=seen_stale)
        self._event(now, "plan_received", epoch=ann.epoch, coordinator=ann.coordinator,
                    status=ann.status.name.lower(), result=result.name.lower(), note=note,
                    digest=f"{ann.digest:016x}", t_start=round(ann.t_start_s, 3), deltas_m=ann.deltas_m,
                    **_plan_shape(ann))
        self._ack(now, ann, result)
        if result is cs.AckResult.ACCEPTED:
            self.ann = ann
            self.pending = (ann, st) if st is not None else None
            self._pending_rf = rf
            self.acks.setdefault(ann.epoch, set()).add(self.id)

    def _recomputed(self, now: float) -> None:
        """What the recomputations off the loop found (offloop.py): an event each; a
        plan recomputed otherwise is said (it is flown: it passed the exact check)."""
        for name, det in self.recomputes.finished(now):
            self._event(now, name, **det)
            if det["result"] != "identical":
                self._statustext(now, f"FCFCA v{self.id} epoch {det['epoch']}: recompute {det['result']}", 4)

    def _planned(self, now: float) -> None:
        """The coordinator's plan computed off the loop (offloop.py): announced when it
        comes back, unless a plan of its epoch (a lower coordinator's) came first. A
        worker that failed is said, and planning goes on in the loop. The worker is
        started once this companion is the engaged coordinator, before any command."""
        if not self._planner_warmed and self.engage is Engage.ENGAGED and self.coordinator(now) == self.id:
            self._planner_warmed = True
            self.planning.submit(int, 0)        # its process and imports, ahead of the first plan
        got = self.planning.finished()
        if got is None:
            return
        e, ann, st, ev, ctx, cpu_s = got
        if ann is None:
            self._event(now, "planner_failed", epoch=e, reason=ev)
            self.planning = None            # the next tick plans epoch e in the loop
            return
        if (self.ann is not None and self.ann.epoch >= e) or e <= self.state.epoch:
            return
        late = now - ctx["t_start"]
        if late > self.s.plan_lead_s:
            # its snapshot was predicted to a start that is long past: the vehicles have
            # moved on from where the plan begins. Planned again from a fresh snapshot;
            # after PLAN_LATE_TRIES such plans, in the loop (slower ticks, a fresh plan)
            self._late_plans[e] = self._late_plans.get(e, 0) + 1
            self._event(now, "plan_discarded", epoch=e, late_s=round(late, 3), tries=self._late_plans[e],
                        cpu_ms=round(cpu_s * 1e3, 1))
            return
        for name, det in ev:
            self._event(now, name, **det)
        self._pending_rf = ctx["rf"]
        self._event(now, "planned_off_loop", epoch=e, cpu_ms=round(cpu_s * 1e3, 1),
                    late_s=round(max(0.0, now - ctx["t_start"]), 3))
        self._announce(now, e, ann, st, ctx["t_start"], ctx["t0"])

    def _ack(self, now: float, ann: cs.Announcement, result: cs.AckResult) -> None:
        self._send_net(now, fm.to_message(fm.PlanAck(ann.digest, ann.epoch, self.id, result)))

    # ------------------------------------------------------------------ formation view
    def _link_ok(self, now: float) -> bool:
        return self.ap_last_rx_s is not None and now - self.ap_last_rx_s <= self.s.autopilot_timeout_s

    def _fresh_peer(self, vid: int, now: float) -> bool:
        p = self.peers.get(vid)
        return p is not None and now - p.t_s <= self.s.peer_timeout_s

    def controlled(self, vid: int, now: float) -> bool:
        """The vehicle follows the formation: its companion is fresh and streaming
        setpoints (a companion whose autopilot left OFFBOARD, or lost it, is not)."""
        if vid == self.id:
            return self.engage in STREAMING
        p = self.peers.get(vid)
        return p is not None and now - p.t_s <= self.s.peer_timeout_s and bool(p.flags & F.STREAMING)

    def coordinator(self, now: float) -> int:
        """The lowest id among the controlled vehicles (this one included if it is); if
        none is controlled yet, the lowest id among this companion and its fresh peers."""
        ctl = [v for v in self.ids if self.controlled(v, now)]
        if ctl:
            return min(ctl)
        return min([self.id] + [v for v in self.ids if v != self.id and self._fresh_peer(v, now)])

    def positions(self, now: float) -> np.ndarray | None:
        """(n, 2) shared-frame positions at ``now`` (dead-reckoned), or None without our own."""
        own_stale = self.own is not None and now - self.own.t_s > self.s.autopilot_timeout_s
        if own_stale != self._own_stale:
            # frozen or lost position telemetry (samples stop, or repeat one time_boot_ms):
            # no guidance and no setpoints until it moves again -- say so, once
            self._own_stale = own_stale
            if own_stale:
                self._event(now, "autopilot_position_stale", age_s=round(now - self.own.t_s, 3))
                self._statustext(now, f"FCFCA v{self.id}: autopilot position stale, no setpoints", 4)
            else:
                self._event(now, "autopilot_position_fresh")
        if self.own is None or own_stale:
            return None
        q = np.empty((self.n, 2))
        stale = set()
        self._lost_step(now)
        for k, vid in enumerate(self.ids):
            if vid == self.id:
                q[k] = self.own.predict_ne(now)
                continue
            p = self.peers.get(vid)
            if p is None:
                return None                 # never heard of: cannot guide the formation yet
            c = self.lost.center_m(vid, now)      # a lost peer: its obstacle's centre
            q[k] = c if c is not None else p.predict_ne(now, STALE_PREDICT_S)
            if now - p.t_s > self.s.peer_timeout_s:
                stale.add(vid)
        if stale != self.stale_ids:
            for vid in stale - self.stale_ids:
                self._event(now, "peer_stale", vehicle=vid, age_s=round(now - self.peers[vid].t_s, 3),
                            predicted_m=q[self.ids.index(vid)])
                self._statustext(now, f"FCFCA v{self.id}: peer {vid} stale", 4)
            for vid in self.stale_ids - stale:
                self._event(now, "peer_fresh", vehicle=vid)
            self.stale_ids = stale
        return q

    def _lost_step(self, now: float) -> None:
        for name, det in self.lost.update(now, self.peers):
            self._event(now, name, **det)
            if name == "peer_lost":
                self._statustext(now, f"FCFCA v{self.id}: peer {det['vehicle']} lost", 4)

    def anchored_config(self, q: np.ndarray, now: float) -> GuidanceConfig:
        # on the lost vehicles of a flown re-formation (they do not move), else on all
        ref = anchor_offset(q, self.state.active_targets_m, self.lost.anchor_indices())
        return replace(self.gcfg, ref_origin_m=(float(ref[0]), float(ref[1])), ref_t_s=now)

    # ------------------------------------------------------------------ planning
    def _maybe_plan(self, q: np.ndarray, now: float) -> None:
        self._maybe_auto_reform(now)
        e = self.max_cmd_epoch
        if e <= self.state.epoch or (self.ann is not None and self.ann.epoch >= e):
            return
        if self.coordinator(now) != self.id:
            return
        if self.planning is not None and self.planning.pending(e):
            return                          # being planned off the loop (offloop.py)
        cmd = self.commands[e]
        if "reform_without" in cmd:
            if now >= self._reform_retry_t:
                self._plan_reform(q, now, e, cmd["reform_without"])
            return
        if "swap" in cmd:
            a, b = cmd["swap"]
            targets = cs.swap_targets(self.state.targets_m, self.ids, a, b)
        else:
            targets = cmd["targets_m"]
        t_start = now + self.s.plan_lead_s
        cfg = self.anchored_config(q, now)
        x = q - cfg.reference_m(now)
        # predict relative positions to t_start from the velocities over ground
        vel = np.zeros((self.n, 2))
        for k, vid in enumerate(self.ids):
            tr = self.own if vid == self.id else self.peers.get(vid)
            vel[k] = (0.0 if vid in self.lost.lost else tr.vel_ned_mps[:2]) - np.asarray(self.gcfg.ref_velocity_mps)
        x_start = x + vel * self.s.plan_lead_s
        # stale or not under formation control: an obstacle where it is predicted, never moved
        stale = [not self.controlled(vid, now) for vid in self.ids]
        t0 = self.cpu_clock()
        gc, self._pending_rf = self.lost.config_for(self.gcfg, t_start)   # lost peers: grown d_s
        kw = dict(epoch=e, coordinator=self.id, ids=self.ids, positions_m=x_start, targets_m=targets, stale=stale,
                  t_snap_s=now, t_start_s=t_start)
        if self.planning is not None and self._late_plans.get(e, 0) < PLAN_LATE_TRIES:   # announced when it comes back (_planned)
            self.planning.start(self.state, gc, {"t_start": t_start, "rf": self._pending_rf, "t0": t0}, **kw)
            return
        ann, st, ev = cs.compute(self.state, gc, **kw)
        for name, det in ev:
            self._event(now, name, **det)
        self._announce(now, e, ann, st, t_start, t0)

    def _maybe_auto_reform(self, now: float) -> None:
        """``reform_after_s``: the coordinator re-forms without a lost vehicle on its own
        (the epoch one above the newest it knows), once per lost vehicle."""
        k = self.lost.auto_due(now)
        if k is None or self.coordinator(now) != self.id:
            return
        self.lost.auto_done.add(k)
        e = max(self.max_cmd_epoch, self.state.epoch, self.ann.epoch if self.ann is not None else 0) + 1
        self.commands[e] = {"epoch": e, "command": int(fm.Command.REFORM_WITHOUT), "reform_without": k}
        self.max_cmd_epoch = e
        self._event(now, "command", epoch=e, command="reform_without", reform_without=k, by="reform_after_s",
                    age_s=round(now - self.lost.lost[k].last_t_s, 3))

    def _plan_reform(self, q: np.ndarray, now: float, e: int, k: int) -> None:
        """The coordinator's plan of the configuration without the lost vehicle ``k``:
        the others' slots translated clear of its obstacle (in the order of
        :func:`fcfca_uav.core.recovery.reform_candidates`, :data:`REFORM_TRIES` of them
        planned), checked and announced as every plan is."""
        t_start = now + self.s.plan_lead_s
        cfg = self.anchored_config(q, now)
        vel = np.zeros((self.n, 2))
        for j, vid in enumerate(self.ids):
            tr = self.own if vid == self.id else self.peers.get(vid)
            vel[j] = (0.0 if vid in self.lost.lost else tr.vel_ned_mps[:2]) - np.asarray(self.gcfg.ref_velocity_mps)
        x_start = (q - cfg.reference_m(now)) + vel * self.s.plan_lead_s
        stale = [not self.controlled(vid, now) for vid in self.ids]
        why = self.lost.refuse_reason(k, self.id)
        waiting = [v for j, v in enumerate(self.ids) if stale[j] and v not in self.lost.lost]
        if not why and waiting:
            # every other vehicle must be under formation control to be re-formed (a peer
            # stale for a moment on a busy network): wait, re-tried every second
            self._reform_retry_t = now + 1.0
            if not self._reform_waiting_logged:
                self._reform_waiting_logged = True
                self._event(now, "reform_waiting", epoch=e, lost=k, uncontrolled=waiting)
            return
        t0 = self.cpu_clock()
        ann = st = None
        tries, shift = 0, None
        if not why:
            gc, rf = self.lost.config_for(self.gcfg, t_start)
            obst = {self.ids.index(v): cs.f32(x_start)[self.ids.index(v)] for v in rf.lost}
            # the lost vehicles' slots are where they are: the planner may not move them
            slots = np.array(self.state.targets_m, float)
            for j, p in obst.items():
                slots[j] = p
            keep = [j for j in range(self.n) if j not in obst]
            base = replace(self.state, targets_m=slots)
            try:
                # a cruising formation keeps its slots: the circle it leaves behind is no place
                cands = ([(slots, np.zeros(2))] if self.lost.cruising
                         else reform_candidates(slots, obst, gc.params, positions_m=cs.f32(x_start)))
                for tgt, t in cands:
                    tries += 1
                    ann, st, ev = cs.compute(base, gc, epoch=e, coordinator=self.id, ids=self.ids,
                                             positions_m=x_start, targets_m=tgt, stale=stale,
                                             t_snap_s=now, t_start_s=t_start)
                    for name, det in ev:
                        self._event(now, name, **det)
                    shift = t
                    if ann.flown and self.lost.cruising:
                        # the lost vehicle's loiter circle must be behind every leg first
                        pts = np.concatenate([ann.positions_m[keep], ann.targets_m[keep] + ann.deltas_m[keep],
                                              ann.targets_m[keep]])
                        gap = min(ahead_of_disk(pts, x_start[j], rf.radius_m[self.ids[j]],
                                                float(self.gcfg.params.clearance_required_m.max()),
                                                self.gcfg.ref_velocity_mps) for j in obst)
                        if gap <= 0.0:
                            self._reform_retry_t = now + 1.0
                            if not self._reform_waiting_logged:
                                self._reform_waiting_logged = True
                                self._event(now, "reform_waiting", epoch=e, lost=k, behind_m=round(-gap, 1))
                            return
                    if ann.flown or tries >= REFORM_TRIES or self.lost.cruising:
                        break
            except RecoveryError as exc:
                why = str(exc)
            if ann is None and not why:
                why = "no configuration without it clears its obstacle inside the corridor"
            self._pending_rf = rf
        if ann is None:
            ann, st = cs.refused(e, self.id, now, t_start, self.ids, x_start, why), None
        self._event(now, "reform_planned", epoch=e, lost=k, status=ann.status.name.lower(),
                    reason=ann.reason, tries=tries, shift_m=None if shift is None else [round(float(x), 2) for x in shift],
                    targets_m=ann.targets_m, radius_m=None if self._pending_rf is None else self._pending_rf.radius_m)
        self._announce(now, e, ann, st, t_start, t0)

    def _announce(self, now: float, e: int, ann: cs.Announcement, st, t_start: float, t0: float) -> None:
        """The coordinator's plan of epoch ``e`` (computed from ``t0`` on the CPU clock):
        logged, said when it is not flown, held as its own acknowledged plan, broadcast."""
        self._event(now, "plan_announced", epoch=e, status=ann.status.name.lower(), reason=ann.reason,
                    digest=f"{ann.digest:016x}", t_start=round(t_start, 3), deltas_m=ann.deltas_m,
                    snapshot_m=ann.positions_m, compute_ms=round((self.cpu_clock() - t0) * 1e3, 2),
                    **_plan_shape(ann))
        if not ann.flown:
            self._statustext(now, f"FCFCA epoch {e} {ann.status.name.lower()}: {ann.reason}"[:50], 4)
        self.ann = ann
        self.acks[e] = {self.id}
        self.pending = (ann, st) if st is not None else None
        self._broadcast_plan(now)

    def _broadcast_plan(self, now: float) -> None:
        """The announcement: every part of the plan to every peer and ground station."""
        self._plan_msgs = fm.to_messages(self.ann.to_wire())      # one message, or its parts
        for msg in self._plan_msgs:
            self._send_net(now, msg)
        self._last["plan"] = self._last["plan_gcs"] = now

    def _repeat_plan(self, now: float) -> None:
        """The coordinator's copies of its plan until ``PLAN_REPEAT_AFTER_START_S`` after
        its start: every :func:`rates.plan_repeat_s` (by its parts) to the peers that have
        not acknowledged it, once a second to the ground stations (rates.py)."""
        ann = self.ann
        if ann is None or ann.coordinator != self.id or not self._plan_msgs \
                or now > ann.t_start_s + PLAN_REPEAT_AFTER_START_S \
                or now - self._last["plan"] < rates.plan_repeat_s(len(self._plan_msgs)) - 1e-9:
            return
        self._last["plan"] = now
        acked = self.acks.get(ann.epoch, set())
        to = [a for a in self.peer_addrs if self._peer_addr[a] not in acked]
        if now - self._last["plan_gcs"] >= rates.PLAN_GCS_REPEAT_S - 1e-9:
            self._last["plan_gcs"] = now
            to += self.gcs
        if to:
            for msg in self._plan_msgs:
                self._send_net(now, msg, to=to)

    def _adopt(self, now: float) -> None:
        if self.pending is None:
            return
        ann, st = self.pending
        if now < ann.t_start_s:
            return
        self.pending = None
        old = self.state.phase
        self.state = st
        self.lost.started(self._pending_rf, now)
        self._event(now, "plan_started", epoch=ann.epoch, phase=st.phase.value, frm=old.value,
                    late_s=round(now - ann.t_start_s, 3))

    def _follow_stage(self, stage: int, by: int, now: float) -> None:
        """Switch to leg ``stage`` of the plan flown, as peer ``by`` announced (its exact
        check of the rest of the plan passed). The leg begins where the vehicles are at
        the next step (``leg_origin_m=None``); the early-restoration point of the last
        leg is computed from the positions seen now."""
        st = self.state
        q = self.positions(now)
        x = (q - self.anchored_config(q, now).reference_m(now)) if q is not None else st.leg_origin_m
        if x is None:
            return
        nxt = flying_state(self.gcfg, Phase.TRANSITION, x, st.targets_m, st.stages_m[stage] - st.targets_m,
                           st.epoch, st.plan, st.stages_m, stage)
        self.state = replace(nxt, leg_origin_m=None)
        self._event(now, "stage", epoch=st.epoch, stage=stage, t_s=now, by=by)

    # ------------------------------------------------------------------ the tick
    def tick(self, now: float, still_fresh: Callable[[], bool] | None = None, late_s: float = 0.0,
             latency_s: Callable[[], float] | None = None) -> None:
        """One period at formation time ``now``. ``still_fresh()`` is asked right before the
        setpoint is queued; the daemon's loop passes "the clock has not moved on by more
        than one period since ``now``" (the process may have been stopped between reading
        its inputs and sending). ``late_s`` is how late (formation seconds) this tick runs
        against its schedule and ``latency_s()``, asked with it, the formation seconds
        since the inputs were read: beyond ``late_hold_s`` the companion holds
        (:func:`fcfca_uav.companion.failsafe.decide`). Tests that pass time in leave them."""
        self.late_s = late_s
        self._latency = latency_s
        for k, t in self._last.items():
            if t > now:                     # the clock stepped back (clock.MAX_AHEAD_S): due now
                self._last[k] = -math.inf
        if self._engage_t is None:
            self._engage_t = now
        t_in = self.cpu_clock()
        self._tick_no += 1
        if self.recomputes is not None:
            self._recomputed(now)
        if self.planning is not None:
            self._planned(now)
        link_ok = self._link_ok(now)
        if not link_ok and self.ap_last_rx_s is not None and self.engage is not Engage.LOST:
            self._before_loss = self.engage
            self._lost_t = now
            self._link_back_t = None        # a return seen before this loss does not count
            self._fire(Trigger.LINK_LOST, now, reason="no autopilot telemetry", age_s=round(now - self.ap_last_rx_s, 3))
            self._statustext(now, f"FCFCA v{self.id}: autopilot link lost", 3)
        if link_ok and self.engage is Engage.LOST and self._mode_heard_since_loss(now):
            # the mode heard after the link came back decides (the one from before the loss
            # said OFFBOARD while the autopilot's own failsafe had left it: the companion
            # re-engaged for a moment, then released)
            trig = link_back_trigger(self._before_loss, self.ap_mode is modes.FlightMode.OFFBOARD)
            self._fire(trig, now, reason={Trigger.LINK_BACK_NOT_OFFBOARD: "autopilot link back, not offboard"}
                       .get(trig, "autopilot link back"))
            self._statustext(now, f"FCFCA v{self.id}: autopilot link back", 5)
        if rates.due(now, self._last["hb"], 1.0, self.period_s):
            self._last["hb"] = now
            hb = dict(type=mav.MAV_TYPE_ONBOARD_CONTROLLER, autopilot=mav.MAV_AUTOPILOT_INVALID,
                      base_mode=0, custom_mode=0, system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3)
            self._send_ap(now, "HEARTBEAT", **hb)
            self._send_net_named(now, "HEARTBEAT", **hb)
        self._readiness_step(now)
        self._engage_step(now, link_ok)

        q = self.positions(now)
        if q is not None:
            if self._plan_may_start(now):
                self._maybe_plan(q, now)
            self._adopt(now)
            self._repeat_plan(now)
            self._guide(q, now, link_ok, t_in, still_fresh)
        else:
            self.decision = failsafe.decide(
                streaming=self.engage in STREAMING, link_ok=link_ok,
                own_position_fresh=self.own is not None and not self._own_stale,
                formation_known=False, altitude_known=self.local_z_m is not None,
                stale_peers=bool(self.stale_ids), phase=self.state.phase, command_finite=False, inputs_fresh=False)
        if rates.due(now, self._last["state"], 1.0 / self.s.state_rate_hz, self.period_s) \
                and self.own is not None and link_ok:
            self._last["state"] = now
            o = self.own
            self._send_net(now, fm.to_message(fm.PeerState(
                o.t_s, o.lat_e7, o.lon_e7, o.alt_mm, tuple(float(v) for v in o.vel_ned_mps), self.state.epoch,
                self.id, self._phase_code(), self._flags(link_ok))))
        if rates.due(now, self._last["status"], 1.0 / self.s.status_rate_hz, self.period_s):
            self._last["status"] = now
            self._send_status(now, link_ok)

    def _plan_may_start(self, now: float) -> bool:
        """False while a commanded transition of the formed formation waits for every
        controlled vehicle to fly its guidance command (:mod:`fcfca_uav.companion.steady`):
        said once per epoch (``plan_waiting``, STATUSTEXT) and when it goes on (``plan_steady``).
        FCFCA only: the wait keeps the assumption the plan's exact check makes (every
        vehicle flies its command from the snapshot); the flocking-rule baseline has no
        check to keep, and its formed commands are never flown that closely (through the
        companion cores its swap waited for good and never flew)."""
        e = self.max_cmd_epoch
        due = (self.gcfg.algorithm is Algorithm.FCFCA and e > self.state.epoch and not (self.ann is not None and self.ann.epoch >= e)
               and self.state.phase is Phase.FORMED and "reform_without" not in self.commands.get(e, {})
               and self._cmd_mps is not None and self.own is not None and self.coordinator(now) == self.id)
        if not due:
            return True
        vel, cmd, tol = {}, {}, {}
        for k, vid in enumerate(self.ids):
            tr = self.own if vid == self.id else self.peers.get(vid)
            if tr is None or vid in self.lost.lost or not self.controlled(vid, now):
                continue
            vel[vid], cmd[vid] = tr.vel_ned_mps[:2], self._cmd_mps[k]
            tol[vid] = steady.tolerance_mps(self.cfg.vehicles[k].max_accel_mps2, self.s.plan_margin_m)
        off = steady.off_command(vel, cmd, tol)
        if off:
            if self._plan_wait is None or self._plan_wait[0] != e:
                self._plan_wait = (e, now)
                worst = max(off, key=off.get)
                self._event(now, "plan_waiting", epoch=e, off_command_mps={v: round(x, 1) for v, x in off.items()},
                            tolerance_mps={v: round(tol[v], 2) for v in off})
                self._statustext(now, f"FCFCA epoch {e} waits: v{worst} {off[worst]:.0f} m/s off command"[:50], 5)
            return False
        if self._plan_wait is not None and self._plan_wait[0] == e:
            self._event(now, "plan_steady", epoch=e, waited_s=round(now - self._plan_wait[1], 3))
            self._plan_wait = None
        return True

    def _timing(self, now: float) -> dict:
        """The lateness and input-age inputs of :func:`failsafe.decide` at ``now``."""
        # the age of its own position: a starved companion reads everything late, and its
        # own autopilot's telemetry (loopback or serial, 10 Hz and more, no loss) shows
        # it first. A peer state's age is the formation network's latency and loss as
        # well, and is bounded by peer_timeout_s (a stale peer makes everyone hold): with
        # 300 ms latency and 30 % loss a 0.5 s bound on peers held the formation for good
        ages = [now - self.own.t_s] if self.own is not None else []
        holding = any(vid not in self.stale_ids and now - t <= self.s.peer_timeout_s and h
                      for vid, (t, h) in self.peer_health.items())
        late = self.late_s
        if self._latency is not None:
            late = max(late, float(self._latency()))
        age = max(ages, default=0.0)
        raw = fm.HealthFlag(0)
        if not late <= self.s.late_hold_s:
            raw |= fm.HealthFlag.LATE
        if not age <= self.s.input_age_hold_s:
            raw |= fm.HealthFlag.INPUT_STALE
        for f in fm.HealthFlag:
            if raw & f:
                self._health_seen[f] = now
        recent = fm.HealthFlag(0)
        for f, t in self._health_seen.items():
            if 0.0 <= now - t < failsafe.RESUME_S:
                recent |= f
        return dict(late_s=late, input_age_s=age, max_late_s=self.s.late_hold_s,
                    max_input_age_s=self.s.input_age_hold_s, peer_holding=holding, recent_health=recent)

    def _on_health(self, now: float, dec: failsafe.Decision, link_ok: bool) -> None:
        """Say this companion's health: every change as an event and an FCFCA_STATUS at once;
        a STATUSTEXT when it starts holding and when it is on time again, at most one a
        second (a starved loop flaps: the texts follow it with a delay, never flood)."""
        if dec.health != self.health:
            old, self.health = self.health, dec.health
            self._event(now, "health", flags=int(dec.health), names=[f.name.lower() for f in fm.HealthFlag
                                                                    if f & dec.health],
                        was=int(old), reason=dec.reason, late_s=round(self.late_s, 4))
            self._send_status(now, link_ok)
        if now - self._health_text_t < 1.0 or bool(dec.health) == self._health_said:
            return
        self._health_text_t, self._health_said = now, bool(dec.health)
        if dec.health:
            names = "+".join(f.name.lower() for f in fm.HealthFlag if f & dec.health)
            self._statustext(now, f"FCFCA v{self.id}: {names}, holding on path", 4)
        else:
            self._statustext(now, f"FCFCA v{self.id}: on time again, resuming", 5)

    def _phase_code(self) -> fm.Phase:
        return PHASE_CODE[self.state.phase] if self.engage in STREAMING else fm.Phase.IDLE

    def _flags(self, link_ok: bool) -> fm.StateFlag:
        f = F(0)
        if link_ok and not self._own_stale:
            f |= F.AUTOPILOT_OK
        if self.engage in STREAMING:
            f |= F.STREAMING
        if self.ap_mode is modes.FlightMode.OFFBOARD:
            f |= F.OFFBOARD
        if self.ann is not None and self.ann.flown:
            f |= F.PLAN_OK
        if self.stale_ids:
            f |= F.PEER_STALE
        if self.gcfg.algorithm is Algorithm.BASELINE:
            f |= F.BASELINE
        if self.key is not None:
            f |= F.SIGNED
        if self.signing_rejected:
            f |= F.SIGNING_REJECTED
        return f

    def _send_status(self, now: float, link_ok: bool) -> None:
        stale_mask = sum(1 << k for k, v in enumerate(self.ids) if v in self.stale_ids)
        pe = self.ann.epoch if self.ann is not None else 0
        ack_mask = sum(1 << k for k, v in enumerate(self.ids) if v in self.acks.get(pe, set()))
        stage = self.state.stage if self.state.phase is Phase.TRANSITION else 0
        fam = {modes.AutopilotFamily.PX4: mav.MAV_AUTOPILOT_PX4,
               modes.AutopilotFamily.ARDUPILOT: mav.MAV_AUTOPILOT_ARDUPILOTMEGA}.get(self.family, 0)
        md = self.min_distance_m if math.isfinite(self.min_distance_m) else 0.0
        self._send_net(now, fm.to_message(fm.Status(
            now, self.state.epoch, pe, float(md), float(self.state.scale), float(self.loop_dt_ms), self.id,
            self._phase_code(), self._flags(link_ok), fam, stale_mask, ack_mask, self.health, stage=stage)))

    def _readiness_step(self, now: float) -> None:
        """Tick the readiness machine: send what it asks of the autopilot (telemetry
        requests, mode, arm, take-off), log what it says, and say on the formation
        network what a person must see (what it waits for, the autopilot's texts)."""
        for msg in self.readiness.tick(now):
            self._send_ap_msg(now, msg)
        for ev in self.readiness.take_events():
            self._event(ev.t_s, "readiness", kind=ev.kind, text=ev.text, **{
                k: v for k, v in ev.details.items() if k not in ("kind", "text")})
            sev = READINESS_SAID.get(ev.kind)
            if sev is not None:
                self._statustext(now, ev.text.replace("vehicle ", "v", 1), sev)

    def ready(self, link_ok: bool) -> bool:
        """The vehicle is ready to be engaged: its readiness machine says so (telemetry
        at its rate, airborne: taken off by it with ``takeoff_alt_m``, else by someone
        else), the autopilot is armed, has a position and an altitude to hold, a
        setpoint strategy and a local frame, and every peer has been heard."""
        return (link_ok and self.family is not None and self.own is not None and self.ap_armed
                and self.readiness.ready
                and self.z_target_m is not None and len(self.peers) == self.n - 1
                and self.setpoints is not None and self.local_frame.offset_ne_m is not None
                and self.behind_formation() is None)

    def behind_formation(self) -> tuple[int, int] | None:
        """(the newest epoch a peer flies, the peer) when it is newer than every epoch
        this companion knows (flown, pending or announced), else None.

        A companion restarted in flight begins at epoch 0 with its file's slots; the
        formation may fly a newer configuration (or one re-formed without this vehicle),
        so engaging would fly it towards a slot the others no longer keep clear. It does
        not engage: it says so (``behind_formation``, STATUSTEXT) and waits, its vehicle
        in the autopilot's own mode, until it holds a plan of that epoch or newer (the
        next command's plan, which every companion hears and checks)."""
        if not self.peer_epoch:
            return None
        vid, e = max(self.peer_epoch.items(), key=lambda kv: (kv[1], -kv[0]))
        known = max(self.state.epoch, self.ann.epoch if self.ann is not None else 0,
                    self.pending[0].epoch if self.pending is not None else 0)
        return (e, vid) if e > known else None

    def _mode_heard_since_loss(self, now: float) -> bool:
        """Whether the autopilot's mode is known again after a link loss: a HEARTBEAT
        heard after the loss was declared, or :data:`LINK_BACK_MODE_WAIT_S` of telemetry
        without one (the mode is then unknown and taken as not offboard: ``ap_mode`` is
        cleared, the safe side)."""
        if self._link_back_t is None:
            self._link_back_t = now
        if self.ap_mode_t < self._lost_t:
            if now - self._link_back_t < LINK_BACK_MODE_WAIT_S:
                return False
            self.ap_mode = None
        self._link_back_t = None
        return True

    def _engage_step(self, now: float, link_ok: bool) -> None:
        e = self.engage
        if e is Engage.WAITING and now - self._engage_t > WAITING_REPORT_S and not self._waiting_logged:
            self._waiting_logged = True
            missing = [v for v in self.ids if v != self.id and v not in self.peers]
            self._event(now, "waiting", autopilot=self.family.value if self.family else None,
                        armed=self.ap_armed, position=self.own is not None, peers_missing=missing,
                        readiness=self.readiness.state.value, waiting_for=self.readiness.waiting_for(now),
                        setpoints=self.setpoint_error)
        if e is Engage.WAITING and not self._behind_said and (b := self.behind_formation()) is not None:
            self._behind_said = True
            self._event(now, "behind_formation", epoch=self.state.epoch, formation_epoch=b[0], peer=b[1])
            self._statustext(now, f"FCFCA v{self.id}: formation epoch {b[0]}, mine {self.state.epoch}: waiting", 4)
        if e is Engage.WAITING:
            if self.ready(link_ok):
                if self.family is modes.AutopilotFamily.PX4:
                    self._fire(Trigger.READY_PX4, now, autopilot="px4")
                else:
                    self._fire(Trigger.READY_ARDUPILOT, now, autopilot="ardupilot")
        elif e is Engage.WARMUP:
            if now - self._engage_t > self.s.offboard_warmup_s and self.setpoints_sent > 0:
                self._fire(Trigger.WARMED_UP, now, streamed_s=round(now - self._engage_t, 3),
                           setpoints=self.setpoints_sent)
        if self.engage is Engage.REQUESTING:
            if self.ap_mode is modes.FlightMode.OFFBOARD:
                self._fire(Trigger.MODE_SHOWN, now)
            elif now - self._mode_sent_t >= MODE_RETRY_S:
                self._mode_sent_t = now
                p1, p2, p3 = modes.set_mode_params(self.family, self.vclass, modes.FlightMode.OFFBOARD, True)
                self._send_ap(now, "COMMAND_LONG", target_system=self.ap_sysid, target_component=1,
                              command=mav.MAV_CMD_DO_SET_MODE, confirmation=0, param1=p1, param2=p2, param3=p3,
                              param4=0, param5=0, param6=0, param7=0)
                self._event(now, "mode_request",
                            mode="OFFBOARD" if self.family is modes.AutopilotFamily.PX4 else "GUIDED")
        elif self.engage is Engage.ENGAGED and self.ap_mode is not modes.FlightMode.OFFBOARD:
            self._fire(Trigger.MODE_LEFT, now, mode=self.ap_mode.value if self.ap_mode else None)
            self._statustext(now, f"FCFCA v{self.id}: autopilot left offboard", 4)

    def _guide(self, q: np.ndarray, now: float, link_ok: bool, t_in: float, still_fresh=None) -> None:
        q = self.lost.virtualize(q, self.state.active_targets_m)     # a cruising re-formation: see lost.py
        cfg = self.anchored_config(q, now)
        v_ref = self._reference_velocity()
        cruise = np.asarray(self.gcfg.ref_velocity_mps, float)
        if not np.array_equal(v_ref, cruise):
            # far from cruise (the turn back from the autopilots' loiter): the formation
            # turns together at one pace (turning.py)
            cfg = replace(cfg, ref_velocity_mps=(float(v_ref[0]), float(v_ref[1])))
            if not self._turning:
                self._event(now, "formation_turning", mean_off_mps=round(float(np.hypot(*(self._mean_vel - cruise))), 1))
        elif self._turning:
            self._event(now, "formation_turned")
        self._turning = not np.array_equal(v_ref, cruise)
        out = step(self.state, cfg, q, now, self.period_s)
        self.state = out.state
        for name, det in out.events:
            self._event(now, name, **det)
            if name == "stage":
                # the next leg begins where the vehicles are at the next step, on every
                # companion alike (a follower's switch takes it from there too)
                self.state = replace(self.state, leg_origin_m=None)
            if name in ("restore", "formed", "stage"):
                self._send_status(now, link_ok)
        d = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=-1)
        d[np.eye(self.n, dtype=bool)] = np.inf
        self.min_distance_m = min(self.min_distance_m, float(d.min()))
        # the command as the cruise reference would give it: the steady-formation wait
        # (steady.py) judges the vehicles against the cruise, not against a turn
        self._cmd_mps = np.array(out.velocity_cmd_mps, float) + (cruise - v_ref)
        v = out.velocity_cmd_mps[self.index]
        # the link is back and the mode not heard yet (failsafe.py): hold on the path
        link_back = (self.engage is Engage.LOST and link_ok and self._before_loss is Engage.ENGAGED
                     and self.ap_mode is modes.FlightMode.OFFBOARD)
        streaming = self.engage in STREAMING or link_back
        dec = failsafe.decide(
            streaming=streaming, link_ok=link_ok, own_position_fresh=True, formation_known=True,
            altitude_known=self.local_z_m is not None, phase=self.state.phase,
            stale_peers=bool(self.lost.holds_for(self.stale_ids, self.peers, now)),
            command_finite=bool(np.all(np.isfinite(v))),
            inputs_fresh=still_fresh is None or not (streaming and link_ok and self.local_z_m is not None)
            or bool(still_fresh()), link_back_unconfirmed=link_back, **self._timing(now))
        self.decision = dec
        # said at every change, and again when a hold goes on for another reason (a peer
        # that was holding is now stale): the log says why the formation holds
        if dec.hold is not None and (dec.hold != self._holding
                                     or (dec.hold and (int(dec.health), frozenset(self.stale_ids)) != self._hold_why)):
            self._holding = dec.hold
            self._hold_why = (int(dec.health), frozenset(self.stale_ids)) if dec.hold else None
            self._event(now, "hold" if dec.hold else "hold_released", epoch=self.state.epoch,
                        phase=self.state.phase.value, stale=sorted(self.stale_ids),
                        lost=sorted(self.lost.lost), reason=dec.reason)
            if dec.hold and not dec.health:
                self._statustext(now, f"FCFCA v{self.id}: {dec.reason}, holding"[:50], 4)
        self._on_health(now, dec, link_ok)
        if dec.action is failsafe.Action.SKIP:
            self._event(now, "setpoint_skipped", reason=dec.reason)
            return
        if not dec.sends:
            return
        if dec.action is failsafe.Action.HOLD:
            # the hold on the checked path: the path point moves on with the formation's
            # reference velocity (no motion relative to the formation; a multirotor with
            # zero reference velocity holds the point), so the setpoint is safe even if it
            # is the last one the vehicle ever gets
            v = v_ref
            self.hold_periods += 1
        pos = self.path.advance(now, self.own.predict_ne(now), v)
        if self.emit_setpoint(now, pos, v):
            self.loop_dt_ms = (self.cpu_clock() - t_in) * 1e3
            self.latencies_ms.append(self.loop_dt_ms)

    def _reference_velocity(self) -> np.ndarray:
        """The formation law's reference velocity this period (:mod:`turning`): the
        cruise velocity, or in the formed phase, while the mean velocity of the vehicles
        known and not lost is far from it, that mean moved towards it by one step."""
        cruise = np.asarray(self.gcfg.ref_velocity_mps, float)
        if self.state.phase is not Phase.FORMED or self.gcfg.algorithm is not Algorithm.FCFCA:
            return cruise
        vel = [tr.vel_ned_mps[:2] for vid in self.ids
               if (tr := self.own if vid == self.id else self.peers.get(vid)) is not None
               and vid not in self.lost.lost]
        if len(vel) < self.n - len(self.lost.lost) or not vel:
            return cruise
        self._mean_vel = np.mean(np.asarray(vel, float), axis=0)
        tol = min(steady.tolerance_mps(v.max_accel_mps2, self.s.plan_margin_m) for v in self.cfg.vehicles)
        if not self._turning:
            tol *= turning.START_FACTOR          # begins far off cruise, ends within the tolerance
        return turning.reference_velocity_ne(
            self._mean_vel, cruise, accel_mps2=min(self.gcfg.max_accel_mps2), tol_mps=tol,
            min_speed_mps=max(self.gcfg.min_speed_mps), max_speed_mps=min(self.gcfg.max_speed_mps))

    def _adopt_sysid(self, sysid: int, now: float) -> None:
        """Send under the vehicle's sysid from now on (compid 191 stays)."""
        if sysid == self.sysid:
            return
        self._event(now, "sysid", frm=self.sysid, to=sysid, compid=COMPID)
        self.sysid = sysid
        self.ap_enc = Encoder(sysid, COMPID, signing_key=self.ap_key, link_id=self.index & 0xFF)
        self.net_enc = Encoder(sysid, COMPID, signing_key=self.key, link_id=self.index & 0xFF)

    # ------------------------------------------------------------------ setpoints
    def _choose_setpoints(self, hb, now: float) -> None:
        """The setpoint strategy of the autopilot this HEARTBEAT names (unless one was
        given); one that cannot fit (a fixed wing without a minimum speed) is said, and
        nothing is ever streamed."""
        if self._setpoints_given:
            return
        me = self.cfg.vehicles[self.index]
        try:
            self.setpoints = emission.strategy_for_vehicle(
                hb.autopilot, hb.type, max_speed_mps=me.max_speed_mps, min_speed_mps=me.min_speed_mps,
                max_accel_mps2=me.max_accel_mps2, max_climb_mps=MAX_CLIMB_MPS, target_system=self.ap_sysid,
                vehicle=f"vehicle {self.id}")
        except sp.SetpointError as exc:
            self.setpoint_error = str(exc)
            self._event(now, "setpoint_strategy_error", reason=self.setpoint_error)
            self._statustext(now, f"FCFCA v{self.id}: no setpoints: {exc}", 3)
            return
        self._event(now, "setpoint_strategy", strategy=self.setpoints.name)

    def emit_setpoint(self, now: float, path_pos_ne_m, vel_ne_mps) -> bool:
        """The one emission point: this vehicle at ``path_pos_ne_m`` (formation frame,
        north/east m: the point on the checked path) flying ``vel_ne_mps`` (m/s over
        ground), at the altitude it holds, as this autopilot's strategy says it. A
        guidance command and a hold on the checked path both come through here.
        False (nothing sent) while the autopilot's local frame or altitude is unknown."""
        if self.setpoints is None or self.z_target_m is None or self.local_z_m is None:
            return False
        local_ne = self.local_frame.to_local_ne(path_pos_ne_m)
        if local_ne is None:
            return False
        vz = float(np.clip(self.s.altitude_gain * (self.z_target_m - self.local_z_m), -MAX_CLIMB_MPS, MAX_CLIMB_MPS))
        v = np.asarray(vel_ne_mps, float)
        lp, lv = self.local_frame.local_pos_ned_m, self.local_frame.local_vel_ned_mps
        alt_amsl = self.own.alt_mm * 1e-3 if self.own is not None else 0.0
        desired = sp.Desired(np.array([float(v[0]), float(v[1]), vz]),
                             np.array([float(local_ne[0]), float(local_ne[1]), float(self.z_target_m)]))
        vehicle = sp.VehicleState(lp, lv, origin_alt_amsl_m=alt_amsl + float(lp[2]))
        for msg in self.setpoints.commands(now, desired, vehicle):
            self._send_ap_msg(now, msg)
        self.setpoints_sent += 1
        if self.path.clamped > self._path_clamp_logged and (self._path_clamp_logged == 0
                                                             or self.path.clamped % 100 == 0):
            self._event(now, "path_point_clamped", times=self.path.clamped, max_lead_m=self.path.max_lead_m)
            self._path_clamp_logged = self.path.clamped
        return True

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict:
        """The "stopped" event's details: what this companion did over its life."""
        lat = np.asarray(self.latencies_ms, float)
        latency = ({"n": int(lat.size), "median_ms": round(float(np.median(lat)), 3),
                    "p99_ms": round(float(np.percentile(lat, 99)), 3), "max_ms": round(float(lat.max()), 3)}
                   if lat.size else {"n": 0})
        return dict(setpoints=self.setpoints_sent, hold_periods=self.hold_periods,
                    min_distance_m=round(self.min_distance_m, 2) if math.isfinite(self.min_distance_m) else None,
                    loop_latency=latency,
                    signing=(vars(self.net_parser.signing.stats) if self.net_parser.signing is not None else "off"),
                    provisioning=self.provisioning,
                    autopilot_signing=(vars(self.ap_parser.signing.stats)
                                       if self.ap_parser.signing is not None else "off"))
