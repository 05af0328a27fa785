// Time axes in the browser's zone that survive clock changes. Pure: no DOM, no plotly.
//
// plotly.js has no time zones: a "date" axis fed local wall-time strings folds the
// repeated autumn hour onto itself (and a zoom inside it asks for the wrong span), and fed
// epoch ms it shows UTC. So the charts plot epoch seconds on a linear axis, and this
// module says where the ticks go and what they read: round local times, found in wall
// time for each UTC offset the span has, so a repeated hour shows twice (marked with its
// zone) and a skipped one not at all.

/** Tick spacings in wall-clock seconds: 1 s .. 12 h, then whole days. */
const STEPS_S = [1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 10800,
                 21600, 43200];
const DAY_S = 86400;
const DAY_STEPS = [1, 2, 7, 14, 28, 56, 91, 182, 364];

/** The browser's UTC offset at epoch s `t`, s (east positive; Berlin in summer: 7200). */
export const utcOffsetS = (t) => -new Date(t * 1000).getTimezoneOffset() * 60;

/** The spacing of about `maxTicks` ticks over `spanS`, in wall-clock s. */
export function tickStepS(spanS, maxTicks = 8) {
  for (const s of STEPS_S) if (spanS / s <= maxTicks) return s;
  for (const d of DAY_STEPS) if (spanS / (d * DAY_S) <= maxTicks) return d * DAY_S;
  return Math.ceil(spanS / (maxTicks * 364 * DAY_S)) * 364 * DAY_S;
}

/** The UTC offsets (s) in force between epoch s `a` and `b`. */
function offsetsBetween(a, b) {
  const seen = new Set([utcOffsetS(a), utcOffsetS(b)]);
  const n = 64;
  for (let k = 1; k < n; k++) seen.add(utcOffsetS(a + ((b - a) * k) / n));
  return [...seen];
}

const TIME = { hour: "2-digit", minute: "2-digit" };
const fmtCache = new Map();
function formatter(opts) {
  const key = JSON.stringify(opts);
  if (!fmtCache.has(key)) fmtCache.set(key, new Intl.DateTimeFormat(undefined, opts));
  return fmtCache.get(key);
}
const part = (f, t, type) => (f.formatToParts(new Date(t * 1000)).find((p) => p.type === type)
  || { value: "" }).value;

/** The local day of epoch s `t`, as a comparable key. */
const dayKey = (t) => { const d = new Date(t * 1000); return d.getFullYear() * 400 + d.getMonth() * 32 + d.getDate(); };

/**
 * Ticks between epoch s `startS` and `endS`: `tickvals` (epoch s, increasing) at round
 * local times, and their `ticktext`. Below a day's spacing a label is the local time, with
 * the date under the first tick and under each tick starting a new day, and the zone's
 * name when the span has more than one UTC offset ("02:30 CEST", "02:30 CET").
 */
export function timeTicks(startS, endS, maxTicks = 8) {
  if (!(endS > startS)) return { tickvals: [], ticktext: [] };
  const step = tickStepS(endS - startS, maxTicks);
  const offsets = offsetsBetween(startS, endS);
  const vals = new Set();
  for (const o of offsets) {
    // Instants whose wall time (t + offset) is a multiple of the step, where o holds.
    for (let k = Math.ceil((startS + o) / step); k * step - o <= endS; k++) {
      const t = k * step - o;
      if (utcOffsetS(t) === o) vals.add(t);
    }
  }
  const tickvals = [...vals].sort((a, b) => a - b);
  const zoned = offsets.length > 1;
  const timeOpts = step < 60 ? { ...TIME, second: "2-digit" } : TIME;
  const clock = formatter({ ...timeOpts, hourCycle: "h23" });
  const zone = formatter({ ...TIME, timeZoneName: "short" });
  const date = formatter({ month: "short", day: "numeric" });
  const dateYear = formatter({ year: "numeric", month: "short", day: "numeric" });
  let lastDay = null;
  const ticktext = tickvals.map((t, i) => {
    if (step >= DAY_S) return (i === 0 ? dateYear : date).format(new Date(t * 1000));
    let s = clock.format(new Date(t * 1000));
    if (zoned) s += ` ${part(zone, t, "timeZoneName")}`;
    const day = dayKey(t);
    if (day !== lastDay) s += `<br>${date.format(new Date(t * 1000))}`;
    lastDay = day;
    return s;
  });
  return { tickvals, ticktext };
}

const hoverFmt = formatter({ year: "numeric", month: "short", day: "numeric", hour: "2-digit",
                             minute: "2-digit", second: "2-digit", hourCycle: "h23",
                             timeZoneName: "short" });
/** Epoch s as an unambiguous local time for a hover label ("25 Oct 2026, 02:30:05 CET"). */
export const hoverTime = (t) => hoverFmt.format(new Date(t * 1000));
