// The studio page: the face, the sliders and the refinement pane, wired to the studio server's WebSocket
// (docs/studio.md). What the page shows comes from the daemon's corrected stream; the sliders are one more source.
import { Connection } from "./connection.js";
import { createFace, loadFace } from "./face.js";
import { FaceHost, canDrawInWorker } from "./remote_face.js";
import { clear, say, sayAt, toast } from "./messages.js";
import { RefineMap, showPreviews } from "./refine.js";
import { Sliders } from "./sliders.js";
import { Timeline } from "./timeline.js";

const $ = (id) => document.getElementById(id);
const UNDO_DEPTH = 100;
const CONFIRM_MS = 3000;  // a delete button asks again for this long
// The token lives in this tab's session storage: another server on 127.0.0.1 (another origin) cannot read it, and
// no request but this page's own carries it.
const TOKEN_KEY = "onmodel-studio-token";

const state = {
  channels: [], index: new Map(), groups: [], threshold: { values: {}, source: "" },
  values: new Float32Array(52),  // the user's slider values (those in `driven` count)
  driven: new Set(), pins: {}, mode: "project", alpha: 0.5,
  frame: null, compare: false, sideBySide: false,
  embedding: null, refineShowing: "current", refineWeights: null, startWeights: null,
  undo: [], dirty: true, connected: false, bookmarkNames: new Set(),
};
// Latency marks for the benchmark and the tests: input id -> time sent; resolved once the answer is drawn.
const metrics = { slider: [], sliderArrived: [], decode: [], refine: [], echo: [], draw: [], frames: 0 };
const waiting = { slider: new Map(), decode: new Map(), drawn: [] };
window.studio = { state, metrics };

// --- errors in words: next to what caused them (messages.js), or in a toast when nothing on the page did
function showError(text, sticky = false) { return toast($("errors"), text, { sticky }); }
let downBanner = null;
function setBanner(text) {
  if (downBanner) { downBanner.remove(); downBanner = null; }
  if (text) downBanner = showError(text, true);
}
// Where the server's unsolicited errors (answers to messages sent without waiting) are said: by the message's type.
const ERROR_PLACES = { set: "slider-msg", face: "slider-msg", decode: "refine-msg" };

// --- the connection
const wsUrl = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`;
const query = new URLSearchParams(location.search);
const urlToken = query.get("token");
// ?main-thread draws the faces on the page's main thread, as without a worker (the benchmark's baseline)
const facesOnMainThread = query.has("main-thread");
// ?no-fxaa draws the faces without their edge smoothing (face.js's `fxaa`), to compare the look and the cost
const faceOptions = query.has("no-fxaa") ? { fxaa: false } : {};
// ?all-faces-while-dragging draws the main and raw faces during a drag over the map too (the benchmark's baseline)
const allFacesWhileDragging = query.has("all-faces-while-dragging");
if (urlToken) {
  sessionStorage.setItem(TOKEN_KEY, urlToken);
  history.replaceState(null, "", location.pathname);
}
const token = sessionStorage.getItem(TOKEN_KEY);
const authorized = { Authorization: `token ${token}` };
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
    unseen = [];  // a new connection: what the server holds now is all there is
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
  conn.on("error", (m) => {
    const place = ERROR_PLACES[m.op];
    if (place) say($(place), m.message);
    else showError(`${m.op ? m.op + ": " : ""}${m.message}`);
  });
}

// Edits sent that no state from the server includes yet (its `seen` is older): a state made before them, such as the
// reply to a `release` sent just before a typed value, must not undo them on the page, so they apply again on top.
let unseen = [];
function sendEdit(type, fields, apply) {
  apply();
  const id = conn.send(type, fields);
  unseen.push({ id, apply });
  state.dirty = true;
  return id;
}

function applyState(s) {
  state.values = Float32Array.from(s.values);
  state.driven = new Set(s.driven);
  state.pins = s.pins;
  unseen = unseen.filter((edit) => edit.id > (s.seen ?? 0));
  for (const edit of unseen) edit.apply();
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
  $("model").textContent = d.model ? `model ${d.model}` : "";
  $("model").title = state.threshold.source;
  if (m.threshold && JSON.stringify(m.threshold) !== JSON.stringify(state.threshold)) {
    state.threshold = m.threshold;  // a reloaded model: its own natural band
    buildDistances();
    state.dirty = true;
  }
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

// --- the faces: one download, a face for the main view, the raw side, the refined face and the preview renderer,
// drawn in a worker where the browser can (remote_face.js: software WebGL would hold up the page's main thread).
// They load beside the connection: sliders and bars work from the first frame, the faces join when ready.
let faces = null;
let previewRenderer = null;
async function loadFaces() {
  try {
    const asset = await loadFace("/face.glb", { headers: authorized });
    const inWorker = canDrawInWorker() && !facesOnMainThread;
    if (inWorker) {
      const host = FaceHost.start(asset);
      host.onError = (message) => showError(`The face: ${message}`);
      const main = host.face($("face"), faceOptions);
      const other = (id, size) => host.face($(id), { ...faceOptions, ...size });
      faces = { main, raw: other("face-raw", { width: 480, height: 480 }), refine: other("refine-face"),
        preview: other("preview-renderer", { width: 160, height: 160 }) };
    } else {
      const main = await createFace($("face"), { asset, ...faceOptions });
      faces = { main, raw: main.clone($("face-raw"), { width: 480, height: 480 }), refine: main.clone($("refine-face")),
        preview: main.clone($("preview-renderer"), { width: 160, height: 160 }) };
    }
    faces.inWorker = inWorker;
    previewRenderer = faces.preview;
    buildIdentities(faces.main.identityCount);
    drawFace(faces.refine, state.refineWeights || new Float32Array(52));
    await faces.main.whenDrawn();  // the page reports its faces once one is on screen
    window.studio.faces = faces;
    state.dirty = true;
  } catch (err) {
    window.studio.faceError = String(err.message || err);
    showError(`The face could not be drawn (${err.message}); the sliders, bars and refinement work without it.`, true);
  }
}

// Give a face new weights only when they differ from what it shows: a frame that changes only the bars draws no face.
const shownOn = new WeakMap();
function drawFace(face, weights) {
  if (!face) return;
  const w = Float32Array.from(weights), before = shownOn.get(face);
  if (before && before.every((v, i) => Math.abs(v - w[i]) < 1e-5)) return;
  shownOn.set(face, w);
  face.setWeights(w);  // drawn on the next animation frame (face.js) or by the worker (remote_face.js), once
}

function buildIdentities(count) {
  const select = $("identity");
  select.replaceChildren(...Array.from({ length: count }, (_, i) => new Option(i ? `face ${i}` : "generic", i)));
  select.disabled = count < 2;
}
$("identity").addEventListener("change", () => {
  if (!faces) return;
  for (const face of [faces.main, faces.raw, faces.refine, faces.preview]) face.setIdentity(Number($("identity").value));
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

function draw() {
  const start = performance.now();
  if (state.dirty && state.channels.length) {
    state.dirty = false;
    const f = state.frame;
    const corrected = f ? f.corrected : Array.from(state.values);
    const raw = f ? f.raw : Array.from(state.values);
    sliders.update(state.channels, state.values, corrected, state.driven, state.pins);
    // While the map is dragged only the refined face follows (decode draws it): software GL draws one face after
    // another, so the main and raw faces wait and show the newest weights once the drag ends.
    if (!map.dragging || allFacesWhileDragging) {
      drawFace(faces?.main, state.compare ? raw : corrected);
      if (state.sideBySide) drawFace(faces?.raw, raw);
    }
    const caption = state.compare ? "raw (space: corrected)" : "corrected (space: raw)";
    if ($("face-caption").textContent !== caption) $("face-caption").textContent = caption;  // unchanged: no repaint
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

// --- the sliders, and undo: every edit (slider, typed value, arrow key, face, pin, mode) remembers what came before
function remember() {
  state.undo.push({ values: Float32Array.from(state.values), driven: new Set(state.driven), pins: { ...state.pins },
    mode: state.mode, alpha: state.alpha });
  if (state.undo.length > UNDO_DEPTH) state.undo.shift();
}

const sliders = new Sliders($("sliders"), $("search"), $("no-match"), {
  onEdit: remember,
  onInput: (values) => {
    const id = sendEdit("set", { values }, () => {
      for (const [name, value] of Object.entries(values)) {
        state.values[state.index.get(name)] = value;
        state.driven.add(name);
        if (name in state.pins) state.pins[name] = value;
      }
    });
    state.lastInput = id;  // the frames' `input` acknowledges it once the daemon's answer carries it
    waiting.slider.set(id, performance.now());
    clear($("slider-msg"));
    state.dirty = true;
  },
  onPin: (name, pinned) => {
    remember();
    conn.request("pin", { name, pinned }).then(applyState).catch(sayAt($("slider-msg"), `pin ${name}: `));
  },
  onReset: (name) => resetChannel(name),
  onTypo: (err) => say($("slider-msg"), err.message),
  mirrored: () => $("mirror").checked,
  held: (name) => (state.driven.has(name) ? state.values[state.index.get(name)] : null),
});

// Hold exactly `driven` at `values` (the others back to the devices); no channel held releases all.
function holdExactly(values, driven) {
  const held = Object.fromEntries([...driven].map((n) => [n, values[state.index.get(n)]]));
  if (driven.size) {
    const kept = Float32Array.from(values), keptDriven = new Set(driven);
    sendEdit("set", { values: held, replace: true }, () => {
      state.values = Float32Array.from(kept);
      state.driven = new Set(keptDriven);
    });
    return Promise.resolve();
  }
  return conn.request("release").then(applyState);
}

async function resetChannel(name) {
  remember();
  const slot = sayAt($("slider-msg"), `reset ${name}: `);
  try {
    if (name in state.pins) applyState(await conn.request("pin", { name, pinned: false }));
    state.driven.delete(name);
    state.values[state.index.get(name)] = 0;
    state.dirty = true;
    await holdExactly(state.values, state.driven);
  } catch (err) { slot(err); }
}

function setFace(weights) {
  remember();
  const face = Array.from(weights, (v) => Math.round(v * 1e4) / 1e4);
  return sendEdit("face", { face }, () => {
    state.values = Float32Array.from(face);
    state.driven = new Set(state.channels);
    for (const name of Object.keys(state.pins)) state.pins[name] = face[state.index.get(name)];  // as the server does
  });
}

async function undo() {
  const last = state.undo.pop();
  if (!last) { say($("slider-msg"), "nothing to undo", "ok"); return; }
  const pinsBefore = state.pins;
  state.values = last.values;
  state.driven = last.driven;
  state.dirty = true;
  try {
    await holdExactly(last.values, last.driven);
    for (const name of Object.keys(pinsBefore)) {
      if (!(name in last.pins)) applyState(await conn.request("pin", { name, pinned: false }));
    }
    for (const name of Object.keys(last.pins)) {
      if (!(name in state.pins)) applyState(await conn.request("pin", { name, pinned: true }));
    }
    if (last.mode !== state.mode || last.alpha !== state.alpha) {
      applyState(await conn.request("mode", { mode: last.mode, alpha: last.alpha }));
    }
  } catch (err) { say($("slider-msg"), `undo: ${err.message}`); }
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
  remember();
  conn.request("mode", { mode, alpha: Number($("alpha").value) }).then(applyState).catch(sayAt($("mode-msg")));
}
$("preset").addEventListener("change", () => {
  if (!$("preset").value) return;
  remember();
  conn.request("preset", { name: $("preset").value }).then(applyState).catch(sayAt($("mode-msg")));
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
  conn.request("release").then(applyState).catch(sayAt($("slider-msg")));
});
$("random").addEventListener("click", () => {
  // uniform over every expression channel, as the paper's random faces; gaze left centred
  setFace(state.channels.map((n) => (n.startsWith("eyeLook") ? 0 : Math.random())));
});
$("undo").addEventListener("click", undo);
$("take-form").addEventListener("submit", (e) => {
  e.preventDefault();
  const path = $("take-path").value.trim(), row = Number($("take-row").value);
  if (!path) { say($("take-msg"), "give a take: a CSV path on the server's machine, or pick a bundled one"); return; }
  remember();
  conn.request("load_take", { path, row }).then((r) => {
    applyState(r);
    say($("take-msg"), `row ${r.row} of ${r.frames} frames from ${r.path}`, "ok");
  }).catch(sayAt($("take-msg")));
});

// --- refinement
const map = new RefineMap($("map"), $("map-scale"), {
  onDrag: (point) => decode(point),
  onDragEnd: (point) => { decode(point); loadPreviews(point); state.dirty = true; },  // the waiting faces draw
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
  }).catch((err) => { $("refine-info").textContent = ""; say($("refine-msg"), `Refine: ${err.message}`); });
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
    if (faces) faces.refine.whenDrawn().then(() => metrics.decode.push(performance.now() - t0));
    else waiting.drawn.push(["decode", t0]);
  }).catch(sayAt($("refine-msg")));
}

function loadPreviews(point) {
  dragRemembered = false;
  conn.request("previews", point ? { point } : {}).then((r) => {
    map.setPreviews(r.previews);
    showPreviews($("previews"), r.previews, previewRenderer, (p) => { decode(p.point); loadPreviews(p.point); });
  }).catch(sayAt($("refine-msg"), "previews: "));
}

$("refine").addEventListener("click", refine);
$("rerefine").addEventListener("click", () => {
  $("refine-info").textContent = "fitting the neighbourhood…";
  conn.request("reembed", map.current ? { point: map.current } : {}).then((r) => { showEmbedding(r); loadPreviews(); })
    .catch((err) => { $("refine-info").textContent = ""; say($("refine-msg"), `re-refine: ${err.message}`); });
});
$("compare-start").addEventListener("click", () => {
  const show = state.refineShowing === "current" ? "original" : "current";
  conn.request("compare_start", { show }).then((r) => {
    state.refineShowing = r.showing;
    drawFace(faces?.refine, r.weights);
    $("refine-caption").textContent = r.showing === "original" ? "the face refinement started from" : "refined face";
    $("compare-start").textContent = r.showing === "original" ? "back to the refined face" : "compare with start";
  }).catch(sayAt($("refine-msg")));
});

// --- bookmarks: errors in the line under the form (or beside the name being renamed); delete asks twice
function showBookmarks(marks) {
  state.bookmarkNames = new Set(marks.map((m) => m.name));
  $("bookmarks").replaceChildren(...marks.slice().reverse().map(bookmarkItem));
  $("no-bookmarks").hidden = marks.length > 0;
}

function bookmarkItem(m) {
  const li = document.createElement("li");
  li.dataset.id = m.id;
  const name = Object.assign(document.createElement("span"), { className: "bname", textContent: m.name,
    title: "load this face" });
  name.addEventListener("click", () => setFace(m.weights));
  const when = Object.assign(document.createElement("time"), { textContent: m.created.replace("T", " ").slice(0, 16) });
  const rename = Object.assign(document.createElement("button"), { type: "button", textContent: "rename" });
  const del = Object.assign(document.createElement("button"), { type: "button", textContent: "delete",
    className: "delete" });
  const msg = Object.assign(document.createElement("span"), { className: "msg" });
  rename.addEventListener("click", () => {
    const input = Object.assign(document.createElement("input"), { value: m.name, size: 16 });
    input.setAttribute("aria-label", `new name for ${m.name}`);
    name.replaceWith(input);
    input.focus();
    input.addEventListener("keydown", (e) => {
      if (e.key === "Enter") {
        conn.request("bookmark.rename", { bookmark: m.id, name: input.value })
          .then((r) => say($("bookmark-msg"), `renamed “${m.name}” to “${r.bookmark.name}”`, "ok"))
          .catch(sayAt(msg));  // the field stays open beside the reason
      }
      if (e.key === "Escape") { input.replaceWith(name); clear(msg); }
    });
  });
  del.addEventListener("click", () => {
    if (!del.classList.contains("confirm")) {
      del.classList.add("confirm");
      del.textContent = "delete? again";
      setTimeout(() => { del.classList.remove("confirm"); del.textContent = "delete"; }, CONFIRM_MS);
      return;
    }
    conn.request("bookmark.delete", { bookmark: m.id })
      .then(() => say($("bookmark-msg"), `deleted “${m.name}”`, "ok")).catch(sayAt(msg));
  });
  li.append(name, when, rename, del, msg);
  return li;
}

// A name no bookmark has, nor one on its way: B pressed twice within a second makes two bookmarks.
const pendingNames = new Set();
function freeName(base) {
  let name = base;
  for (let k = 2; state.bookmarkNames.has(name) || pendingNames.has(name); k++) name = `${base} (${k})`;
  return name;
}

function bookmark() {
  const input = $("bookmark-name");
  const typed = input.value.trim();
  const name = typed || freeName(`face ${new Date().toISOString().slice(0, 19).replace("T", " ")}`);
  pendingNames.add(name);
  conn.request("bookmark.add", { name }).then((r) => {
    if (input.value.trim() === typed) input.value = "";
    say($("bookmark-msg"), `bookmarked “${r.bookmark.name}”`, "ok");
  }).catch(sayAt($("bookmark-msg"))).finally(() => pendingNames.delete(name));
}
$("bookmark-form").addEventListener("submit", (e) => { e.preventDefault(); bookmark(); });

// The CSV is fetched with the token in a header (a plain link would need it in the URL), then saved from memory.
$("export").addEventListener("click", async () => {
  try {
    const response = await fetch("/bookmarks.csv", { headers: authorized });
    if (!response.ok) throw new Error(await response.text());
    const link = Object.assign(document.createElement("a"), { href: URL.createObjectURL(await response.blob()),
      download: "bookmarks.csv" });
    link.click();
    setTimeout(() => URL.revokeObjectURL(link.href), 0);
    say($("bookmark-msg"), "bookmarks.csv saved", "ok");
  } catch (err) { say($("bookmark-msg"), `export: ${err.message}`); }
});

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
const conn = new Connection(wsUrl, token, {
  onOpen: () => { state.connected = true; pill("connection", true, "connected"); setBanner(null); },
  onRefused: () => {
    state.connected = false;
    pill("connection", false, "refused");
    setBanner("The studio server refused this page's token: open the URL this run of `onmodel studio` printed " +
      "(the token changes every run).");
  },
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
if (!token) {
  setBanner("This page needs the studio's token: open the URL `onmodel studio` printed (http://127.0.0.1:PORT/?token=…).");
}
loadFaces();
requestAnimationFrame(draw);
