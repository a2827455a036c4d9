"""The companion's event log: JSON lines, one writer and one reader.

Each line is one JSON object::

    {"t_s": 1234.567, "id": 2, "event": "plan_started", "details": {"epoch": 1, ...}}

``t_s`` is formation time (seconds), ``id`` the formation vehicle id, ``event`` the
name, ``details`` what the core said (numpy arrays rounded to mm as lists). The
daemon writes it (:class:`EventLog`); the full stack, the fault matrix and the tests
read it with :func:`read_events`, the one reader. A line is flushed as it is written,
so a killed companion leaves at most its last line cut short (counted as bad).
"""

from __future__ import annotations

import json
import logging
from enum import Enum
from pathlib import Path
from typing import TextIO

import numpy as np

log = logging.getLogger("fcfca_uav.companion")

#: One event as read back: (formation time s, name, details).
EventTuple = tuple[float, str, dict]


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return np.round(o, 3).tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Enum):
        return o.value
    return str(o)


def format_event(t_s: float, vehicle_id: int, event: str, details: dict) -> str:
    """The line (without its newline) of one event."""
    return json.dumps({"t_s": round(float(t_s), 3), "id": vehicle_id, "event": event, "details": details},
                      default=_jsonable)


def parse_event(line: str) -> EventTuple:
    """One line back as (t_s, event, details); ValueError when it is not an event line."""
    o = json.loads(line)
    if not isinstance(o, dict) or not isinstance(o.get("event"), str) or not isinstance(o.get("details"), dict):
        raise ValueError(f"not an event line: {line[:80]!r}")
    return float(o["t_s"]), o["event"], o["details"]


class EventLog:
    """Writes one JSON line per event to ``f`` (None: only to the logger)."""

    def __init__(self, f: TextIO | None, vehicle_id: int) -> None:
        self._f = f
        self.vehicle_id = vehicle_id

    def write(self, _t_s: float, _event: str, /, **details) -> None:
        line = format_event(_t_s, self.vehicle_id, _event, details)
        log.info(line)
        if self._f is not None:
            self._f.write(line + "\n")
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


def read_events(path: str | Path, name: str | None = None) -> tuple[list[EventTuple], int]:
    """Every event of an event log (only ``name``'s when given), and the number of lines
    that do not parse (a line cut short by a crash, or garbage). A last line without
    its newline counts as bad. A missing file has no events."""
    path = Path(path)
    if not path.exists():
        return [], 0
    text = path.read_text(encoding="utf-8", errors="replace")
    out, bad = [], 0
    lines = text.split("\n")
    if lines.pop():                       # "" when the file ends with a newline
        bad += 1
    for line in lines:
        try:
            ev = parse_event(line)
        except (ValueError, KeyError, TypeError):
            bad += 1
            continue
        if name is None or ev[1] == name:
            out.append(ev)
    return out, bad
