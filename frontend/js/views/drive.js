// A drive's page: live summary and charts, waveform, history, alarms, configuration.

import { LiveConnection, getDrive, getEstimate, getHistory, getWaveform } from "../api.js";
import * as fmt from "../format.js";
import {
  EstimateAge, RPM_PER_RAD_S, alarmLevel, dataQuality, driveState, thresholdsC,
} from "../model.js";
import { AlarmsView } from "./alarms.js";
import { CalibrationView } from "./calibration.js";
import { CommissioningView } from "./commissioning.js";
import { RefinementView } from "./refinement.js";
import {
  HISTORY_QUANTITIES, LiveCharts, drawHistory, drawWaveform, onXRange, purge,
} from "./charts.js";
import { ConfigView } from "./config.js";
import { ForecastView } from "./forecast.js";
import { clear, el, setClass, setText } from "./dom.js";

/** Live charts start with this much history, s. */
const PREFILL_S = 600;
/** The most buckets ever asked for: a few per horizontal pixel at most. */
const MAX_HISTORY_POINTS = 2000;
const RANGES = { "1 h": 3600, "8 h": 8 * 3600, "24 h": 24 * 3600 };

export class DrivePage {
  constructor(shell, driveId, me) {
    this.shell = shell;
    this.me = me;
    this.driveId = driveId;
    this.timers = [];
    this.live = null;
    this.charts = null;
    this.est = null;
    shell.setTitle(driveId);
    clear(shell.root);
    this.message = el("p", { class: "message" });
    shell.root.append(el("p", {}, el("a", { href: "#/" }, "← fleet")), this.message);
    this._load();
  }

  async _load() {
    try {
      this.drive = await getDrive(this.driveId);
      if (this.destroyed) return; // left the page while waiting
    } catch (e) {
      setText(this.message, `drive '${this.driveId}': ${e.message}`);
      this.message.className = "message error";
      return;
    }
    this._build();
    this.charts = new LiveCharts(this.tempChart, this.speedChart, this.currentChart);
    this._thresholds();
    const now = Date.now() / 1000;
    try {
      const h = await getHistory(this.driveId, now - PREFILL_S, now, PREFILL_S, { limits: true });
      if (this.destroyed) return;
      this.charts.pushHistory(h);
      this.charts.flush();
    } catch (e) {
      setText(this.message, `history could not be loaded: ${e.message}`);
    }
    const est = await getEstimate(this.driveId).catch(() => null);
    if (this.destroyed) return;
    if (est) this._summary(est);
    this.live = new LiveConnection({
      drives: [this.driveId],
      onEstimates: (list, serverTime) => {
        this.charts.push(list);
        this._summary(list[list.length - 1], serverTime);
      },
      onAlarmsChanged: () => this.alarms.refresh(),
      onStatus: (s, info) => this.shell.setStatus(s, info),
    });
    this.timers.push(setInterval(() => this.charts.flush(), 1000)); // batches of points
    this.timers.push(setInterval(() => this._waveform(), 2000));
    this.timers.push(setInterval(() => this._summary(this.est), 5000)); // staleness
    this.timers.push(setInterval(() => this.alarms.refresh(), 15000)); // others' acks
    this.timers.push(setInterval(() => this.calibration.refresh(), 15000));
    this.timers.push(setInterval(() => this.forecast.refresh(), 30000)); // the duty moves on
    this.forecast.refresh();
    this._waveform();
    this.alarms.refresh();
    this.calibration.refresh();
    this._history(RANGES["1 h"]);
  }

  destroy() {
    this.destroyed = true;
    if (this.live) this.live.close();
    this.timers.forEach(clearInterval);
    if (this.charts) {
      this.charts.destroy();
      purge(this.waveChart);
      purge(this.historyChart);
    }
  }

  _build() {
    const d = this.drive;
    this.shell.setTitle(d.name || d.id);
    this.title = el("h1", {}, d.name || d.id);
    this.state = el("span", { class: "state" });
    this.alarmBadge = el("span", { class: "badge" });
    this.qualityBadge = el("span", { class: "badge dq", id: "drive-data-quality" });
    const card = (label, id) => {
      const value = el("div", { class: "value", id });
      const sub = el("div", { class: "sub" });
      return { node: el("div", { class: "card" }, el("div", { class: "label" }, label), value, sub),
               value, sub };
    };
    this.cards = {
      temp: card("armature temperature", "card-temperature"),
      speed: card("speed", "card-speed"),
      current: card("RMS current", "card-current"),
      cont: card("continuous limit at this speed", "card-continuous"),
      short: card("short-time limits", "card-short"),
      ttl: card("time to trip at this current", "card-ttl"),
    };
    // What each figure is, on hover.
    const defs = {
      temp: "the armature winding's temperature estimated from voltage and current, °C; " +
            "below it the rise above ambient, K",
      speed: "the shaft speed estimated from voltage and current, rad/s (and rpm)",
      current: "the RMS armature current over the last ~1 s, A (what heats the winding); " +
               "below it the mean current over the same second, A",
      cont: "the current the armature carries for ever at this speed, from the thermal " +
            "model, A",
      short: "the current it carries for 60 s (and 600 s) from its present temperature " +
             "before reaching trip, A",
      ttl: "the time until the trip temperature if the present RMS current and speed stay, s",
    };
    for (const [k, text] of Object.entries(defs)) this.cards[k].node.title = text;
    // One standard deviation of the estimate, under the temperature (the chart's band is ±2σ).
    this.cards.temp.sd = el("div", { class: "spread", id: "card-temperature-sd",
      title: "one standard deviation (σ) of the temperature estimate, from the filter's " +
             "covariance; the same for the rise. The chart's band is ±2σ." });
    this.cards.temp.value.after(this.cards.temp.sd);
    this.tempChart = el("div", { class: "chart", id: "chart-temperature" });
    this.speedChart = el("div", { class: "chart", id: "chart-speed" });
    this.currentChart = el("div", { class: "chart", id: "chart-current" });
    this.waveChart = el("div", { class: "chart", id: "chart-waveform" });
    this.historyChart = el("div", { class: "chart", id: "chart-history" });
    this.quantity = el("select", { id: "history-quantity",
                                   onchange: () => this._historyBetween(...this.span, false) },
      ...Object.entries(HISTORY_QUANTITIES).map(([k, q]) => el("option", { value: k }, `${q.label} (${q.unit})`)));
    const now = Date.now() / 1000;
    this.from = el("input", { type: "datetime-local", id: "history-from", value: fmt.epochToDatetimeLocal(now - 3600) });
    this.to = el("input", { type: "datetime-local", id: "history-to", value: fmt.epochToDatetimeLocal(now) });
    const rangeButtons = Object.entries(RANGES).map(([label, s]) =>
      el("button", { type: "button", class: "range", dataset: { range: label },
                     onclick: () => this._history(s) }, label));
    const custom = el("button", { type: "button", class: "range", dataset: { range: "custom" },
                                  onclick: () => this._customRange() }, "custom");
    this.historyInfo = el("span", { class: "sub", id: "history-info" });
    const alarmBox = el("div", {});
    const calibrationBox = el("div", {});
    const commissioningBox = el("div", {});
    const refinementBox = el("div", {});
    const configBox = el("div", {});
    const forecastBox = el("div", {});
    const admin = this.me.role === "admin";
    this.shell.root.append(
      el("header", { class: "drive-head" }, this.title, el("span", { class: "id" }, d.id), this.state,
         this.alarmBadge, this.qualityBadge),
      el("section", { class: "cards" }, ...Object.values(this.cards).map((c) => c.node)),
      el("section", { class: "charts" }, this.tempChart, this.speedChart, this.currentChart, this.waveChart),
      el("section", { id: "forecast" }, el("h2", {}, "At this duty: will it trip, and when?"), forecastBox),
      el("section", { class: "history" }, el("h2", {}, "History"),
         el("div", { class: "toolbar" }, ...rangeButtons, el("label", {}, "from ", this.from),
            el("label", {}, "to ", this.to), custom, this.quantity, this.historyInfo),
         this.historyChart),
      el("section", {}, el("h2", {}, "Alarms"), alarmBox),
      el("section", {}, el("h2", {}, "Cold-resistance calibration"), calibrationBox),
      el("section", { id: "refinement" }, el("h2", {}, "Thermal parameters in operation"),
         refinementBox),
      ...(admin ? [el("section", { id: "commissioning" },
                      el("h2", {}, "Commissioning the motor"), commissioningBox)] : []),
      el("section", {}, el("h2", {}, "Configuration"), configBox));
    this.alarms = new AlarmsView(alarmBox, d.id, ["admin", "viewer"].includes(this.me.role),
                                 () => this._summary(this.est));
    this.calibration = new CalibrationView(calibrationBox, d.id, this.me.role === "admin");
    const saved = (drive) => {
      this.drive = drive;
      this.title.textContent = drive.name || drive.id;
      this._thresholds();
    };
    this.config = new ConfigView(configBox, d, admin, saved);
    this.refinement = new RefinementView(refinementBox);
    this.forecast = new ForecastView(forecastBox, d.id,
                                     (t, c) => this.charts && this.charts.setForecast(t, c));
    if (admin) {
      this.commissioning = new CommissioningView(commissioningBox, d.id, (drive) => {
        saved(drive);
        this.config = new ConfigView(configBox, drive, admin, saved);
      });
    }
    onXRange(this.historyChart, (a, b) => {
      if (a === null) this._history(this.range);
      else this._historyBetween(a, b, false);
    });
  }

  _thresholds() {
    const { warningC, tripC } = thresholdsC(this.drive);
    this.charts.setThresholds(warningC, tripC);
  }

  _summary(est, serverTime) {
    if (est && est !== this.est) this.age = new EstimateAge(est, serverTime);
    this.est = est;
    const state = driveState(this.drive, est, this.age ? this.age.now() : Infinity);
    setText(this.state, state);
    setClass(this.state, `state state-${state.replace(" ", "-")}`);
    const level = alarmLevel(est, this.alarms.active);
    setText(this.alarmBadge, level === "ok" ? "no alarm" : `alarm: ${level}`);
    setClass(this.alarmBadge, `badge level-${level}`);
    this.alarmBadge.id = "drive-alarm";
    this.alarmBadge.dataset.level = level;
    const dq = dataQuality(est);
    this.qualityBadge.dataset.state = dq.state;
    setText(this.qualityBadge, dq.state === "implausible"
      ? `implausible data: ${dq.reason} · held since ${fmt.localTime(dq.since)}`
      : dq.state === "held" ? "data suspect: held as a prediction" : "data plausible");
    setClass(this.qualityBadge, `badge dq dq-${dq.state}`);
    this.qualityBadge.title = dq.state === "implausible" ? `checks that fired: ${dq.checks.join(", ")}`
      : "the samples are checked against the motor model's innovations";
    this.refinement.show(est, this.drive);
    if (!est) return;
    const c = this.cards;
    const { tripC } = thresholdsC(this.drive);
    setText(c.temp.value, fmt.degC(est.temperature_c));
    setText(c.temp.sd, `${fmt.plusMinusK(est.temperature_sd_k)} (1σ)`);
    const origin = { checkpoint: " · resumed after a restart", hot: " · hot start (no usable " +
                     "checkpoint)" }[est.start] || "";
    const predicted = dq.prediction ? " · held as a prediction (implausible data)"
      : " · model prediction only (no current)";
    setText(c.temp.sub, `rise ${fmt.kelvin(est.temperature_rise_k)}, trip at ${fmt.degC(tripC)}` +
      (est.observable ? "" : predicted) +
      (est.resumed || est.start === "hot" ? origin : ""));
    setClass(c.temp.node, `card${est.observable ? "" : " model-only"} level-${level}`);
    setText(c.speed.value, fmt.radS(est.speed_rad_s));
    setText(c.speed.sub, fmt.rpm(est.speed_rad_s * RPM_PER_RAD_S));
    setText(c.current.value, fmt.amps(est.current_rms_a));
    setText(c.current.sub, Number.isFinite(est.current_mean_a)
      ? `mean ${fmt.amps(est.current_mean_a)}` : "mean — (no samples since the restart)");
    setText(c.cont.value, fmt.amps(est.limits.continuous_current_a));
    const above = est.limits.above_trip_k;
    if (above !== null && above !== undefined) {
      // Above trip, a short-time current means nothing: the motor must cool first.
      setText(c.short.value, `above trip by ${fmt.kelvin(above)}`);
      setText(c.short.sub, est.limits.cooling_time_s === null ? "it does not cool below trip at zero current"
        : `cool for ≥ ${fmt.duration(est.limits.cooling_time_s)} at zero current`);
      setText(c.ttl.value, "above trip");
    } else {
      setText(c.short.value, `${fmt.amps(est.limits.short_time_current_60s_a)} for 60 s`);
      setText(c.short.sub, `${fmt.amps(est.limits.short_time_current_600s_a)} for 600 s`);
      setText(c.ttl.value, fmt.duration(est.limits.time_to_limit_s));
    }
    setClass(c.short.node, `card${above !== null && above !== undefined ? " level-trip" : ""}`);
    setText(c.ttl.sub, `estimate at ${fmt.localTime(est.t)}`);
  }

  async _waveform() {
    if (document.hidden) return;
    try {
      const w = await getWaveform(this.driveId);
      if (!this.destroyed) drawWaveform(this.waveChart, w);
    } catch (e) {
      setText(this.message, `waveform could not be loaded: ${e.message}`);
    }
  }

  _history(spanS) {
    this.range = spanS;
    const now = Date.now() / 1000;
    this._historyBetween(now - spanS, now, true);
  }

  _customRange() {
    const a = fmt.datetimeLocalToEpoch(this.from.value);
    const b = fmt.datetimeLocalToEpoch(this.to.value);
    if (!(a < b)) {
      setText(this.historyInfo, "from must be before to");
      return;
    }
    this._historyBetween(a, b, true);
  }

  async _historyBetween(startS, endS, setInputs) {
    const points = Math.min(MAX_HISTORY_POINTS, Math.max(50, this.historyChart.clientWidth || 800));
    const seq = (this.historySeq = (this.historySeq || 0) + 1);
    let h;
    try {
      h = await getHistory(this.driveId, startS, endS, points);
    } catch (e) {
      setText(this.historyInfo, `history could not be loaded: ${e.message}`);
      return;
    }
    if (seq !== this.historySeq || this.destroyed) return; // superseded, or the page left
    this.span = [startS, endS];
    if (setInputs) {
      this.from.value = fmt.epochToDatetimeLocal(startS);
      this.to.value = fmt.epochToDatetimeLocal(endS);
    }
    drawHistory(this.historyChart, h, this.quantity.value, [startS, endS]);
    const rows = h.n.reduce((s, n) => s + n, 0);
    setText(this.historyInfo, `${h.t.length} buckets of ${rows} rows, ` +
      `${fmt.localTime(startS)} – ${fmt.localTime(endS)}`);
    this.historyChart.dataset.buckets = String(h.t.length);
    this.historyChart.dataset.maxPoints = String(points);
  }
}
