"""Scenario files: one loader that turns TOML text into a frozen, validated :class:`Scenario`.

A scenario says which vehicles fly (type, dynamics limits, σ_i, position-holding
noise, start), the formation parameters, a timeline of events (swap two vehicles,
rotate several, or load a new configuration), the algorithm, faults, duration and
seed. The format is described in ``docs/scenarios.md``; the shipped files are in
``scenarios/*.toml``.

Unknown keys and impossible values raise :class:`fcfca_uav.core.ParameterError`
naming the dotted key (``vehicle[2].limits.max_speed_mps``) and, where it can be
found, the line. Parsing takes text, not a path: reading the file is the caller's
business (:func:`load_scenario` does both for the CLI).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from sitl_harness import dynamics as dyn

from fcfca_uav.core import FormationParams, ParameterError
from fcfca_uav.core.guidance import Algorithm, Avoidance, Scaling
from fcfca_uav.core.coordination import CheckMode
from fcfca_uav.core.solver import Assignment, SolverKind
from fcfca_uav.core.tomlkeys import key_lines, line_of, loads

VEHICLE_TYPES = {
    "multirotor": dyn.VehicleLimits.multirotor,
    "fixed_wing": dyn.VehicleLimits.fixed_wing,
    "supersonic_missile": dyn.VehicleLimits.supersonic_missile,
}
TOP_KEYS = {"name", "description", "duration_s", "seed", "algorithm", "rate_hz", "formed_hold_s", "formed_gap_s",
            "formation", "guidance", "vehicles", "vehicle", "event", "fault", "paper"}
FORMATION_KEYS = {"sigma_m", "k_c", "d_s_m", "mu_m", "t_c_s", "k_qp", "lateral_only", "heading_deg",
                  "corridor_width_m", "corridor_center_m", "margin_m", "cruise_speed_mps", "altitude_m",
                  "assignment"}
FORMATION_REQUIRED = ("sigma_m", "k_c", "d_s_m", "mu_m", "t_c_s", "k_qp", "cruise_speed_mps")
GUIDANCE_KEYS = {"scaling", "mode", "solver", "separation_gain", "max_accel_mps2", "creep_periods",
                 "avoidance", "early_restoration", "track_gain_per_s"}
DEFAULT_KEYS = {"type", "limits", "noise"}
VEHICLE_KEYS = {"id", "position_m", "slot_m", "velocity_mps", "type", "limits", "noise", "sigma_m"}
EVENT_KEYS = {"t_s", "swap", "rotate", "targets", "label"}
FAULT_KEYS = {"kind", "vehicles", "start_s", "end_s", "probability", "latency_s"}
FAULT_KINDS = ("packet_loss", "latency", "dropout")
PAPER_KEYS = {"source", "pair", "forming_time_fcfca_s", "forming_time_baseline_s",
              "forming_time_reduction_pct", "min_distance_baseline_m", "min_distance_fcfca_m",
              "transition_m", "group_cost_m", "chain_effect_baseline", "chain_effect_fcfca"}
#: Default position-holding deviation per axis, as a fraction of σ_i (see ``_noise``).
HOLD_SIGMA_FRACTION = 1.0 / 3.0
LIMIT_KEYS = {f.name for f in fields(dyn.VehicleLimits)} - {"vehicle_type"}
NOISE_KEYS = {f.name for f in fields(dyn.NoiseConfig)}


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle: its id, dynamics limits and noise, σ_i, start and first slot.

    ``position_m`` and ``slot_m`` are [north, east] metres relative to the formation
    reference point at t = 0; ``velocity_mps`` is the ground velocity at t = 0.
    """

    id: int
    type: str
    limits: dyn.VehicleLimits
    noise: dyn.NoiseConfig
    sigma_m: float
    position_m: tuple[float, float]
    slot_m: tuple[float, float]
    velocity_mps: tuple[float, float]


@dataclass(frozen=True)
class Event:
    """At ``t_s`` the formation receives the configuration ``targets_m`` ((n, 2), relative)."""

    t_s: float
    kind: str                   # "swap", "rotate" or "targets"
    label: str
    targets_m: np.ndarray = field(compare=False)
    movers: tuple[int, ...] = ()   # vehicle indices whose slot changed


@dataclass(frozen=True)
class Fault:
    """A fault on some vehicles' link between ``start_s`` and ``end_s``.

    * ``packet_loss``: each guidance period, the vehicle's state report and the
      command to it are each lost with ``probability`` (the guidance then
      dead-reckons from the last report; the vehicle flies its last command).
    * ``latency``: the guidance sees the vehicle's state ``latency_s`` old.
    * ``dropout``: the vehicle's companion stops; no fresh setpoints, so the
      autopilot's failsafe takes over (HOLD: loiter or hover where it is).
    """

    kind: str
    vehicles: tuple[int, ...]   # indices
    start_s: float
    end_s: float
    probability: float = 0.0
    latency_s: float = 0.0


@dataclass(frozen=True)
class PaperFigures:
    """The paper's published numbers for this scenario, printed alongside ours (data, not results)."""

    source: str = ""
    pair: tuple[int, int] | None = None          # vehicle ids of the pair the paper plots
    forming_time_fcfca_s: float | None = None
    forming_time_baseline_s: float | None = None
    forming_time_reduction_pct: float | None = None
    min_distance_baseline_m: float | None = None
    min_distance_fcfca_m: float | None = None
    transition_m: dict[int, tuple[float, float]] = field(default_factory=dict)
    group_cost_m: float | None = None
    chain_effect_baseline: int | None = None
    chain_effect_fcfca: int | None = None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (frozen). Indices below are vehicle positions in ``ids``."""

    name: str
    description: str
    source: str
    params: FormationParams
    ids: tuple[int, ...]
    vehicles: tuple[VehicleSpec, ...]
    cruise_velocity_mps: tuple[float, float]
    altitude_m: float
    algorithm: Algorithm
    scaling: Scaling
    mode: CheckMode
    solver: SolverKind
    separation_gain: float
    creep_periods: float
    avoidance: Avoidance
    early_restoration: bool
    track_gain_per_s: float | None
    max_accel_mps2: tuple[float, ...]
    events: tuple[Event, ...]
    faults: tuple[Fault, ...]
    duration_s: float
    rate_hz: float
    seed: int
    formed_hold_s: float
    formed_gap_s: float
    paper: PaperFigures
    assignment: Assignment = Assignment.FIXED

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def slots_m(self) -> np.ndarray:
        return np.array([v.slot_m for v in self.vehicles], float)

    def index_of(self, vid: int) -> int:
        return self.ids.index(vid)


class _Ctx:
    def __init__(self, text: str, source: str) -> None:
        self.lines = key_lines(text)
        self.source = source

    def err(self, path: str, reason: str) -> ParameterError:
        return ParameterError(path, reason, line_of(self.lines, path))

    def table(self, value, path: str, allowed: set[str]) -> dict:
        if not isinstance(value, dict):
            raise self.err(path, "must be a table")
        for k in value:
            if k not in allowed:
                raise self.err(f"{path}.{k}" if path else k,
                               f"unknown key (known: {', '.join(sorted(allowed))})")
        return value

    def number(self, value, path: str, *, lo: float | None = None, lo_open: bool = False,
               hi: float | None = None) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.err(path, f"must be a finite number, got {value!r}")
        v = float(value)
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise self.err(path, f"must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
        if hi is not None and v > hi:
            raise self.err(path, f"must be <= {hi:g}, got {v:g}")
        return v

    def integer(self, value, path: str, lo: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.err(path, f"must be an integer, got {value!r}")
        if lo is not None and value < lo:
            raise self.err(path, f"must be >= {lo}, got {value}")
        return int(value)

    def vec2(self, value, path: str) -> tuple[float, float]:
        if (not isinstance(value, list) or len(value) != 2
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                           for x in value)):
            raise self.err(path, f"must be [north, east] (two finite numbers), got {value!r}")
        return float(value[0]), float(value[1])

    def choice(self, value, path: str, options) -> str:
        opts = [getattr(o, "value", o) for o in options]
        if value not in opts:
            raise self.err(path, f"must be one of {opts}, got {value!r}")
        return value

    def string(self, value, path: str) -> str:
        if not isinstance(value, str):
            raise self.err(path, f"must be a string, got {value!r}")
        return value


def _limits(ctx: _Ctx, vtype: str, overrides: dict, path: str, own: dict) -> dyn.VehicleLimits:
    """``overrides``: [vehicles].limits updated by the vehicle's own ``own`` limits; an
    error names the table the offending value came from."""
    where = lambda k: f"{path}.limits.{k}" if k in own else f"vehicles.limits.{k}"  # noqa: E731
    for k, v in overrides.items():
        if k not in LIMIT_KEYS:
            raise ctx.err(where(k), f"unknown key (known: {', '.join(sorted(LIMIT_KEYS))})")
        ctx.number(v, where(k))
    try:
        return VEHICLE_TYPES[vtype](**overrides)
    except ValueError as exc:
        key = str(exc).split(":", 1)[0]
        if key in LIMIT_KEYS and key not in overrides:   # a factory default clashes with an override
            key_path = f"{path}.limits" if own else "vehicles.limits"
        else:
            key_path = where(key) if key in LIMIT_KEYS else f"{path}.limits"
        raise ctx.err(key_path, str(exc).split(":", 1)[-1].strip()) from None


def _noise(ctx: _Ctx, values: dict, sigma_m: float, path: str) -> dyn.NoiseConfig:
    kw = {}
    for k, v in values.items():
        if k not in NOISE_KEYS:
            raise ctx.err(f"{path}.noise.{k}", f"unknown key (known: {', '.join(sorted(NOISE_KEYS))})")
        if k == "wind_ned_mps":
            if not isinstance(v, list) or len(v) != 3:
                raise ctx.err(f"{path}.noise.{k}", f"must be [north, east, down] m/s, got {v!r}")
            kw[k] = tuple(ctx.number(x, f"{path}.noise.{k}") for x in v)
        else:
            kw[k] = ctx.number(v, f"{path}.noise.{k}")
    # σ_i read as the paper uses it: k_c·σ_ij bounds a formed pair's error (μ ± k_c σ_ij,
    # Section III.A), so the per-axis deviation is σ_i / 3 (docs/scenarios.md, "Noise")
    kw.setdefault("position_sigma_m", HOLD_SIGMA_FRACTION * sigma_m)
    try:
        return dyn.NoiseConfig(**kw)
    except ValueError as exc:
        key = str(exc).split(":", 1)[0]
        raise ctx.err(f"{path}.noise.{key}", str(exc).split(":", 1)[-1].strip()) from None


def _event(ctx: _Ctx, e, i: int, ids: list[int], slots: np.ndarray, duration: float) -> Event:
    path = f"event[{i}]"
    ctx.table(e, path, EVENT_KEYS)
    if "t_s" not in e:
        raise ctx.err(path, "missing t_s")
    t = ctx.number(e["t_s"], f"{path}.t_s", lo=0.0)
    if t >= duration:
        raise ctx.err(f"{path}.t_s", f"{t:g} s is not before the end of the run (duration_s = {duration:g})")
    kinds = [k for k in ("swap", "rotate", "targets") if k in e]
    if len(kinds) != 1:
        raise ctx.err(path, "needs exactly one of swap = [a, b], rotate = [a, b, ...], targets = {id = [n, e]}")
    kind = kinds[0]
    new = slots.copy()
    label = e.get("label")
    if kind in ("swap", "rotate"):
        v = e[kind]
        want = 2 if kind == "swap" else None
        if not isinstance(v, list) or (want and len(v) != want) or len(v) < 2:
            raise ctx.err(f"{path}.{kind}", "must be a list of vehicle ids" + (" (two)" if want else " (two or more)"))
        idx = []
        for vid in v:
            if isinstance(vid, bool) or not isinstance(vid, int) or vid not in ids:
                raise ctx.err(f"{path}.{kind}", f"unknown vehicle id {vid!r} (ids: {ids})")
            idx.append(ids.index(vid))
        if len(set(idx)) != len(idx):
            raise ctx.err(f"{path}.{kind}", "a vehicle appears twice")
        for a, b in zip(idx, idx[1:] + idx[:1]):
            new[a] = slots[b]          # each takes the next one's slot
        movers = tuple(idx)
        label = label or (f"swap v{v[0]} and v{v[1]}" if kind == "swap" else "rotate " + " → ".join(f"v{x}" for x in v))
    else:
        tg = e["targets"]
        if not isinstance(tg, dict) or not tg:
            raise ctx.err(f"{path}.targets", 'must be a table of vehicle id = [north, east], e.g. { "2" = [0, 0] }')
        movers = []
        for key, val in tg.items():
            if not re.fullmatch(r"\d+", key) or int(key) not in ids:
                raise ctx.err(f"{path}.targets.{key}", f"unknown vehicle id {key!r} (ids: {ids})")
            k = ids.index(int(key))
            new[k] = ctx.vec2(val, f"{path}.targets.{key}")
            movers.append(k)
        movers = tuple(sorted(movers))
        label = label or "new configuration"
    if label is not None:
        ctx.string(label, f"{path}.label")
    return Event(t, kind, label, new, movers)


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Parse and validate a scenario file's text."""
    data = loads(text, source)
    ctx = _Ctx(text, source)
    ctx.table(data, "", TOP_KEYS)
    for key in ("formation", "vehicle"):
        if key not in data:
            raise ctx.err(key, f"missing [{key}]" if key == "formation" else "missing [[vehicle]] entries")
    name = ctx.string(data.get("name", Path(source).stem), "name")
    desc = ctx.string(data.get("description", ""), "description")
    duration = ctx.number(data.get("duration_s", 300.0), "duration_s", lo=0.0, lo_open=True)
    seed = ctx.integer(data.get("seed", 0), "seed", lo=0)
    algorithm = Algorithm(ctx.choice(data.get("algorithm", "fcfca"), "algorithm", Algorithm))
    rate = ctx.number(data.get("rate_hz", 10.0), "rate_hz", lo=0.0, lo_open=True)
    try:
        dyn.periods_per_tick(rate)
    except ValueError as exc:
        raise ctx.err("rate_hz", str(exc).split(":", 1)[-1].strip()) from None
    except OverflowError:       # a denormal rate (1e-320 Hz): physics periods per tick overflow
        raise ctx.err("rate_hz", f"{rate!r} Hz does not divide the physics rate {dyn.PHYSICS_RATE_HZ} Hz") from None
    hold = ctx.number(data.get("formed_hold_s", 5.0), "formed_hold_s", lo=0.0)
    gap = ctx.number(data.get("formed_gap_s", 1.0), "formed_gap_s", lo=0.0)
    if gap > hold:
        raise ctx.err("formed_gap_s", f"must not exceed formed_hold_s ({hold:g} s), got {gap:g}")

    f = ctx.table(data["formation"], "formation", FORMATION_KEYS)
    for k in FORMATION_REQUIRED:
        if k not in f:
            raise ctx.err(f"formation.{k}", "missing")
    num = {k: ctx.number(f[k], f"formation.{k}") for k in FORMATION_REQUIRED}
    lateral = f.get("lateral_only", True)
    if not isinstance(lateral, bool):
        raise ctx.err("formation.lateral_only", "must be true or false")
    heading = ctx.number(f.get("heading_deg", 0.0), "formation.heading_deg")
    cruise = ctx.number(f["cruise_speed_mps"], "formation.cruise_speed_mps", lo=0.0)
    altitude = ctx.number(f.get("altitude_m", 100.0), "formation.altitude_m", lo=0.0, lo_open=True)
    margin = ctx.number(f.get("margin_m", 0.0), "formation.margin_m", lo=0.0)
    corridor = None
    if "corridor_width_m" in f:
        corridor = ctx.number(f["corridor_width_m"], "formation.corridor_width_m", lo=0.0, lo_open=True) / 2.0
    center = ctx.vec2(f["corridor_center_m"], "formation.corridor_center_m") if "corridor_center_m" in f else (0.0, 0.0)

    dflt = ctx.table(data.get("vehicles", {}), "vehicles", DEFAULT_KEYS)
    vehicles = data["vehicle"]
    if not isinstance(vehicles, list) or len(vehicles) < 2:
        raise ctx.err("vehicle", "need at least two [[vehicle]] entries")
    ids: list[int] = []
    specs_raw = []
    for i, v in enumerate(vehicles):
        path = f"vehicle[{i}]"
        ctx.table(v, path, VEHICLE_KEYS)
        for k in ("id", "position_m"):
            if k not in v:
                raise ctx.err(f"{path}.{k}", "missing")
        vid = ctx.integer(v["id"], f"{path}.id", lo=0)
        if vid in ids:
            raise ctx.err(f"{path}.id", f"duplicate vehicle id {vid}")
        ids.append(vid)
        vtype = v.get("type", dflt.get("type"))
        if vtype is None:
            raise ctx.err(f"{path}.type", f"missing (here or in [vehicles]); one of {sorted(VEHICLE_TYPES)}")
        ctx.choice(vtype, f"{path}.type" if "type" in v else "vehicles.type", sorted(VEHICLE_TYPES))
        lim = {}
        for src, p in ((dflt.get("limits", {}), "vehicles"), (v.get("limits", {}), path)):
            if not isinstance(src, dict):
                raise ctx.err(f"{p}.limits", "must be a table of VehicleLimits fields")
            for k in src:
                if k not in LIMIT_KEYS:
                    raise ctx.err(f"{p}.limits.{k}", f"unknown key (known: {', '.join(sorted(LIMIT_KEYS))})")
            lim.update(src)
        sigma = ctx.number(v.get("sigma_m", num["sigma_m"]), f"{path}.sigma_m" if "sigma_m" in v else "formation.sigma_m", lo=0.0)
        noise = {}
        for src, p in ((dflt.get("noise", {}), "vehicles"), (v.get("noise", {}), path)):
            if not isinstance(src, dict):
                raise ctx.err(f"{p}.noise", "must be a table of NoiseConfig fields")
            for k in src:
                if k not in NOISE_KEYS:
                    raise ctx.err(f"{p}.noise.{k}", f"unknown key (known: {', '.join(sorted(NOISE_KEYS))})")
            noise.update(src)
        limits = _limits(ctx, vtype, lim, path, v.get("limits", {}))
        nz = _noise(ctx, noise, sigma, path)
        pos = ctx.vec2(v["position_m"], f"{path}.position_m")
        slot = ctx.vec2(v["slot_m"], f"{path}.slot_m") if "slot_m" in v else pos
        specs_raw.append((vid, vtype, limits, nz, sigma, pos, slot, v, path))

    hu = (math.cos(math.radians(heading)), math.sin(math.radians(heading)))
    ref_v = (cruise * hu[0], cruise * hu[1])
    specs = []
    for vid, vtype, limits, nz, sigma, pos, slot, v, path in specs_raw:
        if "velocity_mps" in v:
            vel = ctx.vec2(v["velocity_mps"], f"{path}.velocity_mps")
        else:
            vel = ref_v
        sp = math.hypot(*vel)
        if not limits.min_speed_mps <= sp <= limits.max_speed_mps:
            key = f"{path}.velocity_mps" if "velocity_mps" in v else "formation.cruise_speed_mps"
            raise ctx.err(key, f"{sp:.4g} m/s is outside vehicle {vid}'s speed envelope "
                               f"[{limits.min_speed_mps:g}, {limits.max_speed_mps:g}] m/s ({vtype})")
        specs.append(VehicleSpec(vid, vtype, limits, nz, sigma, pos, slot, vel))

    try:
        params = FormationParams(
            sigma_m=tuple(s.sigma_m for s in specs), k_c=num["k_c"], d_s_m=num["d_s_m"], mu_m=num["mu_m"],
            t_c_s=num["t_c_s"], k_qp=num["k_qp"], lateral_only=lateral, heading_rad=math.radians(heading),
            corridor_m=corridor, corridor_center_m=center, margin_m=margin)
    except ParameterError as exc:
        key = exc.key.split(".")[-1]
        key = {"corridor_m": "corridor_width_m", "heading_rad": "heading_deg"}.get(key, key)
        m = re.match(r"vehicle\[(\d+)\]", exc.key)
        raise ctx.err(f"{exc.key}" if m else f"formation.{key}", exc.reason) from None
    slots = np.array([s.slot_m for s in specs], float)
    try:
        params.check_targets(slots)
    except ParameterError as exc:
        raise ctx.err(exc.key.replace("target_m", "slot_m"), exc.reason) from None

    assignment = Assignment(ctx.choice(f.get("assignment", "fixed"), "formation.assignment", Assignment))
    if isinstance(data.get("guidance"), dict) and "assignment" in data["guidance"]:
        # one spelling: the assignment is the formation's (docs/scenarios.md)
        raise ctx.err("guidance.assignment", "not a [guidance] key: set it as formation.assignment "
                                             "(params.assignment in a formation file)")
    g = ctx.table(data.get("guidance", {}), "guidance", GUIDANCE_KEYS)
    scaling = Scaling(ctx.choice(g.get("scaling", "common"), "guidance.scaling", Scaling))
    mode = CheckMode(ctx.choice(g.get("mode", "safe"), "guidance.mode", CheckMode))
    solver = SolverKind(ctx.choice(g.get("solver", "default"), "guidance.solver", SolverKind))
    sep = ctx.number(g.get("separation_gain", 1.0), "guidance.separation_gain", lo=0.0)
    creep = ctx.number(g.get("creep_periods", 2.0), "guidance.creep_periods", lo=0.0)
    avoid = Avoidance(ctx.choice(g.get("avoidance", "priority"), "guidance.avoidance", Avoidance))
    early = g.get("early_restoration", True)
    if not isinstance(early, bool):
        raise ctx.err("guidance.early_restoration", f"must be true or false, got {early!r}")
    track = (ctx.number(g["track_gain_per_s"], "guidance.track_gain_per_s", lo=0.0)
             if "track_gain_per_s" in g else None)
    if "max_accel_mps2" in g:
        amax = (ctx.number(g["max_accel_mps2"], "guidance.max_accel_mps2", lo=0.0, lo_open=True),) * len(specs)
    else:
        # the guidance may ask for what the airframe can do in every direction
        amax = tuple(min(s.limits.max_accel_mps2, s.limits.max_lateral_accel_mps2) for s in specs)
    for s in specs:
        if not s.limits.min_speed_mps <= cruise <= s.limits.max_speed_mps:
            raise ctx.err("formation.cruise_speed_mps",
                          f"{cruise:g} m/s is outside vehicle {s.id}'s envelope "
                          f"[{s.limits.min_speed_mps:g}, {s.limits.max_speed_mps:g}] m/s")

    events_raw = data.get("event", [])
    if not isinstance(events_raw, list):
        raise ctx.err("event", "must be [[event]] entries")
    events = []
    cur = slots
    last_t = -1.0
    for i, e in enumerate(events_raw):
        ev = _event(ctx, e, i, ids, cur, duration)
        if ev.t_s <= last_t:
            raise ctx.err(f"event[{i}].t_s", "events must be in increasing time order")
        try:
            params.check_targets(ev.targets_m)
        except ParameterError as exc:
            raise ctx.err(f"event[{i}]", exc.reason) from None
        events.append(ev)
        cur, last_t = ev.targets_m, ev.t_s

    faults_raw = data.get("fault", [])
    if not isinstance(faults_raw, list):
        raise ctx.err("fault", "must be [[fault]] entries")
    faults = []
    for i, fl in enumerate(faults_raw):
        path = f"fault[{i}]"
        ctx.table(fl, path, FAULT_KEYS)
        if "kind" not in fl:
            raise ctx.err(f"{path}.kind", f"missing; one of {list(FAULT_KINDS)}")
        kind = ctx.choice(fl["kind"], f"{path}.kind", FAULT_KINDS)
        vs = fl.get("vehicles", ids)
        if not isinstance(vs, list) or not vs or any(isinstance(x, bool) or x not in ids for x in vs):
            raise ctx.err(f"{path}.vehicles", f"must be a non-empty list of vehicle ids from {ids}")
        start = ctx.number(fl.get("start_s", 0.0), f"{path}.start_s", lo=0.0)
        end = ctx.number(fl.get("end_s", duration), f"{path}.end_s", lo=0.0)
        if end <= start:
            raise ctx.err(f"{path}.end_s", f"must be after start_s ({start:g} s)")
        prob = lat = 0.0
        if kind == "packet_loss":
            if "probability" not in fl:
                raise ctx.err(f"{path}.probability", "missing (packet_loss needs a probability in [0, 1))")
            prob = ctx.number(fl["probability"], f"{path}.probability", lo=0.0)
            if prob >= 1.0:
                raise ctx.err(f"{path}.probability", f"must be < 1 (use kind = \"dropout\" for a dead link), got {prob:g}")
        elif "probability" in fl:
            raise ctx.err(f"{path}.probability", f"only packet_loss takes a probability, not {kind}")
        if kind == "latency":
            if "latency_s" not in fl:
                raise ctx.err(f"{path}.latency_s", "missing")
            lat = ctx.number(fl["latency_s"], f"{path}.latency_s", lo=0.0, lo_open=True)
            if lat > 60.0:
                raise ctx.err(f"{path}.latency_s", f"{lat:g} s is not a latency (at most 60 s)")
        elif "latency_s" in fl:
            raise ctx.err(f"{path}.latency_s", f"only latency takes latency_s, not {kind}")
        faults.append(Fault(kind, tuple(ids.index(x) for x in vs), start, end, prob, lat))

    pf = ctx.table(data.get("paper", {}), "paper", PAPER_KEYS)
    pkw: dict = {}
    for k, v in pf.items():
        if k == "source":
            pkw[k] = ctx.string(v, "paper.source")
        elif k == "pair":
            if not isinstance(v, list) or len(v) != 2 or any(x not in ids for x in v):
                raise ctx.err("paper.pair", f"must be two vehicle ids from {ids}")
            pkw[k] = (int(v[0]), int(v[1]))
        elif k == "transition_m":
            if not isinstance(v, dict):
                raise ctx.err("paper.transition_m", 'must be a table of vehicle id = [north, east]')
            tv = {}
            for vk, vv in v.items():
                if not re.fullmatch(r"\d+", vk) or int(vk) not in ids:
                    raise ctx.err(f"paper.transition_m.{vk}", f"unknown vehicle id {vk!r}")
                tv[int(vk)] = ctx.vec2(vv, f"paper.transition_m.{vk}")
            pkw[k] = tv
        elif k.startswith("chain_effect"):
            pkw[k] = ctx.integer(v, f"paper.{k}", lo=0)
        else:
            pkw[k] = ctx.number(v, f"paper.{k}")

    return Scenario(
        name=name, description=desc, source=source, params=params, ids=tuple(ids), vehicles=tuple(specs),
        cruise_velocity_mps=ref_v, altitude_m=altitude, algorithm=algorithm, scaling=scaling, mode=mode,
        solver=solver, separation_gain=sep, creep_periods=creep, avoidance=avoid,
        early_restoration=early, track_gain_per_s=track, max_accel_mps2=amax,
        events=tuple(events), faults=tuple(faults), duration_s=duration, rate_hz=rate, seed=seed,
        formed_hold_s=hold, formed_gap_s=gap, paper=PaperFigures(**pkw), assignment=assignment)


def load_scenario(path: str | Path) -> Scenario:
    """Read and parse a scenario file (:class:`~fcfca_uav.inputs.InputFileError`, a
    ParameterError naming the file, if it cannot be read or is not UTF-8 text)."""
    from fcfca_uav.inputs import read_text

    p = Path(path)
    return parse_scenario(read_text(p), str(p))
