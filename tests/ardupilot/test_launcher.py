"""The ArduPilot SITL launcher: where it looks, what it starts, and that it leaves no process."""

from __future__ import annotations

import os
import signal

import pytest
from conftest import binaries_or_skip

from sitl_harness import ardupilot_sitl as aps


def test_missing_binaries_are_named(tmp_path, monkeypatch):
    monkeypatch.delenv(aps.ENV_VAR, raising=False)
    with pytest.raises(aps.SitlNotFound, match=rf"{tmp_path}.*missing arducopter, copter.parm"):
        aps.find_binary_dir(tmp_path, (aps.Airframe.COPTER,))
    monkeypatch.setenv(aps.ENV_VAR, str(tmp_path / "nowhere"))
    with pytest.raises(aps.SitlNotFound, match=r"\$FCFCA_ARDUPILOT_SITL"):
        aps.find_binary_dir()


def test_argv_of_an_instance():
    spec = aps.InstanceSpec(aps.Airframe.PLANE, 3, sysid=7, serial0_udp_port=14590, serial1_udp_port=14600,
                            home_offset_ne_m=(100.0, 0.0), speedup=4)
    argv = spec.argv(aps.Path("/bin/ap"), None)
    assert argv[:3] == ["/bin/ap/arduplane", "--model", "plane"]
    assert "-I3" in argv and argv[argv.index("--sysid") + 1] == "7"
    assert argv[argv.index("--speedup") + 1] == "4"
    assert argv[argv.index("--serial0") + 1] == "udpclient:127.0.0.1:14590"
    assert argv[argv.index("--serial1") + 1] == "udpclient:127.0.0.1:14600"
    lat = float(argv[argv.index("--home") + 1].split(",")[0])
    assert (lat - aps.CMAC_HOME[0]) * 111318.845 == pytest.approx(100.0, abs=0.01)   # ArduPilot metres per degree
    assert spec.tcp_port == 5790
    with pytest.raises(ValueError, match="sysid"):
        aps.InstanceSpec(aps.Airframe.COPTER, 0, sysid=0)
    with pytest.raises(ValueError, match="each ArduPilot SITL needs its own -I"):
        aps.Fleet([aps.InstanceSpec(aps.Airframe.COPTER, 1, 1), aps.InstanceSpec(aps.Airframe.COPTER, 1, 2)],
                  binary_dir=aps.DEFAULT_DIR)


@pytest.mark.e2e
@pytest.mark.ardupilot
def test_a_failing_block_leaves_no_process_and_its_own_directories():
    binaries_or_skip()
    a, b = aps.free_instances(2, start=70)
    specs = [aps.InstanceSpec(aps.Airframe.COPTER, a, 1, serial0_udp_port=1),
             aps.InstanceSpec(aps.Airframe.PLANE, b, 2, serial0_udp_port=1)]
    fleet = aps.Fleet(specs)
    pids = []
    with pytest.raises(RuntimeError, match="the test failed"):
        with fleet:
            pids = [i.proc.pid for i in fleet.instances]
            dirs = [i.workdir for i in fleet.instances]
            assert len(set(dirs)) == 2 and all(i.alive() for i in fleet.instances)
            raise RuntimeError("the test failed")
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert all(i.proc.returncode in (0, -signal.SIGTERM) for i in fleet.instances), \
        [i.proc.returncode for i in fleet.instances]
    assert not any(d.exists() for d in dirs)
