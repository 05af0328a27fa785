// A drive's alarms, newest first, with acknowledgement (who is asked once per browser session).

import { ackAlarm, listAlarms } from "../api.js";
import * as fmt from "../format.js";
import { clear, el, setText } from "./dom.js";

const USER_KEY = "dcmonitor.ackBy";

export class AlarmsView {
  /** `onLoaded()` runs after each refresh; `active` then holds the active alarms. */
  constructor(container, driveId, canAck, onLoaded = () => {}) {
    this.driveId = driveId;
    this.canAck = canAck;
    this.onLoaded = onLoaded;
    this.active = [];
    this.body = el("tbody");
    this.who = el("input", { id: "ack-by", placeholder: "your name", maxlength: 200,
                             value: sessionStorage.getItem(USER_KEY) || "" });
    this.message = el("p", { class: "message", role: "status" });
    container.append(
      canAck ? el("label", {}, "acknowledge as ", this.who) : el("p", { class: "sub" },
        "signed in without the right to acknowledge (viewer or admin)"),
      this.message,
      el("table", { class: "alarms", id: "alarm-list" },
        el("thead", {}, el("tr", {}, ...["raised", "alarm", "value", "threshold", "cleared",
                                          "acknowledged", ""].map((c) => el("th", {}, c)))),
        this.body));
  }

  async refresh() {
    let alarms;
    try {
      alarms = await listAlarms({ driveId: this.driveId });
    } catch (e) {
      setText(this.message, `alarms could not be loaded: ${e.message}`);
      return;
    }
    this.active = alarms.filter((a) => a.active);
    this.onLoaded();
    clear(this.body);
    if (!alarms.length) {
      this.body.append(el("tr", {}, el("td", { colspan: 7, class: "empty" }, "no alarms")));
    }
    for (const a of alarms.reverse()) {
      const unit = a.kind === "current" ? "A" : "K"; // temperature and cooling: K
      const ack = a.acked_by
        ? `${a.acked_by}, ${fmt.localTime(a.acked_at)}`
        : "";
      const button = a.acked_by || !this.canAck ? null : el("button", { class: "ack", onclick: () => this._ack(a.id) },
                                            "Acknowledge");
      this.body.append(el("tr", { class: `level-${a.level}${a.active ? " active" : ""}`,
                                  dataset: { alarmId: a.id } },
        el("td", {}, fmt.localTime(a.raised_at)),
        el("td", {}, `${a.kind} ${a.level}${a.active ? " (active)" : ""}`),
        el("td", {}, `${fmt.num(a.value, 1)} ${unit}`),
        el("td", {}, `${fmt.num(a.threshold, 1)} ${unit}`),
        el("td", {}, a.cleared_at ? fmt.localTime(a.cleared_at) : "—"),
        el("td", { class: "acked-by" }, ack),
        el("td", {}, button)));
    }
  }

  async _ack(alarmId) {
    const by = this.who.value.trim();
    if (!by) {
      setText(this.message, "enter your name to acknowledge");
      this.who.focus();
      return;
    }
    sessionStorage.setItem(USER_KEY, by);
    try {
      await ackAlarm(alarmId, by);
      setText(this.message, "");
    } catch (e) {
      setText(this.message, `not acknowledged: ${e.message}`);
    }
    await this.refresh();
  }
}
