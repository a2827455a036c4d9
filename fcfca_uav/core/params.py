"""Formation parameters of FCFCA and their validation.

Symbols follow the paper (Sections II and III):

* ``sigma_m[i]`` — σ_i, standard deviation of the relative distance held by vehicle i
  (Lemma 1). Pairs combine as σ_ij² = σ_i² + σ_j² (eq. 1).
* ``k_c`` — formation configuration coefficient: a pair has *formed* its relative
  target when ‖c_ij − q_ij‖ ≤ k_c σ_ij (eq. 5).
* ``d_s_m`` — relative safe distance d_sij, global or per pair (symmetric matrix).
* ``mu_m`` — expected formation distance μ_ij.
* ``margin_m`` — extra clearance a transition plan must keep beyond d_s (default 0).
* ``t_c_s``, ``k_qp`` — prediction step and proportionality coefficient of the
  prediction model (9); m = 1 − t_c·k_qp must lie in (0, 1) (eq. 13).

Two design-phase conditions are enforced here, each with an error naming the key:
``0 < 1 − t_c·k_qp < 1`` and ``μ − k_c σ_ij > d_s`` for every pair.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ParameterError
from .validate import non_negative


def _finite_positive(key: str, value: float, allow_zero: bool = False) -> float:
    return non_negative(value, key, allow_zero=allow_zero)


@dataclass(frozen=True)
class FormationParams:
    """Validated FCFCA parameters for an n-vehicle formation.

    ``sigma_m`` holds σ_i per vehicle (metres), in the order of the formation's
    vehicles. ``d_s_m`` is a scalar (metres, every pair) or an n×n symmetric matrix.
    ``heading_rad`` is the formation heading in the shared horizontal frame
    (0 = north, clockwise positive, as yaw in NED); ``lateral_only`` restricts
    transition vectors to the direction perpendicular to it. ``corridor_m`` is the
    optional half-width of the safe corridor, measured laterally from
    ``corridor_center_m`` (a point of the shared frame, metres north/east).
    """

    sigma_m: tuple[float, ...]
    k_c: float
    d_s_m: float | tuple[tuple[float, ...], ...]
    mu_m: float
    t_c_s: float
    k_qp: float
    lateral_only: bool = True
    heading_rad: float = 0.0
    corridor_m: float | None = None
    corridor_center_m: tuple[float, float] = (0.0, 0.0)
    margin_m: float = 0.0
    _d_s: np.ndarray = field(init=False, repr=False, compare=False)
    _sigma_ij: np.ndarray = field(init=False, repr=False, compare=False)
    _formed_r: np.ndarray = field(init=False, repr=False, compare=False)
    _clear: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        sig = tuple(_finite_positive(f"vehicle[{i}].sigma_m", s, allow_zero=True)
                    for i, s in enumerate(self.sigma_m))
        n = len(sig)
        if n < 2:
            raise ParameterError("vehicle", f"a formation needs at least 2 vehicles, got {n}")
        object.__setattr__(self, "sigma_m", sig)
        object.__setattr__(self, "k_c", _finite_positive("k_c", self.k_c, allow_zero=True))
        object.__setattr__(self, "mu_m", _finite_positive("mu_m", self.mu_m))
        object.__setattr__(self, "t_c_s", _finite_positive("t_c_s", self.t_c_s))
        object.__setattr__(self, "k_qp", _finite_positive("k_qp", self.k_qp))
        m = 1.0 - self.t_c_s * self.k_qp
        if not 0.0 < m < 1.0:
            raise ParameterError(
                "k_qp", f"m = 1 - t_c_s*k_qp = {m:.6g} must lie in (0, 1) (eq. 13): "
                f"t_c_s={self.t_c_s}, k_qp={self.k_qp}")
        if not math.isfinite(float(self.heading_rad)):
            raise ParameterError("heading_deg", "must be finite")
        if self.corridor_m is not None:
            object.__setattr__(self, "corridor_m", _finite_positive("corridor_m", self.corridor_m))
        object.__setattr__(self, "margin_m", _finite_positive("margin_m", self.margin_m, allow_zero=True))
        cc = tuple(float(x) for x in self.corridor_center_m)
        if len(cc) != 2 or not all(math.isfinite(x) for x in cc):
            raise ParameterError("corridor_center_m", "must be two finite numbers [north, east]")
        object.__setattr__(self, "corridor_center_m", cc)

        s = np.asarray(sig, dtype=float)
        with np.errstate(over="ignore"):
            sigma_ij = np.hypot(s[:, None], s[None, :])
        if not np.all(np.isfinite(sigma_ij)):
            raise ParameterError(f"vehicle[{int(np.argmax(s))}].sigma_m", "too large: sigma_ij overflows")
        if np.isscalar(self.d_s_m) or isinstance(self.d_s_m, (int, float)):
            d_s = np.full((n, n), _finite_positive("d_s_m", self.d_s_m))
        else:
            d_s = np.asarray(self.d_s_m, dtype=float)
            if d_s.shape != (n, n):
                raise ParameterError("d_s_m", f"per-pair matrix must be {n}x{n}, got {d_s.shape}")
            if not np.all(np.isfinite(d_s)) or np.any(d_s[~np.eye(n, dtype=bool)] <= 0):
                raise ParameterError("d_s_m", "every off-diagonal entry must be finite and > 0")
            if not np.allclose(d_s, d_s.T):
                raise ParameterError("d_s_m", "per-pair matrix must be symmetric")
        np.fill_diagonal(d_s, 0.0)
        with np.errstate(over="ignore"):       # 1e308-sized inputs: an infinite k_c*sigma fails below
            margin = self.mu_m - self.k_c * sigma_ij - d_s
        off = ~np.eye(n, dtype=bool)
        bad = np.argwhere(off & (margin <= 0))
        if bad.size:
            i, j = (int(x) for x in bad[0])
            raise ParameterError(
                "mu_m", f"design condition mu - k_c*sigma_ij > d_s fails for pair ({i}, {j}): "
                f"{self.mu_m} - {self.k_c}*{sigma_ij[i, j]:.4g} = "
                f"{margin[i, j] + d_s[i, j]:.4g} <= d_s = {d_s[i, j]:.4g}")
        d_s.setflags(write=False)
        sigma_ij.setflags(write=False)
        object.__setattr__(self, "_d_s", d_s)
        object.__setattr__(self, "_sigma_ij", sigma_ij)
        clear = d_s + self.margin_m
        np.fill_diagonal(clear, 0.0)
        clear.setflags(write=False)
        object.__setattr__(self, "_clear", clear)
        formed_r = self.k_c * sigma_ij
        formed_r.setflags(write=False)
        object.__setattr__(self, "_formed_r", formed_r)

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return len(self.sigma_m)

    @property
    def m(self) -> float:
        """m = 1 − t_c·k_qp of eq. (13)."""
        return 1.0 - self.t_c_s * self.k_qp

    @property
    def sigma_ij_m(self) -> np.ndarray:
        """n×n matrix of σ_ij (eq. 1), metres; read-only."""
        return self._sigma_ij

    @property
    def d_s_ij_m(self) -> np.ndarray:
        """n×n matrix of d_sij, metres (zero diagonal); read-only."""
        return self._d_s

    @property
    def clearance_required_m(self) -> np.ndarray:
        """n×n matrix of d_sij + margin: what a transition plan must keep between a pair.

        ``margin_m`` (default 0, the paper's own criterion) lets a deployment plan
        with room for what model (9) does not see: position-holding noise and
        tracking lag. The forecast itself keeps Definition 3 (d ≤ d_s)."""
        return self._clear

    @property
    def formed_radius_m(self) -> np.ndarray:
        """n×n matrix of k_c σ_ij: a pair within this of its target has formed; read-only."""
        return self._formed_r

    @property
    def heading_unit(self) -> np.ndarray:
        """Unit vector of the formation heading, [north, east]."""
        return np.array([math.cos(self.heading_rad), math.sin(self.heading_rad)])

    @property
    def lateral_unit(self) -> np.ndarray:
        """Unit vector perpendicular to the heading, to its right, [north, east]."""
        return np.array([-math.sin(self.heading_rad), math.cos(self.heading_rad)])

    def check_targets(self, targets_m: np.ndarray) -> None:
        """Reject a target configuration whose formed pairs could sit inside d_s.

        The paper's design condition μ_ij − k_c σ_ij > d_sij, with μ_ij = ‖c_ij‖ the
        pair's distance in the target configuration: once formed, a pair is within
        k_c σ_ij of c_ij, so it can only be safe if ‖c_ij‖ − k_c σ_ij > d_sij.
        Raises :class:`ParameterError` naming the pair.
        """
        c = np.asarray(targets_m, dtype=float)
        if c.shape != (self.n, 2) or not np.all(np.isfinite(c)):
            raise ParameterError("target_m", f"need {self.n} finite [north, east] targets")
        dist = np.linalg.norm(c[None, :, :] - c[:, None, :], axis=-1)
        margin = dist - self.formed_radius_m - self._d_s
        off = ~np.eye(self.n, dtype=bool)
        bad = np.argwhere(off & (margin <= 0))
        if bad.size:
            i, j = (int(x) for x in bad[0])
            raise ParameterError(
                f"vehicle[{j}].target_m",
                f"targets of vehicles {i} and {j} are {dist[i, j]:.4g} m apart; "
                f"formed pairs need more than k_c*sigma_ij + d_s = "
                f"{self.formed_radius_m[i, j] + self._d_s[i, j]:.4g} m")
