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

import copy
import json
import logging
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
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


#: How many event logs :func:`read_events` remembers what it parsed of (least recently read out).
READ_CACHE_FILES = 64


@dataclass
class _Parsed:
    """What :func:`read_events` parsed of one file: its complete lines up to ``offset``."""
    dev: int
    ino: int
    offset: int = 0
    last_line: bytes = b""             # the last complete line parsed (to see a rewrite)
    events: list = field(default_factory=list)
    bad: int = 0


_parsed: OrderedDict[str, _Parsed] = OrderedDict()
_parsed_lock = threading.Lock()


def read_events(path: str | Path, name: str | None = None) -> tuple[list[EventTuple], int]:
    """Every event of an event log (only ``name``'s when given), and the number of lines
    that do not parse (a line cut short by a crash, or garbage). A last line without
    its newline counts as bad. A missing file has no events.

    An event log only grows (one writer appends lines), and tests poll it while the
    companions fly: each call parses only the complete lines added since the last call
    for the same file (the rest is remembered, for :data:`READ_CACHE_FILES` files; a file
    replaced, cut or rewritten is read again from its start). Measured: six logs of
    50-125 kB parsed in full twice per poll took 357 ms of the interpreter, and a thread
    beside it (the simulator's, in the test process) saw gaps of up to 0.73 s between
    5 ms sleeps (docs/faults.md). The events returned are copies."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        return [], 0
    key = str(path.absolute())
    with _parsed_lock:
        c = _parsed.get(key)
        with path.open("rb") as f:
            if c is not None and (c.dev, c.ino) == (st.st_dev, st.st_ino) and st.st_size >= c.offset:
                f.seek(c.offset - len(c.last_line))
                if f.read(len(c.last_line)) != c.last_line:
                    c = None                                # rewritten in place
            else:
                c = None
            if c is None:
                c = _Parsed(st.st_dev, st.st_ino)
                f.seek(0)
            data = f.read()
        cut = data.rfind(b"\n") + 1
        complete, tail = data[:cut], data[cut:]
        if complete:
            for line in complete[:-1].decode("utf-8", errors="replace").split("\n"):
                try:
                    c.events.append(parse_event(line))
                except (ValueError, KeyError, TypeError):
                    c.bad += 1
            c.offset += len(complete)
            c.last_line = complete[complete.rfind(b"\n", 0, len(complete) - 1) + 1:]
        _parsed[key] = c
        _parsed.move_to_end(key)
        while len(_parsed) > READ_CACHE_FILES:
            _parsed.popitem(last=False)
        out = c.events if name is None else [e for e in c.events if e[1] == name]
        return copy.deepcopy(out), c.bad + (1 if tail else 0)
