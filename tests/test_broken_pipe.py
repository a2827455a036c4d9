"""A reader that stops early (``fcfca plan --json FILE | head``) ends the command
quietly with 141 (128 + SIGPIPE), never with a BrokenPipeError traceback and never
with a code the command gives its own meaning (1: no safe plan). ``fcfca`` and
``fcfca-gcs`` both end through :func:`fcfca_uav.inputs.exit_on_interrupt`."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
from pathlib import Path

from fcfca_uav.inputs import EXIT_SIGPIPE, exit_on_interrupt

ROOT = Path(__file__).resolve().parents[1]
F_SETPIPE_SZ = 1031


def test_fcfca_plan_into_a_reader_that_goes_away_ends_quietly_with_141():
    r, w = os.pipe()
    # one page of pipe: the 4.7 kB plan cannot all be written before the reader goes
    fcntl.fcntl(w, F_SETPIPE_SZ, 4096)
    p = subprocess.Popen([sys.executable, "-m", "fcfca_lab.cli", "plan", "--json",
                          "scenarios/formations/grid_rotation_180.toml"], cwd=ROOT, stdout=w,
                         stderr=subprocess.PIPE)
    os.close(w)
    with os.fdopen(r, "rb") as reader:
        first = reader.read(8)          # `head -c 8`
    err = p.stderr.read().decode()
    rc = p.wait(timeout=120)
    assert first.startswith(b"{"), first
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert rc == EXIT_SIGPIPE == 141, (rc, err)


def test_the_wrapper_maps_a_broken_pipe_to_141_and_nothing_else():
    def main(argv):
        raise BrokenPipeError(32, "Broken pipe")

    assert exit_on_interrupt(main, "x")([]) == 141
    assert exit_on_interrupt(lambda argv: 1, "x")([]) == 1
