"""The daemon's clock: the only place in the companion that reads the time.

The **formation clock** is ``time_scale x`` Unix time, in seconds. Every companion of a
formation uses the same scale, so their formation clocks agree and the time stamps of
FCFCA_PEER_STATE and FCFCA_PLAN mean the same to everyone. With ``time_scale = K`` the
companion runs K times faster than real time, matching ``fcfca-sitl --speedup K``: rates,
timeouts and lead times in the configuration are in formation seconds. Pure code never
reads this clock; the loop passes ``now_s`` in.

Which Unix time (:class:`FormationClock`, the daemon's): **the autopilot's**, when it
tells it (SYSTEM_TIME ``time_unix_usec``: GPS time on a real vehicle; the simulated
Unix time of ``sitl_harness``, which a starved simulator lets fall behind the wall
clock), else the computer's wall clock. The vehicles fly their autopilot's time, so
the companions plan and time their legs on it, and every vehicle of one fleet (or of
GPS-synchronised vehicles) tells the same time: the companions' clocks agree to within
their receive delays. :class:`AutopilotTime` (pure) maps the autopilot's boot clock
(``time_boot_ms``, which every position sample carries) to formation time from its
SYSTEM_TIME; it is trusted only after two samples a second apart show the autopilot's
Unix time running at ``1 / time_scale`` of its boot clock (an autopilot simulated at
``time_scale`` real time whose Unix time is scaled to match, like ``sitl_harness``;
or a real vehicle at scale 1). An autopilot whose Unix time runs with its boot clock
at another scale (ArduPilot SITL at ``--speedup 2`` keeps GPS time at simulated
speed) is not followed: the wall clock is, as before. Between samples the clock runs
on at ``time_scale x`` the wall clock, and it never runs back: an extrapolation that ran
ahead of a slower autopilot waits for it -- at most :data:`MAX_AHEAD_S`, so a vehicle
is never left without setpoints for longer than that (PX4 leaves OFFBOARD after 1 s
without one). Two exceptions, each logged (``autopilot_clock`` with its ``step_s``):
when it first takes the autopilot's time, and when the autopilot was silent for longer
than :data:`MAX_AHEAD_S` (a stalled simulator, a link loss: the clock ran on, so the
companion saw its inputs age and the link go) and its time comes back behind the clock.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from enum import Enum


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


#: Formation seconds the clock may have run ahead of the autopilot's time and still wait
#: for it (monotonic); further ahead, it steps back to the autopilot's time.
MAX_AHEAD_S = 0.25
#: The autopilot's pace (:meth:`FormationClock.rate`) is measured over this many wall seconds
PACE_WINDOW_S = 5.0
#: and is taken as at least this fraction of ``time_scale``.
PACE_MIN = 0.25


class ClockSource(str, Enum):
    WALL = "wall"
    AUTOPILOT = "autopilot"


class AutopilotTime:
    """The formation time of the autopilot's boot clock, from its SYSTEM_TIME (pure).

    :meth:`system_time` takes each SYSTEM_TIME (``time_unix_usec`` 0: no time yet, as
    before a GPS fix) and answers an event ``(name, details)`` when the verdict changes;
    :meth:`formation_s` maps a ``time_boot_ms`` to formation seconds once the
    autopilot's time is trusted (see the module docstring): ``scale x unix`` of the
    anchor sample plus the boot seconds since it (formation seconds are autopilot
    seconds). A reboot (boot time back) or a mapping that drifts more than
    ``drift_s`` from a new sample (GPS time set, simulator re-anchored) re-learns it.
    """

    def __init__(self, scale: float, min_span_s: float = 1.0, rate_tol: float = 0.02,
                 drift_s: float = 0.5) -> None:
        self.scale = scale
        self.min_span_s = min_span_s
        self.rate_tol = rate_tol
        self.drift_s = drift_s
        self._first: tuple[float, float] | None = None     # (unix s, boot s)
        self.anchor: tuple[float, float] | None = None     # (formation s, boot s) when trusted
        self.rejected: str | None = None
        self.seen = False                                   # a SYSTEM_TIME with a time came

    def system_time(self, unix_us: int, boot_ms: int) -> tuple[str, dict] | None:
        unix_s, boot_s = unix_us * 1e-6, boot_ms * 1e-3
        if unix_us <= 0:
            return None
        self.seen = True
        if self.anchor is not None:
            pred = self.anchor[0] + (boot_s - self.anchor[1])
            if boot_s >= self.anchor[1] and abs(pred - self.scale * unix_s) <= self.drift_s:
                self.anchor = (self.scale * unix_s, boot_s)
                return None
            why = "reboot" if boot_s < self.anchor[1] else "time jumped"
            step = self.scale * unix_s - pred
            self.anchor, self._first = None, (unix_s, boot_s)
            return ("autopilot_clock_lost", {"reason": why, "step_s": round(step, 3)})
        if self._first is None or boot_s < self._first[1] or unix_s <= self._first[0]:
            self._first = (unix_s, boot_s)
            return None
        span = boot_s - self._first[1]
        if span < self.min_span_s:
            return None
        ratio = span / (unix_s - self._first[0])
        self._first = (unix_s, boot_s)
        if abs(ratio / self.scale - 1.0) > self.rate_tol:
            why = (f"its Unix time runs {ratio:.3g} boot seconds per second, not time_scale "
                   f"{self.scale:g}: following the wall clock")
            if why != self.rejected:
                self.rejected = why
                return ("autopilot_clock_ignored", {"reason": why})
            return None
        self.rejected = None
        self.anchor = (self.scale * unix_s, boot_s)
        return ("autopilot_clock", {"unix_s": round(unix_s, 6), "boot_s": round(boot_s, 3)})

    def formation_s(self, boot_ms: int) -> float | None:
        if self.anchor is None:
            return None
        return self.anchor[0] + (boot_ms * 1e-3 - self.anchor[1])


class FormationClock:
    """The daemon's formation clock (see the module docstring): the same interface as
    :class:`Clock`, fed with the autopilot's time samples by :meth:`observe`.

    ``wall`` is the Unix wall clock (``time.time``; tests pass their own)."""

    def __init__(self, scale: float = 1.0, wall=time.time) -> None:
        Clock(scale)                                    # validates the scale
        self.scale = scale
        self._wall = wall
        self.ap = AutopilotTime(scale)
        self.source = ClockSource.WALL
        self._base: tuple[float, float] | None = None   # (formation s, wall s) of the last sample
        self._offset_s = 0.0                            # wall source: formation = scale x wall + this
        self._last = -math.inf
        self._pace: deque[tuple[float, float]] = deque()   # (wall s, formation s) of the autopilot's samples

    def wall_s(self) -> float:
        return self._wall()

    def rate(self) -> float:
        """Formation seconds per wall second the autopilot's time advances, over the last
        :data:`PACE_WINDOW_S` wall seconds of its samples: ``scale`` on the wall clock, until
        the window spans a second, and never above it; at least :data:`PACE_MIN` x ``scale``.
        A starved simulator flies slower than ``scale`` x the wall clock: a wall-clock gap
        between two ticks is this many seconds of the vehicles' time (the daemon's lateness)."""
        if self.source is not ClockSource.AUTOPILOT or len(self._pace) < 2:
            return self.scale
        (w0, f0), (w1, f1) = self._pace[0], self._pace[-1]
        if w1 - w0 < 1.0:
            return self.scale
        return min(self.scale, max(PACE_MIN * self.scale, (f1 - f0) / (w1 - w0)))

    def to_wall_s(self, formation_dt_s: float) -> float:
        return formation_dt_s / self.scale

    @staticmethod
    def usec(t_s: float) -> int:
        return Clock.usec(t_s)

    def _raw(self, wall_s: float) -> float:
        if self._base is not None:
            return self._base[0] + self.scale * (wall_s - self._base[1])
        return self.scale * wall_s + self._offset_s

    def now_s(self) -> float:
        """Formation time, seconds: never less than what it said before."""
        t = max(self._last, self._raw(self._wall()))
        self._last = t
        return t

    def observe(self, unix_us: int | None, boot_ms: int, rx_wall_s: float) -> tuple[str, dict] | None:
        """One autopilot time sample received at wall time ``rx_wall_s``: a SYSTEM_TIME
        (``unix_us``) or any message with ``time_boot_ms`` (``unix_us`` None). Answers
        an event when the clock's source changes."""
        ev = None
        if unix_us is not None:
            was = self.ap.anchor is not None
            ev = self.ap.system_time(unix_us, boot_ms)
            if was and self.ap.anchor is None:
                # lost: run on from where the clock is, on the wall clock
                self._offset_s = self._raw(rx_wall_s) - self.scale * rx_wall_s
                self._base = None
                self.source = ClockSource.WALL
        f = self.ap.formation_s(boot_ms)
        if f is None:
            return ev
        if self.source is ClockSource.WALL:
            step = f - self._raw(rx_wall_s)
            self._last = -math.inf if step < 0 else self._last    # the one step back allowed
            self.source = ClockSource.AUTOPILOT
            if ev is not None:
                ev = (ev[0], {**ev[1], "step_s": round(step, 3)})
        elif self._last - f > MAX_AHEAD_S:
            # the autopilot was silent (stalled, link lost) and the clock ran on without it
            step = f - self._last
            self._last = -math.inf
            ev = ev or ("autopilot_clock", {"reason": "autopilot time behind after a silence",
                                            "step_s": round(step, 3)})
        self._base = (f, rx_wall_s)
        if self._pace and (rx_wall_s < self._pace[-1][0] or f < self._pace[-1][1] - MAX_AHEAD_S):
            self._pace.clear()                      # a step back (re-learnt time, reboot): measure again
        self._pace.append((rx_wall_s, f))
        while len(self._pace) > 2 and self._pace[0][0] < rx_wall_s - PACE_WINDOW_S:
            self._pace.popleft()
        return ev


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
