"""What the web page draws, as plain JSON values: one *frame* per tick of the model.

Pure: no sockets, no clock (``now_s`` is passed in, as to the model). A
:class:`FrameBuilder` reads the public state of a :class:`~ground_station.model.FleetModel`
(its snapshot, its plans and acknowledgements) and keeps what the snapshot does not:
each vehicle's trail and the digests of the plans (from the model's ``observers`` hook,
the FCFCA_PLAN and FCFCA_PLAN_ACK fields the model does not keep).

Frames and decisions:

* **One frame for the page**: north/east metres on the WGS-84 tangent plane at ``origin``
  (a replay: the log's shared frame, so that the forecast re-run's positions fall on the
  tracks; live: the model's origin, its first fix). East is right, north up.
* **Slots and planned legs.** The companions' FCFCA_PLAN holds positions, slots and
  transition vectors relative to the *formation reference*, which the companions anchor
  at the mean offset mean(q_i - a_i) and move at the cruise velocity; only differences
  are meaningful. The page places a plan where the formation was when the station heard
  it: offset = mean over the planned vehicles tied to a vehicle row of (that vehicle's
  position - its snapshot position). Each planned vehicle then has a leg from its
  snapshot position to its transition target a_i + Δc_i and on to its slot a_i; in a
  plan in stages, through every stage target in turn (``stages_ne_m``; ``via_ne_m``
  is the first). The picture stays where it was announced (a cruising formation
  moves on past it).
  Before any plan, with a formation file, the file's ``position_m`` (the initial slots)
  are drawn anchored live at mean(q_i - a_i), as the companions anchor them.
* **Forecast markers** (replay): for each configuration of
  :func:`ground_station.replay.forecast_rerun`, the predicted straight paths from the
  logged positions to the targets, and for each forecast collision the point of closest
  approach: the relative vector moves as q_ij + s(c_ij - q_ij) (Theorem 1's model), so the
  closest approach is at s* = clamp(-q_ij·e/‖e‖², 0, 1) with e = c_ij - q_ij, and both
  vehicles are drawn at p + s*(t - p).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from fcfca_uav.mavlink.frames import GeoPoint, geodetic_to_ned_m_many

from ..model import FleetModel, Snapshot

__all__ = ["FrameBuilder", "closest_approach", "forecast_markers", "TRAIL_POINTS", "TRAIL_STEP_M"]

#: Trail length kept per vehicle (points), and the distance between kept points.
TRAIL_POINTS = 400
TRAIL_STEP_M = 0.5


def _r(x: float | None, nd: int = 2) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


class FrameBuilder:
    """Turns a model's state into the page's frames; see the module docstring.

    ``initial_slots``: formation id -> (north, east) slot relative to the formation
    reference (a formation file's ``position_m``), or None.
    """

    def __init__(self, model: FleetModel, origin: GeoPoint | None = None,
                 initial_slots: dict[int, tuple[float, float]] | None = None) -> None:
        self.model = model
        self.origin = origin
        self.initial_slots = dict(initial_slots or {})
        self.trails: dict[int, deque] = {}
        self.plan_digests: dict[int, str] = {}                 # epoch -> digest (hex)
        self.ack_digests: dict[tuple[int, int], str] = {}      # (epoch, formation id) -> digest
        self.plan_snapshots: dict[int, list[tuple[float, float]]] = {}  # epoch -> snapshot positions
        self._plan_offsets: dict[int, tuple[float, float]] = {}
        model.observers.append(self._observe)

    # the FCFCA fields the model does not keep: read, not decoded again
    def _observe(self, msg, source, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "FCFCA_PLAN":
            n = min(int(msg.count), len(msg.pos_n))
            self.plan_digests.setdefault(int(msg.epoch), f"{int(msg.digest):016x}")
            self.plan_snapshots.setdefault(int(msg.epoch), [(float(msg.pos_n[k]), float(msg.pos_e[k]))
                                                            for k in range(n)])
        elif kind == "FCFCA_PLAN_ACK":
            self.ack_digests[(int(msg.epoch), int(msg.vehicle_id))] = f"{int(msg.digest):016x}"

    def _ned(self, rows: list[dict[str, Any]]) -> dict[int, tuple[float, float, float]]:
        have = [r for r in rows if r["lat_deg"] is not None]
        if self.origin is None and self.model.origin is not None:
            self.origin = self.model.origin
        if not have or self.origin is None:
            return {}
        ned = geodetic_to_ned_m_many([r["lat_deg"] for r in have], [r["lon_deg"] for r in have],
                                     [r["alt_m"] for r in have], self.origin)
        return {r["sysid"]: (float(p[0]), float(p[1]), float(p[2])) for r, p in zip(have, ned)}

    def _trail(self, sysid: int, ne: tuple[float, float]) -> list[list[float]]:
        tr = self.trails.setdefault(sysid, deque(maxlen=TRAIL_POINTS))
        if not tr or math.hypot(ne[0] - tr[-1][0], ne[1] - tr[-1][1]) >= TRAIL_STEP_M:
            tr.append((round(ne[0], 2), round(ne[1], 2)))
        return [list(p) for p in tr]

    def latest_plan(self) -> dict[str, Any] | None:
        return self.model.plans[max(self.model.plans)] if self.model.plans else None

    def _plan_picture(self, plan: dict[str, Any], pos: dict[int, tuple[float, float, float]],
                      sysid_of: dict[int, int]) -> dict[str, Any]:
        ep = plan["epoch"]
        snap = [tuple(p) for p in plan["pos_m"]] if plan.get("pos_m") else self.plan_snapshots.get(ep)
        if ep not in self._plan_offsets and snap is not None:
            # where the formation was when the plan was heard (set once a planned vehicle
            # tied to a row has a position; until then, tried again at the next frame)
            d = [(pos[sysid_of[vid]][0] - snap[k][0], pos[sysid_of[vid]][1] - snap[k][1])
                 for k, vid in enumerate(plan["vehicle_ids"]) if k < len(snap) and sysid_of.get(vid) in pos]
            if d:
                self._plan_offsets[ep] = (sum(x for x, _ in d) / len(d), sum(y for _, y in d) / len(d))
        off = self._plan_offsets.get(ep)
        legs = []
        if off is not None:
            for k, vid in enumerate(plan["vehicle_ids"]):
                slot, dc = plan["target_m"][k], plan["delta_m"][k]
                leg = {"id": vid, "sysid": sysid_of.get(vid),
                       "slot_ne_m": [_r(slot[0] + off[0]), _r(slot[1] + off[1])], "via_ne_m": None,
                       "from_ne_m": [_r(snap[k][0] + off[0]), _r(snap[k][1] + off[1])]}
                stages = plan.get("stages_m") or []
                if len(stages) > 1:
                    leg["stages_ne_m"] = [[_r(st[k][0] + off[0]), _r(st[k][1] + off[1])] for st in stages]
                    leg["via_ne_m"] = leg["stages_ne_m"][0]
                elif plan["status"] == "transition" and (dc[0] or dc[1]):
                    leg["via_ne_m"] = [_r(slot[0] + dc[0] + off[0]), _r(slot[1] + dc[1] + off[1])]
                legs.append(leg)
        return {"epoch": ep, "coordinator": plan["coordinator"], "status": plan["status"],
                "digest": plan.get("digest") or self.plan_digests.get(ep), "legs": legs,
                "stages": len(plan.get("stages_m") or []),
                "answers": {str(k): v for k, v in sorted(self.model.answers(ep).items())}}

    def _initial_picture(self, pos, sysid_of) -> list[dict[str, Any]]:
        d = [(pos[sysid_of[vid]][0] - a[0], pos[sysid_of[vid]][1] - a[1])
             for vid, a in self.initial_slots.items() if sysid_of.get(vid) in pos]
        if not d:
            return []
        off = (sum(x for x, _ in d) / len(d), sum(y for _, y in d) / len(d))
        return [{"id": vid, "sysid": sysid_of.get(vid), "slot_ne_m": [_r(a[0] + off[0]), _r(a[1] + off[1])],
                 "via_ne_m": None, "from_ne_m": None} for vid, a in sorted(self.initial_slots.items())]

    def digest_of(self, formation_id: int | None, epoch: int | None) -> str | None:
        """The digest a vehicle answered for ``epoch``: its acknowledgement's (the plan it
        recomputed), or the announced plan's when it is the coordinator."""
        if formation_id is None or epoch is None:
            return None
        if (epoch, formation_id) in self.ack_digests:
            return self.ack_digests[(epoch, formation_id)]
        plan = self.model.plans.get(epoch)
        if plan is not None and plan["coordinator"] == formation_id:
            return self.plan_digests.get(epoch)
        return None

    def frame(self, snap: Snapshot, now_s: float) -> dict[str, Any]:
        """The page's frame at ``now_s`` from ``snap`` (= ``model.snapshot(now_s)``)."""
        rows = list(snap.vehicles)
        pos = self._ned(rows)
        sysid_of = {r["formation_id"]: r["sysid"] for r in rows if r["formation_id"] is not None}
        plan = self.latest_plan()
        picture = self._plan_picture(plan, pos, sysid_of) if plan is not None else None
        legs = picture["legs"] if picture is not None else self._initial_picture(pos, sysid_of)
        by_id = {leg["id"]: leg for leg in legs}
        latest = picture["epoch"] if picture is not None else None
        vehicles = []
        for r in rows:
            p = pos.get(r["sysid"])
            leg = by_id.get(r["formation_id"]) if r["formation_id"] is not None else None
            vs = self.model.vehicles.get(r["sysid"])
            vel = None if vs is None or vs.vel_ned_mps is None else [_r(vs.vel_ned_mps[0]), _r(vs.vel_ned_mps[1])]
            vehicles.append({
                "sysid": r["sysid"], "formation_id": r["formation_id"], "type": r["type"],
                "autopilot": r["autopilot"], "mode": r["mode"], "armed": r["armed"],
                "pos_ne_m": None if p is None else [_r(p[0]), _r(p[1])],
                "relative_alt_m": _r(r["relative_alt_m"], 1), "heading_deg": _r(r["heading_deg"], 1),
                "speed_mps": _r(r["speed_mps"]), "vel_ne_mps": vel, "heartbeat_age_s": _r(r["heartbeat_age_s"]),
                "packet_loss": r["packet_loss"], "stale": r["stale"], "duplicate": r["duplicate"],
                "phase": r["fcfca_state"], "plan_ack": r["plan_ack"], "epoch": r["epoch"],
                "digest": self.digest_of(r["formation_id"], latest),
                "slot_ne_m": None if leg is None else leg["slot_ne_m"],
                "via_ne_m": None if leg is None else leg["via_ne_m"],
                "trail_ne_m": [] if p is None else self._trail(r["sysid"], (p[0], p[1])),
            })
        return {
            "t_s": round(now_s, 3),
            "origin": None if self.origin is None else [self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m],
            "d_s_m": self.model.config.d_s_m,
            "vehicles": vehicles,
            "pairs": [{"a": p.a, "b": p.b, "horizontal_m": _r(p.horizontal_m, 3), "vertical_m": _r(p.vertical_m, 2),
                       "breach": p.breach, "fresh": p.fresh} for p in snap.pairs],
            "alerts": [a.as_dict() for a in snap.alerts],
            "links": [{"name": lk["name"], "lost": lk["lost"], "silent_s": lk["silent_s"],
                       "datagrams": lk["datagrams"], "bad_packets": lk["bad_packets"],
                       "signing_rejected": lk["signing_rejected"]} for lk in snap.links],
            "companions": [{"id": c["id"], "sysid": c["sysid"], "phase": c["phase"], "epoch": c["epoch"],
                            "vehicle_sysid": c["vehicle_sysid"], "stale": c["stale"], "ack": c["ack"]}
                           for c in snap.companions],
            "plan": picture,
            "legs": legs,
            "bad_packets": snap.bad_packets,
        }


def closest_approach(p_i, t_i, p_j, t_j) -> tuple[float, float]:
    """(s*, distance) of two vehicles flying straight from p to t with one progress s in [0, 1]."""
    q = np.subtract(p_j, p_i, dtype=float)
    c = np.subtract(t_j, t_i, dtype=float)
    e = c - q
    ee = float(e @ e)
    s = 0.0 if ee == 0.0 else min(1.0, max(0.0, -float(q @ e) / ee))
    return s, float(np.linalg.norm(q + s * e))


def forecast_markers(configs: list[dict[str, Any]], t0_s: float) -> list[dict[str, Any]]:
    """The forecast re-run (:func:`ground_station.replay.forecast_rerun`) as the page draws it.

    Only configurations in the log's frame (from position setpoints) are placed: an
    FCFCA_PLAN's positions are relative to the moving formation reference (the live page
    draws those from the plan itself).
    """
    out = []
    for c in configs:
        if "skipped" in c or c.get("source") == "FCFCA_PLAN" or "positions_m" not in c:
            continue
        pos, tgt = c["positions_m"], c["targets_m"]
        paths = [{"sysid": int(s), "from_ne_m": pos[s], "to_ne_m": tgt[s]} for s in pos]
        hits = []
        for key in c["forecast_collisions"]:
            a, b = key.split("-")
            s, d = closest_approach(pos[a], tgt[a], pos[b], tgt[b])
            pa = [round(pos[a][k] + s * (tgt[a][k] - pos[a][k]), 2) for k in range(2)]
            pb = [round(pos[b][k] + s * (tgt[b][k] - pos[b][k]), 2) for k in range(2)]
            hits.append({"pair": key, "s": round(s, 4), "predicted_min_m": round(d, 3),
                         "at_ne_m": [round((pa[0] + pb[0]) / 2, 2), round((pa[1] + pb[1]) / 2, 2)],
                         "a_ne_m": pa, "b_ne_m": pb,
                         "observed_min_m": (c.get("observed", {}).get(key) or {}).get("min_m")})
        out.append({"index": c["index"], "t_s": round(c["t_rel_s"] + t0_s, 3), "t_rel_s": c["t_rel_s"],
                    "collisions": hits, "paths": paths, "plan_status": c.get("plan_status"),
                    "matches": c.get("forecast_matches_flight"),
                    "predicted_min_m": c.get("predicted_min_m", {})})
    return out
