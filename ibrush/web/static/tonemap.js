// The tone map of ibrush/tonemap.py in JavaScript, for the 2-D previews (env map, light sphere,
// swatches) and the HDR readout. The 3-D view uses GLSL_TONEMAP (served from tonemap.py itself).
// Formulas: Reinhard global operator, Okabe et al. 2007 eqs. 15-17, then the sRGB curve.
import { GLSL_TONEMAP, LUMINANCE, MAX_DISPLAY, PAINT_MAX_DISPLAY } from "/gen/tonemap.js";

export { GLSL_TONEMAP };
const [WR, WG, WB] = LUMINANCE;

export function luminance(r, g, b) { return WR * r + WG * g + WB * b; }

export function srgbEncode(c) {
  c = Math.min(1, Math.max(0, c));
  return c <= 0.0031308 ? 12.92 * c : 1.055 * Math.pow(c, 1 / 2.4) - 0.055;
}

export function srgbDecode(e) {
  e = Math.min(1, Math.max(0, e));
  return e <= 0.04045 ? e / 12.92 : Math.pow((e + 0.055) / 1.055, 2.4);
}

/** HDR linear RGB -> sRGB-encoded display RGB in [0, 1] (same as ibrushToneMap in GLSL). */
export function toneMap(tm, r, g, b, out = [0, 0, 0]) {
  r = Math.max(r, 0); g = Math.max(g, 0); b = Math.max(b, 0);
  const lw = luminance(r, g, b);
  if (!(lw > 0)) { out[0] = out[1] = out[2] = 0; return out; }
  const lr = (tm.key / tm.log_average) * lw;
  const ld = lr / (1 + lr);
  const s = tm.saturation;
  out[0] = srgbEncode(ld * Math.pow(r / lw, s));
  out[1] = srgbEncode(ld * Math.pow(g / lw, s));
  out[2] = srgbEncode(ld * Math.pow(b / lw, s));
  return out;
}

/** sRGB-encoded display color in [0, 1] -> HDR linear RGB (tonemap.display_to_hdr_color). */
export function displayToHdr(tm, er, eg, eb, maxDisplay = MAX_DISPLAY) {
  const b = tm.saturation;
  const cd = [srgbDecode(er), srgbDecode(eg), srgbDecode(eb)];
  const s = cd.map((c) => Math.pow(Math.max(c, 0), 1 / b));
  const ls = luminance(s[0], s[1], s[2]);
  if (!(ls > 0)) return [0, 0, 0];
  let ld = Math.pow(ls, b);
  ld = Math.min(ld, maxDisplay);
  const lrel = ld / (1 - ld);
  const lw = lrel * tm.log_average / tm.key;
  return s.map((v) => lw * v / ls);
}

/** A picked colour at ``ev`` stops as the HDR a stroke asks for (tonemap.paint_color_to_hdr:
 * display luminance capped at PAINT_MAX_DISPLAY, so white is bounded). */
export function paintToHdr(tm, er, eg, eb, ev = 0) {
  return displayToHdr(tm, er, eg, eb, PAINT_MAX_DISPLAY).map((v) => v * Math.pow(2, ev));
}

/** The warning of tonemap.brightness_warning for a colour asked for where ``where`` shows
 * luminance ``now``: null within a factor of 10. */
export function brightnessWarning(hdr, now, where = "the model now") {
  const lt = luminance(hdr[0], hdr[1], hdr[2]);
  if (!(now > 0)) return null;
  const r = lt / now;
  const f = (x) => (x >= 100 ? Math.round(x).toLocaleString("en-US") : x.toPrecision(2));
  if (r >= 10) return `this color is ${f(r)}x as bright as ${where} (${Math.log2(r) >= 0 ? "+" : ""}${Math.log2(r).toFixed(1)} EV): the lighting will brighten by about that much`;
  if (r > 0 && r <= 0.1) return `this color is ${f(1 / r)}x darker than ${where} (${Math.log2(r).toFixed(1)} EV): the lighting will darken by about that much`;
  return null;
}

export function toCss(rgb) {
  const h = (v) => Math.round(Math.min(1, Math.max(0, v)) * 255).toString(16).padStart(2, "0");
  return `#${h(rgb[0])}${h(rgb[1])}${h(rgb[2])}`;
}
