"""End-to-end harness: a real sitl_harness fleet over UDP on loopback, real
fcfca-companion processes, and a small ground station (a UDP socket speaking the
fcfca dialect) that sends formation commands and records everything it hears.

Distances are measured from the vehicles' own telemetry (GLOBAL_POSITION_INT on
each vehicle's ``gcs`` link), not from the companions' view, and from the simulator's
ground truth (:class:`GroundTruth`, every tick's true positions).

Waits are in simulated time: :meth:`Scenario.sleep_sim` and :meth:`Scenario.wait_sim`
read the fleet's clock, and their wall-clock timeouts are scaled to the speed the fleet
achieves (a starved machine runs slower than ``speedup``), so a busy machine slows a
test down instead of failing it. A process start is waited for by its own line
(``FCFCA_COMPANION_READY``, ``..._ENGAGED``: :meth:`Proc.wait_line`) with a generous
ceiling, :data:`START_CEILING_S`, that is a safety net against a hung process, not a
measurement: a companion took 20 wall seconds to say READY at load 30. Nothing in an e2e
test judges a wall-clock interval. :class:`CpuHog` starves the machine on purpose.
"""

from __future__ import annotations

import bisect
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fcfca_uav.companion.eventlog import parse_event
from fcfca_uav.mavlink import modes
from fcfca_uav.mavlink.codec import Encoder, Parser
from fcfca_uav.mavlink.frames import GeoPoint, geodetic_to_ned_m, ned_to_geodetic
from sitl_harness import dynamics as dyn
from sitl_harness.fleet import Fleet, FleetConfig, PortConfig, free_udp_port_range
from sitl_harness.autopilot import VehicleSpec
from sitl_harness.profiles import ARDUPILOT

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
HOME = GeoPoint(30.0, 120.0, 0.0)
#: Wall seconds a process start (interpreter, imports, sockets, the autopilot's first
#: messages) may take before the test gives up on it: a safety net, not a measurement.
START_CEILING_S = 240.0


class GroundTruth:
    """The simulator's truth, recorded by the fleet every tick (``Fleet.on_tick``): each
    vehicle's true horizontal position in the HOME frame (its home offset plus its true
    local position), keyed by simulated time."""

    def __init__(self, fleet: Fleet) -> None:
        self.offsets = np.array([geodetic_to_ned_m(ap.home.lat_deg, ap.home.lon_deg, ap.home.alt_m, HOME)[:2]
                                 for ap in fleet.vehicles])
        self.t: list[float] = []
        self.pos: list[np.ndarray] = []
        self.setpoints: list[list[int]] = []      # per tick: each vehicle's setpoints accepted so far
        self.modes: list[list] = []               # per tick: each vehicle's flight mode (FlightMode)
        fleet.on_tick = self._on_tick

    def _on_tick(self, t_s: float, vehicles) -> None:
        self.pos.append(self.offsets + np.array([ap.state.pos_ned_m[:2] for ap in vehicles]))
        self.setpoints.append([ap.stats["setpoints_accepted"] for ap in vehicles])
        self.modes.append([ap.mode for ap in vehicles])
        self.t.append(t_s)

    def first_in_mode(self, instance: int, mode, since_sim: float = -math.inf) -> float | None:
        """The first simulated time (since ``since_sim``) at which the vehicle flew in
        ``mode``, by the simulator's own state (not its telemetry), or None."""
        n = len(self.t)
        for k in range(n):
            if self.t[k] >= since_sim and self.modes[k][instance] is mode:
                return self.t[k]
        return None

    def last_setpoint_s(self, instance: int, until_sim: float = math.inf) -> float | None:
        """The simulated time of the last tick (up to ``until_sim``) at which the vehicle
        accepted a setpoint, or None."""
        n = len(self.t)
        last = None
        for k in range(1, n):
            if self.t[k] > until_sim:
                break
            if self.setpoints[k][instance] > self.setpoints[k - 1][instance]:
                last = self.t[k]
        return last

    def setpoint_window(self, instance: int, t0_sim: float, t1_sim: float) -> tuple[float, float]:
        """(setpoints the vehicle accepted per simulated second, largest simulated gap
        between two ticks that brought one) over [t0_sim, t1_sim]: the stream as the
        vehicle gets it, on its own clock."""
        n = len(self.t)
        t = np.array(self.t[:n])
        c = np.array([row[instance] for row in self.setpoints[:n]])
        ok = (t >= t0_sim) & (t <= t1_sim)
        t, c = t[ok], c[ok]
        if len(t) < 2:
            return 0.0, t1_sim - t0_sim
        got = t[1:][np.diff(c) > 0]
        gaps = np.diff(np.concatenate([[t0_sim], got, [t1_sim]]))
        return (c[-1] - c[0]) / (t1_sim - t0_sim), float(gaps.max())

    def min_distance(self, since_sim: float = -math.inf, until_sim: float = math.inf) -> tuple[float, float]:
        """(smallest true pairwise horizontal distance, its simulated time) over the window."""
        n = len(self.t)
        t = np.array(self.t[:n])
        p = np.array(self.pos[:n])
        ok = (t >= since_sim) & (t <= until_sim)
        if not ok.any():
            return math.inf, math.nan
        p = p[ok]
        d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)
        k = p.shape[1]
        d[:, np.arange(k), np.arange(k)] = np.inf
        m = d.reshape(len(p), -1).min(axis=1)
        i = int(m.argmin())
        return float(m[i]), float(t[ok][i])

    def latest(self) -> np.ndarray:
        """(n, 2) true horizontal positions at the last tick, in the fleet's vehicle order."""
        return np.array(self.pos[len(self.t) - 1])

    def breaches(self, d_s: float, since_sim: float = -math.inf) -> int:
        """Ticks (since ``since_sim``) at which some pair was closer than ``d_s``."""
        n = len(self.t)
        t = np.array(self.t[:n])
        p = np.array(self.pos[:n])[t >= since_sim]
        if not len(p):
            return 0
        d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)
        k = p.shape[1]
        d[:, np.arange(k), np.arange(k)] = np.inf
        return int((d.reshape(len(p), -1).min(axis=1) < d_s).sum())


class CpuHog:
    """One busy process per core (``python -c "while 1: pass"``), started by the test and
    always stopped by it (use as a context manager): the machine starved on purpose."""

    def __init__(self, n: int | None = None) -> None:
        self.n = n or os.cpu_count() or 2
        self.procs: list[subprocess.Popen] = []

    def __enter__(self) -> "CpuHog":
        for _ in range(self.n):
            self.procs.append(subprocess.Popen([PY, "-c", "while 1: pass"]))
        return self

    def __exit__(self, *exc) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait(5)


class Recorder:
    """A UDP socket on which messages are collected by a thread."""

    def __init__(self, name: str) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.parser = Parser()
        self.msgs: list[tuple[float, object, tuple]] = []
        # per message type: arrival times and messages, in order (a look is a bisection, not a
        # scan of everything heard: a test polls them while the simulator shares the
        # interpreter, and a scan of minutes of telemetry per poll starved it)
        self._by_type: dict[str, tuple[list[float], list]] = {}
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name=name, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            now = time.monotonic()
            for m in self.parser.feed_datagram(data):
                with self.lock:
                    self.msgs.append((now, m, addr))
                    ts, ms = self._by_type.setdefault(m.get_type(), ([], []))
                    ts.append(now)
                    ms.append(m)

    def of(self, name: str, since: float = 0.0) -> list:
        with self.lock:
            ts, ms = self._by_type.get(name, ((), ()))
            k = bisect.bisect_left(ts, since)
            return list(zip(ts[k:], ms[k:]))

    def close(self) -> None:
        self._stop.set()
        self._t.join(1.0)
        self.sock.close()


@dataclass
class Proc:
    vid: int
    popen: subprocess.Popen
    out: list[str] = field(default_factory=list)
    events_path: Path | None = None
    tlog_path: Path | None = None
    _ev_offset: int = 0
    _ev_cache: list = field(default_factory=list)

    def _reader(self) -> None:
        for line in self.popen.stdout:
            self.out.append(line.rstrip("\n"))

    def wait_line(self, prefix: str, timeout: float = START_CEILING_S) -> str:
        """The first output line starting with ``prefix``; ``timeout`` (wall s) is a ceiling
        against a hung process, not a measurement (a process start on a starved machine
        takes what it takes)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for line in list(self.out):
                if line.startswith(prefix):
                    return line
            if self.popen.poll() is not None and not any(l.startswith(prefix) for l in self.out):
                raise AssertionError(f"companion {self.vid} exited {self.popen.returncode}: "
                                     f"{self.popen.stderr.read()[-2000:]}")
            time.sleep(0.02)
        raise AssertionError(f"companion {self.vid}: no {prefix} line within {timeout} s; out={self.out}")

    def events(self, name: str | None = None) -> list[tuple[float, str, dict]]:
        """The companion's events so far (only ``name``'s when given), read incrementally:
        each call parses only the lines written since the last (with the event log's own
        parser); a last line not yet ended waits for the next call."""
        if self.events_path is None or not self.events_path.exists():
            return []
        with open(self.events_path, "rb") as f:
            f.seek(self._ev_offset)
            data = f.read()
        end = data.rfind(b"\n") + 1
        for line in data[:end].decode("utf-8", errors="replace").split("\n")[:-1]:
            try:
                self._ev_cache.append(parse_event(line))
            except (ValueError, KeyError, TypeError):
                continue                 # a damaged line (read_events counts them as bad)
        self._ev_offset += end
        if name is None:
            return list(self._ev_cache)
        return [e for e in self._ev_cache if e[1] == name]


class Scenario:
    """Fleet + companions + ground station for one test."""

    def __init__(self, tmp: Path, specs: list[VehicleSpec], config_text: str, *, speedup: float = 1.0,
                 seed: int = 1, faults: dict | None = None, api_remote_base: int = 0,
                 companion_nice: int = 0) -> None:
        self.tmp = tmp
        self.speedup = speedup
        # raised (COMPANION_NICE): this thread now, so that what it starts inherits it -- the
        # recorders, the simulator's thread, the companions (see _raise_priority)
        self._nice_before = _raise_priority(companion_nice)
        self.telemetry = Recorder("telemetry")
        self.gcs = Recorder("gcs")
        ports = PortConfig(gcs_local_base=0, gcs_remote_port=self.telemetry.port, api_local_base=0,
                           api_remote_base=api_remote_base)
        self.fleet = Fleet(FleetConfig(vehicles=tuple(specs), ports=ports, seed=seed, faults=faults or {}))
        self.n = len(specs)
        self.net_base = free_udp_port_range(self.n)
        self.config_path = tmp / "formation.toml"
        self.config_path.write_text(config_text)
        self.procs: dict[int, Proc] = {}
        self.enc = Encoder(250, 190)
        self.truth = GroundTruth(self.fleet)
        self.fleet.start_background(speedup)
        self._ask_streams()

    def _ask_streams(self) -> None:
        """An ArduPilot vehicle streams only HEARTBEAT until asked (the simulator is
        strict, as ArduPilot is): the telemetry recorder asks on its own link, as
        MAVProxy and QGroundControl do on connecting."""
        for k, ap in enumerate(self.fleet.vehicles):
            if ap.profile is ARDUPILOT:
                data = self.enc.message("REQUEST_DATA_STREAM", target_system=ap.sysid, target_component=1,
                                        req_stream_id=0, req_message_rate=10, start_stop=1)
                self.telemetry.sock.sendto(data, ("127.0.0.1", self.fleet.endpoint(k, "gcs").local_port))

    def unraised(self) -> None:
        """``preexec_fn`` for a process that is no part of the vehicles (an attacker, another
        machine's station): back to the test's own priority."""
        if self._nice_before is not None:
            os.setpriority(os.PRIO_PROCESS, 0, self._nice_before)

    def api_url(self, instance: int) -> str:
        ep = self.fleet.endpoint(instance, "api")
        return f"udpout:127.0.0.1:{ep.local_port}"

    def start(self, vid: int, instance: int, *extra: str, url: str | None = None) -> Proc:
        ev = self.tmp / f"v{vid}.events"
        tl = self.tmp / f"v{vid}.tlog"
        cmd = [PY, "-m", "fcfca_uav.companion.cli", "--id", str(vid), "--autopilot", url or self.api_url(instance),
               "--config", str(self.config_path), "--network", f"udp:127.0.0.1:{self.net_base}",
               "--gcs", f"udp:127.0.0.1:{self.gcs.port}", "--log", str(tl), "--event-log", str(ev),
               "--time-scale", str(self.speedup), *extra]
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        proc = Proc(vid, p, events_path=ev, tlog_path=tl)
        threading.Thread(target=proc._reader, daemon=True).start()
        self.procs[vid] = proc
        return proc

    def net_addr(self, index: int) -> tuple[str, int]:
        return ("127.0.0.1", self.net_base + index)

    def send_command(self, epoch: int, *, swap: tuple[int, int] | None = None, ids=None, targets=None,
                     repeats: int = 3, loss: float = 0.0, rng=None) -> None:
        if swap is not None:
            fields = dict(epoch=epoch, target_n=[0.0] * 8, target_e=[0.0] * 8, command=2, count=0,
                          vehicle_ids=[0] * 8, swap_a=swap[0], swap_b=swap[1])
        else:
            n = len(ids)
            fields = dict(epoch=epoch, target_n=[float(t[0]) for t in targets] + [0.0] * (8 - n),
                          target_e=[float(t[1]) for t in targets] + [0.0] * (8 - n), command=1, count=n,
                          vehicle_ids=list(ids) + [0] * (8 - n), swap_a=0, swap_b=0)
        data = self.enc.message("FCFCA_FORMATION_COMMAND", **fields)
        for _ in range(repeats):
            for k in range(self.n):
                if rng is not None and rng.random() < loss:
                    continue
                self.gcs.sock.sendto(data, self.net_addr(k))
            time.sleep(0.02)

    def sim_s(self, wall_s: float) -> float:
        return wall_s * self.speedup

    def sim_now(self) -> float:
        """The fleet's simulated time, s."""
        return self.fleet.t_s

    def pace(self) -> float:
        """Simulated seconds per wall second the fleet achieves (its ``speedup`` until it
        has run a second; never below a tenth of it, so a timeout stays bounded)."""
        a = self.fleet.achieved_speedup()
        if not math.isfinite(a) or time.monotonic() - (self.fleet._run_wall0 or 0.0) < 1.0:
            return self.speedup
        return max(0.1 * self.speedup, min(a, self.speedup))

    def sleep_sim(self, sim_s: float) -> None:
        """Wait until the simulator has flown ``sim_s`` more simulated seconds."""
        end = self.fleet.t_s + sim_s
        limit = time.monotonic() + 10.0 * sim_s / self.speedup + 10.0
        while self.fleet.t_s < end:
            assert time.monotonic() < limit, f"the simulator did not fly {sim_s} s (at {self.pace():.2f}x)"
            time.sleep(min(0.02, max(0.001, (end - self.fleet.t_s) / self.speedup)))

    def wait_sim(self, pred, timeout_sim: float, what: str, poll_sim: float = 0.1):
        """``pred()`` true within ``timeout_sim`` simulated seconds (its value), else
        AssertionError. The wall-clock guard is scaled to the achieved speed."""
        end = self.fleet.t_s + timeout_sim
        while True:
            v = pred()
            if v:
                return v
            if self.fleet.t_s >= end:
                raise AssertionError(f"timed out after {timeout_sim} simulated s waiting for {what} "
                                     f"(fleet at {self.pace():.2f}x real time)")
            self.sleep_sim(min(poll_sim, max(0.0, end - self.fleet.t_s)) or self.fleet.tick_s)

    def command_until_formed(self, procs: list["Proc"], send, timeout_sim: float, what: str,
                             attempts: int = 5, pause_sim: float = 3.0) -> tuple[int, int]:
        """``send(epoch)`` for epoch 1, then wait (in simulated time) until every companion of
        ``procs`` says formed after it. A plan refused or infeasible for that epoch (a
        vehicle looked stale or uncontrolled when the command came: on a starved machine a
        late loop or a late simulator) is commanded again with the next epoch after a
        pause, as an operator would. Returns (the epoch flown, the refusals)."""
        epoch, refused = 1, 0
        send(epoch)

        def done():
            if all([e for e in p.events("plan_started") if e[2]["epoch"] == epoch] and p.events("formed")
                   and p.events("formed")[-1][0] > [e for e in p.events("plan_started") if e[2]["epoch"] == epoch][0][0]
                   for p in procs):
                return True
            bad = [e for p in procs for e in p.events("plan_announced")
                   if e[2]["epoch"] == epoch and e[2]["status"] in ("refused", "infeasible")]
            return "again" if bad else False

        while True:
            got = self.wait_sim(done, timeout_sim, what)
            if got is True:
                return epoch, refused
            refused += 1
            assert refused <= attempts, f"{what}: the command was refused {refused} times"
            self.sleep_sim(pause_sim)
            epoch += 1
            send(epoch)

    def positions(self, since: float = 0.0) -> dict[int, list[tuple[float, np.ndarray]]]:
        """Per sysid: (monotonic t, [north, east, down] in the HOME frame) from telemetry."""
        out: dict[int, list] = {}
        for t, m in self.telemetry.of("GLOBAL_POSITION_INT", since):
            ned = geodetic_to_ned_m(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, HOME)
            out.setdefault(m.get_srcSystem(), []).append((t, np.asarray(ned)))
        return out

    def min_distance(self, since: float = 0.0, until: float = math.inf) -> float:
        """Smallest horizontal distance between any two vehicles, pairing telemetry
        samples by time (linear interpolation onto the first vehicle's sample times)."""
        pos = self.positions(since)
        best = math.inf
        keys = sorted(pos)
        for a in range(len(keys)):
            for b in range(a + 1, len(keys)):
                ta = np.array([t for t, _ in pos[keys[a]] if t <= until])
                pa = np.array([p[:2] for t, p in pos[keys[a]] if t <= until])
                tb = np.array([t for t, _ in pos[keys[b]]])
                pb = np.array([p[:2] for _, p in pos[keys[b]]])
                if len(ta) < 2 or len(tb) < 2:
                    continue
                ok = (ta >= tb[0]) & (ta <= tb[-1])
                pbn = np.interp(ta[ok], tb, pb[:, 0])
                pbe = np.interp(ta[ok], tb, pb[:, 1])
                d = np.hypot(pa[ok, 0] - pbn, pa[ok, 1] - pbe)
                if len(d):
                    best = min(best, float(d.min()))
        return best

    def latest_positions(self) -> dict[int, np.ndarray]:
        """Every vehicle's position at one common recent time (the earliest of their
        last samples; others interpolated): at 1 km/s, 0.1 s between samples is 100 m."""
        pos = self.positions(time.monotonic() - 2.0)
        t_common = min(v[-1][0] for v in pos.values())
        out = {}
        for k, v in pos.items():
            ts = np.array([t for t, _ in v])
            ps = np.array([p for _, p in v])
            out[k] = np.array([np.interp(t_common, ts, ps[:, j]) for j in range(3)])
        return out

    def modes(self, sysid: int, since: float = 0.0) -> list[tuple[float, modes.FlightMode | None]]:
        out = []
        for t, m in self.telemetry.of("HEARTBEAT", since):
            if m.get_srcSystem() != sysid:
                continue
            fam = modes.detect_autopilot(m.autopilot)
            vc = modes.vehicle_class_from_mav_type(m.type)
            if fam is None or vc is None:
                continue
            out.append((t, modes.decode_mode(fam, vc, m.base_mode, m.custom_mode)))
        return out

    def wait_until(self, pred, timeout_wall: float, what: str, poll: float = 0.05):
        """``pred()`` true within ``timeout_wall`` wall seconds. Only for what runs on no
        simulated clock; anything the fleet or a companion does is waited for with
        :meth:`wait_sim`."""
        end = time.monotonic() + timeout_wall
        while time.monotonic() < end:
            v = pred()
            if v:
                return v
            time.sleep(poll)
        raise AssertionError(f"timed out after {timeout_wall} s waiting for {what}")

    def close(self) -> None:
        for p in self.procs.values():
            if p.popen.poll() is None:
                p.popen.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.popen.wait(5)
            except subprocess.TimeoutExpired:
                p.popen.kill()
        self.fleet.stop()
        self.fleet.close()
        self.telemetry.close()
        self.gcs.close()
        if self._nice_before is not None:               # back to the test's own priority
            os.setpriority(os.PRIO_PROCESS, 0, self._nice_before)


#: ``nice`` increment for an e2e Scenario: its thread, recorders, simulator and companions
#: (negative: a raised priority, which needs root or CAP_SYS_NICE; without it they run at
#: the test's own priority). See :func:`_raise_priority`.
COMPANION_NICE = int(os.environ.get("FCFCA_E2E_COMPANION_NICE", "-10"))


def _raise_priority(nice: int) -> int | None:
    """Raise the calling thread by ``nice`` (Linux keeps a nice value per thread, and a
    thread or process inherits its creator's): the previous value to restore, or None
    when ``nice`` is 0 or the test may not raise (no root or CAP_SYS_NICE).

    The e2e tests pass :data:`COMPANION_NICE`, so the Scenario's recorders, its
    simulator's thread and its companions all run raised, as a flight-critical process
    runs raised on a companion computer (``nice``, ``chrt``) and an autopilot on its own
    processor. At 3x, PX4's 1 s offboard-loss timeout is 0.33 wall s, which a starved
    nice-0 companion overran by 1.7 s under a CPU hog; a simulator thread raised alone
    still waited for the test's main thread, descheduled while it held the interpreter
    lock, and caught up in a burst its companions could not follow (PX4 left OFFBOARD).
    What these tests check is the companions' function; a starved companion is
    tests/companion/test_starve_e2e.py's subject (its Scenario keeps the test's
    priority). The thread is restored by :meth:`Scenario.close`."""
    if not nice:
        return None
    before = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, before + nice)
    except OSError:
        return None
    return before


def _home(north_m: float, east_m: float) -> GeoPoint:
    """Each vehicle's home (its own local NED origin) is its spawn point, as in PX4's
    multi-vehicle SITL: the companions must work from global positions."""
    return ned_to_geodetic((north_m, east_m, 0.0), HOME)


def fixed_wing_spec(profile: str, north_m: float, east_m: float = 0.0, alt_m: float = 450.0,
                    speed_mps: float = 27.5) -> VehicleSpec:
    return VehicleSpec(profile=profile, limits=dyn.VehicleLimits.fixed_wing(), home=_home(north_m, east_m),
                       pos_ned_m=(0.0, 0.0, -alt_m), vel_ned_mps=(speed_mps, 0.0, 0.0), airborne=True)


def multirotor_spec(profile: str, north_m: float, east_m: float, alt_m: float = 50.0) -> VehicleSpec:
    return VehicleSpec(profile=profile, limits=dyn.VehicleLimits.multirotor(), home=_home(north_m, east_m),
                       pos_ned_m=(0.0, 0.0, -alt_m), vel_ned_mps=(0.0, 0.0, 0.0), airborne=True)


class TcpRelay:
    """A TCP server in front of a vehicle's UDP API link (sitl_harness has no TCP
    endpoint): the TCP byte stream is cut into whole MAVLink packets, one datagram each;
    datagrams from the vehicle are written to the stream as they come."""

    def __init__(self, udp_target: tuple[str, int]) -> None:
        from fcfca_uav.mavlink.codec import packet_length
        self._plen = packet_length
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.port = self.srv.getsockname()[1]
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.udp.settimeout(0.05)
        self.target = udp_target
        self.packets_up = 0
        self._stop = threading.Event()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        self.srv.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, _ = self.srv.accept()
                break
            except socket.timeout:
                continue
        else:
            return
        import select
        conn.setblocking(False)
        self.udp.setblocking(False)
        buf = b""
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([conn, self.udp], [], [], 0.1)
                if conn in ready:
                    data = conn.recv(65536)
                    if not data:
                        return
                    buf += data
                    while True:
                        n = self._plen(buf, 0)
                        if n is None or n > len(buf):
                            break
                        self.udp.sendto(buf[:n], self.target)
                        self.packets_up += 1
                        buf = buf[n:]
                if self.udp in ready:
                    try:
                        while True:
                            d, _ = self.udp.recvfrom(65536)
                            conn.sendall(d)
                    except BlockingIOError:
                        pass
        except OSError:
            return                       # the companion closed the connection
        conn.close()

    def close(self) -> None:
        self._stop.set()
        self.srv.close()
        self.udp.close()


def six_missile_swap(tmp: Path, k: float = 2.0, d_s_m: float = 650.0, companion_nice: int = 0) -> dict:
    """The paper's six-missile swap at full scale (1000 m spacing, d_s = 650 m, 1020 m/s,
    supersonic-missile limits, PX4 profile) at ``k`` x real time: command swap 2 <-> 5
    after 8 simulated seconds, wait (in simulated time) until every companion says
    formed, fly 6 s more. Returns what was measured, from the simulator's ground truth
    and the companions' event logs; asserts only that the run happened (the caller
    judges the numbers)."""
    from fcfca_uav.companion.config import load_config
    path = ROOT / "scenarios/formations/companion_six_missile.toml"
    cfg = load_config(path)
    specs = [VehicleSpec(profile="px4", limits=dyn.VehicleLimits.supersonic_missile(), home=_home(*p),
                         pos_ned_m=(0.0, 0.0, -10000.0), vel_ned_mps=(1020.0, 0.0, 0.0), airborne=True)
             for p in cfg.formation.positions_m]
    sc = Scenario(tmp, specs, path.read_text(), speedup=k, companion_nice=companion_nice)
    try:
        for i, vid in enumerate(cfg.ids):
            sc.start(vid, i)
        for vid in cfg.ids:
            sc.procs[vid].wait_line("FCFCA_COMPANION_READY", 60)
            sc.procs[vid].wait_line("FCFCA_COMPANION_ENGAGED", 90)
        sc.sleep_sim(8.0)
        t_cmd = sc.sim_now()
        n_t = len(sc.truth.t)
        v_cmd = (sc.truth.pos[n_t - 1] - sc.truth.pos[n_t - 2]) / (sc.truth.t[n_t - 1] - sc.truth.t[n_t - 2])
        heading_off_deg = float(np.degrees(np.abs(np.arctan2(v_cmd[:, 1], v_cmd[:, 0]))).max())
        wall_cmd = time.monotonic()
        procs = [sc.procs[v] for v in cfg.ids]
        # as an operator would: a plan refused (a vehicle looked stale or uncontrolled when
        # the command came: a starved simulator's silence) is commanded again, a new epoch
        epoch, refused = 1, 0
        sc.send_command(epoch, swap=(2, 5))

        def done():
            if all(p.events("formed") for p in procs):
                return True
            bad = [e for p in procs for e in p.events("plan_announced")
                   if e[2]["epoch"] == epoch and e[2]["status"] in ("refused", "infeasible")]
            return "again" if bad else False

        while True:
            try:
                # holds are allowed: on a starved machine the transition holds most of the time
                got = sc.wait_sim(done, 480.0, "six missiles formed")
            except AssertionError as exc:
                dmin, t_min = sc.truth.min_distance(t_cmd - 1.0)
                raise AssertionError(f"{exc}; so far: min true distance {dmin:.1f} m at +{t_min - t_cmd:.1f} s, "
                                     f"{sc.truth.breaches(d_s_m, t_cmd - 1.0)} ticks below d_s {d_s_m:g} m") from None
            if got is True:
                break
            refused += 1
            assert refused <= 5, "the swap was refused five times"
            sc.sleep_sim(3.0)
            epoch += 1
            sc.send_command(epoch, swap=(2, 5))
        forming_s = sc.sim_now() - t_cmd
        sc.sleep_sim(6.0)
        slots = cfg.initial_slots_m[[0, 4, 2, 3, 1, 5]]
        q = sc.truth.latest()
        e = (slots[None, :, :] - slots[:, None, :]) - (q[None, :, :] - q[:, None, :])
        dmin, t_min = sc.truth.min_distance(t_cmd - 1.0)
        ann = [e for p in procs for e in p.events("plan_announced") if e[2]["epoch"] == epoch][0][2]
        # the plan each companion flies: the last it accepted (received and verified, or its own);
        # a starved coordinator may be out-announced by a lower-id one before the start
        def flown(p):
            held = [e for e in p.events() if (e[1] == "plan_received" and e[2]["result"] == "accepted")
                    or e[1] == "plan_announced"]
            return held[-1][2]["digest"] if held else None
        digests = {flown(p) for p in procs}
        holds = sum(len(p.events("hold")) for p in procs)
        waited_s = sum(e[2]["waited_s"] for p in procs for e in p.events("plan_steady"))
        health = [ev for p in procs for ev in p.events("health")]
        return dict(cfg=cfg, min_distance_m=dmin, t_min_s=t_min - t_cmd, d_s_m=d_s_m,
                    breaches=sc.truth.breaches(d_s_m, t_cmd - 1.0), forming_s=forming_s,
                    wall_forming_s=time.monotonic() - wall_cmd, pair_error_m=float(np.linalg.norm(e, axis=-1).max()),
                    announced=ann, digests=digests, heading_off_deg=heading_off_deg, plan_waited_s=waited_s,
                    refused=refused, holds=holds, health_events=len(health),
                    late_events=sum(1 for ev in health if ev[2]["flags"] & 1),
                    stale_events=sum(1 for ev in health if ev[2]["flags"] & 2),
                    pace=sc.pace(), behind_resets=sc.fleet.behind_resets, behind_s=sc.fleet.behind_s,
                    telemetry_min_distance_m=sc.min_distance(wall_cmd - 1.0))
    finally:
        # the truth kept for benchmarks/starve_swap.py --analyze, also when the run failed
        n_t = len(sc.truth.t)
        np.savez(tmp / "truth.npz", t_s=np.array(sc.truth.t[:n_t]), pos_m=np.array(sc.truth.pos[:n_t]).reshape(n_t, -1, 2),
                 behind=np.array(sc.fleet.behind_log, float).reshape(-1, 2), ids=np.array(cfg.ids))
        sc.close()
