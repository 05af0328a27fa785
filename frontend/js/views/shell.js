// The page shell: header with the connection state, and the element pages render into.

import { clear, el, setClass, setText } from "./dom.js";

export class Shell {
  constructor(doc) {
    this.root = doc.getElementById("app");
    this.status = doc.getElementById("connection");
    this.user = doc.getElementById("user");
    this.doc = doc;
  }

  /** Who is signed in (`{token_id, role}`, or null), with a sign-out action. */
  setUser(me, onSignOut) {
    clear(this.user);
    if (!me) return;
    const who = me.token_id ? `${me.role} · token ${me.token_id}` : "anonymous read";
    this.user.append(el("span", { id: "role", dataset: { role: me.role } }, who));
    if (me.token_id) this.user.append(el("button", { type: "button", onclick: onSignOut }, "sign out"));
  }

  /** "connecting" | "live" | "reconnecting" (with `info.inMs`) | "none" (a page with nothing live) */
  setStatus(state, info = {}) {
    const text = {
      connecting: "connecting…",
      live: "live",
      reconnecting: `connection lost — reconnecting${info.inMs ? ` in ${(info.inMs / 1000).toFixed(1)} s` : "…"}`,
      none: "",
    }[state] ?? state;
    setText(this.status, text);
    setClass(this.status, `connection connection-${state}`);
    this.status.dataset.state = state;
  }

  setTitle(text) {
    this.doc.title = text ? `${text} — dcmonitor` : "dcmonitor";
  }
}
