"""The Blender side of the Blender export: runs *inside* Blender's Python (the ``bpy`` module), in its
own interpreter, so it imports only ``bpy``, ``mathutils``, ``numpy`` and the standard library
(never ``ibrush``: Blender's wheel needs numpy < 2, ibrush numpy 2).

``python blender_build.py build JOB.json``  writes the ``.blend`` that ``JOB.json`` describes;
``python blender_build.py render FILE.blend OUT.npy SAMPLES TRANSPARENT``  renders a ``.blend`` with
Cycles on the CPU (SAMPLES 0: the file's own; TRANSPARENT 1: no background) and saves the linear
RGBA image ``(H, W, 4)`` float32, top row first;
``python blender_build.py inspect-gltf FILE.glb OUT.json``  imports a glTF with Blender's importer and
says what it made.

Everything in the job is already in Blender's frame (+Z up) and units (:mod:`ibrush.io.blender`
prepares it): meshes as ``.npz`` (``vertices (n, 3)``, ``faces (m, 3)``, ``normals (n, 3)``), the
camera's ``matrix_world`` (4 x 4, camera looking down its local -Z with +Y up), Principled BSDF
inputs by socket name, the world's standard equirectangular EXR, sun lights by direction *toward*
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
    mat = bpy.data.materials.new(name + "_material")
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.distribution = material.pop("distribution", "GGX")
    for key, value in material.items():
        bsdf.inputs[key].default_value = tuple(value) + (1.0,) if isinstance(value, list) and len(value) == 3 \
            else value
    me.materials.append(mat)
    return ob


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


if __name__ == "__main__":
    if sys.argv[1] == "build":
        build(sys.argv[2])
    elif sys.argv[1] == "render":
        render(sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5] == "1")
    elif sys.argv[1] == "inspect-gltf":
        inspect_gltf(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit(f"unknown mode {sys.argv[1]!r}")
