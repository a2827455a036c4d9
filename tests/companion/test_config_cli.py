"""The companion's configuration loader and CLI: errors name the key or vehicle."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from fcfca_uav.companion.config import ConfigError, load_config, parse_config, with_network
from fcfca_uav.companion.links import LinkError, parse_autopilot_url
from sitl_harness.fleet import free_udp_port_range

ROOT = Path(__file__).resolve().parents[2]
OUTFIELD = ROOT / "scenarios/formations/companion_outfield.toml"
SIX = ROOT / "scenarios/formations/companion_six_scaled.toml"


def test_example_configs_load():
    c = load_config(OUTFIELD)
    assert c.ids == (0, 1) and c.companion.rate_hz == 20.0
    assert c.companion.cruise_velocity_mps == (27.5, 0.0)
    assert [v.network_port for v in c.vehicles] == [15600, 15601]
    assert c.formation.params.margin_m == 6.0
    s = load_config(SIX)
    assert s.ids == (1, 2, 3, 4, 5, 6) and s.companion.peer_timeout_s == 1.5
    moved = with_network(s, "127.0.0.1", 20000)
    assert [v.network_port for v in moved.vehicles] == list(range(20000, 20006))


def _edit(old: str, new: str) -> str:
    text = OUTFIELD.read_text()
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize("old,new,key", [
    ("rate_hz = 20.0", "rate_hz = 20.0\nrate_hzz = 3", "companion.rate_hzz"),
    ("rate_hz = 20.0", "rate_hz = -1", "companion.rate_hz"),
    ("rate_hz = 20.0", "rate_hz = 1000.0", "companion.rate_hz"),
    ('algorithm = "fcfca"', 'algorithm = "magic"', "companion.algorithm"),
    ("cruise_velocity_mps = [27.5, 0.0]", "cruise_velocity_mps = [27.5]", "companion.cruise_velocity_mps"),
    ("min_speed_mps = 21.0", "min_speed_mps = 30.0", "vehicle[0].max_speed_mps (id 0)"),
    ("lat_deg = 30.0", "lat_deg = 95.0", "origin.lat_deg"),
    ("lat_deg = 30.0", "", "origin.lat_deg"),
    ("base_port = 15600", "base_port = 70000", "network.base_port"),
    ("base_port = 15600", 'base_port = 15600\ngcs = ["nowhere"]', "network.gcs[0]"),
    ("k_qp = 0.4", "k_qp = 0.4\nkqp = 1", "params.kqp"),
    ("target_m = [100.0, 0.0]", "target_m = [100.0, 0.0]\nnetwork_port = 15600", "vehicle[1].network_port (id 1)"),
    ("target_m = [100.0, 0.0]", "target_m = [100.0, 0.0]\nmax_accel_mps2 = 0", "vehicle[1].max_accel_mps2 (id 1)"),
])
def test_bad_config_names_the_key(old, new, key):
    with pytest.raises(ConfigError) as err:
        parse_config(_edit(old, new), "f.toml")
    assert err.value.key == key, str(err.value)


def test_missing_origin_and_line_numbers():
    text = OUTFIELD.read_text()
    start = text.index("[origin]")
    end = text.index("[companion]")
    with pytest.raises(ConfigError, match="missing \\[origin\\] table"):
        parse_config(text[:start] + text[end:])
    bad = _edit("max_accel_mps2 = 1.5", "max_accel_mps2 = nan")
    with pytest.raises(ConfigError) as err:
        parse_config(bad)
    line = next(i for i, l in enumerate(bad.splitlines(), 1) if l.startswith("max_accel_mps2"))
    assert err.value.line == line and err.value.key == "companion.max_accel_mps2"


def test_autopilot_urls():
    assert parse_autopilot_url("udpout:127.0.0.1:14580").kind == "udpout"
    assert parse_autopilot_url("udp:127.0.0.1:14580").kind == "udpout"
    u = parse_autopilot_url("udp://:14540")
    assert (u.kind, u.host, u.port) == ("udpin", "0.0.0.0", 14540)
    assert parse_autopilot_url("tcp:127.0.0.1:5760").kind == "tcp"
    for bad in ("serial:/dev/ttyS0", "udp:127.0.0.1", "udp:127.0.0.1:99999", "14550"):
        with pytest.raises(LinkError, match="--autopilot"):
            parse_autopilot_url(bad)


def run_cli(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fcfca_uav.companion.cli", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def test_cli_unknown_vehicle_id_exits_2():
    r = run_cli("--id", "7", "--autopilot", "udpout:127.0.0.1:9", "--config", str(OUTFIELD))
    assert r.returncode == 2
    assert "vehicle id 7 is not in" in r.stderr and "ids: 0, 1" in r.stderr


def test_cli_bad_config_exits_2_naming_key(tmp_path):
    p = tmp_path / "f.toml"
    p.write_text(_edit("peer_timeout_s = 1.0", "peer_timeout_s = 0"))
    r = run_cli("--id", "0", "--autopilot", "udpout:127.0.0.1:9", "--config", str(p))
    assert r.returncode == 2 and "companion.peer_timeout_s" in r.stderr
    r = run_cli("--id", "0", "--autopilot", "udpout:127.0.0.1:9", "--config", str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and "--config" in r.stderr and "missing.toml" in r.stderr


def test_cli_unreachable_autopilot_exits_3_naming_it():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))                 # a port where nobody answers
    port = s.getsockname()[1]
    try:
        r = run_cli("--id", "1", "--autopilot", f"udpout:127.0.0.1:{port}", "--config", str(OUTFIELD),
                    "--network", f"udp:127.0.0.1:{free_udp_port_range(2)}", "--connect-timeout", "1")
    finally:
        s.close()
    assert r.returncode == 3
    assert f"vehicle 1: no PX4 or ArduPilot HEARTBEAT from the autopilot at udpout:127.0.0.1:{port}" in r.stderr
    assert "FCFCA_COMPANION_READY" not in r.stdout


def test_cli_network_port_in_use_exits_3_naming_vehicle():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        r = run_cli("--id", "0", "--autopilot", "udpout:127.0.0.1:9", "--config", str(OUTFIELD),
                    "--network", f"udp:127.0.0.1:{port}")
    finally:
        s.close()
    assert r.returncode == 3
    assert f"vehicle 0: cannot bind the formation network port 127.0.0.1:{port}" in r.stderr


def test_plan_margin_in_either_table_but_not_contradicting():
    c = parse_config(_edit("plan_margin_m = 6.0", "").replace("k_qp = 0.4", "k_qp = 0.4\nmargin_m = 6.0", 1))
    assert c.formation.params.margin_m == 6.0 and c.companion.plan_margin_m == 6.0
    with pytest.raises(ConfigError) as err:
        parse_config(OUTFIELD.read_text().replace("k_qp = 0.4", "k_qp = 0.4\nmargin_m = 3.0", 1))
    assert err.value.key == "companion.plan_margin_m" and "params.margin_m" in err.value.reason



def test_the_assignment_is_the_formations_params_and_the_companion_flies_free():
    """One spelling: [params] assignment; the consensus recomputes and digests the slots."""
    text = _edit("k_qp = 0.4", 'k_qp = 0.4\nassignment = "free"')
    cfg = parse_config(text, "f.toml")
    assert cfg.formation.assignment == "free" and cfg.guidance.assignment.value == "free"
    assert cfg.guidance_config().assignment.value == "free"
    assert parse_config(OUTFIELD.read_text(), "f.toml").guidance_config().assignment.value == "fixed"


def test_an_assignment_in_the_guidance_table_names_the_right_key():
    text = OUTFIELD.read_text() + '\n[guidance]\nassignment = "free"\n'
    with pytest.raises(ConfigError) as err:
        parse_config(text, "f.toml")
    assert err.value.key == "guidance.assignment" and "params.assignment" in err.value.reason, str(err.value)
    assert err.value.line is not None


def test_a_scenarios_guidance_assignment_names_formation_assignment():
    from fcfca_uav.core.errors import ParameterError
    from fcfca_lab.scenario.loader import parse_scenario
    text = (ROOT / "scenarios/square_diagonal_swap.toml").read_text() + '\n[guidance]\nassignment = "free"\n'
    if text.count("[guidance]") > 1:
        pytest.skip("the scenario has a [guidance] table")
    with pytest.raises(ParameterError) as err:
        parse_scenario(text, "s.toml")
    assert err.value.key == "guidance.assignment" and "formation.assignment" in err.value.reason
    ok = text.replace('\n[guidance]\nassignment = "free"\n', "").replace("[formation]\n", '[formation]\nassignment = "free"\n', 1)
    assert parse_scenario(ok, "s.toml").assignment.value == "free"
