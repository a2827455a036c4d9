"""The event log: what the writer writes, the one reader reads back."""

from __future__ import annotations

import io

import numpy as np

from fcfca_uav.companion.engage import Engage
from fcfca_uav.companion.eventlog import EventLog, format_event, parse_event, read_events


def test_written_events_read_back(tmp_path):
    path = tmp_path / "v3.events"
    log = EventLog(open(path, "w", encoding="utf-8"), 3)
    log.write(12.3456, "engage", frm=Engage.WAITING, to="warmup")
    log.write(13.0, "plan_announced", deltas_m=np.array([[0.0, 1.23456], [np.float64(2.0), 0.0]]), epoch=np.int64(4))
    log.close()
    events, bad = read_events(path)
    assert bad == 0
    assert events == [(12.346, "engage", {"frm": "waiting", "to": "warmup"}),
                      (13.0, "plan_announced", {"deltas_m": [[0.0, 1.235], [2.0, 0.0]], "epoch": 4})]
    assert read_events(path, "engage")[0] == events[:1]


def test_cut_and_garbage_lines_are_counted_not_read(tmp_path):
    path = tmp_path / "v0.events"
    good = format_event(1.0, 0, "formed", {"epoch": 1})
    path.write_text(good + "\n" + "garbage\n" + '{"t_s": 2}\n' + good[:20])     # a crash cut the last line
    events, bad = read_events(path)
    assert [e[1] for e in events] == ["formed"] and bad == 3
    assert read_events(tmp_path / "missing.events") == ([], 0)


def test_one_line_per_event_even_with_newlines_in_details():
    f = io.StringIO()
    EventLog(f, 1).write(0.5, "autopilot_text", text="two\nlines")
    (line,) = f.getvalue().splitlines()
    assert parse_event(line) == (0.5, "autopilot_text", {"text": "two\nlines"})
