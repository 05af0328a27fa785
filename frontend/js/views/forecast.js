// The duty-cycle forecast of a drive: "at this duty, will it trip, and when?" — its
// figures, and the projection drawn dotted on the live temperature chart.

import { getForecast } from "../api.js";
import * as fmt from "../format.js";
import { el, setText } from "./dom.js";

const WINDOWS = [["10 min", 600], ["20 min", 1200], ["30 min", 1800], ["60 min", 3600]];
/** The projection drawn on the live chart reaches this far ahead at least, s (and past the
 * trip, if that comes within twice it). */
export const FORECAST_SHOW_S = 1800;

/** The drawn part of a trajectory: up to FORECAST_SHOW_S ahead, or a little past the trip
 * when that comes within 2·FORECAST_SHOW_S. */
export function shownTrajectory(f) {
  const t0 = f.trajectory.t[0];
  const ttt = f.time_to_trip_s;
  const ahead = ttt !== null && ttt < 2 * FORECAST_SHOW_S ? Math.max(FORECAST_SHOW_S, ttt * 1.1)
    : FORECAST_SHOW_S;
  const keep = f.trajectory.t.map((t) => t - t0 <= ahead);
  return { t: f.trajectory.t.filter((_, k) => keep[k]),
           temperature_c: f.trajectory.temperature_c.filter((_, k) => keep[k]) };
}

/** "may grow by 12 %" / "must shrink by 8 %" from a scale limit. */
export function marginText(scale) {
  // A drive nearly at rest: scaling its tiny current says nothing useful.
  if (scale >= 10) return "the duty may grow tenfold or more";
  const pct = (scale - 1) * 100;
  return pct >= 0 ? `the duty may grow by ${pct.toFixed(0)} %`
    : `the duty must shrink by ${(-pct).toFixed(0)} % to stay under trip`;
}

export class ForecastView {
  /** `onTrajectory(t[], temperature_c[])`: draw the projection (empty arrays: none). */
  constructor(root, driveId, onTrajectory) {
    this.driveId = driveId;
    this.onTrajectory = onTrajectory;
    this.window = el("select", { id: "forecast-window", onchange: () => this.refresh() },
      ...WINDOWS.map(([label, s]) => el("option", { value: String(s) }, label)));
    const figure = (id, label, title) => {
      const value = el("span", { class: "value", id });
      return { value, node: el("div", { class: "card", title }, el("div", { class: "label" }, label), value) };
    };
    this.figs = {
      peak: figure("forecast-peak", "settles at (cycle peak)",
                   "the highest temperature of the cyclic steady state the motor reaches if " +
                   "the recent duty repeats, °C"),
      warn: figure("forecast-warning", "time to warning at this duty",
                   "until the temperature first reaches the warning threshold, if the duty repeats"),
      trip: figure("forecast-trip", "time to trip at this duty",
                   "until the temperature first reaches the trip threshold, if the duty repeats"),
      margin: figure("forecast-margin", "duty margin",
                     "how much the duty's currents may be scaled and the cycle's peak stay under trip"),
    };
    this.info = el("p", { class: "sub", id: "forecast-info" });
    root.append(el("div", { class: "toolbar" }, el("label", {}, "repeat the duty of the last ", this.window)),
      el("div", { class: "cards-forecast" }, ...Object.values(this.figs).map((f) => f.node)), this.info);
  }

  async refresh() {
    let f;
    try {
      f = await getForecast(this.driveId, Number(this.window.value));
    } catch (e) {
      setText(this.info, e.status === 404 ? `no forecast yet: ${e.message}` : `forecast: ${e.message}`);
      this.onTrajectory([], []);
      return;
    }
    this.last = f;
    setText(this.figs.peak.value, f.cycle_peak_c === null ? "runaway" : fmt.degC(f.cycle_peak_c));
    setText(this.figs.warn.value, f.time_to_warning_s === 0 ? "above warning" : fmt.duration(f.time_to_warning_s));
    setText(this.figs.trip.value, f.time_to_trip_s === 0 ? "above trip" : fmt.duration(f.time_to_trip_s));
    setText(this.figs.margin.value, marginText(f.duty_scale_limit));
    setText(this.info, `from ${f.rows} history rows, ${fmt.localTime(f.duty_start)} – ` +
      `${fmt.localTime(f.duty_end)}; the cycle's low is ` +
      `${f.cycle_min_c === null ? "—" : fmt.degC(f.cycle_min_c)}. Dotted on the temperature chart.`);
    const shown = shownTrajectory(f);
    this.onTrajectory(shown.t, shown.temperature_c);
  }
}
