"""Golden bytes for the codec, computed independently of pymavlink from the MAVLink spec.

The reference framer below follows https://mavlink.io/en/guide/serialization.html:
MAVLink 2 header (0xFD, len, incompat, compat, seq, sysid, compid, msgid 24-bit LE),
payload fields in wire order (sorted by type size, stable; extensions last and
not sorted), trailing zero bytes of the payload truncated, then the X.25
(CRC-16/MCRF4XX) checksum over header-after-magic + payload + CRC_EXTRA.
CRC_EXTRA itself is computed from the message definition as the spec describes.
The hex strings are pinned: if pymavlink or our adapter ever changes a byte, the
test says so.
"""

from __future__ import annotations

import struct

import pytest

from fcfca_uav.mavlink import codec

# --- an independent implementation of the spec ---------------------------------------


def x25_crc(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX, bit by bit (polynomial 0x1021 reflected = 0x8408)."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
    return crc


_SIZES = {"uint8_t": 1, "int8_t": 1, "uint16_t": 2, "int16_t": 2, "uint32_t": 4,
          "int32_t": 4, "float": 4, "uint64_t": 8, "int64_t": 8, "double": 8}
_FMT = {"uint8_t": "B", "int8_t": "b", "uint16_t": "H", "int16_t": "h", "uint32_t": "I",
        "int32_t": "i", "float": "f", "uint64_t": "Q", "int64_t": "q", "double": "d"}

# (name, type) in XML order; extension fields after the "ext" marker.
HEARTBEAT = ("HEARTBEAT", 0, [("type", "uint8_t"), ("autopilot", "uint8_t"),
                              ("base_mode", "uint8_t"), ("custom_mode", "uint32_t"),
                              ("system_status", "uint8_t"), ("mavlink_version", "uint8_t")], [])
COMMAND_ACK = ("COMMAND_ACK", 77, [("command", "uint16_t"), ("result", "uint8_t")],
               [("progress", "uint8_t"), ("result_param2", "int32_t"),
                ("target_system", "uint8_t"), ("target_component", "uint8_t")])
GLOBAL_POSITION_INT = ("GLOBAL_POSITION_INT", 33,
                       [("time_boot_ms", "uint32_t"), ("lat", "int32_t"), ("lon", "int32_t"),
                        ("alt", "int32_t"), ("relative_alt", "int32_t"), ("vx", "int16_t"),
                        ("vy", "int16_t"), ("vz", "int16_t"), ("hdg", "uint16_t")], [])


def wire_order(fields):
    return sorted(fields, key=lambda f: -_SIZES[f[1]])  # sorted() is stable


def crc_extra(defn) -> int:
    name, _, base, _ext = defn
    crc = x25_crc(f"{name} ".encode())
    for fname, ftype in wire_order(base):
        crc = x25_crc(f"{ftype} ".encode(), crc)
        crc = x25_crc(f"{fname} ".encode(), crc)
    return (crc & 0xFF) ^ (crc >> 8)


def frame_v2(defn, values: dict, seq: int, sysid: int, compid: int) -> bytes:
    name, msgid, base, ext = defn
    order = wire_order(base) + list(ext)
    payload = b"".join(struct.pack("<" + _FMT[t], values[f]) for f, t in order)
    payload = payload.rstrip(b"\x00") or b"\x00"  # at least one byte stays
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, compid,
                         msgid & 0xFFFF, msgid >> 16)
    crc = x25_crc(header[1:] + payload)
    crc = x25_crc(bytes([crc_extra(defn)]), crc)
    return header + payload + struct.pack("<H", crc)


# --- the pinned cases -------------------------------------------------------------------

HB_FIELDS = dict(type=2, autopilot=12, base_mode=129, custom_mode=6 << 16,
                 system_status=4, mavlink_version=3)
ACK_FIELDS = dict(command=400, result=0, progress=0, result_param2=0,
                  target_system=255, target_component=190)
GPI_FIELDS = dict(time_boot_ms=123456, lat=473977420, lon=85455940, alt=498000,
                  relative_alt=10000, vx=250, vy=-125, vz=-50, hdg=9000)

CASES = [
    (HEARTBEAT, HB_FIELDS, 7,
     "fd09000007010100000000000600020c8104039123"),
    (COMMAND_ACK, ACK_FIELDS, 8,
     "fd0a0000080101" "4d0000" "9001" "00" "00" "00000000" "ffbe" "12d3"),
    (GLOBAL_POSITION_INT, GPI_FIELDS, 9,
     "fd1c0000090101" "210000" "40e20100" "4c52401c" "44f41705" "50990700" "10270000"
     "fa00" "83ff" "ceff" "2823" "a03c"),
]


@pytest.mark.parametrize("defn,expected", [(HEARTBEAT, 50), (COMMAND_ACK, 143), (GLOBAL_POSITION_INT, 104)])
def test_crc_extra_from_definition_matches_spec_and_dialect(defn, expected):
    assert crc_extra(defn) == expected
    assert codec.crc_extra(defn[0]) == expected


@pytest.mark.parametrize("defn,fields,seq,hex_expected", CASES, ids=["HEARTBEAT", "COMMAND_ACK", "GLOBAL_POSITION_INT"])
def test_golden_bytes(defn, fields, seq, hex_expected):
    independent = frame_v2(defn, fields, seq, 1, 1)
    assert independent.hex() == hex_expected, "reference framer disagrees with the pinned bytes"
    enc = codec.Encoder(1, 1)
    for _ in range(seq):  # bring the sequence number to `seq`
        enc.message("HEARTBEAT", **HB_FIELDS)
    ours = enc.message(defn[0], **fields)
    assert ours.hex() == hex_expected
    back = codec.decode_one(ours)
    assert back.get_type() == defn[0]
    for k, v in fields.items():
        assert getattr(back, k) == v


def test_encoder_numbers_each_link_separately():
    a, b = codec.Encoder(3, 1), codec.Encoder(3, 1)
    for _ in range(300):
        a.message("HEARTBEAT", **HB_FIELDS)
    pkt = b.message("HEARTBEAT", **HB_FIELDS)
    assert pkt[4] == 0 and a.seq == 300 % 256
    assert pkt[5] == 3 and pkt[6] == 1  # sysid, compid


def test_encode_out_of_range_is_a_typed_error():
    enc = codec.Encoder(1, 1)
    with pytest.raises(codec.EncodeError, match="GLOBAL_POSITION_INT"):
        enc.message("GLOBAL_POSITION_INT", **{**GPI_FIELDS, "vx": 70000})
    with pytest.raises(codec.UnknownMessageError):
        codec.build("NO_SUCH_MESSAGE")


def test_parser_counts_garbage_bad_crc_truncation_and_unknown_ids():
    good = bytes.fromhex(CASES[0][3])
    p = codec.Parser()
    assert [m.get_type() for m in p.feed_datagram(b"\x00\x01garbage" + good)] == ["HEARTBEAT"]
    assert p.stats.garbage_bytes == 9 and p.stats.packets_ok == 1
    bad = bytearray(good)
    bad[-1] ^= 0x55
    assert p.feed_datagram(bytes(bad)) == []
    assert p.stats.bad_crc == 1
    assert p.feed_datagram(good[:12]) == []
    assert p.stats.truncated_bytes == 12
    # the truncated rest must not poison the next datagram
    assert [m.get_type() for m in p.feed_datagram(good)] == ["HEARTBEAT"]
    # a well-framed packet with an id the dialect does not know
    hdr = struct.pack("<BBBBBBBHB", 0xFD, 1, 0, 0, 0, 1, 1, 0xBEEF, 0x00)
    unknown = hdr + b"\x01" + struct.pack("<H", x25_crc(hdr[1:] + b"\x01"))
    assert p.feed_datagram(unknown) == []
    assert p.stats.unknown_msgid == 1


def test_stream_feed_reassembles_across_calls():
    good = bytes.fromhex(CASES[2][3])
    p = codec.Parser()
    assert p.feed(good[:10]) == []
    assert [m.get_type() for m in p.feed(good[10:])] == ["GLOBAL_POSITION_INT"]
