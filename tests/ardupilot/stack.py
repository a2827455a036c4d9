"""The whole stack on ArduPilot's own SITL: N autopilots, one ``fcfca-companion``
process each (unchanged: the one a vehicle flies), the ground station's commands by
``fcfca-gcs command``, all over loopback UDP.

Each autopilot's serial0 (``udpclient``) goes to its companion (``--autopilot udpin:``);
serial1 goes to a ground-station port, whose streams are set by the autopilot's own
``MAV2_*`` stream-rate parameters (an operator sets them for the telemetry radio), so
that the vehicles' own telemetry is recorded even after a companion died.
"""

from __future__ import annotations

import math
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fcfca_uav.companion.config import load_config
from fcfca_uav.companion.eventlog import read_events
from fcfca_uav.mavlink.codec import Parser
from fcfca_uav.mavlink.frames import geodetic_to_ned_m
from fcfca_uav.mavlink.tlog import read_messages
from sitl_harness.ardupilot_sitl import Airframe, Fleet, InstanceSpec, free_instances
from sitl_harness.fleet import free_udp_port_range

ROOT = Path(__file__).resolve().parents[2]
#: serial1 (the ground-station link): POSITION at 10 Hz, EXTRA1 (ATTITUDE) at 4 Hz
GCS_STREAMS = {"MAV2_POSITION": 10, "MAV2_EXTRA1": 4, "MAV2_EXT_STAT": 2,
               "MAV3_POSITION": 10, "MAV3_EXTRA1": 4, "MAV3_EXT_STAT": 2}


class Proc:
    """A child process with its stdout and stderr lines collected."""

    def __init__(self, name: str, cmd: list[str]) -> None:
        self.name = name
        self.popen = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        self.out: list[str] = []
        self.err: list[str] = []
        for stream, sink in ((self.popen.stdout, self.out), (self.popen.stderr, self.err)):
            threading.Thread(target=lambda s=stream, k=sink: [k.append(x.rstrip("\n")) for x in s],
                             daemon=True).start()

    def line(self, prefix: str) -> str | None:
        return next((x for x in list(self.out) if x.startswith(prefix)), None)

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(15)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)


class GcsListener:
    """The vehicles' serial1 telemetry, received on one UDP port (a thread)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.parser = Parser()
        self.rows: list[tuple[float, object]] = []      # (wall s, message)
        self._stop = False
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop:
            r, _, _ = select.select([self.sock], [], [], 0.1)
            if not r:
                continue
            try:
                data, _ = self.sock.recvfrom(65536)
            except OSError:
                return
            now = time.monotonic()
            for m in self.parser.feed_datagram(data):
                self.rows.append((now, m))

    def of(self, name: str, sysid: int, since: float = -math.inf) -> list[tuple[float, object]]:
        return [(t, m) for t, m in list(self.rows) if t >= since and m.get_type() == name
                and m.get_srcSystem() == sysid and m.get_srcComponent() == 1]

    def close(self) -> None:
        self._stop = True
        self._t.join(2)
        self.sock.close()


@dataclass
class Vehicle:
    vid: int
    sysid: int
    ap_port: int
    companion: Proc | None = None


class ApStack:
    """Autopilots of ``airframe`` for every vehicle of the companion configuration
    ``config`` (each at home = its slot, sysid = index + 1), and their companions."""

    def __init__(self, tmp: Path, config: Path, airframe: Airframe, speedup: float,
                 extra_params: dict[str, float] | None = None, home_offsets_m=None,
                 record: Path | None = None) -> None:
        self.tmp = Path(tmp)
        self.config = Path(config)
        self.cfg = load_config(config)
        self.airframe = airframe
        self.speedup = speedup
        n = len(self.cfg.vehicles)
        ap_base = free_udp_port_range(n)
        self.net_base = free_udp_port_range(n)
        self.cmd_port = free_udp_port_range(1)
        self.gcs = GcsListener()
        #: ``record``: the vehicles' ground-station links (serial1) and the companions'
        #: reports go to ``fcfca-gcs record`` (this tlog); serial2 to the in-test listener
        self.record = record
        self.rec_port = free_udp_port_range(1) if record is not None else None
        self.recorder: Proc | None = None
        self.vehicles = [Vehicle(v.id, k + 1, ap_base + k) for k, v in enumerate(self.cfg.vehicles)]
        slots = self.cfg.initial_slots_m if home_offsets_m is None else np.asarray(home_offsets_m, float)
        insts = free_instances(n, start=30)
        params = dict(GCS_STREAMS)
        params.update(extra_params or {})
        self.specs = [InstanceSpec(airframe, insts[k], sysid=v.sysid, serial0_udp_port=v.ap_port,
                                   serial1_udp_port=self.rec_port or self.gcs.port,
                                   serial2_udp_port=self.gcs.port if self.rec_port else None,
                                   home_offset_ne_m=tuple(slots[k]),
                                   speedup=speedup, extra_params=params)
                      for k, v in enumerate(self.vehicles)]
        self.fleet = Fleet(self.specs, workdir=self.tmp / "sitl")
        origin = self.cfg.origin
        self.origin = origin

    # ---------------------------------------------------------------- processes
    def start(self) -> None:
        if self.record is not None:
            self.recorder = Proc("fcfca-gcs record", [sys.executable, "-m", "ground_station.cli", "record",
                                                      str(self.record), "--link", f"udpin:127.0.0.1:{self.rec_port}"])
            time.sleep(1.0)
        self.fleet.start()
        for v in self.vehicles:
            v.companion = self.start_companion(v)

    def start_companion(self, v: Vehicle, *extra: str) -> Proc:
        return Proc(f"fcfca-companion {v.vid}", [
            sys.executable, "-m", "fcfca_uav.companion.cli", "--id", str(v.vid),
            "--autopilot", f"udpin:127.0.0.1:{v.ap_port}", "--config", str(self.config),
            "--network", f"udp:127.0.0.1:{self.net_base}", "--gcs", f"udp:127.0.0.1:{self.cmd_port}",
            *(("--gcs", f"udp:127.0.0.1:{self.rec_port}") if self.rec_port else ()),
            "--log", str(self.tmp / f"v{v.vid}.tlog"), "--event-log", str(self.tmp / f"v{v.vid}.events"),
            "--time-scale", f"{self.speedup:g}", "--connect-timeout", "60", *extra])

    def stop(self) -> None:
        for v in self.vehicles:
            if v.companion is not None:
                v.companion.stop()
        self.fleet.stop()
        self.gcs.close()
        if self.recorder is not None:
            self.recorder.stop(signal.SIGINT)

    def wait(self, cond, timeout_wall_s: float, what: str) -> None:
        end = time.monotonic() + timeout_wall_s
        while not cond():
            for v in self.vehicles:
                c = v.companion
                if c is not None and c.popen.poll() is not None and c.popen.returncode not in (0, -9):
                    raise AssertionError(f"{c.name} exited {c.popen.returncode}: {' | '.join(c.err[-8:])}")
            for inst in self.fleet.instances:
                inst.check_alive()
            if time.monotonic() > end:
                tails = {v.vid: (v.companion.err[-6:] if v.companion else None) for v in self.vehicles}
                raise AssertionError(f"not {what} within {timeout_wall_s:g} s wall; companions said: {tails}")
            time.sleep(0.2)

    def sim_s(self) -> float:
        """ArduPilot's own clock (s): the newest ``time_boot_ms`` of vehicle 0's
        GLOBAL_POSITION_INT on its ground-station link (a starved SITL runs slower than its
        speedup; this is the time it flies)."""
        rows = self.gcs.of("GLOBAL_POSITION_INT", self.vehicles[0].sysid)
        return rows[-1][1].time_boot_ms / 1000.0 if rows else 0.0

    def sleep_sim(self, sim_s: float) -> None:
        """Wait until ArduPilot has flown ``sim_s`` more seconds of its own time; the wall
        ceiling (ten times the nominal wall time, plus 30 s) guards against a stopped SITL."""
        end = self.sim_s() + sim_s
        self.wait(lambda: self.sim_s() >= end, 10.0 * sim_s / self.speedup + 30.0,
                  f"{sim_s:g} s of ArduPilot's time flown")

    def wait_engaged(self, timeout_wall_s: float) -> None:
        self.wait(lambda: all(v.companion.line("FCFCA_COMPANION_ENGAGED") for v in self.vehicles),
                  timeout_wall_s, "engaged")

    def command(self, *what: str, epoch: int = 1) -> subprocess.CompletedProcess:
        """``fcfca-gcs command WHAT`` on the companions' ground-station port."""
        return subprocess.run([sys.executable, "-m", "ground_station.cli", "command", *what, "--link",
                               f"udpin:127.0.0.1:{self.cmd_port}", "--epoch", str(epoch), "--listen", "1.5",
                               "--timeout", "10", "--json"], capture_output=True, text=True, cwd=ROOT, timeout=60)

    # ---------------------------------------------------------------- logs
    def events(self, vid: int, name: str) -> list[tuple[float, dict]]:
        path = self.tmp / f"v{vid}.events"
        if not path.exists():
            return []
        return [(t, d) for t, _, d in read_events(path, name)[0]]

    def track(self, v: Vehicle, since_wall: float = -math.inf, source: str = "gcs") -> np.ndarray:
        """Rows (wall s, north m, east m, alt m) of vehicle ``v``'s own GLOBAL_POSITION_INT in
        the formation frame: from its ground-station link, or from its companion's tlog."""
        rows = []
        if source == "gcs":
            msgs = self.gcs.of("GLOBAL_POSITION_INT", v.sysid, since_wall)
        else:
            data = (self.tmp / f"v{v.vid}.tlog").read_bytes()
            wall_minus_mono = time.time() - time.monotonic()
            msgs = [(t - wall_minus_mono, m) for t, m in read_messages(data)
                    if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == v.sysid
                    and m.get_srcComponent() == 1 and t - wall_minus_mono >= since_wall]
        for t, m in msgs:
            if m.lat == 0 and m.lon == 0:
                continue
            ned = geodetic_to_ned_m(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, self.origin)
            rows.append((t, float(ned[0]), float(ned[1]), -float(ned[2])))
        return np.array(rows).reshape(-1, 4)

    def min_distance(self, since_wall: float, until_wall: float = math.inf, source: str = "gcs"
                     ) -> tuple[float, float]:
        """(minimum horizontal distance m, at wall s) of the first two vehicles, vehicle 1's
        track interpolated onto vehicle 0's fix times."""
        a = self.track(self.vehicles[0], since_wall, source)
        b = self.track(self.vehicles[1], since_wall, source)
        a = a[a[:, 0] <= until_wall]
        keep = (a[:, 0] >= b[0, 0]) & (a[:, 0] <= b[-1, 0])
        a = a[keep]
        bn = np.interp(a[:, 0], b[:, 0], b[:, 1])
        be = np.interp(a[:, 0], b[:, 0], b[:, 2])
        d = np.hypot(a[:, 1] - bn, a[:, 2] - be)
        k = int(np.argmin(d))
        return float(d[k]), float(a[k, 0])
