"""A plan in stages is printed as its stages (strategy, how many, each stage's targets),
not as "transition vectors" (its first leg only); a one-transition plan prints as before."""

from __future__ import annotations

import re

import numpy as np
import pytest

from fcfca_lab.cli import main
from fcfca_lab.scenario import compute, load_scenario, parse_scenario, run
from fcfca_lab.scenario.compare import Comparison, rows, to_json

from scenario_paths import SCENARIOS, scenario_text

VEC = re.compile(r"v(\d+) \((-?\d+\.\d), (-?\d+\.\d)\)")


def parsed(line: str) -> dict[int, tuple[float, float]]:
    return {int(a): (float(b), float(c)) for a, b, c in VEC.findall(line)}


def expected(a: np.ndarray, ids) -> dict[int, tuple[float, float]]:
    """The numbers as printed (one decimal)."""
    return {vid: tuple(float(f"{x:.1f}") for x in a[k]) for k, vid in enumerate(ids)}


@pytest.fixture(scope="module")
def square():
    sc = load_scenario(SCENARIOS / "square_diagonal_swap.toml")
    res = run(sc, duration_s=sc.events[0].t_s + 2.0)
    return sc, res, compute(res)


def test_a_rotation_prints_its_stage_and_the_slots(square, capsys):
    sc, res, m = square
    plan = res.events[0].plan
    assert plan.strategy.value == "rotation" and len(plan.stages_m) == 1
    assert m.staged and m.strategy == "rotation"
    assert main(["scenario", "run", str(SCENARIOS / "square_diagonal_swap.toml"), "--engine", "guidance",
                 "--duration", f"{sc.events[0].t_s + 2.0:g}"]) in (0, 1)
    out = capsys.readouterr().out
    assert "transition vectors" not in out
    lines = out.splitlines()
    k = lines.index("plan in stages [north, east] (m): rotation, 1 intermediate stage then the slots (2 legs)")
    assert lines[k + 1].startswith("  T1: ") and lines[k + 2].startswith("  slots: ")
    assert parsed(lines[k + 1]) == expected(plan.stages_m[0], sc.ids)
    assert parsed(lines[k + 2]) == expected(plan.targets_m, sc.ids)
    # the quarter turn: every stage target is a slot turned 90° about the centroid
    t1, c = np.asarray(plan.stages_m[0]), np.asarray(plan.targets_m)
    assert np.linalg.norm(t1 - t1.mean(0), axis=1) == pytest.approx(np.linalg.norm(c - c.mean(0), axis=1))
    assert not np.allclose(t1, c)


def test_the_comparison_table_and_json_carry_the_stages(square):
    sc, res, m = square
    base = run(sc, "baseline", duration_s=sc.events[0].t_s + 2.0)
    cmp = Comparison(sc, res.seed, (res, m), (base, compute(base)))
    r = {row[0]: row for row in rows(cmp)}
    assert "transition vectors [north, east] (m)" not in r
    row = r["plan in stages [north, east] (m)"]
    assert row[1].startswith("rotation, 1 intermediate stage then the slots (2 legs): T1: ")
    t1, slots = row[1].split(": ", 1)[1].split("; ")
    assert parsed(t1) == expected(res.events[0].plan.stages_m[0], sc.ids)
    assert parsed(slots) == expected(res.events[0].plan.targets_m, sc.ids)
    assert row[2] == "n/a"
    j = to_json(cmp)["fcfca"]
    assert j["strategy"] == "rotation" and len(j["stages_m"]) == 1
    assert j["stages_m"][0] == {str(vid): list(v) for vid, v in m.stages_m[0].items()}
    assert to_json(cmp)["baseline"]["stages_m"] == []


def test_a_plan_in_four_stages_prints_each_stage():
    """The paper's six missiles, a same-row swap under lateral_only: the cascade has no
    plan, the lanes fallback flies four intermediate stages."""
    text = scenario_text("six_missile_swap.toml").replace("swap = [2, 5]", "swap = [1, 2]")
    sc = parse_scenario(text, "six_missile_swap.toml")
    res = run(sc, duration_s=sc.events[0].t_s + 1.0)
    plan = res.events[0].plan
    assert plan.strategy.value == "lanes" and len(plan.stages_m) == 4
    m = compute(res)
    from fcfca_lab.scenario.cli import _print_metrics
    import io

    buf = io.StringIO()
    _print_metrics(m, res, buf)
    lines = buf.getvalue().splitlines()
    assert not any(ln.startswith("transition vectors") for ln in lines)
    k = lines.index("plan in stages [north, east] (m): lanes, 4 intermediate stages then the slots (5 legs)")
    for s in range(4):
        assert lines[k + 1 + s].startswith(f"  T{s + 1}: ")
        assert parsed(lines[k + 1 + s]) == expected(plan.stages_m[s], sc.ids)
    assert parsed(lines[k + 5]) == expected(plan.targets_m, sc.ids)
    assert lines[k + 6].startswith("formed after: ")


def test_a_one_transition_plan_prints_its_vectors_as_before(capsys):
    sc = load_scenario(SCENARIOS / "outfield_swap.toml")
    res = run(sc, duration_s=sc.events[0].t_s + 2.0)
    plan = res.events[0].plan
    assert plan.strategy.value == "cascade" and len(plan.stages_m) == 1
    m = compute(res)
    assert not m.staged and m.strategy == "cascade"
    from fcfca_lab.scenario.cli import _print_metrics
    import io

    buf = io.StringIO()
    _print_metrics(m, res, buf)
    out = buf.getvalue()
    assert "plan in stages" not in out
    dc = plan.transition_m[1]
    assert f"transition vectors: Δc1 = ({dc[0]:.1f}, {dc[1]:.1f}); group cost {plan.group_cost_m:.1f} m\n" in out
