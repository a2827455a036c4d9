"""``fcfca-gcs serve --replay``: the straight shared log (ArduPilot SITL, vehicle 2 flown
through vehicle 1) on the page, in a real headless Chromium: the slider moves the
vehicles, the forecast re-run of the configuration is drawn where it predicted the
collision, and the breach of the flight is alerted at its moment."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcfca_uav.mavlink.frames import GeoPoint, geodetic_to_ned_m_many
from ground_station.logs import load_log

from web_helpers import Serve, browser_page, cell, screenshot, wait_js

pytestmark = pytest.mark.e2e


def _seek(page, t_rel_s: float) -> None:
    """Move the slider (as a person drags it) to the first frame at or after t_rel_s."""
    idx = page.evaluate(f"S.frames.findIndex((f) => f.t_s - S.t0 >= {t_rel_s})")
    assert idx >= 0
    page.locator("#slider").fill(str(idx))
    wait_js(page, f"S.index === {idx}", f"the page at frame {idx}", 5)


ZOOM = 18


def _tile_xy(lat: float, lon: float, z: int) -> tuple[int, int]:
    n = 2 ** z
    return (int((lon + 180.0) / 360.0 * n),
            int((1.0 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2.0 * n))


def _tiles(root, origin: GeoPoint, half_m: float = 400.0) -> list[tuple[int, int]]:
    """A field of tiles around ``origin`` (two greens in a checkerboard, a darker edge)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dlat = half_m / 111_000.0
    dlon = half_m / (111_000.0 * math.cos(math.radians(origin.lat_deg)))
    x0, y0 = _tile_xy(origin.lat_deg + dlat, origin.lon_deg - dlon, ZOOM)
    x1, y1 = _tile_xy(origin.lat_deg - dlat, origin.lon_deg + dlon, ZOOM)
    out = []
    for x in range(x0, x1 + 1):
        for y in range(y0, y1 + 1):
            img = np.zeros((256, 256, 3))
            img[:] = (0.36, 0.52, 0.33) if (x + y) % 2 else (0.42, 0.58, 0.36)
            img[:3, :] = img[:, :3] = (0.25, 0.35, 0.22)
            (root / str(ZOOM) / str(x)).mkdir(parents=True, exist_ok=True)
            plt.imsave(root / str(ZOOM) / str(x) / f"{y}.png", img)
            out.append((x, y))
    return out


def test_replay_slider_moves_the_vehicles_and_draws_the_forecast(tmp_path, shared_data):
    log_path = shared_data / "arducopter-swap-straight.tlog"
    origin = load_log(log_path.read_bytes()).origin
    tiles = _tiles(tmp_path / "tiles", origin)
    serve = Serve(["--replay", str(log_path), "--tiles", str(tmp_path / "tiles")], timeout_s=120)
    try:
        with browser_page(tmp_path) as page:
            page.goto(serve.url)
            wait_js(page, "S.frames.length > 400 && S.forecasts.length === 2", "the log's frames and forecasts", 30)
            assert "REPLAY arducopter-swap-straight.tlog" in page.inner_text("#mode")
            # the forecast list: the second configuration (65.4 s) forecasts FC(1,2), flown 0.08 m
            hit = page.locator("#forecasts li.hit")
            assert hit.count() == 1
            assert "t = 65.4 s: FC(1-2)" in hit.inner_text() and "flown 0.08 m" in hit.inner_text()
            assert "matches the flight" in hit.inner_text()
            # before the change: vehicle 2 holds 59.8 m south of vehicle 1
            _seek(page, 60.0)
            n2_before = float(cell(page, 2, "n"))
            assert n2_before == pytest.approx(-59.8, abs=0.5) and float(cell(page, 1, "n")) == pytest.approx(0.0, abs=0.5)
            assert page.evaluate("currentForecast().index") == 0
            # the slider to 70 s: vehicle 2 has flown north, the forecast of 65.4 s is in force
            _seek(page, 70.0)
            n2 = float(cell(page, 2, "n"))
            assert n2 > n2_before + 20.0
            fc = page.evaluate("currentForecast()")
            assert fc["index"] == 1 and [c["pair"] for c in fc["collisions"]] == ["1-2"]
            c = fc["collisions"][0]
            # where it predicted the collision: on vehicle 1's hold, at the predicted minimum
            assert c["predicted_min_m"] == pytest.approx(0.0, abs=0.1)
            assert c["at_ne_m"] == pytest.approx([0.0, 0.0], abs=0.5)
            assert 0.0 < c["s"] < 1.0
            assert page.locator('#alerts li[data-kind="breach"]').count() == 0
            # at the closest approach (73.9 s) the page raises the breach the flight had
            _seek(page, 73.9)
            alert = page.locator('#alerts li[data-kind="breach"][data-subject="1-2"]')
            assert alert.count() == 1 and "vehicles 1 and 2 are" in alert.inner_text()
            screenshot(page, tmp_path, "web_replay_breach")
            # the field's tiles are drawn under the formation, each where its corners are
            wait_js(page, "S.tilesDrawn >= 4", "the local tiles drawn", 10)
            x, y = tiles[len(tiles) // 2]
            n = 2 ** ZOOM
            lat = math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * y / n))))
            lon = x / n * 360.0 - 180.0
            want = geodetic_to_ned_m_many([lat], [lon], [origin.alt_m], origin)[0]
            got = page.evaluate(f"geoToNe(S.frame.origin, [{lat}, {lon}])")
            assert got == pytest.approx([want[0], want[1]], abs=0.05)
            # and back: the slider goes backwards too
            _seek(page, 60.0)
            assert float(cell(page, 2, "n")) == pytest.approx(n2_before, abs=0.5)
            # play runs the log forward by itself
            page.select_option("#speed", "16")
            page.click("#play")
            wait_js(page, "S.index > S.frames.findIndex((f) => f.t_s - S.t0 >= 64.0)", "the replay to play", 15)
            page.click("#play")
            assert not page.evaluate("S.playing")
            _seek(page, 69.0)
            screenshot(page, tmp_path, "web_replay_forecast")
    finally:
        serve.close()
