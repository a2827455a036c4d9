"""Fixtures shared by every test folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    """The project's reference flight logs: ``$FCFCA_SHARED_DATA`` or ``../shared/data``
    beside the checkout (where CI puts them)."""
    env = os.environ.get("FCFCA_SHARED_DATA")
    candidates = [Path(env)] if env else []
    candidates += [ROOT.parent / "shared" / "data", Path("/work/shared/data")]
    for c in candidates:
        if (c / "arducopter-swap-straight.tlog").is_file():
            return c
    raise FileNotFoundError(
        "reference logs not found: set FCFCA_SHARED_DATA or put shared/data beside the checkout "
        f"(looked in {', '.join(map(str, candidates))})")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    return shared_data_dir()


def pytest_addoption(parser) -> None:
    parser.addoption("--cpu-hog", action="store_true", default=False,
                     help="run the whole session with one busy process per core (the machine starved on "
                          "purpose: every wait must be in simulated time or scaled to the achieved speed)")


@pytest.fixture(scope="session", autouse=True)
def _cpu_hog(request):
    """``--cpu-hog``: one busy process per core for the whole session, always stopped."""
    if not request.config.getoption("--cpu-hog"):
        yield None
        return
    import subprocess
    import sys
    procs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait(5)
