// plotly.js charts of a drive (window.Plotly, served locally from the plotly package).
// Live charts grow with Plotly.extendTraces in batches, in a bounded window.

import { RPM_PER_RAD_S } from "../model.js";
import { hoverTime, timeTicks } from "../timeaxis.js";

const Plotly = window.Plotly;
const CONFIG = { responsive: true, displaylogo: false };
const MARGIN = { l: 60, r: 60, t: 30, b: 40 };
/** Live points kept per trace: 30 min at 2 updates/s. */
export const LIVE_WINDOW_POINTS = 3600;

/** An x axis of epoch s whose ticks read the browser's local time (see timeaxis.js). */
function timeAxis(range) {
  const ticks = range ? timeTicks(range[0], range[1]) : { tickvals: [], ticktext: [] };
  return { type: "linear", tickmode: "array", zeroline: false, ...ticks,
           ...(range ? { range } : {}) };
}

/** A point's hover label: its local time (the trace's `text`) and value. */
const HOVER = "%{text}<br>%{y:.2f}";

/** Elements whose time ticks follow their x range (zoom, pan, a live window moving). */
const ticking = new WeakSet();

/** Keep `el`'s time ticks at round local times of whatever x range it shows. */
function followTicks(el) {
  if (ticking.has(el)) return;
  ticking.add(el);
  let pending = false;
  el.on("plotly_afterplot", () => {
    if (pending) return;
    pending = true;
    // Not from within plotly's own drawing: on the next turn of the event loop.
    setTimeout(() => {
      pending = false;
      const ax = el.layout && el.layout.xaxis;
      const hasData = (el.data || []).some((d) => d.x && d.x.length);
      if (!ax || !Array.isArray(ax.range) || !hasData) return;
      const { tickvals, ticktext } = timeTicks(Number(ax.range[0]), Number(ax.range[1]));
      const same = (a, b) => Array.isArray(a) && a.length === b.length && a.every((v, i) => v === b[i]);
      if (!same(ax.tickvals, tickvals) || !same(ax.ticktext, ticktext)) {
        Plotly.relayout(el, { "xaxis.tickvals": tickvals, "xaxis.ticktext": ticktext });
      }
    }, 0);
  });
}

function baseLayout(title, yTitle, extra = {}) {
  return {
    title: { text: title, font: { size: 14 } },
    margin: MARGIN,
    height: 260,
    xaxis: timeAxis(null),
    yaxis: { title: { text: yTitle } },
    legend: { orientation: "h", y: -0.25 },
    ...extra,
  };
}

function hline(y, color, label) {
  return {
    shape: { type: "line", xref: "paper", x0: 0, x1: 1, y0: y, y1: y,
             line: { color, width: 1.5, dash: "dash" } },
    annotation: { xref: "paper", x: 1, y, xanchor: "right", yanchor: "bottom", text: label,
                  showarrow: false, font: { color, size: 11 } },
  };
}

/** Half-width of the temperature band, in standard deviations of the estimate. */
export const BAND_SIGMAS = 2;
/** Legend name of the band's upper edge (tests look the trace up by it). */
export const BAND_NAME = `±${BAND_SIGMAS}σ of the estimate (°C)`;
/** Legend name of the temperature held while the samples are implausible (tests use it). */
export const HELD_NAME = "prediction, implausible data (°C)";
// Temperature chart traces: the band's two edges first, drawn under the estimate.
const T_BAND_LO = 0, T_BAND_HI = 1, T_OBSERVED = 2, T_MODEL = 3, T_HELD = 4, T_FORECAST = 5;
/** Legend name of the duty forecast's projection (tests look the trace up by it). */
export const FORECAST_NAME = "forecast at the recent duty (°C)";

/** Whether an estimate (or history bucket) is held as a prediction for data quality. */
const heldFor = (e) => Boolean(e.data_quality && (e.data_quality.held || !e.data_quality.plausible));

/** Temperature (observed / model only, in a ±2σ band) against warning and trip, speed, and
 * current with limits. */
export class LiveCharts {
  constructor(tempEl, speedEl, currentEl) {
    this.els = [tempEl, speedEl, currentEl];
    this.queue = [];
    const line = (name, color, extra = {}) => ({ x: [], y: [], text: [], name, type: "scatter",
                                                  mode: "lines", line: { color },
                                                  hovertemplate: HOVER, ...extra });
    const band = { line: { width: 0 }, connectgaps: false, hoverinfo: "skip" };
    Plotly.newPlot(tempEl, [
      line(`−${BAND_SIGMAS}σ (°C)`, "rgba(0,0,0,0)", { ...band, showlegend: false }),
      line(BAND_NAME, "rgba(0,0,0,0)", { ...band, fill: "tonexty",
                                         fillcolor: "rgba(31,95,168,0.15)" }),
      line("armature, observed (°C)", "#1f5fa8", { connectgaps: false }),
      line("model prediction only, no current (°C)", "#888",
           { line: { color: "#888", dash: "dot" }, connectgaps: false }),
      line(HELD_NAME, "#d35400",
           { line: { color: "#d35400", dash: "dot", width: 2.5 }, connectgaps: false }),
      line(FORECAST_NAME, "#8e44ad", { line: { color: "#8e44ad", dash: "dot", width: 2 } }),
    ], baseLayout("Armature temperature", "°C"), CONFIG);
    Plotly.newPlot(speedEl, [
      line("speed (rad/s)", "#2a7d2a"),
      line("rpm", "rgba(0,0,0,0)", { yaxis: "y2", hoverinfo: "skip", showlegend: false,
                                     line: { width: 0 } }),
    ], baseLayout("Speed", "rad/s", {
      yaxis2: { title: { text: "rpm" }, overlaying: "y", side: "right", showgrid: false },
    }), CONFIG);
    Plotly.newPlot(currentEl, [
      line("continuous limit (A)", "#2a7d2a"),
      line("600 s limit (A)", "#e0a030", { fill: "tonexty", fillcolor: "rgba(224,160,48,0.15)" }),
      line("60 s limit (A)", "#c0392b", { fill: "tonexty", fillcolor: "rgba(192,57,43,0.12)" }),
      line("RMS current (A)", "#222"),
    ], baseLayout("Armature current and thermal current limits", "A"), CONFIG);
    this.els.forEach(followTicks);
  }

  setThresholds(warningC, tripC) {
    const w = hline(warningC, "#e0a030", `warning ${warningC.toFixed(0)} °C`);
    const t = hline(tripC, "#c0392b", `trip ${tripC.toFixed(0)} °C`);
    Plotly.relayout(this.els[0], { shapes: [w.shape, t.shape], annotations: [w.annotation, t.annotation] });
  }

  /** Queue estimates; `flush()` draws them all with one extendTraces per chart. */
  push(estimates) {
    this.queue.push(...estimates);
  }

  /** Fill from history buckets (means, and limits if asked for), before live points arrive. */
  pushHistory(h) {
    for (let k = 0; k < h.t.length; k++) {
      const limits = h.continuous_current_a ? {
        continuous_current_a: h.continuous_current_a[k],
        short_time_current_60s_a: h.short_time_current_60s_a[k],
        short_time_current_600s_a: h.short_time_current_600s_a[k],
      } : null;
      this.queue.push({ t: h.t[k], temperature_c: h.temperature_c_mean[k],
                        temperature_sd_k: h.temperature_sd_k ? h.temperature_sd_k[k] : null,
                        observable: h.observable_fraction[k] >= 0.5,
                        data_quality: { plausible: !(h.implausible_fraction &&
                                                     h.implausible_fraction[k] >= 0.5) },
                        speed_rad_s: h.speed_rad_s_mean[k], current_rms_a: h.current_rms_a_mean[k],
                        limits });
    }
  }

  flush() {
    if (!this.queue.length) return 0;
    const q = this.queue.sort((a, b) => a.t - b.t);
    this.queue = [];
    const x = q.map((e) => e.t);
    const text = q.map((e) => hoverTime(e.t));
    const held = q.map((e) => (heldFor(e) ? e.temperature_c : null));
    const obs = q.map((e) => (e.observable && !heldFor(e) ? e.temperature_c : null));
    const model = q.map((e) => (e.observable || heldFor(e) ? null : e.temperature_c));
    // A bucket stored without a standard deviation (an older version) leaves a gap.
    const edge = (sign) => q.map((e) => (Number.isFinite(e.temperature_sd_k)
      ? e.temperature_c + sign * BAND_SIGMAS * e.temperature_sd_k : null));
    const n = LIVE_WINDOW_POINTS;
    Plotly.extendTraces(this.els[0], { x: [x, x, x, x, x], text: [text, text, text, text, text],
                                       y: [edge(-1), edge(1), obs, model, held] },
                        [T_BAND_LO, T_BAND_HI, T_OBSERVED, T_MODEL, T_HELD], n);
    const w = q.map((e) => e.speed_rad_s);
    Plotly.extendTraces(this.els[1], { x: [x, x], text: [text, text],
                                       y: [w, w.map((v) => v * RPM_PER_RAD_S)] },
                        [0, 1], n);
    const lim = (key) => q.map((e) => (e.limits ? e.limits[key] : null));
    Plotly.extendTraces(this.els[2], {
      x: [x, x, x, x], text: [text, text, text, text],
      y: [lim("continuous_current_a"), lim("short_time_current_600s_a"),
          lim("short_time_current_60s_a"), q.map((e) => e.current_rms_a)],
    }, [0, 1, 2, 3], n);
    return q.length;
  }

  /** The duty forecast's projection (epoch s, °C), replacing the last one. */
  setForecast(t, temperatureC) {
    Plotly.restyle(this.els[0], { x: [t], y: [temperatureC], text: [t.map(hoverTime)] },
                   [T_FORECAST]);
  }

  /** Points drawn on the temperature chart (tests read this). */
  pointCount() {
    return this.els[0].data[T_OBSERVED].x.length;
  }

  destroy() {
    this.els.forEach(purge);
  }
}

/** Measured va, ia and the filter's ia_hat over the last ~200 ms (the paper's Fig. 4). */
export function drawWaveform(el, w) {
  const tEnd = w.t.length ? w.t[w.t.length - 1] : 0;
  const ms = w.t.map((t) => (t - tEnd) * 1000);
  Plotly.react(el, [
    { x: ms, y: w.ia, name: "ia measured (A)", type: "scatter", mode: "lines",
      line: { color: "#999", width: 1 } },
    { x: ms, y: w.ia_hat, name: "ia estimated (A)", type: "scatter", mode: "lines",
      line: { color: "#c0392b", width: 1.5 } },
    { x: ms, y: w.va, name: "va measured (V)", type: "scatter", mode: "lines", yaxis: "y2",
      line: { color: "#1f5fa8", width: 1 } },
  ], {
    title: { text: "Waveform: last cycles", font: { size: 14 } },
    margin: MARGIN, height: 260, legend: { orientation: "h", y: -0.3 },
    xaxis: { title: { text: "ms before the latest sample" } },
    yaxis: { title: { text: "A" } },
    yaxis2: { title: { text: "V" }, overlaying: "y", side: "right", showgrid: false },
  }, CONFIG);
}

export const HISTORY_QUANTITIES = {
  temperature_c: { label: "armature temperature", unit: "°C" },
  speed_rad_s: { label: "speed", unit: "rad/s" },
  current_rms_a: { label: "RMS current", unit: "A" },
};

/**
 * Downsampled history: the mean with a min-max band, of one quantity; the temperature also
 * with the ±2σ of its estimate around the mean (σ: the bucket's RMS standard deviation).
 */
export function drawHistory(el, h, quantity, range) {
  const q = HISTORY_QUANTITIES[quantity];
  const x = h.t;
  const text = h.t.map(hoverTime);
  const traces = [
    { x, y: h[`${quantity}_min`], name: "min", type: "scatter", mode: "lines",
      line: { width: 0 }, showlegend: false, hoverinfo: "skip" },
    { x, text, y: h[`${quantity}_max`], name: `min–max (${q.unit})`, type: "scatter",
      mode: "lines", line: { width: 0 }, fill: "tonexty", fillcolor: "rgba(31,95,168,0.2)",
      hovertemplate: HOVER },
    { x, text, y: h[`${quantity}_mean`], name: `mean (${q.unit})`, type: "scatter",
      mode: "lines", line: { color: "#1f5fa8" }, hovertemplate: HOVER },
  ];
  if (quantity === "temperature_c" && h.implausible_fraction) {
    // Buckets where the samples were implausible: the temperature there was held.
    const held = h.temperature_c_mean.map((m, k) => (h.implausible_fraction[k] > 0 ? m : null));
    if (held.some((v) => v !== null)) {
      traces.push({ x, text, y: held, name: HELD_NAME, type: "scatter", mode: "markers",
                    marker: { color: "#d35400", size: 5 }, hovertemplate: HOVER });
    }
  }
  if (quantity === "temperature_c" && h.temperature_sd_k) {
    const edge = (sign) => h.temperature_c_mean.map((m, k) => {
      const sd = h.temperature_sd_k[k];
      return Number.isFinite(sd) ? m + sign * BAND_SIGMAS * sd : null;
    });
    const dotted = { type: "scatter", mode: "lines", connectgaps: false, text,
                     hovertemplate: HOVER, line: { color: "#1f5fa8", width: 1, dash: "dot" } };
    traces.push({ x, y: edge(-1), name: `−${BAND_SIGMAS}σ`, showlegend: false, ...dotted },
                { x, y: edge(1), name: `mean ±${BAND_SIGMAS}σ of the estimate (°C)`, ...dotted });
  }
  Plotly.react(el, traces, {
    title: { text: `History: ${q.label} (${h.t.length} buckets)`, font: { size: 14 } },
    margin: MARGIN, height: 300, legend: { orientation: "h", y: -0.25 },
    xaxis: timeAxis(range),
    yaxis: { title: { text: q.unit } },
  }, CONFIG);
  followTicks(el);
}

/** Call `fn(startS, endS)` (epoch s) when the user zooms or pans a time axis, `fn(null)`
 * on autoscale. */
export function onXRange(el, fn) {
  if (typeof el.on !== "function") {
    Plotly.newPlot(el, [], { margin: MARGIN, height: 300, xaxis: timeAxis(null) }, CONFIG);
  }
  el.on("plotly_relayout", (ev) => {
    if (ev["xaxis.autorange"]) fn(null, null);
    else if (ev["xaxis.range[0]"] !== undefined) {
      fn(Number(ev["xaxis.range[0]"]), Number(ev["xaxis.range[1]"]));
    } else if (Array.isArray(ev["xaxis.range"])) {
      fn(Number(ev["xaxis.range"][0]), Number(ev["xaxis.range"][1]));
    }
  });
}

/** Release a chart (its listeners and data); harmless on a never-drawn element. */
export function purge(el) {
  ticking.delete(el);
  Plotly.purge(el);
}

/** One fit of a commissioning test: the measured quantity and the fitted model over time. */
export function drawFit(el, trace) {
  const unit = ` (${trace.unit})`;
  // plotly renders a little HTML in titles: a test's name must stay text.
  const quantity = trace.quantity.replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;");
  Plotly.react(el, [
    { x: trace.t_s, y: trace.measured, name: `measured${unit}`, type: "scatter", mode: "lines",
      line: { color: "#999", width: 1 } },
    { x: trace.t_s, y: trace.fitted, name: `fitted${unit}`, type: "scatter", mode: "lines",
      line: { color: "#c0392b", width: 1.5 } },
  ], {
    title: { text: quantity, font: { size: 13 } },
    margin: MARGIN, height: 240, legend: { orientation: "h", y: -0.35 },
    xaxis: { title: { text: "s from the recording's start" } },
    yaxis: { title: { text: `${quantity}${unit}` } },
  }, CONFIG);
}
