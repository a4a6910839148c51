"""The dashboard's two pages (:mod:`chainwatch.monitor.dashboard`): HTML with inline CSS and
script, drawn on canvases, no library and no network; ``%NAME%`` and ``%ID%`` are filled in."""

from __future__ import annotations

__all__ = ["CONVEYOR_PAGE", "FLEET_PAGE"]

_STYLE = """
body{font:15px/1.4 system-ui,sans-serif;margin:0;background:#101418;color:#e8eaed}
header{display:flex;gap:1.5em;align-items:baseline;padding:.6em 1em;background:#1b2128}
h1{font-size:1.3em;margin:0} a{color:#8ab4f8}
main{display:grid;grid-template-columns:2fr 1fr;gap:1em;padding:1em}
section{background:#1b2128;border-radius:6px;padding:.6em .8em}
h2{font-size:1em;margin:.1em 0 .5em;color:#aab}
table{border-collapse:collapse;width:100%} td,th{padding:.25em .5em;text-align:left;
border-bottom:1px solid #2c333b} th{color:#99a}
.state{padding:.1em .6em;border-radius:1em;font-weight:600}
.running{background:#1e5631}.arming{background:#5a4a12}.alarm{background:#8b1a1a}
.stale{background:#444}.waiting{background:#333}
.raised{color:#ff6b6b;font-weight:600}.acknowledged{color:#f5c542}.cleared{color:#7bd88f}
canvas{width:100%;background:#0c0f12;border-radius:4px}
button{background:#2d5bd7;color:#fff;border:0;border-radius:4px;padding:.25em .8em;cursor:pointer}
input{background:#0c0f12;color:#e8eaed;border:1px solid #39424c;border-radius:4px;padding:.2em}
.num{font-variant-numeric:tabular-nums}
"""

FLEET_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>chainwatch fleet %NAME%</title>
<style>""" + _STYLE + """</style></head>
<body data-updates="0">
<header><h1>chainwatch: fleet of %NAME%</h1><span id="clock" class="num"></span></header>
<main style="grid-template-columns:1fr"><section><h2>Conveyors</h2>
<table id="fleet"><thead><tr><th>conveyor</th><th>state</th><th>source</th><th>lag (s)</th>
<th>sensor faults</th><th>last alarm</th><th>frames</th><th>dropped</th></tr></thead>
<tbody></tbody></table></section></main>
<script>
"use strict";
function esc(s){return String(s).replace(/[&<>"]/g,c=>({"&":"&amp;","<":"&lt;",">":"&gt;",
 '"':"&quot;"}[c]));}
async function refresh(){
  const r = await fetch("/api/fleet"); const d = await r.json();
  const rows = d.conveyors.map(c => {
    const a = c.last_alarm ? `${esc(c.last_alarm.type)} ${esc(c.last_alarm.side)} point
      ${esc(c.last_alarm.point)} (${c.last_alarm.metres == null ? "?" :
      c.last_alarm.metres.toFixed(1)} m)` : "";
    const drop = (c.counts.duplicate||0)+(c.counts.late||0)+(c.counts.malformed||0);
    return `<tr><td><a href="/conveyor/${esc(c.id)}">${esc(c.id)}</a></td>
      <td><span class="state ${esc(c.state)}">${esc(c.state)}</span></td>
      <td>${esc(c.source)}${c.owned ? "" : " (another monitor)"}</td>
      <td class="num">${c.lag_s == null ? "" : c.lag_s.toFixed(2)}</td>
      <td>${esc(c.sensor_faults.join(", "))}</td><td>${a}</td>
      <td class="num">${c.counts.frames||0}</td><td class="num">${drop}</td></tr>`;});
  document.querySelector("#fleet tbody").innerHTML = rows.join("");
  document.getElementById("clock").textContent = new Date().toISOString();
  document.body.dataset.updates = Number(document.body.dataset.updates) + 1;
}
refresh(); setInterval(refresh, 1000);
</script></body></html>
"""

CONVEYOR_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>chainwatch %ID%</title>
<style>""" + _STYLE + """</style></head>
<body data-tension-updates="0" data-alarms="0">
<header><h1>%ID%</h1><span id="state" class="state waiting">waiting</span>
<span id="source"></span><span id="lag" class="num"></span><a href="/">fleet</a>
<label>name <input id="who" size="12" placeholder="who acknowledges"></label></header>
<main>
<section><h2>Tension along the chain (kN) over metres from the tail sprocket &mdash; band
&plusmn;2&sigma;, dots the sensors' readings</h2><canvas id="dist" width="900" height="300">
</canvas></section>
<section><h2>Alarms</h2><table id="alarms"><thead><tr><th>time (UTC)</th><th>what</th>
<th>where</th><th>severity</th><th>state</th><th></th></tr></thead><tbody></tbody></table>
</section>
<section><h2>Last minute: tension (colour) over metres (across) and time (down, newest on
top)</h2><canvas id="heat" width="900" height="240"></canvas></section>
<section><h2>Drives</h2><table id="drives"><tbody></tbody></table>
<h2>Sensor health</h2><div id="health">no sensor fault</div>
<h2>Data source</h2><div id="counts" class="num"></div></section>
</main>
<script>
"use strict";
const ID = "%ID%";
let L = null, heat = [], last = null;
const colours = {left: "#8ab4f8", right: "#f28b82"};
function esc(s){return String(s).replace(/[&<>"]/g,c=>({"&":"&amp;","<":"&lt;",">":"&gt;",
 '"':"&quot;"}[c]));}
function axes(ctx, w, h, x0, x1, y0, y1, pad){
  ctx.strokeStyle = "#39424c"; ctx.fillStyle = "#99a"; ctx.font = "12px sans-serif";
  ctx.beginPath(); ctx.moveTo(pad, h - pad); ctx.lineTo(w - 5, h - pad);
  ctx.moveTo(pad, 5); ctx.lineTo(pad, h - pad); ctx.stroke();
  for (let i = 0; i <= 5; i++) {
    const x = x0 + (x1 - x0) * i / 5, px = pad + (w - pad - 5) * i / 5;
    ctx.fillText(x.toFixed(0) + " m", Math.min(px - 10, w - 40), h - pad + 14);
    const y = y0 + (y1 - y0) * i / 5, py = h - pad - (h - pad - 5) * i / 5;
    ctx.fillText((y / 1e3).toFixed(0), 2, py + 4);
  }
}
function drawDist(){
  if (!L || !last) return;
  const c = document.getElementById("dist"), ctx = c.getContext("2d");
  const w = c.width, h = c.height, pad = 40; ctx.clearRect(0, 0, w, h);
  const xs = L.points_m, x1 = Math.max(...xs);
  let lo = Infinity, hi = -Infinity;
  for (const s of L.sides) { if (!last[s]) continue;
    last[s].forEach((v, i) => { const sg = 2 * ((L.sigma[s] || [])[i] || 0);
      lo = Math.min(lo, v - sg); hi = Math.max(hi, v + sg); }); }
  if (!isFinite(lo)) return;
  lo = Math.min(0, lo); hi = hi * 1.05 + 1;
  const X = x => pad + (w - pad - 5) * x / x1;
  const Y = y => h - pad - (h - pad - 5) * (y - lo) / (hi - lo);
  axes(ctx, w, h, 0, x1, lo, hi, pad);
  ctx.strokeStyle = "#555"; ctx.setLineDash([4, 4]); ctx.beginPath();
  ctx.moveTo(X(L.head_m), 5); ctx.lineTo(X(L.head_m), h - pad); ctx.stroke(); ctx.setLineDash([]);
  ctx.fillStyle = "#99a"; ctx.fillText("head sprocket", X(L.head_m) + 4, 16);
  for (const s of L.sides) {
    const v = last[s]; if (!v) continue; const sg = L.sigma[s];
    if (sg) { ctx.fillStyle = colours[s] + "33"; ctx.beginPath();
      xs.forEach((x, i) => ctx.lineTo(X(x), Y(v[i] + 2 * sg[i])));
      for (let i = xs.length - 1; i >= 0; i--) ctx.lineTo(X(xs[i]), Y(v[i] - 2 * sg[i]));
      ctx.closePath(); ctx.fill(); }
    ctx.strokeStyle = colours[s]; ctx.lineWidth = 2; ctx.beginPath();
    xs.forEach((x, i) => i ? ctx.lineTo(X(x), Y(v[i])) : ctx.moveTo(X(x), Y(v[i])));
    ctx.stroke(); ctx.lineWidth = 1;
    const m = (last.measured || {})[s] || [];
    ctx.fillStyle = colours[s];
    L.sensors[s].forEach((p, j) => { const y = m[j]; if (y == null) return;
      ctx.beginPath(); ctx.arc(X(xs[p - 1]), Y(y), 4, 0, 7); ctx.fill(); });
    ctx.fillText(s + " chain", w - 90, s === "left" ? 16 : 30);
  }
}
function drawHeat(){
  if (!L || !heat.length) return;
  const c = document.getElementById("heat"), ctx = c.getContext("2d");
  const s = L.sides[0], rows = heat.filter(r => r[s]);
  if (!rows.length) return;
  let lo = Infinity, hi = -Infinity;
  rows.forEach(r => r[s].forEach(v => { lo = Math.min(lo, v); hi = Math.max(hi, v); }));
  // one pixel a point and a row (newest on top), scaled up: cheap for the browser
  const n = L.n, img = new ImageData(n, rows.length);
  rows.forEach((r, k) => r[s].forEach((v, i) => {
    const f = hi > lo ? (v - lo) / (hi - lo) : 0.5, o = 4 * ((rows.length - 1 - k) * n + i);
    img.data[o] = Math.round(255 * Math.min(1, 2 * f));
    img.data[o + 1] = Math.round(255 * (1 - Math.abs(2 * f - 1)));
    img.data[o + 2] = Math.round(255 * Math.max(0, 1 - 2 * f)); img.data[o + 3] = 255; }));
  const off = document.createElement("canvas"); off.width = n; off.height = rows.length;
  off.getContext("2d").putImageData(img, 0, 0);
  ctx.imageSmoothingEnabled = false;
  ctx.clearRect(0, 0, c.width, c.height);
  ctx.drawImage(off, 0, 0, c.width, c.height);
  ctx.fillStyle = "#fff"; ctx.font = "12px sans-serif";
  ctx.fillText(`${s} chain, ${(lo / 1e3).toFixed(0)}..${(hi / 1e3).toFixed(0)} kN (blue..red)`,
               6, 14);
}
async function loadAlarms(){
  const r = await fetch("/api/alarms?conveyor=" + encodeURIComponent(ID));
  const rows = await r.json();
  document.body.dataset.alarms = rows.length;
  document.querySelector("#alarms tbody").innerHTML = rows.slice().reverse().map(a => {
    const unit = a.severity_unit || "";
    const sev = a.severity == null ? "" : (unit === "N" ?
      (a.severity / 1e3).toFixed(1) + " kN" : a.severity.toFixed(2) + " " + unit);
    const where = a.point == null ? esc(a.side || "") : `${esc(a.side)} point ${a.point}` +
      (a.tail_distance_m == null ? "" : ` (${a.tail_distance_m.toFixed(1)} m)`);
    const btn = a.state === "raised" ?
      `<button data-ack="${esc(a.id)}">Acknowledge</button>` : "";
    return `<tr class="alarm-row" data-id="${esc(a.id)}"><td>${esc(a.time_iso || "")}</td>
      <td>${esc(a.subtype || a.type)}</td><td>${where}</td><td>${sev}</td>
      <td class="${esc(a.state)}">${esc(a.state)}</td><td>${btn}</td></tr>`; }).join("");
}
document.addEventListener("click", async ev => {
  const id = ev.target.dataset && ev.target.dataset.ack; if (!id) return;
  const who = document.getElementById("who").value.trim() || "control room";
  const r = await fetch(`/api/alarms/${id}/ack`, {method: "POST",
    headers: {"Content-Type": "application/json"}, body: JSON.stringify({by: who})});
  if (!r.ok) { alert((await r.json()).error); }
  loadAlarms();
});
function showState(st){
  const e = document.getElementById("state"); e.textContent = st.state;
  e.className = "state " + st.state;
  const f = st.sensor_faults || [];
  document.getElementById("health").textContent = f.length ? f.join(", ") : "no sensor fault";
}
function showDrive(d){
  if (!d) return;
  const u = {torque_head: "kN m", torque_tail: "kN m", speed_head: "rad/s", speed_tail: "rad/s"};
  document.querySelector("#drives tbody").innerHTML = Object.keys(u).map(k => {
    const v = d[k];
    const t = v == null ? "" : (u[k] === "kN m" ? (v / 1e3).toFixed(2) : v.toFixed(3));
    return `<tr><td>${k.replace("_", " ")}</td><td class="num">${t} ${u[k]}</td></tr>`; }).join("");
}
async function start(){
  const d = await (await fetch("/api/conveyor/" + encodeURIComponent(ID))).json();
  L = d.layout; heat = d.heat; last = d.last.tension || null;
  document.getElementById("source").textContent = "source: " + d.source;
  showState(d.state); drawDist(); drawHeat(); loadAlarms(); if (last) showDrive(last.drive);
  const es = new EventSource("/events/" + encodeURIComponent(ID));
  es.addEventListener("tension", ev => { last = JSON.parse(ev.data);
    const row = {}; L.sides.forEach(s => { if (last[s]) row[s] = last[s]; });
    heat.push(row); if (heat.length > 600) heat.shift();
    document.getElementById("lag").textContent = "data at " + last.time_iso;
    document.body.dataset.tensionUpdates = Number(document.body.dataset.tensionUpdates) + 1;
    showDrive(last.drive); drawDist(); });
  es.addEventListener("state", ev => showState(JSON.parse(ev.data)));
  es.addEventListener("health", ev => { const h = JSON.parse(ev.data), c = h.counts;
    const drop = ["duplicate", "late", "malformed", "gaps"].map(k => `${k} ${c[k] || 0}`);
    document.getElementById("counts").innerHTML = `${esc(h.source)}: ${c.frames || 0}
      frames, ${c.samples || 0} samples; ${drop.join(", ")}` + (h.lag_s == null ? "" :
      `; newest sample ${h.lag_s.toFixed(2)} s ago`) + (h.errors.length ?
      `<br>last refused: ${esc(h.errors[h.errors.length - 1])}` : ""); });
  es.addEventListener("alarm", () => loadAlarms());
  setInterval(drawHeat, 1000); setInterval(loadAlarms, 5000);
}
start();
</script></body></html>
"""
