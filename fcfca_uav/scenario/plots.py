"""Plots of runs, as in the paper's Figs. 5–8 (matplotlib, Agg backend: files, no display).

One figure per comparison, four panels: the formation's paths relative to its
reference point, the distance of the paper's pair (or the first forecast pair) with
d_s, its ‖c_ij − q_ij‖ with k_c σ_ij, and the speed and lateral overload of the
vehicles that changed slot.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .metrics import G0, Metrics
from .runner import RunResult


def _pair(res: RunResult, m: Metrics) -> tuple[int, int]:
    sc = res.scenario
    if sc.paper.pair is not None:
        return tuple(sc.index_of(v) for v in sc.paper.pair)
    if m.forecast_pairs:
        return tuple(sc.index_of(v) for v in m.forecast_pairs[0])
    return (0, 1)


def plot_compare(runs: list[tuple[RunResult, Metrics]], path: str | Path) -> Path:
    """Write the comparison figure (PNG or any format matplotlib knows by suffix).

    Six panels: paths relative to the reference; the paper pair's distance with d_s; its
    ‖c_ij − q_ij‖ with k_c σ_ij; the smallest distance over all pairs; the speed and the
    lateral overload of the vehicles that changed slot (the paper's Fig. 7).
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    res0, m0 = runs[0]
    sc = res0.scenario
    i, j = _pair(res0, m0)
    ds = float(sc.params.d_s_ij_m[i, j])
    rad = float(sc.params.formed_radius_m[i, j])
    fig, ax = plt.subplots(3, 2, figsize=(13, 12), constrained_layout=True)
    colors = {"fcfca": "tab:blue", "baseline": "tab:red"}
    ev0 = res0.events[0]
    movers = [k for k in range(sc.n) if np.any(ev0.targets_m[k] != sc.slots_m[k])] or list(range(sc.n))
    iu, ju = np.triu_indices(sc.n, 1)
    for res, m in runs:
        col = colors.get(res.algorithm.value, "k")
        lab = res.algorithm.value
        t = res.t_s
        x = res.rel_m
        for k in range(sc.n):
            ax[0, 0].plot(x[:, k, 1], x[:, k, 0], color=col, lw=0.8, alpha=0.8)
        d = np.linalg.norm(x[:, j] - x[:, i], axis=-1)
        ax[0, 1].plot(t, d, color=col, lw=1.0,
                      label=f"{lab}: min {m.pair_min_distance_m[(sc.ids[i], sc.ids[j])]:.1f} m")
        e = np.linalg.norm((ev0.targets_m[j] - ev0.targets_m[i])[None] - (x[:, j] - x[:, i]), axis=-1)
        ft = "not formed" if m.forming_time_s is None else f"formed after {m.forming_time_s:.1f} s"
        ax[1, 0].plot(t, e, color=col, lw=1.0, label=f"{lab}: {ft}")
        dall = np.linalg.norm(x[:, ju] - x[:, iu], axis=-1).min(axis=1)
        ax[1, 1].plot(t, dall, color=col, lw=1.0, label=f"{lab}: {len(m.breaches)} breaches, "
                                                        f"{m.chain_effect_count} chain")
        for k in movers:
            ax[2, 0].plot(t, np.linalg.norm(res.vel_mps[:, k], axis=-1), color=col, lw=0.8)
            ax[2, 1].plot(t, res.lat_accel_mps2[:, k] / G0, color=col, lw=0.6)
        ax[2, 0].plot([], [], color=col, label=lab)
        ax[2, 1].plot([], [], color=col, label=f"{lab}: peak {m.peak_lateral_g:.2f} g")
    for e_ in res0.events:
        for a in (ax[0, 1], ax[1, 0], ax[1, 1], ax[2, 0], ax[2, 1]):
            a.axvline(e_.t_s, color="gray", ls="--", lw=0.6)
    for k, vid in enumerate(sc.ids):
        ax[0, 0].annotate(f"v{vid}", (res0.rel_m[0, k, 1], res0.rel_m[0, k, 0]), fontsize=8)
    ax[0, 0].set_xlabel("east of reference (m)")
    ax[0, 0].set_ylabel("north of reference (m)")
    ax[0, 0].set_title("paths relative to the formation reference (blue FCFCA, red baseline)")
    ax[0, 0].set_aspect("equal", adjustable="datalim")
    ax[0, 1].axhline(ds, color="k", ls="--", lw=0.8, label=f"d_s = {ds:g} m")
    ax[0, 1].set_title(f"distance d{sc.ids[i]}{sc.ids[j]}")
    ax[1, 0].axhline(rad, color="k", ls="--", lw=0.8, label=f"k_c σ_ij = {rad:.1f} m")
    ax[1, 0].set_title(f"‖c{sc.ids[i]}{sc.ids[j]} − q{sc.ids[i]}{sc.ids[j]}‖")
    ax[1, 1].axhline(float(sc.params.d_s_ij_m[iu, ju].min()), color="k", ls="--", lw=0.8, label="d_s")
    ax[1, 1].set_title("smallest distance over all pairs")
    mv = ", ".join(f"v{sc.ids[k]}" for k in movers)
    ax[2, 0].set_title(f"ground speed of {mv}")
    ax[2, 1].set_title(f"lateral overload of {mv}")
    for a, yl in ((ax[0, 1], "m"), (ax[1, 0], "m"), (ax[1, 1], "m"), (ax[2, 0], "m/s"), (ax[2, 1], "g")):
        a.set_xlabel("t (s)")
        a.set_ylabel(yl)
        a.legend(fontsize=8)
    fig.suptitle(f"{sc.name} — seed {res0.seed}")
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
