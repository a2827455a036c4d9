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
predicted relative position); a command that would move it is REFUSED. The planner
is told that it may not move (``immovable``, :func:`fcfca_uav.core.solver.plan`): it
is never the mover of a coordinated pair, keeps its slot and its place on every
stage, so the others detour around it; a plan that would still give it a transition
vector is REFUSED (the last word); the exact check then guarantees that no transition
path of the others comes within d_s of it. A receiver recomputes with the vehicles it
sees stale that the announcement keeps where they are (commanded target = snapshot
position, float32-exact): the coordinator's immovable set whenever their views agree
(a lost vehicle: always, after ``lost_after_s``); where they differ, the digests
differ and the receiver falls back to the exact check of the announced plan.

Plans in stages and free assignments. The announcement carries the snapshot, the
commanded targets, the slot each vehicle takes (``slots``: its own unless the
formation's ``assignment`` is ``"free"``, when the core's deterministic
``linear_sum_assignment`` on the snapshot chooses) and every leg of the plan
(``legs_m``: each stage target minus the final slot, float32; one leg for the
paper's single transition, none for a direct plan). The digest covers all of them,
so a receiver that recomputes the same stages and slots from the snapshot agrees,
and one whose numerics differ checks every leg exactly
(:func:`~fcfca_uav.core.coordination.evaluate_stages`) before it flies the
announced plan. The coordinator flies the float32 legs it announced, as everyone
else does.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, replace

import numpy as np

from fcfca_uav.core.coordination import evaluate, evaluate_stages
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
    slots: tuple[int, ...] = ()               # () : every vehicle its own row of targets_m
    more_legs_m: tuple[np.ndarray, ...] = ()  # legs after the first (deltas_m), stage target minus final slot

    @property
    def flown(self) -> bool:
        return self.status in (PlanStatus.TRANSITION, PlanStatus.DIRECT)

    @property
    def legs_m(self) -> tuple[np.ndarray, ...]:
        """Every leg flown (stage target minus final slot): none for a direct plan."""
        if self.status is not PlanStatus.TRANSITION:
            return ()
        return (np.asarray(self.deltas_m, float),) + tuple(self.more_legs_m)

    @property
    def slot_rows(self) -> tuple[int, ...]:
        return tuple(self.slots) if self.slots else tuple(range(len(self.ids)))

    @property
    def final_m(self) -> np.ndarray:
        """The final slots flown: the commanded targets as the slots give them out."""
        return np.asarray(self.targets_m, float)[list(self.slot_rows)]

    @property
    def stages_m(self) -> tuple[np.ndarray, ...]:
        """The stage targets T_1..T_m (absolute, relative to the reference)."""
        fin = self.final_m
        return tuple(fin + np.asarray(d, float) for d in self.legs_m)

    def to_wire(self) -> fm.Plan:
        """The FCFCA_PLAN value (its parts: :func:`fcfca_uav.mavlink.formation.to_messages`)."""
        ident = self.slot_rows == tuple(range(len(self.ids)))
        return fm.Plan(self.epoch, self.coordinator, self.t_snap_s, self.t_start_s, self.status, tuple(self.ids),
                       self.positions_m, self.targets_m, self.deltas_m, self.digest,
                       () if ident else self.slot_rows, tuple(self.more_legs_m))

    @classmethod
    def from_wire(cls, x: fm.Plan) -> Announcement:
        return cls(x.epoch, x.coordinator, x.t_snap_s, x.t_start_s, x.status, tuple(x.vehicle_ids),
                   x.positions_m, x.targets_m, x.deltas_m, x.digest, "", tuple(x.slots), tuple(x.more_legs_m))


def f32(a) -> np.ndarray:
    """Round to the wire type and back (float32-exact float64)."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def plan_digest(epoch: int, ids, status: int, positions_m, targets_m, deltas_m, slots=(), more_legs_m=()) -> int:
    """First 8 bytes (big-endian) of SHA-256 over the plan bytes: epoch, status, ids,
    snapshot, commanded targets and first leg (float32 big-endian); then, tagged, the
    slots when they are not the identities (``b"S"``) and the legs after the first
    (``b"L"``, their count, each leg). A one-leg plan with fixed slots hashes as it
    did before plans had stages."""
    h = hashlib.sha256()
    h.update(struct.pack(">IB", int(epoch), int(status)))
    h.update(bytes(int(i) for i in ids))
    for a in (positions_m, targets_m, deltas_m):
        h.update(np.asarray(a, dtype=">f4").tobytes())
    slots = tuple(int(v) for v in slots)
    if slots and slots != tuple(range(len(slots))):
        h.update(b"S" + bytes(slots))
    more = tuple(more_legs_m)
    if more:
        h.update(b"L" + struct.pack(">B", len(more)))
        for a in more:
            h.update(np.asarray(a, dtype=">f4").tobytes())
    return int.from_bytes(h.digest()[:8], "big")


def announcement_digest(ann: Announcement) -> int:
    """The digest of what ``ann`` holds (:func:`plan_digest`)."""
    return plan_digest(ann.epoch, ann.ids, ann.status, ann.positions_m, ann.targets_m, ann.deltas_m,
                       ann.slots, ann.more_legs_m)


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


def refused(epoch: int, coordinator: int, t_snap_s: float, t_start_s: float, ids, positions_m, reason: str,
            targets_m=None) -> Announcement:
    """A REFUSED announcement for ``epoch``: the snapshot (float32), the targets
    (default: the snapshot, nobody moves), no transition, and the reason. Digest
    included: a receiver acknowledges it and keeps its slots."""
    pos = f32(positions_m)
    tgt = pos if targets_m is None else f32(targets_m)
    if not reason:
        raise ParameterError("reason", "a refused plan says why")
    return _ann(epoch, coordinator, t_snap_s, t_start_s, PlanStatus.REFUSED, ids, pos, tgt, np.zeros_like(pos),
                reason)


def _ann(epoch, coordinator, t_snap, t_start, status, ids, pos, tgt, d, reason="", slots=(), legs=()
         ) -> Announcement:
    ident = tuple(range(len(ids)))
    slots = () if tuple(slots) in ((), ident) else tuple(int(v) for v in slots)
    legs = tuple(legs)
    return Announcement(int(epoch), int(coordinator), float(t_snap), float(t_start), PlanStatus(status),
                        tuple(int(i) for i in ids), pos, tgt, d,
                        plan_digest(epoch, ids, status, pos, tgt, d, slots, legs[1:]), reason, slots, legs[1:])


def _fly(config: GuidanceConfig, ann: Announcement, plan, t_start: float) -> GuidanceState:
    """The state that flies announcement ``ann`` from its snapshot: the float32 legs
    and slots it carries, on the coordinator and every receiver alike."""
    fin = ann.final_m
    cfg = snapshot_config(config, t_start)
    if ann.status is PlanStatus.DIRECT:
        st = flying_state(cfg, Phase.RESTORATION, ann.positions_m, fin, np.zeros_like(fin), ann.epoch, plan)
    else:
        stages = ann.stages_m if len(ann.legs_m) > 1 else ()
        st = flying_state(cfg, Phase.TRANSITION, ann.positions_m, fin, np.asarray(ann.legs_m[0], float),
                          ann.epoch, plan, stages_m=stages, stage=0)
    return st


def _plan(state, config, epoch, coordinator, ids, pos, tgt, stale, t_snap, t_start):
    zero = np.zeros_like(pos)
    immovable = tuple(k for k, s_ in enumerate(stale) if s_)       # obstacles where they are
    try:
        out = new_configuration(state, snapshot_config(config, t_start), pos, t_start, tgt, immovable=immovable)
    except ParameterError as exc:
        return _ann(epoch, coordinator, t_snap, t_start, PlanStatus.REFUSED, ids, pos, tgt, zero, str(exc)), None, ()
    st = out.state
    p = st.plan
    if config.algorithm is Algorithm.FCFCA and (p is None or not p.ok):
        reason = p.reason if p is not None else "no plan"
        return (_ann(epoch, coordinator, t_snap, t_start, PlanStatus.INFEASIBLE, ids, pos, tgt, zero, reason),
                None, out.events)
    slots = tuple(p.slots) if p is not None and p.slots else tuple(range(len(ids)))
    fin = tgt[list(slots)]
    if st.phase is Phase.TRANSITION:
        stages = p.stages_m if (p is not None and p.multi_stage) else (fin + st.transition_m,)
        legs = tuple(f32(np.asarray(s_, float) - fin) for s_ in stages)
    else:
        legs = ()
    for k, s_ in enumerate(stale):
        if s_ and (slots[k] != k or any(np.any(leg[k] != 0.0) for leg in legs)):
            return (_ann(epoch, coordinator, t_snap, t_start, PlanStatus.REFUSED, ids, pos, tgt, zero,
                         f"the plan would move vehicle {ids[k]}, which is stale or uncontrolled"), None, out.events)
    status = PlanStatus.TRANSITION if legs else PlanStatus.DIRECT
    ann = _ann(epoch, coordinator, t_snap, t_start, status, ids, pos, tgt, legs[0] if legs else zero,
               slots=slots, legs=legs)
    return ann, _fly(config, ann, p, t_start), out.events


def verify(state: GuidanceState, config: GuidanceConfig, ann: Announcement, ids, stale=(), *,
           recompute: bool = True) -> tuple[AckResult, GuidanceState | None, str]:
    """A receiver's check of an announcement: recompute, compare, or exact-check.

    ``stale``: the indices this receiver sees stale or uncontrolled (lost); those the
    announcement keeps where they are (target = snapshot position) are immovable in
    the recomputation, as on the coordinator (module docstring). Returns the ack
    result, the state to fly from ``ann.t_start_s`` (None if nothing is flown) and a
    note for the event log. ``recompute=False``: a plan whose every leg passes the
    exact check is accepted without the recompute (the daemon recomputes off its
    loop, :mod:`fcfca_uav.companion.offloop`); one that fails it is verified in full.
    """
    n = len(ids)
    if tuple(ann.ids) != tuple(ids) or ann.positions_m.shape != (n, 2):
        return AckResult.BAD, None, f"plan vehicle ids {ann.ids} do not match the formation {tuple(ids)}"
    if sorted(ann.slot_rows) != list(range(n)):
        return AckResult.BAD, None, f"plan slots {list(ann.slots)} do not give each vehicle one slot"
    if any(np.shape(a) != (n, 2) for a in (ann.targets_m, *ann.legs_m)):
        return AckResult.BAD, None, "a leg of the plan does not have one row per vehicle"
    if not all(np.all(np.isfinite(a)) for a in (ann.positions_m, ann.targets_m, ann.deltas_m, *ann.legs_m)):
        return AckResult.BAD, None, "non-finite positions, targets or transition vectors in the plan"
    if announcement_digest(ann) != ann.digest:
        return AckResult.MISMATCH, None, "digest does not match the announced content"
    if not ann.flown:
        return AckResult.ACCEPTED, None, f"plan {ann.status.name.lower()}: {ann.reason or 'slots kept'}"
    if not recompute and config.algorithm is Algorithm.FCFCA and _passes_exact_check(config, ann):
        return AckResult.ACCEPTED, _fly(config, ann, None, ann.t_start_s), "announced plan passes the exact check"
    kept = [k in set(stale) and bool(np.array_equal(ann.targets_m[k], ann.positions_m[k])) for k in range(n)]
    mine, st, _ = _plan(state, config, ann.epoch, ann.coordinator, ids, ann.positions_m, ann.targets_m,
                        kept, ann.t_snap_s, ann.t_start_s)
    if mine.digest == ann.digest and st is not None:
        legs = len(ann.legs_m)
        return AckResult.ACCEPTED, st, "recomputed: identical" + (f" ({legs} stages)" if legs > 1 else "")
    # Different numerics (another platform) or a coordinator that saw a stale peer:
    # fly the coordinator's plan only if the exact check passes on every leg of it.
    if config.algorithm is Algorithm.FCFCA and not _passes_exact_check(config, ann):
        return AckResult.MISMATCH, None, "recomputed plan differs and the announced one fails the exact check"
    return AckResult.ACCEPTED, _fly(config, ann, None, ann.t_start_s), \
        "recomputed plan differs; announced plan passes the exact check"


def _passes_exact_check(config: GuidanceConfig, ann: Announcement) -> bool:
    """Every announced leg (float32, from the announced snapshot) passes the exact check."""
    fin = ann.final_m
    if len(ann.legs_m) > 1:
        return bool(evaluate_stages(ann.positions_m, list(ann.stages_m), fin, config.params).all_ok)
    d = ann.legs_m[0] if ann.legs_m else np.zeros_like(fin)
    return bool(evaluate(ann.positions_m, fin, d, config.params, config.mode).all_ok)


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
