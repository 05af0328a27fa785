// Time axes in the browser's zone that survive clock changes. Pure: no DOM, no plotly.
//
// plotly.js has no time zones: a "date" axis fed local wall-time strings folds the
// repeated autumn hour onto itself (and a zoom inside it asks for the wrong span), and fed
// epoch ms it shows UTC. So the charts plot epoch seconds on a linear axis, and this
// module says where the ticks go and what they read: round local times, found in wall
// time for each UTC offset the span has, so a repeated hour shows twice (marked with its
// zone) and a skipped one not at all.

/** Tick spacings in wall-clock seconds: 1 s .. 12 h. */
const STEPS_S = [1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 10800,
                 21600, 43200];
const DAY_S = 86400;
/** Then whole days (7 and 14 from Mondays), then calendar months (12 and up: years). */
const DAY_STEPS = [1, 2, 3, 7, 14];
const MONTH_STEPS = [1, 2, 3, 6, 12, 24, 60, 120, 240, 600, 1200];
const MONTH_S = 30.44 * DAY_S; // a month on average, to choose the step only

/** The browser's UTC offset at epoch s `t`, s (east positive; Berlin in summer: 7200). */
export const utcOffsetS = (t) => -new Date(t * 1000).getTimezoneOffset() * 60;

/** The spacing of about `maxTicks` ticks over `spanS`: `{ unit: "s" | "day" | "month", n }`. */
export function tickStep(spanS, maxTicks = 8) {
  for (const n of STEPS_S) if (spanS / n <= maxTicks) return { unit: "s", n };
  for (const n of DAY_STEPS) if (spanS / (n * DAY_S) <= maxTicks) return { unit: "day", n };
  for (const n of MONTH_STEPS) if (spanS / (n * MONTH_S) <= maxTicks) return { unit: "month", n };
  return { unit: "month", n: 1200 * Math.ceil(spanS / (maxTicks * 1200 * MONTH_S)) };
}

/** The UTC offsets (s) in force between epoch s `a` and `b`. */
function offsetsBetween(a, b) {
  const seen = new Set([utcOffsetS(a), utcOffsetS(b)]);
  const n = 64;
  for (let k = 1; k < n; k++) seen.add(utcOffsetS(a + ((b - a) * k) / n));
  return [...seen];
}

/** Instants in [a, b] whose wall time (t + offset) is `phase` past a multiple of `step`
 * (s), for each offset the span has: a repeated wall time twice, a skipped one never. */
function wallTicks(a, b, step, phase) {
  const vals = new Set();
  for (const o of offsetsBetween(a, b)) {
    for (let k = Math.ceil((a + o - phase) / step); k * step + phase - o <= b; k++) {
      const t = k * step + phase - o;
      if (utcOffsetS(t) === o) vals.add(t);
    }
  }
  return [...vals].sort((x, y) => x - y);
}

/** Local midnights of the first of every `n`th month (January-aligned) in [a, b]. */
function monthTicks(a, b, n) {
  const first = new Date(a * 1000);
  let m = Math.floor((first.getFullYear() * 12 + first.getMonth()) / n) * n;
  const out = [];
  for (;; m += n) {
    const t = new Date(Math.floor(m / 12), m % 12, 1).getTime() / 1000;
    if (t > b) return out;
    if (t >= a) out.push(t);
  }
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
const yearOf = (t) => new Date(t * 1000).getFullYear();

/**
 * Ticks between epoch s `startS` and `endS`: `tickvals` (epoch s, increasing) at round
 * local times, and their `ticktext`. Below a day's spacing a label is the local time, with
 * the date under the first tick and under each tick starting a new day, and the zone's
 * name when the span has more than one UTC offset ("02:30 CEST", "02:30 CET"). Days (weeks
 * from Mondays) read as dates, with the year on the first and wherever it changes; months
 * as "Oct 2026", years as "2026".
 */
export function timeTicks(startS, endS, maxTicks = 8) {
  if (!(endS > startS) || !Number.isFinite(endS - startS)) return { tickvals: [], ticktext: [] };
  const step = tickStep(endS - startS, maxTicks);
  if (step.unit === "month") {
    const tickvals = monthTicks(startS, endS, step.n);
    const f = formatter(step.n >= 12 ? { year: "numeric" } : { year: "numeric", month: "short" });
    return { tickvals, ticktext: tickvals.map((t) => f.format(new Date(t * 1000))) };
  }
  if (step.unit === "day") {
    const monday = step.n % 7 === 0 ? 4 * DAY_S : 0; // 1970-01-01 was a Thursday
    const tickvals = wallTicks(startS, endS, step.n * DAY_S, monday);
    const date = formatter({ month: "short", day: "numeric" });
    const dateYear = formatter({ year: "numeric", month: "short", day: "numeric" });
    const ticktext = tickvals.map((t, i) => (i === 0 || yearOf(t) !== yearOf(tickvals[i - 1])
      ? dateYear : date).format(new Date(t * 1000)));
    return { tickvals, ticktext };
  }
  const tickvals = wallTicks(startS, endS, step.n, 0);
  const zoned = offsetsBetween(startS, endS).length > 1;
  const clock = formatter({ ...(step.n < 60 ? { ...TIME, second: "2-digit" } : TIME),
                            hourCycle: "h23" });
  const zone = formatter({ ...TIME, timeZoneName: "short" });
  const date = formatter({ month: "short", day: "numeric" });
  let lastDay = null;
  const ticktext = tickvals.map((t) => {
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
