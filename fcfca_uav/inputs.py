"""Careless input, refused the same way by every command.

* :func:`read_text` is the one function every loader reads a text file with
  (formation files, scenario files, companion configurations, the ground station's
  ``--formation`` and ``command FORMATION.toml``). A file that cannot be read, that
  is binary (a NUL byte: a tlog, an image, a compiled file given by mistake) or that is
  not UTF-8 raises :class:`InputFileError` naming the file and, for bad text, the
  offset of the first bad byte. TOML is UTF-8 by definition, so nothing else is guessed.
* The ``argparse`` types below validate every number a command line takes: finite
  (``nan`` and ``inf`` are refused), in range, with the option named in argparse's own
  message and exit status 2 (``fcfca-sitl: error: argument --speedup: must be > 0,
  got -1``). The CLIs of the project share them.
* :func:`exit_on_interrupt` gives every long command one answer to Ctrl-C and SIGTERM:
  a :class:`KeyboardInterrupt` in the main thread (SIGTERM is turned into one), so the
  command's ``finally`` blocks stop its workers and children; then exit status 130
  (SIGINT) or 143 (SIGTERM), one line on stderr and no traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from pathlib import Path

from .core.errors import ParameterError

__all__ = ["InputFileError", "read_text", "finite_float", "positive_float", "nonneg_float", "probability",
           "int_range", "port", "count", "Interrupted", "exit_on_interrupt", "EXIT_SIGINT", "EXIT_SIGTERM"]

EXIT_SIGINT = 128 + signal.SIGINT    # 130, as a shell reports a command stopped by Ctrl-C
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143
EXIT_SIGPIPE = 128 + signal.SIGPIPE  # 141, as a C tool killed by SIGPIPE (`... | head`)


class InputFileError(ParameterError):
    """A file that cannot be used as text; ``key`` is the file (or the option that named it)."""

    def __init__(self, path: str | Path, reason: str, option: str | None = None) -> None:
        self.path = str(path)
        super().__init__(f"{option} {path}" if option else str(path), reason)


def read_text(path: str | Path, option: str | None = None) -> str:
    """The UTF-8 text of ``path``; :class:`InputFileError` (naming the file, and
    ``option`` when given) if it cannot be read, is binary or is not UTF-8."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except IsADirectoryError:
        raise InputFileError(p, "is a directory, not a file", option) from None
    except OSError as exc:
        raise InputFileError(p, f"cannot read: {exc.strerror or exc}", option) from None
    nul = data.find(b"\x00")
    if nul >= 0:
        raise InputFileError(p, f"is a binary file (a NUL byte at offset {nul}), not UTF-8 text", option)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(p, f"is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})",
                             option) from None
    return text[1:] if text.startswith("\ufeff") else text    # a byte-order mark is not content


# --- argparse types: argparse reports ArgumentTypeError as "argument --x: <message>", exit 2


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


def finite_float(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                 hi_open: bool = False):
    """An argparse type: a finite float in [lo, hi] (``lo_open``/``hi_open``: exclusive)."""

    def parse(text: str) -> float:
        v = _float(text)
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '>='} {lo:g}, got {text}")
        if hi is not None and (v > hi or (hi_open and v == hi)):
            raise argparse.ArgumentTypeError(f"must be {'<' if hi_open else '<='} {hi:g}, got {text}")
        return v

    parse.__name__ = "number"       # argparse names the type in "invalid number value"
    return parse


def positive_float(hi: float | None = None):
    """A finite float > 0 (and <= ``hi``)."""
    return finite_float(0.0, hi, lo_open=True)


def nonneg_float(hi: float | None = None):
    """A finite float >= 0 (and <= ``hi``)."""
    return finite_float(0.0, hi)


#: a probability of loss: [0, 1)
probability = finite_float(0.0, 1.0, hi_open=True)


def int_range(lo: int | None = None, hi: int | None = None):
    """An argparse type: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            v = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if lo is not None and v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi}, got {v}")
        return v

    parse.__name__ = "integer"
    return parse


#: a UDP port to listen on or send to
port = int_range(1, 65535)
#: a count of things (vehicles, runs, workers)
count = int_range(1)


class Interrupted(KeyboardInterrupt):
    """SIGTERM, delivered as a KeyboardInterrupt so every ``finally`` runs."""


def _on_sigterm(signum, frame):
    raise Interrupted()


def exit_on_interrupt(main, prog: str):
    """Wrap a CLI ``main(argv) -> int``: SIGTERM raises :class:`Interrupted` in the main
    thread; a KeyboardInterrupt that reaches the top prints one line and returns
    130 (143 for SIGTERM). A reader that closed its end of stdout (``fcfca plan --json |
    head``) ends the command quietly with 141, as a C tool killed by SIGPIPE: stdout is
    pointed at /dev/null first, so that the interpreter's last flush does not raise a
    second time (the recipe of Python's ``signal`` documentation); never the codes the
    commands give their own meaning (0 ok, 1 no safe plan, 2 bad input).
    ``main``'s own cleanup runs on the way up."""

    def wrapped(argv: list[str] | None = None) -> int:
        old = None
        try:
            old = signal.signal(signal.SIGTERM, _on_sigterm)
        except ValueError:         # not the main thread (a test calling main directly)
            pass
        try:
            return main(argv)
        except Interrupted:
            print(f"{prog}: stopped (SIGTERM)", file=sys.stderr, flush=True)
            return EXIT_SIGTERM
        except KeyboardInterrupt:
            print(f"{prog}: interrupted", file=sys.stderr, flush=True)
            return EXIT_SIGINT
        except BrokenPipeError:
            try:
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, sys.stdout.fileno())
            except (OSError, ValueError):     # no real stdout (a test's capture)
                pass
            return EXIT_SIGPIPE
        finally:
            if old is not None:
                try:
                    signal.signal(signal.SIGTERM, old)
                except ValueError:
                    pass

    wrapped.__wrapped__ = main
    wrapped.__doc__ = main.__doc__
    return wrapped
