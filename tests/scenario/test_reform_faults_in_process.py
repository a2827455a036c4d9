"""The fault matrix's re-formation rows in process (fcfca_lab/scenario/faults_in_process.py):
a companion killed mid-transition, the others re-form without it, no breach from
ground truth -- the six multirotors (any vehicle lost) and three fixed-wings (the lost
one loiters; its circle is the obstacle). Marked e2e for their length (15-30 s each)."""

from __future__ import annotations

import json

import pytest

from fcfca_lab.cli import main
from fcfca_lab.scenario.faultmatrix import EXPECTED, Fault
from fcfca_lab.scenario.faults_in_process import run_fault_in_process, run_fixed_wing_reform

pytestmark = pytest.mark.e2e

D_S = 26.0


@pytest.mark.parametrize("dead", [1, 3])
def test_a_multirotor_companion_killed_the_rest_re_form_without_it(dead):
    r = run_fault_in_process(Fault("kill_reform", dead), seed=1)
    c = r.counters
    assert r.outcome == r.expected == EXPECTED["kill_reform"] == "re-formed", (r.outcome, r.notes, c)
    assert r.ok and r.breaches == 0 and r.min_distance_m > D_S
    alive = [v for v in range(1, 7) if v != dead]
    assert c["lost_seen_by"] == alive and c["held_by"] == alive          # held, then lost, then re-formed
    assert c["reform"]["status"] in ("transition", "direct") and c["reform"]["radius_m"][str(dead)] > 0
    assert c["reform_digests"] == 1 and c["plan_digests"] == 1            # one plan each, agreed by all
    assert c["reform_command_after_fault_s"] == pytest.approx(6.0, abs=0.06)
    assert 0 < c["reformed_after_command_s"] < 45.0
    assert c["min_distance_after_fault_m"] > D_S and c["faulted_speed_end_mps"] < 0.5
    assert r.pair_error_m <= 10.0


def test_a_fixed_wing_companion_killed_it_loiters_and_the_rest_re_form_once_its_circle_is_behind():
    r = run_fixed_wing_reform(seed=1)
    c = r.counters
    assert r.fault.label == "fixed-wing v0 companion killed, re-formed"
    assert r.outcome == r.expected == "re-formed", (r.outcome, r.notes, c)
    assert r.ok and r.breaches == 0 and r.min_distance_m > D_S            # the loitering v0 included
    assert c["lost_seen_by"] == [1, 2] and c["reform_digests"] == 1 and c["plan_digests"] == 1
    # its obstacle: the 120 m loiter circle, grown by its reach and drift
    assert c["reform"]["radius_m"]["0"] > 120.0
    assert c["waited_behind_m"] is None or c["waited_behind_m"] > 0      # held on until the circle was behind
    assert c["min_distance_after_fault_m"] > D_S
    assert r.pair_error_m <= 7.08                                         # k_c sigma_ij
    assert c["lost_distance_end_m"] > 300.0                               # left behind, circling
    assert 0 < c["reformed_after_command_s"] < 60.0


def test_the_command_line_flies_the_fixed_wing_row_in_process(capsys):
    assert main(["scenario", "faults", "--in-process", "--json", "--only", "kill_reform_fixed_wing"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = out if isinstance(out, list) else out["results"]
    assert [(x["kind"], x["outcome"], x["breaches"]) for x in rows] == [("kill_reform_fixed_wing", "re-formed", 0)]
