"""N companion cores and N simulated autopilots in one process, in lockstep, seeded.

The same :class:`~fcfca_uav.companion.core.CompanionCore` the daemon runs, the same
simulated autopilots ``fcfca-sitl`` runs (:class:`sitl_harness.fleet.Fleet` with its
in-memory transport), no sockets and no clock: a formation run takes seconds instead
of minutes, and the same seed gives the same run. The end-to-end tests over loopback
UDP stay the proof that the processes do the same.

Every guidance period (``1 / rate_hz`` of simulated time):

1. the fleet advances one period (:meth:`Fleet.advance`);
2. each core receives what its autopilot sent on the ``api`` link, and what the other
   companions and the ground station sent it, through one
   :class:`sitl_harness.link.FaultyPipe` per (sender, receiver): the simulator's one
   fault model (loss, latency, jitter, cut windows), seeded;
3. commands whose time has come arrive from the ground station;
4. each running core ticks; its setpoints go to its autopilot, its formation messages
   into the pipes. A killed companion (:class:`Kill`) stops there: no more setpoints,
   its autopilot's own offboard-loss failsafe takes over, as when the process dies.

5. the ground truth (each vehicle's dynamics state, in the formation's frame) is
   sampled; a ``control`` callback, if given, sees the run so far (:class:`Flight`) and
   may send commands, kill companions, freeze an autopilot's telemetry or end the run:
   the fault matrix's rows, flown in process (:mod:`fcfca_lab.scenario.faults_in_process`).

Formation time is ``t0_s`` + the fleet's simulated time (``time_scale`` 1).

Faults on the formation network: ``net_faults`` is one
:class:`~sitl_harness.link.LinkFaults` for every pipe, or a sequence of
:class:`NetFault` windows, each in force on the links of some vehicles over an
interval of simulated time (a scenario's ``[[fault]]`` entries,
:mod:`fcfca_lab.scenario.companion_run`). Where windows overlap on a link their
faults compose (:func:`compose`) into the one :class:`LinkFaults` a
:class:`FaultyPipe` applies: a datagram is pushed into the pipe of the window in
force when it is sent, so what happens to it is decided by the simulator's model
alone.

What is recorded every period (:class:`FlightResult`): the ground truth of every
vehicle (position, velocity, applied acceleration, signed lateral acceleration, from
its dynamics state), the horizontal velocity its companion last commanded (decoded
from the setpoints on the autopilot link), and the distances the ground station sees.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

import itertools

from sitl_harness import dynamics as dyn
from sitl_harness.fleet import Fleet, FleetConfig, PortConfig
from sitl_harness.autopilot import VehicleSpec
from sitl_harness.link import NO_FAULTS, FaultyPipe, LinkFaults

from fcfca_uav.companion.config import CompanionConfig
from fcfca_uav.companion.core import CompanionCore, Event, Link
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.codec import Encoder, Parser
from fcfca_uav.mavlink.frames import geodetic_to_ned_m

#: the setpoint messages whose velocity is recorded as the companion's command, and
#: their MAVLink 2 message ids (bytes 7..9 of a frame: decoded only when they match)
_SETPOINTS = ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT")
_SETPOINT_IDS = (bytes((84, 0, 0)), bytes((86, 0, 0)))
_GLOBAL_POSITION_INT_ID = bytes((33, 0, 0))

#: The ground station's address on the in-memory formation network.
GCS_ADDR = ("127.0.0.1", 14550)
GCS_SYSID, GCS_COMPID = 255, 190


@dataclass(frozen=True)
class Command:
    """A formation command the ground station sends at simulated time ``t_s``."""

    t_s: float
    command: fm.FormationCommand


@dataclass(frozen=True)
class Kill:
    """Companion ``vehicle_id`` stops at simulated time ``t_s`` (SIGKILL)."""

    vehicle_id: int
    t_s: float


class Stop:
    """A ``control`` action: end the run after this period."""


@dataclass(frozen=True)
class NetFault:
    """``faults`` on every formation-network link to or from a vehicle of ``vehicles``
    (ids; None: every link, the ground station's included) over [``start_s``, ``end_s``)
    of simulated time. A datagram between two such vehicles meets the fault once: it is
    the link's fault, not each end's."""

    faults: LinkFaults
    vehicles: frozenset[int] | None = None
    start_s: float = 0.0
    end_s: float = math.inf

    def applies(self, src, dst) -> bool:
        return self.vehicles is None or src in self.vehicles or dst in self.vehicles


def compose(faults: Sequence[LinkFaults]) -> LinkFaults:
    """The faults of several windows in force at once on one link: a datagram passes
    only if every one lets it pass (loss 1 - prod(1 - p)), latencies and jitters add,
    a cut in any is a cut."""
    if not faults:
        return NO_FAULTS
    keep = 1.0
    for f in faults:
        keep *= 1.0 - f.loss
    return LinkFaults(loss=1.0 - keep, latency_s=sum(f.latency_s for f in faults),
                      jitter_s=sum(f.jitter_s for f in faults), cut=any(f.cut for f in faults),
                      cut_windows=tuple(w for f in faults for w in f.cut_windows))


class _ScheduledPipe:
    """One direction of one formation-network link whose faults change at fixed times:
    one :class:`FaultyPipe` per interval of constant faults (sharing one arrival count,
    so the datagrams come out in one order); a datagram goes into the pipe of the
    interval in force when it is pushed. ``t0_s``: formation time at simulated time 0."""

    def __init__(self, windows: Sequence[NetFault], rng: np.random.Generator, t0_s: float) -> None:
        order = itertools.count()
        cuts = sorted({0.0, *(w.start_s for w in windows), *(w.end_s for w in windows if math.isfinite(w.end_s))})
        self._starts: list[float] = []
        self.pipes: list[FaultyPipe] = []
        for a in cuts:
            f = compose([w.faults for w in windows if w.start_s <= a < w.end_s])
            if self.pipes and f == self.pipes[-1].faults:
                continue
            self._starts.append(t0_s + a)
            self.pipes.append(FaultyPipe(f, rng, order))

    def push(self, data: bytes, t_s: float) -> None:
        k = 0
        while k + 1 < len(self._starts) and self._starts[k + 1] <= t_s + 1e-9:
            k += 1
        self.pipes[k].push(data, t_s)

    def pop_due_keyed(self, t_s: float) -> list[tuple[float, int, bytes]]:
        if len(self.pipes) == 1:
            return self.pipes[0].pop_due_keyed(t_s)
        out = [x for p in self.pipes for x in p.pop_due_keyed(t_s)]
        out.sort(key=lambda x: (x[0], x[1]))
        return out

    @property
    def passed(self) -> int:
        return sum(p.passed for p in self.pipes)

    @property
    def dropped_loss(self) -> int:
        return sum(p.dropped_loss for p in self.pipes)

    @property
    def dropped_cut(self) -> int:
        return sum(p.dropped_cut for p in self.pipes)


@dataclass
class Flight:
    """What a ``control`` callback sees after each period: simulated time ``sim_s``,
    formation time ``now_s``, every core's events so far, the fleet (to freeze a
    vehicle's telemetry), the killed companions, and the ground truth so far:
    ``truth_ne_m[k]`` (n, 2) [north, east] m in the formation's frame and
    ``truth_speed_mps[k]`` (n,) at ``truth_t_s[k]`` (the first sample at simulated
    time 0, before the first period); ``cores`` the companion cores by vehicle id
    (read them, do not drive them)."""

    sim_s: float
    now_s: float
    events: dict[int, list[Event]]
    fleet: Fleet
    killed: set[int]
    truth_t_s: list[float]
    truth_ne_m: list[np.ndarray]
    truth_speed_mps: list[np.ndarray]
    cores: dict[int, CompanionCore] = field(default_factory=dict)

    def of(self, vehicle_id: int, name: str) -> list[Event]:
        return [e for e in self.events[vehicle_id] if e.name == name]


@dataclass
class FlightResult:
    """What a run recorded. ``min_distance_m``: the smallest horizontal distance between
    two vehicles, from the GLOBAL_POSITION_INT telemetry of their ``gcs`` links (what a
    ground station sees, as in the end-to-end tests), per period; ``last_ne_m`` each
    vehicle's last such position in the shared frame [north, east] m."""

    events: dict[int, list[Event]]
    cores: dict[int, CompanionCore]
    min_distance_m: float
    last_ne_m: dict[int, np.ndarray]
    sim_s: float
    wall_s: float
    network: dict[str, int] = field(default_factory=dict)
    #: ground truth per period, from simulated time 0: times (T,), positions (T, n, 2)
    #: [north, east] m in the formation's frame, speeds (T, n) m/s
    truth_t_s: np.ndarray | None = None
    truth_ne_m: np.ndarray | None = None
    truth_speed_mps: np.ndarray | None = None
    #: (T, n, 2) ground velocity [north, east] m/s; (T, n, 2) horizontal acceleration the
    #: airframe applied m/s^2; (T, n) signed lateral acceleration m/s^2
    #: (:func:`sitl_harness.dynamics.lateral_accel_mps2`); (T, n, 2) the horizontal
    #: velocity each companion last commanded (0 before its first setpoint)
    truth_vel_mps: np.ndarray | None = None
    truth_accel_mps2: np.ndarray | None = None
    truth_lat_accel_mps2: np.ndarray | None = None
    cmd_vel_mps: np.ndarray | None = None

    def of(self, vehicle_id: int, name: str) -> list[Event]:
        return [e for e in self.events[vehicle_id] if e.name == name]


def fly(cfg: CompanionConfig, specs: Sequence[VehicleSpec], *, duration_s: float,
        commands: Sequence[Command] = (), kills: Sequence[Kill] = (),
        net_faults: LinkFaults | Sequence[NetFault] = NO_FAULTS,
        seed: int = 0, t0_s: float = 1000.0,
        control: Callable[[Flight], Iterable[object]] | None = None,
        start_s: dict[int, float] | None = None) -> FlightResult:
    """Fly the formation of ``cfg`` (one companion per vehicle, ``specs[k]`` its
    autopilot) for ``duration_s`` simulated seconds (or until ``control`` returns
    :class:`Stop`). ``control`` returns actions: a :class:`Command` (sent now, its
    ``t_s`` ignored), a :class:`Kill` (now), :class:`Stop`. ``net_faults``: one
    :class:`LinkFaults` for every formation-network pipe, or :class:`NetFault` windows.
    ``start_s``: vehicle id -> the simulated second its companion starts (hears and
    ticks; default 0): companions engaged at different moments."""
    if len(specs) != len(cfg.ids):
        raise ValueError(f"specs: one per vehicle of {cfg.source} ({len(cfg.ids)}), got {len(specs)}")
    if cfg.companion.time_scale != 1.0:
        raise ValueError(f"{cfg.source}: companion.time_scale must be 1 in process (simulated time is the clock)")
    wall0 = time.perf_counter()
    rate = cfg.companion.rate_hz
    # in memory the ports are names only: none fixed, so any number of vehicles fits
    fleet = Fleet(FleetConfig(vehicles=tuple(specs), seed=seed, tick_hz=rate,
                              ports=PortConfig(gcs_local_base=0, api_local_base=0, api_remote_base=0)),
                  transport="memory")
    ids = cfg.ids
    cores = {vid: CompanionCore(cfg, vid, extra_gcs=(GCS_ADDR,)) for vid in ids}
    addr_of = {v.id: (cfg.network.host, v.network_port) for v in cfg.vehicles}
    vid_at = {a: vid for vid, a in addr_of.items()}
    rngs = iter(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(ids) * (len(ids) + 1)))
    # one pipe per (sender, receiver); the ground station is sender "gcs"
    if isinstance(net_faults, LinkFaults):
        pipes = {(a, b): FaultyPipe(net_faults, next(rngs)) for a in list(ids) + ["gcs"] for b in ids if a != b}
    else:
        windows = tuple(net_faults)
        for w in windows:
            if not isinstance(w, NetFault):
                raise TypeError(f"net_faults: LinkFaults or NetFault windows, got {w!r}")
        pipes = {(a, b): _ScheduledPipe([w for w in windows if w.applies(a, b)], next(rngs), t0_s)
                 for a in list(ids) + ["gcs"] for b in ids if a != b}
    gcs_enc = Encoder(GCS_SYSID, GCS_COMPID)
    pending = sorted(commands, key=lambda c: c.t_s)
    killed: set[int] = set()
    events: dict[int, list[Event]] = {vid: [] for vid in ids}
    dmin = math.inf
    telemetry = {vid: Parser() for vid in ids}
    last: dict[int, np.ndarray] = {}
    dt = 1.0 / rate
    steps = int(round(duration_s * rate))
    # ground truth in the formation's frame: each vehicle's local NED from its home, the
    # home placed once (tangent planes a few hundred metres apart differ by far less
    # than a millimetre over a formation's extent)
    home_ne = [np.asarray(geodetic_to_ned_m(sp.home.lat_deg, sp.home.lon_deg, sp.home.alt_m, cfg.origin),
                          float)[:2] for sp in specs]
    truth_t: list[float] = []
    truth_q: list[np.ndarray] = []
    truth_v: list[np.ndarray] = []
    rec_vel: list[np.ndarray] = []
    rec_acc: list[np.ndarray] = []
    rec_lat: list[np.ndarray] = []
    rec_cmd: list[np.ndarray] = []
    cmd_now = np.zeros((len(ids), 2))
    sp_parser = Parser()

    def sample() -> None:
        q, v = np.zeros((len(ids), 2)), np.zeros((len(ids), 2))
        a, lat = np.zeros((len(ids), 2)), np.zeros(len(ids))
        for k in range(len(ids)):
            st = fleet.vehicle(k).state
            q[k] = home_ne[k] + np.asarray(st.pos_ned_m[:2], float)
            v[k] = st.vel_ned_mps[:2]
            a[k] = st.accel_ned_mps2[:2]
            lat[k] = dyn.lateral_accel_mps2(st)
        truth_t.append(fleet.t_s)
        truth_q.append(q)
        truth_v.append(np.hypot(v[:, 0], v[:, 1]))
        rec_vel.append(v)
        rec_acc.append(a)
        rec_lat.append(lat)
        rec_cmd.append(cmd_now.copy())

    view = Flight(0.0, t0_s, events, fleet, killed, truth_t, truth_q, truth_v, cores)
    sample()
    now_cmds: list[Command] = []
    # the ground station asks for the telemetry it records (ArduPilot streams only
    # HEARTBEAT until asked, and the simulator is as strict), as MAVProxy and QGC do
    for k, ap in enumerate(fleet.vehicles):
        fleet.send(k, "gcs", gcs_enc.message("REQUEST_DATA_STREAM", target_system=ap.sysid, target_component=1,
                                             req_stream_id=0, req_message_rate=10, start_stop=1))
    for _ in range(steps):
        fleet.advance(dt)
        now = t0_s + fleet.t_s
        sim = fleet.t_s
        # the fleet's clock is a sum of periods (30 x 0.1 s = 2.9999999999999996 s): a time
        # that has come within rounding has come
        for k in [c for c in kills if c.t_s <= sim + 1e-9 and c.vehicle_id not in killed]:
            killed.add(k.vehicle_id)
        while now_cmds or (pending and pending[0].t_s <= sim + 1e-9):
            c = now_cmds.pop(0) if now_cmds else pending.pop(0)
            for msg in fm.to_messages(c.command):     # parts beyond 8 vehicles
                data = gcs_enc.encode(msg)
                for vid in ids:
                    pipes[("gcs", vid)].push(data, now)
        asleep = {vid for vid, t in (start_s or {}).items() if sim < t - 1e-9}
        for k, vid in enumerate(ids):
            core = cores[vid]
            for data in fleet.received(k, "api"):
                if vid not in killed and vid not in asleep:
                    core.receive(Link.AUTOPILOT, data, now)
            for src in list(ids) + ["gcs"]:
                if src == vid:
                    continue
                for _, _, data in pipes[(src, vid)].pop_due_keyed(now):
                    if vid not in killed and vid not in asleep:
                        core.receive(Link.NETWORK, data, now, GCS_ADDR if src == "gcs" else addr_of[src])
        for k, vid in enumerate(ids):
            if vid in killed or vid in asleep:
                continue
            core = cores[vid]
            core.tick(now)
            for out in core.take_outgoing():
                if out.link is Link.AUTOPILOT:
                    fleet.send(k, "api", out.data)
                    if out.data[7:10] in _SETPOINT_IDS:       # the velocity it commanded
                        for m in sp_parser.feed_datagram(out.data):
                            if m.get_type() in _SETPOINTS:
                                cmd_now[k] = (m.vx, m.vy)
                    continue
                for addr in out.to:
                    dst = vid_at.get(addr)
                    if dst is not None:
                        pipes[(vid, dst)].push(out.data, now)
            events[vid] += core.take_events()
        for k, vid in enumerate(ids):
            for data in fleet.received(k, "gcs"):
                if data[:1] == b"\xfd" and data[7:10] != _GLOBAL_POSITION_INT_ID:
                    continue                 # a MAVLink 2 frame of another message: not decoded
                for m in telemetry[vid].feed_datagram(data):
                    if m.get_type() == "GLOBAL_POSITION_INT" and not (m.lat == 0 and m.lon == 0):
                        last[vid] = np.asarray(geodetic_to_ned_m(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3,
                                                                 cfg.origin), float)[:2]
        if len(last) == len(ids):
            q = np.asarray([last[v] for v in ids])
            d = np.linalg.norm(q[:, None, :] - q[None, :, :], axis=-1)
            d[np.eye(len(ids), dtype=bool)] = np.inf
            dmin = min(dmin, float(d.min()))
        sample()
        if control is not None:
            view.sim_s, view.now_s = sim, now
            stop = False
            for act in control(view) or ():
                if isinstance(act, Command):
                    now_cmds.append(act)
                elif isinstance(act, Kill):
                    killed.add(act.vehicle_id)
                elif act is Stop or isinstance(act, Stop):
                    stop = True
                else:
                    raise TypeError(f"control: unknown action {act!r}")
            if stop:
                break
    fleet.close()
    net = {"passed": sum(p.passed for p in pipes.values()), "lost": sum(p.dropped_loss for p in pipes.values()),
           "cut": sum(p.dropped_cut for p in pipes.values())}
    return FlightResult(events, cores, dmin, last, fleet.t_s, time.perf_counter() - wall0, net,
                        np.asarray(truth_t), np.asarray(truth_q), np.asarray(truth_v), np.asarray(rec_vel),
                        np.asarray(rec_acc), np.asarray(rec_lat), np.asarray(rec_cmd))
