// A small WebGL2 mesh viewer: one mesh, lit from the camera, coloured by its vertex colours or
// by part; drag to orbit, wheel to zoom, double-click to frame it again.

const VERTEX_SHADER = `#version 300 es
in vec3 position;
in vec3 normal;
in vec3 color;
uniform mat4 view;
uniform mat4 projection;
out vec3 vNormal;
out vec3 vColor;
void main() {
  vNormal = mat3(view) * normal;
  vColor = color;
  gl_Position = projection * view * vec4(position, 1.0);
}`;

const FRAGMENT_SHADER = `#version 300 es
precision mediump float;
in vec3 vNormal;
in vec3 vColor;
out vec4 outColor;
void main() {
  vec3 n = normalize(vNormal);
  // Two-sided: a face seen from behind is lit as if it faced the camera.
  float light = 0.35 + 0.65 * abs(n.z);
  outColor = vec4(vColor * light, 1.0);
}`;

/** Colours of part indices: `geometry::part_color`'s palette (a test keeps them equal). */
export const PART_COLORS = [
  [0.90, 0.33, 0.24], [0.22, 0.56, 0.85], [0.38, 0.75, 0.33], [0.96, 0.73, 0.20],
  [0.61, 0.40, 0.80], [0.20, 0.75, 0.75], [0.93, 0.50, 0.70], [0.55, 0.55, 0.55],
  [0.70, 0.45, 0.25], [0.60, 0.80, 0.95], [0.75, 0.90, 0.45], [0.98, 0.60, 0.40],
  [0.40, 0.35, 0.65], [0.95, 0.85, 0.55], [0.30, 0.55, 0.40], [0.80, 0.25, 0.45],
];

function compile(gl, type, source) {
  const shader = gl.createShader(type);
  gl.shaderSource(shader, source);
  gl.compileShader(shader);
  if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) {
    throw new Error(`viewer shader: ${gl.getShaderInfoLog(shader)}`);
  }
  return shader;
}

function perspective(fovY, aspect, near, far) {
  const f = 1 / Math.tan(fovY / 2);
  const out = new Float32Array(16);
  out[0] = f / aspect;
  out[5] = f;
  out[10] = (far + near) / (near - far);
  out[11] = -1;
  out[14] = (2 * far * near) / (near - far);
  return out;
}

export class Viewer {
  /** Draws into `canvas`; throws when the browser has no WebGL2. */
  constructor(canvas) {
    this.canvas = canvas;
    const gl = canvas.getContext('webgl2', { antialias: true });
    if (!gl) throw new Error('this browser has no WebGL2');
    this.gl = gl;
    const program = gl.createProgram();
    gl.attachShader(program, compile(gl, gl.VERTEX_SHADER, VERTEX_SHADER));
    gl.attachShader(program, compile(gl, gl.FRAGMENT_SHADER, FRAGMENT_SHADER));
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) {
      throw new Error(`viewer program: ${gl.getProgramInfoLog(program)}`);
    }
    this.program = program;
    this.vao = gl.createVertexArray();
    this.buffers = {};
    this.count = 0;
    this.yaw = 0.6;
    this.pitch = 0.35;
    this.distance = 2.6;
    this.center = [0, 0, 0];
    this.listen();
    this.resize = new ResizeObserver(() => this.draw());
    this.resize.observe(canvas);
  }

  listen() {
    let drag = null;
    this.canvas.addEventListener('pointerdown', (e) => {
      drag = { x: e.clientX, y: e.clientY };
      this.canvas.setPointerCapture(e.pointerId);
    });
    this.canvas.addEventListener('pointermove', (e) => {
      if (!drag) return;
      this.yaw -= (e.clientX - drag.x) * 0.01;
      this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + (e.clientY - drag.y) * 0.01));
      drag = { x: e.clientX, y: e.clientY };
      this.draw();
    });
    this.canvas.addEventListener('pointerup', () => { drag = null; });
    this.canvas.addEventListener('wheel', (e) => {
      e.preventDefault();
      this.distance = Math.max(0.3, Math.min(20, this.distance * Math.exp(e.deltaY * 0.001)));
      this.draw();
    }, { passive: false });
    this.canvas.addEventListener('dblclick', () => this.frame());
  }

  /** Shows `mesh` (from `parseGlb`), coloured by part when `byPart` and it has parts. */
  setMesh(mesh, { byPart = false } = {}) {
    const gl = this.gl;
    this.mesh = mesh;
    let colors = mesh.colors;
    if (byPart && mesh.parts) {
      colors = new Float32Array(mesh.positions.length);
      mesh.parts.forEach((p, i) => colors.set(PART_COLORS[p % PART_COLORS.length], i * 3));
    }
    gl.bindVertexArray(this.vao);
    for (const [name, data] of [['position', mesh.positions], ['normal', mesh.normals], ['color', colors]]) {
      const buffer = this.buffers[name] ?? (this.buffers[name] = gl.createBuffer());
      gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      const location = gl.getAttribLocation(this.program, name);
      gl.enableVertexAttribArray(location);
      gl.vertexAttribPointer(location, 3, gl.FLOAT, false, 0, 0);
    }
    this.buffers.index ??= gl.createBuffer();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, this.buffers.index);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, mesh.indices, gl.STATIC_DRAW);
    gl.bindVertexArray(null);
    this.count = mesh.indices.length;
    this.canvas.dataset.triangles = String(this.count / 3);
    this.frame();
  }

  /** Points the camera at the mesh's bounding box. */
  frame() {
    const p = this.mesh?.positions;
    if (!p?.length) return;
    const lo = [Infinity, Infinity, Infinity];
    const hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < p.length; i += 3) {
      for (let k = 0; k < 3; k++) {
        lo[k] = Math.min(lo[k], p[i + k]);
        hi[k] = Math.max(hi[k], p[i + k]);
      }
    }
    this.center = lo.map((l, k) => (l + hi[k]) / 2);
    this.distance = 1.5 * Math.max(1e-3, Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]));
    this.draw();
  }

  viewMatrix() {
    const [cy, sy, cp, sp] = [Math.cos(this.yaw), Math.sin(this.yaw), Math.cos(this.pitch), Math.sin(this.pitch)];
    const eye = [sy * cp, sp, cy * cp].map((v, k) => this.center[k] + v * this.distance);
    const f = this.center.map((c, k) => c - eye[k]);
    const fl = Math.hypot(...f);
    const forward = f.map((v) => v / fl);
    // side = forward x up, with up = +y
    const side = [-forward[2], 0, forward[0]];
    const sl = Math.hypot(...side) || 1;
    side.forEach((v, k) => { side[k] = v / sl; });
    const up = [
      side[1] * forward[2] - side[2] * forward[1],
      side[2] * forward[0] - side[0] * forward[2],
      side[0] * forward[1] - side[1] * forward[0],
    ];
    const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    return new Float32Array([
      side[0], up[0], -forward[0], 0,
      side[1], up[1], -forward[1], 0,
      side[2], up[2], -forward[2], 0,
      -dot(side, eye), -dot(up, eye), dot(forward, eye), 1,
    ]);
  }

  draw() {
    const gl = this.gl;
    const ratio = window.devicePixelRatio || 1;
    const width = Math.max(1, Math.round(this.canvas.clientWidth * ratio));
    const height = Math.max(1, Math.round(this.canvas.clientHeight * ratio));
    if (this.canvas.width !== width || this.canvas.height !== height) {
      this.canvas.width = width;
      this.canvas.height = height;
    }
    gl.viewport(0, 0, width, height);
    gl.clearColor(0.96, 0.96, 0.94, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    if (!this.count) return;
    gl.enable(gl.DEPTH_TEST);
    gl.useProgram(this.program);
    const view = this.viewMatrix();
    const projection = perspective(0.7, width / height, this.distance / 100, this.distance * 10);
    gl.uniformMatrix4fv(gl.getUniformLocation(this.program, 'view'), false, view);
    gl.uniformMatrix4fv(gl.getUniformLocation(this.program, 'projection'), false, projection);
    gl.bindVertexArray(this.vao);
    gl.drawElements(gl.TRIANGLES, this.count, gl.UNSIGNED_INT, 0);
    gl.bindVertexArray(null);
    this.canvas.dataset.drawn = String(Number(this.canvas.dataset.drawn ?? 0) + 1);
  }

  dispose() {
    this.resize.disconnect();
    this.gl.getExtension('WEBGL_lose_context')?.loseContext();
  }
}
