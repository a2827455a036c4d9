"""Helpers for the web-page tests: a ``fcfca-gcs serve`` process and Debian's Chromium
driven by Playwright (its driver ships in the wheel; no browser is downloaded: the
tests launch ``/usr/bin/chromium``)."""

from __future__ import annotations

import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def need_chromium() -> None:
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: `make system-deps` installs Debian's chromium "
                    f"(apt-get install -y chromium)")


class Serve:
    """``fcfca-gcs serve ...`` on an OS-chosen port; ``url`` is the address it printed."""

    def __init__(self, args: list[str], timeout_s: float = 60.0) -> None:
        self.proc = subprocess.Popen([str(BIN / "fcfca-gcs"), "serve", "--port", "0", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        self.out: list[str] = []
        threading.Thread(target=self._read, args=(self.proc.stdout, self.lines.put), daemon=True).start()
        threading.Thread(target=self._read, args=(self.proc.stderr, self.stderr.append), daemon=True).start()
        end = time.monotonic() + timeout_s
        self.url = None
        while time.monotonic() < end and self.url is None:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            self.out.append(line)
            if "open http" in line:
                self.url = line.split("open ", 1)[1].strip()
        if self.url is None:
            self.close()
            raise AssertionError(f"fcfca-gcs serve did not start: rc {self.proc.returncode}, "
                                 f"stderr {''.join(self.stderr)}")
        self.base = self.url.split("?")[0].rstrip("/")
        self.token = self.url.split("token=", 1)[1] if "token=" in self.url else None

    @staticmethod
    def _read(stream, put) -> None:
        for line in stream:
            put(line)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


@contextmanager
def browser_page(tmp_path: Path, width: int = 1440, height: int = 900):
    """A fresh headless Chromium (its own user-data dir) and one page."""
    need_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"), executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
            viewport={"width": width, "height": height})
        try:
            page = ctx.pages[0] if ctx.pages else ctx.new_page()
            page.set_default_timeout(30_000)
            yield page
        finally:
            ctx.close()


def screenshot(page, tmp_path: Path, name: str) -> Path:
    """Save a screenshot under the test's tmp path and, with FCFCA_SCREENSHOTS=dir, there too."""
    out = tmp_path / f"{name}.png"
    page.screenshot(path=str(out))
    extra = os.environ.get("FCFCA_SCREENSHOTS")
    if extra:
        Path(extra).mkdir(parents=True, exist_ok=True)
        shutil.copy(out, Path(extra) / out.name)
    return out


def cell(page, sysid: int, field: str) -> str:
    return page.locator(f'#vehicles tr[data-sysid="{sysid}"] td[data-field="{field}"]').inner_text()


def wait_js(page, expression: str, what: str, timeout_s: float = 30.0) -> None:
    """Wait for ``expression`` to hold on the page; on time-out, say what the page showed."""
    from playwright.sync_api import TimeoutError as PwTimeout

    try:
        page.wait_for_function(expression, timeout=timeout_s * 1000)
    except PwTimeout:
        shown = page.evaluate("JSON.stringify(S.frame && {vehicles: S.frame.vehicles.map((v) => "
                              "({...v, trail_ne_m: v.trail_ne_m ? v.trail_ne_m.length : null})), "
                              "alerts: S.frame.alerts, companions: S.frame.companions, plan: S.frame.plan})")
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; the page showed {shown}") from None
