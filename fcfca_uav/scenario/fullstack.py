"""``fcfca scenario run --full-stack``: the scenario flown by the real processes.

Simulated autopilots (``fcfca-sitl``), one ``fcfca-companion`` per vehicle and the
ground station (``fcfca-gcs record``) over MAVLink on loopback, recorded to a tlog.
"""

from __future__ import annotations

from .loader import Scenario


class FullStackUnavailable(RuntimeError):
    """A component the full stack needs is missing or not usable; the message names it."""


def run_full_stack(sc: Scenario, algorithm=None, seed=None, *, speedup: float = 1.0, tlog=None,
                   duration_s=None):
    raise FullStackUnavailable("not wired yet: fcfca_uav.scenario.fullstack has no driver for the "
                               "companion / ground-station processes")
