"""Scenario benchmark: in-process speed (simulated seconds per wall second) of the
shipped scenarios, and sweep throughput with the local engine.

    .venv/bin/python benchmarks/bench_scenario.py [--sweep-runs 40]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from fcfca_lab.scenario import load_scenario, run
from fcfca_lab.scenario.sweep import sweep

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sweep-runs", type=int, default=40)
    args = ap.parse_args()
    print(f"{'scenario':45s} {'algorithm':9s} {'sim s':>7s} {'wall s':>7s} {'x real time':>11s}")
    for name in ("six_missile_swap", "outfield_swap", "three_way_rotation", "quad_column_swap"):
        sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        for alg in ("fcfca", "baseline"):
            best = min((run(sc, alg).wall_s for _ in range(2)))
            print(f"{sc.name:45s} {alg:9s} {sc.duration_s:7.0f} {best:7.2f} {sc.duration_s / best:11.0f}")
    path = ROOT / "scenarios" / "quad_column_swap.toml"
    for engine, workers in (("serial", 1), ("local", os.cpu_count() or 1)):
        t0 = time.perf_counter()
        rep = sweep(path.read_text(), str(path), args.sweep_runs, engine=engine, workers=workers,
                    duration_s=20.0, progress=False)
        dt = time.perf_counter() - t0
        print(f"sweep quad_column_swap {args.sweep_runs} seeds x 2 algorithms, {engine} ({workers} workers): "
              f"{dt:.1f} s, {len(rep.results) / dt:.1f} runs/s")


if __name__ == "__main__":
    main()
