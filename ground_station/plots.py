"""The pictures people look at, from a flight log (matplotlib, Agg backend, PNG).

:func:`figure_data` computes the numbers behind every figure (pure: a
:class:`~ground_station.logs.FlightLog` in, arrays out); :func:`write_figures` draws
them and writes ``DIR/*.png`` and ``DIR/figures.json`` (a summary of those numbers),
and returns the data, so tests check what is drawn rather than pixels.

* ``paths.png`` -- flight paths (east right, north up, shared frame) with every
  configuration's formation slots (Fig. 12(a));
* ``speed_overload.png`` -- per vehicle, horizontal speed and lateral overload in g
  against time (Fig. 7; Fig. 12(b) is the speed half);
* ``config_error.png`` -- ‖c_ij − q_ij‖ against time for every pair with the k_c σ_ij
  line (Fig. 8(b)); c_ij is the configuration in force (the latest commanded), so the
  curve restarts at every new configuration, marked by a vertical line;
* ``distance.png`` -- pairwise horizontal distance against time with the d_s line
  (Figs. 8(a), 12(c)).

Times on the axes are flight seconds since the log's first record, on the vehicles'
own clocks: each fix at its ``time_boot_ms`` put on the reference vehicle's clock
(:meth:`~ground_station.logs.FlightLog.fix_flight_s`), so a simulator run faster than
real time shows its simulated seconds, not the wall seconds the tlog's timestamps
count, and pairs are formed from what the vehicles measured at the same instant, not
from what arrived together. ``figures.json`` gives both (``t_flight_s`` and
``t_rel_s``). Vehicles are named as everywhere else: ``v0 (sysid 1)`` where the log's
companions tie formation ids to sysids, else ``sysid 1``.

The summary's window ``after_first_configuration`` is the one ``fcfca scenario run``
measures: from the first new configuration (the first FCFCA_PLAN of a new epoch; the
full stack's summary takes its event from the same message) to the end of each
vehicle's guidance (its own companion's last FCFCA_STATUS; a pair's window ends with
the first of the two). The whole-log figures (``speed_overload`` per vehicle) include
the loiter before and after it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .logs import FlightLog, _pairs_on_own_clocks, lateral_overload_g, pair_log_time  # noqa: E402
from .params import StationParams  # noqa: E402

__all__ = ["figure_data", "write_figures", "FIGURES"]

FIGURES = ("paths.png", "speed_overload.png", "config_error.png", "distance.png")


def _pairs(sysids):
    return [(a, b) for i, a in enumerate(sysids) for b in sysids[i + 1:]]


def figure_data(log: FlightLog, params: StationParams) -> dict[str, Any]:
    sysids = log.sysids
    t0 = log.t0_s
    data: dict[str, Any] = {"t0_s": t0, "sysids": sysids, "names": {s: log.vehicle_name(s) for s in sysids}}
    fl = log.flight_time_s
    data["guidance_end_flight_s"] = float(fl(log.guidance_end_s if log.guidance_end_s is not None else log.t_end_s))
    # each vehicle's guidance ends with its own companion's last report (they stop one
    # after the other; a fixed-wing loiters at about 1 g once its companion is gone)
    data["guidance_end_flight_s_of"] = {s: float(fl(log.guidance_end_of(s))) for s in sysids}
    data["paths"] = {
        "tracks": {s: log.tracks[s].pos_ned_m[:, :2] for s in sysids},
        "slots": [{"t_rel_s": c.t_s - t0, "targets_m": {s: c.targets_m[s] for s in sysids if s in c.targets_m}}
                  for c in log.configurations if c.source != "FCFCA_PLAN"],
    }
    so = {}
    for s in sysids:
        tr = log.tracks[s]
        fix = log.fix_flight_s(s)
        tl, ov = lateral_overload_g(tr)
        tf, _ = lateral_overload_g(tr, clock_s=fix)
        so[s] = {"t_rel_s": tr.t_s - t0, "t_flight_s": fix, "speed_mps": tr.speed_mps,
                 "overload_t_rel_s": tl - t0, "overload_t_flight_s": tf, "lateral_overload_g": ov}
    data["speed_overload"] = so
    dist = {}
    for a, b in _pairs(sysids):
        tf, d, ka, kb = _pairs_on_own_clocks(log, a, b, "wgs84")
        dist[(a, b)] = {"t_rel_s": pair_log_time(log, a, b, ka, kb) - t0, "t_flight_s": tf, "distance_m": d,
                        "fix_index": (ka, kb)}
    data["distance"] = {"pairs": dist, "d_s_m": params.d_s_m}
    # c_ij from the setpoints where the log has them, else from the companions' plans
    # (relative targets: the plans' moving reference frame does not matter here)
    cfgs = [c for c in log.configurations if c.source != "FCFCA_PLAN"]
    targets = [c.targets_m for c in cfgs]
    if not cfgs:
        cfgs = [c for c in log.configurations
                if (c.targets_by_track() or {}).keys() >= set(sysids)]
        targets = [c.targets_by_track() for c in cfgs]
    err = {}
    for a, b in _pairs(sysids):
        ts = dist[(a, b)]["t_rel_s"] + t0
        tf = dist[(a, b)]["t_flight_s"]
        if not cfgs:
            continue
        ta, tb = log.tracks[a], log.tracks[b]
        ia, ib = dist[(a, b)]["fix_index"]          # the same pairs as the distances
        q = tb.pos_ned_m[ib, :2] - ta.pos_ned_m[ia, :2]
        starts = np.array([c.t_s for c in cfgs])
        k = np.searchsorted(starts, ts, side="right") - 1
        use = k >= 0
        c = np.array([[tg[b][0] - tg[a][0], tg[b][1] - tg[a][1]] for tg in targets])
        e = np.full(ts.shape, np.nan)
        e[use] = np.linalg.norm(c[k[use]] - q[use], axis=1)
        err[(a, b)] = {"t_rel_s": ts - t0, "t_flight_s": tf, "error_m": e,
                       "formed_radius_m": params.formed_radius_m(a, b)}
    data["config_error"] = {"pairs": err, "changes_rel_s": [c.t_s - t0 for c in cfgs],
                            "changes_flight_s": [float(fl(c.t_s)) for c in cfgs]}
    return data


def _summary(data: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {"distance": {}, "config_error": {}, "speed_overload": {}}
    for (a, b), v in data["distance"]["pairs"].items():
        j = int(np.argmin(v["distance_m"]))
        out["distance"][f"{a}-{b}"] = {"min_m": round(float(v["distance_m"][j]), 3),
                                       "t_rel_s": round(float(v["t_rel_s"][j]), 3),
                                       "t_flight_s": round(float(v["t_flight_s"][j]), 3),
                                       "pair": f"{data['names'][a]} - {data['names'][b]}",
                                       "below_d_s_s": round(float(np.sum(np.diff(v["t_rel_s"], append=v["t_rel_s"][-1])
                                                                         * (v["distance_m"] < data["distance"]["d_s_m"]))), 3)}
    out["distance"]["d_s_m"] = data["distance"]["d_s_m"]
    for (a, b), v in data["config_error"]["pairs"].items():
        e, t = v["error_m"], v["t_rel_s"]
        formed = None
        ch = data["config_error"]["changes_rel_s"]
        last = ch[-1] if ch else None
        if last is not None:
            k = np.nonzero((t >= last) & (e <= v["formed_radius_m"]))[0]
            formed = None if k.size == 0 else round(float(t[k[0]]), 3)
        out["config_error"][f"{a}-{b}"] = {"formed_radius_m": round(v["formed_radius_m"], 3),
                                           "formed_after_last_change_t_rel_s": formed}
    # the window a run's summary measures (fcfca scenario run): from the first new
    # configuration to the end of the companions' guidance; before and after it a
    # simulated fixed-wing loiters at its own bank (about 1 g), which is not the run's
    ch = data["config_error"]["changes_flight_s"]
    if ch:
        t_c, t_g = ch[0], data["guidance_end_flight_s"]
        ends = data["guidance_end_flight_s_of"]
        after: dict[str, Any] = {"first_configuration_t_flight_s": round(t_c, 3),
                                 "guidance_end_t_flight_s": round(t_g, 3),
                                 "guidance_end_t_flight_s_of": {data["names"][s]: round(t, 3) for s, t in ends.items()},
                                 "distance": {}, "max_abs_lateral_overload_g": {}}
        for (a, b), v in data["distance"]["pairs"].items():
            k = (v["t_flight_s"] >= t_c) & (v["t_flight_s"] <= min(ends[a], ends[b]))
            if np.any(k):
                j = int(np.argmin(np.where(k, v["distance_m"], np.inf)))
                after["distance"][f"{data['names'][a]} - {data['names'][b]}"] = {
                    "min_m": round(float(v["distance_m"][j]), 3),
                    "after_s": round(float(v["t_flight_s"][j] - t_c), 3)}
        for s, v in data["speed_overload"].items():
            tk = v["overload_t_flight_s"]
            ov = np.where((tk >= t_c) & (tk <= ends[s]), np.abs(v["lateral_overload_g"]), np.nan)
            after["max_abs_lateral_overload_g"][data["names"][s]] = (
                None if np.all(np.isnan(ov)) else round(float(np.nanmax(ov)), 4))
        out["after_first_configuration"] = after
    for s, v in data["speed_overload"].items():
        ov = v["lateral_overload_g"]
        out["speed_overload"][str(s)] = {
            "name": data["names"][s],
            "max_speed_mps": round(float(np.max(v["speed_mps"])), 3),
            "max_abs_lateral_overload_g": None if np.all(np.isnan(ov)) else round(float(np.nanmax(np.abs(ov))), 4)}
    return out


def write_figures(log: FlightLog, params: StationParams, out_dir: str | Path, title: str = "") -> dict[str, Any]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = figure_data(log, params)
    sysids = data["sysids"]
    colours = {s: f"C{k % 10}" for k, s in enumerate(sysids)}

    fig, ax = plt.subplots(figsize=(7, 7))
    for s, xy in data["paths"]["tracks"].items():
        ax.plot(xy[:, 1], xy[:, 0], color=colours[s], label=data["names"][s])
        ax.plot(xy[0, 1], xy[0, 0], "o", color=colours[s])
        ax.plot(xy[-1, 1], xy[-1, 0], "s", color=colours[s])
    for n, slot in enumerate(data["paths"]["slots"]):
        for s, (tn, te) in slot["targets_m"].items():
            ax.plot(te, tn, "x", color=colours[s], markersize=10, mew=2)
            ax.annotate(f"{data['names'][s]}@{float(log.flight_time_s(slot['t_rel_s'] + log.t0_s)):.0f}s", (te, tn),
                        textcoords="offset points", xytext=(5, 5),
                        fontsize=7)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(f"{title} flight paths and formation slots (x)".strip())
    fig.savefig(out / "paths.png", dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(len(sysids), 2, figsize=(11, 2.8 * len(sysids)), squeeze=False,
                             sharex=True)
    for r, s in enumerate(sysids):
        v = data["speed_overload"][s]
        axes[r, 0].plot(v["t_flight_s"], v["speed_mps"], color=colours[s])
        axes[r, 0].set_ylabel("speed (m/s)")
        axes[r, 0].set_title(f"{data['names'][s]}: horizontal speed")
        axes[r, 1].plot(v["overload_t_flight_s"], v["lateral_overload_g"], color=colours[s])
        axes[r, 1].set_ylabel("lateral overload (g)")
        axes[r, 1].set_title(f"{data['names'][s]}: lateral overload")
        if np.all(np.isnan(v["lateral_overload_g"])):
            axes[r, 1].text(0.5, 0.5, "speed below 1 m/s throughout: no direction of flight",
                            transform=axes[r, 1].transAxes, ha="center", va="center")
        for a in axes[r]:
            a.grid(True, alpha=0.3)
            a.set_xlabel("flight time (s)")
    fig.tight_layout()
    fig.savefig(out / "speed_overload.png", dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for (a, b), v in data["config_error"]["pairs"].items():
        line, = ax.plot(v["t_flight_s"], v["error_m"], label=f"‖c − q‖ {data['names'][a]} – {data['names'][b]}")
        ax.axhline(v["formed_radius_m"], color=line.get_color(), ls="--",
                   label=f"k_c σ{a}{b} = {v['formed_radius_m']:.2f} m")
    for t in data["config_error"]["changes_flight_s"]:
        ax.axvline(t, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("flight time (s)")
    ax.set_ylabel("m")
    ax.grid(True, alpha=0.3)
    if data["config_error"]["pairs"]:
        ax.legend()
    else:
        ax.text(0.5, 0.5, "no configuration in the log gives every vehicle a slot\n"
                "(or one vehicle only): no configuration error to draw", ha="center", va="center", transform=ax.transAxes)
    ax.set_title("configuration error (Fig. 8(b)); dotted: new configuration")
    fig.tight_layout()
    fig.savefig(out / "config_error.png", dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for (a, b), v in data["distance"]["pairs"].items():
        line, = ax.plot(v["t_flight_s"], v["distance_m"], label=f"{data['names'][a]} – {data['names'][b]}")
        j = int(np.argmin(v["distance_m"]))
        ax.plot([v["t_flight_s"][j]], [v["distance_m"][j]], "o", color=line.get_color(),
                label=f"min {v['distance_m'][j]:.1f} m at {v['t_flight_s'][j]:.1f} s")
    ax.axhline(data["distance"]["d_s_m"], color="red", ls="--", label=f"d_s = {data['distance']['d_s_m']:g} m")
    ax.set_xlabel("flight time (s)")
    ax.set_ylabel("horizontal distance (m)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title("pairwise distance (Figs. 8(a), 12(c))")
    fig.tight_layout()
    fig.savefig(out / "distance.png", dpi=100)
    plt.close(fig)

    summary = _summary(data)
    (out / "figures.json").write_text(json.dumps(summary, indent=2) + "\n")
    data["summary"] = summary
    return data
