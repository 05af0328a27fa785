// Entry point: checks the session's token, then routes "#/" to the fleet page,
// "#/drive/<id>" to a drive's page and "#/settings" to the settings (OPC UA, webhooks);
// without a valid token it shows the sign-in form.

import { onUnauthorized, session, whoami } from "./api.js";
import { DrivePage } from "./views/drive.js";
import { FleetPage } from "./views/fleet.js";
import { LoginPage } from "./views/login.js";
import { SettingsPage } from "./views/settings.js";
import { Shell } from "./views/shell.js";

const shell = new Shell(document);
let page = null;
let generation = 0; // a route() started later wins over one still waiting for whoami

async function route() {
  const mine = ++generation;
  if (page) page.destroy();
  page = null;
  let me;
  try {
    me = await whoami();
  } catch (e) {
    if (mine !== generation) return;
    const reason = e.status === 401
      ? (session.token() ? `not signed in: ${e.message}` : "")
      : `the service did not answer: ${e.message}`;
    if (e.status === 401) session.signOut();
    shell.setUser(null);
    page = new LoginPage(shell, reason, route);
    return;
  }
  if (mine !== generation) return;
  shell.setUser(me, () => { session.signOut(); route(); });
  const m = /^#\/drive\/(.+)$/.exec(location.hash);
  if (m) page = new DrivePage(shell, decodeURIComponent(m[1]), me);
  else if (location.hash === "#/settings") page = new SettingsPage(shell, me);
  else page = new FleetPage(shell, me);
}

onUnauthorized(() => route());
window.addEventListener("hashchange", route);
route();
