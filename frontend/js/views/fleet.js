// The fleet page: one row per drive, updated live, sorted by thermal headroom.

import { LiveConnection, listAlarms, listDrives, listForecasts } from "../api.js";
import * as fmt from "../format.js";
import {
  EstimateAge, RPM_PER_RAD_S, dataQuality, driveState, fleetRows, fraction, thresholdsC,
} from "../model.js";
import { clear, el, setClass, setText, setTitle } from "./dom.js";
import { marginText } from "./forecast.js";

const COLUMNS = ["drive", "state", "armature temperature", "speed", "current / continuous limit",
                 "time to trip", "at the last 10 min's duty", "observability", "alarms"];

export class FleetPage {
  constructor(shell, me) {
    this.shell = shell;
    this.me = me;
    this.drives = [];
    this.estimates = new Map(); // drive id -> estimate
    this.ages = new Map(); // drive id -> EstimateAge
    this.alarms = [];
    this.forecasts = new Map(); // drive id -> forecast summary (the last 10 min's duty)
    this.rows = new Map(); // drive id -> row view
    this.options = { sort: "headroom", filter: "all" };
    this.renderPending = false;
    // The update loop's own cost (ms, performance.now()), read by the tests and `make bench`;
    // lastT: the newest estimate's time, epoch s.
    this.stats = { renders: 0, renderMs: 0, maxRenderMs: 0, updateMs: 0, messages: 0,
                   estimates: 0, lastT: 0 };
    window.__dcmonitorFleetStats = this.stats; // read by the browser tests and the benchmark

    shell.setTitle("fleet");
    clear(shell.root);
    const sort = el("select", { id: "sort", onchange: (e) => this._option("sort", e.target.value) },
      el("option", { value: "headroom" }, "least thermal headroom first"),
      el("option", { value: "name" }, "name"));
    const filter = el("select", { id: "filter", onchange: (e) => this._option("filter", e.target.value) },
      el("option", { value: "all" }, "all drives"),
      el("option", { value: "alarm" }, "drives in alarm"));
    this.summary = el("span", { class: "summary" });
    this.body = el("tbody");
    shell.root.append(
      el("section", { class: "toolbar" }, el("h1", {}, "Fleet"),
        el("label", {}, "sort ", sort), el("label", {}, "show ", filter), this.summary),
      el("table", { class: "fleet", id: "fleet" },
        el("thead", {}, el("tr", {}, ...COLUMNS.map((c) => el("th", {}, c)))), this.body));

    this._refreshDrives();
    this._refreshAlarms();
    this._refreshForecasts();
    this.live = new LiveConnection({
      onEstimates: (list, serverTime) => this._estimates(list, serverTime),
      onAlarmsChanged: () => this._refreshAlarms(),
      onStatus: (s, info) => shell.setStatus(s, info),
      onTiming: (ms) => { this.stats.updateMs += ms; },
    });
    // Staleness ("no data") needs a render even when nothing arrives; new drives appear.
    this.timers = [setInterval(() => this._scheduleRender(), 5000),
                   setInterval(() => this._refreshDrives(), 30000),
                   setInterval(() => this._refreshAlarms(), 15000),
                   setInterval(() => this._refreshForecasts(), 30000)];
  }

  destroy() {
    this.live.close();
    this.timers.forEach(clearInterval);
  }

  _option(key, value) {
    this.options[key] = value;
    this._scheduleRender();
  }

  async _refreshDrives() {
    try {
      this.drives = await listDrives();
      this._scheduleRender();
    } catch (e) {
      setText(this.summary, `drives could not be loaded: ${e.message}`);
    }
  }

  async _refreshAlarms() {
    try {
      this.alarms = await listAlarms({ active: true });
      this._scheduleRender();
    } catch (e) {
      setText(this.summary, `alarms could not be loaded: ${e.message}`);
    }
  }

  async _refreshForecasts() {
    try {
      this.forecasts = new Map((await listForecasts(600)).map((f) => [f.drive_id, f]));
      this._scheduleRender();
    } catch (e) {
      // the column keeps its last values; the next refresh tries again
    }
  }

  _estimates(list, serverTime) {
    this.stats.messages += 1;
    this.stats.estimates += list.length;
    let unknown = false;
    for (const est of list) {
      this.estimates.set(est.drive_id, est);
      this.ages.set(est.drive_id, new EstimateAge(est, serverTime));
      this.stats.lastT = Math.max(this.stats.lastT, est.t);
      if (!this.drives.some((d) => d.id === est.drive_id)) unknown = true;
    }
    if (unknown) this._refreshDrives();
    this._scheduleRender();
  }

  _scheduleRender() {
    if (this.renderPending) return;
    this.renderPending = true;
    requestAnimationFrame(() => {
      this.renderPending = false;
      this._render();
    });
  }

  _render() {
    const t0 = performance.now();
    const rows = fleetRows(this.drives, this.estimates, this.alarms, this.options);
    const seen = new Set();
    let previous = null;
    for (const r of rows) {
      seen.add(r.drive.id);
      let view = this.rows.get(r.drive.id);
      if (!view) {
        view = new FleetRow();
        this.rows.set(r.drive.id, view);
      }
      const age = this.ages.get(r.drive.id);
      view.update(r, age ? age.now() : Infinity, this.forecasts.get(r.drive.id));
      // Keep the DOM order equal to the sorted order, moving only what is out of place.
      const expected = previous ? previous.nextSibling : this.body.firstChild;
      if (expected !== view.tr) this.body.insertBefore(view.tr, expected);
      previous = view.tr;
    }
    for (const [id, view] of this.rows) {
      if (!seen.has(id)) {
        view.tr.remove();
        if (!this.drives.some((d) => d.id === id)) this.rows.delete(id);
      }
    }
    const inAlarm = rows.filter((r) => r.level !== "ok").length;
    setText(this.summary, `${this.drives.length} drives, ${inAlarm} in alarm`);
    const t1 = performance.now();
    performance.measure("fleet-render", { start: t0, end: t1 });
    this.stats.renders += 1;
    this.stats.renderMs += t1 - t0;
    this.stats.updateMs += t1 - t0;
    this.stats.maxRenderMs = Math.max(this.stats.maxRenderMs, t1 - t0);
  }
}

class FleetRow {
  constructor() {
    this.link = el("a", {});
    this.id = el("span", { class: "id" });
    this.state = el("span", {});
    // Shown only while the samples are implausible (the estimate held as a prediction).
    this.quality = el("span", { class: "badge dq", hidden: true });
    this.temp = el("span", { class: "value" });
    this.rise = el("span", { class: "sub" });
    this.tempFill = el("div", { class: "fill" });
    this.warnMark = el("div", { class: "mark warning" });
    this.speed = el("span", { class: "value" });
    this.rpm = el("span", { class: "sub" });
    this.current = el("span", { class: "value" });
    this.currentFill = el("div", { class: "fill" });
    this.ttl = el("span", { class: "value" });
    this.duty = el("span", { class: "value" });
    this.dutySub = el("span", { class: "sub" });
    this.obs = el("span", {});
    this.alarmCell = el("td", { class: "alarms" });
    this.alarmKey = "";
    this.tempCell = el("td", { class: "temp" }, this.temp, this.rise,
      el("div", { class: "bar", title: "0 K rise … trip" }, this.tempFill, this.warnMark));
    this.tr = el("tr", {},
      el("td", { class: "name" }, this.link, this.id),
      el("td", {}, this.state, this.quality),
      this.tempCell,
      el("td", {}, this.speed, this.rpm),
      el("td", {}, this.current, el("div", { class: "bar" }, this.currentFill)),
      el("td", {}, this.ttl),
      el("td", { class: "duty", title: "if the duty of the last 10 min repeats: the time to " +
                 "trip, and how much the duty's currents may grow (or must shrink)" },
         this.duty, this.dutySub),
      el("td", {}, this.obs),
      this.alarmCell);
  }

  update({ drive, est, alarms, level }, nowS, forecast) {
    this.tr.dataset.driveId = drive.id;
    this.link.href = `#/drive/${encodeURIComponent(drive.id)}`;
    setText(this.link, drive.name || drive.id);
    setText(this.id, drive.name ? drive.id : "");
    const state = driveState(drive, est, nowS);
    setText(this.state, state);
    setClass(this.state, `state state-${state.replace(" ", "-")}`);
    this.tr.dataset.alarm = level;
    setClass(this.tr, `level-${level}${state === "no data" ? " stale" : ""}`);

    const { warningC, tripC } = thresholdsC(drive);
    setText(this.temp, est ? fmt.degC(est.temperature_c) : "—");
    setTitle(this.tempCell, est ? `${fmt.plusMinusK(est.temperature_sd_k)}: one standard ` +
      "deviation of the estimate (filter covariance)" : "");
    setText(this.rise, est ? `+${fmt.kelvin(est.temperature_rise_k)} · trip ${fmt.degC(tripC)}` : "");
    const trip = drive.limits.trip_rise_k;
    this.tempFill.style.width = `${100 * fraction(est ? est.temperature_rise_k : 0, trip)}%`;
    setClass(this.tempFill, `fill level-${level}`);
    this.warnMark.style.left = `${100 * fraction(warningC - drive.ambient_c, trip)}%`;

    setText(this.speed, est ? fmt.radS(est.speed_rad_s) : "—");
    setText(this.rpm, est ? fmt.rpm(est.speed_rad_s * RPM_PER_RAD_S) : "");
    const cont = est ? est.limits.continuous_current_a : NaN;
    setText(this.current, est ? `${fmt.amps(est.current_rms_a)} / ${fmt.amps(cont)}` : "—");
    const over = est && est.current_rms_a > cont;
    this.currentFill.style.width = `${100 * fraction(est ? est.current_rms_a : 0, cont)}%`;
    setClass(this.currentFill, `fill${over ? " level-warning" : ""}`);
    const above = est ? est.limits.above_trip_k : null;
    setText(this.ttl, !est ? "—" : above !== null && above !== undefined
      ? `above trip by ${fmt.kelvin(above)}` : fmt.duration(est.limits.time_to_limit_s));
    if (!forecast) {
      setText(this.duty, "—");
      setText(this.dutySub, "");
    } else {
      const ttt = forecast.time_to_trip_s;
      setText(this.duty, ttt === null ? "safe" : ttt === 0 ? "above trip" : `trip in ${fmt.duration(ttt)}`);
      setText(this.dutySub, marginText(forecast.duty_scale_limit));
    }
    const dq = dataQuality(est);
    this.tr.dataset.quality = dq.state;
    this.quality.hidden = dq.state === "ok";
    setText(this.quality, dq.state === "implausible" ? `implausible data: ${dq.reason}`
      : dq.state === "held" ? "data suspect" : "");
    setClass(this.quality, `badge dq dq-${dq.state}`);
    setTitle(this.quality, dq.state === "implausible" ? "the samples cannot be explained by " +
      `the motor model (${dq.checks.join(", ")}); the estimate is a prediction held from ` +
      `${fmt.localTime(dq.since)}` : "");
    const observed = est && est.observable;
    const why = dq.prediction ? "prediction (implausible data)" : "model only (no current)";
    setText(this.obs, est ? (observed ? "observed" : why) : "—");
    setClass(this.obs, observed ? "obs" : "obs model-only");

    const key = alarms.map((a) => `${a.id}:${a.level}:${a.acked_by ? 1 : 0}`).join(",");
    if (key !== this.alarmKey) {
      this.alarmKey = key;
      clear(this.alarmCell);
      for (const a of alarms) {
        this.alarmCell.append(el("span", {
          class: `badge level-${a.level}${a.acked_by ? " acked" : ""}`,
          title: a.acked_by ? `acknowledged by ${a.acked_by}` : "not acknowledged",
        }, `${a.kind} ${a.level}${a.acked_by ? " ✓" : ""}`));
      }
    }
  }
}
