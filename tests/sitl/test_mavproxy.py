"""MAVProxy against ``fcfca-sitl`` run as a separate process: the CLI prints its endpoints,
MAVProxy connects, shows the mode, arms, writes a tlog that mavlogdump.py reads back,
and Ctrl-C stops the simulator cleanly."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl_harness.fleet import free_udp_ports
from sitlproc import Lines, sitl_env as _env

pytestmark = pytest.mark.e2e

BIN = Path(sys.executable).parent
MAVPROXY = BIN / "mavproxy.py"
MAVLOGDUMP = BIN / "mavlogdump.py"


#: Wall seconds a process start may take (the interpreter, MAVProxy's modules) on a starved
#: machine; every timeout here is a ceiling against a hung process, not a measurement.
START_CEILING_S = 120.0


@pytest.mark.parametrize("profile,mode_name", [("ardupilot", "LOITER"), ("px4", "LOITER")])
def test_mavproxy_connects_shows_mode_arms_and_logs(tmp_path, profile, mode_name):
    gport, api_remote = free_udp_ports(2)
    sitl = subprocess.Popen(
        [sys.executable, "-m", "sitl_harness.cli", "--count", "1", "--profile", profile,
         "--speedup", "2", "--gcs-port", str(gport), "--gcs-local-base", "0",
         "--api-local-base", "0", "--api-remote-base", str(api_remote)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=tmp_path)
    mp = None
    try:
        out = Lines(sitl)
        ep = out.wait_for(r"^SITL_ENDPOINT instance=0 sysid=1 link=gcs listen=127\.0\.0\.1:(\d+) "
                          r"send_to=127\.0\.0\.1:(\d+)$", START_CEILING_S)
        assert int(ep.group(2)) == gport and int(ep.group(1)) > 0
        out.wait_for(r"^SITL_ENDPOINT instance=0 sysid=1 link=api .* send_to=127\.0\.0\.1:%d$" % api_remote, 30.0)
        out.wait_for(r"^SITL_READY count=1 profile=%s" % profile, 30.0)

        tlog = tmp_path / "flight.tlog"
        mp = subprocess.Popen(
            [sys.executable, str(MAVPROXY), "--master", f"udpin:127.0.0.1:{gport}",
             "--logfile", str(tlog), "--state-basedir", str(tmp_path),
             "--default-modules", "log,param,arm,mode,cmdlong,misc,wp"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=_env(), cwd=tmp_path)
        mpo = Lines(mp)
        mpo.wait_for(r"online system 1", START_CEILING_S)
        mpo.wait_for(r"Mode %s" % mode_name, 60.0)
        mpo.wait_for(r"Received \d+ parameters", 60.0)
        mp.stdin.write("arm throttle\n")
        mp.stdin.flush()
        mpo.wait_for(r"^ARMED", 60.0)
        mpo.wait_for(r"COMPONENT_ARM_DISARM: ACCEPTED", 60.0)
        time.sleep(1.5)  # let MAVProxy log a few armed heartbeats before it shuts down
        mp.stdin.close()  # end of input: MAVProxy's input loop stops, it unloads and exits
        mp.wait(timeout=60)
        mp = None

        # Ctrl-C stops the simulator cleanly
        sitl.send_signal(signal.SIGINT)
        out.wait_for(r"^SITL_STOPPED$", 60.0)
        assert sitl.wait(timeout=60) == 0
        err = sitl.stderr.read()
        assert "Traceback" not in err

        dump = subprocess.run(
            [sys.executable, str(MAVLOGDUMP), "--types", "HEARTBEAT,COMMAND_ACK,PARAM_VALUE", str(tlog)],
            capture_output=True, text=True, timeout=60, env=_env())
        assert dump.returncode == 0, dump.stderr
        lines = dump.stdout.splitlines()
        autopilot = 3 if profile == "ardupilot" else 12
        hbs = [ln for ln in lines if "HEARTBEAT" in ln and f"autopilot : {autopilot}," in ln]
        assert hbs, dump.stdout[-2000:]
        armed = [ln for ln in hbs if (m := re.search(r"base_mode : (\d+)", ln)) and int(m.group(1)) & 128]
        assert armed, "the tlog should contain an armed HEARTBEAT"
        assert any("COMMAND_ACK" in ln and "command : 400" in ln and "result : 0" in ln for ln in lines)
        assert sum("PARAM_VALUE" in ln for ln in lines) >= 15
    finally:
        for p in (mp, sitl):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=5)
