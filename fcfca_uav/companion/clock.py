"""The daemon's clock: the only place in the companion that reads the time.

The **formation clock** is ``time_scale x time.time()`` seconds. Every companion of a
formation uses the same scale, so their formation clocks agree (on one machine, or on
GPS/NTP-synchronised computers) and the time stamps of FCFCA_PEER_STATE and FCFCA_PLAN
mean the same to everyone. With ``time_scale = K`` the companion runs K times faster than
real time, matching ``fcfca-sitl --speedup K``: rates, timeouts and lead times in the
configuration are in formation seconds. Pure code never reads this clock; the loop
passes ``now_s`` in.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class Clock:
    scale: float = 1.0

    def __post_init__(self) -> None:
        if not (self.scale > 0 and self.scale < 1000):
            raise ValueError(f"time_scale must be in (0, 1000), got {self.scale}")

    def now_s(self) -> float:
        """Formation time, seconds."""
        return time.time() * self.scale

    def wall_s(self) -> float:
        return time.time()

    def to_wall_s(self, formation_dt_s: float) -> float:
        """A formation-time interval as wall seconds (for select timeouts)."""
        return formation_dt_s / self.scale

    @staticmethod
    def usec(t_s: float) -> int:
        return max(0, int(round(t_s * 1e6)))


class SampleTimer:
    """Formation-clock time of an autopilot sample from its ``time_boot_ms`` (pure).

    Stamping a position with the time it was *read* adds the receive delay, which
    varies with the load (tens of ms on a busy computer; 10 ms is 10 m at the missiles'
    1 km/s). The offset ``rx_s - boot_s`` is the true clock offset plus that delay;
    its minimum over a sliding window is the offset with the least delay. A sample
    is then stamped ``boot_s + min_offset`` (never later than its receipt). A jump back
    of ``time_boot_ms`` (reboot) resets the window.
    """

    def __init__(self, window_s: float = 10.0) -> None:
        self.window_s = window_s
        self._obs: deque[tuple[float, float]] = deque()
        self._last_boot: float | None = None

    def observe(self, rx_s: float, boot_s: float) -> float:
        if self._last_boot is not None and boot_s < self._last_boot - 1.0:
            self._obs.clear()
        self._last_boot = boot_s
        self._obs.append((rx_s, rx_s - boot_s))
        while self._obs and self._obs[0][0] < rx_s - self.window_s:
            self._obs.popleft()
        off = min(o for _, o in self._obs)
        return min(rx_s, boot_s + off)
