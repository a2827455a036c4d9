"""The fault matrix's fixed-wing re-formation row over the real processes
(fcfca_lab/scenario/faultmatrix.py ``kill_reform_fixed_wing``): three simulated PX4
fixed-wings flying the paper's outfield swap plus one, three ``fcfca-companion``
processes, ``fcfca-gcs record`` and ``fcfca-gcs command``; UAV0's companion SIGKILLed
mid-swap, UAV0 loiters, ``reform-without 0`` and the two others re-form clear of its
circle -- judged from the simulator's ground truth, the loitering UAV0 included, and
against the in-process row (tests/scenario/test_reform_faults_in_process.py)."""

from __future__ import annotations

import pytest

from fcfca_lab.scenario import faultmatrix as fm

pytestmark = pytest.mark.e2e

D_S = 26.0


def test_a_fixed_wing_companion_killed_over_the_processes_the_rest_re_form(tmp_path):
    r = fm.run_fault(fm.Fault("kill_reform_fixed_wing", 0), speedup=2.0, seed=1, workdir=tmp_path)
    c = r.counters
    print(f"\nMEASURED fixed-wing re-formation, full stack: {r.outcome}, min {r.min_distance_m:.1f} m "
          f"v{r.min_pair[0]}-v{r.min_pair[1]}, re-formed {c.get('reformed_after_command_s')} s after the command, "
          f"{r.wall_s:.0f} s wall; {'; '.join(r.notes)}")
    assert r.fault.label == "fixed-wing v0 companion killed, re-formed"
    assert r.outcome == r.expected == "re-formed", (r.notes, r.logs.notes, c)
    assert r.breaches == 0 and r.min_distance_m > D_S                    # ground truth, v0 circling included
    assert r.ok, (r.notes, r.logs.notes)                                  # nothing lost from any log
    assert c["lost_logged_by"] == [1, 2] and c["reform_digests"] == 1 and c["plan_digests"] == 1
    assert c["reform"]["status"] in ("transition", "direct") and c["reform"]["radius_m"]["0"] > 120.0
    assert c["min_distance_after_fault_m"] > D_S
    assert r.pair_error_m <= 7.08                                         # k_c sigma_ij
    assert 0 < c["reformed_after_command_s"] < 60.0
    assert c["setpoints_logged_after_kill"] == 0 and c["log_end_before_kill_s"] < 1.0
    # the killed companion's vehicle did not stop: a fixed-wing loiters at its cruise speed
    assert c["faulted_speed_end_mps"] > 15.0
