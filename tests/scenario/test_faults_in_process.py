"""The fault matrix's rows flown in process (six companion cores, six simulated ArduPilot
multirotors, lockstep, seeded): the verdicts of the process runs
(tests/scenario/test_fault_matrix.py, docs/faults.md) without a socket or a process.
Marked e2e for their length (tens of seconds each on a loaded machine), not for sockets."""

from __future__ import annotations

import pytest

from fcfca_lab.cli import main
from fcfca_lab.scenario.faultmatrix import EXPECTED, Fault
from fcfca_lab.scenario.faults_in_process import run_fault_in_process

pytestmark = pytest.mark.e2e

D_S = 26.0


def _clean(r):
    assert r.outcome == r.expected == EXPECTED[r.fault.kind], (r.outcome, r.notes)
    assert r.breaches == 0 and r.min_distance_m > D_S, r.as_dict()
    assert r.counters["plan_digests"] == 1                      # one plan, agreed by all six
    assert r.ok


def test_the_reference_row_completes_the_swap():
    r = run_fault_in_process(Fault("none"), seed=1)
    _clean(r)
    assert r.formed == [1, 2, 3, 4, 5, 6] and r.pair_error_m <= 10.0
    assert 10.0 < r.counters["completed_after_command_s"] < 60.0
    assert r.counters["holds"] == 0 and r.counters["peer_stale_events"] == 0
    # the same seed, the same flight
    again = run_fault_in_process(Fault("none"), seed=1)
    assert again.min_distance_m == r.min_distance_m and again.counters == r.counters


@pytest.mark.parametrize("kind", ["kill_companion", "freeze_telemetry"])
def test_a_lost_vehicle_mid_transition_holds_the_rest(kind):
    r = run_fault_in_process(Fault(kind, 3), seed=1)
    _clean(r)
    # every other companion marked v3 stale and held; nobody formed
    assert r.counters["held_by"] == [1, 2, 4, 5, 6]
    assert r.counters["fault_after_command_s"] > 5.0 and not r.formed


def test_the_ground_station_killed_after_its_command_changes_nothing():
    _clean(run_fault_in_process(Fault("kill_gcs"), seed=1))


def test_loss_and_latency_on_the_formation_network():
    r = run_fault_in_process(Fault("net_loss_latency", loss=0.3, latency_s=0.3), seed=1)
    _clean(r)
    c = r.counters
    assert 0.25 < c["network_lost"] / (c["network_lost"] + c["network_passed"]) < 0.35
    assert r.formed == [1, 2, 3, 4, 5, 6]


def test_the_command_line_runs_the_rows_in_process(capsys):
    assert main(["scenario", "faults", "--in-process", "--json", "--only", "kill_gcs"]) == 0
    out = capsys.readouterr().out
    assert '"outcome": "completed"' in out and '"fault": "ground station killed"' in out
