"""The in-process run: the core guidance step against the ``sitl_harness`` dynamics.

Faster than real time and seeded: the same scenario and seed give the same run,
bit for bit. Per guidance period (``1 / rate_hz``):

1. the guidance sees every vehicle's reported position (truth, including the
   position-holding deviation σ_i, plus GPS noise if configured), after the link
   faults: latency delays it, packet loss and dropout make the guidance
   dead-reckon from the last report;
2. events whose time has come load their configuration
   (:func:`fcfca_uav.core.guidance.new_configuration`);
3. :func:`fcfca_uav.core.guidance.step` gives the velocity commands;
4. each vehicle flies its command through :func:`sitl_harness.dynamics.step` for
   one period (a lost command packet: it keeps flying the last one; a dropped
   companion: no fresh setpoints, the autopilot's failsafe HOLD).

Randomness: one ``SeedSequence(seed)`` spawns one generator per vehicle for the air
(position-holding deviation, gusts), one per vehicle for its GPS, and one for the
link faults, so adding a fault does not change the air.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from sitl_harness import dynamics as dyn

from fcfca_uav.core.forecast import forecast as core_forecast
from fcfca_uav.core import guidance as g
from fcfca_uav.core.guidance import Algorithm
from fcfca_uav.core.recovery import anchor_offset
from fcfca_uav.companion.guidance_settings import GuidanceSettings
from .loader import Scenario

PHASES = (g.Phase.FORMED, g.Phase.FORECAST, g.Phase.TRANSITION, g.Phase.RESTORATION)


@dataclass(frozen=True)
class EventRecord:
    """One configuration event as the guidance took it."""

    t_s: float
    label: str
    targets_m: np.ndarray                 # (n, 2) new slots, relative to the reference
    positions_m: np.ndarray               # (n, 2) what the guidance saw, relative to the reference
    forecast_pairs: tuple[tuple[int, int], ...]   # Theorem 1 (safe) on q → c at the event
    plan: object = None                   # core Plan (FCFCA) or None (baseline)
    infeasible: str = ""


@dataclass
class RunResult:
    """Everything a run recorded, sampled at the guidance rate.

    Positions are [north, east] metres in the shared frame; ``rel_m`` is relative to
    the moving formation reference (what the slots are expressed in).
    """

    scenario: Scenario
    algorithm: Algorithm
    seed: int
    t_s: np.ndarray                       # (T,)
    pos_m: np.ndarray                     # (T, n, 2) true positions
    rel_m: np.ndarray                     # (T, n, 2) true positions relative to the reference
    vel_mps: np.ndarray                   # (T, n, 2) ground velocity
    accel_mps2: np.ndarray                # (T, n, 2) applied horizontal acceleration
    lat_accel_mps2: np.ndarray            # (T, n) signed lateral acceleration
    cmd_mps: np.ndarray                   # (T, n, 2) commanded velocity
    phase: np.ndarray                     # (T,) index into PHASES
    targets_m: np.ndarray                 # (T, n, 2) final slots in force
    active_m: np.ndarray                  # (T, n, 2) targets the guidance flies to (c or c')
    events: list[EventRecord] = field(default_factory=list)
    guidance_events: list[tuple[float, str, dict]] = field(default_factory=list)
    wall_s: float = 0.0
    #: what flew it: "guidance" (this module's formation-wide step), "companions"
    #: (companion cores in process, :mod:`.companion_run`) or "full-stack"
    engine: str = "guidance"
    #: companions: the time the last of them engaged its autopilot (s)
    engaged_s: float | None = None

    @property
    def dt_s(self) -> float:
        return 1.0 / self.scenario.rate_hz


def guidance_settings(sc: Scenario, algorithm: Algorithm | str | None = None) -> GuidanceSettings:
    """The guidance knobs of a scenario (its ``[guidance]`` table and algorithm)."""
    return GuidanceSettings(
        algorithm=Algorithm(algorithm or sc.algorithm), scaling=sc.scaling, mode=sc.mode, solver=sc.solver,
        separation_gain=sc.separation_gain, creep_periods=sc.creep_periods, avoidance=sc.avoidance,
        early_restoration=sc.early_restoration, track_gain_per_s=sc.track_gain_per_s,
        assignment=sc.assignment)


def guidance_config(sc: Scenario, algorithm: Algorithm | str | None = None) -> g.GuidanceConfig:
    """The core guidance configuration a scenario implies (built as the companion builds its own)."""
    return guidance_settings(sc, algorithm).build(
        sc.params, max_speed_mps=[v.limits.max_speed_mps for v in sc.vehicles],
        min_speed_mps=[v.limits.min_speed_mps for v in sc.vehicles], max_accel_mps2=sc.max_accel_mps2,
        ref_velocity_mps=sc.cruise_velocity_mps)


class _Links:
    """Link faults between the vehicles and the guidance (reports in, commands out)."""

    def __init__(self, sc: Scenario, rng: np.random.Generator) -> None:
        self.sc = sc
        self.rng = rng
        n = sc.n
        self.last_pos = None
        self.last_vel = None
        self.last_t = np.zeros(n)
        self.history: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.lag_ticks = np.zeros(n, dtype=int)

    def _active(self, kind: str, t: float) -> list:
        return [f for f in self.sc.faults if f.kind == kind and f.start_s <= t < f.end_s]

    def seen(self, t: float, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Positions the guidance uses at ``t`` (n, 2)."""
        n = self.sc.n
        self.history.append((t, pos.copy(), vel.copy()))
        keep = int(math.ceil(60.0 * self.sc.rate_hz)) + 2
        if len(self.history) > keep:
            self.history = self.history[-keep:]
        rep_pos, rep_vel = pos.copy(), vel.copy()
        for f in self._active("latency", t):
            lag = int(round(f.latency_s * self.sc.rate_hz))
            h = self.history[max(0, len(self.history) - 1 - lag)]
            for i in f.vehicles:
                rep_pos[i], rep_vel[i] = h[1][i], h[2][i]
        lost = np.zeros(n, dtype=bool)
        draws = self.rng.random(n)          # one draw per vehicle per period, always
        for f in self._active("packet_loss", t):
            for i in f.vehicles:
                lost[i] |= draws[i] < f.probability
        for f in self._active("dropout", t):
            lost[list(f.vehicles)] = True
        if self.last_pos is None:
            lost[:] = False
            self.last_pos, self.last_vel = rep_pos.copy(), rep_vel.copy()
            self.last_t[:] = t
        out = rep_pos.copy()
        for i in range(n):
            if lost[i]:   # dead reckoning from the last report
                out[i] = self.last_pos[i] + self.last_vel[i] * (t - self.last_t[i])
            else:
                self.last_pos[i], self.last_vel[i], self.last_t[i] = rep_pos[i], rep_vel[i], t
        self.cmd_draws = self.rng.random(n)
        return out

    def command_lost(self, t: float) -> np.ndarray:
        lost = np.zeros(self.sc.n, dtype=bool)
        for f in self._active("packet_loss", t):
            for i in f.vehicles:
                lost[i] |= self.cmd_draws[i] < f.probability
        return lost

    def dropped(self, t: float) -> np.ndarray:
        out = np.zeros(self.sc.n, dtype=bool)
        for f in self._active("dropout", t):
            out[list(f.vehicles)] = True
        return out


def run(sc: Scenario, algorithm: Algorithm | str | None = None, seed: int | None = None,
        duration_s: float | None = None, guidance: dict | None = None, anchored: bool = False) -> RunResult:
    """Fly ``sc`` in process and record it. ``algorithm``/``seed``/``duration_s`` override the file;
    ``guidance`` overrides fields of the core :class:`~fcfca_uav.core.guidance.GuidanceConfig`
    (e.g. ``{"reforecast": False}``: the plan flown as made at the event, for comparison).

    ``anchored``: the formation reference re-anchored every step at the mean offset
    ``mean(q_i - a_i)`` of the vehicles from their active targets, as every companion
    anchors it (:func:`fcfca_uav.core.recovery.anchor_offset`), instead of the fixed
    reference ``cruise_velocity * t``. With a fixed reference every vehicle returns to
    its own absolute slot; anchored, the formation's own mean moves with it, so after a
    detour the detoured vehicles and the others close the gap together. That is why the
    companion cores form the six-missile swap faster than this runner does by default
    (docs/scenarios.md, "Two engines"); kept for that comparison."""
    import time as _time

    wall0 = _time.perf_counter()
    alg = Algorithm(algorithm or sc.algorithm)
    seed = sc.seed if seed is None else int(seed)
    duration = sc.duration_s if duration_s is None else float(duration_s)
    cfg = guidance_config(sc, alg)
    if guidance:
        cfg = replace(cfg, **guidance)
    n = sc.n
    dt = 1.0 / sc.rate_hz
    dyn.periods_per_tick(sc.rate_hz)
    ss = np.random.SeedSequence(seed)
    kids = ss.spawn(2 * n + 1)
    air = [np.random.default_rng(k) for k in kids[:n]]
    gps = [np.random.default_rng(k) for k in kids[n:2 * n]]
    links = _Links(sc, np.random.default_rng(kids[-1]))

    states = []
    for v in sc.vehicles:
        states.append(dyn.initial_state(v.limits, (v.position_m[0], v.position_m[1], -sc.altitude_m),
                                        (v.velocity_mps[0], v.velocity_mps[1], 0.0), airborne=True))
    st = g.initial_state(sc.slots_m)
    ticks = int(round(duration * sc.rate_hz))
    T = ticks + 1
    t_arr = np.arange(T) * dt
    pos = np.zeros((T, n, 2)); vel = np.zeros((T, n, 2)); acc = np.zeros((T, n, 2))
    lat = np.zeros((T, n)); cmd = np.zeros((T, n, 2)); phase = np.zeros(T, dtype=np.int8)
    tg = np.zeros((T, n, 2)); act = np.zeros((T, n, 2))
    res_events: list[EventRecord] = []
    gev: list[tuple[float, str, dict]] = []
    pending = list(sc.events)
    last_cmd = [dyn.Command.goto(vel_ned_mps=(v.velocity_mps[0], v.velocity_mps[1], 0.0)) for v in sc.vehicles]
    hold = dyn.Command.hold()
    for k in range(T):
        t = float(t_arr[k])
        P = np.array([s.pos_ned_m[:2] for s in states])
        V = np.array([s.vel_ned_mps[:2] for s in states])
        pos[k], vel[k] = P, V
        acc[k] = np.array([s.accel_ned_mps2[:2] for s in states])
        lat[k] = [dyn.lateral_accel_mps2(s) for s in states]
        meas = P.copy()
        for i, v in enumerate(sc.vehicles):
            if v.noise.gps_sigma_m > 0:
                meas[i] = dyn.measured_position_ned_m(states[i], gps[i], v.noise)[:2]
        seen = links.seen(t, meas, V)
        if anchored:
            ref0 = anchor_offset(seen, st.active_targets_m, ())
            cfg = replace(cfg, ref_origin_m=(float(ref0[0]), float(ref0[1])), ref_t_s=t)
        while pending and pending[0].t_s <= t + 1e-9:
            ev = pending.pop(0)
            rel = g.relative_positions(cfg, seen, t)
            fc = core_forecast(rel, ev.targets_m, sc.params)
            out = g.new_configuration(st, cfg, seen, t, ev.targets_m)
            st = out.state
            infeasible = ""
            for name, data in out.events:
                gev.append((t, name, data))
                if name == "infeasible":
                    infeasible = str(data.get("reason", "infeasible"))
            res_events.append(EventRecord(t, ev.label, ev.targets_m.copy(), rel, fc.collisions,
                                          st.plan if alg is Algorithm.FCFCA else None, infeasible))
        if k == T - 1:
            phase[k] = PHASES.index(st.phase)
            tg[k], act[k] = st.targets_m, st.active_targets_m
            cmd[k] = cmd[k - 1] if k else V
            break
        out = g.step(st, cfg, seen, t, dt)
        st = out.state
        for name, data in out.events:
            gev.append((t, name, data))
        phase[k] = PHASES.index(st.phase)
        tg[k], act[k] = st.targets_m, st.active_targets_m
        c = out.velocity_cmd_mps
        cmd[k] = c
        lost = links.command_lost(t)
        dropped = links.dropped(t)
        for i in range(n):
            if dropped[i]:
                command = hold
            elif lost[i]:
                command = last_cmd[i]
            else:
                command = dyn.Command.goto(vel_ned_mps=(float(c[i, 0]), float(c[i, 1]), 0.0))
                last_cmd[i] = command
            states[i] = dyn.step(states[i], command, dt, air[i], sc.vehicles[i].limits, sc.vehicles[i].noise)
    # rel_m: relative to the file's reference (cruise_velocity * t), anchored or not
    ref = np.asarray(sc.cruise_velocity_mps)[None, None, :] * t_arr[:, None, None]
    return RunResult(sc, alg, seed, t_arr, pos, pos - ref, vel, acc, lat, cmd, phase, tg, act,
                     res_events, gev, _time.perf_counter() - wall0)
