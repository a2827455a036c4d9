"""``fcfca scenario run --full-stack``: the scenario flown by the real processes.

* the vehicles: a ``sitl_harness`` fleet (simulated PX4 autopilots with the scenario's
  airframe limits and noise) on loopback UDP, ``speedup`` × faster than real time;
* one ``fcfca-companion`` process per vehicle (``--time-scale speedup``), configured from
  the scenario (a companion FORMATION.toml is written next to the tlog);
* the ground station: ``fcfca-gcs record`` records the fleet's telemetry and the
  companions' reports to one tlog; ``fcfca-gcs command`` sends each event (``swap A B``
  or a new configuration) at its scenario time.

The result is a :class:`RunResult` rebuilt from the tlog (GLOBAL_POSITION_INT of every
vehicle, interpolated onto the scenario's rate), so the same metrics apply. The plan the
companions flew is read from their event logs.

Every fix is stamped with the vehicle's own clock, ``time_boot_ms``, mapped onto flight
time by the fleet's simulated time at engagement (flight time 0 = every companion
engaged), not with the time it reached the recorder: arrival times carry the
scheduling jitter of a loaded machine, multiplied by the speedup, and differentiating
positions or velocities over them reads accelerations that were never flown (the
lateral overload of ``make demo`` read 0.27 g on v1 where the vehicles' clocks give
0.17 g). The ground station's figures (``fcfca-gcs plot``) use the same clock, so the
two agree. The command times are taken on the fleet's clock as well.

``autopilot="ardupilot-sitl"`` flies ArduPilot's own SITL binaries instead
(``arducopter`` / ``arduplane`` from ``ardupilot_dir``, default ``$FCFCA_ARDUPILOT_SITL`` or
``../shared/ardupilot-sitl``; :mod:`sitl_harness.ardupilot_sitl`): each vehicle boots on
the ground at its start position, its companion takes it off (``takeoff_alt_m`` = the
scenario's altitude) and joins; the autopilots' ground-station links (serial1, streams
set by ``MAV2_*``) go to the recorder. The scenario clock starts when every companion
is engaged; each vehicle's ``time_boot_ms`` is mapped onto it from the process start
(ArduPilot SITL keeps ``--speedup`` when the CPU holds it:
benchmarks/bench_ardupilot_clock.py).

If a component is missing, :class:`FullStackUnavailable` names it.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fcfca_uav.core.forecast import forecast
from fcfca_uav.core.guidance import Algorithm
from fcfca_uav.companion.eventlog import read_events
from .loader import Scenario
from .runner import EventRecord, RunResult, guidance_settings

ORIGIN_LAT_DEG, ORIGIN_LON_DEG = 30.0, 120.0
#: flight seconds flown after the measured window before the companions are stopped
TAIL_S = 2.0


class FullStackUnavailable(RuntimeError):
    """A component the full stack needs is missing or not usable; the message names it."""


def send_command(py: str, what: list[str], cmd_port: int, epoch: int, speedup: float, cwd) -> None:
    """``fcfca-gcs command WHAT`` of ``epoch`` on the station's command port, as a user
    runs it (its answers listened for 1.5 s); FullStackUnavailable when it cannot run.
    The process gets four times its own timeouts, 2 minutes at least: on a loaded
    machine its start alone took more than the minute it used to get."""
    c = subprocess.run([py, "-m", "ground_station.cli", "command", *what,
                        "--link", f"udpin:127.0.0.1:{cmd_port}", "--epoch", str(epoch),
                        "--listen", "1.5", "--timeout", str(max(2.0, 10.0 / speedup)), "--json"],
                       capture_output=True, text=True, cwd=cwd, timeout=max(120.0, 4 * (1.5 + max(2.0, 10.0 / speedup))))
    if c.returncode not in (0, 1):
        raise FullStackUnavailable(f"fcfca-gcs command exited {c.returncode}: {c.stderr.strip()[-400:]}")


def send_events(sc, alg, net_base: int, work, py: str, cmd_port: int, speedup: float, cwd, sim, t0: float
                ) -> list[float]:
    """Every event of scenario ``sc`` sent by ``fcfca-gcs command`` at its time on the
    vehicles' clock ``sim()`` (flown from ``t0``); the times it went out, in flight
    seconds from ``t0`` (fcfca-gcs listens 1.5 s before it sends)."""
    cmd_times = []
    for e_i, ev in enumerate(sc.events):
        wait = (t0 + ev.t_s - sim()) / speedup - 1.5
        if wait > 0:
            time.sleep(wait)
        if ev.kind == "swap":
            a, b = (sc.ids[i] for i in ev.movers)
            what = ["swap", str(a), str(b)]
        else:
            f = work / f"event{e_i}.toml"
            f.write_text(companion_config(sc, alg, net_base, ev.targets_m))
            what = [str(f)]
        t_send = sim() - t0 + 1.5 * speedup
        send_command(py, what, cmd_port, e_i + 1, speedup, cwd)
        cmd_times.append(t_send)
    return cmd_times


@dataclass(frozen=True)
class FlownPlan:
    """The plan the companions announced (from their event logs)."""

    ok: bool
    transition_m: np.ndarray
    group_cost_m: float
    coordinated: tuple = ()
    stages_m: tuple = ()          # a plan in stages: its stage targets, as announced


def _check_components() -> None:
    missing = []
    for mod, what in (("fcfca_uav.companion.cli", "fcfca-companion"), ("ground_station.cli", "fcfca-gcs"),
                      ("sitl_harness.fleet", "sitl_harness fleet")):
        try:
            m = __import__(mod, fromlist=["main"])
            if mod.endswith(".cli") and not callable(getattr(m, "main", None)):
                missing.append(f"{what} ({mod} has no main)")
        except ImportError as exc:
            missing.append(f"{what} ({mod}: {exc})")
    if missing:
        raise FullStackUnavailable("missing component(s): " + "; ".join(missing))


def companion_config(sc: Scenario, algorithm: Algorithm, base_port: int, targets_m: np.ndarray) -> str:
    """The companion FORMATION.toml equivalent to the scenario (core params + companion tables)."""
    p = sc.params
    lines = [f'name = "{sc.name} (full stack)"', "", "[params]",
             f"sigma_m = {sc.vehicles[0].sigma_m!r}", f"k_c = {p.k_c!r}", f"d_s_m = {float(p.d_s_ij_m[0, 1])!r}",
             f"mu_m = {p.mu_m!r}", f"t_c_s = {p.t_c_s!r}", f"k_qp = {p.k_qp!r}",
             f"lateral_only = {'true' if p.lateral_only else 'false'}",
             f"heading_deg = {math.degrees(p.heading_rad)!r}", f'assignment = "{sc.assignment.value}"']
    if p.corridor_m is not None:
        lines += [f"corridor_width_m = {2 * p.corridor_m!r}",
                  f"corridor_center_m = [{p.corridor_center_m[0]!r}, {p.corridor_center_m[1]!r}]"]
    lines += ["", "[origin]", f"lat_deg = {ORIGIN_LAT_DEG}", f"lon_deg = {ORIGIN_LON_DEG}", "alt_m = 0.0", "",
              "[companion]", f"rate_hz = {sc.rate_hz!r}", f'algorithm = "{algorithm.value}"',
              f"cruise_velocity_mps = [{sc.cruise_velocity_mps[0]!r}, {sc.cruise_velocity_mps[1]!r}]",
              f"max_speed_mps = {min(v.limits.max_speed_mps for v in sc.vehicles)!r}",
              f"min_speed_mps = {max(v.limits.min_speed_mps for v in sc.vehicles)!r}",
              f"max_accel_mps2 = {min(sc.max_accel_mps2)!r}",
              f"plan_margin_m = {p.margin_m!r}", ""]
    lines += guidance_settings(sc, algorithm).toml_lines() + [""]
    lines += ["[network]", 'host = "127.0.0.1"', f"base_port = {base_port}", ""]
    for k, v in enumerate(sc.vehicles):
        lines += ["[[vehicle]]", f"id = {v.id}", f"position_m = [{v.slot_m[0]!r}, {v.slot_m[1]!r}]",
                  f"target_m = [{float(targets_m[k, 0])!r}, {float(targets_m[k, 1])!r}]",
                  f"sigma_m = {v.sigma_m!r}", f"altitude_m = {sc.altitude_m!r}",
                  f"max_speed_mps = {v.limits.max_speed_mps!r}", f"min_speed_mps = {v.limits.min_speed_mps!r}",
                  f"max_accel_mps2 = {sc.max_accel_mps2[k]!r}", ""]
    return "\n".join(lines)


class ChildProcess:
    """A child process whose stdout/stderr lines are collected by threads (also used by
    :mod:`.faultmatrix`)."""

    #: every child started (weakly): :meth:`kill_all` when the command is interrupted
    _started: "weakref.WeakSet[ChildProcess]" = weakref.WeakSet()

    def __init__(self, name: str, cmd: list[str], cwd: Path) -> None:
        self.name = name
        self.cmd = cmd
        self.popen = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd)
        ChildProcess._started.add(self)
        self.out: list[str] = []
        self.err: list[str] = []
        threading.Thread(target=self._read, args=(self.popen.stdout, self.out), daemon=True).start()
        threading.Thread(target=self._read, args=(self.popen.stderr, self.err), daemon=True).start()

    @staticmethod
    def _read(stream, sink) -> None:
        for line in stream:
            sink.append(line.rstrip("\n"))

    def wait_line(self, prefix: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for line in list(self.out):
                if line.startswith(prefix):
                    return line
            if self.popen.poll() is not None:
                break
            time.sleep(0.02)
        raise FullStackUnavailable(f"{self.name}: no '{prefix}' line within {timeout_s:g} s "
                                   f"(exit {self.popen.poll()}): {' | '.join(self.err[-5:])}")

    @classmethod
    def kill_all(cls) -> None:
        """Kill every child still running (another thread's run included)."""
        for p in list(cls._started):
            p.kill()

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGKILL)
            self.popen.wait(5)

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(10)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)


def start_recorder(tlog_path: Path, ports: list[int], cwd: Path) -> ChildProcess:
    """``fcfca-gcs record`` to ``tlog_path``, listening on each of ``ports`` (loopback)."""
    links = [a for p in ports for a in ("--link", f"udpin:127.0.0.1:{p}")]
    return ChildProcess("fcfca-gcs record", [sys.executable, "-m", "ground_station.cli", "record", str(tlog_path),
                                             *links], cwd)


def start_companion(vid: int, autopilot_port: int, config: Path, network_base: int, gcs_ports: list[int],
                    work: Path, time_scale: float, cwd: Path, extra: tuple[str, ...] = (),
                    autopilot_scheme: str = "udpout") -> ChildProcess:
    """``fcfca-companion`` for vehicle ``vid``: its autopilot at ``autopilot_port``
    (``udpin``: the companion listens there, as for ArduPilot's ``udpclient``), its tlog
    and event log ``v{vid}.tlog`` / ``v{vid}.events`` in ``work``."""
    gcs = [a for p in gcs_ports for a in ("--gcs", f"udp:127.0.0.1:{p}")]
    return ChildProcess(f"fcfca-companion {vid}", [
        sys.executable, "-m", "fcfca_uav.companion.cli", "--id", str(vid),
        "--autopilot", f"{autopilot_scheme}:127.0.0.1:{autopilot_port}", "--config", str(config),
        "--network", f"udp:127.0.0.1:{network_base}", *gcs, "--log", str(work / f"v{vid}.tlog"),
        "--event-log", str(work / f"v{vid}.events"), "--time-scale", str(time_scale), *extra], cwd)


def wait_engaged(companions, ready_s: float = 30.0, engaged_s: float = 40.0) -> None:
    """Every companion printed its READY line, then its ENGAGED line (FullStackUnavailable if not)."""
    for p in companions:
        p.wait_line("FCFCA_COMPANION_READY", ready_s)
    for p in companions:
        p.wait_line("FCFCA_COMPANION_ENGAGED", engaged_s)


def _events(path: Path, name: str) -> list[tuple[float, dict]]:
    return [(t, d) for t, _, d in read_events(path, name)[0]]


AUTOPILOTS = ("sitl", "ardupilot-sitl")
#: ArduPilot SITL's ground-station link (serial1 = MAV2_*): the recorder's streams
ARDUPILOT_GCS_STREAMS = {"MAV2_POSITION": 10, "MAV2_EXTRA1": 4, "MAV2_EXT_STAT": 2}


class _ArduPilotFleet:
    """ArduPilot SITL instances standing where the simulated fleet stands: the same few
    calls (``endpoint``-free: the companion listens on ``ap_ports[k]``), a clock of
    ``speedup`` x the wall clock, each vehicle's boot on it."""

    def __init__(self, sc: Scenario, speedup: float, tele_port: int, ardupilot_dir, origin, work: Path) -> None:
        from sitl_harness.ardupilot_sitl import Airframe, Fleet as ApFleet, InstanceSpec, SitlNotFound, free_instances
        from sitl_harness.fleet import free_udp_port_range

        n = sc.n
        self.speedup = speedup
        self.ap_base = free_udp_port_range(n)
        types = {v.limits.vehicle_type for v in sc.vehicles}
        kinds = {t.value if hasattr(t, "value") else str(t) for t in types}
        air = Airframe.PLANE if any("fixed" in k for k in kinds) else Airframe.COPTER
        if len(kinds) > 1:
            raise FullStackUnavailable(f"--autopilot ardupilot-sitl: one airframe per run, got {sorted(kinds)}")
        heading = math.degrees(math.atan2(sc.cruise_velocity_mps[1], sc.cruise_velocity_mps[0])) % 360.0
        params = dict(ARDUPILOT_GCS_STREAMS)
        if air is Airframe.PLANE:
            params["AIRSPEED_MAX"] = math.ceil(max(v.limits.max_speed_mps for v in sc.vehicles)) + 1
        specs = []
        insts = free_instances(n, start=40)
        for k, v in enumerate(sc.vehicles):
            specs.append(InstanceSpec(air, insts[k], sysid=k + 1, serial0_udp_port=self.ap_base + k,
                                      serial1_udp_port=tele_port, home_offset_ne_m=tuple(v.position_m),
                                      home=(origin.lat_deg, origin.lon_deg, origin.alt_m, heading),
                                      speedup=speedup, extra_params=params))
        try:
            self.fleet = ApFleet(specs, binary_dir=ardupilot_dir, workdir=work / "ardupilot")
        except SitlNotFound as exc:
            raise FullStackUnavailable(str(exc)) from None
        self.airframe = air
        self.mono0 = time.monotonic()

    @property
    def t_s(self) -> float:
        return (time.monotonic() - self.mono0) * self.speedup

    def start(self) -> None:
        self.fleet.start()

    def boot_offsets_s(self) -> dict[int, float]:
        return {k + 1: (i.t_start_wall_s - self.mono0) * self.speedup for k, i in enumerate(self.fleet.instances)}

    def stop(self) -> None:
        self.fleet.stop()


def run_full_stack(sc: Scenario, algorithm=None, seed=None, *, speedup: float = 1.0, tlog=None,
                   duration_s=None, autopilot: str = "sitl", ardupilot_dir=None,
                   sitl_profile: str = "px4", monitor=None, start_s: float | None = None) -> RunResult:
    """Fly ``sc`` with the real processes over loopback and rebuild a :class:`RunResult`.
    ``autopilot``: ``"sitl"`` (sitl_harness) or ``"ardupilot-sitl"`` (ArduPilot's own
    binaries in ``ardupilot_dir``); ``sitl_profile``: the built-in simulator's autopilot
    (``"px4"``, or ``"ardupilot"`` to compare with ArduPilot's SITL). ``monitor``: a
    :class:`~fcfca_lab.scenario.fullstack_load.LoadMonitor` (built-in simulator only)
    that measures the run's CPU per process; its ``report`` is set once the processes
    have stopped, a refused run included. ``start_s``: wall seconds the companions get
    to start (import, hear their autopilot) before the run is refused; default
    30 + 4 s per vehicle (their start is CPU, not simulated time: a loaded machine
    needs more)."""
    if autopilot not in AUTOPILOTS:
        from fcfca_uav.core import ParameterError

        raise ParameterError("--autopilot", f"must be one of {', '.join(AUTOPILOTS)}, got {autopilot!r}")
    _check_components()
    from sitl_harness.autopilot import VehicleSpec
    from sitl_harness.fleet import Fleet, FleetConfig, PortConfig, free_udp_port_range

    from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
    from fcfca_uav.mavlink.tlog import read_messages

    if not (math.isfinite(speedup) and speedup > 0):
        from fcfca_uav.core import ParameterError

        raise ParameterError("--speedup", f"must be a positive number, got {speedup!r}")
    alg = Algorithm(algorithm or sc.algorithm)
    seed = sc.seed if seed is None else int(seed)
    duration = sc.duration_s if duration_s is None else float(duration_s)
    if len(sc.events) == 0:
        from fcfca_uav.core import ParameterError

        raise ParameterError("event", "the full stack needs at least one [[event]]")
    if any(f.kind != "packet_loss" for f in sc.faults):
        raise FullStackUnavailable("only packet_loss faults are wired to the full stack (companion --net-loss)")
    work = Path(tlog).resolve().parent if tlog else Path(tempfile.mkdtemp(prefix="fcfca-fullstack-"))
    work.mkdir(parents=True, exist_ok=True)
    tlog_path = Path(tlog).resolve() if tlog else work / "scenario.tlog"
    for old in [tlog_path, *(work / f"v{v.id}.{ext}" for v in sc.vehicles for ext in ("events", "tlog"))]:
        if old.exists():
            old.unlink()      # the companions append: a rerun must not read an earlier run
    origin = GeoPoint(ORIGIN_LAT_DEG, ORIGIN_LON_DEG, 0.0)
    n = sc.n
    ports = free_udp_port_range(3)
    tele_port, rec_port, cmd_port = ports, ports + 1, ports + 2
    net_base = free_udp_port_range(n)
    cfg_path = work / "companion_formation.toml"
    cfg_text = companion_config(sc, alg, net_base, sc.events[0].targets_m)
    if autopilot == "ardupilot-sitl":
        # the vehicles boot on the ground: each companion takes its own off, to the altitude
        cfg_text = cfg_text.replace("[companion]\n", f"[companion]\ntakeoff_alt_m = {sc.altitude_m!r}\n", 1)
    cfg_path.write_text(cfg_text)
    if autopilot == "ardupilot-sitl":
        return _run_on_ardupilot(sc, alg, seed, speedup, duration, work, tlog_path, origin, cfg_path, net_base,
                                 (tele_port, rec_port, cmd_port), ardupilot_dir)
    specs = []
    for v in sc.vehicles:
        home = ned_to_geodetic((v.position_m[0], v.position_m[1], 0.0), origin)
        specs.append(VehicleSpec(profile=sitl_profile, limits=v.limits, home=home, noise=v.noise,
                                 pos_ned_m=(0.0, 0.0, -sc.altitude_m),
                                 vel_ned_mps=(v.velocity_mps[0], v.velocity_mps[1], 0.0), airborne=True))
    fleet = Fleet(FleetConfig(vehicles=tuple(specs), seed=seed,
                              ports=PortConfig(gcs_local_base=0, gcs_remote_port=tele_port, api_local_base=0,
                                               api_remote_base=0)))
    py = sys.executable
    # the child processes run in the work directory: they import the installed
    # packages, never a checkout's that happens to be the current directory
    root = work
    procs: list[ChildProcess] = []
    loss = max((f.probability for f in sc.faults if f.kind == "packet_loss"), default=0.0)
    try:
        if monitor is not None:
            monitor.start()
        rec = start_recorder(tlog_path, [tele_port, rec_port], root)
        procs.append(rec)
        time.sleep(0.5)
        fleet.start_background(speedup)
        wall0 = time.monotonic()
        if monitor is not None:
            monitor.add_process("fcfca-gcs record", rec.popen.pid)
            monitor.add_thread("fleet (thread)", fleet._thread.native_id)
        comps = []
        for k, v in enumerate(sc.vehicles):
            extra = ("--algorithm", alg.value)
            if loss > 0:
                extra += ("--net-loss", str(loss), "--net-seed", str(seed + k))
            p = start_companion(v.id, fleet.endpoint(k, "api").local_port, cfg_path, net_base, [rec_port, cmd_port],
                                work, speedup, root, extra)
            procs.append(p)
            comps.append(p)
            if monitor is not None:
                monitor.add_process(f"companion {v.id}", p.popen.pid)
        # n companions start together (each imports numpy, scipy, pymavlink): give them time
        wait_engaged(comps, ready_s=start_s if start_s is not None else 30.0 + 4.0 * len(comps),
                     engaged_s=40.0 + 2.0 * len(comps))
        # the scenario's clock starts when every companion flies its formation, on the
        # fleet's simulated clock (the vehicles' time_boot_ms runs on it)
        sim = lambda: fleet.t_s  # noqa: E731
        t0 = sim()
        boot_offsets_s = {k + 1: float(fleet.vehicle(k).boot_t_s) for k in range(n)}
        cmd_times = send_events(sc, alg, net_base, work, py, cmd_port, speedup, root, sim, t0)
        # until the fleet's clock has flown the duration and TAIL_S more (a loaded
        # machine slows it), or half as long again in wall time: the companions stop
        # after the measured window, so the autopilots' fallback (a fixed-wing loiters
        # at about 1 g) is not in it
        end_s = t0 + duration + TAIL_S
        end_wall = time.monotonic() + max(0.0, end_s - sim()) / speedup * 1.5 + 5.0
        while sim() < end_s and time.monotonic() < end_wall:
            for p in procs:
                if p.popen.poll() is not None:
                    raise FullStackUnavailable(f"{p.name} exited {p.popen.returncode}: {' | '.join(p.err[-5:])}")
            time.sleep(0.1)
    finally:
        if monitor is not None:
            monitor.stop()
        for p in procs[1:]:
            p.stop()
        fleet.stop()
        fleet.close()
        if procs:
            procs[0].stop()
        if monitor is not None:
            try:
                monitor.report = load_report(sc, work, monitor, speedup)
            except Exception as exc:  # noqa: BLE001 - the run's own error, if any, is the one raised
                monitor.report = None
                monitor.report_error = f"{type(exc).__name__}: {exc}"
    _check_engaged(sc, work)
    messages = list(read_messages(tlog_path.read_bytes()))
    tracks = flight_tracks(messages, sc.n, t0, boot_offsets_s, origin)
    seen = event_times(messages, len(sc.events), t0, boot_offsets_s)
    cmd_times = [seen[e] if seen[e] is not None else cmd_times[e] for e in range(len(cmd_times))]
    return _rebuild(sc, alg, seed, tracks, work, duration, cmd_times, time.monotonic() - wall0)


def _run_on_ardupilot(sc, alg, seed, speedup, duration, work, tlog_path, origin, cfg_path, net_base, ports,
                      ardupilot_dir) -> RunResult:
    """:func:`run_full_stack` on ArduPilot's own SITL (``--autopilot ardupilot-sitl``)."""
    from fcfca_uav.mavlink.tlog import read_messages

    tele_port, rec_port, cmd_port = ports
    if any(f.kind == "packet_loss" for f in sc.faults):
        raise FullStackUnavailable("--autopilot ardupilot-sitl: no faults are wired to ArduPilot's SITL")
    apf = _ArduPilotFleet(sc, speedup, tele_port, ardupilot_dir, origin, work)
    root = Path(__file__).resolve().parents[2]
    py = sys.executable
    procs: list[ChildProcess] = []
    wall0 = time.monotonic()
    try:
        rec = start_recorder(tlog_path, [tele_port, rec_port], root)
        procs.append(rec)
        time.sleep(0.5)
        apf.start()
        comps = []
        for k, v in enumerate(sc.vehicles):
            p = start_companion(v.id, apf.ap_base + k, cfg_path, net_base, [rec_port, cmd_port], work, speedup,
                                root, ("--algorithm", alg.value, "--connect-timeout", "60"), autopilot_scheme="udpin")
            procs.append(p)
            comps.append(p)
        # ArduPilot boots, waits for its EKF (about 42 s), then the companions take off
        wait_engaged(comps, ready_s=90.0, engaged_s=max(120.0, 400.0 / speedup))
        t0 = apf.t_s
        cmd_times = send_events(sc, alg, net_base, work, py, cmd_port, speedup, root, lambda: apf.t_s, t0)
        end_s = t0 + duration + TAIL_S
        while apf.t_s < end_s:
            for p in procs:
                if p.popen.poll() is not None:
                    raise FullStackUnavailable(f"{p.name} exited {p.popen.returncode}: {' | '.join(p.err[-5:])}")
            for inst in apf.fleet.instances:
                if not inst.alive():
                    raise FullStackUnavailable(f"{inst.label} exited {inst.proc.returncode}")
            time.sleep(0.1)
    finally:
        for p in procs[1:]:
            p.stop()
        apf.stop()
        if procs:
            procs[0].stop()
    _check_engaged(sc, work)
    # each command's time: when the first companion received it (its "command" event, on
    # the formation clock = speedup x Unix time), not when fcfca-gcs was started: on a
    # loaded machine the command process takes seconds to start, which is not forming time
    unix_minus_mono = time.time() - time.monotonic()
    for e_i in range(len(cmd_times)):
        got = [t for v in sc.vehicles for t, d in _events(work / f"v{v.id}.events", "command")
               if d.get("epoch") == e_i + 1]
        if got:
            cmd_times[e_i] = (min(got) / speedup - unix_minus_mono - apf.mono0) * speedup - t0
    tracks = flight_tracks(read_messages(tlog_path.read_bytes()), sc.n, t0, apf.boot_offsets_s(), origin)
    return _rebuild(sc, alg, seed, tracks, work, duration, cmd_times, time.monotonic() - wall0)


def load_report(sc: Scenario, work: Path, monitor, speedup: float):
    """The :class:`~fcfca_lab.scenario.fullstack_load.LoadReport` of a run in ``work``:
    ``monitor``'s CPU figures, every companion's packets and loop (its tlog and event log)."""
    from .fullstack_load import LoadReport, companion_traffic, loop_figures

    traffic, loops = [], []
    for k, v in enumerate(sc.vehicles):
        tl, ev = work / f"v{v.id}.tlog", work / f"v{v.id}.events"
        if tl.exists():
            traffic.append(companion_traffic(tl, v.id, k + 1))
            if ev.exists():
                loops.append(loop_figures(ev, tl, v.id, k + 1, speedup))
    return LoadReport(speedup, monitor.figures(), traffic, loops, monitor.loadavg_start, monitor.loadavg_end)


def _check_engaged(sc: Scenario, work: Path) -> None:
    """A companion that lost its autopilot or was released did not fly the scenario: the
    run measures the machine, not the algorithm, and is refused."""
    for v in sc.vehicles:
        for _, d in _events(work / f"v{v.id}.events", "engage"):
            if d.get("frm") == "engaged" and d.get("to") in ("released", "lost"):
                texts = [x.get("text", "") for _, x in _events(work / f"v{v.id}.events", "autopilot_text")]
                raise FullStackUnavailable(
                    f"the full stack did not hold: companion {v.id} went engaged -> {d['to']}"
                    + (f" (autopilot: {texts[-1]})" if texts else "")
                    + "; the setpoint stream was starved — lower --speedup or free CPU")


def flight_tracks(messages, n: int, t0_s: float, boot_offsets_s: dict[int, float], origin) -> dict[int, np.ndarray]:
    """Per sysid 1..n, the fixes of GLOBAL_POSITION_INT as rows (t_s, north_m, east_m,
    vn_mps, ve_mps), t_s on flight time: the vehicle's ``time_boot_ms`` plus its boot
    time on the fleet's clock (``boot_offsets_s``, 0 when missing), minus ``t0_s``, the
    fleet's clock at engagement. The arrival time of each message (the tlog's stamp)
    is not used. Rows are sorted by that time; a repeated ``time_boot_ms`` (the same
    fix received twice, or a frozen estimator) is kept once."""
    from fcfca_uav.mavlink.frames import geodetic_to_ned_m

    rows: dict[int, list] = {}
    for _t_unix, m in messages:
        if m.get_type() != "GLOBAL_POSITION_INT":
            continue
        sysid = m.get_srcSystem()
        if not 1 <= sysid <= n:
            continue
        t = m.time_boot_ms * 1e-3 + boot_offsets_s.get(sysid, 0.0) - t0_s
        ned = geodetic_to_ned_m(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, origin)
        rows.setdefault(sysid, []).append((t, ned[0], ned[1], m.vx * 0.01, m.vy * 0.01))
    out = {}
    for sysid, r in rows.items():
        a = np.array(r, dtype=float)
        a = a[np.argsort(a[:, 0], kind="stable")]
        keep = np.concatenate([[True], np.diff(a[:, 0]) > 0])
        out[sysid] = a[keep]
    return out


def event_times(messages, n_events: int, t0_s: float, boot_offsets_s: dict[int, float]) -> list[float | None]:
    """Flight time of each event as the formation flew it: the first FCFCA_PLAN of epoch
    e + 1 (the coordinator announces it one guidance period after the command reached
    it), else the first FCFCA_STATUS flying that epoch; None when the tlog has neither.

    The time at which ``fcfca-gcs command`` was started is not the event: on a loaded
    machine the process takes seconds of wall time to start, which the speedup turns
    into tens of simulated seconds (measured: the outfield swap's command 12.7 s late at
    speedup 2, and "21.0 s after the event" for a closest approach 8.3 s after the
    plan). The arrival time of the message is put on flight time by the arrivals of
    sysid 1's fixes and their ``time_boot_ms`` (:func:`flight_tracks`' clock), the same
    event the ground station's figures start their window at (the first FCFCA_PLAN of a
    new epoch)."""
    arr, fl = [], []
    first: dict[int, float] = {}
    status: dict[int, float] = {}
    for t_unix, m in messages:
        kind = m.get_type()
        if kind == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 1:
            arr.append(t_unix)
            fl.append(m.time_boot_ms * 1e-3 + boot_offsets_s.get(1, 0.0) - t0_s)
        elif kind == "FCFCA_PLAN":
            first.setdefault(int(m.epoch), t_unix)
        elif kind == "FCFCA_STATUS":
            status.setdefault(int(m.epoch), t_unix)
    if len(arr) < 2:
        return [None] * n_events
    a, f = np.asarray(arr), np.asarray(fl)
    order = np.argsort(a, kind="stable")
    a, f = a[order], f[order]
    out: list[float | None] = []
    for e in range(n_events):
        t = first.get(e + 1, status.get(e + 1))
        out.append(None if t is None else float(np.interp(t, a, f)))
    return out


def _rebuild(sc, alg, seed, tracks: dict[int, np.ndarray], work, duration, cmd_times, wall_s: float) -> RunResult:
    """A :class:`RunResult` from the fixes of :func:`flight_tracks`, interpolated onto the
    scenario's rate."""
    if len(tracks) != sc.n:
        raise FullStackUnavailable(f"the tlog has GLOBAL_POSITION_INT of {len(tracks)} of {sc.n} vehicles")
    dt = 1.0 / sc.rate_hz
    lo = max(min(r[0] for r in tr) for tr in tracks.values())
    hi = min(max(r[0] for r in tr) for tr in tracks.values())
    # the grid falls on the fixes' own stamps (a simulated fleet reports every vehicle at
    # the same instants): a sample halfway between two fixes averages their GPS noise,
    # and read the outfield swap's closest approach 0.24 m off what was logged (and what
    # the ground station's figures read)
    first = lo + dt * max(0, math.ceil(-lo / dt - 1e-9))
    t = first + dt * np.arange(int(math.floor((min(duration, hi) - first) / dt + 1e-9)) + 1)
    n = sc.n
    pos = np.zeros((len(t), n, 2)); vel = np.zeros((len(t), n, 2))
    for k in range(n):
        tr = tracks[k + 1]
        for c in range(2):
            pos[:, k, c] = np.interp(t, tr[:, 0], tr[:, 1 + c])
            vel[:, k, c] = np.interp(t, tr[:, 0], tr[:, 3 + c])
    acc = np.gradient(vel, dt, axis=0)
    sp = np.linalg.norm(vel, axis=-1)
    u = vel / np.maximum(sp, 1e-9)[..., None]
    lat = -acc[..., 0] * u[..., 1] + acc[..., 1] * u[..., 0]
    ref = np.asarray(sc.cruise_velocity_mps)[None, None, :] * t[:, None, None]
    rel = pos - ref
    events = []
    for e_i, ev in enumerate(sc.events):
        te = cmd_times[e_i] if e_i < len(cmd_times) else ev.t_s
        k = int(np.clip(np.searchsorted(t, te), 0, len(t) - 1))
        fc = forecast(rel[k], ev.targets_m, sc.params)
        plan = None
        if alg is Algorithm.FCFCA:
            anns = [d for _, d in _events(work / f"v{sc.ids[0]}.events", "plan_announced")
                    + [x for v in sc.ids[1:] for x in _events(work / f"v{v}.events", "plan_announced")]
                    if d.get("epoch") == e_i + 1]
            if anns:
                d = anns[0]
                tm = np.asarray(d.get("deltas_m", np.zeros((n, 2))), float).reshape(n, 2)
                stages = tuple(np.asarray(st, float).reshape(n, 2) for st in d.get("stages_m", ()))
                plan = FlownPlan(d.get("status") in ("transition", "restoration", "ok", "formed"), tm, math.nan,
                                 stages_m=stages)
        events.append(EventRecord(float(t[k]), ev.label, ev.targets_m, rel[k], fc.collisions, plan))
    zeros = np.zeros((len(t), n, 2))
    return RunResult(sc, alg, seed, t, pos, rel, vel, acc, lat, zeros, np.zeros(len(t), np.int8),
                     np.repeat(sc.events[0].targets_m[None], len(t), 0), zeros, events, [], wall_s)
