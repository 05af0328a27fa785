// Numbers with units, and times in the browser's time zone (chart axes: timeaxis.js).
// Pure: no DOM.

const dash = "—";

export function num(v, digits = 1) {
  return v === null || v === undefined || !Number.isFinite(v) ? dash : v.toFixed(digits);
}

/** `n` significant digits, trailing zeros dropped (motor parameters span 1e-3 to 1e4). */
export const sig = (v, n) => (Number.isFinite(v) ? String(Number(v.toPrecision(n))) : dash);

export const degC = (v) => `${num(v, 1)} °C`;
export const kelvin = (v) => `${num(v, 1)} K`;
export const amps = (v) => `${num(v, 1)} A`;
export const radS = (v) => `${num(v, 1)} rad/s`;
export const rpm = (v) => `${num(v, 0)} rpm`;
/** A spread in K (e.g. one standard deviation) as "± 1.2 K". */
export const plusMinusK = (v) => `± ${num(v, 1)} K`;

/** A duration in s as "42 s", "7 min", "3.5 h"; null (never) as "∞". */
export function duration(s) {
  if (s === null || s === undefined) return "∞";
  if (!Number.isFinite(s)) return dash;
  if (s < 90) return `${Math.max(0, s).toFixed(0)} s`;
  if (s < 5400) return `${(s / 60).toFixed(0)} min`;
  return `${(s / 3600).toFixed(1)} h`;
}

const pad = (n, w = 2) => String(n).padStart(w, "0");

/** Epoch s as a local "YYYY-MM-DD HH:MM:SS.mmm" (the form datetime-local inputs take). */
export function localIso(epochS) {
  const d = new Date(epochS * 1000);
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ` +
    `${pad(d.getHours())}:${pad(d.getMinutes())}:${pad(d.getSeconds())}.${pad(d.getMilliseconds(), 3)}`;
}

/** Epoch s as a short local date and time for lists. */
export function localTime(epochS) {
  return epochS === null || epochS === undefined ? dash : new Date(epochS * 1000).toLocaleString();
}

/** The value of an <input type="datetime-local"> ("YYYY-MM-DDTHH:MM(:SS(.sss))", local
 * time) as epoch s; a repeated local time is its earlier instant, as the input cannot
 * say which. */
export function datetimeLocalToEpoch(v) {
  const m = /^(\d{4})-(\d{2})-(\d{2})(?:[ T](\d{2}):(\d{2})(?::(\d{2})(?:\.(\d+))?)?)?/.exec(v);
  if (!m) return NaN;
  const ms = m[7] ? Number((m[7] + "00").slice(0, 3)) : 0;
  return new Date(+m[1], +m[2] - 1, +m[3], +(m[4] || 0), +(m[5] || 0), +(m[6] || 0), ms)
    .getTime() / 1000;
}

/** Epoch s as the value an <input type="datetime-local"> takes (local, minutes). */
export function epochToDatetimeLocal(epochS) {
  return localIso(epochS).slice(0, 16).replace(" ", "T");
}
