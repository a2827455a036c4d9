"""The one builder of the guidance configuration (:class:`~fcfca_uav.core.guidance.GuidanceConfig`).

The companion daemon, the in-process runner (:mod:`fcfca_lab.scenario.runner`) and the
full stack (:mod:`fcfca_lab.scenario.fullstack`) all fly the configuration
:meth:`GuidanceSettings.build` makes from:

* the formation's parameters (``params``),
* the per-vehicle limits (speeds m/s over ground, accelerations m/s²),
* the cruise velocity [north, east] m/s,
* the guidance knobs of :class:`GuidanceSettings`: a scenario's and a formation
  file's ``[guidance]`` table (the same keys in both), and the algorithm.

So that the full stack flies what the in-process run flies, the full stack writes the
scenario's settings into the companion's formation file (:meth:`toml_lines`) and the
companion reads them back with :meth:`from_table` (tests/scenario/test_same_guidance.py
checks every shipped scenario). The defaults are :class:`GuidanceConfig`'s own.

One spelling of the slot assignment: it belongs to the formation, with its
parameters -- ``[params] assignment`` in a formation file (``[formation]
assignment`` in a scenario, whose ``[formation]`` table holds the same keys). A
``[guidance] assignment`` is refused with that key named; the loaders set
:attr:`GuidanceSettings.assignment` from the parameters' table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from fcfca_uav.core.errors import ParameterError
from fcfca_uav.core.guidance import (Algorithm, Assignment, Avoidance, CheckMode, GuidanceConfig, Scaling,
                                    SolverKind)
from fcfca_uav.core.params import FormationParams

_D = {f.name: f.default for f in fields(GuidanceConfig)}

#: The ``[guidance]`` keys and their enums (None: a number or a bool).
_ENUMS = {"scaling": Scaling, "mode": CheckMode, "solver": SolverKind, "avoidance": Avoidance,
          "assignment": Assignment}

#: Settings that are not ``[guidance]`` keys: where they are set instead.
NOT_GUIDANCE_KEYS = {"assignment": "params.assignment (the formation's parameters; formation.assignment in a "
                                   "scenario)"}


@dataclass(frozen=True)
class GuidanceSettings:
    """The guidance knobs besides the parameters and the vehicles' limits."""

    algorithm: Algorithm = _D["algorithm"]
    scaling: Scaling = _D["scaling"]
    mode: CheckMode = _D["mode"]
    solver: SolverKind = _D["solver"]
    separation_gain: float = _D["separation_gain"]
    creep_periods: float = _D["creep_periods"]
    early_restoration: bool = _D["early_restoration"]
    avoidance: Avoidance = _D["avoidance"]
    track_gain_per_s: float | None = _D["track_gain_per_s"]
    assignment: Assignment = _D["assignment"]

    def build(self, params: FormationParams, *, max_speed_mps, min_speed_mps, max_accel_mps2,
              ref_velocity_mps: tuple[float, float]) -> GuidanceConfig:
        """The guidance configuration (reference anchored at the origin at t = 0)."""
        return GuidanceConfig(
            params, max_speed_mps=tuple(max_speed_mps), min_speed_mps=tuple(min_speed_mps),
            max_accel_mps2=tuple(max_accel_mps2), ref_velocity_mps=tuple(ref_velocity_mps),
            ref_origin_m=(0.0, 0.0), ref_t_s=0.0, algorithm=self.algorithm, scaling=self.scaling, mode=self.mode,
            solver=self.solver, separation_gain=self.separation_gain, creep_periods=self.creep_periods,
            early_restoration=self.early_restoration, avoidance=self.avoidance,
            track_gain_per_s=self.track_gain_per_s, assignment=self.assignment)

    @classmethod
    def from_table(cls, table: dict, algorithm: Algorithm = _D["algorithm"], where: str = "guidance"
                   ) -> GuidanceSettings:
        """The settings of a ``[guidance]`` table; :class:`ParameterError` names a bad or
        unknown key (``where.key``)."""
        if not isinstance(table, dict):
            raise ParameterError(where, "must be a table")
        known = sorted(f.name for f in fields(cls) if f.name != "algorithm" and f.name not in NOT_GUIDANCE_KEYS)
        vals: dict = {"algorithm": Algorithm(algorithm)}
        for k, v in table.items():
            key = f"{where}.{k}"
            if k in NOT_GUIDANCE_KEYS:
                raise ParameterError(key, f"not a [{where}] key: set it as {NOT_GUIDANCE_KEYS[k]}")
            if k not in known:
                raise ParameterError(key, f"unknown key (known: {', '.join(known)})")
            if k in _ENUMS:
                try:
                    vals[k] = _ENUMS[k](v)
                except ValueError:
                    raise ParameterError(key, f"must be one of {', '.join(e.value for e in _ENUMS[k])}, "
                                              f"got {v!r}") from None
            elif k == "early_restoration":
                if not isinstance(v, bool):
                    raise ParameterError(key, f"must be true or false, got {v!r}")
                vals[k] = v
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                    raise ParameterError(key, f"must be a finite number >= 0, got {v!r}")
                vals[k] = float(v)
        return cls(**vals)

    def toml_lines(self) -> list[str]:
        """The ``[guidance]`` table that :meth:`from_table` reads back as these settings."""
        out = ["[guidance]"]
        for f in fields(self):
            if f.name == "algorithm" or f.name in NOT_GUIDANCE_KEYS:
                continue
            v = getattr(self, f.name)
            if v is None:
                continue
            if isinstance(v, bool):
                out.append(f"{f.name} = {'true' if v else 'false'}")
            elif f.name in _ENUMS:
                out.append(f'{f.name} = "{v.value}"')
            else:
                out.append(f"{f.name} = {float(v)!r}")
        return out
