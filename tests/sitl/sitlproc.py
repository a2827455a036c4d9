"""A ``fcfca-sitl`` process for tests: its stdout read in a thread, its environment."""

from __future__ import annotations

import os
import queue
import re
import subprocess
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


class Lines:
    """Reads a process's stdout in a thread, so the test can wait for a line with a timeout."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.q: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, args=(proc,), daemon=True).start()

    def _pump(self, proc) -> None:
        for line in proc.stdout:
            self.q.put(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match:
        rx = re.compile(pattern)
        for line in self.seen:
            if (m := rx.search(line)):
                return m
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            try:
                line = self.q.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            if (m := rx.search(line)):
                return m
        raise AssertionError(f"no line matching {pattern!r} within {timeout_s} s; got:\n"
                             + "\n".join(self.seen[-30:]))


def sitl_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env
