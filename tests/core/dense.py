"""Dense reconfigurations used by the planner tests and the benchmark."""

from __future__ import annotations

import numpy as np

from fcfca_uav.core import FormationParams


def quad_params(n: int, lateral_only: bool = True) -> FormationParams:
    """Small multirotors (as scenarios/quad_column_swap.toml): 12 m spacing, d_s 4 m."""
    return FormationParams(sigma_m=(0.6,) * n, k_c=1.0, d_s_m=4.0, mu_m=12.0, t_c_s=0.02, k_qp=0.8,
                           lateral_only=lateral_only, margin_m=0.85)


def grid_params(n: int, lateral_only: bool = True) -> FormationParams:
    """The issue's grid: 1000 m spacing, d_s 300 m, sigma 50 m."""
    return FormationParams(sigma_m=(50.0,) * n, k_c=1.0, d_s_m=300.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7,
                           lateral_only=lateral_only)


def square(spacing: float = 12.0):
    """A square whose two diagonals swap at once (each vehicle to the opposite corner)."""
    h = spacing / 2.0
    pos = np.array([[h, -h], [h, h], [-h, h], [-h, -h]])
    return pos, pos[[2, 3, 0, 1]]


def grid(rows: int, cols: int, spacing: float) -> np.ndarray:
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return np.stack([-r.ravel() * spacing, c.ravel() * spacing], axis=1).astype(float)


def grid_rotated_180(spacing: float = 12.0):
    pos = grid(3, 3, spacing)
    return pos, pos[::-1].copy()


def column_reversed(n: int = 8, spacing: float = 12.0):
    pos = np.stack([-np.arange(n) * spacing, np.zeros(n)], axis=1)
    return pos, pos[::-1].copy()


def random_permutation(n: int, seed: int, spacing: float = 1000.0):
    """n vehicles of a near-square grid (10 wide), their slots permuted at random."""
    cols = min(10, n)
    rows = -(-n // cols)
    pos = grid(rows, cols, spacing)[:n]
    rng = np.random.default_rng(seed)
    return pos, pos[rng.permutation(n)]
