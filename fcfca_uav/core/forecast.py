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

import math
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
    Works component by component on contiguous n×n arrays, in place where it can
    (the closed form is the same as
    :func:`fcfca_uav.core.geometry.segment_min_distance`, tested equal).
    """
    mode = ForecastMode(mode)
    p = np.asarray(positions_m, dtype=float)
    t = np.asarray(targets_m, dtype=float)
    n = p.shape[0]
    if mode is ForecastMode.SAFE and n <= SCALAR_MAX_N:
        return _forecast_scalar(p, t, params)
    px, py, tx, ty = p[:, 0], p[:, 1], t[:, 0], t[:, 1]
    qx = px[None, :] - px[:, None]
    qy = py[None, :] - py[:, None]
    ex = (tx[None, :] - tx[:, None]) - qx
    ey = (ty[None, :] - ty[:, None]) - qy
    ee = ex * ex
    ee += ey * ey
    # exact minimum of |q + s (c − q)| over s in [0, 1]
    s = qx * ex
    s += qy * ey
    np.negative(s, out=s)
    np.divide(s, ee, out=s, where=ee > 0)
    s[ee == 0] = 0.0
    np.clip(s, 0.0, 1.0, out=s)
    if mode is ForecastMode.PAPER:
        hit = theorem1_paper(np.stack([qx, qy], axis=-1), np.stack([qx + ex, qy + ey], axis=-1),
                             params.formed_radius_m, params.d_s_ij_m)
    ex *= s
    ex += qx
    ey *= s
    ey += qy
    ex *= ex
    ey *= ey
    ex += ey
    dmin = np.sqrt(ex, out=ex)
    if mode is ForecastMode.SAFE:
        r = params.formed_radius_m
        hit = (ee > r * r) & (dmin <= params.d_s_ij_m)
    np.fill_diagonal(dmin, np.inf)
    iu, ju = np.nonzero(np.triu(hit, 1))
    pairs = tuple(zip(iu.tolist(), ju.tolist()))
    dmin.setflags(write=False)
    return Forecast(collisions=pairs, min_distance_m=dmin, mode=mode)


#: Formations up to this size are forecast pair by pair in plain floats (numpy's cost
#: per call is most of the time on arrays this small); the same operations in the
#: same order as :func:`forecast`'s arrays, so the same bits (tested).
SCALAR_MAX_N = 10


def _forecast_scalar(p: np.ndarray, t: np.ndarray, params: FormationParams) -> Forecast:
    """:func:`forecast` in ``"safe"`` mode, one pair (i < j) at a time; (j, i) is the
    mirror (every vector negated exactly: the same distance)."""
    n = p.shape[0]
    px, py = p[:, 0].tolist(), p[:, 1].tolist()
    tx, ty = t[:, 0].tolist(), t[:, 1].tolist()
    r = params.formed_radius_m.tolist()
    ds = params.d_s_ij_m.tolist()
    dmin = [math.inf] * (n * n)
    pairs = []
    sqrt = math.sqrt
    for i in range(n):
        for j in range(i + 1, n):
            qx = px[j] - px[i]
            qy = py[j] - py[i]
            ex = (tx[j] - tx[i]) - qx
            ey = (ty[j] - ty[i]) - qy
            ee = ex * ex + ey * ey
            s = -(qx * ex + qy * ey)
            s = s / ee if ee > 0 else 0.0
            s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
            dx = ex * s + qx
            dy = ey * s + qy
            d = sqrt(dx * dx + dy * dy)
            dmin[i * n + j] = dmin[j * n + i] = d
            rr = r[i][j]
            if ee > rr * rr and d <= ds[i][j]:
                pairs.append((i, j))
    out = np.array(dmin).reshape(n, n)
    out.setflags(write=False)
    return Forecast(collisions=tuple(pairs), min_distance_m=out, mode=ForecastMode.SAFE)


def forecast_reference(positions_m, targets_m, params: FormationParams,
                       mode: ForecastMode | str = ForecastMode.SAFE,
                       pairs=None) -> tuple[tuple[int, int], ...]:
    """Plain per-pair loop with the same meaning as :func:`forecast` (tests and benchmarks).

    ``pairs`` optionally restricts the loop to some (i, j) with i < j.
    """
    mode = ForecastMode(mode)
    p = np.asarray(positions_m, dtype=float)
    t = np.asarray(targets_m, dtype=float)
    out = []
    if pairs is None:
        pairs = ((i, j) for i in range(len(p)) for j in range(i + 1, len(p)))
    for i, j in pairs:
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
