"""The formation messages as typed values (fcfca_uav.mavlink.formation).

Golden bytes pin the wire form of each of the five messages (seq 0, sysid 200,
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
    "status": (STATUS, "fd22000000c8bf70cf00400caa3b00000000030000000400000000006a420000403f0000a03f0103070c02032e57"),
}


def fields_of(x) -> dict:
    return {k: getattr(x, k) for k in x.__dataclass_fields__}


def same(a, b) -> bool:
    fa, fb = fields_of(a), fields_of(b)
    return fa.keys() == fb.keys() and all(
        np.array_equal(fa[k], fb[k]) if isinstance(fa[k], np.ndarray) or isinstance(fb[k], np.ndarray)
        else fa[k] == fb[k] and type(fa[k]) is type(fb[k]) for k in fa)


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


@pytest.mark.parametrize("value,name", [(PEER, "FCFCA_PEER_STATE"), (ACK, "FCFCA_PLAN_ACK"),
                                        (STATUS, "FCFCA_STATUS")])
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
    (COMMAND, {"command": 3}, "command 3 is not a Command"),
    (COMMAND, {"count": 9}, "count 9 exceeds the 8 rows"),
    (COMMAND, {"target_e": [0.0, math.inf] + [0.0] * 6}, "non-finite targets for vehicles [1]"),
    (COMMAND, {"vehicle_ids": [1, 1] + [0] * 6}, "repeat a vehicle"),
    (SWAP, {"swap_b": 0}, "not two vehicles"),
    (PLAN, {"status": 4}, "status 4 is not a PlanStatus"),
    (PLAN, {"count": 200}, "count 200 exceeds"),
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


def test_more_vehicles_than_the_message_holds_cannot_be_encoded():
    big = f.PlanAck(0, 1, 1, f.AckResult.BAD)
    assert f.decode(f.to_message(big)).result is f.AckResult.BAD
    nine = f.FormationCommand(1, f.Command.NEW_CONFIGURATION, tuple(range(9)), np.zeros((9, 2)))
    with pytest.raises(ValueError, match="8 at most"):
        f.to_message(nine)
