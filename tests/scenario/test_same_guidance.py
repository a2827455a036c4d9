"""The daemon, the in-process runner and the full stack fly one guidance configuration.

For every shipped scenario (and both algorithms): the runner's configuration, and the
one the companion daemon builds from the formation file the full stack writes for it,
are equal field by field, parameters included.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from fcfca_uav.companion.config import MAX_VEHICLES, ConfigError, parse_config
from fcfca_uav.companion.core import CompanionCore
from fcfca_uav.companion.guidance_settings import GuidanceSettings
from fcfca_uav.core.errors import ParameterError
from fcfca_uav.core.guidance import Algorithm, CheckMode, Scaling, SolverKind
from fcfca_lab.scenario.fullstack import companion_config
from fcfca_lab.scenario.loader import load_scenario
from fcfca_lab.scenario.runner import guidance_config

from scenario_paths import SCENARIOS

SHIPPED = sorted(p.name for p in SCENARIOS.glob("*.toml"))


def assert_same(a, b, where: str = "") -> None:
    if hasattr(a, "__dataclass_fields__"):
        assert type(a) is type(b), where
        for f in fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=where)
    else:
        assert a == b and type(a) is type(b), f"{where}: {a!r} != {b!r}"


def test_there_are_shipped_scenarios():
    assert len(SHIPPED) >= 4


@pytest.mark.parametrize("alg", list(Algorithm))
@pytest.mark.parametrize("name", SHIPPED)
def test_runner_and_companion_fly_the_same_configuration(name, alg):
    sc = load_scenario(SCENARIOS / name)
    in_process = guidance_config(sc, alg)
    text = companion_config(sc, alg, 15600, sc.events[0].targets_m)
    assert sc.n <= MAX_VEHICLES             # every shipped scenario fits the formation network
    cfg = parse_config(text, f"{name} (full stack)")
    assert_same(in_process, cfg.guidance_config(), name)
    # the daemon's core flies what its formation file says
    assert_same(in_process, CompanionCore(cfg, cfg.ids[0]).gcfg, name)


def test_a_companion_file_without_guidance_flies_the_core_defaults():
    text = (SCENARIOS / "formations" / "companion_outfield.toml").read_text()
    g = parse_config(text).guidance_config()
    assert (g.mode, g.solver, g.scaling, g.early_restoration, g.track_gain_per_s) == (
        CheckMode.SAFE, SolverKind.DEFAULT, Scaling.COMMON, True, None)


def test_a_companion_files_guidance_table_is_read_and_checked():
    text = (SCENARIOS / "formations" / "companion_outfield.toml").read_text()
    g = parse_config(text + '\n[guidance]\nmode = "paper"\nsolver = "grid"\ntrack_gain_per_s = 0.25\n')
    assert (g.guidance.mode, g.guidance.solver, g.guidance_config().track_gain_per_s) == (
        CheckMode.PAPER, SolverKind.GRID, 0.25)
    with pytest.raises(ParameterError, match=r"guidance\.mode.*safe, paper.*'nope'"):
        parse_config(text + '\n[guidance]\nmode = "nope"\n')
    with pytest.raises(ParameterError, match=r"guidance\.speed \(line \d+\): unknown key"):
        parse_config(text + '\n[guidance]\nspeed = 3\n')
    with pytest.raises(ParameterError, match=r"guidance\.early_restoration: must be true or false"):
        GuidanceSettings.from_table({"early_restoration": 1})


def test_every_guidance_knob_reaches_the_companion():
    """The shipped scenarios use the defaults; a scenario that turns every knob is flown
    the same way by the full stack too (what fullstack.companion_config used to drop)."""
    from dataclasses import replace

    from fcfca_uav.core.guidance import Avoidance

    sc = replace(load_scenario(SCENARIOS / "outfield_swap.toml"), mode=CheckMode.PAPER, solver=SolverKind.GRID,
                 scaling=Scaling.INDEPENDENT, early_restoration=False, track_gain_per_s=0.3,
                 avoidance=Avoidance.STEER, separation_gain=0.5, creep_periods=3.0)
    in_process = guidance_config(sc)
    cfg = parse_config(companion_config(sc, Algorithm.FCFCA, 15600, sc.events[0].targets_m))
    assert_same(in_process, cfg.guidance_config())
    assert (in_process.mode, in_process.avoidance, in_process.early_restoration) == (
        CheckMode.PAPER, Avoidance.STEER, False)


def test_the_command_line_algorithm_reaches_the_guidance():
    """``fcfca-companion --algorithm baseline`` replaces companion.algorithm: the daemon flies it."""
    from dataclasses import replace

    cfg = parse_config((SCENARIOS / "formations" / "companion_outfield.toml").read_text())
    assert cfg.guidance_config().algorithm is Algorithm.FCFCA
    base = replace(cfg, companion=replace(cfg.companion, algorithm=Algorithm.BASELINE))
    assert base.guidance_config().algorithm is Algorithm.BASELINE
    assert CompanionCore(base, 0).gcfg.algorithm is Algorithm.BASELINE
