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


def test_a_growing_log_reads_the_same_as_a_fresh_parse(tmp_path):
    """read_events parses only what was appended since its last call: the answers are
    those of a full parse at every step (a line still being written, a rewrite, a
    replaced file), and callers get copies."""
    path = tmp_path / "v1.events"
    lines = [format_event(0.1 * k, 1, "formed" if k % 3 else "hold", {"k": k, "s": "é"}) for k in range(30)]

    def fresh():
        text = path.read_text(encoding="utf-8", errors="replace").split("\n")
        bad = 1 if text.pop() else 0
        evs = []
        for ln in text:
            try:
                evs.append(parse_event(ln))
            except ValueError:
                bad += 1
        return evs, bad

    data = ("\n".join(lines[:10]) + "\n").encode()
    path.write_bytes(data)
    assert read_events(path) == fresh() and fresh()[1] == 0
    with open(path, "ab") as f:                      # a line half written, then the rest
        f.write(lines[10].encode()[:15])
    assert read_events(path) == fresh() and read_events(path)[1] == 1
    with open(path, "ab") as f:
        f.write(lines[10].encode()[15:] + b"\ngarbage\n" + ("\n".join(lines[11:20]) + "\n").encode())
    assert read_events(path) == fresh() and read_events(path)[1] == 1
    assert read_events(path, "hold") == ([e for e in fresh()[0] if e[1] == "hold"], 1)
    got, _ = read_events(path, "formed")
    got[0][2]["k"] = -1                              # a copy: the next read is untouched
    assert read_events(path, "formed")[0][0][2]["k"] == 1
    # rewritten in place (same file, other content, longer): read again from the start
    path.write_text("\n".join(lines[5:25]) + "\n", encoding="utf-8")
    assert read_events(path) == fresh()
    # replaced by a shorter file
    path.unlink()
    path.write_text(lines[0] + "\n", encoding="utf-8")
    assert read_events(path) == fresh() == ([parse_event(lines[0])], 0)
