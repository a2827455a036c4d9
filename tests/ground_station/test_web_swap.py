"""``fcfca-gcs serve`` with two real companions (fcfca-companion on sitl PX4 copters): a
person presses the swap button on the page, confirms, sees both companions accept, the
planned legs drawn, the vehicles fly through transition and restoration, and the slots
exchanged."""

from __future__ import annotations

import pytest

from sitl_harness.fleet import free_udp_port_range

from gcs_helpers import HOME, copters, free_port, start_companions, stop
from test_gcs_command import FORMATION
from web_helpers import Serve, browser_page, cell, screenshot, wait_js

pytestmark = pytest.mark.e2e

_POS = """(() => {
  const v = (s) => S.frame.vehicles.find((x) => x.sysid === s);
  return [v(1).pos_ne_m, v(2).pos_ne_m, v(1).phase, v(2).phase];
})()"""


def test_the_swap_button_makes_the_companions_fly_it(tmp_path):
    base = free_udp_port_range(2)
    path = tmp_path / "formation.toml"
    path.write_text(FORMATION.format(lat=HOME.lat_deg, lon=HOME.lon_deg, alt=HOME.alt_m, base=base))
    g = free_port()
    speed = 1.0  # real time: the loaded 2-core machine stalls a faster clock past the offboard timeout
    fleet = copters([(0.0, 0.0), (-60.0, 0.0)], profile="px4", gcs_port=g, mode=None)
    procs, serve = [], None
    try:
        fleet.start_background(speed)
        procs = start_companions(fleet, 2, path, (g,), speed, tmp_path, event_log=True)
        serve = Serve(["--link", f"udpin:127.0.0.1:{g}", "--formation", str(path)])
        with browser_page(tmp_path) as page:
            page.goto(serve.url)
            # both companions engaged and formed, tied to their vehicles, the initial slots drawn
            wait_js(page, "S.frame && S.frame.vehicles.length === 2 && S.frame.vehicles.every("
                    "(v) => v.phase === 'formed' && v.mode === 'OFFBOARD' && v.slot_ne_m)",
                    "both companions formed, with their slots", 40)
            assert cell(page, 1, "vehicle").startswith("1 (id 0)") and cell(page, 2, "vehicle").startswith("2 (id 1)")
            p1, p2, _, _ = page.evaluate(_POS)
            assert p1[0] - p2[0] == pytest.approx(60.0, abs=3.0)
            page.wait_for_function("document.querySelector('#swapB').value === '1'")
            page.select_option("#swapA", "0")
            page.click("#swapbtn")
            page.wait_for_selector("#confirm[open]")
            assert "Vehicles 0 and 1 exchange their slots" in page.inner_text("#confirm-text")
            assert "UNSIGNED" in page.inner_text("#confirm-sign")
            page.click("#confirm-ok")
            # the companions' answers on the page, and the plan with its legs
            li = page.wait_for_selector('#commands li[data-state="done"]', timeout=20_000)
            assert "all accepted" in li.inner_text(), li.inner_text()
            assert "vehicle 0: accepted" in li.inner_text() and "vehicle 1: accepted" in li.inner_text()
            plan = page.evaluate("S.frame.plan")
            assert plan["status"] in ("transition", "direct") and plan["answers"] == {"0": "accepted", "1": "accepted"}
            # the plan's slots: each vehicle's new slot is where the other one was
            legs = {leg["id"]: leg for leg in plan["legs"]}
            assert legs[0]["slot_ne_m"] == pytest.approx(p2, abs=3.0)
            assert legs[1]["slot_ne_m"] == pytest.approx(p1, abs=3.0)
            assert len(cell(page, 1, "digest")) == 8 and cell(page, 1, "digest") == cell(page, 2, "digest")
            wait_js(page, "S.frame.vehicles.some((v) => v.phase === 'transition' || v.phase === 'restoration')",
                    "the swap to be flown", 20)
            wait_js(page, "S.frame.vehicles.every((v) => v.speed_mps > 1.0)", "both vehicles moving", 20)
            screenshot(page, tmp_path, "web_swap_flying")
            # flown: both formed again, the slots exchanged, never within d_s
            wait_js(page, "S.frame.vehicles.every((v) => v.phase === 'formed') && "
                    "Math.abs(S.frame.vehicles[1].pos_ne_m[0] - S.frame.vehicles[0].pos_ne_m[0] - 60) < 8",
                    "the slots exchanged and formed", 60)
            q1, q2, _, _ = page.evaluate(_POS)
            assert q1 == pytest.approx(p2, abs=8.0) and q2 == pytest.approx(p1, abs=8.0)
            series = page.evaluate("S.series.pairs['1-2']")
            assert min(x for x in series if x is not None) > 26.0
            assert page.locator('#alerts li[data-kind="breach"]').count() == 0
            screenshot(page, tmp_path, "web_swap_done")
    finally:
        stop(procs)
        if serve is not None:
            serve.close()
        fleet.close()
