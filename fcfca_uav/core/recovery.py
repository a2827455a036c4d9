"""A lost vehicle as an obstacle whose uncertainty grows, and the configuration without it (pure).

When a vehicle's companion dies its setpoint stream stops and its autopilot's own
offboard-loss failsafe takes it over. What the autopilot then does bounds where the
vehicle can be, and that bound is all the others know about it:

* **PX4** leaves OFFBOARD ``COM_OF_LOSS_T`` (default 1 s) after the last setpoint and
  flies the action of ``COM_OBL_RC_ACT`` (0 Position, 1 Altitude, 2 Manual, 3 Return,
  4 Land, 5 Hold, 6 Terminate, 7 Disarm; without a pilot Position/Altitude/Manual fall
  back to Hold). A multirotor in Hold brakes and holds its position; a fixed-wing in
  Hold circles the point where it entered the mode at ``NAV_LOITER_RAD``.
* **ArduPilot** Copter in GUIDED stops a velocity target ``GUID_TIMEOUT`` (default 3 s)
  after the last one and holds position; Plane in GUIDED flies to its guided waypoint
  (on entering the mode, the position it was at) and loiters around it at
  ``WP_LOITER_RAD`` -- it never stops.

(PX4 user guide, Offboard mode: "If the connection is lost, after a timeout
(COM_OF_LOSS_T) the vehicle will ... perform the failsafe action COM_OBL_RC_ACT";
ArduPilot ``ArduCopter/mode_guided.cpp``, ``ArduPlane/mode_guided.cpp``.)

The model (:class:`LostVehicle`), from its last known position p and velocity v
(the last peer state heard, at ``last_t_s``) and the time since, age τ:

* it flew on along v until its failsafe, at most ``failsafe_after_s`` (the larger of
  the two timeouts, 3 s: which autopilot, and whether it had already slowed, is not
  known); a multirotor then brakes at ``brake_accel_mps2`` or more. The point where it
  ended lies on the segment from p along v of length
  ``reach(τ) = min(|v| τ, |v| T + |v|^2 / 2a)`` (multirotor) or ``min(|v| τ, |v| T)``
  (fixed-wing: its loiter centre);
* the obstacle is the disk around the middle of that segment, radius
  ``reach/2 + drift(τ)`` for a multirotor, ``reach/2 + loiter_radius_m + drift(τ)``
  for a fixed-wing (its whole loiter circle is the obstacle), with
  ``drift(τ) = min(drift_mps τ, drift_max_m)``: position holding on GPS wanders, and
  the wandering is bounded (a multirotor whose companion died stops: bounded drift).

The radius grows with τ and is bounded: a plan is checked with the radius at the end
of its horizon (``age at t_start + horizon_s``), so it holds for as long as the plan is
flown.

How the planner sees it:

* the lost vehicle is a vehicle of the formation whose target is its obstacle centre,
  and it is **immovable** (:func:`fcfca_uav.core.solver.plan`'s ``immovable``): never the
  mover of a coordinated pair, its own slot, its place on every stage -- its companion
  cannot fly anything, so its transition vector is exactly zero and the others detour
  around it (without that input the cheapest plan often moved it, and the consensus
  refused such a plan: the six-vehicle swap with v3 lost had no re-formation). The
  companion also anchors the formation reference on it (:func:`anchor_offset`), so
  that it is, by definition, at its active target, and every relative path to it is
  the straight line the check reasons about;
* its safe distance to every other vehicle is ``d_s + radius`` (:func:`obstacle_params`,
  a per-pair d_s matrix), so the exact check keeps every path d_s + margin from the
  whole obstacle disk.

Decisions where the paper is silent (it has no lost vehicles):

* **The configuration without it** is the configuration the others were commanded,
  unchanged in shape (their slots), translated as one by the smallest offset that
  keeps every slot clear of the obstacle (k_c σ_ij + d_s + radius, the design
  condition) and inside the corridor (:func:`reform_targets`); the lost vehicle's
  slot stays empty. The shape is what the mission asked for; a translation is what the
  lost vehicle's place costs.
* **μ**: the design-phase condition μ − k_c σ_ij > d_sij is raised with the enlarged
  pairs (μ is then max(μ, d_sij + k_c σ_ij) + 1 mm): the condition that matters for the
  new slots is the one :meth:`FormationParams.check_targets` checks on the slots
  themselves, and it is checked.
* Two lost vehicles: their pair is not checked (neither can be told anything; their
  d_s is set to 1 mm).
* A moving formation (fixed-wings: cruise velocity v_ref ≠ 0) leaves the loiter circle
  behind at v_ref: in the formation's frame the obstacle moves, which a checked plan
  of model (9) (static relative targets) cannot describe (:func:`relative_obstacle`,
  the disk that covers its sweep over a horizon H, grows by |v_ref|·H/2: hundreds of
  metres). So a cruising formation is re-formed **once the disk is behind it**: the plan
  leaves the lost vehicle's pairs unchecked (:func:`excluded_params`) and is flown only
  when every point of every other vehicle's legs (its position, transition target and
  slot) is ahead of the disk's leading edge by d_s + margin (:func:`ahead_of_disk`).
  The disk only recedes in that frame, so what is ahead of it now stays ahead; until then
  the others hold (fly the cruise velocity) as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from .errors import FcfcaError, ParameterError
from .params import FormationParams
from .validate import non_negative

__all__ = ["LostKind", "FailsafeModel", "LostVehicle", "RecoveryError", "obstacle_params", "relative_obstacle",
           "excluded_params", "ahead_of_disk",
           "reform_targets", "reform_candidates", "anchor_offset", "LOST_PAIR_D_S_M"]

#: d_s of a pair of two lost vehicles (not checked: see the module docstring).
LOST_PAIR_D_S_M = 1e-3


class LostKind(str, Enum):
    """What the lost vehicle's autopilot does without its companion."""

    MULTIROTOR = "multirotor"     # stops and holds position
    FIXED_WING = "fixed_wing"     # loiters around where it was


class RecoveryError(FcfcaError):
    """No configuration without the lost vehicle(s) exists within the search."""


@dataclass(frozen=True)
class FailsafeModel:
    """The bounds of the model (module docstring). Defaults: ArduPilot's GUID_TIMEOUT
    (3 s, PX4's COM_OF_LOSS_T is 1 s), a braking deceleration well below what a
    multirotor can do (1 m/s^2), GPS position-hold wander of 0.1 m/s up to 3 m, and
    the fixed-wing loiter radius of PX4 NAV_LOITER_RAD / ArduPlane WP_LOITER_RAD
    (80 m by default; set it to the vehicles' value)."""

    failsafe_after_s: float = 3.0
    brake_accel_mps2: float = 1.0
    drift_mps: float = 0.1
    drift_max_m: float = 3.0
    loiter_radius_m: float = 80.0

    def __post_init__(self) -> None:
        for k in ("failsafe_after_s", "drift_mps", "drift_max_m", "loiter_radius_m"):
            object.__setattr__(self, k, non_negative(getattr(self, k), k, allow_zero=True))
        object.__setattr__(self, "brake_accel_mps2", non_negative(self.brake_accel_mps2, "brake_accel_mps2", allow_zero=False))


@dataclass(frozen=True)
class LostVehicle:
    """One lost vehicle: last known state (shared frame, [north, east] m and m/s, at
    formation time ``last_t_s``), its kind, and the failsafe model."""

    vehicle_id: int
    kind: LostKind
    last_t_s: float
    last_pos_m: tuple[float, float]
    last_vel_mps: tuple[float, float]
    model: FailsafeModel = FailsafeModel()

    def age_s(self, t_s: float) -> float:
        return max(0.0, float(t_s) - self.last_t_s)

    def reach_m(self, t_s: float) -> float:
        """How far along its last velocity it may have got by ``t_s``."""
        v = math.hypot(*self.last_vel_mps)
        m = self.model
        most = v * m.failsafe_after_s
        if self.kind is LostKind.MULTIROTOR:
            most += v * v / (2.0 * m.brake_accel_mps2)
        return min(v * self.age_s(t_s), most)

    def drift_m(self, t_s: float) -> float:
        return min(self.model.drift_mps * self.age_s(t_s), self.model.drift_max_m)

    def center_m(self, t_s: float) -> np.ndarray:
        """Centre of the obstacle disk at ``t_s`` (shared frame)."""
        p = np.asarray(self.last_pos_m, float)
        v = np.asarray(self.last_vel_mps, float)
        s = float(np.linalg.norm(v))
        if s == 0.0:
            return p
        return p + v / s * (self.reach_m(t_s) / 2.0)

    def radius_m(self, t_s: float) -> float:
        """Radius of the obstacle disk at ``t_s``: grows with the age, bounded."""
        r = self.reach_m(t_s) / 2.0 + self.drift_m(t_s)
        if self.kind is LostKind.FIXED_WING:
            r += self.model.loiter_radius_m
        return r

    def bound_radius_m(self) -> float:
        """The radius it grows to (its limit for large ages)."""
        return self.radius_m(self.last_t_s + 1e9)


def relative_obstacle(center_m, radius_m: float, ref_velocity_mps, horizon_s: float) -> tuple[np.ndarray, float]:
    """The obstacle in the formation frame over ``horizon_s``: a ground-fixed disk seen
    from a reference moving at ``ref_velocity_mps`` sweeps back along −v_ref; the disk
    returned covers that sweep (module docstring). For a hovering formation: itself."""
    c = np.asarray(center_m, float)
    v = np.asarray(ref_velocity_mps, float)
    s = float(np.linalg.norm(v))
    h = non_negative(horizon_s, "horizon_s", allow_zero=True)
    return c - v * h / 2.0, float(radius_m) + s * h / 2.0


def obstacle_params(params: FormationParams, radius_m: dict[int, float]) -> FormationParams:
    """``params`` with every pair of a lost vehicle (index -> obstacle radius) given the
    safe distance d_s + radius (two lost vehicles: :data:`LOST_PAIR_D_S_M`), and μ
    raised to keep the design-phase condition (module docstring)."""
    n = params.n
    d_s = np.array(params.d_s_ij_m, float)
    for k, r in radius_m.items():
        if not 0 <= k < n:
            raise ParameterError("lost vehicle", f"index {k} is not in a formation of {n}")
        r = non_negative(r, f"lost vehicle {k} radius_m", allow_zero=True)
        d_s[k, :] += r
        d_s[:, k] += r
    lost = sorted(radius_m)
    for a in lost:
        for b in lost:
            d_s[a, b] = LOST_PAIR_D_S_M
    np.fill_diagonal(d_s, 0.0)
    off = ~np.eye(n, dtype=bool)
    need = float(np.max((d_s + params.formed_radius_m)[off]))
    mu = max(params.mu_m, need + 1e-3)
    return FormationParams(sigma_m=params.sigma_m, k_c=params.k_c, d_s_m=tuple(map(tuple, d_s)), mu_m=mu,
                           t_c_s=params.t_c_s, k_qp=params.k_qp, lateral_only=params.lateral_only,
                           heading_rad=params.heading_rad, corridor_m=params.corridor_m,
                           corridor_center_m=params.corridor_center_m, margin_m=params.margin_m)


def excluded_params(params: FormationParams, lost) -> FormationParams:
    """``params`` with every pair of a lost vehicle (indices) left unchecked (d_s
    :data:`LOST_PAIR_D_S_M`): for a cruising formation, whose lost vehicle is kept clear by
    :func:`ahead_of_disk` instead (module docstring)."""
    n = params.n
    d_s = np.array(params.d_s_ij_m, float)
    for k in lost:
        if not 0 <= k < n:
            raise ParameterError("lost vehicle", f"index {k} is not in a formation of {n}")
        d_s[k, :] = LOST_PAIR_D_S_M
        d_s[:, k] = LOST_PAIR_D_S_M
    np.fill_diagonal(d_s, 0.0)
    return FormationParams(sigma_m=params.sigma_m, k_c=params.k_c, d_s_m=tuple(map(tuple, d_s)), mu_m=params.mu_m,
                           t_c_s=params.t_c_s, k_qp=params.k_qp, lateral_only=params.lateral_only,
                           heading_rad=params.heading_rad, corridor_m=params.corridor_m,
                           corridor_center_m=params.corridor_center_m, margin_m=params.margin_m)


def ahead_of_disk(points_m, center_m, radius_m: float, clearance_m: float, ref_velocity_mps) -> float:
    """How far the rearmost of ``points_m`` (formation frame) is ahead of the leading edge
    of the disk (centre ``center_m``, radius ``radius_m``) plus ``clearance_m``, along the
    cruise direction: > 0 means every point is clear of the disk for ever (it recedes
    along −v_ref in this frame). Needs a cruise velocity."""
    v = np.asarray(ref_velocity_mps, float)
    s = float(np.linalg.norm(v))
    if s == 0.0:
        raise ParameterError("ref_velocity_mps", "a hovering formation's obstacle does not recede")
    along = (np.asarray(points_m, float).reshape(-1, 2) - np.asarray(center_m, float)) @ (v / s)
    return float(along.min() - radius_m - clearance_m)


def _shifts(step_m: float, max_shift_m: float):
    """Candidate translations, smallest first: 0, then rings of ``step_m``, 24 per ring
    from north clockwise (deterministic: every companion searches the same order)."""
    yield np.zeros(2)
    r = step_m
    while r <= max_shift_m + 1e-9:
        for k in range(24):
            a = 2.0 * math.pi * k / 24.0
            yield np.array([r * math.cos(a), r * math.sin(a)])
        r += step_m


def reform_targets(slots_m, obstacles_m: dict[int, np.ndarray], params: FormationParams, *,
                   step_m: float = 2.0, max_shift_m: float = 200.0, positions_m=None) -> tuple[np.ndarray, np.ndarray]:
    """The first of :func:`reform_candidates`; raises :class:`RecoveryError` when there is none."""
    for tgt, t in reform_candidates(slots_m, obstacles_m, params, step_m=step_m, max_shift_m=max_shift_m,
                                    positions_m=positions_m):
        return tgt, t
    raise RecoveryError(f"no translation of the others' slots up to {max_shift_m:g} m keeps them clear of "
                        f"the lost vehicle(s) {sorted(obstacles_m)} and inside the corridor")


def _paths_through(pos: np.ndarray, tgt: np.ndarray, keep, obstacles_m, clear: np.ndarray) -> int:
    """How many straight paths ``pos[i] -> tgt[i]`` of the others come within
    ``clear[k, i]`` of an obstacle k (a path whose closest point is its start only opens
    the distance and does not count)."""
    p, t = pos[keep], tgt[keep]
    d = t - p
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    bad = np.zeros(len(keep), dtype=bool)
    for k, o in obstacles_m.items():
        u = np.clip(np.einsum("ij,ij->i", np.asarray(o, float) - p, d) / dd, 0.0, 1.0)
        dist = np.linalg.norm(p + u[:, None] * d - np.asarray(o, float), axis=1)
        bad |= (dist <= clear[k, keep]) & (u > 0.0)
    return int(bad.sum())


def reform_candidates(slots_m, obstacles_m: dict[int, np.ndarray], params: FormationParams, *,
                      step_m: float = 2.0, max_shift_m: float = 200.0, positions_m=None):
    """The configurations without the lost vehicles, smallest translation first:
    (targets (n, 2), the translation) pairs.

    ``slots_m``: the slots the formation was commanded (relative to the reference);
    ``obstacles_m``: index -> obstacle centre in the same frame (the lost vehicles'
    targets); ``params``: :func:`obstacle_params` (its d_s carries the radii). The
    others' slots are translated together by the smallest offset (ring search) that
    passes :meth:`FormationParams.check_targets` and keeps every slot inside the
    corridor; the caller plans them in this order and flies the first that has a
    checked plan. With ``positions_m`` (the vehicles' positions in the same frame) the
    translations come in the order of how many of the others' straight paths would pass
    within d_s + radius + margin of an obstacle (fewest first, then the smallest
    translation): each such path is one more detour the planner must find, and with the
    lost vehicle among the others some path crosses it for every translation.
    """
    slots = np.asarray(slots_m, float)
    n = params.n
    if slots.shape != (n, 2) or not np.all(np.isfinite(slots)):
        raise ParameterError("slots_m", f"need {n} finite [north, east] slots")
    if not obstacles_m:
        raise ParameterError("obstacles_m", "no lost vehicle")
    lost = sorted(obstacles_m)
    keep = [k for k in range(n) if k not in obstacles_m]
    step = non_negative(step_m, "step_m", allow_zero=False)
    pos = None if positions_m is None else np.asarray(positions_m, float)
    if pos is not None and pos.shape != (n, 2):
        raise ParameterError("positions_m", f"need {n} [north, east] positions")
    ranked = []
    for t in _shifts(step, max_shift_m):
        tgt = slots + t
        for k in lost:
            tgt[k] = np.asarray(obstacles_m[k], float)
        if params.corridor_m is not None:
            lat = (tgt[keep] - np.asarray(params.corridor_center_m)) @ params.lateral_unit
            if np.any(np.abs(lat) > params.corridor_m + 1e-9):
                continue
        try:
            params.check_targets(tgt)
        except ParameterError:
            continue
        if pos is None:
            yield tgt, t
            continue
        ranked.append((_paths_through(pos, tgt, keep, obstacles_m, params.clearance_required_m),
                       round(float(np.linalg.norm(t)), 9), len(ranked), tgt, t))
    ranked.sort(key=lambda r: r[:3])
    for *_, tgt, t in ranked:
        yield tgt, t


def anchor_offset(positions_m, active_targets_m, lost) -> np.ndarray:
    """The formation reference's offset ``ref = mean(q_k − a_k)`` over the lost vehicles
    ``lost`` (indices) when there are any, else over every vehicle (the companion's
    usual anchor). Anchored on a vehicle that does not move, the others' relative paths
    to it are the straight lines the check reasoned about; anchored on the mean of all,
    the reference would drift as the others converge and bend those paths."""
    q = np.asarray(positions_m, float)
    a = np.asarray(active_targets_m, float)
    idx = sorted(lost)
    if idx:
        return np.mean(q[idx] - a[idx], axis=0)
    return np.mean(q - a, axis=0)
