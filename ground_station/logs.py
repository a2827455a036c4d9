"""Reading flight logs (tlog) into tracks, commanded configurations and pair distances.

Works on what our station records, on our companions' logs and on MAVProxy's: only
standard messages are needed (GLOBAL_POSITION_INT, HEARTBEAT, HOME_POSITION,
SET_POSITION_TARGET_GLOBAL_INT / _LOCAL_NED); the fcfca dialect's FCFCA_PLAN and
FCFCA_FORMATION_COMMAND are read when present. Pure: bytes in, arrays out.

Conventions

* Time ``t_s`` is seconds since the Unix epoch (the tlog's timestamps); ``t0_s`` is the
  first record's. Derivatives use the vehicle's own ``time_boot_ms`` where it increases.
* The shared frame: [north, east, down] metres on the WGS-84 tangent plane at the
  log's origin = the HOME_POSITION of the lowest vehicle sysid (else its first fix).
  Each vehicle's local NED has its own origin, so everything here is built from global
  positions.
* A fix of lat = lon = 0 is "no fix yet" (ArduPilot before its EKF origin) and skipped.
* A *configuration* is a set of position targets for every vehicle. From setpoints:
  a new configuration starts when some vehicle's commanded position moves by more than
  ``change_m`` (default 1 m); changes within ``group_s`` (0.5 s) of each other are one
  configuration; a vehicle that has never been given a target keeps its position.
  From the dialect: each new epoch of FCFCA_PLAN.
* Our companions' own logs: their autopilot's telemetry plus every vehicle's
  FCFCA_PEER_STATE (their own, sent, and their peers', received); ``positions="auto"``
  takes the tracks from the peer states there, keyed by formation vehicle id, the
  frame's origin then being the lowest id's first state.
* Pair distances are sample-and-hold on the vehicles' own clocks: at every instant
  either vehicle stamped a fix (its ``time_boot_ms``), the distance between both
  vehicles' latest fixes at or before it, the fixes of one instant taken together (no
  interpolation: the values are the logged ones). Not by arrival (the recorder's order:
  a simulator run faster than real time multiplies the arrival jitter by its speedup),
  and a fix is never paired with the other's previous one when the other has a fix of
  the same instant (2.7 m off at 27 m/s and 10 Hz); both read the outfield swap's
  closest approach 1 to 2 m low. Each vehicle's boot clock is put on the
  reference vehicle's (:meth:`FlightLog.boot_offset_s`): the offset is estimated from the
  arrival times (the median of the reference flight time at arrival minus the fix's
  boot time); clocks whose offset from the reference is within the arrival jitter (the
  interquartile range of that difference, at least 50 ms) are one clock -- a simulated
  fleet boots together, and so does a fleet switched on together -- and get the
  reference's offset exactly. A vehicle rebooted during the log is not modelled.
* The guidance window of a vehicle ends at the last FCFCA_STATUS of its own companion
  (:meth:`FlightLog.guidance_end_of`): companions stop one after the other, and a
  fixed-wing whose companion stopped first loiters at about 1 g while the others still
  report; the log-wide end (the last message of the dialect) where a vehicle's companion
  is not known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.codec import Parser, mav
from fcfca_uav.mavlink.frames import GeoPoint, ardupilot_flat_ned_m, geodetic_to_ned_m_many, ned_to_geodetic
from fcfca_uav.mavlink.tlog import TlogStats, iter_records

__all__ = ["VehicleTrack", "TargetCommand", "Configuration", "FlightLog", "load_log",
           "pair_distance_series", "pair_distance_flight", "pair_log_time", "first_time_at_alt", "LogError", "lateral_overload_g", "damage_of"]

G0 = 9.80665
_POS_IGNORE = (mav.POSITION_TARGET_TYPEMASK_X_IGNORE | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE)
_VEL_IGNORE = (mav.POSITION_TARGET_TYPEMASK_VX_IGNORE | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE)
_GLOBAL_FRAMES = {int(mav.MAV_FRAME_GLOBAL_INT), int(mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT),
                  int(mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), int(mav.MAV_FRAME_GLOBAL),
                  int(mav.MAV_FRAME_GLOBAL_RELATIVE_ALT)}


class LogError(ValueError):
    """A log that cannot be analysed (no vehicle with a position...); names what is missing."""


@dataclass(frozen=True)
class VehicleTrack:
    """One vehicle's GLOBAL_POSITION_INT samples (valid fixes only), in arrival order."""

    sysid: int
    t_s: np.ndarray
    boot_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    relative_alt_m: np.ndarray
    vel_ned_mps: np.ndarray  # (N, 3)
    pos_ned_m: np.ndarray  # (N, 3) in the log's shared frame

    @property
    def speed_mps(self) -> np.ndarray:
        """Horizontal ground speed, m/s."""
        return np.hypot(self.vel_ned_mps[:, 0], self.vel_ned_mps[:, 1])

    def index_at(self, t_s: float) -> int | None:
        """Index of the latest fix at or before ``t_s`` (None before the first)."""
        k = int(np.searchsorted(self.t_s, t_s, side="right")) - 1
        return None if k < 0 else k


@dataclass(frozen=True)
class TargetCommand:
    """One position setpoint seen in the log, converted to the shared frame."""

    t_s: float
    sender: int
    target_sysid: int
    pos_m: tuple[float, float]
    message: str


@dataclass(frozen=True)
class Configuration:
    """A target configuration: ``targets_m[key] = (north, east)``.

    Configurations from setpoints are keyed by sysid and lie in the shared frame.
    FCFCA_PLAN configurations are keyed by formation vehicle id and lie in the
    formation's moving reference frame (only differences c_ij are meaningful);
    ``track_keys`` maps those ids to keys of ``FlightLog.tracks`` where the log's
    companions could be tied to its vehicles (None otherwise).
    """

    t_s: float
    targets_m: dict[int, tuple[float, float]]
    source: str
    epoch: int | None = None
    logged_delta_m: dict[int, tuple[float, float]] | None = None
    logged_status: str | None = None
    track_keys: dict[int, int] | None = None

    def targets_by_track(self) -> dict[int, tuple[float, float]] | None:
        """``targets_m`` keyed like ``FlightLog.tracks``, or None where that is unknown."""
        if self.source != "FCFCA_PLAN":
            return self.targets_m
        if self.track_keys is None:
            return None
        return {self.track_keys[i]: v for i, v in self.targets_m.items()}


@dataclass
class FlightLog:
    origin: GeoPoint
    t0_s: float
    t_end_s: float
    tracks: dict[int, VehicleTrack]
    commands: list[TargetCommand]
    configurations: list[Configuration]
    parser_stats: dict[str, int]
    records: int
    message_counts: dict[str, int] = field(default_factory=dict)
    modes: dict[int, list[tuple[float, int, int]]] = field(default_factory=dict)  # t, base, custom
    plans: list[dict] = field(default_factory=list)
    acks: list[dict] = field(default_factory=list)
    #: track key -> formation vehicle id, where the log's companions could be tied to
    #: its vehicles (tracks keyed by sysid), or the ids themselves (tracks from peer states)
    vehicle_ids: dict[int, int] = field(default_factory=dict)
    #: True when the tracks are keyed by formation vehicle id (FCFCA_PEER_STATE), not sysid
    keyed_by_vehicle_id: bool = False
    #: time of the last message of the fcfca dialect (the companions' guidance ran until
    #: then; after it the autopilots fly their own failsafe), None without any
    guidance_end_s: float | None = None
    #: formation vehicle id -> time of the last FCFCA_STATUS its companion sent
    guidance_end_by_vehicle_id: dict[int, float] = field(default_factory=dict)
    _offsets: dict[int, float] = field(default_factory=dict, init=False, repr=False)

    def guidance_end_of(self, key: int) -> float:
        """Log time (Unix s) at which the guidance of track ``key`` ended: its companion's
        last FCFCA_STATUS where the companion is tied to the track, else the log-wide
        :attr:`guidance_end_s`, else the log's end."""
        vid = key if self.keyed_by_vehicle_id else self.vehicle_ids.get(key)
        if vid is not None and vid in self.guidance_end_by_vehicle_id:
            return self.guidance_end_by_vehicle_id[vid]
        return self.guidance_end_s if self.guidance_end_s is not None else self.t_end_s

    def boot_offset_s(self, key: int) -> float:
        """Seconds that put track ``key``'s own clock (``boot_s``) on flight time
        (:meth:`flight_time_s`): fix flight time = ``boot_s + boot_offset_s(key)``. See
        the module docstring for the estimate and when two clocks count as one."""
        if key not in self._offsets:
            ref = self.sysids[0]

            def estimate(k):
                tr = self.tracks[k]
                ok = np.isfinite(tr.boot_s)
                if not np.any(ok):
                    return math.nan, math.inf
                d = self.flight_time_s(tr.t_s[ok]) - tr.boot_s[ok]
                q1, med, q3 = np.percentile(d, [25, 50, 75])
                return float(med), float(q3 - q1)

            ref_off, _ = estimate(ref)
            off, iqr = estimate(key)
            if key != ref and math.isfinite(ref_off) and abs(off - ref_off) <= max(iqr, 0.05):
                off = ref_off
            self._offsets[key] = off if key != ref else ref_off
        return self._offsets[key]

    def fix_flight_s(self, key: int) -> np.ndarray:
        """Flight time of each fix of track ``key`` on the vehicle's own clock (its
        ``time_boot_ms`` with :meth:`boot_offset_s`); arrival-based flight time where the
        log has no boot clock for it."""
        tr = self.tracks[key]
        off = self.boot_offset_s(key)
        if not math.isfinite(off):
            return self.flight_time_s(tr.t_s)
        return tr.boot_s + off

    def vehicle_name(self, key: int) -> str:
        """One naming everywhere: the formation id (``v0``) with the sysid beside it
        (``v0 (sysid 1)``) where both are known; ``sysid 1`` where only the sysid is."""
        if self.keyed_by_vehicle_id:
            return f"v{key}"
        vid = self.vehicle_ids.get(key)
        return f"sysid {key}" if vid is None else f"v{vid} (sysid {key})"

    def flight_time_s(self, t_s) -> np.ndarray:
        """Flight time of log times ``t_s`` (Unix s): the reference vehicle's own clock
        (``time_boot_ms`` of the lowest key's fixes, interpolated; simulated seconds
        for a simulator run faster than real time), from the log's first record. Logs
        without a boot clock (peer states) keep the log's time."""
        t = np.asarray(t_s, dtype=float)
        ref = self.tracks[self.sysids[0]]
        boot, tt = ref.boot_s, ref.t_s
        keep = np.isfinite(boot) & np.concatenate([[True], np.diff(tt) > 0])
        if self.keyed_by_vehicle_id or np.count_nonzero(keep) < 2:
            return t - self.t0_s
        boot, tt = boot[keep], tt[keep]
        slope = (boot[-1] - boot[0]) / max(tt[-1] - tt[0], 1e-9)     # flight s per log s (the speedup)
        f = np.interp(t, tt, boot)
        f = np.where(t < tt[0], boot[0] + (t - tt[0]) * slope, f)
        f = np.where(t > tt[-1], boot[-1] + (t - tt[-1]) * slope, f)
        return f - (boot[0] + (self.t0_s - tt[0]) * slope)

    @property
    def sysids(self) -> list[int]:
        return sorted(self.tracks)

    @property
    def damage(self) -> list[str]:
        """What in the log is damaged (empty for a whole log): cut or damaged records,
        skipped bytes, packets with a bad CRC or cut short."""
        return damage_of(self.parser_stats)


def damage_of(stats: dict[str, int]) -> list[str]:
    """The damage a log's ``parser_stats`` report, one phrase each (empty if none)."""
    out = []
    if stats.get("records_dropped") or stats.get("bytes_skipped"):
        out.append(f"{stats.get('records_dropped', 0)} records dropped, {stats.get('bytes_skipped', 0)} bytes "
                   f"skipped in {stats.get('damaged_spans', 0)} damaged places")
    if stats.get("bad_crc"):
        out.append(f"{stats['bad_crc']} packets with a bad CRC")
    if stats.get("truncated_bytes") or stats.get("garbage_bytes"):
        out.append(f"{stats.get('truncated_bytes', 0) + stats.get('garbage_bytes', 0)} bytes of cut or "
                   f"garbled packets")
    return out


def _is_vehicle_heartbeat(msg) -> bool:
    return int(msg.type) not in (int(mav.MAV_TYPE_GCS), int(mav.MAV_TYPE_ONBOARD_CONTROLLER))


def load_log(data: bytes, change_m: float = 1.0, group_s: float = 0.5, positions: str = "auto") -> FlightLog:
    """Read a whole tlog. Raises :class:`LogError` if no vehicle ever had a fix.

    ``positions``: ``"autopilot"`` -- tracks from GLOBAL_POSITION_INT, keyed by sysid;
    ``"companion"`` -- tracks from the companions' FCFCA_PEER_STATE, keyed by formation
    vehicle id (a companion's own log holds its autopilot's telemetry but only its
    peers' FCFCA_PEER_STATE); ``"auto"`` -- the autopilots' when the log has two or
    more vehicles with fixes, else the companions' when it has two or more.
    """
    if positions not in ("auto", "autopilot", "companion"):
        raise ValueError(f"positions: 'auto', 'autopilot' or 'companion', got {positions!r}")
    parser = Parser()
    raw: dict[int, list[tuple]] = {}
    peer: dict[int, list[tuple]] = {}
    homes: dict[int, GeoPoint] = {}
    vehicles: set[int] = set()
    setpoints: list[tuple] = []
    counts: dict[str, int] = {}
    modes: dict[int, list[tuple[float, int, int]]] = {}
    plans: list[dict] = []
    acks: list[dict] = []
    parts = fm.Reassembly()
    nrec = 0
    t0 = t_end = None
    tstats = TlogStats()
    t_guidance = None
    status_last: dict[int, float] = {}
    for rec in iter_records(data, tstats):
        nrec += 1
        t = rec.t_s
        t0 = t if t0 is None else t0
        t_end = t
        for m in parser.feed_datagram(rec.packet):
            kind = m.get_type()
            counts[kind] = counts.get(kind, 0) + 1
            if kind.startswith("FCFCA_"):
                t_guidance = t
                if kind == "FCFCA_STATUS":
                    status_last[int(m.vehicle_id)] = t
            sysid, compid = m.get_srcSystem(), m.get_srcComponent()
            if kind in ("FCFCA_PLAN", "FCFCA_PLAN_STAGE"):
                x = parts.feed(fm.decode(m))       # a plan of more than one message: its parts
                if not isinstance(x, fm.Plan):
                    continue
                slots = list(x.slots) if x.slots else list(range(len(x.vehicle_ids)))
                final = np.asarray(x.targets_m, float)[slots] if slots else np.zeros((0, 2))
                legs = ((x.deltas_m,) + tuple(x.more_legs_m)) if x.status is fm.PlanStatus.TRANSITION else ()
                plans.append({"t_s": t, "epoch": x.epoch, "status": int(x.status),
                              "coordinator": x.coordinator, "ids": list(x.vehicle_ids),
                              "pos_m": [tuple(r) for r in x.positions_m.tolist()],
                              "target_m": [tuple(r) for r in final.tolist()],
                              "delta_m": [tuple(r) for r in x.deltas_m.tolist()],
                              "stages_m": [[tuple(r) for r in (final + d).tolist()] for d in legs],
                              "sysid": sysid})
                continue
            if kind == "FCFCA_PEER_STATE":
                if not (m.lat == 0 and m.lon == 0):
                    peer.setdefault(int(m.vehicle_id), []).append(
                        (t, m.time_usec / 1e6, m.lat / 1e7, m.lon / 1e7, m.alt / 1e3, math.nan,
                         float(m.vn), float(m.ve), float(m.vd)))
                continue
            if kind == "FCFCA_PLAN_ACK":
                acks.append({"t_s": t, "epoch": int(m.epoch), "vehicle_id": int(m.vehicle_id),
                             "result": int(m.result), "sysid": sysid})
                continue
            if kind in ("SET_POSITION_TARGET_GLOBAL_INT", "SET_POSITION_TARGET_LOCAL_NED"):
                # a position target (a configuration); position + velocity is a point of a
                # path the companion streams every period (its setpoint strategies), not one
                mask = int(m.type_mask)
                if not (mask & _POS_IGNORE) and (mask & _VEL_IGNORE) == _VEL_IGNORE:
                    setpoints.append((t, sysid, m))
                continue
            if compid != 1:
                continue
            if kind == "HEARTBEAT":
                if _is_vehicle_heartbeat(m):
                    vehicles.add(sysid)
                    lst = modes.setdefault(sysid, [])
                    if not lst or lst[-1][1:] != (int(m.base_mode), int(m.custom_mode)):
                        lst.append((t, int(m.base_mode), int(m.custom_mode)))
            elif kind == "GLOBAL_POSITION_INT":
                if m.lat == 0 and m.lon == 0:
                    continue
                raw.setdefault(sysid, []).append(
                    (t, m.time_boot_ms / 1e3, m.lat / 1e7, m.lon / 1e7, m.alt / 1e3, m.relative_alt / 1e3,
                     m.vx / 100.0, m.vy / 100.0, m.vz / 100.0))
            elif kind == "HOME_POSITION" and sysid not in homes:
                if not (m.latitude == 0 and m.longitude == 0):
                    homes[sysid] = GeoPoint(m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1e3)
    if t0 is None:
        raise LogError("log: no tlog record in the data")
    ids = sorted(s for s in raw if s in vehicles or not vehicles)
    use_peer = positions == "companion" or (positions == "auto" and len(ids) < 2 and len(peer) >= 2)
    if use_peer:
        # arrival order; a state not newer on the formation clock than the last is a
        # reordered or relayed copy and is dropped, as the companions do
        raw = {}
        for k, rows in peer.items():
            kept = []
            for r in rows:
                if not kept or r[1] > kept[-1][1]:
                    kept.append(r)
            raw[k] = kept
        ids, homes = sorted(raw), {}
    if not ids:
        what = "FCFCA_PEER_STATE" if use_peer else "GLOBAL_POSITION_INT fix (lat/lon not 0)"
        raise LogError(f"log: no vehicle has a {what}")
    first = ids[0]
    origin = homes.get(first) or GeoPoint(raw[first][0][2], raw[first][0][3], raw[first][0][4])
    tracks = {}
    for s in ids:
        a = np.array(raw[s], dtype=float)
        ned = geodetic_to_ned_m_many(a[:, 2], a[:, 3], a[:, 4], origin)
        tracks[s] = VehicleTrack(s, a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], a[:, 6:9], ned)
    commands = [] if use_peer else _commands(setpoints, origin, homes, tracks)
    configs = _configurations(commands, tracks, change_m, group_s)
    id_to_track = ({k: k for k in peer} if use_peer else _companions_to_vehicles(peer, tracks, origin))
    configs += _plan_configurations(plans, id_to_track)
    configs.sort(key=lambda c: c.t_s)
    st = parser.stats
    stats = {"packets_ok": st.packets_ok, "bad_crc": st.bad_crc, "unknown_msgid": st.unknown_msgid,
             "garbage_bytes": st.garbage_bytes, "truncated_bytes": st.truncated_bytes,
             "other_errors": st.other_errors,
             # what the record reader skipped: damaged or cut records (fcfca_uav.mavlink.tlog)
             "records_dropped": tstats.records_dropped, "bytes_skipped": tstats.bytes_skipped,
             "damaged_spans": tstats.damaged_spans}
    names = {k: k for k in tracks} if use_peer else {s: vid for vid, s in id_to_track.items()}
    return FlightLog(origin, t0, t_end, tracks, commands, configs, stats, nrec, counts, modes, plans, acks,
                     names, use_peer, t_guidance, status_last)


def _commands(setpoints, origin: GeoPoint, homes, tracks) -> list[TargetCommand]:
    out = []
    for t, sender, m in setpoints:
        target = int(m.target_system)
        if target not in tracks:
            continue
        if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT":
            if int(m.coordinate_frame) not in _GLOBAL_FRAMES:
                continue
            lat, lon = m.lat_int / 1e7, m.lon_int / 1e7
            if lat == 0 and lon == 0:
                continue
            ned = geodetic_to_ned_m_many([lat], [lon], [origin.alt_m], origin)[0]
        else:
            if int(m.coordinate_frame) != int(mav.MAV_FRAME_LOCAL_NED):
                continue  # offsets and body frames are relative to a moving vehicle
            home = homes.get(target)
            if home is None:
                continue  # its local origin is unknown: cannot place it in the shared frame
            g = ned_to_geodetic((float(m.x), float(m.y), 0.0), home)
            ned = geodetic_to_ned_m_many([g.lat_deg], [g.lon_deg], [origin.alt_m], origin)[0]
        out.append(TargetCommand(t, sender, target, (float(ned[0]), float(ned[1])), m.get_type()))
    return out


def _configurations(commands: list[TargetCommand], tracks, change_m: float, group_s: float):
    configs: list[Configuration] = []
    current: dict[int, tuple[float, float]] = {}
    pending_t = None
    for c in commands:
        prev = current.get(c.target_sysid)
        moved = prev is None or math.hypot(c.pos_m[0] - prev[0], c.pos_m[1] - prev[1]) > change_m
        current[c.target_sysid] = c.pos_m
        if not moved:
            continue
        if pending_t is not None and c.t_s - pending_t <= group_s and configs:
            configs[-1].targets_m[c.target_sysid] = c.pos_m
            continue
        pending_t = c.t_s
        targets = {}
        for s, tr in tracks.items():
            if s in current:
                targets[s] = current[s]
            else:
                k = tr.index_at(c.t_s)
                k = 0 if k is None else k
                targets[s] = (float(tr.pos_ned_m[k, 0]), float(tr.pos_ned_m[k, 1]))
        configs.append(Configuration(c.t_s, targets, c.message))
    # a configuration identical to the one before it (a vehicle re-sent its own slot) is not new
    out = []
    for cfg in configs:
        if out and all(math.hypot(cfg.targets_m[s][0] - out[-1].targets_m[s][0],
                                  cfg.targets_m[s][1] - out[-1].targets_m[s][1]) <= change_m
                       for s in cfg.targets_m):
            continue
        out.append(cfg)
    return out


#: A companion's state and its autopilot's fix closer than this are the same vehicle.
TIE_DISTANCE_M = 5.0


def _companions_to_vehicles(peer: dict[int, list[tuple]], tracks, origin: GeoPoint) -> dict[int, int]:
    """Formation vehicle id -> track key (sysid), by position: each companion's first
    state against every vehicle's fix nearest in time, within :data:`TIE_DISTANCE_M`."""
    out: dict[int, int] = {}
    for vid, rows in peer.items():
        t, _, lat, lon, alt = rows[0][:5]
        p = geodetic_to_ned_m_many([lat], [lon], [alt], origin)[0][:2]
        best, best_d = None, TIE_DISTANCE_M
        for key, tr in tracks.items():
            if key in out.values() or tr.t_s.size == 0:
                continue
            k = int(np.clip(np.searchsorted(tr.t_s, t), 0, tr.t_s.size - 1))
            d = float(np.hypot(*(tr.pos_ned_m[k, :2] - p)))
            if d <= best_d:
                best, best_d = key, d
        if best is not None:
            out[vid] = best
    return out


def _plan_configurations(plans: list[dict], id_to_track: dict[int, int]) -> list[Configuration]:
    """One configuration per new FCFCA_PLAN epoch, keyed by formation vehicle id; with
    ``track_keys`` where every listed id could be tied to a track."""
    out, seen = [], set()
    for p in plans:
        if p["epoch"] in seen:
            continue
        seen.add(p["epoch"])
        ids = [int(i) for i in p["ids"]]
        targets = {i: (float(x), float(y)) for i, (x, y) in zip(ids, p["target_m"])}
        delta = {i: (float(x), float(y)) for i, (x, y) in zip(ids, p["delta_m"])}
        status = {0: "transition", 1: "direct", 2: "infeasible", 3: "refused"}.get(p["status"], "?")
        keys = {i: id_to_track[i] for i in ids} if all(i in id_to_track for i in ids) else None
        out.append(Configuration(p["t_s"], targets, "FCFCA_PLAN", p["epoch"], delta, status, keys))
    return out


def first_time_at_alt(log: FlightLog, alt_m: float, sysids=None) -> float | None:
    """First time at which every vehicle (of ``sysids``) has reached ``alt_m`` above home."""
    ts = []
    for s in sysids or log.sysids:
        tr = log.tracks[s]
        k = np.nonzero(tr.relative_alt_m >= alt_m)[0]
        if k.size == 0:
            return None
        ts.append(float(tr.t_s[k[0]]))
    return max(ts)


def pair_distance_series(log: FlightLog, a: int, b: int, metric: str = "wgs84"
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, horizontal distance m) of vehicles a and b, sample-and-hold on every fix,
    paired on the vehicles' own clocks (:func:`pair_distance_flight`); ``t_s`` is the
    log time (Unix s) at which both fixes of each pair had arrived (:func:`pair_log_time`).

    ``metric="wgs84"`` (default): the tangent plane at the log origin (what the station
    uses). ``metric="ardupilot"``: ArduPilot's own flat-earth approximation
    (``Location::get_distance_NE``, a sphere of 6378100 m), for comparing with numbers
    computed the way ArduPilot computes them.
    """
    tf, dist, ka, kb = _pairs_on_own_clocks(log, a, b, metric)
    return pair_log_time(log, a, b, ka, kb), dist


def pair_log_time(log: FlightLog, a: int, b: int, ka, kb) -> np.ndarray:
    """Log time (Unix s) of pairs of fixes (indices ``ka`` of a, ``kb`` of b): when the
    later of the two arrived, the moment the station held both."""
    return np.maximum(log.tracks[a].t_s[np.asarray(ka, int)], log.tracks[b].t_s[np.asarray(kb, int)])


def pair_distance_flight(log: FlightLog, a: int, b: int, metric: str = "wgs84"
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(flight time s, horizontal distance m) of vehicles a and b, sample-and-hold on
    the vehicles' own clocks (:meth:`FlightLog.fix_flight_s`): at every instant either
    vehicle stamped a fix, the distance between both vehicles' latest fixes at or
    before it. Fixes of the same stamp are taken together -- a simulated fleet reports
    every vehicle at the same instants -- so a fix is never paired with the other's
    previous one when the other has one of its own instant (at 27 m/s a 0.1 s old fix
    is 2.7 m off: that read the outfield swap's closest approach up to 2 m low)."""
    tf, dist, _, _ = _pairs_on_own_clocks(log, a, b, metric)
    return tf, dist


def _pairs_on_own_clocks(log: FlightLog, a: int, b: int, metric: str):
    """(flight times, distances, fix indices of a, of b) of :func:`pair_distance_flight`."""
    if metric not in ("wgs84", "ardupilot"):
        raise ValueError(f"metric: 'wgs84' or 'ardupilot', got {metric!r}")
    ta, tb = log.tracks[a], log.tracks[b]
    fa, fb = log.fix_flight_s(a), log.fix_flight_s(b)
    events = np.concatenate([np.stack([fa, np.zeros_like(fa), np.arange(fa.size)], 1),
                             np.stack([fb, np.ones_like(fb), np.arange(fb.size)], 1)])
    order = np.lexsort((events[:, 2], events[:, 1], events[:, 0]))
    events = events[order]
    ia = ib = -1
    ts, ka, kb = [], [], []
    n = len(events)
    for e, (t, which, k) in enumerate(events):
        if which == 0:
            ia = int(k)
        else:
            ib = int(k)
        if e + 1 < n and events[e + 1, 0] == t:
            continue                      # the other fixes of this instant first
        if ia >= 0 and ib >= 0:
            ts.append(t)
            ka.append(ia)
            kb.append(ib)
    ka_, kb_ = np.array(ka, dtype=int), np.array(kb, dtype=int)
    if metric == "wgs84":
        d = ta.pos_ned_m[ka_, :2] - tb.pos_ned_m[kb_, :2]
        dist = np.hypot(d[:, 0], d[:, 1])
    else:
        dist = np.array([
            math.hypot(*ardupilot_flat_ned_m(tb.lat_deg[j], tb.lon_deg[j], tb.alt_m[j],
                                             GeoPoint(ta.lat_deg[i], ta.lon_deg[i], ta.alt_m[i]))[:2])
            for i, j in zip(ka_, kb_)])
    return np.array(ts, dtype=float), dist, ka_, kb_


def lateral_overload_g(track: VehicleTrack, min_speed_mps: float = 1.0, clock_s=None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, lateral overload in g) of one vehicle: horizontal acceleration perpendicular
    to the ground velocity, a_lat = (v_n a_e − v_e a_n)/|v|, positive to the right,
    divided by g0. Accelerations are central differences of the logged velocity over the
    vehicle's boot time; NaN where the speed is below ``min_speed_mps`` (no direction).
    The times returned are the fixes' arrival (log) times, or ``clock_s`` (one per fix,
    e.g. :meth:`FlightLog.fix_flight_s`) when given."""
    t = track.boot_s
    keep = np.concatenate([[True], np.diff(t) > 0])
    times = track.t_s if clock_s is None else np.asarray(clock_s, dtype=float)
    t, v, tt = t[keep], track.vel_ned_mps[keep, :2], times[keep]
    if t.size < 3:
        return tt, np.full(tt.shape, np.nan)
    acc = np.gradient(v, t, axis=0)
    speed = np.hypot(v[:, 0], v[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        lat = (v[:, 0] * acc[:, 1] - v[:, 1] * acc[:, 0]) / speed
    lat[speed < min_speed_mps] = np.nan
    return tt, lat / G0
