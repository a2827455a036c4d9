"""FCFCA against the baseline on the same scenario and seed, with the paper's figures.

Every number in our columns is computed from the two runs (:mod:`.metrics`); the
paper's column is the ``[paper]`` table of the scenario file (its published values,
blank where the paper gives none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .loader import Scenario
from .metrics import Metrics, compute, stages_text
from .runner import RunResult, run


@dataclass
class Comparison:
    scenario: Scenario
    seed: int
    fcfca: tuple[RunResult, Metrics]
    baseline: tuple[RunResult, Metrics]

    @property
    def reduction_pct(self) -> float | None:
        f, b = self.fcfca[1].forming_time_s, self.baseline[1].forming_time_s
        if f is None or b is None or b <= 0:
            return None
        return 100.0 * (f - b) / b


def compare(sc: Scenario, seed: int | None = None, duration_s: float | None = None,
            engine: str = "guidance") -> Comparison:
    """Both algorithms on ``sc`` and ``seed``, flown by ``engine``: "guidance" (the
    formation-wide guidance step, :func:`.runner.run`) or "companions" (companion cores
    in process, :func:`.companion_run.run_companions`)."""
    seed = sc.seed if seed is None else seed
    if engine == "companions":
        from .companion_run import run_companions as fly
    elif engine == "guidance":
        fly = run
    else:
        from fcfca_uav.core import ParameterError

        raise ParameterError("--engine", f"one of companions, guidance; got {engine!r}")
    out = {}
    for alg in ("fcfca", "baseline"):
        r = fly(sc, alg, seed, duration_s)
        out[alg] = (r, compute(r))
    return Comparison(sc, seed, out["fcfca"], out["baseline"])


def _f(x, fmt="{:.1f}", none="—") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return none
    return fmt.format(x)


def _vecs(m: Metrics) -> str:
    if m.staged:
        head, lines = stages_text(m)
        return f"{head}: " + "; ".join(lines)
    if not m.transition_m:
        return "none" if m.algorithm == "fcfca" and not m.infeasible else ("INFEASIBLE" if m.infeasible else "n/a")
    return ", ".join(f"Δc{vid} = ({v[0]:.1f}, {v[1]:.1f})" for vid, v in m.transition_m.items())


def rows(cmp: Comparison) -> list[tuple[str, str, str, str, str]]:
    """(metric, FCFCA, baseline, paper FCFCA, paper baseline) rows of the table."""
    sc = cmp.scenario
    pf = sc.paper
    f, b = cmp.fcfca[1], cmp.baseline[1]
    pair = pf.pair or (f.forecast_pairs[0] if f.forecast_pairs else (sc.ids[0], sc.ids[1]))
    pname = f"d{pair[0]}{pair[1]}"

    def formed(m: Metrics) -> str:
        if m.forming_time_s is None:
            return "not formed" + (f" (first touched the band after {m.first_entry_s - m.event_t_s:.1f} s)"
                                   if m.first_entry_s is not None else "")
        return f"{m.forming_time_s:.1f}"

    def breaches(m: Metrics) -> str:
        if not m.breaches:
            return "0"
        return f"{len(m.breaches)} (deepest {m.worst_breach_depth_m:.1f} m)"

    def chain(m: Metrics) -> str:
        if not m.chain:
            return "0"
        return f"{len(m.chain)}: " + ", ".join(f"FC{c.pair[0]}{c.pair[1]}" for c in m.chain)

    red = cmp.reduction_pct
    ar = lambda m: ", ".join(f"{a}{b_}: {n}" for (a, b_), n in m.approach_retreat.items()) or "—"
    return [
        ("forming time after the event (s)", formed(f), formed(b),
         _f(pf.forming_time_fcfca_s), _f(pf.forming_time_baseline_s)),
        ("forming time change FCFCA vs baseline", _f(red, "{:+.1f} %"), "", _f(pf.forming_time_reduction_pct, "{:+.1f} %"), ""),
        (f"minimum {pname} (m)", _f(f.pair_min_distance_m[tuple(pair)]), _f(b.pair_min_distance_m[tuple(pair)]),
         _f(pf.min_distance_fcfca_m, none="> d_s"), _f(pf.min_distance_baseline_m)),
        ("minimum pairwise distance (m, pair, t after event)",
         f"{f.min_distance_m:.1f} (v{f.min_pair[0]}-v{f.min_pair[1]}, {f.min_t_s - f.event_t_s:.1f} s)",
         f"{b.min_distance_m:.1f} (v{b.min_pair[0]}-v{b.min_pair[1]}, {b.min_t_s - b.event_t_s:.1f} s)", "", ""),
        (f"breaches of d_s = {sc.params.d_s_ij_m[0, 1]:g} m", breaches(f), breaches(b), "0", ""),
        ("chain-effect collisions (new pairs)", chain(f), chain(b),
         _f(pf.chain_effect_fcfca, "{}"), _f(pf.chain_effect_baseline, "{}")),
        ("approach–retreat cycles (forecast pair)", ar(f), ar(b), "",
         "repeated (511–690 s)" if pf.forming_time_baseline_s is not None else ""),
        ("control effort Σ∫‖a‖dt (m/s)", _f(f.control_effort_mps, "{:.0f}"), _f(b.control_effort_mps, "{:.0f}"), "", ""),
        ("peak lateral overload (g, vehicle)", f"{f.peak_lateral_g:.2f} (v{f.peak_lateral_vehicle})",
         f"{b.peak_lateral_g:.2f} (v{b.peak_lateral_vehicle})", "", ""),
        ("forecast collisions at the event", ", ".join(f"FC{a}{b_}" for a, b_ in f.forecast_pairs) or "none", "", "", ""),
        ("coordinated (cascade)", ", ".join(f"FC{a}{b_}" for a, b_ in f.coordinated) or "none", "", "", ""),
        ("plan in stages [north, east] (m)" if f.staged else "transition vectors [north, east] (m)", _vecs(f), "n/a",
         ", ".join(f"Δc{vid} = ({v[0]:.1f}, {v[1]:.1f})" for vid, v in pf.transition_m.items()) or "", ""),
        ("group cost (m)", _f(f.group_cost_m), "n/a", _f(pf.group_cost_m), ""),
    ]


def render(cmp: Comparison, file=None) -> None:
    """Print the table (rich) and every breach."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    con = Console(file=file, width=160)
    sc = cmp.scenario
    how = {"companions": ", companion cores"}.get(cmp.fcfca[0].engine, "")
    t = Table(title=f"{sc.name} — seed {cmp.seed}{how}, event '{cmp.fcfca[1].event_label}' at t = "
                    f"{cmp.fcfca[1].event_t_s:g} s",
              show_lines=False)
    for col in ("metric", "FCFCA", "baseline", "paper FCFCA", "paper baseline"):
        t.add_column(col, overflow="fold")
    for r in rows(cmp):
        t.add_row(*(escape(x) for x in r))
    con.print(t)
    if sc.paper.source:
        con.print(escape(f"paper figures: {sc.paper.source}"))
    for name, (res, m) in (("FCFCA", cmp.fcfca), ("baseline", cmp.baseline)):
        if m.breaches:
            con.print(f"{name} breaches of d_s (t after event, pair, depth):")
            for br in m.breaches:
                con.print(f"  {br.start_s - m.event_t_s:7.1f}–{br.end_s - m.event_t_s:7.1f} s  v{br.pair[0]}-v{br.pair[1]}  "
                          f"min {br.min_distance_m:.1f} m at {br.t_min_s - m.event_t_s:.1f} s, depth {br.depth_m:.1f} m")
        if m.pre_event_breaches:
            con.print(f"{name}: {len(m.pre_event_breaches)} breaches before the event (formation keeping)")
        if m.infeasible:
            con.print(f"{name}: no safe plan — {m.infeasible} (not flown; the formation kept its slots)")
    con.print(f"wall time: FCFCA {cmp.fcfca[0].wall_s:.1f} s, baseline {cmp.baseline[0].wall_s:.1f} s "
              f"for {cmp.fcfca[0].t_s[-1]:.0f} s simulated each")


def to_json(cmp: Comparison) -> dict:
    def m2d(m: Metrics) -> dict:
        return {
            "formed": m.formed, "forming_time_s": m.forming_time_s, "first_entry_s": m.first_entry_s,
            "min_distance_m": m.min_distance_m, "min_pair": list(m.min_pair), "min_t_s": m.min_t_s,
            "pair_min_distance_m": {f"{a}-{b}": v for (a, b), v in m.pair_min_distance_m.items()},
            "breaches": [{"pair": list(b.pair), "start_s": b.start_s, "end_s": b.end_s, "t_min_s": b.t_min_s,
                          "min_distance_m": b.min_distance_m, "depth_m": b.depth_m} for b in m.breaches],
            "pre_event_breaches": len(m.pre_event_breaches),
            "chain_effect": [{"pair": list(c.pair), "first_s": c.first_s, "min_distance_m": c.min_distance_m}
                             for c in m.chain],
            "approach_retreat": {f"{a}-{b}": v for (a, b), v in m.approach_retreat.items()},
            "control_effort_mps": m.control_effort_mps, "peak_lateral_g": m.peak_lateral_g,
            "peak_lateral_vehicle": m.peak_lateral_vehicle,
            "forecast_pairs": [list(p) for p in m.forecast_pairs], "coordinated": [list(p) for p in m.coordinated],
            "transition_m": {str(k): list(v) for k, v in m.transition_m.items()}, "group_cost_m": m.group_cost_m,
            "infeasible": m.infeasible, "event_t_s": m.event_t_s, "strategy": m.strategy,
            "stages_m": [{str(k): list(v) for k, v in st.items()} for st in m.stages_m] if m.staged else [],
        }
    pf = cmp.scenario.paper
    return {"scenario": cmp.scenario.name, "seed": cmp.seed, "fcfca": m2d(cmp.fcfca[1]),
            "baseline": m2d(cmp.baseline[1]), "reduction_pct": cmp.reduction_pct,
            "paper": {k: v for k, v in vars(pf).items() if v not in (None, {}, "")} | (
                {"transition_m": {str(k): list(v) for k, v in pf.transition_m.items()}} if pf.transition_m else {})}
