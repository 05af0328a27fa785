// What the dashboard derives from a drive's configuration and estimate. Pure: no DOM, no API.

export const RPM_PER_RAD_S = 60 / (2 * Math.PI);
/** An estimate older than this is "no data": the gateway or the drive went quiet, s. */
export const STALE_S = 15;
/** Below this speed (rad/s) with no current the drive counts as stopped. */
export const STOPPED_SPEED_RAD_S = 1;

/** Absolute warning and trip temperatures of a drive, degC. */
export function thresholdsC(drive) {
  return {
    warningC: drive.ambient_c + drive.limits.warning_rise_k,
    tripC: drive.ambient_c + drive.limits.trip_rise_k,
  };
}

/**
 * An estimate's age on the service's clock, not the browser's (which may be off): the age
 * when it arrived (the message's `server_time` - `t`) plus the time since, by the browser.
 */
export class EstimateAge {
  constructor(est, serverTimeS, receivedMs = Date.now()) {
    this.t = est.t;
    this.atReceipt = serverTimeS === undefined ? 0 : serverTimeS - est.t;
    this.receivedMs = receivedMs;
  }

  /** The estimate's time (epoch s) plus its present age: "now" on the service's clock. */
  now(nowMs = Date.now()) {
    return this.t + this.atReceipt + (nowMs - this.receivedMs) / 1000;
  }
}

/**
 * "running" | "stopped" | "no data" at `nowS` (epoch s on the service's clock, see
 * EstimateAge). Stopped: no current over the last second (RMS: in discontinuous
 * conduction a loaded drive has none between pulses) and no speed.
 */
export function driveState(drive, est, nowS) {
  if (!est || nowS - est.t > STALE_S) return "no data";
  const idle = est.current_rms_a < drive.estimator.observable_current_a;
  return idle && Math.abs(est.speed_rad_s) < STOPPED_SPEED_RAD_S ? "stopped" : "running";
}

/** Thermal headroom: how far (K) the temperature is below trip; +Infinity without an estimate. */
export function headroomK(drive, est) {
  return est ? drive.limits.trip_rise_k - est.temperature_rise_k : Infinity;
}

/** Fraction (0..1, clipped) of `value` on a 0..`full` bar. */
export function fraction(value, full) {
  if (!(full > 0) || !Number.isFinite(value)) return 0;
  return Math.min(1, Math.max(0, value / full));
}

const LEVELS = ["ok", "warning", "trip"];

/**
 * A drive's alarm level ("ok" | "warning" | "trip"): its estimate's (the service's level
 * when it made the estimate) or, until an estimate has arrived, the worst of its active
 * alarms (the page may load them before the live socket's first estimates).
 */
export function alarmLevel(est, activeAlarms) {
  if (est) return est.alarm;
  return activeAlarms.reduce((worst, a) =>
    LEVELS.indexOf(a.level) > LEVELS.indexOf(worst) ? a.level : worst, "ok");
}

/**
 * The fleet rows in display order, each with its `level` (see alarmLevel): filtered
 * ("alarm": only drives with an active alarm or a non-ok level) and sorted ("headroom":
 * least thermal headroom first, "name": by name).
 */
export function fleetRows(drives, estimates, activeAlarms, { sort = "headroom", filter = "all" }) {
  const alarmsByDrive = new Map();
  for (const a of activeAlarms) {
    if (!alarmsByDrive.has(a.drive_id)) alarmsByDrive.set(a.drive_id, []);
    alarmsByDrive.get(a.drive_id).push(a);
  }
  let rows = drives.map((d) => {
    const est = estimates.get(d.id) || null;
    const alarms = alarmsByDrive.get(d.id) || [];
    return { drive: d, est, alarms, level: alarmLevel(est, alarms), headroom: headroomK(d, est) };
  });
  if (filter === "alarm") {
    rows = rows.filter((r) => r.alarms.length > 0 || r.level !== "ok");
  }
  const byName = (a, b) => (a.drive.name || a.drive.id).localeCompare(b.drive.name || b.drive.id);
  rows.sort(sort === "name" ? byName : (a, b) => a.headroom - b.headroom || byName(a, b));
  return rows;
}

/**
 * The data quality of an estimate, for a badge: `state` "ok" (plausible), "held" (a hold
 * not yet long enough to be flagged) or "implausible" (flagged: the estimate is a prediction
 * held from the last good one at `since`, epoch s); `reason` in words, `checks` by name.
 */
export function dataQuality(est) {
  const dq = (est && est.data_quality) || { plausible: true, held: false, checks: [] };
  const state = !dq.plausible ? "implausible" : dq.held ? "held" : "ok";
  return { state, reason: dq.reason || null, checks: dq.checks || [], since: dq.since ?? null,
           prediction: state !== "ok" };
}
