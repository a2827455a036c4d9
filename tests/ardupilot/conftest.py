"""Tests against ArduPilot's own SITL binaries (tests/ardupilot).

Skipped, with the reason, when the binaries are absent ($FCFCA_ARDUPILOT_SITL or
../shared/ardupilot-sitl beside the checkout). ``FCFCA_ARDUPILOT_SPEEDUP_COPTER`` /
``_PLANE`` override the speedups (defaults 2 and 4: what a busy two-core machine
held, benchmarks/bench_ardupilot_clock.py).
"""

from __future__ import annotations

import os
from contextlib import contextmanager

import pytest

from sitl_harness.ardupilot_sitl import Fleet, SitlNotFound, find_binary_dir


def binaries_or_skip() -> None:
    try:
        find_binary_dir()
    except SitlNotFound as exc:
        pytest.skip(str(exc))


def speedup(airframe: str, default: float) -> float:
    v = os.environ.get(f"FCFCA_ARDUPILOT_SPEEDUP_{airframe.upper()}")
    return float(v) if v else default


@contextmanager
def running(specs):
    """The fleet, stopped (SIGTERM) however the block ends."""
    fleet = Fleet(specs)
    fleet.start()
    try:
        yield fleet
    finally:
        codes = fleet.stop()
        assert all(i.proc.poll() is not None for i in fleet.instances), "an ArduPilot SITL outlived its test"
        del codes


def report(name: str, **numbers) -> None:
    """One line of measured figures, shown with ``pytest -s`` (and in the -ra summary on failure)."""
    print(f"\nMEASURED {name}: " + ", ".join(f"{k}={v}" for k, v in numbers.items()), flush=True)
