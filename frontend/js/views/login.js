// Sign-in: a viewer or admin token, kept in this browser session only.

import { session } from "../api.js";
import { clear, el, setText } from "./dom.js";

export class LoginPage {
  constructor(shell, reason, onSignedIn) {
    shell.setTitle("sign in");
    clear(shell.root);
    const input = el("input", { id: "token", type: "password", autocomplete: "off",
                                placeholder: "dcm_…", size: 60, required: true });
    const message = el("p", { class: "message error", id: "login-message" });
    if (reason) setText(message, reason);
    const form = el("form", { class: "login", onsubmit: (e) => {
      e.preventDefault();
      session.signIn(input.value);
      onSignedIn();
    } },
    el("h1", {}, "Sign in"),
    el("p", {}, "Paste a viewer or admin token. An administrator makes one with ",
       el("code", {}, "dcmonitor token create --role viewer"), ". It is kept in this tab only."),
    el("label", {}, "token ", input), el("button", { type: "submit" }, "Sign in"), message);
    shell.root.append(form);
    input.focus();
  }

  destroy() {}
}
