"""Re-forecast in flight: six-missile random swaps with the position-holding deviation scaled.

Flies ``scenarios/six_missile_swap.toml`` in process (the runner, the scenario's own
missile dynamics) with every vehicle's ``position_sigma_m`` multiplied by each
``--noise`` factor, one random swap per seed (``sweep.random_swap``), with the
re-forecast on and/or off (the plan flown as made at the event), and prints per factor
and mode: runs, runs flown (a plan was found at the event), runs that breached d_s, the
deepest breach, the closest approach, the re-forecast's brakes, corrected plans, hold
episodes and runs that ended held. ``--jsonl`` keeps every run with its first breach
(time, pair) and the re-forecast's reactions. The same seeds are flown in both modes.

    python benchmarks/bench_reforecast.py --noise 3 --runs 200 --modes on --workers 1

Runs are CPU-bound (the dynamics dominate: about 8 s each on an idle core).
"""

from __future__ import annotations

import argparse
import numpy as np
import dataclasses
import json
import sys
import time
from multiprocessing import Pool
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def one(job: tuple) -> dict:
    factor, seed, duration_s, reforecast = job
    from fcfca_lab.scenario import compute, load_scenario, run
    from fcfca_lab.scenario.sweep import random_swap, with_swap
    sc = load_scenario(ROOT / "scenarios" / "six_missile_swap.toml")
    vs = tuple(dataclasses.replace(v, noise=dataclasses.replace(
        v.noise, position_sigma_m=v.noise.position_sigma_m * factor)) for v in sc.vehicles)
    sc = dataclasses.replace(sc, vehicles=vs)
    swap = random_swap(sc, seed)
    res = run(with_swap(sc, swap), None, seed, duration_s, {"reforecast": reforecast})
    m = compute(res)
    kinds = [e[1] for e in res.guidance_events]
    first_breach_t_s, breach_pair = None, None
    ids = sc.ids
    d_s = sc.params.d_s_ij_m
    for k in range(len(res.t_s)):
        rel = res.pos_m[k]
        d = np.linalg.norm(rel[:, None] - rel[None], axis=-1)
        bad = np.argwhere(np.triu(d < d_s, 1))
        if len(bad):
            first_breach_t_s, breach_pair = float(res.t_s[k]), [ids[int(bad[0][0])], ids[int(bad[0][1])]]
            break
    reactions = [[round(t, 1), kind, {k: v for k, v in info.items() if k in ("pairs", "clearance_m",
                  "clearance_on_leg_m", "tail_m", "extra_margin_m", "reason", "safe", "hold_slack_m",
                                                "hold_pair", "hold_fraction")}]
                 for t, kind, info in res.guidance_events if kind in ("brake", "replan", "hold", "reforecast",
                                                                      "resume")]
    return {"factor": factor, "seed": seed, "swap": list(swap), "reforecast": reforecast,
            "flown": not m.infeasible, "formed": m.formed, "forming_time_s": m.forming_time_s,
            "min_distance_m": m.min_distance_m, "breaches": m.breach_count,
            "depth_m": m.worst_breach_depth_m, "brakes": kinds.count("brake"),
            "replans": kinds.count("replan"),
            "holds": sum(1 for a, b in zip([""] + kinds, kinds) if b == "hold" and a != "hold"),
            "hold_events": kinds.count("hold"),
            "held": bool(kinds.count("hold")) and not m.formed,
            "first_breach_t_s": first_breach_t_s, "breach_pair": breach_pair, "reactions": reactions}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--noise", default="3", help="comma-separated factors on position_sigma_m (e.g. 1,2,3)")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--seeds", default=None, help="comma-separated seeds (instead of --seed0/--runs)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--duration", type=float, default=330.0, help="simulated seconds (the event is at 120 s)")
    ap.add_argument("--modes", default="on,off", help="re-forecast on, off, or both")
    ap.add_argument("--jsonl", default=None, help="append every run as a JSON line here")
    a = ap.parse_args(argv)
    factors = [float(x) for x in a.noise.split(",")]
    modes = [{"on": True, "off": False}[m] for m in a.modes.split(",")]
    seeds = ([int(x) for x in a.seeds.split(",")] if a.seeds else list(range(a.seed0, a.seed0 + a.runs)))
    jobs = [(f, s, a.duration, rf) for f in factors for rf in modes for s in seeds]
    t0 = time.time()
    rows = []
    out = open(a.jsonl, "a") if a.jsonl else None
    def keep(r):
        rows.append(r)
        if out:
            out.write(json.dumps(r) + "\n")
            out.flush()
    if a.workers <= 1:
        for j in jobs:
            keep(one(j))
    else:
        with Pool(a.workers) as pool:
            for r in pool.imap_unordered(one, jobs):
                keep(r)
    print(f"{'noise':>6} {'reforecast':>10} {'runs':>5} {'flown':>6} {'breached':>9} {'deepest m':>10} "
          f"{'closest m':>10} {'brakes':>7} {'replans':>8} {'holds':>6} {'held':>5}")
    for f in factors:
        for rf in modes:
            rs = [r for r in rows if r["factor"] == f and r["reforecast"] == rf]
            fl = [r for r in rs if r["flown"]]
            br = [r for r in fl if r["breaches"]]
            print(f"{f:>5.1f}x {'on' if rf else 'off':>10} {len(rs):>5} {len(fl):>6} {len(br):>9} "
                  f"{max((r['depth_m'] for r in br), default=0.0):>10.1f} "
                  f"{min((r['min_distance_m'] for r in fl), default=float('nan')):>10.1f} "
                  f"{sum(r['brakes'] for r in rs):>7} {sum(r['replans'] for r in rs):>8} "
                  f"{sum(r['holds'] for r in rs):>6} {sum(r['held'] for r in rs):>5}")
    print(f"d_s = 650 m, planning margin 75 m; {len(rows)} runs in {time.time() - t0:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
