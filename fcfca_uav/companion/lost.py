"""Lost peers and the re-formation without them: the companion's side (no I/O).

A peer whose state is older than ``peer_timeout_s`` is *stale*: the others hold a
running transition (:mod:`.failsafe`). Older than ``lost_after_s`` (default 5 s, more
than the autopilots' 3 s setpoint timeout: its vehicle has stopped, or loiters) it is
**lost**: from then on every companion sees it as the obstacle of
:class:`fcfca_uav.core.recovery.LostVehicle` -- its position the disk's centre, the
disk's radius growing with the time since it was last heard.

The others hold as before until one of:

* the ground station commands FCFCA_COMMAND_REFORM_WITHOUT with the lost vehicle in
  ``swap_a`` (``fcfca-gcs command reform-without K``, signed like every command);
* ``reform_after_s`` (``[companion]``, 0 = off, the default) has passed since the lost
  vehicle was last heard: then the coordinator re-forms on its own, with the epoch one
  above the newest it holds. Off by default because leaving a vehicle behind is the
  operator's decision; a formation flown without a station link sets it.

Then the coordinator plans the configuration without it
(:func:`fcfca_uav.core.recovery.reform_candidates`: the others' slots translated clear
of the disk) by the usual checked plan (snapshot, digest, every companion recomputes),
with every pair of the lost vehicle given d_s + the disk's radius
(:func:`fcfca_uav.core.recovery.obstacle_params`); once the plan starts the lost vehicle
no longer makes anyone hold, and the formation reference is anchored on it.

Decisions:

* **Who is lost, and how big** -- every companion decides from its own view; the radius
  of a plan is taken at ``t_start + HORIZON_S`` from the lost vehicle's last peer state,
  which every companion received alike, so the recomputed plan (and its digest) is the
  same on all; a receiver whose view differs falls back to the exact check of the
  announced vectors (:func:`fcfca_uav.companion.consensus.verify`).
* **Its kind** -- a vehicle whose ``min_speed_mps`` is above 0 cannot stop: a
  fixed-wing (loiters); otherwise a multirotor (stops).
* **A cruising formation** (cruise velocity not zero, i.e. fixed-wings) leaves the lost
  vehicle's loiter circle behind: it is re-formed on its own slots (no translation) once
  the circle is behind every leg of the plan (:func:`fcfca_uav.core.recovery.ahead_of_disk`;
  until then ``reform_waiting`` and the hold goes on, re-tried every second); the lost
  vehicle's pairs are not checked by the plan, and once it starts the lost vehicle is
  placed at its own target in the guidance step (it has no part in the formation) and the
  reference is anchored on the others.
* **A lost vehicle that comes back** (its peer state fresh again) stays out of the
  formation: the plan flown was checked against its disk, so it is reported
  (``lost_peer_back``) and while it is outside that disk the others hold, as for a
  stale peer. A new command (a swap, a new configuration) plans with it again when it
  is under formation control; until then it remains an obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from fcfca_uav.core.guidance import GuidanceConfig
from fcfca_uav.core.recovery import FailsafeModel, LostKind, LostVehicle, excluded_params, obstacle_params

__all__ = ["LostPeers", "HORIZON_S", "Reform"]

#: A re-formation plan's obstacle radius is the one the disk has grown to this long
#: after the plan starts (the drift is bounded well before: 30 s at the defaults).
HORIZON_S = 120.0


@dataclass
class Reform:
    """What a plan flown with lost vehicles was built on: their ids, each one's obstacle
    radius, and (once started) each disk's centre in the shared frame."""

    lost: tuple[int, ...]
    radius_m: dict[int, float]
    center_m: dict[int, tuple[float, float]] = field(default_factory=dict)


class LostPeers:
    """Which peers are lost, their obstacles, and the re-formation flown without them."""

    def __init__(self, cfg) -> None:
        s = cfg.companion
        self.ids = tuple(cfg.ids)
        self.lost_after_s = s.lost_after_s
        self.reform_after_s = s.reform_after_s
        self.cruising = any(abs(v) > 0 for v in s.cruise_velocity_mps)
        self.model = FailsafeModel(loiter_radius_m=s.lost_loiter_radius_m)
        self.kind = {v.id: (LostKind.FIXED_WING if v.min_speed_mps > 0 else LostKind.MULTIROTOR)
                     for v in cfg.vehicles}
        self.lost: dict[int, LostVehicle] = {}
        self.flown: Reform | None = None          # the re-formation being flown (plan started)
        self.pending: Reform | None = None        # what a received / announced plan was built on
        self.auto_done: set[int] = set()          # lost vehicles the timer already re-formed without
        self.back: set[int] = set()

    # ------------------------------------------------------------------ the view
    def update(self, now: float, peers: dict) -> list[tuple[str, dict]]:
        """Mark peers lost (silent > lost_after_s) or back (fresh again); the events."""
        ev = []
        for vid, tr in peers.items():
            age = now - tr.t_s
            if vid not in self.lost and age > self.lost_after_s:
                lv = LostVehicle(vid, self.kind[vid], tr.t_s, (float(tr.pos_ned_m[0]), float(tr.pos_ned_m[1])),
                                 (float(tr.vel_ned_mps[0]), float(tr.vel_ned_mps[1])), self.model)
                self.lost[vid] = lv
                self.back.discard(vid)
                ev.append(("peer_lost", dict(vehicle=vid, age_s=round(age, 3), kind=lv.kind.value,
                                             center_m=[round(float(x), 2) for x in lv.center_m(now)],
                                             radius_m=round(lv.radius_m(now), 2),
                                             bound_radius_m=round(lv.bound_radius_m(), 2))))
            elif vid in self.lost and age <= self.lost_after_s and tr.t_s > self.lost[vid].last_t_s:
                del self.lost[vid]
                self.back.add(vid)
                ev.append(("lost_peer_back", dict(vehicle=vid, excluded=self.excluded_has(vid))))
        return ev

    def excluded_has(self, vid: int) -> bool:
        return self.flown is not None and vid in self.flown.lost

    def center_m(self, vid: int, now: float) -> np.ndarray | None:
        """The lost vehicle's obstacle centre (shared frame), or None if it is not lost."""
        lv = self.lost.get(vid)
        return None if lv is None else lv.center_m(now)

    def holds_for(self, stale_ids: set[int], peers: dict, now: float) -> set[int]:
        """The stale peers that make a running plan hold: every stale peer except the
        lost ones the flown re-formation was checked against -- and a vehicle of those
        that came back counts again while it is outside the disk the plan was built on."""
        out = set(stale_ids)
        f = self.flown
        if f is None:
            return out
        for vid in f.lost:
            out.discard(vid)
            if vid in self.back and vid in peers and vid in f.center_m:
                # back: its position is fresh; judged against the disk in the shared frame
                c = np.asarray(f.center_m[vid])
                if float(np.linalg.norm(peers[vid].pos_ned_m[:2] - c)) > f.radius_m[vid]:
                    out.add(vid)
        return out

    # ------------------------------------------------------------------ planning
    def refuse_reason(self, vid: int, own_id: int) -> str:
        """Why a re-formation without ``vid`` cannot be planned ("" when it can)."""
        if vid not in self.ids:
            return f"vehicle {vid} is not in the formation {list(self.ids)}"
        if vid == own_id:
            return f"vehicle {vid} is this companion: it is not lost"
        if vid not in self.lost:
            return f"vehicle {vid} is not lost (lost after {self.lost_after_s:g} s silent)"
        return ""

    def auto_due(self, now: float) -> int | None:
        """The lost vehicle whose ``reform_after_s`` has passed (lowest id), if any."""
        if not self.reform_after_s:
            return None
        due = [v for v, lv in self.lost.items()
               if v not in self.auto_done and now - lv.last_t_s >= self.reform_after_s]
        return min(due) if due else None

    def config_for(self, gcfg: GuidanceConfig, t_start_s: float) -> tuple[GuidanceConfig, Reform | None]:
        """The guidance configuration of a plan starting at ``t_start_s``: every lost
        vehicle's pairs get d_s + its radius at ``t_start_s + HORIZON_S``. Without a lost
        vehicle, ``gcfg`` itself and None."""
        if not self.lost:
            return gcfg, None
        radius = {vid: round(lv.radius_m(t_start_s + HORIZON_S), 3) for vid, lv in sorted(self.lost.items())}
        if self.cruising:
            params = excluded_params(gcfg.params, [self.ids.index(v) for v in radius])
        else:
            params = obstacle_params(gcfg.params, {self.ids.index(v): r for v, r in radius.items()})
        return replace(gcfg, params=params), Reform(tuple(sorted(self.lost)), radius)

    def started(self, rf: Reform | None, now: float) -> None:
        """A plan built on ``rf`` (None: on no lost vehicle) starts; the disks' centres
        (shared frame) are kept to judge a vehicle that comes back."""
        self.flown = rf
        if rf is not None:
            rf.center_m = {v: tuple(float(x) for x in self.lost[v].center_m(now)) for v in rf.lost if v in self.lost}

    def anchor_indices(self) -> list[int]:
        """Indices the formation reference is anchored on: the lost vehicles of the
        flown re-formation that are still lost (a vehicle back is a moving obstacle)."""
        f = self.flown
        if f is None or self.cruising:
            return []
        return [self.ids.index(v) for v in f.lost if v in self.lost]

    def virtualize(self, q: np.ndarray, active_targets_m: np.ndarray) -> np.ndarray:
        """A cruising formation flying its re-formation: each lost vehicle (still lost) is
        put at its own active target relative to the others' mean reference, so that it
        has no part in the guidance step (its real, receding position would hold the
        common scale at zero). A hovering formation: ``q`` unchanged."""
        f = self.flown
        if f is None or not self.cruising:
            return q
        idx = [self.ids.index(v) for v in f.lost if v in self.lost]
        if not idx:
            return q
        keep = [k for k in range(len(self.ids)) if k not in idx]
        a = np.asarray(active_targets_m, float)
        ref = np.mean(q[keep] - a[keep], axis=0)
        q = np.array(q, float)
        q[idx] = ref + a[idx]
        return q
