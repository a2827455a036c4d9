"""Formation commands: FCFCA_FORMATION_COMMAND out, FCFCA_PLAN and FCFCA_PLAN_ACK back.

The message is built purely (:func:`build_command`; a formation of more than 8
vehicles travels in parts, :func:`command_parts`); :func:`run_command` sends it on the
station's links and waits for the companions' answers:

1. listen ``listen_s`` to hear the companions (FCFCA_STATUS / FCFCA_PEER_STATE carry
   their epoch and formation id);
2. epoch = ``--epoch`` if given, else one more than the newest epoch heard, and never
   less than the Unix time in seconds (so a station that heard nothing still sends a
   newer epoch than any earlier command of this clock; companions ignore an epoch that
   is not newer than the one they hold);
3. send the command every ``repeat_s`` until every expected vehicle has answered
   FCFCA_PLAN_ACK for that epoch, or ``timeout_s`` (companions relay a new epoch once
   and ignore repeats, so repeating is safe on a lossy link). A send that reached no one
   (a ``udpin`` link that has heard no companion yet) is not counted and is tried again at
   the next poll, not ``repeat_s`` later: the command goes out as soon as the first
   companion is heard, also when the listen window ended before it was.

Expected vehicles: the formation file's ids (new configuration), the formation ids
heard from companions (swap; at least A and B), or those heard but K (reform-without K:
re-form without the lost vehicle K, see fcfca_uav/companion/lost.py). A vehicle has accepted when its
companion acknowledged the plan (FCFCA_PLAN_ACK accepted), when it is the coordinator
that announced it, or when its FCFCA_STATUS holds that epoch's verified plan
(:meth:`ground_station.model.FleetModel.answers`).

The file may be a core formation file or the companion's FORMATION.toml (its
``[origin]``, ``[companion]`` and ``[network]`` tables are ignored here). Companions are
reached on the station's links: a ``udpin`` link where the companions send (their
``--gcs``), the station answering the address each companion sends from (its formation
network port), or ``udpout`` links to each companion's network port.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from fcfca_uav.core import ParameterError
from fcfca_uav.core.formation_file import Formation
from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.codec import mav

from .station import Station

__all__ = ["build_command", "command_parts", "CommandResult", "run_command"]


def build_command(epoch: int, formation: Formation | None = None,
                  swap: tuple[int, int] | None = None, reform_without: int | None = None) -> dict[str, Any]:
    """Fields of FCFCA_FORMATION_COMMAND; exactly one of ``formation`` / ``swap`` /
    ``reform_without`` (the lost vehicle's id, sent in swap_a)."""
    if sum(x is not None for x in (formation, swap, reform_without)) != 1:
        raise ParameterError("command", "give one of a formation file, swap A B or reform-without K")
    if isinstance(epoch, bool) or not isinstance(epoch, int) or not 0 < epoch < 2 ** 32:
        raise ParameterError("epoch", f"must be an integer in 1..{2 ** 32 - 1}, got {epoch!r}")
    fields: dict[str, Any] = {"epoch": epoch, "target_n": [0.0] * 8, "target_e": [0.0] * 8,
                              "vehicle_ids": [0] * 8, "swap_a": 0, "swap_b": 0, "count": 0}
    if reform_without is not None:
        k = reform_without
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= 255:
            raise ParameterError("reform-without K", f"must be a vehicle id 0..255, got {k!r}")
        fields.update(command=mav.FCFCA_COMMAND_REFORM_WITHOUT, swap_a=k)
        return fields
    if swap is not None:
        a, b = swap
        for key, v in (("swap A", a), ("swap B", b)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
                raise ParameterError(key, f"must be a vehicle id 0..255, got {v!r}")
        if a == b:
            raise ParameterError("swap B", f"must differ from A (both {a})")
        fields.update(command=mav.FCFCA_COMMAND_SWAP, swap_a=a, swap_b=b)
        return fields
    ids = formation.ids
    if len(ids) > fm.MAX_FORMATION_VEHICLES:
        raise ParameterError("vehicle", f"the formation network carries at most {fm.MAX_FORMATION_VEHICLES} "
                                        f"vehicles, got {len(ids)}")
    for k, vid in enumerate(ids):
        if vid > 255:
            raise ParameterError(f"vehicle[{k}].id", f"must be 0..255 to fit the dialect, got {vid}")
    if len(ids) > fm.ROWS:
        return _parts(epoch, formation)[0]
    for k, vid in enumerate(ids):
        if vid > 255:
            raise ParameterError(f"vehicle[{k}].id", f"must be 0..255 to fit the dialect, got {vid}")
        fields["vehicle_ids"][k] = int(vid)
        fields["target_n"][k] = float(formation.targets_m[k, 0])
        fields["target_e"][k] = float(formation.targets_m[k, 1])
    fields.update(command=mav.FCFCA_COMMAND_NEW_CONFIGURATION, count=len(ids))
    return fields


def command_parts(epoch: int, formation: Formation | None = None,
                  swap: tuple[int, int] | None = None, reform_without: int | None = None) -> list[dict[str, Any]]:
    """The fields of every FCFCA_FORMATION_COMMAND the command takes, in order: one
    (a swap, or a formation of at most 8 vehicles: :func:`build_command`), or the parts
    of a larger formation (8 rows each, with ``offset`` and ``total``)."""
    first = build_command(epoch, formation, swap, reform_without)
    if formation is None or len(formation.ids) <= fm.ROWS:
        return [first]
    return _parts(epoch, formation)


def _parts(epoch: int, formation: Formation) -> list[dict[str, Any]]:
    cmd = fm.FormationCommand(epoch, fm.Command.NEW_CONFIGURATION, tuple(int(v) for v in formation.ids),
                              np.asarray(formation.targets_m, float))
    return [{k: getattr(m, k) for k in m.fieldnames} for m in fm.to_messages(cmd)]


@dataclass
class CommandResult:
    epoch: int
    expected: list[int]
    acks: dict[int, str] = field(default_factory=dict)
    plan: dict[str, Any] | None = None
    sent: int = 0
    companions_heard: list[int] = field(default_factory=list)

    @property
    def all_accepted(self) -> bool:
        return bool(self.expected) and all(self.acks.get(v) == "accepted" for v in self.expected)

    def as_dict(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "expected": self.expected,
                "acks": {str(k): v for k, v in sorted(self.acks.items())},
                "missing": [v for v in self.expected if v not in self.acks],
                "all_accepted": self.all_accepted, "plan": self.plan, "sent": self.sent,
                "companions_heard": self.companions_heard}


def _heard_ids(station: Station) -> list[int]:
    return sorted(station.model.companions)


def run_command(station: Station, *, formation: Formation | None = None, swap: tuple[int, int] | None = None,
                reform_without: int | None = None, epoch: int | None = None, listen_s: float = 1.5, timeout_s: float = 10.0,
                repeat_s: float = 0.5, on_tick: Callable[[float], None] | None = None,
                wall: Callable[[], float] = time.time) -> CommandResult:
    """Send one command and collect the answers (see the module docstring)."""
    build_command(1, formation, swap, reform_without)  # validate before any I/O
    station.run_for(listen_s, on_tick=on_tick)
    heard = _heard_ids(station)
    if epoch is None:
        epoch = max(station.model.max_epoch + 1, int(math.floor(wall())))
    parts = command_parts(epoch, formation, swap, reform_without)
    if formation is not None:
        expected = [int(i) for i in formation.ids]
    elif reform_without is not None:           # every companion heard but the lost one
        expected = [v for v in heard if v != reform_without]
    else:
        expected = sorted(set(heard) | {swap[0], swap[1]})
    result = CommandResult(epoch, expected, companions_heard=heard)
    end = time.monotonic() + timeout_s
    next_send = 0.0
    while time.monotonic() < end:
        if time.monotonic() >= next_send:
            reached = 0
            for fields in parts:
                reached += station.send("FCFCA_FORMATION_COMMAND", **fields)
            if reached:
                next_send = time.monotonic() + repeat_s
                result.sent += 1
            # else: nobody to send to yet (a udpin link hears of its companions only from
            # what they send; on a busy machine the listen window may end before the first
            # arrives): sent again at the next poll, as soon as one is heard
        station.step(0.05)
        if on_tick is not None:
            on_tick(station.clock())
        result.acks = station.model.answers(epoch)
        result.plan = station.model.plans.get(epoch)
        if expected and all(v in result.acks for v in expected):
            break
    return result
