import numpy as np
import pytest

from fcfca_lab.scenario import compute, load_scenario, parse_scenario, run
from fcfca_lab.scenario.sweep import random_swap, run_one, sweep

from scenario_paths import SCENARIOS

QUAD = SCENARIOS / "quad_column_swap.toml"


def with_fault(text: str, fault: str) -> str:
    return text + "\n[[fault]]\n" + fault + "\n"


def test_dropout_leaves_the_vehicle_to_its_failsafe_hold():
    text = with_fault(QUAD.read_text(), 'kind = "dropout"\nvehicles = [3]\nstart_s = 2.0')
    res = run(parse_scenario(text, "q.toml"))
    # a hovering multirotor stays where it was; the formation cruises on at 5 m/s
    behind = res.rel_m[-1, 2, 0] - res.rel_m[0, 2, 0]
    assert behind < -5.0 * (res.t_s[-1] - 2.0) * 0.8
    assert np.linalg.norm(res.vel_mps[-1, 2]) < 0.5


def test_packet_loss_and_latency_still_form_without_breach():
    base = QUAD.read_text()
    for f in ('kind = "packet_loss"\nprobability = 0.3', 'kind = "latency"\nlatency_s = 0.3'):
        res = run(parse_scenario(with_fault(base, f), "q.toml"))
        m = compute(res)
        assert m.formed and not m.breaches, f


def test_link_faults_draw_from_their_own_stream_not_the_airs():
    base = parse_scenario(QUAD.read_text(), "q.toml")
    nofault = parse_scenario(with_fault(QUAD.read_text(), 'kind = "packet_loss"\nprobability = 0.0'), "q.toml")
    lossy = parse_scenario(with_fault(QUAD.read_text(), 'kind = "packet_loss"\nprobability = 0.3'), "q.toml")
    a, b, c = run(base), run(nofault), run(lossy)
    assert np.array_equal(a.pos_m, b.pos_m)        # drawing loss decisions leaves the air alone
    assert not np.array_equal(a.pos_m, c.pos_m)    # losing packets changes the flight


@pytest.mark.e2e  # hundreds of in-process runs: about 20 s
def test_sweep_of_hundreds_of_runs_finds_no_fcfca_breach():
    text = QUAD.read_text()
    rep = sweep(text, str(QUAD), 200, algorithms=("fcfca",), duration_s=20.0, progress=False)
    assert len(rep.results) == 200
    s = rep.stats("fcfca")
    assert s["infeasible"] == 0
    assert s["breach_runs"] == 0 and s["chain_runs"] == 0
    assert s["formed"] == 200
    assert {r.swap for r in rep.results} == {(1, 2), (1, 3), (2, 3)}   # random swaps cover every pair
    w = s["worst"]
    # the worst case is rerun from its seed and swap alone, identically
    assert run_one(text, str(QUAD), w.seed, "fcfca", w.swap, 20.0) == w


def test_sweep_workers_and_serial_agree():
    text = QUAD.read_text()
    a = sweep(text, str(QUAD), 4, engine="serial", duration_s=15.0, progress=False)
    b = sweep(text, str(QUAD), 4, engine="local", workers=2, duration_s=15.0, progress=False)
    assert a.results == b.results


def test_random_swap_is_a_function_of_the_seed():
    sc = load_scenario(QUAD)
    assert random_swap(sc, 7) == random_swap(sc, 7)
    assert len({random_swap(sc, s) for s in range(30)}) == 3


@pytest.mark.e2e
def test_dask_engine_gives_the_same_results():
    text = QUAD.read_text()
    a = sweep(text, str(QUAD), 3, engine="serial", duration_s=15.0, progress=False)
    b = sweep(text, str(QUAD), 3, engine="dask", workers=2, duration_s=15.0, progress=False)
    assert a.results == b.results
