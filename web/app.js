// ATI dashboard: a live card per modality (the camera's latest frame, settings over time beside
// L1's proposal and L2's arm, the cochlea's level, clipping and keywords, the IMU's attitude and
// e-stops, L4's escalations and their outcomes), then the selected modality's lookup table as a
// heat map, QV charts, mode/reset/consolidate and cell edits. Talks only to the JSON API under
// /api/v1 (see /openapi.json), each card once a second: the loop keeps a thinned history for it
// and copies frames only while a page asks for them.
"use strict";

const $ = (id) => document.getElementById(id);
const state = { modality: null, info: null, table: null, selected: null, lastFrame: 0, history: [], units: {} };

// The token: #token=… (printed by atid at start) is remembered in localStorage and taken out of
// the address bar. A fragment is never sent to a server, so it reaches no access log and no Referer.
(function initToken() {
  const q = new URLSearchParams(location.hash.slice(1)).get("token");
  if (q) {
    localStorage.setItem("ati-token", q);
    history.replaceState(null, "", location.pathname + location.search);
  }
  $("token").value = localStorage.getItem("ati-token") || "";
  $("token").addEventListener("change", () => { localStorage.setItem("ati-token", $("token").value.trim()); refreshScope(); });
})();

// What the token allows: with a read token (or none) every control that writes is greyed out.
const WRITES = ["mode-learn", "mode-infer", "consolidate", "reset", "ed-set", "ed-clear"];
async function refreshScope() {
  let scope = null;
  try {
    scope = (await api("GET", "/api/v1/auth")).scope;
  } catch (e) {
    status("token: " + e.message, true);
  }
  const write = scope === "write";
  for (const id of WRITES) {
    $(id).disabled = !write;
    $(id).title = write ? "" : "needs a write token";
  }
  const box = $("scope");
  box.textContent = write ? "token: read and write" : scope === "read" ? "token: read only" : "no token: read only";
  box.className = "badge " + (write ? "scope-write" : "scope-read");
}

function status(msg, isError) {
  const s = $("status");
  s.textContent = msg;
  s.className = isError ? "error" : "";
}

async function api(method, path, body) {
  const headers = { "Accept": "application/json" };
  const token = $("token").value.trim();
  if (token) headers["Authorization"] = "Bearer " + token;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = { error: text }; }
  if (!r.ok) throw new Error((data && data.error) || ("HTTP " + r.status));
  return data;
}

const mpath = () => "/api/v1/modalities/" + encodeURIComponent(state.modality);

function colour(v, lo, hi) {
  const t = hi > lo ? Math.min(1, Math.max(0, (v - lo) / (hi - lo))) : 0.5;
  // dark blue → teal → yellow
  const stops = [[40, 70, 140], [40, 170, 160], [250, 220, 80]];
  const k = t < 0.5 ? 0 : 1, u = t < 0.5 ? t * 2 : (t - 0.5) * 2;
  const c = stops[k].map((a, i) => Math.round(a + (stops[k + 1][i] - a) * u));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

const fmtOffsets = (o) => "[" + o.map((x) => (x > 0 ? "+" + x : String(x))).join(", ") + "]";

function renderTable() {
  const t = state.table, info = state.info;
  if (!t || !info) return;
  const dims = info.dims;
  const rowsDim = dims[0], colBins = dims.slice(1).reduce((n, d) => n * d.bins, 1);
  const visited = t.cells.filter((c) => c.visits > 0 || c.consolidated);
  const vals = visited.map((c) => c.value);
  const lo = vals.length ? Math.min(...vals) : 0, hi = vals.length ? Math.max(...vals) : 1;
  const table = document.createElement("table");
  const head = table.createTHead().insertRow();
  head.appendChild(document.createElement("th")).textContent = rowsDim.name + " \u2193 / " + dims.slice(1).map((d) => d.name).join("×") + " \u2192";
  for (let j = 0; j < colBins; j++) head.appendChild(document.createElement("th")).textContent = String(j);
  const body = table.createTBody();
  for (let i = 0; i < rowsDim.bins; i++) {
    const tr = body.insertRow();
    tr.appendChild(document.createElement("th")).textContent = String(i);
    for (let j = 0; j < colBins; j++) {
      const c = t.cells[i * colBins + j];
      const td = tr.insertCell();
      td.className = "cell" + (c.consolidated ? " consolidated" : "") + (state.selected === c.context ? " selected" : "");
      td.dataset.context = c.context;
      td.title = `context ${c.context} bins ${JSON.stringify(c.bins)}`;
      const seen = c.visits > 0 || c.consolidated;
      td.style.background = seen ? colour(c.value, lo, hi) : "#2a323b";
      td.innerHTML = `<div class="arm">arm ${c.arm} ${fmtOffsets(c.offsets)}</div><div>${seen ? c.value.toFixed(3) : "—"}</div><div>${c.visits} visits</div>`;
      td.addEventListener("click", () => select(c.context));
    }
  }
  $("heatmap").replaceChildren(table);
  $("table-summary").textContent = `${t.cells.filter((c) => c.consolidated).length} of ${t.contexts} contexts consolidated · ${t.arms} arms · mode ${t.mode}`;
  for (const b of document.querySelectorAll("#mode-box button")) b.classList.toggle("active", b.dataset.mode === t.mode);
  if (state.selected !== null) renderEditor();
}

function select(context) {
  state.selected = context;
  renderTable();
}

function renderEditor() {
  const c = state.table.cells[state.selected];
  $("editor").hidden = false;
  $("ed-context").textContent = c.context;
  $("ed-bins").textContent = "bins " + JSON.stringify(c.bins) + (c.consolidated ? " · consolidated" : " · not consolidated");
  const tbody = $("ed-stats").tBodies[0];
  tbody.replaceChildren();
  const arm = $("ed-arm");
  const keep = arm.value;
  arm.replaceChildren();
  for (const s of c.stats) {
    const tr = tbody.insertRow();
    [s.arm, fmtOffsets(state.info.arm_offsets[s.arm]), s.pulls, s.mean.toFixed(3), s.sd === null ? "—" : s.sd.toFixed(3)].forEach((v) => (tr.insertCell().textContent = v));
    const o = document.createElement("option");
    o.value = s.arm;
    o.textContent = `arm ${s.arm} ${fmtOffsets(state.info.arm_offsets[s.arm])}`;
    arm.appendChild(o);
  }
  arm.value = keep !== "" && keep !== undefined && document.activeElement === arm ? keep : String(c.arm);
}

async function refreshTable() {
  const [info, table] = await Promise.all([api("GET", mpath()), api("GET", mpath() + "/table")]);
  state.info = info;
  state.table = table;
  renderTable();
}

// Time-series charts (uPlot, vendored in web/vendor with its licence): x is seconds of the loop's
// clock before the latest point, with axes, units, a legend and the values under the cursor.
const charts = {};
window.atiCharts = charts; // for the browser test and the console
const axis = (label, extra) => ({ label, stroke: "#8a96a3", grid: { stroke: "#1d2630", width: 1 }, ticks: { stroke: "#26313c", width: 1 }, size: 52, labelSize: 18, font: "11px system-ui", labelFont: "11px system-ui", ...extra });

function timeChart(parent, key, yLabel, series, extra) {
  const have = charts[key];
  if (have && have.root.isConnected) return have;
  const opts = {
    width: Math.max(240, parent.clientWidth || 400),
    height: extra && extra.height ? extra.height : 150,
    scales: { x: { time: false }, ...(extra && extra.scales) },
    axes: [axis("s before the latest point (loop clock)"), axis(yLabel), ...((extra && extra.axes) || [])],
    series: [{ label: "t", value: (u, v) => (v == null ? "—" : v.toFixed(2) + " s") }, ...series],
    legend: { live: true },
    cursor: { drag: { x: false, y: false } },
    hooks: extra && extra.hooks,
  };
  const u = new uPlot(opts, [[], ...series.map(() => [])], parent);
  charts[key] = u;
  return u;
}

// Seconds before the last of `ns` (clock times, ns).
const ago = (ns) => { const t1 = ns.length ? ns[ns.length - 1] : 0; return ns.map((t) => (t - t1) / 1e9); };

function renderSparklines() {
  const pts = state.history;
  const box = $("sparklines");
  const metrics = [...new Set(pts.flatMap((p) => Object.keys(p.qv)))];
  if (pts.some((p) => p.confidence !== null && p.confidence !== undefined)) metrics.push("l3_confidence");
  const xs = ago(pts.map((p) => p.at_ns));
  for (const m of metrics) {
    let row = box.querySelector(`[data-metric="${m}"]`);
    if (!row) {
      row = el("div", "qv-chart");
      row.dataset.metric = m;
      box.appendChild(row);
    }
    const unit = m === "l3_confidence" ? "probability" : state.units[m] || "";
    const label = unit && unit !== "1" ? `${m} (${unit})` : m;
    const u = timeChart(row, "qv/" + state.modality + "/" + m, label, [{ label: m, stroke: "#4fb3ff", width: 1.5, value: (u, v) => fmtNum(v) }], { height: 120 });
    const ys = pts.map((p) => { const v = m === "l3_confidence" ? p.confidence : p.qv[m]; return v === undefined || v === null || !Number.isFinite(v) ? null : v; });
    u.setData([xs, ys]);
  }
}

async function refreshQv() {
  const r = await api("GET", mpath() + "/qv?since_frame=" + state.lastFrame);
  state.units = r.units || {};
  if (r.points.length) {
    state.history = state.history.concat(r.points).slice(-300);
    state.lastFrame = r.points[r.points.length - 1].frame;
    renderSparklines();
  }
}

async function act(label, fn) {
  try {
    await fn();
    status(label + ": done");
  } catch (e) {
    status(label + ": " + e.message, true);
  }
}

$("mode-learn").onclick = () => act("mode learn", async () => { await api("PUT", mpath() + "/mode", { mode: "learn" }); await refreshTable(); });
$("mode-infer").onclick = () => act("mode infer", async () => { await api("PUT", mpath() + "/mode", { mode: "infer" }); await refreshTable(); });
$("consolidate").onclick = () => act("consolidate", async () => { const r = await api("POST", mpath() + "/consolidate"); state.table = r.table; renderTable(); status("consolidated " + r.newly_consolidated + " new contexts"); });
$("reset").onclick = () => { if (confirm("Reset the table and the bandit statistics of " + state.modality + "?")) act("reset", async () => { state.table = await api("POST", mpath() + "/reset"); renderTable(); }); };
$("ed-set").onclick = () => act("set cell " + state.selected, async () => {
  const body = { arm: Number($("ed-arm").value) };
  const v = $("ed-value").value.trim();
  if (v !== "") body.value = Number(v);
  state.table = await api("PUT", mpath() + "/table/cells/" + state.selected, body);
  renderTable();
});
$("ed-clear").onclick = () => act("clear cell " + state.selected, async () => { state.table = await api("DELETE", mpath() + "/table/cells/" + state.selected); renderTable(); });
$("ed-close").onclick = () => { state.selected = null; $("editor").hidden = true; renderTable(); };
$("modality").onchange = () => { state.modality = $("modality").value; state.selected = null; state.history = []; state.lastFrame = 0; $("sparklines").replaceChildren(); act("load", refreshTable); };


// ---- Live cards -------------------------------------------------------------------------------

const live = {};

const fmtKnob = (v, unit) => (unit === "s" ? (v * 1000).toFixed(v < 0.01 ? 2 : 1) + " ms" : (Math.abs(v) >= 100 ? v.toFixed(0) : v.toPrecision(3)) + (unit && unit !== "1" ? " " + unit : ""));
const fmtNum = (v) => (v === null || v === undefined ? "—" : Math.abs(v) >= 100 ? v.toFixed(0) : v.toPrecision(3));
const el = (tag, cls, text) => { const e = document.createElement(tag); if (cls) e.className = cls; if (text !== undefined) e.textContent = text; return e; };

function makeCard(m) {
  const c = el("div", "card");
  c.dataset.modality = m.name;
  const h = el("h3");
  h.append(el("span", "", m.name), el("span", "badge kind", m.backend), el("span", "badge rate", m.rate_hz.toFixed(0) + " Hz"), el("span", "badge frames", "0 ticks"), el("span", "badge estop-count", "0 e-stops"));
  c.appendChild(h);
  if (m.payload === "image") {
    const img = el("img", "thumb");
    img.alt = m.name + ": latest frame";
    c.appendChild(img);
  }
  c.appendChild(el("div", "facts now"));
  c.appendChild(el("div", "settings-box"));
  c.appendChild(el("div", "extra"));
  const t = el("table", "escalations");
  t.innerHTML = "<thead><tr><th>frame at</th><th>outcome</th><th>round trip</th><th>answer</th></tr></thead><tbody></tbody>";
  t.hidden = true;
  c.appendChild(t);
  return c;
}

// One chart per knob: the enforced value, L1's own proposal and L2's arm (right axis, stepped);
// e-stops as red marks along the top.
function settingsChart(box, name, k, i, arms) {
  const unit = k.unit && k.unit !== "1" ? k.unit : "value";
  const estops = (u) => {
    const g = u.ctx, xs = u.data[0], es = u.estops || [];
    g.fillStyle = "#ff6b6b";
    es.forEach((e, j) => e && g.fillRect(u.valToPos(xs[j], "x", true) - 1, u.bbox.top, 2, 6 * devicePixelRatio));
  };
  return timeChart(box, "settings/" + name + "/" + k.name, `${k.name} (${unit})`, [
    { label: "enforced", stroke: "#4fb3ff", width: 1.5, value: (u, v) => (v == null ? "—" : fmtKnob(v, k.unit)) },
    { label: "L1 alone", stroke: "#8a96a3", dash: [4, 3], value: (u, v) => (v == null ? "—" : fmtKnob(v, k.unit)) },
    { label: "L2 arm", stroke: "#f0a24b", scale: "arm", paths: uPlot.paths.stepped({ align: 1 }), value: (u, v) => (v == null ? "—" : String(v)) },
  ], {
    scales: { arm: { range: [0, Math.max(1, arms - 1)] } },
    axes: [axis("L2 arm", { scale: "arm", side: 1, grid: { show: false }, size: 40 })],
    hooks: { draw: [estops] },
  });
}

function drawHorizon(cv, roll, pitch) {
  const g = cv.getContext("2d");
  const s = (cv.width = cv.height = 90), r = s / 2;
  g.clearRect(0, 0, s, s);
  g.save();
  g.beginPath();
  g.arc(r, r, r - 1, 0, 2 * Math.PI);
  g.clip();
  g.translate(r, r);
  g.rotate((-roll * Math.PI) / 180);
  const off = Math.max(-r, Math.min(r, (pitch / 90) * r));
  g.fillStyle = "#2d5d8a";
  g.fillRect(-s, -s, 2 * s, s + off);
  g.fillStyle = "#6b4a2b";
  g.fillRect(-s, off, 2 * s, s);
  g.strokeStyle = "#fff";
  g.beginPath();
  g.moveTo(-s, off);
  g.lineTo(s, off);
  g.stroke();
  g.restore();
  g.strokeStyle = "#f0a24b";
  g.beginPath();
  g.moveTo(r - 22, r);
  g.lineTo(r + 22, r);
  g.stroke();
}

async function fetchFrame(name) {
  const L = live[name];
  const headers = {};
  const token = $("token").value.trim();
  if (token) headers["Authorization"] = "Bearer " + token;
  const r = await fetch("/api/v1/modalities/" + encodeURIComponent(name) + "/frame", { headers });
  if (r.status === 404) return; // the loop starts keeping frames once asked
  if (!r.ok) throw new Error("frame: HTTP " + r.status);
  const n = r.headers.get("x-ati-frame");
  const img = L.card.querySelector("img.thumb");
  if (n === img.dataset.frame) return;
  const url = URL.createObjectURL(await r.blob());
  if (L.url) URL.revokeObjectURL(L.url);
  L.url = url;
  img.src = url;
  img.dataset.frame = n;
}

function renderCard(name, d) {
  const L = live[name], c = L.card;
  c.querySelector(".frames").textContent = d.frames + " ticks";
  const es = c.querySelector(".estop-count");
  es.textContent = d.estops + " e-stops";
  es.classList.toggle("estop", d.in_estop);
  const last = L.points[L.points.length - 1];
  const facts = [];
  if (last) {
    d.knobs.forEach((k, i) => facts.push(`${k.name} <b>${fmtKnob(last.setting[i], k.unit)}</b>`));
    facts.push(`arm <b>${last.arm}</b> · context ${last.context}`);
    facts.push(d.signals.map((s, i) => `${s} ${fmtNum(last.readings[i])}`).join(" · "));
  }
  if (d.image) {
    const l3 = d.image.l3 ? `L3 <b>${d.image.l3.label}</b> ${(d.image.l3.confidence * 100).toFixed(0)} %` : "no L3";
    const q = d.image.qv || {};
    facts.unshift(`frame ${d.image.frame}: ${l3} · sharpness ${fmtNum(q.sharpness)} · saturation ${fmtNum(q.saturation_ratio)} · SNR ${fmtNum(q.snr)} dB`);
  } else if (d.qv && d.qv.clipping_ratio !== undefined) {
    facts.unshift(`input <b>${fmtNum(d.qv.rms)} dBFS</b> · noise floor ${fmtNum(d.qv.noise_floor)} dBFS · SNR ${fmtNum(d.qv.snr)} dB · clipping <b>${(d.qv.clipping_ratio * 100).toFixed(1)} %</b> (${d.clipped_recent} of the last 300 frames clipped)`);
  }
  c.querySelector(".now").innerHTML = facts.join("<br>");
  const box = c.querySelector(".settings-box");
  const xs = ago(L.points.map((p) => p.at_ns));
  d.knobs.forEach((k, i) => {
    let slot = box.querySelector(`[data-knob="${k.name}"]`);
    if (!slot) {
      slot = el("div", "settings");
      slot.dataset.knob = k.name;
      box.appendChild(slot);
    }
    const u = settingsChart(slot, name, k, i, L.arms || 1);
    u.estops = L.points.map((p) => p.estop);
    u.setData([xs, L.points.map((p) => p.setting[i]), L.points.map((p) => p.baseline[i]), L.points.map((p) => p.arm)]);
  });
  const extra = c.querySelector(".extra");
  const att = Object.fromEntries(d.gauges.filter((g) => g.name.startsWith("attitude_")).map((g) => [g.name, g.value]));
  if (att.attitude_roll_degrees !== undefined) {
    let cv = extra.querySelector("canvas.horizon");
    if (!cv) {
      cv = el("canvas", "horizon");
      extra.appendChild(cv);
      extra.appendChild(el("div", "facts attitude"));
    }
    drawHorizon(cv, att.attitude_roll_degrees, att.attitude_pitch_degrees);
    extra.querySelector(".attitude").innerHTML = `attitude: roll <b>${att.attitude_roll_degrees.toFixed(1)}°</b> · pitch <b>${att.attitude_pitch_degrees.toFixed(1)}°</b> · yaw ${att.attitude_yaw_degrees.toFixed(1)}°`;
  }
  if (d.detections.length || d.detections_total) {
    let t = extra.querySelector("table.detections");
    if (!t) {
      t = el("table", "detections");
      t.innerHTML = "<thead><tr><th>keyword</th><th>score</th><th>tick</th></tr></thead><tbody></tbody>";
      extra.appendChild(t);
    }
    t.tBodies[0].replaceChildren(...d.detections.slice(-5).reverse().map((x) => { const tr = el("tr"); [x.label, x.confidence.toFixed(2), x.frame].forEach((v) => tr.appendChild(el("td", "", String(v)))); return tr; }));
  }
  const et = c.querySelector("table.escalations");
  if (d.l4.sent > 0) {
    et.hidden = false;
    et.tBodies[0].replaceChildren(...d.escalations.slice(-6).reverse().map((x) => {
      const tr = el("tr", "outcome-" + x.outcome);
      const answer = x.label ? `${x.label} ${(x.confidence * 100).toFixed(0)} %` : x.reason || "";
      [(x.origin_ns / 1e9).toFixed(1) + " s", x.outcome, x.round_trip_ms.toFixed(0) + " ms", answer].forEach((v, i) => tr.appendChild(el("td", i === 1 ? "outcome" : "", v)));
      return tr;
    }));
    et.title = `L4: ${d.l4.sent} sent, ${d.l4.merged} merged, ${d.l4.dropped} dropped or late, ${d.l4.failed} failed, ${d.l4.infeasible} infeasible`;
  }
}

async function refreshLive(name) {
  const L = live[name];
  const d = await api("GET", "/api/v1/modalities/" + encodeURIComponent(name) + "/live?since_frame=" + L.lastFrame);
  if (d.points.length) {
    L.points = L.points.concat(d.points).slice(-300);
    L.lastFrame = d.points[d.points.length - 1].frame;
  }
  renderCard(name, d);
  if (L.card.querySelector("img.thumb")) await fetchFrame(name);
}

async function initLive(modalities) {
  for (const m of modalities) {
    const card = makeCard(m);
    $("cards").appendChild(card);
    live[m.name] = { card, points: [], lastFrame: 0, url: null, arms: m.arms };
  }
  const tick = () => Promise.all(modalities.map((m) => refreshLive(m.name).catch((e) => status(m.name + ": " + e.message, true))));
  await tick();
  setInterval(tick, 1000);
}

async function main() {
  try {
    const r = await api("GET", "/api/v1/modalities");
    for (const m of r.modalities) {
      const o = document.createElement("option");
      o.value = m.name;
      o.textContent = `${m.name} (${m.device})`;
      $("modality").appendChild(o);
    }
    state.modality = r.modalities.length ? r.modalities[0].name : null;
    if (!state.modality) return status("no modalities", true);
    await refreshTable();
    await refreshScope();
    const infos = await Promise.all(r.modalities.map((m) => api("GET", "/api/v1/modalities/" + encodeURIComponent(m.name))));
    initLive(infos).catch((e) => status("live: " + e.message, true));
    status("connected");
  } catch (e) {
    return status("cannot load: " + e.message, true);
  }
  setInterval(() => refreshQv().catch((e) => status("qv: " + e.message, true)), 1000);
  setInterval(() => refreshTable().catch((e) => status("table: " + e.message, true)), 3000);
  refreshQv().catch(() => {});
}
main();
