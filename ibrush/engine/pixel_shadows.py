"""The PRT image with the sharp lights shaded and shadowed at each pixel.

Per vertex (:mod:`ibrush.engine.sharp_radiance`), a sun's cast shadow is a step *between* vertices that the
rasteriser then interpolates across the receiver's triangles (on a ground of 8 cm triangles an 8 cm
ramp, where Mitsuba's edge is a few millimetres), and a glossy highlight of a small light is a peak
between vertices that linear interpolation flattens (the gold teapot's handle, spout and lid rim). The
PRT image therefore shades every sharp light at the camera sample itself:

    ``L(p) = lerp(I_lobes)(p) + sum_s U_s(p) v_s(p)``

for each camera sample hitting surface point ``p``, where ``lerp(X)`` is the barycentric interpolation
of per-vertex radiance ``X (n_vertices, 3)`` across the hit triangle (exactly what
:func:`ibrush.engine.images.render_vertex_colors` draws), ``I_lobes = T' L`` the lobe sum, and ``U_s``
(the light's quadrature times the part's tabulated BRDF and the cosine at ``p``'s interpolated shading
normal and direction to the eye) and ``v_s`` (its BRDF x cosine weighted visible share, from shadow rays
cast with Mitsuba ``ray_test`` from ``p``) are defined in :mod:`ibrush.engine.pixel_lights`, which also
holds the arrays and the numpy reference. A light shaded per vertex there takes ``U_s`` from the
interpolated per-vertex unshadowed radiance (``unshadowed``).

The camera samples are Mitsuba's own (the scene's sensor, box filter) through a small Python
integrator, so the image lines up pixel for pixel with the references and with
:func:`~ibrush.engine.images.render_vertex_colors`; hits on the back of a triangle (shading frame)
are black like the area emitter there. The sampler is :data:`SAMPLER`. The quadrature runs as one
Dr.Jit symbolic loop per light (its directions and powers gathered per iteration), so the kernel does
not grow with the quadrature. The per-vertex radiance the engine reports (``Rendered.radiance``, the web
stream, per-vertex metrics) keeps the per-vertex path; only the image changes.

**The smooth part.** ``lerp(I_lobes)`` interpolates the lobes' occlusion across the triangle too, so on a
coarse ground the contact shadow at a statue's foot and a lobe's cast shadow are ramps between vertices
8 cm apart (the statue's shadow region under a real map: 8.7 % from Mitsuba). With ``smooth_lighting``
the image adds, at each camera sample, the difference between the occlusion at ``p`` and its barycentric
interpolation from the hit triangle's vertices ``x_i`` (weights ``b_i``), with the same directions for
all four (a control variate: it is exactly 0 where ``p`` and its vertices see the same, so the open
ground gets no noise):

    ``L(p) += 1/M sum_m N P_jm f(d_m) [max(0, n.d_m) V(p, d_m) - sum_i b_i max(0, n_i.d_m) V(x_i, d_m)]``

for ``M = SMOOTH_RAYS`` directions ``d_m`` drawn uniformly from the lobe sum's equal-power table
(:func:`~ibrush.engine.pixel_lights.smooth_table`, ``N`` entries of power ``P_j``), restricted to
``p``'s hemisphere (``n``: the interpolated shading normal, ``f`` the part's BRDF at ``p``). ``V(x_i, .)``
is cast as the visibility bits are (:mod:`ibrush.engine.visibility`: from ``q_i + eps n_i``, ``eps`` = 1e-4
of the scene's diagonal, ``q_i`` the vertex's ray point, :func:`ibrush.geometry.ray_origins.ray_points`), so the vertex terms estimate what the per-vertex transfer holds; a vertex the
transfer fills from its neighbours (``TransferEngine.buried``) takes ``p``'s own ray and cosine (no
correction from it). Only Lambertian parts are corrected: the vertex terms take ``p``'s BRDF, which is the
vertices' own only there (on the gold teapot under sun and sky a glossy correction raised the shadow
region 15.4 -> 19.7 %). Each direction costs 4 rays. A camera sample's estimate may be negative (it is a
difference); only the pixel's mean is clamped at 0, so the noise does not turn into a bias.

Units: linear RGB radiance; directions world frame (+Y up), unit.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..core.backend import drjit, mitsuba
from ..core.tonemap import LUMINANCE_WEIGHTS
from ..geometry.ray_origins import ray_points
from ..geometry.raycast import mitsuba_mesh
from ..materials.brdftable import table_coords_dr
from .pixel_lights import (SMOOTH_RAYS, TABLE_SIZE, part_brdfs, pixel_light, region_table,  # noqa: F401
                           shadow_rays, smooth_table)

#: Mitsuba sampler of the camera and shadow samples: low-discrepancy (``ldsampler``) when ``spp`` is a
#: power of two, else ``multijitter``. At 16 spp they halve the noise of a crisp edge against
#: ``independent`` (statue under sun + sky, shadow region: 3.9 % vs 9.5 % from Mitsuba).
SAMPLER = "ldsampler"

_integrator_class = None


class _Setup:
    """The Dr.Jit side of one render: per light its quadrature (``mi.Vector3f`` / ``mi.Color3f``,
    ``Q``) or ``None`` (per vertex), the tables of all lights end to end, per part its BRDF texture
    or constant, the number of shadow rays."""

    def __init__(self, lights, brdfs, smooth=None):
        mi, dr = mitsuba(), drjit()
        self.n = len(lights)
        #: the smooth part's occlusion correction: (dirs, power, size, vertex positions, ray points, normals, buried,
        #: faces, eps)
        self.smooth = None
        if smooth is not None:
            table, scene, buried = smooth
            eps = 1e-4 * scene.bbox_diagonal()   # the visibility bits' ray offset (engine.visibility)
            as3 = lambda a, t: t(np.ascontiguousarray(np.asarray(a).T))  # noqa: E731
            self.smooth = (as3(table.dirs, mi.Vector3f), as3(table.power, mi.Color3f), table.size,
                           as3(np.asarray(scene.vertices, np.float32), mi.Point3f),
                           as3(ray_points(scene, eps), mi.Point3f),   # where the vertex's own rays start
                           as3(np.asarray(scene.normals, np.float32), mi.Vector3f), mi.Bool(np.asarray(buried, bool)),
                           as3(np.asarray(scene.faces, np.uint32), mi.Vector3u), float(eps))
        self.quad = []
        for pl in lights:
            if pl.per_vertex or len(pl.dirs) == 0:
                self.quad.append(None)
            else:
                self.quad.append((mi.Vector3f(np.ascontiguousarray(pl.dirs.T)),
                                  mi.Color3f(np.ascontiguousarray(pl.power.T)), len(pl.dirs)))
        self.table_size = len(lights[0].table) if lights else TABLE_SIZE
        tables = np.concatenate([pl.table for pl in lights]) if lights else np.zeros((0, 3), np.float32)
        self.tables = mi.Vector3f(np.ascontiguousarray(tables.T, np.float32))
        self.rays = shadow_rays(lights)
        # shadow rays to a region shaded here go to its quadrature clusters in proportion to their
        # contribution at the pixel (P_q f cos); the others draw from their equal-power table
        sampled = [i for i, q in enumerate(self.quad) if q is not None and lights[i].kind == "region"]
        self.order = sampled + [i for i in range(self.n) if i not in sampled]
        self.n_is = len(sampled)
        self.none = 0xFFFFFFFF
        self.is_quad = self.is_light = None
        if sampled:
            d = np.concatenate([lights[i].dirs for i in sampled])
            self.is_quad = (mi.Vector3f(np.ascontiguousarray(d.T)),
                            mi.Color3f(np.ascontiguousarray(np.concatenate([lights[i].power for i in sampled]).T)),
                            len(d))
            self.is_light = mi.UInt32(np.concatenate([np.full(len(lights[i].dirs), i, np.uint32) for i in sampled]))
        self.parts = []
        #: the parts the lobes' occlusion is corrected on (Lambertian); no correction when there is none
        self.lambertian = [i for i, b in enumerate(brdfs) if b is not None and b.lambertian]
        if not self.lambertian:
            self.smooth = None
        for b in brdfs:
            if b.lambertian:
                self.parts.append(("const", mi.Color3f(*map(float, b.rgb))))
            else:
                data = np.ascontiguousarray(b.table.data[..., :3], np.float32)
                tex = mi.Texture3f(mi.TensorXf(data), filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp,
                                   use_accel=False)
                self.parts.append(("table", (tex, data.shape[:3], bool(b.table.cell_centred))))


def _make_integrator_class():
    mi, dr = mitsuba(), drjit()
    wy = [float(x) for x in LUMINANCE_WEIGHTS]

    def lum(c):
        return wy[0] * c[0] + wy[1] * c[1] + wy[2] * c[2]

    def smooth_correction(scene, sampler, si, valid, brdf, smooth):
        """The smooth part's occlusion at the hit minus its barycentric interpolation from the hit
        triangle's vertices, as RGB radiance (module docstring, "The smooth part")."""
        dirs, power, size, pos, org, nrm, buried, faces, eps = smooth
        tri = dr.gather(mi.Vector3u, faces, si.prim_index, valid)
        P = [dr.gather(mi.Point3f, pos, tri[i], valid) for i in range(3)]
        N = [dr.gather(mi.Vector3f, nrm, tri[i], valid) for i in range(3)]
        B = [dr.gather(mi.Bool, buried, tri[i], valid) for i in range(3)]
        O = [dr.gather(mi.Point3f, org, tri[i], valid) for i in range(3)]
        e1, e2, q = P[1] - P[0], P[2] - P[0], si.p - P[0]
        d11, d12, d22 = dr.dot(e1, e1), dr.dot(e1, e2), dr.dot(e2, e2)
        q1, q2 = dr.dot(q, e1), dr.dot(q, e2)
        inv = dr.rcp(dr.maximum(d11 * d22 - d12 * d12, 1e-30))
        b1 = (d22 * q1 - d12 * q2) * inv
        b2 = (d11 * q2 - d12 * q1) * inv
        bary = [1.0 - b1 - b2, b1, b2]
        acc = mi.Color3f(0.0)
        for _ in range(SMOOTH_RAYS):
            j = dr.minimum(mi.UInt32(sampler.next_1d(valid) * size), size - 1)
            d = dr.gather(mi.Vector3f, dirs, j, valid)
            wl = si.to_local(d)
            ok = valid & (wl.z > 0)
            c = dr.gather(mi.Color3f, power, j, ok) * brdf(wl, ok) * size
            ok &= lum(c) > 0
            hit_p = scene.ray_test(si.spawn_ray(d), ok)
            x = dr.select(hit_p, 0.0, wl.z)
            for i in range(3):   # a buried vertex has its neighbours' radiance: count it as the hit's own ray
                cos_i = dr.select(B[i], wl.z, dr.dot(N[i], d))
                up = ok & (cos_i > 0)
                hit = dr.select(B[i], hit_p, scene.ray_test(mi.Ray3f(O[i] + eps * N[i], d), up & ~B[i]))
                x -= dr.select(up & ~hit, bary[i] * cos_i, 0.0)
            acc += dr.select(ok, c * x, 0.0)
        return acc * (1.0 / SMOOTH_RAYS)

    class PixelShadingIntegrator(mi.SamplingIntegrator):
        """First hit: ``vertex_color`` (the interpolated lobes) plus every sharp light shaded and
        shadowed at the hit (module docstring). ``self.setup``: a :class:`_Setup`."""

        def __init__(self, props):
            super().__init__(props)
            self.setup = None

        def sample(self, scene, sampler, ray, medium=None, active=True):
            S = self.setup
            si = scene.ray_intersect(ray, active)
            valid = si.is_valid() & (mi.Frame3f.cos_theta(si.wi) > 0)
            L = si.shape.eval_attribute_3("vertex_color", si, valid)
            if S is None or (S.n == 0 and S.smooth is None):
                return dr.select(valid, L, 0.0), si.is_valid(), []
            wo = si.wi
            if len(S.parts) > 1:
                part = mi.UInt32(dr.round(si.shape.eval_attribute_1("vertex_part", si, valid)))
            else:
                part = None

            def brdf(wl, act):
                """RGB BRDF (cosine excluded) at the hit for local light direction ``wl``."""
                ok = act & (wl.z > 0)
                if not S.parts:   # no BRDF given (lights shaded per vertex): the cosine-weighted share
                    return dr.select(ok, mi.Color3f(1.0), mi.Color3f(0.0))
                f = mi.Color3f(0.0)
                for pi, (kind, data) in enumerate(S.parts):
                    m = ok if part is None else ok & (part == pi)
                    if kind == "const":
                        f = dr.select(m, data, f)
                    else:
                        tex, shape, cc = data
                        v = tex.eval(table_coords_dr(wl, wo, shape, cc), m)
                        f = dr.select(m, mi.Color3f(v[0], v[1], v[2]), f)
                return f

            if S.smooth is not None:   # Lambertian parts only: there the vertices' BRDF is the hit's
                lam = valid if part is None else valid & (part == S.lambertian[0])
                for pi in S.lambertian[1:]:
                    lam |= valid & (part == pi)
                L = L + smooth_correction(scene, sampler, si, lam, brdf, S.smooth)   # may be < 0 (clamped per pixel)
            if S.n == 0:
                return dr.select(valid, L, 0.0), si.is_valid(), []
            U = []
            for s in range(S.n):
                q = S.quad[s]
                if q is None:
                    U.append(si.shape.eval_attribute_3(f"vertex_sharp{s}", si, valid))
                    continue
                dirs, power, count = q

                def cond(i, acc):
                    return valid & (i < count)

                def body(i, acc):
                    d = dr.gather(mi.Vector3f, dirs, i)
                    wl = si.to_local(d)
                    f = brdf(wl, valid)
                    acc += dr.gather(mi.Color3f, power, i) * f * dr.maximum(wl.z, 0.0)
                    return i + 1, acc

                _, acc = dr.while_loop((dr.zeros(mi.UInt32, dr.width(valid)), dr.zeros(mi.Color3f, dr.width(valid))),
                                       cond, body, labels=("i", "acc"), label=f"sharp light {s}")
                U.append(acc)
            Y = [dr.maximum(lum(u), 0.0) for u in U]
            cum = []   # cumulative luminance over the lights in S.order (the importance-sampled ones first)
            tot = mi.Float(0.0)
            for s in S.order:
                tot = tot + Y[s]
                cum.append(tot)
            tot_is = cum[S.n_is - 1] if S.n_is else mi.Float(0.0)
            K = S.rays
            ts = [(k + sampler.next_1d(valid)) * (1.0 / K) * tot for k in range(K)]
            picks = [dr.full(mi.UInt32, S.none, dr.width(valid)) for _ in range(K)]
            if S.n_is:   # pass 2: the cluster whose cumulative contribution holds t_k
                dirs_is, power_is, count_is = S.is_quad

                def cond2(i, run, *idx):
                    return valid & (i < count_is)

                def body2(i, run, *idx):
                    wl = si.to_local(dr.gather(mi.Vector3f, dirs_is, i))
                    c = dr.maximum(lum(dr.gather(mi.Color3f, power_is, i) * brdf(wl, valid)) * wl.z, 0.0)
                    new = run + c
                    idx = tuple(dr.select((c > 0) & (run <= t) & (t < new), i, j) for t, j in zip(ts, idx))
                    return (i + 1, new, *idx)

                _, _, *picks = dr.while_loop((dr.zeros(mi.UInt32, dr.width(valid)), dr.zeros(mi.Float, dr.width(valid)),
                                              *picks), cond2, body2, label="shadow-ray clusters")
            num = [mi.Float(0.0) for _ in range(S.n)]
            den = [mi.Float(0.0) for _ in range(S.n)]
            for t, pick in zip(ts, picks):
                chosen = mi.UInt32(S.order[0])
                for j in range(1, S.n):
                    chosen = dr.select(cum[j - 1] < t, S.order[j], chosen)
                importance = t < tot_is
                got = importance & (pick != S.none)
                u = sampler.next_1d(valid)
                idx = chosen * S.table_size + dr.minimum(mi.UInt32(u * S.table_size), S.table_size - 1)
                d = dr.gather(mi.Vector3f, S.tables, idx, valid & ~importance)
                if S.n_is:
                    d = dr.select(got, dr.gather(mi.Vector3f, S.is_quad[0], pick, got), d)
                    chosen = dr.select(got, dr.gather(mi.UInt32, S.is_light, pick, got), chosen)
                wl = si.to_local(d)
                ok = valid & (wl.z > 0) & (tot > 0) & (got | ~importance)
                # weight: 1 for a ray drawn in proportion to its cluster's contribution, else BRDF x cosine
                y = dr.select(importance, 1.0, lum(brdf(wl, ok & ~importance)) * wl.z)
                ok &= y > 0
                blocked = scene.ray_test(si.spawn_ray(d), ok)
                for s in range(S.n):
                    mine = ok & (chosen == s)
                    den[s] += dr.select(mine, y, 0.0)
                    num[s] += dr.select(mine & ~blocked, y, 0.0)
            num_all, den_all = sum(num[1:], num[0]), sum(den[1:], den[0])
            v_all = dr.select(den_all > 0, num_all / dr.maximum(den_all, 1e-30), 0.0)
            for s in range(S.n):
                v = dr.select(den[s] > 0, num[s] / dr.maximum(den[s], 1e-30), v_all)
                L += U[s] * v
            return dr.select(valid, L, 0.0), si.is_valid(), []

        def aov_names(self):
            return []

        def to_string(self):
            return "PixelShadingIntegrator[]"

    return PixelShadingIntegrator


def render_split(scene, smooth, unshadowed, lights, camera=None, *, engine=None, spp: int = 16, seed: int = 0,
                 smooth_lighting=None):
    """Render the PRT image ``(rgb (H, W, 3), alpha (H, W))`` float32 from per-vertex ``smooth``
    radiance ``(n_vertices, 3)`` (the lobes) and the sharp ``lights`` (:class:`~ibrush.lighting.sharp.SharpLight`)
    shaded and shadowed per pixel (module docstring). With the transfer ``engine`` (its BRDF tables) the
    lights are shaded at the pixel, except those :func:`~ibrush.engine.pixel_lights.pixel_light` marks per
    vertex; without it every light is. ``unshadowed[i] (n_vertices, 3)`` is light ``i``'s per-vertex
    unshadowed radiance (:meth:`~ibrush.engine.sharp_radiance.SharpEngine.unshadowed`), needed for the
    lights shaded per vertex (``None`` or a list with ``None`` entries where none is). ``rgb`` is not
    premultiplied (0 where ``alpha`` is 0), as :func:`ibrush.engine.images.render_vertex_colors` returns it.
    With ``smooth_lighting`` (the :class:`~ibrush.lighting.model.Lighting` whose lobes gave ``smooth``) and
    the ``engine``, the smooth part's occlusion is corrected at the pixel (module docstring, "The smooth
    part")."""
    global _integrator_class

    mi = mitsuba()
    if _integrator_class is None:
        _integrator_class = _make_integrator_class()
    cam = camera or scene.camera
    pls = [pixel_light(light) for light in lights]
    if engine is None:
        pls = [dataclasses.replace(pl, per_vertex=True) for pl in pls]
    unshadowed = list(unshadowed) if unshadowed is not None else [None] * len(pls)
    clean = lambda a: np.ascontiguousarray(np.maximum(np.nan_to_num(np.asarray(a, np.float32)), 0.0))  # noqa: E731
    m = mitsuba_mesh(scene.vertices, scene.faces, scene.normals, name="prt",
                     bsdf={"type": "diffuse", "reflectance": 0.0}, vertex_colors=clean(smooth))
    for i, (pl, u) in enumerate(zip(pls, unshadowed)):
        if pl.per_vertex:
            if u is None:
                raise ValueError(f"sharp light {i} is shaded per vertex: give its unshadowed radiance")
            m.add_attribute(f"vertex_sharp{i}", 3, mi.Float(clean(u).ravel()))
    brdfs = part_brdfs(engine) if engine is not None else [None]
    if len(brdfs) > 1:
        m.add_attribute("vertex_part", 1, mi.Float(np.asarray(scene.vertex_part, np.float32)))
    integ = _integrator_class(mi.Properties())
    table = smooth_table(smooth_lighting) if smooth_lighting is not None and engine is not None else None
    buried = engine.buried & engine.fill_buried if table is not None else None
    integ.setup = _Setup(pls, brdfs if engine is not None else [], None if table is None else (table, scene, buried))
    sensor = cam.mitsuba_dict(spp=spp, seed=seed)
    kind = SAMPLER if SAMPLER != "ldsampler" or (spp & (spp - 1)) == 0 else "multijitter"
    sensor["sampler"] = {"type": kind, "sample_count": int(spp), "seed": int(seed)}
    ms = mi.load_dict({"type": "scene", "integrator": integ, "sensor": sensor, "obj": m})
    img = np.array(mi.render(ms, spp=spp, seed=seed), np.float32)
    rgb, alpha = np.maximum(img[..., :3], 0.0), np.clip(img[..., 3], 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rgb = np.where(alpha[..., None] > 1e-6, rgb / np.maximum(alpha[..., None], 1e-6), 0.0)
    return rgb.astype(np.float32), alpha.astype(np.float32)
