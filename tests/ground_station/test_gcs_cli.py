"""``fcfca-gcs`` as scripts call it: --json outputs, exit codes, errors naming the input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs_helpers import copters, free_port

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[2]


def gcs(*args, timeout=60):
    return subprocess.run([str(BIN / "fcfca-gcs"), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_analyze_json_on_the_shared_logs(shared_data):
    out = gcs("analyze", shared_data / "arducopter-swap-straight.tlog", "--after-alt", "19.5", "--json")
    assert out.returncode == 0, out.stderr
    a = json.loads(out.stdout)
    assert a["vehicles"] == [1, 2] and a["records"] == 69632
    assert round(a["pair_min_distance"]["1-2"]["ardupilot"]["min_m"], 2) == 0.08
    assert a["pair_min_distance"]["1-2"]["wgs84"]["t_rel_s"] == pytest.approx(73.889, abs=0.01)
    assert a["configurations"][-1]["forecast_collisions"] == ["1-2"]
    out = gcs("analyze", shared_data / "arducopter-swap-sidestep.tlog", "--after-alt", "19.5",
              "--formation", "scenarios/formations/outfield_swap.toml")
    assert out.returncode == 0, out.stderr
    assert "ArduPilot's flat-earth metric: 50.37 m" in out.stdout
    assert "forecast collisions 1-2" in out.stdout.split("goal:")[1]
    assert out.stdout.count("forecast matches the flight") == 4


def test_plot_json_writes_every_figure(shared_data, tmp_path):
    out = gcs("plot", shared_data / "arducopter-swap-sidestep.tlog", "--out", tmp_path, "--json")
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["figures"] == ["config_error.png", "distance.png", "paths.png", "speed_overload.png"]
    assert res["summary"]["distance"]["1-2"]["min_m"] == pytest.approx(50.436, abs=1e-3)
    assert json.loads((tmp_path / "figures.json").read_text()) == res["summary"]


def test_replay_json_skips_the_view_and_reports(shared_data):
    out = gcs("replay", shared_data / "arducopter-swap-straight.tlog", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["configurations"][-1]["forecast_matches_flight"] is True


@pytest.mark.e2e  # one fcfca-gcs process per bad input: about 15 s
def test_bad_input_exits_2_naming_it(tmp_path):
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"not a tlog at all" * 10)
    cases = [
        (("analyze", tmp_path / "missing.tlog"), "missing.tlog"),
        (("analyze", junk), "no tlog record"),
        (("watch", "--link", "tcp:1.2.3.4:5"), "--link 'tcp:1.2.3.4:5'"),
        (("watch", "--link", "udpin:127.0.0.1:notaport"), "PORT must be an integer"),
        (("plot", junk, "--out", tmp_path, "--formation", tmp_path / "nope.toml"), "--formation"),
        (("watch", "--stale-s", "-1", "--duration", "0.1"), "argument --stale-s: must be > 0"),
    ]
    for args, want in cases:
        out = gcs(*args)
        assert out.returncode == 2, (args, out.stdout, out.stderr)
        assert want in out.stderr, (args, out.stderr)
    bad = tmp_path / "f.toml"
    bad.write_text((ROOT / "scenarios/formations/outfield_swap.toml").read_text().replace("k_c = 1.0", "k_c = -1.0"))
    out = gcs("analyze", junk, "--formation", bad)
    assert out.returncode == 2 and "params.k_c" in out.stderr


@pytest.mark.e2e
def test_watch_json_and_record_against_sitl(tmp_path):
    g = free_port()
    fleet = copters([(0.0, 0.0), (0.0, 10.0)], gcs_port=g)
    try:
        fleet.start_background(2.0)
        # --duration ends it (gcs()'s 60 s timeout fails a watch that never stops; no wall
        # bound tighter than that: a loaded machine takes 11 s to start the process)
        out = gcs("watch", "--link", f"udpin:127.0.0.1:{g}", "--json", "--interval", "0.5", "--duration", "2.5",
                  "--record", tmp_path / "w.tlog")
        assert out.returncode == 0, out.stderr
        snaps = [json.loads(line) for line in out.stdout.splitlines()]
        assert len(snaps) >= 4
        last = snaps[-1]
        assert [v["sysid"] for v in last["vehicles"]] == [1, 2]
        assert last["pairs"][0]["horizontal_m"] == pytest.approx(10.0, abs=0.5)
        assert [a["kind"] for a in last["alerts"]] == ["breach"]  # 10 m < d_s 26 m
        assert "recorded" in out.stderr
        a = json.loads(gcs("analyze", tmp_path / "w.tlog", "--json").stdout)
        assert a["vehicles"] == [1, 2]
        assert a["pair_min_distance"]["1-2"]["wgs84"]["min_m"] == pytest.approx(10.0, abs=0.5)
    finally:
        fleet.close()
