// Side-panel widgets: the HSV color picker, the env-map lat-long preview and the light sphere.
import { toneMap } from "./tonemap.js";

// ------------------------------------------------------------------ half floats
const HALF = new Float32Array(65536);
for (let h = 0; h < 65536; h++) {
  const s = h & 0x8000 ? -1 : 1, e = (h >> 10) & 0x1f, f = h & 0x3ff;
  HALF[h] = e === 0 ? s * Math.pow(2, -14) * (f / 1024) : e === 31 ? (f ? NaN : s * Infinity) : s * Math.pow(2, e - 15) * (1 + f / 1024);
}
export function halfToFloat(u16) {
  const out = new Float32Array(u16.length);
  for (let i = 0; i < u16.length; i++) out[i] = HALF[u16[i]];
  return out;
}

// ------------------------------------------------------------------ color
export function hsvToRgb(h, s, v) {
  const f = (n) => { const k = (n + h * 6) % 6; return v - v * s * Math.max(0, Math.min(k, 4 - k, 1)); };
  return [f(5), f(3), f(1)];
}
export function rgbToHsv(r, g, b) {
  const max = Math.max(r, g, b), min = Math.min(r, g, b), d = max - min;
  let h = 0;
  if (d > 0) {
    if (max === r) h = ((g - b) / d) % 6; else if (max === g) h = (b - r) / d + 2; else h = (r - g) / d + 4;
    h /= 6; if (h < 0) h += 1;
  }
  return [h, max === 0 ? 0 : d / max, max];
}
export function hexToRgb(hex) {
  const m = /^#?([0-9a-f]{6})$/i.exec(hex.trim());
  if (!m) return null;
  const n = parseInt(m[1], 16);
  return [(n >> 16 & 255) / 255, (n >> 8 & 255) / 255, (n & 255) / 255];
}
export function rgbToHex(rgb) {
  return "#" + rgb.map((v) => Math.round(Math.min(1, Math.max(0, v)) * 255).toString(16).padStart(2, "0")).join("");
}

/** HSV picker on two canvases; ``onchange(srgb, final)`` gets sRGB-encoded values in [0, 1]. */
export class ColorPicker {
  constructor(sv, hue, onchange) {
    this.sv = sv; this.hue = hue; this.onchange = onchange;
    this.h = 0.08; this.s = 0.76; this.v = 1.0;
    this._drawHue();
    this._draw();
    const drag = (el, fn) => {
      el.addEventListener("pointerdown", (e) => {
        el.setPointerCapture(e.pointerId); fn(e, false);
        const move = (ev) => fn(ev, false);
        const up = (ev) => { fn(ev, true); el.removeEventListener("pointermove", move); el.removeEventListener("pointerup", up); };
        el.addEventListener("pointermove", move); el.addEventListener("pointerup", up);
      });
    };
    drag(sv, (e, final) => {
      const r = sv.getBoundingClientRect();
      this.s = Math.min(1, Math.max(0, (e.clientX - r.left) / r.width));
      this.v = 1 - Math.min(1, Math.max(0, (e.clientY - r.top) / r.height));
      this._draw(); this.onchange(this.rgb, final);
    });
    drag(hue, (e, final) => {
      const r = hue.getBoundingClientRect();
      this.h = Math.min(0.999, Math.max(0, (e.clientY - r.top) / r.height));
      this._draw(); this.onchange(this.rgb, final);
    });
  }
  get rgb() { return hsvToRgb(this.h, this.s, this.v); }
  set(rgb) { [this.h, this.s, this.v] = rgbToHsv(...rgb); this._draw(); }
  _drawHue() {
    const c = this.hue.getContext("2d"), g = c.createLinearGradient(0, 0, 0, this.hue.height);
    for (let i = 0; i <= 6; i++) { const [r, gg, b] = hsvToRgb(i / 6 % 1, 1, 1); g.addColorStop(i / 6, rgbToHex([r, gg, b])); }
    c.fillStyle = g; c.fillRect(0, 0, this.hue.width, this.hue.height);
    this._hueImage = c.getImageData(0, 0, this.hue.width, this.hue.height);
  }
  _draw() {
    const c = this.sv.getContext("2d"), W = this.sv.width, H = this.sv.height;
    c.fillStyle = rgbToHex(hsvToRgb(this.h, 1, 1)); c.fillRect(0, 0, W, H);
    let g = c.createLinearGradient(0, 0, W, 0); g.addColorStop(0, "#fff"); g.addColorStop(1, "rgba(255,255,255,0)");
    c.fillStyle = g; c.fillRect(0, 0, W, H);
    g = c.createLinearGradient(0, 0, 0, H); g.addColorStop(0, "rgba(0,0,0,0)"); g.addColorStop(1, "#000");
    c.fillStyle = g; c.fillRect(0, 0, W, H);
    c.lineWidth = 2; c.strokeStyle = this.v > 0.5 && this.s < 0.5 ? "#222" : "#fff";
    c.beginPath(); c.arc(this.s * W, (1 - this.v) * H, 6, 0, 2 * Math.PI); c.stroke();
    const hc = this.hue.getContext("2d");
    hc.putImageData(this._hueImage, 0, 0);
    const y = this.h * this.hue.height;
    hc.fillStyle = "#fff"; hc.fillRect(0, y - 1.5, this.hue.width, 3);
    hc.strokeStyle = "#000"; hc.lineWidth = 1; hc.strokeRect(0.5, y - 2.5, this.hue.width - 1, 5);
  }
}

// ------------------------------------------------------------------ env map preview
/** Environment preview state: the Mitsuba lat-long image (H x W x 3 float32) and the lobes. */
export class EnvPreview {
  constructor(latlong, sphere) {
    this.latlong = latlong; this.sphere = sphere;
    this.h = 0; this.w = 0; this.img = null; this.lobes = null; this.nBase = 0;
    this.rot = null; // view-space preview rotation during a light-sphere drag (3x3 row-major, world)
    this._off = document.createElement("canvas");
  }

  set(h, w, img, lobes, nBase) { this.h = h; this.w = w; this.img = img; this.lobes = lobes; this.nBase = nBase; }

  /** Keep the current image for the light sphere while it is dragged (see ``rot``). */
  freeze() { this.frozen = { h: this.h, w: this.w, img: this.img }; }
  thaw() { this.frozen = null; this.rot = null; }

  /** Bilinear lookup of the lat-long image along world direction d (Mitsuba convention). */
  lookup(dx, dy, dz, out, src = this) {
    const H = src.h, W = src.w, img = src.img;
    let u = Math.atan2(dx, -dz) / (2 * Math.PI); u -= Math.floor(u);
    const v = Math.acos(Math.max(-1, Math.min(1, dy))) / Math.PI;
    const x = u * W - 0.5, y = v * (H - 1);
    const x0 = Math.floor(x), y0 = Math.min(H - 2, Math.floor(y)), fx = x - x0, fy = y - y0;
    const xa = (x0 + W) % W, xb = (x0 + 1) % W;
    for (let c = 0; c < 3; c++) {
      const a = img[(y0 * W + xa) * 3 + c], b = img[(y0 * W + xb) * 3 + c];
      const cc = img[((y0 + 1) * W + xa) * 3 + c], d = img[((y0 + 1) * W + xb) * 3 + c];
      out[c] = (a * (1 - fx) + b * fx) * (1 - fy) + (cc * (1 - fx) + d * fx) * fy;
    }
    return out;
  }

  drawLatLong(tm) {
    if (!this.img) return;
    const H = this.h, W = this.w, off = this._off;
    off.width = W; off.height = H;
    const ctx = off.getContext("2d"), id = ctx.createImageData(W, H), px = id.data, t = [0, 0, 0];
    for (let i = 0; i < H * W; i++) {
      toneMap(tm, this.img[3 * i], this.img[3 * i + 1], this.img[3 * i + 2], t);
      px[4 * i] = t[0] * 255; px[4 * i + 1] = t[1] * 255; px[4 * i + 2] = t[2] * 255; px[4 * i + 3] = 255;
    }
    ctx.putImageData(id, 0, 0);
    const c = this.latlong.getContext("2d"), CW = this.latlong.width, CH = this.latlong.height;
    c.imageSmoothingEnabled = true; c.imageSmoothingQuality = "high";
    c.drawImage(off, 0, 0, CW, CH);
    // the mask groups of an imported map (tinted, outlined; see /lighting/groups.png)
    if (this.overlay && this.showGroups !== false) c.drawImage(this.overlay, 0, 0, CW, CH);
    // horizon and the added (specular) lobes
    c.strokeStyle = "rgba(255,255,255,.18)"; c.lineWidth = 1;
    c.beginPath(); c.moveTo(0, CH / 2 + 0.5); c.lineTo(CW, CH / 2 + 0.5); c.stroke();
    if (this.lobes) {
      c.strokeStyle = "rgba(120,190,255,.9)";
      for (let j = this.nBase; j < this.lobes.length / 7; j++) {
        const [x, y, z] = [this.lobes[7 * j], this.lobes[7 * j + 1], this.lobes[7 * j + 2]];
        let u = Math.atan2(x, -z) / (2 * Math.PI); u -= Math.floor(u);
        const v = Math.acos(Math.max(-1, Math.min(1, y))) / Math.PI;
        c.beginPath(); c.arc(u * CW, v * CH, 4, 0, 2 * Math.PI); c.stroke();
      }
    }
  }

  /** The light sphere: the point with view-space normal n shows the radiance arriving from n. */
  drawSphere(tm, basis) {
    const cv = this.sphere, W = cv.width, H = cv.height, ctx = cv.getContext("2d");
    ctx.clearRect(0, 0, W, H);
    if (!this.img) return;
    const R = Math.min(W, H) / 2 - 3, cx = W / 2, cy = H / 2;
    const id = ctx.createImageData(W, H), px = id.data, t = [0, 0, 0], rgb = [0, 0, 0];
    const [r, u, b] = basis; // world vectors of view x, y, z
    const M = this.rot; // world rotation applied on top (preview while dragging)
    for (let y = 0; y < H; y++) {
      for (let x = 0; x < W; x++) {
        const nx = (x + 0.5 - cx) / R, ny = -(y + 0.5 - cy) / R, q = nx * nx + ny * ny;
        if (q > 1) continue;
        const nz = Math.sqrt(1 - q);
        let dx = r.x * nx + u.x * ny + b.x * nz, dy = r.y * nx + u.y * ny + b.y * nz, dz = r.z * nx + u.z * ny + b.z * nz;
        if (M) { // lookup at R^T d
          const ex = M[0] * dx + M[3] * dy + M[6] * dz, ey = M[1] * dx + M[4] * dy + M[7] * dz, ez = M[2] * dx + M[5] * dy + M[8] * dz;
          dx = ex; dy = ey; dz = ez;
        }
        this.lookup(dx, dy, dz, rgb, M && this.frozen ? this.frozen : this);
        toneMap(tm, rgb[0], rgb[1], rgb[2], t);
        const edge = Math.min(1, (1 - Math.sqrt(q)) * R); // antialiased rim
        const k = 4 * (y * W + x);
        px[k] = t[0] * 255; px[k + 1] = t[1] * 255; px[k + 2] = t[2] * 255; px[k + 3] = 255 * edge;
      }
    }
    ctx.putImageData(id, 0, 0);
    ctx.strokeStyle = "rgba(255,255,255,.22)"; ctx.lineWidth = 1;
    ctx.beginPath(); ctx.arc(cx, cy, R + 0.5, 0, 2 * Math.PI); ctx.stroke();
    // the world's horizon (+Y up) as seen on the sphere
    ctx.strokeStyle = "rgba(255,255,255,.16)"; ctx.beginPath();
    let first = true;
    for (let k = 0; k <= 96; k++) {
      const a = (k / 96) * 2 * Math.PI;
      const d = [Math.cos(a), 0, Math.sin(a)];
      const vx = r.x * d[0] + r.y * d[1] + r.z * d[2], vy = u.x * d[0] + u.y * d[1] + u.z * d[2], vz = b.x * d[0] + b.y * d[1] + b.z * d[2];
      if (vz < 0) { first = true; continue; }
      const X = cx + vx * R, Y = cy - vy * R;
      if (first) { ctx.moveTo(X, Y); first = false; } else ctx.lineTo(X, Y);
    }
    ctx.stroke();
  }
}
