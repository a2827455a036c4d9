"""The ground station's figures in flight seconds and one naming of the vehicles."""

from __future__ import annotations

import numpy as np
import pytest

from fcfca_uav.mavlink import codec
from fcfca_uav.mavlink.tlog import encode_record
from ground_station.logs import load_log
from ground_station.params import StationParams
from ground_station.plots import figure_data, write_figures

T0_US = 1_797_000_000_000_000


def _log_at_speedup(k: float, n: int = 400) -> bytes:
    """Two vehicles flying north 10 m apart, closing to 4 m at sample n/2, recorded
    with wall stamps while their own clocks run k times faster (a simulator at k)."""
    out = []
    encs = {1: codec.Encoder(1, 1), 2: codec.Encoder(2, 1)}
    for i in range(n):
        boot_s = 5.0 + 0.1 * i
        gap_m = 4.0 + 6.0 * abs(i - n / 2) / (n / 2)
        for s, east_m in ((1, 0.0), (2, gap_m)):
            north_m = 20.0 * 0.1 * i
            lat = 30.0 + north_m / 111_320.0
            lon = 120.0 + east_m / (111_320.0 * np.cos(np.radians(30.0)))
            pkt = encs[s].message("GLOBAL_POSITION_INT", time_boot_ms=int(boot_s * 1000), lat=int(lat * 1e7),
                                  lon=int(lon * 1e7), alt=100_000, relative_alt=100_000, vx=2000, vy=0, vz=0,
                                  hdg=0)
            out.append(encode_record(T0_US + int(0.1 * i / k * 1e6) + (s - 1) * 100, pkt))
    return b"".join(out)


@pytest.mark.parametrize("k", [1.0, 4.0])
def test_the_time_axis_is_flight_time_whatever_the_speedup(k, tmp_path):
    log = load_log(_log_at_speedup(k))
    assert log.t_end_s - log.t0_s == pytest.approx(39.9 / k, abs=1e-3)
    data = write_figures(log, StationParams(d_s_m=3.0), tmp_path)
    d = data["distance"]["pairs"][(1, 2)]
    assert d["t_flight_s"][-1] == pytest.approx(39.9, abs=1e-3)       # simulated, not 39.9 / k
    assert d["t_rel_s"][-1] == pytest.approx(39.9 / k, abs=1e-3)
    j = int(np.argmin(d["distance_m"]))
    s = data["summary"]["distance"]["1-2"]
    assert s["min_m"] == pytest.approx(4.0, abs=0.05) and s["t_flight_s"] == pytest.approx(20.0, abs=0.01)
    assert s["t_flight_s"] == round(float(d["t_flight_s"][j]), 3)
    # no companions in this log: the vehicles are their sysids, the same in every figure
    assert data["names"] == {1: "sysid 1", 2: "sysid 2"} and s["pair"] == "sysid 1 - sysid 2"
    assert data["summary"]["speed_overload"]["1"]["name"] == "sysid 1"


def test_companion_ids_are_named_beside_the_sysid():
    log = load_log(_log_at_speedup(1.0))
    log.vehicle_ids = {1: 0, 2: 5}
    assert [log.vehicle_name(s) for s in log.sysids] == ["v0 (sysid 1)", "v5 (sysid 2)"]
