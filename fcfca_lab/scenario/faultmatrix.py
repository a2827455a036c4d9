"""``fcfca scenario faults``: the fault matrix over the six-vehicle swap, full stack.

Every run flies the paper's six-vehicle swap scaled 0.04
(``scenarios/formations/companion_six_scaled.toml``: 40 m spacing, d_s = 26 m,
v2 <-> v5) with the real parts on loopback UDP:

* six ``sitl_harness`` multirotors (ArduPilot profile, GUIDED), in this process,
  ``speedup`` x faster than real time;
* six ``fcfca-companion`` processes (``--time-scale speedup``);
* the ground station: ``fcfca-gcs record`` (a process) records the fleet's
  telemetry and the companions' reports; ``fcfca-gcs command swap 2 5`` sends the
  new configuration.

One fault per run, injected *mid-transition* (``FAULT_AFTER_S`` of formation time
after the first ``plan_started``) unless it is a property of the network:

=====================  ==================================================================
``none``               the reference run
``kill_companion``     SIGKILL of one companion (``vehicle`` = its id)
``kill_reform``        the same SIGKILL, then, once the others see the vehicle lost
                       (``lost_after_s``), ``fcfca-gcs command reform-without K``: the
                       others re-form without it, clear of its obstacle disk
``kill_gcs``           SIGKILL of the ``fcfca-gcs record`` station
``net_loss_latency``   every companion <-> companion datagram through :class:`NetemRelay`:
                       30 % loss and 300 ms of formation time one-way delay, seeded, from
                       before the command to the end
``freeze_telemetry``   one vehicle's navigation telemetry frozen
                       (:meth:`sitl_harness.autopilot.Autopilot.freeze_telemetry`); the
                       vehicle keeps flying
``kill_reform_fixed_wing``  not the six multirotors: three simulated PX4 fixed-wings
                       cruising north at 27.5 m/s (:data:`FIXED_WING_THREE`: the paper's
                       outfield swap, UAV1 from 60 m behind UAV0 to 100 m ahead, plus one
                       250 m west), commanded with that file's targets
                       (``fcfca-gcs command FILE``); UAV0's companion SIGKILLed mid-swap,
                       PX4 Hold makes UAV0 loiter (its circle is the obstacle), then
                       ``reform-without 0``: the two others re-form clear of the circle
=====================  ==================================================================

What is measured, for every run (:class:`FaultResult`):

* distances from the simulator's ground truth (each vehicle's dynamics state, sampled
  by a thread of this process), not from any companion's view: the minimum over every
  pair from the command to the end, and every interval below d_s (a breach);
* the logs, read strictly: every companion tlog and event log and the station's tlog.
  *Lost* counts what reached a program but is not whole in its log -- a record whose
  packet fails its CRC, a cut record at the end, an event line that does not parse, a
  setpoint the vehicle received that its companion's tlog lacks. *Dropped* counts
  telemetry that never reached the recorder: MAVLink sequence gaps in the vehicles'
  streams (no fault is injected on those links, so these are UDP receive-buffer
  overflows when the machine stalls the recorder);
* the outcome, from ground truth: ``completed`` -- a restoration started and every
  pair of the vehicles still under control came within k_c sigma_ij of the swapped
  configuration, then ``HOLD_AFTER_S`` more were flown; ``held`` -- after the fault the
  vehicles still under control stood still (speed below ``HOLD_SPEED_MPS`` for
  ``HOLD_WINDOW_S``); ``not settled`` -- neither within ``RUN_AFTER_COMMAND_S``;
  ``no plan`` -- the swap was never flown (on a starved machine the companions see each
  other stale and refuse it): the run tests nothing and fails.

A run is ``ok`` when its outcome is the one :data:`EXPECTED` for its fault, no pair
came below d_s and nothing was lost from a log. docs/faults.md states the same per
fault; tests/scenario/test_fault_matrix.py checks it.

Decisions the issue leaves open: the formation network's latency is formation time
(300 ms at ``speedup`` 2 is 150 ms of wall time), like every other time in a run; the
loss is independent per datagram and direction (seeded); "telemetry frozen" repeats
the last navigation messages with their ``time_boot_ms`` (a hung estimator re-sending
its last output) while HEARTBEAT goes on -- the link looks alive; ``speedup`` 2, not the
companion e2e tests' 3: on 2 shared cores 3x starved six companions into spurious
stale peers.
"""

from __future__ import annotations

import heapq
import json
import math
import random
import selectors
import socket
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fcfca_uav.companion.core import COMPID, companion_sysid
from fcfca_uav.companion.eventlog import read_events
from .fullstack import ChildProcess, start_companion, start_recorder, wait_engaged
from .shipped import shipped_file

#: the formation every run flies, a shipped file (:mod:`fcfca_lab.scenario.shipped`)
SIX_SCALED = "formations/companion_six_scaled.toml"
#: formation time from the first ``plan_started`` to the fault: inside the transition
FAULT_AFTER_S = 5.0
#: formation time after the command before a run that has not completed is judged
RUN_AFTER_COMMAND_S = 100.0
#: formation time flown after completion (the formation must hold it)
HOLD_AFTER_S = 3.0
HOLD_SPEED_MPS = 0.5
HOLD_WINDOW_S = 3.0
SETTLE_S = 6.0
SWAP = (2, 5)
#: the fixed-wing re-formation row's formation (a shipped file)
FIXED_WING_THREE = "formations/companion_fixed_wing_three.toml"
#: the fault kinds whose lost vehicle the others re-form without (ground station's reform-without)
REFORM_KINDS = frozenset({"kill_reform", "kill_reform_fixed_wing"})
#: the fault kinds that take one vehicle's control away for good
DEAD_KINDS = frozenset({"kill_companion", "freeze_telemetry"}) | REFORM_KINDS


@dataclass(frozen=True)
class Fault:
    """One fault of the matrix. ``vehicle`` is a vehicle id of the formation file."""

    kind: str
    vehicle: int | None = None
    loss: float = 0.0
    latency_s: float = 0.0

    @property
    def label(self) -> str:
        if self.kind == "kill_companion":
            return f"companion v{self.vehicle} killed"
        if self.kind == "kill_reform":
            return f"companion v{self.vehicle} killed, re-formed"
        if self.kind == "kill_reform_fixed_wing":
            return f"fixed-wing v{self.vehicle} companion killed, re-formed"
        if self.kind == "kill_gcs":
            return "ground station killed"
        if self.kind == "net_loss_latency":
            return f"{self.loss:.0%} loss + {self.latency_s * 1e3:.0f} ms latency"
        if self.kind == "freeze_telemetry":
            return f"v{self.vehicle} telemetry frozen"
        return "no fault"


def full_matrix(ids=(1, 2, 3, 4, 5, 6)) -> list[Fault]:
    return ([Fault("none")] + [Fault("kill_companion", v) for v in ids] + [Fault("kill_gcs")]
            + [Fault("net_loss_latency", loss=0.3, latency_s=0.3), Fault("freeze_telemetry", 3)]
            + [Fault("kill_reform", v) for v in (2, 3)] + [Fault("kill_reform_fixed_wing", 0)])


def in_process_matrix(ids=(1, 2, 3, 4, 5, 6)) -> list[Fault]:
    """:func:`full_matrix` with a re-formation row for every vehicle of the six (the
    process runs fly two of them: each costs a minute of wall time there)."""
    rows = [f for f in full_matrix(ids) if f.kind not in REFORM_KINDS]
    return rows + [Fault("kill_reform", v) for v in ids] + [Fault("kill_reform_fixed_wing", 0)]


def row_formation(fault: Fault) -> str:
    """The shipped formation file a row flies: three fixed-wings for the fixed-wing row,
    the six scaled multirotors for every other."""
    return FIXED_WING_THREE if fault.kind == "kill_reform_fixed_wing" else SIX_SCALED


def row_vehicles(cfg, fault: Fault) -> list:
    """The simulated vehicles of a row, at the formation file's slots, airborne: ArduPilot
    multirotors hovering at 50 m, or PX4 fixed-wings cruising at the companion's
    ``cruise_velocity_mps`` at 450 m (the process runs and the in-process ones alike)."""
    from sitl_harness import dynamics as dyn
    from sitl_harness.autopilot import VehicleSpec

    from fcfca_uav.mavlink.frames import ned_to_geodetic

    homes = [ned_to_geodetic((float(q[0]), float(q[1]), 0.0), cfg.origin) for q in cfg.formation.positions_m]
    if fault.kind == "kill_reform_fixed_wing":
        v = [float(x) for x in cfg.companion.cruise_velocity_mps]
        return [VehicleSpec(profile="px4", limits=dyn.VehicleLimits.fixed_wing(), home=h, pos_ned_m=(0.0, 0.0, -450.0),
                            vel_ned_mps=(v[0], v[1], 0.0), airborne=True) for h in homes]
    return [VehicleSpec(profile="ardupilot", limits=dyn.VehicleLimits.multirotor(), home=h, pos_ned_m=(0.0, 0.0, -50.0),
                        vel_ned_mps=(0.0, 0.0, 0.0), airborne=True) for h in homes]


def row_goal(cfg, fault: Fault) -> np.ndarray:
    """The configuration a row commands first (epoch 1): the file's targets for the
    fixed-wing row, the six's slots with v2 and v5 swapped for every other."""
    if fault.kind == "kill_reform_fixed_wing":
        return np.asarray(cfg.formation.targets_m, float).copy()
    ids = list(cfg.ids)
    goal = cfg.initial_slots_m.copy()
    a, b = ids.index(SWAP[0]), ids.index(SWAP[1])
    goal[[a, b]] = goal[[b, a]]
    return goal


def quick_matrix() -> list[Fault]:
    """A representative subset: one companion kill (v3, a vehicle that detours in the
    plan), the station, loss + latency, frozen telemetry."""
    return [Fault("kill_companion", 3), Fault("kill_gcs"), Fault("net_loss_latency", loss=0.3, latency_s=0.3),
            Fault("freeze_telemetry", 3)]


#: What the formation does under each fault kind (docs/faults.md says the same).
EXPECTED = {"none": "completed", "kill_companion": "held", "kill_gcs": "completed",
            "net_loss_latency": "completed", "freeze_telemetry": "held", "kill_reform": "re-formed",
            "kill_reform_fixed_wing": "re-formed"}


@dataclass
class LogAudit:
    """What a strict read of every log of a run found."""

    records: int = 0
    bad_records: int = 0          # a record whose packet fails to parse (CRC)
    truncated_bytes: int = 0      # bytes at the end of a log that are not a whole record
    bad_event_lines: int = 0
    seq_gaps: int = 0             # telemetry packets missing from the station's / companions' tlogs
    setpoints_unlogged: int = 0   # setpoints a vehicle received that its companion's tlog lacks
    notes: list[str] = field(default_factory=list)

    @property
    def lost(self) -> int:
        """Records that reached a program but are not whole in its log (a crash must not
        cost any): damaged or cut records, cut event lines, setpoints sent but not logged."""
        return self.bad_records + (1 if self.truncated_bytes else 0) + self.bad_event_lines + self.setpoints_unlogged

    @property
    def dropped(self) -> int:
        """Telemetry datagrams that never reached the recording program (sequence gaps; no
        fault is injected on those links, so these are UDP receive-buffer drops)."""
        return self.seq_gaps


@dataclass
class FaultResult:
    fault: Fault
    outcome: str
    expected: str
    min_distance_m: float
    min_pair: tuple[int, int]
    d_s_m: float
    breaches: int
    inputs: str
    logs: LogAudit
    formed: list[int]
    pair_error_m: float
    wall_s: float
    notes: list[str] = field(default_factory=list)
    counters: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.outcome == self.expected and self.breaches == 0 and self.logs.lost == 0 \
            and self.min_distance_m > self.d_s_m

    def as_dict(self) -> dict:
        return {"fault": self.fault.label, "kind": self.fault.kind, "vehicle": self.fault.vehicle,
                "outcome": self.outcome, "expected": self.expected, "ok": self.ok,
                "min_distance_m": round(self.min_distance_m, 2), "min_pair": list(self.min_pair),
                "d_s_m": self.d_s_m, "breaches": self.breaches, "inputs": self.inputs,
                "log_records": self.logs.records, "log_lost": self.logs.lost, "telemetry_dropped": self.logs.dropped,
                "log_detail": {k: getattr(self.logs, k) for k in ("bad_records", "truncated_bytes",
                                                                  "bad_event_lines", "seq_gaps",
                                                                  "setpoints_unlogged")},
                "formed": self.formed, "pair_error_m": round(self.pair_error_m, 2),
                "wall_s": round(self.wall_s, 1), "counters": self.counters, "notes": self.notes + self.logs.notes}


# ---------------------------------------------------------------------------- the relay
class NetemRelay:
    """Loss and latency on the formation network: real UDP sockets on loopback.

    Companion ``k`` is started with ``--network udp:127.0.0.1:B_k`` where
    ``B_k = base + k n``: it listens on ``B_k + k`` and sends peer ``j`` to ``B_k + j``.
    The relay binds every ``B_k + j`` (j != k). A datagram that companion k sends to
    ``B_k + j`` is dropped with probability ``loss`` (a seeded ``random.Random``) or,
    ``latency_s`` of formation time later (``latency_s / time_scale`` of wall time), sent
    to companion j from ``B_j + k`` -- the address j expects peer k at, so j sees what
    it would see on a direct link. Datagrams from any other source are counted and
    dropped.
    """

    def __init__(self, n: int, *, loss: float, latency_s: float, time_scale: float, seed: int) -> None:
        from sitl_harness.fleet import free_udp_port_range

        if not 0.0 <= loss < 1.0 or latency_s < 0.0:
            raise ValueError(f"loss must be in [0, 1) and latency_s >= 0, got {loss}, {latency_s}")
        self.n = n
        self.loss = loss
        self.delay_wall_s = latency_s / time_scale
        self._rng = random.Random(seed)
        self.base = free_udp_port_range(n * n)
        self._sel = selectors.DefaultSelector()
        self._socks: dict[tuple[int, int], socket.socket] = {}
        for k in range(n):
            for j in range(n):
                if j == k:
                    continue
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind(("127.0.0.1", self.port(k, j)))
                s.setblocking(False)
                self._socks[(k, j)] = s
                self._sel.register(s, selectors.EVENT_READ, (k, j))
        self._heap: list[tuple[float, int, bytes, int, int]] = []
        self._order = 0
        self.received = self.dropped = self.delivered = self.foreign = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="netem-relay", daemon=True)
        self._thread.start()

    def network_base(self, k: int) -> int:
        return self.base + k * self.n

    def port(self, k: int, j: int) -> int:
        return self.network_base(k) + j

    def _run(self) -> None:
        while not self._stop.is_set():
            timeout = 0.05
            if self._heap:
                timeout = max(0.0, min(timeout, self._heap[0][0] - time.monotonic()))
            for key, _ in self._sel.select(timeout):
                k, j = key.data
                s = key.fileobj
                while True:
                    try:
                        data, addr = s.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    if addr != ("127.0.0.1", self.port(k, k)):
                        self.foreign += 1
                        continue
                    self.received += 1
                    if self.loss and self._rng.random() < self.loss:
                        self.dropped += 1
                        continue
                    self._order += 1
                    heapq.heappush(self._heap, (time.monotonic() + self.delay_wall_s, self._order, data, k, j))
            now = time.monotonic()
            while self._heap and self._heap[0][0] <= now:
                _, _, data, k, j = heapq.heappop(self._heap)
                try:
                    self._socks[(j, k)].sendto(data, ("127.0.0.1", self.port(j, j)))
                    self.delivered += 1
                except OSError:
                    pass                     # that companion is down: UDP is best effort

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in self._socks.values():
            self._sel.unregister(s)
            s.close()
        self._sel.close()


# ---------------------------------------------------------------------------- helpers
def audit_tlog(data: bytes) -> tuple[list[bytes], int, int]:
    """Strict read of a tlog: (packets of the whole records, records whose packet does
    not parse, bytes left at the end that are not a whole record)."""
    from fcfca_uav.mavlink.codec import Parser, packet_length

    packets, bad = [], 0
    i, n = 0, len(data)
    while i + 8 < n:
        length = packet_length(data, i + 8)
        if length is None or i + 8 + length > n:
            break
        pkt = data[i + 8:i + 8 + length]
        if not Parser().feed_datagram(pkt):
            bad += 1
        packets.append(pkt)
        i += 8 + length
    return packets, bad, n - i


def seq_gaps(packets: list[bytes], sysid: int, compid: int = 1) -> int:
    """Packets missing from the stream of (sysid, compid) by its MAVLink 2 sequence numbers."""
    gaps, last = 0, None
    for p in packets:
        if p[0] != 0xFD or p[5] != sysid or p[6] != compid:
            continue
        seq = p[4]
        if last is not None:
            gaps += (seq - last - 1) % 256
        last = seq
    return gaps


def _records(path: Path) -> list[bytes]:
    """Whole tlog records (8-byte timestamp + packet), strictly, up to the first damage."""
    from fcfca_uav.mavlink.codec import packet_length

    data = path.read_bytes() if path.exists() else b""
    out, i = [], 0
    while i + 8 < len(data):
        length = packet_length(data, i + 8)
        if length is None or i + 8 + length > len(data):
            break
        out.append(data[i:i + 8 + length])
        i += 8 + length
    return out


def _msgid(p: bytes) -> int:
    return int.from_bytes(p[7:10], "little") if p[0] == 0xFD else p[5]


# ---------------------------------------------------------------------------- one run
class _Truth:
    """Ground truth: every vehicle's position in the formation frame, sampled from the
    simulator's dynamics state by a thread (monotonic time, per-vehicle sim time)."""

    def __init__(self, fleet, specs, origin, period_s: float = 0.02) -> None:
        from fcfca_uav.mavlink.frames import geodetic_to_ned_m, ned_to_geodetic

        self._fleet = fleet
        def conv(p, home):
            g = ned_to_geodetic((float(p[0]), float(p[1]), float(p[2])), home)
            return geodetic_to_ned_m(g.lat_deg, g.lon_deg, g.alt_m, origin)

        self._conv = conv
        self._homes = [s.home for s in specs]
        self.samples: list[tuple[float, list[tuple[float, float, float, float, float]]]] = []
        self._stop = threading.Event()
        self._period = period_s
        self._t = threading.Thread(target=self._run, name="truth", daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            row = []
            for i, home in enumerate(self._homes):
                st = self._fleet.vehicle(i).state
                ned = self._conv(st.pos_ned_m, home)
                row.append((st.t_s, ned[0], ned[1], float(st.vel_ned_mps[0]), float(st.vel_ned_mps[1])))
            self.samples.append((time.monotonic(), row))
            self._stop.wait(self._period)

    def close(self) -> None:
        self._stop.set()
        self._t.join(1.0)

    def pair_error(self, slots_m: np.ndarray, idx: list[int]) -> float:
        """:func:`_pair_error` at the latest sample (inf before any)."""
        if not self.samples:
            return math.inf
        row = self.samples[-1][1]
        return _pair_error(np.array([[r[1], r[2]] for r in row]), slots_m, idx)

    def max_speed(self, idx: list[int], since_mono: float) -> float:
        """Largest ground-truth speed of the vehicles ``idx`` since ``since_mono``."""
        rows = [r for m, r in self.samples if m >= since_mono]
        return max((math.hypot(r[k][3], r[k][4]) for r in rows for k in idx), default=math.inf)

    def arrays(self, since_mono: float = -math.inf):
        """(mono times, sim times of vehicle 0, positions (T, n, 2), speeds (T, n)) with
        every vehicle interpolated onto vehicle 0's sample times."""
        rows = [(m, r) for m, r in self.samples if m >= since_mono]
        mono = np.array([m for m, _ in rows])
        arr = np.array([r for _, r in rows])          # (T, n, 5)
        t0 = arr[:, 0, 0]
        n = arr.shape[1]
        pos = np.zeros((len(rows), n, 2))
        spd = np.zeros((len(rows), n))
        for k in range(n):
            tk, idx = np.unique(arr[:, k, 0], return_index=True)
            for c in range(2):
                pos[:, k, c] = np.interp(t0, tk, arr[idx, k, 1 + c])
            spd[:, k] = np.interp(t0, tk, np.hypot(arr[idx, k, 3], arr[idx, k, 4]))
        return mono, t0, pos, spd


def outcome_of(no_plan: bool, t_done, pair_err_m: float, tol_m: float, moving_mps: float,
               reformed: bool = False) -> str:
    """The verdict of a run (module docstring), for the process runs and the in-process
    ones alike: ``no plan``, ``completed`` (a restoration started and the pairs under
    control came within ``tol_m``, at ``t_done``, and still are; ``re-formed`` when the
    goal was the configuration without a lost vehicle), ``held`` (the vehicles under
    control move slower than :data:`HOLD_SPEED_MPS`), else ``not settled``."""
    if no_plan:
        return "no plan"
    if t_done is not None and pair_err_m <= tol_m:
        return "re-formed" if reformed else "completed"
    if moving_mps < HOLD_SPEED_MPS:
        return "held"
    return "not settled"


def closest_and_breaches(dist: np.ndarray, ids, d_s: float):
    """From the (T, n, n) ground-truth distances: the closest approach, the sample it
    was at, its pair (vehicle ids), the breaches of ``d_s`` (intervals below it) and
    the (T, pairs) distances, for the process runs and the in-process ones alike."""
    n = dist.shape[1]
    iu = np.triu_indices(n, 1)
    pairs = dist[:, iu[0], iu[1]]                         # (T, P)
    k_t, k_p = np.unravel_index(np.argmin(pairs), pairs.shape)
    below = pairs < d_s
    breaches = int(np.sum(below[0]) + np.sum(below[1:] & ~below[:-1]))
    return float(pairs[k_t, k_p]), int(k_t), (ids[iu[0][k_p]], ids[iu[1][k_p]]), breaches, pairs


def _pair_error(q_all: np.ndarray, slots_m: np.ndarray, idx: list[int]) -> float:
    """Largest ||c_ij - x_ij|| over the pairs of ``idx`` (eq. (5) asks <= k_c sigma_ij)."""
    q, c = q_all[idx], slots_m[idx]
    e = (c[None] - c[:, None]) - (q[None] - q[:, None])
    return float(np.linalg.norm(e, axis=-1).max())


def run_fault(fault: Fault, *, speedup: float = 2.0, seed: int = 1, workdir: Path | None = None,
              progress=None) -> FaultResult:
    """Fly the six-vehicle swap (the three fixed-wings' outfield swap for the fixed-wing
    row) with ``fault`` and measure it (see the module docstring)."""
    from sitl_harness.fleet import Fleet, FleetConfig, PortConfig, free_udp_port_range

    from fcfca_uav.companion.config import load_config

    wall0 = time.monotonic()
    work = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="fcfca-faults-"))
    work.mkdir(parents=True, exist_ok=True)
    formation = shipped_file(row_formation(fault))
    cfg = load_config(formation)
    ids = list(cfg.ids)
    if fault.vehicle is not None and fault.vehicle not in ids:
        raise ValueError(f"{fault.label}: vehicle {fault.vehicle} is not in {row_formation(fault)} {ids}")
    n = len(ids)
    d_s = float(cfg.formation.params.d_s_ij_m[0, 1])
    origin = cfg.origin
    specs = row_vehicles(cfg, fault)
    swapped = row_goal(cfg, fault)
    command = (["swap", str(SWAP[0]), str(SWAP[1])] if fault.kind != "kill_reform_fixed_wing"
               else ["formation.toml"])                      # the file's targets, from the run's directory
    reform = fault.kind in REFORM_KINDS
    tol = float(cfg.formation.params.k_c) * math.sqrt(2.0) * max(cfg.formation.params.sigma_m)   # k_c sigma_ij
    ports = free_udp_port_range(3)
    tele_port, rec_port, cmd_port = ports, ports + 1, ports + 2
    for old in work.glob("*"):
        if old.suffix in (".tlog", ".events"):
            old.unlink()
    cfg_path = work / "formation.toml"
    cfg_path.write_text(formation.read_text(encoding="utf-8"))
    relay = None
    if fault.kind == "net_loss_latency":
        relay = NetemRelay(n, loss=fault.loss, latency_s=fault.latency_s, time_scale=speedup, seed=seed)
        net_bases = [relay.network_base(k) for k in range(n)]
    else:
        b = free_udp_port_range(n)
        net_bases = [b] * n
    fleet = Fleet(FleetConfig(vehicles=tuple(specs), seed=seed,
                              ports=PortConfig(gcs_local_base=0, gcs_remote_port=tele_port, api_local_base=0,
                                               api_remote_base=0)))
    py = sys.executable
    gcs_tlog = work / "station.tlog"
    procs: dict[str, ChildProcess] = {}
    truth = None
    notes: list[str] = []
    say = progress or (lambda _m: None)
    t_cmd = t_fault = None
    try:
        procs["gcs"] = start_recorder(gcs_tlog, [tele_port, rec_port], work)
        time.sleep(0.5)
        fleet.start_background(speedup)
        truth = _Truth(fleet, specs, origin)
        for k, vid in enumerate(ids):
            procs[f"c{vid}"] = start_companion(vid, fleet.endpoint(k, "api").local_port, cfg_path, net_bases[k],
                                               [rec_port, cmd_port], work, speedup, work)
        wait_engaged([procs[f"c{vid}"] for vid in ids], ready_s=90.0)   # six companions start slowly on a busy machine
        say(f"{fault.label}: engaged")
        time.sleep(SETTLE_S / speedup)
        t_cmd = time.monotonic()
        c = subprocess.run([py, "-m", "ground_station.cli", "command", *command,
                            "--link", f"udpin:127.0.0.1:{cmd_port}", "--epoch", "1", "--listen", "1.0",
                            "--timeout", str(max(2.0, 10.0 / speedup)), "--json"],
                           capture_output=True, text=True, cwd=work, timeout=60)
        if c.returncode not in (0, 1):
            raise RuntimeError(f"fcfca-gcs command exited {c.returncode}: {c.stderr.strip()[-400:]}")
        ev = lambda vid, name: [e for e in read_events(work / f"v{vid}.events")[0] if e[1] == name]  # noqa: E731
        end = t_cmd + RUN_AFTER_COMMAND_S / speedup
        while time.monotonic() < end and not any(ev(v, "plan_started") for v in ids):
            time.sleep(0.05)
        flown = [e for v in ids for e in ev(v, "plan_announced") if e[2].get("status") == "transition"]
        if not flown:
            why = [e[2].get("reason") for v in ids for e in ev(v, "plan_announced")]
            notes.append("no transition plan flown" + (f" ({why[0]})" if why else "")
                         + ": the run does not test the fault")
        time.sleep(FAULT_AFTER_S / speedup)
        if fault.kind == "kill_companion" or reform:
            if any(ev(v, "restore") for v in ids):
                notes.append("the transition had ended before the fault")
            t_fault = time.monotonic()
            t_fault_unix = time.time()
            procs[f"c{fault.vehicle}"].kill()
        elif fault.kind == "kill_gcs":
            t_fault = time.monotonic()
            t_fault_unix = time.time()
            procs["gcs"].kill()
        elif fault.kind == "freeze_telemetry":
            t_fault = time.monotonic()
            fleet.vehicle(ids.index(fault.vehicle)).freeze_telemetry()
        say(f"{fault.label}: fault injected" if t_fault else f"{fault.label}: flying")
        dead = {fault.vehicle} if fault.kind in DEAD_KINDS else set()
        alive = [v for v in ids if v not in dead]
        alive_idx = [ids.index(v) for v in alive]
        t_done = None
        goal, goal_epoch = swapped, 1
        if reform:
            # the others see it lost after lost_after_s of silence; then the station commands
            time.sleep((cfg.companion.lost_after_s + 1.0) / speedup)
            t_reform = time.monotonic()
            c = subprocess.run([py, "-m", "ground_station.cli", "command", "reform-without", str(fault.vehicle),
                                "--link", f"udpin:127.0.0.1:{cmd_port}", "--epoch", "2", "--listen", "1.0",
                                "--timeout", str(max(2.0, 10.0 / speedup)), "--json"],
                               capture_output=True, text=True, cwd=work, timeout=60)
            if c.returncode not in (0, 1):
                raise RuntimeError(f"fcfca-gcs command exited {c.returncode}: {c.stderr.strip()[-400:]}")
        while time.monotonic() < end:
            if reform and goal_epoch == 1:
                rp = [e[2] for v in alive for e in ev(v, "reform_planned") if e[2].get("epoch") == 2]
                if rp and rp[0].get("status") in ("transition", "direct"):
                    goal, goal_epoch = np.array(rp[0]["targets_m"], float), 2
                elif rp:
                    notes.append(f"no re-formation flown ({rp[0].get('reason')})")
                    break
            # the swap counts from its restoration; a re-formation from its start, as the
            # in-process rows (a "direct" re-formation has no transition to restore from)
            if t_done is None and any(e[2].get("epoch", goal_epoch) == goal_epoch for v in alive
                                      for e in ev(v, "restore" if goal_epoch == 1 else "plan_started")) \
                    and truth.pair_error(goal, alive_idx) <= tol:
                t_done = time.monotonic()
                end = min(end, t_done + HOLD_AFTER_S / speedup)
            if t_done is None and t_fault is not None and not reform \
                    and time.monotonic() - t_fault > (HOLD_WINDOW_S + 3.0) / speedup \
                    and truth.max_speed(alive_idx, time.monotonic() - HOLD_WINDOW_S / speedup) < HOLD_SPEED_MPS:
                break                                        # held: still for HOLD_WINDOW_S
            for name, p in procs.items():
                if p.popen.poll() is not None and not (
                        ((fault.kind == "kill_companion" or reform) and name == f"c{fault.vehicle}")
                        or (fault.kind == "kill_gcs" and name == "gcs")):
                    raise RuntimeError(f"{p.name} exited {p.popen.returncode}: {' | '.join(p.err[-5:])}")
            time.sleep(0.1)
        t_end = time.monotonic()
    finally:
        for name, p in procs.items():
            if name != "gcs":
                p.stop()
        time.sleep(0.3)                      # the last setpoints reach the vehicles
        vstats = fleet.stats()
        fleet.stop()
        fleet.close()
        if truth is not None:
            truth.close()
        if "gcs" in procs:
            procs["gcs"].stop()
        if relay is not None:
            relay.close()

    # ---------------------------------------------------------------- measure
    mono, _, pos, spd = truth.arrays(t_cmd - 1.0)
    dist = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
    dmin, k_t, min_pair, breaches, pairs = closest_and_breaches(dist, ids, d_s)
    if breaches:
        notes.append(f"breach: min {dmin:.2f} m v{min_pair[0]}-v{min_pair[1]} at "
                     f"{(mono[k_t] - t_cmd) * speedup:.1f} s after the command")
    formed = [v for v in ids if ev(v, "formed")]
    # the verdict is taken at the end of the run, not after the companions were stopped (the
    # truth goes on sampling while they shut down: a fixed-wing whose setpoints stopped
    # turns into its loiter and leaves its slot)
    k_end = max(0, int(np.searchsorted(mono, t_end, side="right")) - 1)
    pair_err = _pair_error(pos[k_end], goal, alive_idx)
    recent = (mono >= t_end - HOLD_WINDOW_S / speedup) & (mono <= t_end)
    moving = float(spd[recent][:, alive_idx].max()) if recent.any() else math.inf
    outcome = outcome_of(any(x.startswith("no transition plan flown") for x in notes), t_done, pair_err, tol,
                         moving, reformed=goal_epoch == 2)
    if reform and goal_epoch == 1 and not any(x.startswith("no re-formation") for x in notes):
        notes.append("no re-formation flown (none planned)")
    if fault.vehicle is not None and t_fault is not None:
        kf = int(np.searchsorted(mono, t_fault))
        j = ids.index(fault.vehicle)
        drift = float(np.linalg.norm(pos[k_end, j] - pos[min(kf, k_end), j]))
        notes.append(f"v{fault.vehicle} moved {drift:.1f} m after the fault")
    notes.append(f"largest speed of the controlled vehicles over the last {HOLD_WINDOW_S:g} s: {moving:.2f} m/s")

    # ---------------------------------------------------------------- logs
    audit = LogAudit()
    for k, vid in enumerate(ids):
        data = (work / f"v{vid}.tlog").read_bytes() if (work / f"v{vid}.tlog").exists() else b""
        pk, bad, tail = audit_tlog(data)
        audit.records += len(pk)
        audit.bad_records += bad
        audit.truncated_bytes += tail
        g = seq_gaps(pk, k + 1)                              # the autopilot's api-link stream, as logged
        audit.seq_gaps += g
        if g:
            audit.notes.append(f"v{vid}.tlog: {g} autopilot packets missing")
        sp_id = 84                                           # SET_POSITION_TARGET_LOCAL_NED
        logged = sum(1 for p in pk if _msgid(p) == sp_id and p[5] == companion_sysid(k) and p[6] == COMPID)
        st = vstats[k]
        got = st.get("setpoints_accepted", 0) + st.get("setpoints_ignored_not_guided", 0) \
            + st.get("setpoint_rejected", 0)
        if got > logged:
            audit.setpoints_unlogged += got - logged
            audit.notes.append(f"v{vid}: vehicle received {got} setpoints, tlog has {logged}")
        events, bad_ev = read_events(work / f"v{vid}.events")
        audit.records += len(events)
        audit.bad_event_lines += bad_ev
    data = gcs_tlog.read_bytes() if gcs_tlog.exists() else b""
    pk, bad, tail = audit_tlog(data)
    audit.records += len(pk)
    audit.bad_records += bad
    audit.truncated_bytes += tail
    for k in range(n):
        g = seq_gaps(pk, k + 1)
        audit.seq_gaps += g
        if g:
            audit.notes.append(f"station.tlog: {g} packets of v{ids[k]} missing")
    if fault.kind == "kill_gcs" and t_fault is not None:
        audit.notes.append(f"station.tlog: {len(pk)} records up to the kill")
        recs = _records(gcs_tlog)
        gcs_log_end = round(t_fault_unix - int.from_bytes(recs[-1][:8], "big") * 1e-6, 3) if recs else None

    counters: dict = {"fault_after_command_s": None if t_fault is None else round((t_fault - t_cmd) * speedup, 2),
                      "completed_after_command_s": None if t_done is None else round((t_done - t_cmd) * speedup, 2)}
    if fault.kind == "kill_gcs" and t_fault is not None:
        counters["log_end_before_kill_s"] = gcs_log_end
    counters["plan_digests"] = len({e[2]["digest"] for v in ids for e in ev(v, "plan_received") + ev(v, "plan_announced")
                                    if e[2].get("epoch") == 1})
    counters["holds"] = sum(len(ev(v, "hold")) for v in ids)
    counters["peer_stale_events"] = sum(len(ev(v, "peer_stale")) for v in ids)
    if t_fault is not None:
        after = mono >= t_fault
        counters["min_distance_after_fault_m"] = round(float(pairs[after].min()), 2) if after.any() else None
    if fault.vehicle is not None:
        counters["held_by"] = [v for v in alive if any(fault.vehicle in e[2].get("stale", ())
                                                          for e in ev(v, "hold"))]
        j = ids.index(fault.vehicle)
        counters["faulted_speed_end_mps"] = round(float(spd[k_end, j]), 3)
        if reform and t_fault is not None:
            counters["reform_command_after_fault_s"] = round((t_reform - t_fault) * speedup, 2)
            counters["reformed_after_command_s"] = (None if t_done is None
                                                    else round((t_done - t_reform) * speedup, 2))
            rp = [e[2] for v in alive for e in ev(v, "reform_planned") if e[2].get("epoch") == 2]
            if rp:
                counters["reform"] = {k: rp[0].get(k) for k in ("status", "shift_m", "radius_m", "tries")}
            counters["lost_logged_by"] = [v for v in alive if any(e[2].get("vehicle") == fault.vehicle
                                                                  for e in ev(v, "peer_lost"))]
            counters["reform_digests"] = len({e[2]["digest"] for v in ids
                                              for e in ev(v, "plan_received") + ev(v, "plan_announced")
                                              if e[2].get("epoch") == 2})
        if (fault.kind == "kill_companion" or reform) and t_fault is not None:
            recs = _records(work / f"v{fault.vehicle}.tlog")
            sp = [int.from_bytes(r[:8], "big") * 1e-6 for r in recs if _msgid(r[8:]) == 84]
            counters["setpoints_logged_after_kill"] = sum(1 for t in sp if t > t_fault_unix + 0.05)
            # the log runs up to the kill: its last record is within a few ticks of it
            counters["log_end_before_kill_s"] = round(t_fault_unix - int.from_bytes(recs[-1][:8], "big") * 1e-6, 3)
    if relay is not None:
        counters.update(relay_received=relay.received, relay_dropped=relay.dropped, relay_delivered=relay.delivered,
                        relay_foreign=relay.foreign, relay_delay_wall_s=relay.delay_wall_s)
    if fault.kind == "freeze_telemetry":
        counters["telemetry_frozen"] = vstats[ids.index(fault.vehicle)].get("telemetry_frozen", 0)
        # the faulted vehicle's own companion says it has no fresh position (and stops)
        counters["own_position_stale_logged"] = len(ev(fault.vehicle, "autopilot_position_stale"))
    if relay is not None:
        inputs = (f"{relay.received} peer datagrams: {relay.dropped} dropped, {relay.delivered} delayed "
                  f"{fault.latency_s * 1e3:.0f} ms")
    elif fault.kind == "freeze_telemetry":
        inputs = f"{vstats[ids.index(fault.vehicle)].get('telemetry_frozen', 0)} frozen telemetry messages"
    elif fault.kind in ("kill_companion", "kill_gcs"):
        inputs = "1 SIGKILL"
    elif reform:
        inputs = "1 SIGKILL, reform-without"
    else:
        inputs = "-"
    res = FaultResult(fault, outcome, EXPECTED[fault.kind], dmin, min_pair, d_s, breaches, inputs, audit,
                      formed, pair_err, time.monotonic() - wall0, notes, counters)
    (work / "result.json").write_text(json.dumps(res.as_dict(), indent=1) + "\n")
    return res


def run_matrix(faults: list[Fault], *, jobs: int = 1, speedup: float = 2.0, seed: int = 1,
               workdir: Path | None = None, progress=None) -> list[FaultResult]:
    """Every fault of ``faults``, at most ``jobs`` (1 or 2) at a time, in order."""
    if jobs not in (1, 2):
        raise ValueError(f"--jobs must be 1 or 2, got {jobs}")
    base = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="fcfca-faults-"))

    def one(i_f):
        i, f = i_f
        name = f"{i:02d}-{f.kind}" + (f"-v{f.vehicle}" if f.vehicle is not None else "")
        return run_fault(f, speedup=speedup, seed=seed + i, workdir=base / name, progress=progress)

    if jobs == 1:      # in the calling thread: Ctrl-C / SIGTERM reach the run, whose finally stops it
        return [one(x) for x in enumerate(faults)]
    # two at a time in daemon threads; Ctrl-C / SIGTERM (or a failed run) in this thread
    # kills every child process they started and returns at once
    futs = [Future() for _ in faults]
    todo = iter(list(enumerate(faults)))
    lock = threading.Lock()

    def worker() -> None:
        while True:
            with lock:
                nxt = next(todo, None)
            if nxt is None:
                return
            try:
                futs[nxt[0]].set_result(one(nxt))
            except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread
                futs[nxt[0]].set_exception(exc)

    for _ in range(jobs):
        threading.Thread(target=worker, name="fault-run", daemon=True).start()
    try:
        return [f.result() for f in futs]
    except BaseException:
        ChildProcess.kill_all()
        raise


def render(results: list[FaultResult], out=None) -> None:
    """The table (rich): fault, inputs, breaches, min distance vs d_s, outcome, log records lost."""
    from rich.console import Console
    from rich.table import Table

    t = Table(title="fault matrix: six-vehicle swap v2<->v5 (scaled 0.04; the fixed-wing row: three fixed-wings, "
                    "the outfield swap), full stack on loopback")
    for col in ("fault", "inputs injected", "breaches", "min distance (d_s)", "outcome (expected)",
                "log records", "lost from logs", "telemetry dropped", "ok"):
        t.add_column(col)
    for r in results:
        t.add_row(r.fault.label, r.inputs, str(r.breaches),
                  f"{r.min_distance_m:.1f} m v{r.min_pair[0]}-v{r.min_pair[1]} ({r.d_s_m:g} m)",
                  f"{r.outcome} ({r.expected})", str(r.logs.records), str(r.logs.lost), str(r.logs.dropped),
                  "yes" if r.ok else "NO")
    console = Console(file=out, width=160) if out is not None else Console(width=160)
    console.print(t)
    for r in results:
        extra = r.notes + r.logs.notes
        console.print(f"{r.fault.label}: {'; '.join(extra)}; {r.wall_s:.0f} s wall", highlight=False)
