// A loaded face (face.js's loadFace) taken apart into plain arrays a worker can be sent, and put together again there:
// per mesh its buffers, its sparse morph targets (morph.js), its material's settings and its place in the scene.
// three.js objects cannot cross to a worker, and the loader cannot run in one (its imports need the page's import
// map), so the page loads the file once and the worker draws from these parts.

import * as THREE from "./vendor/three/build/three.module.js";
import { phong } from "./face.js";
import { sparseTargets, useSparseTargets } from "./morph.js";

function plain(attribute) {
  const a = attribute.isInterleavedBufferAttribute ? attribute.clone() : attribute; // clone() de-interleaves
  return { array: a.array, itemSize: a.itemSize, normalized: a.normalized };
}

/** The parts of a loaded face: {info, meshes: [{name, matrix, renderOrder, attributes, index, groups, targets,
 * dictionary, influences, material}]} (typed arrays, structured-cloneable). */
export function partsOf(asset) {
  asset.template.updateMatrixWorld(true);
  const meshes = [];
  asset.template.traverse((node) => {
    if (!node.isMesh) return;
    const g = node.geometry;
    meshes.push({
      name: node.name, matrix: node.matrixWorld.toArray(), renderOrder: node.renderOrder,
      attributes: Object.fromEntries(Object.entries(g.attributes).map(([k, a]) => [k, plain(a)])),
      index: g.index ? plain(g.index) : null, groups: g.groups.map((x) => ({ ...x })),
      targets: g.morphAttributes.position ? sparseTargets(g) : null,
      dictionary: node.morphTargetDictionary ?? null, influences: node.morphTargetInfluences?.slice() ?? null,
      material: node.material.userData.settings,
    });
  });
  return { info: asset.info, meshes };
}

/** A face asset (as loadFace gives, without the loader's objects) from partsOf's parts. */
export function assetFromParts({ info, meshes }) {
  const template = new THREE.Group();
  const materials = new Map(); // settings (as JSON) -> one material, shared as on the page
  for (const m of meshes) {
    const geometry = new THREE.BufferGeometry();
    for (const [name, a] of Object.entries(m.attributes)) {
      geometry.setAttribute(name, new THREE.BufferAttribute(a.array, a.itemSize, a.normalized));
    }
    if (m.index) geometry.setIndex(new THREE.BufferAttribute(m.index.array, 1));
    for (const { start, count, materialIndex } of m.groups) geometry.addGroup(start, count, materialIndex);
    if (m.targets) useSparseTargets(geometry, m.targets);
    const key = JSON.stringify(m.material);
    if (!materials.has(key)) materials.set(key, phong(m.material));
    const mesh = new THREE.Mesh(geometry, materials.get(key));
    mesh.name = m.name;
    mesh.renderOrder = m.renderOrder;
    mesh.matrixAutoUpdate = false;
    mesh.matrix.fromArray(m.matrix);
    mesh.frustumCulled = false;
    if (m.dictionary) { mesh.morphTargetDictionary = m.dictionary; mesh.morphTargetInfluences = m.influences; }
    template.add(mesh);
  }
  return { info, template };
}
