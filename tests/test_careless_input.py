"""Careless input: binary files, bad numbers, a run too short for its event, the wrong
key blamed, damaged tlogs. Every case exits 2 (``--strict`` on a damaged log: 1) with
the file, option or key named, and no traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fcfca_lab import cli as fcfca_cli
from fcfca_uav.companion import cli as companion_cli
from fcfca_uav.inputs import InputFileError, read_text
from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.tlog import TlogStats, encode_record, iter_records
from ground_station import cli as gcs_cli
from sitl_harness import cli as sitl_cli

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
FORMATION = ROOT / "scenarios/formations/outfield_swap.toml"
COMPANION = ROOT / "scenarios/formations/companion_outfield.toml"
SCENARIO = ROOT / "scenarios/outfield_swap.toml"


@pytest.fixture
def bad_files(tmp_path):
    binary = tmp_path / "image.toml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)))
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(FORMATION.read_bytes().replace(b'name = "two-UAV', b'name = "caf\xe9 two-UAV'))
    return {"binary": (binary, "binary file (a NUL byte at offset 8)"),
            "latin1": (latin1, "is not UTF-8 text (byte 0xe9 at offset")}


def run_main(main, argv, capsys) -> tuple[int, str]:
    try:
        rc = main(list(map(str, argv)))
    except SystemExit as exc:    # argparse
        rc = exc.code
    return rc, capsys.readouterr().err


# --- one reader for every loader


def test_read_text_refuses_binary_non_utf8_missing_and_directories(bad_files, tmp_path):
    for path, want in bad_files.values():
        with pytest.raises(InputFileError) as e:
            read_text(path, "--config")
        assert want in str(e.value) and str(path) in str(e.value) and "--config" in str(e.value)
    with pytest.raises(InputFileError, match="cannot read"):
        read_text(tmp_path / "missing.toml")
    with pytest.raises(InputFileError, match="is a directory"):
        read_text(tmp_path)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbfname = 'x'\n")
    assert read_text(bom) == "name = 'x'\n"


@pytest.mark.parametrize("kind", ["binary", "latin1"])
def test_every_loader_refuses_a_binary_or_non_utf8_file_with_exit_2(kind, bad_files, capsys):
    path, want = bad_files[kind]
    cases = [
        (fcfca_cli.main, ["plan", path], "fcfca plan"),
        (fcfca_cli.main, ["scenario", "run", path], "fcfca scenario run"),
        (fcfca_cli.main, ["scenario", "compare", path], "fcfca scenario compare"),
        (fcfca_cli.main, ["scenario", "sweep", path, "--runs", "1"], "fcfca scenario sweep"),
        (companion_cli.main, ["--id", "0", "--autopilot", "udpout:127.0.0.1:9", "--config", path],
         "--config"),
        (gcs_cli.main, ["analyze", "x.tlog", "--formation", path], "--formation"),
        (gcs_cli.main, ["command", path], "fcfca-gcs command"),
    ]
    for main, argv, who in cases:
        rc, err = run_main(main, argv, capsys)
        assert rc == 2, (argv, err)
        assert want in err and str(path) in err and who in err, (argv, err)
        assert "Traceback" not in err


def test_the_installed_command_prints_no_traceback(bad_files):
    path, want = bad_files["binary"]
    out = subprocess.run([str(BIN / "fcfca"), "plan", str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and want in out.stderr and "Traceback" not in out.stderr


# --- numbers on the command line


@pytest.mark.parametrize("main,argv,option,reason", [
    (sitl_cli.main, ["--speedup", "-1"], "--speedup", "must be > 0, got -1"),
    (sitl_cli.main, ["--speedup", "nan"], "--speedup", "must be a finite number"),
    (sitl_cli.main, ["--speedup", "inf"], "--speedup", "must be a finite number"),
    (sitl_cli.main, ["--tick-hz", "0"], "--tick-hz", "must be > 0"),
    (sitl_cli.main, ["--count", "0"], "--count", "must be >= 1"),
    (sitl_cli.main, ["--count", "two"], "--count", "not an integer"),
    (sitl_cli.main, ["--gcs-port", "70000"], "--gcs-port", "must be <= 65535"),
    (sitl_cli.main, ["--loss", "1"], "--loss", "must be < 1"),
    (sitl_cli.main, ["--duration", "-5"], "--duration", "must be > 0"),
    (fcfca_cli.main, ["scenario", "run", SCENARIO, "--full-stack", "--speedup", "nan"], "--speedup", "finite"),
    (fcfca_cli.main, ["scenario", "run", SCENARIO, "--full-stack", "--speedup", "1000"], "--speedup", "<= 100"),
    (fcfca_cli.main, ["scenario", "run", SCENARIO, "--duration", "0"], "--duration", "must be > 0"),
    (fcfca_cli.main, ["scenario", "sweep", SCENARIO, "--runs", "0"], "--runs", "must be >= 1"),
    (fcfca_cli.main, ["scenario", "sweep", SCENARIO, "--runs", "2", "--workers", "0"], "--workers", ">= 1"),
    (fcfca_cli.main, ["scenario", "faults", "--speedup", "-2"], "--speedup", "must be > 0"),
    (fcfca_cli.main, ["plan", FORMATION, "--seed", "-1"], "--seed", "must be >= 0"),
    (companion_cli.main, ["--id", "0", "--autopilot", "x", "--config", COMPANION, "--rate", "nan"], "--rate",
     "finite"),
    (companion_cli.main, ["--id", "0", "--autopilot", "x", "--config", COMPANION, "--time-scale", "0"],
     "--time-scale", "must be > 0"),
    (companion_cli.main, ["--id", "0", "--autopilot", "x", "--config", COMPANION, "--net-loss", "2"],
     "--net-loss", "must be < 1"),
    (gcs_cli.main, ["replay", "x.tlog", "--speed", "-1"], "--speed", "must be >= 0"),
    (gcs_cli.main, ["watch", "--interval", "inf"], "--interval", "finite"),
    (gcs_cli.main, ["command", "swap", "1", "2", "--timeout", "0"], "--timeout", "must be > 0"),
    (gcs_cli.main, ["command", "swap", "1", "2", "--epoch", "0"], "--epoch", "must be >= 1"),
])
def test_every_cli_number_is_validated_and_the_option_named(main, argv, option, reason, capsys):
    rc, err = run_main(main, argv, capsys)
    assert rc == 2, err
    assert f"argument {option}: " in err and reason in err, err


def test_sitl_rate_values_are_validated(capsys):
    rc, err = run_main(sitl_cli.main, ["--rate", "GLOBAL_POSITION_INT=nan"], capsys)
    assert rc == 2 and "--rate GLOBAL_POSITION_INT: must be a finite number" in err


# --- a run that ends before its event


@pytest.mark.parametrize("sub", [["run"], ["compare"], ["sweep", "--runs", "2"], ["run", "--full-stack"]])
def test_a_duration_that_ends_before_the_event_exits_2_with_the_reason(sub, capsys):
    rc, err = run_main(fcfca_cli.main, ["scenario", sub[0], SCENARIO, *sub[1:], "--duration", "1"], capsys)
    assert rc == 2, err
    assert "--duration: 1 s ends before the first event" in err and "t = 20 s" in err, err


# --- the key that is wrong is the one blamed


def test_a_negative_params_sigma_is_blamed_on_params_sigma(tmp_path, capsys):
    f = tmp_path / "neg.toml"
    f.write_text(FORMATION.read_text().replace("sigma_m = 5.0", "sigma_m = -1.0"))
    rc, err = run_main(fcfca_cli.main, ["plan", f], capsys)
    assert rc == 2 and "params.sigma_m (line 12)" in err and "vehicle[0]" not in err, err
    rc, err = run_main(gcs_cli.main, ["analyze", "x.tlog", "--formation", f], capsys)
    assert rc == 2 and "params.sigma_m" in err and "vehicle[0]" not in err, err
    c = tmp_path / "comp.toml"
    c.write_text(COMPANION.read_text().replace("sigma_m = 5.0", "sigma_m = -1.0", 1))
    rc, err = run_main(companion_cli.main, ["--id", "0", "--autopilot", "udpout:127.0.0.1:9", "--config", c], capsys)
    assert rc == 2 and "params.sigma_m" in err and "vehicle[0]" not in err, err
    # a vehicle's own sigma is still blamed on the vehicle
    own = tmp_path / "own.toml"
    own.write_text(FORMATION.read_text().replace("id = 1\n", "id = 1\nsigma_m = -2.0\n"))
    rc, err = run_main(fcfca_cli.main, ["plan", own], capsys)
    assert rc == 2 and "vehicle[1].sigma_m (id 1)" in err, err


# --- damaged tlogs


def _heartbeats(n: int) -> list[bytes]:
    enc = codec.Encoder(3, 1)
    t0 = 1_797_000_000_000_000
    return [encode_record(t0 + k * 100_000, enc.message("HEARTBEAT", type=2, autopilot=12, base_mode=81,
                                                         custom_mode=k, system_status=4, mavlink_version=3))
            for k in range(n)]


def _records(data: bytes) -> tuple[list[int], TlogStats]:
    st = TlogStats()
    return [r.t_us for r in iter_records(data, st)], st


def test_a_whole_log_reports_no_damage():
    recs = _heartbeats(20)
    ts, st = _records(b"".join(recs))
    assert len(ts) == 20 and st.records == 20 and not st.damaged
    assert (st.bytes_skipped, st.damaged_spans, st.records_dropped) == (0, 0, 0)


def test_25_bytes_cut_from_the_middle_drop_two_records_and_are_counted():
    recs = _heartbeats(20)           # HEARTBEAT v2 records: 8 + 21 bytes
    data = b"".join(recs)
    cut_at = sum(map(len, recs[:10])) + 20      # inside record 10, on into record 11
    damaged = data[:cut_at] + data[cut_at + 25:]
    ts, st = _records(damaged)
    whole = [r.t_us for r in iter_records(data)]
    assert ts == whole[:10] + whole[12:]        # records 10 and 11 are gone, nothing else
    assert st.records_dropped == 2 and st.damaged_spans == 1
    assert st.bytes_skipped == len(damaged) - sum(len(r) for k, r in enumerate(recs) if k not in (10, 11))


def test_garbage_between_records_skips_bytes_but_drops_none():
    recs = _heartbeats(6)
    data = b"".join(recs[:3]) + b"\x00\x13garbage!" + b"".join(recs[3:])
    ts, st = _records(data)
    assert len(ts) == 6 and st.bytes_skipped == 10 and st.records_dropped == 0 and st.damaged_spans == 1


def test_a_log_cut_at_the_end_reports_the_last_record():
    recs = _heartbeats(6)
    ts, st = _records(b"".join(recs)[:-5])
    assert len(ts) == 5 and st.records_dropped == 1 and st.bytes_skipped == len(recs[-1]) - 5


def test_a_damaged_timestamp_is_refused_not_believed():
    recs = _heartbeats(6)
    bad = bytearray(recs[3])
    bad[0:3] = b"\x88\x77\x66"                   # the year 2 million
    ts, st = _records(b"".join(recs[:3]) + bytes(bad) + b"".join(recs[4:]))
    assert len(ts) == 5 and max(ts) < 1_800_000_000_000_000 and st.records_dropped == 1
    # a recording appended a day later is not damage: the records after it agree
    later = [encode_record(int.from_bytes(r[:8], "big") + 86_400_000_000, r[8:]) for r in recs]
    ts, st = _records(b"".join(recs) + b"".join(later))
    assert len(ts) == 12 and not st.damaged


def test_analyze_reports_a_cut_log_and_strict_fails_on_it(shared_data, tmp_path):
    data = (shared_data / "arducopter-swap-sidestep.tlog").read_bytes()
    m = len(data) // 2
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[:m] + data[m + 25:])
    out = subprocess.run([str(BIN / "fcfca-gcs"), "analyze", str(cut), "--json"], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    a = json.loads(out.stdout)
    assert a["parser"]["records_dropped"] == 2 and a["parser"]["bytes_skipped"] > 25
    assert a["records"] == 77930 - 2
    assert a["damage"] == [f"2 records dropped, {a['parser']['bytes_skipped']} bytes skipped in 1 damaged places"]
    strict = subprocess.run([str(BIN / "fcfca-gcs"), "analyze", str(cut), "--strict"], capture_output=True,
                            text=True, timeout=300)
    assert strict.returncode == 1
    assert "DAMAGED: 2 records dropped" in strict.stdout and "--strict" in strict.stderr and str(cut) in strict.stderr
