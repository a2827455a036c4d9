"""One consistent plan on every vehicle: coordinator snapshot, broadcast, verify (pure).

Scheme (see docs/companion.md for why):

1. The ground station sends FCFCA_FORMATION_COMMAND with a new epoch to every
   companion; each relays a command it has not seen once to its peers.
2. The **coordinator** is the lowest vehicle id among this companion and its fresh
   peers. It takes the snapshot -- every vehicle's position relative to the formation
   reference, predicted to ``t_start = now + plan_lead_s`` -- rounds it to float32 (the
   wire type), and runs the core's deterministic :func:`new_configuration` on it.
3. It broadcasts FCFCA_PLAN (snapshot, targets, transition vectors, a SHA-256 digest)
   every 0.1 s until ``t_start`` (and a while after, for late receivers).
4. Every companion **recomputes** the plan from the snapshot in the message with the
   same function and compares digests; if they differ (another numpy build) it runs
   the exact check on the announced vectors and flies them only if they pass. It
   acknowledges with FCFCA_PLAN_ACK and switches to the plan at ``t_start``.
5. A companion that never receives the plan keeps its current slots. For the same
   epoch a plan from a lower coordinator id replaces one from a higher id.

Stale peers: a vehicle whose state is older than ``peer_timeout_s``, or whose companion
is not streaming setpoints (its autopilot left OFFBOARD), cannot be told anything. It is modelled as an obstacle at its predicted position (its target is its
predicted relative position); a command that would move it, or a plan that gives it a
transition vector, is REFUSED; the exact check then guarantees that no transition
path of the others comes within d_s of it.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, replace

import numpy as np

from fcfca_uav.core.coordination import evaluate
from fcfca_uav.core.errors import ParameterError
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.core.guidance import (Algorithm, GuidanceConfig, GuidanceState, Phase, flying_state,
                                     new_configuration)

#: A stale vehicle "would have to move" when its commanded slot differs by more (m).
STALE_MOVE_TOL_M = 1e-3


#: The wire's enums, built from the dialect (one PlanStatus, one AckResult: mavlink/formation.py).
PlanStatus = fm.PlanStatus
AckResult = fm.AckResult


@dataclass(frozen=True)
class Announcement:
    """The content of one FCFCA_PLAN (arrays float32-exact, (n, 2) [north, east] m)."""

    epoch: int
    coordinator: int
    t_snap_s: float
    t_start_s: float
    status: PlanStatus
    ids: tuple[int, ...]
    positions_m: np.ndarray
    targets_m: np.ndarray
    deltas_m: np.ndarray
    digest: int
    reason: str = ""

    @property
    def flown(self) -> bool:
        return self.status in (PlanStatus.TRANSITION, PlanStatus.DIRECT)


def f32(a) -> np.ndarray:
    """Round to the wire type and back (float32-exact float64)."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def plan_digest(epoch: int, ids, status: int, positions_m, targets_m, deltas_m) -> int:
    """First 8 bytes (big-endian) of SHA-256 over the plan bytes."""
    h = hashlib.sha256()
    h.update(struct.pack(">IB", int(epoch), int(status)))
    h.update(bytes(int(i) for i in ids))
    for a in (positions_m, targets_m, deltas_m):
        h.update(np.asarray(a, dtype=">f4").tobytes())
    return int.from_bytes(h.digest()[:8], "big")


def snapshot_config(config: GuidanceConfig, t_s: float) -> GuidanceConfig:
    """The guidance config whose reference point is the origin at ``t_s`` (positions
    given relative to the reference)."""
    return replace(config, ref_origin_m=(0.0, 0.0), ref_t_s=t_s)


def _stale_targets(ids, positions_m, current_slots_m, targets_m, stale) -> tuple[np.ndarray, str]:
    tgt = np.array(targets_m, float)
    for k, s in enumerate(stale):
        if not s:
            continue
        if np.linalg.norm(tgt[k] - current_slots_m[k]) > STALE_MOVE_TOL_M:
            return tgt, f"vehicle {ids[k]} is stale or uncontrolled and the command would move it"
        tgt[k] = positions_m[k]          # an obstacle at its predicted position
    return tgt, ""


def compute(state: GuidanceState, config: GuidanceConfig, *, epoch: int, coordinator: int,
            ids, positions_m, targets_m, stale, t_snap_s: float, t_start_s: float
            ) -> tuple[Announcement, GuidanceState | None, tuple]:
    """The coordinator's plan for ``epoch`` from its snapshot.

    ``positions_m`` are the vehicles' positions relative to the formation reference
    predicted to ``t_start_s``; ``stale[k]`` marks vehicles whose state is stale.
    Returns the announcement, the guidance state to fly from ``t_start_s`` (None if
    nothing is flown) and the core's events.
    """
    pos = f32(positions_m)
    tgt, why = _stale_targets(ids, pos, state.targets_m, targets_m, stale)
    tgt = f32(tgt)
    zero = np.zeros_like(pos)
    if why:
        return _ann(epoch, coordinator, t_snap_s, t_start_s, PlanStatus.REFUSED, ids, pos, tgt, zero, why), None, ()
    return _plan(state, config, epoch, coordinator, ids, pos, tgt, stale, t_snap_s, t_start_s)


def _ann(epoch, coordinator, t_snap, t_start, status, ids, pos, tgt, d, reason="") -> Announcement:
    return Announcement(int(epoch), int(coordinator), float(t_snap), float(t_start), PlanStatus(status),
                        tuple(int(i) for i in ids), pos, tgt, d,
                        plan_digest(epoch, ids, status, pos, tgt, d), reason)


def _plan(state, config, epoch, coordinator, ids, pos, tgt, stale, t_snap, t_start):
    zero = np.zeros_like(pos)
    try:
        out = new_configuration(state, snapshot_config(config, t_start), pos, t_start, tgt)
    except ParameterError as exc:
        return _ann(epoch, coordinator, t_snap, t_start, PlanStatus.REFUSED, ids, pos, tgt, zero, str(exc)), None, ()
    st = out.state
    if config.algorithm is Algorithm.FCFCA and (st.plan is None or not st.plan.ok):
        reason = st.plan.reason if st.plan is not None else "no plan"
        return (_ann(epoch, coordinator, t_snap, t_start, PlanStatus.INFEASIBLE, ids, pos, tgt, zero, reason),
                None, out.events)
    d = f32(st.transition_m)
    for k, s in enumerate(stale):
        if s and np.any(d[k] != 0.0):
            return (_ann(epoch, coordinator, t_snap, t_start, PlanStatus.REFUSED, ids, pos, tgt, zero,
                         f"the plan would move vehicle {ids[k]}, which is stale or uncontrolled"), None, out.events)
    status = PlanStatus.TRANSITION if st.phase is Phase.TRANSITION else PlanStatus.DIRECT
    ann = _ann(epoch, coordinator, t_snap, t_start, status, ids, pos, tgt, d)
    return ann, replace(st, epoch=int(epoch), transition_m=d, targets_m=tgt), out.events


def verify(state: GuidanceState, config: GuidanceConfig, ann: Announcement, ids
           ) -> tuple[AckResult, GuidanceState | None, str]:
    """A receiver's check of an announcement: recompute, compare, or exact-check.

    Returns the ack result, the state to fly from ``ann.t_start_s`` (None if nothing
    is flown) and a note for the event log.
    """
    if tuple(ann.ids) != tuple(ids) or ann.positions_m.shape != (len(ids), 2):
        return AckResult.BAD, None, f"plan vehicle ids {ann.ids} do not match the formation {tuple(ids)}"
    if not all(np.all(np.isfinite(a)) for a in (ann.positions_m, ann.targets_m, ann.deltas_m)):
        return AckResult.BAD, None, "non-finite positions, targets or transition vectors in the plan"
    if plan_digest(ann.epoch, ann.ids, ann.status, ann.positions_m, ann.targets_m, ann.deltas_m) != ann.digest:
        return AckResult.MISMATCH, None, "digest does not match the announced content"
    if not ann.flown:
        return AckResult.ACCEPTED, None, f"plan {ann.status.name.lower()}: {ann.reason or 'slots kept'}"
    stale = [False] * len(ids)
    mine, st, _ = _plan(state, config, ann.epoch, ann.coordinator, ids, ann.positions_m, ann.targets_m,
                        stale, ann.t_snap_s, ann.t_start_s)
    if mine.digest == ann.digest and st is not None:
        return AckResult.ACCEPTED, st, "recomputed: identical"
    # Different numerics (another platform) or a coordinator that saw a stale peer:
    # fly the coordinator's vectors only if the exact check passes on them.
    if config.algorithm is Algorithm.FCFCA:
        ev = evaluate(ann.positions_m, ann.targets_m, ann.deltas_m, config.params, config.mode)
        if not bool(ev.all_ok):
            return AckResult.MISMATCH, None, "recomputed plan differs and the announced one fails the exact check"
    phase = Phase.TRANSITION if ann.status is PlanStatus.TRANSITION else Phase.RESTORATION
    st2 = flying_state(config, phase, ann.positions_m, ann.targets_m, ann.deltas_m, ann.epoch)
    return AckResult.ACCEPTED, st2, "recomputed plan differs; announced plan passes the exact check"


def swap_targets(slots_m, ids, a: int, b: int) -> np.ndarray:
    """The slots with those of vehicles ``a`` and ``b`` exchanged (ids, not indices)."""
    ids = list(ids)
    for v in (a, b):
        if v not in ids:
            raise ParameterError("swap", f"vehicle id {v} is not in the formation {tuple(ids)}")
    t = np.array(slots_m, float)
    i, j = ids.index(a), ids.index(b)
    t[[i, j]] = t[[j, i]]
    return t
