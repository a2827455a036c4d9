"""FORMATION.toml for the companion: one loader, frozen and validated.

The file is a core formation file (``[params]``, ``[[vehicle]]``, see
:mod:`fcfca_uav.core.formation_file`) plus the companion's own tables::

    [origin]                     # the ONE formation origin of the shared NED frame
    lat_deg = 30.0
    lon_deg = 120.0
    alt_m = 0.0

    [companion]
    rate_hz = 20.0               # setpoint stream / guidance loop (formation clock)
    state_rate_hz = 10.0         # FCFCA_PEER_STATE broadcast
    status_rate_hz = 2.0         # FCFCA_STATUS broadcast
    algorithm = "fcfca"          # or "baseline"
    cruise_velocity_mps = [27.5, 0.0]   # formation reference velocity [north, east]
    max_speed_mps = 35.0         # per-vehicle limits (a [[vehicle]] may override)
    min_speed_mps = 18.0
    max_accel_mps2 = 2.0
    peer_timeout_s = 1.0         # a peer state older than this is stale
    autopilot_timeout_s = 1.5    # no telemetry for this long: autopilot link lost
    plan_lead_s = 1.0            # a plan is flown this long after its snapshot
    offboard_warmup_s = 1.5      # PX4: stream this long before asking for OFFBOARD
    altitude_gain = 0.5          # 1/s, vertical speed per metre of altitude error
    time_scale = 1.0             # formation clock = time_scale x Unix time (the
                                 # autopilot's SYSTEM_TIME when it tells it, else the wall clock)
    late_hold_s = 0.25           # the loop later than this (a tick against its period, or
                                 # from reading inputs to sending): hold on the checked path
                                 # (default max(0.25, 2 periods); at least one period)
    input_age_hold_s = 0.5       # own position older than this: hold (peers: peer_timeout_s)
                                 # (default max(0.5, 3 / state_rate_hz); at least two
                                 # peer-state periods, at most autopilot_timeout_s)
    plan_margin_m = 0.0          # extra clearance over d_s the plan must keep
                                 # (FormationParams.margin_m: GPS noise, tracking lag);
                                 # the same as [params] margin_m, either may be set
    lost_after_s = 5.0           # a peer silent this long is lost: an obstacle whose
                                 # uncertainty grows (fcfca_uav/core/recovery.py); more
                                 # than peer_timeout_s and the autopilots' 3 s timeout
    reform_after_s = 0.0         # re-form without a lost vehicle this long after it was
                                 # last heard, without a ground-station command; 0 = off
                                 # (default: the station decides, `reform-without K`)
    lost_loiter_radius_m = 80.0  # a lost fixed-wing's loiter radius (PX4 NAV_LOITER_RAD,
                                 # ArduPlane WP_LOITER_RAD)
    path_lead_max_m = 10.0       # the setpoint's point on the checked path leads the
                                 # vehicle by at most this (companion/emission.py)
    takeoff_alt_m = 30.0         # arm and take off to this many m above home, then
                                 # join (companion/readiness.py); unset: never arm,
                                 # wait for an airborne vehicle

    [network]
    host = "127.0.0.1"
    base_port = 15600            # vehicle k-th in the file listens on base_port + k
    gcs = ["127.0.0.1:14600"]    # ground stations that get states and status
    key_file = "formation.key"   # MAVLink 2 signing key (64 hex digits, mode 0600),
                                 # relative to this file; --key overrides
    accept_provisioning = false  # take the key by SETUP_SIGNING from a ground station
                                 # (companion/provisioning.py has the policy); the key
                                 # file may then be missing at start and is written

    [autopilot]
    key_file = "autopilot.key"   # the key the autopilot was provisioned with: sign the
                                 # setpoints, accept only signed telemetry (UDP links);
                                 # relative to this file; --autopilot-key overrides

    [guidance]                   # optional, the scenario format's keys (defaults: the core's)
    mode = "safe"                # scaling, mode, solver, separation_gain, creep_periods,
    avoidance = "priority"       # early_restoration, avoidance, track_gain_per_s

    [[vehicle]]                  # core keys, plus optional:
    network_port = 15601         #   this vehicle's formation-network port
    max_speed_mps = 30.0         #   limit overrides
    altitude_m = 450.0           #   hold this AMSL altitude (default: altitude at start)
    takeoff_alt_m = 20.0         #   this vehicle's take-off altitude (overrides [companion])
    sysid = 3                    #   its autopilot's MAVLink sysid (default: the first
                                 #   autopilot heard); the companion sends under it

``position_m`` of each vehicle is its **initial slot** (relative to the formation
reference point); ``target_m`` is the scenario's next configuration, which a ground
station sends as a command (the companion does not apply it on its own).

Errors are :class:`ConfigError` naming the key (``companion.rate_hz``,
``vehicle[1].network_port (id 1)``) and the line when it can be found.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fcfca_uav.core.errors import ParameterError
from fcfca_uav.core.formation_file import Formation, parse_formation
from fcfca_uav.inputs import InputFileError, read_text
from fcfca_uav.core.guidance import Algorithm, Assignment, GuidanceConfig
from fcfca_uav.core.tomlkeys import key_lines, loads
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.frames import GeoPoint
from fcfca_uav.mavlink.signing import SigningError, read_key_file

from .guidance_settings import GuidanceSettings

COMPANION_TABLES = ("companion", "origin", "network", "autopilot", "guidance")
COMPANION_VEHICLE_KEYS = {"network_port", "max_speed_mps", "min_speed_mps", "max_accel_mps2", "altitude_m",
                          "takeoff_alt_m", "sysid"}
#: vehicles the formation network carries (commands and plans travel in parts; see
#: fcfca_uav.mavlink.formation)
MAX_VEHICLES = fm.MAX_FORMATION_VEHICLES


class ConfigError(ParameterError):
    """Bad companion configuration; ``key`` names it (and ``line`` where it is)."""


@dataclass(frozen=True)
class CompanionSettings:
    rate_hz: float = 20.0
    state_rate_hz: float = 10.0
    status_rate_hz: float = 2.0
    algorithm: Algorithm = Algorithm.FCFCA
    cruise_velocity_mps: tuple[float, float] = (0.0, 0.0)
    max_speed_mps: float = 15.0
    min_speed_mps: float = 0.0
    max_accel_mps2: float = 3.0
    peer_timeout_s: float = 1.0
    autopilot_timeout_s: float = 1.5
    plan_lead_s: float = 1.0
    offboard_warmup_s: float = 1.5
    altitude_gain: float = 0.5
    time_scale: float = 1.0
    plan_margin_m: float = 0.0
    lost_after_s: float = 5.0
    reform_after_s: float = 0.0
    lost_loiter_radius_m: float = 80.0
    late_hold_s: float = 0.25
    input_age_hold_s: float = 0.5
    path_lead_max_m: float = 10.0
    takeoff_alt_m: float | None = None


@dataclass(frozen=True)
class NetworkSettings:
    host: str = "127.0.0.1"
    base_port: int = 15600
    gcs: tuple[tuple[str, int], ...] = ()
    key_file: str | None = None
    accept_provisioning: bool = False
    #: ``[autopilot] key_file``: signing key of the autopilot link
    autopilot_key_file: str | None = None


@dataclass(frozen=True)
class VehicleSettings:
    id: int
    index: int
    network_port: int
    max_speed_mps: float
    min_speed_mps: float
    max_accel_mps2: float
    altitude_m: float | None
    takeoff_alt_m: float | None = None
    sysid: int | None = None


@dataclass(frozen=True)
class CompanionConfig:
    formation: Formation
    origin: GeoPoint
    companion: CompanionSettings
    network: NetworkSettings
    vehicles: tuple[VehicleSettings, ...]
    source: str = "<config>"
    guidance: GuidanceSettings = GuidanceSettings()

    def guidance_config(self) -> GuidanceConfig:
        """The guidance configuration this formation file flies (:mod:`.guidance_settings`);
        the algorithm is ``companion.algorithm`` (which ``--algorithm`` overrides)."""
        return replace(self.guidance, algorithm=self.companion.algorithm).build(
            self.formation.params, max_speed_mps=[v.max_speed_mps for v in self.vehicles],
            min_speed_mps=[v.min_speed_mps for v in self.vehicles],
            max_accel_mps2=[v.max_accel_mps2 for v in self.vehicles],
            ref_velocity_mps=self.companion.cruise_velocity_mps)

    @property
    def ids(self) -> tuple[int, ...]:
        return self.formation.ids

    def index_of(self, vehicle_id: int) -> int:
        try:
            return self.formation.ids.index(vehicle_id)
        except ValueError:
            raise ConfigError("--id", f"vehicle id {vehicle_id} is not in {self.source} "
                                      f"(ids: {', '.join(map(str, self.formation.ids))})") from None

    @property
    def initial_slots_m(self) -> np.ndarray:
        return np.array(self.formation.positions_m, float)


_KEY_RE = re.compile(r"^\s*([A-Za-z0-9_]+)\s*=")
_HEADER_RE = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.-]+)\s*\]\]?")


def _core_text(text: str) -> str:
    """The file with companion tables and keys blanked (line numbers kept)."""
    out, table = [], None
    for line in text.splitlines():
        m = _HEADER_RE.match(line)
        if m:
            table = m.group(1)
            out.append("" if table in COMPANION_TABLES else line)
            continue
        if table in COMPANION_TABLES:
            out.append("")
            continue
        k = _KEY_RE.match(line)
        if table == "vehicle" and k and k.group(1) in COMPANION_VEHICLE_KEYS:
            out.append("")
            continue
        out.append(line)
    return "\n".join(out) + "\n"


def _line(text: str, table: str, key: str, index: int = 0) -> int | None:
    path = f"{table}[{index}].{key}" if table == "vehicle" else f"{table}.{key}"
    return key_lines(text).get(path)


def _num(text, table, key, value, *, lo=None, lo_open=False, hi=None, idx=0, label=None) -> float:
    label = label or f"{table}.{key}"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(label, f"must be a finite number, got {value!r}", _line(text, table, key, idx))
    v = float(value)
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ConfigError(label, f"must be {'>' if lo_open else '>='} {lo}, got {v}", _line(text, table, key, idx))
    if hi is not None and v > hi:
        raise ConfigError(label, f"must be <= {hi}, got {v}", _line(text, table, key, idx))
    return v


def _port(text, table, key, value, idx=0, label=None) -> int:
    label = label or f"{table}.{key}"
    if isinstance(value, bool) or not isinstance(value, int) or not 0 < value <= 65535:
        raise ConfigError(label, f"must be a UDP port 1..65535, got {value!r}", _line(text, table, key, idx))
    return value


def parse_hostport(s: str, key: str) -> tuple[str, int]:
    """``"127.0.0.1:14600"`` or ``"udp:127.0.0.1:14600"`` -> (host, port)."""
    if not isinstance(s, str):
        raise ConfigError(key, f"must be a string HOST:PORT, got {s!r}")
    body = s[4:] if s.startswith("udp:") else s
    host, sep, port = body.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) <= 65535:
        raise ConfigError(key, f"must be HOST:PORT (e.g. 127.0.0.1:14600), got {s!r}")
    return host, int(port)


def parse_config(text: str, source: str = "<config>") -> CompanionConfig:
    """Parse and validate the text of a companion FORMATION.toml."""
    try:
        data = loads(text, source)
    except ParameterError as exc:
        raise ConfigError(exc.key, exc.reason, exc.line) from None
    try:
        formation = parse_formation(_core_text(text), source)
    except ParameterError as exc:
        raise ConfigError(exc.key, exc.reason, exc.line) from None
    if len(formation.ids) > MAX_VEHICLES:
        raise ConfigError("vehicle", f"at most {MAX_VEHICLES} vehicles per formation, got {len(formation.ids)}")
    for fid in formation.ids:
        if fid > 255:
            raise ConfigError("vehicle.id", f"vehicle id {fid} does not fit the dialect (0..255)")

    # [origin]
    org = data.get("origin")
    if not isinstance(org, dict):
        raise ConfigError("origin", "missing [origin] table (lat_deg, lon_deg, alt_m): the one formation origin")
    for k in org:
        if k not in ("lat_deg", "lon_deg", "alt_m"):
            raise ConfigError(f"origin.{k}", "unknown key (known: alt_m, lat_deg, lon_deg)", _line(text, "origin", k))
    for k in ("lat_deg", "lon_deg"):
        if k not in org:
            raise ConfigError(f"origin.{k}", "missing")
    lat = _num(text, "origin", "lat_deg", org["lat_deg"], lo=-90, hi=90)
    lon = _num(text, "origin", "lon_deg", org["lon_deg"], lo=-180, hi=180)
    alt = _num(text, "origin", "alt_m", org.get("alt_m", 0.0))
    origin = GeoPoint(lat, lon, alt)

    # [companion]
    comp = data.get("companion", {})
    if not isinstance(comp, dict):
        raise ConfigError("companion", "must be a table")
    defaults = CompanionSettings()
    known = set(CompanionSettings.__dataclass_fields__)
    vals: dict = {}
    for k, v in comp.items():
        if k not in known:
            raise ConfigError(f"companion.{k}", f"unknown key (known: {', '.join(sorted(known))})",
                              _line(text, "companion", k))
        if k == "algorithm":
            try:
                vals[k] = Algorithm(v)
            except ValueError:
                raise ConfigError("companion.algorithm", f"must be 'fcfca' or 'baseline', got {v!r}",
                                  _line(text, "companion", k)) from None
        elif k == "cruise_velocity_mps":
            if (not isinstance(v, list) or len(v) != 2
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
                raise ConfigError("companion.cruise_velocity_mps", f"must be [north, east] m/s, got {v!r}",
                                  _line(text, "companion", k))
            vals[k] = (float(v[0]), float(v[1]))
        elif k in ("rate_hz", "state_rate_hz", "status_rate_hz", "time_scale", "max_speed_mps",
                   "max_accel_mps2", "peer_timeout_s", "autopilot_timeout_s", "altitude_gain",
                   "late_hold_s", "input_age_hold_s", "path_lead_max_m"):
            vals[k] = _num(text, "companion", k, v, lo=0, lo_open=True)
        elif k == "takeoff_alt_m":
            vals[k] = _num(text, "companion", k, v, lo=0, lo_open=True, hi=1000)
        else:
            vals[k] = _num(text, "companion", k, v, lo=0)
    settings = replace(defaults, **vals)
    if settings.rate_hz > 200:
        raise ConfigError("companion.rate_hz", f"must be <= 200, got {settings.rate_hz}")
    if settings.peer_timeout_s * settings.rate_hz < 2:
        raise ConfigError("companion.peer_timeout_s", "must cover at least two guidance periods")
    if settings.lost_after_s <= max(settings.peer_timeout_s, 3.0):
        raise ConfigError("companion.lost_after_s",
                          f"must exceed peer_timeout_s ({settings.peer_timeout_s:g} s) and the autopilots' "
                          f"3 s setpoint timeout (a lost vehicle has stopped flying its last setpoint), "
                          f"got {settings.lost_after_s:g}", _line(text, "companion", "lost_after_s"))
    if settings.reform_after_s and settings.reform_after_s < settings.lost_after_s:
        raise ConfigError("companion.reform_after_s",
                          f"must be 0 (off) or >= lost_after_s ({settings.lost_after_s:g} s), "
                          f"got {settings.reform_after_s:g}", _line(text, "companion", "reform_after_s"))
    if "late_hold_s" not in vals:
        settings = replace(settings, late_hold_s=max(defaults.late_hold_s, 2.0 / settings.rate_hz))
    elif settings.late_hold_s * settings.rate_hz < 1.0 - 1e-9:
        raise ConfigError("companion.late_hold_s", f"must be at least one guidance period "
                          f"({1.0 / settings.rate_hz:g} s), got {settings.late_hold_s:g}",
                          _line(text, "companion", "late_hold_s"))
    if "input_age_hold_s" not in vals:
        settings = replace(settings, input_age_hold_s=min(settings.autopilot_timeout_s, max(
            defaults.input_age_hold_s, 3.0 / settings.state_rate_hz)))
    else:
        if settings.input_age_hold_s * settings.state_rate_hz < 2.0 - 1e-9:
            raise ConfigError("companion.input_age_hold_s", f"must cover at least two peer-state periods "
                              f"({2.0 / settings.state_rate_hz:g} s), got {settings.input_age_hold_s:g}",
                              _line(text, "companion", "input_age_hold_s"))
        if settings.input_age_hold_s > settings.autopilot_timeout_s:
            raise ConfigError("companion.input_age_hold_s", f"must not exceed autopilot_timeout_s "
                              f"({settings.autopilot_timeout_s:g} s: beyond it the stream stops), got "
                              f"{settings.input_age_hold_s:g}", _line(text, "companion", "input_age_hold_s"))

    # [network]
    net = data.get("network", {})
    if not isinstance(net, dict):
        raise ConfigError("network", "must be a table")
    for k in net:
        if k not in ("host", "base_port", "gcs", "key_file", "accept_provisioning"):
            raise ConfigError(f"network.{k}", "unknown key (known: accept_provisioning, base_port, gcs, host, "
                                              "key_file)", _line(text, "network", k))
    host = net.get("host", "127.0.0.1")
    if not isinstance(host, str) or not host:
        raise ConfigError("network.host", f"must be an IP address string, got {host!r}", _line(text, "network", "host"))
    base = _port(text, "network", "base_port", net.get("base_port", 15600))
    gcs_raw = net.get("gcs", [])
    if not isinstance(gcs_raw, list):
        raise ConfigError("network.gcs", "must be a list of HOST:PORT strings", _line(text, "network", "gcs"))
    gcs = tuple(parse_hostport(g, f"network.gcs[{i}]") for i, g in enumerate(gcs_raw))
    key_file = net.get("key_file")
    if key_file is not None and (not isinstance(key_file, str) or not key_file):
        raise ConfigError("network.key_file", f"must be a file path string, got {key_file!r}",
                          _line(text, "network", "key_file"))
    accept = net.get("accept_provisioning", False)
    if not isinstance(accept, bool):
        raise ConfigError("network.accept_provisioning", f"must be true or false, got {accept!r}",
                          _line(text, "network", "accept_provisioning"))
    ap = data.get("autopilot", {})
    if not isinstance(ap, dict):
        raise ConfigError("autopilot", "must be a table")
    for k in ap:
        if k != "key_file":
            raise ConfigError(f"autopilot.{k}", "unknown key (known: key_file)", _line(text, "autopilot", k))
    ap_key_file = ap.get("key_file")
    if ap_key_file is not None and (not isinstance(ap_key_file, str) or not ap_key_file):
        raise ConfigError("autopilot.key_file", f"must be a file path string, got {ap_key_file!r}",
                          _line(text, "autopilot", "key_file"))
    network = NetworkSettings(host, base, gcs, key_file, accept, ap_key_file)

    # per-vehicle companion keys
    vehicles = []
    for idx, v in enumerate(data.get("vehicle", [])):
        vid = formation.ids[idx]
        lab = lambda k: f"vehicle[{idx}].{k} (id {vid})"  # noqa: E731
        port = v.get("network_port", base + idx)
        port = _port(text, "vehicle", "network_port", port, idx, lab("network_port"))
        vmax = _num(text, "vehicle", "max_speed_mps", v.get("max_speed_mps", settings.max_speed_mps),
                    lo=0, lo_open=True, idx=idx, label=lab("max_speed_mps"))
        vmin = _num(text, "vehicle", "min_speed_mps", v.get("min_speed_mps", settings.min_speed_mps),
                    lo=0, idx=idx, label=lab("min_speed_mps"))
        amax = _num(text, "vehicle", "max_accel_mps2", v.get("max_accel_mps2", settings.max_accel_mps2),
                    lo=0, lo_open=True, idx=idx, label=lab("max_accel_mps2"))
        if vmin >= vmax:
            raise ConfigError(lab("min_speed_mps"), f"must be below max_speed_mps ({vmax})",
                              _line(text, "vehicle", "min_speed_mps", idx))
        speed = math.hypot(*settings.cruise_velocity_mps)
        if not vmin <= speed <= vmax:
            raise ConfigError(lab("max_speed_mps"), f"cruise speed {speed:.3g} m/s is outside the envelope "
                                                    f"[{vmin}, {vmax}] m/s")
        alt_v = v.get("altitude_m")
        alt_v = None if alt_v is None else _num(text, "vehicle", "altitude_m", alt_v, idx=idx, label=lab("altitude_m"))
        tko = v.get("takeoff_alt_m", settings.takeoff_alt_m)
        tko = None if tko is None else _num(text, "vehicle", "takeoff_alt_m", tko, lo=0, lo_open=True, hi=1000,
                                            idx=idx, label=lab("takeoff_alt_m"))
        sysid = v.get("sysid")
        if sysid is not None and (isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 250):
            raise ConfigError(lab("sysid"), f"must be a MAVLink system id 1..250, got {sysid!r}",
                              _line(text, "vehicle", "sysid", idx))
        vehicles.append(VehicleSettings(vid, idx, port, vmax, vmin, amax, alt_v, tko, sysid))
    sysids = [v.sysid for v in vehicles]
    for i, sid in enumerate(sysids):
        if sid is not None and sysids.index(sid) != i:
            raise ConfigError(f"vehicle[{i}].sysid (id {vehicles[i].id})",
                              f"sysid {sid} is also vehicle id {vehicles[sysids.index(sid)].id}'s")
    ports = [v.network_port for v in vehicles]
    for i, p in enumerate(ports):
        if ports.index(p) != i:
            raise ConfigError(f"vehicle[{i}].network_port (id {vehicles[i].id})",
                              f"port {p} is also used by vehicle id {vehicles[ports.index(p)].id}")
    core_margin = formation.params.margin_m
    if settings.plan_margin_m and core_margin and settings.plan_margin_m != core_margin:
        raise ConfigError("companion.plan_margin_m", f"{settings.plan_margin_m} contradicts params.margin_m = "
                                                     f"{core_margin}; set one of them",
                          _line(text, "companion", "plan_margin_m"))
    if not settings.plan_margin_m and core_margin:
        settings = replace(settings, plan_margin_m=core_margin)
    if settings.plan_margin_m:
        try:
            formation = replace(formation, params=replace(formation.params, margin_m=settings.plan_margin_m))
        except ParameterError as exc:
            raise ConfigError("companion.plan_margin_m", exc.reason, _line(text, "companion", "plan_margin_m")) from None
    try:
        guidance = GuidanceSettings.from_table(data.get("guidance", {}), settings.algorithm)
    except ParameterError as exc:
        table_key = exc.key.partition(".")[2]
        raise ConfigError(exc.key, exc.reason, _line(text, "guidance", table_key) if table_key else None) from None
    # the slot assignment is the formation's ([params] assignment): the consensus
    # digest covers the slots it gives, and every companion recomputes them
    guidance = replace(guidance, assignment=Assignment(formation.assignment))
    return CompanionConfig(formation, origin, settings, network, tuple(vehicles), source, guidance)


def load_config(path: str | Path) -> CompanionConfig:
    """Read and parse ``path``; a missing file is a :class:`ConfigError` naming it."""
    p = Path(path)
    try:
        text = read_text(p)
    except InputFileError as exc:
        raise ConfigError(f"--config {p}", exc.reason) from None
    cfg = parse_config(text, str(p))
    kf = cfg.network.key_file
    if kf is not None and not Path(kf).is_absolute():
        cfg = replace(cfg, network=replace(cfg.network, key_file=str(p.parent / kf)))
    akf = cfg.network.autopilot_key_file
    if akf is not None and not Path(akf).is_absolute():
        cfg = replace(cfg, network=replace(cfg.network, autopilot_key_file=str(p.parent / akf)))
    return cfg


def load_key(path: str | Path, key: str = "--key") -> bytes:
    """The formation signing key in ``path``: refused (naming the file) when it
    cannot be read, group/other may read it, or it is not 64 hex digits / 32 bytes."""
    try:
        return read_key_file(Path(path))
    except SigningError as exc:
        raise ConfigError(key, str(exc)) from None


def with_network(cfg: CompanionConfig, host: str, base_port: int) -> CompanionConfig:
    """``--network udp:HOST:BASE``: every vehicle at BASE + its index."""
    vs = tuple(replace(v, network_port=base_port + v.index) for v in cfg.vehicles)
    return replace(cfg, network=replace(cfg.network, host=host, base_port=base_port), vehicles=vs)
