"""The formation network's messages (the ``fcfca`` dialect) as typed values. No I/O.

One place maps the six FCFCA messages to and from Python objects, for the companion
and the ground station alike:

* :func:`decode` -- a decoded pymavlink message to a typed value
  (:class:`PeerState`, :class:`FormationCommand`, :class:`Plan`, :class:`PlanAck`,
  :class:`Status`, or a part of a larger command or plan: :class:`CommandPart`,
  :class:`PlanPart`, :class:`StagePart`), or a :class:`Rejected` that says why (an
  enum value the dialect does not define, more rows than the message holds, rows
  beyond the whole, a position off the globe, a non-finite number), or ``None`` for a
  message that is not one of the six;
* :class:`Reassembly` -- parts back into the whole :class:`FormationCommand` /
  :class:`Plan`, each part checked against the others (a part that disagrees is a
  :class:`Rejected` with the reason);
* :func:`to_messages` -- a typed value to the message objects
  :class:`~fcfca_uav.mavlink.codec.Encoder` packs (:func:`to_message` when it fits in
  one).

Formations of more than 8 vehicles. The fixed arrays of FCFCA_FORMATION_COMMAND and
FCFCA_PLAN hold 8 rows, and a MAVLink payload holds 255 bytes, so a larger command or
plan travels in parts: each part names its first row (``offset``, formation file
order) and the whole's row count (``total``; 0 on the wire for a message that is the
whole, as before the parts). A plan in stages adds FCFCA_PLAN_STAGE parts (24 rows
each) for its legs after the first; the digest in every part covers every leg, the
snapshot, the commanded targets and the slot each vehicle takes (``slot``: a free
assignment). The row counts are uint8 and FCFCA_STATUS's stale / ack bits are 256
bits wide, so the protocol carries :data:`MAX_FORMATION_VEHICLES` vehicles.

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
    "Phase", "StateFlag", "HealthFlag", "Command", "PlanStatus", "AckResult", "MAX_FORMATION_VEHICLES", "ROWS", "STAGE_ROWS",
    "PeerState", "FormationCommand", "Plan", "PlanAck", "Status", "Rejected", "FormationMessage",
    "CommandPart", "PlanPart", "StagePart", "Part", "Reassembly",
    "decode", "to_message", "to_messages", "usec", "on_globe", "MESSAGE_NAMES",
]

#: Rows of the fixed arrays of FCFCA_FORMATION_COMMAND and FCFCA_PLAN (one part).
ROWS = 8
#: Rows of one FCFCA_PLAN_STAGE part.
STAGE_ROWS = 24
#: Vehicles the protocol carries: row counts are uint8, the stale / ack bits 256 wide.
MAX_FORMATION_VEHICLES = 255
_BITS_BYTES = 32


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
    ((n, 2) [north, east] m, float32-exact) row by row; SWAP: ``swap`` = (a, b);
    REFORM_WITHOUT: ``swap`` = (k, k), k the lost vehicle (swap_a on the wire)."""

    epoch: int
    command: Command
    vehicle_ids: tuple[int, ...] = ()
    targets_m: np.ndarray | None = None
    swap: tuple[int, int] | None = None


@dataclass(frozen=True, eq=False)
class Plan:
    """FCFCA_PLAN (all its parts, with the FCFCA_PLAN_STAGE parts): the coordinator's
    plan of an epoch with its snapshot; arrays (n, 2) [north, east] m relative to the
    formation reference, float32-exact.

    ``targets_m`` are the commanded targets (formation order); ``slots[k]`` is the row
    of them that vehicle k takes (() : its own, the fixed assignment). ``deltas_m`` is
    the first leg (stage target minus final slot); ``more_legs_m`` the legs after it,
    in order, each (n, 2) the same way."""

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
    slots: tuple[int, ...] = ()
    more_legs_m: tuple[np.ndarray, ...] = ()

    @property
    def legs(self) -> int:
        """Legs flown: 0 (direct, or not flown), 1 (one transition) or more (stages)."""
        return 1 + len(self.more_legs_m) if self.status is PlanStatus.TRANSITION else 0


@dataclass(frozen=True, eq=False)
class CommandPart:
    """One FCFCA_FORMATION_COMMAND of a NEW_CONFIGURATION in parts: rows ``offset`` ..
    ``offset + len(vehicle_ids)`` of ``total``."""

    epoch: int
    command: Command
    offset: int
    total: int
    vehicle_ids: tuple[int, ...]
    targets_m: np.ndarray


@dataclass(frozen=True, eq=False)
class PlanPart:
    """One FCFCA_PLAN of a plan in parts: its header and rows ``offset`` .. of ``total``."""

    epoch: int
    coordinator: int
    t_snap_s: float
    t_start_s: float
    status: PlanStatus
    digest: int
    offset: int
    total: int
    legs: int
    vehicle_ids: tuple[int, ...]
    positions_m: np.ndarray
    targets_m: np.ndarray
    deltas_m: np.ndarray
    slots: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class StagePart:
    """One FCFCA_PLAN_STAGE: rows ``offset`` .. of leg ``leg`` (2 ..) of a plan in stages."""

    epoch: int
    coordinator: int
    digest: int
    leg: int
    offset: int
    total: int
    deltas_m: np.ndarray


Part = CommandPart | PlanPart | StagePart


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
    bit k of ``stale_mask`` / ``ack_mask`` is the k-th vehicle of the formation file
    (any width up to 256 bits: the first 8 in the base fields, all of them in the
    extension's ``stale_bits`` / ``ack_bits``). ``stage`` is the leg of the plan flown
    in TRANSITION (0: the first)."""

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
    stage: int = 0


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

MESSAGE_NAMES = ("FCFCA_PEER_STATE", "FCFCA_FORMATION_COMMAND", "FCFCA_PLAN", "FCFCA_PLAN_ACK", "FCFCA_STATUS",
                 "FCFCA_PLAN_STAGE")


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


def _span(m, rows: int) -> tuple[int, int, int]:
    """(offset, count, total) of a message that may be one part of a larger whole."""
    n = int(m.count)
    if n > rows:
        raise _Bad(f"count {n} exceeds the {rows} rows the message holds")
    offset, total = int(getattr(m, "offset", 0)), int(getattr(m, "total", 0))
    if total == 0:                      # the whole in one message (also before the parts existed)
        if offset != 0:
            raise _Bad(f"offset {offset} without a total")
        return 0, n, n
    if offset + n > total:
        raise _Bad(f"rows {offset}..{offset + n - 1} beyond the total of {total}")
    return offset, n, total


def _rows(north, east, n: int) -> np.ndarray:
    return np.stack([np.asarray(north[:n], float), np.asarray(east[:n], float)], axis=1).reshape(n, 2)


def _finite_rows(what: str, ids, rows: np.ndarray) -> np.ndarray:
    """``rows`` if every value is finite, else the rejection naming the vehicles."""
    if not np.all(np.isfinite(rows)):
        bad = [v for v, row in zip(ids, rows) if not np.all(np.isfinite(row))]
        raise _Bad(f"non-finite {what} for vehicles {bad}")
    return rows


def _ids(m, n: int) -> tuple[int, ...]:
    ids = tuple(int(v) for v in m.vehicle_ids[:n])
    if len(set(ids)) != n:
        raise _Bad(f"vehicle ids {list(ids)} repeat a vehicle")
    return ids


def decode(m: Message) -> FormationMessage | Part | Rejected | None:
    """The typed value of FCFCA message ``m`` (a whole, or a :data:`Part` for
    :class:`Reassembly`), a :class:`Rejected` with the reason, or None when ``m`` is
    not a formation message."""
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


def _command(m) -> FormationCommand | CommandPart:
    cmd = _enum(Command, m.command, "command")
    if cmd is Command.SWAP:
        if m.swap_a == m.swap_b:
            raise _Bad(f"swap {m.swap_a}<->{m.swap_b}: not two vehicles")
        return FormationCommand(int(m.epoch), cmd, swap=(int(m.swap_a), int(m.swap_b)))
    if cmd is Command.REFORM_WITHOUT:          # the lost vehicle in swap_a
        return FormationCommand(int(m.epoch), cmd, swap=(int(m.swap_a), int(m.swap_a)))
    offset, n, total = _span(m, ROWS)
    ids = _ids(m, n)
    tgt = _finite_rows("targets", ids, _rows(m.target_n, m.target_e, n))
    if total == n:
        return FormationCommand(int(m.epoch), cmd, ids, tgt)
    return CommandPart(int(m.epoch), cmd, offset, total, ids, tgt)


def _plan(m) -> Plan | PlanPart:
    offset, n, total = _span(m, ROWS)
    status = _enum(PlanStatus, m.status, "status")
    legs = int(getattr(m, "legs", 0))
    if legs and status is not PlanStatus.TRANSITION:
        raise _Bad(f"{legs} legs in a plan of status {status.name}")
    if status is PlanStatus.TRANSITION:
        legs = max(legs, 1)
    ids = tuple(int(v) for v in m.vehicle_ids[:n])
    if int(getattr(m, "total", 0)) == 0:
        slots = tuple(range(n))         # the whole in one message without slots: identities
    else:
        slots = tuple(int(v) for v in m.slot[:n])
        bad = [v for v in slots if v >= total]
        if bad:
            raise _Bad(f"slots {bad} beyond the total of {total} rows")
    # a plan is shown by every ground station and checked by every companion: a NaN in
    # it is no plan (the station's strict JSON view failed on one, found by the fuzzer)
    part = PlanPart(int(m.epoch), int(m.coordinator), m.t_snap_usec * 1e-6, m.t_start_usec * 1e-6, status,
                    int(m.digest), offset, total, legs, ids,
                    _finite_rows("snapshot positions", ids, _rows(m.pos_n, m.pos_e, n)),
                    _finite_rows("targets", ids, _rows(m.target_n, m.target_e, n)),
                    _finite_rows("transition deltas", ids, _rows(m.delta_n, m.delta_e, n)), slots)
    if total == n and legs <= 1:
        return _whole_plan(part, slots, ())
    return part


def _whole_plan(p: PlanPart, slots, more) -> Plan:
    ident = tuple(slots) == tuple(range(len(slots)))
    return Plan(p.epoch, p.coordinator, p.t_snap_s, p.t_start_s, p.status, p.vehicle_ids, p.positions_m,
                p.targets_m, p.deltas_m, p.digest, () if ident else tuple(slots), tuple(more))


def _plan_stage(m) -> StagePart:
    offset, n, total = _span(m, STAGE_ROWS)
    if total == 0 or n == 0:
        raise _Bad("a stage part without rows")
    if int(m.leg) < 2:
        raise _Bad(f"leg {m.leg}: FCFCA_PLAN_STAGE carries legs 2 and later")
    return StagePart(int(m.epoch), int(m.coordinator), int(m.digest), int(m.leg), offset, total,
                     _finite_rows(f"leg {int(m.leg)} deltas", [f"row {offset + j}" for j in range(n)],
                                  _rows(m.delta_n, m.delta_e, n)))


def _plan_ack(m) -> PlanAck:
    return PlanAck(int(m.digest), int(m.epoch), int(m.vehicle_id), _enum(AckResult, m.result, "result"))


def _bits(base: int, ext) -> int:
    return int(base) | int.from_bytes(bytes(int(b) for b in ext), "little")


def _status(m) -> Status:
    _finite(f"min_distance_m/scale/loop_dt_ms {m.min_distance_m}/{m.scale}/{m.loop_dt_ms}",
            m.min_distance_m, m.scale, m.loop_dt_ms)
    return Status(m.time_usec * 1e-6, int(m.epoch), int(m.plan_epoch), float(m.min_distance_m), float(m.scale),
                  float(m.loop_dt_ms), int(m.vehicle_id), _enum(Phase, m.phase, "phase"), StateFlag(int(m.flags)),
                  int(m.autopilot), _bits(m.stale_mask, m.stale_bits), _bits(m.ack_mask, m.ack_bits),
                  HealthFlag(int(m.health) & 0x3), int(m.stage))


_DECODERS = {"FCFCA_PEER_STATE": _peer_state, "FCFCA_FORMATION_COMMAND": _command, "FCFCA_PLAN": _plan,
             "FCFCA_PLAN_ACK": _plan_ack, "FCFCA_STATUS": _status, "FCFCA_PLAN_STAGE": _plan_stage}


# ---------------------------------------------------------------------- reassembly
class _Whole:
    """Rows of one command or plan being put together from its parts."""

    def __init__(self, header: tuple, total: int, legs: int) -> None:
        self.header = header
        self.total = total
        self.legs = legs
        self.ids: list[int | None] = [None] * total
        self.rows: dict[str, np.ndarray] = {}
        self.have: dict[str, np.ndarray] = {}
        self.slots = [0] * total
        self.done = None

    def put(self, kind: str, offset: int, data: np.ndarray) -> None:
        if kind not in self.rows:
            self.rows[kind] = np.zeros((self.total, 2))
            self.have[kind] = np.zeros(self.total, bool)
        self.rows[kind][offset:offset + len(data)] = data
        self.have[kind][offset:offset + len(data)] = True

    def complete(self, kinds) -> bool:
        return all(k in self.have and bool(self.have[k].all()) for k in kinds)


class Reassembly:
    """Parts of commands and plans put back together (pure, bounded).

    :meth:`feed` takes whatever :func:`decode` returned and gives back the whole
    value (a whole message passes through; a part that completes its whole returns
    it, and so does the first part of a whole already complete: the repeat of a
    plan), None while parts are missing, or a :class:`Rejected` for a part that
    disagrees with the parts already held (another header, another vehicle on a row,
    another total) or a whole whose slots are not one per vehicle. At most ``keep``
    wholes are held; the oldest goes first.
    """

    def __init__(self, keep: int = 8) -> None:
        self.keep = keep
        self._held: dict[tuple, _Whole] = {}

    def _get(self, key: tuple, header: tuple, total: int, legs: int, name: str) -> _Whole:
        w = self._held.get(key)
        if w is None:
            w = self._held[key] = _Whole(header, total, legs)
            while len(self._held) > self.keep:
                self._held.pop(next(iter(self._held)))
            return w
        if w.total != total:
            raise _Bad(f"a part of {total} rows for a whole of {w.total}")
        if header and w.header and header != w.header:
            raise _Bad(f"a part whose header {header} differs from the one held {w.header}")
        if header and not w.header:
            w.header, w.legs = header, legs
        return w

    def feed(self, x):
        if isinstance(x, (CommandPart, PlanPart, StagePart)):
            name = {CommandPart: "FCFCA_FORMATION_COMMAND", PlanPart: "FCFCA_PLAN",
                    StagePart: "FCFCA_PLAN_STAGE"}[type(x)]
            try:
                return self._feed(x)
            except _Bad as exc:
                return Rejected(name, str(exc), None, x.epoch)
        return x

    def _rows_ids(self, w: _Whole, offset: int, ids) -> None:
        for k, v in enumerate(ids):
            have = w.ids[offset + k]
            if have is not None and have != v:
                raise _Bad(f"row {offset + k} is vehicle {v} here and vehicle {have} in another part")
        for k, v in enumerate(ids):
            w.ids[offset + k] = v

    def _feed(self, x):
        if isinstance(x, CommandPart):
            w = self._get(("cmd", x.epoch), ("new_configuration",), x.total, 0, "FCFCA_FORMATION_COMMAND")
            first = x.offset == 0
            self._rows_ids(w, x.offset, x.vehicle_ids)
            w.put("targets", x.offset, x.targets_m)
            if w.done is not None:
                return w.done if first else None
            if not w.complete(["targets"]):
                return None
            ids = tuple(w.ids)
            if len(set(ids)) != w.total:
                raise _Bad(f"vehicle ids {list(ids)} repeat a vehicle")
            w.done = FormationCommand(x.epoch, x.command, ids, w.rows["targets"].copy())
            return w.done
        key = ("plan", x.epoch, x.coordinator, x.digest)
        if isinstance(x, StagePart):
            w = self._get(key, (), x.total, 0, "FCFCA_PLAN_STAGE")
            if w.header and x.leg > w.legs:
                raise _Bad(f"leg {x.leg} of a plan of {w.legs} legs")
            w.put(f"leg{x.leg}", x.offset, x.deltas_m)
            first = False
        else:
            header = (x.t_snap_s, x.t_start_s, x.status, x.legs)
            w = self._get(key, header, x.total, x.legs, "FCFCA_PLAN")
            self._rows_ids(w, x.offset, x.vehicle_ids)
            for kind, a in (("pos", x.positions_m), ("targets", x.targets_m), ("delta", x.deltas_m)):
                w.put(kind, x.offset, a)
            w.slots[x.offset:x.offset + len(x.slots)] = list(x.slots)
            first = x.offset == 0
        if w.done is not None:
            return w.done if first else None
        if not w.header:
            return None
        legs = w.legs
        extra = [k for k in w.have if k.startswith("leg") and int(k[3:]) > legs]
        if extra:
            raise _Bad(f"{extra[0]} of a plan of {legs} legs")
        if not w.complete(["pos", "targets", "delta"] + [f"leg{k}" for k in range(2, legs + 1)]):
            return None
        if sorted(w.slots) != list(range(w.total)):
            raise _Bad(f"slots {w.slots} do not give each vehicle one row")
        ids = tuple(w.ids)
        if len(set(ids)) != w.total:
            raise _Bad(f"vehicle ids {list(ids)} repeat a vehicle")
        t_snap, t_start, status, _ = w.header
        part = PlanPart(x.epoch, x.coordinator, t_snap, t_start, status, x.digest, 0, w.total, legs, ids,
                        w.rows["pos"].copy(), w.rows["targets"].copy(), w.rows["delta"].copy(), tuple(w.slots))
        w.done = _whole_plan(part, w.slots, [w.rows[f"leg{k}"].copy() for k in range(2, legs + 1)])
        return w.done


# ---------------------------------------------------------------------- encoding
def _fill(v: list, zero, rows: int = ROWS) -> list:
    return v + [zero] * (rows - len(v))


def _check_size(n: int) -> None:
    if n > MAX_FORMATION_VEHICLES:
        raise ValueError(f"{n} vehicles: the formation protocol carries {MAX_FORMATION_VEHICLES} at most")


def _chunks(n: int, rows: int):
    return [(a, min(n, a + rows)) for a in range(0, max(n, 1), rows)]


def _mask_bytes(mask: int) -> list[int]:
    if mask < 0 or mask >= 1 << (8 * _BITS_BYTES):
        raise ValueError(f"mask {mask:#x} does not fit the {8 * _BITS_BYTES} vehicle bits")
    return list(int(mask).to_bytes(_BITS_BYTES, "little"))


def to_messages(x: FormationMessage) -> list[Message]:
    """The message objects of typed value ``x``, in order: one, or the parts of a
    command or plan larger than one message (for :meth:`Encoder.encode` each)."""
    if isinstance(x, FormationCommand) and x.command not in (Command.SWAP, Command.REFORM_WITHOUT):
        t = np.asarray(x.targets_m, float).reshape(-1, 2)
        n = len(x.vehicle_ids)
        _check_size(n)
        whole = n <= ROWS
        out = []
        for a, b in _chunks(n, ROWS):
            out.append(build("FCFCA_FORMATION_COMMAND", epoch=x.epoch, target_n=_fill([float(v) for v in t[a:b, 0]], 0.0),
                             target_e=_fill([float(v) for v in t[a:b, 1]], 0.0), command=int(x.command),
                             count=b - a, vehicle_ids=_fill([int(v) for v in x.vehicle_ids[a:b]], 0),
                             swap_a=0, swap_b=0, offset=0 if whole else a, total=0 if whole else n))
        return out
    if isinstance(x, Plan):
        p, t, d = (np.asarray(a, float).reshape(-1, 2) for a in (x.positions_m, x.targets_m, x.deltas_m))
        n = len(x.vehicle_ids)
        _check_size(n)
        slots = list(x.slots) if x.slots else list(range(n))
        legs = x.legs
        whole = n <= ROWS and legs <= 1 and not x.slots
        out = []
        for a, b in _chunks(n, ROWS):
            out.append(build("FCFCA_PLAN", t_snap_usec=usec(x.t_snap_s), t_start_usec=usec(x.t_start_s),
                             digest=x.digest, epoch=x.epoch,
                             pos_n=_fill([float(v) for v in p[a:b, 0]], 0.0), pos_e=_fill([float(v) for v in p[a:b, 1]], 0.0),
                             target_n=_fill([float(v) for v in t[a:b, 0]], 0.0),
                             target_e=_fill([float(v) for v in t[a:b, 1]], 0.0),
                             delta_n=_fill([float(v) for v in d[a:b, 0]], 0.0),
                             delta_e=_fill([float(v) for v in d[a:b, 1]], 0.0),
                             coordinator=x.coordinator, status=int(x.status), count=b - a,
                             vehicle_ids=_fill([int(v) for v in x.vehicle_ids[a:b]], 0),
                             offset=0 if whole else a, total=0 if whole else n, legs=0 if whole else legs,
                             slot=_fill(slots[a:b], 0) if not whole else [0] * ROWS))
        for k, leg in enumerate(x.more_legs_m, start=2):
            g = np.asarray(leg, float).reshape(-1, 2)
            for a, b in _chunks(n, STAGE_ROWS):
                out.append(build("FCFCA_PLAN_STAGE", digest=x.digest, epoch=x.epoch,
                                 delta_n=_fill([float(v) for v in g[a:b, 0]], 0.0, STAGE_ROWS),
                                 delta_e=_fill([float(v) for v in g[a:b, 1]], 0.0, STAGE_ROWS),
                                 coordinator=x.coordinator, leg=k, offset=a, count=b - a, total=n))
        return out
    return [to_message(x)]


def to_message(x: FormationMessage) -> Message:
    """The one message object of typed value ``x`` (for :meth:`Encoder.encode`); a
    command or plan that needs parts raises ValueError (use :func:`to_messages`)."""
    if isinstance(x, PeerState):
        vn, ve, vd = x.vel_ned_mps
        return build("FCFCA_PEER_STATE", time_usec=usec(x.t_s), lat=x.lat_e7, lon=x.lon_e7, alt=x.alt_mm,
                     vn=float(vn), ve=float(ve), vd=float(vd), epoch=x.epoch, vehicle_id=x.vehicle_id,
                     phase=int(x.phase), flags=int(x.flags))
    if isinstance(x, FormationCommand):
        if x.command in (Command.SWAP, Command.REFORM_WITHOUT):
            a, b = x.swap
            b = 0 if x.command is Command.REFORM_WITHOUT else b
            return build("FCFCA_FORMATION_COMMAND", epoch=x.epoch, target_n=_fill([], 0.0), target_e=_fill([], 0.0),
                         command=int(x.command), count=0, vehicle_ids=_fill([], 0), swap_a=a, swap_b=b,
                         offset=0, total=0)
        out = to_messages(x)
        if len(out) != 1:
            raise ValueError(f"{len(x.vehicle_ids)} vehicles: the command travels in {len(out)} parts (to_messages)")
        return out[0]
    if isinstance(x, Plan):
        out = to_messages(x)
        if len(out) != 1:
            raise ValueError(f"the plan of {len(x.vehicle_ids)} vehicles and {x.legs} legs travels in "
                             f"{len(out)} parts (to_messages)")
        return out[0]
    if isinstance(x, PlanAck):
        return build("FCFCA_PLAN_ACK", digest=x.digest, epoch=x.epoch, vehicle_id=x.vehicle_id, result=int(x.result))
    if isinstance(x, Status):
        return build("FCFCA_STATUS", time_usec=usec(x.t_s), epoch=x.epoch, plan_epoch=x.plan_epoch,
                     min_distance_m=float(x.min_distance_m), scale=float(x.scale), loop_dt_ms=float(x.loop_dt_ms),
                     vehicle_id=x.vehicle_id, phase=int(x.phase), flags=int(x.flags), autopilot=x.autopilot,
                     stale_mask=x.stale_mask & 0xFF, ack_mask=x.ack_mask & 0xFF, health=int(x.health),
                     stage=int(x.stage), stale_bits=_mask_bytes(x.stale_mask), ack_bits=_mask_bytes(x.ack_mask))
    raise TypeError(f"not a formation message: {type(x).__name__}")
