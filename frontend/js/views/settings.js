// Settings: how the plant connects (OPC UA), and the alarm webhooks with their delivery log.

import {
  createWebhook, deleteWebhook, getPlant, listDrives, listWebhooks, patchWebhook, testWebhook,
  webhookDeliveries,
} from "../api.js";
import * as fmt from "../format.js";
import { clear, el, setText } from "./dom.js";

const KINDS = ["temperature", "current", "cooling"];
const LEVELS = [["warning", "warning"], ["trip", "trip"], ["ok", "cleared"]];

export class SettingsPage {
  constructor(shell, me) {
    this.shell = shell;
    this.admin = me.role === "admin";
    this.selected = null; // the webhook whose log is shown
    this.timers = [];
    shell.setTitle("settings");
    shell.setStatus("none"); // nothing live on this page
    clear(shell.root);
    this.plant = el("section", { id: "plant" }, el("h2", {}, "Connecting the plant: OPC UA"));
    shell.root.append(el("section", { class: "toolbar" }, el("h1", {}, "Settings")), this.plant);
    this._plant();
    if (!this.admin) {
      shell.root.append(el("section", { id: "webhooks-section" }, el("h2", {}, "Alarm webhooks"),
        el("p", { class: "message" }, "Only an admin manages webhooks.")));
      return;
    }
    this.message = el("p", { class: "message", id: "webhook-message" });
    this.rows = el("tbody");
    this.log = el("section", { id: "delivery-log", hidden: true });
    shell.root.append(el("section", { id: "webhooks-section" },
      el("h2", {}, "Alarm webhooks"),
      el("p", { class: "sub" }, "Every alarm change (raised, escalated, eased, cleared) is POSTed " +
         "as JSON, signed with HMAC-SHA256 (X-Dcmonitor-Signature) and with an Idempotency-Key " +
         "that a retry repeats; a receiver that fails is retried with growing delays."),
      el("table", { id: "webhooks" }, el("thead", {}, el("tr", {},
        ...["label", "URL", "drives", "kinds", "levels", "enabled", ""].map((c) => el("th", {}, c)))),
      this.rows),
      this._form(), this.message, this.log));
    this._refresh();
    this.timers.push(setInterval(() => this._refreshLog(), 2000));
  }

  destroy() {
    for (const t of this.timers) clearInterval(t);
  }

  async _plant() {
    let info;
    try {
      info = (await getPlant()).opcua;
    } catch (e) {
      this.plant.append(el("p", { class: "message error" }, e.message));
      return;
    }
    if (!info) {
      this.plant.append(el("p", { id: "opcua-off" }, "The OPC UA server is off. Set ",
        el("code", {}, "DCMONITOR_OPCUA_URL=opc.tcp://0.0.0.0:4840/dcmonitor"), " to switch it on."));
      return;
    }
    const row = (k, v) => el("tr", {}, el("th", {}, k), el("td", {}, v));
    this.plant.append(el("table", { id: "opcua" }, el("tbody", {},
      row("endpoint", el("code", { id: "opcua-url" }, info.url)),
      row("security", info.security.join(", ")),
      row("certificate SHA-1", el("code", { id: "opcua-thumbprint" }, info.certificate_sha1 || "—")),
      row("user name / password", info.user),
      row("browse path", el("code", {}, info.browse_path)),
      row("namespace", el("code", {}, info.namespace_uri)),
      row("values bad after", `${info.stale_s} s without data`))));
  }

  _form() {
    this.drive = el("select", { id: "webhook-drive" }, el("option", { value: "" }, "every drive"));
    listDrives().then((ds) => {
      for (const d of ds) this.drive.append(el("option", { value: d.id }, d.name ? `${d.name} (${d.id})` : d.id));
    }).catch(() => {});
    const boxes = (name, items) => items.map(([value, text]) => el("label", { class: "check" },
      el("input", { type: "checkbox", name, value, checked: true }), ` ${text}`));
    this.url = el("input", { id: "webhook-url", type: "url", size: 50, required: true,
                             placeholder: "https://receiver.example/dcmonitor" });
    this.label = el("input", { id: "webhook-label", size: 20, placeholder: "e.g. maintenance" });
    const form = el("form", { id: "webhook-form", class: "webhook-form", onsubmit: (e) => {
      e.preventDefault();
      this._create(form);
    } },
    el("h3", {}, "Add a webhook"),
    el("label", {}, "URL ", this.url), el("label", {}, "label ", this.label),
    el("label", {}, "drives ", this.drive),
    el("span", { class: "checks" }, "kinds: ", ...boxes("kinds", KINDS.map((k) => [k, k]))),
    el("span", { class: "checks" }, "levels: ", ...boxes("levels", LEVELS)),
    el("button", { type: "submit" }, "Add webhook"));
    return form;
  }

  async _create(form) {
    const picked = (name) => [...form.querySelectorAll(`input[name=${name}]:checked`)].map((i) => i.value);
    const body = { url: this.url.value.trim(), label: this.label.value.trim(),
                   kinds: picked("kinds"), levels: picked("levels"),
                   drive_id: this.drive.value || null };
    if (!body.kinds.length || !body.levels.length) { // the API reads an empty list as "all"
      this.message.className = "message error";
      setText(this.message, `not added: pick at least one ${body.kinds.length ? "level" : "kind"}`);
      return;
    }
    try {
      const made = await createWebhook(body);
      clear(this.message);
      this.message.className = "message ok";
      this.message.append(`Webhook ${made.id} added. Its signing secret, shown only now: `,
        el("code", { id: "webhook-secret" }, made.secret));
      this.url.value = "";
      this.label.value = "";
      await this._refresh();
    } catch (e) {
      this.message.className = "message error";
      setText(this.message, `not added: ${e.message}`);
    }
  }

  async _refresh() {
    let hooks;
    try {
      hooks = await listWebhooks();
    } catch (e) {
      this.message.className = "message error";
      setText(this.message, e.message);
      return;
    }
    clear(this.rows);
    if (!hooks.length) {
      this.rows.append(el("tr", {}, el("td", { class: "empty", colspan: 7 }, "no webhooks")));
    }
    for (const h of hooks) {
      const act = (text, fn, cls) => el("button", { type: "button", class: cls, onclick: fn }, text);
      this.rows.append(el("tr", { dataset: { id: h.id } },
        el("td", {}, h.label || h.id), el("td", { class: "url" }, h.url),
        el("td", {}, h.drive_id || "every drive"),
        el("td", {}, h.kinds.length ? h.kinds.join(", ") : "all"),
        el("td", {}, h.levels.length ? h.levels.map((l) => (l === "ok" ? "cleared" : l)).join(", ") : "all"),
        el("td", {}, h.enabled ? "yes" : "no"),
        el("td", { class: "actions" },
          act("log", () => this._showLog(h), "log"),
          act("send test", () => this._test(h), "test"),
          act(h.enabled ? "disable" : "enable", () => this._enable(h, !h.enabled), "toggle"),
          act("delete", () => this._delete(h), "delete"))));
    }
  }

  async _test(h) {
    try {
      await testWebhook(h.id);
      this.message.className = "message ok";
      setText(this.message, `test delivery queued for ${h.label || h.id}`);
      this._showLog(h);
    } catch (e) {
      this.message.className = "message error";
      setText(this.message, e.message);
    }
  }

  async _enable(h, enabled) {
    try {
      await patchWebhook(h.id, { enabled });
      await this._refresh();
    } catch (e) {
      this.message.className = "message error";
      setText(this.message, e.message);
    }
  }

  async _delete(h) {
    try {
      await deleteWebhook(h.id);
      if (this.selected && this.selected.id === h.id) {
        this.selected = null;
        this.log.hidden = true;
      }
      this.message.className = "message ok";
      setText(this.message, `webhook ${h.label || h.id} deleted`);
      await this._refresh();
    } catch (e) {
      this.message.className = "message error";
      setText(this.message, e.message);
    }
  }

  _showLog(h) {
    this.selected = h;
    this.log.hidden = false;
    this._refreshLog();
  }

  async _refreshLog() {
    const h = this.selected;
    if (!h) return;
    let deliveries;
    try {
      deliveries = await webhookDeliveries(h.id);
    } catch (e) {
      return; // deleted meanwhile, or the service is away: the next refresh tells
    }
    if (this.selected !== h) return;
    clear(this.log);
    const body = el("tbody");
    for (const d of deliveries) {
      const last = d.attempts[d.attempts.length - 1];
      const outcome = last ? (last.status !== null ? `HTTP ${last.status}` : last.error) : "not tried yet";
      const alarm = d.payload.alarm;
      body.append(el("tr", { class: `delivery delivery-${d.status}`, dataset: { key: d.key } },
        el("td", {}, fmt.localTime(d.created_at)), el("td", {}, d.event),
        el("td", {}, d.payload.drive_id || "—"),
        el("td", {}, alarm ? `${alarm.kind} ${alarm.level}` : "—"),
        el("td", { class: "status" }, d.status),
        el("td", { class: "attempts", title: d.attempts.map((a) => `${a.n}: ${fmt.localTime(a.at)} ` +
          `${a.status !== null ? `HTTP ${a.status}` : a.error} (${Math.round(a.duration_s * 1000)} ms)`)
          .join("\n") }, String(d.attempts.length)),
        el("td", {}, outcome),
        el("td", {}, d.status === "pending" && d.next_attempt_at ? fmt.localTime(d.next_attempt_at) : "—")));
    }
    if (!deliveries.length) body.append(el("tr", {}, el("td", { class: "empty", colspan: 8 }, "nothing delivered yet")));
    this.log.append(el("h3", {}, `Deliveries of ${h.label || h.id}`),
      el("table", { id: "deliveries" }, el("thead", {}, el("tr", {},
        ...["queued", "event", "drive", "alarm", "status", "attempts", "last outcome", "next attempt"]
          .map((c) => el("th", {}, c)))), body));
  }
}
