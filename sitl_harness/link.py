"""Fault injection on a vehicle's MAVLink link: loss, latency, jitter, cuts. Seeded, no I/O.

A :class:`FaultyPipe` carries datagrams one way. It is fed with the simulation
time at which a datagram enters (``push``) and asked for what has come out by a
later simulation time (``pop_due``). Randomness comes only from the generator
it is given, so a fleet seeded once drops the same packets every run.

Cuts are either permanent (``cut=True``) or windows of simulation time
(``cut_windows=((10.0, 15.0),)``): during a cut nothing passes either way.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["LinkFaults", "FaultyPipe", "LinkFaultError", "NO_FAULTS"]


class LinkFaultError(ValueError):
    """Impossible fault configuration; the message names the key."""


@dataclass(frozen=True)
class LinkFaults:
    """Faults of one link, applied to each direction independently.

    * ``loss``: probability in [0, 1) that a datagram is dropped.
    * ``latency_s``: fixed one-way delay, seconds of simulation time.
    * ``jitter_s``: extra delay, uniform in [0, jitter_s]; datagrams may reorder.
    * ``cut``: the link is down for the whole run.
    * ``cut_windows``: (start_s, end_s) intervals of simulation time when it is down.
    """

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    cut: bool = False
    cut_windows: tuple[tuple[float, float], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for name in ("loss", "latency_s", "jitter_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise LinkFaultError(f"{name}: must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not 0.0 <= self.loss < 1.0:
            raise LinkFaultError(f"loss: must lie in [0, 1), got {self.loss!r}")
        if self.latency_s < 0.0 or self.jitter_s < 0.0:
            raise LinkFaultError("latency_s / jitter_s: must be >= 0")
        if not isinstance(self.cut, bool):
            raise LinkFaultError(f"cut: must be true or false, got {self.cut!r}")
        windows = []
        for w in self.cut_windows:
            try:
                a, b = (float(w[0]), float(w[1]))
            except (TypeError, ValueError, IndexError):
                raise LinkFaultError(f"cut_windows: each window is (start_s, end_s), got {w!r}") from None
            if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a < b):
                raise LinkFaultError(f"cut_windows: need 0 <= start_s < end_s, got {w!r}")
            windows.append((a, b))
        object.__setattr__(self, "cut_windows", tuple(windows))

    @property
    def is_clean(self) -> bool:
        return not (self.loss or self.latency_s or self.jitter_s or self.cut or self.cut_windows)

    def is_cut(self, t_s: float) -> bool:
        return self.cut or any(a <= t_s < b for a, b in self.cut_windows)

    @classmethod
    def from_dict(cls, d: dict, where: str = "faults") -> "LinkFaults":
        """Build from a mapping (a scenario file section), rejecting unknown keys."""
        allowed = {"loss", "latency_s", "jitter_s", "cut", "cut_windows"}
        unknown = set(d) - allowed
        if unknown:
            raise LinkFaultError(f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
        try:
            return cls(**{k: (tuple(tuple(w) for w in v) if k == "cut_windows" else v) for k, v in d.items()})
        except LinkFaultError as exc:
            raise LinkFaultError(f"{where}.{exc}") from None


NO_FAULTS = LinkFaults()


class FaultyPipe:
    """One direction of one link. ``counters`` tallies what happened to datagrams."""

    def __init__(self, faults: LinkFaults, rng: np.random.Generator,
                 order: "itertools.count[int] | None" = None) -> None:
        self.faults = faults
        self._rng = rng
        self._heap: list[tuple[float, int, bytes]] = []
        # arrival numbers; pipes sharing one counter can be merged in arrival order
        self._order = order if order is not None else itertools.count()
        self.passed = 0
        self.dropped_loss = 0
        self.dropped_cut = 0

    def push(self, data: bytes, t_s: float) -> None:
        f = self.faults
        if f.is_clean:
            heapq.heappush(self._heap, (t_s, next(self._order), data))
            return
        if f.is_cut(t_s):
            self.dropped_cut += 1
            return
        if f.loss and self._rng.random() < f.loss:
            self.dropped_loss += 1
            return
        delay = f.latency_s + (self._rng.random() * f.jitter_s if f.jitter_s else 0.0)
        heapq.heappush(self._heap, (t_s + delay, next(self._order), data))

    def pop_due_keyed(self, t_s: float) -> list[tuple[float, int, bytes]]:
        """Datagrams due by ``t_s`` as (due time, arrival number, data), in order."""
        out: list[tuple[float, int, bytes]] = []
        heap = self._heap
        while heap and heap[0][0] <= t_s + 1e-12:
            item = heapq.heappop(heap)
            if self.faults.cut_windows and self.faults.is_cut(t_s):
                self.dropped_cut += 1
                continue
            out.append(item)
        self.passed += len(out)
        return out

    def pop_due(self, t_s: float) -> list[bytes]:
        return [d for _, _, d in self.pop_due_keyed(t_s)]

    def __len__(self) -> int:
        return len(self._heap)
