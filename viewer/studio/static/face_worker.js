// The studio's faces, drawn in a worker on OffscreenCanvases (remote_face.js is the page's side): software WebGL
// (SwiftShader) takes tens of milliseconds a face, which on the page's main thread would hold up the sliders, the
// bars and the map. Each face draws only when something changed (face.js's requestRender), and says when it drew.
//
// Messages from the page: {type: "asset", parts} once (face_parts.js), then per face {type: "face", id, canvas,
// options}, {type: "weights", id, seq, weights}, {type: "identity", id, identity}, {type: "resize", id, width,
// height}, {type: "orbit", id, dx, dy}, {type: "zoom", id, factor}, {type: "home", id}, {type: "snapshot", id, key,
// weights} (draw these weights now and send the picture back). To the page: {type: "drawn", id, seq, t, fxaa} after
// each draw (fxaa: whether its edges were smoothed), {type: "snapshot", key, bitmap}, {type: "failed", id, message}.

import { Face } from "./face.js";
import { assetFromParts } from "./face_parts.js";

let asset = null;
const faces = new Map();

const handlers = {
  asset: (m) => { asset = assetFromParts(m.parts); },
  face: (m) => {
    const face = new Face(m.canvas, asset, { ...m.options, controls: false });
    face.setIdentity(0);
    face.seq = 0;
    face.onDrawn = () => self.postMessage({ type: "drawn", id: m.id, seq: face.seq, t: performance.now(),
      fxaa: face.fxaa !== null });
    faces.set(m.id, face);
  },
  weights: (m, face) => { face.seq = m.seq; face.setWeights(m.weights); },
  identity: (m, face) => face.setIdentity(m.identity),
  resize: (m, face) => face.resize(m.width, m.height),
  orbit: (m, face) => face.orbit(m.dx, m.dy),
  zoom: (m, face) => face.zoom(m.factor),
  home: (m, face) => face.resetView(),
  snapshot: (m, face) => {
    face.setWeights(m.weights);
    face.render();
    const bitmap = face.canvas.transferToImageBitmap();
    self.postMessage({ type: "snapshot", key: m.key, bitmap }, [bitmap]);
  },
};

self.onmessage = ({ data: m }) => {
  try {
    handlers[m.type](m, faces.get(m.id));
  } catch (err) {
    self.postMessage({ type: "failed", id: m.id, message: `${m.type}: ${err.message || err}` });
  }
};
