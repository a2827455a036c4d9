"""Collision forecast (Theorem 1) over all pairs of a formation.

Conventions (the paper's, Section II.A): q_ij = q_j − q_i is the position of v_j
relative to v_i and c_ij = c_j − c_i its relative target. Model (9) drives q_ij
along the straight line from q_ij(0) to c_ij (eq. 15), so the pair's predicted
distance is the distance of that segment to the origin.

Two modes:

``"paper"``
    Theorem 1, eq. (7), exactly as printed: a collision is forecast iff (a), (b),
    (c) and (d) all hold. The paper argues Conditions (I) (minimum at the formed
    point) and (II) (minimum at the start) cannot happen in practice and drops them.

``"safe"`` (default)
    The exact predicted minimum over the whole approach: a collision is forecast
    iff the pair has not formed (‖c_ij − q_ij‖ > k_c σ_ij, eq. 5) and the minimum
    distance of the segment [q_ij, c_ij] to the origin is ≤ d_sij. This catches
    Conditions (I) and (II), which do occur once targets are transition targets.
    The segment is taken to c_ij itself, not only to the formed point: vehicles keep
    converging after "formed", and under the validated design condition
    ‖c_ij‖ − k_c σ_ij > d_sij the extra piece cannot change the verdict.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from .geometry import segment_min_distance
from .params import FormationParams


class ForecastMode(str, Enum):
    """Which forecast condition to use; see the module docstring."""

    SAFE = "safe"
    PAPER = "paper"


def pairwise(x: np.ndarray) -> np.ndarray:
    """All relative vectors: ``out[i, j] = x[j] − x[i]`` (the paper's x_ij)."""
    x = np.asarray(x, dtype=float)
    return x[None, :, :] - x[:, None, :]


def theorem1_paper(q: np.ndarray, c: np.ndarray, formed_r: np.ndarray, d_s: np.ndarray) -> np.ndarray:
    """Eq. (7) as printed, vectorised over leading axes; True where a collision is forecast.

    (a) ‖c − q‖ > k_cσ; (b) c·(c − q)/‖c − q‖ > k_cσ; (c) c·q/‖q‖² < 1;
    (d) ‖c‖² − [c·(c − q)]²/‖c − q‖² ≤ d_s². Degenerate inputs (q = c or q = 0)
    make a condition false rather than divide by zero: q = c has formed, and q = 0
    is Condition (II), which the printed theorem does not cover.
    """
    q = np.asarray(q, dtype=float)
    c = np.asarray(c, dtype=float)
    e = c - q
    ne2 = np.einsum("...k,...k->...", e, e)
    ne = np.sqrt(ne2)
    nq2 = np.einsum("...k,...k->...", q, q)
    ce = np.einsum("...k,...k->...", c, e)
    cq = np.einsum("...k,...k->...", c, q)
    cc = np.einsum("...k,...k->...", c, c)
    safe_ne = np.where(ne > 0, ne, 1.0)
    safe_nq2 = np.where(nq2 > 0, nq2, 1.0)
    a = ne > formed_r
    b = (ne > 0) & (ce / safe_ne > formed_r)
    cond_c = (nq2 > 0) & (cq / safe_nq2 < 1.0)
    d = (ne > 0) & (cc - ce * ce / np.where(ne2 > 0, ne2, 1.0) <= d_s * d_s)
    return a & b & cond_c & d


def predicted_min_distance(q: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Exact minimum predicted distance of a pair whose relative position goes from q to c."""
    return segment_min_distance(q, c)


@dataclass(frozen=True)
class Forecast:
    """Result of a forecast over all pairs.

    ``collisions`` lists (i, j) with i < j in lexicographic order (indices into the
    formation). ``min_distance_m`` is the n×n matrix of exact predicted minimum
    distances (diagonal +inf); it is filled in both modes so that a paper-mode
    forecast can be compared against the exact one.
    """

    collisions: tuple[tuple[int, int], ...]
    min_distance_m: np.ndarray
    mode: ForecastMode


def forecast(positions_m: np.ndarray, targets_m: np.ndarray, params: FormationParams,
             mode: ForecastMode | str = ForecastMode.SAFE) -> Forecast:
    """Forecast every pair of the formation.

    ``positions_m`` and ``targets_m`` are (n, 2) arrays in one shared horizontal
    frame, [north, east] metres (absolute q_i and c_i; only differences matter).
    """
    mode = ForecastMode(mode)
    q = pairwise(positions_m)
    c = pairwise(targets_m)
    n = q.shape[0]
    dmin = predicted_min_distance(q, c)
    np.fill_diagonal(dmin, np.inf)
    if mode is ForecastMode.PAPER:
        hit = theorem1_paper(q, c, params.formed_radius_m, params.d_s_ij_m)
    else:
        not_formed = np.linalg.norm(c - q, axis=-1) > params.formed_radius_m
        hit = not_formed & (dmin <= params.d_s_ij_m)
    iu = np.triu_indices(n, k=1)
    sel = hit[iu]
    pairs = tuple((int(i), int(j)) for i, j in zip(iu[0][sel], iu[1][sel]))
    dmin.setflags(write=False)
    return Forecast(collisions=pairs, min_distance_m=dmin, mode=mode)


def forecast_reference(positions_m, targets_m, params: FormationParams,
                       mode: ForecastMode | str = ForecastMode.SAFE) -> tuple[tuple[int, int], ...]:
    """Plain per-pair loop with the same meaning as :func:`forecast` (tests and benchmarks)."""
    mode = ForecastMode(mode)
    p = np.asarray(positions_m, dtype=float)
    t = np.asarray(targets_m, dtype=float)
    out = []
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            q = p[j] - p[i]
            c = t[j] - t[i]
            r = params.formed_radius_m[i, j]
            ds = params.d_s_ij_m[i, j]
            if mode is ForecastMode.PAPER:
                hit = bool(theorem1_paper(q, c, r, ds))
            else:
                hit = bool(np.linalg.norm(c - q) > r and segment_min_distance(q, c) <= ds)
            if hit:
                out.append((i, j))
    return tuple(out)
