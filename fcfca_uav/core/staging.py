"""Plans in more than one stage: intermediate formation-wide targets.

When the paper's single transition and its cascade find no plan (dense
reconfigurations: swaps of diagonals, rotations, reversed columns, random
permutations), the formation can still be reconfigured safely by flying through
intermediate target configurations T_1 … T_m, one formation-wide switch after
another, each leg checked exactly by :func:`coordination.evaluate_stages` (the same
check and margin as one transition). This module builds candidate stage sequences;
:func:`fcfca_uav.core.solver.plan` checks them and keeps the fastest.

Building blocks, each with the reason it is safe:

* **Expansion** about the centroid, x ↦ c + s (x − c) with s > 1: every relative
  path is radial and outward, so every pairwise distance only grows.
* **Motion along one axis while the other axis separates**: if every pair's
  coordinates along a direction w differ by at least D, any leg that changes only
  the coordinates along u ⊥ w keeps every pair at least D apart (the w part of the
  relative position is constant).
* **Contraction** of a safe configuration B, from c + s (b − c) to b: every
  relative path is radial, ending at b_ij, so it stays at least ‖b_ij‖ apart.

Candidates (all deterministic):

``rotation``
    the slots rotated about the centroid in K equal steps from the rotation that
    best maps the target shape onto the present one (Procrustes) to none; a rigid
    rotation by θ keeps every pair at least ‖q_ij‖ cos(θ/2) apart. Solves swaps of
    diagonals, a grid turned 180°, a reversed column.
``batches``
    vehicles move to their slots in groups while the others hold (greedy: the
    largest group whose legs clear the others, in order of distance to go).
``lanes``
    the complete fallback: expand until the projections on a direction u are D
    apart, shift every vehicle along w ⊥ u onto its own lane (D apart), move
    along u to the target's (expanded) u coordinates, shift along w onto the
    expanded targets, contract onto the targets. Every leg is one of the building
    blocks above, so the plan exists whenever the targets are more than
    d_s + margin apart (D leaves room for the formed band k_c σ at every switch).
"""

from __future__ import annotations

import math

import numpy as np

from .coordination import evaluate_stages
from .params import FormationParams

#: Consecutive configurations closer than this (metres, every vehicle) are one stage.
SAME_CONFIG_TOL_M = 1e-6


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def dedupe(pos: np.ndarray, stages: list[np.ndarray], tgt: np.ndarray) -> list[np.ndarray]:
    """Drop stages equal to the one before (or to the start), and a last stage equal to the targets."""
    out: list[np.ndarray] = []
    prev = pos
    for s in stages:
        if np.max(np.abs(s - prev)) <= SAME_CONFIG_TOL_M:
            continue
        out.append(np.asarray(s, float))
        prev = s
    while out and np.max(np.abs(out[-1] - tgt)) <= SAME_CONFIG_TOL_M:
        out.pop()
    return out


def pinned(stages: list[np.ndarray], tgt: np.ndarray, immovable) -> list[np.ndarray]:
    """The stages with every immovable vehicle's row (indices) set to its target, where
    it is: the constructions move every vehicle, an immovable one may not move. Pinned,
    a construction loses the guarantee its module docstring gives it (the vehicle that
    stays may sit in a lane), so only the exact check (:func:`robust_ok`) decides."""
    if not immovable:
        return stages
    idx = sorted(immovable)
    out = []
    for st in stages:
        st = np.array(st, float)
        st[idx] = tgt[idx]
        out.append(st)
    return out


def switch_clearance(params: FormationParams) -> float:
    """D: the separation the constructions aim for, d_s + margin plus twice the
    widest formed band (a switch happens anywhere within k_c σ of a stage)."""
    return float(params.clearance_required_m.max() + 2.0 * params.formed_radius_m.max()
                 + 1e-6 * max(1.0, params.mu_m))


def estimate_time_s(pos: np.ndarray, stages: list[np.ndarray], tgt: np.ndarray,
                    params: FormationParams, speed_mps: float | None) -> float:
    """Forming-time estimate of a plan: per leg, the longest slot-relative path over
    ``speed_mps`` plus the model-(9) approach time ln(e₀ / k_cσ) / k_qp.

    Without a speed (``None``) the first term is in metres (time at 1 m/s); the
    estimate only ranks plans of one problem."""
    v = float(speed_mps) if speed_mps else 1.0
    r = float(max(params.formed_radius_m.max(), 1e-9))
    total = 0.0
    prev = pos
    for cfg in list(stages) + [tgt]:
        d = cfg - prev
        d = d - d.mean(axis=0, keepdims=True)       # a common translation costs no relative motion
        longest = float(np.linalg.norm(d, axis=1).max())
        total += longest / v + math.log(max(longest / r, 1.0)) / params.k_qp
        prev = cfg
    return total


def inside_corridor(params: FormationParams, stages: list[np.ndarray]) -> bool:
    """Every stage target within the corridor (when there is one)."""
    if params.corridor_m is None:
        return True
    c = np.asarray(params.corridor_center_m)
    for s in stages:
        lat = (s - c[None]) @ params.lateral_unit
        if np.any(np.abs(lat) > params.corridor_m + 1e-9):
            return False
    return True


def robust_ok(pos: np.ndarray, stages: list[np.ndarray], tgt: np.ndarray, params: FormationParams) -> bool:
    """The exact check from the positions, and also from every stage exactly formed.

    The guidance switches stages only when the rest of the plan passes the exact
    check from the measured positions; requiring it from each stage target itself
    guarantees that a formation which keeps converging on a stage will pass it."""
    if not evaluate_stages(pos, stages, tgt, params).all_ok:
        return False
    for s in range(len(stages)):
        if not evaluate_stages(stages[s], stages[s + 1:], tgt, params).all_ok:
            return False
    return True


def rotation_candidates(pos: np.ndarray, tgt: np.ndarray, params: FormationParams) -> list[list[np.ndarray]]:
    """Stage sequences that turn the slots about the centroid in K steps."""
    ca, cb = pos.mean(axis=0), tgt.mean(axis=0)
    a0, b0 = pos - ca, tgt - cb
    # the rotation phi that best maps b0 onto a0 (2-D Procrustes)
    cross = float(np.sum(b0[:, 0] * a0[:, 1] - b0[:, 1] * a0[:, 0]))
    dot = float(np.sum(b0 * a0))
    if abs(cross) + abs(dot) <= 1e-12:
        return []
    phi = math.atan2(cross, dot)
    if abs(phi) < math.radians(10.0):
        return []
    out = []
    for total in (phi, phi - math.copysign(2.0 * math.pi, phi)):
        for k in (2, 3, 4, 6, 8):
            stages = []
            for s in range(1, k):
                f = 1.0 - s / k
                centre = ca + (s / k) * (cb - ca)
                stages.append(centre + b0 @ _rot(total * f).T)
            out.append(stages)
    return out


def batches_candidate(pos: np.ndarray, tgt: np.ndarray, params: FormationParams,
                      max_stages: int = 24) -> list[np.ndarray] | None:
    """Greedy groups: each stage moves the largest set of vehicles whose straight
    legs keep D from everyone (the rest hold); None when no vehicle can move."""
    n = len(pos)
    clear = params.clearance_required_m + 2.0 * params.formed_radius_m
    x = pos.copy()
    stages: list[np.ndarray] = []
    todo = [i for i in range(n) if np.linalg.norm(tgt[i] - x[i]) > SAME_CONFIG_TOL_M]
    while todo:
        if len(stages) >= max_stages:
            return None
        y = x.copy()
        moved: list[int] = []
        order = sorted(todo, key=lambda i: (-float(np.linalg.norm(tgt[i] - x[i])), i))
        for i in order:
            yi = tgt[i]
            a = x - x[i][None]                # relative starts (i to every j)
            b = y - yi[None]                  # relative ends with i moved
            ab = b - a
            den = np.einsum("ij,ij->i", ab, ab)
            t = np.clip(np.where(den > 0, -np.einsum("ij,ij->i", a, ab) / np.where(den > 0, den, 1.0), 0.0), 0, 1)
            d = np.linalg.norm(a + t[:, None] * ab, axis=1)
            d[i] = np.inf
            if np.all(d > clear[i]):
                y[i] = yi
                moved.append(i)
        if not moved:
            return None
        todo = [i for i in todo if i not in moved]
        x = y
        if todo:
            stages.append(y.copy())
    return stages


def _min_gaps(proj: np.ndarray) -> np.ndarray:
    s = np.sort(proj, axis=-1)
    return np.diff(s, axis=-1).min(axis=-1)


def lanes_candidates(pos: np.ndarray, tgt: np.ndarray, params: FormationParams,
                     gap_m: float, tries: int = 6) -> list[list[np.ndarray]]:
    """The lanes construction (module docstring) for the ``tries`` best directions."""
    n = len(pos)
    ca, cb = pos.mean(axis=0), tgt.mean(axis=0)
    a0, b0 = pos - ca, tgt - cb
    ang = np.arange(360) * (math.pi / 360.0) + 0.0173
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)                     # (K, 2)
    pa, pb = u @ a0.T, u @ b0.T                                          # (K, n)
    ga, gb = _min_gaps(pa), _min_gaps(pb)
    with np.errstate(divide="ignore"):
        sa = np.maximum(1.0, gap_m / ga)
        sb = np.maximum(1.0, gap_m / gb)
    ext_a = np.linalg.norm(a0, axis=1).max()
    ext_b = np.linalg.norm(b0, axis=1).max()
    size = sa * ext_a + sb * ext_b + n * gap_m
    order = np.argsort(size, kind="stable")
    out = []
    for kk in order[:tries]:
        if not np.isfinite(size[kk]):
            break
        uu = u[kk]
        ww = np.array([-uu[1], uu[0]])
        big_a = ca + sa[kk] * a0
        big_b = cb + sb[kk] * b0
        au, aw = big_a @ uu, big_a @ ww
        bu = big_b @ uu
        centre_w = 0.5 * (float(ca @ ww) + float(cb @ ww))
        for rank in (_shared_lanes(au, bu, aw, gap_m), _own_lanes(aw)):
            lane = centre_w + (rank - (rank.max()) / 2.0) * gap_m
            s2 = au[:, None] * uu[None] + lane[:, None] * ww[None]
            s3 = bu[:, None] * uu[None] + lane[:, None] * ww[None]
            out.append([big_a, s2, s3, big_b])
    return out


def _own_lanes(aw: np.ndarray) -> np.ndarray:
    """One lane per vehicle, in the order of the vehicles across the lanes now."""
    n = len(aw)
    rank = np.empty(n)
    rank[np.lexsort((np.arange(n), aw))] = np.arange(n)
    return rank


def _shared_lanes(au: np.ndarray, bu: np.ndarray, aw: np.ndarray, gap_m: float) -> np.ndarray:
    """Lanes shared by vehicles whose stretches along u ([au, bu]) stay ``gap_m``
    apart (two vehicles in one lane then never come closer than that along it):
    greedy interval colouring, fewest lanes; the lanes are then ordered by the mean
    position across them of their vehicles now."""
    lo, hi = np.minimum(au, bu), np.maximum(au, bu)
    order = np.lexsort((np.arange(len(au)), lo))
    ends: list[float] = []
    lane = np.empty(len(au), dtype=int)
    for i in order:
        for k, e in enumerate(ends):
            if e + gap_m <= lo[i]:
                lane[i] = k
                ends[k] = hi[i]
                break
        else:
            lane[i] = len(ends)
            ends.append(hi[i])
    means = np.array([aw[lane == k].mean() for k in range(len(ends))])
    pos = np.empty(len(ends))
    pos[np.lexsort((np.arange(len(ends)), means))] = np.arange(len(ends))
    return pos[lane].astype(float)
