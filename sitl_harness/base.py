"""What every part of the simulated autopilot shares: its links, the records that pass
between the parts (setpoint, command, rejection) and the plumbing to send, count and
log. The parts (flight modes, commands, setpoints, services, telemetry, signing) are
mixins of :class:`AutopilotBase`; :class:`sitl_harness.autopilot.Autopilot` joins them
and owns the state they share (set in its constructor)."""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import mav
from sitl_harness import dynamics as dyn

log = logging.getLogger("sitl_harness.autopilot")

@dataclass
class _Stream:
    interval_s: float
    next_s: float


@dataclass
class _Link:
    name: str
    parser: codec.Parser
    encoder: codec.Encoder
    streams: dict[str, _Stream]
    out: list[bytes] = field(default_factory=list)

    def set_stream(self, name: str, interval_s: float, now_s: float) -> None:
        """Stream ``name`` every ``interval_s`` (no faster than the physics rate): a new
        stream starts at ``now_s``; a running one keeps its phase but is next sent no
        later than one new interval after ``now_s``."""
        interval_s = max(interval_s, 1.0 / dyn.PHYSICS_RATE_HZ)
        s = self.streams.get(name)
        if s is None:
            self.streams[name] = _Stream(interval_s, now_s)
        else:
            s.interval_s = interval_s
            s.next_s = min(s.next_s, now_s + interval_s)


@dataclass(frozen=True)
class _Setpoint:
    """An accepted offboard target, local NED of home."""

    pos_ned_m: tuple[float, float, float] | None
    vel_ned_mps: tuple[float, float, float] | None
    yaw_rad: float | None
    t_s: float


@dataclass
class GuidedOverrides:
    """ArduPlane GUIDED's slew targets from GUIDED_CHANGE_SPEED / _ALTITUDE / _HEADING
    (strict only); cleared when GUIDED is entered. Speed m/s, altitude m above home,
    heading rad from north (NED course)."""

    speed_mps: float | None = None
    alt_m: float | None = None
    heading_rad: float | None = None


class _Rejected(Exception):
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class _Cmd:
    """A COMMAND_LONG or COMMAND_INT in one shape (COMMAND_INT x/y are in p5/p6)."""

    command: int
    p: tuple[float, float, float, float, float, float, float]
    is_int: bool
    frame: int
    src_sys: int
    src_comp: int
    link: str



class AutopilotBase:
    """Plumbing shared by the parts of the simulated autopilot (no state of its own)."""

    stats: Counter[str]
    sysid: int
    compid: int
    _links: dict[str, _Link]

    def _link(self, name: str) -> _Link:
        try:
            return self._links[name]
        except KeyError:
            raise KeyError(f"vehicle {self.sysid}: no link {name!r} (links: {list(self._links)})") from None

    def _reject(self, key: str, detail: str, count: bool = True, level: int = logging.WARNING) -> None:
        """Count a rejection and log it, at most once per second of sim time per key."""
        if count:
            self.stats[key] += 1
        t = self.state.t_s
        if t >= self._log_next_s.get(key, -math.inf):
            extra = self._log_suppressed.pop(key, 0)
            more = f" (+{extra} more since last report)" if extra else ""
            log.log(level, "vehicle %d: %s: %s%s", self.sysid, key, detail, more)
            self._log_next_s[key] = t + 1.0
        else:
            self._log_suppressed[key] += 1

    def _send(self, link: str, msg: codec.Message) -> None:
        lk = self._link(link)
        lk.out.append(self._encode(lk, msg))

    def _send_all(self, msg: codec.Message) -> None:
        for lk in self._links.values():
            lk.out.append(self._encode(lk, msg))

    def _statustext(self, severity: int, text: str) -> None:
        self._send_all(codec.build("STATUSTEXT", severity=severity, text=text[:50].encode()))
        log.info("vehicle %d: %s", self.sysid, text)

    def _for_us(self, msg: codec.Message, what: str) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.sysid) or tc not in (0, self.compid, mav.MAV_COMP_ID_ALL):
            # normal on a link shared by several vehicles: INFO, not WARNING
            self._reject("rx_for_other_system", f"{what} for {ts}/{tc} ignored", level=logging.INFO)
            return False
        return True
