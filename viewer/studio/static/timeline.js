// The take timeline (docs/studio.md, "Take timeline"): open a recorded take, play and scrub it at its frame rate, raw
// and corrected faces side by side, the per-frame distance to the manifold along the take, the worst frames, pins over
// a frame or a range (or a refined face), export of the cleaned take, and recording the live stream.
//
//   const timeline = new Timeline(section, conn, { channels, makeFace, refinedFace, toStudio });
//
// The server keeps the take and corrects it whole (the code `onmodel project` runs); the page gets the distance curve
// decimated for plotting and asks for frames as it shows them, a chunk ahead while playing.

const CHUNK = 120;        // frames asked for at once while playing (two seconds at 60 fps)
const CACHE_LIMIT = 6000; // frames kept on the page; past it the cache starts again
const PLOT_HEIGHT = 120;

function el(tag, props = {}, ...children) {
  const node = Object.assign(document.createElement(tag), props);
  node.append(...children);
  return node;
}

export class Timeline {
  /**
   * @param {HTMLElement} root where the panel goes
   * @param {object} conn the page's Connection (request/send)
   * @param {{makeFace?: (canvas: HTMLCanvasElement) => ({setWeights(w: Float32Array): void} | null),
   *          refinedFace?: () => (number[] | null), toStudio?: (weights: number[]) => void}} hooks
   *   makeFace: a face drawn on a canvas (null until the faces are loaded); refinedFace: the refinement pane's face;
   *   toStudio: load a face into the studio's sliders (to refine it there).
   */
  constructor(root, conn, hooks = {}) {
    this.conn = conn;
    this.hooks = hooks;
    this.take = null;          // the server's summary of the open take
    this.frame = 0;            // the frame shown
    this.shown = null;         // its data {frame, raw, corrected, distance_raw, distance_corrected, timecode}
    this.cache = new Map();
    this.asking = new Set();   // chunk starts requested and not answered
    this.playing = null;       // {t0, f0} while playing
    this.faces = null;
    this.recording = false;
    this.build(root);
  }

  // --- the panel
  build(root) {
    const $ = (id) => root.querySelector(`#${id}`);
    root.append(
      el("h2", { textContent: "take timeline" }),
      el("form", { className: "row", id: "tl-open-form" },
        el("input", { id: "tl-take", placeholder: "a bundled take by name, or a CSV path on the server", size: 34 }),
        el("datalist", { id: "tl-takes" }),
        el("button", { type: "submit", textContent: "open take" }),
        el("button", { type: "button", id: "tl-record", textContent: "● record" }),
        el("span", { id: "tl-info", className: "dim" })),
      el("div", { id: "tl-message", role: "status" }),
      el("div", { className: "row top", id: "tl-body" },
        el("div", { id: "tl-faces" },
          el("figure", {}, el("canvas", { id: "tl-face-raw", width: 220, height: 220 }),
            el("figcaption", { id: "tl-caption-raw", textContent: "raw" })),
          el("figure", {}, el("canvas", { id: "tl-face-corrected", width: 220, height: 220 }),
            el("figcaption", { id: "tl-caption-corrected", textContent: "corrected" }))),
        el("div", { id: "tl-main" },
          el("canvas", { id: "tl-plot", width: 900, height: PLOT_HEIGHT,
            title: "distance to the manifold, frame by frame: grey raw, blue corrected, the line the natural band; " +
              "red where the raw take leaves the manifold, yellow where pins hold. Click to jump." }),
          el("input", { type: "range", id: "tl-scrub", min: 0, max: 0, value: 0, step: 1 }),
          el("div", { className: "row" },
            el("button", { type: "button", id: "tl-prev", textContent: "◀", title: "previous frame" }),
            el("button", { type: "button", id: "tl-play", textContent: "play" }),
            el("button", { type: "button", id: "tl-next", textContent: "▶", title: "next frame" }),
            el("label", {}, "frame ", el("input", { type: "number", id: "tl-frame", min: 0, value: 0 })),
            el("span", { id: "tl-timecode", className: "dim" })),
          el("div", { className: "row", id: "tl-worst" }),
          el("form", { className: "row", id: "tl-pin-form", noValidate: true },  // the server says what is wrong
            el("label", {}, "pin ", el("select", { id: "tl-pin-name" })),
            el("label", {}, "at ", el("input", { type: "number", id: "tl-pin-value", min: 0, max: 1, step: 0.01,
              value: 0 })),
            el("label", {}, "frames ", el("input", { type: "number", id: "tl-first", min: 0, value: 0 })),
            el("label", {}, "to ", el("input", { type: "number", id: "tl-last", min: 0, value: 0 })),
            el("button", { type: "submit", id: "tl-pin", textContent: "pin" }),
            el("button", { type: "button", id: "tl-use-refined", textContent: "use refined face",
              title: "hold the refinement pane's face over these frames" }),
            el("button", { type: "button", id: "tl-to-studio", textContent: "refine this frame",
              title: "load this frame's corrected face into the studio, then Refine it there" })),
          el("ul", { id: "tl-fixes" }),
          el("div", { className: "row" },
            el("button", { type: "button", id: "tl-export", textContent: "export cleaned CSV" }),
            el("a", { id: "tl-download", hidden: true })),
          el("code", { id: "tl-command", title: "the same file from the command line" }))));
    this.$ = $;
    this.plot = $("tl-plot");
    this.setEnabled(false);
    $("tl-open-form").addEventListener("submit", (e) => { e.preventDefault(); this.open($("tl-take").value.trim()); });
    $("tl-take").setAttribute("list", "tl-takes");
    $("tl-record").addEventListener("click", () => this.record());
    $("tl-scrub").addEventListener("input", () => this.seek(Number($("tl-scrub").value)));
    $("tl-frame").addEventListener("change", () => this.goTo(Number($("tl-frame").value)));
    $("tl-prev").addEventListener("click", () => this.seek(this.frame - 1));
    $("tl-next").addEventListener("click", () => this.seek(this.frame + 1));
    $("tl-play").addEventListener("click", () => (this.playing ? this.pause() : this.play()));
    this.plot.addEventListener("click", (e) => {
      const box = this.plot.getBoundingClientRect();
      if (this.take) this.seek(Math.round(((e.clientX - box.left) / box.width) * (this.take.frames - 1)));
    });
    $("tl-pin-name").addEventListener("change", () => this.suggestValue());
    $("tl-pin-form").addEventListener("submit", (e) => {
      e.preventDefault();
      this.pin({ [$("tl-pin-name").value]: Number($("tl-pin-value").value) });
    });
    $("tl-use-refined").addEventListener("click", () => {
      const face = this.hooks.refinedFace && this.hooks.refinedFace();
      if (!face) { this.say("Refine a face first (refinement pane), then use it here.", true); return; }
      this.pin(Object.fromEntries(this.channels().map((n, i) => [n, round4(clamp01(face[i]))])));
    });
    $("tl-to-studio").addEventListener("click", () => {
      if (this.shown && this.hooks.toStudio) this.hooks.toStudio(this.shown.corrected);
    });
    $("tl-export").addEventListener("click", () => this.export());
    requestAnimationFrame(() => this.tick());
  }

  /** The bundled takes (hello's `takes`) and the channel names, once the server said them. */
  setChoices(takes, channels) {
    const names = takes.map((t) => t.split("/").pop().replace(/\.csv$/i, ""));  // bundled takes open by name
    this.$("tl-takes").replaceChildren(...names.map((t) => el("option", { value: t })));
    this._channels = channels;
    this.$("tl-pin-name").replaceChildren(...channels.map((n) => new Option(n, n)));
  }

  channels() { return this._channels || []; }

  setEnabled(on) {
    for (const id of ["tl-scrub", "tl-prev", "tl-play", "tl-next", "tl-frame", "tl-pin", "tl-use-refined",
      "tl-to-studio", "tl-export"]) this.$(id).disabled = !on;
  }

  say(text, error = false) {
    const box = this.$("tl-message");
    box.textContent = text;
    box.className = error ? "error" : "note";
  }

  fail(err) { this.say(err.message || String(err), true); }

  // --- the take
  async open(name) {
    if (!name) { this.say("Name a take: a bundled one (see the list) or a CSV path on the server.", true); return; }
    this.say(`opening ${name}…`);
    try {
      this.show(await this.conn.request("take.open", { take: name }));
      this.say(`opened ${name}`);
    } catch (err) { this.fail(err); }
  }

  show(summary, keepFrame = false) {
    this.pause();
    this.take = summary;
    this.cache.clear();
    this.asking.clear();
    const n = summary.frames;
    this.$("tl-scrub").max = String(n - 1);
    for (const id of ["tl-frame", "tl-first", "tl-last"]) this.$(id).max = String(n - 1);
    this.$("tl-info").textContent = `${summary.take}: ${n} frames at ${Number(summary.fps).toFixed(2)} fps` +
      `${summary.fps_source === "default" ? " (no frame rate in the timecodes: assumed)" : ""}, model ${summary.model}`;
    this.$("tl-command").textContent = summary.command;
    this.$("tl-worst").replaceChildren(el("span", { className: "dim", textContent: "worst frames:" }),
      ...summary.worst.map((w) => {
        const b = el("button", { type: "button", textContent: `${w.frame} (${w.score.toFixed(1)}×)`,
          title: "distance before correction over the natural band, the worst region" });
        b.dataset.frame = w.frame;
        b.addEventListener("click", () => this.seek(w.frame));
        return b;
      }));
    this.showFixes();
    this.setEnabled(true);
    this.drawPlot();
    this.seek(keepFrame ? Math.min(this.frame, n - 1) : 0);
  }

  showFixes() {
    const list = this.$("tl-fixes");
    list.replaceChildren(...this.take.fixes.map((f, i) => {
      const names = Object.keys(f.pins);
      const what = names.length > 4 ? `${names.length} channels (a whole face)` :
        names.map((n) => `${n} ${f.pins[n]}`).join(", ");
      const remove = el("button", { type: "button", textContent: "remove" });
      remove.addEventListener("click", () => this.unpin(i));
      const range = f.first === f.last ? `frame ${f.first}` : `frames ${f.first}–${f.last}`;
      return el("li", {}, el("span", { textContent: `${range}: ${what}` }), remove);
    }));
  }

  // --- frames
  seek(frame) {
    if (!this.take) return;
    this.frame = Math.max(0, Math.min(this.take.frames - 1, Math.round(frame)));
    this.$("tl-scrub").value = String(this.frame);
    this.$("tl-frame").value = String(this.frame);
    if (!this.playing) { this.$("tl-first").value = this.$("tl-last").value = String(this.frame); }
    this.want(this.frame);
    this.display();
  }

  /** A typed frame: shown, or the server's words for why it cannot be (past the end, say). */
  goTo(frame) {
    if (!this.take) return;
    if (Number.isInteger(frame) && frame >= 0 && frame < this.take.frames) { this.seek(frame); return; }
    this.conn.request("take.frames", { start: Math.trunc(frame) || 0 }).then(() => this.seek(frame))
      .catch((err) => { this.fail(err); this.$("tl-frame").value = String(this.frame); });
  }

  want(frame) {
    if (this.cache.has(frame)) return;
    const start = frame - (frame % CHUNK);
    if (this.asking.has(start)) return;
    this.asking.add(start);
    const take = this.take;
    this.conn.request("take.frames", { start, count: CHUNK }).then((r) => {
      if (take !== this.take) return;  // an answer for the take before
      this.asking.delete(start);
      if (this.cache.size > CACHE_LIMIT) this.cache.clear();
      for (const f of r.frames) this.cache.set(f.frame, f);
      this.display();
    }).catch((err) => { this.asking.delete(start); this.fail(err); });
  }

  display() {
    const f = this.cache.get(this.frame);
    if (!f) return;
    this.shown = f;
    const faces = this.ensureFaces();
    if (faces) {
      faces.raw.setWeights(Float32Array.from(f.raw));
      faces.corrected.setWeights(Float32Array.from(f.corrected));
    }
    const worst = (d) => Math.max(...this.take.regions.map((r) => d[r] / this.take.band[r]));
    this.$("tl-caption-raw").textContent = `raw · ${worst(f.distance_raw).toFixed(2)}× band`;
    this.$("tl-caption-corrected").textContent = `corrected · ${worst(f.distance_corrected).toFixed(2)}× band`;
    this.$("tl-timecode").textContent = f.timecode ? `timecode ${f.timecode}` : "";
    this.suggestValue();
    this.drawPlot();
  }

  ensureFaces() {
    if (!this.faces && this.hooks.makeFace) {
      const raw = this.hooks.makeFace(this.$("tl-face-raw"));
      const corrected = raw && this.hooks.makeFace(this.$("tl-face-corrected"));
      if (raw && corrected) this.faces = { raw, corrected };
    }
    return this.faces;
  }

  suggestValue() {
    // the pin starts from the corrected value the frame has now
    const name = this.$("tl-pin-name").value, i = this.channels().indexOf(name);
    if (this.shown && i >= 0 && document.activeElement !== this.$("tl-pin-value")) {
      this.$("tl-pin-value").value = this.shown.corrected[i].toFixed(2);
    }
  }

  // --- playback at the take's frame rate
  play() {
    if (!this.take) return;
    if (this.frame >= this.take.frames - 1) this.seek(0);
    this.playing = { t0: performance.now(), f0: this.frame };
    this.$("tl-play").textContent = "pause";
  }

  pause() {
    this.playing = null;
    this.$("tl-play").textContent = "play";
  }

  tick() {
    if (this.playing && this.take) {
      const { t0, f0 } = this.playing;
      const frame = f0 + Math.floor(((performance.now() - t0) / 1000) * this.take.fps);
      if (frame >= this.take.frames) { this.seek(this.take.frames - 1); this.pause(); }
      else if (frame !== this.frame) {
        this.seek(frame);
        this.want(Math.min(this.take.frames - 1, frame + CHUNK));  // the next chunk before it is needed
      }
    }
    requestAnimationFrame(() => this.tick());
  }

  // --- the plot: per frame bin, the worst region's distance over its band
  drawPlot() {
    const c = this.plot, ctx = c.getContext("2d"), t = this.take;
    if (c.clientWidth && c.width !== c.clientWidth) c.width = c.clientWidth;  // one canvas pixel a CSS pixel
    const w = c.width, h = c.height;
    ctx.fillStyle = "#101317";
    ctx.fillRect(0, 0, w, h);
    if (!t) return;
    const { starts, raw, corrected } = t.curve;
    const bins = starts.length, n = t.frames;
    const ratio = (series, k) => Math.max(...t.regions.map((r) => series[r][k] / t.band[r]));
    const rawR = starts.map((_, k) => ratio(raw, k)), corrR = starts.map((_, k) => ratio(corrected, k));
    const top = Math.max(2, ...rawR) * 1.05;
    const y = (v) => h - 4 - (Math.min(v, top) / top) * (h - 8);
    const x = (frame) => (frame / Math.max(1, n - 1)) * w;
    for (const f of t.fixes) {  // where pins hold
      ctx.fillStyle = "rgba(210, 153, 34, 0.28)";
      ctx.fillRect(x(f.first), 0, Math.max(2, x(f.last) - x(f.first)), h);
    }
    ctx.fillStyle = "rgba(229, 72, 77, 0.55)";  // where the raw take leaves the manifold
    for (let k = 0; k < bins; k++) {
      if (rawR[k] > 1) ctx.fillRect(x(starts[k]), h - 4, Math.max(1, x(starts[k + 1] ?? n) - x(starts[k])), 4);
    }
    const line = (values, colour) => {
      ctx.strokeStyle = colour;
      ctx.beginPath();
      values.forEach((v, k) => (k ? ctx.lineTo(x(starts[k]), y(v)) : ctx.moveTo(x(starts[k]), y(v))));
      ctx.stroke();
    };
    line(rawR, "#8a94a3");
    line(corrR, "#5aa9e6");
    ctx.strokeStyle = "rgba(221, 227, 234, 0.5)";  // the natural band
    ctx.setLineDash([4, 4]);
    ctx.beginPath(); ctx.moveTo(0, y(1)); ctx.lineTo(w, y(1)); ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = "#dde3ea";  // the playhead
    ctx.fillRect(x(this.frame) - 1, 0, 2, h);
  }

  // --- fixes and export
  async pin(pins) {
    if (!this.take) return;
    const first = Number(this.$("tl-first").value), last = Number(this.$("tl-last").value);
    this.say("pinning…");
    try {
      this.show(await this.conn.request("take.pin", { first, last, pins }), true);
      this.say(`pinned ${Object.keys(pins).length > 4 ? "a whole face" : Object.keys(pins).join(", ")} over ` +
        `${first === last ? `frame ${first}` : `frames ${first}–${last}`}`);
    } catch (err) { this.fail(err); }
  }

  async unpin(index) {
    try { this.show(await this.conn.request("take.unpin", { fix: index }), true); this.say("pin removed"); }
    catch (err) { this.fail(err); }
  }

  async export() {
    this.say("exporting…");
    try {
      const r = await this.conn.request("take.export");
      const link = this.$("tl-download");
      if (link.href) URL.revokeObjectURL(link.href);
      link.href = URL.createObjectURL(new Blob([r.csv], { type: "text/csv" }));
      link.download = r.filename;
      link.textContent = `download ${r.filename} again`;
      link.hidden = false;
      link.click();
      this.say(`exported ${r.frames} frames as ${r.filename}`);
    } catch (err) { this.fail(err); }
  }

  // --- recording the live corrected stream (the daemon's recorder)
  async record() {
    const on = !this.recording;
    try {
      const r = await this.conn.request("take.record", { on });
      this.recording = on;
      this.$("tl-record").textContent = on ? "■ stop recording" : "● record";
      this.$("tl-record").classList.toggle("recording", on);
      if (on) this.say(`recording the corrected stream to ${r.recording}`);
      else { this.show(r); this.say(`recorded ${r.recorded_frames} frames to ${r.recorded}`); }
    } catch (err) { this.fail(err); }
  }
}

function clamp01(v) { return Math.min(1, Math.max(0, v)); }
function round4(v) { return Math.round(v * 1e4) / 1e4; }
