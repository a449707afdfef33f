// A flat 2D face drawn from the 52 weights, with the interface of the WebGL face (createFace → setWeights, render,
// stats), for a page whose WebGL face has not loaded.
const NAMES = ["eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
  "eyeSquintLeft", "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight",
  "eyeLookUpRight", "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen",
  "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight",
  "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft",
  "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft",
  "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight",
  "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight", "cheekPuff",
  "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight", "tongueOut"];

export async function loadFace() { return { info: { identityPresets: [] } }; }

export async function createFace(canvas) { return makeFace(canvas); }

function makeFace(canvas) {
  const ctx = canvas.getContext("2d");
  const w = new Float32Array(52);
  const at = (name) => w[NAMES.indexOf(name)];
  let frames = 0;
  return {
    kind: "placeholder",
    canvas,
    identityCount: 0,
    setIdentity() {},
    resize() {},
    requestRender() { this.render(); },
    clone(other) { return makeFace(other); },
    setWeights(values) {
      if (values instanceof Float32Array || Array.isArray(values)) w.set(values);
      else for (const [k, v] of Object.entries(values)) { const i = NAMES.indexOf(k); if (i >= 0) w[i] = v; }
    },
    render() {
      const W = canvas.width, H = canvas.height, s = Math.min(W, H) / 200;
      ctx.setTransform(1, 0, 0, 1, 0, 0);
      ctx.fillStyle = "#20242b"; ctx.fillRect(0, 0, W, H);
      ctx.setTransform(s, 0, 0, s, W / 2, H / 2);
      const jaw = at("jawOpen"), jawSide = at("jawLeft") - at("jawRight");
      ctx.fillStyle = "#d9a88c";
      ctx.beginPath(); ctx.ellipse(jawSide * 4, 10 + jaw * 8, 62 + at("cheekPuff") * 8, 82 + jaw * 10, 0, 0,
        2 * Math.PI); ctx.fill();
      for (const [side, sx] of [["Left", 1], ["Right", -1]]) {  // the face's left is the viewer's right
        const ex = 26 * sx, ey = -18;
        const open = Math.max(0.05, 1 - at(`eyeBlink${side}`) - 0.4 * at(`eyeSquint${side}`) + 0.4 * at(`eyeWide${side}`));
        ctx.fillStyle = "#f4f1ea";
        ctx.beginPath(); ctx.ellipse(ex, ey, 13, 8 * open, 0, 0, 2 * Math.PI); ctx.fill();
        const gx = (at(`eyeLookOut${side}`) - at(`eyeLookIn${side}`)) * 6 * sx;
        const gy = (at(`eyeLookDown${side}`) - at(`eyeLookUp${side}`)) * 4;
        ctx.fillStyle = "#3b5b7a";
        if (open > 0.15) { ctx.beginPath(); ctx.arc(ex + gx, ey + gy, 4.5 * Math.min(1, open + 0.3), 0, 2 * Math.PI); ctx.fill(); }
        const inner = -at("browInnerUp") * 9 + at(`browDown${side}`) * 6, outer = -at(`browOuterUp${side}`) * 9 + at(`browDown${side}`) * 4;
        ctx.strokeStyle = "#5a3d2b"; ctx.lineWidth = 4; ctx.lineCap = "round";
        ctx.beginPath(); ctx.moveTo(ex - 12 * sx, ey - 16 + inner); ctx.lineTo(ex + 13 * sx, ey - 16 + outer); ctx.stroke();
        ctx.fillStyle = `rgba(200,90,90,${0.5 * at(`cheekSquint${side}`)})`;
        ctx.beginPath(); ctx.arc(ex + 6 * sx, 14, 11, 0, 2 * Math.PI); ctx.fill();
      }
      const sneer = (at("noseSneerLeft") + at("noseSneerRight")) / 2;
      ctx.strokeStyle = "#a5725a"; ctx.lineWidth = 2.5;
      ctx.beginPath(); ctx.moveTo(0, -10); ctx.lineTo(-5, 14 - sneer * 4); ctx.lineTo(5, 14 - sneer * 4); ctx.stroke();
      const my = 42 + jaw * 8, half = 24 * (1 - 0.5 * at("mouthPucker") - 0.3 * at("mouthFunnel"))
        + 5 * (at("mouthStretchLeft") + at("mouthStretchRight"));
      const shift = (at("mouthLeft") - at("mouthRight")) * 8 + jawSide * 4;
      const lift = (side) => (at(`mouthSmile${side}`) - at(`mouthFrown${side}`)) * 10;
      const gap = Math.max(0, jaw * 26 - at("mouthClose") * 20 + at("mouthFunnel") * 6);
      ctx.fillStyle = "#6b2a2a"; ctx.strokeStyle = "#9c4a45"; ctx.lineWidth = 3;
      ctx.beginPath();
      ctx.moveTo(shift - half, my - lift("Right"));
      ctx.quadraticCurveTo(shift, my - 4 - at("mouthUpperUpLeft") * 5, shift + half, my - lift("Left"));
      ctx.quadraticCurveTo(shift, my + gap + 4, shift - half, my - lift("Right"));
      ctx.fill(); ctx.stroke();
      if (at("tongueOut") > 0.05) {
        ctx.fillStyle = "#d0606a"; ctx.beginPath(); ctx.ellipse(shift, my + gap * 0.6 + 6 * at("tongueOut"), 9,
          4 + 8 * at("tongueOut"), 0, 0, 2 * Math.PI); ctx.fill();
      }
      frames++;
    },
    stats() { return { kind: "placeholder", frames }; },
  };
}
