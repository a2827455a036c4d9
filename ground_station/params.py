"""FCFCA parameters the station uses for forecasts, plots and alerts.

Either a formation file (``--formation FILE.toml``, the ``fcfca plan`` format) whose
``[params]`` apply to every vehicle of the log or the live view (per-vehicle σ is
taken from the file when the file's vehicle ids are the vehicles' sysids), or the
defaults of :class:`StationParams`: the paper's outfield experiment (d_s = 26 m,
σ_i = 5 m, k_c = 1, μ = 60 m, t_c = 0.02 s, k_qp = 0.4 /s), which is also
``scenarios/formations/outfield_swap.toml`` and the geometry of the shared logs.

A companion's FORMATION.toml is accepted too: its ``[companion] plan_margin_m`` (the
clearance beyond d_s its plans keep) is used, so that a re-run plans as it did.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass

from fcfca_uav.core import FormationParams, ParameterError
from fcfca_uav.core.formation_file import Formation, parse_formation

__all__ = ["StationParams", "load_station_params", "load_formation"]

_CORE_TOP = ("name", "params", "vehicle")
_CORE_VEHICLE = ("id", "position_m", "target_m", "sigma_m")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ParameterError("formation", f"unsupported value {v!r}")


def load_formation(text: str, source: str) -> Formation:
    """A formation file, core format or the companion's (its ``[origin]``,
    ``[companion]``, ``[network]`` tables and per-vehicle companion keys are the
    companion's business and are left out here). Validated by the core loader;
    errors name the key (and the line, for files in the core format)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(source, f"not valid TOML: {exc}") from None
    extra = [k for k in data if k not in _CORE_TOP]
    if not extra and all(set(v) <= set(_CORE_VEHICLE) for v in data.get("vehicle", []) if isinstance(v, dict)):
        return parse_formation(text, source)
    lines = []
    if "name" in data:
        lines.append(f"name = {_toml_value(data['name'])}")
    if isinstance(data.get("params"), dict):
        lines.append("[params]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in data["params"].items()]
    for v in data.get("vehicle", []) if isinstance(data.get("vehicle"), list) else []:
        lines.append("[[vehicle]]")
        if isinstance(v, dict):
            lines += [f"{k} = {_toml_value(x)}" for k, x in v.items() if k in _CORE_VEHICLE]
    try:
        return parse_formation("\n".join(lines) + "\n", source)
    except ParameterError as exc:  # line numbers would be of the rewritten text: leave them out
        raise ParameterError(exc.key, exc.reason) from None


@dataclass(frozen=True)
class StationParams:
    d_s_m: float = 26.0
    sigma_m: float = 5.0
    k_c: float = 1.0
    mu_m: float = 60.0
    t_c_s: float = 0.02
    k_qp: float = 0.4
    lateral_only: bool = True
    heading_rad: float = 0.0
    margin_m: float = 0.0
    per_vehicle_sigma_m: tuple[tuple[int, float], ...] = ()
    formation: Formation | None = None

    def __post_init__(self) -> None:
        # validated once here with two vehicles, so a bad value fails at start-up
        self.for_vehicles([1, 2])

    def for_vehicles(self, sysids: list[int]) -> FormationParams:
        """FormationParams for these vehicles (in this order)."""
        if len(sysids) < 2:
            raise ParameterError("vehicle", f"a formation needs at least 2 vehicles, got {len(sysids)}")
        sig = dict(self.per_vehicle_sigma_m)
        return FormationParams(sigma_m=tuple(sig.get(s, self.sigma_m) for s in sysids), k_c=self.k_c,
                               d_s_m=self.d_s_m, mu_m=self.mu_m, t_c_s=self.t_c_s, k_qp=self.k_qp,
                               lateral_only=self.lateral_only, heading_rad=self.heading_rad,
                               margin_m=self.margin_m)

    def formed_radius_m(self, a: int, b: int) -> float:
        """k_c σ_ab for vehicles a and b (σ_ab² = σ_a² + σ_b², eq. 1)."""
        sig = dict(self.per_vehicle_sigma_m)
        sa, sb = sig.get(a, self.sigma_m), sig.get(b, self.sigma_m)
        return self.k_c * (sa * sa + sb * sb) ** 0.5


def load_station_params(text: str, source: str) -> StationParams:
    """Parameters from a formation file's text; errors name the key and line."""
    form = load_formation(text, source)
    p = form.params
    # a companion's file plans with its [companion] plan_margin_m: re-plan with the same
    try:
        margin = tomllib.loads(text).get("companion", {}).get("plan_margin_m", p.margin_m)
    except tomllib.TOMLDecodeError:  # cannot happen: load_formation parsed it
        margin = p.margin_m
    if isinstance(margin, bool) or not isinstance(margin, (int, float)):
        raise ParameterError("companion.plan_margin_m", f"must be a number, got {margin!r}")
    d_s = p.d_s_ij_m
    n = p.n
    off = [float(d_s[i, j]) for i in range(n) for j in range(n) if i != j]
    if max(off) - min(off) > 1e-9:
        raise ParameterError("params.d_s_m", "the station uses one d_s for every pair; the file has several")
    return StationParams(d_s_m=off[0], sigma_m=float(p.sigma_m[0]), k_c=p.k_c, mu_m=p.mu_m,
                         t_c_s=p.t_c_s, k_qp=p.k_qp, lateral_only=p.lateral_only,
                         heading_rad=p.heading_rad, margin_m=float(margin),
                         per_vehicle_sigma_m=tuple(zip(form.ids, (float(s) for s in p.sigma_m))),
                         formation=form)
