// tpf dashboard page: one section per vehicle, Plotly charts fed over a WebSocket.
// Wire format: see tpf_offboard/dashboard/aggregate.py (snapshot, then updates with row arrays).
"use strict";

const HISTORY = 1200;          // points kept per trace (60 s at 20 Hz)
const REDRAW_MS = 100;         // charts redraw at most this often: rows are batched in between
const PLOT_CONFIG = { displaylogo: false, responsive: true };
const COLORS = { path: "#444444", load: "#1f77b4", quad: "#d62728", truth: "#2ca02c",
                 limit: "#d62728", cable: "#7f7f7f", band: "#2ca02c" };
const TOL_M = 0.02;            // "on the path": the 2 cm band of the figures and summaries
const LOG_FLOOR_M = 1e-4;      // the log axis' floor: smaller errors are drawn on it
const TRAIL_3D = 3000;         // points kept per trail in the 3D view

// state the tests read: window.tpf.vehicles[name].rows[channel] counts rows received
window.tpf = { connected: false, messages: 0, vehicles: {}, redraws: 0 };

const views = {};              // name -> {el, pending: {channel: rows[]}, limits, view3d, ...}
window.tpfViews = views;       // the tests read views[name].view3d.draws

// the title sits top left, the legend top right above the plot area, the axis titles below
// and beside it: nothing overlaps (the test checks the rendered boxes)
function layout(title, xTitle, yTitle, extra) {
  return Object.assign({
    title: { text: title, font: { size: 13 }, x: 0.01, xanchor: "left", y: 0.98,
             yanchor: "top" },
    margin: { l: 60, r: 10, t: 46, b: 45 },
    xaxis: { title: { text: xTitle, standoff: 4 } },
    yaxis: { title: { text: yTitle }, tickformat: ".3~g" },
    showlegend: true,
    legend: { orientation: "h", x: 1, xanchor: "right", y: 1.0, yanchor: "bottom",
              font: { size: 10 } },
    uirevision: "keep",        // user zoom survives updates
  }, extra || {});
}

function line(name, color, extra) {
  return Object.assign({ x: [], y: [], type: "scatter", mode: "lines", name: name,
                         line: { color: color, width: 1.5 } }, extra || {});
}

function marker(name, color) {
  return { x: [], y: [], type: "scatter", mode: "markers", name: name, showlegend: false,
           marker: { color: color, size: 10, line: { color: "#fff", width: 1 } } };
}

function chartDiv(parent, id, big) {
  const d = document.createElement("div");
  d.id = id;
  d.className = big ? "chart big" : "chart";
  parent.appendChild(d);
  return d;
}

function createVehicle(name) {
  document.getElementById("empty")?.remove();
  const sec = document.createElement("section");
  sec.className = "vehicle";
  sec.id = "vehicle-" + name;
  sec.innerHTML = `
    <div class="vhead">
      <h2>${name}</h2>
      <span class="badge off alive">offline</span>
      <span class="badge phase">no status</span>
      <span class="badge fail failsafe" hidden></span>
      <span class="stat mission"></span>
      <span class="stat loop"></span>
    </div>
    <div class="bignums">
      <div class="num cross"><div class="label">cross-track error</div>
        <div><span class="value">–</span> <span class="unit">cm</span></div></div>
      <div class="num speed"><div class="label">speed along the path (η₂)</div>
        <div><span class="value">–</span> <span class="unit">m/s</span></div></div>
      <div class="num phase-num"><div class="label">phase</div>
        <div><span class="value">–</span></div></div>
    </div>
    <div class="grid"></div>
    <div class="events"></div>`;
  document.getElementById("vehicles").appendChild(sec);
  const grid = sec.querySelector(".grid");
  const id = (k) => `${name}-${k}`;
  const box3d = document.createElement("div");
  box3d.className = "chart big view3d";
  box3d.id = id("3d");
  box3d.innerHTML = `<div class="v3title">3D view <span class="hint">(drag: orbit, wheel:
    zoom, double-click: fit)</span></div><canvas></canvas><div class="v3legend">
    <span style="color:${COLORS.path}">— path</span>
    <span style="color:${COLORS.load}">— payload</span>
    <span style="color:${COLORS.quad}">— vehicle</span>
    <span style="color:${COLORS.cable}">— cable</span>
    <span style="color:${COLORS.truth}">— payload (truth)</span></div>
    <div class="v3none" hidden>no WebGL in this browser: the 3D view is off</div>`;
  grid.appendChild(box3d);
  const view3d = new View3D(box3d.querySelector("canvas"), COLORS);
  if (!view3d.ok) box3d.querySelector(".v3none").hidden = false;
  const charts = {
    top: chartDiv(grid, id("top"), true),
    side: chartDiv(grid, id("side"), true),
    cross: chartDiv(grid, id("cross")),
    along: chartDiv(grid, id("along")),
    thrust: chartDiv(grid, id("thrust")),
    torque: chartDiv(grid, id("torque")),
    eta: chartDiv(grid, id("eta"), true),
    mu: chartDiv(grid, id("mu"), true),
  };
  // traces: 0 path, 1 payload, 2 vehicle, 3 truth payload, 4 payload now, 5 vehicle now
  const posTraces = () => [
    line("path", COLORS.path, { line: { color: COLORS.path, width: 1, dash: "dash" } }),
    line("payload", COLORS.load), line("vehicle", COLORS.quad),
    line("payload (truth)", COLORS.truth, { line: { color: COLORS.truth, width: 1.5,
                                                    dash: "dot" } }),
    marker("payload now", COLORS.load), marker("vehicle now", COLORS.quad)];
  // equal scales: 1 m is as long on y (or z) as on x
  Plotly.newPlot(charts.top, posTraces(), layout("Top view", "x [m] (east)", "y [m] (north)",
    { yaxis: { title: { text: "y [m] (north)" }, scaleanchor: "x", scaleratio: 1,
               tickformat: ".3~g" } }),
    PLOT_CONFIG);
  Plotly.newPlot(charts.side, posTraces(), layout("Side view", "x [m] (east)", "z [m] (up)",
    { yaxis: { title: { text: "z [m] (up)" }, scaleanchor: "x", scaleratio: 1,
               tickformat: ".3~g" } }),
    PLOT_CONFIG);
  Plotly.newPlot(charts.cross, [line("cross-track", COLORS.load)],
    layout("Cross-track error (log)", "t [s]", "[m]", {
      showlegend: false,
      yaxis: { title: { text: "[m]" }, type: "log", exponentformat: "power", dtick: 1 },
      shapes: [hline(TOL_M, "dot", COLORS.band)],
      annotations: [{ xref: "paper", x: 0, y: Math.log10(TOL_M), yref: "y", text: "2 cm",
                      showarrow: false, xanchor: "left", yanchor: "bottom",
                      font: { size: 10, color: COLORS.band } }] }), PLOT_CONFIG);
  Plotly.newPlot(charts.along, [line("along", COLORS.load)],
    layout("Speed along the path (η₂)", "t [s]", "[path units/s]", { showlegend: false }), PLOT_CONFIG);
  Plotly.newPlot(charts.thrust, [line("thrust", COLORS.load)],
    layout("Thrust", "t [s]", "[N]", { showlegend: false }), PLOT_CONFIG);
  Plotly.newPlot(charts.torque, [line("τ₁", "#1f77b4"), line("τ₂", "#ff7f0e"),
                                 line("τ₃", "#2ca02c")],
    layout("Torques", "t [s]", "[N m]"), PLOT_CONFIG);
  const etaColors = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"];
  Plotly.newPlot(charts.eta, ["η₁", "η₂", "η₃", "η₄", "η₅", "η₆"].map(
    (n, i) => line(n, etaColors[i])),
    layout("η (along the path)", "t [s]", ""), PLOT_CONFIG);
  Plotly.newPlot(charts.mu, [line("μ₁ yaw", "#1f77b4"), line("μ₂ yaw rate", "#ff7f0e")],
    layout("μ (yaw)", "t [s]", "[rad], [rad/s]"), PLOT_CONFIG);
  const v = { name, sec, charts, view3d, pending: {}, limits: null, mission: null };
  views[name] = v;
  window.tpf.vehicles[name] = { rows: { state: 0, truth: 0, transverse: 0, setpoint: 0 },
                                alive: false, phase: null, failsafe: null, events: 0,
                                numbers: { cross_cm: null, speed: null, phase: null } };
  return v;
}

function view(name) { return views[name] || createVehicle(name); }

function setMission(v, mission) {
  if (!mission) return;
  v.mission = mission;
  const p = mission.path_points_m;
  const xs = p.map((q) => q[0]), ys = p.map((q) => q[1]), zs = p.map((q) => q[2]);
  Plotly.restyle(v.charts.top, { x: [xs], y: [ys] }, [0]);
  Plotly.restyle(v.charts.side, { x: [xs], y: [zs] }, [0]);
  v.view3d.setPath(p);
  v.sec.querySelector(".mission").textContent =
    `mission ${mission.name} · cable ${mission.cable_length_m} m`;
  setLimits(v, mission.max_thrust_n, mission.max_torque_nm);
}

function hline(y, dash, color) {
  return { type: "line", xref: "paper", x0: 0, x1: 1, y0: y, y1: y,
           line: { color: color || COLORS.limit, width: 1, dash: dash || "dash" } };
}

function setLimits(v, maxThrust, maxTorque) {
  const key = `${maxThrust}/${maxTorque}`;
  if (v.limits === key) return;
  v.limits = key;
  Plotly.relayout(v.charts.thrust, { shapes: [hline(maxThrust)],
                                     "yaxis.range": [0, 1.1 * maxThrust] });
  Plotly.relayout(v.charts.torque, { shapes: [hline(maxTorque), hline(-maxTorque)],
                                     "yaxis.range": [-1.15 * maxTorque, 1.15 * maxTorque] });
}

function setStatus(v, st) {
  if (!st) return;
  const phase = v.sec.querySelector(".phase");
  phase.textContent = st.phase;
  v.sec.querySelector(".phase-num .value").textContent = st.phase;
  window.tpf.vehicles[v.name].numbers.phase = st.phase;
  const fs = v.sec.querySelector(".failsafe");
  fs.hidden = !st.failsafe;
  fs.textContent = st.failsafe ? "FAILSAFE: " + st.failsafe : "";
  const lp = st.loop || {};
  const f = (x) => (typeof x === "number" ? x.toFixed(2) : "–");
  v.sec.querySelector(".loop").textContent =
    `loop p50 ${f(lp.period_p50_ms)} ms · p99 ${f(lp.period_p99_ms)} ms · ` +
    `max ${f(lp.period_max_ms)} ms · overruns ${lp.overruns ?? "–"} · drops ${st.drops}`;
  Object.assign(window.tpf.vehicles[v.name], { phase: st.phase, failsafe: st.failsafe });
}

function setAlive(v, alive) {
  const b = v.sec.querySelector(".alive");
  b.textContent = alive ? "online" : "offline";
  b.className = "badge alive " + (alive ? "on" : "off");
  window.tpf.vehicles[v.name].alive = alive;
}

function addEvents(v, events) {
  const box = v.sec.querySelector(".events");
  for (const e of events) {
    const div = document.createElement("div");
    div.className = e.kind;
    div.textContent = `t=${(e.t_s ?? 0).toFixed(2)} s  [${e.kind}] ${e.text}`;
    box.prepend(div);
    window.tpf.vehicles[v.name].events += 1;
  }
  while (box.childElementCount > 50) box.lastChild.remove();
}

function queueRows(v, rows) {
  for (const [ch, list] of Object.entries(rows)) {
    (v.pending[ch] = v.pending[ch] || []).push(...list);
    window.tpf.vehicles[v.name].rows[ch] += list.length;
  }
}

function col(rows, i) { return rows.map((r) => r[i]); }
const last = (a) => a.slice(-1);

// all queued rows go to the charts in one extendTraces per chart
function flush(v) {
  const p = v.pending;
  v.pending = {};
  const s = p.state, tr = p.transverse, sp = p.setpoint, tt = p.truth;
  if (s && s.length) {
    const lx = col(s, 1), ly = col(s, 2), lz = col(s, 3);
    const qx = col(s, 4), qy = col(s, 5), qz = col(s, 6);
    Plotly.extendTraces(v.charts.top, { x: [lx, qx], y: [ly, qy] }, [1, 2], HISTORY);
    Plotly.extendTraces(v.charts.side, { x: [lx, qx], y: [lz, qz] }, [1, 2], HISTORY);
    Plotly.extendTraces(v.charts.top, { x: [last(lx), last(qx)], y: [last(ly), last(qy)] },
                        [4, 5], 1);
    Plotly.extendTraces(v.charts.side, { x: [last(lx), last(qx)], y: [last(lz), last(qz)] },
                        [4, 5], 1);
    v.view3d.addTrail("load", s.map((r) => [r[1], r[2], r[3]]), hexColor(COLORS.load), TRAIL_3D);
    v.view3d.addTrail("quad", s.map((r) => [r[4], r[5], r[6]]), hexColor(COLORS.quad, 0.5),
                      TRAIL_3D);
    const r = s[s.length - 1];
    v.view3d.setNow([r[4], r[5], r[6]], [r[1], r[2], r[3]], [r[7], r[8], r[9]]);
  }
  if (tt && tt.length) {
    Plotly.extendTraces(v.charts.top, { x: [col(tt, 1)], y: [col(tt, 2)] }, [3], HISTORY);
    Plotly.extendTraces(v.charts.side, { x: [col(tt, 1)], y: [col(tt, 3)] }, [3], HISTORY);
    v.view3d.addTrail("truth", tt.map((r) => [r[1], r[2], r[3]]), hexColor(COLORS.truth, 0.8),
                      TRAIL_3D);
  }
  if (tr && tr.length) {
    const t = col(tr, 0);
    Plotly.extendTraces(v.charts.cross, { x: [t], y: [col(tr, 1).map(
      (e) => Math.max(e, LOG_FLOOR_M))] }, [0], HISTORY);
    setNumbers(v, tr[tr.length - 1]);
    Plotly.extendTraces(v.charts.along, { x: [t], y: [col(tr, 2)] }, [0], HISTORY);
    Plotly.extendTraces(v.charts.eta, { x: [t, t, t, t, t, t],
      y: [3, 4, 5, 6, 7, 8].map((i) => col(tr, i)) }, [0, 1, 2, 3, 4, 5], HISTORY);
    Plotly.extendTraces(v.charts.mu, { x: [t, t], y: [col(tr, 9), col(tr, 10)] }, [0, 1],
                        HISTORY);
  }
  if (sp && sp.length) {
    const t = col(sp, 0);
    Plotly.extendTraces(v.charts.thrust, { x: [t], y: [col(sp, 1)] }, [0], HISTORY);
    Plotly.extendTraces(v.charts.torque, { x: [t, t, t],
      y: [col(sp, 2), col(sp, 3), col(sp, 4)] }, [0, 1, 2], HISTORY);
    const lastRow = sp[sp.length - 1];
    setLimits(v, lastRow[5], lastRow[6]);
  }
}

// the large numbers: the newest transverse row's cross-track error and speed along the path
function setNumbers(v, row) {
  const cross = row[1], speed = row[2];
  const nums = window.tpf.vehicles[v.name].numbers;
  const c = v.sec.querySelector(".num.cross");
  const finite = typeof cross === "number" && isFinite(cross);
  c.querySelector(".value").textContent = finite ? (cross * 100).toFixed(2) : "–";
  c.classList.toggle("good", finite && cross <= TOL_M);
  c.classList.toggle("bad", finite && cross > TOL_M);
  const sp = v.sec.querySelector(".num.speed .value");
  sp.textContent = typeof speed === "number" && isFinite(speed) ? speed.toFixed(3) : "–";
  nums.cross_cm = finite ? cross * 100 : null;
  nums.speed = typeof speed === "number" ? speed : null;
}

function apply(vehicles) {
  for (const [name, upd] of Object.entries(vehicles)) {
    const v = view(name);
    if (upd.mission) setMission(v, upd.mission);
    if (upd.status) setStatus(v, upd.status);
    if (upd.alive !== undefined) setAlive(v, upd.alive);
    if (upd.events && upd.events.length) addEvents(v, upd.events);
    if (upd.rows) queueRows(v, upd.rows);
  }
  document.getElementById("summary").textContent =
    `${Object.keys(views).length} vehicle(s)`;
}

let lastRedraw = 0;
function redraw(now) {
  if (now - lastRedraw >= REDRAW_MS) {
    lastRedraw = now;
    for (const v of Object.values(views)) {
      if (Object.keys(v.pending).length) flush(v);
      v.view3d.draw();
    }
    window.tpf.redraws += 1;
  }
  requestAnimationFrame(redraw);
}
requestAnimationFrame(redraw);
// headless pages get no animation frames when hidden: a timer keeps the charts going
setInterval(() => redraw(performance.now()), REDRAW_MS * 2);

function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}/ws`);
  const conn = document.getElementById("conn");
  ws.onopen = () => {
    window.tpf.connected = true;
    conn.textContent = "connected";
    conn.className = "badge on";
  };
  ws.onmessage = (ev) => {
    window.tpf.messages += 1;
    const msg = JSON.parse(ev.data);
    if (msg.type === "snapshot" || msg.type === "update") apply(msg.vehicles);
  };
  ws.onclose = () => {
    window.tpf.connected = false;
    conn.textContent = "disconnected: retrying";
    conn.className = "badge off";
    setTimeout(connect, 1000);
  };
}
connect();
