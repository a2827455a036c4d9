"""The fleet's real-time pace on a starved machine (sitl_harness/fleet.py): it catches up
flat out at most MAX_CATCHUP_S of simulated time, and falls back (re-anchors) beyond.

The wall clock is the test's own (fleet.time.monotonic replaced, the loop's waits
advance it): no test here waits for the real time."""

from __future__ import annotations

import time
import types

import pytest

from sitl_harness import fleet as fleet_mod
from sitl_harness.fleet import MAX_CATCHUP_S, Fleet, FleetConfig


class _Wall:
    """The loop's wall clock and its stop event: each wait moves the clock on by its
    timeout; the ``stalls`` (wait number -> wall s) add a stall of the thread."""

    def __init__(self, stalls: dict[int, float], waits: int) -> None:
        self.t = 1000.0
        self.stalls = stalls
        self.waits = 0
        self.limit = waits

    def monotonic(self) -> float:
        return self.t

    def is_set(self) -> bool:
        return self.waits >= self.limit

    def wait(self, timeout: float) -> bool:
        self.waits += 1
        self.t += max(0.0, timeout) + self.stalls.get(self.waits, 0.0)
        return self.is_set()


def _fly(monkeypatch, stalls: dict[int, float], waits: int = 400, speedup: float = 2.0):
    wall = _Wall(stalls, waits)
    monkeypatch.setattr(fleet_mod, "time", types.SimpleNamespace(monotonic=wall.monotonic, time=time.time))
    f = Fleet(FleetConfig.uniform(2, "px4", "multirotor", airborne_alt_m=10.0), transport="memory")
    seen: list[tuple[float, float]] = []
    f.on_tick = lambda t_s, vehicles: seen.append((wall.t, t_s))
    f.run(speedup=speedup, stop=wall)
    return f, seen


def _longest_burst_s(seen: list[tuple[float, float]]) -> float:
    """The most simulated time flown at one wall instant (flat out)."""
    runs: dict[float, list[float]] = {}
    for w, t in seen:
        runs.setdefault(w, []).append(t)
    return max(max(ts) - min(ts) for ts in runs.values())


@pytest.mark.parametrize("stall_s", [0.3, 0.9, 3.0])
def test_a_stalled_fleet_catches_up_at_most_max_catchup_s_flat_out(monkeypatch, stall_s):
    f, seen = _fly(monkeypatch, {100: stall_s})
    tick = f.tick_s
    # at 2x a stall of 0.3 wall s is 0.6 simulated s behind: before, the fleet flew it
    # flat out (up to 2 simulated s, longer than PX4's 1 s COM_OF_LOSS_T); now at most
    # MAX_CATCHUP_S, and the rest is a fall-back
    assert _longest_burst_s(seen) <= MAX_CATCHUP_S + tick + 1e-9
    assert f.behind_resets == 1
    assert f.behind_s == pytest.approx(2.0 * stall_s, abs=2 * tick)
    # simulated time is continuous: every tick is one tick on
    ts = [t for _, t in seen]
    assert all(b - a == pytest.approx(tick) for a, b in zip(ts, ts[1:]))


def test_a_short_lateness_is_caught_up_without_a_fall_back(monkeypatch):
    # 0.06 wall s late at 2x: 0.12 simulated s (and the tick due), within MAX_CATCHUP_S:
    # flown flat out, no fall-back
    f, seen = _fly(monkeypatch, {100: 0.06})
    assert f.behind_resets == 0
    assert 0.12 - f.tick_s - 1e-9 <= _longest_burst_s(seen) <= MAX_CATCHUP_S + f.tick_s + 1e-9


def test_an_unstalled_fleet_keeps_its_pace(monkeypatch):
    f, seen = _fly(monkeypatch, {})
    assert f.behind_resets == 0
    (w0, t0), (w1, t1) = seen[0], seen[-1]
    assert (t1 - t0) / (w1 - w0) == pytest.approx(2.0, rel=0.02)
