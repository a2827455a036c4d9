"""The fleet: N simulated autopilots, their sockets, and the clock.

This is the only module of ``sitl_harness`` that does I/O or reads a clock.

Port convention (like PX4 SITL's, all on 127.0.0.1), for vehicle ``i`` (0-based,
sysid ``i + 1``), two MAVLink links with separate sequence numbers and rates:

===========  =====================  ==============================
link         vehicle listens on      vehicle sends to
===========  =====================  ==============================
``gcs``      ``18570 + i``           ``14550`` (shared by all)
``api``      ``14580 + i``           ``14540 + i``
===========  =====================  ==============================

Each link also replies to the address it last heard from. A base of 0 in
:class:`PortConfig` lets the OS choose the vehicle's local ports (tests);
:meth:`Fleet.endpoints` reports the real ones.

Two ways to run time:

* lockstep -- :meth:`Fleet.advance` moves simulated time only when told, as
  fast as the CPU allows (tests, benchmarks); sockets, if any, are polled at
  every tick;
* real time -- :meth:`Fleet.run` / :meth:`Fleet.start_background` tie simulated
  time to ``time.monotonic()`` times ``speedup``.

Simulated Unix time. Every vehicle's SYSTEM_TIME carries the fleet's one simulated
Unix time, ``unix0_s + t_s / speedup`` (anchored to the wall clock when :meth:`run`
starts; ``speedup`` 1 in lockstep): the companions' formation clock
(``time_scale x`` Unix time, :mod:`fcfca_uav.companion.clock`) follows it, so the
companions of a starved fleet see the time the vehicles fly, not the wall clock.
When the CPU is short, :meth:`run` falls behind real time and says so (a warning,
:attr:`Fleet.behind_resets`, :meth:`Fleet.achieved_speedup`); simulated time itself
is never skipped, and its Unix time stays continuous with it.

``transport="memory"`` replaces the sockets with in-process queues
(:meth:`Fleet.send` / :meth:`Fleet.received`).
"""

from __future__ import annotations

import ipaddress
import itertools
import logging
import math
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from fcfca_uav.mavlink.modes import FlightMode
from sitl_harness import dynamics as dyn
from sitl_harness.autopilot import Autopilot, AutopilotError, VehicleSpec
from sitl_harness.link import NO_FAULTS, FaultyPipe, LinkFaults
from sitl_harness.profiles import Profile, get_profile

__all__ = [
    "VehicleSpec",
    "PortConfig",
    "FleetConfig",
    "FleetConfigError",
    "Endpoint",
    "Fleet",
    "LINKS",
    "DEFAULT_HOME",
]

log = logging.getLogger("sitl_harness.fleet")

LINKS: tuple[str, ...] = ("gcs", "api")
#: At most this many datagrams are read from one socket per tick (a flood waits in
#: the kernel buffer, which drops the excess, instead of starving the loop).
MAX_DATAGRAMS_PER_TICK = 512

#: Real time: the most simulated time (s) :meth:`Fleet.run` flies flat out to catch up
#: with its schedule; further behind, it re-anchors its pace instead (falls back). While
#: it catches up the vehicles fly faster than real time and their companions, on the
#: wall clock, cannot answer: with a catch-up of a wall second (2 simulated s at 2x, as
#: before) every vehicle of a starved fleet went without a setpoint for longer than
#: PX4's ``COM_OF_LOSS_T`` (1 s) at once, and left OFFBOARD (docs/faults.md). A quarter
#: of a second is well inside it.
MAX_CATCHUP_S = 0.25
#: A fall-back is logged at most once in this many wall seconds (with the count since).
BEHIND_LOG_EVERY_S = 5.0
#: PX4 SITL's default home (Zurich, Irchel park).
DEFAULT_HOME = GeoPoint(47.397742, 8.545594, 488.0)


class FleetConfigError(ValueError):
    """Impossible fleet configuration; the message names the key."""


@dataclass(frozen=True)
class PortConfig:
    """UDP ports of the fleet (see the module docstring). 0 as a base: OS-assigned."""

    host: str = "127.0.0.1"
    gcs_local_base: int = 18570
    gcs_remote_port: int = 14550
    api_local_base: int = 14580
    api_remote_base: int = 14540

    def __post_init__(self) -> None:
        try:
            ip = ipaddress.ip_address(self.host)
        except ValueError:
            raise FleetConfigError(f"ports.host: not an IP address: {self.host!r}") from None
        if not ip.is_loopback:
            raise FleetConfigError(f"ports.host: the simulator only listens on loopback, got {self.host!r}")
        for name in ("gcs_local_base", "gcs_remote_port", "api_local_base", "api_remote_base"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 65535:
                raise FleetConfigError(f"ports.{name}: must be an integer port 0..65535, got {v!r}")

    def local_port(self, link: str, instance: int) -> int:
        base = self.gcs_local_base if link == "gcs" else self.api_local_base
        return 0 if base == 0 else base + instance

    def remote_port(self, link: str, instance: int) -> int | None:
        if link == "gcs":
            return self.gcs_remote_port or None
        return (self.api_remote_base + instance) if self.api_remote_base else None


@dataclass(frozen=True)
class FleetConfig:
    """A whole fleet: vehicle specs, ports, faults, seed, tick rate.

    ``faults`` maps a key to :class:`~sitl_harness.link.LinkFaults`: ``"*"``
    (every link), a link name (``"gcs"``), an instance (``2``) or
    ``(instance, link)``; the most specific key wins.
    ``tick_hz`` is how often the fleet exchanges datagrams and emits
    telemetry; it must divide the physics rate, and no telemetry stream runs
    faster than it.
    """

    vehicles: tuple[VehicleSpec, ...]
    ports: PortConfig = field(default_factory=PortConfig)
    faults: Mapping[object, LinkFaults] = field(default_factory=dict)
    seed: int = 0
    tick_hz: float = 20.0

    def __post_init__(self) -> None:
        vehicles = tuple(self.vehicles)
        if not vehicles:
            raise FleetConfigError("vehicles: need at least one vehicle")
        if len(vehicles) > 250:
            raise FleetConfigError(f"vehicles: at most 250 (sysid 1..250), got {len(vehicles)}")
        for i, v in enumerate(vehicles):
            if not isinstance(v, VehicleSpec):
                raise FleetConfigError(f"vehicles[{i}]: expected a VehicleSpec, got {type(v).__name__}")
        object.__setattr__(self, "vehicles", vehicles)
        if not isinstance(self.ports, PortConfig):
            raise FleetConfigError("ports: expected a PortConfig")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise FleetConfigError(f"seed: must be a non-negative integer, got {self.seed!r}")
        try:
            tick_periods = dyn.periods_per_tick(self.tick_hz)
        except ValueError as exc:
            raise FleetConfigError(f"tick_hz: {exc}") from None
        for i, v in enumerate(vehicles):
            for name, hz in v.telemetry_hz.items():
                if hz == 0:
                    continue
                try:
                    periods = dyn.periods_per_tick(hz)
                except ValueError as exc:
                    raise FleetConfigError(f"vehicles[{i}].telemetry_hz.{name}: {exc}") from None
                if periods % tick_periods:
                    raise FleetConfigError(
                        f"vehicles[{i}].telemetry_hz.{name}: {hz:g} Hz is not a whole number of "
                        f"ticks at tick_hz={self.tick_hz:g}")
        for key, f in dict(self.faults).items():
            if not isinstance(f, LinkFaults):
                raise FleetConfigError(f"faults[{key!r}]: expected LinkFaults, got {type(f).__name__}")
            ok = (
                key == "*"
                or key in LINKS
                or (isinstance(key, int) and not isinstance(key, bool) and 0 <= key < len(vehicles))
                or (
                    isinstance(key, tuple) and len(key) == 2 and isinstance(key[0], int)
                    and 0 <= key[0] < len(vehicles) and key[1] in LINKS
                )
            )
            if not ok:
                raise FleetConfigError(
                    f"faults: bad key {key!r}; use '*', a link name {LINKS}, an instance "
                    f"0..{len(vehicles) - 1} or (instance, link)"
                )
        object.__setattr__(self, "faults", dict(self.faults))
        p = self.ports
        used: dict[int, str] = {}
        for i in range(len(vehicles)):
            for link in LINKS:
                port = p.local_port(link, i)
                if port == 0:
                    continue
                if port in used:
                    raise FleetConfigError(
                        f"ports: vehicle {i} {link} local port {port} collides with {used[port]}"
                    )
                used[port] = f"vehicle {i} {link}"
        for i in range(len(vehicles)):
            for link in LINKS:
                rp = p.remote_port(link, i)
                if rp is not None and rp in used:
                    raise FleetConfigError(
                        f"ports: vehicle {i} {link} remote port {rp} is also {used[rp]}'s local port"
                    )
            rp = p.remote_port("api", i)
            if rp is not None and rp == p.gcs_remote_port:
                raise FleetConfigError(
                    f"ports: vehicle {i} api remote port {rp} is the gcs port; with more than "
                    f"{max(0, p.gcs_remote_port - p.api_remote_base)} vehicles move api_remote_base "
                    f"(--api-remote-base)"
                )

    def faults_for(self, instance: int, link: str) -> LinkFaults:
        f = self.faults
        for key in ((instance, link), instance, link, "*"):
            if key in f:
                return f[key]
        return NO_FAULTS

    @classmethod
    def uniform(
        cls,
        count: int,
        profile: Profile | str = "px4",
        vehicle_type: dyn.VehicleType | str = dyn.VehicleType.MULTIROTOR,
        home: GeoPoint = DEFAULT_HOME,
        spacing_m: float = 5.0,
        limits: dyn.VehicleLimits | None = None,
        noise: dyn.NoiseConfig | None = None,
        airborne_alt_m: float | None = None,
        mode: FlightMode | None = None,
        telemetry_hz: Mapping[str, float] | None = None,
        **kwargs: object,
    ) -> "FleetConfig":
        """``count`` identical vehicles in a row eastwards, ``spacing_m`` apart.

        Each vehicle's home (and local NED origin) is its spawn point, as in PX4's
        multi-vehicle SITL. ``airborne_alt_m`` spawns them flying at that altitude.
        """
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise FleetConfigError(f"count: must be a positive integer, got {count!r}")
        if not (isinstance(spacing_m, (int, float)) and math.isfinite(spacing_m) and spacing_m >= 0):
            raise FleetConfigError(f"spacing_m: must be a finite number >= 0, got {spacing_m!r}")
        prof = get_profile(profile) if isinstance(profile, str) else profile
        try:
            vt = dyn.VehicleType(vehicle_type)
        except ValueError:
            raise FleetConfigError(
                f"vehicle_type: {vehicle_type!r} is not one of {[t.value for t in dyn.VehicleType]}"
            ) from None
        if limits is None:
            limits = (dyn.VehicleLimits.fixed_wing() if vt is dyn.VehicleType.FIXED_WING
                      else dyn.VehicleLimits.multirotor())
        elif limits.vehicle_type is not vt:
            raise FleetConfigError("limits: vehicle_type does not match vehicle_type")
        noise = noise or dyn.NoiseConfig()
        rates = dict(telemetry_hz or {})
        specs = []
        for i in range(count):
            h = ned_to_geodetic((0.0, i * float(spacing_m), 0.0), home)
            h = GeoPoint(h.lat_deg, h.lon_deg, home.alt_m)
            try:
                if airborne_alt_m is not None:
                    specs.append(VehicleSpec(profile=prof, limits=limits, home=h, noise=noise,
                                             pos_ned_m=(0.0, 0.0, -float(airborne_alt_m)),
                                             airborne=True, mode=mode, telemetry_hz=rates))
                else:
                    specs.append(VehicleSpec(profile=prof, limits=limits, home=h, noise=noise,
                                             mode=mode, telemetry_hz=rates))
            except AutopilotError as exc:
                raise FleetConfigError(f"vehicles[{i}]: {exc}") from None
        return cls(vehicles=tuple(specs), **kwargs)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Endpoint:
    """Where one link of one vehicle lives."""

    instance: int
    sysid: int
    link: str
    host: str
    local_port: int
    remote_port: int | None

    def line(self) -> str:
        """One machine-parsable line, ``key=value`` separated by spaces."""
        remote = f"{self.host}:{self.remote_port}" if self.remote_port else "none"
        return (f"SITL_ENDPOINT instance={self.instance} sysid={self.sysid} link={self.link} "
                f"listen={self.host}:{self.local_port} send_to={remote}")


class _VehicleLink:
    """Transport of one link of one vehicle: pipes with faults, socket or memory queues."""

    def __init__(self, instance: int, link: str, faults: LinkFaults, rng: np.random.Generator,
                 sock: socket.socket | None, remote: tuple[str, int] | None,
                 order: "itertools.count[int]") -> None:
        self.instance = instance
        self.link = link
        self.to_vehicle = FaultyPipe(faults, rng, order)
        self.from_vehicle = FaultyPipe(faults, rng)
        self.sock = sock
        self.remote = remote
        self.last_heard: tuple[str, int] | None = None
        self.memory_out: list[bytes] = []
        self.send_errors = 0


class Fleet:
    """N simulated vehicles and their transports. Use as a context manager."""

    def __init__(self, config: FleetConfig, transport: str = "udp") -> None:
        if transport not in ("udp", "memory"):
            raise FleetConfigError(f"transport: 'udp' or 'memory', got {transport!r}")
        self.config = config
        self.transport = transport
        self.tick_s = dyn.periods_per_tick(config.tick_hz) * dyn.PHYSICS_DT_S
        ss = np.random.SeedSequence(config.seed)
        children = ss.spawn(len(config.vehicles))
        self.vehicles: list[Autopilot] = []
        self._links: dict[tuple[int, str], _VehicleLink] = {}
        self._selector: selectors.BaseSelector | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.t_s = 0.0
        self.ticks = 0
        self.behind_resets = 0
        self.behind_s = 0.0                 # simulated seconds the run fell behind, in total
        self.behind_log: list[tuple[float, float]] = []   # (simulated t_s, s behind) of each fall-back
        self._run_wall0: float | None = None
        self._run_sim0 = 0.0
        #: called after every tick, under the fleet's lock, with (t_s, vehicles):
        #: tests read the simulator's ground truth here
        self.on_tick = None
        self.unix0_s = time.time()
        self.unix_per_sim_s = 1.0
        self._arrivals = itertools.count()  # one order for all inbound datagrams
        for i, spec in enumerate(config.vehicles):
            dyn_ss, sens_ss, link_ss = children[i].spawn(3)
            uid = (0xFCFCA << 40) | ((config.seed & 0xFFFFFF) << 16) | (i + 1)
            ap = Autopilot(spec, i, np.random.default_rng(dyn_ss), np.random.default_rng(sens_ss),
                           links=LINKS, uid=uid)
            self.vehicles.append(ap)
            link_rngs = link_ss.spawn(len(LINKS))
            for link, lrng in zip(LINKS, link_rngs):
                self._links[(i, link)] = _VehicleLink(
                    i, link, config.faults_for(i, link), np.random.default_rng(lrng), None, None,
                    self._arrivals)
        self._set_unix(self.unix0_s, 1.0)
        if transport == "udp":
            self._open_sockets()

    # ------------------------------------------------------------------ sockets

    def _open_sockets(self) -> None:
        p = self.config.ports
        self._selector = selectors.DefaultSelector()
        try:
            for (i, link), vl in self._links.items():
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setblocking(False)
                s.bind((p.host, p.local_port(link, i)))
                vl.sock = s
                rp = p.remote_port(link, i)
                vl.remote = (p.host, rp) if rp else None
                self._selector.register(s, selectors.EVENT_READ, vl)
        except OSError as exc:
            self.close()
            raise FleetConfigError(f"ports: cannot bind vehicle {i} {link} link: {exc}") from None

    def endpoints(self) -> list[Endpoint]:
        out = []
        for (i, link), vl in self._links.items():
            port = vl.sock.getsockname()[1] if vl.sock is not None else 0
            out.append(Endpoint(i, i + 1, link, self.config.ports.host, port,
                                vl.remote[1] if vl.remote else None))
        return out

    def endpoint(self, instance: int, link: str) -> Endpoint:
        for e in self.endpoints():
            if e.instance == instance and e.link == link:
                return e
        raise KeyError(f"no endpoint for vehicle {instance} link {link!r}")

    def close(self) -> None:
        self.stop()
        if self._closed:
            return
        self._closed = True
        for vl in self._links.values():
            if vl.sock is not None:
                try:
                    if self._selector is not None:
                        self._selector.unregister(vl.sock)
                except (KeyError, ValueError):
                    pass
                vl.sock.close()
                vl.sock = None
        if self._selector is not None:
            self._selector.close()
            self._selector = None

    def __enter__(self) -> "Fleet":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ memory transport

    def send(self, instance: int, link: str, data: bytes) -> None:
        """Memory transport: deliver ``data`` to vehicle ``instance`` on ``link``."""
        with self._lock:
            self._links[(instance, link)].to_vehicle.push(bytes(data), self.t_s)

    def received(self, instance: int, link: str) -> list[bytes]:
        """Memory transport: datagrams the vehicle sent on ``link`` since the last call."""
        with self._lock:
            vl = self._links[(instance, link)]
            out, vl.memory_out = vl.memory_out, []
            return out

    def link_counters(self, instance: int, link: str) -> dict[str, int]:
        vl = self._links[(instance, link)]
        return {
            "to_vehicle_passed": vl.to_vehicle.passed,
            "to_vehicle_lost": vl.to_vehicle.dropped_loss,
            "to_vehicle_cut": vl.to_vehicle.dropped_cut,
            "from_vehicle_passed": vl.from_vehicle.passed,
            "from_vehicle_lost": vl.from_vehicle.dropped_loss,
            "from_vehicle_cut": vl.from_vehicle.dropped_cut,
            "send_errors": vl.send_errors,
        }

    def set_link_faults(self, instance: int, link: str, faults: LinkFaults) -> None:
        """Replace the faults of one link, both directions, from now on (a cut scheduled
        relative to something that happened in the run, e.g. after the companions
        engaged, which a loaded machine delays by tens of simulated seconds)."""
        with self._lock:
            vl = self._links[(instance, link)]
            vl.to_vehicle.faults = faults
            vl.from_vehicle.faults = faults

    # ------------------------------------------------------------------ time

    def _set_unix(self, unix0_s: float, unix_per_sim_s: float) -> None:
        self.unix0_s, self.unix_per_sim_s = unix0_s, unix_per_sim_s
        for ap in self.vehicles:
            ap.unix0_s, ap.unix_per_sim_s = unix0_s, unix_per_sim_s

    def unix_s(self, t_s: float | None = None) -> float:
        """The simulated Unix time of simulated time ``t_s`` (default: now)."""
        return self.unix0_s + (self.t_s if t_s is None else t_s) * self.unix_per_sim_s

    def achieved_speedup(self) -> float:
        """Simulated seconds per wall second since :meth:`run` started (nan before)."""
        if self._run_wall0 is None:
            return math.nan
        dt = time.monotonic() - self._run_wall0
        return (self.t_s - self._run_sim0) / dt if dt > 0 else math.nan

    def _poll_sockets(self) -> None:
        if self._selector is None:
            return
        for vl in self._links.values():
            s = vl.sock
            if s is None:
                continue
            for _ in range(MAX_DATAGRAMS_PER_TICK):
                try:
                    data, addr = s.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable reported late
                    break
                vl.last_heard = addr
                vl.to_vehicle.push(data, self.t_s)

    def _tick(self) -> None:
        """One tick: deliver due inbound datagrams, step every vehicle, send outbound."""
        self._poll_sockets()
        t_next = self.t_s + self.tick_s
        inbound = []
        for (i, link), vl in self._links.items():
            for t, n, data in vl.to_vehicle.pop_due_keyed(self.t_s):
                inbound.append((t, n, i, link, data))
        inbound.sort(key=lambda x: (x[0], x[1]))  # arrival order across links
        for _, _, i, link, data in inbound:
            self.vehicles[i].receive(link, data)
        for ap in self.vehicles:
            ap.step(self.tick_s)
        self.t_s = t_next
        self.ticks += 1
        if self.on_tick is not None:
            self.on_tick(self.t_s, self.vehicles)
        for (i, link), vl in self._links.items():
            for data in self.vehicles[i].take_outgoing(link):
                vl.from_vehicle.push(data, self.t_s)
            due = vl.from_vehicle.pop_due(self.t_s)
            if not due:
                continue
            if self.transport == "memory":
                vl.memory_out.extend(due)
                continue
            s = vl.sock
            if s is None:
                continue
            dests = []
            if vl.remote is not None:
                dests.append(vl.remote)
            if vl.last_heard is not None and vl.last_heard != vl.remote:
                dests.append(vl.last_heard)
            for dest in dests:
                for data in due:
                    try:
                        s.sendto(data, dest)
                    except OSError:
                        vl.send_errors += 1

    def advance(self, dt_s: float) -> None:
        """Lockstep: advance simulated time by ``dt_s`` (rounded to whole ticks)."""
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s: must be a finite number >= 0, got {dt_s!r}")
        n = int(round(dt_s / self.tick_s))
        with self._lock:
            for _ in range(n):
                self._tick()

    def run(self, speedup: float = 1.0, duration_s: float | None = None,
            stop: threading.Event | None = None) -> None:
        """Real time: simulated time = ``speedup`` x wall time, until stopped.

        ``duration_s`` is in simulated seconds. Falls back to slower than real time
        (and logs it) rather than building an unbounded backlog when the CPU is short:
        no simulated time is skipped, the run only re-anchors its pace. It catches up
        flat out at most :data:`MAX_CATCHUP_S` of simulated time (the vehicles' companions
        cannot answer faster than the wall clock). The vehicles'
        simulated Unix time (SYSTEM_TIME) is anchored here to the wall clock and runs
        ``1 / speedup`` Unix seconds per simulated second from then on, continuous with
        simulated time across a fall-back: the companions follow it.
        """
        if not (isinstance(speedup, (int, float)) and math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup: must be a positive number, got {speedup!r}")
        stop = stop or self._stop
        wall0 = time.monotonic()
        sim0 = self.t_s
        warned = -math.inf
        self._run_wall0, self._run_sim0 = wall0, sim0
        with self._lock:
            self._set_unix(time.time() - self.t_s / speedup, 1.0 / speedup)
        end = None if duration_s is None else sim0 + duration_s
        while not stop.is_set() and (end is None or self.t_s < end - 1e-9):
            now = time.monotonic()
            target = sim0 + (now - wall0) * speedup
            if target - self.t_s > max(MAX_CATCHUP_S, 2 * self.tick_s):
                self.behind_resets += 1
                self.behind_s += target - self.t_s
                self.behind_log.append((self.t_s, target - self.t_s))
                if now - warned >= BEHIND_LOG_EVERY_S:
                    log.warning("fleet falling behind real time x%g by %.2f s of sim time (%d times in all); running "
                                "on from here (simulated and Unix time stay continuous)",
                                speedup, target - self.t_s, self.behind_resets)
                    warned = now
                wall0, sim0 = now, self.t_s
                target = self.t_s
            while self.t_s + self.tick_s <= target + 1e-9:
                with self._lock:
                    self._tick()
                if end is not None and self.t_s >= end - 1e-9:
                    break
            wake_wall = wall0 + (self.t_s + self.tick_s - sim0) / speedup
            timeout = max(0.0, wake_wall - time.monotonic())
            if self._selector is not None:
                # read what arrived now: leaving it in the socket would make select()
                # return at once again and spin until the next tick
                if self._selector.select(timeout):
                    with self._lock:
                        self._poll_sockets()
            else:
                stop.wait(timeout)

    def start_background(self, speedup: float = 1.0) -> None:
        """Run :meth:`run` in a daemon thread until :meth:`stop`."""
        if self._thread is not None:
            raise RuntimeError("fleet already running")
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, kwargs={"speedup": speedup},
                                        name="sitl-fleet", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def vehicle(self, instance: int) -> Autopilot:
        return self.vehicles[instance]

    def stats(self) -> list[dict[str, int]]:
        with self._lock:
            return [dict(ap.stats) for ap in self.vehicles]


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct UDP ports the OS says are free right now on 127.0.0.1 (tests)."""
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def free_udp_port_range(n: int, attempts: int = 50) -> int:
    """A base port such that base .. base + n - 1 are all free on 127.0.0.1 (tests)."""
    rng = np.random.default_rng()
    for _ in range(attempts):
        base = int(rng.integers(20000, 60000 - n))
        socks = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError(f"no run of {n} free UDP ports found")
