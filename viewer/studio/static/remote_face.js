// The page's side of face_worker.js: faces that look like face.js's (setWeights, setIdentity, resize, stats,
// whenDrawn, snapshot) but are drawn in a worker, each on its canvas handed over as an OffscreenCanvas. The page's
// main thread only posts weights; dragging on a face turns it (the worker has no mouse).
//
//   const host = await FaceHost.start(asset);     // asset: face.js's loadFace
//   const face = host.face(canvas, {width: 480, height: 480});
//   face.setWeights(weights); await face.whenDrawn();

import { ARKIT_NAMES } from "./face.js";
import { partsOf } from "./face_parts.js";

const FPS_WINDOW_MS = 1000;
const WHEEL_STEP = 1.1;

/** Whether this browser can draw faces in a worker. */
export function canDrawInWorker() {
  return typeof OffscreenCanvas !== "undefined" && "transferControlToOffscreen" in HTMLCanvasElement.prototype;
}

export class FaceHost {
  static start(asset) {
    const worker = new Worker(new URL("./face_worker.js", import.meta.url), { type: "module" });
    worker.postMessage({ type: "asset", parts: partsOf(asset) });
    return new FaceHost(worker, asset);
  }

  constructor(worker, asset) {
    this.worker = worker;
    this.asset = asset;
    this.faces = new Map();
    this.snapshots = new Map();
    this.nextId = 1;
    this.nextKey = 1;
    this.onError = (message) => console.error(`face worker: ${message}`);
    worker.onmessage = ({ data: m }) => {
      if (m.type === "drawn") this.faces.get(m.id)?.drawn(m.seq, m.t, m.fxaa);
      else if (m.type === "snapshot") { this.snapshots.get(m.key)?.(m.bitmap); this.snapshots.delete(m.key); }
      else if (m.type === "failed") this.onError(m.message);
    };
    worker.onerror = (e) => this.onError(e.message || "the worker failed to start");
  }

  /** A face on `canvas` (its drawing goes to the worker for good). */
  face(canvas, { width = canvas.clientWidth || canvas.width, height = canvas.clientHeight || canvas.height,
    ...options } = {}) {
    const id = this.nextId++;
    const offscreen = canvas.transferControlToOffscreen();
    this.worker.postMessage({ type: "face", id, canvas: offscreen, options: { ...options, width, height } },
      [offscreen]);
    const face = new RemoteFace(this, id, canvas, options);
    this.faces.set(id, face);
    return face;
  }

  post(message) { this.worker.postMessage(message); }

  snapshot(id, weights) {
    const key = this.nextKey++;
    return new Promise((resolve) => {
      this.snapshots.set(key, resolve);
      this.post({ type: "snapshot", id, key, weights: Float32Array.from(weights) });
    });
  }
}

class RemoteFace {
  constructor(host, id, canvas, options) {
    this.host = host;
    this.id = id;
    this.canvas = canvas;
    this.options = options; // face.js's options but the size, which clones are given too
    this.fxaa = null; // whether the worker smooths its edges, known from its first draw
    this.seq = 0;
    this.shownSeq = 0;
    this.frames = 0;
    this.times = [];
    this.waiters = [];
    this.weights = new Float32Array(ARKIT_NAMES.length);
    this.identity = 0;
    this.listen(canvas);
  }

  get identityCount() { return this.host.asset.info.identityPresets.length; }

  /** 52 weights in ARKIT_NAMES order; drawn by the worker on its next animation frame. */
  setWeights(weights) {
    this.weights.set(weights);
    this.seq += 1;
    this.host.post({ type: "weights", id: this.id, seq: this.seq, weights: Float32Array.from(weights) });
    return this.seq;
  }

  setIdentity(identity) {
    this.identity = identity;
    this.host.post({ type: "identity", id: this.id, identity });
  }

  resize(width = this.canvas.clientWidth, height = this.canvas.clientHeight) {
    if (width && height) this.host.post({ type: "resize", id: this.id, width, height });
  }

  /** Resolves once the worker drew the newest weights given (at once if it has). */
  whenDrawn() {
    if (this.frames && this.shownSeq >= this.seq) return Promise.resolve();
    const seq = this.seq;
    return new Promise((resolve) => this.waiters.push([seq, resolve]));
  }

  /** Another face on `canvas`, drawn by the same worker from the same download, with this one's weights and identity
   * to begin with (as face.js's clone). */
  clone(canvas, options = {}) {
    const twin = this.host.face(canvas, { ...this.options, ...options });
    twin.setWeights(this.weights);
    twin.setIdentity(this.identity);
    return twin;
  }

  /** The picture of `weights` (this face's view), for a copy elsewhere: an ImageBitmap. */
  snapshot(weights) { return this.host.snapshot(this.id, weights); }

  drawn(seq, t, fxaa) {
    this.fxaa = fxaa; // as the worker's face drew it (face.js's face.fxaa is its FXAA pass, or null)
    this.shownSeq = Math.max(this.shownSeq, seq);
    this.frames += 1;
    this.times.push(t);
    while (this.times.length && this.times[0] < t - FPS_WINDOW_MS) this.times.shift();
    this.waiters = this.waiters.filter(([want, resolve]) => (want <= this.shownSeq ? (resolve(), false) : true));
  }

  /** {fps: faces drawn a second over the last second, frames: drawn in all}, as face.js's stats(). */
  stats() {
    const t = this.times.filter((time) => time >= performance.now() - FPS_WINDOW_MS);
    const fps = t.length > 1 ? ((t.length - 1) * 1000) / (t[t.length - 1] - t[0]) : 0;
    return { fps, frames: this.frames };
  }

  // Drag to turn, wheel to zoom, double-click for the front view: the events stay on the page's canvas.
  listen(canvas) {
    let last = null;
    canvas.addEventListener("pointerdown", (e) => { last = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
    canvas.addEventListener("pointermove", (e) => {
      if (!last) return;
      this.host.post({ type: "orbit", id: this.id, dx: e.clientX - last[0], dy: e.clientY - last[1] });
      last = [e.clientX, e.clientY];
    });
    const end = () => { last = null; };
    canvas.addEventListener("pointerup", end);
    canvas.addEventListener("pointercancel", end);
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.host.post({ type: "zoom", id: this.id, factor: e.deltaY > 0 ? WHEEL_STEP : 1 / WHEEL_STEP });
    }, { passive: false });
    canvas.addEventListener("dblclick", () => this.host.post({ type: "home", id: this.id }));
  }
}
