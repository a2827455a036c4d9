"""``fcfca scenario run --full-stack --autopilot ardupilot-sitl``: a scenario flown by
ArduPilot's own SITL binaries, the companions and the ground station, summarised as the
in-process run is (the same metrics, from the recorded tlog)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import binaries_or_skip, report, speedup
from stack import ROOT

pytestmark = [pytest.mark.e2e, pytest.mark.ardupilot]

SCENARIO = ROOT / "scenarios" / "ardupilot" / "copter_swap_scenario.toml"


def test_full_stack_flies_a_scenario_on_arducopter_sitl(tmp_path):
    binaries_or_skip()
    k = speedup("copter", 2.0)
    run = subprocess.run([sys.executable, "-m", "fcfca_lab.cli", "scenario", "run", str(SCENARIO), "--full-stack",
                          "--autopilot", "ardupilot-sitl", "--speedup", f"{k:g}", "--tlog", str(tmp_path / "run.tlog"),
                          "--duration", "60", "--json"], capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert run.returncode == 0, run.stderr[-2000:]
    m = json.loads(run.stdout)
    assert m["formed"] and not m["breaches"], m
    assert m["min_distance_m"] > 10.0                      # d_s
    assert m["forecast_pairs"] and m["transition_m"]        # the collision was forecast and avoided
    report("full stack on ArduCopter SITL", speedup=k, min_distance_m=round(m["min_distance_m"], 2),
           forming_time_s=round(m["forming_time_s"], 1), peak_lateral_g=round(m["peak_lateral_g"], 3))


def test_autopilot_option_needs_the_full_stack_and_a_binary_dir_that_exists(tmp_path):
    bad = subprocess.run([sys.executable, "-m", "fcfca_lab.cli", "scenario", "run", str(SCENARIO), "--autopilot",
                          "ardupilot-sitl"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert bad.returncode == 2 and "--full-stack" in bad.stderr
    missing = subprocess.run([sys.executable, "-m", "fcfca_lab.cli", "scenario", "run", str(SCENARIO), "--full-stack",
                              "--autopilot", "ardupilot-sitl", "--ardupilot-dir", str(tmp_path / "none")],
                             capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert missing.returncode == 3 and str(tmp_path / "none") in missing.stderr, missing.stderr
