"""The companion daemon: one process per UAV, one single-threaded loop.

Every period (``rate_hz`` on the formation clock) the loop reads what arrived on the
autopilot link and the formation network, runs the core guidance step for the whole
formation on the freshest positions, and sends **this** vehicle's velocity command to
its autopilot. A setpoint is only ever sent right after it was computed from inputs
younger than the timeouts: if the loop stalls, or the process dies, the stream stops
and the autopilot's own offboard-loss failsafe takes over (never stale setpoints).

Pieces:

* :class:`Engage` -- the offboard procedure as a table (PX4: stream > ``offboard_warmup_s``
  then DO_SET_MODE OFFBOARD; ArduPilot: DO_SET_MODE GUIDED, then stream; all three axes
  are given as velocities, the vertical one holding the altitude).
* the shared frame: positions from GLOBAL_POSITION_INT against the one formation origin
  of the configuration; the formation reference point is anchored every step at the
  mean offset ``mean(q_i - a_i)`` and moves at the cruise velocity (relative paths,
  which are what the forecast checks, do not depend on the anchor).
* :mod:`fcfca_uav.companion.consensus` -- one plan for everyone.
* logs: a tlog of every MAVLink packet in and out on both links (flushed per record) and
  a readable event log (one line per event).
"""

from __future__ import annotations

import json
import logging
import math
import select
import sys
import time
from collections import deque
from dataclasses import dataclass, replace
from enum import Enum
from typing import TextIO

import numpy as np

from fcfca_uav.core.guidance import Algorithm, GuidanceConfig, Phase, initial_state, step
from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink.codec import Encoder, Parser, mav
from fcfca_uav.mavlink.signing import Verifier
from fcfca_uav.mavlink.frames import geodetic_to_ned_m
from fcfca_uav.mavlink.tlog import TlogWriter, packet_length

from . import consensus as cs
from . import provisioning as prov
from .clock import Clock, SampleTimer
from .config import CompanionConfig
from .links import AutopilotLink, FormationNetwork

log = logging.getLogger("fcfca_uav.companion")

COMPID = 191                   # MAV_COMP_ID_ONBOARD_COMPUTER
VELOCITY_ONLY_MASK = 0x0DC7    # use vx, vy, vz; ignore position, acceleration, yaw, yaw rate
PLAN_REPEAT_S = 0.1
PLAN_REPEAT_AFTER_START_S = 2.0
MODE_RETRY_S = 1.0
MAX_CLIMB_MPS = 3.0
# A silent peer is dead-reckoned from its last state for at most this long, then held
# there: with its stream stopped its autopilot's own failsafe stops it (PX4 after
# COM_OF_LOSS_T = 1 s, ArduPilot after GUID_TIMEOUT = 3 s). Extrapolated without a bound,
# the formation chased the ghost and flew into the stopped vehicle (docs/faults.md).
STALE_PREDICT_S = 3.0

# the dialect's enums (fcfca.xml) are the one source of these numbers
PHASE_CODE = {Phase.FORMED: mav.FCFCA_PHASE_FORMED, Phase.FORECAST: mav.FCFCA_PHASE_FORECAST,
              Phase.TRANSITION: mav.FCFCA_PHASE_TRANSITION, Phase.RESTORATION: mav.FCFCA_PHASE_RESTORATION}
PHASE_IDLE = mav.FCFCA_PHASE_IDLE
FLAG_AUTOPILOT_OK = mav.FCFCA_FLAG_AUTOPILOT_OK
FLAG_STREAMING = mav.FCFCA_FLAG_STREAMING
FLAG_OFFBOARD = mav.FCFCA_FLAG_OFFBOARD
FLAG_PLAN_OK = mav.FCFCA_FLAG_PLAN_OK
FLAG_PEER_STALE = mav.FCFCA_FLAG_PEER_STALE
FLAG_BASELINE = mav.FCFCA_FLAG_BASELINE
FLAG_SIGNED = mav.FCFCA_FLAG_SIGNED
FLAG_SIGNING_REJECTED = mav.FCFCA_FLAG_SIGNING_REJECTED


class Engage(str, Enum):
    WAITING = "waiting"          # no usable autopilot yet (heartbeat, position, armed)
    WARMUP = "warmup"            # PX4: streaming before asking for OFFBOARD
    REQUESTING = "requesting"    # DO_SET_MODE sent, waiting for the heartbeat to show it
    ENGAGED = "engaged"          # autopilot in OFFBOARD / GUIDED, flying our setpoints
    RELEASED = "released"        # the autopilot left OFFBOARD (pilot, failsafe): we stop
    LOST = "lost"                # autopilot link lost


ENGAGE_TRANSITIONS: dict[Engage, frozenset[Engage]] = {
    Engage.WAITING: frozenset({Engage.WARMUP, Engage.REQUESTING, Engage.LOST}),
    Engage.WARMUP: frozenset({Engage.REQUESTING, Engage.LOST}),
    Engage.REQUESTING: frozenset({Engage.ENGAGED, Engage.LOST}),
    Engage.ENGAGED: frozenset({Engage.RELEASED, Engage.LOST}),
    Engage.RELEASED: frozenset({Engage.LOST}),
    Engage.LOST: frozenset({Engage.WAITING, Engage.ENGAGED, Engage.RELEASED}),
}
STREAMING = frozenset({Engage.WARMUP, Engage.REQUESTING, Engage.ENGAGED})


class EngageError(RuntimeError):
    pass


class StartupError(RuntimeError):
    """The daemon cannot start (endpoint unreachable...); the message names it."""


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
    phase: int = PHASE_IDLE
    flags: int = 0

    def predict_ne(self, t_s: float, horizon_s: float = math.inf) -> np.ndarray:
        return self.pos_ned_m[:2] + self.vel_ned_mps[:2] * min(max(0.0, t_s - self.t_s), horizon_s)


class EventLog:
    """One readable line per event: ``t=<formation s> id=<vehicle> <event> <json>``."""

    def __init__(self, f: TextIO | None, vehicle_id: int) -> None:
        self._f = f
        self.vehicle_id = vehicle_id

    def write(self, _t_s: float, _event: str, /, **details) -> None:
        line = f"t={_t_s:.3f} id={self.vehicle_id} {_event} {json.dumps(details, default=_jsonable)}"
        log.info(line)
        if self._f is not None:
            self._f.write(line + "\n")
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


def _on_globe(lat_e7: int, lon_e7: int) -> bool:
    return -900_000_000 <= lat_e7 <= 900_000_000 and -1_800_000_000 <= lon_e7 <= 1_800_000_000


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return np.round(o, 3).tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Enum):
        return o.value
    return str(o)


class Companion:
    """The daemon for vehicle ``vehicle_id`` of the formation in ``cfg``."""

    def __init__(self, cfg: CompanionConfig, vehicle_id: int, autopilot_url: str, *,
                 clock: Clock | None = None, tlog: TlogWriter | None = None,
                 events: EventLog | None = None, net_loss: float = 0.0, net_seed: int = 0,
                 extra_gcs: tuple[tuple[str, int], ...] = (), key: bytes | None = None,
                 key_file: str | None = None, accept_provisioning: bool = False,
                 autopilot_key: bytes | None = None) -> None:
        self.cfg = cfg
        self.id = vehicle_id
        self.index = cfg.index_of(vehicle_id)
        self.ids = cfg.ids
        self.n = len(self.ids)
        s = cfg.companion
        self.s = s
        self.clock = clock or Clock(s.time_scale)
        self.period_s = 1.0 / s.rate_hz
        self.tlog = tlog
        self.events = events or EventLog(None, vehicle_id)
        self.gcfg = GuidanceConfig(
            params=cfg.formation.params,
            max_speed_mps=tuple(v.max_speed_mps for v in cfg.vehicles),
            min_speed_mps=tuple(v.min_speed_mps for v in cfg.vehicles),
            max_accel_mps2=tuple(v.max_accel_mps2 for v in cfg.vehicles),
            ref_velocity_mps=s.cruise_velocity_mps, algorithm=s.algorithm)
        self.state = initial_state(cfg.initial_slots_m)
        # Our own MAVLink system id: 200 + the vehicle's index in the file. Not the
        # autopilot's sysid: sitl_harness (like a MAVLink router) drops packets that
        # carry its own sysid as loops.
        self.sysid = 200 + self.index
        me = cfg.vehicles[self.index]
        host = cfg.network.host
        peers = [(host, v.network_port) for v in cfg.vehicles if v.id != vehicle_id]
        self._peer_addr = {(host, v.network_port): v.id for v in cfg.vehicles}
        self.ap = AutopilotLink(autopilot_url)
        try:
            self.net = FormationNetwork(host, me.network_port, peers,
                                        list(cfg.network.gcs) + list(extra_gcs), net_loss, net_seed,
                                        f"vehicle {vehicle_id}")
        except Exception:
            self.ap.close()
            raise
        # The autopilot link stays as the autopilot is configured (unsigned here);
        # with a formation key every packet on the formation network and to the
        # ground station is signed, and only signed ones are accepted there.
        self.key = key
        # ``autopilot_key``: the autopilot was provisioned (SETUP_SIGNING); sign our
        # setpoints and accept only its signed packets on that link.
        self.ap_key = autopilot_key
        self.ap_parser = Parser(signing=Verifier(autopilot_key, require_signed=True)
                                if autopilot_key is not None else None)
        self.net_parser = Parser(signing=Verifier(key, require_signed=True) if key is not None else None)
        self.ap_enc = Encoder(self.sysid, COMPID, signing_key=autopilot_key, link_id=self.index & 0xFF)
        # SETUP_SIGNING from a ground station (provisioning.py has the policy)
        self.key_file = key_file
        self.accept_provisioning = accept_provisioning
        self.provisioning = {"accepted": 0, "refused": 0}
        self._rejected_base = 0             # counted by verifiers a key change replaced
        self._rejected_base_by: dict[str, int] = {}
        self._prov_log_t = -math.inf
        self.net_enc = Encoder(self.sysid, COMPID, signing_key=key, link_id=self.index & 0xFF)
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
        self._engage_t = self.clock.now_s()
        self._waiting_logged = False
        self._before_loss = Engage.WAITING
        self._mode_sent_t = -math.inf
        # formation
        self.peers: dict[int, Track] = {}
        self.commands: dict[int, dict] = {}        # epoch -> decoded command
        self.max_cmd_epoch = 0
        self.ann: cs.Announcement | None = None    # newest plan held (received or own)
        self.pending: tuple[cs.Announcement, object] | None = None
        self.acks: dict[int, set[int]] = {}
        self._last = {"hb": -math.inf, "state": -math.inf, "status": -math.inf, "plan": -math.inf}
        self.min_distance_m = math.inf
        self.loop_dt_ms = 0.0
        self.latencies_ms: deque[float] = deque(maxlen=200_000)
        self.setpoints_sent = 0
        self.stale_ids: set[int] = set()
        self._stop = False
        self._tick_no = 0
        self._holding = False                     # a peer is stale during a transition: hold
        self._own_stale = False                   # our autopilot's position stopped updating

    # ------------------------------------------------------------------ I/O helpers
    def _log_packets(self, data: bytes) -> None:
        if self.tlog is None:
            return
        t_us = int(self.clock.wall_s() * 1e6)
        off = 0
        while off < len(data):
            n = packet_length(data, off)
            if n is None or off + n > len(data):
                break
            self.tlog.write(data[off:off + n], t_us)
            off += n

    def _send_ap(self, name: str, **fields) -> None:
        data = self.ap_enc.message(name, now_unix_s=self.clock.wall_s() if self.ap_key is not None else None,
                                   **fields)
        if self.ap.send(data):
            self._log_packets(data)

    def _send_net(self, name: str, addr=None, **fields) -> None:
        data = self.net_enc.message(name, now_unix_s=self.clock.wall_s() if self.key is not None else None,
                                    **fields)
        if addr is None:
            self.net.send_all(data)
        else:
            self.net.send_to(data, addr)
        self._log_packets(data)

    def _statustext(self, text: str, severity: int = 6) -> None:
        self._send_net("STATUSTEXT", severity=severity, text=text[:50].encode(), id=0, chunk_seq=0)

    def _set_engage(self, new: Engage, now: float, **why) -> None:
        if new is self.engage:
            return
        if new not in ENGAGE_TRANSITIONS[self.engage]:
            raise EngageError(f"engage {self.engage.value} -> {new.value} is not allowed")
        self.events.write(now, "engage", frm=self.engage.value, to=new.value, **why)
        self.engage = new
        self._engage_t = now
        self._send_status(now, link_ok=new is not Engage.LOST)     # report every change at once
        if new is Engage.ENGAGED:
            print(f"FCFCA_COMPANION_ENGAGED id={self.id} mode={self.ap_mode.value if self.ap_mode else '?'}",
                  flush=True)

    # ------------------------------------------------------------------ receive
    def _receive(self, now: float) -> None:
        for data in self.ap.receive():
            self._log_packets(data)
            msgs = self.ap_parser.feed(data) if self.ap.stream else self.ap_parser.feed_datagram(
                data, self.clock.wall_s() if self.ap_key is not None else None)
            for m in msgs:
                self._on_autopilot(m, now)
        for data, addr in self.net.receive():
            self._log_packets(data)
            if self.key is None:
                msgs = self.net_parser.feed_datagram(data)
            else:
                before = self.net_parser.stats.signing_rejected
                vst = self.net_parser.signing.stats
                counts = (vst.unsigned, vst.bad_signature, vst.replayed, vst.stale, vst.malformed)
                msgs = self.net_parser.feed_datagram(data, self.clock.wall_s())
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
            for m in msgs:
                self._on_network(m, addr, now)
        if self.key is not None:
            self._log_rejections(now)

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
        self.events.write(now, "signing_rejected", last_from=self._rejected_from, total=n, **by)

    def _on_autopilot(self, m, now: float) -> None:
        t = m.get_type()
        if t == "HEARTBEAT":
            fam = modes.detect_autopilot(m.autopilot)
            if fam is None:
                return                      # a GCS or another component on the link
            vc = modes.vehicle_class_from_mav_type(m.type)
            if vc is None:
                return
            if self.ap_sysid is not None and m.get_srcSystem() != self.ap_sysid:
                return                      # another vehicle heard on the link: not ours
            if self.family is None:
                self.family, self.vclass, self.ap_sysid = fam, vc, m.get_srcSystem()
                self.events.write(now, "autopilot_detected", autopilot=fam.value, vehicle=vc.value,
                                  sysid=self.ap_sysid)
            self.ap_armed = bool(m.base_mode & modes.MAV_MODE_FLAG_SAFETY_ARMED)
            mode = modes.decode_mode(self.family, self.vclass, m.base_mode, m.custom_mode)
            if mode != self.ap_mode:
                self.events.write(now, "autopilot_mode", mode=mode.value if mode else None, armed=self.ap_armed)
                self.ap_mode = mode
            self.ap_last_rx_s = now
        elif t == "GLOBAL_POSITION_INT":
            if self.ap_sysid is not None and m.get_srcSystem() != self.ap_sysid:
                return
            if m.lat == 0 and m.lon == 0:
                return                      # no fix yet (ArduPilot before its EKF has an origin)
            if not _on_globe(m.lat, m.lon):
                self._rx_reject(now, "autopilot GLOBAL_POSITION_INT", f"lat/lon {m.lat}/{m.lon} off the globe")
                return
            ned = geodetic_to_ned_m(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, self.cfg.origin)
            vel = np.array([m.vx, m.vy, m.vz], float) * 0.01
            if self.local_vel is not None and now - self.local_vel[0] <= 0.5:
                # LOCAL_POSITION_NED carries float m/s; GLOBAL_POSITION_INT's int16 cm/s
                # saturate at 327.67 m/s (the paper's missiles fly at ~1000 m/s)
                vel = self.local_vel[1]
            t_sample = self.sample_timer.observe(now, m.time_boot_ms * 1e-3)
            self.own = Track(t_sample, np.asarray(ned, float), vel, m.lat, m.lon, m.alt)
            self.ap_last_rx_s = now
            me = self.cfg.vehicles[self.index]
            if self.z_target_m is None and self.local_z_m is not None:
                alt_target = me.altitude_m if me.altitude_m is not None else m.alt * 1e-3
                self.z_target_m = self.local_z_m + (m.alt * 1e-3 - alt_target)
                self.events.write(now, "altitude_hold", alt_amsl_m=round(alt_target, 2),
                                  z_local_m=round(self.z_target_m, 2))
        elif t == "LOCAL_POSITION_NED":
            if self.ap_sysid is not None and m.get_srcSystem() != self.ap_sysid:
                return
            if not all(math.isfinite(x) for x in (m.z, m.vx, m.vy, m.vz)):
                self._rx_reject(now, "autopilot LOCAL_POSITION_NED", "non-finite z/vx/vy/vz")
                return
            self.local_z_m = float(m.z)
            self.local_vel = (now, np.array([m.vx, m.vy, m.vz], float))
        elif t == "COMMAND_ACK":
            self.events.write(now, "autopilot_ack", command=m.command, result=m.result)
        elif t == "STATUSTEXT":
            txt = m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace")
            self.events.write(now, "autopilot_text", text=txt.rstrip("\x00"))

    def _rx_reject(self, now: float, what: str, reason: str) -> None:
        """Count an input with impossible values (dropped, nothing changed); one event
        line per kind a second at most, so a flood cannot fill the log."""
        total = self.rx_rejected[what] = self.rx_rejected.get(what, 0) + 1
        if now - self._rx_rejected_log_t.get(what, -math.inf) >= 1.0:
            self._rx_rejected_log_t[what] = now
            self.events.write(now, "input_rejected", what=what, reason=reason, total=total)

    def _on_network(self, m, addr, now: float) -> None:
        t = m.get_type()
        if addr not in self._peer_addr and t in ("HEARTBEAT", "FCFCA_FORMATION_COMMAND"):
            if self.net.add_gcs(addr):
                self.events.write(now, "gcs_added", addr=f"{addr[0]}:{addr[1]}")
        if t == "FCFCA_PEER_STATE":
            vid = m.vehicle_id
            if vid == self.id or vid not in self.ids:
                return
            t_s = m.time_usec * 1e-6
            prev = self.peers.get(vid)
            if prev is not None and t_s <= prev.t_s:
                return                      # reordered or duplicate
            if not _on_globe(m.lat, m.lon) or not all(math.isfinite(x) for x in (m.vn, m.ve, m.vd)):
                self._rx_reject(now, f"FCFCA_PEER_STATE of vehicle {vid}",
                                f"lat/lon {m.lat}/{m.lon}, velocity {m.vn}/{m.ve}/{m.vd}: not a state")
                return
            ned = geodetic_to_ned_m(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, self.cfg.origin)
            self.peers[vid] = Track(min(t_s, now), np.asarray(ned, float), np.array([m.vn, m.ve, m.vd], float),
                                    m.lat, m.lon, m.alt, m.epoch, m.phase, m.flags)
        elif t == "FCFCA_FORMATION_COMMAND":
            self._on_command(m, now)
        elif t == "FCFCA_PLAN":
            self._on_plan(m, now)
        elif t == "FCFCA_STATUS":
            self._on_peer_status(m, now)
        elif t == "SETUP_SIGNING":
            self._on_setup_signing(m, addr, now)
        elif t == "FCFCA_PLAN_ACK":
            if self.ann is not None and m.epoch == self.ann.epoch and m.digest == self.ann.digest \
                    and m.result == cs.AckResult.ACCEPTED and m.vehicle_id in self.ids:
                got = self.acks.setdefault(m.epoch, set())
                if m.vehicle_id not in got:
                    got.add(m.vehicle_id)
                    self.events.write(now, "plan_ack", epoch=m.epoch, vehicle=m.vehicle_id)
            elif m.result != cs.AckResult.ACCEPTED:
                self.events.write(now, "plan_nack", epoch=m.epoch, vehicle=m.vehicle_id, result=m.result)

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
        try:
            if d.action is prov.Action.DISABLE:
                prov.remove_key_file(self.key_file)
            else:
                prov.write_key_file(self.key_file, key)
        except OSError as exc:
            self._provisioning_refused(now, addr, f"cannot store the key in {self.key_file}: {exc.strerror or exc}")
            return
        new = None if d.action is prov.Action.DISABLE else key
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
        self.events.write(now, "provisioning_accepted", action=d.action.value, by=f"{addr[0]}:{addr[1]}",
                          key_file=self.key_file, key_fingerprint=fp)
        log.warning("vehicle %s: formation signing key %s by %s:%s (key file %s, fingerprint %s)", self.id,
                    {"set": "provisioned", "rotate": "rotated", "disable": "REMOVED"}[d.action.value],
                    addr[0], addr[1], self.key_file, fp)
        if new is None:
            print(f"WARNING: formation network is UNAUTHENTICATED (signing disabled by SETUP_SIGNING from "
                  f"{addr[0]}:{addr[1]}): any host on the network can command vehicle {self.id}",
                  file=sys.stderr, flush=True)
        self._statustext(f"FCFCA v{self.id}: signing key {d.action.value}", 5)
        self._send_status(now, self.ap_last_rx_s is not None
                          and now - self.ap_last_rx_s <= self.s.autopilot_timeout_s)

    def _provisioning_refused(self, now: float, addr, reason: str) -> None:
        """Counted always; logged at most once a second (a flood must not flood the log)."""
        self.provisioning["refused"] += 1
        if now - self._prov_log_t < 1.0:
            return
        self._prov_log_t = now
        self.events.write(now, "provisioning_refused", by=f"{addr[0]}:{addr[1]}", reason=reason,
                          total=self.provisioning["refused"])
        log.warning("vehicle %s: SETUP_SIGNING from %s:%s refused: %s", self.id, addr[0], addr[1], reason)

    def _on_peer_status(self, m, now: float) -> None:
        """Restoration is one formation-wide switch: the first companion whose view says
        ρ <= 1 announces RESTORATION at once (FCFCA_STATUS) and the others on the same
        epoch follow it, so the switch happens within a network latency everywhere
        instead of whenever each companion's own (noisy, delayed) view crosses 1."""
        if m.vehicle_id == self.id or m.vehicle_id not in self.ids:
            return
        if (self.state.phase is Phase.TRANSITION and m.epoch == self.state.epoch
                and m.phase == PHASE_CODE[Phase.RESTORATION]):
            # the restoration leg begins where the vehicles are now: the next guidance
            # step takes it from the positions it sees (leg_origin_m=None)
            self.state = replace(self.state, phase=Phase.RESTORATION, scale=0.0, leg_origin_m=None)
            self.events.write(now, "restore", epoch=self.state.epoch, t_s=now, by=int(m.vehicle_id))

    def _on_command(self, m, now: float) -> None:
        e = int(m.epoch)
        if e in self.commands or e <= self.state.epoch:
            return
        cmd: dict = {"epoch": e, "command": int(m.command)}
        if m.command == mav.FCFCA_COMMAND_NEW_CONFIGURATION:
            ids = list(m.vehicle_ids[:m.count])
            if sorted(ids) != sorted(self.ids):
                self.events.write(now, "command_rejected", epoch=e,
                                  reason=f"vehicle ids {ids} do not match the formation {list(self.ids)}")
                self._statustext(f"FCFCA v{self.id} cmd {e}: ids do not match", 4)
                return
            tgt = np.zeros((self.n, 2))
            for row, vid in enumerate(ids):
                tgt[self.ids.index(vid)] = (m.target_n[row], m.target_e[row])
            if not np.all(np.isfinite(tgt)):
                bad = [vid for vid in ids if not np.all(np.isfinite(tgt[self.ids.index(vid)]))]
                self.events.write(now, "command_rejected", epoch=e, reason=f"non-finite targets for vehicles {bad}")
                self._statustext(f"FCFCA v{self.id} cmd {e}: non-finite targets", 4)
                return
            cmd["targets_m"] = tgt
        elif m.command == mav.FCFCA_COMMAND_SWAP:
            if m.swap_a not in self.ids or m.swap_b not in self.ids or m.swap_a == m.swap_b:
                self.events.write(now, "command_rejected", epoch=e,
                                  reason=f"swap {m.swap_a}<->{m.swap_b}: not two vehicles of the formation")
                return
            cmd["swap"] = (int(m.swap_a), int(m.swap_b))
        else:
            self.events.write(now, "command_rejected", epoch=e, reason=f"unknown command {m.command}")
            return
        self.commands[e] = cmd
        self.max_cmd_epoch = max(self.max_cmd_epoch, e)
        self.events.write(now, "command", epoch=e, command=("swap" if "swap" in cmd else "new_configuration"),
                          **({"swap": cmd["swap"]} if "swap" in cmd else {"targets_m": cmd["targets_m"]}))
        # relay once to the peers (the GCS's packet to one of them may have been lost);
        # with a key the relay is signed by us, and only a verified command is relayed
        data = self.net_enc.encode(m, now_unix_s=self.clock.wall_s() if self.key is not None else None)
        for addr in self.net.peers:
            self.net.send_to(data, addr)
        self._log_packets(data)

    def _on_plan(self, m, now: float) -> None:
        n = m.count
        ann = cs.Announcement(
            int(m.epoch), int(m.coordinator), m.t_snap_usec * 1e-6, m.t_start_usec * 1e-6,
            cs.PlanStatus(m.status) if m.status in (0, 1, 2, 3) else cs.PlanStatus.REFUSED,
            tuple(m.vehicle_ids[:n]),
            np.stack([np.asarray(m.pos_n[:n], float), np.asarray(m.pos_e[:n], float)], axis=1),
            np.stack([np.asarray(m.target_n[:n], float), np.asarray(m.target_e[:n], float)], axis=1),
            np.stack([np.asarray(m.delta_n[:n], float), np.asarray(m.delta_e[:n], float)], axis=1),
            int(m.digest))
        held = self.ann
        if held is not None and held.epoch == ann.epoch and held.digest == ann.digest:
            self._ack(ann, cs.AckResult.ACCEPTED)       # a repeat: ack again (acks get lost too)
            return
        if held is not None and (ann.epoch < held.epoch or
                                 (ann.epoch == held.epoch and ann.coordinator >= held.coordinator)):
            if ann.epoch < held.epoch:
                self._ack(ann, cs.AckResult.OLD_EPOCH)
            return
        if ann.epoch <= self.state.epoch:
            self._ack(ann, cs.AckResult.OLD_EPOCH)
            return
        result, st, note = cs.verify(self.state, self.gcfg, ann, self.ids)
        self.events.write(now, "plan_received", epoch=ann.epoch, coordinator=ann.coordinator,
                          status=ann.status.name.lower(), result=result.name.lower(), note=note,
                          digest=f"{ann.digest:016x}", t_start=round(ann.t_start_s, 3),
                          deltas_m=ann.deltas_m)
        self._ack(ann, result)
        if result is cs.AckResult.ACCEPTED:
            self.ann = ann
            self.pending = (ann, st) if st is not None else None
            self.acks.setdefault(ann.epoch, set()).add(self.id)

    def _ack(self, ann: cs.Announcement, result: cs.AckResult) -> None:
        self._send_net("FCFCA_PLAN_ACK", digest=ann.digest, epoch=ann.epoch, vehicle_id=self.id,
                       result=int(result))

    # ------------------------------------------------------------------ formation view
    def _fresh_peer(self, vid: int, now: float) -> bool:
        p = self.peers.get(vid)
        return p is not None and now - p.t_s <= self.s.peer_timeout_s

    def controlled(self, vid: int, now: float) -> bool:
        """The vehicle follows the formation: its companion is fresh and streaming
        setpoints (a companion whose autopilot left OFFBOARD, or lost it, is not)."""
        if vid == self.id:
            return self.engage in STREAMING
        p = self.peers.get(vid)
        return p is not None and now - p.t_s <= self.s.peer_timeout_s and bool(p.flags & FLAG_STREAMING)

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
                self.events.write(now, "autopilot_position_stale", age_s=round(now - self.own.t_s, 3))
                self._statustext(f"FCFCA v{self.id}: autopilot position stale, no setpoints", 4)
            else:
                self.events.write(now, "autopilot_position_fresh")
        if self.own is None or own_stale:
            return None
        q = np.empty((self.n, 2))
        stale = set()
        for k, vid in enumerate(self.ids):
            if vid == self.id:
                q[k] = self.own.predict_ne(now)
                continue
            p = self.peers.get(vid)
            if p is None:
                return None                 # never heard of: cannot guide the formation yet
            q[k] = p.predict_ne(now, STALE_PREDICT_S)
            if now - p.t_s > self.s.peer_timeout_s:
                stale.add(vid)
        if stale != self.stale_ids:
            for vid in stale - self.stale_ids:
                self.events.write(now, "peer_stale", vehicle=vid, age_s=round(now - self.peers[vid].t_s, 3),
                                  predicted_m=q[self.ids.index(vid)])
                self._statustext(f"FCFCA v{self.id}: peer {vid} stale", 4)
            for vid in self.stale_ids - stale:
                self.events.write(now, "peer_fresh", vehicle=vid)
            self.stale_ids = stale
        return q

    def anchored_config(self, q: np.ndarray, now: float) -> GuidanceConfig:
        ref = np.mean(q - self.state.active_targets_m, axis=0)
        return replace(self.gcfg, ref_origin_m=(float(ref[0]), float(ref[1])), ref_t_s=now)

    # ------------------------------------------------------------------ planning
    def _maybe_plan(self, q: np.ndarray, now: float) -> None:
        e = self.max_cmd_epoch
        if e <= self.state.epoch or (self.ann is not None and self.ann.epoch >= e):
            return
        if self.coordinator(now) != self.id:
            return
        cmd = self.commands[e]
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
            vel[k] = tr.vel_ned_mps[:2] - np.asarray(self.gcfg.ref_velocity_mps)
        x_start = x + vel * self.s.plan_lead_s
        # stale or not under formation control: an obstacle where it is predicted, never moved
        stale = [not self.controlled(vid, now) for vid in self.ids]
        t0 = time.perf_counter()
        ann, st, ev = cs.compute(self.state, self.gcfg, epoch=e, coordinator=self.id, ids=self.ids,
                                 positions_m=x_start, targets_m=targets, stale=stale,
                                 t_snap_s=now, t_start_s=t_start)
        for name, det in ev:
            self.events.write(now, name, **det)
        self.events.write(now, "plan_announced", epoch=e, status=ann.status.name.lower(), reason=ann.reason,
                          digest=f"{ann.digest:016x}", t_start=round(t_start, 3), deltas_m=ann.deltas_m,
                          snapshot_m=ann.positions_m, compute_ms=round((time.perf_counter() - t0) * 1e3, 2))
        if not ann.flown:
            self._statustext(f"FCFCA epoch {e} {ann.status.name.lower()}: {ann.reason}"[:50], 4)
        self.ann = ann
        self.acks[e] = {self.id}
        self.pending = (ann, st) if st is not None else None
        self._broadcast_plan(now)

    def _broadcast_plan(self, now: float) -> None:
        a = self.ann
        n = self.n
        pad = lambda v: [float(x) for x in v] + [0.0] * (8 - n)  # noqa: E731
        self._send_net("FCFCA_PLAN", t_snap_usec=self.clock.usec(a.t_snap_s), t_start_usec=self.clock.usec(a.t_start_s),
                       digest=a.digest, epoch=a.epoch,
                       pos_n=pad(a.positions_m[:, 0]), pos_e=pad(a.positions_m[:, 1]),
                       target_n=pad(a.targets_m[:, 0]), target_e=pad(a.targets_m[:, 1]),
                       delta_n=pad(a.deltas_m[:, 0]), delta_e=pad(a.deltas_m[:, 1]),
                       coordinator=a.coordinator, status=int(a.status), count=n,
                       vehicle_ids=list(a.ids) + [0] * (8 - n))
        self._last["plan"] = now

    def _adopt(self, now: float) -> None:
        if self.pending is None:
            return
        ann, st = self.pending
        if now < ann.t_start_s:
            return
        self.pending = None
        old = self.state.phase
        self.state = st
        self.events.write(now, "plan_started", epoch=ann.epoch, phase=st.phase.value, frm=old.value,
                          late_s=round(now - ann.t_start_s, 3))

    # ------------------------------------------------------------------ the tick
    def tick(self, now: float, still_fresh=None) -> None:
        """One period at formation time ``now``. ``still_fresh()`` is asked right before the
        setpoint goes out; the loop passes "the clock has not moved on by more than one
        period since ``now``" (the process may have been stopped between reading its
        inputs and sending). Tests that pass time in leave it None."""
        t_in = time.perf_counter()
        self._tick_no += 1
        link_ok = self.ap_last_rx_s is not None and now - self.ap_last_rx_s <= self.s.autopilot_timeout_s
        if not link_ok and self.ap_last_rx_s is not None and self.engage is not Engage.LOST:
            self._before_loss = self.engage
            self._set_engage(Engage.LOST, now, reason="no autopilot telemetry",
                             age_s=round(now - self.ap_last_rx_s, 3))
            self._statustext(f"FCFCA v{self.id}: autopilot link lost", 3)
        if link_ok and self.engage is Engage.LOST:
            if self._before_loss is Engage.WAITING:
                self._set_engage(Engage.WAITING, now, reason="autopilot link back")
            elif self.ap_mode is modes.FlightMode.OFFBOARD:
                self._set_engage(Engage.ENGAGED, now, reason="autopilot link back")
            else:
                self._set_engage(Engage.RELEASED, now, reason="autopilot link back, not offboard")
            self._statustext(f"FCFCA v{self.id}: autopilot link back", 5)
        if now - self._last["hb"] >= 1.0:
            self._last["hb"] = now
            hb = dict(type=mav.MAV_TYPE_ONBOARD_CONTROLLER, autopilot=mav.MAV_AUTOPILOT_INVALID,
                      base_mode=0, custom_mode=0, system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3)
            self._send_ap("HEARTBEAT", **hb)
            self._send_net("HEARTBEAT", **hb)
        self._engage_step(now, link_ok)

        q = self.positions(now)
        if q is not None:
            self._maybe_plan(q, now)
            self._adopt(now)
            if self.ann is not None and self.ann.coordinator == self.id and \
                    now - self._last["plan"] >= PLAN_REPEAT_S and \
                    now <= self.ann.t_start_s + PLAN_REPEAT_AFTER_START_S:
                self._broadcast_plan(now)
            self._guide(q, now, link_ok, t_in, still_fresh)
        if now - self._last["state"] >= 1.0 / self.s.state_rate_hz - 1e-9 and self.own is not None and link_ok:
            self._last["state"] = now
            o = self.own
            self._send_net("FCFCA_PEER_STATE", time_usec=self.clock.usec(o.t_s), lat=o.lat_e7, lon=o.lon_e7,
                           alt=o.alt_mm, vn=float(o.vel_ned_mps[0]), ve=float(o.vel_ned_mps[1]),
                           vd=float(o.vel_ned_mps[2]), epoch=self.state.epoch, vehicle_id=self.id,
                           phase=self._phase_code(), flags=self._flags(link_ok))
        if now - self._last["status"] >= 1.0 / self.s.status_rate_hz - 1e-9:
            self._last["status"] = now
            self._send_status(now, link_ok)

    def _phase_code(self) -> int:
        return PHASE_CODE[self.state.phase] if self.engage in STREAMING else PHASE_IDLE

    def _flags(self, link_ok: bool) -> int:
        f = FLAG_AUTOPILOT_OK if link_ok and not self._own_stale else 0
        f |= FLAG_STREAMING if self.engage in STREAMING else 0
        f |= FLAG_OFFBOARD if self.ap_mode is modes.FlightMode.OFFBOARD else 0
        f |= FLAG_PLAN_OK if self.ann is not None and self.ann.flown else 0
        f |= FLAG_PEER_STALE if self.stale_ids else 0
        f |= FLAG_BASELINE if self.s.algorithm is Algorithm.BASELINE else 0
        f |= FLAG_SIGNED if self.key is not None else 0
        f |= FLAG_SIGNING_REJECTED if self.signing_rejected else 0
        return f

    def _send_status(self, now: float, link_ok: bool) -> None:
        stale_mask = sum(1 << k for k, v in enumerate(self.ids) if v in self.stale_ids)
        pe = self.ann.epoch if self.ann is not None else 0
        ack_mask = sum(1 << k for k, v in enumerate(self.ids) if v in self.acks.get(pe, set()))
        fam = {modes.AutopilotFamily.PX4: mav.MAV_AUTOPILOT_PX4,
               modes.AutopilotFamily.ARDUPILOT: mav.MAV_AUTOPILOT_ARDUPILOTMEGA}.get(self.family, 0)
        md = self.min_distance_m if math.isfinite(self.min_distance_m) else 0.0
        self._send_net("FCFCA_STATUS", time_usec=self.clock.usec(now), epoch=self.state.epoch, plan_epoch=pe,
                       min_distance_m=float(md), scale=float(self.state.scale), loop_dt_ms=float(self.loop_dt_ms),
                       vehicle_id=self.id, phase=self._phase_code(), flags=self._flags(link_ok),
                       autopilot=fam, stale_mask=stale_mask, ack_mask=ack_mask)

    def _engage_step(self, now: float, link_ok: bool) -> None:
        e = self.engage
        if e is Engage.WAITING and now - self._engage_t > 5.0 and not self._waiting_logged:
            self._waiting_logged = True
            missing = [v for v in self.ids if v != self.id and v not in self.peers]
            self.events.write(now, "waiting", autopilot=self.family.value if self.family else None,
                              armed=self.ap_armed, position=self.own is not None, peers_missing=missing)
        if e is Engage.WAITING:
            if link_ok and self.family is not None and self.own is not None and self.ap_armed \
                    and self.z_target_m is not None and len(self.peers) == self.n - 1:
                if self.family is modes.AutopilotFamily.PX4:
                    self._set_engage(Engage.WARMUP, now, autopilot="px4")
                else:
                    self._set_engage(Engage.REQUESTING, now, autopilot="ardupilot")
        elif e is Engage.WARMUP:
            if now - self._engage_t > self.s.offboard_warmup_s and self.setpoints_sent > 0:
                self._set_engage(Engage.REQUESTING, now, streamed_s=round(now - self._engage_t, 3),
                                 setpoints=self.setpoints_sent)
        if self.engage is Engage.REQUESTING:
            if self.ap_mode is modes.FlightMode.OFFBOARD:
                self._set_engage(Engage.ENGAGED, now)
            elif now - self._mode_sent_t >= MODE_RETRY_S:
                self._mode_sent_t = now
                p1, p2, p3 = modes.set_mode_params(self.family, self.vclass, modes.FlightMode.OFFBOARD, True)
                self._send_ap("COMMAND_LONG", target_system=self.ap_sysid, target_component=1,
                              command=mav.MAV_CMD_DO_SET_MODE, confirmation=0, param1=p1, param2=p2, param3=p3,
                              param4=0, param5=0, param6=0, param7=0)
                self.events.write(now, "mode_request", mode="OFFBOARD" if self.family is modes.AutopilotFamily.PX4
                                  else "GUIDED")
        elif self.engage is Engage.ENGAGED and self.ap_mode is not modes.FlightMode.OFFBOARD:
            self._set_engage(Engage.RELEASED, now, mode=self.ap_mode.value if self.ap_mode else None)
            self._statustext(f"FCFCA v{self.id}: autopilot left offboard", 4)

    def _guide(self, q: np.ndarray, now: float, link_ok: bool, t_in: float, still_fresh=None) -> None:
        cfg = self.anchored_config(q, now)
        out = step(self.state, cfg, q, now, self.period_s)
        self.state = out.state
        for name, det in out.events:
            self.events.write(now, name, **det)
            if name in ("restore", "formed"):
                self._send_status(now, link_ok)
        d = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=-1)
        d[np.eye(self.n, dtype=bool)] = np.inf
        dmin = float(d.min())
        self.min_distance_m = min(self.min_distance_m, dmin)
        if self.engage not in STREAMING or not link_ok or self.local_z_m is None:
            return
        v = out.velocity_cmd_mps[self.index]
        # A peer that goes stale mid-transition has stopped on its own failsafe somewhere on
        # its path, where the others' remaining legs were checked against a vehicle that
        # moves on: flying on hit it (docs/faults.md). While a peer is stale during a
        # transition or restoration, every companion that sees it holds (the reference
        # velocity: no relative motion), and goes on along the same relative paths when
        # it is fresh again.
        hold = bool(self.stale_ids) and self.state.phase in (Phase.TRANSITION, Phase.RESTORATION)
        if hold != self._holding:
            self._holding = hold
            self.events.write(now, "hold" if hold else "hold_released", epoch=self.state.epoch,
                              phase=self.state.phase.value, stale=sorted(self.stale_ids))
            if hold:
                self._statustext(f"FCFCA v{self.id}: peer stale mid-plan, holding", 4)
        if hold:
            v = np.asarray(self.gcfg.ref_velocity_mps, float)
        vz = float(np.clip(self.s.altitude_gain * (self.z_target_m - self.local_z_m), -MAX_CLIMB_MPS, MAX_CLIMB_MPS))
        if not np.all(np.isfinite(v)):
            self.events.write(now, "setpoint_skipped", reason="non-finite command")
            return
        if still_fresh is not None and not still_fresh():
            self.events.write(now, "setpoint_skipped", reason="inputs older than one period (loop stalled)")
            return
        self._send_ap("SET_POSITION_TARGET_LOCAL_NED", time_boot_ms=int(now * 1000) & 0xFFFFFFFF,
                      target_system=self.ap_sysid, target_component=1, coordinate_frame=mav.MAV_FRAME_LOCAL_NED,
                      type_mask=VELOCITY_ONLY_MASK, x=0.0, y=0.0, z=0.0, vx=float(v[0]), vy=float(v[1]), vz=vz,
                      afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)
        self.setpoints_sent += 1
        self.loop_dt_ms = (time.perf_counter() - t_in) * 1e3
        self.latencies_ms.append(self.loop_dt_ms)

    # ------------------------------------------------------------------ run
    def stop(self) -> None:
        self._stop = True

    def wait_for_autopilot(self, timeout_wall_s: float) -> None:
        """Send heartbeats until the autopilot's HEARTBEAT arrives; StartupError names the URL."""
        deadline = time.monotonic() + timeout_wall_s
        last_hb = -math.inf
        while self.family is None and not self._stop:
            if time.monotonic() - last_hb >= 0.5:
                last_hb = time.monotonic()
                self._send_ap("HEARTBEAT", type=mav.MAV_TYPE_ONBOARD_CONTROLLER, autopilot=mav.MAV_AUTOPILOT_INVALID,
                              base_mode=0, custom_mode=0, system_status=mav.MAV_STATE_BOOT, mavlink_version=3)
            if time.monotonic() > deadline:
                raise StartupError(f"vehicle {self.id}: no PX4 or ArduPilot HEARTBEAT from the autopilot at "
                                   f"{self.ap.url.text} within {timeout_wall_s:g} s")
            select.select([self.ap, self.net], [], [], 0.05)
            self._receive(self.clock.now_s())

    def run(self) -> None:
        """The loop, until :meth:`stop` (signal handler) is called."""
        period_wall = self.clock.to_wall_s(self.period_s)
        next_tick = time.monotonic()
        while not self._stop:
            timeout = max(0.0, next_tick - time.monotonic())
            try:
                select.select([self.ap, self.net], [], [], timeout)
            except InterruptedError:
                pass
            now = self.clock.now_s()
            self._receive(now)
            mono = time.monotonic()
            if mono >= next_tick:
                late = mono - next_tick
                if late > 2 * period_wall:
                    self.events.write(now, "loop_stall", late_ms=round(late * 1e3, 1))
                    next_tick = mono
                self.tick(now, still_fresh=lambda: self.clock.now_s() - now <= self.period_s)
                next_tick += period_wall

    def close(self, now: float | None = None) -> None:
        lat = np.asarray(self.latencies_ms, float)
        latency = ({"n": int(lat.size), "median_ms": round(float(np.median(lat)), 3),
                    "p99_ms": round(float(np.percentile(lat, 99)), 3), "max_ms": round(float(lat.max()), 3)}
                   if lat.size else {"n": 0})
        self.events.write(self.clock.now_s() if now is None else now, "stopped",
                          setpoints=self.setpoints_sent, min_distance_m=round(self.min_distance_m, 2)
                          if math.isfinite(self.min_distance_m) else None, loop_latency=latency,
                          signing=(vars(self.net_parser.signing.stats) if self.net_parser.signing is not None
                                   else "off"), provisioning=self.provisioning,
                          autopilot_signing=(vars(self.ap_parser.signing.stats)
                                             if self.ap_parser.signing is not None else "off"))
        self.ap.close()
        self.net.close()
        if self.tlog is not None:
            self.tlog.close()
        self.events.close()
