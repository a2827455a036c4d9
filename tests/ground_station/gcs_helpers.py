"""Helpers for the ground-station tests: sitl fleets on OS-chosen loopback ports and a
station listening where their ``gcs`` links send."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time

from fcfca_uav.mavlink.codec import Parser
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic, to_e7
from fcfca_uav.mavlink.modes import FlightMode
from fcfca_uav.mavlink.signing import Verifier
from ground_station.links import UdpLink
from ground_station.model import FleetModel, ModelConfig
from ground_station.station import Station
from sitl_harness import dynamics as dyn
from sitl_harness.fleet import Fleet, FleetConfig, PortConfig, VehicleSpec, free_udp_ports

HOME = GeoPoint(47.397742, 8.545594, 488.0)


def ports(gcs_port: int, api_port: int = 0) -> PortConfig:
    return PortConfig(gcs_local_base=0, api_local_base=0, gcs_remote_port=gcs_port, api_remote_base=api_port)


def copters(offsets_ne_m, profile="ardupilot", alt_m=20.0, home=HOME, gcs_port=None, mode=FlightMode.OFFBOARD,
            api_port=0, strict=False, **kw) -> Fleet:
    """Airborne copters at ``offsets_ne_m`` [(north, east)] of ``home`` (each its own home),
    GUIDED (ardupilot) / OFFBOARD by default, ``gcs`` links sending to ``gcs_port``.
    Lenient by default (the telemetry port streams from boot, as when an operator set its
    MAVn_* rates); ``strict=True`` streams only once asked, as ArduPilot does."""
    specs = []
    for n, e in offsets_ne_m:
        h = ned_to_geodetic((float(n), float(e), 0.0), home)
        specs.append(VehicleSpec(profile=profile, limits=dyn.VehicleLimits.multirotor(),
                                 home=GeoPoint(h.lat_deg, h.lon_deg, home.alt_m),
                                 pos_ned_m=(0.0, 0.0, -alt_m), airborne=True, mode=mode, strict=strict))
    return Fleet(FleetConfig(vehicles=tuple(specs), ports=ports(gcs_port, api_port), **kw))


def station(gcs_port: int, record=None, extra_links=(), **cfg) -> Station:
    links = [UdpLink(f"udpin:127.0.0.1:{gcs_port}", name="gcs")]
    links += [UdpLink(url, name=name) for name, url in extra_links]
    return Station(links, FleetModel(ModelConfig(**cfg)), record=record)


def free_port() -> int:
    return free_udp_ports(1)[0]


def run_until(st: Station, cond, timeout_s: float, what: str):
    """Step the station until ``cond(snapshot)`` holds; returns that snapshot."""
    end = time.monotonic() + timeout_s
    snap = None
    while time.monotonic() < end:
        st.step(0.05)
        snap = st.model.snapshot(st.clock())
        if cond(snap):
            return snap
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; last snapshot: "
                         f"{None if snap is None else snap.as_dict()}")


def goto(st: Station, sysid: int, north_m: float, east_m: float, alt_m: float = 20.0, origin: GeoPoint = HOME) -> None:
    """Send one SET_POSITION_TARGET_GLOBAL_INT (position only, relative altitude) to ``sysid``."""
    st.send("SET_POSITION_TARGET_GLOBAL_INT", **goto_fields(sysid, north_m, east_m, alt_m, origin))


def goto_fields(sysid: int, north_m: float, east_m: float, alt_m: float = 20.0, origin: GeoPoint = HOME) -> dict:
    """The fields of a SET_POSITION_TARGET_GLOBAL_INT to ``sysid``: position only, at
    ``(north_m, east_m)`` of ``origin`` and ``alt_m`` above home."""
    g = ned_to_geodetic((north_m, east_m, 0.0), origin)
    return dict(time_boot_ms=0, target_system=sysid, target_component=1, coordinate_frame=6, type_mask=3576,
                lat_int=to_e7(g.lat_deg), lon_int=to_e7(g.lon_deg), alt=alt_m,
                vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)


class Sink:
    """A UDP socket collecting what is sent to it, decoded; with ``key``, only packets
    signed with it (the others are dropped and counted by the parser)."""

    def __init__(self, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.parser = Parser() if key is None else Parser(signing=Verifier(key, require_signed=True))
        self.msgs = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            self.msgs.extend(self.parser.feed_datagram(data, time.time()))

    def commands(self):
        return [m for m in list(self.msgs) if m.get_type() == "FCFCA_FORMATION_COMMAND"]

    def close(self) -> None:
        self._stop.set()
        self._t.join(1)
        self.sock.close()


def start_companions(fleet: Fleet, n: int, config, gcs_ports, time_scale: float, log_dir,
                     event_log: bool = False) -> list[subprocess.Popen]:
    """One ``fcfca-companion`` process per vehicle 0..n-1 of ``fleet`` on its ``api``
    link, with the formation file ``config``, sending to each of ``gcs_ports``; its tlog
    (and event log) as ``log_dir/v{i}.tlog`` (``.events``), its stderr in
    ``log_dir/companion{i}.err``."""
    procs = []
    for i in range(n):
        ep = fleet.endpoint(i, "api")
        cmd = [sys.executable, "-m", "fcfca_uav.companion.cli", "--id", str(i), "--autopilot",
               f"udpout:127.0.0.1:{ep.local_port}", "--config", str(config)]
        for port in gcs_ports:
            cmd += ["--gcs", f"udp:127.0.0.1:{port}"]
        cmd += ["--time-scale", str(time_scale), "--log", str(log_dir / f"v{i}.tlog")]
        if event_log:
            cmd += ["--event-log", str(log_dir / f"v{i}.events")]
        with open(log_dir / f"companion{i}.err", "w") as err:
            procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err))
    return procs


def stop(procs) -> None:
    """Terminate each child process and reap it (its pipes drained), killing one that
    has not ended 5 s after."""
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
