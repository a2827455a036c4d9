import pytest

from fcfca_uav.core import ParameterError
from fcfca_lab.scenario import parse_scenario
from fcfca_lab.scenario.loader import HOLD_SIGMA_FRACTION

from scenario_paths import SCENARIOS, scenario_text

MINI = """\
name = "mini"
duration_s = 30.0
seed = 3

[formation]
sigma_m = 0.6
k_c = 1.0
d_s_m = 4.0
mu_m = 12.0
t_c_s = 0.02
k_qp = 0.8
cruise_speed_mps = 5.0

[vehicles]
type = "multirotor"

[[vehicle]]
id = 1
position_m = [0.0, -6.0]

[[vehicle]]
id = 2
position_m = [0.0, 6.0]

[[event]]
t_s = 5.0
swap = [1, 2]
"""


def err(text: str) -> ParameterError:
    with pytest.raises(ParameterError) as ei:
        parse_scenario(text, "t.toml")
    return ei.value


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_scenario_loads(path):
    sc = parse_scenario(path.read_text(encoding="utf-8"), str(path))
    assert sc.n >= 2 and sc.events
    for ev in sc.events:
        sc.params.check_targets(ev.targets_m)


def test_minimal_file_and_defaults():
    sc = parse_scenario(MINI, "t.toml")
    assert sc.ids == (1, 2) and sc.seed == 3 and sc.duration_s == 30.0
    assert sc.events[0].kind == "swap"
    assert sc.events[0].targets_m.tolist() == [[0.0, 6.0], [0.0, -6.0]]
    # the default position-holding deviation is sigma_i / 3 per axis (docs/scenarios.md)
    assert sc.vehicles[0].noise.position_sigma_m == pytest.approx(0.6 * HOLD_SIGMA_FRACTION)
    assert sc.cruise_velocity_mps == (5.0, 0.0)
    assert sc.max_accel_mps2 == (5.0, 5.0)      # multirotor: min(along-track, lateral)
    # guidance defaults: the paper's priority baseline, early restoration, automatic tracking gain
    assert sc.avoidance.value == "priority" and sc.early_restoration and sc.track_gain_per_s is None


def test_rotation_moves_each_to_the_next_slot():
    text = MINI.replace("swap = [1, 2]", "rotate = [1, 2, 3]").replace(
        "[[event]]", '[[vehicle]]\nid = 3\nposition_m = [10.4, 0.0]\n\n[[event]]')
    sc = parse_scenario(text, "t.toml")
    tg = sc.events[0].targets_m
    assert tg.tolist() == [[0.0, 6.0], [10.4, 0.0], [0.0, -6.0]]


@pytest.mark.parametrize("edit, key, marker", [
    (("seed = 3", "seed = 3\ncolour = 1"), "colour", "colour = 1"),
    (("k_qp = 0.8", "k_qp = 0.8\nkqp = 1"), "formation.kqp", "kqp = 1"),
    (("id = 2\n", "id = 2\nspeed = 3\n"), "vehicle[1].speed", "speed = 3"),
    (('type = "multirotor"', 'type = "multirotor"\nlimits = { max_sped_mps = 3 }'), "vehicles.limits.max_sped_mps",
     "limits = { max_sped_mps = 3 }"),
    (("id = 1\n", "id = 1\nnoise = { sigma = 1 }\n"), "vehicle[0].noise.sigma", "noise = { sigma = 1 }"),
    (("swap = [1, 2]", "swap = [1, 2]\nwhen = 3"), "event[0].when", "when = 3"),
])
def test_unknown_keys_are_named_with_their_line(edit, key, marker):
    text = MINI.replace(*edit)
    e = err(text)
    assert e.key == key
    assert e.line == text.splitlines().index(marker) + 1
    assert "unknown key" in e.reason
    assert f"line {e.line}" in str(e)


@pytest.mark.parametrize("edit, key, words", [
    (("duration_s = 30.0", "duration_s = -1.0"), "duration_s", "> 0"),
    (("cruise_speed_mps = 5.0", "cruise_speed_mps = 50.0"), "formation.cruise_speed_mps", "envelope"),
    (("swap = [1, 2]", "swap = [1, 7]"), "event[0].swap", "unknown vehicle id 7"),
    (("t_s = 5.0", "t_s = 40.0"), "event[0].t_s", "before the end"),
    (("seed = 3", "seed = 3\nrate_hz = 7.0"), "rate_hz", "does not divide"),
    (("mu_m = 12.0", "mu_m = 4.5"), "formation.mu_m", "mu - k_c*sigma_ij > d_s"),
    (("k_qp = 0.8", "k_qp = 60.0"), "formation.k_qp", "(0, 1)"),
    (('type = "multirotor"', 'type = "blimp"'), "vehicles.type", "must be one of"),
    (('type = "multirotor"', 'type = "multirotor"\nlimits = { max_speed_mps = -2 }'), "vehicles.limits.max_speed_mps", "> 0"),
    (("id = 2\n", "id = 2\nlimits = { max_accel_mps2 = 0.0 }\n"), "vehicle[1].limits.max_accel_mps2", "> 0"),
    (("id = 2\n", "id = 1\n"), "vehicle[1].id", "duplicate"),
    (("position_m = [0.0, 6.0]", "position_m = [0.0, -2.0]"), "vehicle[1].slot_m", "apart"),
    (("swap = [1, 2]", "swap = [1, 2]\n\n[[fault]]\nkind = \"packet_loss\"\nprobability = 1.0"),
     "fault[0].probability", "< 1"),
    (("swap = [1, 2]", "swap = [1, 2]\n\n[[fault]]\nkind = \"latency\""), "fault[0].latency_s", "missing"),
    (("swap = [1, 2]", "swap = [1, 2]\n\n[[fault]]\nkind = \"meteor\""), "fault[0].kind", "must be one of"),
    (("seed = 3", "seed = 3\n[guidance]\navoidance = \"dodge\""), "guidance.avoidance", "must be one of"),
    (("seed = 3", "seed = 3\n[guidance]\nearly_restoration = 1"), "guidance.early_restoration", "true or false"),
    (("seed = 3", "seed = 3\n[guidance]\ntrack_gain_per_s = -0.1"), "guidance.track_gain_per_s", ">= 0"),
])
def test_impossible_values_are_refused_naming_the_key(edit, key, words):
    e = err(MINI.replace(*edit))
    assert e.key == key
    assert words in e.reason
    assert e.line is not None


def test_fixed_wing_loiter_radius_tighter_than_its_turn_names_the_limit():
    text = scenario_text("six_missile_swap.toml").replace("loiter_radius_m = 120000.0", "loiter_radius_m = 30000.0")
    e = err(text)
    assert e.key == "vehicles.limits.loiter_radius_m"
    assert "minimum turn radius" in e.reason


def test_bad_toml_names_the_line():
    e = err(MINI.replace("seed = 3", "seed = = 3"))
    assert e.line == 3
