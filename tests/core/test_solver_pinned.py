"""Plans pinned to the bit: what the planner returns must not change when it is made faster.

``data/solver_pinned.json`` was written by this module (``python
tests/core/test_solver_pinned.py --write``) from the planner as it was before its
speed work (commit d4c954e). Every case below is planned again and compared with it:

* the paper's two cases (``scenarios/formations/six_missile_swap.toml`` and
  ``outfield_swap.toml``): the transition vectors and the group cost as exact floats,
  the coordinations, and the whole ``fcfca plan --json`` object;
* a corpus of about 140 other plans, built from fixed seeds: the paper's cases from
  noisy positions (lateral only and free 2-D, with and without the corridor, paper
  mode, the GA and the lateral grid), every same-row and cross-row swap of the six
  missiles (most need backtracking or stages), immovable vehicles, free assignment,
  random small formations with a margin and a heading, random reconfigurations of
  a 10x10 grid (n = 25, 50, 100) and every shipped formation file. For each, a
  SHA-256 of the exact bytes of the transition vectors, the stage targets, the
  evaluation's clearances and checks, the exact group cost, the strategy, the
  reason and the digest.

Rewriting the data file is for a change that is *meant* to change plans; say so in
the commit.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
DATA = HERE / "data" / "solver_pinned.json"
if str(HERE) not in sys.path:          # run as a script (--write)
    sys.path.insert(0, str(HERE))
    sys.path.insert(0, str(ROOT))

from cases import SIX_SLOTS, outfield, six_missile  # noqa: E402

from fcfca_lab.cli import _plan_json  # noqa: E402
from fcfca_uav.core import FormationParams, plan  # noqa: E402
from fcfca_uav.core.formation_file import parse_formation  # noqa: E402

PAPER_FILES = ("six_missile_swap", "outfield_swap")


def _sha(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, dtype=float))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:24]


def summary(p) -> dict:
    """Everything a plan says, exactly (floats as repr, arrays as hashes of their bytes)."""
    ev = p.evaluation
    return {
        "status": p.status.value,
        "strategy": p.strategy.value,
        "reason": p.reason,
        "slots": list(p.slots),
        "digest": p.digest(),
        "transition": _sha(p.transition_m),
        "stages": _sha(*p.stages_m) if p.stages_m else "",
        "group_cost_m": repr(float(p.group_cost_m)),
        "estimated_time_s": repr(float(p.estimated_time_s)),
        "coordinated": [[list(c.pair), c.mover, repr(float(c.cost_m))] for c in p.coordinated],
        "collisions": [list(c) for c in p.forecast.collisions],
        "evaluation": _sha(ev.ok, ev.transition_clearance_m, ev.restoration_clearance_m,
                           ev.restoration_fraction),
    }


def _six_params(lateral_only=True, corridor=True, margin=0.0, heading=0.0):
    return FormationParams(sigma_m=(176.8,) * 6, k_c=1.0, d_s_m=650.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7,
                           lateral_only=lateral_only, corridor_m=3000.0 if corridor else None,
                           corridor_center_m=(-500.0, 0.0), margin_m=margin, heading_rad=heading)


def corpus():
    """(name, positions, targets, params, keyword arguments of plan) for every pinned case."""
    out = []
    for lat in (True, False):
        for cor in (True, False):
            p, pos, tgt = six_missile(lateral_only=lat, corridor=cor)
            out.append((f"six lat={lat} corridor={cor}", pos, tgt, p, {}))
        p, pos, tgt = outfield(lateral_only=lat)
        out.append((f"outfield lat={lat}", pos, tgt, p, {}))
    for case in (six_missile, outfield):
        p, pos, tgt = case()
        out.append((f"{case.__name__} paper mode", pos, tgt, p, {"mode": "paper"}))
        out.append((f"{case.__name__} ga seed 0", pos, tgt, p, {"solver": "ga", "seed": 0}))
        out.append((f"{case.__name__} ga seed 5", pos, tgt, p, {"solver": "ga", "seed": 5}))
        out.append((f"{case.__name__} grid", pos, tgt, p, {"solver": "grid"}))
    # the paper's cases from noisy positions (what a companion re-plans from)
    for seed in range(24):
        rng = np.random.default_rng(seed)
        lat = seed % 3 != 2
        p, pos, tgt = six_missile(lateral_only=lat, corridor=seed % 4 != 3)
        noise = rng.normal(0.0, 176.8 * (0.5 + seed % 3), pos.shape)
        out.append((f"six noisy seed {seed}", pos + noise, tgt, p, {}))
        p, pos, tgt = outfield(lateral_only=lat)
        out.append((f"outfield noisy seed {seed}", pos + rng.normal(0.0, 5.0 * (1 + seed % 4), pos.shape),
                    tgt, p, {}))
    # every swap of two missiles (most need backtracking or stages)
    for i in range(6):
        for j in range(i + 1, 6):
            tgt = SIX_SLOTS.copy()
            tgt[[i, j]] = tgt[[j, i]]
            out.append((f"six swap {i}-{j}", SIX_SLOTS.copy(), tgt, _six_params(), {}))
            if (i + j) % 3 == 0:
                out.append((f"six swap {i}-{j} free 2-D margin", SIX_SLOTS.copy(), tgt,
                            _six_params(lateral_only=False, corridor=False, margin=75.0), {}))
    # immovable vehicles and free assignment
    p, pos, tgt = six_missile()
    for imm in ((0,), (2,), (3,), (5,), (0, 2), (2, 5)):
        out.append((f"six immovable {imm}", pos, tgt, p, {"immovable": imm}))
    out.append(("six free assignment", pos, tgt, p, {"assignment": "free"}))
    rng = np.random.default_rng(7)
    out.append(("six shuffled free assignment", pos, tgt[rng.permutation(6)], p, {"assignment": "free"}))
    # random small formations: a heading, a margin, lateral and free 2-D
    for seed in range(40):
        rng = np.random.default_rng(100 + seed)
        n = int(rng.integers(2, 9))
        side = int(math.ceil(math.sqrt(n)))
        cells = rng.permutation(side * side)[:n]
        pos = np.stack([-(cells // side) * 100.0, (cells % side) * 100.0], axis=1) + rng.normal(0, 4.0, (n, 2))
        if seed % 2:
            tgt = pos[rng.permutation(n)] + rng.normal(0, 2.0, (n, 2))
        else:
            cells2 = rng.permutation(side * side)[:n]
            tgt = np.stack([-(cells2 // side) * 100.0 - 150.0, (cells2 % side) * 100.0], axis=1)
        sig = tuple(float(s) for s in rng.uniform(3.0, 8.0, n))
        par = FormationParams(sigma_m=sig, k_c=1.0, d_s_m=30.0, mu_m=80.0, t_c_s=0.02, k_qp=0.5,
                              lateral_only=bool(seed % 3), heading_rad=float(rng.uniform(-0.5, 0.5)),
                              margin_m=float(seed % 4) * 2.0)
        try:
            par.check_targets(tgt)
        except Exception:
            continue
        out.append((f"random seed {seed} n={n}", pos, tgt, par, {}))
    # random reconfigurations of a 10x10 grid, as benchmarks/bench_core.py plans them
    for n, seed in ((25, 0), (50, 1), (100, 2)):
        par = FormationParams(sigma_m=(50.0,) * n, k_c=1.0, d_s_m=300.0, mu_m=1000.0, t_c_s=0.02, k_qp=5.7)
        r, c = np.meshgrid(np.arange(-(-n // 10)), np.arange(10), indexing="ij")
        grid = np.stack([-r.ravel() * 1000.0, c.ravel() * 1000.0], axis=1)[:n]
        out.append((f"grid n={n} seed {seed}", grid, grid[np.random.default_rng(seed).permutation(n)], par, {}))
    # every shipped formation file
    for f in sorted((ROOT / "scenarios" / "formations").glob("*.toml")):
        if f.stem.startswith("companion_"):
            continue                    # companion configurations, not formation files
        form = parse_formation(f.read_text(), str(f))
        out.append((f"file {f.stem}", form.positions_m, form.targets_m, form.params,
                    {"assignment": form.assignment}))
    return out


def _paper_json(name: str) -> tuple[dict, dict]:
    form = parse_formation((ROOT / "scenarios" / "formations" / f"{name}.toml").read_text())
    p = plan(form.positions_m, form.targets_m, form.params, assignment=form.assignment)
    exact = {"transition_m": [[repr(float(x)) for x in row] for row in p.transition_m],
             "group_cost_m": repr(float(p.group_cost_m)),
             "coordinated": [[list(c.pair), c.mover, repr(float(c.cost_m))] for c in p.coordinated]}
    return exact, _plan_json(form, p)


def expected() -> dict:
    return json.loads(DATA.read_text())


@pytest.mark.parametrize("name", PAPER_FILES)
def test_the_papers_cases_plan_the_same_floats_and_the_same_json(name):
    exact, js = _paper_json(name)
    want = expected()["paper"][name]
    assert exact == want["exact"]
    assert json.loads(json.dumps(js)) == want["json"]


def test_the_six_missile_pins_are_the_papers_cascade():
    """The pinned numbers themselves: v2, v6, v3 east by the analytic optimum (to the mm)."""
    want = expected()["paper"]["six_missile_swap"]
    y = 650.0 * 2000.0 / math.sqrt(1000.0 ** 2 - 650.0 ** 2)
    moved = {int(k): v for k, v in want["json"]["transition_m"].items() if v != [0.0, 0.0]}
    assert sorted(moved) == [2, 3, 6]
    for v in moved.values():
        assert v[0] == 0.0 and abs(v[1] - y) < 1.5e-3
    assert [c["mover"] for c in want["json"]["coordinated"]] == [2, 6, 3]


_CORPUS = corpus()


@pytest.mark.parametrize("idx", range(len(_CORPUS)), ids=[c[0] for c in _CORPUS])
def test_corpus_plans_are_unchanged(idx):
    name, pos, tgt, par, kw = _CORPUS[idx]
    want = expected()["corpus"][name]
    assert summary(plan(pos, tgt, par, **kw)) == want


def test_the_corpus_is_the_pinned_one():
    assert [c[0] for c in _CORPUS] == list(expected()["corpus"])


def _write() -> None:
    data = {"paper": {}, "corpus": {}}
    for name in PAPER_FILES:
        exact, js = _paper_json(name)
        data["paper"][name] = {"exact": exact, "json": json.loads(json.dumps(js))}
    for name, pos, tgt, par, kw in _CORPUS:
        assert name not in data["corpus"], name
        data["corpus"][name] = summary(plan(pos, tgt, par, **kw))
    DATA.parent.mkdir(exist_ok=True)
    DATA.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n")
    print(f"wrote {len(data['corpus'])} corpus plans to {DATA}")


if __name__ == "__main__":
    if "--write" in sys.argv[1:]:
        _write()
    else:
        print(__doc__)
