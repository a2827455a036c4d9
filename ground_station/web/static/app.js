// fcfca-gcs serve: the page. Frames come from the station over one websocket
// (ground_station/web/server.py); this file only draws them. North up, east right.
"use strict";

const token = new URLSearchParams(location.search).get("token");
const q = (s) => document.querySelector(s);
const PALETTE = ["#4fb3ff", "#ffb347", "#3ccf8e", "#e070ff", "#ff7a9c", "#f5e663", "#7ee0e0", "#c0a080"];
const S = {
  mode: "", dS: 26, frame: null, frames: [], forecasts: [], index: 0, playing: false,
  chart: null, chartKeys: "", series: { t: [], pairs: {} }, t0: null, view: null, mapImg: null, signed: false,
  colors: {}, lastTick: 0,
};

function color(sysid) {
  if (!(sysid in S.colors)) S.colors[sysid] = PALETTE[Object.keys(S.colors).length % PALETTE.length];
  return S.colors[sysid];
}
const esc = (t) => String(t).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
const fmt = (x, d = 1) => (x === null || x === undefined ? "-" : Number(x).toFixed(d));

// ------------------------------------------------------------------ connection
function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws` + (token ? `?token=${encodeURIComponent(token)}` : ""));
  ws.onopen = () => { q("#conn").textContent = "connected"; q("#conn").className = "badge conn on"; };
  ws.onclose = () => {
    q("#conn").textContent = "disconnected"; q("#conn").className = "badge conn off";
    if (S.mode === "live") setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "hello") hello(m);
    else if (m.type === "history") liveHistory(m.points);
    else if (m.type === "frame") liveFrame(m.frame);
    else if (m.type === "replay") replayData(m);
  };
}

function hello(m) {
  S.mode = m.mode; S.dS = m.d_s_m; S.signed = m.signed;
  document.body.dataset.mode = m.mode;
  const mode = q("#mode");
  mode.textContent = m.mode === "live" ? "LIVE" : `REPLAY ${m.log || ""}`;
  mode.className = "badge " + m.mode;
  const sg = q("#signed");
  if (m.mode === "live") {
    sg.textContent = m.signed ? "commands signed" : "UNSIGNED commands";
    sg.className = "badge " + (m.signed ? "signedok" : "unsigned");
  } else sg.style.display = "none";
  S.tiles = m.tiles;
  if (m.map && !S.mapImg) {
    const img = new Image();
    img.onload = () => { S.mapImg = img; draw(); };
    img.src = "/map/image" + (token ? `?token=${encodeURIComponent(token)}` : "");
  }
}

// ------------------------------------------------------------------ live
// the distances the station kept before this page opened (a reconnect starts afresh)
function liveHistory(points) {
  S.t0 = null; S.series = { t: [], pairs: {} };
  for (const [t, pairs] of points) addPoint(t, pairs.map(([a, b, d]) => ({ a, b, horizontal_m: d, fresh: d !== null })));
}

function addPoint(tAbs, pairs) {
  if (S.t0 === null) S.t0 = tAbs;
  if (S.series.t.length && tAbs - S.t0 <= S.series.t[S.series.t.length - 1]) return;
  S.series.t.push(tAbs - S.t0);
  const seen = new Set();
  for (const p of pairs) {
    const k = `${p.a}-${p.b}`;
    seen.add(k);
    if (!(k in S.series.pairs)) S.series.pairs[k] = S.series.t.slice(0, -1).map(() => null);
    S.series.pairs[k].push(p.fresh ? p.horizontal_m : null);
  }
  for (const k in S.series.pairs) if (!seen.has(k)) S.series.pairs[k].push(null);
}

function liveFrame(f) {
  S.frame = f;
  addPoint(f.t_s, f.pairs);
  const MAX = 1200;
  if (S.series.t.length > MAX) {
    S.series.t.shift();
    for (const k in S.series.pairs) S.series.pairs[k].shift();
  }
  document.body.dataset.frames = String(Number(document.body.dataset.frames) + 1);
  render(f);
  updateChart(null);
}

// ------------------------------------------------------------------ replay
function replayData(m) {
  S.frames = m.frames; S.forecasts = m.forecasts;
  if (!S.frames.length) return;
  S.t0 = S.frames[0].t_s;
  S.series.t = S.frames.map((f) => f.t_s - S.t0);
  const keys = new Set();
  for (const f of S.frames) for (const p of f.pairs) keys.add(`${p.a}-${p.b}`);
  for (const k of keys) S.series.pairs[k] = [];
  for (const f of S.frames) {
    const by = {};
    for (const p of f.pairs) by[`${p.a}-${p.b}`] = p.fresh ? p.horizontal_m : null;
    for (const k of keys) S.series.pairs[k].push(k in by ? by[k] : null);
  }
  const sl = q("#slider");
  sl.max = String(S.frames.length - 1);
  sl.value = "0";
  document.body.dataset.frames = String(S.frames.length);
  const ul = q("#forecasts");
  ul.textContent = "";
  if (!S.forecasts.length) ul.innerHTML = '<li class="muted">no configuration with a fix for every vehicle</li>';
  for (const fc of S.forecasts) {
    const li = document.createElement("li");
    li.dataset.index = fc.index;
    if (fc.collisions.length) li.classList.add("hit");
    const pm = Object.entries(fc.predicted_min_m).map(([k, v]) => `${k} ${fmt(v, 2)} m`).join(", ");
    const hits = fc.collisions.map((c) => `FC(${c.pair}) at (${fmt(c.at_ne_m[0])}, ${fmt(c.at_ne_m[1])}) m`
      + (c.observed_min_m !== null && c.observed_min_m !== undefined ? `, flown ${fmt(c.observed_min_m, 2)} m` : ""));
    li.innerHTML = `<b>#${fc.index}</b> t = ${fmt(fc.t_rel_s)} s: ${hits.length ? hits.join("; ") : "no collision forecast"}`
      + `<br><span class="muted">predicted min ${esc(pm)}; plan ${esc(fc.plan_status)}; `
      + `${fc.matches === true ? "matches the flight" : fc.matches === false ? "does NOT match the flight" : ""}</span>`;
    li.onclick = () => seekTime(fc.t_s);
    ul.appendChild(li);
  }
  seek(0);
}

function seek(i) {
  S.index = Math.max(0, Math.min(S.frames.length - 1, i));
  q("#slider").value = String(S.index);
  const f = S.frames[S.index];
  const end = S.frames[S.frames.length - 1].t_s - S.t0;
  q("#slidertime").textContent = `t = ${fmt(f.t_s - S.t0)} s / ${fmt(end)} s`;
  // trails from the frames before this one (the last 100 s of log time)
  const from = Math.max(0, S.index - 400);
  const trails = {};
  for (let k = from; k <= S.index; k++) {
    for (const v of S.frames[k].vehicles) if (v.pos_ne_m) (trails[v.sysid] = trails[v.sysid] || []).push(v.pos_ne_m);
  }
  for (const v of f.vehicles) v.trail_ne_m = trails[v.sysid] || [];
  S.frame = f;
  for (const li of document.querySelectorAll("#forecasts li")) {
    const fc = currentForecast();
    li.classList.toggle("current", !!fc && String(fc.index) === li.dataset.index);
  }
  render(f);
  updateChart(f.t_s - S.t0);
}

function seekTime(t) {
  let i = S.frames.findIndex((f) => f.t_s >= t);
  if (i < 0) i = S.frames.length - 1;
  seek(i);
}

function currentForecast() {
  if (!S.frame) return null;
  let cur = null;
  for (const fc of S.forecasts) if (fc.t_s <= S.frame.t_s + 1e-6) cur = fc;
  return cur;
}

function playLoop(ts) {
  if (!S.playing) return;
  if (S.lastTick && ts - S.lastTick > 0) {
    const speed = Number(q("#speed").value);
    const steps = Math.floor(((ts - S.lastTick) / 1000) * speed / 0.25);
    if (steps > 0) {
      S.lastTick = ts;
      if (S.index + steps >= S.frames.length - 1) { seek(S.frames.length - 1); togglePlay(false); return; }
      seek(S.index + steps);
    }
  } else S.lastTick = ts;
  requestAnimationFrame(playLoop);
}

function togglePlay(on) {
  S.playing = on === undefined ? !S.playing : on;
  q("#play").innerHTML = S.playing ? "&#10074;&#10074;" : "&#9654;";
  S.lastTick = 0;
  if (S.playing) requestAnimationFrame(playLoop);
}

// ------------------------------------------------------------------ panels
function render(f) {
  q("#clock").textContent = new Date(f.t_s * 1000).toISOString().substring(11, 21) + " UTC";
  const links = q("#links");
  links.textContent = "";
  for (const lk of f.links || []) {
    const c = document.createElement("span");
    c.className = "chip" + (lk.lost ? " lost" : "");
    c.textContent = `${lk.name} · ${lk.datagrams} dg` + (lk.bad_packets ? ` · ${lk.bad_packets} bad` : "")
      + (lk.signing_rejected ? ` · ${lk.signing_rejected} REJECTED` : "");
    links.appendChild(c);
  }
  renderAlerts(f);
  renderTable(f);
  renderPlan(f);
  if (S.mode === "live") renderCommands(f);
  draw();
}

function renderAlerts(f) {
  const ul = q("#alerts");
  ul.textContent = "";
  if (f.error) f.alerts = [{ kind: "link_lost", subject: "station", message: f.error }].concat(f.alerts);
  if (!f.alerts.length) {
    const li = document.createElement("li");
    li.className = "none"; li.textContent = "no alert";
    ul.appendChild(li);
  }
  for (const a of f.alerts) {
    const li = document.createElement("li");
    li.className = "kind-" + a.kind;
    li.dataset.kind = a.kind; li.dataset.subject = a.subject;
    const b = document.createElement("b");
    b.textContent = a.kind.replace("_", " ");
    li.appendChild(b);
    li.appendChild(document.createTextNode(a.message));
    ul.appendChild(li);
  }
}

function cell(tr, field, text, cls) {
  const td = document.createElement("td");
  td.dataset.field = field;
  if (cls) td.className = cls;
  td.textContent = text;
  tr.appendChild(td);
  return td;
}

function renderTable(f) {
  const tb = q("#vehicles tbody");
  tb.textContent = "";
  for (const v of f.vehicles) {
    const tr = document.createElement("tr");
    tr.dataset.sysid = v.sysid;
    if (v.stale) tr.className = "stale";
    const td = cell(tr, "vehicle", "");
    const dot = document.createElement("span");
    dot.className = "dot"; dot.style.background = color(v.sysid);
    td.appendChild(dot);
    td.appendChild(document.createTextNode(`${v.sysid}` + (v.formation_id !== null ? ` (id ${v.formation_id})` : "")
      + ` ${v.autopilot}`));
    cell(tr, "mode", v.mode);
    cell(tr, "armed", v.armed ? "ARMED" : "disarmed");
    cell(tr, "n", v.pos_ne_m ? fmt(v.pos_ne_m[0]) : "-");
    cell(tr, "e", v.pos_ne_m ? fmt(v.pos_ne_m[1]) : "-");
    cell(tr, "alt", fmt(v.relative_alt_m));
    cell(tr, "speed", fmt(v.speed_mps));
    cell(tr, "heading", fmt(v.heading_deg, 0));
    cell(tr, "hb_age", fmt(v.heartbeat_age_s));
    cell(tr, "loss", (100 * v.packet_loss).toFixed(1) + " %");
    cell(tr, "phase", v.phase || "-", "ph-" + (v.phase || "none"));
    const ans = v.plan_ack || "-";
    cell(tr, "plan", ans, ans.endsWith("accepted") ? "ack-accepted" : ans === "-" ? "" : "ack-other");
    cell(tr, "digest", v.digest ? v.digest.substring(0, 8) : "-");
    tb.appendChild(tr);
  }
}

function renderPlan(f) {
  const el = q("#plan");
  const p = f.plan;
  if (!p) { el.className = "plan muted"; el.textContent = f.legs && f.legs.length ? "initial slots of the formation file" : "no plan announced"; return; }
  el.className = "plan";
  const ans = Object.entries(p.answers).map(([k, v]) => `${k}: <span class="${v === "accepted" ? "ack-accepted" : "ack-other"}">${esc(v)}</span>`).join(", ");
  const vias = (l) => l.stages_ne_m || (l.via_ne_m ? [l.via_ne_m] : []);
  const legs = p.legs.map((l) => `${l.id}` + vias(l).map((v, k) => (k ? " &rarr;" : " via") + ` (${fmt(v[0])}, ${fmt(v[1])})`).join("")
    + ` &rarr; slot (${fmt(l.slot_ne_m[0])}, ${fmt(l.slot_ne_m[1])})`).join("<br>");
  el.innerHTML = `<b>epoch ${p.epoch}</b> by coordinator ${p.coordinator}: <b>${esc(p.status)}</b>`
    + (p.stages > 1 ? `, ${p.stages} stages` : "")
    + (p.digest ? ` <span class="mono muted">${p.digest.substring(0, 8)}</span>` : "")
    + `<br>answers: ${ans || "none yet"}<br><span class="mono">${legs}</span>`;
}

// ------------------------------------------------------------------ commands
function formationIds(f) {
  const ids = new Set();
  for (const c of f.companions || []) ids.add(c.id);
  for (const v of f.vehicles) if (v.formation_id !== null) ids.add(v.formation_id);
  return [...ids].sort((a, b) => a - b);
}

function fillSelect(sel, ids, pick) {
  const want = ids.join(",");
  if (sel.dataset.ids === want) return;
  const old = sel.value;
  sel.textContent = "";
  for (const id of ids) { const o = document.createElement("option"); o.value = id; o.textContent = `id ${id}`; sel.appendChild(o); }
  sel.dataset.ids = want;
  sel.value = old !== "" && ids.includes(Number(old)) ? old : (ids[pick] !== undefined ? String(ids[pick]) : "");
}

function renderCommands(f) {
  const ids = formationIds(f);
  fillSelect(q("#swapA"), ids, 0);
  fillSelect(q("#swapB"), ids, 1);
  const ul = q("#commands");
  ul.textContent = "";
  for (const c of (f.commands || []).slice().reverse()) {
    const li = document.createElement("li");
    li.dataset.id = c.id; li.dataset.state = c.state;
    li.className = c.state === "done" ? (c.all_accepted ? "done-ok" : "done-no") : c.state;
    const acks = (c.expected || []).map((v) => {
      const a = c.acks[String(v)];
      return `vehicle ${v}: <span class="${a === "accepted" ? "ack-accepted" : a ? "ack-other" : "muted"}">${esc(a || "no answer")}</span>`;
    }).join(", ");
    const verdict = c.state === "done" ? (c.all_accepted ? " &mdash; <b class=\"ack-accepted\">all accepted</b>" : " &mdash; <b class=\"ack-other\">NOT accepted by every companion</b>")
      : c.state === "failed" ? ` &mdash; ${esc(c.error)}` : " &mdash; sending&hellip;";
    li.innerHTML = `<b>#${c.id}</b> ${esc(c.what)}` + (c.epoch ? ` <span class="muted">epoch ${c.epoch}</span>` : "")
      + verdict + `<br>${acks}`;
    ul.appendChild(li);
  }
}

function confirmDialog(title, text) {
  return new Promise((resolve) => {
    const d = q("#confirm");
    q("#confirm-title").textContent = title;
    q("#confirm-text").textContent = text;
    q("#confirm-sign").textContent = S.signed ? "The command is signed with the station's formation key."
      : "The station has no key: the command goes out UNSIGNED.";
    d.onclose = () => resolve(d.returnValue === "ok");
    d.returnValue = "";
    d.showModal();
  });
}

async function post(body) {
  const r = await fetch("/api/command" + (token ? `?token=${encodeURIComponent(token)}` : ""), {
    method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
  });
  const j = await r.json();
  if (!r.ok) showError(j.error || `HTTP ${r.status}`);
  else q("#cmderror").hidden = true;
  return j;
}

function showError(msg) {
  const el = q("#cmderror");
  el.textContent = "refused: " + msg;
  el.hidden = false;
}

q("#swapbtn").onclick = async () => {
  const a = Number(q("#swapA").value), b = Number(q("#swapB").value);
  if (q("#swapA").value === "" || q("#swapB").value === "") return showError("no companion heard yet");
  if (a === b) return showError("pick two different vehicles");
  if (await confirmDialog("Swap slots?", `Vehicles ${a} and ${b} exchange their slots. The companions forecast, plan and fly the change.`)) {
    await post({ swap: [a, b] });
  }
};

q("#cfgbtn").onclick = async () => {
  const file = q("#cfgfile").files[0];
  if (!file) return showError("choose a formation file first");
  const text = await file.text();
  if (await confirmDialog("Send a new configuration?", `${file.name} (${text.length} bytes): every vehicle's new slot goes to the companions.`)) {
    await post({ formation_text: text, filename: file.name });
  }
};

q("#slider").oninput = (e) => { togglePlay(false); seek(Number(e.target.value)); };
q("#play").onclick = () => togglePlay();

// ------------------------------------------------------------------ chart
function updateChart(cursorT) {
  const keys = Object.keys(S.series.pairs).sort();
  const el = q("#chart");
  const data = [S.series.t, ...keys.map((k) => S.series.pairs[k]), S.series.t.map(() => S.dS)];
  const width = el.clientWidth || 400;
  if (!S.chart || S.chartKeys !== keys.join(",")) {
    if (S.chart) S.chart.destroy();
    S.chartKeys = keys.join(",");
    const series = [{ label: "t s", value: (u, v) => (v === null ? "-" : v.toFixed(1)) }];
    for (const k of keys) {
      const [a, b] = k.split("-").map(Number);
      series.push({ label: k, stroke: pairColor(a, b), width: 2, value: (u, v) => (v === null ? "-" : v.toFixed(1) + " m") });
    }
    series.push({ label: "d_s", stroke: "#ff5c5c", width: 1.5, dash: [6, 4], points: { show: false }, value: () => S.dS + " m" });
    S.chart = new uPlot({
      width, height: 190, series, legend: { live: true },
      scales: { x: { time: false }, y: { range: (u, lo, hi) => [0, Math.max(hi || 0, S.dS * 2) * 1.08] } },
      axes: [
        { stroke: "#7d8a99", grid: { stroke: "#222c37" }, ticks: { stroke: "#2a3440" }, label: "t (s)", labelSize: 14, size: 32 },
        { stroke: "#7d8a99", grid: { stroke: "#222c37" }, ticks: { stroke: "#2a3440" }, size: 42 },
      ],
      hooks: { draw: [(u) => chartOverlay(u)] },
    }, data, el);
  } else S.chart.setData(data);
  S.chartCursor = cursorT;
  if (cursorT !== null) S.chart.redraw(false, false);
}

const PAIR_PALETTE = ["#e6edf5", "#7ee0e0", "#f5e663", "#ff7a9c", "#9be07e", "#c0a0ff", "#ffb347", "#4fb3ff"];
function pairColor(a, b) {
  const k = `${a}-${b}`;
  S.pairColors = S.pairColors || {};
  if (!(k in S.pairColors)) S.pairColors[k] = PAIR_PALETTE[Object.keys(S.pairColors).length % PAIR_PALETTE.length];
  return S.pairColors[k];
}

function chartOverlay(u) {
  const ctx = u.ctx;
  const y = u.valToPos(S.dS, "y", true);
  ctx.save();
  ctx.fillStyle = "rgba(255, 92, 92, 0.10)";
  ctx.fillRect(u.bbox.left, y, u.bbox.width, u.bbox.top + u.bbox.height - y);
  if (S.chartCursor !== null && S.chartCursor !== undefined) {
    const x = u.valToPos(S.chartCursor, "x", true);
    ctx.strokeStyle = "#b9a6ff"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.stroke();
  }
  ctx.restore();
}

// ------------------------------------------------------------------ map
// Local tiles (Web Mercator) on the page's tangent plane: geodetic <-> metres by the
// WGS-84 radii of curvature at the origin (exact enough over a field of a few km).
const WGS_A = 6378137.0, WGS_E2 = 6.69437999014e-3;
function radii(lat0) {
  const s = Math.sin((lat0 * Math.PI) / 180), d = 1 - WGS_E2 * s * s;
  return { m: (WGS_A * (1 - WGS_E2)) / Math.pow(d, 1.5), n: WGS_A / Math.sqrt(d) };
}
function neToGeo(o, ne) {
  const r = radii(o[0]);
  return [o[0] + (ne[0] / r.m) * (180 / Math.PI), o[1] + (ne[1] / (r.n * Math.cos((o[0] * Math.PI) / 180))) * (180 / Math.PI)];
}
function geoToNe(o, ll) {
  const r = radii(o[0]);
  return [((ll[0] - o[0]) * Math.PI / 180) * r.m, ((ll[1] - o[1]) * Math.PI / 180) * r.n * Math.cos((o[0] * Math.PI) / 180)];
}
const tileX = (lon, z) => ((lon + 180) / 360) * 2 ** z;
const tileY = (lat, z) => { const r = (lat * Math.PI) / 180; return ((1 - Math.log(Math.tan(r) + 1 / Math.cos(r)) / Math.PI) / 2) * 2 ** z; };
const tileLon = (x, z) => (x / 2 ** z) * 360 - 180;
const tileLat = (y, z) => (Math.atan(Math.sinh(Math.PI * (1 - (2 * y) / 2 ** z))) * 180) / Math.PI;

function drawTiles(ctx, f, P, box) {
  const z = S.tiles.zoom, o = f.origin;
  const nw = neToGeo(o, [box.n1, box.e0]), se = neToGeo(o, [box.n0, box.e1]);
  const x0 = Math.floor(tileX(nw[1], z)), x1 = Math.floor(tileX(se[1], z));
  const y0 = Math.floor(tileY(nw[0], z)), y1 = Math.floor(tileY(se[0], z));
  if ((x1 - x0 + 1) * (y1 - y0 + 1) > 144) return;  // zoomed far out: too many tiles of this level
  S.tileCache = S.tileCache || {};
  S.tilesDrawn = 0;
  for (let x = x0; x <= x1; x++) for (let y = y0; y <= y1; y++) {
    const key = `${z}/${x}/${y}`;
    let img = S.tileCache[key];
    if (!img) {
      img = new Image();
      img.onload = () => draw();
      img.onerror = () => { img.failed = true; };
      img.src = `/tiles/${key}` + (token ? `?token=${encodeURIComponent(token)}` : "");
      S.tileCache[key] = img;
    }
    if (!img.complete || img.failed || !img.naturalWidth) continue;
    const [xa, ya] = P(geoToNe(o, [tileLat(y, z), tileLon(x, z)]));
    const [xb, yb] = P(geoToNe(o, [tileLat(y + 1, z), tileLon(x + 1, z)]));
    ctx.drawImage(img, xa, ya, xb - xa, yb - ya);
    S.tilesDrawn++;
  }
}

function label(ctx, text, x, y, fill, font) {
  ctx.font = font;
  ctx.lineJoin = "round"; ctx.lineWidth = 3.5; ctx.strokeStyle = "rgba(11,15,19,0.85)";
  ctx.strokeText(text, x, y);
  ctx.fillStyle = fill;
  ctx.fillText(text, x, y);
}

function niceStep(span) {
  const raw = span / 8;
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (raw <= m * p) return m * p;
  return 10 * p;
}

function fitView(f, w, h) {
  const pts = [];
  for (const v of f.vehicles) {
    if (v.pos_ne_m) pts.push(v.pos_ne_m);
    for (const p of v.trail_ne_m || []) pts.push(p);
  }
  for (const l of f.legs || []) {
    for (const k of ["from_ne_m", "via_ne_m", "slot_ne_m"]) if (l[k]) pts.push(l[k]);
    for (const v of l.stages_ne_m || []) pts.push(v);
  }
  const fc = S.mode === "replay" ? currentForecast() : null;
  if (fc) for (const p of fc.paths) { pts.push(p.from_ne_m); pts.push(p.to_ne_m); }
  if (!pts.length) return S.view;
  let n0 = Infinity, n1 = -Infinity, e0 = Infinity, e1 = -Infinity;
  for (const [n, e] of pts) { n0 = Math.min(n0, n); n1 = Math.max(n1, n); e0 = Math.min(e0, e); e1 = Math.max(e1, e); }
  const pad = S.dS * 1.2;
  n0 -= pad; n1 += pad; e0 -= pad; e1 += pad;
  const scale = Math.min(w / (e1 - e0), h / (n1 - n0));
  const target = { cn: (n0 + n1) / 2, ce: (e0 + e1) / 2, scale };
  const v = S.view;
  // keep the view while everything fits in it and it is not much too large: no jitter
  if (v && v.w === w && v.h === h && scale >= v.scale && scale < v.scale * 1.6) {
    const halfE = w / 2 / v.scale, halfN = h / 2 / v.scale;
    if (e0 >= v.ce - halfE && e1 <= v.ce + halfE && n0 >= v.cn - halfN && n1 <= v.cn + halfN) return v;
  }
  // zoom out a little more than needed, so a growing formation does not refit every frame
  return { ...target, scale: target.scale / 1.15, w, h };
}

function draw() {
  const f = S.frame;
  const cv = q("#map");
  const dpr = window.devicePixelRatio || 1;
  const w = cv.clientWidth, h = cv.clientHeight;
  if (cv.width !== Math.round(w * dpr) || cv.height !== Math.round(h * dpr)) { cv.width = Math.round(w * dpr); cv.height = Math.round(h * dpr); }
  const ctx = cv.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.fillStyle = "#131a21";
  ctx.fillRect(0, 0, w, h);
  if (!f) return;
  S.view = fitView(f, w, h) || { cn: 0, ce: 0, scale: 2, w, h };
  const V = S.view;
  const X = (e) => w / 2 + (e - V.ce) * V.scale;
  const Y = (n) => h / 2 - (n - V.cn) * V.scale;
  const P = (ne) => [X(ne[1]), Y(ne[0])];

  const eA = V.ce - w / 2 / V.scale, eB = V.ce + w / 2 / V.scale, nA = V.cn - h / 2 / V.scale, nB = V.cn + h / 2 / V.scale;
  if (S.tiles && f.origin) drawTiles(ctx, f, P, { n0: nA, n1: nB, e0: eA, e1: eB });
  if (S.mapImg && f.map) {
    const [x0, y0] = P(f.map.ne_ne_m.length ? [f.map.ne_ne_m[0], f.map.sw_ne_m[1]] : [0, 0]);
    const [x1, y1] = P([f.map.sw_ne_m[0], f.map.ne_ne_m[1]]);
    ctx.globalAlpha = 0.85;
    ctx.drawImage(S.mapImg, x0, y0, x1 - x0, y1 - y0);
    ctx.globalAlpha = 1;
  }
  // grid
  const step = niceStep(w / V.scale);
  ctx.strokeStyle = S.mapImg || S.tilesDrawn ? "rgba(255,255,255,0.15)" : "#1e2731";
  ctx.lineWidth = 1;
  ctx.fillStyle = "#5d6b7a";
  ctx.font = "10px DejaVu Sans Mono, monospace";
  const gridE = [], gridN = [];
  for (let e = Math.ceil(eA / step) * step; e <= eB; e += step) gridE.push(e);
  for (let n = Math.ceil(nA / step) * step; n <= nB; n += step) gridN.push(n);
  for (const e of gridE) { ctx.beginPath(); ctx.moveTo(X(e), 0); ctx.lineTo(X(e), h); ctx.stroke(); }
  for (const n of gridN) { ctx.beginPath(); ctx.moveTo(0, Y(n)); ctx.lineTo(w, Y(n)); ctx.stroke(); }
  for (const e of gridE) label(ctx, `E ${Math.round(e)}`, X(e) + 3, h - 6, "#8a97a6", "10px DejaVu Sans Mono, monospace");
  for (const n of gridN) if (Y(n) < h - 20) label(ctx, `N ${Math.round(n)}`, 4, Y(n) - 3, "#8a97a6", "10px DejaVu Sans Mono, monospace");
  // north arrow and scale bar
  ctx.fillStyle = "#9aa7b5"; ctx.strokeStyle = "#9aa7b5";
  ctx.beginPath(); ctx.moveTo(w - 24, 40); ctx.lineTo(w - 30, 56); ctx.lineTo(w - 24, 52); ctx.lineTo(w - 18, 56); ctx.closePath(); ctx.fill();
  label(ctx, "N", w - 28, 36, "#c3ccd6", "bold 12px DejaVu Sans, sans-serif");
  const bar = step * V.scale;
  ctx.lineWidth = 2; ctx.strokeStyle = "#c3ccd6";
  ctx.beginPath(); ctx.moveTo(w - 20 - bar, h - 22); ctx.lineTo(w - 20, h - 22); ctx.stroke();
  label(ctx, `${step} m`, w - 20 - bar, h - 28, "#c3ccd6", "11px DejaVu Sans, sans-serif");

  if (!f.vehicles.some((v) => v.pos_ne_m)) {
    ctx.textAlign = "center";
    label(ctx, S.mode === "live" ? "waiting for vehicle positions on the links\u2026" : "no vehicle position yet in the log",
      w / 2, h / 2, "#9aa7b5", "14px DejaVu Sans, sans-serif");
    ctx.textAlign = "left";
  }
  const byId = {};
  for (const v of f.vehicles) byId[v.sysid] = v;

  // forecast re-run (replay): predicted straight paths and where they meet
  const fc = S.mode === "replay" ? currentForecast() : null;
  if (fc) {
    ctx.setLineDash([2, 5]); ctx.lineWidth = 1.5;
    for (const p of fc.paths) {
      ctx.strokeStyle = color(p.sysid);
      const [x0, y0] = P(p.from_ne_m), [x1, y1] = P(p.to_ne_m);
      ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1); ctx.stroke();
    }
    ctx.setLineDash([]);
    for (const c of fc.collisions) {
      const [x, y] = P(c.at_ne_m);
      ctx.strokeStyle = "rgba(255,92,92,0.9)"; ctx.fillStyle = "rgba(255,92,92,0.18)";
      for (const q2 of [c.a_ne_m, c.b_ne_m]) {
        const [xa, ya] = P(q2);
        ctx.beginPath(); ctx.arc(xa, ya, (S.dS / 2) * V.scale, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
      }
      ctx.lineWidth = 3;
      ctx.beginPath(); ctx.moveTo(x - 8, y - 8); ctx.lineTo(x + 8, y + 8); ctx.moveTo(x + 8, y - 8); ctx.lineTo(x - 8, y + 8); ctx.stroke();
      ctx.textAlign = "center";
      label(ctx, `forecast collision ${c.pair}: min ${fmt(c.predicted_min_m, 2)} m`, x, y - (S.dS / 2) * V.scale - 8,
        "#ff8080", "bold 12px DejaVu Sans, sans-serif");
      ctx.textAlign = "left";
    }
  }
  // planned legs, transition targets, slots (a replay's configuration: its targets)
  const legs = (f.legs || []).slice();
  if (fc && !legs.length) for (const p of fc.paths) legs.push({ id: p.sysid, sysid: p.sysid, slot_ne_m: p.to_ne_m });
  for (const l of legs) {
    const col = l.sysid !== null && l.sysid !== undefined ? color(l.sysid) : "#aaa";
    ctx.strokeStyle = col; ctx.lineWidth = 1.5; ctx.setLineDash([7, 5]);
    const pts = [l.from_ne_m, ...(l.stages_ne_m || [l.via_ne_m]), l.slot_ne_m].filter((p) => p);
    if (pts.length > 1) {
      ctx.beginPath();
      pts.forEach((p, k) => { const [x, y] = P(p); if (k) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
      ctx.stroke();
    }
    ctx.setLineDash([]);
    for (const v of (l.stages_ne_m || [l.via_ne_m]).filter((p) => p)) {
      const [x, y] = P(v);
      ctx.beginPath(); ctx.moveTo(x, y - 7); ctx.lineTo(x + 7, y); ctx.lineTo(x, y + 7); ctx.lineTo(x - 7, y); ctx.closePath(); ctx.stroke();
    }
    const [x, y] = P(l.slot_ne_m);
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(x, y, 7, 0, 2 * Math.PI); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(x - 4, y); ctx.lineTo(x + 4, y); ctx.moveTo(x, y - 4); ctx.lineTo(x, y + 4); ctx.stroke();
    label(ctx, `slot ${l.id}`, x + 10, y + 14, col, "11px DejaVu Sans, sans-serif");
  }
  // pairs: a line and the distance for pairs closer than 2 d_s, red when breached
  for (const p of f.pairs) {
    const a = byId[p.a], b = byId[p.b];
    if (!a || !b || !a.pos_ne_m || !b.pos_ne_m || p.horizontal_m > 2 * S.dS) continue;
    const [xa, ya] = P(a.pos_ne_m), [xb, yb] = P(b.pos_ne_m);
    ctx.strokeStyle = p.breach ? "#ff5c5c" : "rgba(200,210,220,0.35)"; ctx.lineWidth = p.breach ? 3 : 1;
    ctx.beginPath(); ctx.moveTo(xa, ya); ctx.lineTo(xb, yb); ctx.stroke();
    ctx.textAlign = "center";
    label(ctx, `${fmt(p.horizontal_m)} m` + (p.breach ? " < d_s" : ""), (xa + xb) / 2, (ya + yb) / 2 + 28,
      p.breach ? "#ff8080" : "#c3ccd6", (p.breach ? "bold " : "") + "12px DejaVu Sans, sans-serif");
    ctx.textAlign = "left";
  }
  // vehicles: trail, d_s/2 disc, heading arrow, label
  for (const v of f.vehicles) {
    if (!v.pos_ne_m) continue;
    const col = color(v.sysid);
    const tr = v.trail_ne_m || [];
    if (tr.length > 1) {
      ctx.strokeStyle = col; ctx.globalAlpha = 0.55; ctx.lineWidth = 2;
      ctx.beginPath();
      tr.forEach((p, k) => { const [x, y] = P(p); if (k) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
      ctx.stroke(); ctx.globalAlpha = 1;
    }
    const [x, y] = P(v.pos_ne_m);
    const breach = f.pairs.some((p) => p.breach && (p.a === v.sysid || p.b === v.sysid));
    ctx.fillStyle = breach ? "rgba(255,92,92,0.16)" : "rgba(120,160,200,0.07)";
    ctx.strokeStyle = breach ? "rgba(255,92,92,0.8)" : "rgba(150,170,190,0.45)";
    ctx.setLineDash([4, 4]); ctx.lineWidth = 1;
    ctx.beginPath(); ctx.arc(x, y, (S.dS / 2) * V.scale, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    ctx.setLineDash([]);
    if (v.vel_ne_mps && Math.hypot(v.vel_ne_mps[0], v.vel_ne_mps[1]) > 0.3) {
      const [xv, yv] = P([v.pos_ne_m[0] + 3 * v.vel_ne_mps[0], v.pos_ne_m[1] + 3 * v.vel_ne_mps[1]]);
      ctx.strokeStyle = col; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(xv, yv); ctx.stroke();
    }
    const hd = ((v.heading_deg || 0) * Math.PI) / 180;
    ctx.save(); ctx.translate(x, y); ctx.rotate(hd);
    ctx.fillStyle = v.stale ? "#6b7785" : col; ctx.strokeStyle = "#0b0f13"; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.moveTo(0, -13); ctx.lineTo(9, 10); ctx.lineTo(0, 5); ctx.lineTo(-9, 10); ctx.closePath();
    ctx.fill(); ctx.stroke(); ctx.restore();
    // the label on the side with no other vehicle close by
    const crowded = f.vehicles.some((o) => o !== v && o.pos_ne_m && (() => {
      const [xo, yo] = P(o.pos_ne_m);
      return xo > x && xo - x < 150 && Math.abs(yo - y) < 30;
    })());
    const lx = crowded ? x - 14 : x + 14;
    ctx.textAlign = crowded ? "right" : "left";
    label(ctx, `${v.sysid}` + (v.formation_id !== null ? ` · id ${v.formation_id}` : ""), lx, y - 4, "#e6edf5",
      "bold 12px DejaVu Sans, sans-serif");
    label(ctx, `${v.phase || v.mode} · ${fmt(v.speed_mps)} m/s`, lx, y + 10, "#b4bfcc", "11px DejaVu Sans, sans-serif");
    ctx.textAlign = "left";
  }
}

window.addEventListener("resize", () => { S.view = null; draw(); if (S.chart) S.chart.setSize({ width: q("#chart").clientWidth, height: 190 }); });
connect();
