// The 52 sliders, grouped by region and searchable. Each row shows what the user set (the thumb, and the number
// box, which takes typed values) apart from what the manifold made of it (the red bar behind the track, and the
// number after the box), with a pin toggle and a reset. A channel the user does not hold has a dimmed thumb at 0 and
// an empty box: the thumbs never move with another source, so what the user set stays readable.

// A left/right pair moves together under the mirror lock; jaw and mouth sideways, and gaze, are directions (the
// jaw to the left is not the jaw to the right), so they have no twin.
const NOT_MIRRORED = /^(jawLeft|jawRight|mouthLeft|mouthRight|eyeLook)/;

/** The other side of an ARKit channel (mouthSmileLeft -> mouthSmileRight), or null. */
export function twin(name) {
  if (NOT_MIRRORED.test(name)) return null;
  if (name.endsWith("Left")) return `${name.slice(0, -4)}Right`;
  if (name.endsWith("Right")) return `${name.slice(0, -5)}Left`;
  return null;
}

/** A typed value as a weight in [0, 1], or an Error saying what is wrong with it. */
export function typedWeight(text, name) {
  const value = Number(String(text).trim().replace(",", "."));
  if (String(text).trim() === "" || !Number.isFinite(value)) return new Error(`${name}: “${text}” is not a number`);
  if (value < 0 || value > 1) return new Error(`${name}: ${value} is outside 0 … 1`);
  return value;
}

const EDIT_KEYS = new Set(["ArrowLeft", "ArrowRight", "ArrowUp", "ArrowDown", "PageUp", "PageDown", "Home", "End"]);

export class Sliders {
  /**
   * @param {HTMLElement} root where the groups go
   * @param {HTMLInputElement} search the filter box
   * @param {HTMLElement} empty shown, saying so, when the filter matches nothing
   * @param {{onInput: (values: object) => void, onPin: (name: string, pinned: boolean) => void,
   *          onReset: (name: string) => void, onEdit: () => void, onTypo: (error: Error) => void,
   *          mirrored: () => boolean, held: (name: string) => number | null}} handlers onEdit: an edit begins
   *          (undo remembers the face before it); held: the value the state holds `name` at (null: not held)
   */
  constructor(root, search, empty, handlers) {
    this.root = root;
    this.empty = empty;
    this.rows = new Map();
    this.on = handlers;
    this.dragging = null;
    this.keyEditing = null;
    search.addEventListener("input", () => this.filter(search.value));
  }

  build(groups) {
    this.root.replaceChildren();
    this.rows.clear();
    for (const group of groups) {
      const box = document.createElement("div");
      box.className = "group";
      box.dataset.group = group.name;
      const title = document.createElement("h3");
      title.textContent = group.name;
      box.append(title);
      for (const name of group.channels) box.append(this.row(name));
      this.root.append(box);
    }
    // The name column as wide as the widest name in the font the browser has (fonts differ: a guess in em cuts some).
    const widest = Math.max(...[...this.root.querySelectorAll(".name")].map((el) => el.scrollWidth));
    if (widest > 0) this.root.parentElement.style.setProperty("--name-width", `${Math.ceil(widest) + 2}px`);
  }

  row(name) {
    const el = document.createElement("div");
    el.className = "slider unset";
    el.dataset.name = name;
    const label = document.createElement("span");
    label.className = "name";
    label.textContent = name;
    label.title = name;
    const pin = button("pin", "◆", `pin ${name}: keep it exactly`);
    pin.setAttribute("aria-pressed", "false");
    const track = document.createElement("div");
    track.className = "track";
    const bar = document.createElement("div");
    bar.className = "bar";
    const input = Object.assign(document.createElement("input"),
      { type: "range", min: "0", max: "1", step: "0.01", value: "0" });
    input.setAttribute("aria-label", name);
    track.append(bar, input);
    const typed = Object.assign(document.createElement("input"),
      { className: "set", type: "text", inputMode: "decimal", placeholder: "–", title: `set ${name} (type a value)` });
    typed.setAttribute("aria-label", `${name} set value`);
    const value = document.createElement("span");
    value.className = "value";
    value.textContent = "0.00";
    value.title = "corrected: what the manifold made of it";
    const reset = button("reset", "↺", `release ${name}: back to the devices' value`);
    el.append(label, pin, track, typed, value, reset);

    input.addEventListener("pointerdown", () => { this.dragging = name; this.keyEditing = null; this.on.onEdit(); });
    input.addEventListener("pointerup", () => { this.dragging = null; });
    input.addEventListener("keydown", (e) => {  // arrow-key edits are edits: undo goes back to before the first
      if (EDIT_KEYS.has(e.key) && this.keyEditing !== name) { this.keyEditing = name; this.on.onEdit(); }
    });
    input.addEventListener("blur", () => { this.keyEditing = null; });
    input.addEventListener("input", () => this.set(name, Number(input.value)));
    typed.addEventListener("keydown", (e) => {
      if (e.key === "Enter") { e.preventDefault(); this.type(name, typed); }
      if (e.key === "Escape") { typed.value = this.heldText(name); typed.blur(); }
    });
    typed.addEventListener("change", () => this.type(name, typed));
    pin.addEventListener("click", () => this.on.onPin(name, pin.getAttribute("aria-pressed") !== "true"));
    reset.addEventListener("click", () => this.on.onReset(name));
    this.rows.set(name, { el, input, typed, bar, value, pin, shown: -1, thumb: 0, held: false, pinned: false });
    return el;
  }

  // A value for `name` (and its twin under the mirror lock), from the thumb or the box.
  set(name, value) {
    const values = { [name]: value };
    const other = this.on.mirrored() ? twin(name) : null;
    if (other && this.rows.has(other)) {
      values[other] = value;
      this.moveThumb(this.rows.get(other), value);
    }
    this.on.onInput(values);
  }

  type(name, box) {
    // Nothing typed (a blur, or the value the state holds). Compared with the state, not with the box: a box with
    // focus is not rewritten, so after a reset it may still show the old value, and typing that value is an edit.
    if (box.value.trim() === this.heldText(name)) return;
    const weight = typedWeight(box.value, name);
    if (weight instanceof Error) {
      box.setAttribute("aria-invalid", "true");
      this.on.onTypo(weight);
      return;
    }
    box.removeAttribute("aria-invalid");
    this.on.onEdit();
    this.moveThumb(this.rows.get(name), weight);
    this.set(name, weight);
  }

  /** The state's value of `name` as its box shows it. */
  heldText(name) { return boxText(this.on.held(name)); }

  // `thumb` remembers where the thumb was put, so an update moves it only when the value differs from that
  moveThumb(row, value) {
    row.input.value = String(value);
    row.thumb = value;
  }

  filter(text) {
    const words = text.toLowerCase().split(/\s+/).filter(Boolean);
    let shown = 0;
    for (const [name, row] of this.rows) {
      const group = row.el.parentElement.dataset.group;
      row.el.hidden = words.length > 0 && !words.every((w) => name.toLowerCase().includes(w) || group.includes(w));
      if (!row.el.hidden) shown++;
    }
    for (const box of this.root.children) {
      box.hidden = [...box.querySelectorAll(".slider")].every((r) => r.hidden);
    }
    this.empty.hidden = shown > 0;
    this.empty.textContent = shown ? "" : `no channel matches “${text.trim()}” (try smile, jaw, brow, Left)`;
  }

  // set: the user's value per channel (those in `driven` count); corrected: the bars and the numbers after the box.
  update(channels, set, corrected, driven, pins) {
    channels.forEach((name, i) => {
      const row = this.rows.get(name);
      if (!row) return;
      const held = driven.has(name), pinned = name in pins;
      const thumb = held ? set[i] : 0;
      if (name !== this.dragging && Math.abs(row.thumb - thumb) > 1e-4) this.moveThumb(row, thumb);
      const text = boxText(held ? set[i] : null);
      if (row.typed.dataset.shown !== text && document.activeElement !== row.typed) {
        row.typed.value = text;
        row.typed.dataset.shown = text;
        row.typed.removeAttribute("aria-invalid");
      }
      const c = corrected[i] ?? 0;
      if (Math.abs(row.shown - c) > 1e-4) {
        row.bar.style.transform = `scaleX(${Math.max(0, Math.min(1, c)).toFixed(4)})`;  // compositor only: no layout
        const shown = c.toFixed(2);
        if (row.value.textContent !== shown) row.value.textContent = shown;  // the same text repaints nothing
        row.shown = c;
        row.el.dataset.corrected = String(c);
      }
      if (held !== row.held) { row.el.classList.toggle("driven", held); row.el.classList.toggle("unset", !held); }
      row.held = held;
      if (pinned !== row.pinned) {
        row.pin.classList.toggle("on", pinned);
        row.pin.setAttribute("aria-pressed", String(pinned));
        row.pinned = pinned;
      }
    });
  }
}

/** A set value as its box shows it ("" for a channel nothing holds). */
function boxText(value) { return value === null ? "" : Number(value).toFixed(2); }

function button(className, text, title) {
  const b = Object.assign(document.createElement("button"), { className, textContent: text, title, type: "button" });
  b.setAttribute("aria-label", title);
  return b;
}
