"""Command lines of provisioning: bad input is refused with exit 2 naming the option;
an unkeyed companion waiting for a key says so loudly. No fleet needed. The two CLIs'
``main(argv)`` run in-process (they are the console scripts' entry points); the one
run that sends is a real ``fcfca-gcs`` process."""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

from harness import PY, ROOT
from fcfca_uav.mavlink.codec import Parser
from fcfca_uav.mavlink.signing import Verdict, Verifier
from sitl_harness.fleet import free_udp_port_range

OUTFIELD = ROOT / "scenarios/formations/companion_outfield.toml"
BIN = Path(PY).parent


class _Out:
    def __init__(self, code: int, err: str) -> None:
        self.returncode, self.stderr = code, err


def _companion(tmp_path, capsys, *args, config=None):
    from fcfca_uav.companion.cli import main

    cfg = tmp_path / "formation.toml"
    if not cfg.exists():
        cfg.write_text(OUTFIELD.read_text())
    argv = ["--id", "0", "--autopilot", "udpout:127.0.0.1:9", "--config", str(config or cfg), "--network",
            f"udp:127.0.0.1:{free_udp_port_range(2)}", "--connect-timeout", "0.3", *args]
    code = main(argv)
    return _Out(code, capsys.readouterr().err)


def _gcs_main(capsys, *args):
    from ground_station.cli import main

    code = main(["provision", *args])
    return _Out(code, capsys.readouterr().err)


def _key(path: Path, mode: int = 0o600) -> Path:
    path.write_text(os.urandom(32).hex() + "\n")
    os.chmod(path, mode)
    return path


def test_companion_provisioning_options(tmp_path, capsys):
    out = _companion(tmp_path, capsys, "--accept-provisioning")
    assert out.returncode == 2 and "--accept-provisioning" in out.stderr and "--key" in out.stderr
    missing = tmp_path / "later.key"
    out = _companion(tmp_path, capsys, "--accept-provisioning", "--key", str(missing))
    assert out.returncode == 3, out.stderr                   # started; no autopilot at port 9
    assert f"UNAUTHENTICATED (no key in {missing} yet)" in out.stderr and "SETUP_SIGNING" in out.stderr
    out = _companion(tmp_path, capsys, "--key", str(missing))        # without the flag a missing key is an error
    assert out.returncode == 2 and str(missing) in out.stderr
    loose = _key(tmp_path / "loose.key", 0o644)              # an existing key file is still checked
    out = _companion(tmp_path, capsys, "--accept-provisioning", "--key", str(loose))
    assert out.returncode == 2 and "chmod 600" in out.stderr
    ap = _key(tmp_path / "ap.key")
    out = _companion(tmp_path, capsys, "--autopilot-key", str(ap), "--autopilot", "tcp:127.0.0.1:9")
    assert out.returncode == 2 and "--autopilot-key" in out.stderr and "UDP" in out.stderr
    out = _companion(tmp_path, capsys, "--autopilot-key", str(tmp_path / "none.key"))
    assert out.returncode == 2 and "--autopilot-key" in out.stderr
    cfg = tmp_path / "bad.toml"
    cfg.write_text(OUTFIELD.read_text().replace("[network]", "[network]\naccept_provisioning = \"yes\"", 1))
    out = _companion(tmp_path, capsys, config=cfg)
    assert out.returncode == 2 and "network.accept_provisioning" in out.stderr


def test_gcs_provision_options_and_what_it_sends(tmp_path, capsys):
    key = _key(tmp_path / "k.key")
    cur = _key(tmp_path / "cur.key")
    for args, what in ((["--companion", "127.0.0.1:9"], "--key"),
                       (["--disable", "--companion", "127.0.0.1:9"], "--current-key"),
                       (["--key", str(key), "--current-key", str(key), "--companion", "127.0.0.1:9"], "--current-key"),
                       (["--key", str(key), "--companion", "nohost"], "--companion"),
                       (["--key", str(_key(tmp_path / "loose.key", 0o640)), "--companion", "127.0.0.1:9"],
                        "loose.key")):
        out = _gcs_main(capsys, *args)
        assert out.returncode == 2 and what in out.stderr, (args, out.stderr)
    # a rotation to a silent address: SETUP_SIGNING signed with the current key, to compid 191; exit 1
    import socket
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    try:
        p = subprocess.Popen([str(BIN / "fcfca-gcs"), "provision", "--key", str(key), "--current-key", str(cur),
                              "--companion", f"127.0.0.1:{sock.getsockname()[1]}", "--listen", "0", "--timeout",
                              "1", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # listened for until the process has ended (it takes ~5 s to start on a starved
        # machine); the ceiling is a safety net, not a measurement
        got = []
        end = time.monotonic() + 120.0
        while time.monotonic() < end and not got:
            try:
                data, _ = sock.recvfrom(65536)
            except socket.timeout:
                if p.poll() is not None:
                    break                    # ended, and nothing is left in the socket
                continue
            got = [m for m in Parser().feed_datagram(data) if m.get_type() == "SETUP_SIGNING"]
        out, _ = p.communicate(timeout=120)
        assert p.returncode == 1
        res = json.loads(out)
        assert res["action"] == "rotate" and res["companions"][0]["result"] == "no answer"
        (m,) = got
        assert bytes(m.secret_key).hex() == key.read_text().strip()
        assert m.target_component == 191 and m.target_system == 0
        cur_key = bytes.fromhex(cur.read_text().strip())
        assert Verifier(cur_key).check(data, time.time()) is Verdict.OK
    finally:
        sock.close()
