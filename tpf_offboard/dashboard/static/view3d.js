// tpf dashboard: a small hand-written WebGL 3D view (no library, works offline).
// World frame ENU, z up, metres. Draws a ground grid, the path (line strip), trails (payload,
// vehicle, truth), the cable (vehicle -> payload), the vehicle (two arms, oriented by its
// roll/pitch/yaw) and the payload (a point). Drag to orbit, wheel to zoom, double-click to
// re-fit. Redraws only when something changed.
(function () {
"use strict";

const VS = `
attribute vec3 aPos;
uniform mat4 uMvp;
uniform float uPointPx;
void main() { gl_Position = uMvp * vec4(aPos, 1.0); gl_PointSize = uPointPx; }`;
const FS = `
precision mediump float;
uniform vec4 uColor;
uniform float uRound;
void main() {
  if (uRound > 0.5) { vec2 d = gl_PointCoord - vec2(0.5); if (dot(d, d) > 0.25) discard; }
  gl_FragColor = uColor;
}`;

function hexColor(hex, alpha) {
  const n = parseInt(hex.slice(1), 16);
  return [((n >> 16) & 255) / 255, ((n >> 8) & 255) / 255, (n & 255) / 255, alpha ?? 1];
}

// column-major 4x4 matrices, as WebGL takes them
function perspective(fovyRad, aspect, near, far) {
  const f = 1 / Math.tan(fovyRad / 2), nf = 1 / (near - far);
  return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
}
function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
function norm(a) { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function lookAt(eye, target, up) {
  const z = norm(sub(eye, target)), x = norm(cross(up, z)), y = cross(z, x);
  return [x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
          -dot(x, eye), -dot(y, eye), -dot(z, eye), 1];
}
function mul(a, b) {
  const o = new Array(16).fill(0);
  for (let c = 0; c < 4; c++)
    for (let r = 0; r < 4; r++)
      for (let k = 0; k < 4; k++) o[c * 4 + r] += a[k * 4 + r] * b[c * 4 + k];
  return o;
}
// body FLU -> world ENU rotation of ZYX roll, pitch, yaw, applied to v
function rotate(v, roll, pitch, yaw) {
  const [cr, sr, cp, sp, cy, sy] = [Math.cos(roll), Math.sin(roll), Math.cos(pitch),
    Math.sin(pitch), Math.cos(yaw), Math.sin(yaw)];
  const r = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
             [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
             [-sp, cp * sr, cp * cr]];
  return r.map((row) => row[0] * v[0] + row[1] * v[1] + row[2] * v[2]);
}

const ARM_M = 0.25;            // half span of the drawn arms [m]

class View3D {
  constructor(canvas, colors) {
    this.canvas = canvas;
    this.colors = colors;
    this.gl = canvas.getContext("webgl", { antialias: true, preserveDrawingBuffer: true });
    this.ok = !!this.gl;
    this.path = [];            // [[x, y, z], ...]
    this.trails = {};          // name -> {points: [[x,y,z]], color, max}
    this.now = null;           // {quad, load, euler}
    this.theta = -Math.PI / 3; // azimuth of the camera around z
    this.phi = Math.PI / 6;    // elevation
    this.dist = 5;
    this.target = [0, 0, 0];
    this.fitted = false;
    this.dirty = true;
    this.draws = 0;
    if (!this.ok) return;
    const gl = this.gl;
    const prog = gl.createProgram();
    for (const [type, src] of [[gl.VERTEX_SHADER, VS], [gl.FRAGMENT_SHADER, FS]]) {
      const s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      gl.attachShader(prog, s);
    }
    gl.linkProgram(prog);
    this.prog = prog;
    this.aPos = gl.getAttribLocation(prog, "aPos");
    this.uMvp = gl.getUniformLocation(prog, "uMvp");
    this.uColor = gl.getUniformLocation(prog, "uColor");
    this.uPointPx = gl.getUniformLocation(prog, "uPointPx");
    this.uRound = gl.getUniformLocation(prog, "uRound");
    this.buf = gl.createBuffer();
    this._mouse(canvas);
  }

  _mouse(canvas) {
    let drag = null;
    canvas.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; });
    window.addEventListener("mouseup", () => { drag = null; });
    window.addEventListener("mousemove", (e) => {
      if (!drag) return;
      this.theta -= (e.clientX - drag[0]) * 0.01;
      this.phi = Math.max(-1.5, Math.min(1.5, this.phi + (e.clientY - drag[1]) * 0.01));
      drag = [e.clientX, e.clientY];
      this.dirty = true;
    });
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.dist *= Math.exp(e.deltaY * 0.001);
      this.dirty = true;
    }, { passive: false });
    canvas.addEventListener("dblclick", () => { this.fitted = false; this.dirty = true; });
  }

  setPath(points) { this.path = points; this.fitted = false; this.dirty = true; }

  addTrail(name, points, color, max) {
    const t = this.trails[name] || (this.trails[name] = { points: [], color, max });
    t.points.push(...points);
    if (t.points.length > t.max) t.points.splice(0, t.points.length - t.max);
    this.dirty = true;
  }

  setNow(quad, load, euler) {
    if (!this.now) this.fitted = false;  // the first pose: fit the path and the vehicle
    this.now = { quad, load, euler };
    this.dirty = true;
  }

  _fit() {
    const pts = this.now ? [...this.path, this.now.quad, this.now.load] : this.path;
    if (!pts.length) return;
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (const p of pts) for (let i = 0; i < 3; i++) { lo[i] = Math.min(lo[i], p[i]); hi[i] = Math.max(hi[i], p[i]); }
    lo[2] = Math.min(lo[2], 0);
    this.target = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
    const size = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1);
    this.dist = 1.7 * size;
    this.bounds = [lo, hi];
    this.fitted = true;
  }

  _grid() {
    const [lo, hi] = this.bounds || [[-2, -2, 0], [2, 2, 0]];
    const span = Math.max(hi[0] - lo[0], hi[1] - lo[1], 1);
    const step = Math.pow(10, Math.floor(Math.log10(span / 2)));
    const x0 = Math.floor(lo[0] / step) * step - step, x1 = Math.ceil(hi[0] / step) * step + step;
    const y0 = Math.floor(lo[1] / step) * step - step, y1 = Math.ceil(hi[1] / step) * step + step;
    const out = [];
    for (let x = x0; x <= x1 + 1e-9; x += step) out.push([x, y0, 0], [x, y1, 0]);
    for (let y = y0; y <= y1 + 1e-9; y += step) out.push([x0, y, 0], [x1, y, 0]);
    return out;
  }

  _draw(mode, points, color, pointPx) {
    if (!points.length) return;
    const gl = this.gl;
    const data = new Float32Array(points.length * 3);
    points.forEach((p, i) => { data[3 * i] = p[0]; data[3 * i + 1] = p[1]; data[3 * i + 2] = p[2]; });
    gl.bindBuffer(gl.ARRAY_BUFFER, this.buf);
    gl.bufferData(gl.ARRAY_BUFFER, data, gl.DYNAMIC_DRAW);
    gl.vertexAttribPointer(this.aPos, 3, gl.FLOAT, false, 0, 0);
    gl.enableVertexAttribArray(this.aPos);
    gl.uniform4fv(this.uColor, color);
    gl.uniform1f(this.uPointPx, pointPx || 1);
    gl.uniform1f(this.uRound, mode === gl.POINTS ? 1 : 0);
    gl.drawArrays(mode, 0, points.length);
  }

  draw() {
    if (!this.ok || !this.dirty) return;
    this.dirty = false;
    const gl = this.gl, c = this.canvas;
    const w = c.clientWidth, h = c.clientHeight;
    const dpr = window.devicePixelRatio || 1;
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr);
      c.height = Math.round(h * dpr);
    }
    if (!this.fitted) this._fit();
    gl.viewport(0, 0, c.width, c.height);
    gl.clearColor(1, 1, 1, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    gl.enable(gl.BLEND);
    gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
    gl.useProgram(this.prog);
    const t = this.target;
    const eye = [t[0] + this.dist * Math.cos(this.phi) * Math.cos(this.theta),
                 t[1] + this.dist * Math.cos(this.phi) * Math.sin(this.theta),
                 t[2] + this.dist * Math.sin(this.phi)];
    const mvp = mul(perspective(0.8, Math.max(w, 1) / Math.max(h, 1), this.dist / 100,
                                this.dist * 100), lookAt(eye, t, [0, 0, 1]));
    gl.uniformMatrix4fv(this.uMvp, false, new Float32Array(mvp));
    const C = this.colors;
    this._draw(gl.LINES, this._grid(), hexColor("#cccccc"));
    const o = this.bounds ? this.bounds[0] : [0, 0, 0];
    const axis = Math.max(0.2, this.dist / 12);  // x east red, y north green, z up blue
    this._draw(gl.LINES, [[o[0], o[1], 0], [o[0] + axis, o[1], 0]], hexColor("#d62728"));
    this._draw(gl.LINES, [[o[0], o[1], 0], [o[0], o[1] + axis, 0]], hexColor("#2ca02c"));
    this._draw(gl.LINES, [[o[0], o[1], 0], [o[0], o[1], axis]], hexColor("#1f77b4"));
    this._draw(gl.LINE_STRIP, this.path, hexColor(C.path));
    for (const tr of Object.values(this.trails)) this._draw(gl.LINE_STRIP, tr.points, tr.color);
    const n = this.now;
    if (n) {
      this._draw(gl.LINES, [n.quad, n.load], hexColor(C.cable));
      const arms = [];
      for (const a of [Math.PI / 4, -Math.PI / 4]) {
        const d = rotate([ARM_M * Math.cos(a), ARM_M * Math.sin(a), 0], ...n.euler);
        arms.push(sub(n.quad, d), [n.quad[0] + d[0], n.quad[1] + d[1], n.quad[2] + d[2]]);
      }
      this._draw(gl.LINES, arms, hexColor(C.quad));
      this._draw(gl.POINTS, [n.quad], hexColor(C.quad), 7);
      this._draw(gl.POINTS, [n.load], hexColor(C.load), 12);
    }
    this.draws += 1;
  }
}

window.View3D = View3D;
window.hexColor = hexColor;
})();
