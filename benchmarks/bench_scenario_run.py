"""``fcfca scenario run``'s two in-process engines on one scenario, in this process:
companion cores + simulated autopilots (the default) against the formation-wide
guidance step (``--engine guidance``, the reference), each timed in wall and CPU
seconds, with the real-time factors and the ratio; and the outcome each gave.

    .venv/bin/python benchmarks/bench_scenario_run.py [FILE] [--duration T] [--algorithm fcfca|baseline]

Default FILE: scenarios/six_missile_swap.toml (520 s simulated, six vehicles).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from fcfca_lab.scenario import compute, load_scenario, run
from fcfca_lab.scenario.companion_run import run_companions

ROOT = Path(__file__).resolve().parents[1]


def timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    res = fn()
    return res, time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("file", nargs="?", default=str(ROOT / "scenarios" / "six_missile_swap.toml"))
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--algorithm", default=None)
    args = ap.parse_args()
    sc = load_scenario(args.file)
    out = {}
    for name, fn in (("guidance", lambda: run(sc, args.algorithm, duration_s=args.duration)),
                     ("companions", lambda: run_companions(sc, args.algorithm, duration_s=args.duration))):
        res, wall, cpu = timed(fn)
        m = compute(res)
        sim = float(res.t_s[-1])
        out[name] = (wall, cpu)
        formed = f"formed after {m.forming_time_s:.1f} s" if m.formed else "NOT FORMED"
        print(f"{name:10s}: {sim:.0f} s simulated in {wall:.1f} s wall ({sim / wall:.1f}x real time), "
              f"{cpu:.1f} s CPU ({sim / cpu:.1f}x); {res.algorithm.value}: {formed}, min distance "
              f"{m.min_distance_m:.1f} m, {len(m.breaches)} breaches", flush=True)
    (gw, gc), (cw, cc) = out["guidance"], out["companions"]
    print(f"ratio companions / guidance: {cw / gw:.1f}x the wall time, {cc / gc:.1f}x the CPU time")


if __name__ == "__main__":
    main()
