import io
import subprocess
import sys
from pathlib import Path

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.codec import packet_length
from fcfca_uav.mavlink.tlog import TlogWriter, encode_record, iter_records, read_messages



def heartbeat(enc, i):
    return enc.message("HEARTBEAT", type=2, autopilot=3, base_mode=81, custom_mode=i,
                       system_status=4, mavlink_version=3)


def test_records_round_trip_and_mavlogdump_reads_them(tmp_path):
    enc = codec.Encoder(7, 1)
    path = tmp_path / "x.tlog"
    with open(path, "wb") as f:
        w = TlogWriter(f)
        for i in range(5):
            w.write(heartbeat(enc, i), t_us=1_700_000_000_000_000 + i * 100_000)
    data = path.read_bytes()
    recs = list(iter_records(data))
    assert [r.t_us for r in recs] == [1_700_000_000_000_000 + i * 100_000 for i in range(5)]
    msgs = list(read_messages(data))
    assert [m.custom_mode for _, m in msgs] == [0, 1, 2, 3, 4]
    dump = Path(sys.executable).with_name("mavlogdump.py")
    out = subprocess.run([sys.executable, str(dump), "--types", "HEARTBEAT", str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("HEARTBEAT") == 5


def test_writer_flushes_every_record_so_a_crash_loses_nothing(tmp_path):
    enc = codec.Encoder(1, 1)
    path = tmp_path / "crash.tlog"
    f = open(path, "wb")
    w = TlogWriter(f, clock_us=lambda: 1)
    w.write(heartbeat(enc, 1))
    w.write(heartbeat(enc, 2))
    # no close: another reader sees both records already
    assert len(list(iter_records(path.read_bytes()))) == 2
    f.close()


def test_reader_resynchronises_after_garbage():
    enc = codec.Encoder(1, 1)
    good = [encode_record(10 + i, heartbeat(enc, i)) for i in range(3)]
    data = good[0] + b"\x00\x13garbage!" + good[1] + good[2]
    assert [r.t_us for r in iter_records(data)] == [10, 11, 12]


def test_packet_length_v1_v2_and_signed():
    assert packet_length(bytes([0xFE, 9])) == 17
    assert packet_length(bytes([0xFD, 9, 0])) == 21
    assert packet_length(bytes([0xFD, 9, 1])) == 34
    assert packet_length(b"\x00\x01") is None


def test_reads_the_real_arducopter_log(shared_data):
    data = (shared_data / "arducopter-swap-sidestep.tlog").read_bytes()
    by_sys = {}
    n = 0
    for t, m in read_messages(data):
        n += 1
        if m.get_type() == "GLOBAL_POSITION_INT":
            by_sys.setdefault(m.get_srcSystem(), 0)
            by_sys[m.get_srcSystem()] += 1
    assert n > 10000
    assert set(by_sys) >= {1, 2} and min(by_sys.values()) > 500
