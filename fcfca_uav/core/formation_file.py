"""Formation files: one loader that builds validated parameters from TOML text.

The format (``fcfca plan FILE.toml``)::

    [params]
    sigma_m = 176.8            # σ_i of every vehicle (a vehicle may override it)
    k_c = 1.0
    d_s_m = 650.0
    mu_m = 1000.0
    t_c_s = 0.02
    k_qp = 5.7
    lateral_only = true        # transition vectors perpendicular to the heading
    heading_deg = 0.0          # formation heading, 0 = north, clockwise
    corridor_width_m = 6000.0  # optional: full width of the safe corridor
    corridor_center_m = [-500.0, 0.0]   # optional: a point on its centre line
    margin_m = 0.0             # optional: clearance a plan keeps beyond d_s
    assignment = "fixed"       # optional: "free" lets the planner choose who takes which slot
                               # (the one place: the companion refuses [guidance] assignment)

    [[vehicle]]
    id = 1
    position_m = [0.0, 0.0]    # [north, east] in one shared local frame
    target_m = [-1000.0, 0.0]
    sigma_m = 176.8            # optional

Unknown keys and impossible values raise :class:`ParameterError` naming the key
and, where it can be found, the line. Parsing takes text, not a path: reading the
file is the caller's business.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from .errors import ParameterError
from .params import FormationParams
from .tomlkeys import key_lines, loads

PARAM_KEYS = {"sigma_m", "k_c", "d_s_m", "mu_m", "t_c_s", "k_qp", "lateral_only",
              "heading_deg", "corridor_width_m", "corridor_center_m", "margin_m", "assignment"}
REQUIRED_PARAMS = ("sigma_m", "k_c", "d_s_m", "mu_m", "t_c_s", "k_qp")
VEHICLE_KEYS = {"id", "position_m", "target_m", "sigma_m"}


@dataclass(frozen=True)
class Formation:
    """A loaded formation: parameters, vehicle ids, current positions and new targets."""

    params: FormationParams
    ids: tuple[int, ...]
    positions_m: np.ndarray
    targets_m: np.ndarray
    name: str = ""
    assignment: str = "fixed"


def _line_of(text: str, table: str, key: str, index: int = 0) -> int | None:
    """Line (1-based) of ``key =`` inside the ``index``-th ``table`` (``[t]`` or ``[[t]]``)."""
    lines = key_lines(text)
    path = f"{table}[{index}].{key}" if table == "vehicle" else (f"{table}.{key}" if table else key)
    return lines.get(path)


def _header_line(text: str, table: str, index: int = 0) -> int | None:
    lines = key_lines(text)
    return lines.get(f"{table}[{index}]" if table == "vehicle" else table)


def _number(text, table, idx, key, value, label) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(label, f"must be a finite number, got {value!r}", _line_of(text, table, key, idx))
    return float(value)


def _vec2(text, idx, key, value, label) -> tuple[float, float]:
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise ParameterError(label, f"must be [north, east] (two finite numbers), got {value!r}",
                             _line_of(text, "vehicle", key, idx))
    return float(value[0]), float(value[1])


def parse_formation(text: str, source: str = "<formation>") -> Formation:
    """Parse and validate a formation file's text."""
    data = loads(text, source)
    for key in data:
        if key not in ("params", "vehicle", "name"):
            raise ParameterError(key, "unknown top-level key (expected [params], [[vehicle]], name)",
                                 _header_line(text, key) or _line_of(text, "", key))
    params = data.get("params")
    if not isinstance(params, dict):
        raise ParameterError("params", "missing [params] table")
    for key in params:
        if key not in PARAM_KEYS:
            raise ParameterError(f"params.{key}", f"unknown key (known: {', '.join(sorted(PARAM_KEYS))})",
                                 _line_of(text, "params", key))
    for key in REQUIRED_PARAMS:
        if key not in params:
            raise ParameterError(f"params.{key}", "missing", _header_line(text, "params"))
    vehicles = data.get("vehicle")
    if not isinstance(vehicles, list) or len(vehicles) < 2:
        raise ParameterError("vehicle", "need at least two [[vehicle]] entries")
    num = {k: _number(text, "params", 0, k, params[k], f"params.{k}")
           for k in ("sigma_m", "k_c", "d_s_m", "mu_m", "t_c_s", "k_qp")}
    lateral = params.get("lateral_only", True)
    if not isinstance(lateral, bool):
        raise ParameterError("params.lateral_only", "must be true or false", _line_of(text, "params", "lateral_only"))
    heading = _number(text, "params", 0, "heading_deg", params.get("heading_deg", 0.0), "params.heading_deg")
    corridor = None
    if "corridor_width_m" in params:
        corridor = _number(text, "params", 0, "corridor_width_m", params["corridor_width_m"],
                           "params.corridor_width_m")
        if corridor <= 0:
            raise ParameterError("params.corridor_width_m", "must be > 0", _line_of(text, "params", "corridor_width_m"))
    margin = _number(text, "params", 0, "margin_m", params.get("margin_m", 0.0), "params.margin_m")
    assignment = params.get("assignment", "fixed")
    if assignment not in ("fixed", "free"):
        raise ParameterError("params.assignment", f"must be \"fixed\" or \"free\", got {assignment!r}",
                             _line_of(text, "params", "assignment"))
    center = (0.0, 0.0)
    if "corridor_center_m" in params:
        v = params["corridor_center_m"]
        if (not isinstance(v, list) or len(v) != 2
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
            raise ParameterError("params.corridor_center_m", "must be [north, east]",
                                 _line_of(text, "params", "corridor_center_m"))
        center = (float(v[0]), float(v[1]))

    ids, pos, tgt, sig = [], [], [], []
    for i, v in enumerate(vehicles):
        if not isinstance(v, dict):
            raise ParameterError(f"vehicle[{i}]", "must be a table", _header_line(text, "vehicle", i))
        for key in v:
            if key not in VEHICLE_KEYS:
                raise ParameterError(f"vehicle[{i}].{key}", f"unknown key (known: {', '.join(sorted(VEHICLE_KEYS))})",
                                     _line_of(text, "vehicle", key, i))
        for key in ("id", "position_m", "target_m"):
            if key not in v:
                raise ParameterError(f"vehicle[{i}].{key}", "missing", _header_line(text, "vehicle", i))
        vid = v["id"]
        if isinstance(vid, bool) or not isinstance(vid, int) or vid < 0:
            raise ParameterError(f"vehicle[{i}].id", f"must be an integer >= 0, got {vid!r}", _line_of(text, "vehicle", "id", i))
        if vid in ids:
            raise ParameterError(f"vehicle[{i}].id", f"duplicate vehicle id {vid}", _line_of(text, "vehicle", "id", i))
        ids.append(vid)
        pos.append(_vec2(text, i, "position_m", v["position_m"], f"vehicle[{i}].position_m"))
        tgt.append(_vec2(text, i, "target_m", v["target_m"], f"vehicle[{i}].target_m"))
        s = v.get("sigma_m", num["sigma_m"])
        sig.append(_number(text, "vehicle", i, "sigma_m", s, f"vehicle[{i}].sigma_m"))

    try:
        fp = FormationParams(
            sigma_m=tuple(sig), k_c=num["k_c"], d_s_m=num["d_s_m"], mu_m=num["mu_m"],
            t_c_s=num["t_c_s"], k_qp=num["k_qp"], lateral_only=lateral,
            heading_rad=math.radians(heading),
            corridor_m=None if corridor is None else corridor / 2.0, corridor_center_m=center,
            margin_m=margin)
        fp.check_targets(np.array(tgt))
    except ParameterError as exc:
        key = exc.key
        m = re.match(r"vehicle\[(\d+)\]\.(\w+)", key)
        if m and m.group(2) == "sigma_m" and "sigma_m" not in vehicles[int(m.group(1))]:
            # the vehicle took σ from [params]: that is the key to fix
            raise ParameterError("params.sigma_m", exc.reason, _line_of(text, "params", "sigma_m")) from None
        if m:
            line = _line_of(text, "vehicle", m.group(2), int(m.group(1))) or _header_line(text, "vehicle", int(m.group(1)))
            # report the vehicle's id, not only its position in the file
            raise ParameterError(f"{key} (id {ids[int(m.group(1))]})", exc.reason, line) from None
        name = key.split(".")[-1]
        name = "corridor_width_m" if name == "corridor_m" else name
        raise ParameterError(f"params.{name}", exc.reason, _line_of(text, "params", name)) from None
    return Formation(fp, tuple(ids), np.array(pos), np.array(tgt), str(data.get("name", "")), assignment)
