"""The live view's model: every vehicle of the formation, every pair, every alert.

Pure: no sockets, no clock. :meth:`FleetModel.ingest` takes one decoded MAVLink
message, the source it came from and the time it arrived (``now_s``, seconds since
the Unix epoch, the tlog timebase, so a replay feeds the very same numbers);
:meth:`FleetModel.snapshot` turns the state into plain values for the view and for
``--json``.

Which messages count:

* a *vehicle* is a (sysid, compid 1) whose HEARTBEAT is not a ground station
  (``MAV_TYPE_GCS``) nor an onboard controller; other senders (MAVProxy, scripts,
  companions) are listed as peers;
* positions come from GLOBAL_POSITION_INT only (each vehicle's LOCAL_POSITION_NED has
  its own origin, so relative positions must come from global positions); a fix of
  exactly lat = lon = 0 is "no fix yet" (ArduPilot sends it before its EKF has an
  origin) and is ignored;
* pair distances are horizontal, in metres, on the WGS-84 tangent plane at the
  model's origin (the first fix seen): the paper's formation is planar.

Companions (the fcfca dialect: FCFCA_STATUS, FCFCA_PEER_STATE, FCFCA_PLAN,
FCFCA_PLAN_ACK) are keyed by their formation vehicle id and tied to a vehicle row by
position; the row then shows its phase (formed / forecast / transition / restoration /
idle) and its answer to the latest plan.

Alerts (:class:`AlertKind`): a pair closer than d_s (both fixes fresh), a vehicle
whose heartbeat is older than ``stale_s``, a link silent for ``link_timeout_s``, and a
duplicate sysid: one (sysid, compid 1) heartbeating from two source addresses on one
link, or from two links with positions more than ``duplicate_distance_m`` apart.
One vehicle heard over two links (a radio and a companion's forward) is normal and is
not an alert as long as both report the same position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from fcfca_uav.mavlink import formation
from fcfca_uav.mavlink.codec import Message, mav
from fcfca_uav.mavlink.frames import GeoPoint, geodetic_to_ned_m_many
from fcfca_uav.mavlink.modes import (
    AutopilotFamily, VehicleClass, decode_mode, detect_autopilot, mode_name,
    vehicle_class_from_mav_type,
)

__all__ = [
    "AlertKind", "Alert", "ModelConfig", "ModelConfigError", "VehicleState", "PairState",
    "Snapshot", "FleetModel", "Source", "horizontal_distances_m",
]

_NOT_VEHICLE_TYPES = frozenset({int(mav.MAV_TYPE_GCS), int(mav.MAV_TYPE_ONBOARD_CONTROLLER)})
AUTOPILOT_COMPID = 1


#: The formation messages the model keeps.
_MODEL_KINDS = frozenset({"FCFCA_PLAN", "FCFCA_PLAN_STAGE", "FCFCA_STATUS", "FCFCA_PEER_STATE", "FCFCA_PLAN_ACK"})


def _name(v) -> str:
    """The shown name of a formation enum value ("old epoch", "restoration")."""
    return v.name.lower().replace("_", " ")


#: Where a message came from: (link name, "host:port" of the sender).
Source = tuple[str, str]


class ModelConfigError(ValueError):
    """Impossible model configuration; the message names the key."""


@dataclass(frozen=True)
class ModelConfig:
    """Thresholds of the live view. Every value in SI units, named with its unit.

    ``d_s_m`` is the pair safe distance d_s (scalar, every pair); ``formed_radius_m``
    is k_c·σ_ij for the ‖c_ij − q_ij‖ column, None when no formation is loaded.
    """

    d_s_m: float = 26.0
    stale_s: float = 3.0
    link_timeout_s: float = 5.0
    duplicate_distance_m: float = 5.0
    duplicate_window_s: float = 1.0

    def __post_init__(self) -> None:
        for key in ("d_s_m", "stale_s", "link_timeout_s", "duplicate_distance_m", "duplicate_window_s"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ModelConfigError(f"{key}: must be a finite number > 0, got {v!r}")
            object.__setattr__(self, key, float(v))


class AlertKind(str, Enum):
    BREACH = "breach"
    STALE = "stale"
    LINK_LOST = "link_lost"
    DUPLICATE_SYSID = "duplicate_sysid"
    SIGNING_REJECTED = "signing_rejected"
    #: a companion holds on its checked path: it runs late or an input of it is old
    #: (FCFCA_STATUS health, FCFCA_HEALTH_FLAGS)
    COMPANION_HOLDING = "companion_holding"


@dataclass(frozen=True)
class Alert:
    kind: AlertKind
    subject: str  # "1-2" for a pair, "1" for a vehicle, the link's name for a link
    message: str

    def as_dict(self) -> dict[str, str]:
        return {"kind": self.kind.value, "subject": self.subject, "message": self.message}


@dataclass
class _SeqTally:
    last: int | None = None
    received: int = 0
    lost: int = 0

    def see(self, seq: int) -> None:
        if self.last is not None:
            gap = (seq - self.last - 1) & 0xFF
            # a gap above 128 is a reorder or a restart of the sender, not loss
            if gap < 128:
                self.lost += gap
        self.last = seq
        self.received += 1


@dataclass
class VehicleState:
    """Everything the view shows about one vehicle. Mutable: the model's own record."""

    sysid: int
    mav_type: int | None = None
    autopilot: int | None = None
    family: AutopilotFamily | None = None
    vehicle_class: VehicleClass | None = None
    mode: str = "?"
    armed: bool = False
    system_status: int | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None
    relative_alt_m: float | None = None
    vel_ned_mps: tuple[float, float, float] | None = None
    heading_deg: float | None = None
    last_heartbeat_s: float | None = None
    last_position_s: float | None = None
    last_message_s: float | None = None
    first_seen_s: float | None = None
    fcfca_state: str | None = None
    plan_ack: str | None = None
    formation_id: int | None = None
    epoch: int | None = None
    messages: int = 0
    sources: dict[Source, float] = field(default_factory=dict)  # source -> last heartbeat
    source_positions: dict[Source, tuple[float, float, float, float]] = field(default_factory=dict)
    seq: dict[tuple[int, Source], _SeqTally] = field(default_factory=dict)

    @property
    def speed_mps(self) -> float | None:
        if self.vel_ned_mps is None:
            return None
        return math.hypot(self.vel_ned_mps[0], self.vel_ned_mps[1])

    @property
    def packet_loss(self) -> float:
        """Fraction of this vehicle's packets missing, from MAVLink sequence gaps."""
        rec = sum(t.received for t in self.seq.values())
        lost = sum(t.lost for t in self.seq.values())
        return 0.0 if rec + lost == 0 else lost / (rec + lost)

    @property
    def type_name(self) -> str:
        if self.vehicle_class is not None:
            return self.vehicle_class.value
        return "?" if self.mav_type is None else f"type {self.mav_type}"

    @property
    def autopilot_name(self) -> str:
        if self.family is not None:
            return self.family.value
        return "?" if self.autopilot is None else f"autopilot {self.autopilot}"


@dataclass(frozen=True)
class PairState:
    a: int
    b: int
    horizontal_m: float
    vertical_m: float
    d_s_m: float
    breach: bool
    fresh: bool

    def as_dict(self) -> dict[str, Any]:
        return {"a": self.a, "b": self.b, "horizontal_m": round(self.horizontal_m, 3),
                "vertical_m": round(self.vertical_m, 3), "d_s_m": self.d_s_m,
                "breach": self.breach, "fresh": self.fresh}


@dataclass(frozen=True)
class Snapshot:
    """Plain values of the whole view at ``t_s``."""

    t_s: float
    vehicles: tuple[dict[str, Any], ...]
    pairs: tuple[PairState, ...]
    alerts: tuple[Alert, ...]
    links: tuple[dict[str, Any], ...]
    peers: tuple[dict[str, Any], ...]
    bad_packets: int
    companions: tuple[dict[str, Any], ...] = ()
    plan: dict[str, Any] | None = None       # the newest plan heard (plan_record)

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": round(self.t_s, 3), "vehicles": list(self.vehicles),
                "pairs": [p.as_dict() for p in self.pairs],
                "alerts": [a.as_dict() for a in self.alerts],
                "links": list(self.links), "peers": list(self.peers),
                "bad_packets": self.bad_packets, "companions": list(self.companions), "plan": self.plan}

    def vehicle(self, sysid: int) -> dict[str, Any]:
        for v in self.vehicles:
            if v["sysid"] == sysid:
                return v
        raise KeyError(f"no vehicle with sysid {sysid} in the view")

    def pair(self, a: int, b: int) -> PairState:
        a, b = min(a, b), max(a, b)
        for p in self.pairs:
            if (p.a, p.b) == (a, b):
                return p
        raise KeyError(f"no pair {a}-{b} in the view")


def horizontal_distances_m(lat_deg, lon_deg, alt_m, origin: GeoPoint) -> tuple[np.ndarray, np.ndarray]:
    """(n×n horizontal, n×n vertical) distances in metres between n geodetic points."""
    ned = geodetic_to_ned_m_many(lat_deg, lon_deg, alt_m, origin)
    d = ned[None, :, :] - ned[:, None, :]
    return np.hypot(d[..., 0], d[..., 1]), np.abs(d[..., 2])


def plan_record(x: formation.Plan, now_s: float) -> dict[str, Any]:
    """What the station keeps of a companion's plan (FCFCA_PLAN and its parts): per row
    (``vehicle_ids`` order) the snapshot, the final slot flown (``target_m``: the
    commanded targets as the slots give them out), the first leg's transition vector
    and ``stages_m``, the stage targets of every leg in order (one for the paper's
    single transition, none for a direct plan), [north, east] m relative to the
    formation reference."""
    slots = list(x.slots) if x.slots else list(range(len(x.vehicle_ids)))
    final = np.asarray(x.targets_m, float)[slots] if len(slots) else np.zeros((0, 2))
    legs = ((x.deltas_m,) + tuple(x.more_legs_m)) if x.status is formation.PlanStatus.TRANSITION else ()
    return {"epoch": x.epoch, "coordinator": x.coordinator, "status": _name(x.status),
            "vehicle_ids": list(x.vehicle_ids), "delta_m": x.deltas_m.tolist(), "target_m": final.tolist(),
            "pos_m": np.asarray(x.positions_m, float).tolist(), "slots": slots if x.slots else None,
            "stages_m": [(final + np.asarray(d, float)).tolist() for d in legs], "digest": f"{x.digest:016x}",
            "t_s": now_s}


class FleetModel:
    """Aggregates every link's messages into vehicles, pairs and alerts."""

    def __init__(self, config: ModelConfig | None = None) -> None:
        self.config = config or ModelConfig()
        self.vehicles: dict[int, VehicleState] = {}
        self.peers: dict[tuple[int, int], dict[str, Any]] = {}
        self.links: dict[str, dict[str, Any]] = {}
        self.origin: GeoPoint | None = None
        self.bad_packets = 0
        self.messages = 0
        #: Per-GLOBAL_POSITION_INT state trace, when enabled (replay equality tests, plots).
        self.trace: list[tuple] | None = None
        #: FCFCA_PLAN per epoch, FCFCA_PLAN_ACK results per epoch and formation id.
        self.plans: dict[int, dict[str, Any]] = {}
        self.acks: dict[int, dict[int, str]] = {}
        self.max_epoch = 0
        #: Companions by formation vehicle id (see :meth:`_formation_message`).
        self.companions: dict[int, dict[str, Any]] = {}
        self.reassembly = formation.Reassembly()     # plans of more than one message
        #: Observers called as ``fn(msg, source, now_s)`` for every message (FCFCA dialect).
        self.observers: list = []

    # ------------------------------------------------------------------ input

    def add_link(self, name: str, now_s: float) -> None:
        """Declare a link so that its silence can be reported even before any traffic."""
        self.links.setdefault(name, {"name": name, "since_s": now_s, "last_s": None, "datagrams": 0,
                                     "bad_packets": 0, "signing_rejected": 0, "last_rejection": None})

    def link_datagram(self, name: str, now_s: float, bad_packets: int = 0, signing_rejected: int = 0,
                      last_rejection: str | None = None) -> None:
        """One datagram arrived on link ``name`` (``bad_packets`` the parser rejected in it;
        ``signing_rejected`` packets the signing check dropped, ``last_rejection`` why)."""
        self.add_link(name, now_s)
        lk = self.links[name]
        lk["last_s"] = now_s
        lk["datagrams"] += 1
        lk["bad_packets"] += bad_packets
        self.bad_packets += bad_packets
        if signing_rejected:
            lk["signing_rejected"] += signing_rejected
            lk["last_rejection"] = last_rejection

    def ingest(self, msg: Message, source: Source, now_s: float) -> None:
        """Take one decoded message from ``source`` received at ``now_s``."""
        self.messages += 1
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        kind = msg.get_type()
        for fn in self.observers:
            fn(msg, source, now_s)
        if kind.startswith("FCFCA_"):
            self._formation_message(sysid, kind, msg, now_s)
        if compid != AUTOPILOT_COMPID:
            self._peer(sysid, compid, kind, now_s)
            return
        if kind == "HEARTBEAT" and int(msg.type) in _NOT_VEHICLE_TYPES:
            self._peer(sysid, compid, kind, now_s)
            return
        # data before the first heartbeat is kept: the heartbeat will name the vehicle
        v = self.vehicles.setdefault(sysid, VehicleState(sysid))
        v.messages += 1
        v.last_message_s = now_s
        if v.first_seen_s is None:
            v.first_seen_s = now_s
        v.seq.setdefault((compid, source), _SeqTally()).see(msg.get_seq())
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            handler(v, msg, source, now_s)

    def _companion(self, vid: int, sysid: int, now_s: float) -> dict[str, Any]:
        c = self.companions.setdefault(vid, {"id": vid, "sysid": sysid, "phase": None, "epoch": None,
                                             "plan_epoch": None, "flags": 0, "ack": None, "last_s": now_s,
                                             "vehicle_sysid": None, "min_distance_m": None, "stage": None,
                                             "health": 0})
        c["sysid"] = sysid
        c["last_s"] = now_s
        return c

    def _formation_message(self, sysid: int, kind: str, msg, now_s: float) -> None:
        """The companions' dialect: phase per formation vehicle, plans and who accepted them.

        A companion sends under its vehicle's sysid with compid 191 (the autopilot's is
        compid 1), so it is keyed by its formation ``vehicle_id`` and tied to the
        autopilot row of the same sysid; a companion whose sysid has no autopilot heard
        (a log of the formation network alone) is tied by position: the vehicle whose
        latest fix is within ``duplicate_distance_m`` of its FCFCA_PEER_STATE.
        """
        if kind not in _MODEL_KINDS:
            return                          # commands are the station's own (or another's): not decoded
        x = self.reassembly.feed(formation.decode(msg))
        if x is None:
            return                          # a part of a plan still incomplete
        if isinstance(x, formation.Rejected):
            self.bad_packets += 1           # not a formation message (its reason: formation.decode)
            return
        if isinstance(x, formation.Plan):
            if x.epoch in self.plans and self.plans[x.epoch]["digest"] == f"{x.digest:016x}":
                self.plans[x.epoch]["t_s"] = now_s
                return                      # a repeat
            self.plans[x.epoch] = plan_record(x, now_s)
            self.max_epoch = max(self.max_epoch, x.epoch)
            return
        c = self._companion(x.vehicle_id, sysid, now_s)
        if sysid in self.vehicles:
            c["vehicle_sysid"] = sysid
            self.vehicles[sysid].formation_id = c["id"]
        if isinstance(x, formation.Status):
            c["phase"] = _name(x.phase)
            c["epoch"], c["plan_epoch"], c["flags"] = x.epoch, x.plan_epoch, int(x.flags)
            c["min_distance_m"] = x.min_distance_m
            c["stage"] = x.stage if x.phase is formation.Phase.TRANSITION else None
            c["health"] = int(x.health)
            self.max_epoch = max(self.max_epoch, x.epoch, x.plan_epoch)
        elif isinstance(x, formation.PeerState):
            c["phase"] = _name(x.phase)
            c["epoch"], c["flags"] = x.epoch, int(x.flags)
            self.max_epoch = max(self.max_epoch, x.epoch)
            if sysid not in self.vehicles:
                self._associate(c, x.lat_e7 / 1e7, x.lon_e7 / 1e7, x.alt_mm / 1e3, now_s)
        else:
            res = _name(x.result)
            c["ack"] = f"epoch {x.epoch} {res}"
            self.acks.setdefault(x.epoch, {})[x.vehicle_id] = res
            self.max_epoch = max(self.max_epoch, x.epoch)

    def answers(self, epoch: int) -> dict[int, str]:
        """Who has accepted the plan of ``epoch``, by formation id.

        A companion's FCFCA_PLAN_ACK gives its result; the coordinator does not
        acknowledge its own FCFCA_PLAN, so it counts as accepted once its plan is out;
        a companion whose FCFCA_STATUS holds the verified plan of that epoch
        (``plan_epoch`` = epoch with FCFCA_FLAG_PLAN_OK) has accepted it too.
        """
        out = dict(self.acks.get(epoch, {}))
        plan = self.plans.get(epoch)
        if plan is not None and plan["status"] in ("transition", "direct"):
            out.setdefault(plan["coordinator"], "accepted")
        elif plan is not None:
            out.setdefault(plan["coordinator"], plan["status"])
        for vid, c in self.companions.items():
            if c["plan_epoch"] == epoch and c["flags"] & formation.StateFlag.PLAN_OK:
                out.setdefault(vid, "accepted")
        return out

    def _associate(self, c: dict[str, Any], lat: float, lon: float, alt: float, now_s: float) -> None:
        best = None
        for v in self.vehicles.values():
            if v.lat_deg is None or v.last_position_s is None or now_s - v.last_position_s > self.config.stale_s:
                continue
            h, _ = horizontal_distances_m([lat, v.lat_deg], [lon, v.lon_deg], [alt, v.alt_m],
                                          GeoPoint(lat, lon, alt))
            d = float(h[0, 1])
            if d <= self.config.duplicate_distance_m and (best is None or d < best[0]):
                best = (d, v)
        if best is not None:
            v = best[1]
            c["vehicle_sysid"] = v.sysid
            v.formation_id = c["id"]

    def _peer(self, sysid: int, compid: int, kind: str, now_s: float) -> None:
        p = self.peers.setdefault((sysid, compid), {"sysid": sysid, "compid": compid, "messages": 0,
                                                    "last_s": now_s})
        p["messages"] += 1
        p["last_s"] = now_s

    def _on_heartbeat(self, v: VehicleState, msg, source: Source, now_s: float) -> None:
        v.mav_type = int(msg.type)
        v.autopilot = int(msg.autopilot)
        v.family = detect_autopilot(v.autopilot)
        v.vehicle_class = vehicle_class_from_mav_type(v.mav_type)
        v.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        v.system_status = int(msg.system_status)
        v.last_heartbeat_s = now_s
        v.sources[source] = now_s
        v.mode = self._mode_text(v, int(msg.base_mode), int(msg.custom_mode))

    @staticmethod
    def _mode_text(v: VehicleState, base_mode: int, custom_mode: int) -> str:
        if v.family is None or v.vehicle_class is None:
            return f"custom {custom_mode}"
        fm = decode_mode(v.family, v.vehicle_class, base_mode, custom_mode)
        if fm is None:
            return f"custom {custom_mode}"
        try:
            return mode_name(v.family, v.vehicle_class, fm)
        except Exception:  # a mode the table decodes but cannot name: show the neutral name
            return fm.value

    def _on_global_position_int(self, v: VehicleState, msg, source: Source, now_s: float) -> None:
        if msg.lat == 0 and msg.lon == 0:
            return  # no fix yet
        lat, lon = msg.lat / 1e7, msg.lon / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self.bad_packets += 1
            return
        v.lat_deg, v.lon_deg, v.alt_m = lat, lon, msg.alt / 1e3
        v.relative_alt_m = msg.relative_alt / 1e3
        v.vel_ned_mps = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
        if msg.hdg != 65535:
            v.heading_deg = msg.hdg / 100.0
        v.last_position_s = now_s
        v.source_positions[source] = (now_s, lat, lon, v.alt_m)
        if self.origin is None:
            self.origin = GeoPoint(lat, lon, v.alt_m)
        if self.trace is not None:
            self.trace.append((now_s, v.sysid, msg.lat, msg.lon, msg.alt, msg.relative_alt,
                               msg.vx, msg.vy, msg.vz, v.mode, v.armed))

    def _on_vfr_hud(self, v: VehicleState, msg, source: Source, now_s: float) -> None:
        if v.heading_deg is None:
            v.heading_deg = float(msg.heading)

    # ------------------------------------------------------------------ output

    def _duplicate(self, v: VehicleState, now_s: float) -> str | None:
        w = self.config.stale_s
        live = [s for s, t in v.sources.items() if now_s - t <= w]
        if len(live) < 2:
            return None
        for i, s1 in enumerate(live):
            for s2 in live[i + 1:]:
                if s1[0] == s2[0]:
                    return (f"sysid {v.sysid} heartbeats from {s1[1]} and {s2[1]} on link {s1[0]}")
                p1, p2 = v.source_positions.get(s1), v.source_positions.get(s2)
                if p1 and p2 and abs(p1[0] - p2[0]) <= self.config.duplicate_window_s:
                    h, _ = horizontal_distances_m([p1[1], p2[1]], [p1[2], p2[2]], [p1[3], p2[3]],
                                                  GeoPoint(p1[1], p1[2], p1[3]))
                    if h[0, 1] > self.config.duplicate_distance_m:
                        return (f"sysid {v.sysid} on links {s1[0]} ({s1[1]}) and {s2[0]} ({s2[1]}) "
                                f"reports positions {h[0, 1]:.1f} m apart")
        return None

    def snapshot(self, now_s: float) -> Snapshot:
        cfg = self.config
        alerts: list[Alert] = []
        rows = []
        epochs = set(self.plans) | set(self.acks)
        latest = max(epochs) if epochs else None
        answers = self.answers(latest) if latest is not None else {}
        for sysid in sorted(self.vehicles):
            v = self.vehicles[sysid]
            comp = self.companions.get(v.formation_id) if v.formation_id is not None else None
            if comp is not None and comp["vehicle_sysid"] == sysid:
                v.fcfca_state, v.epoch = comp["phase"], comp["epoch"]
                if latest is not None:
                    v.plan_ack = f"epoch {latest} {answers.get(v.formation_id, 'no answer')}"
            hb_age = None if v.last_heartbeat_s is None else now_s - v.last_heartbeat_s
            if hb_age is None:  # heard, but no heartbeat yet: stale once that lasts stale_s
                first = v.first_seen_s if v.first_seen_s is not None else now_s
                stale = now_s - first > cfg.stale_s
            else:
                stale = hb_age > cfg.stale_s
            if stale:
                what = "no heartbeat yet" if hb_age is None else f"last heartbeat {hb_age:.1f} s ago"
                alerts.append(Alert(AlertKind.STALE, str(sysid), f"vehicle {sysid}: {what}"))
            dup = self._duplicate(v, now_s)
            if dup:
                alerts.append(Alert(AlertKind.DUPLICATE_SYSID, str(sysid), dup))
            rows.append({
                "sysid": sysid, "type": v.type_name, "autopilot": v.autopilot_name, "mode": v.mode,
                "armed": v.armed, "lat_deg": v.lat_deg, "lon_deg": v.lon_deg, "alt_m": v.alt_m,
                "relative_alt_m": v.relative_alt_m,
                "speed_mps": None if v.speed_mps is None else round(v.speed_mps, 3),
                "heading_deg": v.heading_deg,
                "heartbeat_age_s": None if hb_age is None else round(hb_age, 3),
                "packet_loss": round(v.packet_loss, 4), "stale": stale,
                "fcfca_state": v.fcfca_state, "plan_ack": v.plan_ack,
                "formation_id": v.formation_id, "epoch": v.epoch,
                "sources": sorted(f"{s[0]}:{s[1]}" for s in v.sources), "duplicate": dup is not None,
                "pos_ned_m": None,
            })
        pairs = self._pairs(rows, now_s)
        for p in pairs:
            if p.breach:
                alerts.append(Alert(AlertKind.BREACH, f"{p.a}-{p.b}",
                                    f"vehicles {p.a} and {p.b} are {p.horizontal_m:.2f} m apart "
                                    f"(d_s {p.d_s_m:g} m)"))
        links = []
        for name in sorted(self.links):
            lk = dict(self.links[name])
            ref = lk["last_s"] if lk["last_s"] is not None else lk["since_s"]
            lk["silent_s"] = round(now_s - ref, 3)
            lk["lost"] = now_s - ref > cfg.link_timeout_s
            if lk["lost"]:
                what = "no datagram yet" if lk["last_s"] is None else "no datagram"
                alerts.append(Alert(AlertKind.LINK_LOST, name,
                                    f"link {name}: {what} for {now_s - ref:.1f} s"))
            if lk["signing_rejected"]:
                alerts.append(Alert(AlertKind.SIGNING_REJECTED, name,
                                    f"link {name}: {lk['signing_rejected']} packets failed the signing check "
                                    f"(last: {lk['last_rejection']})"))
            links.append(lk)
        peers = tuple(dict(p, age_s=round(now_s - p["last_s"], 3)) for _, p in sorted(self.peers.items()))
        comps = []
        for vid in sorted(self.companions):
            c = dict(self.companions[vid])
            c["age_s"] = round(now_s - c["last_s"], 3)
            c["stale"] = c["age_s"] > cfg.stale_s
            if c["stale"]:
                alerts.append(Alert(AlertKind.STALE, f"companion {vid}",
                                    f"companion of formation vehicle {vid} (sysid {c['sysid']}): "
                                    f"silent for {c['age_s']:.1f} s"))
            if c["health"] and not c["stale"]:
                why = " and ".join({"LATE": "runs late", "INPUT_STALE": "an input is old"}[f.name]
                                   for f in formation.HealthFlag if f & c["health"])
                alerts.append(Alert(AlertKind.COMPANION_HOLDING, f"companion {vid}",
                                    f"companion of formation vehicle {vid} (sysid {c['sysid']}) {why}: "
                                    f"holding on its checked path"))
            if c["flags"] & formation.StateFlag.SIGNING_REJECTED:
                alerts.append(Alert(AlertKind.SIGNING_REJECTED, f"companion {vid}",
                                    f"companion of formation vehicle {vid} (sysid {c['sysid']}): it dropped "
                                    f"formation-network packets that failed the signing check"))
            comps.append(c)
        plan = dict(self.plans[max(self.plans)]) if self.plans else None
        return Snapshot(now_s, tuple(rows), tuple(pairs), tuple(alerts), tuple(links), peers,
                        self.bad_packets, tuple(comps), plan)

    def _pairs(self, rows: list[dict[str, Any]], now_s: float) -> list[PairState]:
        have = [r for r in rows if r["lat_deg"] is not None]
        if len(have) < 1 or self.origin is None:
            return []
        ned = geodetic_to_ned_m_many([r["lat_deg"] for r in have], [r["lon_deg"] for r in have],
                                     [r["alt_m"] for r in have], self.origin)
        for r, p in zip(have, ned):
            r["pos_ned_m"] = [round(float(x), 3) for x in p]
        out = []
        for i in range(len(have)):
            for j in range(i + 1, len(have)):
                a, b = have[i], have[j]
                d = ned[j] - ned[i]
                h = float(math.hypot(d[0], d[1]))
                va, vb = self.vehicles[a["sysid"]], self.vehicles[b["sysid"]]
                fresh = all(v.last_position_s is not None and now_s - v.last_position_s <= self.config.stale_s
                            for v in (va, vb))
                out.append(PairState(a["sysid"], b["sysid"], h, float(abs(d[2])), self.config.d_s_m,
                                     fresh and h < self.config.d_s_m, fresh))
        return out
