"""Shared pieces of the fuzz targets in ``tests/fuzz``.

* :func:`fuzz_settings` -- hypothesis settings bounded by an example count *and* a
  per-example deadline; ``FCFCA_FUZZ_EXAMPLES`` raises the count for long local runs
  (``FCFCA_FUZZ_EXAMPLES=20000 .venv/bin/python -m pytest tests/fuzz -q``).
* TOML mutation strategies built from the real shipped files (:func:`toml_mutants`):
  keys deleted, renamed, values replaced by wrong types / NaN / inf / huge / negative /
  empty, tables duplicated, bytes spliced in.
* :func:`load_or_named_error` -- the loader property: a valid object, or the project's
  ParameterError (ConfigError is one) whose key names what is wrong; nothing else.
* MAVLink packet mutations: truncation, bit flips, splices (:func:`mutate_packet`).
"""

from __future__ import annotations

import math
import os
import re
from datetime import timedelta
from pathlib import Path
from typing import Callable

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from fcfca_uav.core import ParameterError

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"


def examples(default: int) -> int:
    """``default``, or ``$FCFCA_FUZZ_EXAMPLES`` when it is set (long local runs)."""
    env = os.environ.get("FCFCA_FUZZ_EXAMPLES")
    if not env:
        return default
    try:
        n = int(env)
    except ValueError:
        raise ValueError(f"FCFCA_FUZZ_EXAMPLES must be an integer, got {env!r}") from None
    if n < 1:
        raise ValueError(f"FCFCA_FUZZ_EXAMPLES must be >= 1, got {n}")
    return n


#: hypothesis's per-example deadline is wall time: on a loaded machine (a CPU hog, other
#: test jobs) one example took 5.3 s that takes 13 ms idle. The wall deadline is only a
#: net against a hang; how long an input may take is bounded in CPU time
#: (:func:`cpu_bounded`), which other processes' load does not stretch.
HANG_NET_S = 60.0


def fuzz_settings(default_examples: int, deadline_ms: float = 2000.0) -> settings:
    """Bounded by example count and a per-example deadline of ``deadline_ms`` or
    :data:`HANG_NET_S`, whichever is longer (wall time: a net against a hang, not a
    measurement; see :func:`cpu_bounded`).

    The database is off: a long local run must not leave examples behind that change
    what the quick run in CI tries; a failure prints its reproducing @example.
    """
    return settings(max_examples=examples(default_examples),
                    deadline=timedelta(milliseconds=max(deadline_ms, HANG_NET_S * 1e3)),
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                           HealthCheck.data_too_large],
                    database=None, derandomize=False)


class cpu_bounded:
    """``with cpu_bounded(limit_s, what):`` -- the block used at most ``limit_s`` of this
    process's CPU time (``time.process_time``), else AssertionError naming ``what``.
    Each input's bounded handling is a property of the code; CPU time measures it on a
    loaded machine, where wall time measures the machine."""

    def __init__(self, limit_s: float, what: str) -> None:
        self.limit_s, self.what = float(limit_s), what

    def __enter__(self):
        import time

        self._t0 = time.process_time()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        import time

        used = time.process_time() - self._t0
        if exc_type is None:
            assert used <= self.limit_s, f"{self.what} took {used:.2f} s of CPU (bound {self.limit_s:g} s)"


# ---------------------------------------------------------------------- loaders


def load_or_named_error(parse: Callable[[str], object], text: str, check: Callable[[object], None],
                        error: type[ParameterError] = ParameterError) -> str | None:
    """Run ``parse(text)``: either ``check(result)`` passes, or an ``error`` (a
    ParameterError) with a non-empty key and reason is raised (returned as its
    message). Any other exception propagates and fails the fuzz target."""
    try:
        out = parse(text)
    except ParameterError as exc:
        assert isinstance(exc, error), f"expected {error.__name__}, got {type(exc).__name__}: {exc}"
        assert isinstance(exc.key, str) and exc.key.strip(), f"error without a key: {exc!r}"
        assert isinstance(exc.reason, str) and exc.reason.strip(), f"error without a reason: {exc!r}"
        assert str(exc).startswith(exc.key), str(exc)
        return str(exc)
    check(out)
    return None


def shipped(pattern: str) -> list[str]:
    """The text of the shipped files matching ``pattern`` under scenarios/."""
    files = sorted(SCENARIOS.glob(pattern))
    assert files, f"no shipped files match scenarios/{pattern}"
    return [f.read_text() for f in files]


#: TOML renderings of hostile values: wrong types, NaN, inf, huge, negative, empty.
HOSTILE_VALUES = (
    "nan", "-nan", "inf", "-inf", "1e308", "-1e308", "1e999", "0", "-1", "-0.0", "1e-320",
    "9223372036854775807", "-9223372036854775808", "4294967296", "256", "65536",
    '""', '"x"', '"fcfca"', "true", "false", "[]", "[[]]", "[1]", "[1, 2, 3]", '["a", "b"]',
    "[nan, nan]", "[inf, 0]", "[1e308, -1e308]", "{}", "{ a = 1 }", "1979-05-27T07:32:00Z",
)

_KEY_LINE = re.compile(r"^(\s*)([A-Za-z0-9_\-\"]+)(\s*=\s*)(.*)$")
_HEADER = re.compile(r"^\s*\[\[?[^\]]+\]\]?")


def _key_line_numbers(lines: list[str]) -> list[int]:
    return [i for i, ln in enumerate(lines) if _KEY_LINE.match(ln) and not ln.lstrip().startswith("#")]


def _tables(lines: list[str]) -> list[tuple[int, int]]:
    """(start, end) line ranges of every table / array-of-tables block."""
    heads = [i for i, ln in enumerate(lines) if _HEADER.match(ln)]
    return [(h, heads[k + 1] if k + 1 < len(heads) else len(lines)) for k, h in enumerate(heads)]


@st.composite
def toml_mutants(draw, sources: list[str], max_edits: int = 3) -> str:
    """A shipped TOML text with 1..max_edits structural edits."""
    text = draw(st.sampled_from(sources))
    lines = text.splitlines()
    for _ in range(draw(st.integers(1, max_edits))):
        keyed = _key_line_numbers(lines)
        tables = _tables(lines)
        op = draw(st.sampled_from(("value", "value", "value", "delete", "rename", "dup_table",
                                   "dup_key", "drop_table", "splice")))
        if op in ("value", "delete", "rename", "dup_key") and keyed:
            i = draw(st.sampled_from(keyed))
            m = _KEY_LINE.match(lines[i])
            indent, key, eq, _ = m.groups()
            if op == "value":
                val = draw(st.one_of(st.sampled_from(HOSTILE_VALUES),
                                     st.floats(allow_nan=True, allow_infinity=True).map(_toml_float),
                                     st.integers(-2**70, 2**70).map(str)))
                lines[i] = f"{indent}{key}{eq}{val}"
            elif op == "delete":
                del lines[i]
            elif op == "rename":
                new = draw(st.sampled_from((key + "_x", key.upper(), "unknown_key", key[:-1] or "k", '"' + key + '"')))
                lines[i] = f"{indent}{new}{eq}{m.group(4)}"
            else:
                lines.insert(i, lines[i])
        elif op == "dup_table" and tables:
            a, b = draw(st.sampled_from(tables))
            where = draw(st.integers(0, len(lines)))
            lines[where:where] = lines[a:b]
        elif op == "drop_table" and tables:
            a, b = draw(st.sampled_from(tables))
            del lines[a:b]
        elif op == "splice":
            joined = "\n".join(lines)
            at = draw(st.integers(0, len(joined)))
            junk = draw(st.text(alphabet=st.sampled_from('[]{}=",.#\n\t 0123456789aeinf-+_\\\x00é'), max_size=6))
            lines = (joined[:at] + junk + joined[at + draw(st.integers(0, 4)):]).splitlines()
    return "\n".join(lines) + "\n"


def _toml_float(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


# ---------------------------------------------------------------------- packets


@st.composite
def mutate_packet(draw, packet: bytes) -> bytes:
    """``packet`` truncated, bit-flipped, with bytes spliced in, or duplicated."""
    op = draw(st.sampled_from(("truncate", "flip", "flip", "splice", "double", "extend")))
    b = bytearray(packet)
    if op == "truncate":
        return bytes(b[:draw(st.integers(0, max(0, len(b) - 1)))])
    if op == "flip":
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(b)
    if op == "splice":
        at = draw(st.integers(0, len(b)))
        return bytes(b[:at]) + draw(st.binary(min_size=1, max_size=8)) + bytes(b[at:])
    if op == "double":
        return bytes(b) + bytes(b)
    return bytes(b) + draw(st.binary(min_size=1, max_size=16))


# ---------------------------------------------------------------------- messages

_INT_RANGES = {"uint8_t": (0, 2**8 - 1), "int8_t": (-2**7, 2**7 - 1), "uint16_t": (0, 2**16 - 1),
               "int16_t": (-2**15, 2**15 - 1), "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1),
               "uint64_t": (0, 2**64 - 1), "int64_t": (-2**63, 2**63 - 1)}
#: float32 values that break arithmetic: NaN, infinities, the extremes, denormals, zeros.
HOSTILE_FLOATS = (float("nan"), float("inf"), -float("inf"), 3.4028234663852886e38, -3.4028234663852886e38,
                  1e-45, -0.0, 0.0, 1e20, -1e20)


def int_field(lo: int, hi: int, plausible: tuple[int, ...] = ()) -> st.SearchStrategy[int]:
    """Any value of the wire type, biased to its bounds and to ``plausible`` ones."""
    edges = tuple(sorted({lo, hi, lo + 1, hi - 1, 0 if lo <= 0 <= hi else lo} | set(plausible)))
    return st.one_of(st.sampled_from(edges), st.integers(lo, hi))


def float_field(plausible: tuple[float, ...] = ()) -> st.SearchStrategy[float]:
    """Any float32 (NaN, inf, huge, denormal...), biased to hostile and ``plausible`` ones."""
    return st.one_of(st.sampled_from(HOSTILE_FLOATS + tuple(plausible)), st.floats(width=32),
                     st.floats(-1e4, 1e4, width=32))


@st.composite
def message_fields(draw, name: str, hints: dict | None = None) -> dict:
    """Every field of message ``name`` (MAVLink 2 layout from the dialect), each drawn
    from its wire type's whole range; ``hints`` maps a field to a strategy that replaces
    it (plausible values: the formation's vehicle ids, a position near the origin)."""
    from fcfca_uav.mavlink.codec import message_class
    cls = message_class(name)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    hints = hints or {}
    out = {}
    for f, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths.get(f, 0)
        if f in hints:
            one = hints[f]
        elif ftype == "char":
            out[f] = draw(st.binary(max_size=n or 1))
            continue
        elif ftype in ("float", "double"):
            one = float_field()
        else:
            one = int_field(*_INT_RANGES[ftype])
        out[f] = draw(st.lists(one, min_size=n, max_size=n)) if n else draw(one)
    return out
