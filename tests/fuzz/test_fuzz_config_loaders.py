"""Fuzz the scenario loader and the companion configuration loader.

Inputs are the shipped files (scenarios/*.toml, scenarios/formations/companion_*.toml)
with keys deleted, renamed or duplicated, values replaced by wrong types / NaN / inf /
huge / negative / empty, tables dropped or duplicated, and bytes spliced in
(:func:`fuzzkit.toml_mutants`). Property: the text loads into a valid object, or the
loader raises the project's ParameterError (ConfigError for the companion) whose
message starts with the key it names; never any other exception.
"""

from __future__ import annotations

import math

from hypothesis import example, given
from hypothesis import strategies as st

from fcfca_uav.companion.config import CompanionConfig, ConfigError, parse_config
from fcfca_lab.scenario.loader import Scenario, parse_scenario

from fuzzkit import fuzz_settings, load_or_named_error, shipped, toml_mutants

SCENARIO_FILES = shipped("*.toml")
COMPANION_FILES = shipped("formations/companion_*.toml")
assert "rate_hz = 10.0" in SCENARIO_FILES[0]      # the line the rate_hz regression example edits


def _finite(*xs) -> bool:
    return all(math.isfinite(float(x)) for x in xs)


def check_scenario(s: Scenario) -> None:
    assert isinstance(s, Scenario)
    assert s.n >= 2 and len(set(s.ids)) == s.n and len(s.vehicles) == s.n
    assert s.duration_s > 0 and s.rate_hz > 0 and _finite(s.duration_s, s.rate_hz, *s.cruise_velocity_mps)
    for v in s.vehicles:
        assert _finite(*v.position_m, *v.slot_m, *v.velocity_mps, v.sigma_m)
    for e in s.events:
        assert 0 <= e.t_s < s.duration_s and e.targets_m.shape == (s.n, 2) and _finite(*e.targets_m.ravel())
    for f in s.faults:
        assert f.end_s > f.start_s and all(0 <= i < s.n for i in f.vehicles)


def check_companion(c: CompanionConfig) -> None:
    assert isinstance(c, CompanionConfig)
    assert len(c.vehicles) == len(c.ids) and 2 <= len(c.ids) <= 8
    ports = [v.network_port for v in c.vehicles]
    assert len(set(ports)) == len(ports) and all(0 < p <= 65535 for p in ports)
    assert -90 <= c.origin.lat_deg <= 90 and -180 <= c.origin.lon_deg <= 180
    s = c.companion
    assert all(_finite(x) and x > 0 for x in (s.rate_hz, s.state_rate_hz, s.status_rate_hz, s.time_scale,
                                              s.peer_timeout_s, s.autopilot_timeout_s))
    for v in c.vehicles:
        assert 0 <= v.min_speed_mps < v.max_speed_mps and v.max_accel_mps2 > 0


@fuzz_settings(120, deadline_ms=5000)
@given(text=toml_mutants(SCENARIO_FILES))
@example(text=SCENARIO_FILES[0])
@example(text=SCENARIO_FILES[0].replace("rate_hz = 10.0", "rate_hz = 1e-320"))  # OverflowError (fixed)
def test_mutated_scenarios_load_or_name_the_key(text):
    load_or_named_error(parse_scenario, text, check_scenario)


@fuzz_settings(150)
@given(text=toml_mutants(COMPANION_FILES))
@example(text=COMPANION_FILES[0])
def test_mutated_companion_configs_load_or_name_the_key(text):
    load_or_named_error(parse_config, text, check_companion, ConfigError)


@fuzz_settings(100)
@given(text=st.text(max_size=300))
def test_arbitrary_text_never_crashes_either_loader(text):
    load_or_named_error(parse_scenario, text, check_scenario)
    load_or_named_error(parse_config, text, check_companion, ConfigError)
