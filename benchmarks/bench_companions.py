"""In-process companions: how much faster than real time the companion cores and the
simulated autopilots fly the outfield swap (fcfca_lab.scenario.companions), against the
in-process scenario runner on the same swap, run in the same process; and the fault
matrix's reference row in process (six cores, six multirotors,
fcfca_lab.scenario.faults_in_process) against the process run's pace (speedup 2).

    .venv/bin/python benchmarks/bench_companions.py [--seconds 60] [--no-fault-row]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fcfca_uav.companion.config import load_config
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.frames import GeoPoint, ned_to_geodetic
from fcfca_lab.scenario import load_scenario, run
from fcfca_lab.scenario.companions import Command, fly
from sitl_harness import dynamics as dyn
from sitl_harness.autopilot import VehicleSpec

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--no-fault-row", action="store_true")
    args = ap.parse_args()
    cfg = load_config(ROOT / "scenarios" / "formations" / "companion_outfield.toml")
    home = GeoPoint(30.0, 120.0, 0.0)
    specs = [VehicleSpec(profile="px4", limits=dyn.VehicleLimits.fixed_wing(),
                         home=ned_to_geodetic((p[0], p[1], 0.0), home), pos_ned_m=(0.0, 0.0, -450.0),
                         vel_ned_mps=(27.5, 0.0, 0.0), airborne=True) for p in cfg.formation.positions_m]
    cmd = Command(10.0, fm.FormationCommand(1, fm.Command.NEW_CONFIGURATION, (0, 1),
                                            np.array([[0.0, 0.0], [100.0, 0.0]])))
    r = fly(cfg, specs, duration_s=args.seconds, commands=[cmd], seed=1)
    sc = load_scenario(ROOT / "scenarios" / "outfield_swap.toml")
    t0 = time.perf_counter()
    run(sc, duration_s=args.seconds)
    ref_wall = time.perf_counter() - t0
    print(f"companion cores + simulated autopilots: {r.sim_s:.0f} s flown in {r.wall_s:.2f} s wall "
          f"= {r.sim_s / r.wall_s:.1f}x real time (min distance {r.min_distance_m:.1f} m)")
    print(f"scenario runner (reference):            {args.seconds:.0f} s flown in {ref_wall:.2f} s wall "
          f"= {args.seconds / ref_wall:.1f}x real time")
    print(f"ratio (runner / companions): {r.wall_s / ref_wall:.1f}x slower for the companions' own view")
    if not args.no_fault_row:
        from fcfca_lab.scenario.faultmatrix import Fault
        from fcfca_lab.scenario.faults_in_process import run_fault_in_process

        fr = run_fault_in_process(Fault("none"), seed=1)
        sim_s = fr.counters["simulated_s"]
        print(f"fault matrix reference row in process:  {sim_s:.0f} s flown in {fr.wall_s:.2f} s wall "
              f"= {sim_s / fr.wall_s:.2f}x real time ({fr.outcome}, min {fr.min_distance_m:.1f} m); "
              f"the process run flies it at 2x: ratio {sim_s / fr.wall_s / 2.0:.2f}")


if __name__ == "__main__":
    main()
