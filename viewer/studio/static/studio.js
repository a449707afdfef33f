// The studio page: the face, the sliders and the refinement pane, wired to the studio server's WebSocket
// (docs/studio.md). What the page shows comes from the daemon's corrected stream; the sliders are one more source.
import { Connection } from "./connection.js";
import { createFace, loadFace } from "./face.js";
import { RefineMap, showPreviews } from "./refine.js";
import { Sliders } from "./sliders.js";
import { Timeline } from "./timeline.js";

const $ = (id) => document.getElementById(id);
const UNDO_DEPTH = 100;

const state = {
  channels: [], index: new Map(), groups: [], threshold: { values: {}, source: "" },
  values: new Float32Array(52),  // the user's slider values (those in `driven` count)
  driven: new Set(), pins: {}, mode: "project", alpha: 0.5,
  frame: null, compare: false, sideBySide: false,
  embedding: null, refineShowing: "current", refineWeights: null, startWeights: null,
  undo: [], dirty: true, connected: false,
};
// Latency marks for the benchmark and the tests: input id -> time sent; resolved once the answer is drawn.
const metrics = { slider: [], sliderArrived: [], decode: [], refine: [], echo: [], draw: [], frames: 0 };
const waiting = { slider: new Map(), decode: new Map(), drawn: [] };
window.studio = { state, metrics };

// --- errors in words
function showError(text, sticky = false) {
  const box = $("errors");
  const el = document.createElement("div");
  el.textContent = text;
  box.prepend(el);
  while (box.children.length > 3) box.lastChild.remove();
  if (!sticky) setTimeout(() => el.remove(), 8000);
  return el;
}
let downBanner = null;
function setBanner(text) {
  if (downBanner) { downBanner.remove(); downBanner = null; }
  if (text) downBanner = showError(text, true);
}

// --- the connection
const wsUrl = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`;
if (new URLSearchParams(location.search).has("token")) history.replaceState(null, "", location.pathname);
function pill(id, up, text) { const el = $(id); el.textContent = text; el.classList.toggle("down", !up); }

function wireMessages() {
  conn.on("hello", (m) => {
    state.channels = m.channels;
    state.index = new Map(m.channels.map((n, i) => [n, i]));
    state.groups = m.groups;
    state.threshold = m.threshold;
    sliders.build(m.groups);
    $("train-command").textContent = m.train_command;
    $("takes").replaceChildren(...(m.takes || []).map((t) => Object.assign(document.createElement("option"), { value: t })));
    timeline.setChoices(m.takes || [], m.channels);
    applyState(m.state);
    applyStatus(m);
    if (m.embedding && m.embedding.map) showEmbedding(m.embedding);
    buildDistances();
  });
  conn.on("state", (m) => applyState(m));
  conn.on("status", (m) => applyStatus(m));
  conn.on("bookmarks", (m) => showBookmarks(m.bookmarks));
  conn.on("frame", (m) => onFrame(m));
  conn.on("reply", () => {});
  conn.on("error", (m) => showError(`${m.op ? m.op + ": " : ""}${m.message}`));
}

function applyState(s) {
  state.values = Float32Array.from(s.values);
  state.driven = new Set(s.driven);
  state.pins = s.pins;
  state.mode = s.mode;
  state.alpha = s.alpha;
  for (const el of document.querySelectorAll("input[name=mode]")) el.checked = el.value === s.mode;
  $("alpha").value = String(s.alpha);
  $("alpha-value").textContent = Number(s.alpha).toFixed(2);
  state.dirty = true;
}

function applyStatus(m) {
  const d = m.daemon || {}, r = m.refine || {};
  pill("daemon-status", d.up, d.up ? `daemon ${d.mode}${d.mode === "blend" ? " " + d.alpha : ""}` : "daemon down");
  pill("refine-status", r.up, r.up ? "refine ready" : "refine down");
  const problems = [];
  if (!d.up) problems.push(`The daemon is not answering (${d.error || "no reply"}); the page reconnects when it is back.`);
  if (!r.up) problems.push(`The refinement service is not answering (${r.error || "no reply"}).`);
  if (state.connected) setBanner(problems.join(" "));
  const live = (d.sources || []).map((s) => `<b>${escapeHtml(s.name)}</b> ${s.stale ? "stale" : s.rate_hz + " Hz"}` +
    ` (${s.channels} ch)`);
  $("sources").innerHTML = live.length ? `sources: ${live.join(" · ")}` : "no source is driving the daemon";
  const presets = d.presets || [];
  const select = $("preset");
  if (select.options.length !== presets.length + 1) {
    select.replaceChildren(new Option("—", ""), ...presets.map((p) => new Option(p, p)));
  }
  select.value = d.preset || "";
  for (const b of [$("refine"), $("bookmark-form").querySelector("button")]) b.disabled = !r.up;
}

// --- the faces: one download, a face for the main view, the raw side, the refined face and the preview renderer.
// They load beside the connection: sliders and bars work from the first frame, the faces join when ready.
let faces = null;
let previewRenderer = null;
async function loadFaces() {
  try {
    const asset = await loadFace("/face.glb");
    const main = await createFace($("face"), { asset });
    faces = { main, raw: main.clone($("face-raw"), { width: 480, height: 480 }),
      refine: main.clone($("refine-face")), preview: main.clone($("preview-renderer"), { width: 160, height: 160 }) };
    previewRenderer = { canvas: $("preview-renderer"), face: faces.preview };
    buildIdentities(main.identityCount);
    drawFace(faces.refine, state.refineWeights || new Float32Array(52));
    window.studio.faces = faces;
    state.dirty = true;
  } catch (err) {
    window.studio.faceError = String(err.message || err);
    showError(`The face could not be drawn (${err.message}); the sliders, bars and refinement work without it.`, true);
  }
}

function drawFace(face, weights) {
  if (!face) return;
  face.setWeights(Float32Array.from(weights));  // face.js draws it on the next animation frame, once however often
}

function buildIdentities(count) {
  const select = $("identity");
  select.replaceChildren(...Array.from({ length: count }, (_, i) => new Option(i ? `face ${i}` : "generic", i)));
  select.disabled = count < 2;
}
$("identity").addEventListener("change", () => {
  if (!faces) return;
  for (const face of Object.values(faces)) face.setIdentity(Number($("identity").value));
  state.dirty = true;
});

function onFrame(m) {
  state.frame = m;
  metrics.frames++;
  for (const [id, t0] of waiting.slider) {
    if (m.input >= id) {
      metrics.sliderArrived.push(performance.now() - t0);
      waiting.drawn.push(["slider", t0]);
      waiting.slider.delete(id);
    }
  }
  state.dirty = true;
}

function thumbs() {
  const raw = state.frame ? state.frame.raw : new Array(52).fill(0);
  return state.channels.map((n, i) => (state.driven.has(n) ? state.values[i] : raw[i] ?? 0));
}

function draw() {
  const start = performance.now();
  if (state.dirty && state.channels.length) {
    state.dirty = false;
    const f = state.frame;
    const corrected = f ? f.corrected : Array.from(state.values);
    const raw = f ? f.raw : Array.from(state.values);
    sliders.update(state.channels, thumbs(), corrected, state.driven, state.pins);
    drawFace(faces?.main, state.compare ? raw : corrected);
    $("face-caption").textContent = state.compare ? "raw (space: corrected)" : "corrected (space: raw)";
    if (state.sideBySide) drawFace(faces?.raw, raw);
    if (f) updateDistances(f);
    if (metrics.draw.push(performance.now() - start) > 1000) metrics.draw.shift();
  }
  const now = performance.now();
  for (const [kind, t0] of waiting.drawn) metrics[kind].push(now - t0);
  waiting.drawn.length = 0;
  requestAnimationFrame(draw);
}

// --- per-region distance to the manifold, against the model's natural threshold
function buildDistances() {
  const box = $("distances");
  box.replaceChildren();
  for (const region of Object.keys(state.threshold.values)) {
    const name = document.createElement("span");
    name.textContent = region;
    const meter = document.createElement("div");
    meter.className = "meter";
    meter.innerHTML = "<i></i><b></b>";
    const value = document.createElement("span");
    value.dataset.region = region;
    box.append(name, meter, value);
  }
  const note = document.createElement("small");
  note.className = "hint";
  note.style.gridColumn = "1 / -1";
  note.textContent = `natural threshold: ${state.threshold.source}`;
  box.append(note);
}

function updateDistances(f) {
  const box = $("distances");
  for (const value of box.querySelectorAll("span[data-region]")) {
    const region = value.dataset.region, limit = state.threshold.values[region];
    const d = (state.compare ? f.distance_raw : f.distance_corrected)[region];
    if (d == null) continue;
    const cls = d <= limit ? "ok" : d <= 1.5 * limit ? "warn" : "bad";
    value.className = cls;
    value.textContent = `${d.toFixed(3)} / ${limit.toFixed(2)}`;
    const meter = value.previousSibling, scale = 2 * limit;
    meter.firstChild.style.width = `${Math.min(100, 100 * d / scale)}%`;
    meter.firstChild.style.background = `var(--${cls === "ok" ? "ok" : cls})`;
    meter.lastChild.style.left = "50%";
  }
}

// --- the sliders
function remember() {
  state.undo.push({ values: Float32Array.from(state.values), driven: new Set(state.driven) });
  if (state.undo.length > UNDO_DEPTH) state.undo.shift();
}

const sliders = new Sliders($("sliders"), $("search"), {
  onChange: remember,
  onInput: (name, value) => {
    state.values[state.index.get(name)] = value;
    state.driven.add(name);
    if (name in state.pins) state.pins[name] = value;
    const id = conn.send("set", { values: { [name]: value } });
    waiting.slider.set(id, performance.now());
    state.dirty = true;
  },
  onPin: (name, pinned) => conn.request("pin", { name, pinned }).then((r) => applyState(r)).catch(() => {}),
});

function setFace(weights) {
  remember();
  state.values = Float32Array.from(weights);
  state.driven = new Set(state.channels);
  state.dirty = true;
  return conn.send("face", { face: Array.from(weights, (v) => Math.round(v * 1e4) / 1e4) });
}

function undo() {
  const last = state.undo.pop();
  if (!last) { showError("nothing to undo"); return; }
  state.values = last.values;
  state.driven = last.driven;
  state.dirty = true;
  const values = Object.fromEntries([...last.driven].map((n) => [n, last.values[state.index.get(n)]]));
  if (last.driven.size) conn.send("set", { values, replace: true });
  else conn.request("release").then(applyState).catch(() => {});
}

// --- controls
for (const el of document.querySelectorAll("input[name=mode]")) {
  el.addEventListener("change", () => setMode(el.value));
}
$("alpha").addEventListener("input", () => {
  $("alpha-value").textContent = Number($("alpha").value).toFixed(2);
  setMode("blend");
});
function setMode(mode) {
  conn.request("mode", { mode, alpha: Number($("alpha").value) }).then(applyState).catch(() => {});
}
$("preset").addEventListener("change", () => {
  if ($("preset").value) conn.request("preset", { name: $("preset").value }).then(applyState).catch(() => {});
});
$("compare").addEventListener("click", () => toggleCompare());
function toggleCompare() { state.compare = !state.compare; state.dirty = true; }
$("side-by-side").addEventListener("change", () => {
  state.sideBySide = $("side-by-side").checked;
  $("raw-figure").hidden = !state.sideBySide;
  if (faces && state.sideBySide) faces.raw.resize();  // it was laid out at no size while hidden
  state.dirty = true;
});
$("reset").addEventListener("click", () => {
  remember();
  conn.request("release").then(applyState).catch(() => {});
});
$("random").addEventListener("click", () => {
  // uniform over every expression channel, as the paper's random faces; gaze left centred
  setFace(state.channels.map((n) => (n.startsWith("eyeLook") ? 0 : Math.random())));
});
$("undo").addEventListener("click", undo);
$("take-form").addEventListener("submit", (e) => {
  e.preventDefault();
  remember();
  conn.request("load_take", { path: $("take-path").value, row: Number($("take-row").value) })
    .then(applyState).catch(() => {});
});

// --- refinement
const map = new RefineMap($("map"), $("map-scale"), {
  onDrag: (point) => decode(point),
  onDragEnd: (point) => { decode(point); loadPreviews(point); },
});
map.draw();
let dragRemembered = false;

function refine() {
  if (!conn.open) return;
  const t0 = performance.now();
  $("refine-info").textContent = "fitting the neighbourhood…";
  const f = state.frame;  // the face shown: corrected, or raw while comparing
  const face = f ? (state.compare ? f.raw : f.corrected) : Array.from(state.values);
  conn.request("refine", { face: face.map((v) => Math.min(1, Math.max(0, v))) }).then((r) => {
    showEmbedding(r);
    waiting.drawn.push(["refine", t0]);
    loadPreviews();
  }).catch(() => { $("refine-info").textContent = ""; });
}

function showEmbedding(e) {
  state.embedding = e;
  state.startWeights = e.original;
  state.refineWeights = e.x0;
  state.refineShowing = "current";
  map.show(e);
  drawFace(faces?.refine, e.x0);
  $("refine-caption").textContent = "refined face";
  const fit = e.timings ? ` · fit ${(1000 * e.timings.fit).toFixed(0)} ms` : "";
  $("refine-info").textContent = `${e.embedding}: ${e.samples.length} faces, active ${e.active.slice(0, 4).join(", ")}` +
    `${e.active.length > 4 ? "…" : ""}${fit}`;
  $("rerefine").disabled = $("compare-start").disabled = false;
  dragRemembered = false;
}

function decode(point) {
  if (!dragRemembered) { remember(); dragRemembered = true; }
  map.setCurrent(point);
  const t0 = performance.now();
  conn.request("decode", { point }).then((r) => {
    if (r.superseded) return;
    state.refineWeights = r.weights;
    state.refineShowing = "current";
    state.values = Float32Array.from(r.weights);
    state.driven = new Set(state.channels);
    drawFace(faces?.refine, r.weights);
    $("refine-caption").textContent = `refined face · d ${r.distance.toFixed(2)}${r.inside ? "" : " (outside the map)"}`;
    state.dirty = true;
    waiting.drawn.push(["decode", t0]);
  }).catch(() => {});
}

function loadPreviews(point) {
  dragRemembered = false;
  conn.request("previews", point ? { point } : {}).then((r) => {
    map.setPreviews(r.previews);
    showPreviews($("previews"), r.previews, previewRenderer, (p) => { decode(p.point); loadPreviews(p.point); });
  }).catch(() => {});
}

$("refine").addEventListener("click", refine);
$("rerefine").addEventListener("click", () => {
  $("refine-info").textContent = "fitting the neighbourhood…";
  conn.request("reembed", map.current ? { point: map.current } : {}).then((r) => { showEmbedding(r); loadPreviews(); })
    .catch(() => {});
});
$("compare-start").addEventListener("click", () => {
  const show = state.refineShowing === "current" ? "original" : "current";
  conn.request("compare_start", { show }).then((r) => {
    state.refineShowing = r.showing;
    drawFace(faces?.refine, r.weights);
    $("refine-caption").textContent = r.showing === "original" ? "the face refinement started from" : "refined face";
    $("compare-start").textContent = r.showing === "original" ? "back to the refined face" : "compare with start";
  }).catch(() => {});
});

// --- bookmarks
function showBookmarks(marks) {
  const list = $("bookmarks");
  list.replaceChildren(...marks.slice().reverse().map((m) => {
    const li = document.createElement("li");
    li.dataset.id = m.id;
    const name = document.createElement("span");
    name.className = "bname";
    name.textContent = m.name;
    name.title = "load this face";
    name.addEventListener("click", () => setFace(m.weights));
    const when = document.createElement("time");
    when.textContent = m.created.replace("T", " ").slice(0, 16);
    const rename = document.createElement("button");
    rename.textContent = "rename";
    rename.addEventListener("click", () => {
      const input = Object.assign(document.createElement("input"), { value: m.name, size: 16 });
      name.replaceWith(input);
      input.focus();
      input.addEventListener("keydown", (e) => {
        if (e.key === "Enter") conn.request("bookmark.rename", { bookmark: m.id, name: input.value }).catch(() => {});
        if (e.key === "Escape") input.replaceWith(name);
      });
    });
    const del = document.createElement("button");
    del.textContent = "delete";
    del.addEventListener("click", () => conn.request("bookmark.delete", { bookmark: m.id }).catch(() => {}));
    li.append(name, when, rename, del);
    return li;
  }));
}

function bookmark() {
  const input = $("bookmark-name");
  const name = input.value.trim() || `face ${new Date().toISOString().slice(0, 19).replace("T", " ")}`;
  conn.request("bookmark.add", { name }).then((r) => { input.value = ""; showError(`bookmarked “${r.bookmark.name}”`); })
    .catch(() => {});
}
$("bookmark-form").addEventListener("submit", (e) => { e.preventDefault(); bookmark(); });

// --- keyboard: space compare, P projection on/off, R refine, B bookmark, Z undo
document.addEventListener("keydown", (e) => {
  const typing = e.target.closest("input:not([type=range]):not([type=checkbox]):not([type=radio]), select, textarea");
  if (typing || e.ctrlKey || e.metaKey || e.altKey) return;
  const key = e.key.toLowerCase();
  if (key === " ") { e.preventDefault(); toggleCompare(); }
  else if (key === "p") setMode(state.mode === "off" ? "project" : "off");
  else if (key === "r") refine();
  else if (key === "b") bookmark();
  else if (key === "z") undo();
});

function escapeHtml(text) {
  return String(text).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
}

// for the benchmark: the bare WebSocket round trip, the baseline of the slider figure
window.studio.sendRaw = (text) => conn.sendRaw(text);
window.studio.echo = async () => {
  const t0 = performance.now();
  await conn.request("ping", { t: t0 });
  metrics.echo.push(performance.now() - t0);
};
const conn = new Connection(wsUrl, {
  onOpen: () => { state.connected = true; pill("connection", true, "connected"); setBanner(null); },
  onClose: (delay) => {
    state.connected = false;
    pill("connection", false, "disconnected");
    setBanner(`Lost the connection to the studio server; retrying in ${(delay / 1000).toFixed(1)} s. If it was ` +
      "restarted, open the new URL it printed (the token changes every run).");
  },
});
// the take timeline: its faces share the studio's download; a refined face can fix frames, a frame can be refined
const timeline = new Timeline($("timeline-pane"), conn, {
  makeFace: (canvas) => (faces ? faces.main.clone(canvas) : null),
  refinedFace: () => state.refineWeights,
  toStudio: (weights) => setFace(weights),
});
window.studio.timeline = timeline;
wireMessages();
loadFaces();
requestAnimationFrame(draw);
