"""The Blender side of the Blender export: runs *inside* Blender's Python (the ``bpy`` module), in its
own interpreter, so it imports only ``bpy``, ``mathutils``, ``numpy`` and the standard library
(never ``ibrush``: Blender's wheel needs numpy < 2, ibrush numpy 2).

``python blender_build.py build JOB.json``  writes the ``.blend`` that ``JOB.json`` describes;
``python blender_build.py render FILE.blend OUT.npy SAMPLES TRANSPARENT``  renders a ``.blend`` with
Cycles on the CPU (SAMPLES 0: the file's own; TRANSPARENT 1: no background) and saves the linear
RGBA image ``(H, W, 4)`` float32, top row first;
``python blender_build.py inspect-gltf FILE.glb OUT.json``  imports a glTF with Blender's importer and
says what it made; ``python blender_build.py inspect-blend FILE.blend OUT.json``  says what a ``.blend``
holds (its lights and world image).

Everything in the job is already in Blender's frame (+Z up) and units (:mod:`ibrush.io.blender`
prepares it): meshes as ``.npz`` (``vertices (n, 3)``, ``faces (m, 3)``, ``normals (n, 3)``), the
camera's ``matrix_world`` (4 x 4, camera looking down its local -Z with +Y up), a material job per
mesh (:mod:`ibrush.io.blender_materials`: Principled BSDF inputs by socket name, or the layered node
setup), the world's standard equirectangular EXR, sun lights by direction *toward*
the light, angular diameter (rad) and strength (irradiance, W/m^2).
"""
import json
import sys

import numpy as np


def _mesh(name, npz_path, material):
    import bpy

    data = np.load(npz_path)
    V, F, N = data["vertices"], data["faces"], data["normals"]
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(V))
    me.vertices.foreach_set("co", V.astype(np.float32).ravel())
    me.loops.add(3 * len(F))
    me.loops.foreach_set("vertex_index", F.astype(np.int32).ravel())
    me.polygons.add(len(F))
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * len(F), 3, dtype=np.int32))
    me.update(calc_edges=True)
    me.validate(clean_customdata=False)
    me.polygons.foreach_set("use_smooth", np.ones(len(F), bool))
    me.normals_split_custom_set_from_vertices(N.astype(np.float32).tolist())  # the exported normals
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    me.materials.append(build_material(name + "_material", material))
    return ob


# --------------------------------------------------------------------------- materials
def _rgba(c):
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


def _principled(mat, job):
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.distribution = job.pop("distribution", "GGX")
    for key, value in job.items():
        bsdf.inputs[key].default_value = _rgba(value) if isinstance(value, list) and len(value) == 3 else value
    return mat


def _view_lut(nt, lut, x, y):
    """A socket holding LUT(dot(N, I)): a linear Color Ramp whose stops sit at ``k / (n - 1)``."""
    geo = nt.nodes.new("ShaderNodeNewGeometry")
    geo.location = (x, y)
    dot = nt.nodes.new("ShaderNodeVectorMath")
    dot.operation = "DOT_PRODUCT"
    dot.location = (x + 200, y)
    nt.links.new(geo.outputs["Normal"], dot.inputs[0])
    nt.links.new(geo.outputs["Incoming"], dot.inputs[1])
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    ramp.location = (x + 400, y)
    ramp.color_ramp.interpolation = "LINEAR"
    els = ramp.color_ramp.elements
    n = len(lut)
    if not 2 <= n <= 32:
        raise ValueError("a Color Ramp holds 2 to 32 stops")
    while len(els) < n:
        els.new(0.5)
    for k, e in enumerate(els):
        e.position = k / (n - 1)
    for k, e in enumerate(sorted(els, key=lambda e: e.position)):  # Blender keeps them sorted by position
        e.color = _rgba(lut[k])
    nt.links.new(dot.outputs["Value"], ramp.inputs["Fac"])
    return ramp.outputs["Color"]


def _scaled(nt, socket, colour, scale, x, y):
    """A socket holding ``socket * scale`` (or the constant ``colour * scale``)."""
    mul = nt.nodes.new("ShaderNodeVectorMath")
    mul.operation = "MULTIPLY"
    mul.location = (x, y)
    if socket is None:
        mul.inputs[0].default_value = tuple(float(v) for v in colour)
    else:
        nt.links.new(socket, mul.inputs[0])
    mul.inputs[1].default_value = (float(scale),) * 3
    return mul.outputs["Vector"]


def _add(nt, a, b, x, y):
    if a is None:
        return b
    add = nt.nodes.new("ShaderNodeAddShader")
    add.location = (x, y)
    nt.links.new(a, add.inputs[0])
    nt.links.new(b, add.inputs[1])
    return add.outputs["Shader"]


def _diffuse(nt, d):
    """colour x LUT(mu_view) x (c Lambert + sum_j s_j Diffuse Toon_j) (+ colour x LUT_on(mu_view) x an
    Oren-Nayar Diffuse BSDF with ``d["oren_nayar"]``); without a LUT the colour alone, without a light
    profile Lambert alone."""
    view = None
    if d.get("lut"):
        mul = nt.nodes.new("ShaderNodeVectorMath")
        mul.operation = "MULTIPLY"
        mul.location = (-400, 300)
        mul.inputs[1].default_value = tuple(float(v) for v in d["color"])
        nt.links.new(_view_lut(nt, d["lut"], -1000, 300), mul.inputs[0])
        view = mul.outputs["Vector"]
    light = d.get("light") or {"lambert": 1.0, "toon": []}
    diff = nt.nodes.new("ShaderNodeBsdfDiffuse")
    diff.location = (-200, 300)
    diff.inputs["Roughness"].default_value = float(d.get("roughness", 0.0))
    nt.links.new(_scaled(nt, view, d["color"], light["lambert"], -300, 450), diff.inputs["Color"])
    shader = diff.outputs["BSDF"]
    for j, (size, smooth, scale) in enumerate(light["toon"]):
        if scale <= 0.0:
            continue
        toon = nt.nodes.new("ShaderNodeBsdfToon")
        toon.component = "DIFFUSE"
        toon.location = (-200, 600 + 150 * j)
        toon.inputs["Size"].default_value = float(size)
        toon.inputs["Smooth"].default_value = float(smooth)
        nt.links.new(_scaled(nt, view, d["color"], scale, -400, 600 + 150 * j), toon.inputs["Color"])
        shader = _add(nt, shader, toon.outputs["BSDF"], 0, 600 + 150 * j)
    on = d.get("oren_nayar")
    if on:   # colour x LUT_on(mu_view) x an Oren-Nayar Diffuse BSDF (principled's retro-reflection)
        mul = nt.nodes.new("ShaderNodeVectorMath")
        mul.operation = "MULTIPLY"
        mul.location = (-400, 0)
        mul.inputs[1].default_value = tuple(float(v) for v in d["color"])
        nt.links.new(_view_lut(nt, on["lut"], -1000, 0), mul.inputs[0])
        rough = nt.nodes.new("ShaderNodeBsdfDiffuse")
        rough.location = (-200, 0)
        rough.inputs["Roughness"].default_value = float(on["roughness"])
        nt.links.new(mul.outputs["Vector"], rough.inputs["Color"])
        shader = _add(nt, shader, rough.outputs["BSDF"], 0, 0)
    return shader


def _lobe(nt, lobe, x, y):
    """One specular lobe of a layered job (see ibrush/io/blender_materials.py), times its weight."""
    f = lobe["fresnel"]
    if f == "NONE":  # a Glossy BSDF: Fresnel 1
        n = nt.nodes.new("ShaderNodeBsdfGlossy")
        n.inputs["Color"].default_value = _rgba(lobe["color"])
    elif f == "GLASS":  # the exact dielectric Fresnel with either distribution; refraction goes inside
        n = nt.nodes.new("ShaderNodeBsdfGlass")
        n.inputs["IOR"].default_value = float(lobe["ior"][0])
        n.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    elif f == "PRINCIPLED_DIELECTRIC":  # a black-base Principled BSDF: its dielectric lobe alone
        n = nt.nodes.new("ShaderNodeBsdfPrincipled")
        n.inputs["Base Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        n.inputs["IOR"].default_value = float(lobe["ior"][0])
    else:  # a Metallic BSDF: PHYSICAL_CONDUCTOR (eta, k) or F82 (colour, edge tint)
        n = nt.nodes.new("ShaderNodeBsdfMetallic")
        n.fresnel_type = f
        if f == "PHYSICAL_CONDUCTOR":
            n.inputs["IOR"].default_value = tuple(float(v) for v in lobe["ior"])
            n.inputs["Extinction"].default_value = tuple(float(v) for v in lobe["extinction"])
        else:
            n.inputs["Base Color"].default_value = _rgba(lobe["color"])
            n.inputs["Edge Tint"].default_value = _rgba(lobe.get("edge_tint", [1.0, 1.0, 1.0]))
    n.distribution = lobe.get("distribution", "GGX")
    n.inputs["Roughness"].default_value = float(lobe["roughness"])
    n.location = (x, y)
    out = n.outputs["BSDF"]
    w = float(lobe.get("weight", 1.0))
    if w < 1.0:  # a Mix Shader against nothing: w times the lobe
        mix = nt.nodes.new("ShaderNodeMixShader")
        mix.inputs["Fac"].default_value = w
        mix.location = (x + 250, y)
        nt.links.new(out, mix.inputs[2])
        out = mix.outputs["Shader"]
    return out


def build_material(name, job):
    """A Blender material from a material job (ibrush/io/blender_materials.py): one Principled BSDF
    (``kind`` "principled") or the sum of a diffuse term and specular lobes (``kind`` "layered")."""
    import bpy

    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    job = dict(job)
    if job.pop("kind", "principled") == "principled":
        return _principled(mat, job)
    nt = mat.node_tree
    nt.nodes.remove(nt.nodes["Principled BSDF"])
    shader = _diffuse(nt, job["diffuse"]) if job.get("diffuse") else None
    for i, lobe in enumerate(job.get("specular", [])):
        shader = _add(nt, shader, _lobe(nt, lobe, -450, -200 * i), 150, 100 - 150 * i)
    if shader is not None:
        nt.links.new(shader, nt.nodes["Material Output"].inputs["Surface"])
    return mat


def _world(job):
    import bpy

    w = bpy.data.worlds.new("ibrush_env")
    bpy.context.scene.world = w
    w.use_nodes = True
    nt = w.node_tree
    img = bpy.data.images.load(job["env"])
    img.colorspace_settings.name = "Linear Rec.709"
    img.pack()  # the .blend carries its environment
    tex = nt.nodes.new("ShaderNodeTexEnvironment")
    tex.image = img
    tex.interpolation = "Linear"
    tex.projection = "EQUIRECTANGULAR"
    bg = nt.nodes["Background"]
    bg.inputs["Strength"].default_value = 1.0
    nt.links.new(tex.outputs["Color"], bg.inputs["Color"])


def _sun(s):
    import bpy
    import mathutils

    light = bpy.data.lights.new(s["name"], "SUN")
    light.angle = s["angle"]
    light.energy = s["strength"]
    light.color = s["color"]
    ob = bpy.data.objects.new(s["name"], light)
    ob.rotation_mode = "QUATERNION"
    ob.rotation_quaternion = mathutils.Vector(s["direction"]).to_track_quat("Z", "Y")  # light shines down -Z
    bpy.context.scene.collection.objects.link(ob)


def _camera(c):
    import bpy
    import mathutils

    cam = bpy.data.cameras.new("camera")
    cam.sensor_fit = c["sensor_fit"]
    if c["sensor_fit"] == "VERTICAL":
        cam.angle_y = c["angle"]
    else:
        cam.angle_x = c["angle"]
    cam.clip_start = c["clip_start"]
    cam.clip_end = c["clip_end"]
    ob = bpy.data.objects.new("camera", cam)
    ob.matrix_world = mathutils.Matrix(c["matrix_world"])
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.scene.camera = ob


def build(job_path):
    import bpy

    with open(job_path) as fh:
        job = json.load(fh)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.name = job.get("name", "ibrush")
    for m in job["meshes"]:
        _mesh(m["name"], m["npz"], dict(m["material"]))
    _world(job)
    for s in job["suns"]:
        _sun(s)
    _camera(job["camera"])
    r = job["render"]
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = r["samples"]
    sc.cycles.use_denoising = False
    if r.get("max_bounces") is not None:
        sc.cycles.max_bounces = r["max_bounces"]
    sc.cycles.pixel_filter_type = "BOX"  # as the Mitsuba export's box filter
    sc.cycles.filter_width = 1.0
    sc.render.resolution_x, sc.render.resolution_y = job["camera"]["resolution"]
    sc.render.resolution_percentage = 100
    sc.view_settings.view_transform = "Standard"
    bpy.ops.wm.save_as_mainfile(filepath=job["output"], compress=True)


def render(blend_path, out_path, samples=None, transparent=True):
    import bpy

    bpy.ops.wm.open_mainfile(filepath=blend_path)
    sc = bpy.context.scene
    if samples:
        sc.cycles.samples = int(samples)
    sc.cycles.device = "CPU"
    sc.render.film_transparent = bool(transparent)
    sc.render.image_settings.file_format = "OPEN_EXR"
    sc.render.image_settings.color_mode = "RGBA"
    sc.render.image_settings.color_depth = "32"
    exr = out_path + ".exr"
    sc.render.filepath = exr
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(exr)
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    np.save(out_path, px.reshape(h, w, 4)[::-1].copy())  # Blender's buffer is bottom-up


def inspect_gltf(glb_path, out_path):
    """Import a glTF with Blender's own importer and write what it made (JSON): per mesh object its
    name, vertex count, attribute names and the mean of its colour attribute (Blender-frame data)."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=glb_path)
    out = []
    for ob in bpy.data.objects:
        if ob.type != "MESH":
            continue
        me = ob.data
        item = {"name": ob.name, "vertices": len(me.vertices), "attributes": sorted(a.name for a in me.attributes),
                "color_attributes": [a.name for a in me.color_attributes],
                "unlit": [bool(m.node_tree and any(n.type == "BSDF_PRINCIPLED" for n in m.node_tree.nodes)) is False
                          for m in me.materials]}
        if me.color_attributes:
            ca = me.color_attributes[0]
            buf = np.empty(len(ca.data) * 4, np.float32)
            ca.data.foreach_get("color", buf)
            col = buf.reshape(-1, 4)[:, :3]
            if ca.domain == "CORNER":  # one colour per loop: back to one per vertex
                vi = np.empty(len(me.loops), np.int32)
                me.loops.foreach_get("vertex_index", vi)
                per_vertex = np.zeros((len(me.vertices), 3), np.float32)
                per_vertex[vi] = col
                col = per_vertex
            item["color_domain"] = ca.domain
            item["mean_color"] = col.mean(0).tolist()
        out.append(item)
    with open(out_path, "w") as fh:
        json.dump(out, fh)


def inspect_blend(blend_path, out_path):
    """Open a ``.blend`` and write what it holds (JSON): its lights (name, type, the direction toward
    the light in Blender's frame, energy, angle, colour) and its world's environment image (name, size)."""
    import bpy
    import mathutils

    bpy.ops.wm.open_mainfile(filepath=blend_path)
    lights = []
    for ob in bpy.data.objects:
        if ob.type == "LIGHT":
            to_light = ob.matrix_world.to_3x3() @ mathutils.Vector((0.0, 0.0, 1.0))  # a light shines down -Z
            lights.append({"name": ob.name, "type": ob.data.type, "direction": list(to_light.normalized()),
                           "energy": ob.data.energy, "angle": getattr(ob.data, "angle", None),
                           "color": list(ob.data.color)})
    w = bpy.context.scene.world
    nodes = w.node_tree.nodes if w and w.use_nodes else []
    images = [{"name": n.image.name, "size": list(n.image.size)} for n in nodes if n.type == "TEX_ENVIRONMENT" and n.image]
    with open(out_path, "w") as fh:
        json.dump({"lights": lights, "world_images": images}, fh)


if __name__ == "__main__":
    if sys.argv[1] == "build":
        build(sys.argv[2])
    elif sys.argv[1] == "render":
        render(sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5] == "1")
    elif sys.argv[1] == "inspect-gltf":
        inspect_gltf(sys.argv[2], sys.argv[3])
    elif sys.argv[1] == "inspect-blend":
        inspect_blend(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit(f"unknown mode {sys.argv[1]!r}")
