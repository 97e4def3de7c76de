// ATI dashboard: the lookup table as a heat map, live QV sparklines, mode/reset/consolidate and
// cell edits. Talks only to the JSON API under /api/v1 (see /openapi.json).
"use strict";

const $ = (id) => document.getElementById(id);
const state = { modality: null, info: null, table: null, selected: null, lastFrame: 0, history: [] };

// The token: #token=… (printed by atid at start) is remembered in localStorage and taken out of
// the address bar. A fragment is never sent to a server, so it reaches no access log and no Referer.
(function initToken() {
  const q = new URLSearchParams(location.hash.slice(1)).get("token");
  if (q) {
    localStorage.setItem("ati-token", q);
    history.replaceState(null, "", location.pathname + location.search);
  }
  $("token").value = localStorage.getItem("ati-token") || "";
  $("token").addEventListener("change", () => localStorage.setItem("ati-token", $("token").value.trim()));
})();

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

function renderSparklines() {
  const pts = state.history;
  const box = $("sparklines");
  const metrics = [...new Set(pts.flatMap((p) => Object.keys(p.qv)))];
  if (pts.some((p) => p.confidence !== null && p.confidence !== undefined)) metrics.push("l3_confidence");
  for (const m of metrics) {
    let row = box.querySelector(`[data-metric="${m}"]`);
    if (!row) {
      row = document.createElement("div");
      row.className = "spark";
      row.dataset.metric = m;
      row.innerHTML = `<span>${m}</span><canvas width="400" height="34"></canvas><span class="v"></span>`;
      box.appendChild(row);
    }
    const ys = pts.map((p) => (m === "l3_confidence" ? p.confidence : p.qv[m])).filter((v) => v !== undefined && v !== null);
    const cv = row.querySelector("canvas"), g = cv.getContext("2d");
    g.clearRect(0, 0, cv.width, cv.height);
    if (!ys.length) continue;
    const lo = Math.min(...ys), hi = Math.max(...ys), span = hi - lo || 1;
    g.strokeStyle = "#4fb3ff";
    g.beginPath();
    ys.forEach((y, i) => {
      const x = (i / Math.max(1, ys.length - 1)) * (cv.width - 2) + 1;
      const yy = cv.height - 3 - ((y - lo) / span) * (cv.height - 6);
      i ? g.lineTo(x, yy) : g.moveTo(x, yy);
    });
    g.stroke();
    row.querySelector(".v").textContent = ys[ys.length - 1].toPrecision(3);
  }
}

async function refreshQv() {
  const r = await api("GET", mpath() + "/qv?since_frame=" + state.lastFrame);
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
    status("connected");
  } catch (e) {
    return status("cannot load: " + e.message, true);
  }
  setInterval(() => refreshQv().catch((e) => status("qv: " + e.message, true)), 1000);
  setInterval(() => refreshTable().catch((e) => status("table: " + e.message, true)), 3000);
  refreshQv().catch(() => {});
}
main();
