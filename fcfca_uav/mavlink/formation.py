"""The formation network's messages (the ``fcfca`` dialect) as typed values. No I/O.

One place maps the five FCFCA messages to and from Python objects, for the companion
and the ground station alike:

* :func:`decode` -- a decoded pymavlink message to a typed value
  (:class:`PeerState`, :class:`FormationCommand`, :class:`Plan`, :class:`PlanAck`,
  :class:`Status`), or a :class:`Rejected` that says why (an enum value the dialect
  does not define, more rows than the message holds, a position off the globe, a
  non-finite number), or ``None`` for a message that is not one of the five;
* :func:`to_message` -- a typed value to the message object
  :class:`~fcfca_uav.mavlink.codec.Encoder` packs.

What is checked here is what a message must be on its own, whatever the receiver
knows. What depends on the receiver (is this vehicle id one of my formation? is that
epoch newer than mine?) is the receiver's business.

The enums (:class:`Phase`, :class:`StateFlag`, :class:`Command`, :class:`PlanStatus`,
:class:`AckResult`) are built from the dialect's own tables (``fcfca.xml``), never
re-declared: the XML is the one source of their numbers.

Units: times are formation-clock seconds (``*_t_s``; microseconds on the wire),
positions are metres [north, east] relative to the formation reference, velocities
m/s NED, ``lat_e7`` / ``lon_e7`` degrees x 1e7, ``alt_mm`` millimetres AMSL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, IntFlag

import numpy as np

from .codec import Message, build, mav

__all__ = [
    "Phase", "StateFlag", "HealthFlag", "Command", "PlanStatus", "AckResult", "MAX_VEHICLES",
    "PeerState", "FormationCommand", "Plan", "PlanAck", "Status", "Rejected", "FormationMessage",
    "decode", "to_message", "usec", "on_globe", "MESSAGE_NAMES",
]

#: Rows of the fixed arrays of FCFCA_FORMATION_COMMAND and FCFCA_PLAN.
MAX_VEHICLES = 8


def _dialect_enum(cls, name: str, enum_name: str, prefix: str, doc: str):
    entries = {e.name.removeprefix(prefix): int(v) for v, e in mav.enums[enum_name].items()
               if not e.name.endswith("_ENUM_END")}
    out = cls(name, entries)
    out.__doc__ = doc
    out.__module__ = __name__
    return out


Phase = _dialect_enum(IntEnum, "Phase", "FCFCA_PHASE", "FCFCA_PHASE_",
                      "Guidance phase of a companion (FCFCA_PHASE): FORMED, FORECAST, TRANSITION, "
                      "RESTORATION, IDLE.")
StateFlag = _dialect_enum(IntFlag, "StateFlag", "FCFCA_STATE_FLAGS", "FCFCA_FLAG_",
                          "State flags of a companion (FCFCA_STATE_FLAGS, a bitmask).")
HealthFlag = _dialect_enum(IntFlag, "HealthFlag", "FCFCA_HEALTH_FLAGS", "FCFCA_HEALTH_",
                           "Companion health (FCFCA_HEALTH_FLAGS, a bitmask): LATE, INPUT_STALE -- "
                           "why a companion holds on its checked path.")
Command = _dialect_enum(IntEnum, "Command", "FCFCA_COMMAND", "FCFCA_COMMAND_",
                        "Formation command (FCFCA_COMMAND): NEW_CONFIGURATION, SWAP.")
PlanStatus = _dialect_enum(IntEnum, "PlanStatus", "FCFCA_PLAN_STATUS", "FCFCA_PLAN_",
                           "Status of an announced plan (FCFCA_PLAN_STATUS): TRANSITION, DIRECT, "
                           "INFEASIBLE, REFUSED.")
AckResult = _dialect_enum(IntEnum, "AckResult", "FCFCA_ACK_RESULT", "FCFCA_ACK_",
                          "Result of verifying a plan (FCFCA_ACK_RESULT): ACCEPTED, MISMATCH, "
                          "OLD_EPOCH, BAD.")


def usec(t_s: float) -> int:
    """Formation seconds as the wire's microseconds (never negative)."""
    return max(0, int(round(t_s * 1e6)))


def on_globe(lat_e7: int, lon_e7: int) -> bool:
    return -900_000_000 <= lat_e7 <= 900_000_000 and -1_800_000_000 <= lon_e7 <= 1_800_000_000


@dataclass(frozen=True, eq=False)
class PeerState:
    """FCFCA_PEER_STATE: one vehicle's sample, from its companion."""

    t_s: float
    lat_e7: int
    lon_e7: int
    alt_mm: int
    vel_ned_mps: tuple[float, float, float]
    epoch: int
    vehicle_id: int
    phase: Phase
    flags: StateFlag


@dataclass(frozen=True, eq=False)
class FormationCommand:
    """FCFCA_FORMATION_COMMAND. NEW_CONFIGURATION: ``vehicle_ids`` and ``targets_m``
    ((n, 2) [north, east] m, float32-exact) row by row; SWAP: ``swap`` = (a, b)."""

    epoch: int
    command: Command
    vehicle_ids: tuple[int, ...] = ()
    targets_m: np.ndarray | None = None
    swap: tuple[int, int] | None = None


@dataclass(frozen=True, eq=False)
class Plan:
    """FCFCA_PLAN: the coordinator's plan of an epoch with its snapshot; arrays (n, 2)
    [north, east] m relative to the formation reference, float32-exact."""

    epoch: int
    coordinator: int
    t_snap_s: float
    t_start_s: float
    status: PlanStatus
    vehicle_ids: tuple[int, ...]
    positions_m: np.ndarray
    targets_m: np.ndarray
    deltas_m: np.ndarray
    digest: int


@dataclass(frozen=True, eq=False)
class PlanAck:
    """FCFCA_PLAN_ACK: a companion's verdict on a plan."""

    digest: int
    epoch: int
    vehicle_id: int
    result: AckResult


@dataclass(frozen=True, eq=False)
class Status:
    """FCFCA_STATUS of one companion. ``autopilot`` is a MAV_AUTOPILOT (0 = none yet);
    bit k of ``stale_mask`` / ``ack_mask`` is the k-th vehicle of the formation file."""

    t_s: float
    epoch: int
    plan_epoch: int
    min_distance_m: float
    scale: float
    loop_dt_ms: float
    vehicle_id: int
    phase: Phase
    flags: StateFlag
    autopilot: int
    stale_mask: int
    ack_mask: int
    health: HealthFlag = HealthFlag(0)


@dataclass(frozen=True)
class Rejected:
    """A formation message that is not one: ``name`` the message, ``reason`` why. The
    fields a receiver needs to decide whether it cares (``vehicle_id``, ``epoch``) are
    kept when the message had them."""

    name: str
    reason: str
    vehicle_id: int | None = None
    epoch: int | None = None


FormationMessage = PeerState | FormationCommand | Plan | PlanAck | Status

MESSAGE_NAMES = ("FCFCA_PEER_STATE", "FCFCA_FORMATION_COMMAND", "FCFCA_PLAN", "FCFCA_PLAN_ACK", "FCFCA_STATUS")


class _Bad(Exception):
    pass


def _enum(cls, value, field: str):
    try:
        return cls(int(value))
    except ValueError:
        raise _Bad(f"{field} {value} is not a {cls.__name__} of the dialect") from None


def _finite(field: str, *xs) -> None:
    if not all(math.isfinite(float(x)) for x in xs):
        raise _Bad(f"non-finite {field}")


def _count(m) -> int:
    n = int(m.count)
    if n > MAX_VEHICLES:
        raise _Bad(f"count {n} exceeds the {MAX_VEHICLES} rows the message holds")
    return n


def _rows(north, east, n: int) -> np.ndarray:
    return np.stack([np.asarray(north[:n], float), np.asarray(east[:n], float)], axis=1).reshape(n, 2)


def decode(m: Message) -> FormationMessage | Rejected | None:
    """The typed value of FCFCA message ``m``, a :class:`Rejected` with the reason, or
    None when ``m`` is not a formation message."""
    name = m.get_type()
    fn = _DECODERS.get(name)
    if fn is None:
        return None
    try:
        return fn(m)
    except _Bad as exc:
        vid = getattr(m, "vehicle_id", None)
        epoch = getattr(m, "epoch", None)
        return Rejected(name, str(exc), None if vid is None else int(vid), None if epoch is None else int(epoch))


def _peer_state(m) -> PeerState:
    if not on_globe(m.lat, m.lon):
        raise _Bad(f"lat/lon {m.lat}/{m.lon} off the globe")
    _finite(f"velocity {m.vn}/{m.ve}/{m.vd}", m.vn, m.ve, m.vd)
    return PeerState(m.time_usec * 1e-6, int(m.lat), int(m.lon), int(m.alt),
                     (float(m.vn), float(m.ve), float(m.vd)), int(m.epoch), int(m.vehicle_id),
                     _enum(Phase, m.phase, "phase"), StateFlag(int(m.flags)))


def _command(m) -> FormationCommand:
    cmd = _enum(Command, m.command, "command")
    if cmd is Command.SWAP:
        if m.swap_a == m.swap_b:
            raise _Bad(f"swap {m.swap_a}<->{m.swap_b}: not two vehicles")
        return FormationCommand(int(m.epoch), cmd, swap=(int(m.swap_a), int(m.swap_b)))
    n = _count(m)
    ids = tuple(int(v) for v in m.vehicle_ids[:n])
    if len(set(ids)) != n:
        raise _Bad(f"vehicle ids {list(ids)} repeat a vehicle")
    tgt = _rows(m.target_n, m.target_e, n)
    if not np.all(np.isfinite(tgt)):
        bad = [v for v, row in zip(ids, tgt) if not np.all(np.isfinite(row))]
        raise _Bad(f"non-finite targets for vehicles {bad}")
    return FormationCommand(int(m.epoch), cmd, ids, tgt)


def _plan(m) -> Plan:
    n = _count(m)
    status = _enum(PlanStatus, m.status, "status")
    return Plan(int(m.epoch), int(m.coordinator), m.t_snap_usec * 1e-6, m.t_start_usec * 1e-6, status,
                tuple(int(v) for v in m.vehicle_ids[:n]), _rows(m.pos_n, m.pos_e, n),
                _rows(m.target_n, m.target_e, n), _rows(m.delta_n, m.delta_e, n), int(m.digest))


def _plan_ack(m) -> PlanAck:
    return PlanAck(int(m.digest), int(m.epoch), int(m.vehicle_id), _enum(AckResult, m.result, "result"))


def _status(m) -> Status:
    _finite(f"min_distance_m/scale/loop_dt_ms {m.min_distance_m}/{m.scale}/{m.loop_dt_ms}",
            m.min_distance_m, m.scale, m.loop_dt_ms)
    return Status(m.time_usec * 1e-6, int(m.epoch), int(m.plan_epoch), float(m.min_distance_m), float(m.scale),
                  float(m.loop_dt_ms), int(m.vehicle_id), _enum(Phase, m.phase, "phase"), StateFlag(int(m.flags)),
                  int(m.autopilot), int(m.stale_mask), int(m.ack_mask), HealthFlag(int(getattr(m, "health", 0)) & 0x3))


_DECODERS = {"FCFCA_PEER_STATE": _peer_state, "FCFCA_FORMATION_COMMAND": _command, "FCFCA_PLAN": _plan,
             "FCFCA_PLAN_ACK": _plan_ack, "FCFCA_STATUS": _status}


def _pad(v) -> list[float]:
    return _fill([float(x) for x in v], 0.0)


def _pad_ids(v) -> list[int]:
    return _fill([int(x) for x in v], 0)


def _fill(v: list, zero) -> list:
    if len(v) > MAX_VEHICLES:
        raise ValueError(f"{len(v)} vehicles: the FCFCA messages hold {MAX_VEHICLES} at most")
    return v + [zero] * (MAX_VEHICLES - len(v))


def to_message(x: FormationMessage) -> Message:
    """The message object of typed value ``x`` (for :meth:`Encoder.encode`)."""
    if isinstance(x, PeerState):
        vn, ve, vd = x.vel_ned_mps
        return build("FCFCA_PEER_STATE", time_usec=usec(x.t_s), lat=x.lat_e7, lon=x.lon_e7, alt=x.alt_mm,
                     vn=float(vn), ve=float(ve), vd=float(vd), epoch=x.epoch, vehicle_id=x.vehicle_id,
                     phase=int(x.phase), flags=int(x.flags))
    if isinstance(x, FormationCommand):
        if x.command is Command.SWAP:
            a, b = x.swap
            return build("FCFCA_FORMATION_COMMAND", epoch=x.epoch, target_n=_pad([]), target_e=_pad([]),
                         command=int(x.command), count=0, vehicle_ids=_pad_ids([]), swap_a=a, swap_b=b)
        t = np.asarray(x.targets_m, float).reshape(-1, 2)
        return build("FCFCA_FORMATION_COMMAND", epoch=x.epoch, target_n=_pad(t[:, 0]), target_e=_pad(t[:, 1]),
                     command=int(x.command), count=len(x.vehicle_ids), vehicle_ids=_pad_ids(x.vehicle_ids),
                     swap_a=0, swap_b=0)
    if isinstance(x, Plan):
        p, t, d = (np.asarray(a, float).reshape(-1, 2) for a in (x.positions_m, x.targets_m, x.deltas_m))
        return build("FCFCA_PLAN", t_snap_usec=usec(x.t_snap_s), t_start_usec=usec(x.t_start_s), digest=x.digest,
                     epoch=x.epoch, pos_n=_pad(p[:, 0]), pos_e=_pad(p[:, 1]), target_n=_pad(t[:, 0]),
                     target_e=_pad(t[:, 1]), delta_n=_pad(d[:, 0]), delta_e=_pad(d[:, 1]),
                     coordinator=x.coordinator, status=int(x.status), count=len(x.vehicle_ids),
                     vehicle_ids=_pad_ids(x.vehicle_ids))
    if isinstance(x, PlanAck):
        return build("FCFCA_PLAN_ACK", digest=x.digest, epoch=x.epoch, vehicle_id=x.vehicle_id, result=int(x.result))
    if isinstance(x, Status):
        return build("FCFCA_STATUS", time_usec=usec(x.t_s), epoch=x.epoch, plan_epoch=x.plan_epoch,
                     min_distance_m=float(x.min_distance_m), scale=float(x.scale), loop_dt_ms=float(x.loop_dt_ms),
                     vehicle_id=x.vehicle_id, phase=int(x.phase), flags=int(x.flags), autopilot=x.autopilot,
                     stale_mask=x.stale_mask, ack_mask=x.ack_mask, health=int(x.health))
    raise TypeError(f"not a formation message: {type(x).__name__}")
