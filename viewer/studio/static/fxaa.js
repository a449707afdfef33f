// Edge smoothing for a renderer without MSAA (software GL, where every extra sample is paid for on the CPU): FXAA
// as one full-screen pass. The scene is drawn to the canvas as before; the picture is copied into a texture and drawn
// back over the canvas through the FXAA shader, which blends the pixels along edges of high contrast in the edge's
// direction and leaves the rest unchanged. The copy holds the canvas's display (sRGB) values, the ones FXAA's luma is
// meant for, so no colour conversion is needed either way.
//
//   const fxaa = new Fxaa(renderer);
//   fxaa.render(scene, camera);  // instead of renderer.render(scene, camera)

import * as THREE from "./vendor/three/build/three.module.js";

// Timothy Lottes' FXAA, the short PC variant (as three.js's examples shipped it for years), with the quality
// variant's early exit: a pixel whose neighbourhood has little contrast is passed through untouched.
const FXAA_FRAGMENT = `
uniform sampler2D picture;
uniform vec2 texel;  // 1 / the drawing buffer's size in pixels
const vec3 LUMA = vec3(0.299, 0.587, 0.114);
const float EDGE_THRESHOLD = 1.0 / 8.0;      // contrast, relative to the brightest neighbour, that makes an edge
const float EDGE_THRESHOLD_MIN = 1.0 / 24.0; // ... and at least this much (dark areas)
const float REDUCE_MUL = 1.0 / 8.0;
const float REDUCE_MIN = 1.0 / 128.0;
const float SPAN_MAX = 8.0;                   // the farthest along the edge a pixel is blended from, in pixels
void main() {
  // The neighbourhood read texel by texel (unfiltered: cheaper on software GL), the blend below filtered.
  // (clamped to the picture: outside it texelFetch reads black, which would make an edge of the border).
  ivec2 at = ivec2(gl_FragCoord.xy), last = textureSize(picture, 0) - 1;
  vec4 centre = texelFetch(picture, at, 0);
  float lumaNW = dot(texelFetch(picture, clamp(at + ivec2(-1, -1), ivec2(0), last), 0).rgb, LUMA);
  float lumaNE = dot(texelFetch(picture, clamp(at + ivec2(1, -1), ivec2(0), last), 0).rgb, LUMA);
  float lumaSW = dot(texelFetch(picture, clamp(at + ivec2(-1, 1), ivec2(0), last), 0).rgb, LUMA);
  float lumaSE = dot(texelFetch(picture, clamp(at + ivec2(1, 1), ivec2(0), last), 0).rgb, LUMA);
  float lumaM = dot(centre.rgb, LUMA);
  float lumaMin = min(lumaM, min(min(lumaNW, lumaNE), min(lumaSW, lumaSE)));
  float lumaMax = max(lumaM, max(max(lumaNW, lumaNE), max(lumaSW, lumaSE)));
  if (lumaMax - lumaMin < max(EDGE_THRESHOLD_MIN, lumaMax * EDGE_THRESHOLD)) {
    gl_FragColor = centre;
    return;
  }
  vec2 uv = gl_FragCoord.xy * texel;
  vec2 dir = vec2(-((lumaNW + lumaNE) - (lumaSW + lumaSE)), (lumaNW + lumaSW) - (lumaNE + lumaSE));
  float reduce = max((lumaNW + lumaNE + lumaSW + lumaSE) * (0.25 * REDUCE_MUL), REDUCE_MIN);
  float scale = 1.0 / (min(abs(dir.x), abs(dir.y)) + reduce);
  dir = clamp(dir * scale, vec2(-SPAN_MAX), vec2(SPAN_MAX)) * texel;
  vec3 near = 0.5 * (texture2D(picture, uv + dir * (1.0 / 3.0 - 0.5)).rgb +
                     texture2D(picture, uv + dir * (2.0 / 3.0 - 0.5)).rgb);
  vec3 far = near * 0.5 + 0.25 * (texture2D(picture, uv - dir * 0.5).rgb + texture2D(picture, uv + dir * 0.5).rgb);
  float lumaFar = dot(far, LUMA);
  // The wider blend where it stays within the neighbourhood's range (it crossed no other edge), else the nearer.
  gl_FragColor = vec4(lumaFar < lumaMin || lumaFar > lumaMax ? near : far, centre.a);
}`;
const FULL_SCREEN_VERTEX = "void main() { gl_Position = vec4(position.xy, 0.0, 1.0); }";

export class Fxaa {
  /** @param {THREE.WebGLRenderer} renderer the renderer whose canvas is smoothed */
  constructor(renderer) {
    this.renderer = renderer;
    this.size = new THREE.Vector2();
    this.picture = null; // the copy of the canvas, sized to its drawing buffer on the first render after a resize
    this.material = new THREE.ShaderMaterial({
      uniforms: { picture: { value: null }, texel: { value: new THREE.Vector2() } },
      vertexShader: FULL_SCREEN_VERTEX, fragmentShader: FXAA_FRAGMENT, depthTest: false, depthWrite: false,
    });
    const quad = new THREE.Mesh(new THREE.PlaneGeometry(2, 2), this.material);
    quad.frustumCulled = false;
    this.scene = new THREE.Scene().add(quad);
    this.camera = new THREE.Camera(); // the vertex shader ignores it: the quad covers the clip space
  }

  /** Draw `scene` seen by `camera` on the renderer's canvas, edges smoothed. */
  render(scene, camera) {
    this.renderer.render(scene, camera);
    const size = this.renderer.getDrawingBufferSize(new THREE.Vector2());
    if (!this.picture || !size.equals(this.size)) {
      this.picture?.dispose();
      this.size.copy(size);
      this.picture = new THREE.FramebufferTexture(size.x, size.y);
      this.picture.minFilter = this.picture.magFilter = THREE.LinearFilter; // FXAA samples between pixels
      this.material.uniforms.picture.value = this.picture;
      this.material.uniforms.texel.value.set(1 / size.x, 1 / size.y);
    }
    this.renderer.copyFramebufferToTexture(this.picture);
    const autoClear = this.renderer.autoClear;
    this.renderer.autoClear = false; // the quad covers every pixel
    this.renderer.render(this.scene, this.camera);
    this.renderer.autoClear = autoClear;
  }

  dispose() {
    this.picture?.dispose();
    this.material.dispose();
    this.scene.children[0].geometry.dispose();
  }
}
