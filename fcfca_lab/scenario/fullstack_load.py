"""What a full-stack run cost the machine: CPU per process, packets per second per
companion, how late the companions' loops ran and how long their setpoint streams
went silent.

* CPU: :class:`LoadMonitor` samples the CPU time (user + system, ``psutil``) of every
  process of the run (each ``fcfca-companion``, ``fcfca-gcs record``) and of the
  simulated fleet's thread in the runner's own process, every ``interval_s`` wall
  seconds: the total, the mean share of one core and the highest share over any
  ``peak_window_s`` (a stall shows there, not in the mean).
* Packets: :func:`companion_traffic` counts the packets of a companion's own tlog
  (every packet in and out on both links): out is what carries its sysid and compid
  191, in is everything else, by message type, per wall second.
* Lateness: :func:`loop_figures` reads the companion's event log: its ``loop_stall``
  events (a tick more than two periods late, in formation ms), its ``hold`` events for
  lateness, and from its tlog its longest silence once it began streaming (no packet
  out on either link: it sends its peer state every period, so a silence is its loop
  stalled and its setpoints with it), in formation seconds (the autopilot's
  offboard-loss timeout, PX4's ``COM_OF_LOSS_T`` of 1 s, is on that clock).

Only measuring: nothing here decides anything about the run.
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from fcfca_uav.companion.eventlog import read_events

#: the companion's component id (MAV_COMP_ID_ONBOARD_COMPUTER)
COMPANION_COMPID = 191
#: the messages a setpoint stream is made of (mavlink/setpoints.py)
SETPOINT_TYPES = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"})


@dataclass(frozen=True)
class CpuFigure:
    """One process's (or thread's) CPU over the run: seconds, mean and peak share of one core."""

    name: str
    cpu_s: float
    wall_s: float
    peak_pct: float

    @property
    def mean_pct(self) -> float:
        return 100.0 * self.cpu_s / self.wall_s if self.wall_s > 0 else 0.0


class LoadMonitor:
    """Samples the CPU time of named processes (by pid) and threads of this process
    (by native id) every ``interval_s`` wall seconds from :meth:`start` to :meth:`stop`."""

    def __init__(self, interval_s: float = 0.5, peak_window_s: float = 2.0) -> None:
        if not interval_s > 0 or not peak_window_s >= interval_s:
            raise ValueError(f"interval_s ({interval_s!r}) must be > 0 and <= peak_window_s ({peak_window_s!r})")
        import psutil

        self._psutil = psutil
        self.interval_s = interval_s
        self.peak_window_s = peak_window_s
        self._procs: dict[str, object] = {}
        self._threads: dict[str, int] = {}
        self._samples: dict[str, list[tuple[float, float]]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.loadavg_start: float | None = None
        self.loadavg_end: float | None = None
        #: set by :func:`fcfca_lab.scenario.fullstack.run_full_stack` once the processes stopped
        self.report: LoadReport | None = None
        self.report_error: str | None = None      # why no report could be made

    def add_process(self, name: str, pid: int) -> None:
        with self._lock:
            try:
                self._procs[name] = self._psutil.Process(pid)
            except self._psutil.Error:
                return
            self._samples.setdefault(name, [])
        self._sample_one(name, time.monotonic())

    def add_thread(self, name: str, native_id: int) -> None:
        """A thread of this process (the simulated fleet's)."""
        with self._lock:
            self._threads[name] = int(native_id)
            self._samples.setdefault(name, [])

    def _cpu_of(self, name: str) -> float | None:
        if name in self._procs:
            try:
                t = self._procs[name].cpu_times()
            except self._psutil.Error:
                return None
            return float(t.user + t.system)
        tid = self._threads.get(name)
        if tid is None:
            return None
        for th in self._psutil.Process(os.getpid()).threads():
            if th.id == tid:
                return float(th.user_time + th.system_time)
        return None

    def _sample_one(self, name: str, now: float) -> None:
        c = self._cpu_of(name)
        if c is not None:
            with self._lock:
                self._samples[name].append((now, c))

    def sample(self) -> None:
        now = time.monotonic()
        with self._lock:
            names = list(self._samples)
        for name in names:
            self._sample_one(name, now)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.sample()

    def start(self) -> None:
        self.loadavg_start = os.getloadavg()[0]
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="load-monitor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is None:
            return
        self.sample()
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._thread = None
        self.loadavg_end = os.getloadavg()[0]

    def figures(self) -> list[CpuFigure]:
        out = []
        with self._lock:
            items = [(k, list(v)) for k, v in self._samples.items()]
        for name, s in items:
            if len(s) < 2:
                continue
            peak = 0.0
            for i in range(len(s)):
                k = i
                while k > 0 and s[i][0] - s[k][0] < self.peak_window_s:
                    k -= 1
                span = s[i][0] - s[k][0]
                if span >= 0.99 * self.peak_window_s:
                    peak = max(peak, 100.0 * (s[i][1] - s[k][1]) / span)
            out.append(CpuFigure(name, s[-1][1] - s[0][1], s[-1][0] - s[0][0], peak))
        return out


@dataclass(frozen=True)
class Traffic:
    """Packets per wall second of one companion's tlog, in and out, by message type."""

    vehicle_id: int
    wall_s: float
    rx: dict[str, float] = field(default_factory=dict)
    tx: dict[str, float] = field(default_factory=dict)

    @property
    def rx_per_s(self) -> float:
        return sum(self.rx.values())

    @property
    def tx_per_s(self) -> float:
        return sum(self.tx.values())


def companion_traffic(tlog: Path, vehicle_id: int, sysid: int) -> Traffic:
    """The packets of companion ``vehicle_id``'s tlog per wall second: sent (its
    ``sysid``, compid 191) and received (every other), by message type. A packet sent
    to several peers is one record (the companion logs each datagram once)."""
    from fcfca_uav.mavlink.tlog import read_messages

    rx, tx = Counter(), Counter()
    t_first = t_last = None
    for t, m in read_messages(Path(tlog).read_bytes()):
        t_first = t if t_first is None else t_first
        t_last = t
        mine = m.get_srcSystem() == sysid and m.get_srcComponent() == COMPANION_COMPID
        (tx if mine else rx)[m.get_type()] += 1
    wall = (t_last - t_first) if t_first is not None else 0.0
    per = (lambda c: {k: v / wall for k, v in c.most_common()}) if wall > 0 else (lambda c: {})
    return Traffic(vehicle_id, wall, per(rx), per(tx))


@dataclass(frozen=True)
class LoopFigures:
    """How late one companion's loop ran (formation seconds) and its longest silence."""

    vehicle_id: int
    stalls: int
    worst_stall_s: float
    late_holds: int
    silence_s: float
    latency_p99_ms: float | None


def loop_figures(events: Path, tlog: Path, vehicle_id: int, sysid: int, time_scale: float) -> LoopFigures:
    """Companion ``vehicle_id``'s loop: its ``loop_stall`` events (count, worst), its
    holds for lateness, the 99th percentile of its read-to-send latency (``stopped``),
    and its longest silence on both links once it began streaming setpoints (tlog
    wall stamps times ``time_scale``: formation seconds)."""
    from fcfca_uav.mavlink.tlog import read_messages

    stalls = [d.get("late_ms", 0.0) * 1e-3 for _, _, d in read_events(events, "loop_stall")[0]]
    holds = [d for _, _, d in read_events(events, "hold")[0] if str(d.get("reason", "")).startswith("late")]
    stopped = [d for _, _, d in read_events(events, "stopped")[0]]
    lat = stopped[-1].get("loop_latency", {}).get("p99_ms") if stopped else None
    last, gap, streaming = None, 0.0, False
    for t, m in read_messages(Path(tlog).read_bytes()):
        if m.get_srcComponent() != COMPANION_COMPID or m.get_srcSystem() != sysid:
            continue
        streaming = streaming or m.get_type() in SETPOINT_TYPES
        if streaming and last is not None:
            gap = max(gap, (t - last) * time_scale)
        last = t
    return LoopFigures(vehicle_id, len(stalls), max(stalls, default=0.0), len(holds), gap, lat)


@dataclass
class LoadReport:
    """The figures of one run, and their table."""

    speedup: float
    cpu: list[CpuFigure]
    traffic: list[Traffic]
    loops: list[LoopFigures]
    loadavg_start: float | None = None
    loadavg_end: float | None = None
    cores: int = field(default_factory=lambda: os.cpu_count() or 1)

    def table(self) -> str:
        lines = [f"speedup {self.speedup:g} on {self.cores} cores, load average {self.loadavg_start} -> "
                 f"{self.loadavg_end}",
                 f"{'process':<22}{'cpu s':>8}{'mean %':>8}{'peak %':>8}"]
        for c in sorted(self.cpu, key=lambda c: c.name):
            lines.append(f"{c.name:<22}{c.cpu_s:>8.1f}{c.mean_pct:>8.1f}{c.peak_pct:>8.1f}")
        total = sum(c.cpu_s for c in self.cpu)
        wall = max((c.wall_s for c in self.cpu), default=0.0)
        if wall > 0:
            lines.append(f"{'all':<22}{total:>8.1f}{100 * total / wall:>8.1f}")
        lines.append(f"{'companion':<10}{'rx/s':>8}{'tx/s':>8}  {'rx peer states/s':>16}{'rx plan/s':>10}"
                     f"{'stalls':>7}{'worst s':>8}{'late holds':>11}{'silent s':>9}{'p99 ms':>8}")
        loops = {lf.vehicle_id: lf for lf in self.loops}
        for tr in self.traffic:
            lf = loops.get(tr.vehicle_id)
            plan = tr.rx.get("FCFCA_PLAN", 0.0) + tr.rx.get("FCFCA_PLAN_STAGE", 0.0)
            row = (f"{tr.vehicle_id:<10}{tr.rx_per_s:>8.0f}{tr.tx_per_s:>8.0f}  "
                   f"{tr.rx.get('FCFCA_PEER_STATE', 0.0):>16.0f}{plan:>10.1f}")
            if lf is not None:
                row += (f"{lf.stalls:>7}{lf.worst_stall_s:>8.2f}{lf.late_holds:>11}{lf.silence_s:>9.2f}"
                        f"{(lf.latency_p99_ms if lf.latency_p99_ms is not None else float('nan')):>8.1f}")
            lines.append(row)
        return "\n".join(lines)
