"""Plots of runs, as in the paper's Figs. 5–8 (matplotlib, Agg backend: files, no display).

One figure per comparison, six panels: the formation's paths relative to its reference
point, the distance of the paper's pair (or the first forecast pair) with d_s, its
‖c_ij − q_ij‖ with k_c σ_ij, the smallest distance over all pairs, and the speed and
lateral overload of the vehicles that changed slot.

The figure says what the run's summary says: :func:`plot_numbers` takes every number
it marks from the run's :class:`~.metrics.Metrics` (the minimum distance, its pair and
its time; the peak overload of each vehicle, over the same window; the forming time),
the time axis is the run's flight time (simulated seconds, as in the summary, whatever
the full stack's speedup), and vehicles are named by their scenario ids, ``v0``, with
the autopilot's sysid beside them when the run had autopilots (the full stack). The
numbers are written beside the figure (``NAME.json``) and returned, so tests compare
them with the summary instead of pixels.
"""

from __future__ import annotations

import json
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


def vehicle_name(vid: int, sysids: dict[int, int] | None = None) -> str:
    """``v3``, or ``v3 (sysid 4)`` when the vehicle had an autopilot with that sysid."""
    return f"v{vid}" + (f" (sysid {sysids[vid]})" if sysids and vid in sysids else "")


def plot_numbers(runs: list[tuple[RunResult, Metrics]], sysids: dict[int, int] | None = None) -> dict:
    """Every number the figure marks, per algorithm, from the runs' metrics."""
    out: dict = {"time_axis": "flight time, simulated s", "runs": {}}
    for res, m in runs:
        sc = res.scenario
        t = res.t_s
        w = (t >= m.event_t_s - 1e-9) & (t <= m.window_end_s + 1e-9)
        peaks = {}
        for k, vid in enumerate(sc.ids):
            lat = np.where(w, np.abs(res.lat_accel_mps2[:, k]), -np.inf)
            j = int(np.argmax(lat))
            peaks[vehicle_name(vid, sysids)] = {"peak_lateral_g": m.peak_lateral_per_vehicle_g[vid],
                                                "t_s": float(t[j])}
        out["runs"][res.algorithm.value] = {
            "event_t_s": m.event_t_s,
            "flight_s": float(t[-1]),
            "min_distance_m": m.min_distance_m,
            "min_pair": [vehicle_name(v, sysids) for v in m.min_pair],
            "min_t_s": m.min_t_s,
            "min_after_event_s": m.min_t_s - m.event_t_s,
            "pair_min_distance_m": {f"{vehicle_name(a, sysids)}-{vehicle_name(b, sysids)}": d
                                    for (a, b), d in m.pair_min_distance_m.items()},
            "peak_lateral_g": m.peak_lateral_g,
            "peak_lateral_vehicle": vehicle_name(m.peak_lateral_vehicle, sysids),
            "lateral_overload": peaks,
            "forming_time_s": m.forming_time_s,
            "breaches": len(m.breaches),
        }
    return out


def plot_compare(runs: list[tuple[RunResult, Metrics]], path: str | Path,
                 sysids: dict[int, int] | None = None) -> Path:
    """Write the comparison figure (PNG or any format matplotlib knows by suffix) and
    its numbers (:func:`plot_numbers`) to ``path`` with the suffix ``.json``.

    Six panels: paths relative to the reference; the paper pair's distance with d_s; its
    ‖c_ij − q_ij‖ with k_c σ_ij; the smallest distance over all pairs, with the run's
    minimum marked; the speed and the lateral overload of the vehicles that changed slot
    (the paper's Fig. 7), with each one's peak marked. ``sysids``: vehicle id -> its
    autopilot's sysid (the full stack), shown beside the id.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    nums = plot_numbers(runs, sysids)
    name = lambda vid: vehicle_name(vid, sysids)  # noqa: E731
    res0, m0 = runs[0]
    sc = res0.scenario
    i, j = _pair(res0, m0)
    pi, pj = sc.ids[i], sc.ids[j]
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
        nm = nums["runs"][lab]
        t = res.t_s
        x = res.rel_m
        for k in range(sc.n):
            ax[0, 0].plot(x[:, k, 1], x[:, k, 0], color=col, lw=0.8, alpha=0.8)
        d = np.linalg.norm(x[:, j] - x[:, i], axis=-1)
        ax[0, 1].plot(t, d, color=col, lw=1.0,
                      label=f"{lab}: min {nm['pair_min_distance_m'][f'{name(pi)}-{name(pj)}']:.1f} m")
        e = np.linalg.norm((ev0.targets_m[j] - ev0.targets_m[i])[None] - (x[:, j] - x[:, i]), axis=-1)
        ft = "not formed" if m.forming_time_s is None else f"formed after {m.forming_time_s:.1f} s"
        ax[1, 0].plot(t, e, color=col, lw=1.0, label=f"{lab}: {ft}")
        dall = np.linalg.norm(x[:, ju] - x[:, iu], axis=-1).min(axis=1)
        ax[1, 1].plot(t, dall, color=col, lw=1.0)
        ax[1, 1].plot([nm["min_t_s"]], [nm["min_distance_m"]], "o", color=col,
                      label=f"{lab}: min {nm['min_distance_m']:.1f} m ({nm['min_pair'][0]}-{nm['min_pair'][1]} at "
                            f"{nm['min_after_event_s']:.1f} s after the event); {nm['breaches']} breaches, "
                            f"{m.chain_effect_count} chain")
        for k in movers:
            vid = sc.ids[k]
            pk = nm["lateral_overload"][name(vid)]
            ax[2, 0].plot(t, np.linalg.norm(res.vel_mps[:, k], axis=-1), color=col, lw=0.8)
            ln, = ax[2, 1].plot(t, res.lat_accel_mps2[:, k] / G0, lw=0.6, color=col)
            sign = np.sign(res.lat_accel_mps2[int(np.argmin(np.abs(t - pk["t_s"]))), k]) or 1.0
            ax[2, 1].plot([pk["t_s"]], [sign * pk["peak_lateral_g"]], "v", color=col,
                          label=f"{lab} {name(vid)}: peak {pk['peak_lateral_g']:.2f} g at {pk['t_s']:.1f} s")
        ax[2, 0].plot([], [], color=col, label=lab)
    for e_ in res0.events:
        for a in (ax[0, 1], ax[1, 0], ax[1, 1], ax[2, 0], ax[2, 1]):
            a.axvline(e_.t_s, color="gray", ls="--", lw=0.6)
    for k, vid in enumerate(sc.ids):
        ax[0, 0].annotate(name(vid), (res0.rel_m[0, k, 1], res0.rel_m[0, k, 0]), fontsize=8)
    ax[0, 0].set_xlabel("east of reference (m)")
    ax[0, 0].set_ylabel("north of reference (m)")
    ax[0, 0].set_title("paths relative to the formation reference (blue FCFCA, red baseline)")
    ax[0, 0].set_aspect("equal", adjustable="datalim")
    ax[0, 1].axhline(ds, color="k", ls="--", lw=0.8, label=f"d_s = {ds:g} m")
    ax[0, 1].set_title(f"distance {name(pi)} – {name(pj)}")
    ax[1, 0].axhline(rad, color="k", ls="--", lw=0.8, label=f"k_c σ_ij = {rad:.1f} m")
    ax[1, 0].set_title(f"‖c{pi}{pj} − q{pi}{pj}‖ ({name(pi)}, {name(pj)})")
    ax[1, 1].axhline(float(sc.params.d_s_ij_m[iu, ju].min()), color="k", ls="--", lw=0.8, label="d_s")
    ax[1, 1].set_title("smallest distance over all pairs (dot: the run's minimum)")
    mv = ", ".join(name(sc.ids[k]) for k in movers)
    ax[2, 0].set_title(f"ground speed of {mv}")
    ax[2, 1].set_title(f"lateral overload of {mv} (triangle: peak after the event)")
    for a, yl in ((ax[0, 1], "m"), (ax[1, 0], "m"), (ax[1, 1], "m"), (ax[2, 0], "m/s"), (ax[2, 1], "g")):
        a.set_xlabel("flight time (s); dashed: the event")
        a.set_ylabel(yl)
        a.legend(fontsize=8)
    fig.suptitle(f"{sc.name} — seed {res0.seed}")
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    out.with_suffix(".json").write_text(json.dumps(nums, indent=2) + "\n")
    return out
