"""Services: the parameter protocol over the profile's table, the mission protocol
answering an empty mission, MAVLink FTP answered with NAK (so ground stations fall back
to the parameter protocol), PING, TIMESYNC, and the messages read and ignored."""

from __future__ import annotations

import math
import struct
from typing import Any

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from sitl_harness.base import AutopilotBase
from sitl_harness.profiles import ParamDef, ParamEncoding, ParamType

_FTP_ACK = 128
_FTP_NAK = 129
_FTP_ERR_FAIL = 1
_FTP_ERR_INVALID_SESSION = 4
_FTP_ERR_UNKNOWN_COMMAND = 7
_FTP_ERR_FILE_NOT_FOUND = 10


class ServicesMixin(AutopilotBase):
    """Parameters, mission, FTP and the small protocol bits."""

    def _wire_value(self, i: int) -> float:
        d = self._params_def[i]
        v = self._param_values[i]
        if d.ptype.is_integer and self.profile.param_encoding is ParamEncoding.BYTEWISE:
            fmt = {ParamType.UINT8: "<B", ParamType.INT8: "<b", ParamType.UINT16: "<H",
                   ParamType.INT16: "<h", ParamType.UINT32: "<I", ParamType.INT32: "<i"}[d.ptype]
            raw = struct.pack(fmt, int(v)).ljust(4, b"\0")
            return struct.unpack("<f", raw)[0]
        return float(v)

    def _from_wire(self, d: ParamDef, value: float) -> float:
        if d.ptype.is_integer and self.profile.param_encoding is ParamEncoding.BYTEWISE:
            raw = struct.pack("<f", value)
            fmt = {ParamType.UINT8: "<B", ParamType.INT8: "<b", ParamType.UINT16: "<H",
                   ParamType.INT16: "<h", ParamType.UINT32: "<I", ParamType.INT32: "<i"}[d.ptype]
            size = struct.calcsize(fmt)
            return float(struct.unpack(fmt, raw[:size])[0])
        return float(value)

    def _param_value_msg(self, i: int) -> codec.Message:
        d = self._params_def[i]
        return codec.build(
            "PARAM_VALUE",
            param_id=d.name.encode(),
            param_value=self._wire_value(i),
            param_type=int(d.ptype),
            param_count=len(self._params_def),
            param_index=i,
        )

    def _on_param_request_list(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "PARAM_REQUEST_LIST"):
            return
        for i in range(len(self._params_def)):
            self._send(link, self._param_value_msg(i))

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return str(raw).split("\x00", 1)[0]

    def _on_param_request_read(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "PARAM_REQUEST_READ"):
            return
        idx = int(msg.param_index)
        if idx >= 0:
            if idx >= len(self._params_def):
                self._reject("param_unknown", f"PARAM_REQUEST_READ index {idx} out of range")
                return
        else:
            name = self._param_name(msg.param_id)
            if name not in self._param_index:
                self._reject("param_unknown", f"PARAM_REQUEST_READ of unknown {name!r}")
                return
            idx = self._param_index[name]
        self._send(link, self._param_value_msg(idx))

    def _on_param_set(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "PARAM_SET"):
            return
        name = self._param_name(msg.param_id)
        i = self._param_index.get(name)
        if i is None:
            self._reject("param_unknown", f"PARAM_SET of unknown {name!r}")
            return
        d = self._params_def[i]
        value = self._from_wire(d, float(msg.param_value))
        ok = math.isfinite(value) and d.min_value <= value <= d.max_value
        if ok and d.ptype.is_integer and value != int(value):
            ok = False
        if ok:
            self._param_values[i] = float(value)
            self.stats["param_sets"] += 1
        else:
            self._reject("param_rejected", f"PARAM_SET {name}={value!r} outside "
                         f"[{d.min_value:g}, {d.max_value:g}] or not a valid {d.ptype.name}")
        self._send_all(self._param_value_msg(i))  # the (possibly unchanged) current value

    def _mission_type(self, msg: codec.Message) -> int:
        return int(getattr(msg, "mission_type", 0))

    def _on_mission_request_list(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "MISSION_REQUEST_LIST"):
            return
        self._send(link, codec.build(
            "MISSION_COUNT", target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent(),
            count=0, mission_type=self._mission_type(msg)))

    def _mission_ack(self, msg: codec.Message, link: str, result: int) -> None:
        self._send(link, codec.build(
            "MISSION_ACK", target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent(),
            type=result, mission_type=self._mission_type(msg)))

    def _on_mission_count(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "MISSION_COUNT"):
            return
        if int(msg.count) == 0:
            self._mission_ack(msg, link, mav.MAV_MISSION_ACCEPTED)
        else:
            self._reject("mission_upload_denied", f"mission upload of {msg.count} items (not simulated)")
            self._mission_ack(msg, link, mav.MAV_MISSION_DENIED)

    def _on_mission_clear_all(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, "MISSION_CLEAR_ALL"):
            return
        self._mission_ack(msg, link, mav.MAV_MISSION_ACCEPTED)

    def _on_mission_request_item(self, msg: codec.Message, link: str) -> None:
        if not self._for_us(msg, msg.get_type()):
            return
        self._reject("mission_bad_seq", f"{msg.get_type()} seq {msg.seq} of an empty mission")
        self._mission_ack(msg, link, mav.MAV_MISSION_INVALID_SEQUENCE)

    def _on_ftp(self, msg: codec.Message, link: str) -> None:
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, self.compid):
            self._reject("rx_for_other_system", "FILE_TRANSFER_PROTOCOL for another system")
            return
        payload = bytes(msg.payload)
        if len(payload) < 12:
            self._reject("ftp_malformed", f"FTP payload of {len(payload)} bytes")
            return
        seq, session, opcode = struct.unpack_from("<HBB", payload, 0)
        if opcode in (1, 8):  # TerminateSession, ResetSessions: nothing to do, ACK
            reply_op, size, data = _FTP_ACK, 0, b""
        else:
            err = {
                3: _FTP_ERR_FILE_NOT_FOUND,   # ListDirectory
                4: _FTP_ERR_FILE_NOT_FOUND,   # OpenFileRO
                6: _FTP_ERR_FILE_NOT_FOUND,   # CreateFile
                7: _FTP_ERR_FILE_NOT_FOUND,   # RemoveFile
                11: _FTP_ERR_FILE_NOT_FOUND,  # OpenFileWO
                12: _FTP_ERR_FILE_NOT_FOUND,  # TruncateFile
                13: _FTP_ERR_FILE_NOT_FOUND,  # Rename
                14: _FTP_ERR_FILE_NOT_FOUND,  # CalcFileCRC32
                5: _FTP_ERR_INVALID_SESSION,  # ReadFile
                15: _FTP_ERR_INVALID_SESSION,  # BurstReadFile
                9: _FTP_ERR_FAIL,             # CreateDirectory
                10: _FTP_ERR_FILE_NOT_FOUND,  # RemoveDirectory
            }.get(opcode, _FTP_ERR_UNKNOWN_COMMAND)
            reply_op, size, data = _FTP_NAK, 1, bytes([err])
            self.stats["ftp_naks"] += 1
        header = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, reply_op, size, opcode, 0, 0, 0)
        body = (header + data).ljust(251, b"\0")
        self._send(link, codec.build(
            "FILE_TRANSFER_PROTOCOL", target_network=0, target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent(), payload=list(body)))

    def _on_ping(self, msg: codec.Message, link: str) -> None:
        if msg.target_system == 0 and msg.target_component == 0:
            self._send(link, codec.build(
                "PING", time_usec=int(self.state.t_s * 1e6), seq=msg.seq,
                target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent()))

    def _on_timesync(self, msg: codec.Message, link: str) -> None:
        if msg.tc1 == 0:
            self._send(link, codec.build("TIMESYNC", tc1=int(self.state.t_s * 1e9), ts1=msg.ts1))

    def _on_heartbeat(self, msg: codec.Message, link: str) -> None:
        if msg.type == mav.MAV_TYPE_GCS:
            self.gcs_heartbeats += 1

    def _on_ignored(self, msg: codec.Message, link: str) -> None:
        self.stats["rx_ignored_messages"] += 1
