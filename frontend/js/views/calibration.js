// A drive's cold-resistance calibrations (events from the API), and for an admin the
// "the motor is cold now" action that arms the next one.

import { declareCold, getCalibration, getEvents } from "../api.js";
import * as fmt from "../format.js";
import { clear, el, setText } from "./dom.js";

/** How far back the page lists calibrations, s. */
const LOOKBACK_S = 365 * 86400;
const KINDS = new Set(["calibration", "calibration_refused"]);

export class CalibrationView {
  constructor(container, driveId, isAdmin) {
    this.driveId = driveId;
    this.body = el("tbody");
    this.message = el("p", { class: "message", role: "status", id: "calibration-message" });
    this.state = el("p", { class: "calibration-state", id: "calibration-state" });
    const intro = el("p", { class: "sub" },
      "Ra0 is calibrated from the first 300 s of running after the motor was at ambient, " +
      "on evidence only: an admin's word (at creation, or the button below) or a standstill " +
      "of 5 thermal time constants. A warm winding reads as more resistance, and nothing in " +
      "the first minutes tells the two apart. A reading no cold winding of this motor gives " +
      "(3 sd from the configured Ra0) is refused and never applied.");
    const cold = isAdmin
      ? el("button", { type: "button", id: "declare-cold", onclick: () => this._declare() },
           "the motor is cold now")
      : null;
    container.append(this.state, intro, ...(cold ? [cold] : []), this.message,
      el("table", { class: "alarms", id: "calibration-list" },
        el("thead", {}, el("tr", {}, ...["when", "why cold", "factor", "Ra0", "outcome"]
          .map((c) => el("th", {}, c)))),
        this.body));
  }

  async refresh() {
    const now = Date.now() / 1000;
    try {
      const st = await getCalibration(this.driveId);
      this.state.dataset.state = st.state;
      setText(this.state, st.reason);
    } catch (e) {
      delete this.state.dataset.state;
      setText(this.state, `calibration state could not be loaded: ${e.message}`);
    }
    let events;
    try {
      events = await getEvents(this.driveId, now - LOOKBACK_S, now + 60);
    } catch (e) {
      setText(this.message, `calibrations could not be loaded: ${e.message}`);
      return;
    }
    const cal = events.filter((e) => KINDS.has(e.kind)).reverse();
    clear(this.body);
    if (!cal.length) {
      this.body.append(el("tr", {}, el("td", { colspan: 5, class: "empty" },
                                         "no calibration yet")));
    }
    for (const e of cal) {
      const applied = e.kind === "calibration";
      const factor = e.factor == null ? "—" : `×${e.factor.toFixed(4)}`;
      const ra0 = applied ? `${fmt.num(e.ra0_before_ohm, 4)} → ${fmt.num(e.ra0_ohm, 4)} Ω`
                          : `${fmt.num(e.ra0_before_ohm, 4)} Ω kept`;
      this.body.append(el("tr", { class: applied ? "calibration" : "calibration refused",
                                   dataset: { kind: e.kind } },
        el("td", {}, fmt.localTime(e.t)), el("td", {}, e.reason), el("td", {}, factor),
        el("td", {}, ra0), el("td", {}, applied ? "applied" : `refused: ${e.message}`)));
    }
  }

  async _declare() {
    try {
      await declareCold(this.driveId);
      setText(this.message, "armed: the next 300 s of running calibrate Ra0");
      await this.refresh();
    } catch (e) {
      setText(this.message, `could not arm the calibration: ${e.message}`);
    }
  }
}
