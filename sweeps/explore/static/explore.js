// reachset explore: the page. It only draws what the API computes (the library, in JAX).
"use strict";

const LABELS = {
  stiffness: "K_J, stiffness", inertia: "M, link inertia", joint_damping: "D_J, joint damping",
  phi_max: "phi_max, deflection limit", u_max: "u_max, motor velocity limit",
  sqrt_esl: "sqrt(e_SL)", damping: "D, damping ratio",
};
const MODES = { physical: ["stiffness", "inertia", "joint_damping", "phi_max", "u_max"],
                normalized: ["sqrt_esl", "damping"] };
const STEPS = 1000; // slider positions
const COLORS = { both: "#6baed6", ronly: "#74c476", bonly: "#fb6a4a", R: "#08519c", B: "#a50f15",
                 sr: "#08306b", sb: "#67000d" };
const PLOT_CONFIG = { displaylogo: false, responsive: true };

const state = {
  mode: "normalized", ranges: {}, values: { physical: {}, normalized: {} },
  view: null, pending: null, inFlight: false, traj: null, regions: null,
};
// what tests and users can read: the last drawn parameters and the measured latencies
window.explorer = { latencies: [], views: 0, state };

const $ = (id) => document.getElementById(id);

function sliderToValue(r, s) {
  const f = s / STEPS;
  return r.log ? r.lo * Math.pow(r.hi / r.lo, f) : r.lo + (r.hi - r.lo) * f;
}
function valueToSlider(r, x) {
  if (!(x >= r.lo && x <= r.hi)) return null;
  const f = r.log ? Math.log(x / r.lo) / Math.log(r.hi / r.lo) : (x - r.lo) / (r.hi - r.lo);
  return Math.round(f * STEPS);
}
// a slider value shown to 6 significant digits (and sent as shown: the field is the truth)
const show = (x) => String(Number(x.toPrecision(6)));

function buildFields() {
  for (const [mode, names] of Object.entries(MODES)) {
    const box = $("fields-" + mode);
    for (const name of names) {
      const r = state.ranges[name];
      const unit = r.unit ? ` [${r.unit}]` : "";
      const div = document.createElement("div");
      div.className = "field";
      div.innerHTML = `<label for="num-${name}">${LABELS[name]}${unit}
        <code>${r.option}</code></label>
        <div class="inputs"><input type="range" id="slider-${name}" min="0" max="${STEPS}" step="1">
        <input type="text" id="num-${name}" inputmode="decimal"></div>
        <p class="error" id="err-${name}" role="alert"></p>`;
      box.appendChild(div);
      const slider = div.querySelector("input[type=range]");
      const num = div.querySelector("input[type=text]");
      slider.addEventListener("input", (ev) => {
        num.value = show(sliderToValue(r, Number(slider.value)));
        state.values[mode][name] = num.value;
        request(ev.timeStamp);
      });
      num.addEventListener("change", (ev) => {
        state.values[mode][name] = num.value.trim();
        const pos = valueToSlider(r, Number(num.value));
        if (pos !== null) slider.value = pos;
        request(ev.timeStamp);
      });
    }
  }
}

function setMode(mode) {
  state.mode = mode;
  $("mode-" + mode).checked = true;
  $("fields-physical").hidden = mode !== "physical";
  $("fields-normalized").hidden = mode !== "normalized";
}

function setField(mode, name, value) {
  state.values[mode][name] = String(value);
  $("num-" + name).value = String(value);
  const pos = valueToSlider(state.ranges[name], Number(value));
  if (pos !== null) $("slider-" + name).value = pos;
}

function query(extra) {
  const q = new URLSearchParams({ mode: state.mode });
  for (const name of MODES[state.mode]) q.set(name, state.values[state.mode][name]);
  for (const [k, v] of Object.entries(extra || {})) q.set(k, v);
  return q;
}

function clearErrors() {
  for (const el of document.querySelectorAll("#controls .error")) el.textContent = "";
  for (const el of document.querySelectorAll("input.invalid")) el.classList.remove("invalid");
}

function showError(body, fallback) {
  const field = body && body.field;
  const el = (field && $("err-" + field)) || $(fallback || "error-general");
  el.textContent = (body && body.error) || "request failed";
  if (field && $("num-" + field)) $("num-" + field).classList.add("invalid");
}

function setStatus(text, cls) {
  const el = $("status");
  el.textContent = text;
  el.className = "status " + (cls || "");
}

// One update at a time; a newer input replaces the queued one (latest wins). An update asks
// for the view and the isochrones at once: the page draws the view while the server still
// computes the isochrones (their rollouts are most of its work).
function request(t0) {
  state.pending = { q: query(), t0: t0 === undefined ? performance.now() : t0 };
  if (!state.inFlight) next();
}

async function getJSON(url) {
  const t0 = performance.now();
  const res = await fetch(url);
  const text = await res.text();
  const t1 = performance.now();
  const body = JSON.parse(text);
  const rt = performance.getEntriesByName(res.url).pop();  // (cleared by each update: next)
  return { res, body, rt, fetch_ms: t1 - t0, parse_ms: performance.now() - t1, bytes: text.length,
           encode_ms: serverTiming(res, "encode") };
}

// resolves after the next frame is painted (a task queued from requestAnimationFrame runs
// after that frame's style, layout and paint)
function afterPaint() {
  return new Promise((ok) => requestAnimationFrame(() => {
    const channel = new MessageChannel();
    channel.port1.onmessage = () => ok();
    channel.port2.postMessage(null);
  }));
}

async function next() {
  const job = state.pending;
  if (!job) return;
  state.pending = null;
  state.inFlight = true;
  try {
    const t1 = performance.now();
    const q = job.q.toString();
    performance.clearResourceTimings();
    const views = getJSON("/api/view?" + q), isos = getJSON("/api/isochrones?" + q);
    const v = await views;
    // marks: ms from the input event to each stage (a request's are set by `timeline`)
    const times = {}, marks = { view: performance.now() - job.t0 };
    let drawn = false, traj = null;
    if (!v.res.ok) {
      if (!state.pending) { clearErrors(); showError(v.body); }
    } else if (!state.pending) {
      clearErrors();
      traj = state.traj;
      state.traj = null;  // a trajectory belongs to the joint it was solved for
      await drawSets(v.body, times);
      marks.sets = performance.now() - job.t0;
      drawn = true;
    }
    const iso = await isos;  // (awaited even when not drawn: one update in flight at a time)
    marks.iso = performance.now() - job.t0;
    for (const [k, r] of [["view", v], ["iso", iso]]) timeline(marks, k, r, job.t0);
    if (drawn && !iso.res.ok) showError(iso.body);
    if (drawn && iso.res.ok && !state.pending) {
      await drawIsochrones(iso.body, times);
      marks.isodrawn = performance.now() - job.t0;
      await afterPaint();
      const t3 = performance.now();
      window.explorer.drawTimes = times;
      window.explorer.latencies.push({
        total_ms: t3 - job.t0, queued_ms: t1 - job.t0,
        draw_ms: Object.values(times).reduce((a, b) => a + b, 0), draw: times,
        view_fetch_ms: v.fetch_ms, iso_fetch_ms: iso.fetch_ms,
        server_ms: v.body.compute_ms, iso_server_ms: iso.body.compute_ms,
        server_cpu_ms: v.body.compute_cpu_ms + iso.body.compute_cpu_ms,
        encode_ms: v.encode_ms + iso.encode_ms, parse_ms: v.parse_ms + iso.parse_ms,
        bytes: v.bytes + iso.bytes, marks,
      });
    }
    // the same state, solved again for the new joint (after the update, outside its latency)
    if (drawn && traj && !state.pending) solveState($("state-qdot").value, $("state-phi").value);
  } catch (err) {
    showError({ error: "no answer from the explorer: " + err });
  } finally {
    state.inFlight = false;
    if (state.pending) next();
  }
}

// when a request was sent, received, computed and answered, in ms from the input event (the
// browser's resource timing and the server's clock: the same machine), for the latency record
function timeline(marks, name, r, t0) {
  const c = r.body && r.body.clock_ms, at = (x) => (x ? x - t0 : null);
  if (r.rt) {
    marks[name + "_sent"] = at(r.rt.requestStart);
    marks[name + "_answered"] = at(r.rt.responseEnd);
  }
  if (c) {
    for (const k of ["received", "started", "done"]) {
      marks[`${name}_server_${k}`] = c[k] - performance.timeOrigin - t0;
    }
  }
}

// a duration the server reports in its Server-Timing header (ms), or null
function serverTiming(res, name) {
  const m = (res.headers.get("Server-Timing") || "").match(new RegExp(name + ";dur=([0-9.]+)"));
  return m ? Number(m[1]) : null;
}

const fmt = (x) => (x === null || x === undefined ? "none (inf)" :
  typeof x === "number" ? Number(x.toPrecision(6)).toString() : String(x));

function drawInfo(v) {
  const s = v.summary, b = s.boundaries, a = v.areas;
  const rows = [
    ["omega [rad/s]", s.omega], ["D", s.damping], ["sqrt(e_SL)", s.sqrt_esl],
    ["u_max [rad/s]", s.u_max], ["phi_max [rad]", s.phi_max],
    ["qdot_max [rad/s]", s.qdot_max], ["eps_max = qdot_max/u_max", s.eps_max],
    ["reach case", s.reach_case], ["brake case", s.brake_case],
    ["region", s.region_name], ["R subset of B", s.r_subset_b ? "yes" : "no"],
    ["r12 / r23 / b12", `${fmt(b.r12)} / ${fmt(b.r23)} / ${fmt(b.b12)}`],
    ["rsubb", fmt(b.rsubb)],
    ["area R / B", `${fmt(a.R)} / ${fmt(a.B)}`],
    ["area R and B / R only / B only", `${fmt(a.R_and_B)} / ${fmt(a.R_only)} / ${fmt(a.B_only)}`],
    ["server compute [ms]", v.compute_ms],
  ];
  $("info").innerHTML = rows.map(([k, x]) =>
    `<tr><td>${k}</td><td id="info-${k.split(" ")[0].replace(/[^a-z0-9_]/gi, "")}">${fmt(x)}</td></tr>`).join("");
  $("region-text").textContent = v.region_text;
}

// R and B with their overlap as filled polygons drawn over each other: B (B only colour),
// R (R only colour), then R and B (the server's polygon of the two)
// (the fills of R and B take every 4th vertex of their polygons and the last, closing one:
// their chords stay below a pixel, and the boundary lines over them keep every vertex)
function fill(poly, name, color, rank, every = 1) {
  const keep = (a) => a.filter((_, i) => i % every === 0 || i === a.length - 1);
  return { x: keep(poly.x), y: keep(poly.y), type: "scatter", mode: "none", fill: "toself",
           fillcolor: color, name, legendrank: rank, hoverinfo: "skip" };
}

function phaseTraces(v) {
  const traces = [
    fill(v.brake, "B only", COLORS.bonly, 3, 4), fill(v.reach, "R only", COLORS.ronly, 2, 4),
    fill(v.overlap, "R and B", COLORS.both, 1),
    { ...v.reach, type: "scatter", mode: "lines", name: "R boundary", line: { color: COLORS.R, width: 2 } },
    { ...v.brake, type: "scatter", mode: "lines", name: "B boundary", line: { color: COLORS.B, width: 2 } },
    { x: v.s_r.x, y: v.s_r.y, type: "scatter", mode: "lines", name: "S_r" + (v.s_r.every > 1 ? ` (every ${v.s_r.every}th curve)` : ""),
      line: { color: COLORS.sr, width: 0.7 }, opacity: 0.7, hoverinfo: "skip" },
    { x: v.s_b.x, y: v.s_b.y, type: "scatter", mode: "lines", name: "S_b" + (v.s_b.every > 1 ? ` (every ${v.s_b.every}th curve)` : ""),
      line: { color: COLORS.sb, width: 0.7, dash: "dot" }, opacity: 0.7, hoverinfo: "skip" },
  ];
  const t = state.traj;
  if (t && t.t) {
    traces.push({ x: t.qdot, y: t.phi, type: "scatter", mode: "lines", name: `time-optimal ${t.problem}`,
                  line: { color: "black", width: 2 } });
  }
  if (t) {
    traces.push({ x: [t.record.qdot], y: [t.record.phi], type: "scatter", mode: "markers",
                  name: "clicked state", marker: { symbol: "x", size: 11, color: "black" } });
  }
  return traces;
}

function limits(phiMax, xaxis = "x", yaxis = "y") {
  return [phiMax, -phiMax].map((y) => ({ type: "line", xref: xaxis + " domain", x0: 0, x1: 1,
    yref: yaxis, y0: y, y1: y, line: { color: "black", width: 1, dash: "dash" } }));
}

// the phase plane's legend is the HTML list beside it (#phase-legend; plotly's own legend is
// redrawn on every update), and plotly's in the PNG export
function phaseLayout(v) {
  const t = state.traj, phiMax = v.summary.phi_max;
  const xs = [v.reach.x, v.brake.x], ys = [[phiMax, -phiMax]];
  if (t && t.t) { xs.push(t.qdot); ys.push(t.phi); }
  if (t) { xs.push([t.record.qdot]); ys.push([t.record.phi]); }
  return { ...axisTitles("qdot [rad/s]", "phi [rad]", span(xs, 0.04), span(ys, 0.06), PHASE_TICKS),
    shapes: limits(phiMax), margin: { t: 30, r: 10, b: 45, l: 60 }, dragmode: false,
    hovermode: "closest", showlegend: false,
    title: { text: `R and B, S_r and S_b (region ${v.summary.region_name})`, font: { size: 13 } },
    legend: { font: { size: 10 } } };
}

function drawPhaseLegend(traces) {
  $("phase-legend").innerHTML = traces.map((t) => {
    const color = t.fill ? t.fillcolor : (t.line || t.marker || {}).color;
    const dash = t.line && t.line.dash === "dot" ? " dot" : "";
    const kind = t.fill ? "fill" : t.mode === "markers" ? "marker" : "line" + dash;
    return `<span class="key"><span class="swatch ${kind}" style="--c:${color}"></span>${t.name}</span>`;
  }).join("");
}

// the minimum-time field as a heatmap (colours from 0 to its largest time), its isochrones as
// the server's lines (contourpy), and the set's boundary, on the axes of its subplot
// (ISO_AXES). The live plot has no plotly colorbar (an HTML one beside each subplot, placed by
// placeColorbars: plotly's is redrawn, tick labels measured, on every update); the PNG export
// draws plotly's (`colorbar`).
const ISO_AXES = { reach: ["x", "y"], brake: ["x2", "y2"] };
const ISO_DOMAINS = { reach: [0, 0.42], brake: [0.53, 0.95] }; // x: the colorbar right of each
// plotly's "Viridis" colorscale (the heatmaps' and the HTML colorbars')
const VIRIDIS = ["#440154", "#48186a", "#472d7b", "#424086", "#3b528b", "#33638d", "#2c728e",
  "#26828e", "#21918c", "#1fa088", "#28ae80", "#3fbc73", "#5ec962", "#84d44b", "#addc30",
  "#d8e219", "#fde725"];
function largest(z) {
  let hi = 0;
  for (const row of z) for (const t of row) if (t !== null && t > hi) hi = t;
  return hi;
}
function isoTraces(v, which, colorbar = false) {
  const iso = v.isochrones, poly = which === "reach" ? v.reach : v.brake;
  const [xaxis, yaxis] = ISO_AXES[which];
  return [
    { x: iso.x, y: iso.y, z: iso[which], type: "heatmap", colorscale: "Viridis", name: "min. time",
      xaxis, yaxis, zmin: 0, zmax: largest(iso[which]) || 1, showscale: colorbar,
      colorbar: { title: { text: "t [s]" }, thickness: 10, x: ISO_DOMAINS[which][1] + 0.005,
                  xanchor: "left", len: 1, y: 0.5 },
      hovertemplate: "qdot %{x:.4g}<br>phi %{y:.4g}<br>t %{z:.4g} s<extra></extra>" },
    { x: iso.lines[which].x, y: iso.lines[which].y, type: "scatter", mode: "lines", xaxis, yaxis,
      line: { color: "black", width: 0.8 }, hoverinfo: "skip", name: "isochrones" },
    { ...poly, type: "scatter", mode: "lines", name: which === "reach" ? "R" : "B", xaxis, yaxis,
      line: { color: which === "reach" ? COLORS.R : COLORS.B, width: 2 }, showlegend: false },
  ];
}

// the HTML colorbar of each isochrone subplot: Viridis from 0 (bottom) to the heatmap's zmax,
// labelled at 0 and the isochrone levels, beside the subplot
function placeColorbars() {
  const gd = $("iso"), fl = gd._fullLayout, v = state.view;
  if (!fl || !v || !v.isochrones || !gd.data) return;
  const gradient = `linear-gradient(to top, ${VIRIDIS.join(", ")})`;
  for (const [k, which] of ["reach", "brake"].entries()) {
    const xa = fl[k ? "xaxis2" : "xaxis"], ya = fl[k ? "yaxis2" : "yaxis"];
    const zmax = gd.data[3 * k].zmax, h = ya._length;
    const el = $("cb-" + which);
    el.style.left = `${xa._offset + xa._length + 8}px`;
    el.style.top = `${ya._offset}px`;
    el.style.height = `${h}px`;
    const ticks = [0, ...v.isochrones.lines[which].levels].map((t) =>
      `<span class="tick" style="bottom:${(h * t) / zmax}px">${fmt(t)}</span>`);
    el.innerHTML = `<span class="title">t [s]</span><span class="bar" style="background:${gradient}">` +
      `</span>${ticks.join("")}`;
    el.hidden = false;
  }
}

// Both isochrone panels are subplots of one figure (#iso): one plotly redraw for the two
// (each figure's redraw has a fixed cost; docs/explore.md, "Speed"). Their titles are
// annotations over each subplot.
function isoLayout(v) {
  const iso = v.isochrones, half = (c) => (c.length > 1 ? 0.5 * Math.abs(c[1] - c[0]) : 0);
  const edges = (c) => [c[0] - half(c), c[c.length - 1] + half(c)];
  const xRange = edges(iso.x), yRange = edges(iso.y);
  const layout = { margin: { t: 45, r: 10, b: 45, l: 60 }, showlegend: false, shapes: [],
                   annotations: [] };
  for (const which of ["reach", "brake"]) {
    const [x, y] = ISO_AXES[which], n = x.slice(1);
    const axes = axisTitles("qdot [rad/s]", "phi [rad]", xRange, yRange, ISO_TICKS);
    layout["xaxis" + n] = { ...axes.xaxis, domain: ISO_DOMAINS[which], anchor: y };
    layout["yaxis" + n] = { ...axes.yaxis, anchor: x, ...(n ? { title: { text: "" } } : {}) };
    layout.shapes.push(...limits(v.summary.phi_max, x, y));
    layout.annotations.push({ xref: x + " domain", yref: "paper", x: 0.5, y: 1, yanchor: "bottom",
      yshift: 4, showarrow: false, font: { size: 12 },
      text: `isochrones: time to ${which === "reach" ? "reach from rest" : "brake to rest"} (rollouts)` +
            `<br><sup>${levelText(iso.lines[which].levels)}</sup>` });
  }
  return layout;
}

// "t = 1.5, 3, 4.5 s" for a title
function levelText(levels) {
  return levels.length ? `lines at t = ${levels.map((x) => fmt(x)).join(", ")} s` : "";
}

// at most this many ticks per axis (plotly measures every tick label on each redraw)
const ISO_TICKS = 6, PHASE_TICKS = 8;

// Axes of the live plots. Their ranges are set from the data (no autorange pass), the tick
// labels are not clipped at the plot's edge (ticklabeloverflow "allow") and stay horizontal
// (tickangle 0): plotly's overflow and label-angle tests measure every label's box on each
// redraw, the largest part of a redraw (docs/explore.md, "Speed").
function axisTitles(x, y, xRange, yRange, nticks) {  // nticks: at most, each axis
  const axis = (text, range) => ({ title: { text }, zeroline: false, ticklabeloverflow: "allow",
    tickangle: 0, ...(nticks ? { nticks } : {}),
    ...(range ? { range, autorange: false } : {}) });
  return { xaxis: axis(x, xRange), yaxis: axis(y, yRange) };
}

// [lo, hi] of the finite values of some arrays, widened by `pad` of its width on each side
function span(arrays, pad) {
  let lo = Infinity, hi = -Infinity;
  for (const a of arrays) {
    for (const x of a || []) {
      if (x !== null && Number.isFinite(x)) { if (x < lo) lo = x; if (x > hi) hi = x; }
    }
  }
  if (!(hi > lo)) return null;
  const w = (hi - lo) * pad;
  return [lo - w, hi + w];
}

function regionTraces() {
  const m = state.regions;
  const lx = m.sqrt_esl.map(Math.log10);
  const n = m.colors.length;
  const scale = [];
  m.colors.forEach((c, i) => { scale.push([i / n, c], [(i + 1) / n, c]); });
  const traces = [{ x: lx, y: m.damping, z: m.region, type: "heatmap", colorscale: scale,
                    zmin: -0.5, zmax: n - 0.5, showscale: false, name: "regions",
                    hovertemplate: "sqrt(e_SL) 10^%{x:.3g}<br>D %{y:.3g}<extra></extra>" }];
  const dash = { r12: "solid", r23: "dash", b12: "dashdot", rsubb: "dot" };
  for (const [name, xs] of Object.entries(m.curves)) {
    traces.push({ x: xs.map((a) => (a > 0 ? Math.log10(a) : null)), y: m.damping, type: "scatter",
                  mode: "lines", name, line: { color: name === "rsubb" ? "#8b1a1a" : "black",
                  dash: dash[name], width: 1.5 } });
  }
  return traces;
}

function regionLayout() {
  const m = state.regions;
  const ticks = [-3, -2, -1, 0, 1, 2, 3];
  const annotations = m.labels.map((l) => ({ x: Math.log10(l.sqrt_esl), y: l.damping, text: l.name,
    showarrow: false, font: { size: 13, color: l.region ? "black" : "white" } }));
  return { title: { text: "Design regions (Fig. 10)", font: { size: 13 } }, margin: { t: 30, r: 10, b: 40, l: 50 },
           xaxis: { title: { text: "sqrt(e_SL)" }, tickvals: ticks, ticktext: ticks.map((k) => "1e" + k),
                    range: [-3, 3] },
           yaxis: { title: { text: "D" }, range: [0, 1] }, annotations,
           legend: { orientation: "h", y: -0.25, font: { size: 10 } } };
}

// The map is drawn once; the joint's marker is an HTML overlay placed with the plot's axes
// (moving it costs no plotly redraw; the PNG export adds it as an annotation).
let regionsDrawn = false;
function markerAnnotation(s) {
  return { x: Math.log10(s.sqrt_esl), y: s.damping, text: `this joint: ${s.region_name}`,
    showarrow: true, arrowhead: 2, arrowwidth: 2, ax: 40, ay: -35, bgcolor: "white",
    bordercolor: "black", font: { size: 12 } };
}
function placeMarker() {
  const gd = $("regions"), fl = gd._fullLayout, el = $("region-marker"), v = state.view;
  if (!fl || !v || !fl.xaxis) return;
  const s = v.summary;
  el.style.left = `${fl._size.l + fl.xaxis.c2p(Math.log10(s.sqrt_esl))}px`;
  el.style.top = `${fl._size.t + fl.yaxis.c2p(s.damping)}px`;
  el.innerHTML = `<span class="star">&#9733;</span> <span class="label">this joint: ${s.region_name}</span>`;
  el.hidden = false;
  window.explorer.marker = { x: Math.log10(s.sqrt_esl), y: s.damping, region: s.region_name };
}
async function drawRegions(v) {
  if (!state.regions) return;
  if (!regionsDrawn) {
    await Plotly.newPlot("regions", regionTraces(), regionLayout(), PLOT_CONFIG);
    $("regions").on("plotly_afterplot", placeMarker);
    regionsDrawn = true;
  }
  placeMarker();
}

function timeTraces() {
  const t = state.traj;
  if (!t || !t.t) return [];
  return [
    { x: t.t, y: t.qdot, type: "scatter", mode: "lines", name: "qdot [rad/s]", line: { color: COLORS.R } },
    { x: t.t, y: t.u, type: "scatter", mode: "lines", name: "u [rad/s]", line: { color: "black", shape: "hv", width: 1 } },
    { x: t.t, y: t.phi, type: "scatter", mode: "lines", name: "phi [rad]", yaxis: "y2", line: { color: COLORS.B } },
  ];
}

function timeLayout(v) {
  const t = state.traj, phiMax = v.summary.phi_max;
  const shapes = [phiMax, -phiMax].map((y) => ({ type: "line", xref: "paper", x0: 0, x1: 1, yref: "y2",
    y0: y, y1: y, line: { color: "black", width: 1, dash: "dash" } }));
  if (t && t.switch_times) {
    for (const s of t.switch_times) {
      shapes.push({ type: "line", yref: "paper", y0: 0, y1: 1, x0: s, x1: s, line: { color: "#999", width: 1, dash: "dot" } });
    }
  }
  const title = t && t.t ? `time-optimal ${t.problem}: t_f = ${fmt(t.record.t_f)} s, ${t.record.structure}`
    : "click a state in the phase plane";
  return { title: { text: title, font: { size: 12 } }, margin: { t: 30, r: 10, b: 40, l: 55 }, shapes,
           xaxis: { title: { text: "t [s]" }, anchor: "y2" },
           yaxis: { domain: [0.55, 1], title: { text: "qdot, u [rad/s]" } },
           yaxis2: { domain: [0, 0.45], title: { text: "phi [rad]" }, anchor: "x" },
           legend: { orientation: "h", y: -0.25, font: { size: 10 } } };
}

// the time plot shows the trajectory and the joint's phi_max only: redrawn when they change
let timeDrawn = null;
async function drawTime(v, force) {
  const key = JSON.stringify([state.traj && state.traj.record, v.summary.phi_max]);
  if (!force && key === timeDrawn) return;
  await Plotly.react("time", timeTraces(), timeLayout(v), PLOT_CONFIG);
  timeDrawn = key;
}

// the view without the isochrones: info, phase plane, time plot, the region map's marker
async function drawSets(v, times) {
  state.view = { ...v, isochrones: state.view && state.view.isochrones };
  window.explorer.views += 1;
  window.explorer.params = v.params;
  $("command").textContent = "reachset info " + v.params.cli;
  $("export-nc").href = "/api/sets.nc?" + query().toString();
  drawInfo(v);
  let t = performance.now();
  const traces = phaseTraces(v);
  await Plotly.react("phase", traces, phaseLayout(v), PLOT_CONFIG);
  drawPhaseLegend(traces);
  times.phase = performance.now() - t;
  t = performance.now();
  await drawTime(v);
  times.time = performance.now() - t;
  t = performance.now();
  await drawRegions(v);
  times.regions = performance.now() - t;
}

// the two isochrone panels (one figure), with the set boundaries of the view drawn last
let isoHooked = false;
async function drawIsochrones(body, times) {
  const v = state.view;
  v.isochrones = body.isochrones;
  const t = performance.now();
  await Plotly.react("iso", [...isoTraces(v, "reach"), ...isoTraces(v, "brake")], isoLayout(v),
                     PLOT_CONFIG);
  if (!isoHooked) {  // placed again after every redraw of the figure (a resize too)
    $("iso").on("plotly_afterplot", placeColorbars);
    isoHooked = true;
    placeColorbars();
  }
  times.iso = performance.now() - t;
}

async function solveState(qdot, phi) {
  const problem = $("problem").value;
  $("state-qdot").value = qdot;
  $("state-phi").value = phi;
  $("error-state").textContent = "";
  const q = query({ problem, qdot: $("state-qdot").value, phi: $("state-phi").value });
  $("record").textContent = "solving...";
  const res = await fetch("/api/trajectory?" + q.toString());
  const body = await res.json();
  if (!res.ok) {
    $("record").textContent = "";
    showError(body, "error-state");
    return;
  }
  state.traj = body;
  window.explorer.trajectory = body;
  const r = body.record;
  $("record").textContent = r.feasible
    ? `t_f = ${fmt(r.t_f)} s, ${r.structure}${r.sub_case ? " (" + r.sub_case + ")" : ""}\n` +
      r.arcs.map((a) => `${a.u} for ${fmt(a.duration)} s`).join("\n")
    : `infeasible: ${r.reason}`;
  if (state.view) {  // only the two plots that show the trajectory
    const traces = phaseTraces(state.view);
    await Plotly.react("phase", traces, phaseLayout(state.view), PLOT_CONFIG);
    drawPhaseLegend(traces);
    await drawTime(state.view, true);
  }
  window.explorer.trajectories = (window.explorer.trajectories || 0) + 1;
}

function onPhaseClick(ev) {
  const gd = $("phase"), fl = gd._fullLayout;
  if (!fl) return;
  const box = gd.getBoundingClientRect();
  const px = ev.clientX - box.left - fl._size.l, py = ev.clientY - box.top - fl._size.t;
  if (px < 0 || py < 0 || px > fl._size.w || py > fl._size.h) return;
  solveState(show(fl.xaxis.p2c(px)), show(fl.yaxis.p2c(py)));
}

async function exportPng() {
  // [plot, column, row, columns wide]: the isochrone figure (both panels) spans a row
  const cells = [["phase", 0, 0, 1], ["regions", 1, 0, 1], ["iso", 0, 1, 2], ["time", 0, 2, 1]];
  const w = 700, h = 500;
  const canvas = document.createElement("canvas");
  canvas.width = 2 * w;
  canvas.height = 3 * h;
  const ctx = canvas.getContext("2d");
  ctx.fillStyle = "white";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  for (const [id, col, row, span] of cells) {
    const gd = $(id);
    let fig = gd;
    if (id === "regions" && state.view) {
      const annotations = [...(gd.layout.annotations || []), markerAnnotation(state.view.summary)];
      fig = { data: gd.data, layout: { ...gd.layout, annotations } };
    }
    if (id === "phase") fig = { data: gd.data, layout: { ...gd.layout, showlegend: true } };
    if (id === "iso" && state.view && state.view.isochrones) {  // with plotly's colorbars
      fig = { data: [...isoTraces(state.view, "reach", true), ...isoTraces(state.view, "brake", true)],
              layout: gd.layout };
    }
    const url = await Plotly.toImage(fig, { format: "png", width: span * w, height: h });
    const img = new Image();
    await new Promise((ok) => { img.onload = ok; img.src = url; });
    ctx.drawImage(img, col * w, row * h);
  }
  const link = document.createElement("a");
  link.download = "reachset-explore.png";
  link.href = canvas.toDataURL("image/png");
  link.click();
}

async function watchHealth() {
  for (;;) {
    try {
      const h = await (await fetch("/api/health")).json();
      if (h.ready) { setStatus("ready", "ready"); window.explorer.ready = true; return; }
      setStatus(h.stage, "busy");
    } catch (err) { setStatus("no answer from the explorer", "busy"); }
    await new Promise((ok) => setTimeout(ok, 1000));
  }
}

async function loadRegions() {
  for (;;) {
    const res = await fetch("/api/regions");
    if (res.ok) { state.regions = await res.json(); break; }
    await new Promise((ok) => setTimeout(ok, 2000));
  }
  if (state.view) await drawRegions(state.view);
}

async function main() {
  const cfg = await (await fetch("/api/config")).json();
  state.ranges = cfg.ranges;
  buildFields();
  for (const mode of Object.keys(MODES)) {
    for (const [k, x] of Object.entries(cfg.initial[mode])) setField(mode, k, x);
  }
  setMode(cfg.initial.mode);
  for (const el of document.querySelectorAll("input[name=mode]")) {
    el.addEventListener("change", (ev) => { setMode(el.value); clearErrors(); request(ev.timeStamp); });
  }
  $("phase").addEventListener("click", onPhaseClick);
  $("solve").addEventListener("click", () => solveState($("state-qdot").value.trim(), $("state-phi").value.trim()));
  $("export-png").addEventListener("click", exportPng);
  watchHealth();
  loadRegions();
  request();
}

main();
