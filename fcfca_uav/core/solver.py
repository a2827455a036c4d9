"""Transition-vector solvers and the chain-effect cascade.

The planner minimises the group cost subject to the exact check
(:func:`fcfca_uav.core.coordination.evaluate`), coordinating forecast collisions one
by one as the paper does (FC25, then FC32' and FC62' that the detour disturbs), and
stops only when no pair is forecast to collide during transition or restoration.

Structure of the search (deterministic: same inputs, same plan, on every companion):

* The pair to coordinate is the failing pair with the smallest exact clearance
  (ties: lowest (i, j)). One of its vehicles, the *mover*, gets a transition vector;
  both vehicles of a coordinated pair are then fixed. A failing pair whose two
  vehicles are already fixed ends that branch as infeasible.
* For the pair (k, l) with mover k the unknown is δ = Δc_k − Δc_l. The pair's
  cost ‖c_kl − δ − q_kl‖ + ‖δ‖ is non-decreasing along every ray δ = r·u (its
  derivative in r is 1 + d/dr‖a − r u‖ ≥ 0), so on each ray the cheapest safe δ is
  the *first* safe radius. The default solver finds it on a fixed grid refined by
  bisection, on the two lateral rays (``lateral_only``) or on 72 rays refined by a
  golden-section search on the angle (free 2-D).
* A vehicle that may not move (``immovable``: lost, or not under formation control)
  is never a mover: the other vehicle of its pair moves, and a failing pair of two
  such vehicles ends the branch as infeasible, naming both (:func:`plan`).
* The first collision is branched over both movers and over each ray family's best
  ray (both sides); every branch is cascaded to the end and the cheapest complete
  plan wins. Ties keep the enumeration order (lower vehicle, right side first).

Solvers: ``"default"`` (above), ``"ga"`` (the paper's genetic algorithm, population
50, 20 generations, seeded), ``"grid"`` (a dense grid, the reference optimum for
benchmarks). All three share the cascade and the final exact check: no solver can
return a plan that fails it — such a search ends in :class:`PlanStatus.INFEASIBLE`.

When that cascade runs out, :func:`plan` backtracks over movers and sides and then
plans in stages (:mod:`fcfca_uav.core.staging`); see :func:`plan` and docs/core.md
"Beyond one transition". The cascade spends at most
``SolverOptions.max_pair_searches`` ray searches (a deterministic budget: every
companion stops at the same point).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np
from scipy.optimize import linear_sum_assignment

from . import staging
from .coordination import (CheckedPlan, CheckMode, CheckTables, Evaluation, PairChecker, PairCheckers,
                           StagedEvaluation, _point_ok, evaluate_stages, pair_cost)
from .errors import ParameterError
from .forecast import Forecast, ForecastMode, forecast, pairwise
from .params import FormationParams


#: How far (metres) an immovable vehicle's target may be from its position (:func:`plan`).
IMMOVABLE_TOL_M = 1e-3

#: Pair entries (n² per plan) the evaluations kept by one problem may hold (about
#: 40 bytes each): a few hundred plans of a small formation, eight of a large one.
_MEMO_ELEMENTS = 1_000_000

#: Formations up to this size check several movers' ray samples as one batch
#: (:class:`PairCheckers`); beyond it one call per mover costs little more, and the
#: batch's per-column constants would be (n − 1) × samples each.
_JOINT_MAX_N = 32


class PlanStatus(str, Enum):
    """Outcome of planning."""

    OK = "ok"
    INFEASIBLE = "infeasible"


class SolverKind(str, Enum):
    """Which transition-vector search to use."""

    DEFAULT = "default"
    GA = "ga"
    GRID = "grid"


class Assignment(str, Enum):
    """Who takes which slot: ``fixed`` keeps identities (the paper); ``free`` lets the
    planner choose (minimum sum of squared distances, before the forecast)."""

    FIXED = "fixed"
    FREE = "free"


class Strategy(str, Enum):
    """What produced a plan (see :func:`plan`)."""

    DIRECT = "direct"            # no collision forecast: straight to the slots
    CASCADE = "cascade"          # the paper's coordination and cascade
    BACKTRACKING = "backtracking"  # the cascade with backtracking over movers and sides
    ROTATION = "rotation"        # stages: the slots turned about the centroid
    BATCHES = "batches"          # stages: groups of vehicles move in turn
    LANES = "lanes"              # stages: expansion, lanes, contraction (the complete fallback)
    NONE = "none"                # infeasible


@dataclass(frozen=True)
class Coordination:
    """One coordinated pair: (i, j), the vehicle that moved, and its pair cost (metres)."""

    pair: tuple[int, int]
    mover: int
    cost_m: float


@dataclass(frozen=True)
class Plan:
    """A transition plan for the whole formation, or the reason there is none.

    ``transition_m`` is (n, 2): Δc_i per vehicle, [north, east] metres, zero for
    vehicles that do not move. An ``INFEASIBLE`` plan has all-zero ``transition_m``
    and a ``reason``; it must never be flown as a transition.
    """

    status: PlanStatus
    transition_m: np.ndarray
    forecast: Forecast
    coordinated: tuple[Coordination, ...]
    group_cost_m: float
    evaluation: Evaluation
    reason: str = ""
    mode: CheckMode = CheckMode.SAFE
    solver: SolverKind = SolverKind.DEFAULT
    targets_m: np.ndarray | None = None
    stages_m: tuple[np.ndarray, ...] = ()
    strategy: Strategy = Strategy.CASCADE
    slots: tuple[int, ...] = ()
    estimated_time_s: float = math.nan
    staged_evaluation: StagedEvaluation | None = field(default=None, compare=False)

    @property
    def ok(self) -> bool:
        return self.status is PlanStatus.OK

    @property
    def needs_transition(self) -> bool:
        return self.ok and bool(np.any(self.transition_m != 0.0))

    @property
    def multi_stage(self) -> bool:
        """More than one intermediate formation target."""
        return self.ok and len(self.stages_m) > 1

    def canonical(self) -> dict:
        """A stable, deterministic representation of what is flown: status, the final
        targets (after any free assignment) and the intermediate stage targets, in
        order, every number rounded to the millimetre. Two plans that fly the same
        stages give the same dict (and the same :meth:`digest`)."""
        tg = np.zeros((0, 2)) if self.targets_m is None else np.asarray(self.targets_m, float)

        def mm(a) -> list:
            return [[round(float(v), 3) for v in row] for row in np.asarray(a, float)]

        return {"status": self.status.value, "slots": list(self.slots), "targets_m": mm(tg),
                "stages_m": [mm(st) for st in self.stages_m]}

    def digest(self) -> str:
        """SHA-256 (hex) of :meth:`canonical` packed as little-endian float64 in order."""
        c = self.canonical()
        h = hashlib.sha256()
        h.update(c["status"].encode())
        h.update(np.asarray(c["slots"], "<i8").tobytes())
        h.update(np.asarray(c["targets_m"], "<f8").tobytes())
        h.update(len(c["stages_m"]).to_bytes(4, "little"))
        for st in c["stages_m"]:
            h.update(np.asarray(st, "<f8").tobytes())
        return h.hexdigest()


@dataclass(frozen=True)
class SolverOptions:
    """Knobs of the searches; the defaults are what the product uses."""

    ray_samples: int = 128
    zoom_samples: int = 32
    zoom_rounds: int = 4
    free_rays: int = 72
    angle_refine_iters: int = 24
    max_radius_factor: float = 4.0
    ga_population: int = 50
    ga_generations: int = 20
    grid_points_1d: int = 20001
    grid_points_2d: int = 301
    backtrack_nodes: int = 48
    backtrack_max_collisions: int = 16
    max_pair_searches: int = 24


@dataclass
class _Problem:
    positions: np.ndarray
    targets: np.ndarray
    params: FormationParams
    mode: CheckMode
    options: SolverOptions
    immovable: frozenset = frozenset()
    q: np.ndarray = field(init=False)
    c: np.ndarray = field(init=False)
    _checkers: dict = field(init=False, default_factory=dict)
    _evaluations: dict = field(init=False, default_factory=dict)
    searches: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.q = pairwise(self.positions)
        self.c = pairwise(self.targets)
        self.tables = CheckTables(self.positions, self.targets, self.params)
        self._memo_size = max(8, _MEMO_ELEMENTS // (self.params.n ** 2))
        self.err = np.linalg.norm(self.targets - self.positions, axis=1)
        self.err_key = [-round(float(e), 9) for e in self.err]
        self.ql = self.q.tolist() if self.params.n <= 64 else None
        self.cl = self.c.tolist() if self.params.n <= 64 else None
        self.lateral_unit = self.params.lateral_unit
        self.lateral_rays = np.stack([self.lateral_unit, -self.lateral_unit])
        self._radii = {}
        self.corridor_center = np.asarray(self.params.corridor_center_m)

    def checked(self, deltas: np.ndarray) -> CheckedPlan:
        """One plan's exact check, made once: keyed by the plan's bytes with every zero
        made +0.0 (the sign of a zero changes no clearance, check or fraction, only
        the sign of a zero in ``reached_m``)."""
        d = deltas if type(deltas) is np.ndarray and deltas.dtype == np.float64 else np.asarray(deltas, float)
        key = (d + 0.0).tobytes()
        hit = self._evaluations.get(key)
        if hit is None:
            if len(self._evaluations) >= self._memo_size:
                self._evaluations.clear()
            hit = self._evaluations[key] = self.tables.check(d, self.mode)
        return hit

    def checker(self, base: np.ndarray, mover: int) -> PairChecker:
        """The pair checker of one base plan and mover, built once (the searches of a
        cascade step call it many times with the same base)."""
        key = (base.tobytes(), mover)
        ch = self._checkers.get(key)
        if ch is None:
            if len(self._checkers) > 64:
                self._checkers.clear()
            ch = PairChecker(self.positions, self.targets, base, mover, self.params, self.mode, self.q, self.c,
                             lam_fixed=self.fixed_fraction(base, mover), tables=self.tables)
            self._checkers[key] = ch
        return ch

    def joint_checker(self, base: np.ndarray, movers: tuple[int, ...]) -> PairCheckers:
        """The pair checkers of several movers of one base plan, as one (:class:`PairCheckers`)."""
        key = (base.tobytes(), movers)
        ch = self._checkers.get(key)
        if ch is None:
            ch = PairCheckers([self.checker(base, m) for m in movers])
            self._checkers[key] = ch
        return ch

    def in_corridor_rows(self, targets_rows: np.ndarray, deltas: np.ndarray) -> np.ndarray:
        """:meth:`in_corridor_of` with each row's own vehicle target (``targets_rows``, (B, 2))."""
        p = self.params
        lat = (targets_rows + deltas - self.corridor_center) @ self.lateral_unit
        return np.abs(lat) <= p.corridor_m + 1e-9

    def fixed_fraction(self, base: np.ndarray, mover: int) -> float:
        """λ_r of ``base`` over the pairs without ``mover`` (:meth:`CheckTables.fixed_fraction`)."""
        return self.tables.fixed_fraction(self.checked(base).fractions, mover)

    def evaluate(self, deltas: np.ndarray) -> Evaluation:
        """The exact check of one plan ((n, 2), made once per plan: :meth:`checked`)
        or of a batch ((B, n, 2))."""
        d = np.asarray(deltas, dtype=float)
        if d.ndim != 2:
            return self.tables.evaluate(d, self.mode)
        return self.checked(d).evaluation

    def in_corridor_of(self, vehicle: int, deltas: np.ndarray) -> np.ndarray:
        """(B,) True where ``vehicle``'s transition target (for Δc in ``deltas``, (B, 2)) is inside."""
        p = self.params
        if p.corridor_m is None:
            return np.ones(deltas.shape[0], dtype=bool)
        lat = (self.targets[vehicle][None] + deltas - self.corridor_center) @ self.lateral_unit
        return np.abs(lat) <= p.corridor_m + 1e-9

    def pair_floor(self, k: int, l: int) -> float:
        """‖c_kl − q_kl‖: no coordination of (k, l) costs less (:func:`_cascade`)."""
        ex = float(self.c[k, l, 0]) - float(self.q[k, l, 0])
        ey = float(self.c[k, l, 1]) - float(self.q[k, l, 1])
        return math.sqrt(ex * ex + ey * ey)

    def point_in_corridor(self, vehicle: int, delta) -> bool:
        """:meth:`in_corridor_of` of a batch that holds this Δc (a search's, or the
        snapped roundings'), for one Δc: in plain floats away from the edge.

        numpy's matrix product rounds a batch's rows (BLAS, fused multiply-adds) and
        a single row (a plain dot product) differently, by at most 4 ulp of
        Σ|a_i u_i|; farther than 1e-12 (Σ + 1) from the edge every rounding gives
        the same verdict, nearer it a batch of two decides."""
        p = self.params
        if p.corridor_m is None:
            return True
        ax = (float(self.targets[vehicle, 0]) + float(delta[0])) - float(self.corridor_center[0])
        ay = (float(self.targets[vehicle, 1]) + float(delta[1])) - float(self.corridor_center[1])
        ux, uy = float(self.lateral_unit[0]), float(self.lateral_unit[1])
        lat = abs(ax * ux + ay * uy)
        edge = p.corridor_m + 1e-9
        if abs(lat - edge) > 1e-12 * (abs(ax * ux) + abs(ay * uy) + 1.0):
            return lat <= edge
        d = np.asarray(delta, float)
        return bool(self.in_corridor_of(vehicle, np.stack([d, d]))[0])

    def max_radius(self, k: int, l: int) -> float:
        r = self._radii.get((k, l))
        if r is None:
            r = self._radii[(k, l)] = self._max_radius(k, l)
        return r

    def _max_radius(self, k: int, l: int) -> float:
        e = float(np.linalg.norm(self.c[k, l] - self.q[k, l]))
        ds = float(self.params.d_s_ij_m[k, l])
        span = e + ds + float(np.linalg.norm(self.c[k, l]))
        if self.params.corridor_m is not None:
            span = min(span * self.options.max_radius_factor, 2.0 * self.params.corridor_m + span)
            return span
        return self.options.max_radius_factor * span


def _deltas_for(base: np.ndarray, mover: int, other: int, delta_rel: np.ndarray) -> np.ndarray:
    """Batch of plans where Δc_mover = Δc_other + δ (δ: (B, 2))."""
    out = np.repeat(base[None], delta_rel.shape[0], axis=0)
    out[:, mover] = base[other][None] + delta_rel
    return out


def _pair_feasible(prob: _Problem, base: np.ndarray, k: int, l: int, mover: int,
                   delta_rel: np.ndarray) -> np.ndarray:
    """(B,) the pair (k, l) passes the check and the targets stay in the corridor."""
    other = l if mover == k else k
    new = base[other][None] + delta_rel
    ok = prob.checker(base, mover)(new, (k, l))
    return ok & prob.in_corridor_of(mover, new)


def _pair_costs(prob: _Problem, base: np.ndarray, k: int, l: int, mover: int,
                delta_rel: np.ndarray) -> np.ndarray:
    # the pair's Δc only (the same arithmetic as building every plan of the batch)
    other = l if mover == k else k
    moved = base[other][None] + np.asarray(delta_rel, float)
    dk = moved if mover == k else base[k][None]
    dl = moved if mover == l else base[l][None]
    cp = dl - dk + prob.c[k, l]
    e1 = cp - prob.q[k, l]
    e2 = prob.c[k, l] - cp
    return np.sqrt(e1[:, 0] * e1[:, 0] + e1[:, 1] * e1[:, 1]) + np.sqrt(e2[:, 0] * e2[:, 0] + e2[:, 1] * e2[:, 1])


def _pair_cost1(prob: _Problem, base: np.ndarray, k: int, l: int, mover: int, delta_rel) -> float:
    """``_pair_costs(...)`` of one δ in plain floats (the same operations in the same order)."""
    other = l if mover == k else k
    dx, dy = delta_rel.tolist() if isinstance(delta_rel, np.ndarray) else (float(v) for v in delta_rel)
    ox, oy = base[other].tolist()
    mx = ox + dx
    my = oy + dy
    kx, ky = (mx, my) if mover == k else base[k].tolist()
    lx, ly = (mx, my) if mover == l else base[l].tolist()
    if prob.ql is not None:
        ckx, cky = prob.cl[k][l]
        qkx, qky = prob.ql[k][l]
    else:
        ckx, cky = float(prob.c[k, l, 0]), float(prob.c[k, l, 1])
        qkx, qky = float(prob.q[k, l, 0]), float(prob.q[k, l, 1])
    cpx = (lx - kx) + ckx
    cpy = (ly - ky) + cky
    e1x = cpx - qkx
    e1y = cpy - qky
    e2x = ckx - cpx
    e2y = cky - cpy
    return math.sqrt(e1x * e1x + e1y * e1y) + math.sqrt(e2x * e2x + e2y * e2y)


_GRIDS: dict[int, np.ndarray] = {}


def _unit_grid(samples: int) -> np.ndarray:
    g = _GRIDS.get(samples)
    if g is None:
        g = _GRIDS[samples] = np.linspace(0.0, 1.0, samples)
        g.setflags(write=False)
    return g


def _first_safe_on_rays(prob: _Problem, base, k, l, mover, units: np.ndarray) -> np.ndarray:
    """Smallest safe radius on each ray (inf where none within the search radius).

    A fixed grid of ``ray_samples`` radii finds the first safe sample of every ray;
    ``zoom_rounds`` finer grids inside the bracket before it then pin the boundary
    down (all rays in one batch per round). The returned radius is always a
    sample that passed the check, never an interpolation.
    """
    return _first_safe_on_rays_movers(prob, base, k, l, [mover], units)[0]


def _first_safe_on_rays_movers(prob: _Problem, base, k, l, movers, units: np.ndarray) -> list[np.ndarray]:
    """:func:`_first_safe_on_rays` of several movers of one pair at once: every
    (mover, ray) keeps its own bracket, each round checks all of them in one batch
    (:func:`_feasible_blocks`). The same samples, the same verdicts, the same radii
    as one mover at a time."""
    o = prob.options
    r_max = prob.max_radius(k, l)
    nu = units.shape[0]
    out_of: dict[int, np.ndarray] = {}
    live = []
    for m in movers:
        if math.isfinite(r_max) and _origin_safe(prob, base, k, l, m):
            # radius 0 is every ray's first sample (lo + (hi - lo) * 0 = 0): safe there,
            # it is every ray's first safe radius, and the loop below would stop at it
            out_of[m] = np.zeros(nu)
        else:
            live.append(m)
    if live:
        nc = len(live) * nu                      # combinations (mover, ray), mover-major
        rays = np.tile(units, (len(live), 1))
        origins = np.repeat(np.array([base[l if m == k else k] for m in live]), nu, axis=0)
        r_max = float(r_max)
        lo = [0.0] * nc
        hi = [r_max] * nc
        out = [math.inf] * nc
        active = [True] * nc
        samples = o.ray_samples
        for rnd in range(1 + o.zoom_rounds):
            idx_l = [u for u in range(nc) if active[u]]
            if not idx_l:
                break
            frac = _unit_grid(samples)
            lo_a = np.array([lo[u] for u in idx_l])
            hi_a = np.array([hi[u] for u in idx_l])
            radii = lo_a[:, None] + (hi_a - lo_a)[:, None] * frac[None, :]
            if len(idx_l) == nc:
                pts = rays[:, None, :] * radii[:, :, None]
                new = (origins[:, None, :] + pts).reshape(-1, 2)   # base[other] + δ, as _pair_feasible
            else:
                pts = rays[idx_l, None, :] * radii[:, :, None]
                new = (origins[idx_l, None, :] + pts).reshape(-1, 2)
            blocks: list = []
            for u in idx_l:                          # consecutive rows of one mover: one block
                m = live[u // nu]
                if blocks and blocks[-1][0] == m:
                    blocks[-1][1] += samples
                else:
                    blocks.append([m, samples])
            feas = _feasible_blocks(prob, base, k, l, blocks, new).reshape(len(idx_l), samples)
            has = feas.any(axis=1).tolist()
            first = np.argmax(feas, axis=1).tolist()
            for a, u in enumerate(idx_l):
                if not has[a]:
                    active[u] = False  # first round: none safe; later: keep the known safe hi
                    continue
                f = first[a]
                out[u] = float(radii[a, f])
                if f == 0:
                    active[u] = False
                    continue
                lo[u], hi[u] = float(radii[a, f - 1]), out[u]
            samples = o.zoom_samples
        for w, m in enumerate(live):
            out_of[m] = np.array(out[w * nu:(w + 1) * nu])
    return [out_of[m] for m in movers]


def _feasible_blocks(prob: _Problem, base, k, l, blocks, new: np.ndarray) -> np.ndarray:
    """:func:`_pair_feasible` of consecutive blocks of ``new`` (Δc of the mover, not δ),
    block b belonging to mover ``blocks[b][0]`` and ``blocks[b][1]`` rows long: one
    batch for all (:class:`PairCheckers`) when every block has two rows or more (a
    single row's corridor check rounds differently: :meth:`_Problem.point_in_corridor`)."""
    if (len(blocks) == 1 or prob.mode is not CheckMode.SAFE or min(b for _, b in blocks) < 2
            or prob.params.n > _JOINT_MAX_N):
        parts, start = [], 0
        for m, cnt in blocks:
            nb = new[start:start + cnt]
            parts.append(prob.checker(base, m)(nb, (k, l)) & prob.in_corridor_of(m, nb))
            start += cnt
        return np.concatenate(parts) if len(parts) > 1 else parts[0]
    movers = tuple(m for m, _ in blocks)
    sizes = tuple(b for _, b in blocks)
    joint = prob.joint_checker(base, movers)
    ok = joint(new, sizes, (k, l))
    if prob.params.corridor_m is not None:
        ok &= prob.in_corridor_rows(joint.targets_rows(sizes), new)
    return ok


def _origin_safe(prob: _Problem, base, k, l, mover) -> bool:
    """The pair (k, l) passes the check (and the mover's target is in the corridor)
    with δ = 0: the mover takes the other vehicle's Δc.

    The ray search's first sample on every ray (radius 0; the point differs from
    this one only in the sign of its zeros, which changes no check), computed as
    the search's :class:`PairChecker` computes it (:meth:`PairChecker.point_ok`,
    plain floats, in ``"safe"`` mode), without building the checker."""
    other = l if mover == k else k
    new = base[other] + 0.0
    if not prob.point_in_corridor(mover, new):
        return False
    if prob.mode is CheckMode.SAFE:
        return _point_ok(prob.targets, base, prob.q, prob.c, prob.params, mover, prob.fixed_fraction(base, mover),
                         new, (k, l))
    return bool(prob.checker(base, mover)(new[None], (k, l))[0])


def _candidates_default(prob: _Problem, base, k, l, mover) -> list[np.ndarray]:
    """Best δ on each side (right/left of the pair's approach), cheapest first."""
    p = prob.params
    if p.lateral_only:
        return _lateral_candidates(prob, base, k, l, mover,
                                   _first_safe_on_rays(prob, base, k, l, mover, prob.lateral_rays))
    n_r = prob.options.free_rays
    ang = np.arange(n_r) * (2.0 * math.pi / n_r)
    units = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    r = _first_safe_on_rays(prob, base, k, l, mover, units)
    costs = np.full(n_r, np.inf)
    fin = np.isfinite(r)
    if fin.any():
        costs[fin] = _pair_costs(prob, base, k, l, mover, units[fin] * r[fin, None])
    # The approach direction splits the plane into two sides; keep each side's best ray.
    e = prob.c[k, l] - prob.q[k, l]
    side = np.sign(units @ np.array([-e[1], e[0]]))
    cands = []
    for s in (1.0, -1.0):
        m = (side == s) & np.isfinite(costs)
        if not m.any():
            continue
        best = int(np.argmin(np.where(m, costs, np.inf)))
        cands.append(_refine_angle(prob, base, k, l, mover, ang[best], 2 * math.pi / n_r))
    cands = [cd for cd in cands if cd is not None]
    if not cands:
        return []
    costs = [_pair_cost1(prob, base, k, l, mover, cd) for cd in cands]
    order = sorted(range(len(cands)), key=lambda i: (costs[i], i))
    return [cands[i] for i in order]


def _lateral_candidates(prob: _Problem, base, k, l, mover, r: np.ndarray) -> list[np.ndarray]:
    """The lateral rays' candidates from their first safe radii ``r``, cheapest first."""
    units = prob.lateral_rays
    cands = [units[i] * r[i] for i in range(2) if np.isfinite(r[i])]
    if not cands:
        return []
    if len(cands) == 2 and r[0] == 0.0 and r[1] == 0.0:
        return cands        # δ = ±0 on both sides: the same cost to the bit, the enumeration order
    costs = [_pair_cost1(prob, base, k, l, mover, cd) for cd in cands]
    order = sorted(range(len(cands)), key=lambda i: (costs[i], i))
    return [cands[i] for i in order]


def _refine_angle(prob, base, k, l, mover, ang0: float, width: float):
    """Golden-section search of the ray angle around ``ang0`` (± one grid step)."""

    def value(a: float) -> tuple[float, np.ndarray | None]:
        u = np.array([[math.cos(a), math.sin(a)]])
        r = _first_safe_on_rays(prob, base, k, l, mover, u)[0]
        if not np.isfinite(r):
            return math.inf, None
        d = u[0] * r
        return _pair_cost1(prob, base, k, l, mover, d), d

    g = (math.sqrt(5.0) - 1.0) / 2.0
    lo, hi = ang0 - width, ang0 + width
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = value(x1), value(x2)
    best = min([value(ang0), f1, f2], key=lambda t: t[0])
    for _ in range(prob.options.angle_refine_iters):
        if f1[0] <= f2[0]:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - g * (hi - lo)
            f1 = value(x1)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + g * (hi - lo)
            f2 = value(x2)
        best = min([best, f1, f2], key=lambda t: t[0])
    return best[1]


def _candidates_grid(prob: _Problem, base, k, l, mover) -> list[np.ndarray]:
    """Dense-grid reference: the cheapest feasible δ of a fine grid."""
    p, o = prob.params, prob.options
    r_max = prob.max_radius(k, l)
    if p.lateral_only:
        s = np.linspace(-r_max, r_max, o.grid_points_1d)
        pts = s[:, None] * p.lateral_unit[None]
    else:
        g = np.linspace(-r_max, r_max, o.grid_points_2d)
        xx, yy = np.meshgrid(g, g, indexing="ij")
        pts = np.stack([xx.ravel(), yy.ravel()], axis=1)
    best, best_cost = None, math.inf
    for chunk in np.array_split(pts, max(1, len(pts) // 4096)):
        feas = _pair_feasible(prob, base, k, l, mover, chunk)
        if not feas.any():
            continue
        cost = _pair_costs(prob, base, k, l, mover, chunk[feas])
        i = int(np.argmin(cost))
        if cost[i] < best_cost:
            best_cost, best = float(cost[i]), chunk[feas][i]
    return [] if best is None else [best]


def _candidates_ga(prob: _Problem, base, k, l, mover, rng: np.random.Generator) -> list[np.ndarray]:
    """The paper's genetic algorithm: real-coded, tournament selection, blend
    crossover, Gaussian mutation, elitism; fitness = pair cost + penalty if unsafe."""
    p, o = prob.params, prob.options
    r_max = prob.max_radius(k, l)
    dim = 1 if p.lateral_only else 2

    def to_delta(x: np.ndarray) -> np.ndarray:
        return x * p.lateral_unit[None] if dim == 1 else x

    def fitness(x: np.ndarray) -> np.ndarray:
        d = to_delta(x)
        f = _pair_costs(prob, base, k, l, mover, d)
        feas = _pair_feasible(prob, base, k, l, mover, d)
        return np.where(feas, f, f + 1e3 * r_max)

    pop = rng.uniform(-r_max, r_max, size=(o.ga_population, dim))
    fit = fitness(pop)
    for gen in range(o.ga_generations):
        elite = pop[np.argmin(fit)].copy()
        idx = rng.integers(0, o.ga_population, size=(o.ga_population, 2))
        parents = np.where((fit[idx[:, 0]] <= fit[idx[:, 1]])[:, None], pop[idx[:, 0]], pop[idx[:, 1]])
        mates = parents[rng.permutation(o.ga_population)]
        alpha = rng.uniform(-0.25, 1.25, size=(o.ga_population, 1))
        child = parents + alpha * (mates - parents)
        scale = r_max * 0.1 * (1.0 - gen / o.ga_generations)
        mutate = rng.random((o.ga_population, 1)) < 0.3
        child = child + mutate * rng.normal(0.0, scale, size=child.shape)
        child = np.clip(child, -r_max, r_max)
        child[0] = elite
        pop, fit = child, fitness(child)
    best = pop[np.argmin(fit)]
    d = to_delta(best[None])
    if not _pair_feasible(prob, base, k, l, mover, d)[0]:
        return []
    return [d[0]]


class _BudgetSpent(Exception):
    """The cascade used up ``SolverOptions.max_pair_searches``."""


_EPS = float(np.finfo(float).eps)


def _charge_search(prob) -> None:
    """Count one pair search against ``SolverOptions.max_pair_searches``."""
    prob.searches += 1
    if prob.searches > prob.options.max_pair_searches:
        raise _BudgetSpent()


def _candidates_movers(prob, base, k, l, movers, solver: SolverKind, rng) -> list[list[np.ndarray]]:
    """``[_candidates(... mover ...) for mover in movers]``; the default lateral search
    of several movers as one (:func:`_first_safe_on_rays_movers`: the same radii).
    Every search is charged before any is made, as the loop would have charged them
    before it returned (a search has no effect the next one sees)."""
    if solver is SolverKind.DEFAULT and prob.params.lateral_only and len(movers) > 1:
        for _ in movers:
            _charge_search(prob)
        rs = _first_safe_on_rays_movers(prob, base, k, l, list(movers), prob.lateral_rays)
        return [_lateral_candidates(prob, base, k, l, m, r) for m, r in zip(movers, rs)]
    return [_candidates(prob, base, k, l, m, solver, rng) for m in movers]


def _candidates(prob, base, k, l, mover, solver: SolverKind, rng) -> list[np.ndarray]:
    _charge_search(prob)
    if solver is SolverKind.GA:
        return _candidates_ga(prob, base, k, l, mover, rng)
    if solver is SolverKind.GRID:
        return _candidates_grid(prob, base, k, l, mover)
    return _candidates_default(prob, base, k, l, mover)


def _mover_order(prob: _Problem, pair: tuple[int, int]) -> list[int]:
    """The vehicles of a pair that may move, the one to try first first: the one
    farther from its new slot (the vehicle that is reconfiguring, as UAV1 in the
    paper's outfield swap), then the lower index. Only breaks ties between equally
    cheap plans. An immovable vehicle (:func:`plan`'s ``immovable``) is never listed."""
    key = prob.err_key
    return sorted((v for v in pair if v not in prob.immovable), key=lambda v: (key[v], v))


def _both_immovable(prob: _Problem, pair: tuple[int, int], clearance_m: float) -> str:
    k, l = pair
    return (f"pair ({k}, {l}) is forecast to collide and neither may move: vehicles {k} and {l} are "
            f"immovable (clearance {clearance_m:.1f} m)")


def _cascade(prob, deltas, fixed, coordinated, solver, rng, bound: float = math.inf):
    """Coordinate failing pairs one by one; returns (deltas, coordinated) or (None, reason).

    ``bound``: the cost of the cheapest complete plan found so far. A vehicle once
    coordinated never moves again here, so the pair costs of the coordinations made
    are final and their sum only grows: a branch whose sum reaches the bound
    cannot win and stops (the plan returned is the same as without the bound).

    The pair about to be coordinated adds at least ‖c_kl − q_kl‖ (the triangle
    inequality: g = ‖c'_kl − q_kl‖ + ‖c_kl − c'_kl‖ ≥ ‖c_kl − q_kl‖ whatever δ is),
    so when the sum with that floor reaches the bound (with room for the rounding
    of the sums, 32 ulp of it, far below the bound's 1e-9 m) the branch would be
    pruned at the next step whatever the search finds: it stops before searching.
    The searches it skips are charged to ``max_pair_searches`` all the same (one per
    mover, as the step would have made them), so the budget runs out where it did.
    Not for the GA, whose searches draw from the shared random generator."""
    n = prob.params.n
    partial = _total_cost(prob, deltas, coordinated)[0] if coordinated else 0.0
    for _ in range(n + 1):
        if partial >= bound - 1e-9:
            return None, "pruned: a cheaper plan is known"
        ev = prob.checked(deltas)
        pair = ev.worst
        if pair is None:
            return deltas, coordinated
        k, l = pair
        if all(v in prob.immovable for v in pair):
            return None, _both_immovable(prob, pair, ev.clearance(k, l))
        movers = [v for v in _mover_order(prob, (k, l)) if v not in fixed]
        if not movers:
            return None, (f"pair ({k}, {l}) is forecast to collide and both vehicles are "
                          f"already coordinated (clearance {ev.clearance(k, l):.1f} m)")
        if bound < math.inf and solver is not SolverKind.GA:
            floor = partial + prob.pair_floor(k, l)
            if floor >= bound - 1e-9 + 32.0 * _EPS * floor:
                for _ in movers:
                    _charge_search(prob)
                return None, "pruned: a cheaper plan is known"
        best = None
        for mover, cands in zip(movers, _candidates_movers(prob, deltas, k, l, movers, solver, rng)):
            for cand in cands:
                cost = _pair_cost1(prob, deltas, k, l, mover, cand)
                if best is None or cost < best[0]:
                    best = (cost, mover, cand)
                break  # candidates are cheapest first: one per mover
        if best is None:
            return None, f"no safe transition vector for pair ({k}, {l}) within the bounds"
        cost, mover, cand = best
        other = l if mover == k else k
        deltas = deltas.copy()
        deltas[mover] = deltas[other] + cand
        fixed = fixed | {k, l}
        coordinated = coordinated + [(pair, mover)]
        partial += cost
    return None, "cascade did not settle"


def plan(positions_m, targets_m, params: FormationParams, *,
         mode: CheckMode | str = CheckMode.SAFE, solver: SolverKind | str = SolverKind.DEFAULT,
         seed: int = 0, options: SolverOptions | None = None,
         assignment: Assignment | str = Assignment.FIXED, speed_mps: float | None = None,
         immovable=()) -> Plan:
    """The whole plan for a new target configuration.

    ``positions_m`` (current q_i) and ``targets_m`` (new c_i) are (n, 2) arrays,
    [north, east] metres in the shared frame. ``mode`` selects the forecast and the
    transition check together (``"safe"`` or ``"paper"``). Never raises for an
    infeasible geometry: that is a :class:`Plan` with status ``INFEASIBLE``.

    Order (docs/core.md "Beyond one transition"):

    1. ``assignment="free"``: vehicles take the slots that minimise the sum of
       squared distances (``scipy.optimize.linear_sum_assignment``) before anything
       else; ``"fixed"`` (default) keeps identities, as the paper does.
    2. FCFCA: the paper's single transition and cascade; where it succeeds its
       plan is returned unchanged (minimum group cost, the paper's objective).
    3. ``"safe"`` mode only, when the cascade runs out: the cascade with
       backtracking over movers and sides (a fixed vehicle may move again), then
       plans in stages (:mod:`fcfca_uav.core.staging`), every one checked exactly
       from the positions and from each stage formed; the one with the smallest
       estimated forming time wins (:func:`staging.estimate_time_s` at
       ``speed_mps``). ``"paper"`` mode stays the paper's single transition.
    4. ``INFEASIBLE`` with a reason: two targets within d_s + margin of each other
       (every plan ends there), or no staged construction inside the corridor.

    ``immovable``: indices of vehicles that may not move (a vehicle whose companion is
    lost or not under formation control: nobody can tell it anything). Each one's
    target must be its position (within :data:`IMMOVABLE_TOL_M`; a
    :class:`ParameterError` names the vehicle otherwise): it is an obstacle where it
    is. It is never a mover (its Δc is exactly zero, on every leg), keeps its own slot
    under free assignment (the others share the remaining slots), and every stage
    target of it is its target, where it is. A forecast collision of two immovable
    vehicles cannot be coordinated: ``INFEASIBLE``, the reason naming both. Default:
    none, the paper's planner unchanged.
    """
    mode = CheckMode(mode)
    solver = SolverKind(solver)
    try:
        assignment = Assignment(assignment)
    except ValueError:
        raise ParameterError("assignment", f"must be 'fixed' or 'free', got {assignment!r}") from None
    pos = np.asarray(positions_m, dtype=float)
    tgt = np.asarray(targets_m, dtype=float)
    n = params.n
    if pos.shape != (n, 2) or not np.all(np.isfinite(pos)):
        raise ParameterError("position_m", f"need {n} finite [north, east] positions, got shape {pos.shape}")
    params.check_targets(tgt)
    imm = _immovable(immovable, pos, tgt)
    slots = tuple(range(n))
    if assignment is Assignment.FREE:
        mov = np.array([k for k in range(n) if k not in imm], dtype=int)
        cols = np.arange(n)
        if mov.size:
            cost = np.sum((pos[mov][:, None, :] - tgt[mov][None, :, :]) ** 2, axis=-1)
            _, c = linear_sum_assignment(cost)
            cols[mov] = mov[c]
        slots = tuple(int(c) for c in cols)
        tgt = tgt[cols]
    # one problem for every search below: its tables and evaluations are made once
    prob = _Problem(pos, tgt, params, mode, options or SolverOptions(), imm)
    base = _plan_single(pos, tgt, params, mode, solver, seed, options, imm, prob)
    if base.ok and base.needs_transition:
        base = _snapped(base, pos, tgt, params, mode, prob)
    if base.ok:
        stages = (tgt + base.transition_m,) if base.needs_transition else ()
        return _finish(base, tgt, slots, stages, base.strategy, speed_mps, pos, params, imm)
    if mode is not CheckMode.SAFE:
        return replace(base, targets_m=tgt, slots=slots, strategy=Strategy.NONE)
    # 3a. the cascade with backtracking
    if len(base.forecast.collisions) <= (options or SolverOptions()).backtrack_max_collisions:
        found = _backtrack(prob, solver, np.random.default_rng(seed), (options or SolverOptions()).backtrack_nodes)
        if found is not None:
            out, coord = found
            ev = prob.evaluate(out)
            if bool(ev.all_ok):
                total, records = _total_cost(prob, out, coord)
                p = Plan(PlanStatus.OK, out, base.forecast, tuple(records), total, ev, mode=mode, solver=solver)
                p = _snapped(p, pos, tgt, params, mode, prob)
                return _finish(p, tgt, slots, (tgt + out,), Strategy.BACKTRACKING, speed_mps, pos, params, imm)
    # 4. (checked first) a reason that no plan can exist
    c = pairwise(tgt)
    dist = np.linalg.norm(c, axis=-1)
    clear = params.clearance_required_m
    bad = np.argwhere(np.triu(dist <= clear, 1))
    if bad.size:
        i, j = (int(x) for x in bad[0])
        both = (f" (vehicles {i} and {j} are immovable: neither may move)" if i in imm and j in imm else "")
        why = (f"targets of vehicles {i} and {j} are {dist[i, j]:.1f} m apart{both}: every plan ends there, and "
               f"the check needs more than d_s + margin = {clear[i, j]:.1f} m")
        return replace(base, reason=why, targets_m=tgt, slots=slots, strategy=Strategy.NONE)
    # 3b. plans in stages: the candidates by estimated forming time, the first that
    # passes the exact check wins (checking costs far more than estimating)
    cands = []
    tried_corridor = False
    for kind, stages in _staged_candidates(pos, tgt, params):
        stages = staging.dedupe(pos, staging.pinned(stages, tgt, imm), tgt)
        if not stages:
            continue
        if not staging.inside_corridor(params, stages):
            tried_corridor = True
            continue
        t = staging.estimate_time_s(pos, stages, tgt, params, speed_mps)
        cands.append((t, len(cands), kind, stages))
    cands.sort(key=lambda c: (c[0], c[1]))
    best = None
    for t, _, kind, stages in cands:
        if staging.robust_ok(pos, stages, tgt, params):
            best = (t, kind, stages)
            break
    if best is None:
        why = (base.reason + "; no plan in stages keeps every stage inside the corridor"
               if tried_corridor else base.reason + "; no plan in stages passed the exact check")
        return replace(base, reason=why, targets_m=tgt, slots=slots, strategy=Strategy.NONE)
    t, kind, stages = best
    sev = evaluate_stages(pos, stages, tgt, params)
    ev = Evaluation(sev.ok, sev.leg_clearance_m[:-1].min(axis=0), sev.leg_clearance_m[-1],
                    np.asarray(sev.fractions[-1]), sev.switch_m[-1])
    delta0 = stages[0] - tgt
    p = Plan(PlanStatus.OK, delta0, base.forecast, (), math.nan, ev, mode=mode, solver=solver,
             staged_evaluation=sev)
    return _finish(p, tgt, slots, tuple(stages), kind, speed_mps, pos, params, imm)


#: Roundings :func:`_snapped` checks one by one before it checks the rest as a batch.
_SNAP_ONE_BY_ONE = 4


def _snapped(p: Plan, pos, tgt, params: FormationParams, mode: CheckMode, prob: "_Problem | None" = None) -> Plan:
    """The plan with its transition vectors on the millimetre grid, when that still
    passes the exact check (and the corridor).

    A searched vector sits a fraction of a millimetre above the first safe radius, and
    the plan's contract (``fcfca plan --json``, :meth:`Plan.canonical`, the digest)
    carries millimetres: rounded, such a plan failed the exact check it had passed,
    by 0.25 mm (found with ``fcfca plan --json`` on six-missile swaps from noisy
    positions). Every component is rounded down or up to the millimetre (all
    combinations, at most 2^12, checked as one batch); among those that pass, the
    one nearest the plan found wins (ties: the enumeration order, nearest rounding
    first, so the digest, taken over millimetres, is unchanged whenever the nearest
    rounding passes). If none passes (a plan tight on two pairs that pull opposite
    ways), the plan is kept as found; docs/core.md "Millimetres announced"."""
    d = np.asarray(p.transition_m, float)
    flat = d.ravel()
    comp = np.flatnonzero(np.round(flat, 3) != flat)
    if comp.size == 0 or comp.size > 12:
        return p
    lo = np.floor(flat[comp] * 1000.0) / 1000.0
    hi = np.ceil(flat[comp] * 1000.0) / 1000.0
    near = np.round(flat[comp], 3)
    bits = (np.arange(2 ** comp.size)[:, None] >> np.arange(comp.size)[None]) & 1
    vals = np.where(bits == 1, hi[None], lo[None])                   # (C, k)
    dist = np.abs(vals - flat[comp][None]).sum(axis=1)
    first = np.all(vals == near[None], axis=1)
    order = np.lexsort((np.arange(len(vals)), dist, ~first))
    cands = np.repeat(flat[None], len(vals), axis=0)
    cands[:, comp] = vals
    cands = cands[order].reshape(len(vals), *d.shape) + 0.0         # no negative zeros
    if prob is None:
        prob = _Problem(pos, tgt, params, mode, SolverOptions())
    moving = [v for v in range(d.shape[0]) if np.any(d[v])]
    ev = None
    if prob.tables.scalar and mode is CheckMode.SAFE:
        # one by one in order: the first that passes is the batch's first (usually the
        # nearest rounding, the first tried); the rest as one batch
        head = min(len(cands), _SNAP_ONE_BY_ONE)
        for i in range(head):
            chk = prob.checked(cands[i])
            if chk.all_ok and all(prob.point_in_corridor(v, cands[i, v]) for v in moving):
                cand, ev = cands[i], chk.evaluation
                break
        else:
            cands = cands[head:]
    if ev is None:
        if not len(cands):
            return p
        ok = np.asarray(prob.evaluate(cands).all_ok)
        for v in moving:
            ok &= prob.in_corridor_of(v, cands[:, v])
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return p
        cand = cands[idx[0]]
        ev = prob.evaluate(cand)
    total, records = _total_cost(prob, cand, [(c.pair, c.mover) for c in p.coordinated])
    return replace(p, transition_m=cand, evaluation=ev, coordinated=tuple(records),
                   group_cost_m=total if p.coordinated else p.group_cost_m)


def _immovable(immovable, pos: np.ndarray, tgt: np.ndarray) -> frozenset:
    """The immovable indices, checked: each in the formation, its target its position."""
    n = len(pos)
    out = set()
    for v in immovable:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= int(v) < n:
            raise ParameterError("immovable", f"vehicle index {v!r} is not in a formation of {n}")
        k = int(v)
        off = float(np.linalg.norm(tgt[k] - pos[k]))
        if not off <= IMMOVABLE_TOL_M:
            raise ParameterError("immovable", f"vehicle {k} may not move, but its target is {off:.3f} m from "
                                              f"its position (an immovable vehicle's target is where it is)")
        out.add(k)
    return frozenset(out)


def _finish(p: Plan, tgt, slots, stages, strategy, speed_mps, pos, params, imm: frozenset = frozenset()) -> Plan:
    for k in imm:
        # the last word on an immovable vehicle: its own slot, zero on every leg
        if slots[k] != k or any(np.any(np.asarray(s, float)[k] != tgt[k]) for s in stages) \
                or np.any(p.transition_m[k] != 0.0):
            z = np.zeros_like(np.asarray(tgt, float))
            return replace(p, status=PlanStatus.INFEASIBLE, transition_m=z, coordinated=(), group_cost_m=math.inf,
                           reason=f"the plan found would move vehicle {k}, which is immovable",
                           targets_m=np.array(tgt, float), slots=tuple(slots), stages_m=(),
                           strategy=Strategy.NONE, staged_evaluation=None)
    stages = tuple(np.array(s, float) for s in stages)
    for s in stages:
        s.setflags(write=False)
    t = staging.estimate_time_s(pos, list(stages), tgt, params, speed_mps)
    return replace(p, targets_m=np.array(tgt, float), slots=tuple(slots), stages_m=stages,
                   strategy=strategy, estimated_time_s=t)


def _staged_candidates(pos, tgt, params):
    for st in staging.rotation_candidates(pos, tgt, params):
        yield Strategy.ROTATION, st
    b = staging.batches_candidate(pos, tgt, params)
    if b is not None:
        yield Strategy.BATCHES, b
    gap = staging.switch_clearance(params)
    for factor in (1.0, 1.5, 2.25, 3.5):
        for st in staging.lanes_candidates(pos, tgt, params, gap * factor):
            yield Strategy.LANES, st


def _backtrack(prob: _Problem, solver, rng, budget: int):
    """Depth-first cascade over every mover and side, cheapest first, within ``budget``
    nodes; a vehicle already coordinated may move again when both of a failing
    pair's vehicles are (the exact check of all pairs runs at every node) -- an
    immovable one never does.
    Returns (deltas, coordinated) of the cheapest complete plan found, or None."""
    n = prob.params.n
    best: list = []
    count = [0]

    def dfs(deltas, fixed, coord, depth):
        if count[0] >= budget or depth > n + 1:
            return
        count[0] += 1
        pair = prob.checked(deltas).worst
        if pair is None:
            total, _ = _total_cost(prob, deltas, coord)
            if not best or total < best[0] - 1e-9:
                best[:] = [total, deltas, coord]
            return
        k, l = pair
        movers = [v for v in _mover_order(prob, (k, l)) if v not in fixed] or _mover_order(prob, (k, l))
        if not movers:
            return                      # both immovable: a dead branch
        kids = []
        for mover, cands in zip(movers, _candidates_movers(prob, deltas, k, l, movers, solver, rng)):
            for cand in cands:
                cost = _pair_cost1(prob, deltas, k, l, mover, cand)
                kids.append((cost, len(kids), mover, cand))
        kids.sort(key=lambda t: (t[0], t[1]))
        for _, _, mover, cand in kids:
            other = l if mover == k else k
            d = deltas.copy()
            d[mover] = d[other] + cand
            dfs(d, fixed | {k, l}, coord + [(pair, mover)], depth + 1)
            if best and count[0] >= budget:
                return

    prob.searches = 0
    try:
        dfs(np.zeros((n, 2)), set(), [], 0)
    except _BudgetSpent:
        pass
    return (best[1], best[2]) if best else None


def _plan_single(pos, tgt, params: FormationParams, mode: CheckMode, solver: SolverKind,
                 seed: int, options: SolverOptions | None, immovable: frozenset = frozenset(),
                 prob: _Problem | None = None) -> Plan:
    """Forecast, coordinate and cascade: the paper's single-transition FCFCA plan.

    ``positions_m`` (current q_i) and ``targets_m`` (new c_i) are (n, 2) arrays,
    [north, east] metres in the shared frame. ``mode`` selects the forecast and the
    transition check together (``"safe"`` or ``"paper"``). Never raises for an
    infeasible geometry: that is a :class:`Plan` with status ``INFEASIBLE``.
    ``immovable``: indices never chosen as a mover (their Δc stays zero).
    """
    n = params.n
    if prob is None:
        prob = _Problem(pos, tgt, params, mode, options or SolverOptions(), immovable)
    fc = forecast(pos, tgt, params, ForecastMode(mode.value))
    zero = np.zeros((n, 2))
    chk0 = prob.checked(zero)
    first = chk0.worst
    if chk0.all_ok:
        return Plan(PlanStatus.OK, zero, fc, (), 0.0, chk0.evaluation, mode=mode, solver=solver,
                    strategy=Strategy.DIRECT)

    rng = np.random.default_rng(seed)
    reasons: list[str] = []
    try:
        best = _branch_and_cascade(prob, first, solver, rng, reasons)
    except _BudgetSpent:
        best = None
        reasons.insert(0, f"the cascade spent its {prob.options.max_pair_searches} pair searches "
                          f"({len(fc.collisions)} collisions forecast)")
    if best is None:
        why = reasons[0] if reasons else f"no safe transition vector for pair {first} within the bounds"
        return Plan(PlanStatus.INFEASIBLE, zero, fc, (), math.inf, chk0.evaluation, reason=why,
                    mode=mode, solver=solver)
    total, out, records = best
    ev = prob.evaluate(out)
    if not bool(ev.all_ok):  # the exact check is the last word; this cannot be skipped
        return Plan(PlanStatus.INFEASIBLE, zero, fc, (), math.inf, chk0.evaluation,
                    reason="final exact check failed", mode=mode, solver=solver)
    return Plan(PlanStatus.OK, out, fc, tuple(records), total, ev, mode=mode, solver=solver)


def _branch_and_cascade(prob: _Problem, first, solver, rng, reasons: list[str]):
    """The first collision branched over both movers and both sides, each branch
    cascaded to the end; the cheapest complete plan (total, deltas, records) or None."""
    n = prob.params.n
    zero = np.zeros((n, 2))
    k, l = first
    if all(v in prob.immovable for v in first):
        reasons.append(_both_immovable(prob, first, float(prob.evaluate(zero).clearance_m[k, l])))
        return None
    branches = []
    movers = _mover_order(prob, (k, l))
    for mover, cands in zip(movers, _candidates_movers(prob, zero, k, l, movers, solver, rng)):
        for cand in cands:
            other = l if mover == k else k
            d = zero.copy()
            d[mover] = d[other] + cand
            branches.append((d, [(first, mover)]))
    best = None
    for d, coord in branches:
        out, info = _cascade(prob, d, {k, l}, coord, solver, rng, math.inf if best is None else best[0])
        if out is None:
            if not info.startswith("pruned"):
                reasons.append(info)
            continue
        total, records = _total_cost(prob, out, info)
        if best is None or total < best[0] - 1e-9:
            best = (total, out, records)
    return best


def _total_cost(prob: _Problem, deltas: np.ndarray, coordinated) -> tuple[float, list[Coordination]]:
    """The plan's group cost: the sum over the coordinated pairs of ``pair_cost`` with
    c'_kl = (c_l + Δc_l) − (c_k + Δc_k) (plain floats: the operations of
    ``pairwise`` and ``np.linalg.norm``, in their order)."""
    records = []
    total = 0.0
    sqrt = math.sqrt
    for (k, l), mover in coordinated:
        ax = float(prob.targets[k, 0]) + float(deltas[k, 0])
        ay = float(prob.targets[k, 1]) + float(deltas[k, 1])
        bx = float(prob.targets[l, 0]) + float(deltas[l, 0])
        by = float(prob.targets[l, 1]) + float(deltas[l, 1])
        cpx, cpy = bx - ax, by - ay
        e1x, e1y = cpx - float(prob.q[k, l, 0]), cpy - float(prob.q[k, l, 1])
        e2x, e2y = float(prob.c[k, l, 0]) - cpx, float(prob.c[k, l, 1]) - cpy
        g = sqrt(e1x * e1x + e1y * e1y) + sqrt(e2x * e2x + e2y * e2y)
        records.append(Coordination((k, l), mover, g))
        total += g
    return total, records
