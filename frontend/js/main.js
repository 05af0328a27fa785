// Entry point: routes "#/" to the fleet page and "#/drive/<id>" to a drive's page.

import { DrivePage } from "./views/drive.js";
import { FleetPage } from "./views/fleet.js";
import { Shell } from "./views/shell.js";

const shell = new Shell(document);
let page = null;

function route() {
  if (page) page.destroy();
  const m = /^#\/drive\/(.+)$/.exec(location.hash);
  page = m ? new DrivePage(shell, decodeURIComponent(m[1])) : new FleetPage(shell);
}

window.addEventListener("hashchange", route);
route();
