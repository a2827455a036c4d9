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
