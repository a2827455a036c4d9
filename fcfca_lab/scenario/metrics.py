"""What a run achieved, computed from its record (nothing here is a constant).

Definitions (also in ``docs/scenarios.md``). For the event k at t_k the window runs
to the next event or the end of the run; c is that event's target configuration,
q(t) the true positions, all pairs i < j:

* **formed** at t_f: every pair satisfies eq. (5), ‖c_ij − q_ij‖ ≤ k_c σ_ij, at
  every sample from t_f to the end of the window — the paper's reading, "Δd ≤ k_c σ
  at t ≥ 711.1 s" — except for exits shorter than ``formed_gap_s`` (position noise
  flicking one pair across the band's edge), and the window extends at least
  ``formed_hold_s`` beyond t_f (otherwise the run has not shown that it formed: None). The **forming time** is
  t_f − t_k. A formation that touches the band and leaves it again (the baseline's
  oscillation) has not formed; ``first_entry_s`` records the first touch.
* **minimum distance**: exact minimum of ‖q_ij‖ with relative positions linearly
  interpolated between samples (a closest approach between two samples is not lost).
* **breach**: a maximal interval with d_ij < d_sij (interpolated as above); its
  depth is d_sij − min d_ij. Breaches before the first event (formation keeping
  under noise) are reported separately.
* **chain effect**: a pair that Theorem 1 did *not* forecast to collide at the
  event (q(t_k) → c, the exact "safe" forecast) but that then suffers a collision
  in the sense of Definition 3, d_ij ≤ d_sij while ‖c_ij − q_ij‖ > k_c σ_ij: a new
  collision created by how the formation manoeuvred. The count is the number of
  such pairs. (FCFCA's cascade pairs FC32', FC62' are *forecast and coordinated*
  collisions of the plan, flown clear: they are not chain effects.)
* **approach–retreat cycles** of a pair: local minima of d_ij below d_sij + h that
  are followed by a rise of at least h, h = max(k_c σ_ij, 5 % d_sij) (a retreat
  larger than the pair's hold accuracy), counted until the formation formed.
* **control effort**: Σ_i ∫ ‖a_i‖ dt over the window, a_i the horizontal
  acceleration the airframe applied (m/s, a fuel proxy).
* **peak lateral overload**: max |a_lat| / g0 over the window, a_lat the
  acceleration perpendicular to the air velocity.
* **the plan**: ``transition_m`` is Δc of a one-transition plan (the paper's cascade,
  backtracking). A **plan in stages** (strategy rotation, batches or lanes, or more
  than one stage) is reported as ``strategy`` and ``stages_m``, the intermediate
  formation targets T_1 … T_m [north, east] in the frame of the slots, flown in turn
  before ``plan_targets_m`` (the slots); its ``transition_m`` (T_1 − c) is only the
  first leg and is not printed as transition vectors. A rotation with one
  intermediate stage (a quarter turn) is a plan in stages: its "vectors" are a
  rotation of the formation, not the paper's lateral transition.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .runner import RunResult

G0 = 9.80665

#: the planner's strategies that fly intermediate formation targets (core.solver.Strategy)
STAGED_STRATEGIES = frozenset({"rotation", "batches", "lanes"})


@dataclass(frozen=True)
class Breach:
    pair: tuple[int, int]          # vehicle ids
    start_s: float
    end_s: float
    t_min_s: float
    min_distance_m: float
    depth_m: float


@dataclass(frozen=True)
class ChainCollision:
    pair: tuple[int, int]
    first_s: float
    min_distance_m: float


@dataclass(frozen=True)
class Metrics:
    algorithm: str
    seed: int
    event_index: int
    event_label: str
    event_t_s: float
    window_end_s: float
    formed: bool
    forming_time_s: float | None
    formed_at_s: float | None
    first_entry_s: float | None
    min_distance_m: float
    min_pair: tuple[int, int]
    min_t_s: float
    pair_min_distance_m: dict[tuple[int, int], float]
    breaches: tuple[Breach, ...]
    pre_event_breaches: tuple[Breach, ...]
    forecast_pairs: tuple[tuple[int, int], ...]
    chain: tuple[ChainCollision, ...]
    approach_retreat: dict[tuple[int, int], int]
    control_effort_mps: float
    control_effort_per_vehicle_mps: dict[int, float]
    peak_lateral_g: float
    peak_lateral_vehicle: int
    peak_lateral_per_vehicle_g: dict[int, float]
    transition_m: dict[int, tuple[float, float]] = field(default_factory=dict)
    group_cost_m: float | None = None
    coordinated: tuple[tuple[int, int], ...] = ()
    infeasible: str = ""
    strategy: str = ""
    stages_m: tuple[dict[int, tuple[float, float]], ...] = ()
    plan_targets_m: dict[int, tuple[float, float]] = field(default_factory=dict)

    @property
    def staged(self) -> bool:
        """A plan in stages (see the module docstring): its stages, not Δc, describe it."""
        return bool(self.stages_m) and (self.strategy in STAGED_STRATEGIES or len(self.stages_m) > 1)

    @property
    def chain_effect_count(self) -> int:
        return len(self.chain)

    @property
    def breach_count(self) -> int:
        return len(self.breaches)

    @property
    def worst_breach_depth_m(self) -> float:
        return max((b.depth_m for b in self.breaches), default=0.0)


def segment_min(r0: np.ndarray, r1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per segment [r0, r1] (..., 2): minimum distance to the origin and its fraction s."""
    d = r1 - r0
    dd = np.einsum("...k,...k->...", d, d)
    s = np.where(dd > 0, -np.einsum("...k,...k->...", r0, d) / np.where(dd > 0, dd, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    p = r0 + s[..., None] * d
    return np.sqrt(np.einsum("...k,...k->...", p, p)), s


def _pairs(n: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def _breaches(t: np.ndarray, dist: np.ndarray, seg: np.ndarray, seg_s: np.ndarray, ds: float,
              pair_ids: tuple[int, int]) -> list[Breach]:
    """Intervals where the pair is closer than ds; ``seg`` is the interpolated minimum per interval."""
    inside = seg < ds                  # per interval k: [t_k, t_k+1]
    out = []
    k = 0
    m = len(seg)
    while k < m:
        if not inside[k]:
            k += 1
            continue
        a = k
        while k < m and inside[k]:
            k += 1
        b = k - 1
        kk = a + int(np.argmin(seg[a:b + 1]))
        dt = t[kk + 1] - t[kk]
        dmin = float(seg[kk])
        out.append(Breach(pair_ids, float(t[a]), float(t[b + 1]), float(t[kk] + seg_s[kk] * dt),
                          dmin, float(ds - dmin)))
    return out


def _fill_gaps(ok: np.ndarray, t: np.ndarray, gap_s: float) -> np.ndarray:
    """``ok`` with every run of False shorter than ``gap_s`` that follows a True set to True."""
    out = ok.copy()
    k = 0
    n = len(ok)
    while k < n:
        if ok[k]:
            k += 1
            continue
        a = k
        while k < n and not ok[k]:
            k += 1
        end_t = t[k] if k < n else t[-1] + (t[-1] - t[-2] if n > 1 else 0.0)
        if a > 0 and end_t - t[a] < gap_s - 1e-9:
            out[a:k] = True
    return out


def _approach_retreat(d: np.ndarray, ds: float, h: float) -> int:
    """Minima below ds + h followed by a rise of at least h (zig-zag with hysteresis h)."""
    count = 0
    lo = d[0]
    falling = True
    hi = d[0]
    for x in d[1:]:
        if falling:
            if x < lo:
                lo = x
            elif x >= lo + h:
                if lo < ds + h:
                    count += 1
                falling, hi = False, x
        else:
            if x > hi:
                hi = x
            elif x <= hi - h:
                falling, lo = True, x
    return count


def compute(res: RunResult, event_index: int = 0) -> Metrics:
    """Metrics of one run for its event ``event_index`` (see the module docstring)."""
    sc = res.scenario
    p = sc.params
    n = sc.n
    ids = sc.ids
    if not res.events:
        raise ValueError("the run has no configuration event: nothing to measure")
    ev = res.events[event_index]
    t = res.t_s
    t_e = ev.t_s
    t_end = res.events[event_index + 1].t_s if event_index + 1 < len(res.events) else float(t[-1])
    w = (t >= t_e - 1e-9) & (t <= t_end + 1e-9)
    idx = np.nonzero(w)[0]
    tw = t[idx]
    x = res.rel_m[idx]                                 # (W, n, 2)
    c = ev.targets_m
    pairs = _pairs(n)
    I = np.array([a for a, _ in pairs]); J = np.array([b for _, b in pairs])
    q = x[:, J] - x[:, I]                               # (W, P, 2)
    cij = c[J] - c[I]
    err = np.linalg.norm(cij[None] - q, axis=-1)       # (W, P)
    rad = p.formed_radius_m[I, J]
    ds = p.d_s_ij_m[I, J]
    ok = np.all(err <= rad[None] + 1e-9, axis=1)        # (W,)

    # formed at t_f: every sample from t_f to the end of the window is formed, except
    # for exits shorter than formed_gap_s (position noise), and the window extends at
    # least formed_hold_s beyond t_f (else: not shown formed)
    formed_at = None
    first_entry = None
    if ok.any():
        first_entry = float(tw[int(np.argmax(ok))])
    filled = _fill_gaps(ok, tw, sc.formed_gap_s)
    if filled[-1] and ok.any():
        k = len(filled) - 1
        while k > 0 and filled[k - 1]:
            k -= 1
        while not ok[k]:
            k += 1
        if tw[-1] - tw[k] >= sc.formed_hold_s - 1e-9:
            formed_at = float(tw[k])

    dist = np.linalg.norm(q, axis=-1)
    seg, seg_s = segment_min(q[:-1], q[1:]) if len(tw) > 1 else (dist, np.zeros_like(dist))
    pmin = seg.min(axis=0)
    kp = int(np.argmin(pmin))
    kt = int(np.argmin(seg[:, kp]))
    min_t = float(tw[kt] + seg_s[kt, kp] * (tw[kt + 1] - tw[kt])) if len(tw) > 1 else float(tw[0])

    breaches = []
    for m_, (i, j) in enumerate(pairs):
        breaches += _breaches(tw, dist[:, m_], seg[:, m_], seg_s[:, m_], float(ds[m_]), (ids[i], ids[j]))
    breaches.sort(key=lambda b: b.start_s)

    pre = []
    if event_index == 0:
        pw = np.nonzero(t <= t_e + 1e-9)[0]
        if len(pw) > 1:
            xp = res.rel_m[pw]
            qp = xp[:, J] - xp[:, I]
            sp, ssp = segment_min(qp[:-1], qp[1:])
            dp = np.linalg.norm(qp, axis=-1)
            for m_, (i, j) in enumerate(pairs):
                pre += _breaches(t[pw], dp[:, m_], sp[:, m_], ssp[:, m_], float(ds[m_]), (ids[i], ids[j]))

    fset = {tuple(fp) for fp in ev.forecast_pairs}
    chain = []
    collide = (dist <= ds[None]) & (err > rad[None])
    for m_, (i, j) in enumerate(pairs):
        if (i, j) in fset or not collide[:, m_].any():
            continue
        k0 = int(np.argmax(collide[:, m_]))
        chain.append(ChainCollision((ids[i], ids[j]), float(tw[k0]), float(pmin[m_])))

    stop = len(tw) if formed_at is None else int(np.searchsorted(tw, formed_at)) + 1
    ar = {}
    for m_, (i, j) in enumerate(pairs):
        if (i, j) in fset:
            h = max(float(rad[m_]), 0.05 * float(ds[m_]))
            ar[(ids[i], ids[j])] = _approach_retreat(dist[:stop, m_], float(ds[m_]), h)

    a = np.linalg.norm(res.accel_mps2[idx], axis=-1)           # (W, n)
    dtw = np.diff(tw)
    eff_v = (0.5 * (a[:-1] + a[1:]) * dtw[:, None]).sum(axis=0) if len(tw) > 1 else np.zeros(n)
    latg = np.abs(res.lat_accel_mps2[idx]).max(axis=0) / G0
    pv = int(np.argmax(latg))

    trans, cost, coord = {}, None, ()
    strategy, stages, plan_tg = "", (), {}
    if ev.plan is not None and getattr(ev.plan, "ok", False):
        tm = np.asarray(ev.plan.transition_m)
        trans = {ids[i]: (float(tm[i, 0]), float(tm[i, 1])) for i in range(n) if np.any(tm[i] != 0.0)}
        cost = float(ev.plan.group_cost_m)
        cost = cost if np.isfinite(cost) else None
        coord = tuple((ids[cc.pair[0]], ids[cc.pair[1]]) for cc in ev.plan.coordinated)
        st = getattr(ev.plan, "strategy", None)        # the full stack's FlownPlan has no stages
        strategy = "" if st is None else str(getattr(st, "value", st))
        by_id = lambda a: {ids[i]: (float(a[i, 0]), float(a[i, 1])) for i in range(n)}  # noqa: E731
        stages = tuple(by_id(np.asarray(s_)) for s_ in getattr(ev.plan, "stages_m", ()))
        tg = getattr(ev.plan, "targets_m", None)
        plan_tg = by_id(np.asarray(tg if tg is not None else c))

    return Metrics(
        algorithm=res.algorithm.value, seed=res.seed, event_index=event_index, event_label=ev.label,
        event_t_s=t_e, window_end_s=t_end, formed=formed_at is not None,
        forming_time_s=None if formed_at is None else formed_at - t_e, formed_at_s=formed_at,
        first_entry_s=first_entry,
        min_distance_m=float(pmin[kp]), min_pair=(ids[pairs[kp][0]], ids[pairs[kp][1]]), min_t_s=min_t,
        pair_min_distance_m={(ids[i], ids[j]): float(pmin[m_]) for m_, (i, j) in enumerate(pairs)},
        breaches=tuple(breaches), pre_event_breaches=tuple(pre),
        forecast_pairs=tuple((ids[i], ids[j]) for i, j in sorted(fset)), chain=tuple(chain),
        approach_retreat=ar, control_effort_mps=float(eff_v.sum()),
        control_effort_per_vehicle_mps={ids[i]: float(eff_v[i]) for i in range(n)},
        peak_lateral_g=float(latg[pv]), peak_lateral_vehicle=ids[pv],
        peak_lateral_per_vehicle_g={ids[i]: float(latg[i]) for i in range(n)},
        transition_m=trans, group_cost_m=cost, coordinated=coord, infeasible=ev.infeasible,
        strategy=strategy, stages_m=stages, plan_targets_m=plan_tg)


def stages_text(m: Metrics) -> tuple[str, list[str]]:
    """A plan in stages as text: a head (strategy, number of stages) and one line per
    stage with its targets [north, east] (m), then the slots."""
    k = len(m.stages_m)
    head = (f"{m.strategy or 'staged'}, {k} intermediate stage{'s' if k != 1 else ''} "
            f"then the slots ({k + 1} legs)")
    fmt = lambda d: ", ".join(f"v{vid} ({v[0]:.1f}, {v[1]:.1f})" for vid, v in d.items())  # noqa: E731
    lines = [f"T{s + 1}: {fmt(st)}" for s, st in enumerate(m.stages_m)]
    lines.append(f"slots: {fmt(m.plan_targets_m)}")
    return head, lines
