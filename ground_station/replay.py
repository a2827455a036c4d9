"""Replay: re-stream a log to the live model, and re-run FCFCA at each new configuration.

:func:`stream` feeds every logged message to a :class:`~ground_station.model.FleetModel`
with its logged time as ``now_s``, pacing itself at ``speed`` x the logged time (0: as
fast as possible); the sleep function is passed in.

:func:`forecast_rerun` takes each configuration of the log (see
:mod:`ground_station.logs`), the logged positions at that instant and the targets,
and runs the core's forecast (Theorem 1, exact mode) and planner, then compares with
what was flown until the next configuration: the smallest pair distance observed and
whether it went below d_s. A forecast "matches" when it flags exactly the pairs that
came within d_s. For configurations announced by our companions (FCFCA_PLAN) it also
recomputes the plan from the plan's own snapshot and compares the transition vectors.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from fcfca_uav.core import forecast, plan
from fcfca_uav.mavlink.codec import Parser
from fcfca_uav.mavlink.tlog import iter_records

from .logs import FlightLog, pair_distance_series
from .model import FleetModel
from .params import StationParams

__all__ = ["stream", "forecast_rerun", "goal_rerun"]

REPLAY_SOURCE = ("replay", "tlog")


def stream(data: bytes, model: FleetModel, speed: float = 0.0,
           on_tick: Callable[[float], None] | None = None, tick_s: float = 0.25,
           sleep: Callable[[float], None] = time.sleep, clock: Callable[[], float] = time.monotonic) -> int:
    """Feed a tlog to ``model``; returns the number of messages fed.

    ``on_tick(log_time_s)`` is called every ``tick_s`` of *log* time (and at the end).
    """
    if not (math.isfinite(speed) and speed >= 0):
        raise ValueError(f"--speed: must be a finite number >= 0, got {speed!r}")
    parser = Parser()
    n = 0
    t_first = wall0 = None
    next_tick = None
    t = 0.0
    for rec in iter_records(data):
        t = rec.t_s
        if t_first is None:
            t_first, wall0, next_tick = t, clock(), t
        if speed > 0:
            ahead = (t - t_first) / speed - (clock() - wall0)
            if ahead > 0:
                sleep(ahead)
        st = parser.stats
        before = st.bad_crc + st.unknown_msgid + st.other_errors + st.truncated_bytes
        msgs = parser.feed_datagram(rec.packet)
        after = st.bad_crc + st.unknown_msgid + st.other_errors + st.truncated_bytes
        model.link_datagram("replay", t, bad_packets=1 if after > before else 0)
        for m in msgs:
            model.ingest(m, REPLAY_SOURCE, t)
            n += 1
        if on_tick is not None and t >= next_tick:
            next_tick = t + tick_s
            on_tick(t)
    if on_tick is not None and t_first is not None:
        on_tick(t)
    return n


def _positions_at(log: FlightLog, sysids: list[int], t_s: float) -> np.ndarray | None:
    pos = []
    for s in sysids:
        tr = log.tracks[s]
        k = tr.index_at(t_s)
        if k is None:
            return None
        pos.append(tr.pos_ned_m[k, :2])
    return np.array(pos)


def _observed(log: FlightLog, sysids, t_from: float, t_to: float) -> dict[str, dict[str, float]]:
    out = {}
    for i, a in enumerate(sysids):
        for b in sysids[i + 1:]:
            ts, d = pair_distance_series(log, a, b)
            k = (ts >= t_from) & (ts < t_to)
            if not np.any(k):
                continue
            j = int(np.argmin(np.where(k, d, np.inf)))
            out[f"{a}-{b}"] = {"min_m": float(d[j]), "t_rel_s": float(ts[j] - log.t0_s)}
    return out


def _pair_key(sysids, i, j) -> str:
    return f"{sysids[i]}-{sysids[j]}"


def _run(log: FlightLog, sysids, pos, tgt, params: StationParams) -> dict[str, Any]:
    fp = params.for_vehicles(sysids)
    fc = forecast(pos, tgt, fp)
    out: dict[str, Any] = {
        "positions_m": {str(s): [round(float(x), 3) for x in p] for s, p in zip(sysids, pos)},
        "targets_m": {str(s): [round(float(x), 3) for x in p] for s, p in zip(sysids, tgt)},
        "forecast_collisions": [_pair_key(sysids, i, j) for i, j in fc.collisions],
        "predicted_min_m": {_pair_key(sysids, i, j): round(float(fc.min_distance_m[i, j]), 3)
                            for i in range(len(sysids)) for j in range(i + 1, len(sysids))},
    }
    try:
        p = plan(pos, tgt, fp)
        out["plan_status"] = p.status.value
        out["transition_m"] = {str(s): [round(float(x), 3) for x in d] for s, d in zip(sysids, p.transition_m)}
        out["plan_reason"] = p.reason
    except Exception as exc:  # targets violating the design condition: reported, not fatal
        out["plan_status"] = "not planned"
        out["transition_m"] = {}
        out["plan_reason"] = str(exc)
    return out


def forecast_rerun(log: FlightLog, params: StationParams) -> list[dict[str, Any]]:
    """One entry per configuration of the log; see the module docstring."""
    sysids = log.sysids
    results = []
    cfgs = log.configurations
    if len(sysids) < 2:
        return [{"index": n, "t_rel_s": round(c.t_s - log.t0_s, 3), "source": c.source, "epoch": c.epoch,
                 "skipped": f"the log has {len(sysids)} vehicle: no pair to forecast"} for n, c in enumerate(cfgs)]
    for n, cfg in enumerate(cfgs):
        t_next = cfgs[n + 1].t_s if n + 1 < len(cfgs) else log.t_end_s + 1.0
        entry: dict[str, Any] = {"index": n, "t_rel_s": round(cfg.t_s - log.t0_s, 3), "source": cfg.source,
                                 "epoch": cfg.epoch}
        if cfg.source == "FCFCA_PLAN":
            ids = sorted(cfg.targets_m)
            plan_rec = next(p for p in log.plans if p["epoch"] == cfg.epoch)
            pos = np.array([plan_rec["pos_m"][plan_rec["ids"].index(i)] for i in ids], dtype=float)
            tgt = np.array([cfg.targets_m[i] for i in ids], dtype=float)
            entry.update(_run(log, ids, pos, tgt, params))
            entry["logged_status"] = cfg.logged_status
            if len(plan_rec.get("stages_m", [])) > 1:
                # a plan in stages: every leg as the companions flew it, by vehicle id
                entry["logged_stages_m"] = [{str(i): [round(float(x), 3) for x in st[plan_rec["ids"].index(i)]]
                                             for i in ids} for st in plan_rec["stages_m"]]
            entry["logged_transition_m"] = {str(i): [round(float(x), 3) for x in cfg.logged_delta_m[i]]
                                            for i in ids}
            mine = entry["transition_m"]
            entry["plan_matches_log"] = bool(mine) and all(
                math.hypot(mine[str(i)][0] - cfg.logged_delta_m[i][0],
                           mine[str(i)][1] - cfg.logged_delta_m[i][1]) <= 0.5 for i in ids)
            results.append(entry)
            continue
        pos = _positions_at(log, sysids, cfg.t_s)
        if pos is None:
            entry["skipped"] = "not every vehicle has a fix yet"
            results.append(entry)
            continue
        tgt = np.array([cfg.targets_m[s] for s in sysids], dtype=float)
        entry.update(_run(log, sysids, pos, tgt, params))
        obs = _observed(log, sysids, cfg.t_s, t_next)
        entry["observed"] = obs
        breached = sorted(k for k, v in obs.items() if v["min_m"] < params.d_s_m)
        entry["observed_breaches"] = breached
        entry["forecast_matches_flight"] = sorted(entry["forecast_collisions"]) == breached
        results.append(entry)
    return results


def goal_rerun(log: FlightLog, params: StationParams) -> dict[str, Any] | None:
    """FCFCA from the state at the first new configuration straight to the last one.

    A ground-side script that flies a detour leg by leg (the sidestep log) commands
    several configurations; what it means is its last one. This is what FCFCA would
    have forecast and planned had it been given that goal at the first change.
    None when the log has fewer than two configurations.
    """
    cfgs = [c for c in log.configurations if c.source != "FCFCA_PLAN"]
    if len(cfgs) < 2:
        return None
    sysids = log.sysids
    if len(sysids) < 2:
        return None
    first, goal = cfgs[1], cfgs[-1]
    pos = _positions_at(log, sysids, first.t_s)
    if pos is None:
        return None
    tgt = np.array([goal.targets_m[s] for s in sysids], dtype=float)
    out = {"t_rel_s": round(first.t_s - log.t0_s, 3), "goal_t_rel_s": round(goal.t_s - log.t0_s, 3),
           "legs": len(cfgs) - 1}
    out.update(_run(log, sysids, pos, tgt, params))
    return out
