"""Re-forecast in flight: the rest of the agreed plan, checked from where the formation is.

The plan is made once, from the positions at the event, and keeps d_s + margin on
the straight relative legs of model (9). Position-holding deviation moves the
vehicles off those legs; path tracking (:func:`fcfca_uav.core.guidance.path_tracking`)
pulls them back, but only as fast as the acceleration limits allow, and a deviation
that persists through a pair's closest approach eats the margin (with 2x and 3x the
six-missile scenario's deviation, 5 of 28 and 13 of 26 runs breached d_s).

:func:`remaining_legs` forecasts, from relative positions, the legs the guidance
will really fly from here: the present leg from x to the point where the
formation-wide switch will happen (the same rule as the guidance: the common
fraction λ = min(1, ρ_e / ρ) of the present errors), then every later stage and the
final slots, switching by the rule of :func:`coordination.evaluate_stages`, and names
the pairs whose closing legs come within a required clearance.

:class:`DeviationEstimate` measures what the vehicles really do: each one's offset
from where the guidance wants it (:func:`leg_deviation`), averaged over a window. The
guidance (:func:`fcfca_uav.core.guidance.reforecast_step`) asks the rest of the plan,
from the points on the checked legs, to keep d_s plus the measured tail (4σ) of
every pair's relative deviation, and, from the measured positions, to keep d_s + the
margin − a trigger. The reaction is a corrected plan (:func:`corrected_plan`: the
same planner and exact check as any plan, the margin raised to cover the tail, the
immovable vehicles kept) or a formation-wide hold at the point of the leg already flown
where every pair has the most room above d_s + its tail (:func:`hold_point`). Everything here is pure and deterministic: the same measured
positions give the same verdict and the same plan.

Docs: docs/core.md "Re-forecast in flight" (including why a companion may not apply
a reaction from its own view alone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .coordination import SAME_TARGET_TOL_M, evaluate_stages
from .forecast import pairwise
from .geometry import opening, segment_min_distance
from .params import FormationParams
from .solver import Assignment, Plan, SolverKind, plan as make_plan
from .coordination import CheckMode

#: A forecast minimum must lie this far (m) below the pair's present distance to count.
CLOSING_TOL_M = 1.0


@dataclass(frozen=True)
class Remaining:
    """The forecast of the rest of a plan from the measured positions.

    ``clearance_m`` (n, n): per pair, the exact minimum distance over the remaining
    legs on which the pair closes (legs that only open the distance are left out, as
    the plan's check leaves them out); inf where every remaining leg opens.
    ``required_m`` (n, n) what the trigger asks for: d_s + margin − trigger.
    """

    clearance_m: np.ndarray
    required_m: np.ndarray
    distance_m: np.ndarray

    @property
    def shortfall_m(self) -> float:
        """How far the worst pair's forecast falls below d_s + margin (≤ 0: none)."""
        off = ~np.eye(len(self.clearance_m), dtype=bool)
        gap = (self.required_m - self.clearance_m)[off]
        return float(gap.max()) if gap.size else -math.inf

    @property
    def pairs(self) -> tuple[tuple[int, int], ...]:
        """Pairs forecast to come within the trigger (i < j), in index order, and
        brought closer by the rest of their path than they are now by more than
        ``CLOSING_TOL_M`` (a pair already at its closest, on a leg nearly tangent,
        gains nothing from a new plan: the check would keep it where it is)."""
        bad = np.triu((self.clearance_m < self.required_m)
                      & (self.clearance_m < self.distance_m - CLOSING_TOL_M), 1)
        return tuple((int(i), int(j)) for i, j in np.argwhere(bad))

    @property
    def triggered(self) -> bool:
        return bool(self.pairs)

    @property
    def worst_m(self) -> float:
        off = ~np.eye(len(self.clearance_m), dtype=bool)
        return float(self.clearance_m[off].min()) if off.any() else math.inf


def _closing_clearance(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Per pair, the minimum distance of the leg start → end, inf where the leg opens."""
    d = segment_min_distance(start, end)
    return np.where(opening(start, end), np.inf, d)


def remaining_legs(x: np.ndarray, active_m: np.ndarray, later_stages_m, targets_m: np.ndarray,
                   params: FormationParams, restore_ratio: float, switch_pending: bool,
                   trigger_m: float, required_m: np.ndarray | None = None) -> Remaining:
    """Forecast the rest of the flight from relative positions ``x`` ((n, 2), m).

    ``active_m`` (n, 2) is the configuration the formation flies to now (a stage or the
    slots); ``later_stages_m`` the stages after it (absolute, in order) and
    ``targets_m`` the final slots. ``switch_pending`` says that the present leg ends
    in a formation-wide switch (TRANSITION); it happens, as the guidance does it, when
    the progress ratio ρ over the pairs whose target changes falls to
    ``restore_ratio`` (ρ_e), that is at the fraction λ = min(1, ρ_e / ρ) of the
    present errors. Without a pending switch (RESTORATION) the one leg x → slots
    remains.
    ``required_m`` ((n, n), m), when given, replaces d_s + margin − trigger as the
    clearance a pair must keep (the tail test of :func:`fcfca_uav.core.guidance.reforecast_step`).
    """
    x = np.asarray(x, float)
    a = np.asarray(active_m, float)
    tgt = np.asarray(targets_m, float)
    q = pairwise(x)
    req = (params.clearance_required_m - float(trigger_m) if required_m is None
           else np.asarray(required_m, float))
    if not switch_pending:
        return Remaining(_closing_clearance(q, pairwise(tgt)), req, np.linalg.norm(q, axis=-1))
    later = [np.asarray(s, float) for s in later_stages_m]
    nxt = later[0] if later else tgt
    ap = pairwise(a)
    moved = np.linalg.norm(ap - pairwise(nxt), axis=-1) > SAME_TARGET_TOL_M
    r = params.formed_radius_m
    if moved.any():
        e = np.linalg.norm(ap - q, axis=-1)
        rho = float(np.max(np.where(moved, e / np.where(r > 0, r, 1e-12), 0.0)))
        lam = min(1.0, float(restore_ratio) / rho) if rho > 0 else 1.0
    else:
        lam = 1.0
    reach = a - lam * (a - x)                   # common fraction: the switch point, per vehicle
    first = _closing_clearance(q, pairwise(reach))
    rest = evaluate_stages(reach, later, tgt, params)
    # legs accepted by the check because they open are not forecast collisions
    starts = [pairwise(reach)] + [rest.switch_m[s] for s in range(len(rest.fractions))]
    ends = [rest.switch_m[s] for s in range(len(rest.fractions))] + [pairwise(tgt)]
    clear = first
    for s, (st, en) in enumerate(zip(starts, ends)):
        clear = np.minimum(clear, np.where(opening(st, en), np.inf, rest.leg_clearance_m[s]))
    return Remaining(clear, req, np.linalg.norm(q, axis=-1))


def leg_deviation(active_m: np.ndarray, leg_origin_m: np.ndarray | None, x: np.ndarray) -> np.ndarray:
    """Every vehicle's deviation (n, 2) from where the guidance wants it, formation-centred.

    On a leg (``leg_origin_m`` given): x_i minus its point on the straight leg
    x0_i → a_i at the formation's common progress, the same projection the path
    tracking pulls back to (:func:`fcfca_uav.core.guidance.path_tracking`). Without a
    leg (FORMED): x_i − a_i. The formation-wide mean is removed in both cases (a
    common translation changes no relative position)."""
    a = np.asarray(active_m, float)
    x = np.asarray(x, float)
    err = a - x
    err = err - err.mean(axis=0, keepdims=True)
    if leg_origin_m is None:
        return -err
    span = a - np.asarray(leg_origin_m, float)
    span = span - span.mean(axis=0, keepdims=True)
    den = float(np.einsum("ij,ij->", span, span))
    f = min(max(float(np.einsum("ij,ij->", err, span)) / den, 0.0), 1.0) if den > 0 else 0.0
    return f * span - err


@dataclass(frozen=True)
class DeviationEstimate:
    """The measured position-holding deviation: per vehicle, an exponentially weighted
    mean of ‖δ_i‖² (m², both axes) over a window of ``window_s``, with its weight
    (1 − e^(−t/window): the estimate is unbiased from the first period on).

    Why measured, not taken from σ_i: the planning margin is a number in a file, the
    deviation is what the vehicles do (wind, autopilot, navigation); the re-forecast
    compares the plan's margin with the tail of what it measures."""

    mean_sq_m2: np.ndarray
    weight: float = 0.0

    @staticmethod
    def empty(n: int) -> "DeviationEstimate":
        return DeviationEstimate(np.zeros(n), 0.0)

    def update(self, dev_m: np.ndarray, dt_s: float, window_s: float) -> "DeviationEstimate":
        a = 1.0 - math.exp(-float(dt_s) / float(window_s))
        sq = np.einsum("ij,ij->i", dev_m, dev_m)
        return DeviationEstimate(self.mean_sq_m2 + a * (sq - self.mean_sq_m2), self.weight + a * (1.0 - self.weight))

    def pair_sigma_m(self) -> np.ndarray:
        """(n, n) the per-axis standard deviation of every pair's relative deviation,
        √((m_i + m_j) / 2) with m the bias-corrected mean squares (0 before any sample)."""
        if self.weight <= 0:
            return np.zeros((len(self.mean_sq_m2),) * 2)
        m = self.mean_sq_m2 / self.weight
        return np.sqrt(0.5 * (m[:, None] + m[None, :]))


#: Points of the leg already flown that :func:`hold_point` compares (both ends included).
HOLD_SEARCH_POINTS = 33


@dataclass(frozen=True)
class HoldPoint:
    """Where a re-forecast hold keeps the formation (:func:`hold_point`).

    ``point_m`` (n, 2) the hold targets (relative positions, the mean of the measured
    positions kept: holding translates nothing); ``fraction`` the leg's remaining
    fraction there (1: the leg's origin; the present progress or more);
    ``slack_m`` min over pairs of d_ij − (d_s_ij + tail_ij) there (≥ 0: every pair keeps
    d_s plus its measured tail); ``worst_pair`` the pair that sets it."""

    point_m: np.ndarray
    fraction: float
    slack_m: float
    worst_pair: tuple[int, int]

    @property
    def safe(self) -> bool:
        return self.slack_m >= 0.0


def hold_slack(point_m: np.ndarray, required_m: np.ndarray) -> tuple[float, tuple[int, int]]:
    """min over pairs i < j of ‖p_i − p_j‖ − required_ij, and the pair that sets it."""
    d = np.linalg.norm(pairwise(np.asarray(point_m, float)), axis=-1) - np.asarray(required_m, float)
    iu = np.triu_indices(len(d), 1)
    if not len(iu[0]):
        return math.inf, (0, 0)
    k = int(np.argmin(d[iu]))
    return float(d[iu][k]), (int(iu[0][k]), int(iu[1][k]))


def hold_point(active_m: np.ndarray, leg_origin_m: np.ndarray | None, x: np.ndarray,
               required_m: np.ndarray) -> HoldPoint:
    """The hold point on the leg already flown that leaves every pair the most room
    above ``required_m`` ((n, n): d_s_ij + the measured tail), on the way there and at it.

    The leg is the straight relative path the check covered, x0 → a at the formation's
    common progress (:func:`leg_deviation`): the points p(f) = a − f (a − x0), f from the
    present progress f0 back to 1 (the origin), every one a relative configuration the
    formation has flown through under the plan's check. Holding at the present point
    ("stop where you are") leaves a pair that the present leg has brought close at that
    distance for as long as the hold lasts, with the deviation working on it (measured,
    six-missile swap at 3x deviation, seed 150: held at 887 m with a 246 m tail,
    d_s + tail 896 m; v2-v5 came to 643.9 m in the hold).

    A candidate p(f) is worth min over pairs of (its distance there, and on the way
    there the exact minimum distance of the relative segment p(f0) → p(f),
    :func:`geometry.segment_min_distance`, for the pairs that segment brings closer) −
    required: under the common scale the way back is that straight segment, and a pair
    that has already passed its closest approach on this leg passes it again on the way
    back (a pair the way back only opens is where it is now, and gains).
    The point chosen has the largest worth on :data:`HOLD_SEARCH_POINTS` points (the
    nearest to the present one where worths tie within 1 m); ``slack_m`` is its worth.
    Without a leg (``leg_origin_m`` None) the present point is the only candidate."""
    a = np.asarray(active_m, float)
    x = np.asarray(x, float)
    req = np.asarray(required_m, float)
    xm = x.mean(axis=0, keepdims=True)
    ac = a - a.mean(axis=0, keepdims=True)
    err = ac - (x - xm)
    # without a leg, the leg x → a: its present progress is its origin, the only candidate
    span = a - np.asarray(x if leg_origin_m is None else leg_origin_m, float)
    span = span - span.mean(axis=0, keepdims=True)
    den = float(np.einsum("ij,ij->", span, span))
    f0 = min(max(float(np.einsum("ij,ij->", err, span)) / den, 0.0), 1.0) if den > 0 else 0.0
    fracs = np.linspace(f0, 1.0, HOLD_SEARCH_POINTS) if den > 0 and f0 < 1.0 else np.array([f0])
    here = pairwise(xm + ac - f0 * span)
    iu = np.triu_indices(len(a), 1)
    best = None
    worths = []
    for f in fracs:                      # ascending f: from the present point back to the origin
        pt = xm + ac - f * span
        end = pairwise(pt)
        way = np.where(opening(here, end), np.inf, segment_min_distance(here, end))
        gap = (np.minimum(way, np.linalg.norm(end, axis=-1)) - req)[iu]
        k = int(np.argmin(gap)) if gap.size else 0
        worths.append((float(gap[k]) if gap.size else math.inf, pt, float(f),
                       (int(iu[0][k]), int(iu[1][k])) if gap.size else (0, 0)))
    top = max(w for w, *_ in worths)
    best = next(w for w in worths if w[0] >= top - CLOSING_TOL_M)
    return HoldPoint(best[1], best[2], best[0], best[3])


def corrected_plan(x: np.ndarray, targets_m: np.ndarray, params: FormationParams, extra_margin_m: float,
                   *, mode: CheckMode, solver: SolverKind, speed_mps: float | None,
                   immovable=()) -> Plan:
    """A new plan from relative positions ``x`` to the same final slots, with the
    planning margin raised by ``extra_margin_m`` (slots kept: the assignment was made
    at the event). The planner and its exact check are the ones every plan goes
    through; an infeasible result is returned, not flown. ``immovable``: the vehicles
    the plan at the event was told may not move (lost, or not under formation
    control); the corrected plan keeps them where they are, as that plan did."""
    p = replace(params, margin_m=params.margin_m + max(0.0, float(extra_margin_m)))
    return make_plan(x, targets_m, p, mode=mode, solver=solver, assignment=Assignment.FIXED,
                     speed_mps=speed_mps, immovable=tuple(immovable))

