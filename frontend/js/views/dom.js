// Small DOM helpers for the view modules. Text is always set with textContent:
// names and ids come from users and gateways.

/** `el("td", {class: "x", title: "y"}, child, "text", ...)`: an element; strings become text. */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(node.dataset, v);
    else node.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children) {
    if (c === null || c === undefined) continue;
    node.append(typeof c === "string" ? document.createTextNode(c) : c);
  }
  return node;
}

/** Set text only when it changed (cheap re-renders of big tables). */
export function setText(node, text) {
  if (node.textContent !== text) node.textContent = text;
}

export function setClass(node, name) {
  if (node.className !== name) node.className = name;
}

export function clear(node) {
  while (node.firstChild) node.removeChild(node.firstChild);
}

/** Set a tooltip only when it changed. */
export function setTitle(node, text) {
  if (node.title !== text) node.title = text;
}
