"""A person at a terminal: types ``fcfca-gcs watch`` in a shell inside tmux, watches the
view update while a vehicle is flown onto another, sees the breach, presses Ctrl-C.

Needs tmux (CI installs it: ``apt-get install -y tmux``). Without it this test fails
and says so: it is not skipped.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fcfca_uav.mavlink.codec import Encoder
from fcfca_uav.mavlink.frames import ned_to_geodetic, to_e7

from gcs_helpers import HOME, copters, free_port

pytestmark = pytest.mark.e2e
ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


class Tmux:
    def __init__(self, name: str) -> None:
        if shutil.which("tmux") is None:
            pytest.fail("tmux is not installed: the terminal-session test needs it (CI: apt-get install -y tmux)")
        self.sock = f"fcfca-gcs-test-{os.getpid()}-{name}"
        self.session = name

    def run(self, *args: str) -> str:
        out = subprocess.run(["tmux", "-u", "-L", self.sock, *args], capture_output=True, timeout=10,
                             env=dict(os.environ, LANG="C.UTF-8"))
        out = subprocess.CompletedProcess(out.args, out.returncode, out.stdout.decode("utf-8", "replace"),
                                          out.stderr.decode("utf-8", "replace"))
        if out.returncode != 0:
            raise AssertionError(f"tmux {' '.join(args)}: {out.stderr}")
        return out.stdout

    def start(self) -> None:
        env = {"PATH": f"{BIN}:{os.environ.get('PATH', '')}", "HOME": os.environ.get("HOME", "/tmp")}
        # -u and a UTF-8 locale: the view draws its tables with box-drawing characters
        self.run("-u", "-f", "/dev/null", "new-session", "-d", "-s", self.session, "-x", "200", "-y", "50",
                 "env", "-i", *(f"{k}={v}" for k, v in env.items()), "TERM=xterm-256color", "LANG=C.UTF-8",
                 "bash", "--norc", "--noprofile")

    def type(self, text: str, enter: bool = True) -> None:
        self.run("send-keys", "-t", self.session, "-l", text)
        if enter:
            self.run("send-keys", "-t", self.session, "Enter")

    def key(self, key: str) -> None:
        self.run("send-keys", "-t", self.session, key)

    def screen(self) -> str:
        return self.run("capture-pane", "-p", "-t", self.session)

    def current_command(self) -> str:
        return self.run("display-message", "-p", "-t", self.session, "#{pane_current_command}").strip()

    def wait_for(self, pred, timeout_s: float, what: str) -> str:
        end = time.monotonic() + timeout_s
        scr = ""
        while time.monotonic() < end:
            scr = self.screen()
            if pred(scr):
                return scr
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}; the screen:\n{scr}")

    def kill(self) -> None:
        subprocess.run(["tmux", "-L", self.sock, "kill-server"], capture_output=True, timeout=10)


def _pair_distance(screen: str) -> float | None:
    m = re.search(r"1-2[\s│]+([0-9.]+)[\s│]+26[\s│]", screen)
    return float(m.group(1)) if m else None


def _clock(screen: str) -> str | None:
    m = re.search(r"fcfca-gcs watch\s+(\d\d:\d\d:\d\d) UTC", screen)
    return m.group(1) if m else None


def test_a_person_watches_the_formation_live_in_a_terminal():
    g = free_port()
    fleet = copters([(0.0, 0.0), (0.0, 60.0)], gcs_port=g)
    tm = Tmux("watch")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        fleet.start_background(2.0)
        tm.start()
        tm.type(f"cd {ROOT} && fcfca-gcs watch --link udpin:127.0.0.1:{g} --d-s 26")
        # every check of a frame is inside its wait: a capture may catch the view mid-redraw
        row = r"^\W*{}\s.*multirotor.*ardupilot.*GUIDED.*yes"
        first = tm.wait_for(lambda s: re.search(row.format(1), s, re.M) and re.search(row.format(2), s, re.M)
                            and abs((_pair_distance(s) or 0.0) - 60.0) < 0.5 and "ALERTS (0)" in s,
                            15, "the vehicle table, 60 m apart, no alert")
        # the view is live: its clock moves on by itself
        c0 = _clock(first)
        assert c0 is not None, first
        tm.wait_for(lambda s: _clock(s) not in (None, c0), 5, "the clock to tick")
        # fly vehicle 2 onto vehicle 1 (10 m east of it), as a script next to the person would
        enc = Encoder(250, 190)
        gp = ned_to_geodetic((0.0, 10.0, 0.0), HOME)
        sp = enc.message("SET_POSITION_TARGET_GLOBAL_INT", time_boot_ms=0, target_system=2, target_component=1,
                         coordinate_frame=6, type_mask=3576, lat_int=to_e7(gp.lat_deg), lon_int=to_e7(gp.lon_deg),
                         alt=20.0, vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)
        tx.sendto(sp, ("127.0.0.1", fleet.endpoint(1, "gcs").local_port))
        tm.wait_for(lambda s: (_pair_distance(s) or 60.0) < 55.0, 10, "the distance to shrink")
        tm.wait_for(lambda s: (_pair_distance(s) or 60.0) < 26.0 and "ALERTS (1)" in s and re.search(
            r"BREACH\s+vehicles 1 and 2 are [0-9.]+ m apart \(d_s 26 m\)", s), 15, "the breach alert")
        # Ctrl-C: the view stops and the shell is back
        tm.key("C-c")
        tm.wait_for(lambda s: tm.current_command() == "bash", 10, "the shell to be back")
        tm.type("echo exit=$?")
        tm.wait_for(lambda s: re.search(r"^exit=0\s*$", s, re.M) is not None, 5, "exit status 0")
        assert "Traceback" not in tm.screen()
    finally:
        tx.close()
        tm.kill()
        fleet.close()


def test_a_person_replays_the_straight_log_and_sees_the_forecast_and_the_breach(shared_data):
    tm = Tmux("replay")
    try:
        tm.start()
        tm.type(f"cd {ROOT} && fcfca-gcs replay {shared_data / 'arducopter-swap-straight.tlog'} --speed 10")
        # 128.6 s of log at x10; the view redraws every 0.25 s of wall time
        # before the new configuration: the hold, forecast safe. The first wait includes
        # the process's start (numpy, scipy and rich imported: 15 s and more on a
        # loaded machine); the later ones are the replay's own pace, with room for load
        hold = tm.wait_for(lambda s: "configuration #0" in s, 90, "the first configuration")
        assert "forecast collisions: none" in hold
        swap = tm.wait_for(lambda s: "configuration #1" in s, 45, "the swap configuration")
        assert "forecast collisions: 1-2" in swap and "FCFCA plan ok: 2: dc=(0.0, 77.0)" in swap
        breach = tm.wait_for(lambda s: "BREACH" in s, 30, "the breach in the replayed flight")
        assert re.search(r"vehicles 1 and 2 are [0-9.]+ m apart", breach)
        done = tm.wait_for(lambda s: "forecast re-run at each new configuration" in s, 60, "the final report")
        assert "min 1-2 0.08 m at 73.9 s; forecast matches the flight" in done
        tm.wait_for(lambda s: s.rstrip().endswith("#"), 30, "the shell prompt")
    finally:
        tm.kill()
