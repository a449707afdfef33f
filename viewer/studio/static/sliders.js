// The 52 sliders, grouped by region and searchable. Each shows what the user set (the thumb) and what the manifold
// made of it (the red bar behind the track, and the number), with a pin toggle.
export class Sliders {
  constructor(root, search, { onInput, onPin, onChange }) {
    this.root = root;
    this.rows = new Map();
    this.onInput = onInput;
    this.onPin = onPin;
    this.onChange = onChange;
    this.dragging = null;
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
  }

  row(name) {
    const el = document.createElement("div");
    el.className = "slider";
    el.dataset.name = name;
    const label = document.createElement("span");
    label.className = "name";
    label.textContent = name;
    label.title = name;
    const pin = document.createElement("button");
    pin.className = "pin";
    pin.textContent = "◆";
    pin.title = `pin ${name}: keep it exactly`;
    pin.setAttribute("aria-pressed", "false");
    const track = document.createElement("div");
    track.className = "track";
    const bar = document.createElement("div");
    bar.className = "bar";
    const input = document.createElement("input");
    input.type = "range"; input.min = "0"; input.max = "1"; input.step = "0.01"; input.value = "0";
    input.setAttribute("aria-label", name);
    const value = document.createElement("span");
    value.className = "value";
    value.textContent = "0.00";
    track.append(bar, input);
    el.append(label, pin, track, value);
    input.addEventListener("pointerdown", () => { this.dragging = name; this.onChange(); });
    input.addEventListener("pointerup", () => { this.dragging = null; });
    input.addEventListener("input", () => this.onInput(name, Number(input.value)));
    pin.addEventListener("click", () => this.onPin(name, pin.getAttribute("aria-pressed") !== "true"));
    this.rows.set(name, { el, input, bar, value, pin, shown: -1, thumb: 0, held: false, pinned: false });
    return el;
  }

  filter(text) {
    const words = text.toLowerCase().split(/\s+/).filter(Boolean);
    for (const [name, row] of this.rows) {
      const group = row.el.parentElement.dataset.group;
      row.el.hidden = words.length > 0 && !words.every((w) => name.toLowerCase().includes(w) || group.includes(w));
    }
    for (const box of this.root.children) {
      box.hidden = [...box.querySelectorAll(".slider")].every((r) => r.hidden);
    }
  }

  // thumbs: the user's value per channel (the daemon's raw face where the user holds nothing); corrected: the bars.
  update(channels, thumbs, corrected, driven, pins) {
    channels.forEach((name, i) => {
      const row = this.rows.get(name);
      if (!row) return;
      if (name !== this.dragging && Math.abs(row.thumb - thumbs[i]) > 1e-4) {
        row.input.value = String(thumbs[i]);
        row.thumb = thumbs[i];
      }
      const c = corrected[i] ?? 0;
      if (Math.abs(row.shown - c) > 1e-4) {
        row.bar.style.transform = `scaleX(${Math.max(0, Math.min(1, c)).toFixed(4)})`;  // compositor only: no layout
        row.value.textContent = c.toFixed(2);
        row.shown = c;
        row.el.dataset.corrected = String(c);
      }
      const held = driven.has(name), pinned = name in pins;
      if (held !== row.held) { row.el.classList.toggle("driven", held); row.held = held; }
      if (pinned !== row.pinned) {
        row.pin.classList.toggle("on", pinned);
        row.pin.setAttribute("aria-pressed", String(pinned));
        row.pinned = pinned;
      }
    });
  }
}
