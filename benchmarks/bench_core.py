"""Core benchmarks: forecast scaling, plan time and plan quality.

Prints its figures and the ratios against references run in the same process:
the vectorised forecast against a plain per-pair loop, and the default solver's
cost against the paper's genetic algorithm and a dense-grid optimum.

Targets (benchmark, not test): six-missile plan (forecast + coordination + cascade)
under 2 ms of CPU; default cost within 0.1 % of the grid optimum and never worse than
the GA's; forecast for n = 1000 under 50 ms; a random reconfiguration of a 10x10 grid
(1000 m spacing, d_s 300 m, sigma 50 m) planned safely in under 1 s of CPU, 200
vehicles in under 5 s, with the growth exponent of plan time in n.

Plan times are CPU time (``time.process_time``): the machine is shared, and wall time
measures the neighbours. Each is also printed as a ratio against a fixed numpy
reference workload timed in the same process (``machine ref``), so that figures
taken under different loads can be compared.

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
        t0 = time.process_time()
        for _ in range(number):
            fn()
        times.append((time.process_time() - t0) / number)
    return min(times), statistics.median(times)


def machine_reference() -> float:
    """CPU seconds of a fixed small-array numpy workload (the planner's kind of work)."""
    x = np.linspace(0.0, 1.0, 256)

    def work():
        for _ in range(1000):
            y = np.sqrt(x * x + x)
            np.minimum(y, 0.5, out=y)
    b, _ = best_of(work, repeat=5)
    return b


def old_check_pair(positions_m, targets_m, base, mover, new, pair, params):
    """The check of one pair as it was (every n x n array of the base plan rebuilt per call)."""
    from fcfca_uav.core.coordination import check_legs, pair_restoration_fraction
    from fcfca_uav.core.forecast import pairwise
    n = len(targets_m)
    r = params.formed_radius_m
    others = np.array([x for x in range(n) if x != mover])
    q, c, cp0 = pairwise(positions_m), pairwise(targets_m), pairwise(targets_m + base)
    lam0 = pair_restoration_fraction(q, c, cp0, r)
    keep = np.ones((n, n), dtype=bool)
    keep[mover, :] = keep[:, mover] = False
    lam_fixed = float(np.where(keep, lam0, 1.0).min())
    cp_m = (targets_m[others] + base[others])[None] - (targets_m[mover] + new)[:, None, :]
    lam_m = pair_restoration_fraction(q[mover, others][None], c[mover, others][None], cp_m,
                                      r[mover, others][None]).min(axis=-1)
    lam_r = np.minimum(lam_fixed, lam_m)
    k, l = pair
    ck = targets_m[k] + (new if k == mover else base[k][None])
    cl = targets_m[l] + (new if l == mover else base[l][None])
    return check_legs(q[k, l][None], c[k, l][None], cl - ck, lam_r, r[k, l],
                      params.clearance_required_m[k, l], "safe")[0]


def bench_check_pair():
    from fcfca_uav.core.coordination import CheckMode, PairChecker
    print("\n== one pair's check, 256 candidate vectors, against an unchanged base plan ==")
    print(f"{'n':>6} {'rebuilt per call us':>20} {'checker call us':>16} {'ratio':>7}")
    rng = np.random.default_rng(1)
    for n in (6, 100, 400):
        p = FormationParams(sigma_m=(50.0,) * n, k_c=1.0, d_s_m=300.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7)
        pos = rng.uniform(-20000, 20000, (n, 2))
        tgt = pos[rng.permutation(n)]
        base = np.zeros((n, 2))
        new = rng.normal(0, 500, (256, 2))
        ch = PairChecker(pos, tgt, base, 0, p, CheckMode.SAFE)
        a = old_check_pair(pos, tgt, base, 0, new, (0, 1), p)
        assert np.array_equal(a, ch(new, (0, 1)))
        old, _ = best_of(lambda: old_check_pair(pos, tgt, base, 0, new, (0, 1), p), repeat=5, number=5)
        cur, _ = best_of(lambda: ch(new, (0, 1)), repeat=5, number=20)
        print(f"{n:>6} {old * 1e6:>20.1f} {cur * 1e6:>16.1f} {old / cur:>6.1f}x")


def bench_reconfigurations(ref: float):
    from fcfca_uav.core.coordination import evaluate_stages
    print("\n== random reconfigurations of a grid (1000 m spacing, d_s 300 m, sigma 50 m), lateral only ==")
    print(f"{'n':>6} {'seeds ok':>9} {'best s':>8} {'median s':>9} {'x machine ref':>14} {'strategy':>10} {'stages':>7}")
    rows = {}
    for n in (25, 50, 100, 200):
        p = FormationParams(sigma_m=(50.0,) * n, k_c=1.0, d_s_m=300.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7)
        cols = 10 if n <= 100 else 20
        r, c = np.meshgrid(np.arange(-(-n // cols)), np.arange(cols), indexing="ij")
        grid = np.stack([-r.ravel() * 1000.0, c.ravel() * 1000.0], axis=1)[:n]
        times, ok, last = [], 0, None
        for seed in range(3):
            tgt = grid[np.random.default_rng(seed).permutation(n)]
            t0 = time.process_time()
            pl = plan(grid, tgt, p)
            times.append(time.process_time() - t0)
            if pl.ok and evaluate_stages(grid, pl.stages_m, pl.targets_m, p).all_ok:
                ok += 1
            last = pl
        b, m = min(times), statistics.median(times)
        rows[n] = m
        print(f"{n:>6} {ok:>6}/3 {b:>8.3f} {m:>9.3f} {m / ref:>14.0f} {last.strategy.value:>10} {len(last.stages_m):>7}")
    ns = np.array(sorted(rows), float)
    ts = np.array([rows[int(k)] for k in ns])
    expo = float(np.polyfit(np.log(ns), np.log(ts), 1)[0])
    print(f"growth exponent of the median plan time in n (log-log fit, n = 25..200): {expo:.2f}")
    return rows, expo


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
    ref = machine_reference()
    print(f"machine ref (fixed numpy workload): {ref * 1e3:.2f} ms CPU\n")
    fc = bench_forecast()
    pl = bench_plans()
    bench_check_pair()
    rec, expo = bench_reconfigurations(ref)
    six = pl["six_missile_swap"]
    print(f"\nsix-missile plan: {six['default'][0] * 1e3:.2f} ms CPU = {six['default'][0] / ref:.2f} x machine ref")
    checks = [
        ("six-missile plan <= 2 ms", six["default"][0] <= 0.002, f"{six['default'][0] * 1e3:.2f} ms"),
        ("random 100-vehicle grid reconfiguration < 1 s", rec[100] < 1.0, f"{rec[100]:.3f} s"),
        ("random 200-vehicle grid reconfiguration < 5 s", rec[200] < 5.0, f"{rec[200]:.3f} s"),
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
