"""``fcfca-gcs serve``, live, in a real headless Chromium: sitl vehicles move on the
page and a vehicle flown onto another raises the breach alert there; with ``--bind``
the token guards the page, the stream and every command; a configuration file
uploaded on the page goes out signed with the station's key after its confirmation."""

from __future__ import annotations

import json
import os
import socket
import time
import urllib.error
import urllib.request

import pytest

from fcfca_uav.mavlink.codec import Encoder, mav

from gcs_helpers import HOME, Sink, copters, free_port, goto_fields
from test_gcs_command import FORMATION as CMD_FORMATION
from web_helpers import Serve, browser_page, cell, screenshot

pytestmark = pytest.mark.e2e

# the formation file of the command tests, here only uploaded (nobody flies it)
FORMATION = CMD_FORMATION.format(lat=HOME.lat_deg, lon=HOME.lon_deg, alt=HOME.alt_m, base=15600)


def _setpoint(sysid: int, north_m: float, east_m: float) -> bytes:
    return Encoder(250, 190).message("SET_POSITION_TARGET_GLOBAL_INT", **goto_fields(sysid, north_m, east_m))


def _num(text: str) -> float:
    return float(text)


def _map_png(path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(2.56, 2.56), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow([[0.2, 0.5], [0.6, 0.3]], cmap="Greens", vmin=0, vmax=2)
    ax.set_axis_off()
    fig.savefig(path)
    plt.close(fig)


def test_the_page_shows_the_vehicles_moving_and_a_breach(tmp_path):
    g = free_port()
    fleet = copters([(0.0, 0.0), (0.0, 60.0)], gcs_port=g)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    _map_png(tmp_path / "field.png")
    d = 0.0015  # a picture of the field around the homes (~170 m a side)
    bounds = f"{HOME.lat_deg - d / 2},{HOME.lon_deg - d},{HOME.lat_deg + d},{HOME.lon_deg + d * 1.5}"
    serve = None
    try:
        fleet.start_background(2.0)
        serve = Serve(["--link", f"udpin:127.0.0.1:{g}", "--d-s", "26", "--stale-s", "1.5", "--link-timeout-s", "2", "--map-image", str(tmp_path / "field.png"),
                       "--map-bounds", bounds])
        assert serve.token is None and serve.base.startswith("http://127.0.0.1:")  # loopback, no token
        with browser_page(tmp_path) as page:
            page.goto(serve.url)
            page.wait_for_selector('#vehicles tr[data-sysid="2"] td[data-field="mode"]:has-text("GUIDED")')
            page.wait_for_function("document.querySelectorAll('#vehicles tbody tr').length === 2")
            assert cell(page, 1, "armed") == "ARMED"
            assert page.locator("#alerts li.none").inner_text() == "no alert"
            e0 = _num(cell(page, 2, "e")) - _num(cell(page, 1, "e"))
            assert e0 == pytest.approx(60.0, abs=1.0)
            # the map picture arrived and is placed in the page's frame (metres from the origin)
            page.wait_for_function("S.mapImg !== null && S.frame.map !== undefined")
            m = page.evaluate("S.frame.map")
            assert m["ne_ne_m"][0] - m["sw_ne_m"][0] == pytest.approx(d * 1.5 * 111_200, rel=0.01)
            # fly vehicle 2 onto vehicle 1 (10 m east of it): it moves on the page ...
            tx.sendto(_setpoint(2, 0.0, 10.0), ("127.0.0.1", fleet.endpoint(1, "gcs").local_port))
            page.wait_for_function(
                "(() => { const e = (s) => Number(document.querySelector("
                "`#vehicles tr[data-sysid=\"${s}\"] td[data-field=\"e\"]`).textContent);"
                " return e(2) - e(1) < 50; })()", timeout=15_000)
            page.wait_for_function("S.frame.vehicles[1].trail_ne_m.length > 10")
            # ... and the breach is raised on the page, naming the pair and d_s
            alert = page.wait_for_selector('#alerts li[data-kind="breach"][data-subject="1-2"]', timeout=20_000)
            text = alert.inner_text()
            assert "vehicles 1 and 2 are" in text and "(d_s 26 m)" in text
            dist = float(text.split("are ")[1].split(" m apart")[0])
            assert dist < 26.0
            # the chart carries the pair's distance below d_s
            series = page.evaluate("S.series.pairs['1-2']")
            assert max(x for x in series if x is not None) > 55.0
            assert min(x for x in series if x is not None) < 26.0
            page.wait_for_function("S.frame.pairs[0].horizontal_m < 15")
            shot = screenshot(page, tmp_path, "web_live_breach")
            assert shot.stat().st_size > 20_000
            # the fleet stops: both vehicles go stale and the link is lost, on the page
            fleet.close()
            page.wait_for_selector('#alerts li[data-kind="stale"][data-subject="1"]', timeout=15_000)
            page.wait_for_selector('#alerts li[data-kind="stale"][data-subject="2"]')
            page.wait_for_selector(f'#alerts li[data-kind="link_lost"][data-subject="udpin:127.0.0.1:{g}"]')
            assert page.locator('#vehicles tr.stale').count() == 2
            assert page.locator('#alerts li[data-kind="breach"]').count() == 0  # old fixes are no breach
            screenshot(page, tmp_path, "web_live_stale")
    finally:
        tx.close()
        if serve is not None:
            serve.close()
        fleet.close()
    assert "Traceback" not in "".join(serve.stderr)


def _http(url: str, data: bytes | None = None, headers: dict | None = None) -> tuple[int, str]:
    req = urllib.request.Request(url, data=data, headers=headers or {}, method="POST" if data is not None else "GET")
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode()


def test_bind_needs_the_token_and_a_confirmed_upload_goes_out_signed(tmp_path):
    key = os.urandom(32)
    kf = tmp_path / "formation.key"
    kf.write_text(key.hex() + "\n")
    kf.chmod(0o600)
    cfg = tmp_path / "next.toml"
    cfg.write_text(FORMATION)
    sink = Sink(key)
    serve = Serve(["--bind", "127.0.0.1", "--key", str(kf), "--link", f"udpout:127.0.0.1:{sink.port}",
                   "--command-timeout", "1.5", "--link-timeout-s", "1.0"])
    try:
        tok = serve.token
        assert tok and len(tok) >= 20 and f"need the token {tok}" in "".join(serve.out)
        body = json.dumps({"swap": [0, 1]}).encode()
        jh = {"Content-Type": "application/json"}
        # without the token: no page, no stream, no command (and nothing is sent)
        assert _http(serve.base + "/")[0] == 403
        assert _http(serve.base + "/?token=wrong" + tok[5:])[0] == 403
        assert _http(serve.base + "/ws")[0] == 403
        assert _http(serve.base + "/api/command", body, jh)[0] == 403
        assert _http(serve.base + "/api/command?token=nope", body, jh)[0] == 403
        # with it, still only as JSON and from the station's own page
        assert _http(serve.base + f"/api/command?token={tok}", b"swap=0,1",
                     {"Content-Type": "application/x-www-form-urlencoded"})[0] == 415
        code, text = _http(serve.base + f"/api/command?token={tok}", body,
                           {**jh, "Origin": "http://evil.example"})
        assert code == 403 and "Origin" in text
        code, text = _http(serve.base + f"/api/command?token={tok}", json.dumps({"swap": [1, 1]}).encode(), jh)
        assert code == 400 and "swap B" in text
        time.sleep(0.3)
        assert sink.commands() == []
        # the vendored library is public; the page with the token works
        assert _http(serve.base + "/static/vendor/uplot/uPlot.iife.min.js")[0] == 200
        bad = tmp_path / "bad.toml"
        bad.write_text(FORMATION.replace("k_c = 1.0\n", ""))
        with browser_page(tmp_path) as page:
            page.goto(serve.url)
            page.wait_for_selector("#conn.on")
            assert page.locator("#signed").inner_text() == "commands signed"
            # the sink never answers: the link is lost, on the page as in the terminal view
            lost = page.wait_for_selector(f'#alerts li[data-kind="link_lost"][data-subject="udpout:127.0.0.1:{sink.port}"]')
            assert "no datagram yet for" in lost.inner_text()
            assert page.locator("#links .chip.lost").count() == 1
            # a file the loader refuses: the page says which key, and nothing is sent
            page.set_input_files("#cfgfile", str(bad))
            page.click("#cfgbtn")
            page.click("#confirm-ok")
            page.wait_for_selector('#cmderror:has-text("params.k_c")')
            assert "bad.toml" in page.inner_text("#cmderror")
            # a person picks the file, is asked to confirm, cancels: nothing is sent
            page.set_input_files("#cfgfile", str(cfg))
            page.click("#cfgbtn")
            page.wait_for_selector("#confirm[open]")
            assert "next.toml" in page.inner_text("#confirm-text")
            assert "signed" in page.inner_text("#confirm-sign")
            page.click("#confirm-cancel")
            page.wait_for_selector("#confirm", state="hidden")
            time.sleep(0.5)
            assert sink.commands() == []
            # then confirms: the command goes out, signed with the key, the file's targets in it
            page.click("#cfgbtn")
            page.wait_for_selector("#confirm[open]")
            screenshot(page, tmp_path, "web_command_confirm")
            page.click("#confirm-ok")
            li = page.wait_for_selector('#commands li[data-state="done"]', timeout=15_000)
            assert "next.toml (2 vehicles)" in li.inner_text()
            assert "NOT accepted by every companion" in li.inner_text()  # nobody answers here
            assert "vehicle 0: no answer" in li.inner_text()
            screenshot(page, tmp_path, "web_command_unanswered")
        cmds = sink.commands()
        assert cmds, "no signed FCFCA_FORMATION_COMMAND reached the sink"
        m = cmds[0]
        assert (m.get_srcSystem(), m.get_srcComponent()) == (255, 190)
        assert m.command == mav.FCFCA_COMMAND_NEW_CONFIGURATION and m.count == 2
        assert list(m.vehicle_ids[:2]) == [0, 1]
        assert list(m.target_n[:2]) == [0.0, 100.0] and list(m.target_e[:2]) == [0.0, 0.0]
        assert m.epoch >= int(time.time()) - 60 and len({c.epoch for c in cmds}) == 1
    finally:
        serve.close()
        sink.close()
