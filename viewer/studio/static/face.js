// The face the studio draws: the rig exported by `onmodel rig export` (GLB with ARKit-named morph targets), lit like
// the pyrender viewer (viewer/shading.py: a key, fill and bounce light that follow the camera, wrap diffuse, Blinn-Phong
// highlights), orbited with the mouse, drawn only when something changed.
//
//   const face = await createFace(canvas, {glbUrl: "face.glb"});
//   face.setWeights({jawOpen: 1});            // or a Float32Array(52) in ARKIT_NAMES order
//   const twin = face.clone(otherCanvas);     // a second face on the same download (side by side, previews)
//
// The page maps the bare module name "three", which three.js's add-ons import, with an import map (see
// face_demo.html). This module and morph.js import three.js by its path instead, the same file the map names: a
// worker, which no import map reaches, can then draw a Face on an OffscreenCanvas (face_worker.js). The loader and
// the orbit controls, add-ons that need the map and a document, are imported by loadFace, on the page only.

import * as THREE from "./vendor/three/build/three.module.js";
import { Fxaa } from "./fxaa.js";
import { CpuMorph } from "./morph.js";

/** The 52 ARKit blendshape names in Apple's order: onmodel/schema.py's ARKIT_NAMES (the wire's channel order). */
export const ARKIT_NAMES = Object.freeze([
  "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
  "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
  "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose", "mouthFunnel",
  "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
  "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight", "mouthRollLower", "mouthRollUpper",
  "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft",
  "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp",
  "browOuterUpLeft", "browOuterUpRight", "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft",
  "noseSneerRight", "tongueOut",
]);

// viewer/render.py's BACKGROUND (sRGB) and viewer/shading.py's key, fill and bounce lights, with more contrast
// between key and fill and a rim light from behind that parts the head from the background (on a screen the page's
// face is seen small and alone, where the viewer's flatter light reads as flat): direction towards the light in the
// face's frame (the camera looks along -z at the face), linear intensity; ambient and wrap.
const BACKGROUND = [0.32, 0.35, 0.40];
const LIGHTS = [[[-0.45, 0.5, 1.0], 1.05], [[0.7, 0.1, 0.8], 0.32], [[0.0, -0.7, 0.7], 0.15], [[0.3, 0.7, -0.65], 0.4]];
const AMBIENT = 0.13;
// The viewer's frame (brows to chin with margins) opened up by this much and lowered by this share of its height:
// the crown clear of the top edge, the neck in the picture.
const FRAME_ZOOM_OUT = 1.3;
const FRAME_DROP = 0.09;
const WRAP = 0.3;
const FPS_WINDOW_MS = 1000;

// three.js divides diffuse light by π (physically based light units): scale the viewer's intensities back up.
const LIGHT_SCALE = Math.PI;

function wrapDiffuse(shader) {
  // The viewer's wrap lighting: diffuse light reaches a little past the terminator, as it does through skin.
  const chunk = THREE.ShaderChunk.lights_phong_pars_fragment;
  const lambert = "reflectedLight.directDiffuse += irradiance * BRDF_Lambert( material.diffuseColor );";
  if (!chunk.includes(lambert)) {
    console.warn("face.js: three.js's Phong chunk changed; drawing without wrap lighting");
    return;
  }
  const wrapped = chunk.replace(lambert, "float wrapNL = saturate( ( dot( geometryNormal, directLight.direction ) + " +
    `${WRAP.toFixed(3)} ) / ${(1 + WRAP).toFixed(3)} );\n\treflectedLight.directDiffuse += wrapNL * directLight.color * ` +
    "BRDF_Lambert( material.diffuseColor );");
  shader.fragmentShader = shader.fragmentShader.replace("#include <lights_phong_pars_fragment>", wrapped);
}

/** What a face's material is made from: the exported material's colour, the viewer's Blinn-Phong strength and
 * exponent (its extras) and how it blends, as plain values (a worker is sent them). */
function settingsOf(standard) {
  const { specular = 0.05, shininess = 16 } = standard.userData;
  return { name: standard.name, color: standard.color.toArray(), specular, shininess,
    transparent: standard.transparent, depthWrite: standard.depthWrite, side: standard.side };
}

/** The Phong material face.js draws with, from settingsOf's settings (kept as its userData.settings). */
export function phong(settings) {
  // three.js's Blinn-Phong BRDF is normalised (× (n/2 + 1) / 4 against the viewer's plain highlight), so the
  // strength is divided by that.
  const { name, color, specular, shininess, transparent, depthWrite, side } = settings;
  const material = new THREE.MeshPhongMaterial({
    name, color: new THREE.Color().fromArray(color), vertexColors: true,
    specular: new THREE.Color().setScalar(specular / (0.25 * (shininess / 2 + 1))), shininess,
    transparent, depthWrite, side,
  });
  material.userData.settings = settings;
  material.onBeforeCompile = wrapDiffuse;
  return material;
}

// The same lighting per vertex (Gouraud): for the broad highlights of skin and sockets, which the dense mesh (a few
// pixels per vertex) samples finely, software GL then shades each pixel with one interpolated colour. three.js's
// morph chunks keep `morph: "gpu"` working.
const VERTEX_LIT_VERTEX = `
#include <common>
#include <bsdfs>
#include <lights_pars_begin>
#include <morphtarget_pars_vertex>
uniform vec3 diffuse;
uniform vec3 specular;
uniform float shininess;
varying vec3 vLit;
void main() {
  #include <beginnormal_vertex>
  #include <morphinstance_vertex>
  #include <morphnormal_vertex>
  #include <begin_vertex>
  #include <morphtarget_vertex>
  vec4 mvPosition = modelViewMatrix * vec4(transformed, 1.0);
  vec3 n = normalize(normalMatrix * objectNormal);
  vec3 viewDir = normalize(-mvPosition.xyz);
  vec3 albedo = diffuse * color.rgb;
  vec3 irradiance = ambientLightColor;
  vec3 highlight = vec3(0.0);
  for (int i = 0; i < NUM_DIR_LIGHTS; i++) {
    vec3 l = directionalLights[i].direction;
    float dotNL = dot(n, l);
    irradiance += saturate((dotNL + ${WRAP.toFixed(3)}) / ${(1 + WRAP).toFixed(3)}) * directionalLights[i].color;
    highlight += saturate(dotNL) * directionalLights[i].color * BRDF_BlinnPhong(l, viewDir, n, specular, shininess);
  }
  vLit = irradiance * BRDF_Lambert(albedo) + highlight;
  gl_Position = projectionMatrix * mvPosition;
}`;
const VERTEX_LIT_FRAGMENT = `
varying vec3 vLit;
void main() {
  gl_FragColor = vec4(vLit, 1.0);
  #include <colorspace_fragment>
}`;

const BROAD_SHININESS = 16; // highlights this broad or broader are lit per vertex with `shading: "vertex"`
const vertexLitOf = new WeakMap(); // Phong material → its per-vertex twin, shared by every face on one download

function vertexLit(phong) {
  if (phong.transparent || phong.shininess > BROAD_SHININESS) return phong;
  if (!vertexLitOf.has(phong)) vertexLitOf.set(phong, new THREE.ShaderMaterial({
    name: phong.name, vertexColors: true, lights: true, side: phong.side,
    uniforms: THREE.UniformsUtils.merge([THREE.UniformsLib.lights, {
      diffuse: { value: phong.color.clone() }, specular: { value: phong.specular.clone() },
      shininess: { value: phong.shininess },
    }]),
    vertexShader: VERTEX_LIT_VERTEX, fragmentShader: VERTEX_LIT_FRAGMENT,
  }));
  return vertexLitOf.get(phong);
}

/**
 * Download and parse a face GLB once; any number of faces can share the result (createFace's `asset`).
 * @param {string} glbUrl
 * @param {{headers?: object}} options headers of the request (the studio's token)
 * @returns {Promise<{gltf: object, info: object, template: THREE.Object3D}>} `info` is the file's
 *   scene.extras.onmodel: {channels, identities, identityPresets, frame: {centre, height, yfovDeg}}.
 */
export async function loadFace(glbUrl, { headers = {} } = {}) {
  const [{ GLTFLoader }, { OrbitControls }] = await Promise.all([
    import("./vendor/three/examples/jsm/loaders/GLTFLoader.js"),
    import("./vendor/three/examples/jsm/controls/OrbitControls.js")]);
  const gltf = await new GLTFLoader().setRequestHeader(headers).loadAsync(glbUrl);
  const info = gltf.parser.json.scenes?.[gltf.parser.json.scene ?? 0]?.extras?.onmodel;
  if (!info) throw new Error(`${glbUrl}: not a face from 'onmodel rig export' (no scene.extras.onmodel)`);
  const materials = new Map();
  gltf.scene.traverse((node) => {
    if (!node.isMesh) return;
    if (!materials.has(node.material)) materials.set(node.material, phong(settingsOf(node.material)));
    node.material = materials.get(node.material);
    node.frustumCulled = false; // morph targets move vertices outside the base's bounding sphere
  });
  return { gltf, info, template: gltf.scene, OrbitControls };
}

let software; // whether this page's WebGL is a software rasteriser (asked once, on a throwaway context)

/** SwiftShader, llvmpipe and the like: every sample is paid for on the CPU, so MSAA and high pixel ratios cost most. */
function softwareGL() {
  if (software === undefined) {
    const probe = typeof document === "undefined" ? new OffscreenCanvas(1, 1) : document.createElement("canvas");
    const gl = probe.getContext("webgl2");
    const info = gl?.getExtension("WEBGL_debug_renderer_info");
    const name = (info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl?.getParameter(gl.RENDERER)) ?? "";
    software = /swiftshader|llvmpipe|softpipe|software/i.test(name);
    gl?.getExtension("WEBGL_lose_context")?.loseContext();
  }
  return software;
}

/** options[name], one of `allowed` (the first when not given). */
function choice(options, name, allowed) {
  const value = options[name] ?? allowed[0];
  if (!allowed.includes(value)) {
    throw new Error(`createFace: ${name} must be ${allowed.map((a) => `"${a}"`).join(" or ")}, got ${value}`);
  }
  return value;
}

/** A face drawn on a canvas (an HTMLCanvasElement, or an OffscreenCanvas in a worker: then without mouse controls,
 * turned with orbit() and zoom()). */
export class Face {
  constructor(canvas, asset, options = {}) {
    const morph = this.morph = choice(options, "morph", ["cpu", "gpu"]);
    const shading = this.shading = choice(options, "shading", ["vertex", "pixel"]);
    this.canvas = canvas;
    this.asset = asset;
    // Software GL gets no MSAA and CSS-pixel resolution unless asked: on SwiftShader MSAA alone costs more than half
    // of a frame. Without MSAA the edges are smoothed by one FXAA pass (fxaa.js) unless `fxaa: false`.
    const software = softwareGL();
    const antialias = options.antialias ?? !software;
    this.renderer = new THREE.WebGLRenderer({
      canvas, antialias, preserveDrawingBuffer: options.preserveDrawingBuffer ?? false,
    });
    this.fxaaAsked = options.fxaa; // what clones are given
    this.fxaa = (options.fxaa ?? !antialias) ? new Fxaa(this.renderer) : null;
    this.renderer.setPixelRatio(options.pixelRatio ?? (software ? 1 : globalThis.devicePixelRatio ?? 1));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color().setRGB(...BACKGROUND, THREE.SRGBColorSpace);
    this.root = asset.template.clone(true); // shares geometry and materials; morph weights are its own
    this.scene.add(this.root);
    this.meshes = [];
    this.root.traverse((node) => { if (node.isMesh && node.morphTargetInfluences) this.meshes.push(node); });
    if (!this.meshes.length) throw new Error("face.js: the GLB has no morph targets");
    // On the CPU from the sparse deltas by default: three.js's GPU morphing fetches every target per vertex, which
    // software GL (SwiftShader) pays for with most of a frame.
    this.morphs = morph === "cpu" ? this.meshes.map((mesh) => new CpuMorph(mesh)) : [];
    if (shading === "vertex") for (const mesh of this.meshes) mesh.material = vertexLit(mesh.material);
    const dictionary = this.meshes[0].morphTargetDictionary;
    // ARKit channel c drives morph target slots[c] (-1 where the rig has no shape for it).
    this.slots = Int32Array.from(ARKIT_NAMES, (name) => dictionary[name] ?? -1);
    this.identitySlots = asset.info.identities.map((name) => dictionary[name]);
    this.identity = 0;
    this.weights = new Float32Array(ARKIT_NAMES.length);

    const { centre, height, yfovDeg } = asset.info.frame;
    this.root.updateMatrixWorld(true);
    // The file's node scales the rig's units (cm) to the scene's metres.
    const scale = new THREE.Vector3().setFromMatrixScale(this.meshes[0].matrixWorld).x;
    const target = new THREE.Vector3(...centre).multiplyScalar(scale);
    target.y -= FRAME_DROP * height * scale;
    const distance = (FRAME_ZOOM_OUT * height * scale) / 2 / Math.tan(THREE.MathUtils.degToRad(yfovDeg) / 2);
    this.camera = new THREE.PerspectiveCamera(yfovDeg, 1, distance / 20, distance * 10);
    this.camera.position.copy(target).add(new THREE.Vector3(0, 0, distance));
    this.scene.add(this.camera);
    this.scene.add(new THREE.AmbientLight(0xffffff, AMBIENT * LIGHT_SCALE));
    for (const [direction, intensity] of LIGHTS) {
      const light = new THREE.DirectionalLight(0xffffff, intensity * LIGHT_SCALE);
      light.position.set(...direction); // in the camera's frame, which looks at the face along -z
      this.camera.add(light);
      light.target.position.set(0, 0, 0);
      this.camera.add(light.target);
    }
    this.target = target;
    this.camera.lookAt(target);
    this.controls = null;
    if (asset.OrbitControls && options.controls !== false) {
      this.controls = new asset.OrbitControls(this.camera, canvas);
      this.controls.target.copy(target);
      this.controls.update();
      this.controls.addEventListener("change", () => this.requestRender());
    }
    this.home = { position: this.camera.position.clone(), target: target.clone() };
    this.onDrawn = null; // called after each draw (the worker reports it to the page)
    this.drawnWaiters = [];

    this.frames = 0;
    this.times = [];
    this.pending = 0;
    this.resize(options.width ?? canvas.clientWidth ?? canvas.width, options.height ?? canvas.clientHeight
      ?? canvas.height);
  }

  /** The ARKit channels this face can show (the others have no shape in the rig and are ignored). */
  get channels() { return ARKIT_NAMES.filter((_, c) => this.slots[c] >= 0); }

  /** How many identity presets the file holds (face numbers 0 .. identityCount-1, as `onmodel view --identity`). */
  get identityCount() { return this.asset.info.identityPresets.length; }

  /**
   * Set the expression: a Float32Array/array of 52 weights in ARKIT_NAMES order, or an object {arkitName: weight}
   * (channels it leaves out keep their value). Draws on the next animation frame.
   */
  setWeights(weights) {
    if (ArrayBuffer.isView(weights) || Array.isArray(weights)) {
      if (weights.length !== ARKIT_NAMES.length) {
        throw new Error(`setWeights: expected ${ARKIT_NAMES.length} weights, got ${weights.length}`);
      }
      this.weights.set(weights);
    } else {
      for (const [name, value] of Object.entries(weights)) {
        const c = ARKIT_NAMES.indexOf(name);
        if (c < 0) throw new Error(`setWeights: ${name} is not an ARKit blendshape name`);
        this.weights[c] = value;
      }
    }
    for (const mesh of this.meshes) {
      const influences = mesh.morphTargetInfluences;
      for (let c = 0; c < this.slots.length; c++) if (this.slots[c] >= 0) influences[this.slots[c]] = this.weights[c];
    }
    this.requestRender();
  }

  /** Show face number `identity` (an identity preset of the file), or an array of identity-shape coefficients. */
  setIdentity(identity) {
    const presets = this.asset.info.identityPresets;
    let coefficients = identity;
    if (typeof identity === "number") {
      if (!Number.isInteger(identity) || identity < 0 || identity >= presets.length) {
        throw new Error(`setIdentity: face number must be 0..${presets.length - 1}, got ${identity}`);
      }
      coefficients = presets[identity];
    } else if (!identity || identity.length !== this.identitySlots.length) {
      throw new Error(`setIdentity: expected a face number or ${this.identitySlots.length} coefficients`);
    }
    for (const mesh of this.meshes) {
      this.identitySlots.forEach((slot, i) => { mesh.morphTargetInfluences[slot] = coefficients[i]; });
    }
    this.identity = identity;
    this.requestRender();
  }

  /** Size the drawing buffer to `width` × `height` CSS pixels (default: the canvas's layout size). */
  resize(width = this.canvas.clientWidth, height = this.canvas.clientHeight) {
    if (!width || !height) return;
    this.renderer.setSize(width, height, false);
    this.camera.aspect = width / height;
    this.camera.updateProjectionMatrix();
    this.requestRender();
  }

  /** Back to the viewer's front view. */
  resetView() {
    this.camera.position.copy(this.home.position);
    this.target.copy(this.home.target);
    if (this.controls) { this.controls.target.copy(this.home.target); this.controls.update(); }
    this.camera.lookAt(this.target);
    this.requestRender();
  }

  /** Turn the camera about the face by a drag of (dx, dy) pixels, as the orbit controls do with the mouse. */
  orbit(dx, dy) {
    const offset = this.camera.position.clone().sub(this.target);
    const turn = new THREE.Spherical().setFromVector3(offset);
    const perPixel = (2 * Math.PI) / Math.max(1, this.renderer.domElement.height / this.renderer.getPixelRatio());
    turn.theta -= dx * perPixel;
    turn.phi = Math.min(Math.PI - 0.01, Math.max(0.01, turn.phi - dy * perPixel));
    this.camera.position.copy(this.target).add(offset.setFromSpherical(turn));
    this.camera.lookAt(this.target);
    this.requestRender();
  }

  /** Move the camera towards the face (factor < 1) or away from it. */
  zoom(factor) {
    const offset = this.camera.position.clone().sub(this.target).multiplyScalar(factor);
    this.camera.position.copy(this.target).add(offset);
    this.requestRender();
  }

  /** Draw once on the next animation frame, however many changes came before it. */
  requestRender() {
    if (this.pending || this.disposed) return;
    this.pending = requestAnimationFrame(() => { this.pending = 0; this.render(); });
  }

  /** Resolves once the newest weights given are drawn (at once if they are). */
  whenDrawn() {
    if (!this.pending) return Promise.resolve();
    return new Promise((resolve) => this.drawnWaiters.push(resolve));
  }

  /** Draw `weights` now and give the canvas, to copy the picture elsewhere (remote_face.js gives an ImageBitmap). */
  snapshot(weights) {
    this.setWeights(Float32Array.from(weights));
    this.render();
    return this.canvas;
  }

  /** Draw now. */
  render() {
    if (this.disposed) return;
    for (const m of this.morphs) m.update();
    if (this.fxaa) this.fxaa.render(this.scene, this.camera);
    else this.renderer.render(this.scene, this.camera);
    this.onDrawn?.();
    for (const resolve of this.drawnWaiters.splice(0)) resolve();
    const now = performance.now();
    this.frames += 1;
    this.times.push(now);
    while (this.times.length && this.times[0] < now - FPS_WINDOW_MS) this.times.shift();
  }

  /** {fps: frames drawn per second over the last second, frames: frames drawn in all}. */
  stats() {
    const now = performance.now();
    const t = this.times.filter((time) => time >= now - FPS_WINDOW_MS);
    const fps = t.length > 1 ? ((t.length - 1) * 1000) / (t[t.length - 1] - t[0]) : 0;
    return { fps, frames: this.frames };
  }

  /** Another face on `canvas` sharing this one's download, with its own weights, identity and view. */
  clone(canvas, options = {}) {
    const twin = new Face(canvas, this.asset, { morph: this.morph, shading: this.shading, fxaa: this.fxaaAsked,
      ...options });
    twin.setWeights(this.weights);
    twin.setIdentity(this.identity);
    return twin;
  }

  /** Release the WebGL context and the mouse handlers (the shared asset stays loaded). */
  dispose() {
    this.disposed = true;
    if (this.pending) cancelAnimationFrame(this.pending);
    this.controls?.dispose();
    this.fxaa?.dispose();
    for (const m of this.morphs) m.dispose();
    this.renderer.dispose();
  }
}

/**
 * A face drawn on `canvas`.
 * @param {HTMLCanvasElement} canvas
 * @param {{glbUrl?: string, asset?: object, width?: number, height?: number, antialias?: boolean, fxaa?: boolean,
 *          pixelRatio?: number, preserveDrawingBuffer?: boolean, morph?: "cpu" | "gpu", shading?: "vertex" | "pixel"}}
 *   options `asset` (from loadFace) or `glbUrl`; `antialias`: MSAA (default: on a GPU, not on software GL); `fxaa`:
 *   smooth the edges with one FXAA pass (default: where there is no MSAA); `morph`: move the vertices in JS from the
 *   sparse deltas (default) or
 *   with three.js's morph targets in the vertex shader; `shading`: light skin and sockets per vertex (default) or
 *   everything per pixel (three.js's Phong).
 * @returns {Promise<Face>}
 */
export async function createFace(canvas, { glbUrl, asset, ...options } = {}) {
  if (!asset && !glbUrl) throw new Error("createFace: give glbUrl or a loaded asset");
  const face = new Face(canvas, asset ?? (await loadFace(glbUrl)), options);
  face.setIdentity(0);
  return face;
}
