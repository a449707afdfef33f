// Messages in words, next to what caused them: each form has a line of its own (its height kept free, so a message
// never moves the page), errors in red, confirmations in green that fade; what belongs to no form goes to the
// toasts in the corner, over the page rather than in its flow.
const OK_MS = 6000;
const TOAST_MS = 8000;
const TOASTS_KEPT = 3;

/** Show `text` in the message line `el`: kind "error" (stays until replaced) or "ok" (fades). */
export function say(el, text, kind = "error") {
  clearTimeout(el.fade);
  el.textContent = text;
  el.title = text;
  el.className = `msg ${kind}`;
  el.setAttribute("role", kind === "error" ? "alert" : "status");
  if (kind === "ok") el.fade = setTimeout(() => clear(el), OK_MS);
}

export function clear(el) {
  clearTimeout(el.fade);
  el.textContent = "";
  el.className = "msg";
}

/** A rejection handler saying the error (a server `error` reply or a lost connection) in `el`. */
export function sayAt(el, prefix = "") {
  return (err) => say(el, `${prefix}${err.message || err}`);
}

/** A toast in `box` (fixed over the page); sticky ones stay until removed. Returns its element. */
export function toast(box, text, { sticky = false, kind = "error" } = {}) {
  const el = document.createElement("div");
  el.className = kind;
  el.textContent = text;
  box.prepend(el);
  while (box.children.length > TOASTS_KEPT) box.lastChild.remove();
  if (!sticky) setTimeout(() => el.remove(), TOAST_MS);
  return el;
}
