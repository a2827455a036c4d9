"""Core benchmarks: forecast scaling, plan time and plan quality.

Prints its figures and the ratios against references run in the same process:
the vectorised forecast against a plain per-pair loop, and the default solver's
cost against the paper's genetic algorithm and a dense-grid optimum.

Targets (benchmark, not test): six-missile plan (forecast + coordination + cascade)
under 20 ms; default cost within 0.1 % of the grid optimum and never worse than the
GA's; forecast for n = 1000 under 50 ms.

    python benchmarks/bench_core.py
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fcfca_uav.core import FormationParams, forecast, forecast_reference, plan  # noqa: E402
from fcfca_uav.core.formation_file import parse_formation  # noqa: E402


def best_of(fn, repeat=7, number=1):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t0) / number)
    return min(times), statistics.median(times)


def bench_forecast():
    print("== all-pairs forecast (safe mode) ==")
    print(f"{'n':>6} {'pairs':>8} {'vectorised ms':>14} {'loop ms':>10} {'ratio':>8}")
    rng = np.random.default_rng(0)
    results = {}
    for n in (6, 100, 1000):
        p = FormationParams(sigma_m=(50.0,) * n, k_c=1.0, d_s_m=100.0, mu_m=400.0, t_c_s=0.02, k_qp=5.7)
        pos = rng.uniform(-20000, 20000, (n, 2))
        tgt = pos[rng.permutation(n)]
        vec, _ = best_of(lambda: forecast(pos, tgt, p), repeat=5)
        total = n * (n - 1) // 2
        if total <= 5000:
            loop, _ = best_of(lambda: forecast_reference(pos, tgt, p), repeat=3)
            note = ""
        else:  # the full loop takes minutes: time 5000 random pairs and scale
            iu = np.triu_indices(n, k=1)
            pick = rng.choice(total, 5000, replace=False)
            sub = list(zip(iu[0][pick].tolist(), iu[1][pick].tolist()))
            part, _ = best_of(lambda: forecast_reference(pos, tgt, p, pairs=sub), repeat=3)
            loop = part * total / len(sub)
            note = "  (loop scaled from 5000 random pairs)"
        results[n] = vec
        print(f"{n:>6} {total:>8} {vec * 1e3:>14.3f} {loop * 1e3:>10.1f} {loop / vec:>7.1f}x{note}")
    return results


def bench_plans():
    print("\n== plans of the paper's cases ==")
    print(f"{'case':<22} {'solver':<8} {'best ms':>8} {'median ms':>10} {'cost m':>10} {'vs grid':>9} {'moved (north, east) m'}")
    out = {}
    for name in ("six_missile_swap", "outfield_swap"):
        form = parse_formation((ROOT / "scenarios" / "formations" / f"{name}.toml").read_text())
        args = (form.positions_m, form.targets_m, form.params)
        grid = plan(*args, solver="grid")
        rows = {}
        for solver, kw, rep in (("default", {}, 15), ("ga", {"seed": 0}, 5), ("grid", {}, 1)):
            pl = plan(*args, solver=solver, **kw)
            b, m = best_of(lambda: plan(*args, solver=solver, **kw), repeat=rep)
            moved = {form.ids[i]: tuple(round(float(x), 1) for x in pl.transition_m[i])
                     for i in range(len(form.ids)) if np.any(pl.transition_m[i] != 0)}
            rows[solver] = (b, pl.group_cost_m)
            print(f"{name:<22} {solver:<8} {b * 1e3:>8.2f} {m * 1e3:>10.2f} {pl.group_cost_m:>10.2f} "
                  f"{pl.group_cost_m / grid.group_cost_m:>9.5f} {moved}")
        ga_costs = [plan(*args, solver="ga", seed=s).group_cost_m for s in range(10)]
        print(f"{'':<22} GA over 10 seeds: best {min(ga_costs):.2f}  worst {max(ga_costs):.2f}  "
              f"(default {rows['default'][1]:.2f})")
        rows["ga_worst"] = max(ga_costs)
        rows["ga_best"] = min(ga_costs)
        out[name] = rows
    return out


def main() -> int:
    fc = bench_forecast()
    pl = bench_plans()
    six = pl["six_missile_swap"]
    checks = [
        ("six-missile plan < 20 ms", six["default"][0] < 0.020, f"{six['default'][0] * 1e3:.2f} ms"),
        ("forecast n=1000 < 50 ms", fc[1000] < 0.050, f"{fc[1000] * 1e3:.2f} ms"),
    ]
    for name, rows in pl.items():
        d, g = rows["default"][1], rows["grid"][1]
        checks.append((f"{name}: default within 0.1 % of grid", d <= g * 1.001, f"{d / g:.5f}"))
        checks.append((f"{name}: default <= best GA of 10 seeds", d <= rows["ga_best"] + 1e-9,
                       f"{d:.2f} vs {rows['ga_best']:.2f}"))
    print("\n== targets ==")
    for name, ok, fig in checks:
        print(f"  [{'PASS' if ok else 'MISS'}] {name}: {fig}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
