"""Safety on a starved machine (issue 13): the six-missile swap flown while a CPU hog
that the test starts itself saturates every core (one busy process per core).

Measured from the simulator's ground truth (every tick's true positions, not the
companions' view and not telemetry received by a busy test process): **zero breaches
of d_s**. Holds (a companion that ran late, or whose inputs aged, holds on its checked
path and says so) and slower forming are allowed, and counted in the MEASURED line.
Waits are in simulated time, so the hog slows the test down instead of failing it.
"""

from __future__ import annotations

import pytest

from harness import CpuHog, six_missile_swap

pytestmark = pytest.mark.e2e


@pytest.mark.xfail(strict=False, reason="open (issue 13, item 1), docs/faults.md 'Starved machine': fixed since the "
                   "earlier breaches: the plan waits for a steady formation; the formation turns back from its loiter "
                   "together (118.0 m when the missiles engaged 0.39 s apart and turned alone); the fleet catches up "
                   "at most 0.25 simulated s and a companion whose link comes back holds until the mode is heard "
                   "(a whole-fleet offboard loss after the simulator starved 1.2 wall s). Still breaching at load "
                   "10-12 beside the hog: two starved companions' vehicles fell to PX4's offboard-loss loiter beside "
                   "the others (30.2 m); holds begun apart on different vehicles (351.0 m) not measured again; the "
                   "test prints its MEASURED line and reports XPASS when it keeps d_s")
def test_six_missile_swap_under_a_cpu_hog_never_breaches_d_s(tmp_path):
    with CpuHog() as hog:
        r = six_missile_swap(tmp_path, k=2.0)
    print(f"\nMEASURED six-missile swap under a CPU hog ({hog.n} busy processes): breaches {r['breaches']} ticks, "
          f"min true distance {r['min_distance_m']:.1f} m at +{r['t_min_s']:.1f} s (d_s {r['d_s_m']:g} m), formed "
          f"{r['forming_s']:.1f} simulated s after the command ({r['wall_forming_s']:.1f} wall s; heading "
          f"{r['heading_off_deg']:.0f} deg off cruise at the command, plan waited {r['plan_waited_s']:.1f} s), holds "
          f"{r['holds']}, health changes {r['health_events']} (late {r['late_events']}, input stale "
          f"{r['stale_events']}), commands refused and repeated {r['refused']}, fleet at {r['pace']:.2f}x of 2x (fell behind {r['behind_resets']} times, "
          f"{r['behind_s']:.1f} simulated s), largest pair error {r['pair_error_m']:.0f} m 6 s after forming")
    assert r["breaches"] == 0 and r["min_distance_m"] > r["d_s_m"], r["min_distance_m"]
    assert len(r["digests"]) == 1
    assert r["pair_error_m"] < 250.0, r["pair_error_m"]
