"""``--speedup auto``: the speedup this machine holds now, measured before a full-stack run.

A full-stack run at speedup K needs, every wall second, K simulated seconds of the
simulator (in this process), K × rate_hz guidance steps per companion (one process
each), and every companion scheduled often enough that its setpoints reach the
autopilot within the autopilot's setpoint-loss timeout (PX4 ``COM_OF_LOSS_T`` = 1 s of
simulated time, so 1/K s of wall time). A busy machine fails the run ("the setpoint
stream was starved") when K asks for more than it has. Three short measurements, on
the machine as it is now (other processes included), bound K:

* ``sim_rtf``: the simulator's real-time factor flat out (simulated s per wall s) for
  the scenario's vehicle count, a fleet stepped unpaced for ``probe_s``;
* ``guidance_rtf``: the same for the in-process run of the scenario (the guidance step
  of every vehicle plus its dynamics: what the companions compute, together);
* ``lateness_s``: the worst oversleep of this process over ``probe_s`` of 5 ms sleeps
  (how late the scheduler wakes a process up now).

The rule (decided here, documented in docs/scenarios.md): the CPU the run needs,
K / sim_rtf + K / guidance_rtf, at most ``CPU_SHARE`` of one core (the rest is
MAVLink encoding and decoding, the recorder, the ground station and the other
processes of the machine), and a setpoint loss timeout at least ``LATENESS_MARGIN``
times the lateness: K ≤ COM_OF_LOSS_T / (LATENESS_MARGIN × lateness_s). K is rounded
down to a multiple of 0.25, between ``K_MIN`` and ``K_MAX`` (the speedup the demo used
before it measured). A one-second probe cannot promise what the machine does later:
``fcfca scenario run --speedup auto`` flies once more at half the speedup when the
full stack reports a starved setpoint stream.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from .loader import Scenario

CPU_SHARE = 0.1
LATENESS_MARGIN = 8.0      # a stall of 830 ms was seen where the probe had measured 104 ms
SETPOINT_LOSS_S = 1.0           # PX4 COM_OF_LOSS_T default (sitl_harness.profiles)
K_MIN, K_MAX = 0.25, 4.0


@dataclass(frozen=True)
class Calibration:
    speedup: float
    sim_rtf: float
    guidance_rtf: float
    lateness_s: float
    cpu_bound: float
    lateness_bound: float
    wall_s: float

    def line(self) -> str:
        return (f"speedup auto: {self.speedup:g} (simulator {self.sim_rtf:.0f}x real time, guidance "
                f"{self.guidance_rtf:.0f}x, wake-up lateness {1e3 * self.lateness_s:.0f} ms: CPU bound "
                f"{self.cpu_bound:.2f}, lateness bound {self.lateness_bound:.2f}; measured in {self.wall_s:.1f} s)")


def choose(sim_rtf: float, guidance_rtf: float, lateness_s: float) -> tuple[float, float, float]:
    """(speedup, CPU bound, lateness bound) from the three measurements (pure)."""
    cpu = CPU_SHARE / (1.0 / sim_rtf + 1.0 / guidance_rtf)
    late = SETPOINT_LOSS_S / (LATENESS_MARGIN * max(lateness_s, 1e-4))
    k = math.floor(min(cpu, late, K_MAX) * 4.0) / 4.0
    return max(K_MIN, k), cpu, late


def _sim_rtf(sc: Scenario, probe_s: float) -> float:
    from sitl_harness.fleet import Fleet, FleetConfig, PortConfig

    vtype = "fixed-wing" if sc.vehicles[0].type == "fixed_wing" else "multirotor"
    fleet = Fleet(FleetConfig.uniform(sc.n, "px4", vtype, airborne_alt_m=sc.altitude_m,
                                      ports=PortConfig(gcs_local_base=0, gcs_remote_port=9, api_local_base=0,
                                                       api_remote_base=0)))
    try:
        t0 = time.perf_counter()
        sim0 = fleet.t_s
        while time.perf_counter() - t0 < probe_s:
            fleet.advance(1.0)
        return (fleet.t_s - sim0) / (time.perf_counter() - t0)
    finally:
        fleet.close()


def _guidance_rtf(sc: Scenario, probe_s: float) -> float:
    from .runner import run

    sim = 2.0
    t0 = time.perf_counter()
    while True:
        run(sc, duration_s=sim)
        wall = time.perf_counter() - t0
        if wall >= probe_s / 2 or sim >= sc.duration_s:
            return sim / wall
        sim *= 4.0
        t0 = time.perf_counter()


def _lateness(probe_s: float) -> float:
    worst = 0.0
    end = time.perf_counter() + probe_s
    while time.perf_counter() < end:
        t = time.perf_counter()
        time.sleep(0.005)
        worst = max(worst, time.perf_counter() - t - 0.005)
    return worst


def calibrate(sc: Scenario, probe_s: float = 1.0) -> Calibration:
    """Measure now and choose the speedup for a full-stack run of ``sc``."""
    t0 = time.perf_counter()
    s = _sim_rtf(sc, probe_s)
    g = _guidance_rtf(sc, probe_s)
    late = _lateness(probe_s)
    k, cpu, lb = choose(s, g, late)
    return Calibration(k, s, g, late, cpu, lb, time.perf_counter() - t0)
