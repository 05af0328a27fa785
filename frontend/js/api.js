// The one module that talks to the dcmonitor API (REST v1 and the live WebSocket).
// No DOM here: views get plain data and callbacks.

const BASE = "/api/v1";
const TOKEN_KEY = "dcmonitor.token";
const unauthorizedHandlers = [];

/** The bearer token of this browser session (sessionStorage: gone when the tab closes). */
export const session = {
  token: () => sessionStorage.getItem(TOKEN_KEY),
  signIn: (token) => sessionStorage.setItem(TOKEN_KEY, token.trim()),
  signOut: () => sessionStorage.removeItem(TOKEN_KEY),
};

/** Call `fn` when the API refuses the session's token (401), e.g. after it was revoked. */
export function onUnauthorized(fn) {
  unauthorizedHandlers.push(fn);
}

function unauthorized() {
  for (const fn of unauthorizedHandlers) fn();
}

/** An API answer that was not 2xx; `fields` lists "loc: message" of a 422. */
export class ApiError extends Error {
  constructor(status, detail) {
    const fields = Array.isArray(detail)
      ? detail.map((d) => `${(d.loc || []).filter((p) => p !== "body").join(".")}: ${d.msg}`)
      : [];
    super(fields.length ? fields.join("; ") : String(detail ?? `HTTP ${status}`));
    this.status = status;
    this.fields = fields;
  }
}

async function request(method, path, body, { quiet401 = false } = {}) {
  const init = { method, headers: {} };
  const token = session.token();
  if (token) init.headers.authorization = `Bearer ${token}`;
  if (body !== undefined) {
    init.headers["content-type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const resp = await fetch(BASE + path, init);
  const text = await resp.text();
  const data = text ? JSON.parse(text) : null;
  if (!resp.ok) {
    if (resp.status === 401 && !quiet401) unauthorized();
    throw new ApiError(resp.status, data && data.detail);
  }
  return data;
}

/** `{token_id, role, drives}` of the session's token; 401 without a valid one. */
export const whoami = () => request("GET", "/whoami", undefined, { quiet401: true });

const enc = encodeURIComponent;

export const listDrives = () => request("GET", "/drives");
export const getDrive = (id) => request("GET", `/drives/${enc(id)}`);
export const patchDrive = (id, patch) => request("PATCH", `/drives/${enc(id)}`, patch);
export const getWaveform = (id) => request("GET", `/drives/${enc(id)}/waveform`);

/** The present estimate, or null while the drive has no samples (404 from the API). */
export async function getEstimate(id) {
  try {
    return await request("GET", `/drives/${enc(id)}/estimate`);
  } catch (e) {
    if (e instanceof ApiError && e.status === 404) return null;
    throw e;
  }
}

/**
 * Downsampled history of [startS, endS] (epoch s), at most `maxPoints` buckets;
 * `limits`: with each bucket's thermal current limits (A).
 */
export function getHistory(id, startS, endS, maxPoints, { limits = false } = {}) {
  const q = new URLSearchParams({ start: String(startS), end: String(endS),
                                  max_points: String(Math.round(maxPoints)) });
  if (limits) q.set("limits", "true");
  return request("GET", `/drives/${enc(id)}/history?${q}`);
}

/** Alarms; `active` true/false/undefined, `driveId` optional. */
export function listAlarms({ active, driveId } = {}) {
  const q = new URLSearchParams();
  if (active !== undefined) q.set("active", String(active));
  if (driveId !== undefined) q.set("drive_id", driveId);
  const qs = q.toString();
  return request("GET", `/alarms${qs ? "?" + qs : ""}`);
}

export const ackAlarm = (alarmId, by) => request("POST", `/alarms/${alarmId}/ack`, { by });

/** A drive's data events (gaps, data quality, calibrations) in [startS, endS], epoch s. */
export function getEvents(id, startS, endS) {
  const q = new URLSearchParams({ start: String(startS), end: String(endS) });
  return request("GET", `/drives/${enc(id)}/events?${q}`);
}

/** Fit uploaded commissioning tests: the proposal (nothing changes until it is applied). */
export const proposeCommissioning = (id, body) =>
  request("POST", `/drives/${enc(id)}/commissioning/proposal`, body);

/** `{start, end, keeps_s}`: the span of the drive's own raw samples the service holds. */
export const getRawExtent = (id) => request("GET", `/drives/${enc(id)}/commissioning/raw`);

/** Apply a proposed motor: the drive is reconfigured and a `commissioned` event recorded. */
export const applyCommissioning = (id, body) =>
  request("POST", `/drives/${enc(id)}/commissioning/apply`, body);

/** An admin's word that the motor is at ambient: the next run calibrates Ra0. */
export const declareCold = (id) => request("POST", `/drives/${enc(id)}/cold`);

/** Where the drive's cold calibration stands: { state, reason, t, factor, ra0_relative_sd }. */
export const getCalibration = (id) => request("GET", `/drives/${enc(id)}/calibration`);

/**
 * The live push, reconnecting with backoff. Callbacks:
 *   onEstimates(list, serverTimeS), onAlarmsChanged(), onStatus("connecting"|"live"|"reconnecting", info),
 *   onTiming(ms): the time one message took, parse and callbacks included (performance.now())
 * A connection that has been silent (not even a heartbeat) for `staleS` is treated as lost.
 */
export class LiveConnection {
  constructor({ drives = null, onEstimates, onAlarmsChanged = () => {}, onStatus = () => {},
                onTiming = () => {}, staleS = 15 }) {
    this.onTiming = onTiming;
    this.drives = drives;
    this.onEstimates = onEstimates;
    this.onAlarmsChanged = onAlarmsChanged;
    this.onStatus = onStatus;
    this.staleMs = staleS * 1000;
    this.backoffMs = 500;
    this.closed = false;
    this.ws = null;
    this.lastMessage = 0;
    this.watchdog = setInterval(() => this._checkStale(), 1000);
    this._open("connecting");
  }

  _url() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const q = new URLSearchParams();
    if (this.drives) q.set("drives", this.drives.join(","));
    const qs = q.toString();
    return `${proto}//${location.host}${BASE}/live${qs ? "?" + qs : ""}`;
  }

  _open(status) {
    this.onStatus(status, {});
    // Browsers cannot set headers on a WebSocket; a token in the URL would end up in logs.
    const token = session.token();
    const ws = new WebSocket(this._url(), token ? ["dcmonitor.bearer", token] : []);
    this.ws = ws;
    this.lastMessage = Date.now();
    ws.onopen = () => {
      this.backoffMs = 500;
      this.onStatus("live", {});
    };
    ws.onmessage = (ev) => {
      const t0 = performance.now();
      this.lastMessage = Date.now();
      const msg = JSON.parse(ev.data);
      if (msg.type !== "estimates") return; // heartbeat
      if (msg.estimates.length) this.onEstimates(msg.estimates, msg.server_time);
      if (msg.alarms_changed) this.onAlarmsChanged();
      this.onTiming(performance.now() - t0);
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws || this.closed) return;
      if (ev.code === 4401) { // the token is no longer valid: reconnecting will not help
        this.close();
        unauthorized();
        return;
      }
      const delay = this.backoffMs;
      this.backoffMs = Math.min(this.backoffMs * 2, 5000);
      this.onStatus("reconnecting", { inMs: delay });
      this.retry = setTimeout(() => this._open("reconnecting"), delay);
    };
  }

  _checkStale() {
    if (this.closed || !this.ws || this.ws.readyState !== WebSocket.OPEN) return;
    if (Date.now() - this.lastMessage > this.staleMs) this.ws.close(); // onclose reconnects
  }

  close() {
    this.closed = true;
    clearInterval(this.watchdog);
    clearTimeout(this.retry);
    if (this.ws) this.ws.close();
  }
}

let schemas = null;
/** The API's component schemas (field descriptions carry the units), fetched once. */
export async function getSchemas() {
  if (!schemas) {
    const resp = await fetch("/openapi.json");
    schemas = resp.ok ? (await resp.json()).components.schemas : {};
  }
  return schemas;
}

/** How PLCs and SCADA connect: `{opcua: {url, security, certificate_sha1, ...} | null}`. */
export const getPlant = () => request("GET", "/plant");

/** Alarm webhooks (admin): the secret comes back once, from `createWebhook`. */
export const listWebhooks = () => request("GET", "/webhooks");
export const createWebhook = (body) => request("POST", "/webhooks", body);
export const patchWebhook = (id, patch) => request("PATCH", `/webhooks/${enc(id)}`, patch);
export const deleteWebhook = (id) => request("DELETE", `/webhooks/${enc(id)}`);
export const testWebhook = (id) => request("POST", `/webhooks/${enc(id)}/test`);
/** A webhook's deliveries, newest first, each with its attempts. */
export const webhookDeliveries = (id, limit = 50) =>
  request("GET", `/webhooks/${enc(id)}/deliveries?limit=${limit}`);

/** If the duty of the last `windowS` s repeats: cyclic peak, times to warning and trip (s,
 * null: never), the duty's margin and the projected temperature (epoch s, °C). */
export const getForecast = (id, windowS) =>
  request("GET", `/drives/${enc(id)}/forecast?window_s=${windowS}`);

/** Every readable drive's forecast summary (time to warning and trip, margin), ≤ 30 s old. */
export const listForecasts = (windowS = 600) => request("GET", `/forecasts?window_s=${windowS}`);
