// The refinement pane: the 2D distance map of a face's neighbourhood (the GPLVM plane the refinement service fits),
// its samples and the five preview directions; dragging over it asks for the face at that point.
const VIRIDIS = [[68, 1, 84], [72, 40, 120], [62, 74, 137], [49, 104, 142], [38, 130, 142], [31, 158, 137],
  [53, 183, 121], [109, 205, 89], [180, 222, 44], [253, 231, 37]];
const KIND_COLOURS = { X0: "#ffffff", S1: "#ffa657", S2: "#56d4dd", S3: "#ff7ee2" };
// Where the samples are too few to trust the map (every point there decodes to about their mean) it is drawn grey
// and hatched: not darker, which in viridis would read as "near the manifold".
const LOW_CONFIDENCE = 0.5;
const UNCERTAIN_GREY = [96, 100, 108];
const GREY_SHARE = 0.7;

function hatchPattern(ctx) {
  const tile = new OffscreenCanvas(8, 8), t = tile.getContext("2d");
  t.strokeStyle = "rgba(235,238,242,0.45)";
  t.lineWidth = 1.2;
  t.beginPath(); t.moveTo(-2, 10); t.lineTo(10, -2); t.moveTo(6, 10); t.lineTo(10, 6); t.moveTo(-2, 2); t.lineTo(2, -2);
  t.stroke();
  return ctx.createPattern(tile, "repeat");
}

export function colour(t) {
  const x = Math.max(0, Math.min(1, t)) * (VIRIDIS.length - 1);
  const i = Math.min(VIRIDIS.length - 2, Math.floor(x)), f = x - i;
  return VIRIDIS[i].map((c, k) => Math.round(c + f * (VIRIDIS[i + 1][k] - c)));
}

export class RefineMap {
  constructor(canvas, scale, { onDrag, onDragEnd }) {
    this.canvas = canvas;
    this.scale = scale;
    this.ctx = canvas.getContext("2d");
    this.embedding = null;
    this.current = null;
    this.previews = [];
    this.image = null;
    this.pressed = false;
    canvas.addEventListener("pointerdown", (e) => {
      if (!this.embedding) return;
      this.pressed = true;
      canvas.setPointerCapture(e.pointerId);
      onDrag(this.toPoint(e));
    });
    canvas.addEventListener("pointermove", (e) => { if (this.pressed) onDrag(this.toPoint(e)); });
    const end = (e) => { if (this.pressed) { this.pressed = false; onDragEnd(this.toPoint(e)); } };
    canvas.addEventListener("pointerup", end);
    canvas.addEventListener("pointercancel", end);
  }

  /** Whether a drag over the map is under way (the pointer went down on it and is not up yet). */
  get dragging() { return this.pressed; }

  toPoint(event) {
    const r = this.canvas.getBoundingClientRect();
    const x = (event.clientX - r.left) / r.width, y = (event.clientY - r.top) / r.height;
    const [u0, u1, v0, v1] = this.embedding.extent;
    return [u0 + Math.max(0, Math.min(1, x)) * (u1 - u0), v1 - Math.max(0, Math.min(1, y)) * (v1 - v0)];
  }

  toPixel([u, v]) {
    const [u0, u1, v0, v1] = this.embedding.extent;
    return [(u - u0) / (u1 - u0) * this.canvas.width, (v1 - v) / (v1 - v0) * this.canvas.height];
  }

  // A new embedding: the map image is built once here; draw() only composes it with the markers.
  show(embedding) {
    this.embedding = embedding;
    this.current = embedding.x0_point;
    this.previews = [];
    const { distance, confidence, min, max } = embedding.map;
    const n = distance.length;
    const img = new ImageData(n, n), low = new ImageData(n, n);
    for (let i = 0; i < n; i++) {
      for (let j = 0; j < n; j++) {
        let rgb = colour((distance[i][j] - min) / (max - min || 1));
        const k = 4 * ((n - 1 - i) * n + j);  // row i is at v, which grows upwards
        if (confidence[i][j] < LOW_CONFIDENCE) {
          rgb = rgb.map((c, q) => c + GREY_SHARE * (UNCERTAIN_GREY[q] - c));
          low.data[k + 3] = 255;
        }
        img.data.set([...rgb, 255], k);
      }
    }
    const small = new OffscreenCanvas(n, n);
    small.getContext("2d").putImageData(img, 0, 0);
    this.image = small;
    this.hatch = this.hatchOver(low);
    this.drawScale(min, max);
    this.draw();
  }

  // The hatching over the low-confidence cells, at the map's size (cells kept sharp: a blurred edge would say less).
  hatchOver(low) {
    const n = low.width, cells = new OffscreenCanvas(n, n);
    cells.getContext("2d").putImageData(low, 0, 0);
    const out = new OffscreenCanvas(this.canvas.width, this.canvas.height), ctx = out.getContext("2d");
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(cells, 0, 0, out.width, out.height);
    ctx.globalCompositeOperation = "source-in";
    ctx.fillStyle = hatchPattern(ctx);
    ctx.fillRect(0, 0, out.width, out.height);
    return out;
  }

  drawScale(min, max) {
    this.scale.hidden = false;
    const ctx = this.scale.getContext("2d"), W = this.scale.width;
    ctx.clearRect(0, 0, W, this.scale.height);
    for (let x = 0; x < W; x++) {
      const [r, g, b] = colour(x / (W - 1));
      ctx.fillStyle = `rgb(${r},${g},${b})`;
      ctx.fillRect(x, 0, 1, 12);
    }
    ctx.fillStyle = "#8a94a3";
    ctx.font = "11px system-ui, sans-serif";
    ctx.textBaseline = "top";
    ctx.textAlign = "left"; ctx.fillText(`${min.toFixed(2)} near the manifold`, 0, 15);
    ctx.textAlign = "right"; ctx.fillText(`far ${max.toFixed(2)}`, W, 15);
    const [r, g, b] = UNCERTAIN_GREY;
    ctx.fillStyle = `rgb(${r},${g},${b})`;
    ctx.fillRect(0, 30, 18, 11);
    ctx.fillStyle = hatchPattern(ctx);
    ctx.fillRect(0, 30, 18, 11);
    ctx.fillStyle = "#8a94a3"; ctx.textAlign = "left";
    ctx.fillText("grey, hatched: too few samples to tell", 24, 30);
  }

  setCurrent(point) { this.current = point; this.draw(); }

  setPreviews(previews) { this.previews = previews; this.draw(); }

  draw() {
    const ctx = this.ctx, W = this.canvas.width, H = this.canvas.height;
    ctx.clearRect(0, 0, W, H);
    if (!this.embedding) {
      ctx.fillStyle = "#8a94a3"; ctx.font = "13px system-ui, sans-serif"; ctx.textAlign = "center";
      ctx.fillText("Refine (R) maps the neighbourhood", W / 2, H / 2 - 9);
      ctx.fillText("of the face shown; then drag here", W / 2, H / 2 + 9);
      return;
    }
    ctx.imageSmoothingEnabled = true;
    ctx.drawImage(this.image, 0, 0, W, H);
    ctx.drawImage(this.hatch, 0, 0);
    for (const s of this.embedding.samples) {
      const [x, y] = this.toPixel(s.point);
      ctx.strokeStyle = ctx.fillStyle = KIND_COLOURS[s.kind] || "#fff";
      ctx.lineWidth = 1.5;
      ctx.beginPath(); ctx.arc(x, y, s.kind === "X0" ? 5 : 3.2, 0, 2 * Math.PI);
      if (s.projected) ctx.fill(); else ctx.stroke();
    }
    const [sx, sy] = this.toPixel(this.embedding.x0_point);
    ctx.strokeStyle = "#fff"; ctx.lineWidth = 2;
    ctx.strokeRect(sx - 6, sy - 6, 12, 12);
    if (this.current) {
      const [cx, cy] = this.toPixel(this.current);
      ctx.font = "bold 12px system-ui, sans-serif"; ctx.textAlign = "center"; ctx.textBaseline = "middle";
      const inside = (x, lim) => Math.max(9, Math.min(lim - 9, x));  // a label at the map's edge stays whole
      this.previews.forEach((p, k) => {
        const [ex, ey] = this.toPixel(p.point), px = inside(ex, W), py = inside(ey, H);
        ctx.strokeStyle = "rgba(255,255,255,0.85)"; ctx.lineWidth = 1.5;
        ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(px, py); ctx.stroke();
        ctx.fillStyle = "#101317"; ctx.beginPath(); ctx.arc(px, py, 8, 0, 2 * Math.PI); ctx.fill();
        ctx.fillStyle = "#5aa9e6"; ctx.fillText(String(k + 1), px, py + 0.5);
      });
      ctx.strokeStyle = "#e5484d"; ctx.lineWidth = 2.5;
      ctx.beginPath(); ctx.arc(cx, cy, 7, 0, 2 * Math.PI); ctx.stroke();
      ctx.beginPath(); ctx.moveTo(cx - 11, cy); ctx.lineTo(cx + 11, cy); ctx.moveTo(cx, cy - 11); ctx.lineTo(cx, cy + 11);
      ctx.stroke();
    }
  }
}

// The five previews: faces drawn by one shared face (face.js's or remote_face.js's: its snapshot()) and copied into
// small canvases, each with its ranked muscles and signed amounts. A face is drawn only once its card is in view
// (scrolled to), one after another: a preview nobody looks at costs nothing.
let observer = null;
const toDraw = new Map();  // card canvas -> weights, waiting for the renderer
let drawing = 0;

async function drawWaiting(renderer) {
  while (toDraw.size) {
    const [canvas, weights] = toDraw.entries().next().value;
    toDraw.delete(canvas);
    const picture = await renderer.snapshot(weights);
    canvas.getContext("2d").drawImage(picture, 0, 0, canvas.width, canvas.height);
    await new Promise((resolve) => requestAnimationFrame(resolve));  // one a frame: the page stays responsive
  }
  drawing = 0;
}

export function showPreviews(root, previews, renderer, onPick) {
  observer?.disconnect();
  toDraw.clear();
  root.replaceChildren();
  const weightsOf = new Map();
  if (renderer) {  // without a face (WebGL refused) the muscles still say what the direction does
    observer = new IntersectionObserver((entries) => {
      for (const e of entries) {
        if (!e.isIntersecting) continue;
        observer.unobserve(e.target);
        toDraw.set(e.target, weightsOf.get(e.target));
      }
      if (toDraw.size && !drawing) drawing = drawWaiting(renderer);
    });
  }
  previews.forEach((p, k) => {
    const card = document.createElement("div");
    card.className = "preview";
    card.title = "go there";
    const canvas = document.createElement("canvas");
    canvas.width = canvas.height = 112;
    if (renderer) { weightsOf.set(canvas, Float32Array.from(p.weights)); observer.observe(canvas); }
    const text = document.createElement("div");
    const head = document.createElement("div");
    head.innerHTML = `<span class="n">${k + 1}</span> ${Math.round(p.angle)}° · distance ${p.distance.toFixed(2)}`;
    const list = document.createElement("ol");
    for (const c of p.changes.slice(0, 5)) {
      const li = document.createElement("li");
      li.className = c.delta >= 0 ? "up" : "down";
      li.textContent = `${c.delta >= 0 ? "+" : "−"}${Math.abs(c.delta).toFixed(2)} ${c.name}`;
      list.append(li);
    }
    text.append(head, list);
    card.append(canvas, text);
    card.addEventListener("click", () => onPick(p));
    root.append(card);
  });
}
