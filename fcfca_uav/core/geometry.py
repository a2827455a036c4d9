"""Closed-form distances of straight relative paths to the origin (vectorised).

A relative path of model (9) is a straight segment in the plane of the relative
position q_ij; the pair collides when the segment comes within d_s of the origin
(the two vehicles at the same place). Everything here is pure numpy and broadcasts
over leading axes, so the same code serves one pair and all pairs of a formation.
"""

from __future__ import annotations

import numpy as np


def segment_min_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimum distance from the origin to the segment [a, b].

    ``a`` and ``b`` are (..., 2) arrays (metres); returns an (...) array. A
    degenerate segment (a == b) gives ‖a‖.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ab = b - a
    den = np.einsum("...k,...k->...", ab, ab)
    num = -np.einsum("...k,...k->...", a, ab)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    p = a + t[..., None] * ab
    return np.linalg.norm(p, axis=-1)


def formed_point(q: np.ndarray, c: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
    """Point where a straight approach from ``q`` to ``c`` first comes within ``radius`` of ``c``.

    That is where model (9) says the pair has formed (‖c − q‖ ≤ k_c σ, eq. 5). A
    start already within ``radius`` is returned unchanged.
    """
    q = np.asarray(q, dtype=float)
    c = np.asarray(c, dtype=float)
    e = c - q
    dist = np.linalg.norm(e, axis=-1)
    r = np.broadcast_to(np.asarray(radius, dtype=float), dist.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(dist > r, 1.0 - r / np.where(dist > 0, dist, 1.0), 0.0)
    return q + frac[..., None] * e


def opening(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """True where the distance to the origin does not decrease along [a, b] from a.

    Used for pairs already inside d_s: such a leg cannot avoid the present breach,
    but it is acceptable when it only opens the distance.
    """
    a = np.asarray(a, dtype=float)
    ab = np.asarray(b, dtype=float) - a
    return np.einsum("...k,...k->...", a, ab) >= 0.0


def segment_min_distance_xy(ax, ay, bx, by) -> np.ndarray:
    """:func:`segment_min_distance` on separate components (same result; fewer
    temporaries, for the planner's inner loops)."""
    dx = bx - ax
    dy = by - ay
    den = dx * dx + dy * dy
    num = -(ax * dx + ay * dy)             # 0 wherever den is 0 (then dx = dy = 0)
    t = num / np.where(den > 0.0, den, 1.0)
    t = np.minimum(np.maximum(t, 0.0), 1.0)
    px = ax + t * dx
    py = ay + t * dy
    return np.sqrt(px * px + py * py)
