// papercd operator view. Data comes from the view's own server only (long polling of /api/live, or
// /api/replay for a recorded run) as packed binary bodies: a JSON header, then float32 arrays.
"use strict";

(function () {
  const PCD = (window.papercd = { shown: {}, renders: [], errors: [], state: null, ready: false });

  const NE107 = {
    failure: { label: "FAILURE", code: "F", color: "#e5484d" },
    function_check: { label: "FUNCTION CHECK", code: "C", color: "#f76b15" },
    out_of_specification: { label: "OUT OF SPECIFICATION", code: "S", color: "#ffc53d" },
    maintenance_required: { label: "MAINTENANCE REQUIRED", code: "M", color: "#3b9eff" },
    good: { label: "GOOD", code: "", color: "#30a46c" },
  };
  const FAULT_TEXT = {
    connection: "connection to the process lost", bad_quality: "bad measurement quality",
    heartbeat: "process heartbeat lost", stale: "no new scan (stale)", repeated: "repeated scan",
    nan: "NaN bins in the measurement", actuator: "actuator does not follow", speed: "machine speed out of range",
    operator: "operator hold", latched: "latched: release the hold",
    gauge_dropout: "gauge dropout", frozen_scan: "frozen scan", repeat_scan: "repeated scan", nan_bins: "NaN bins",
    speed_change: "speed change", actuator_stuck: "actuator stuck", heartbeat_stop: "heartbeat stopped",
  };
  const MODE_TEXT = { auto: "AUTO", manual: "MANUAL", hold: "HOLD", open: "OPEN LOOP", twin: "PROCESS" };
  // two themes: dark (the default, for a control room at night) and light (day shift); the choice is kept
  const THEMES = {
    dark: { text: "#dde4ea", muted: "#8a97a4", grid: "#1f2c3a", zero: "#33475c", panel: "#111821", profile: "#f2f5f7",
      target: "#4fd1c5", band: "rgba(79, 209, 197, 0.16)", act: "#7d93a8", range: "#f5a524", bend: "#e15ccf",
      md: "#4fd1c5", cd: "#f2f5f7", res: "#8a97a4", y: "#f2f5f7", r: "#4fd1c5", u: "#f5a524", cursor: "#c9d4de",
      // diverging, dark at the target (a flat sheet is quiet on a dark page): light blue, heavy red
      heat: [[0, "#6cb6ff"], [0.2, "#2f6fb5"], [0.42, "#17283a"], [0.5, "#141b24"], [0.58, "#3d1e1e"],
        [0.8, "#b8413a"], [1, "#ff8f80"]] },
    light: { text: "#1b2430", muted: "#56616d", grid: "#e1e6ec", zero: "#b8c2cc", panel: "#ffffff", profile: "#1b2430",
      target: "#0d8a80", band: "rgba(13, 138, 128, 0.15)", act: "#7b8da0", range: "#c76a00", bend: "#b5179e",
      md: "#0d8a80", cd: "#1b2430", res: "#56616d", y: "#1b2430", r: "#0d8a80", u: "#c76a00", cursor: "#56616d",
      heat: [[0, "#0b4f9c"], [0.25, "#6fa8dc"], [0.5, "#f7f7f7"], [0.75, "#e8837a"], [1, "#a11d1d"]] },
  };
  let theme = "dark";
  try { theme = localStorage.getItem("papercd-view-theme") === "light" ? "light" : "dark"; } catch (e) { /* none */ }
  let C = THEMES[theme], HEAT = C.heat;
  const AT_RANGE = 1, AT_DIFF1 = 2, AT_DIFF2 = 4;

  const $ = (id) => document.getElementById(id);
  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  const fmt = (v, d = 3) => (v === null || v === undefined || !isFinite(v) ? "—" : Number(v).toPrecision(d));

  // ------------------------------------------------------------------ the binary body (papercd.view.data.pack)
  function unpack(buf) {
    const bytes = new Uint8Array(buf);
    if (String.fromCharCode(bytes[0], bytes[1], bytes[2], bytes[3]) !== "PCDV") throw new Error("not a view body");
    const n = new DataView(buf).getUint32(4, true);
    const head = JSON.parse(new TextDecoder().decode(bytes.subarray(8, 8 + n)));
    let pos = 8 + n;
    const arrays = {};
    for (const [name, dt, shape] of head.arrays) {
      const size = shape.reduce((a, b) => a * b, 1);
      const nbytes = size * (dt === "u1" ? 1 : 4);
      const flat = dt === "u1" ? new Uint8Array(buf, pos, size) : new Float32Array(buf, pos, size);
      if (shape.length === 2) {
        const rows = [];
        for (let i = 0; i < shape[0]; i++) rows.push(flat.subarray(i * shape[1], (i + 1) * shape[1]));
        arrays[name] = rows;
      } else arrays[name] = flat;
      pos += nbytes + ((4 - (nbytes % 4)) % 4);
    }
    return { head, arrays };
  }

  async function getBody(url) {
    const r = await fetch(url, { cache: "no-store", credentials: "same-origin" });
    if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
    return unpack(await r.arrayBuffer());
  }

  // ------------------------------------------------------------------ what the page holds
  const D = {
    meta: { kind: null }, layout: null, state: null, events: [], eventsKey: "", connected: false, error: "",
    trend: [], heat: [], heatSeq: [], cd: null, u: null, flags: null, target: null, uManual: null, lastSeq: null,
    ageAt: null, age: null, replay: false, index: 0,
  };
  let session = { user: null, csrf: null, writes: false };

  function reset(meta) {
    D.meta = meta; D.layout = meta.layout; D.trend = []; D.heat = []; D.heatSeq = [];
    D.cd = D.u = D.flags = D.target = null; D.lastSeq = null;
    document.body.dataset.kind = meta.kind || "";
  }

  function apply(head, arrays) {
    if (head.meta && (head.meta.layout !== D.layout || head.meta.kind !== D.meta.kind)) reset(head.meta);
    D.meta = head.meta || D.meta;
    D.state = head.state; D.connected = head.connected; D.error = head.error || "";
    D.age = head.age_s; D.ageAt = performance.now();
    if (head.u_manual) D.uManual = head.u_manual;
    if (head.events) D.events = head.events;
    const maxTrend = D.meta.trend_points || 2000;
    if (head.trend) {
      if (D.replay) D.trend = head.trend;
      else { D.trend.push(...head.trend); if (D.trend.length > maxTrend) D.trend.splice(0, D.trend.length - maxTrend); }
    }
    if (arrays.heat) {
      const maxHeat = D.meta.heatmap_scans || 200;
      if (D.replay) { D.heat = arrays.heat.slice(); D.heatSeq = head.heat_seq.slice(); }
      else {
        D.heat.push(...arrays.heat); D.heatSeq.push(...head.heat_seq);
        if (D.heat.length > maxHeat) { D.heat.splice(0, D.heat.length - maxHeat); D.heatSeq.splice(0, D.heatSeq.length - maxHeat); }
      }
      D.cd = arrays.cd; D.u = arrays.u; D.flags = arrays.flags; D.nan = arrays.nan || null;
      if (arrays.target) D.target = arrays.target;
      D.lastSeq = head.last_seq;
    } else if (D.meta.kind === "loop" && D.trend.length) {
      D.lastSeq = D.trend[D.trend.length - 1].seq;
    }
    if (D.replay) D.index = head.index;
    PCD.state = { mode: D.state && D.state.mode, status: D.state && D.state.status, seq: D.lastSeq,
      connected: D.connected, kind: D.meta.kind };
  }

  // ------------------------------------------------------------------ plots
  const CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d", "toImage"] };
  function layout(title, extra) {
    return Object.assign({
      title: { text: title, font: { size: 15, color: C.text }, x: 0.01, xanchor: "left", y: 0.97 },
      paper_bgcolor: C.panel, plot_bgcolor: C.panel, font: { color: C.text, size: 13 },
      margin: { l: 60, r: 20, t: 34, b: 40 }, showlegend: true,
      legend: { orientation: "h", x: 1, xanchor: "right", y: 1.13, font: { size: 12 }, bgcolor: "rgba(0,0,0,0)" },
      xaxis: { gridcolor: C.grid, zerolinecolor: C.grid, color: C.muted },
      yaxis: { gridcolor: C.grid, zerolinecolor: C.zero, color: C.muted },
      uirevision: "keep",
    }, extra || {});
  }
  const range = (n, start = 0) => Array.from({ length: n }, (_, i) => i + start);

  function twoSigma(cd, target) {
    let s = 0, s2 = 0, n = 0;
    for (let i = 0; i < cd.length; i++) {
      const e = cd[i] - (target ? target[i] : 0);
      if (isFinite(e)) { s += e; s2 += e * e; n++; }
    }
    if (!n) return NaN;
    const m = s / n;
    return 2 * Math.sqrt(Math.max(s2 / n - m * m, 0));
  }

  function drawProfile() {
    const cd = D.cd, m = cd.length;
    const tgt = D.target && D.target.length === m ? D.target : new Float32Array(m);
    const ts = twoSigma(cd, tgt);
    const up = new Float32Array(m), lo = new Float32Array(m);
    for (let i = 0; i < m; i++) { up[i] = tgt[i] + ts; lo[i] = tgt[i] - ts; }
    const x = range(m, 1);
    const data = [
      { x, y: up, type: "scatter", mode: "lines", line: { width: 0 }, hoverinfo: "skip", showlegend: false },
      { x, y: lo, type: "scatter", mode: "lines", line: { width: 0 }, fill: "tonexty", fillcolor: C.band,
        name: "target ± 2σ", hoverinfo: "skip" },
      { x, y: tgt, type: "scatter", mode: "lines", name: "target", line: { color: C.target, width: 2, dash: "dash" } },
      { x, y: cd, type: "scatter", mode: "lines", name: "measured CD profile", line: { color: C.profile, width: 1.6 } },
    ];
    // bins without a measurement in this scan (the profile holds their last value): shaded, counted
    const shapes = [];
    let nNan = 0;
    if (D.nan && D.nan.length === m) {
      for (let i = 0; i < m; i++) {
        if (!D.nan[i]) continue;
        let j = i;
        while (j + 1 < m && D.nan[j + 1]) j++;
        shapes.push({ type: "rect", xref: "x", yref: "paper", x0: i + 0.5, x1: j + 1.5, y0: 0, y1: 1, layer: "below",
          line: { width: 0 }, fillcolor: "rgba(255, 197, 61, 0.28)" });
        nNan += j - i + 1;
        i = j;
      }
    }
    if (nNan) data.push({ x: [null], y: [null], type: "scatter", mode: "markers", name: `no measurement (${nNan} bins)`,
      marker: { symbol: "square", size: 12, color: "rgba(255, 197, 61, 0.6)" } });
    Plotly.react("profile", data, layout(`Measured CD profile · scan ${D.lastSeq} · 2σ ${fmt(ts)} g/m²`, {
      shapes,
      xaxis: { title: { text: "bin", standoff: 4 }, gridcolor: C.grid, color: C.muted, range: [1, m] },
      yaxis: { title: { text: "g/m²", standoff: 4 }, gridcolor: C.grid, zerolinecolor: C.zero, color: C.muted },
    }), CONFIG);
  }

  function axisRange(v, lo, hi) {
    let a = Infinity, b = -Infinity;
    for (const x of v) if (isFinite(x)) { a = Math.min(a, x); b = Math.max(b, x); }
    if (!isFinite(a)) return undefined;
    const span = lo !== null && hi !== null ? hi - lo : Math.max(b - a, 1e-9);
    if (lo !== null && a - lo < 0.25 * span) a = lo;
    if (hi !== null && hi - b < 0.25 * span) b = hi;
    const pad = Math.max(0.08 * (b - a), 0.02 * span, 1e-6);
    return [a - pad, b + pad];
  }

  function drawActuators() {
    const u = D.u, n = u.length, f = D.flags || new Uint8Array(n), lim = D.meta.limits || {};
    const x = range(n, 1);
    let nRange = 0, nBend = 0;
    const colors = [], d2 = new Float32Array(n).fill(NaN), d2colors = [];
    for (let i = 0; i < n; i++) {
      const r = f[i] & AT_RANGE, b = f[i] & (AT_DIFF1 | AT_DIFF2);
      if (r) nRange++;
      if (b) nBend++;
      colors.push(r ? C.range : b ? C.bend : C.act);
      if (i > 0 && i < n - 1) d2[i] = u[i + 1] - 2 * u[i] + u[i - 1];
      d2colors.push(f[i] & AT_DIFF2 ? C.bend : C.act);
    }
    const shapes = [];
    const hline = (y, yref, color) => shapes.push({ type: "line", xref: "paper", x0: 0, x1: 1, yref, y0: y, y1: y,
      line: { color, width: 1.5, dash: "dash" } });
    const num = (v) => (v === null || v === undefined ? null : Array.isArray(v) ? null : Number(v));
    const umin = num(lim.u_min), umax = num(lim.u_max), b2 = num(lim.max_diff2);
    if (umin !== null) hline(umin, "y", C.range);
    if (umax !== null) hline(umax, "y", C.range);
    if (b2 !== null) { hline(b2, "y2", C.bend); hline(-b2, "y2", C.bend); }
    const data = [
      { x, y: u, type: "bar", name: "actuators", marker: { color: colors }, hovertemplate: "zone %{x}: %{y:.3f}<extra></extra>" },
      { x, y: d2, type: "bar", name: "bend (2nd difference)", marker: { color: d2colors }, xaxis: "x", yaxis: "y2",
        hovertemplate: "zone %{x}: Δ²u %{y:.3f}<extra></extra>", showlegend: false },
      { x: [null], y: [null], type: "bar", name: `at range limit (${nRange})`, marker: { color: C.range } },
      { x: [null], y: [null], type: "bar", name: `at bend limit (${nBend})`, marker: { color: C.bend } },
    ];
    const lims = [umin !== null || umax !== null ? `range ${fmt(umin)} … ${fmt(umax)}` : "",
      b2 !== null ? `bend ±${fmt(b2)}` : "", lim.max_diff1 ? `neighbour ±${fmt(lim.max_diff1)}` : ""]
      .filter(Boolean).join(" · ");
    // the axis follows the profile; a limit is drawn in when the profile comes within a quarter of the range of it
    const yr = axisRange(u, umin, umax), y2r = axisRange(d2, b2 === null ? null : -b2, b2);
    Plotly.react("actuators", data, layout(`Actuator profile · ${n} zones${lims ? " · " + lims : ""}`, {
      bargap: n > 100 ? 0 : 0.15, shapes,
      xaxis: { title: { text: "zone", standoff: 4 }, gridcolor: C.grid, color: C.muted, anchor: "y2", range: [0.5, n + 0.5] },
      yaxis: { domain: [0.36, 1], gridcolor: C.grid, zerolinecolor: C.zero, color: C.muted,
        title: { text: "output", standoff: 4 }, range: yr },
      yaxis2: { domain: [0, 0.27], gridcolor: C.grid, zerolinecolor: C.zero, color: C.muted,
        title: { text: "bend", standoff: 4 }, range: y2r, nticks: 4 },
    }), CONFIG);
  }

  // The MD x CD map is painted by the page into a canvas laid over plotly's plot area (one canvas pixel per
  // bin and scan, scaled by the browser); plotly draws only the axes and the colour bar. Painting 200 x 2000
  // values is a loop over a typed array; a plotly heatmap trace of them costs far more per scan
  // (benchmarks/bench_view.py measures both).
  let LUT = null;
  const makeLut = () => {
    const hex = (h) => [1, 3, 5].map((i) => parseInt(h.slice(i, i + 2), 16));
    const out = new Uint8ClampedArray(256 * 3);
    for (let k = 0; k < 256; k++) {
      const f = k / 255;
      let j = 0;
      while (j < HEAT.length - 2 && f > HEAT[j + 1][0]) j++;
      const [f0, c0] = HEAT[j], [f1, c1] = HEAT[j + 1];
      const a = hex(c0), b = hex(c1), w = Math.min(Math.max((f - f0) / (f1 - f0), 0), 1);
      for (let c = 0; c < 3; c++) out[3 * k + c] = a[c] + w * (b[c] - a[c]);
    }
    return out;
  };
  LUT = makeLut();
  function heatImage(rows, zr, canvas) {
    const h = rows.length, w = rows[0].length;
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    const ctx = canvas.getContext("2d");
    const img = ctx.createImageData(w, h), px = img.data, scale = 127.5 / zr;
    for (let i = 0; i < h; i++) {
      const row = rows[h - 1 - i], o = i * w * 4;  // canvas row 0 is the top: the newest scan
      for (let j = 0; j < w; j++) {
        const v = row[j], q = o + 4 * j;
        if (v !== v) { px[q] = 60; px[q + 1] = 60; px[q + 2] = 60; px[q + 3] = 255; continue; }  // NaN: grey
        let k = Math.round(127.5 + v * scale);
        k = k < 0 ? 0 : k > 255 ? 255 : k;
        px[q] = LUT[3 * k]; px[q + 1] = LUT[3 * k + 1]; px[q + 2] = LUT[3 * k + 2]; px[q + 3] = 255;
      }
    }
    ctx.putImageData(img, 0, 0);
    return canvas;
  }

  async function drawHeatmap() {
    if (!D.heat.length) return;
    // colour range: 1.5 x the largest 2-sigma of the rows shown (about 3 sigma), symmetric about 0
    let mx = 0;
    const first = D.heatSeq[0], last = D.heatSeq[D.heatSeq.length - 1];
    for (const r of D.trend) if (r.seq >= first && r.two_sigma !== null && isFinite(r.two_sigma)) mx = Math.max(mx, r.two_sigma);
    const zr = mx > 0 ? 1.5 * mx : 1;
    const w = D.heat[0].length, nb = D.meta.n_bins || w;
    // the colour bar only: an invisible heatmap of two cells
    const data = [{ type: "heatmap", z: [[-zr, zr]], x: [1, nb], y: [last, last], opacity: 0, hoverinfo: "skip",
      colorscale: HEAT, zmin: -zr, zmax: zr, showscale: true,
      colorbar: { title: { text: "g/m²", side: "right" }, thickness: 12, outlinewidth: 0, tickfont: { color: C.muted } } }];
    const gd = $("heatmap");
    // the rows are evenly spaced between the oldest and the newest scan shown (newest at the top)
    await Plotly.react(gd, data, layout(`MD × CD map · last ${D.heat.length} scans · newest at the top`, {
      showlegend: false, margin: { l: 60, r: 10, t: 34, b: 40 },
      xaxis: { title: { text: "bin", standoff: 4 }, color: C.muted, showgrid: false, range: [0.5, nb + 0.5], fixedrange: true },
      yaxis: { title: { text: "scan", standoff: 4 }, color: C.muted, showgrid: false, range: [first - 0.5, last + 0.5], fixedrange: true },
    }), Object.assign({}, CONFIG, { displayModeBar: false }));
    let cv = $("heatmap-canvas");
    if (!cv) {
      cv = document.createElement("canvas");
      cv.id = "heatmap-canvas";
      gd.appendChild(cv);
    }
    heatImage(D.heat, zr, cv);
    const sz = gd._fullLayout._size;  // the plot area, px
    Object.assign(cv.style, { left: `${sz.l}px`, top: `${sz.t}px`, width: `${sz.w}px`, height: `${sz.h}px` });
    PCD.heat = { rows: D.heat.length, cols: w, first, last, zr, seqs: D.heatSeq.slice(), newest: Array.from(D.heat[D.heat.length - 1]) };
  }
  PCD.drawHeatmap = drawHeatmap;

  function cursorShapes() {
    if (!D.replay || D.lastSeq === null) return [];
    return [{ type: "line", yref: "paper", y0: 0, y1: 1, x0: D.lastSeq, x1: D.lastSeq,
      line: { color: C.cursor, width: 1.5, dash: "dot" } }];
  }

  function drawTrends() {
    const t = D.trend, seq = t.map((r) => r.seq);
    const col = (k) => t.map((r) => (r[k] === null ? NaN : r[k]));
    Plotly.react("trend-2s", [{ x: seq, y: col("two_sigma"), type: "scatter", mode: "lines", name: "2σ",
      line: { color: C.profile, width: 1.6 } }], layout("CD 2σ", { showlegend: false, shapes: cursorShapes(),
      xaxis: { title: { text: "scan", standoff: 4 }, gridcolor: C.grid, color: C.muted },
      yaxis: { title: { text: "g/m²", standoff: 4 }, gridcolor: C.grid, color: C.muted, rangemode: "tozero" } }), CONFIG);
    Plotly.react("trend-var", [
      { x: seq, y: col("var_md"), type: "scatter", mode: "lines", name: "MD", line: { color: C.md, width: 1.6 } },
      { x: seq, y: col("var_cd"), type: "scatter", mode: "lines", name: "CD", line: { color: C.cd, width: 1.6 } },
      { x: seq, y: col("var_res"), type: "scatter", mode: "lines", name: "residual", line: { color: C.res, width: 1.2, dash: "dot" } },
    ], layout(`Variance · last ${D.meta.variance_window || ""} scans`, { shapes: cursorShapes(),
      xaxis: { title: { text: "scan", standoff: 4 }, gridcolor: C.grid, color: C.muted },
      yaxis: { title: { text: "(g/m²)²", standoff: 4 }, gridcolor: C.grid, color: C.muted, rangemode: "tozero" } }), CONFIG);
  }

  function drawLoop() {
    const t = D.trend, x = t.map((r) => r.t !== null ? r.t : r.seq);
    const col = (k) => t.map((r) => (r[k] === null ? NaN : r[k]));
    const shapes = cursorShapes().map((s) => Object.assign(s, { x0: t[D.index] && t[D.index].t, x1: t[D.index] && t[D.index].t }));
    Plotly.react("loop-y", [
      { x, y: col("r"), type: "scatter", mode: "lines", name: "setpoint", line: { color: C.r, width: 2, dash: "dash" } },
      { x, y: col("y"), type: "scatter", mode: "lines", name: "measurement", line: { color: C.y, width: 1.6 } },
    ], layout("Setpoint and measurement", { shapes,
      xaxis: { title: { text: "process time, s", standoff: 4 }, gridcolor: C.grid, color: C.muted },
      yaxis: { gridcolor: C.grid, color: C.muted } }), CONFIG);
    const lim = D.meta.limits || {}, ls = shapes.slice();
    for (const k of ["u_min", "u_max"]) if (lim[k] !== null && lim[k] !== undefined)
      ls.push({ type: "line", xref: "paper", x0: 0, x1: 1, y0: lim[k], y1: lim[k], line: { color: C.range, dash: "dash", width: 1.5 } });
    Plotly.react("loop-u", [{ x, y: col("u"), type: "scatter", mode: "lines", name: "output", line: { color: C.u, width: 1.6 } }],
      layout("Output", { showlegend: false, shapes: ls,
        xaxis: { title: { text: "process time, s", standoff: 4 }, gridcolor: C.grid, color: C.muted },
        yaxis: { gridcolor: C.grid, color: C.muted } }), CONFIG);
  }

  // ------------------------------------------------------------------ header, events, operator panel
  function icon(status) {
    const s = NE107[status];
    if (!s) return "";
    const c = s.color;
    const shapes = {
      failure: `<circle cx="26" cy="26" r="23" fill="${c}"/><path d="M16 16 L36 36 M36 16 L16 36" stroke="#fff" stroke-width="6" stroke-linecap="round"/>`,
      function_check: `<rect x="4" y="4" width="44" height="44" rx="6" fill="${c}"/><text x="26" y="36" font-size="28" font-weight="700" text-anchor="middle" fill="#0a0e13">C</text>`,
      out_of_specification: `<path d="M26 3 L50 47 L2 47 Z" fill="${c}"/><text x="26" y="42" font-size="26" font-weight="700" text-anchor="middle" fill="#0a0e13">?</text>`,
      maintenance_required: `<path d="M26 2 L50 26 L26 50 L2 26 Z" fill="${c}"/><text x="26" y="35" font-size="24" font-weight="700" text-anchor="middle" fill="#fff">M</text>`,
      good: `<circle cx="26" cy="26" r="23" fill="${c}"/><path d="M14 27 L23 36 L39 18" stroke="#fff" stroke-width="6" fill="none" stroke-linecap="round" stroke-linejoin="round"/>`,
    };
    return `<svg viewBox="0 0 52 52" role="img" aria-label="${s.label}">${shapes[status]}</svg>`;
  }

  function drawHeader() {
    const st = D.state || {};
    const mode = st.mode || "";
    const m = $("mode");
    m.dataset.mode = mode; m.textContent = MODE_TEXT[mode] || (mode ? mode.toUpperCase() : "—");
    const s = $("status");
    const status = st.status || "";
    s.dataset.status = status;
    $("status-icon").innerHTML = icon(status);
    $("status-text").textContent = NE107[status] ? (NE107[status].code ? NE107[status].code + " · " : "") + NE107[status].label : "waiting for data";
    $("status-faults").textContent = (st.faults || []).map((f) => FAULT_TEXT[f] || f).join(", ");
    document.body.dataset.connected = String(!!D.connected);
    document.body.dataset.source = D.replay ? "replay" : "live";
    const last = D.trend.length ? D.trend[D.trend.length - 1] : null;
    if (D.meta.kind === "cd") {
      $("kpi-label").textContent = "2σ"; $("kpi-unit").textContent = "g/m²";
      const row = D.replay ? D.trend[D.index] : last;
      $("kpi-value").textContent = row ? fmt(row.two_sigma) : "—";
    } else if (D.meta.kind === "loop") {
      const row = D.replay ? D.trend[D.index] : last;
      $("kpi-label").textContent = "y"; $("kpi-unit").textContent = row && row.r !== null ? `SP ${fmt(row.r)} · u ${fmt(row.u)}` : (row ? `u ${fmt(row.u)}` : "");
      $("kpi-value").textContent = row ? fmt(row.y) : "—";
    }
    const seqText = D.meta.kind === "loop" ? "sample" : "scan";
    $("scan-seq").textContent = st.seq !== null && st.seq !== undefined ? `${seqText} ${st.seq}` : `${seqText} —`;
    $("conn-badge").textContent = D.replay ? "REPLAY" : D.connected ? "LIVE" : "NO DATA";
    const what = D.meta.source === "twin" ? "twin (process only)" : D.meta.source === "runtime" ? "runtime" : "";
    $("conn-text").textContent = D.replay ? D.meta.path : `${what} ${D.meta.endpoint || ""}`;
    const b = $("banner");
    if (!D.replay && !D.connected) { b.hidden = false; b.textContent = `NO CONNECTION: ${D.error || "waiting for the source"} — the values shown are old`; }
    else b.hidden = true;
    drawAge();
  }

  function drawAge() {
    if (D.replay) {
      const r = D.trend[D.index];
      $("scan-age").textContent = r && r.t !== null ? `t = ${fmt(r.t, 6)} s` : "";
      return;
    }
    if (D.age === null || D.age === undefined) { $("scan-age").textContent = ""; return; }
    const a = D.age + (performance.now() - D.ageAt) / 1000;
    $("scan-age").textContent = a < 1 ? "just now" : a < 120 ? `${a.toFixed(0)} s ago` : `${(a / 60).toFixed(0)} min ago`;
  }

  function eventText(e) {
    const who = e.user && e.user !== "config" ? e.user : "";
    const f = (k) => FAULT_TEXT[k] || k;
    switch (e.event) {
      case "fault": return { cls: e.status, text: `${f(e.fault)}`, who };
      case "fault_cleared": return { cls: "good", text: `cleared: ${f(e.fault)}`, who };
      case "mode": return { cls: who ? "operator" : "", text: `mode ${(e.old || "").toUpperCase()} → ${(e.new || "").toUpperCase()}${e.reason ? " (" + f(e.reason) + ")" : ""}`, who };
      case "setpoint": return { cls: "operator", text: `setpoint ${Array.isArray(e.new) || typeof e.new === "string" ? "profile" : fmt(e.old) + " → " + fmt(e.new)}`, who };
      case "manual_output": return { cls: "operator", text: "manual output changed", who };
      case "params": return { cls: "operator", text: `parameters ${JSON.stringify(e.new)}`, who };
      case "release_hold": return { cls: "operator", text: `hold released → ${(e.to || "").toUpperCase()}`, who };
      case "refused": return { cls: "failure", text: `refused ${e.action}: ${e.error}`, who };
      case "restored": return { cls: "", text: `restarted from checkpoint (scan ${e.seq})`, who: "" };
      case "start": return { cls: "", text: `runtime started (${e.controller || ""}, ${(e.mode || "").toUpperCase()})`, who: "" };
      case "connected": return { cls: "", text: "connected to the process", who: "" };
      case "gap": return { cls: "", text: `samples missed: ${e.last} → ${e.seq}`, who: "" };
      default: return { cls: "", text: e.event, who };
    }
  }

  function drawEvents() {
    const ev = D.events || [];
    const key = ev.length + "|" + (ev.length ? ev[ev.length - 1].time : "");
    if (key === D.eventsKey) return;
    D.eventsKey = key;
    const ol = $("event-list");
    ol.textContent = "";
    for (const e of ev.slice(-150).reverse()) {
      const { cls, text, who } = eventText(e);
      const li = document.createElement("li");
      li.dataset.event = e.event;
      const t = document.createElement("span");
      t.className = "t";
      const d = new Date(e.time);
      t.textContent = isNaN(d) ? "" : d.toLocaleTimeString([], { hour12: false });
      t.title = e.time || "";
      const dot = document.createElement("span");
      dot.className = "dot " + (cls || "");
      const body = document.createElement("span");
      if (who) { const w = document.createElement("span"); w.className = "who"; w.textContent = who + ": "; body.appendChild(w); }
      body.appendChild(document.createTextNode(text));
      li.append(t, dot, body);
      ol.appendChild(li);
    }
  }

  function drawOps() {
    const ops = $("ops");
    ops.hidden = !session.writes || D.replay;
    $("login-btn").hidden = !session.writes || D.replay || !!session.user;
    $("logout-btn").hidden = !session.user;
    $("user-name").textContent = session.user || "";
    $("ops-login").hidden = !!session.user;
    $("ops-actions").hidden = !session.user;
    if (!session.user) return;
    const mode = (D.state && D.state.mode) || "";
    for (const id of ["btn-auto", "btn-manual", "btn-hold"]) {
      const b = $(id);
      b.classList.toggle("current", b.dataset.mode === mode);
      b.disabled = b.dataset.mode === mode || !D.connected || (mode === "hold" && b.dataset.mode !== "hold" && false);
    }
    $("btn-release").disabled = mode !== "hold" || !D.connected;
    $("sp-label").textContent = D.meta.kind === "cd" ? "Target (flat profile, g/m²)" : "Setpoint";
    const outBtn = $("out-form").querySelector("button");
    outBtn.disabled = mode !== "manual" || !D.connected;
    if (D.meta.kind === "cd" && D.meta.n_zones) {
      const from = $("out-from"), to = $("out-to");
      from.max = to.max = D.meta.n_zones;
      if (!from.value) from.value = 1;
      if (!to.value) to.value = D.meta.n_zones;
    }
  }

  let renderPending = false, renderAgain = false;
  async function render() {
    if (renderPending) { renderAgain = true; return; }
    renderPending = true;
    try {
      do {
        renderAgain = false;
        const t0 = performance.now();
        drawHeader(); drawEvents(); drawOps();
        if (D.meta.kind === "cd" && D.cd) { drawProfile(); drawActuators(); await drawHeatmap(); drawTrends(); }
        else if (D.meta.kind === "loop" && D.trend.length) drawLoop();
        const seq = D.lastSeq;
        await new Promise((r) => requestAnimationFrame(() => r()));
        const ms = performance.now() - t0;
        if (seq !== null && seq !== undefined && !(seq in PCD.shown)) PCD.shown[seq] = Date.now();
        PCD.renders.push({ seq, ms, heatRows: D.heat.length, at: Date.now() });
        if (PCD.renders.length > 500) PCD.renders.shift();
        PCD.ready = true;
      } while (renderAgain);
    } finally { renderPending = false; }
  }

  // ------------------------------------------------------------------ live and replay
  async function live() {
    let version = -1, seq = -1;
    for (;;) {
      try {
        const { head, arrays } = await getBody(`/api/live?version=${version}&seq=${seq}&wait=20`);
        const restarted = head.meta.layout !== D.layout || (head.newest_seq !== null && seq > head.newest_seq);
        if (restarted && seq !== -1) { version = -1; seq = -1; reset(head.meta); continue; }
        apply(head, arrays);
        version = head.version;
        if (head.newest_seq !== null && head.newest_seq !== undefined) seq = head.newest_seq;
        await render();
      } catch (err) {
        PCD.errors.push(String(err));
        D.connected = false; D.error = "the view's server does not answer";
        drawHeader();
        await sleep(1000);
      }
    }
  }

  let want = null, busy = false, playing = null;
  async function showIndex(k) {
    want = k;
    if (busy) return;
    busy = true;
    try {
      while (want !== null) {
        const i = want; want = null;
        const { head, arrays } = await getBody(`/api/replay?index=${i}`);
        apply(head, arrays);
        label();
        await render();
      }
    } catch (err) { PCD.errors.push(String(err)); toast(String(err), true); }
    finally { busy = false; }
  }

  function label() {
    const r = D.trend[D.index];
    const n = D.meta.n_rows;
    $("slider").value = D.index;
    $("slider-label").textContent = r ? `${D.meta.kind === "loop" ? "sample" : "scan"} ${r.seq} · t ${fmt(r.t, 6)} s · row ${D.index + 1} of ${n}` : "";
  }

  async function replay() {
    D.replay = true;
    document.body.dataset.source = "replay";
    $("replaybar").hidden = false;
    const { head, arrays } = await getBody("/api/replay?index=-1&trend=1");
    apply(head, arrays);
    const s = $("slider");
    s.max = String(head.meta.n_rows - 1);
    label();
    await render();
    s.addEventListener("input", () => showIndex(Number(s.value)));
    $("play").addEventListener("click", () => {
      if (playing) { clearInterval(playing); playing = null; $("play").innerHTML = "&#9654;"; return; }
      if (D.index >= head.meta.n_rows - 1) showIndex(0);
      $("play").innerHTML = "&#10073;&#10073;";
      playing = setInterval(() => {
        if (busy) return;
        if (D.index >= head.meta.n_rows - 1) { clearInterval(playing); playing = null; $("play").innerHTML = "&#9654;"; return; }
        showIndex(D.index + 1);
      }, 100);
    });
  }

  // ------------------------------------------------------------------ login and commands
  function toast(text, bad) {
    const t = $("toast");
    t.textContent = text; t.classList.toggle("bad", !!bad); t.hidden = false;
    clearTimeout(toast.timer);
    toast.timer = setTimeout(() => { t.hidden = true; }, bad ? 9000 : 4000);
  }

  async function post(url, body) {
    const headers = { "Content-Type": "application/json" };
    if (session.csrf) headers["X-CSRF-Token"] = session.csrf;
    const r = await fetch(url, { method: "POST", headers, body: JSON.stringify(body), credentials: "same-origin" });
    let data = {};
    try { data = await r.json(); } catch (e) { data = {}; }
    return { ok: r.ok, status: r.status, data };
  }

  async function loadSession() {
    const r = await fetch("/api/session", { cache: "no-store", credentials: "same-origin" });
    session = await r.json();
    drawOps();
  }

  async function command(action, value, zones) {
    const r = await post("/api/command", { action, value, zones });
    if (r.status === 401) { session.user = null; session.csrf = null; drawOps(); }
    const what = action === "mode" ? String(value).toUpperCase() : action.replace("_", " ");
    if (r.ok) toast(`${what}: sent (${r.data.user})`);
    else toast(`${what} refused: ${r.data.error || "HTTP " + r.status}`, true);
    return r;
  }
  PCD.command = command;
  PCD.heatData = () => D.heat;  // the rows of the map (benchmarks/bench_view.py redraws them)

  function setTheme(t) {
    theme = t; C = THEMES[t]; HEAT = C.heat; LUT = makeLut();
    document.body.dataset.theme = t;
    $("theme-btn").textContent = t === "dark" ? "Light" : "Dark";
    try { localStorage.setItem("papercd-view-theme", t); } catch (e) { /* none */ }
    if (PCD.ready) render();
  }
  PCD.setTheme = setTheme;

  function wire() {
    setTheme(theme);
    $("theme-btn").addEventListener("click", () => setTheme(theme === "dark" ? "light" : "dark"));
    const dlg = $("login-dialog");
    $("login-btn").addEventListener("click", () => { $("login-error").textContent = ""; dlg.showModal(); $("login-user").focus(); });
    $("login-cancel").addEventListener("click", () => dlg.close());
    $("login-form").addEventListener("submit", async (ev) => {
      ev.preventDefault();
      const r = await post("/api/login", { user: $("login-user").value, password: $("login-password").value });
      $("login-password").value = "";
      if (!r.ok) { $("login-error").textContent = r.data.error || `HTTP ${r.status}`; return; }
      session.user = r.data.user; session.csrf = r.data.csrf;
      dlg.close();
      drawOps();
      toast(`logged in as ${session.user}`);
    });
    $("logout-btn").addEventListener("click", async () => {
      await post("/api/logout", {});
      session.user = null; session.csrf = null; drawOps();
    });
    for (const id of ["btn-auto", "btn-manual", "btn-hold"]) $(id).addEventListener("click", () => command("mode", $(id).dataset.mode));
    $("btn-release").addEventListener("click", () => command("release_hold", null));
    $("sp-form").addEventListener("submit", (ev) => { ev.preventDefault(); command("setpoint", Number($("sp-value").value)); });
    $("out-form").addEventListener("submit", (ev) => {
      ev.preventDefault();
      let zones = null;
      if (D.meta.kind === "cd") zones = [Number($("out-from").value) - 1, Number($("out-to").value) - 1];
      command("manual_output", Number($("out-value").value), zones);
    });
    setInterval(drawAge, 1000);
  }

  async function main() {
    wire();
    try {
      const info = await (await fetch("/api/info", { cache: "no-store" })).json();
      document.title = `papercd view · ${info.title}`;
      $("title").textContent = info.title;
      await loadSession();
      if (info.source === "replay") await replay();
      else await live();
    } catch (err) { PCD.errors.push(String(err)); toast(String(err), true); }
  }
  window.addEventListener("DOMContentLoaded", main);
})();
