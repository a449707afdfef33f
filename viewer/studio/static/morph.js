// Morph targets applied on the CPU, as the pyrender viewer does in numpy: each target kept as the few vertices it
// moves (the GLB's sparse accessors, which three.js's loader densifies), summed into the base only for the weights
// that are not zero, and only when a weight changed. The GPU then draws a plain mesh: on software GL (SwiftShader)
// three.js's morph textures, fetched per vertex for every target, cost more than the rest of the frame.

import * as THREE from "./vendor/three/build/three.module.js"; // by path: face.js runs in a worker too

/** One morph target's moved vertices: offsets into the xyz array and their deltas, for positions and normals. */
function sparse(attribute) {
  const offsets = [];
  const deltas = [];
  for (let v = 0; v < attribute.count; v++) {
    const x = attribute.getX(v), y = attribute.getY(v), z = attribute.getZ(v);
    if (x !== 0 || y !== 0 || z !== 0) { offsets.push(3 * v); deltas.push(x, y, z); }
  }
  return { offsets: Uint32Array.from(offsets), deltas: Float32Array.from(deltas) };
}

const cache = new WeakMap(); // geometry → its sparse targets: worked out once, shared by every face on one download

/** Give `geometry` (drawn without morph attributes: a face rebuilt in a worker) the sparse targets worked out on the
 * page for its source. */
export function useSparseTargets(geometry, targets) { cache.set(geometry, targets); }

/** The sparse position and normal targets of a (glTF: relative) morphing geometry. */
export function sparseTargets(geometry) {
  if (!cache.has(geometry)) {
    if (!geometry.morphTargetsRelative) throw new Error("morph.js: morph targets must be relative (as glTF's are)");
    const normals = geometry.morphAttributes.normal ?? [];
    cache.set(geometry, geometry.morphAttributes.position.map((position, t) => ({
      position: sparse(position), normal: normals[t] ? sparse(normals[t]) : null,
    })));
  }
  return cache.get(geometry);
}

/** A geometry drawn without morph attributes, with its own position and normal buffers and the source's others. */
function plainGeometry(source) {
  const geometry = new THREE.BufferGeometry();
  geometry.name = source.name;
  geometry.setIndex(source.index);
  for (const [name, attribute] of Object.entries(source.attributes)) {
    const own = name === "position" || name === "normal";
    geometry.setAttribute(name, own ? attribute.clone().setUsage(THREE.DynamicDrawUsage) : attribute);
  }
  for (const { start, count, materialIndex } of source.groups) geometry.addGroup(start, count, materialIndex);
  geometry.boundingSphere = source.boundingSphere?.clone() ?? null;
  geometry.boundingBox = source.boundingBox?.clone() ?? null;
  return geometry;
}

function add(array, { offsets, deltas }, weight) {
  for (let k = 0, d = 0; k < offsets.length; k++, d += 3) {
    const o = offsets[k];
    array[o] += weight * deltas[d];
    array[o + 1] += weight * deltas[d + 1];
    array[o + 2] += weight * deltas[d + 2];
  }
}

/**
 * Moves `mesh`'s vertices by its morphTargetInfluences on the CPU. The mesh gets a geometry of its own without morph
 * attributes (its other buffers shared with the source); its influences and dictionary stay, so setting weights
 * works as with three.js's morphing, and `update()` before each draw applies them.
 */
export class CpuMorph {
  constructor(mesh) {
    const source = mesh.geometry;
    this.targets = sparseTargets(source);
    this.mesh = mesh;
    mesh.geometry = plainGeometry(source);
    this.position = mesh.geometry.attributes.position;
    this.normal = mesh.geometry.attributes.normal ?? null;
    this.basePosition = this.position.array.slice();
    this.baseNormal = this.normal?.array.slice() ?? null;
    // The weights the buffers hold (all zero: the base); doubles, as influences are, so equal weights compare equal.
    this.applied = new Float64Array(this.targets.length);
  }

  /** Apply the mesh's influences if any changed since the last call; true when the buffers were rewritten. */
  update() {
    const influences = this.mesh.morphTargetInfluences;
    let changed = false;
    for (let t = 0; t < this.targets.length && !changed; t++) changed = influences[t] !== this.applied[t];
    if (!changed) return false;
    this.applied.set(influences);
    const positions = this.position.array;
    const normals = this.normal?.array;
    positions.set(this.basePosition);
    normals?.set(this.baseNormal);
    this.targets.forEach((target, t) => {
      const weight = this.applied[t];
      if (weight === 0) return;
      add(positions, target.position, weight);
      if (normals && target.normal) add(normals, target.normal, weight);
    });
    this.position.needsUpdate = true;
    if (this.normal) this.normal.needsUpdate = true;
    return true;
  }

  /** Release the buffers of the mesh's own geometry. */
  dispose() { this.mesh.geometry.dispose(); }
}
