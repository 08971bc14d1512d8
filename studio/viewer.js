// A small WebGL2 mesh viewer: one mesh, lit from the camera, coloured by its vertex colours or
// by part; drag to orbit, wheel to zoom, double-click to frame it again. For the editor it
// also picks parts (an off-screen pass that draws each part's index), highlights them, selects
// by box, and draws a move gizmo whose arrows can be dragged.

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

const PICK_VERTEX_SHADER = `#version 300 es
in vec3 position;
in float part;
uniform mat4 view;
uniform mat4 projection;
flat out int vPart;
void main() {
  vPart = int(part + 0.5);
  gl_Position = projection * view * vec4(position, 1.0);
}`;

const PICK_FRAGMENT_SHADER = `#version 300 es
precision mediump float;
flat in int vPart;
out vec4 outColor;
void main() {
  outColor = vec4(float(vPart + 1) / 255.0, 0.0, 0.0, 1.0);
}`;

const LINE_VERTEX_SHADER = `#version 300 es
in vec3 position;
in vec3 color;
uniform mat4 view;
uniform mat4 projection;
out vec3 vColor;
void main() {
  vColor = color;
  gl_Position = projection * view * vec4(position, 1.0);
}`;

const LINE_FRAGMENT_SHADER = `#version 300 es
precision mediump float;
in vec3 vColor;
out vec4 outColor;
void main() { outColor = vec4(vColor, 1.0); }`;

/** Colours of part indices: `geometry::part_color`'s palette (a test keeps them equal). */
export const PART_COLORS = [
  [0.90, 0.33, 0.24], [0.22, 0.56, 0.85], [0.38, 0.75, 0.33], [0.96, 0.73, 0.20],
  [0.61, 0.40, 0.80], [0.20, 0.75, 0.75], [0.93, 0.50, 0.70], [0.55, 0.55, 0.55],
  [0.70, 0.45, 0.25], [0.60, 0.80, 0.95], [0.75, 0.90, 0.45], [0.98, 0.60, 0.40],
  [0.40, 0.35, 0.65], [0.95, 0.85, 0.55], [0.30, 0.55, 0.40], [0.80, 0.25, 0.45],
];

/** The gizmo's axes: x red, y green, z blue. */
const AXES = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
const AXIS_COLORS = [[0.85, 0.15, 0.15], [0.15, 0.65, 0.15], [0.15, 0.35, 0.9]];

/** Pixels a pointer may move and still count as a click. */
const CLICK_SLOP = 4;

function compile(gl, type, source) {
  const shader = gl.createShader(type);
  gl.shaderSource(shader, source);
  gl.compileShader(shader);
  if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) {
    throw new Error(`viewer shader: ${gl.getShaderInfoLog(shader)}`);
  }
  return shader;
}

function program(gl, vertex, fragment) {
  const p = gl.createProgram();
  gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, vertex));
  gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, fragment));
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(`viewer program: ${gl.getProgramInfoLog(p)}`);
  return p;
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

/** `m * [x, y, z, 1]` for a column-major 4x4 matrix. */
function transformPoint(m, [x, y, z]) {
  return [0, 1, 2, 3].map((r) => m[r] * x + m[4 + r] * y + m[8 + r] * z + m[12 + r]);
}

function mix(a, b, t) {
  return a.map((v, k) => v + (b[k] - v) * t);
}

export class Viewer {
  /** Draws into `canvas`; throws when the browser has no WebGL2. */
  constructor(canvas) {
    this.canvas = canvas;
    const gl = canvas.getContext('webgl2', { antialias: true });
    if (!gl) throw new Error('this browser has no WebGL2');
    this.gl = gl;
    this.shaded = program(gl, VERTEX_SHADER, FRAGMENT_SHADER);
    this.picking = program(gl, PICK_VERTEX_SHADER, PICK_FRAGMENT_SHADER);
    this.lines = program(gl, LINE_VERTEX_SHADER, LINE_FRAGMENT_SHADER);
    this.vao = gl.createVertexArray();
    this.pickVao = gl.createVertexArray();
    this.lineVao = gl.createVertexArray();
    this.buffers = {};
    this.count = 0;
    this.yaw = 0.6;
    this.pitch = 0.35;
    this.distance = 2.6;
    this.center = [0, 0, 0];
    this.style = { selected: new Set(), follows: new Set(), hovered: -1 };
    this.gizmo = null;
    // What the editor listens to; the plain viewer leaves them empty.
    this.onClick = null;
    this.onHover = null;
    this.onBox = null;
    this.onGizmo = null;
    this.listen();
    this.resize = new ResizeObserver(() => this.draw());
    this.resize.observe(canvas);
  }

  /** The pointer's position in canvas pixels (CSS pixels, origin top left). */
  local(e) {
    const r = this.canvas.getBoundingClientRect();
    return [e.clientX - r.left, e.clientY - r.top];
  }

  listen() {
    let press = null;
    const box = document.createElement('div');
    box.className = 'select-box';
    box.hidden = true;
    this.canvas.parentElement?.append(box);
    this.canvas.addEventListener('pointerdown', (e) => {
      const at = this.local(e);
      const axis = this.onGizmo ? this.gizmoAxisAt(at) : -1;
      press = { at, last: at, axis, box: e.shiftKey && !!this.onBox && axis < 0, moved: false };
      this.canvas.setPointerCapture(e.pointerId);
    });
    this.canvas.addEventListener('pointermove', (e) => {
      const at = this.local(e);
      if (!press) {
        // One pick per frame at most, at the pointer's latest position.
        if (this.onHover && !this.hoverPending) {
          this.hoverPending = true;
          requestAnimationFrame(() => {
            this.hoverPending = false;
            this.onHover(this.pick(this.hoverAt));
          });
        }
        this.hoverAt = at;
        return;
      }
      press.moved ||= Math.hypot(at[0] - press.at[0], at[1] - press.at[1]) > CLICK_SLOP;
      if (!press.moved) return;
      if (press.axis >= 0) {
        this.onGizmo(press.axis, this.alongAxis(press.axis, press.at, at), false);
      } else if (press.box) {
        const [x0, y0] = [Math.min(press.at[0], at[0]), Math.min(press.at[1], at[1])];
        Object.assign(box.style, {
          left: `${this.canvas.offsetLeft + x0}px`,
          top: `${this.canvas.offsetTop + y0}px`,
          width: `${Math.abs(at[0] - press.at[0])}px`,
          height: `${Math.abs(at[1] - press.at[1])}px`,
        });
        box.hidden = false;
      } else {
        this.yaw -= (at[0] - press.last[0]) * 0.01;
        this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + (at[1] - press.last[1]) * 0.01));
        this.draw();
      }
      press.last = at;
    });
    this.canvas.addEventListener('pointerup', (e) => {
      if (!press) return;
      const at = this.local(e);
      if (!press.moved) {
        if (this.onClick) this.onClick(this.pick(at), e);
      } else if (press.axis >= 0) {
        this.onGizmo(press.axis, this.alongAxis(press.axis, press.at, at), true);
      } else if (press.box) {
        box.hidden = true;
        this.onBox(this.pickBox(press.at, at));
      }
      press = null;
    });
    this.canvas.addEventListener('wheel', (e) => {
      e.preventDefault();
      this.distance = Math.max(0.3, Math.min(20, this.distance * Math.exp(e.deltaY * 0.001)));
      this.draw();
    }, { passive: false });
    this.canvas.addEventListener('dblclick', () => this.frame());
  }

  /** Fills `vao`'s vertex buffers for `program`; `pass` (`shaded`, `pick`, `line`) keeps each pass's apart. */
  upload(pass, vao, program, attributes) {
    const gl = this.gl;
    gl.bindVertexArray(vao);
    for (const [name, data, size] of attributes) {
      const key = `${name}-${pass}`;
      const buffer = this.buffers[key] ?? (this.buffers[key] = gl.createBuffer());
      gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.DYNAMIC_DRAW);
      const location = gl.getAttribLocation(program, name);
      gl.enableVertexAttribArray(location);
      gl.vertexAttribPointer(location, size, gl.FLOAT, false, 0, 0);
    }
    if (vao !== this.lineVao) {
      this.buffers.index ??= gl.createBuffer();
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, this.buffers.index);
    }
    gl.bindVertexArray(null);
  }

  /**
   * Shows `mesh` (from `parseGlb`), coloured by part when `byPart` and it has parts. Keeps the
   * camera unless `frame`.
   */
  setMesh(mesh, { byPart = false, frame = true } = {}) {
    const gl = this.gl;
    this.mesh = mesh;
    this.byPart = byPart && !!mesh.parts;
    this.upload('shaded', this.vao, this.shaded, [
      ['position', mesh.positions, 3], ['normal', mesh.normals, 3], ['color', this.colors(), 3],
    ]);
    const parts = mesh.parts ?? new Float32Array(mesh.positions.length / 3).fill(-1);
    this.upload('pick', this.pickVao, this.picking, [['position', mesh.positions, 3], ['part', parts, 1]]);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, this.buffers.index);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, mesh.indices, gl.STATIC_DRAW);
    this.count = mesh.indices.length;
    this.canvas.dataset.triangles = String(this.count / 3);
    if (frame) this.frame();
    else this.draw();
  }

  /** Per-vertex colours: the mesh's own, or by part with the selection and hover shown. */
  colors() {
    const mesh = this.mesh;
    if (!this.byPart) return mesh.colors;
    const { selected, follows, hovered } = this.style;
    const any = selected.size > 0;
    const colors = new Float32Array(mesh.positions.length);
    for (let i = 0; i < mesh.parts.length; i++) {
      const p = mesh.parts[i];
      let c = PART_COLORS[p % PART_COLORS.length];
      if (selected.has(p)) c = mix(c, [1, 0.95, 0.4], 0.55);
      else if (follows.has(p)) c = mix(c, [1, 0.95, 0.4], 0.3);
      else if (any) c = mix(c, [0.8, 0.8, 0.8], 0.5);
      if (p === hovered) c = mix(c, [1, 1, 1], 0.35);
      colors.set(c, i * 3);
    }
    return colors;
  }

  /** Shows which parts are selected, which follow them (mirror twins) and which is hovered. */
  setStyle(style) {
    this.style = { ...this.style, ...style };
    if (!this.mesh || !this.byPart) return;
    const gl = this.gl;
    gl.bindBuffer(gl.ARRAY_BUFFER, this.buffers['color-shaded']);
    gl.bufferData(gl.ARRAY_BUFFER, this.colors(), gl.DYNAMIC_DRAW);
    this.draw();
  }

  /** Shows the move gizmo at `center` (world coordinates), or hides it with null. */
  setGizmo(center) {
    this.gizmo = center;
    this.draw();
  }

  gizmoLength() {
    return this.distance * 0.18;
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

  /** The canvas size in device pixels, matching the drawing buffer to it. */
  fit() {
    const ratio = window.devicePixelRatio || 1;
    const width = Math.max(1, Math.round(this.canvas.clientWidth * ratio));
    const height = Math.max(1, Math.round(this.canvas.clientHeight * ratio));
    if (this.canvas.width !== width || this.canvas.height !== height) {
      this.canvas.width = width;
      this.canvas.height = height;
    }
    return [width, height, ratio];
  }

  matrices(width, height) {
    return {
      view: this.viewMatrix(),
      projection: perspective(0.7, width / height, this.distance / 100, this.distance * 10),
    };
  }

  setMatrices(program, { view, projection }) {
    const gl = this.gl;
    gl.useProgram(program);
    gl.uniformMatrix4fv(gl.getUniformLocation(program, 'view'), false, view);
    gl.uniformMatrix4fv(gl.getUniformLocation(program, 'projection'), false, projection);
  }

  draw() {
    const gl = this.gl;
    const [width, height] = this.fit();
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.viewport(0, 0, width, height);
    gl.clearColor(0.96, 0.96, 0.94, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    if (!this.count) return;
    const m = this.matrices(width, height);
    gl.enable(gl.DEPTH_TEST);
    this.setMatrices(this.shaded, m);
    gl.bindVertexArray(this.vao);
    gl.drawElements(gl.TRIANGLES, this.count, gl.UNSIGNED_INT, 0);
    gl.bindVertexArray(null);
    if (this.gizmo) this.drawGizmo(m);
    this.canvas.dataset.drawn = String(Number(this.canvas.dataset.drawn ?? 0) + 1);
  }

  drawGizmo(m) {
    const gl = this.gl;
    const length = this.gizmoLength();
    const positions = [];
    const colors = [];
    AXES.forEach((axis, k) => {
      positions.push(...this.gizmo, ...this.gizmo.map((c, j) => c + axis[j] * length));
      colors.push(...AXIS_COLORS[k], ...AXIS_COLORS[k]);
    });
    this.upload('line', this.lineVao, this.lines, [
      ['position', new Float32Array(positions), 3], ['color', new Float32Array(colors), 3],
    ]);
    gl.disable(gl.DEPTH_TEST);
    this.setMatrices(this.lines, m);
    gl.bindVertexArray(this.lineVao);
    gl.lineWidth(2);
    gl.drawArrays(gl.LINES, 0, 6);
    gl.bindVertexArray(null);
    gl.enable(gl.DEPTH_TEST);
  }

  /** Renders part indices off screen and returns the pixels of the rectangle asked for. */
  pickPixels(x0, y0, x1, y1) {
    const gl = this.gl;
    const [width, height, ratio] = this.fit();
    if (!this.count || !this.mesh?.parts) return null;
    if (!this.pickTarget || this.pickTarget.width !== width || this.pickTarget.height !== height) {
      const texture = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, texture);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA8, width, height, 0, gl.RGBA, gl.UNSIGNED_BYTE, null);
      const depth = gl.createRenderbuffer();
      gl.bindRenderbuffer(gl.RENDERBUFFER, depth);
      gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH_COMPONENT24, width, height);
      const framebuffer = gl.createFramebuffer();
      gl.bindFramebuffer(gl.FRAMEBUFFER, framebuffer);
      gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, texture, 0);
      gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.RENDERBUFFER, depth);
      this.pickTarget = { framebuffer, width, height };
    }
    gl.bindFramebuffer(gl.FRAMEBUFFER, this.pickTarget.framebuffer);
    gl.viewport(0, 0, width, height);
    gl.clearColor(0, 0, 0, 0);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    this.setMatrices(this.picking, this.matrices(width, height));
    gl.bindVertexArray(this.pickVao);
    gl.drawElements(gl.TRIANGLES, this.count, gl.UNSIGNED_INT, 0);
    gl.bindVertexArray(null);
    const px = (v, size) => Math.max(0, Math.min(size - 1, Math.round(v * ratio)));
    const [left, right] = [px(Math.min(x0, x1), width), px(Math.max(x0, x1), width)];
    const [top, bottom] = [px(Math.min(y0, y1), height), px(Math.max(y0, y1), height)];
    const w = right - left + 1;
    const h = bottom - top + 1;
    const pixels = new Uint8Array(w * h * 4);
    gl.readPixels(left, height - 1 - bottom, w, h, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    return pixels;
  }

  /** The part under canvas point `[x, y]` (CSS pixels), or -1. */
  pick([x, y]) {
    const pixels = this.pickPixels(x, y, x, y);
    return pixels ? pixels[0] - 1 : -1;
  }

  /** The parts seen inside the rectangle between two canvas points. */
  pickBox([x0, y0], [x1, y1]) {
    const pixels = this.pickPixels(x0, y0, x1, y1);
    const parts = new Set();
    if (pixels) for (let i = 0; i < pixels.length; i += 4) if (pixels[i]) parts.add(pixels[i] - 1);
    return parts;
  }

  /** A world point on the canvas, in CSS pixels. */
  project(point) {
    const { view, projection } = this.matrices(this.canvas.width, this.canvas.height);
    const clip = transformPoint(projection, transformPoint(view, point).slice(0, 3));
    return [(clip[0] / clip[3] + 1) / 2 * this.canvas.clientWidth, (1 - clip[1] / clip[3]) / 2 * this.canvas.clientHeight];
  }

  /** The gizmo arrow within reach of canvas point `at`, or -1. */
  gizmoAxisAt(at) {
    if (!this.gizmo) return -1;
    const start = this.project(this.gizmo);
    let best = -1;
    let nearest = 10;
    AXES.forEach((axis, k) => {
      const end = this.project(this.gizmo.map((c, j) => c + axis[j] * this.gizmoLength()));
      const d = [end[0] - start[0], end[1] - start[1]];
      const t = Math.max(0, Math.min(1, ((at[0] - start[0]) * d[0] + (at[1] - start[1]) * d[1]) / (d[0] ** 2 + d[1] ** 2 || 1)));
      const gap = Math.hypot(at[0] - start[0] - t * d[0], at[1] - start[1] - t * d[1]);
      if (t > 0.15 && gap < nearest) {
        nearest = gap;
        best = k;
      }
    });
    return best;
  }

  /** How far, in world units along gizmo axis `k`, the pointer went from `from` to `to`. */
  alongAxis(k, from, to) {
    const start = this.project(this.gizmo);
    const end = this.project(this.gizmo.map((c, j) => c + AXES[k][j] * this.gizmoLength()));
    const d = [end[0] - start[0], end[1] - start[1]];
    const squared = d[0] ** 2 + d[1] ** 2;
    if (squared < 1) return 0;
    return (((to[0] - from[0]) * d[0] + (to[1] - from[1]) * d[1]) / squared) * this.gizmoLength();
  }

  dispose() {
    this.resize.disconnect();
    this.gl.getExtension('WEBGL_lose_context')?.loseContext();
  }
}
