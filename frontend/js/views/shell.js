// The page shell: header with the connection state, and the element pages render into.

import { setClass, setText } from "./dom.js";

export class Shell {
  constructor(doc) {
    this.root = doc.getElementById("app");
    this.status = doc.getElementById("connection");
    this.doc = doc;
  }

  /** "connecting" | "live" | "reconnecting" (with `info.inMs`) */
  setStatus(state, info = {}) {
    const text = {
      connecting: "connecting…",
      live: "live",
      reconnecting: `connection lost — reconnecting${info.inMs ? ` in ${(info.inMs / 1000).toFixed(1)} s` : "…"}`,
    }[state] || state;
    setText(this.status, text);
    setClass(this.status, `connection connection-${state}`);
    this.status.dataset.state = state;
  }

  setTitle(text) {
    this.doc.title = text ? `${text} — dcmonitor` : "dcmonitor";
  }
}
