"""Benchmark of the built-in simulated autopilot (sitl_harness).

Prints:

* real-time factor in lockstep (``Fleet.advance``) for 6 and 50 vehicles with the
  default telemetry on both links, hovering with position noise, over the
  in-memory transport and (6 vehicles) over real UDP sockets on loopback;
  the same with a 20 Hz offboard setpoint stream into every vehicle;
* the reference in the same process: the bare dynamics (``dynamics.step`` at
  the fleet's tick rate, no MAVLink), and the ratio of the two;
* CPU share of the process running 6 vehicles in real time (speedup 1) over UDP.

Lockstep figures are the best of 3 runs (2 for 50 vehicles): on a shared machine
noise only ever slows a run down.

Target (issue 2): at least 50x real time in lockstep for 6 vehicles.

Run: ``.venv/bin/python benchmarks/bench_sitl.py [--quick]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fcfca_uav.mavlink import codec  # noqa: E402
from sitl_harness import dynamics as dyn  # noqa: E402
from sitl_harness.fleet import Fleet, FleetConfig, PortConfig, free_udp_ports  # noqa: E402

NOISE = dyn.NoiseConfig(position_sigma_m=0.5, gps_sigma_m=0.3)
MASK_VEL = 0b110111000111


def _config(n: int, udp: bool) -> FleetConfig:
    # OS-assigned local ports; the gcs link streams to one free port nobody listens on
    # (sendto still does the full work), the api link has no fixed remote.
    (gport,) = free_udp_ports(1)
    ports = PortConfig(gcs_local_base=0, api_local_base=0, gcs_remote_port=gport, api_remote_base=0)
    return FleetConfig.uniform(n, "px4", noise=NOISE, airborne_alt_m=20.0, seed=1, ports=ports)


def lockstep_factor(n: int, sim_s: float, transport: str = "memory", setpoints: bool = False) -> tuple[float, int]:
    """Simulated seconds per wall second, and datagrams out per simulated second."""
    fleet = Fleet(_config(n, transport == "udp"), transport=transport)
    enc = codec.Encoder(255, 190)
    sp = [enc.message("SET_POSITION_TARGET_LOCAL_NED", time_boot_ms=0, target_system=i + 1,
                      target_component=1, coordinate_frame=1, type_mask=MASK_VEL, x=0, y=0, z=0,
                      vx=1.0, vy=0.0, vz=0.0, afx=0, afy=0, afz=0, yaw=0, yaw_rate=0)
          for i in range(n)]
    out = 0
    with fleet:
        fleet.advance(1.0)  # warm-up
        for i in range(n):
            for link in ("gcs", "api"):
                fleet.received(i, link)
        ticks = int(round(sim_s / fleet.tick_s))
        t0 = time.perf_counter()
        for k in range(ticks):
            if setpoints:
                for i in range(n):
                    fleet.send(i, "api", sp[i]) if transport == "memory" else None
            fleet.advance(fleet.tick_s)
            if transport == "memory":
                for i in range(n):
                    for link in ("gcs", "api"):
                        out += len(fleet.received(i, link))
        wall = time.perf_counter() - t0
    return sim_s / wall, int(out / sim_s) if transport == "memory" else -1


def bare_dynamics_factor(n: int, sim_s: float, tick_s: float) -> float:
    lim = dyn.VehicleLimits.multirotor()
    rngs = [np.random.default_rng(i) for i in range(n)]
    states = [dyn.initial_state(lim, (0.0, 0.0, -20.0), airborne=True) for _ in range(n)]
    cmd = dyn.Command.hold()
    ticks = int(round(sim_s / tick_s))
    t0 = time.perf_counter()
    for _ in range(ticks):
        for i in range(n):
            states[i] = dyn.step(states[i], cmd, tick_s, rngs[i], lim, NOISE)
    return sim_s / (time.perf_counter() - t0)


def realtime_cpu_share(n: int, wall_s: float, client_hz: float = 0.0) -> float:
    """CPU time of this process / wall time while the fleet runs at speedup 1 over UDP.

    With ``client_hz`` a thread of this process streams SET_POSITION_TARGET_LOCAL_NED to
    every vehicle's api port at that rate (its own CPU is included in the share).
    """
    import socket
    import threading

    fleet = Fleet(_config(n, udp=True))
    stop = threading.Event()
    threads = []
    if client_hz > 0:
        eps = [e for e in fleet.endpoints() if e.link == "api"]
        enc = codec.Encoder(255, 190)
        pkts = [(enc.message("SET_POSITION_TARGET_LOCAL_NED", time_boot_ms=0, target_system=e.sysid,
                             target_component=1, coordinate_frame=1, type_mask=MASK_VEL, x=0, y=0,
                             z=0, vx=1.0, vy=0, vz=0, afx=0, afy=0, afz=0, yaw=0, yaw_rate=0),
                 (e.host, e.local_port)) for e in eps]

        def client() -> None:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                while not stop.wait(1.0 / client_hz):
                    for data, addr in pkts:
                        s.sendto(data, addr)
        threads.append(threading.Thread(target=client, daemon=True))
    with fleet:
        for t in threads:
            t.start()
        c0, w0 = time.process_time(), time.perf_counter()
        fleet.run(speedup=1.0, duration_s=wall_s)
        share = (time.process_time() - c0) / (time.perf_counter() - w0)
        stop.set()
        for t in threads:
            t.join()
        return share


def best_of(k: int, fn, *args, **kw):
    """The fastest of ``k`` runs: the machine may be shared, and noise only ever slows down."""
    runs = [fn(*args, **kw) for _ in range(k)]
    return max(runs, key=lambda r: r[0] if isinstance(r, tuple) else r)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    args = ap.parse_args(argv)
    sim6, sim50, rt = (10.0, 4.0, 5.0) if args.quick else (30.0, 10.0, 10.0)
    tick_s = 1.0 / FleetConfig.uniform(1).tick_hz

    print("sitl_harness benchmark (px4 profile, multirotors hovering, noise on, default telemetry "
          "on 2 links, tick %.0f Hz, physics %d Hz)" % (1 / tick_s, dyn.PHYSICS_RATE_HZ))
    f6, out6 = best_of(3, lockstep_factor, 6, sim6)
    b6 = best_of(3, bare_dynamics_factor, 6, sim6, tick_s)
    print(f"lockstep  6 vehicles, memory      : {f6:8.1f} x real time  "
          f"({out6} datagrams out per simulated s)  target >= 50x: {'OK' if f6 >= 50 else 'MISSED'}")
    f6u, _ = best_of(3, lockstep_factor, 6, sim6, transport="udp")
    print(f"lockstep  6 vehicles, UDP loopback: {f6u:8.1f} x real time")
    f6s, _ = best_of(3, lockstep_factor, 6, sim6, setpoints=True)
    print(f"lockstep  6 vehicles + 20 Hz setpoints in: {f6s:5.1f} x real time")
    f50, out50 = best_of(2, lockstep_factor, 50, sim50)
    b50 = best_of(2, bare_dynamics_factor, 50, sim50, tick_s)
    print(f"lockstep 50 vehicles, memory      : {f50:8.1f} x real time  ({out50} datagrams out per simulated s)")
    print(f"reference: bare dynamics, 6 vehicles : {b6:8.1f} x real time -> full autopilot costs "
          f"{b6 / f6:.2f}x the bare dynamics")
    print(f"reference: bare dynamics, 50 vehicles: {b50:8.1f} x real time -> full autopilot costs "
          f"{b50 / f50:.2f}x the bare dynamics")
    share = realtime_cpu_share(6, rt)
    print(f"real time 6 vehicles over UDP ({rt:.0f} s): CPU share {100 * share:.1f} % of one core")
    share = realtime_cpu_share(6, rt, client_hz=20.0)
    print(f"real time 6 vehicles over UDP + 20 Hz setpoints to each: CPU share {100 * share:.1f} % "
          f"of one core (client thread included)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
