"""A scenario flown by companion cores in process: what ``fcfca scenario run`` does.

The scenario's formation is flown by one :class:`~fcfca_uav.companion.core.CompanionCore`
per vehicle (the daemon's core) and one simulated PX4 autopilot per vehicle, in
lockstep over the simulator's in-memory links (:func:`fcfca_lab.scenario.companions.fly`):
the same configuration the full stack writes for its companion processes
(:func:`fcfca_lab.scenario.fullstack.companion_config`), the same autopilots with the
scenario's airframe limits and noise, the ground station's commands at the events'
times, and the scenario's link faults through the simulator's one fault model
(:class:`sitl_harness.link.FaultyPipe`). The result is the :class:`RunResult` the
guidance-step runner (:mod:`fcfca_lab.scenario.runner`) gives, measured by the same
:func:`fcfca_lab.scenario.metrics.compute`.

Decisions (docs/scenarios.md, "Two engines"):

* **Time.** Scenario time is the simulator's: t = 0 is the fleet's start, with every
  vehicle at its ``position_m`` (home) and velocity, as in the guidance runner. The
  companions engage in the first seconds (their offboard warm-up, then the mode switch;
  :attr:`RunResult.engaged_s` says when the last one did). Until then each autopilot
  flies its own hold mode (a multirotor brakes to a hover, a fixed-wing begins its
  loiter), as a real one does before OFFBOARD. An event whose time comes before the
  engagement is refused (nothing would be measured that the file means). Each event
  is the ground station's command at ``t_s`` (a swap as ``SWAP``, any other event as
  ``NEW_CONFIGURATION`` with every vehicle's slot); its forming time counts from the
  command, so the companions' ``plan_lead_s`` is part of it.
* **Ground truth.** Positions, velocities, accelerations and the lateral overload are
  the vehicles' dynamics states, sampled every guidance period in the shared frame
  (each vehicle's local NED from its home, the homes placed around one origin), not
  what a ground station receives.
* **Faults.** A scenario's ``[[fault]]`` is on the links between the vehicles and the
  guidance. With the guidance on board, that link is the formation network: every
  datagram to or from a faulty vehicle (peers' states, plans, acknowledgements, the
  ground station's commands) meets the fault once, over [start_s, end_s).
  ``packet_loss``: each datagram lost with the probability; ``latency``: each delayed by
  ``latency_s``; ``dropout``: the vehicle's companion stops at ``start_s`` (as when its
  process dies: no more setpoints, the autopilot's own failsafe takes over) and stays
  down; a dropout that ends before the end of the file's run is refused, since a
  companion restarting mid-flight is not modelled (``--engine guidance`` models it).
* **The plan** of each event is the core's plan the companions flew (the coordinator's,
  which every companion recomputed and acknowledged); an event whose announcement was
  infeasible or refused carries the announcement's reason.
* **Phase and targets** sampled each period are those of the lowest-id companion still
  running (the coordinator, unless it stopped).
"""

from __future__ import annotations

import math

import numpy as np

from fcfca_uav.companion.config import CompanionConfig, parse_config
from fcfca_uav.core import ParameterError
from fcfca_uav.core.forecast import forecast
from fcfca_uav.core.guidance import Algorithm
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.frames import ned_to_geodetic
from sitl_harness.autopilot import VehicleSpec
from sitl_harness.link import LinkFaults

from .companions import Command, Flight, Kill, NetFault, fly
from .loader import Scenario
from .runner import PHASES, EventRecord, RunResult

__all__ = ["CompanionRunError", "companion_formation", "run_companions", "scenario_faults"]

#: the formation network's base port in the written configuration (in memory the ports
#: are names only)
NET_BASE_PORT = 15600
#: formation time at simulated time 0 (any positive offset: the cores' clocks)
T0_S = 1000.0


class CompanionRunError(RuntimeError):
    """The companions did not fly the scenario (a vehicle never engaged, or its
    companion went from engaged to released or lost); the message names the vehicle."""


def companion_formation(sc: Scenario, algorithm: Algorithm) -> CompanionConfig:
    """The companion configuration of ``sc``: the full stack's FORMATION.toml, parsed."""
    slots = np.array([v.slot_m for v in sc.vehicles], float)
    from .fullstack import companion_config

    return parse_config(companion_config(sc, algorithm, NET_BASE_PORT, slots), f"{sc.name} (companions)")


def _specs(sc: Scenario, cfg: CompanionConfig) -> list[VehicleSpec]:
    """One simulated PX4 autopilot per vehicle, its home at its start position around
    the formation's origin (as the full stack places them), airborne at the scenario's
    altitude, flying its start velocity, with its airframe limits and noise."""
    out = []
    for v in sc.vehicles:
        home = ned_to_geodetic((float(v.position_m[0]), float(v.position_m[1]), 0.0), cfg.origin)
        out.append(VehicleSpec(profile="px4", limits=v.limits, home=home, noise=v.noise,
                               pos_ned_m=(0.0, 0.0, -sc.altitude_m),
                               vel_ned_mps=(float(v.velocity_mps[0]), float(v.velocity_mps[1]), 0.0),
                               airborne=True))
    return out


def _commands(sc: Scenario) -> list[Command]:
    out = []
    for e, ev in enumerate(sc.events, start=1):
        if ev.kind == "swap":
            a, b = (sc.ids[i] for i in ev.movers)
            c = fm.FormationCommand(e, fm.Command.SWAP, swap=(a, b))
        else:
            c = fm.FormationCommand(e, fm.Command.NEW_CONFIGURATION, tuple(sc.ids),
                                    np.asarray(ev.targets_m, float))
        out.append(Command(ev.t_s, c))
    return out


def scenario_faults(sc: Scenario, duration_s: float) -> tuple[list[NetFault], list[Kill]]:
    """The scenario's ``[[fault]]`` entries as formation-network windows and companion
    stops (see the module docstring); ParameterError for a dropout that would end."""
    windows: list[NetFault] = []
    kills: list[Kill] = []
    for i, f in enumerate(sc.faults):
        vids = frozenset(sc.ids[k] for k in f.vehicles)
        if f.kind == "packet_loss":
            windows.append(NetFault(LinkFaults(loss=f.probability), vids, f.start_s, f.end_s))
        elif f.kind == "latency":
            windows.append(NetFault(LinkFaults(latency_s=f.latency_s), vids, f.start_s, f.end_s))
        elif f.kind == "dropout":
            if f.end_s < min(sc.duration_s, duration_s) - 1e-9:
                raise ParameterError(
                    f"fault[{i}].end_s", f"the dropout of {', '.join(f'v{v}' for v in sorted(vids))} ends at "
                    f"{f.end_s:g} s, before the end of the run: flown by companion cores a stopped companion "
                    "stays down (a restart mid-flight is not modelled); end it with the run, or fly it with "
                    "--engine guidance")
            kills += [Kill(v, f.start_s) for v in sorted(vids)]
        else:                                   # the loader knows no other kind
            raise ParameterError(f"fault[{i}].kind", f"unknown fault kind {f.kind!r}")
    return windows, kills


def _engaged_at(flight: Flight, ids) -> float | None:
    t = []
    for v in ids:
        got = [e.t_s for e in flight.of(v, "engage") if e.details.get("to") == "engaged"]
        if not got:
            return None
        t.append(got[0])
    return max(t) - T0_S


def run_companions(sc: Scenario, algorithm: Algorithm | str | None = None, seed: int | None = None,
                   duration_s: float | None = None) -> RunResult:
    """Fly ``sc`` with companion cores and simulated autopilots in process (see the
    module docstring); ``algorithm``/``seed``/``duration_s`` override the file."""
    alg = Algorithm(algorithm or sc.algorithm)
    seed = sc.seed if seed is None else int(seed)
    duration = sc.duration_s if duration_s is None else float(duration_s)
    if not sc.events:
        raise ParameterError("event", "the companions fly commands: the scenario needs at least one [[event]]")
    cfg = companion_formation(sc, alg)
    windows, kills = scenario_faults(sc, duration)
    ids = list(sc.ids)
    killed_at = {k.vehicle_id: k.t_s for k in kills}
    n = sc.n
    phase: list[int] = []
    tg: list[np.ndarray] = []
    act: list[np.ndarray] = []
    plans: dict[int, object] = {}
    state = {"engaged": None}

    def control(f: Flight):
        alive = [v for v in ids if v not in f.killed]
        ref = f.cores[alive[0]] if alive else f.cores[ids[0]]
        phase.append(PHASES.index(ref.state.phase))
        tg.append(np.array(ref.state.targets_m, float))
        act.append(np.array(ref.state.active_targets_m, float))
        for v in alive:
            st = f.cores[v].state
            if st.epoch and st.epoch not in plans:
                plans[st.epoch] = st.plan
        if state["engaged"] is None:
            state["engaged"] = _engaged_at(f, ids)
        return ()

    r = fly(cfg, _specs(sc, cfg), duration_s=duration, commands=_commands(sc), kills=kills,
            net_faults=windows, seed=seed, t0_s=T0_S, control=control)
    engaged = state["engaged"]
    for v in ids:
        hist = [e.details.get("to") for e in r.of(v, "engage")]
        if "engaged" not in hist and v not in killed_at:
            raise CompanionRunError(f"companion {v} never engaged its autopilot (engage: {hist}; "
                                    + "; ".join(f"{e.name} {e.details}" for e in r.of(v, "setpoint_strategy_error"))
                                    + ")")
        for e in r.of(v, "engage"):
            if e.details.get("frm") == "engaged" and e.details.get("to") in ("released", "lost"):
                raise CompanionRunError(f"companion {v} went engaged -> {e.details['to']} at "
                                        f"t = {e.t_s - T0_S:.1f} s ({e.details})")
    if engaged is not None:
        late = [ev for ev in sc.events if ev.t_s < engaged]
        if late:
            raise ParameterError("event", f"{late[0].label} at t = {late[0].t_s:g} s comes before the companions "
                                          f"engaged (t = {engaged:.1f} s): give it a later t_s")
    dt = 1.0 / sc.rate_hz
    T = len(r.truth_t_s)
    t = np.arange(T) * dt
    if not np.allclose(t, r.truth_t_s, atol=1e-6):
        raise RuntimeError("the companions' samples are not on the guidance period")
    pos = r.truth_ne_m
    ref = np.asarray(sc.cruise_velocity_mps)[None, None, :] * t[:, None, None]
    rel = pos - ref
    # the control samples follow each period; the first (t = 0) is the state at start
    ph0 = phase[0] if phase else 0
    phase_a = np.array([ph0] + phase, dtype=np.int8)[:T]
    tg_a = np.array([np.array(sc.slots_m, float)] + tg)[:T]
    act_a = np.array([np.array(sc.slots_m, float)] + act)[:T]
    events = []
    for e, ev in enumerate(sc.events, start=1):
        k = int(np.clip(np.searchsorted(t, ev.t_s - 1e-9), 0, T - 1))
        fc = forecast(rel[k], ev.targets_m, sc.params)
        infeasible = ""
        for v in ids:
            for a in r.of(v, "plan_announced"):
                if a.details.get("epoch") == e and a.details.get("status") in ("infeasible", "refused"):
                    infeasible = str(a.details.get("reason") or a.details["status"])
        plan = plans.get(e) if alg is Algorithm.FCFCA else None
        events.append(EventRecord(float(t[k]), ev.label, np.array(ev.targets_m, float), rel[k].copy(),
                                  fc.collisions, plan, infeasible))
    ref_id = min((v for v in ids if v not in killed_at), default=ids[0])
    gev = [(e.t_s - T0_S, e.name, dict(e.details)) for e in r.events[ref_id]]
    return RunResult(sc, alg, seed, t, pos, rel, r.truth_vel_mps, r.truth_accel_mps2, r.truth_lat_accel_mps2,
                     r.cmd_vel_mps, phase_a, tg_a, act_a, events, gev, r.wall_s, engine="companions",
                     engaged_s=engaged)
