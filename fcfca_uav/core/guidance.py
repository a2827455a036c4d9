"""The guidance step: formation configuration control with FCFCA, and the baseline.

One pure function, :func:`step`, serves the companion daemon, the in-process
simulation and replay. Time is passed in; nothing here reads a clock.

Frames and units. Positions are [north, east] metres in the formation's shared
horizontal frame. The formation reference point moves at the constant cruise
velocity ``ref_velocity_mps`` (a fixed-wing formation cannot stop): at time t it is
``ref_origin_m + ref_velocity_mps * (t − ref_t_s)``. Slot targets c_i are relative to
that point, and x_i = q_i − r(t) is a vehicle's position relative to it.

Control law (the paper's model (9) made a command): vehicle i is commanded the
horizontal velocity

    v_i = v_ref + β · k_qp · (a_i − x_i)

with a_i its active target (c_i + Δc_i during transition, c_i otherwise) and β ∈ [0, 1]
**one common scale for the whole formation**. A common β keeps every relative
velocity parallel to c'_ij − q_ij, so every relative path is the straight line that
the forecast and the transition check reasoned about ("what is checked is what is
flown"). Saturating vehicles one by one bends the relative paths (a vehicle far
from its slot and one near it then fly at the same speed); that literal form is
kept as ``scaling="independent"`` for comparison only.

β is the largest value that keeps every vehicle inside its speed envelope
[v_min, v_max], keeps the natural deceleration of the exponential approach
(β² k_qp ‖w_i‖) within its acceleration limit, and rises no faster than the
acceleration limit allows. During transition it also follows a braking envelope so
that the formation arrives at the restoration point (λ = λ_r) with the relative
motion nearly stopped; the targets then switch and β rises again from zero. That is
the velocity trough the paper's Fig. 12(b) shows at the restoration command, and it
keeps the corner of each relative path where the check put it.

Phases (one per formation; every vehicle reports it): FORMED → FORECAST →
TRANSITION → RESTORATION → FORMED, as a table (:data:`PHASE_TRANSITIONS`); a new
target configuration may arrive in any phase and re-enters FORECAST.

Baseline (the paper's "traditional" control): v_i = v_ref + sat_i(k_qp (c_i − x_i))
plus Reynolds separation k_sep (d_s − d_ij) (x_i − x_j)/d_ij for every neighbour
inside d_s, each vehicle saturated on its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from .errors import FcfcaError, ParameterError
from .forecast import pairwise
from .params import FormationParams
from .solver import Assignment, Plan, PlanStatus, SolverKind, plan as make_plan
from .coordination import CheckMode, SAME_TARGET_TOL_M, evaluate_stages, restoration_ratio
from .reforecast import (CLOSING_TOL_M, DeviationEstimate, corrected_plan, hold_point, hold_slack, leg_deviation,
                         remaining_legs)


class Phase(str, Enum):
    FORMED = "formed"
    FORECAST = "forecast"
    TRANSITION = "transition"
    RESTORATION = "restoration"


#: The only allowed phase changes; anything else is a bug and raises.
PHASE_TRANSITIONS: dict[Phase, frozenset[Phase]] = {
    Phase.FORMED: frozenset({Phase.FORECAST}),
    Phase.FORECAST: frozenset({Phase.TRANSITION, Phase.RESTORATION, Phase.FORMED}),
    Phase.TRANSITION: frozenset({Phase.TRANSITION, Phase.RESTORATION, Phase.FORECAST}),  # T->T: next stage
    Phase.RESTORATION: frozenset({Phase.FORMED, Phase.FORECAST, Phase.TRANSITION}),  # R->T: corrected plan
}


class PhaseError(FcfcaError):
    """An impossible phase change was requested."""


def _advance(current: Phase, new: Phase) -> Phase:
    if new not in PHASE_TRANSITIONS[current]:
        raise PhaseError(f"phase change {current.value} -> {new.value} is not allowed")
    return new


class Algorithm(str, Enum):
    FCFCA = "fcfca"
    BASELINE = "baseline"


class Scaling(str, Enum):
    COMMON = "common"
    INDEPENDENT = "independent"


class Avoidance(str, Enum):
    """The baseline's collision-avoidance rule; see :func:`separation`."""

    PRIORITY = "priority"
    STEER = "steer"


@dataclass(frozen=True)
class GuidanceConfig:
    """Everything the guidance step needs besides the state (frozen, validated).

    Per-vehicle limits are sequences of length n (speeds in m/s over ground,
    accelerations in m/s²). ``ref_velocity_mps`` is the formation cruise velocity
    [north, east]; its speed must lie inside every vehicle's envelope.
    """

    params: FormationParams
    max_speed_mps: tuple[float, ...]
    min_speed_mps: tuple[float, ...]
    max_accel_mps2: tuple[float, ...]
    ref_velocity_mps: tuple[float, float] = (0.0, 0.0)
    ref_origin_m: tuple[float, float] = (0.0, 0.0)
    ref_t_s: float = 0.0
    algorithm: Algorithm = Algorithm.FCFCA
    scaling: Scaling = Scaling.COMMON
    mode: CheckMode = CheckMode.SAFE
    solver: SolverKind = SolverKind.DEFAULT
    separation_gain: float = 1.0
    creep_periods: float = 2.0
    early_restoration: bool = True
    avoidance: Avoidance = Avoidance.PRIORITY
    track_gain_per_s: float | None = None
    assignment: Assignment = Assignment.FIXED
    reforecast: bool = False
    reforecast_trigger_m: float | None = None
    reforecast_max_extra_m: float | None = None
    reforecast_retry_s: float = 1.0
    reforecast_tail_sigmas: float = 4.0
    reforecast_hold_replan_s: float = 5.0
    reforecast_window_s: float = 60.0

    def __post_init__(self) -> None:
        n = self.params.n
        for key in ("max_speed_mps", "min_speed_mps", "max_accel_mps2"):
            v = tuple(float(x) for x in getattr(self, key))
            if len(v) != n:
                raise ParameterError(key, f"needs {n} values (one per vehicle), got {len(v)}")
            if not all(math.isfinite(x) and x >= 0 for x in v):
                raise ParameterError(key, "every value must be finite and >= 0")
            object.__setattr__(self, key, v)
        for i in range(n):
            if self.max_speed_mps[i] <= self.min_speed_mps[i]:
                raise ParameterError(f"vehicle[{i}].max_speed_mps", "must exceed min_speed_mps")
            if self.max_accel_mps2[i] <= 0:
                raise ParameterError(f"vehicle[{i}].max_accel_mps2", "must be > 0")
        ref = np.asarray(self.ref_velocity_mps, float)
        if ref.shape != (2,) or not np.all(np.isfinite(ref)):
            raise ParameterError("ref_velocity_mps", "must be two finite numbers [north, east]")
        speed = float(np.linalg.norm(ref))
        for i in range(n):
            if not self.min_speed_mps[i] <= speed <= self.max_speed_mps[i]:
                raise ParameterError(
                    f"vehicle[{i}].max_speed_mps",
                    f"formation cruise speed {speed:.3g} m/s is outside the vehicle's envelope "
                    f"[{self.min_speed_mps[i]}, {self.max_speed_mps[i]}] m/s")
        for key, kind in (("algorithm", Algorithm), ("scaling", Scaling), ("avoidance", Avoidance),
                          ("mode", CheckMode), ("solver", SolverKind), ("assignment", Assignment)):
            try:
                object.__setattr__(self, key, kind(getattr(self, key)))
            except ValueError:
                raise ParameterError(key, f"must be one of {', '.join(k.value for k in kind)}, "
                                     f"got {getattr(self, key)!r}") from None
        if self.track_gain_per_s is not None and not (math.isfinite(self.track_gain_per_s)
                                                      and self.track_gain_per_s >= 0):
            raise ParameterError("track_gain_per_s", f"must be finite and >= 0, got {self.track_gain_per_s}")
        if not isinstance(self.reforecast, bool):
            raise ParameterError("reforecast", f"must be true or false, got {self.reforecast!r}")
        for key in ("reforecast_trigger_m", "reforecast_max_extra_m"):
            v = getattr(self, key)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(key, f"must be finite and >= 0, got {v!r}")
        for key in ("reforecast_retry_s", "reforecast_tail_sigmas", "reforecast_window_s",
                    "reforecast_hold_replan_s"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(key, f"must be finite and > 0, got {v!r}")

    @property
    def track_gain(self) -> float:
        """k_t of the path tracking (:func:`path_tracking`), 1/s.

        Default: min(k_qp, √(a_min / (4 k_c σ_max))) — a deviation of the size of
        the formed band k_c σ is corrected with a quarter of the weakest vehicle's
        acceleration limit, and never faster than the formation's own gain."""
        if self.track_gain_per_s is not None:
            return float(self.track_gain_per_s)
        r = float(np.max(self.params.formed_radius_m))
        a = float(min(self.max_accel_mps2))
        return min(self.params.k_qp, math.sqrt(a / (4.0 * r))) if r > 0 else self.params.k_qp

    def trigger_m(self, margin_m: float) -> float:
        """How much of a plan's margin the re-forecast lets the *present* deviation eat
        before it reacts (m): ``reforecast_trigger_m``, by default the whole margin (the
        present deviation persisting would take a pair below d_s).

        Measured (docs/core.md "Re-forecast in flight"): reacting at half the margin
        braked the paper's own run for nothing (forecast 686 m) and formed it in 68.5 s
        instead of 56.1 s; the deviation is judged instead by its measured tail
        (:func:`deviation_tail_m`), which leaves the paper's run untouched."""
        if self.reforecast_trigger_m is not None:
            return float(self.reforecast_trigger_m)
        return float(margin_m)

    @property
    def max_extra_margin_m(self) -> float:
        """The most a corrected plan may add to the planning margin (m):
        ``reforecast_max_extra_m``, by default the widest formed band max k_c σ_ij."""
        if self.reforecast_max_extra_m is not None:
            return float(self.reforecast_max_extra_m)
        return float(np.max(self.params.formed_radius_m))

    def reference_m(self, t_s: float) -> np.ndarray:
        """Position of the formation reference point at ``t_s``, [north, east] m."""
        return np.asarray(self.ref_origin_m) + np.asarray(self.ref_velocity_mps) * (t_s - self.ref_t_s)


@dataclass(frozen=True)
class GuidanceState:
    """Formation-wide guidance state; identical on every companion that saw the same inputs."""

    phase: Phase
    targets_m: np.ndarray                # (n, 2) final slots c_i, relative to the reference
    transition_m: np.ndarray             # (n, 2) Δc_i
    scale: float = 0.0                   # β
    epoch: int = 0                       # increments with every new target configuration
    plan: Plan | None = field(default=None, compare=False)
    restore_ratio: float = 1.0           # ρ_e: restore when the progress ratio ρ ≤ ρ_e
    leg_origin_m: np.ndarray | None = field(default=None, compare=False)   # (n, 2) x where the leg began
    stages_m: tuple[np.ndarray, ...] = field(default=(), compare=False)    # intermediate targets T_1..T_m
    stage: int = 0                       # index into stages_m of the stage flown (TRANSITION)
    extra_margin_m: float = 0.0          # margin a corrected plan added (re-forecast)
    corrections: int = 0                 # corrected plans flown since the event
    replan_after_s: float = -math.inf    # no further corrected plan before then (one per retry_s)
    brake_until_s: float = -math.inf     # re-forecast: relative motion stopping until then
    holds: int = 0                       # re-forecast: holds ordered since the event (no plan covered the tail)
    hold_m: np.ndarray | None = field(default=None, compare=False)   # re-forecast: (n, 2) where the hold keeps x
    hold_replan_s: float = -math.inf     # re-forecast: while held, no planner call before then
    deviation: DeviationEstimate | None = field(default=None, compare=False)  # re-forecast: measured deviation
    immovable: tuple[int, ...] = ()      # vehicles the plan may not move (new_configuration's immovable)

    @property
    def active_targets_m(self) -> np.ndarray:
        if self.phase is Phase.TRANSITION:
            return self.targets_m + self.transition_m
        return self.targets_m

    @property
    def next_targets_m(self) -> np.ndarray:
        """What the formation switches to after the present leg: the next stage, or the slots."""
        if self.phase is Phase.TRANSITION and self.stage + 1 < len(self.stages_m):
            return np.asarray(self.stages_m[self.stage + 1], float)
        return self.targets_m


@dataclass(frozen=True)
class StepOutput:
    """What one step produces: per-vehicle velocity commands and the events it raised."""

    state: GuidanceState
    velocity_cmd_mps: np.ndarray | None  # (n, 2) [north, east] over ground; None: no command
    events: tuple[tuple[str, dict], ...] = ()


def initial_state(targets_m) -> GuidanceState:
    """A formation holding the slots ``targets_m`` ((n, 2), relative to the reference)."""
    t = np.array(targets_m, dtype=float)
    return GuidanceState(Phase.FORMED, t, np.zeros_like(t))


def relative_positions(config: GuidanceConfig, positions_m, t_s: float) -> np.ndarray:
    """x_i = q_i − r(t): positions relative to the moving formation reference."""
    return np.asarray(positions_m, float) - config.reference_m(t_s)[None]


def new_configuration(state: GuidanceState, config: GuidanceConfig, positions_m, t_s: float,
                      targets_m, *, immovable=()) -> StepOutput:
    """A new target configuration arrives: forecast, coordinate, and start flying.

    For FCFCA an infeasible plan is reported and **not flown**: the formation goes on
    with what it was doing (its previous slots, or the checked plan it was flying).
    The baseline simply takes the new slots. The returned ``velocity_cmd_mps`` is
    None here: the next :func:`step` computes the commands.

    ``immovable``: indices of vehicles that may not move (lost, or not under formation
    control), whose targets are their positions: the planner never moves them
    (:func:`fcfca_uav.core.solver.plan`). Default none.
    """
    x = relative_positions(config, positions_m, t_s)
    tgt = np.array(targets_m, dtype=float)
    config.params.check_targets(tgt)
    epoch = state.epoch + 1
    phase = _advance(state.phase, Phase.FORECAST)
    zero = np.zeros_like(tgt)
    if config.algorithm is Algorithm.BASELINE:
        st = GuidanceState(_advance(phase, Phase.RESTORATION), tgt, zero, 0.0, epoch)
        return StepOutput(st, None, (("configuration", {"epoch": epoch}),))
    p = make_plan(x, tgt, config.params, mode=config.mode, solver=config.solver,
                  assignment=config.assignment, speed_mps=_relative_speed(config), immovable=immovable)
    events = [("forecast", {"epoch": epoch, "collisions": [list(c) for c in p.forecast.collisions]})]
    if p.status is PlanStatus.INFEASIBLE:
        events.append(("infeasible", {"epoch": epoch, "reason": p.reason}))
        # Refused, not flown: whatever the formation was doing (holding, or flying a
        # plan that was checked) goes on unchanged.
        st = replace(state, phase=_advance(phase, state.phase), epoch=epoch, plan=p)
        return StepOutput(st, None, tuple(events))
    tgt = np.array(p.targets_m, float) if p.targets_m is not None else tgt
    info = {"epoch": epoch, "transition_m": p.transition_m.tolist(), "group_cost_m": p.group_cost_m}
    if p.multi_stage:
        info["stages_m"] = [np.asarray(s).tolist() for s in p.stages_m]
        info["strategy"] = p.strategy.value
    if not np.array_equal(tgt, np.asarray(targets_m, float)):
        info["slots"] = list(p.slots)
    events.append(("plan", info))
    nxt = Phase.TRANSITION if p.needs_transition else Phase.RESTORATION
    st = flying_state(config, _advance(phase, nxt), x, tgt, p.transition_m, epoch, p,
                      stages_m=p.stages_m if p.multi_stage else ())
    # the re-forecast's measured deviation goes on; a corrected plan keeps the immovable ones
    st = replace(st, deviation=state.deviation, immovable=tuple(sorted({int(i) for i in immovable})))
    return StepOutput(st, None, tuple(events))


def _relative_speed(config: GuidanceConfig) -> float:
    """The speed a vehicle can move relative to the formation reference (for the
    planner's forming-time estimate): the weakest vehicle's margin to its envelope."""
    ref = float(np.linalg.norm(config.ref_velocity_mps))
    up = min(v - ref for v in config.max_speed_mps)
    down = min(ref - v for v in config.min_speed_mps) if ref > 0 else up
    return max(min(up, down) if down > 0 else up, 1e-3)


def flying_state(config: GuidanceConfig, phase: Phase, x, targets_m, transition_m, epoch: int,
                 plan: Plan | None = None, stages_m=(), stage: int = 0) -> GuidanceState:
    """The state that flies a checked plan from relative positions ``x``: its early
    restoration point (TRANSITION only) and the leg origin the path tracking holds.

    A plan in stages passes ``stages_m`` (the intermediate targets T_1..T_m) and the
    stage flown; ``transition_m`` is then T_stage − c. Early restoration applies
    to the last stage only (its restoration leg is the one
    :func:`coordination.restoration_ratio` checks); an intermediate stage switches
    at the formed point, where the exact check placed it."""
    stages = tuple(np.array(s, float) for s in stages_m)
    last = stage + 1 >= len(stages)
    ratio = (planned_restore_ratio(config, x, targets_m, transition_m)
             if phase is Phase.TRANSITION and last else 1.0)
    return GuidanceState(phase, np.array(targets_m, float), np.array(transition_m, float), 0.0, int(epoch),
                         plan, ratio, np.array(x, float), stages, int(stage))


def planned_restore_ratio(config: GuidanceConfig, x, targets_m, transition_m) -> float:
    """ρ_e for a plan flown from relative positions ``x``: the earliest restoration
    point that keeps the plan's guarantee (:func:`coordination.restoration_ratio`),
    or 1 (restore at the transition target) with ``early_restoration=False``."""
    if not config.early_restoration:
        return 1.0
    return restoration_ratio(x, targets_m, transition_m, config.params, config.mode)


def _envelope_scale(v: np.ndarray, w: np.ndarray, vmin: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Per vehicle, the largest α ∈ [0, 1] with vmin ≤ ‖v + α' w‖ ≤ vmax for all α' ∈ [0, α]."""
    ww = np.einsum("ij,ij->i", w, w)
    vw = np.einsum("j,ij->i", v, w)
    vv = float(v @ v)
    alpha = np.ones(len(w))
    nz = ww > 0
    disc_u = vw ** 2 - ww * (vv - vmax ** 2)
    au = np.where(nz, (-vw + np.sqrt(np.maximum(disc_u, 0.0))) / np.where(nz, ww, 1.0), np.inf)
    alpha = np.minimum(alpha, au)
    disc_l = vw ** 2 - ww * (vv - vmin ** 2)
    hits_low = nz & (vw < 0) & (disc_l >= 0) & (vmin > 0)
    al = np.where(hits_low, (-vw - np.sqrt(np.maximum(disc_l, 0.0))) / np.where(nz, ww, 1.0), np.inf)
    alpha = np.minimum(alpha, al)
    return np.clip(alpha, 0.0, 1.0)


def _moved_pairs(state: GuidanceState) -> np.ndarray:
    """Pairs whose relative target changes at the coming switch (the next stage or the slots)."""
    dp = pairwise(state.targets_m + state.transition_m) - pairwise(state.next_targets_m)
    return np.linalg.norm(dp, axis=-1) > SAME_TARGET_TOL_M


def transition_progress(state: GuidanceState, config: GuidanceConfig, x: np.ndarray) -> float:
    """ρ = max over pairs whose target moved of ‖c'_ij − x_ij‖ / (k_c σ_ij); ≤ 1 means restore."""
    moved = _moved_pairs(state)
    if not moved.any():
        return 0.0
    e = np.linalg.norm(pairwise(state.targets_m + state.transition_m) - pairwise(x), axis=-1)
    r = config.params.formed_radius_m
    ratio = np.where(moved, e / np.where(r > 0, r, 1e-12), 0.0)
    return float(ratio.max())


def formed(state: GuidanceState, config: GuidanceConfig, x: np.ndarray) -> bool:
    """Eq. (5) for every pair: ‖c_ij − x_ij‖ ≤ k_c σ_ij."""
    e = np.linalg.norm(pairwise(state.targets_m) - pairwise(x), axis=-1)
    r = config.params.formed_radius_m
    off = ~np.eye(len(x), dtype=bool)
    return bool(np.all(e[off] <= r[off]))


def step(state: GuidanceState, config: GuidanceConfig, positions_m, t_s: float,
         dt_s: float) -> StepOutput:
    """One guidance period: velocity commands for every vehicle and the next state.

    ``positions_m`` is (n, 2) [north, east] metres in the shared frame at ``t_s``;
    ``dt_s`` is the period until the next call (it bounds how fast β may rise).
    """
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ParameterError("dt_s", f"must be finite and > 0, got {dt_s}")
    pos = np.asarray(positions_m, float)
    n = config.params.n
    if pos.shape != (n, 2) or not np.all(np.isfinite(pos)):
        raise ParameterError("positions_m", f"need {n} finite [north, east] positions")
    x = relative_positions(config, pos, t_s)
    if config.algorithm is Algorithm.BASELINE:
        return _baseline_step(state, config, x)
    events: list[tuple[str, dict]] = []
    k = config.params.k_qp
    vref = np.asarray(config.ref_velocity_mps, float)
    vmin = np.asarray(config.min_speed_mps)
    vmax = np.asarray(config.max_speed_mps)
    amax = np.asarray(config.max_accel_mps2)

    if state.phase in (Phase.TRANSITION, Phase.RESTORATION) and state.leg_origin_m is None:
        # a leg whose origin was not given (a switch made outside this function, e.g. a
        # companion following a peer's restoration) begins where the formation is now
        state = replace(state, leg_origin_m=x.copy())
    rho = transition_progress(state, config, x) if state.phase is Phase.TRANSITION else 0.0
    if state.hold_m is not None and t_s < state.brake_until_s:
        rho = math.inf             # a re-forecast hold: no switch until it ends
    if (state.phase is Phase.TRANSITION and rho <= state.restore_ratio
            and state.stage + 1 < len(state.stages_m)):
        # A stage switch, formation-wide, only when the rest of the plan passes the
        # exact check from where the formation is; otherwise it keeps converging on
        # this stage (the planner checked the rest from the stage formed exactly).
        rest = state.stages_m[state.stage + 1:]
        if evaluate_stages(x, rest, state.targets_m, config.params).all_ok:
            nxt = state.stage + 1
            _advance(state.phase, Phase.TRANSITION)
            state = replace(flying_state(config, Phase.TRANSITION, x, state.targets_m,
                                         state.stages_m[nxt] - state.targets_m, state.epoch, state.plan,
                                         state.stages_m, nxt), scale=0.0, deviation=state.deviation,
                            extra_margin_m=state.extra_margin_m, corrections=state.corrections,
                            holds=state.holds, immovable=state.immovable)
            events.append(("stage", {"epoch": state.epoch, "stage": nxt, "t_s": t_s}))
            rho = transition_progress(state, config, x)
    elif state.phase is Phase.TRANSITION and rho <= state.restore_ratio:
        state = replace(state, phase=_advance(state.phase, Phase.RESTORATION), scale=0.0,
                        leg_origin_m=x.copy())
        events.append(("restore", {"epoch": state.epoch, "t_s": t_s}))
    if state.phase is Phase.RESTORATION and formed(state, config, x):
        state = replace(state, phase=_advance(state.phase, Phase.FORMED))
        events.append(("formed", {"epoch": state.epoch, "t_s": t_s}))
    if config.reforecast:
        state = measure_deviation(state, config, x, dt_s)
    if (config.reforecast and config.mode is CheckMode.SAFE
            and state.phase in (Phase.TRANSITION, Phase.RESTORATION)):
        state, more = reforecast_step(state, config, x, t_s, dt_s)
        events.extend(more)
    braking = state.phase is not Phase.FORMED and t_s < state.brake_until_s
    holding = braking and state.hold_m is not None
    if state.hold_m is not None and not holding:
        state = replace(state, hold_m=None)                   # the hold is over

    # unscaled corrections; a re-forecast hold keeps the formation at its points on the legs
    # with the formed law (stiffer than the path tracking: √(a / 2‖e‖) against √(a / 4 k_c σ))
    w = k * ((state.hold_m if holding else state.active_targets_m) - x)
    wn = np.linalg.norm(w, axis=1)
    alpha = _envelope_scale(vref, w, vmin, vmax)
    if config.scaling is Scaling.INDEPENDENT:
        cmd = vref[None] + alpha[:, None] * w
        return StepOutput(replace(state, scale=float(alpha.min())), cmd, tuple(events))

    wmax = float(wn.max())
    beta_target = float(alpha.min())
    if wmax > 0:
        # Half of each vehicle's acceleration limit goes to the exponential approach
        # (β² k ‖w‖), half to changes of β (β' ‖w‖), so their sum stays within it.
        half = 0.5 * amax
        beta_target = min(beta_target, float(np.min(np.sqrt(half / (k * np.maximum(wn, 1e-12))))))
        rate = float(np.min(half / np.maximum(wn, 1e-12)))
    else:
        rate = math.inf
    if state.phase is Phase.TRANSITION and not holding:
        log_to_go = math.log(rho / state.restore_ratio) if rho > state.restore_ratio else 0.0
        brake = math.sqrt(2.0 * rate * log_to_go / k) if math.isfinite(rate) else math.inf
        # Creep floor: near the restoration point the fastest vehicle still moves at
        # two periods' worth of its acceleration limit, so the switch (β back to 0)
        # is a velocity step the vehicles follow within two periods.
        creep = config.creep_periods * float(amax.min()) * dt_s / wmax if wmax > 0 else 0.0
        beta_target = min(beta_target, max(brake, creep))
    if braking and not holding:
        beta_target = 0.0          # re-forecast: the relative motion stops before a corrected plan
    beta = min(beta_target, state.scale + rate * dt_s, 1.0)
    cmd = vref[None] + beta * w
    if state.phase is not Phase.FORMED and state.leg_origin_m is not None and not holding:
        cmd = cmd + path_tracking(state.active_targets_m, state.leg_origin_m, x, config.track_gain,
                                  cmd, vmin, vmax)
    return StepOutput(replace(state, scale=beta), cmd, tuple(events))


def measure_deviation(state: GuidanceState, config: GuidanceConfig, x: np.ndarray,
                      dt_s: float) -> GuidanceState:
    """One period of the re-forecast's deviation measurement
    (:class:`reforecast.DeviationEstimate`): every vehicle's deviation from where the
    guidance wants it (its slot when FORMED, its point on the checked leg otherwise),
    averaged over ``reforecast_window_s``. Pure; runs in every phase, so that the
    estimate exists when a plan starts."""
    dev = state.deviation if state.deviation is not None else DeviationEstimate.empty(len(x))
    if state.hold_m is not None:           # held: the deviation from the hold point
        d = leg_deviation(state.hold_m, None, x)
    else:
        origin = None if state.phase is Phase.FORMED else state.leg_origin_m
        d = leg_deviation(state.active_targets_m, origin, x)
    return replace(state, deviation=dev.update(d, dt_s, config.reforecast_window_s))


def deviation_tail_m(state: GuidanceState, config: GuidanceConfig) -> np.ndarray:
    """(n, n) the measured tail of every pair's relative deviation:
    ``reforecast_tail_sigmas`` (4) times its measured per-axis standard deviation."""
    n = config.params.n
    if state.deviation is None:
        return np.zeros((n, n))
    return config.reforecast_tail_sigmas * state.deviation.pair_sigma_m()


def reforecast_step(state: GuidanceState, config: GuidanceConfig, x: np.ndarray,
                    t_s: float, dt_s: float) -> tuple[GuidanceState, list[tuple[str, dict]]]:
    """The re-forecast of one guidance period (docs/core.md "Re-forecast in flight").

    Two verdicts on the rest of the agreed plan (:func:`reforecast.remaining_legs`: the
    present leg to the formation-wide switch the guidance will make, every later
    stage, the slots):

    * **tail**: forecast from the points of the checked legs (the measured positions
      minus the measured deviation, where the path tracking brings the vehicles
      back), a pair that still closes must keep d_s plus the measured tail of its
      relative deviation (``reforecast_tail_sigmas`` σ_ij measured, see
      :func:`measure_deviation`). A plan whose margin is smaller than the tail of
      what the vehicles really do is not safe for them, however well it was checked.
    * **present**: forecast from the measured positions themselves (the present
      deviation persisting), a pair must keep d_s + M − trigger (M the margin of the
      plan flown; trigger the whole margin by default: the present deviation alone
      would take the pair below d_s).

    Reaction, at most one per ``reforecast_retry_s``: first brake the relative motion
    (event ``brake``), then, from rest, a corrected plan to the same slots (event
    ``replan``) with the margin raised to cover the tail (and twice what the present
    deviation took), at most ``max_extra_margin_m`` above the configured margin. When
    the tail is not covered by any plan, the formation **holds** (event ``hold``, with
    the formed law) at the point of the leg already flown where every pair has the most
    room above d_s + its tail, on the way there and at it (:func:`reforecast.hold_point`;
    ``info["safe"]``: every pair keeps d_s + its tail there), and tries again after
    ``reforecast_retry_s``; the hold ends when the verdict clears (event ``resume``) or
    a corrected plan is found. Only for the *present* verdict alone does the agreed
    plan go on without a corrected plan (event ``reforecast``). A corrected plan keeps
    the vehicles the plan at the event could not move (``GuidanceState.immovable``).
    Pure and deterministic; returns the (possibly new) state and its events."""
    if t_s < state.replan_after_s or t_s < state.brake_until_s:
        return state, []
    stopped = math.isfinite(state.brake_until_s)    # the braking (or hold) ordered earlier is over
    if stopped:
        state = replace(state, brake_until_s=-math.inf)
    p = config.params
    margin = p.margin_m + state.extra_margin_m
    trig = config.trigger_m(margin)
    flown = p if state.extra_margin_m == 0 else replace(p, margin_m=margin)
    transition = state.phase is Phase.TRANSITION
    later = state.stages_m[state.stage + 1:] if transition else ()
    rem = remaining_legs(x, state.active_targets_m, later, state.targets_m, flown, state.restore_ratio,
                         transition, trig)
    tail = deviation_tail_m(state, config)
    origin = state.leg_origin_m if state.leg_origin_m is not None else x
    on_leg = x - leg_deviation(state.active_targets_m, origin, x)
    nom = remaining_legs(on_leg, state.active_targets_m, later, state.targets_m, flown, state.restore_ratio,
                         transition, trig, required_m=p.d_s_ij_m + tail)
    if not (rem.triggered or nom.triggered):
        return state, ([("resume", {"epoch": state.epoch, "t_s": t_s})] if stopped else [])
    pairs = sorted(set(rem.pairs) | set(nom.pairs))
    off = ~np.eye(p.n, dtype=bool)
    tail_max = float(tail[off].max()) if off.any() else 0.0
    info = {"epoch": state.epoch, "t_s": t_s, "pairs": [list(pr) for pr in pairs],
            "clearance_m": rem.worst_m, "clearance_on_leg_m": nom.worst_m,
            "required_m": float(flown.clearance_required_m.max()), "tail_m": tail_max}
    if not stopped:
        # First stop the relative motion (β → 0: each vehicle brakes along the leg it
        # flies, which the forecast just checked), so that the corrected plan starts from
        # rest, as the planner's check assumes: a new plan from a moving formation can
        # send a vehicle the other way round a peer while it still carries the momentum
        # of the first plan. Braking time: the fastest commanded relative speed over
        # that vehicle's acceleration limit, plus two periods.
        w = config.params.k_qp * (state.active_targets_m - x)
        speed = state.scale * np.linalg.norm(w, axis=1)
        t_b = float(np.max(speed / np.asarray(config.max_accel_mps2))) + 2.0 * dt_s
        info["brake_s"] = t_b
        return replace(state, brake_until_s=t_s + t_b, scale=0.0), [("brake", info)]
    cap = config.max_extra_margin_m
    lost = rem.shortfall_m + trig if rem.triggered else 0.0     # what the present deviation took
    # the tail plus 1 m, so that the corrected plan's own legs do not trigger it again
    need = max(state.extra_margin_m + 2.0 * lost,
               tail_max + CLOSING_TOL_M - p.margin_m if nom.triggered else 0.0)
    tries = [min(cap, need)]
    if not nom.triggered and tries[0] > state.extra_margin_m:
        tries.append(state.extra_margin_m)     # the present deviation only: the plan's own margin will do
    covered = not nom.triggered or need <= cap
    pl = None
    if state.hold_m is not None and t_s < state.hold_replan_s:
        covered = False            # held: the verdict every retry_s, the planner every hold_replan_s
    if covered:
        for extra in tries:
            pl = corrected_plan(x, state.targets_m, p, extra, mode=config.mode, solver=config.solver,
                                speed_mps=_relative_speed(config), immovable=state.immovable)
            if pl.ok:
                break
    if pl is None or not pl.ok:
        info["reason"] = (pl.reason if pl is not None else
                          f"the measured tail {tail_max:.0f} m needs {need:.0f} m more margin, "
                          f"more than reforecast_max_extra_m {cap:.0f} m" if need > cap else
                          "held; the planner is asked again after reforecast_hold_replan_s")
        retry = t_s + config.reforecast_retry_s
        if nom.triggered:
            # No plan covers what the vehicles do: hold, at the point of the leg already
            # flown where every pair keeps the most room above d_s + its tail
            # (reforecast.hold_point; ``safe``: every pair keeps d_s + its tail there and
            # on the way there). While held, the hold point is looked for again with the
            # planner (every hold_replan_s) when the tail has grown past it.
            req = p.d_s_ij_m + tail
            held = state.hold_m is not None
            hold = state.hold_m
            if held:
                slack, pair = hold_slack(hold, req)
                if t_s >= state.hold_replan_s and slack < 0.0:
                    cand = hold_point(state.active_targets_m, state.leg_origin_m, x, req)
                    if cand.slack_m > slack + CLOSING_TOL_M:
                        hold, slack, pair = cand.point_m, cand.slack_m, cand.worst_pair
                        info["hold_moved"] = True
            else:
                hp = hold_point(state.active_targets_m, state.leg_origin_m, x, req)
                hold, slack, pair = hp.point_m, hp.slack_m, hp.worst_pair
                info["hold_fraction"] = hp.fraction
            info.update({"safe": bool(slack >= 0.0), "hold_slack_m": slack, "hold_pair": list(pair)})
            again = (state.hold_replan_s if held and t_s < state.hold_replan_s
                     else t_s + config.reforecast_hold_replan_s)
            return (replace(state, brake_until_s=retry, replan_after_s=retry, scale=state.scale if held else 0.0,
                            holds=state.holds + (0 if held else 1), hold_m=hold,
                            hold_replan_s=again), [("hold", info)])
        # the present deviation only, and no corrected plan: the agreed plan goes on
        # (holding was measured worse there: the trigger comes near the closest approach)
        return replace(state, replan_after_s=retry), [("reforecast", info)]
    raised = replace(config, params=replace(p, margin_m=p.margin_m + extra))
    nxt = Phase.TRANSITION if pl.needs_transition else Phase.RESTORATION
    phase = state.phase if (state.phase is Phase.RESTORATION and nxt is Phase.RESTORATION) \
        else _advance(state.phase, nxt)
    st = flying_state(raised, phase, x, state.targets_m, pl.transition_m, state.epoch, pl,
                      stages_m=pl.stages_m if pl.multi_stage else ())
    st = replace(st, extra_margin_m=float(extra), corrections=state.corrections + 1,
                 replan_after_s=t_s + config.reforecast_retry_s, deviation=state.deviation,
                 holds=state.holds, immovable=state.immovable)
    info.update({"extra_margin_m": float(extra), "strategy": pl.strategy.value,
                 "transition_m": pl.transition_m.tolist()})
    return st, [("replan", info)]


def path_tracking(a: np.ndarray, x0: np.ndarray, x: np.ndarray, gain: float, cmd: np.ndarray,
                  vmin: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Velocity corrections that pull every vehicle back onto the leg that was checked.

    Under the common scale β every vehicle's nominal path is the straight line from
    where the leg began (x0_i) to its active target a_i, all at one common progress
    f: x_i = a_i − f (a_i − x0_i). That is what the transition check proved safe.
    Target seeking alone does not return a displaced vehicle to that line: a
    deviation δ persists as a parallel shift that only shrinks with the remaining
    error, and during a long transition β is small (the acceleration limit), so a
    pair pushed toward each other by position-holding noise can cut inside d_s
    before the corner. Here f is the least-squares common progress of the
    measured positions and δ_i = x_i − (a_i − f (a_i − x0_i)), both computed with
    the formation-wide means removed (a common translation changes no relative
    path, and the result must not depend on the reference point), and the
    correction is −gain·δ_i, scaled down where it would leave a speed envelope.
    It is a decision of this project (docs/core.md "Path tracking"); gain 0 flies
    the plain law.
    """
    if gain <= 0:
        return np.zeros_like(x)
    # Everything in formation-centred coordinates (each array minus its mean over the
    # vehicles): the result does not depend on where the reference point is, which
    # the companion re-anchors every step at mean(q − a).
    span = a - x0
    span = span - span.mean(axis=0, keepdims=True)
    err = a - x
    err = err - err.mean(axis=0, keepdims=True)
    den = float(np.einsum("ij,ij->", span, span))
    if den <= 0:
        return np.zeros_like(x)
    f = min(max(float(np.einsum("ij,ij->", err, span)) / den, 0.0), 1.0)
    dev = f * span - err                       # x − (a − f·span), centred
    u = -gain * dev
    v = cmd + u
    sp = np.linalg.norm(v, axis=1)
    over = sp > vmax
    under = (sp < vmin) & (vmin > 0)
    scale = np.ones(len(x))
    for i in np.flatnonzero(over | under):
        # largest s ∈ [0, 1] with ‖cmd_i + s u_i‖ inside the envelope (bisection)
        lo, hi = 0.0, 1.0
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            m = float(np.linalg.norm(cmd[i] + mid * u[i]))
            if vmin[i] <= m <= vmax[i]:
                lo = mid
            else:
                hi = mid
        scale[i] = lo
    return u * scale[:, None]


def separation(x: np.ndarray, w: np.ndarray, d_s: np.ndarray, gain: float,
               avoidance: Avoidance | str = Avoidance.PRIORITY) -> np.ndarray:
    """Reynolds separation as a correction to the commands ``w`` ((n, 2)).

    The avoidance is reactive, as the paper describes the traditional control
    (Section II.C, Fig. 5): it acts only when the real-time distance d_ij is inside
    d_sij, and pushes i away from j along the line of sight at
    ``gain · (d_s − d_ij) + closing`` (closing: the part of i's command toward j).

    ``"priority"`` (default, the paper's baseline): while any neighbour is inside
    d_s, avoidance takes priority — i's configuration-control command is dropped and
    only the pushes are flown (Reynolds' prioritised acceleration allocation, with
    separation first). Configuration control resumes outside d_s. The result is the
    paper's "draw closely, draw separately, repeat until the lateral distance
    increases" (Fig. 5(a)–(c)).

    ``"steer"``: i keeps its command minus the part that closes on j, plus the push
    (neighbour by neighbour); the part of the command perpendicular to the line of
    sight stays, so a vehicle
    slides around its neighbour on the first contact. It is a stronger baseline
    than the paper's and is kept for comparison (docs/scenarios.md).

    Neighbours are taken in index order, so the result is deterministic.
    """
    avoidance = Avoidance(avoidance)
    n = len(x)
    out = np.zeros_like(w)
    for i in range(n):
        wi = w[i].copy()
        push = np.zeros(2)
        inside = False
        for j in range(n):
            if j == i:
                continue
            dv = x[j] - x[i]
            dist = float(np.hypot(dv[0], dv[1]))
            if dist > d_s[i, j]:
                continue
            inside = True
            u = dv / dist if dist > 0 else np.array([0.0, 1.0 if i < j else -1.0])
            if avoidance is Avoidance.PRIORITY:
                push = push - gain * (d_s[i, j] - dist) * u
                continue
            closing = float(wi @ u)
            if closing > 0:
                wi = wi - closing * u
            wi = wi - gain * (d_s[i, j] - dist) * u
        out[i] = (push if inside and avoidance is Avoidance.PRIORITY else wi) - w[i]
    return out


def _baseline_step(state: GuidanceState, config: GuidanceConfig, x: np.ndarray) -> StepOutput:
    """The paper's traditional control with Reynolds separation (each vehicle on its own)."""
    events: list[tuple[str, dict]] = []
    if state.phase is Phase.RESTORATION and formed(state, config, x):
        state = replace(state, phase=_advance(state.phase, Phase.FORMED))
        events.append(("formed", {"epoch": state.epoch}))
    p = config.params
    vref = np.asarray(config.ref_velocity_mps, float)
    w = p.k_qp * (state.targets_m - x)
    w = w + separation(x, w, p.d_s_ij_m, config.separation_gain * p.k_qp, config.avoidance)
    alpha = _envelope_scale(vref, w, np.asarray(config.min_speed_mps), np.asarray(config.max_speed_mps))
    cmd = vref[None] + alpha[:, None] * w
    return StepOutput(state, cmd, tuple(events))
