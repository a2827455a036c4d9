"""``fcfca-gcs command``: the encoding and the sending over UDP, then real companions
(fcfca-companion processes on sitl vehicles) planning, acknowledging and flying it."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fcfca_uav.mavlink.codec import mav
from ground_station.command import build_command
from ground_station.logs import load_log, pair_distance_series
from ground_station.params import load_formation
from ground_station.replay import forecast_rerun
from sitl_harness.fleet import free_udp_port_range

from gcs_helpers import HOME, Sink, copters, free_port, start_companions, station, stop
from paper_params import PAPER_PARAMS_TOML

BIN = Path(sys.executable).parent

FORMATION = """\
name = "two-copter swap"
""" + PAPER_PARAMS_TOML + """heading_deg = 0.0

[origin]
lat_deg = {lat}
lon_deg = {lon}
alt_m = {alt}

[companion]
rate_hz = 20.0
cruise_velocity_mps = [0.0, 0.0]
max_speed_mps = 10.0
min_speed_mps = 0.0
max_accel_mps2 = 3.0
plan_margin_m = 6.0   # as scenarios/formations/companion_outfield.toml: tracking lag

[network]
host = "127.0.0.1"
base_port = {base}

[[vehicle]]
id = 0
position_m = [0.0, 0.0]
target_m = [0.0, 0.0]

[[vehicle]]
id = 1
position_m = [-60.0, 0.0]
target_m = [100.0, 0.0]
"""


def _formation_file(tmp_path, base=15600):
    p = tmp_path / "formation.toml"
    p.write_text(FORMATION.format(lat=HOME.lat_deg, lon=HOME.lon_deg, alt=HOME.alt_m, base=base))
    return p


def test_build_command_fields_and_errors(tmp_path):
    form = load_formation(_formation_file(tmp_path).read_text(), "formation.toml")
    f = build_command(7, formation=form)
    assert f["command"] == mav.FCFCA_COMMAND_NEW_CONFIGURATION and f["count"] == 2 and f["epoch"] == 7
    assert f["vehicle_ids"][:2] == [0, 1] and f["target_n"][:2] == [0.0, 100.0] and f["target_e"][:2] == [0.0, 0.0]
    s = build_command(8, swap=(0, 1))
    assert (s["command"], s["swap_a"], s["swap_b"], s["count"]) == (mav.FCFCA_COMMAND_SWAP, 0, 1, 0)
    with pytest.raises(ValueError, match="swap B"):
        build_command(9, swap=(1, 1))
    with pytest.raises(ValueError, match="epoch"):
        build_command(0, swap=(0, 1))


def test_build_reform_without_fields_and_errors(tmp_path):
    r = build_command(9, reform_without=3)
    assert (r["command"], r["swap_a"], r["swap_b"], r["count"]) == (mav.FCFCA_COMMAND_REFORM_WITHOUT, 3, 0, 0)
    assert mav.FCFCA_COMMAND_REFORM_WITHOUT == 3
    with pytest.raises(ValueError, match="reform-without K"):
        build_command(9, reform_without=300)
    with pytest.raises(ValueError, match="one of"):
        build_command(9, swap=(0, 1), reform_without=3)
    # decoded by the companions' side as the same command
    from fcfca_uav.mavlink import formation as fm
    from fcfca_uav.mavlink.codec import Encoder, Parser
    data = Encoder(255, 190).message("FCFCA_FORMATION_COMMAND", **r)
    x = fm.decode(Parser().feed_datagram(data)[0])
    assert x.command is fm.Command.REFORM_WITHOUT and x.swap == (3, 3) and x.epoch == 9
    back = Parser().feed_datagram(Encoder(255, 190).encode(fm.to_message(x)))[0]
    assert (back.command, back.swap_a, back.swap_b) == (3, 3, 0)
    out = subprocess.run([str(BIN / "fcfca-gcs"), "command", "reform-without", "x"], capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 2 and "reform-without" in out.stderr, out.stderr


def test_command_is_encoded_and_sent_over_udp(tmp_path):
    """No companion answers here: the command goes out, repeated, and the exit code says
    nobody accepted it."""
    sink = Sink()
    path = _formation_file(tmp_path)
    try:
        t0 = time.time()
        out = subprocess.run([str(BIN / "fcfca-gcs"), "command", str(path), "--link", f"udpout:127.0.0.1:{sink.port}",
                              "--listen", "0.2", "--timeout", "1.2", "--json"],
                             capture_output=True, text=True, timeout=30)
        assert out.returncode == 1, out.stderr
        res = json.loads(out.stdout)
        assert res["missing"] == [0, 1] and not res["all_accepted"] and res["sent"] >= 2
        assert res["epoch"] >= int(t0)
        time.sleep(0.2)
        cmds = [m for m in sink.msgs if m.get_type() == "FCFCA_FORMATION_COMMAND"]
        hbs = [m for m in sink.msgs if m.get_type() == "HEARTBEAT"]
        assert len(cmds) == res["sent"] and hbs and hbs[0].type == mav.MAV_TYPE_GCS
        m = cmds[0]
        assert (m.get_srcSystem(), m.get_srcComponent()) == (255, 190)
        assert m.epoch == res["epoch"] and m.command == 1 and m.count == 2
        assert list(m.vehicle_ids[:2]) == [0, 1]
        assert list(m.target_n[:2]) == [0.0, 100.0] and list(m.target_e[:2]) == [0.0, 0.0]
        assert {c.epoch for c in cmds} == {res["epoch"]}  # repeats carry the same epoch
        out = subprocess.run([str(BIN / "fcfca-gcs"), "command", "swap", "1", "0", "--link",
                              f"udpout:127.0.0.1:{sink.port}", "--listen", "0.1", "--timeout", "0.5", "--epoch", "42"],
                             capture_output=True, text=True, timeout=30)
        assert out.returncode == 1 and "vehicle 0: no answer" in out.stdout
        time.sleep(0.2)
        sw = [m for m in sink.msgs if m.get_type() == "FCFCA_FORMATION_COMMAND" and m.epoch == 42]
        assert sw and (sw[0].command, sw[0].swap_a, sw[0].swap_b) == (2, 1, 0)
    finally:
        sink.close()


def test_a_listen_only_link_sends_once_a_companion_is_heard_and_counts_what_went_out(tmp_path):
    """On a ``udpin`` link the station learns where its companions are only from what they
    send. Nobody heard: nothing goes out and nothing is counted sent. A companion heard
    only after the listen window (its first packet waits in the socket): the command goes
    to it at the next poll, and ``sent`` counts exactly the commands it received."""
    from ground_station.command import run_command

    path = _formation_file(tmp_path)
    formation = load_formation(path.read_text(), str(path))
    g = free_port()
    st = station(g)
    try:
        res = run_command(st, formation=formation, listen_s=0.0, timeout_s=0.6, repeat_s=0.2)
        assert res.sent == 0 and not res.all_accepted and res.as_dict()["missing"] == [0, 1]
    finally:
        st.close()
    g = free_port()
    st = station(g)
    sink = Sink()
    try:
        from fcfca_uav.mavlink.codec import Encoder
        hb = Encoder(201, 191).message("HEARTBEAT", type=mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                       autopilot=mav.MAV_AUTOPILOT_INVALID, base_mode=0, custom_mode=0,
                                       system_status=mav.MAV_STATE_ACTIVE, mavlink_version=3)
        sink.sock.sendto(hb, ("127.0.0.1", g))     # heard by the station at its first poll, not before
        res = run_command(st, formation=formation, listen_s=0.0, timeout_s=1.0, repeat_s=0.2)
        end = time.monotonic() + 30.0                # a ceiling: the sink's thread reads what is there
        while len(sink.commands()) < res.sent and time.monotonic() < end:
            time.sleep(0.02)
        got = sink.commands()
        assert res.sent >= 1 and len(got) == res.sent, (res.sent, len(got))
        assert {m.epoch for m in got} == {res.epoch} and got[0].count == 2
    finally:
        sink.close()
        st.close()


def test_command_errors_name_the_problem(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(_formation_file(tmp_path).read_text().replace("target_m = [100.0, 0.0]", "target_m = [5.0, 0.0]"))
    for args, want in (([str(bad)], "vehicle[1].target_m"), (["swap", "1"], "swap"),
                       ([str(tmp_path / "none.toml")], "none.toml"),
                       (["swap", "0", "1", "--link", "udp:1.2.3.4"], "--link 'udp:1.2.3.4'")):
        out = subprocess.run([str(BIN / "fcfca-gcs"), "command", *args], capture_output=True, text=True, timeout=30)
        assert out.returncode == 2, (args, out.stdout, out.stderr)
        assert want in out.stderr, (want, out.stderr)


@pytest.mark.e2e
def test_companions_plan_acknowledge_and_fly_the_command(tmp_path):
    base = free_udp_port_range(2)
    path = _formation_file(tmp_path, base)
    g, g_cli = free_port(), free_port()
    speed = 3.0
    fleet = copters([(0.0, 0.0), (-60.0, 0.0)], profile="px4", gcs_port=g, mode=None)
    rec = open(tmp_path / "gcs.tlog", "ab")
    st = station(g, record=rec, d_s_m=26.0)
    procs = []
    try:
        fleet.start_background(speed)
        procs = start_companions(fleet, 2, path, (g, g_cli), speed, tmp_path)
        # waits on the fleet's clock (a busy machine flies slower than ``speed``), each under a
        # wall ceiling against a stopped fleet
        def until_sim(sim_s):
            end_sim, ceiling = fleet.t_s + sim_s, time.monotonic() + 10.0 * sim_s / speed + 30.0
            return lambda: fleet.t_s < end_sim and time.monotonic() < ceiling

        # the processes' start first (heard by the station: a start takes what it takes on a
        # starved machine; the ceiling guards against a hung one), then the engagement
        end = time.monotonic() + 240.0
        while len(st.model.snapshot(st.clock()).companions) < 2 and time.monotonic() < end:
            st.step(0.05)
        more = until_sim(45.0)
        while more():
            st.step(0.05)
            s = st.model.snapshot(st.clock())
            if len(s.companions) == 2 and all(v["fcfca_state"] == "formed" and v["mode"] == "OFFBOARD"
                                              for v in s.vehicles):
                break
        else:
            raise AssertionError(f"companions not engaged: {st.model.snapshot(st.clock()).as_dict()}")
        assert {v["sysid"]: v["formation_id"] for v in s.vehicles} == {1: 0, 2: 1}

        from ground_station.command import run_command
        # a plan refused because a vehicle looked stale when the command came (on a starved
        # machine a late loop or a late simulator) is commanded again, as an operator would
        for attempt in range(5):
            res = run_command(st, formation=load_formation(path.read_text(), str(path)), listen_s=0.3,
                              timeout_s=60)     # ends at the answers
            if res.all_accepted or "refused" not in res.acks.values():
                break
            more = until_sim(3.0)
            while more():
                st.step(0.05)
        assert res.all_accepted, res.as_dict()
        assert res.companions_heard == [0, 1]
        assert res.plan is not None and res.plan["status"] == "transition"
        # the plan carries the commanded slots (its re-planning is checked on the recording below)
        log_plan = st.model.plans[res.epoch]
        assert log_plan["target_m"] == [[0.0, 0.0], [100.0, 0.0]]
        phases = {1: set(), 2: set()}
        min_d = math.inf
        more = until_sim(90.0)
        while more():
            st.step(0.05)
            s = st.model.snapshot(st.clock())
            for v in s.vehicles:
                phases[v["sysid"]].add(v["fcfca_state"])
            if s.pairs:
                min_d = min(min_d, s.pair(1, 2).horizontal_m)
            if all({"transition", "restoration"} <= p for p in phases.values()) and \
                    all(v["fcfca_state"] == "formed" for v in s.vehicles):
                break
        assert all({"transition", "restoration", "formed"} <= p for p in phases.values()), phases
        # formed is eq. (5): within k_c sigma_ij = 7.07 m of the slot (plus telemetry timing) ...
        assert s.pair(1, 2).horizontal_m == pytest.approx(100.0, abs=7.07 + 1.0)
        # ... and the formation then settles on it
        more = until_sim(12.0)
        while more():
            st.step(0.05)
            s = st.model.snapshot(st.clock())
            min_d = min(min_d, s.pair(1, 2).horizontal_m)
        assert s.pair(1, 2).horizontal_m == pytest.approx(100.0, abs=3.0)
        assert min_d > 26.0
        # no alert but a companion's hold (a starved machine holds a companion on its checked
        # path for a moment: allowed, and said)
        from ground_station.model import AlertKind
        assert not [a for a in s.alerts if a.kind is not AlertKind.COMPANION_HOLDING], s.alerts
        assert s.vehicle(2)["plan_ack"] == f"epoch {res.epoch} accepted"
        t_settled_unix = time.time()     # the first command flown and settled; the swap back follows

        # a person's second command, from another terminal: swap them back
        out = subprocess.run([str(BIN / "fcfca-gcs"), "command", "swap", "0", "1", "--link",
                              f"udpin:127.0.0.1:{g_cli}", "--listen", "1.0", "--timeout", "60", "--json"],
                             capture_output=True, text=True, timeout=180)
        swap = json.loads(out.stdout)
        assert out.returncode == 0, (out.stdout, out.stderr)
        assert swap["all_accepted"] and swap["epoch"] > res.epoch and swap["companions_heard"] == [0, 1]
    finally:
        stop(procs)
        st.close()
        fleet.close()
    # the recording: the companions' FCFCA_PLAN is a configuration, re-planned identically
    log = load_log((tmp_path / "gcs.tlog").read_bytes())
    from ground_station.params import load_station_params

    params = load_station_params(path.read_text(), str(path))
    assert params.margin_m == 6.0
    runs = [r for r in forecast_rerun(log, params) if r["source"] == "FCFCA_PLAN"]
    runs = [r for r in runs if r["epoch"] == res.epoch]      # (a refused epoch before it: commanded again)
    assert runs
    assert runs[0]["forecast_collisions"] == ["0-1"] and runs[0]["plan_matches_log"]
    # Fig. 8(b) from the companions' plan: the recording has no setpoints of its own,
    # the plan's ids are tied to the vehicles by position
    from ground_station.plots import figure_data

    assert [c.track_keys for c in log.configurations if c.source == "FCFCA_PLAN"][0] == {0: 1, 1: 2}
    fd = figure_data(log, params)["config_error"]["pairs"][(1, 2)]
    err = fd["error_m"]
    # from ~160 m at the command down near k_c·σ (flown and formed, per the phases above)
    assert np.nanmax(err) > 100.0 and np.nanmin(err) < 2.0 * params.formed_radius_m(1, 2)
    # and each value is ‖c_12 − q_12‖ of the plan's targets and the logged tracks
    k = int(np.nanargmin(err))
    t_abs = fd["t_rel_s"][k] + log.t0_s
    in_force = [c for c in log.configurations if c.source == "FCFCA_PLAN" and c.t_s <= t_abs][-1]
    tg = in_force.targets_by_track()
    c12 = np.subtract(tg[2], tg[1])
    ta, tb = log.tracks[1], log.tracks[2]
    qa = ta.pos_ned_m[np.searchsorted(ta.t_s, t_abs, side="right") - 1, :2]
    qb = tb.pos_ned_m[np.searchsorted(tb.t_s, t_abs, side="right") - 1, :2]
    assert err[k] == pytest.approx(float(np.linalg.norm(c12 - (qb - qa))), abs=1e-6)
    ts, d = pair_distance_series(log, 1, 2)
    # the recording pairs fixes on the vehicles' own clocks, the live view pairs the latest of
    # each as they arrive (one may be a sample older): near the closest approach the distance
    # changes slowly, so the two minima agree to well under a metre, not to the bit
    assert float(np.min(d)) == pytest.approx(min_d, abs=0.5) and float(np.min(d)) > 26.0

    # a companion's own log: its autopilot plus every vehicle's FCFCA_PEER_STATE
    clog = load_log((tmp_path / "v1.tlog").read_bytes())
    assert clog.sysids == [0, 1]  # formation ids, from the peer states
    ts, dc = pair_distance_series(clog, 0, 1)
    assert float(np.min(dc)) == pytest.approx(float(np.min(d)), abs=1.0)
    # settled on the slot before the swap back (on a busy machine that one's transition has
    # begun by the time the station's process returns, so the log's last pair is mid-flight)
    assert float(dc[ts <= t_settled_unix][-1]) == pytest.approx(100.0, abs=3.0)
    cruns = [r for r in forecast_rerun(clog, params) if r["source"] == "FCFCA_PLAN"]
    cruns = [r for r in cruns if r["epoch"] == res.epoch]
    assert cruns and cruns[0]["plan_matches_log"]


def test_a_command_of_sixteen_vehicles_goes_in_parts_that_companions_put_together():
    from fcfca_uav.core.formation_file import parse_formation
    from fcfca_uav.mavlink import formation as fm
    from fcfca_uav.mavlink.codec import Encoder, build, decode_one
    from ground_station.command import command_parts
    rows = "".join(f"[[vehicle]]\nid = {k + 1}\nposition_m = [{-12.0 * (k // 4)}, {12.0 * (k % 4)}]\n"
                   f"target_m = [{-12.0 * (3 - k // 4)}, {12.0 * (3 - k % 4)}]\n" for k in range(16))
    form = parse_formation("[params]\nsigma_m = 0.6\nk_c = 1.0\nd_s_m = 4.0\nmu_m = 12.0\nt_c_s = 0.02\n"
                           "k_qp = 0.8\n" + rows, "grid16.toml")
    parts = command_parts(11, formation=form)
    assert [(p["offset"], p["count"], p["total"]) for p in parts] == [(0, 8, 16), (8, 8, 16)]
    assert build_command(11, formation=form) == parts[0]
    r = fm.Reassembly()
    outs = [r.feed(fm.decode(decode_one(Encoder(255, 190).encode(build("FCFCA_FORMATION_COMMAND", **p)))))
            for p in parts]
    assert outs[0] is None and outs[1].vehicle_ids == tuple(range(1, 17)) and outs[1].epoch == 11
    np.testing.assert_array_equal(outs[1].targets_m, form.targets_m)
    assert command_parts(12, swap=(1, 16)) == [build_command(12, swap=(1, 16))]
