"""The formation messages as typed values (fcfca_uav.mavlink.formation).

Golden bytes pin the wire form of each of the six messages (seq 0, sysid 200,
compid 191, unsigned); the two with scalar fields only are also framed by the
independent spec framer of test_codec_golden. Decoding gives back the value, and
every message that is not one (an enum value the dialect lacks, more rows than the
message holds, off the globe, non-finite) is rejected with its reason.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcfca_uav.mavlink import formation as f
from fcfca_uav.mavlink.codec import Encoder, build, decode_one, mav

from test_codec_golden import frame_v2

PEER = f.PeerState(1000.25, 300000000, 1200000000, 450000, (27.5, -0.5, 0.25), 3, 1, f.Phase.TRANSITION,
                   f.StateFlag.AUTOPILOT_OK | f.StateFlag.STREAMING)
COMMAND = f.FormationCommand(4, f.Command.NEW_CONFIGURATION, (0, 1), np.array([[0.0, 0.0], [100.0, -20.5]]))
SWAP = f.FormationCommand(5, f.Command.SWAP, swap=(0, 1))
PLAN = f.Plan(4, 0, 1000.5, 1002.5, f.PlanStatus.TRANSITION, (0, 1), np.array([[0.0, 0.0], [-60.0, 0.0]]),
              np.array([[0.0, 0.0], [100.0, 0.0]]), np.array([[0.0, 0.0], [0.0, 30.25]]), 0x0123456789ABCDEF)
ACK = f.PlanAck(0x0123456789ABCDEF, 4, 1, f.AckResult.ACCEPTED)
STATUS = f.Status(1001.0, 3, 4, 58.5, 0.75, 1.25, 1, f.Phase.RESTORATION, f.StateFlag(7), 12, 2, 3)

GOLDEN = {
    "peer": (PEER, "fd27000000c8bf6ccf00909a9e3b0000000000a3e111008c8647d0dd06000000dc41000000bf0000803e030000000102038d7c"),
    "command": (COMMAND, "fd48000000c8bf6dcf0004000000000000000000c842000000000000000000000000000000000000000000000000000000000000a4c100000000000000000000000000000000000000000000000001020001acd8"),
    "swap": (SWAP, "fd50000000c8bf6dcf000500000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000020000000000000000000001058c"),
    "plan": (PLAN, "fde1000000c8bf6ecf00206ba23b00000000a0efc03b00000000efcdab89674523010400000000000000000070c20000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000c84200000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000f24100000000000000000000000000000000000000000000000000000200019db6"),
    "ack": (ACK, "fd0d000000c8bf6fcf00efcdab896745230104000000015c0a"),
    # the extension (health 0, stage 0, 256 stale / ack bits) after the 8-bit masks;
    # MAVLink 2 drops the trailing zeros
    "status": (STATUS, "fd45000000c8bf70cf00400caa3b00000000030000000400000000006a420000403f0000a03f0103070c02030000020000000000000000000000000000000000000000000000000000000000000003f1af"),
}


def fields_of(x) -> dict:
    return {k: getattr(x, k) for k in x.__dataclass_fields__}


def _same_value(x, y) -> bool:
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        return np.array_equal(x, y)
    if isinstance(x, tuple) and x and isinstance(x[0], np.ndarray):
        return isinstance(y, tuple) and len(x) == len(y) and all(np.array_equal(a, b) for a, b in zip(x, y))
    return x == y and type(x) is type(y)


def same(a, b) -> bool:
    fa, fb = fields_of(a), fields_of(b)
    return fa.keys() == fb.keys() and all(_same_value(fa[k], fb[k]) for k in fa)


@pytest.mark.parametrize("case", list(GOLDEN))
def test_golden_bytes_and_back(case):
    value, hex_expected = GOLDEN[case]
    data = Encoder(200, 191).encode(f.to_message(value))
    assert data.hex() == hex_expected
    back = f.decode(decode_one(data))
    assert type(back) is type(value) and same(back, value), back


def _scalar_defn(name: str):
    cls = type(build(name, **{k: 0 for k in build_fields(name)}))
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    ext = [k for k in cls.fieldnames if k in EXTENSIONS.get(name, ())]   # MAVLink 2 extensions
    return (name, cls.id, [(k, types[k]) for k in cls.fieldnames if k not in ext], [(k, types[k]) for k in ext])


#: the extension fields of the formation messages, as the dialect XML declares them
EXTENSIONS = {"FCFCA_STATUS": ("health",)}


def build_fields(name: str):
    from fcfca_uav.mavlink.codec import message_class
    return message_class(name).fieldnames


@pytest.mark.parametrize("value,name", [(PEER, "FCFCA_PEER_STATE"), (ACK, "FCFCA_PLAN_ACK")])
def test_scalar_messages_match_the_independent_framer(value, name):
    msg = f.to_message(value)
    defn = _scalar_defn(name)
    independent = frame_v2(defn, {k: getattr(msg, k) for k in build_fields(name)}, 0, 200, 191)
    assert Encoder(200, 191).encode(msg) == independent


def test_enums_are_the_dialects():
    assert [(p.name, p.value) for p in f.Phase] == [("FORMED", 0), ("FORECAST", 1), ("TRANSITION", 2),
                                                   ("RESTORATION", 3), ("IDLE", 4)]
    assert f.Phase.IDLE == mav.FCFCA_PHASE_IDLE and f.StateFlag.SIGNED == mav.FCFCA_FLAG_SIGNED
    assert {s.name: s.value for s in f.PlanStatus} == {"TRANSITION": 0, "DIRECT": 1, "INFEASIBLE": 2, "REFUSED": 3}
    assert {s.name: s.value for s in f.AckResult} == {"ACCEPTED": 0, "MISMATCH": 1, "OLD_EPOCH": 2, "BAD": 3}
    assert f.Command.SWAP == mav.FCFCA_COMMAND_SWAP
    assert int(f.StateFlag(255)) == 255          # every bit is a defined flag


def test_not_a_formation_message_is_none():
    m = build("HEARTBEAT", type=1, autopilot=12, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3)
    assert f.decode(m) is None


def _msg(value, **over):
    m = f.to_message(value)
    for k, v in over.items():
        setattr(m, k, v)
    return m


@pytest.mark.parametrize("value,over,reason", [
    (PEER, {"lat": 900000001}, "off the globe"),
    (PEER, {"vn": math.nan}, "non-finite velocity"),
    (PEER, {"phase": 9}, "phase 9 is not a Phase"),
    (COMMAND, {"command": 4}, "command 4 is not a Command"),
    (COMMAND, {"count": 9}, "count 9 exceeds the 8 rows"),
    (COMMAND, {"target_e": [0.0, math.inf] + [0.0] * 6}, "non-finite targets for vehicles [1]"),
    (COMMAND, {"vehicle_ids": [1, 1] + [0] * 6}, "repeat a vehicle"),
    (SWAP, {"swap_b": 0}, "not two vehicles"),
    (PLAN, {"status": 4}, "status 4 is not a PlanStatus"),
    (PLAN, {"count": 200}, "count 200 exceeds"),
    # a NaN in a plan is no plan (the station's strict JSON view failed on one)
    (PLAN, {"pos_n": [math.nan] + [0.0] * 7}, "non-finite snapshot positions for vehicles [0]"),
    (PLAN, {"target_e": [0.0, math.inf] + [0.0] * 6}, "non-finite targets for vehicles [1]"),
    (PLAN, {"delta_n": [0.0, -math.inf] + [0.0] * 6}, "non-finite transition deltas for vehicles [1]"),
    (ACK, {"result": 7}, "result 7 is not a AckResult"),
    (STATUS, {"min_distance_m": math.nan}, "non-finite min_distance_m"),
])
def test_impossible_messages_are_rejected_with_the_reason(value, over, reason):
    # through the wire, so the rejection is of what a receiver really decodes
    data = Encoder(200, 191).encode(_msg(value, **over))
    r = f.decode(decode_one(data))
    assert isinstance(r, f.Rejected) and reason in r.reason, r
    assert r.name == decode_one(data).get_type()
    if hasattr(value, "epoch"):
        assert r.epoch == value.epoch
    if hasattr(value, "vehicle_id"):
        assert r.vehicle_id == value.vehicle_id


def test_a_whole_that_needs_parts_is_not_one_message():
    nine = f.FormationCommand(1, f.Command.NEW_CONFIGURATION, tuple(range(9)), np.zeros((9, 2)))
    with pytest.raises(ValueError, match="travels in 2 parts"):
        f.to_message(nine)
    assert len(f.to_messages(nine)) == 2
    big = f.FormationCommand(1, f.Command.NEW_CONFIGURATION, tuple(range(256)), np.zeros((256, 2)))
    with pytest.raises(ValueError, match="255 at most"):
        f.to_messages(big)


# ---------------------------------------------------------------- formations of more than 8 vehicles
IDS16 = tuple(range(1, 17))
_R = np.arange(16.0)
C16 = f.FormationCommand(9, f.Command.NEW_CONFIGURATION, IDS16, np.array([[10.0 * k, -5.0 * k] for k in range(16)]))
P16 = f.Plan(9, 1, 2000.5, 2002.5, f.PlanStatus.TRANSITION, IDS16, np.stack([_R * 12.0, -_R], 1),
             np.stack([_R[::-1] * 12.0, _R], 1), np.stack([np.zeros(16), _R * 0.5], 1), 0x1122334455667788,
             tuple(range(15, -1, -1)), (np.stack([_R * -0.25, np.zeros(16)], 1),))
S100 = f.Status(1001.0, 3, 4, 58.5, 0.75, 1.25, 1, f.Phase.TRANSITION, f.StateFlag(7), 12, (1 << 99) | 2,
                (1 << 100) - 1, f.HealthFlag(0), 2)

GOLDEN_PARTS = {
    # rows 0-7 then 8-15 (offset, total 16 at the end of each)
    "command16": (C16, [
        "fd52000000c8bf6dcf000900000000000000000020410000a0410000f04100002042000048420000704200008c42000000800000a0c0000020c1000070c10000a0c10000c8c10000f0c100000cc2010801020304050607080000001052c4",
        "fd52000000c8bf6dcf00090000000000a0420000b4420000c8420000dc420000f0420000024300000c4300001643000020c2000034c2000048c200005cc2000070c2000082c200008cc2000096c20108090a0b0c0d0e0f100000081082df"]),
    # two FCFCA_PLAN parts (offset, total, legs 2, slots), one FCFCA_PLAN_STAGE (leg 2, 16 rows)
    "plan16": (P16, [
        "fdf2000000c8bf6ecf0020353d7700000000a0b95b770000000088776655443322110900000000000000000040410000c041000010420000404200007042000090420000a84200000080000080bf000000c0000040c0000080c00000a0c00000c0c00000e0c0000034430000284300001c4300001043000004430000f0420000d8420000c042000000000000803f0000004000004040000080400000a0400000c0400000e0400000000000000000000000000000000000000000000000000000000000000000000000000000003f0000803f0000c03f0000004000002040000040400000604001000801020304050607080010020f0e0d0c0b0a09082cd3",
        "fdf1000000c8bf6ecf0020353d7700000000a0b95b77000000008877665544332211090000000000c0420000d8420000f042000004430000104300001c430000284300003443000000c1000010c1000020c1000030c1000040c1000050c1000060c1000070c10000a842000090420000704200004042000010420000c04100004041000000000000004100001041000020410000304100004041000050410000604100007041000000000000000000000000000000000000000000000000000000000000000000008040000090400000a0400000b0400000c0400000d0400000e0400000f040010008090a0b0c0d0e0f10081002070605040302016038",
        "fdd1000000c8bf71cf0088776655443322110900000000000080000080be000000bf000040bf000080bf0000a0bf0000c0bf0000e0bf000000c0000010c0000020c0000030c0000040c0000050c0000060c0000070c0000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000000001020010100f9f"]),
}


def _wire(msgs, enc=None):
    enc = enc or Encoder(200, 191)
    return [enc.encode(m) for m in msgs]


@pytest.mark.parametrize("case", list(GOLDEN_PARTS))
def test_golden_bytes_of_the_parts_and_back(case):
    value, hexes = GOLDEN_PARTS[case]
    data = [Encoder(200, 191).encode(m) for m in f.to_messages(value)]
    assert [d.hex() for d in data] == hexes
    assert all(len(d) - 12 <= 255 for d in data)             # MAVLink 2 payloads
    r = f.Reassembly()
    outs = [r.feed(f.decode(decode_one(d))) for d in data]
    assert outs[:-1] == [None] * (len(data) - 1)
    assert type(outs[-1]) is type(value) and same(outs[-1], value), outs[-1]


def test_status_carries_the_bits_of_a_hundred_vehicles():
    data = Encoder(200, 191).encode(f.to_message(S100))
    assert data.hex() == ("fd51000000c8bf70cf00400caa3b00000000030000000400000000006a420000403f0000a03f0102070c02ff"
                          "00020200000000000000000000000800000000000000000000000000000000000000ffffffffffffffffffffffff0f6603")
    back = f.decode(decode_one(data))
    assert same(back, S100) and back.stale_mask >> 99 == 1 and bin(back.ack_mask).count("1") == 100
    m = decode_one(data)
    assert (m.stale_mask, m.ack_mask, m.stage) == (2, 0xFF, 2)      # the first 8 in the base fields


def _parts(value):
    return [f.decode(decode_one(d)) for d in _wire(f.to_messages(value))]


def test_a_hundred_vehicle_plan_in_stages_arrives_in_any_order():
    n = 100
    rng = np.random.default_rng(3)
    leg = lambda: np.round(rng.normal(0, 30, (n, 2))).astype(np.float32).astype(float)  # noqa: E731
    plan = f.Plan(7, 4, 10.0, 12.0, f.PlanStatus.TRANSITION, tuple(range(n)), leg(), leg(), leg(), 99,
                  tuple(int(v) for v in rng.permutation(n)), (leg(), leg(), leg()))
    parts = _parts(plan)
    assert len(parts) == 13 + 3 * 5
    r = f.Reassembly()
    order = rng.permutation(len(parts))
    outs = [r.feed(parts[k]) for k in order]
    assert [o for o in outs[:-1] if o is not None] == []
    assert same(outs[-1], plan)
    # a repeat of the plan gives it back once, at its first part (one answer per repeat)
    again = [r.feed(p) for p in parts]
    assert sum(o is not None for o in again) == 1 and same(again[0], plan)


def test_parts_that_disagree_are_rejected_with_the_reason():
    parts = _parts(P16)
    r = f.Reassembly()
    assert r.feed(parts[0]) is None
    other = f.PlanPart(**{**vars(parts[1]), "t_start_s": parts[1].t_start_s + 1.0})
    bad = r.feed(other)
    assert isinstance(bad, f.Rejected) and "header" in bad.reason and bad.epoch == 9
    moved = f.PlanPart(**{**vars(parts[0]), "vehicle_ids": (9,) + parts[0].vehicle_ids[1:]})
    bad = r.feed(moved)
    assert isinstance(bad, f.Rejected) and "row 0 is vehicle 9 here and vehicle 1 in another part" in bad.reason
    wider = f.StagePart(**{**vars(parts[2]), "total": 17})
    bad = r.feed(wider)
    assert isinstance(bad, f.Rejected) and "17 rows for a whole of 16" in bad.reason
    late_leg = f.StagePart(**{**vars(parts[2]), "leg": 3})
    bad = r.feed(late_leg)
    assert isinstance(bad, f.Rejected) and "leg 3 of a plan of 2 legs" in bad.reason
    # slots that give two vehicles one row: rejected when the whole is put together
    r2 = f.Reassembly()
    twice = f.PlanPart(**{**vars(parts[1]), "slots": (0,) * 8})
    outs = [r2.feed(p) for p in (parts[0], twice, parts[2])]
    assert isinstance(outs[-1], f.Rejected) and "do not give each vehicle one row" in outs[-1].reason
    # and nothing was lost: the right parts still give the plan
    assert same([r.feed(p) for p in parts][-1], P16)


@pytest.mark.parametrize("name,over,reason", [
    ("FCFCA_FORMATION_COMMAND", {"offset": 12, "total": 16}, "rows 12..19 beyond the total of 16"),
    ("FCFCA_FORMATION_COMMAND", {"offset": 3, "total": 0}, "offset 3 without a total"),
    ("FCFCA_PLAN", {"slot": [16] + [0] * 7}, "slots [16] beyond the total of 16 rows"),
    ("FCFCA_PLAN", {"status": 1}, "2 legs in a plan of status DIRECT"),
    ("FCFCA_PLAN_STAGE", {"leg": 1}, "leg 1: FCFCA_PLAN_STAGE carries legs 2 and later"),
    ("FCFCA_PLAN_STAGE", {"count": 25}, "count 25 exceeds the 24 rows"),
])
def test_impossible_parts_are_rejected_with_the_reason(name, over, reason):
    msgs = f.to_messages(C16) + f.to_messages(P16)
    m = next(x for x in msgs if x.get_type() == name)
    for k, v in over.items():
        setattr(m, k, v)
    r = f.decode(decode_one(Encoder(200, 191).encode(m)))
    assert isinstance(r, f.Rejected) and reason in r.reason and r.name == name, r
