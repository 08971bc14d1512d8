// Reads a binary glTF (GLB) file into flat arrays for the viewer: the first mesh's triangle
// primitives, merged, with POSITION, NORMAL (computed when absent), COLOR_0 and the
// daemon's `_PART` attribute (the part of each vertex) when present.

const COMPONENTS = { SCALAR: 1, VEC2: 2, VEC3: 3, VEC4: 4 };
const ARRAYS = {
  5120: Int8Array,
  5121: Uint8Array,
  5122: Int16Array,
  5123: Uint16Array,
  5125: Uint32Array,
  5126: Float32Array,
};

function fail(problem) {
  throw new Error(`GLB: ${problem}`);
}

function accessorData(gltf, bin, index) {
  const accessor = gltf.accessors?.[index] ?? fail(`no accessor ${index}`);
  const view = gltf.bufferViews?.[accessor.bufferView] ?? fail(`accessor ${index} has no buffer view`);
  const Kind = ARRAYS[accessor.componentType] ?? fail(`component type ${accessor.componentType}`);
  const width = COMPONENTS[accessor.type] ?? fail(`accessor type ${accessor.type}`);
  const size = Kind.BYTES_PER_ELEMENT;
  const start = (view.byteOffset ?? 0) + (accessor.byteOffset ?? 0);
  const stride = view.byteStride ?? width * size;
  const out = new Float64Array(accessor.count * width);
  const data = new DataView(bin.buffer, bin.byteOffset, bin.byteLength);
  const read = {
    5120: (o) => data.getInt8(o),
    5121: (o) => data.getUint8(o),
    5122: (o) => data.getInt16(o, true),
    5123: (o) => data.getUint16(o, true),
    5125: (o) => data.getUint32(o, true),
    5126: (o) => data.getFloat32(o, true),
  }[accessor.componentType];
  if (start + stride * (accessor.count - 1) + width * size > bin.byteLength) {
    fail(`accessor ${index} reads past the binary chunk`);
  }
  for (let i = 0; i < accessor.count; i++) {
    for (let c = 0; c < width; c++) out[i * width + c] = read(start + i * stride + c * size);
  }
  return out;
}

function vertexNormals(positions, indices) {
  const normals = new Float32Array(positions.length);
  for (let t = 0; t < indices.length; t += 3) {
    const [a, b, c] = [indices[t] * 3, indices[t + 1] * 3, indices[t + 2] * 3];
    const u = [0, 1, 2].map((k) => positions[b + k] - positions[a + k]);
    const v = [0, 1, 2].map((k) => positions[c + k] - positions[a + k]);
    const n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
    for (const vertex of [a, b, c]) for (let k = 0; k < 3; k++) normals[vertex + k] += n[k];
  }
  for (let i = 0; i < normals.length; i += 3) {
    const length = Math.hypot(normals[i], normals[i + 1], normals[i + 2]) || 1;
    for (let k = 0; k < 3; k++) normals[i + k] /= length;
  }
  return normals;
}

/** Parses GLB bytes into `{ positions, normals, colors, parts, indices }` (parts may be null). */
export function parseGlb(buffer) {
  const data = new DataView(buffer);
  if (buffer.byteLength < 20 || data.getUint32(0, true) !== 0x46546c67) fail('not a GLB file');
  let gltf = null;
  let bin = null;
  for (let at = 12; at + 8 <= buffer.byteLength; ) {
    const length = data.getUint32(at, true);
    const type = data.getUint32(at + 4, true);
    const chunk = new Uint8Array(buffer, at + 8, Math.min(length, buffer.byteLength - at - 8));
    if (type === 0x4e4f534a) gltf = JSON.parse(new TextDecoder().decode(chunk));
    else if (type === 0x004e4942) bin = chunk;
    at += 8 + length;
  }
  if (!gltf) fail('no JSON chunk');
  if (!bin) fail('no binary chunk');
  const primitives = (gltf.meshes?.[0]?.primitives ?? []).filter((p) => (p.mode ?? 4) === 4);
  if (!primitives.length) fail('no triangle mesh');
  const merged = { positions: [], normals: [], colors: [], parts: [], indices: [] };
  let base = 0;
  let hasParts = true;
  for (const p of primitives) {
    const a = p.attributes;
    if (a.POSITION === undefined) fail('a primitive has no POSITION');
    const positions = accessorData(gltf, bin, a.POSITION);
    const count = positions.length / 3;
    const indices = p.indices === undefined
      ? Array.from({ length: count }, (_, i) => i)
      : accessorData(gltf, bin, p.indices);
    const normals = a.NORMAL === undefined ? vertexNormals(positions, indices) : accessorData(gltf, bin, a.NORMAL);
    const colors = a.COLOR_0 === undefined ? null : accessorData(gltf, bin, a.COLOR_0);
    const width = colors ? colors.length / count : 0;
    hasParts &&= a._PART !== undefined;
    const parts = a._PART === undefined ? null : accessorData(gltf, bin, a._PART);
    for (let i = 0; i < count; i++) {
      for (let k = 0; k < 3; k++) {
        merged.positions.push(positions[i * 3 + k]);
        merged.normals.push(normals[i * 3 + k]);
        merged.colors.push(colors ? colors[i * width + k] : 0.72);
      }
      merged.parts.push(parts ? Math.round(parts[i]) : 0);
    }
    for (const index of indices) {
      if (index >= count) fail(`index ${index} past the ${count} vertices`);
      merged.indices.push(base + index);
    }
    base += count;
  }
  return {
    positions: new Float32Array(merged.positions),
    normals: new Float32Array(merged.normals),
    colors: new Float32Array(merged.colors),
    parts: hasParts ? new Float32Array(merged.parts) : null,
    indices: new Uint32Array(merged.indices),
  };
}
