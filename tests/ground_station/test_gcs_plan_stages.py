"""A plan of 16 vehicles in stages, as the ground station hears it: in parts (two
FCFCA_PLAN, two FCFCA_PLAN_STAGE), put together live (the model, `watch`'s text, the
web page's frame) and from a tlog (`analyze`'s log), with a free assignment's slots."""

from __future__ import annotations

import numpy as np

from fcfca_uav.mavlink import formation as fm
from fcfca_uav.mavlink.codec import Encoder, Parser, mav
from fcfca_uav.mavlink.tlog import TlogWriter
from ground_station.logs import load_log
from ground_station.model import FleetModel, ModelConfig
from ground_station.view import plan_lines, render_text
from ground_station.web.frames import FrameBuilder

IDS = tuple(range(1, 17))
GRID = np.array([[-12.0 * r, 12.0 * c] for r in range(4) for c in range(4)])
SLOTS = tuple(int(v) for v in np.random.default_rng(5).permutation(16))
LEG1 = np.stack([np.zeros(16), np.arange(16.0)], 1)
LEG2, LEG3 = -LEG1, np.stack([np.arange(16.0), np.zeros(16)], 1)
PLAN = fm.Plan(7, 1, 100.0, 101.0, fm.PlanStatus.TRANSITION, IDS, GRID, GRID[::-1].copy(), LEG1, 0xABCDEF0123456789,
               SLOTS, (LEG2, LEG3))


def _packets() -> list[bytes]:
    enc = Encoder(200, 191)
    return [enc.encode(m) for m in fm.to_messages(PLAN)]


def _status(stage: int) -> bytes:
    return Encoder(203, 191).encode(fm.to_message(fm.Status(
        101.5, 7, 7, 20.0, 0.5, 1.0, 4, fm.Phase.TRANSITION, fm.StateFlag(15), 12, 0, 0, 0, stage)))


def _feed(model, data: bytes, t: float) -> None:
    for m in Parser().feed_datagram(data):
        model.ingest(m, ("gcs", "127.0.0.1:1"), t)


def test_the_station_puts_a_plan_in_stages_together_and_shows_every_leg():
    packets = _packets()
    assert len(packets) == 4
    model = FleetModel(ModelConfig(d_s_m=4.0))
    fb = FrameBuilder(model)
    for k, data in enumerate(packets[:-1]):
        _feed(model, data, 10.0 + k * 0.01)
        assert model.plans == {}                       # a part: nothing yet
    _feed(model, packets[-1], 10.1)
    rec = model.plans[7]
    final = GRID[::-1][list(SLOTS)]
    assert rec["digest"] == "abcdef0123456789" and rec["slots"] == list(SLOTS) and rec["vehicle_ids"] == list(IDS)
    np.testing.assert_allclose(rec["target_m"], final)
    assert len(rec["stages_m"]) == 3
    for st, leg in zip(rec["stages_m"], (LEG1, LEG2, LEG3)):
        np.testing.assert_allclose(st, final + leg)
    assert model.bad_packets == 0
    _feed(model, _status(1), 10.2)
    snap = model.snapshot(10.3)
    assert snap.plan["epoch"] == 7 and [c["stage"] for c in snap.companions] == [1]
    text = render_text(snap)
    assert "2/3" in text                                # companion 4 flies the second of three legs
    lines = plan_lines(snap.plan)
    assert lines[0].startswith("plan epoch 7 from coordinator 1: transition, 3 stages, digest abcdef0123456789")
    legs = [ln.strip() for ln in lines if ln.strip().startswith("leg ")]
    assert [ln.split(" (")[0] for ln in legs] == ["leg 1", "leg 2", "leg 3"]
    assert any(ln.strip().startswith("slots:") for ln in lines)
    for ln in lines:                                    # every line, every vehicle's cell, in the view
        assert ln.strip() in text
    f1 = final[15] + LEG1[15]
    assert f"16:({f1[0]:.1f}, {f1[1]:.1f})" in text
    # the web page: every stage target of every vehicle, in order
    f = fb.frame(snap, 10.3)
    assert f["plan"]["stages"] == 3
    # (no vehicle rows are tied to the companions here, so the legs wait for positions)
    assert f["plan"]["digest"] == "abcdef0123456789"


def test_a_tlog_with_a_plan_in_parts_gives_the_plan_with_its_stages(tmp_path):
    path = tmp_path / "plan.tlog"
    w = TlogWriter(path.open("wb"))
    enc = Encoder(1, 1)                                 # one vehicle with a fix: a log to read
    w.write(enc.message("HEARTBEAT", type=mav.MAV_TYPE_QUADROTOR, autopilot=mav.MAV_AUTOPILOT_PX4,
                        base_mode=mav.MAV_MODE_FLAG_SAFETY_ARMED, custom_mode=0, system_status=4,
                        mavlink_version=3), 1_699_999_999_000_000)
    w.write(enc.message("GLOBAL_POSITION_INT", time_boot_ms=0, lat=473977420, lon=85455940, alt=508000,
                        relative_alt=20000, vx=0, vy=0, vz=0, hdg=0), 1_699_999_999_500_000)
    for k, data in enumerate(_packets() * 2):           # the coordinator repeats it
        w.write(data, 1_700_000_000_000_000 + 10_000 * k)
    w.close()
    log = load_log(path.read_bytes())
    assert len(log.plans) == 2 and log.plans[0]["ids"] == list(IDS)
    final = GRID[::-1][list(SLOTS)]
    np.testing.assert_allclose(log.plans[0]["target_m"], final)
    assert [np.allclose(st, final + leg) for st, leg in zip(log.plans[0]["stages_m"], (LEG1, LEG2, LEG3))] \
        == [True] * 3


def test_the_page_draws_every_stage_target_of_every_vehicle():
    from test_web_frames import _peer, _vehicle
    model = FleetModel(ModelConfig(d_s_m=4.0))
    fb = FrameBuilder(model)
    for k, vid in enumerate(IDS):                       # vehicles where the snapshot has them
        _vehicle(model, k + 1, float(GRID[k, 0]), float(GRID[k, 1]), 10.0)
        _peer(model, vid, float(GRID[k, 0]), float(GRID[k, 1]), 10.0)
    for data in _packets():
        _feed(model, data, 10.1)
    f = fb.frame(model.snapshot(10.2), 10.2)
    legs = {leg["id"]: leg for leg in f["plan"]["legs"]}
    final = GRID[::-1][list(SLOTS)]
    for k, vid in enumerate(IDS):
        got = np.array(legs[vid]["stages_ne_m"])
        want = np.array([final[k] + leg[k] for leg in (LEG1, LEG2, LEG3)])
        np.testing.assert_allclose(got, want, atol=0.02)
        assert legs[vid]["via_ne_m"] == legs[vid]["stages_ne_m"][0]
        np.testing.assert_allclose(legs[vid]["slot_ne_m"], final[k], atol=0.02)
