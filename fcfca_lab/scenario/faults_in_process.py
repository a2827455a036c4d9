"""The fault matrix's rows flown in process: six companion cores and six simulated
ArduPilot multirotors in lockstep (:func:`fcfca_lab.scenario.companions.fly`), seeded,
no sockets, no clock -- the same rows, the same measurements and the same verdicts as
the process runs of :mod:`fcfca_lab.scenario.faultmatrix`, which stay the end-to-end
proof.

Each row follows the process run's script on simulated time: the formation engages;
``SETTLE_S`` later the ground station sends ``swap 2 5`` (epoch 1); ``FAULT_AFTER_S``
after the first ``plan_started`` the fault is injected; the run ends ``HOLD_AFTER_S``
after completion, when the vehicles still under control have stood still for
``HOLD_WINDOW_S`` after the fault, or ``RUN_AFTER_COMMAND_S`` after the command.

The faults, in process:

* ``kill_companion``: the core stops (no more setpoints or reports), as SIGKILL;
* ``kill_gcs``: the ground station is gone after the command (it sends nothing more;
  the companions' reports to it go nowhere, as to a dead socket);
* ``net_loss_latency``: every companion <-> companion datagram through the
  simulator's fault model (:class:`sitl_harness.link.FaultyPipe`), loss and latency
  from the start, seeded, in place of the process run's UDP relay;
* ``freeze_telemetry``: :meth:`Autopilot.freeze_telemetry`, the same call;
* ``kill_reform``: the core stops, then, ``lost_after_s`` + 1 s later (the others see
  it lost), the ground station's ``reform-without K`` (epoch 2), as the process run;
  judged against the slots of the re-formation (the coordinator's ``reform_planned``).

And the fixed-wing row, as the process runs fly it:

* ``kill_reform_fixed_wing`` (:func:`run_fixed_wing_reform`): three simulated PX4
  fixed-wings cruising north at 27.5 m/s (``formations/companion_fixed_wing_three.toml``:
  the paper's outfield swap, UAV1 from 60 m behind UAV0 to 100 m ahead, plus one 250 m
  west); UAV0's companion is killed ``FAULT_AFTER_S`` after the swap's
  ``plan_started`` (UAV1 is passing it); PX4 Hold makes UAV0 loiter (its 120 m circle is
  the obstacle); ``lost_after_s`` + 1 s later ``reform-without 0``: the two others wait
  until the circle is behind every leg of their plan, then fly their slots.
  ``re-formed`` when their pair is within k_c σ_ij of the re-formation's slots; no
  breach, from ground truth, the loitering UAV0 included.

What the process runs measure and this does not: the logs (nothing is written, so
:class:`~fcfca_lab.scenario.faultmatrix.LogAudit` is empty), and anything the
operating system does (a starved process, a UDP buffer overflow).
"""

from __future__ import annotations

import math
import time

import numpy as np

from sitl_harness.link import NO_FAULTS, LinkFaults

from fcfca_uav.companion.config import load_config
from fcfca_uav.mavlink import formation as fm

from .companions import Command, Flight, Kill, Stop, fly
from .faultmatrix import (EXPECTED, FAULT_AFTER_S, HOLD_AFTER_S, HOLD_SPEED_MPS, HOLD_WINDOW_S,
                          DEAD_KINDS, FIXED_WING_THREE, RUN_AFTER_COMMAND_S, SETTLE_S, SIX_SCALED, SWAP, Fault,
                          FaultResult, LogAudit, _pair_error, closest_and_breaches, outcome_of, row_goal,
                          row_vehicles)

from .shipped import shipped_file

__all__ = ["run_fault_in_process", "run_matrix_in_process", "run_fixed_wing_reform", "FIXED_WING_THREE"]


def _opening(st: dict, f: Flight, ids, command: fm.FormationCommand):
    """The opening every row's control shares: wait until every companion engaged and
    ``SETTLE_S`` more, send ``command`` once, stop ``RUN_AFTER_COMMAND_S`` after it.
    What ``control`` returns now, or None while the row's own steps go on."""
    t = f.sim_s
    if st["engaged"] is None:
        if all(any(e.details.get("to") == "engaged" for e in f.of(v, "engage")) for v in ids):
            st["engaged"] = t
        return ()
    if st["cmd"] is None:
        if t >= st["engaged"] + SETTLE_S:
            st["cmd"] = t
            return [Command(t, command)]
        return ()
    if t > st["cmd"] + RUN_AFTER_COMMAND_S:
        return [Stop]
    return None


def run_fault_in_process(fault: Fault, *, seed: int = 1) -> FaultResult:
    """Fly one row of the fault matrix in process (see the module docstring)."""
    if fault.kind == "kill_reform_fixed_wing":
        return run_fixed_wing_reform(fault, seed=seed)
    wall0 = time.perf_counter()
    cfg = load_config(shipped_file(SIX_SCALED))
    ids = list(cfg.ids)
    n = len(ids)
    p = cfg.formation.params
    d_s = float(p.d_s_ij_m[0, 1])
    specs = row_vehicles(cfg, fault)
    swapped = row_goal(cfg, fault)
    tol = float(p.k_c) * math.sqrt(2.0) * max(p.sigma_m)          # k_c sigma_ij, as the process run
    dead = {fault.vehicle} if fault.kind in DEAD_KINDS else set()
    alive_idx = [k for k, v in enumerate(ids) if v not in dead]
    net = (LinkFaults(loss=fault.loss, latency_s=fault.latency_s) if fault.kind == "net_loss_latency"
           else NO_FAULTS)
    st: dict[str, float | None] = {"engaged": None, "cmd": None, "started": None, "fault": None, "done": None,
                                   "reform": None}
    goal = {"slots": swapped, "epoch": 1, "refused": None}
    reform_after_s = cfg.companion.lost_after_s + 1.0         # the process run's wait

    def control(f: Flight):
        t = f.sim_s
        opening = _opening(st, f, ids, fm.FormationCommand(1, fm.Command.SWAP, swap=SWAP))
        if opening is not None:
            return opening
        out = []
        if st["started"] is None and any(f.of(v, "plan_started") for v in ids):
            st["started"] = t
        if st["started"] is not None and st["fault"] is None and fault.kind != "none" \
                and fault.kind != "net_loss_latency" and t >= st["started"] + FAULT_AFTER_S:
            st["fault"] = t
            if fault.kind in ("kill_companion", "kill_reform"):
                out.append(Kill(fault.vehicle, t))
            elif fault.kind == "freeze_telemetry":
                f.fleet.vehicle(ids.index(fault.vehicle)).freeze_telemetry()
            # kill_gcs: the ground station sends nothing after the command anyway
        if fault.kind == "kill_reform" and st["fault"] is not None:
            if st["reform"] is None and t >= st["fault"] + reform_after_s:
                st["reform"] = t
                out.append(Command(t, fm.FormationCommand(2, fm.Command.REFORM_WITHOUT,
                                                          swap=(fault.vehicle, fault.vehicle))))
            elif st["reform"] is not None and goal["epoch"] == 1:
                rp = [e.details for k in alive_idx for e in f.of(ids[k], "reform_planned")
                      if e.details.get("epoch") == 2]
                if rp and rp[0].get("status") in ("transition", "direct"):
                    goal.update(slots=np.array(rp[0]["targets_m"], float), epoch=2)
                elif rp:
                    goal["refused"] = rp[0].get("reason") or "refused"
                    return out + [Stop]
        q = f.truth_ne_m[-1]
        if st["done"] is None and any(e.details.get("epoch", goal["epoch"]) == goal["epoch"]
                                      for k in alive_idx for e in f.of(ids[k], "restore")) \
                and _pair_error(q, goal["slots"], alive_idx) <= tol:
            st["done"] = t
        if st["done"] is not None and t >= st["done"] + HOLD_AFTER_S:
            out.append(Stop)
        elif st["done"] is None and st["fault"] is not None and fault.kind != "kill_reform" \
                and t - st["fault"] > HOLD_WINDOW_S + 3.0:
            k0 = int(np.searchsorted(f.truth_t_s, t - HOLD_WINDOW_S))
            recent = np.asarray(f.truth_speed_mps[k0:])[:, alive_idx]
            if recent.size and float(recent.max()) < HOLD_SPEED_MPS:
                out.append(Stop)                                  # held: still for HOLD_WINDOW_S
        return out

    limit_s = 60.0 + RUN_AFTER_COMMAND_S + HOLD_AFTER_S
    r = fly(cfg, specs, duration_s=limit_s, net_faults=net, seed=seed, control=control)

    notes: list[str] = []
    t_cmd = st["cmd"]
    if t_cmd is None:
        raise RuntimeError("the formation never engaged in process: "
                           + "; ".join(f"v{v}: {[e.details.get('to') for e in r.of(v, 'engage')]}" for v in ids))
    k1 = int(np.searchsorted(r.truth_t_s, t_cmd - 1.0))
    t_s, pos, spd = r.truth_t_s[k1:], r.truth_ne_m[k1:], r.truth_speed_mps[k1:]
    dist = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
    dmin, k_t, min_pair, breaches, pairs = closest_and_breaches(dist, ids, d_s)
    if breaches:
        notes.append(f"breach: min {dmin:.2f} m v{min_pair[0]}-v{min_pair[1]} at "
                     f"{t_s[k_t] - t_cmd:.1f} s after the command")
    flown = [e for v in ids for e in r.of(v, "plan_announced") if e.details.get("status") == "transition"]
    if not flown:
        notes.append("no transition plan flown: the run does not test the fault")
    pair_err = _pair_error(pos[-1], goal["slots"], alive_idx)
    recent = t_s >= t_s[-1] - HOLD_WINDOW_S
    moving = float(spd[recent][:, alive_idx].max())
    outcome = outcome_of(not flown, st["done"], pair_err, tol, moving, reformed=goal["epoch"] == 2)
    if fault.kind == "kill_reform" and goal["epoch"] == 1:
        notes.append(f"no re-formation flown ({goal['refused'] or 'none planned'})")
    notes.append(f"largest speed of the controlled vehicles over the last {HOLD_WINDOW_S:g} s: {moving:.2f} m/s")
    ev = r.of
    counters: dict = {
        "fault_after_command_s": None if st["fault"] is None else round(st["fault"] - t_cmd, 2),
        "completed_after_command_s": None if st["done"] is None else round(st["done"] - t_cmd, 2),
        "plan_digests": len({e.details["digest"] for v in ids for e in ev(v, "plan_received") + ev(v, "plan_announced")
                             if e.details.get("epoch") == 1}),
        "holds": sum(len(ev(v, "hold")) for v in ids),
        "peer_stale_events": sum(len(ev(v, "peer_stale")) for v in ids),
        "simulated_s": round(r.sim_s, 1),
    }
    if st["fault"] is not None:
        after = t_s >= st["fault"]
        counters["min_distance_after_fault_m"] = round(float(pairs[after].min()), 2) if after.any() else None
    if fault.kind == "kill_reform":
        _reform_counters(counters, r, ids, alive_idx, st["fault"], st["reform"], st["done"])
    if fault.vehicle is not None:
        counters["held_by"] = [ids[k] for k in alive_idx
                               if any(fault.vehicle in e.details.get("stale", ()) for e in ev(ids[k], "hold"))]
        counters["faulted_speed_end_mps"] = round(float(spd[-1, ids.index(fault.vehicle)]), 3)
    if fault.kind == "net_loss_latency":
        counters.update(network_passed=r.network["passed"], network_lost=r.network["lost"])
        inputs = (f"{r.network['passed'] + r.network['lost']} peer datagrams: {r.network['lost']} dropped, "
                  f"{r.network['passed']} delayed {fault.latency_s * 1e3:.0f} ms")
    elif fault.kind == "freeze_telemetry":
        inputs = f"v{fault.vehicle} navigation telemetry frozen"
    elif fault.kind in ("kill_companion", "kill_gcs"):
        inputs = "1 kill"
    elif fault.kind == "kill_reform":
        inputs = "1 kill, reform-without"
    else:
        inputs = "-"
    formed = [v for v in ids if ev(v, "formed")]
    return FaultResult(fault, outcome, EXPECTED[fault.kind], dmin, min_pair, d_s, breaches, inputs, LogAudit(),
                       formed, pair_err, time.perf_counter() - wall0, notes, counters)


def _reform_counters(counters: dict, r, ids, alive_idx, t_fault, t_reform, t_done) -> None:
    """What a re-formation row adds: when the command came, how long the re-formation
    took, what the coordinator planned, and how many digests the plan had."""
    ev = r.of
    counters["reform_command_after_fault_s"] = None if t_reform is None or t_fault is None \
        else round(t_reform - t_fault, 2)
    counters["reformed_after_command_s"] = None if t_done is None or t_reform is None else round(t_done - t_reform, 2)
    rp = [e.details for k in alive_idx for e in ev(ids[k], "reform_planned") if e.details.get("epoch") == 2]
    if rp:
        counters["reform"] = {k: rp[0].get(k) for k in ("status", "reason", "shift_m", "tries")}
        # keyed as the process runs' (read back from JSON event logs): the vehicle id as text
        counters["reform"]["radius_m"] = {str(v): x for v, x in (rp[0].get("radius_m") or {}).items()}
    counters["reform_digests"] = len({e.details["digest"] for k in alive_idx
                                      for e in ev(ids[k], "plan_received") + ev(ids[k], "plan_announced")
                                      if e.details.get("epoch") == 2})
    counters["lost_seen_by"] = [ids[k] for k in alive_idx if ev(ids[k], "peer_lost")]


def run_fixed_wing_reform(fault: Fault = Fault("kill_reform_fixed_wing", 0), *, seed: int = 1) -> FaultResult:
    """The fixed-wing re-formation row (module docstring), in process."""
    wall0 = time.perf_counter()
    cfg = load_config(shipped_file(FIXED_WING_THREE))
    ids = list(cfg.ids)
    if fault.vehicle not in ids:
        raise ValueError(f"{fault.label}: vehicle {fault.vehicle} is not in {FIXED_WING_THREE} {ids}")
    p = cfg.formation.params
    d_s = float(p.d_s_ij_m[0, 1])
    specs = row_vehicles(cfg, fault)
    new = row_goal(cfg, fault)
    tol = float(p.k_c) * math.sqrt(2.0) * max(p.sigma_m)          # k_c sigma_ij
    dead = ids.index(fault.vehicle)
    alive_idx = [k for k in range(len(ids)) if k != dead]
    reform_after_s = cfg.companion.lost_after_s + 1.0
    st: dict = {"engaged": None, "cmd": None, "started": None, "fault": None, "reform": None, "done": None,
                "slots": None, "refused": None}

    def control(f: Flight):
        t = f.sim_s
        opening = _opening(st, f, ids, fm.FormationCommand(1, fm.Command.NEW_CONFIGURATION, tuple(ids), new))
        if opening is not None:
            return opening
        out = []
        if st["started"] is None and any(f.of(v, "plan_started") for v in ids):
            st["started"] = t
        if st["started"] is not None and st["fault"] is None and t >= st["started"] + FAULT_AFTER_S:
            st["fault"] = t
            out.append(Kill(fault.vehicle, t))
        if st["fault"] is not None and st["reform"] is None and t >= st["fault"] + reform_after_s:
            st["reform"] = t
            out.append(Command(t, fm.FormationCommand(2, fm.Command.REFORM_WITHOUT,
                                                      swap=(fault.vehicle, fault.vehicle))))
        if st["reform"] is not None and st["slots"] is None:
            rp = [e.details for k in alive_idx for e in f.of(ids[k], "reform_planned") if e.details.get("epoch") == 2]
            if rp and rp[0].get("status") in ("transition", "direct"):
                st["slots"] = np.array(rp[0]["targets_m"], float)
            elif rp and rp[0].get("status") == "refused":
                st["refused"] = rp[0].get("reason") or "refused"
                return out + [Stop]
        if st["slots"] is not None and st["done"] is None \
                and all(any(e.details.get("epoch") == 2 for e in f.of(ids[k], "plan_started")) for k in alive_idx) \
                and _pair_error(f.truth_ne_m[-1], st["slots"], alive_idx) <= tol:
            st["done"] = t
        if st["done"] is not None and t >= st["done"] + HOLD_AFTER_S:
            out.append(Stop)
        return out

    r = fly(cfg, specs, duration_s=60.0 + RUN_AFTER_COMMAND_S + HOLD_AFTER_S, seed=seed, control=control)
    notes: list[str] = []
    if st["cmd"] is None:
        raise RuntimeError("the fixed-wings never engaged in process: "
                           + "; ".join(f"v{v}: {[e.details.get('to') for e in r.of(v, 'engage')]}" for v in ids))
    k1 = int(np.searchsorted(r.truth_t_s, st["cmd"] - 1.0))
    t_s, pos = r.truth_t_s[k1:], r.truth_ne_m[k1:]
    dist = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
    dmin, k_t, min_pair, breaches, pairs = closest_and_breaches(dist, ids, d_s)
    if breaches:
        notes.append(f"breach: min {dmin:.2f} m v{min_pair[0]}-v{min_pair[1]} at "
                     f"{t_s[k_t] - st['cmd']:.1f} s after the command")
    flown = [e for v in ids for e in r.of(v, "plan_announced") if e.details.get("status") == "transition"
             and e.details.get("epoch") == 1]
    if not flown:
        notes.append("no transition plan flown: the run does not test the fault")
    if st["slots"] is None:
        notes.append(f"no re-formation flown ({st['refused'] or 'none planned'})")
    goal = st["slots"] if st["slots"] is not None else new
    pair_err = _pair_error(pos[-1], goal, alive_idx)
    outcome = outcome_of(not flown, st["done"], pair_err, tol, math.inf, reformed=st["slots"] is not None)
    wait = [e.details.get("behind_m") for k in alive_idx for e in r.of(ids[k], "reform_waiting")]
    notes.append((f"the others waited until v{fault.vehicle}'s loiter circle was behind them ({wait[0]:.0f} m to go "
                  "at first)" if wait else "no wait: the circle was already behind")
                 + f"; v{fault.vehicle} {float(min(np.linalg.norm(pos[-1][alive_idx] - pos[-1][dead], axis=1))):.0f} m "
                   "from the nearest other at the end")
    counters: dict = {
        "fault_after_command_s": None if st["fault"] is None else round(st["fault"] - st["cmd"], 2),
        "completed_after_command_s": None if st["done"] is None else round(st["done"] - st["cmd"], 2),
        "plan_digests": len({e.details["digest"] for v in ids for e in r.of(v, "plan_received") + r.of(v, "plan_announced")
                             if e.details.get("epoch") == 1}),
        "simulated_s": round(r.sim_s, 1),
        "waited_behind_m": wait[0] if wait else None,
        "lost_distance_end_m": round(float(min(np.linalg.norm(pos[-1][alive_idx] - pos[-1][dead], axis=1))), 1),
    }
    if st["fault"] is not None:
        after = t_s >= st["fault"]
        counters["min_distance_after_fault_m"] = round(float(pairs[after].min()), 2) if after.any() else None
    _reform_counters(counters, r, ids, alive_idx, st["fault"], st["reform"], st["done"])
    formed = [v for v in ids if r.of(v, "formed")]
    return FaultResult(fault, outcome, EXPECTED[fault.kind], dmin, min_pair, d_s, breaches,
                       "1 kill, reform-without", LogAudit(), formed, pair_err, time.perf_counter() - wall0, notes,
                       counters)


def run_matrix_in_process(faults: list[Fault], *, seed: int = 1, progress=None) -> list[FaultResult]:
    out = []
    for f in faults:
        res = run_fault_in_process(f, seed=seed)
        if progress:
            progress(f"{f.label}: {res.outcome} (expected {res.expected}), min {res.min_distance_m:.1f} m, "
                     f"{res.counters['simulated_s']:.0f} s flown in {res.wall_s:.1f} s")
        out.append(res)
    return out
