"""Brute-force references for the core tests: iterate the paper's discrete model (9).

These are deliberately naive loops, independent of the closed forms they check.
"""

from __future__ import annotations

import numpy as np


def iterate_pair(q0, c, formed_r: float, t_c: float, k_qp: float, max_steps: int = 200000):
    """Iterate q(k+1) = q(k) + t_c k_qp (c − q(k)) until ‖c − q‖ ≤ formed_r.

    Returns the visited points (including the start), as an array (K, 2).
    """
    q = np.array(q0, dtype=float)
    c = np.asarray(c, dtype=float)
    pts = [q.copy()]
    for _ in range(max_steps):
        if np.linalg.norm(c - q) <= formed_r:
            break
        q = q + t_c * k_qp * (c - q)
        pts.append(q.copy())
    return np.array(pts)


def fly_plan(positions, targets, deltas, formed_r, t_c, k_qp, max_steps=200000):
    """Iterate model (9) for every vehicle: toward c_i + Δc_i, then (one formation-wide
    switch, when every pair whose target moved is within k_c σ_ij of c'_ij) toward c_i.
    Vehicles keep converging after "formed" (the control law does not stop there), so
    the flight goes on until every pair is within 1 cm of c_ij. Returns the minimum
    distance of every pair, (n, n)."""
    x = np.array(positions, float)
    c = np.asarray(targets, float)
    cp = c + np.asarray(deltas, float)
    n = len(x)
    rel = lambda a: a[None, :, :] - a[:, None, :]
    moved = np.linalg.norm(rel(cp) - rel(c), axis=-1) > 1e-9
    dmin = np.full((n, n), np.inf)
    target = cp if moved.any() else c
    restoring = not moved.any()
    off = ~np.eye(n, dtype=bool)
    for _ in range(max_steps):
        d = np.linalg.norm(rel(x), axis=-1)
        dmin = np.minimum(dmin, np.where(off, d, np.inf))
        if not restoring:
            e = np.linalg.norm(rel(cp) - rel(x), axis=-1)
            if np.all(e[moved] <= formed_r[moved]):
                restoring = True
                target = c
        if restoring:
            e = np.linalg.norm(rel(c) - rel(x), axis=-1)
            if np.all(e[off] <= 1e-2):
                break
        x = x + t_c * k_qp * (target - x)
    return dmin


def fly_stages(positions, stages, targets, formed_r, t_c, k_qp, max_steps=400000):
    """Iterate model (9) through intermediate configurations ``stages`` to ``targets``.

    At each stage the formation switches (all vehicles at once) when every pair
    whose relative target changes at that switch is within k_c σ_ij of the stage's
    relative target; after the last switch it converges on the targets until every
    pair is within 1 cm. Returns the minimum distance of every pair, (n, n)."""
    x = np.array(positions, float)
    configs = [np.asarray(s, float) for s in stages] + [np.asarray(targets, float)]
    n = len(x)
    rel = lambda a: a[None, :, :] - a[:, None, :]
    off = ~np.eye(n, dtype=bool)
    dmin = np.full((n, n), np.inf)
    s = 0
    for _ in range(max_steps):
        d = np.linalg.norm(rel(x), axis=-1)
        dmin = np.minimum(dmin, np.where(off, d, np.inf))
        target = configs[s]
        if s + 1 < len(configs):
            changes = np.linalg.norm(rel(configs[s + 1]) - rel(target), axis=-1) > 1e-9
            e = np.linalg.norm(rel(target) - rel(x), axis=-1)
            if np.all(e[changes] <= formed_r[changes]):
                s += 1
                continue
        else:
            e = np.linalg.norm(rel(target) - rel(x), axis=-1)
            if np.all(e[off] <= 1e-2):
                break
        x = x + t_c * k_qp * (target - x)
    return dmin
