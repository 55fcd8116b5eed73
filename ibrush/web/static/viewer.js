// The 3-D view: the mesh with per-vertex HDR radiance, tone-mapped in the fragment shader
// (GLSL_TONEMAP from ibrush/tonemap.py), orbit / pan / zoom, ray casting for the tools,
// stroke overlays and the environment backdrop.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { Line2 } from "three/addons/lines/Line2.js";
import { LineGeometry } from "three/addons/lines/LineGeometry.js";
import { LineMaterial } from "three/addons/lines/LineMaterial.js";
import { acceleratedRaycast, computeBoundsTree } from "three-mesh-bvh";
import { GLSL_TONEMAP, toCss, toneMap } from "./tonemap.js";

THREE.BufferGeometry.prototype.computeBoundsTree = computeBoundsTree;

// Per-vertex HDR radiance, plus up to MAX_SUNS shadow-mapped suns (docs/sharp-lights.md): the server
// streams each sun's unshadowed radiance U_k and its per-vertex shadowed radiance I_k (already inside
// "radiance"), and the fragment draws radiance - sum I_k + sum U_k v_k with each v_k from a depth map
// rendered along that sun (filtered over its penumbra, sunVisibility), so the cast shadows are as
// crisp as the pixels, not as the mesh. U_k itself is shaded at the pixel, like a renderer's light:
// the sun's power times the part's BRDF at the pixel's interpolated normal and view times the cosine
// (sunShade). The maps are tiles of one depth atlas (SHADOW_ATLAS: 2 x 2 tiles for up to 4 suns, 4 x 4
// for more). Only the first MAX_VERTEX_SUNS have a per-vertex U attribute: on a part whose BRDF the page
// was not sent (mesh payload) those take the interpolated U_k and the others stay per vertex (sunIx:
// the sum of their I_k, kept in the radiance there).
const VERTEX = /* glsl */ `
attribute vec3 radiance;
attribute float part;
attribute vec3 sunI;
attribute vec3 sunIx;
attribute vec3 sunU0;
attribute vec3 sunU1;
attribute vec3 sunU2;
attribute vec3 sunU3;
varying vec3 vRadiance;
varying vec3 vSunI;
varying vec3 vSunIx;
varying vec3 vSunU[4];
varying vec3 vWorld;
varying vec3 vNormal;
flat varying int vPart;
void main() {
  vRadiance = radiance;
  vPart = int(part + 0.5);
  vNormal = mat3(modelMatrix) * normal;
  vSunI = sunI;
  vSunIx = sunIx;
  vSunU[0] = sunU0; vSunU[1] = sunU1; vSunU[2] = sunU2; vSunU[3] = sunU3;
  vec4 w = modelMatrix * vec4(position, 1.0);
  vWorld = w.xyz;
  gl_Position = projectionMatrix * viewMatrix * w;
}`;

// The fragment's sum over the first 4 suns, written out (constant indices, as before there were more), then
// a loop over the others that ends at uSunCount: written out, all 16 slots made every draw about 5 x as slow
// in SwiftShader whatever the suns' number (their masked code runs); a loop over all 16 made each sun
// cost about 90 ms per frame on the statue at 962 x 752 (the uniform arrays indexed by its counter)
const SUN_TERMS = Array.from({ length: 4 }, (_, k) => `
    if (${k} < ns) {
      vec3 U = sunShade(${k}, p, centred, n, ng, wo, vSunU[${k}]);
      if (dot(U, vec3(1.0)) > 0.0) {   // facing away: no light, no tap
        float v;
        if (uVisMode == 2) v = V${k >> 2}.${"xyzw"[k & 3]}; else v = sunVisibility(${k}, wdx, wdy);
        S += U * v;
      }
    }`).join("");

const FRAGMENT = /* glsl */ `
uniform float uKey;
uniform float uLogAvg;
uniform float uSat;
uniform int uSunCount;
uniform sampler2D uShadowAtlas;
uniform mat4 uShadowMatrix[16];
uniform vec3 uShadowTile[16];
uniform float uSunTan[16];
uniform vec3 uSunDir[16];
uniform vec3 uSunCosR[16];
uniform vec3 uSunCosG[16];
uniform vec3 uSunCosB[16];
uniform sampler2D uParts;
uniform highp sampler3D uBrdf;
uniform vec4 uBrdfShape;
uniform float uShadowBias;
uniform float uShadowTexelWorld;
uniform float uShadowSpan;
uniform float uShadowDepthRange;
uniform int uLinear;
uniform int uVisMode;
uniform int uVisGroup;
uniform sampler2D uVis0;
uniform sampler2D uVis1;
uniform sampler2D uVis2;
uniform sampler2D uVis3;
varying vec3 vRadiance;
varying vec3 vSunI;
varying vec3 vSunIx;
varying vec3 vSunU[4];
varying vec3 vWorld;
varying vec3 vNormal;
flat varying int vPart;
${GLSL_TONEMAP}
// A tabulated BRDF (cosine excluded, 1/sr) at local unit directions around the normal n: the server's
// own table (ibrush.materials.brdftable: Rusinkiewicz theta_h, theta_d, phi_d folded into [0, pi);
// theta_h on the square-root axis), trilinear like its lookup, clamped at the edges. uBrdf stacks the
// tables along theta_h (uBrdfShape: n_phi_d, n_theta_d, n_theta_h, tables); slot: this part's table;
// centred: 1 for cell-centred samples, 0 grid-aligned (MERL).
vec3 tableBrdf(float slot, float centred, vec3 n, vec3 wo, vec3 wi) {
  const float PI = 3.14159265359;
  vec3 h = normalize(wi + wo);
  float ct = dot(h, n);
  vec3 hp = h - ct * n;
  float st = length(hp);
  vec3 e1 = st > 1e-6 ? hp / st : normalize(cross(n, abs(n.x) < 0.9 ? vec3(1.0, 0.0, 0.0) : vec3(0.0, 1.0, 0.0)));
  float phi = atan(dot(wi, cross(n, e1)), dot(wi, ct * e1 - st * n));
  if (phi < 0.0) phi += PI;
  if (phi >= PI) phi -= PI;
  vec3 u = vec3(clamp(phi / PI, 0.0, 1.0), clamp(acos(clamp(dot(wi, h), -1.0, 1.0)) * 2.0 / PI, 0.0, 1.0),
                sqrt(clamp(atan(st, ct) * 2.0 / PI, 0.0, 1.0)));
  if (centred < 0.5) u += 0.5 / uBrdfShape.xyz;
  float zh = clamp(u.z * uBrdfShape.z, 0.5, uBrdfShape.z - 0.5);   // within this table's slab
  return texture(uBrdf, vec3(u.xy, (slot * uBrdfShape.z + zh) / (uBrdfShape.z * uBrdfShape.w))).rgb;
}
// Sun k's unshadowed radiance at this pixel: the part's BRDF toward the sun's direction l x, per channel,
// max(0, n . c) with c that channel's cosine vector (int L w dw over the light: its power x l for a small
// sun; for a spread part exact Lambertian irradiance whatever its colour varies with), at the
// interpolated normal n (0 where n faces away from the sun or the eye, as Mitsuba's BSDFs, and where
// the triangle itself, ng, faces away from the sun: a renderer's shadow ray from there enters the mesh,
// the dark band along a smooth-shaded rim's terminator); vU, the interpolated per-vertex U, for a part
// the page has no BRDF of (slot -2)
vec3 sunShade(int k, vec4 p, float centred, vec3 n, vec3 ng, vec3 wo, vec3 vU) {
  if (p.a < -1.5) return vU;
  vec3 wi = uSunDir[k];
  float ci = dot(n, wi);
  if (ci <= 0.0 || dot(n, wo) <= 0.0 || dot(ng, wi) <= 0.0) return vec3(0.0);
  vec3 f = p.a < -0.5 ? p.rgb : tableBrdf(p.a, centred, n, wo, wi);
  return f * max(vec3(dot(n, uSunCosR[k]), dot(n, uSunCosG[k]), dot(n, uSunCosB[k])), 0.0);
}
// 16 points of a Poisson disc in the unit disc (blocker search and filter)
const vec2 DISC[16] = vec2[16](
  vec2(-0.942, -0.399), vec2(0.946, -0.769), vec2(0.975, 0.756), vec2(-0.242, 0.997),
  vec2(-0.916, 0.458), vec2(-0.815, -0.879), vec2(-0.383, 0.277), vec2(0.345, 0.294),
  vec2(0.443, -0.975), vec2(0.537, -0.474), vec2(-0.265, -0.419), vec2(0.792, 0.191),
  vec2(-0.094, -0.929), vec2(-0.814, 0.914), vec2(0.200, 0.786), vec2(0.144, -0.141));
// the filter's scale: those points' mean squared radius is 0.854, a uniform unit disc's 0.5, so scaled by
// sqrt(0.5 / 0.854) they filter with a disc light's second moment
const float DISC_SCALE = 0.765;
// A sun's visibility at this fragment, like a renderer's: each tap's depth is compared with the
// receiver's own plane at that tap (receiver-plane depth bias: the triangle's depth gradient in the
// map, from the world position's screen derivatives wdx, wdy, so a lit plane never shadows itself
// however wide the footprint or grazing the light: no acne) plus one texel of that slope and a
// constant; and a filter sized to the light's angular radius: the nearest of the blockers found
// within the widest possible penumbra gives the occluder-receiver distance d, and the depth test is
// averaged over a disc of radius d tan(radius) (a disc light's penumbra). The nearest, not the mean
// (PCSS's): where a near blocker (a pedestal) and far ones (the figure above it) are both found, the mean
// blurs the near one's umbra; on the multi-scale statue's cast shadow (parts of 3-5 degrees) the mean
// was 7.1 % from Mitsuba, the nearest 3.0 % (validation.page_mitsuba, 256 spp).
// One depth tap of sun k's map at uv (within its tile: clamped half a texel inside, so a wide filter
// near the tile's edge never reads a neighbour's map).
float shadowTap(vec3 tile, float texel, vec2 uv) {
  return texture2D(uShadowAtlas, tile.xy + clamp(uv, 0.5 * texel, 1.0 - 0.5 * texel) * tile.z).r;
}
float sunVisibility(int k, vec3 wdx, vec3 wdy) {
  mat4 M = uShadowMatrix[k];
  float tanR = uSunTan[k];
  vec3 tile = uShadowTile[k];
  vec4 p = M * vec4(vWorld, 1.0);
  vec3 c = p.xyz / p.w * 0.5 + 0.5;
  if (c.x < 0.0 || c.x > 1.0 || c.y < 0.0 || c.y > 1.0 || c.z > 1.0) return 1.0;
  // the receiver plane's depth slope in the map (orthographic: linear in the world position)
  vec3 cx = (M * vec4(wdx, 0.0)).xyz * 0.5, cy = (M * vec4(wdy, 0.0)).xyz * 0.5;
  float det = cx.x * cy.y - cx.y * cy.x;
  vec2 dz = abs(det) > 1e-14 ? vec2(cy.y * cx.z - cx.y * cy.z, cx.x * cy.z - cy.x * cx.z) / det : vec2(0.0);
  float texel = uShadowTexelWorld / uShadowSpan;                 // one map texel (uv units)
  float lim = 20.0 * uShadowSpan / uShadowDepthRange;            // a plane at most ~87 deg from the light
  dz = clamp(dz, -lim, lim);
  float bias = uShadowBias + 1.5 * texel * (abs(dz.x) + abs(dz.y));
  float zr = c.z * uShadowDepthRange;                       // receiver depth along the sun (world units)
  // blockers: within the penumbra of an occluder at the sun-side end of the map
  float search = max(zr * tanR, 1.5 * uShadowTexelWorld) / uShadowSpan;
  // the centre and the first 4 taps (one per quadrant) first: all clear is fully lit, the common case,
  // at 5 taps (a blocker narrower than the gaps between them, off the centre, is missed there)
  float cnt = 0.0, mn = 1e9;
  float d0 = shadowTap(tile, texel, c.xy);
  if (d0 < min(c.z - bias, 1.0)) { cnt += 1.0; mn = min(mn, c.z - d0); }
  for (int i = 0; i < 4; i++) {
    vec2 o = DISC[i] * search;
    float zt = c.z + dot(dz, o);
    float d = shadowTap(tile, texel, c.xy + o);
    if (d < min(zt - bias, 1.0)) { cnt += 1.0; mn = min(mn, zt - d); }   // nothing drawn there (1): no blocker
  }
  if (cnt == 0.0) return 1.0;
  for (int i = 4; i < 16; i++) {
    vec2 o = DISC[i] * search;
    float zt = c.z + dot(dz, o);
    float d = shadowTap(tile, texel, c.xy + o);
    if (d < min(zt - bias, 1.0)) { cnt += 1.0; mn = min(mn, zt - d); }   // nothing drawn there (1): no blocker
  }
  float dist = mn * uShadowDepthRange;                       // the nearest occluder-receiver distance (world)
  float w = max(dist * tanR, uShadowTexelWorld) / uShadowSpan;   // filter radius (uv units)
  float lit = 0.0;
  for (int i = 0; i < 16; i++) {
    vec2 o = DISC[i] * (w * DISC_SCALE);
    float d = shadowTap(tile, texel, c.xy + o);
    lit += (d >= min(c.z + dot(dz, o) - bias, 1.0)) ? 1.0 : 0.0;
  }
  return lit / 16.0;
}
void main() {
  vec3 L = vRadiance;
  if (uSunCount > 0) {
    vec3 wdx = dFdx(vWorld), wdy = dFdy(vWorld);   // here, in uniform control flow
    vec4 p = texelFetch(uParts, ivec2(vPart, 0), 0);
    float centred = texelFetch(uParts, ivec2(vPart, 1), 0).r;
    vec3 n = normalize(vNormal), wo = normalize(cameraPosition - vWorld);
    vec3 ng = normalize(cross(wdx, wdy));   // the triangle's normal, toward the eye (front faces only drawn)
    if (dot(ng, wo) < 0.0) ng = -ng;
    // the suns this fragment shades: all of them where its part's BRDF is known, else the first 4 (their
    // interpolated U; the others stay per vertex: vSunIx is kept)
    bool table = p.a > -1.5;
    int ns = table ? uSunCount : min(uSunCount, 4);
    // the suns' visibility: read back from the visibility pass (uVisMode 2: one tap per 4 suns, what a
    // lighting change that keeps the suns where they are costs), or from the maps here: where the sun
    // lights the fragment (uVisMode 0; U = 0, facing away, costs no tap) or, in the visibility pass
    // (uVisMode 1, written out: suns 4 uVisGroup to 4 uVisGroup + 3), wherever the geometry lets it in,
    // whatever its power
    if (uVisMode == 1) {
      vec4 W = vec4(0.0);
      for (int j = 0; j < 4; j++) {
        int k = 4 * uVisGroup + j;
        float ci = dot(n, uSunDir[k]);
        if (k < ns && (p.a < -1.5 || (ci > 0.0 && dot(n, wo) > 0.0 && dot(ng, uSunDir[k]) > 0.0)))
          W[j] = sunVisibility(k, wdx, wdy);
      }
      gl_FragColor = W;
      return;
    }
    vec4 V0 = vec4(0.0), V1 = vec4(0.0), V2 = vec4(0.0), V3 = vec4(0.0);
    if (uVisMode == 2) {
      ivec2 fc = ivec2(gl_FragCoord.xy);
      V0 = texelFetch(uVis0, fc, 0);
      if (ns > 4) V1 = texelFetch(uVis1, fc, 0);
      if (ns > 8) V2 = texelFetch(uVis2, fc, 0);
      if (ns > 12) V3 = texelFetch(uVis3, fc, 0);
    }
    vec3 S = -vSunI - (table ? vSunIx : vec3(0.0));
${SUN_TERMS}
    for (int k = 4; k < 16; k++) {
      if (k >= ns) break;
      vec3 U = sunShade(k, p, centred, n, ng, wo, vec3(0.0));
      if (dot(U, vec3(1.0)) <= 0.0) continue;   // facing away: no light, no tap
      float v;
      if (uVisMode == 2) {
        vec4 Vg = k < 8 ? V1 : k < 12 ? V2 : V3;
        v = Vg[k % 4];
      } else {
        v = sunVisibility(k, wdx, wdy);
      }
      S += U * v;
    }
    L = max(L + S, 0.0);
  }
  // the linear frame (readLinear: a float target, before the tone map) or the displayed one
  gl_FragColor = uLinear == 1 ? vec4(L, 1.0) : vec4(ibrushToneMap(L, uKey, uLogAvg, uSat), 1.0);
}`;

/** At most this many shadow-mapped suns: the atlas's tiles (the server sends at most web.state.SHADOW_MAP_MAX_LIGHTS,
 * 6, which keeps a lighting change within 2x of the per-vertex draw in software GL); the first MAX_VERTEX_SUNS
 * have a per-vertex U attribute (the fallback where a part's BRDF is unknown). */
const MAX_SUNS = 16;
const MAX_VERTEX_SUNS = 4;
/** The shadow-map atlas's size (texels per side: 2 x 2 tiles of 2048^2 for up to 4 suns, 4 x 4 of 1024^2
 * for more) and the constant part of the depth bias (in units of the map's depth range; the
 * slope-scaled part comes from each fragment's normal, see sunVisibility). */
const SHADOW_ATLAS = 4096;
const SHADOW_BIAS = 0.0002;

// environment backdrop: Mitsuba lat-long convention (row 0 = +Y, u = 0 looks down -Z)
const ENV_VERTEX = /* glsl */ `
varying vec3 vDir;
void main() {
  vDir = (modelMatrix * vec4(position, 0.0)).xyz;
  vec4 p = projectionMatrix * viewMatrix * vec4((modelMatrix * vec4(position, 1.0)).xyz, 1.0);
  gl_Position = p.xyww;
}`;
const ENV_FRAGMENT = /* glsl */ `
uniform sampler2D uEnv;
uniform float uRows;
uniform float uKey;
uniform float uLogAvg;
uniform float uSat;
varying vec3 vDir;
${GLSL_TONEMAP}
void main() {
  vec3 d = normalize(vDir);
  float u = fract(atan(d.x, -d.z) / 6.28318530718);
  float v = acos(clamp(d.y, -1.0, 1.0)) / 3.14159265359;
  vec3 hdr = texture2D(uEnv, vec2(u, (v * (uRows - 1.0) + 0.5) / uRows)).rgb;
  gl_FragColor = vec4(ibrushToneMap(hdr, uKey, uLogAvg, uSat), 1.0);
}`;

/** True when WebGL runs on a CPU rasteriser (SwiftShader, llvmpipe). */
function softwareRenderer() {
  try {
    const gl = document.createElement("canvas").getContext("webgl2");
    const ext = gl && gl.getExtension("WEBGL_debug_renderer_info");
    const name = ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : "";
    gl?.getExtension("WEBGL_lose_context")?.loseContext();
    return /swiftshader|llvmpipe|software/i.test(name);
  } catch { return false; }
}

export class Viewer extends EventTarget {
  constructor(canvas) {
    super();
    this.canvas = canvas;
    this.software = softwareRenderer();
    // multisampling is costly on a software rasteriser (headless Chromium, VMs): off there
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: !this.software, alpha: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(1);
    this.renderer.setClearColor(0x000000, 0);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.enableDamping = false;
    this.controls.zoomSpeed = 1.2;
    this.controls.screenSpacePanning = true;
    this.tm = { key: 2, log_average: 1, saturation: 0.6, delta: 1e-4 };
    this.uniforms = {
      uKey: { value: 2 }, uLogAvg: { value: 1 }, uSat: { value: 0.6 },
      uSunCount: { value: 0 }, uLinear: { value: 0 }, uVisMode: { value: 0 }, uVisGroup: { value: 0 },
      uVis0: { value: null }, uVis1: { value: null }, uVis2: { value: null }, uVis3: { value: null },
      uShadowBias: { value: SHADOW_BIAS }, uShadowSpan: { value: 1 }, uShadowAtlas: { value: null },
      uShadowTexelWorld: { value: 1 }, uShadowDepthRange: { value: 1 },
      uShadowMatrix: { value: Array.from({ length: MAX_SUNS }, () => new THREE.Matrix4()) },
      uShadowTile: { value: Array.from({ length: MAX_SUNS }, () => new THREE.Vector3(0, 0, 1)) },
      uSunTan: { value: new Array(MAX_SUNS).fill(0) },
      uSunDir: { value: Array.from({ length: MAX_SUNS }, () => new THREE.Vector3()) },
      uSunPower: { value: Array.from({ length: MAX_SUNS }, () => new THREE.Vector3()) },
      uSunCosR: { value: Array.from({ length: MAX_SUNS }, () => new THREE.Vector3()) },
      uSunCosG: { value: Array.from({ length: MAX_SUNS }, () => new THREE.Vector3()) },
      uSunCosB: { value: Array.from({ length: MAX_SUNS }, () => new THREE.Vector3()) },
      uParts: { value: null }, uBrdf: { value: null }, uBrdfShape: { value: new THREE.Vector4(1, 1, 1, 1) },
    };
    this.suns = []; // the shadow-mapped suns of the last frame (setSuns); this.sun: the first or null
    this.sun = null;
    this.shadows = []; // per sun: {dir} (the direction its tile of the atlas was drawn for)
    this._shadowDirty = false;
    this.material = new THREE.ShaderMaterial({ vertexShader: VERTEX, fragmentShader: FRAGMENT, uniforms: this.uniforms });
    this.mesh = null;
    this.radiance = null;
    this.raycaster = new THREE.Raycaster();
    this.raycaster.firstHitOnly = true;
    this.strokeGroup = new THREE.Group();
    this.scene.add(this.strokeGroup);
    this.liveGroup = new THREE.Group();
    this.scene.add(this.liveGroup);
    this.strokesVisible = true;
    this._needsRender = true;
    this._frameListeners = [];
    this.moving = false;
    this.envMesh = null;
    this.envTexture = null;
    this._anim = null;
    this.controls.addEventListener("change", () => { this.requestRender(); this.dispatchEvent(new Event("camerachange")); });
    this.controls.addEventListener("start", () => this.dispatchEvent(new Event("camerastart")));
    this.controls.addEventListener("end", () => this.dispatchEvent(new Event("cameraend")));
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
    this.resize();
    const loop = () => {
      requestAnimationFrame(loop);
      if (this._anim) this._stepAnimation();
      if (this._needsRender) {
        this._needsRender = false;
        if (this._shadowDirty) this._renderShadowMaps();
        this._renderVisibility();
        this.renderer.render(this.scene, this.camera);
        const cbs = this._frameListeners; this._frameListeners = [];
        for (const cb of cbs) cb(performance.now());
      }
    };
    requestAnimationFrame(loop);
  }

  requestRender() { this._needsRender = true; }

  /** During a drag on a software rasteriser, draw at a lower resolution (full again at the end). */
  setInteractive(on) {
    if (!this.software) return;
    const pr = on ? 0.5 : 1;
    if (this.renderer.getPixelRatio() === pr) return;
    this.renderer.setPixelRatio(pr);
    this.resize(true);
  }
  /** Resolves after the next frame has been drawn (with whatever was set before). */
  nextFrame() { this.requestRender(); return new Promise((r) => this._frameListeners.push(r)); }

  resize(quiet = false) {
    const el = this.canvas.parentElement;
    const w = Math.max(8, el.clientWidth), h = Math.max(8, el.clientHeight);
    this.renderer.setSize(w, h, false);
    this._cssSize = [w, h];
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    for (const l of this._lineMaterials()) l.resolution.set(this.renderer.domElement.width, this.renderer.domElement.height);
    this.requestRender();
    if (!quiet) this.dispatchEvent(new Event("resize"));
  }

  /** Canvas size in CSS pixels (the page's camera and all tool coordinates use these). */
  get width() { return this._cssSize ? this._cssSize[0] : this.renderer.domElement.width; }
  get height() { return this._cssSize ? this._cssSize[1] : this.renderer.domElement.height; }

  // ------------------------------------------------------------------ mesh and radiance
  setMesh(buffer) {
    const head = new DataView(buffer, 0, 12);
    const magic = String.fromCharCode(...new Uint8Array(buffer, 0, 4));
    if (magic !== "IBM1") throw new Error("not an ibrush mesh payload");
    const n = head.getUint32(4, true), m = head.getUint32(8, true);
    let off = 12;
    const pos = new Float32Array(buffer, off, n * 3); off += n * 12;
    const nor = new Float32Array(buffer, off, n * 3); off += n * 12;
    const idx = new Uint32Array(buffer, off, m * 3); off += m * 12;
    const partIds = new Uint32Array(buffer, off, n); off += n * 4;
    const geom = new THREE.BufferGeometry();
    geom.setAttribute("position", new THREE.BufferAttribute(pos, 3));
    geom.setAttribute("normal", new THREE.BufferAttribute(nor, 3));
    this.radiance = new Float32Array(n * 3);
    const rad = new THREE.BufferAttribute(this.radiance, 3);
    rad.setUsage(THREE.DynamicDrawUsage);
    geom.setAttribute("radiance", rad);
    for (const name of ["sunI", "sunIx", "sunU0", "sunU1", "sunU2", "sunU3"]) {
      const a = new THREE.BufferAttribute(new Float32Array(n * 3), 3);
      a.setUsage(THREE.DynamicDrawUsage);
      geom.setAttribute(name, a);
    }
    geom.setAttribute("part", new THREE.BufferAttribute(Float32Array.from(partIds), 1));
    this._setMaterials(buffer, off);
    geom.setIndex(new THREE.BufferAttribute(idx, 1));
    geom.computeBoundingSphere();
    geom.computeBoundingBox();
    geom.computeBoundsTree({ indirect: true }); // keep the index order: faceIndex = the scene's triangle id
    if (this.mesh) { this.scene.remove(this.mesh); this.mesh.geometry.disposeBoundsTree?.(); this.mesh.geometry.dispose(); }
    this.mesh = new THREE.Mesh(geom, this.material);
    this.mesh.visible = false; // until its first radiance arrives
    this.mesh.raycast = acceleratedRaycast;
    this.scene.add(this.mesh);
    this.nVertices = n;
    this.positions = pos;
    this.normals = nor;
    this.faces = idx;
    const bs = geom.boundingSphere;
    this.radius = bs.radius;
    this.center = bs.center.clone();
    this.camera.near = Math.max(1e-4, bs.radius * 0.01);
    this.camera.far = bs.radius * 200;
    this.controls.minDistance = bs.radius * 0.05;
    this.controls.maxDistance = bs.radius * 60;
    this.camera.updateProjectionMatrix();
    this._ensureEnvMesh();
    if (this.shadowMesh) { this.shadowScene.remove(this.shadowMesh); this.shadowMesh = null; }
    for (const sh of this.shadows) sh.dir = null; // new mesh: every map is redrawn
    if (this.suns.length) this.setSuns(this.suns);
    this.requestRender();
  }

  /** The parts' BRDFs of a session's full mesh payload, the mesh itself kept (a preview's payload,
   * drawn while the scene loads, is the same mesh without them). */
  setMaterialsFromPayload(buffer) {
    const head = new DataView(buffer, 0, 12);
    const n = head.getUint32(4, true), m = head.getUint32(8, true);
    this._setMaterials(buffer, 12 + 28 * n + 12 * m);
    this.requestRender();
  }

  /** The parts' BRDFs after the mesh (docs/web-app.md "Wire formats"), from byte ``off`` of the mesh
   * payload: uParts (n_parts x 2 texels: Lambertian RGB and slot; cell-centred) and uBrdf (the tables
   * stacked along theta_h, half float, trilinear). A payload without them: every part takes the
   * per-vertex sun (slot -2). */
  _setMaterials(buffer, off) {
    for (const u of ["uParts", "uBrdf"]) { this.uniforms[u].value?.dispose(); this.uniforms[u].value = null; }
    let nParts = 0, rows = null, centred = null, nt = 0, shape = [0, 0, 0];
    if (off + 20 <= buffer.byteLength) {
      const h = new Uint32Array(buffer.slice(off, off + 20)); off += 20;
      nParts = h[0]; nt = h[1]; shape = [h[2], h[3], h[4]];
      rows = new Float32Array(buffer.slice(off, off + nParts * 16)); off += nParts * 16;
      centred = new Uint32Array(buffer.slice(off, off + nParts * 4)); off += nParts * 4;
    }
    this.partRows = rows || new Float32Array(0); // per part: Lambertian BRDF RGB (1/sr), slot
    const w = Math.max(1, nParts), tex = new Float32Array(w * 2 * 4);
    for (let i = 0; i < w; i++) {
      tex[4 * i + 3] = -2; // no BRDF: the per-vertex sun
      if (rows) { tex.set(rows.subarray(4 * i, 4 * i + 4), 4 * i); tex[4 * (w + i)] = centred[i]; }
    }
    const parts = new THREE.DataTexture(tex, w, 2, THREE.RGBAFormat, THREE.FloatType);
    parts.needsUpdate = true;
    this.uniforms.uParts.value = parts;
    const [nh, nd, np] = shape;
    const cells = nh * nd * np * 3;
    let data = new Uint16Array(3); // a 1-texel placeholder: a sampler3D must be bound
    let size = [1, 1, 1];
    if (nt > 0) {
      data = new Uint16Array(cells * nt);
      for (let k = 0; k < nt; k++) {
        data.set(new Uint16Array(buffer, off, cells), k * cells);
        off += cells * 2; off += (4 - (off % 4)) % 4;
      }
      size = [np, nd, nh * nt];
    }
    const brdf = new THREE.Data3DTexture(data, ...size);
    brdf.format = THREE.RGBFormat; brdf.type = THREE.HalfFloatType; brdf.internalFormat = "RGB16F";
    brdf.minFilter = brdf.magFilter = THREE.LinearFilter;
    brdf.unpackAlignment = 2;
    brdf.needsUpdate = true;
    this.uniforms.uBrdf.value = brdf;
    this.uniforms.uBrdfShape.value.set(np || 1, nd || 1, nh || 1, nt || 1);
  }

  /** The shadow-mapped suns of a radiance frame, brightest first: ``[{dir (toward the sun), radius,
   * power (RGB, radiance x sr), cosv (optional: per channel int L w dw, 3 x 3), U, I}]`` (n x 3 each: unshadowed and per-vertex shadowed radiance);
   * empty: the per-vertex radiance is drawn. At most MAX_SUNS are used. */
  setSuns(suns) {
    suns = (suns || []).slice(0, MAX_SUNS);
    this.suns = suns;
    this.sun = suns[0] || null;
    if (!this.mesh || !suns.length || suns.some((s) => s.U.length !== this.radiance.length)) {
      this.uniforms.uSunCount.value = 0;
      this.requestRender();
      return;
    }
    const g = this.mesh.geometry;
    const I = g.getAttribute("sunI"), Ix = g.getAttribute("sunIx");
    I.array.fill(0);
    Ix.array.fill(0);
    if (suns.length > 4 !== this._atlasGrid > 2) this._shadowDirty = true; // the atlas's layout changes
    suns.forEach((s, k) => {
      if (k < MAX_VERTEX_SUNS) {
        const a = g.getAttribute(`sunU${k}`);
        a.array.set(s.U); a.needsUpdate = true;
      }
      const sum = k < MAX_VERTEX_SUNS ? I.array : Ix.array;
      for (let i = 0; i < s.I.length; i++) sum[i] += s.I[i];
      const sh = this.shadows[k];
      if (!sh || !sh.dir || s.dir.some((x, i) => x !== sh.dir[i])) this._shadowDirty = true;
      this.uniforms.uSunTan.value[k] = Math.tan(Math.min(s.radius || 0, 0.5));
      this.uniforms.uSunDir.value[k].fromArray(s.dir).normalize();
      this.uniforms.uSunPower.value[k].fromArray(s.power || [0, 0, 0]);
      const dir = this.uniforms.uSunDir.value[k];
      ["uSunCosR", "uSunCosG", "uSunCosB"].forEach((name, c) => { // without them: power x direction
        const v = this.uniforms[name].value[k];
        if (s.cosv) v.fromArray(s.cosv[c]); else v.copy(dir).multiplyScalar((s.power || [0, 0, 0])[c]);
      });
    });
    Ix.needsUpdate = true;
    I.needsUpdate = true;
    if (!this.shadowMesh) this._shadowDirty = true;
    this.uniforms.uSunCount.value = suns.length;
    this.requestRender();
  }

  /** Depth of the mesh seen from each sun whose direction changed (orthographic, fitted to the
   * bounding sphere), each into its tile of the atlas (sun k: column k % grid, row k / grid). */
  _renderShadowMaps() {
    this._shadowDirty = false;
    this._mapVersion = (this._mapVersion || 0) + 1;
    if (!this.mesh || !this.suns.length) return;
    if (!this.shadowScene) {
      this.shadowScene = new THREE.Scene();
      this.shadowCamera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0.01, 10);
    }
    if (!this.shadowMesh) {
      this.shadowMesh = new THREE.Mesh(this.mesh.geometry, new THREE.MeshBasicMaterial({ colorWrite: false, side: THREE.DoubleSide }));
      this.shadowMesh.frustumCulled = false;
      this.shadowScene.add(this.shadowMesh);
    }
    if (!this.shadowAtlas) {
      this.shadowAtlas = new THREE.WebGLRenderTarget(SHADOW_ATLAS, SHADOW_ATLAS);
      this.shadowAtlas.depthTexture = new THREE.DepthTexture(SHADOW_ATLAS, SHADOW_ATLAS);
      this.uniforms.uShadowAtlas.value = this.shadowAtlas.depthTexture;
    }
    const grid = this.suns.length > 4 ? 4 : 2, size = SHADOW_ATLAS / grid;
    if (grid !== this._atlasGrid) { this._atlasGrid = grid; this.shadows = []; } // every tile is redrawn
    const r = this.radius, c = this.center;
    const cam = this.shadowCamera;
    cam.left = -r; cam.right = r; cam.top = r; cam.bottom = -r; cam.near = 0.01 * r; cam.far = 4 * r;
    this.uniforms.uShadowSpan.value = 2 * r; // a tile's width in world units
    this.uniforms.uShadowTexelWorld.value = (2 * r) / size;
    this.uniforms.uShadowDepthRange.value = cam.far - cam.near;
    const prev = this.renderer.getRenderTarget();
    const atlas = this.shadowAtlas;
    try {
      this.suns.forEach((sun, k) => {
        if (!this.shadows[k]) this.shadows[k] = { dir: null };
        const sh = this.shadows[k];
        if (sh.dir && !sun.dir.some((x, i) => x !== sh.dir[i])) return; // still right
        const d = new THREE.Vector3(...sun.dir).normalize();
        cam.position.copy(c).addScaledVector(d, 2 * r);
        cam.up.set(Math.abs(d.y) > 0.99 ? 1 : 0, Math.abs(d.y) > 0.99 ? 0 : 1, 0);
        cam.lookAt(c);
        cam.updateProjectionMatrix();
        cam.updateMatrixWorld();
        this.uniforms.uShadowMatrix.value[k].multiplyMatrices(cam.projectionMatrix, cam.matrixWorldInverse);
        const x = (k % grid) * size, y = Math.floor(k / grid) * size;
        this.uniforms.uShadowTile.value[k].set(x / SHADOW_ATLAS, y / SHADOW_ATLAS, size / SHADOW_ATLAS);
        atlas.viewport.set(x, y, size, size);
        atlas.scissor.set(x, y, size, size);
        atlas.scissorTest = true;
        this.renderer.setRenderTarget(atlas);
        this.renderer.clear();
        this.renderer.render(this.shadowScene, cam);
        sh.dir = [...sun.dir];
      });
    } finally {
      this.renderer.setRenderTarget(prev);
    }
  }

  /** The suns' visibility at each pixel of the view (the mesh drawn with uVisMode 1 into an RGBA target
   * of the drawing buffer's size per 4 suns: one channel per sun), drawn again only when what it depends on changed
   * (the camera, the size, the maps, the filters' radii, the bias); the view's draw then reads it back
   * (uVisMode 2), so a lighting change that keeps the suns where they are costs one tap per pixel, not
   * the maps' filters once per sun. While those change from frame to frame (an orbit, a sun rotated) the
   * draw reads the maps itself (uVisMode 0, no extra pass); the first frame that finds them as in the one
   * before draws the pass. Off without a sun. ``cam`` and ``size`` (a Vector2, pixels): the draw's camera
   * and target size (default: the view's); ``now``: draw the pass whatever the frame before. */
  _renderVisibility(cam = this.camera, size = this.renderer.getDrawingBufferSize(new THREE.Vector2()), now = false) {
    const u = this.uniforms;
    u.uVisMode.value = 0;
    if (!this.mesh || !u.uSunCount.value) return;
    cam.updateMatrixWorld();
    const key = [...cam.matrixWorldInverse.elements, ...cam.projectionMatrix.elements, size.x, size.y,
      this._mapVersion, u.uSunCount.value, ...u.uSunTan.value, u.uShadowBias.value, this.mesh.id].join(",");
    const changing = key !== this._lastVisKey;
    this._lastVisKey = key;
    if (key !== this._visKey && changing && !now) return;
    const groups = Math.ceil(u.uSunCount.value / 4);
    this._visTargets = this._visTargets || [];
    if (key !== this._visKey) {
      for (let g = 0; g < groups; g++) {
        const t = this._visTargets[g];
        if (!t || t.width !== size.x || t.height !== size.y) {
          t?.dispose();
          this._visTargets[g] = new THREE.WebGLRenderTarget(size.x, size.y, { minFilter: THREE.NearestFilter,
            magFilter: THREE.NearestFilter, depthBuffer: true });
        }
      }
      const hidden = [this.strokeGroup, this.liveGroup, this.envMesh].filter((o) => o && o.visible);
      for (const o of hidden) o.visible = false;
      const prev = this.renderer.getRenderTarget();
      u.uVisMode.value = 1;
      // not bound while drawn into (a feedback loop: WebGL drops the draw)
      for (let g = 0; g < 4; g++) u[`uVis${g}`].value = null;
      try {
        for (let g = 0; g < groups; g++) { // one pass per 4 suns (an RGBA target: one channel each)
          u.uVisGroup.value = g;
          this.renderer.setRenderTarget(this._visTargets[g]);
          this.renderer.clear();
          this.renderer.render(this.scene, cam);
        }
      } finally {
        u.uVisGroup.value = 0;
        this.renderer.setRenderTarget(prev);
        for (const o of hidden) o.visible = true;
      }
      this._visKey = key;
    }
    // the groups not drawn: a bound placeholder (never read: the shader reads a group only when it has suns)
    for (let g = 0; g < 4; g++) u[`uVis${g}`].value = this._visTargets[Math.min(g, groups - 1)].texture;
    u.uVisMode.value = 2;
  }

  /** The mesh's linear HDR radiance as drawn (per-vertex radiance with the shadow-mapped suns, before
   * the tone map; no strokes, no backdrop) seen by ``cam`` (the server's camera format: origin, target,
   * up, vertical fov in degrees, width x height pixels), rendered into a float target ``ss`` times that
   * size per side and averaged over each pixel's ``ss`` x ``ss`` samples (a box filter, as Mitsuba's
   * film): ``{width, height, rgba}`` with ``rgba`` the base64 of a little-endian Float32Array (h x w x 4,
   * row 0 at the top; RGB the mean over the samples on the mesh, alpha the fraction of them on it).
   * For the comparison with Mitsuba (validation/page_mitsuba.py). */
  readLinear(cam, ss = 4) {
    const w = Math.round(cam.width), h = Math.round(cam.height), W = w * ss, H = h * ss;
    const c = new THREE.PerspectiveCamera(cam.fov, w / h, this.camera.near, this.camera.far);
    c.up.fromArray(cam.up);
    c.position.fromArray(cam.origin);
    c.lookAt(new THREE.Vector3().fromArray(cam.target));
    c.updateProjectionMatrix();
    c.updateMatrixWorld();
    if (this._shadowDirty) this._renderShadowMaps();
    const target = new THREE.WebGLRenderTarget(W, H, { type: THREE.FloatType, format: THREE.RGBAFormat,
      minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter, depthBuffer: true });
    const hidden = [this.strokeGroup, this.liveGroup, this.envMesh].filter((o) => o && o.visible);
    for (const o of hidden) o.visible = false;
    const prev = this.renderer.getRenderTarget();
    this._renderVisibility(c, new THREE.Vector2(W, H), true); // its own camera and size
    this.uniforms.uLinear.value = 1;
    const px = new Float32Array(W * H * 4);
    try {
      this.renderer.setRenderTarget(target);
      this.renderer.setClearColor(0x000000, 0);
      this.renderer.clear();
      this.renderer.render(this.scene, c);
      this.renderer.readRenderTargetPixels(target, 0, 0, W, H, px);
    } finally {
      this.uniforms.uLinear.value = 0;
      this.renderer.setRenderTarget(prev);
      for (const o of hidden) o.visible = true;
      target.dispose();
      this.requestRender();
    }
    const out = new Float32Array(w * h * 4); // GL rows start at the bottom: flipped here
    for (let Y = 0; Y < H; Y++) {
      const row = (h - 1 - Math.floor(Y / ss)) * w * 4;
      for (let X = 0; X < W; X++) {
        const i = (Y * W + X) * 4, o = row + Math.floor(X / ss) * 4;
        out[o] += px[i]; out[o + 1] += px[i + 1]; out[o + 2] += px[i + 2]; out[o + 3] += px[i + 3];
      }
    }
    for (let o = 0; o < out.length; o += 4) {
      const a = out[o + 3];
      if (a > 0) { out[o] /= a; out[o + 1] /= a; out[o + 2] /= a; }
      out[o + 3] = a / (ss * ss);
    }
    const bytes = new Uint8Array(out.buffer);
    let bin = "";
    for (let i = 0; i < bytes.length; i += 0x8000) bin += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
    return { width: w, height: h, rgba: btoa(bin) };
  }

  setRadiance(values) {
    if (!this.mesh || values.length !== this.radiance.length) return false;
    this.radiance.set(values);
    this.mesh.visible = true;
    this.mesh.geometry.getAttribute("radiance").needsUpdate = true;
    this.requestRender();
    return true;
  }

  setToneMap(tm) {
    this.tm = { ...tm };
    this.uniforms.uKey.value = tm.key;
    this.uniforms.uLogAvg.value = tm.log_average;
    this.uniforms.uSat.value = tm.saturation;
    if (this.envMesh) {
      const u = this.envMesh.material.uniforms;
      u.uKey.value = tm.key; u.uLogAvg.value = tm.log_average; u.uSat.value = tm.saturation;
    }
    this.refreshStrokeColors?.();
    this.requestRender();
  }

  /** HDR radiance at a ray hit (interpolated like the rasteriser does). */
  radianceAt(hit) {
    const out = [0, 0, 0];
    const ids = [hit.face.a, hit.face.b, hit.face.c];
    const w = [hit.bary.x, hit.bary.y, hit.bary.z];
    for (let k = 0; k < 3; k++) for (let c = 0; c < 3; c++) out[c] += w[k] * this.radiance[ids[k] * 3 + c];
    return out;
  }

  // ------------------------------------------------------------------ environment backdrop
  _ensureEnvMesh() {
    if (this.envMesh) return;
    const mat = new THREE.ShaderMaterial({
      vertexShader: ENV_VERTEX, fragmentShader: ENV_FRAGMENT, side: THREE.BackSide, depthWrite: false,
      uniforms: { uEnv: { value: null }, uRows: { value: 64 }, uKey: { value: 2 }, uLogAvg: { value: 1 }, uSat: { value: 0.6 } },
    });
    this.envMesh = new THREE.Mesh(new THREE.SphereGeometry(1, 48, 24), mat);
    this.envMesh.renderOrder = -1;
    this.envMesh.frustumCulled = false;
    this.envMesh.visible = false;
    this.envMesh.onBeforeRender = (r, s, cam) => { this.envMesh.position.copy(cam.position); this.envMesh.scale.setScalar(cam.far * 0.5); this.envMesh.updateMatrixWorld(); };
    this.scene.add(this.envMesh);
  }

  /** Env map preview (H x W x 3 float16 bits, Mitsuba lat-long) for the backdrop. */
  setEnvPreview(h, w, half) {
    const data = new Uint16Array(h * w * 4);
    for (let i = 0; i < h * w; i++) {
      data[4 * i] = half[3 * i]; data[4 * i + 1] = half[3 * i + 1]; data[4 * i + 2] = half[3 * i + 2]; data[4 * i + 3] = 0x3c00;
    }
    if (!this.envTexture || this.envTexture.image.width !== w || this.envTexture.image.height !== h) {
      this.envTexture?.dispose();
      this.envTexture = new THREE.DataTexture(data, w, h, THREE.RGBAFormat, THREE.HalfFloatType);
      this.envTexture.wrapS = THREE.RepeatWrapping;
      this.envTexture.wrapT = THREE.ClampToEdgeWrapping;
      this.envTexture.magFilter = THREE.LinearFilter;
      this.envTexture.minFilter = THREE.LinearFilter;
      this.envTexture.flipY = false;
    } else {
      this.envTexture.image.data = data;
    }
    this.envTexture.needsUpdate = true;
    if (this.envMesh) { this.envMesh.material.uniforms.uEnv.value = this.envTexture; this.envMesh.material.uniforms.uRows.value = h; }
    this.requestRender();
  }

  setEnvBackdrop(on) { if (this.envMesh) this.envMesh.visible = !!on; this.requestRender(); }

  // ------------------------------------------------------------------ camera
  /** The camera in the server's format (vertical fov in degrees, canvas pixels). */
  getCamera() {
    const c = this.camera;
    return {
      origin: c.position.toArray(), target: this.controls.target.toArray(), up: c.up.toArray(),
      fov: c.fov, width: this.width, height: this.height,
    };
  }

  setCamera(cam) {
    this._anim = null;
    this.camera.up.fromArray(cam.up);
    this.camera.position.fromArray(cam.origin);
    this.controls.target.fromArray(cam.target);
    this.camera.fov = cam.fov;
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.requestRender();
  }

  /** Fly to ``cam`` in ``ms`` milliseconds; resolves when there. */
  animateTo(cam, ms = 450) {
    return new Promise((resolve) => {
      const from = { o: this.camera.position.clone(), t: this.controls.target.clone(), u: this.camera.up.clone(), fov: this.camera.fov };
      const to = { o: new THREE.Vector3().fromArray(cam.origin), t: new THREE.Vector3().fromArray(cam.target),
        u: new THREE.Vector3().fromArray(cam.up).normalize(), fov: cam.fov };
      this._anim = { from, to, t0: performance.now(), ms, resolve };
    });
  }

  _stepAnimation() {
    const a = this._anim;
    let k = Math.min(1, (performance.now() - a.t0) / a.ms);
    const e = k < 0.5 ? 2 * k * k : 1 - Math.pow(-2 * k + 2, 2) / 2;
    // orbit-like interpolation: lerp the target, slerp the offset direction, lerp the distance
    const t = a.from.t.clone().lerp(a.to.t, e);
    const d0 = a.from.o.clone().sub(a.from.t), d1 = a.to.o.clone().sub(a.to.t);
    const r = THREE.MathUtils.lerp(d0.length(), d1.length(), e);
    const q = new THREE.Quaternion().setFromUnitVectors(d0.clone().normalize(), d1.clone().normalize());
    const qi = new THREE.Quaternion().slerp(q, e);
    const dir = d0.clone().normalize().applyQuaternion(qi);
    this.camera.position.copy(t).addScaledVector(dir, r);
    this.camera.up.copy(a.from.u).lerp(a.to.u, e).normalize();
    this.controls.target.copy(t);
    this.camera.fov = THREE.MathUtils.lerp(a.from.fov, a.to.fov, e);
    this.camera.updateProjectionMatrix();
    this.camera.lookAt(t);
    this.requestRender();
    if (k >= 1) {
      this._anim = null;
      this.controls.update();
      a.resolve();
    }
  }

  /** World-space camera basis: right, up, back (view space x, y, z). */
  basis() {
    const m = this.camera.matrixWorld.elements;
    return [new THREE.Vector3(m[0], m[1], m[2]), new THREE.Vector3(m[4], m[5], m[6]), new THREE.Vector3(m[8], m[9], m[10])];
  }

  // ------------------------------------------------------------------ picking
  _ndc(clientX, clientY) {
    const r = this.canvas.getBoundingClientRect();
    return new THREE.Vector2(((clientX - r.left) / r.width) * 2 - 1, -((clientY - r.top) / r.height) * 2 + 1);
  }

  /** Canvas pixel coordinates (top-left origin) of a client point. */
  canvasXY(clientX, clientY) {
    const r = this.canvas.getBoundingClientRect();
    return [(clientX - r.left) * this.width / r.width, (clientY - r.top) * this.height / r.height];
  }

  /** Ray cast against the mesh: {point, normal, face {a,b,c}, bary, faceIndex, distance} or null. */
  pick(clientX, clientY) {
    if (!this.mesh) return null;
    this.camera.updateMatrixWorld();
    this.raycaster.setFromCamera(this._ndc(clientX, clientY), this.camera);
    const hits = this.raycaster.intersectObject(this.mesh, false);
    if (!hits.length) return null;
    const h = hits[0];
    const p = this.positions;
    const A = new THREE.Vector3().fromArray(p, h.face.a * 3), B = new THREE.Vector3().fromArray(p, h.face.b * 3),
      C = new THREE.Vector3().fromArray(p, h.face.c * 3);
    const bary = new THREE.Triangle(A, B, C).getBarycoord(h.point, new THREE.Vector3());
    const nrm = new THREE.Vector3();
    const nn = this.normals;
    for (const [id, w] of [[h.face.a, bary.x], [h.face.b, bary.y], [h.face.c, bary.z]]) {
      nrm.x += w * nn[id * 3]; nrm.y += w * nn[id * 3 + 1]; nrm.z += w * nn[id * 3 + 2];
    }
    nrm.normalize();
    const ids = [h.face.a, h.face.b, h.face.c];
    const ws = [bary.x, bary.y, bary.z];
    const nearest = ids[ws.indexOf(Math.max(...ws))];
    return { point: h.point.clone(), normal: nrm, face: h.face, bary, faceIndex: h.faceIndex, distance: h.distance, vertex: nearest };
  }

  /** World units per canvas pixel at a world point (for brush radii). */
  worldPerPixel(point) {
    const depth = point.clone().applyMatrix4(this.camera.matrixWorldInverse).z * -1;
    return 2 * depth * Math.tan(THREE.MathUtils.degToRad(this.camera.fov) / 2) / this.height;
  }

  /** Client (CSS px) position of a world point given as [x, y, z] (tests, overlays). */
  clientOf(xyz) { return this.toClient(new THREE.Vector3(xyz[0], xyz[1], xyz[2])); }

  /** Client (CSS px) position of a world point. */
  toClient(point) {
    const v = point.clone().project(this.camera);
    const r = this.canvas.getBoundingClientRect();
    return [r.left + (v.x + 1) / 2 * r.width, r.top + (1 - v.y) / 2 * r.height, v.z];
  }

  // ------------------------------------------------------------------ stroke overlays
  *_lineMaterials() {
    for (const g of [this.strokeGroup, this.liveGroup]) for (const o of g.children) if (o.material?.isLineMaterial) yield o.material;
  }

  _line(points, normals, color, width, opacity, dashed = false, order = 2) {
    const flat = [];
    const lift = (this.radius || 1) * 0.004;
    for (let i = 0; i < points.length; i++) {
      const p = points[i], n = normals?.[i] || [0, 0, 0];
      flat.push(p[0] + n[0] * lift, p[1] + n[1] * lift, p[2] + n[2] * lift);
    }
    if (flat.length === 3) flat.push(flat[0] + 1e-6, flat[1], flat[2]);
    const g = new LineGeometry();
    g.setPositions(flat);
    const m = new LineMaterial({ color, linewidth: width, transparent: true, opacity, dashed, dashSize: 0.02 * (this.radius || 1), gapSize: 0.015 * (this.radius || 1) });
    m.resolution.set(this.renderer.domElement.width, this.renderer.domElement.height);
    m.depthWrite = false; // the halo and the line never hide each other
    const line = new Line2(g, m);
    if (dashed) line.computeLineDistances();
    line.renderOrder = order;
    return line;
  }

  _clearGroup(g) {
    for (const o of [...g.children]) { o.geometry.dispose(); o.material.dispose(); g.remove(o); }
  }

  /** strokes: [{id, points [[x,y,z]...], normals, display (css color), enabled}], selectedId */
  setStrokes(strokes, selectedId) {
    this._clearGroup(this.strokeGroup);
    this._strokes = strokes;
    this._selectedId = selectedId;
    for (const s of strokes) {
      if (!s.points?.length) continue;
      const sel = s.id === selectedId;
      // dark halo, light rim, the stroke's colour inside: readable on any surface colour
      this.strokeGroup.add(this._line(s.points, s.normals, 0x0b0c0e, sel ? 9 : 7, 0.55, false, 2));
      this.strokeGroup.add(this._line(s.points, s.normals, sel ? 0x58a6ff : 0xf2f2f2, sel ? 6 : 4.5, 0.95, !s.enabled, 3));
      this.strokeGroup.add(this._line(s.points, s.normals, new THREE.Color(s.enabled ? s.display : "#777777").getHex(), sel ? 2.6 : 2, 1.0, false, 4));
      s.uid = s.id;
    }
    this.strokeGroup.visible = this.strokesVisible;
    this.requestRender();
  }

  setStrokesVisible(on) { this.strokesVisible = on; this.strokeGroup.visible = on; this.requestRender(); }

  /** The in-progress stroke drawn locally while painting. */
  setLiveStroke(points, normals, css) {
    this._clearGroup(this.liveGroup);
    if (points && points.length) {
      this.liveGroup.add(this._line(points, normals, 0x0b0c0e, 7, 0.55, false, 2));
      this.liveGroup.add(this._line(points, normals, 0xf2f2f2, 4.5, 0.95, false, 3));
      this.liveGroup.add(this._line(points, normals, new THREE.Color(css).getHex(), 2, 1.0, false, 4));
    }
    this.requestRender();
  }

  /** The stroke (id) nearest to a world point, within ``tol`` world units, or null. */
  strokeNear(point, tol) {
    let best = null, bestD = tol;
    for (const s of this._strokes || []) {
      const pts = s.points || [];
      for (let i = 0; i < pts.length; i++) {
        const a = new THREE.Vector3().fromArray(pts[i]);
        const b = new THREE.Vector3().fromArray(pts[Math.min(i + 1, pts.length - 1)]);
        const d = new THREE.Line3(a, b).closestPointToPoint(point, true, new THREE.Vector3()).distanceTo(point);
        const r = Math.max(tol, s.radius_world || 0);
        if (d < r && d < (best ? bestD : r + 1e9)) { best = s; bestD = d; }
      }
    }
    return best;
  }

  /** Display (css) color of an HDR color under the current tone map. */
  displayCss(hdr) {
    return toCss(toneMap(this.tm, hdr[0], hdr[1], hdr[2]));
  }
}
