"""The second renderer: Blender's Cycles (the PyPI module `bpy`, on the CPU)
draws the frames a scene description holds (`handover sim images --scene`
writes DIR/scene.jsonl; the schema is docs/scene-description.md) and writes
what the ray caster writes for them:

    OUT/images/NAME.png   8-bit sRGB colour
    OUT/images/NAME.xml   Pascal VOC as labelImg writes it (thumb_tip,
                          finger_tip, object), from Blender's own label pass
    OUT/depth/NAME.png    16-bit depth in millimetres (0 = no reading),
                          at the description's depth size
    OUT/labels/NAME.png   8-bit label per colour pixel (the description's
                          label values; 0 = backdrop)
    OUT/index.csv         each frame's trial and truth, as `sim images` writes it
    OUT/render.json       what rendered them (bpy version, samples, seed)

The geometry is the description's (the same posed hand, object, forearm and
backdrop plane); light transport, materials and the sensor are Blender's:
path-traced soft light and shadows, a principled BSDF per label, and with
--randomise the domain randomisation of Tobin et al. 2017 and Tremblay et
al. 2018 (materials and skin tones, object textures, distractors, light
count, colour temperature, size and strength, camera exposure, white
balance, gamma, shot and read noise, blur, vignetting and JPEG).

    python -m venv target/bpy && target/bpy/bin/pip install -r training/blender/requirements.txt
    target/bpy/bin/python training/blender/render_scene.py DIR/scene.jsonl --out OUT [--samples 32] [--randomise SEED]

Labels are a second Cycles pass through the same camera (every solid an
emitter of its label, one sample at each pixel's centre), so a box in the
VOC file is where Blender drew the part, never copied from the ray caster;
depth is a third pass through the depth camera's intrinsics, each solid an
emitter of its camera-plane distance, one sample at each depth pixel's
centre (the description's convention: centres at whole numbers; it read
within a median 0.05 mm of per-pixel ray casts on the committed samples,
15x faster). `--jobs N` draws on N processes, `--resume` keeps the frames
a stopped run drew whole; a session's description
(`handover sim session --scene`) draws the same way.
bpy is large (about 500 MB) and stays out of CI; the committed samples in
docs/blender-samples/ keep tests/scene_description.rs honest without it.
"""

import argparse
import io
import json
import math
import os
import sys
import time

import numpy as np
from PIL import Image, ImageFilter

import bpy  # noqa: E402  (after argparse so --help works without a scene)
import bmesh
from mathutils import Vector

# Version 2 added the noise backdrop and the distractor label (9); a version
# 1 file is a version 2 file without them.
SCHEMA, VERSIONS = "handover-scene", (1, 2)
MIN_TIP_PIXELS_320X180 = 10  # as src/sim/render/scene.rs
THUMB, FINGERS, OBJECT, FOREARM, DISTRACTOR = 2, (3, 4, 5, 6), 1, 8, 9


def read_header(path):
    with open(path) as f:
        first = f.readline()
    if not first.strip():
        sys.exit(f"{path}: empty")
    header = json.loads(first)
    if header.get("schema") != SCHEMA or header.get("version") not in VERSIONS:
        sys.exit(f"{path}:1: schema {header.get('schema')!r} version {header.get('version')}, "
                 f"not {SCHEMA!r} version {VERSIONS[0]} to {VERSIONS[-1]}")
    return header


def frames_of(path, keep=lambda n: True):
    """The frames of a description, one at a time (a session's description
    is gigabytes): those whose position n (0-based) `keep` wants parsed,
    the others None."""
    with open(path) as f:
        f.readline()
        n = 0
        for lineno, line in enumerate(f, start=2):
            if not line.strip():
                continue
            if keep(n):
                try:
                    yield json.loads(line)
                except json.JSONDecodeError as e:
                    sys.exit(f"{path}:{lineno}: {e}")
            else:
                yield None
            n += 1


def read_description(path):
    return read_header(path), list(frames_of(path))


# ---- the scene in Blender -------------------------------------------------

def reset(samples, threads):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = samples
    sc.cycles.use_denoising = False
    sc.render.threads_mode = "FIXED"
    sc.render.threads = threads
    sc.view_settings.view_transform = "Standard"
    sc.render.image_settings.file_format = "PNG"
    sc.render.image_settings.color_mode = "RGB"
    sc.render.film_transparent = False
    return sc


def camera(sc, k):
    """A pinhole camera at the origin looking along +z with y down (OpenCV),
    as the description's frame: Blender's camera looks along its -z with y
    up, so it is turned half a turn about x. fx = fy is assumed (the Gen3's
    differ by 0.07 %)."""
    cam = bpy.data.cameras.new("camera")
    intrinsics(sc, cam, k)
    cam.clip_start, cam.clip_end = 0.01, 50.0
    obj = bpy.data.objects.new("camera", cam)
    obj.rotation_euler = (math.pi, 0.0, 0.0)
    sc.collection.objects.link(obj)
    sc.camera = obj
    return obj


def intrinsics(sc, cam, k):
    """The image size and pinhole of intrinsics k on Blender's camera."""
    w, h = k["width"], k["height"]
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = 36.0
    cam.lens = k["fx"] * 36.0 / w
    # Blender's pixel centres sit at +0.5; the description's at whole numbers.
    cx, cy = k["cx"] + 0.5, k["cy"] + 0.5
    # A shift moves the view, so a principal point left of (above) the
    # centre is a view moved right (down), in units of the width.
    cam.shift_x = (w / 2 - cx) / w
    cam.shift_y = (cy - h / 2) / w
    sc.render.resolution_x, sc.render.resolution_y = w, h
    sc.render.resolution_percentage = 100


def material(name, albedo, roughness=0.5, specular=0.5, subsurface=0.0, texture=None):
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    bsdf = m.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*albedo, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["Specular IOR Level"].default_value = specular
    if subsurface > 0:
        bsdf.inputs["Subsurface Weight"].default_value = subsurface
        bsdf.inputs["Subsurface Radius"].default_value = (0.01, 0.004, 0.002)
    if texture is not None:
        texture(m.node_tree, bsdf, albedo)
    return m


def link(sc, name, mesh, mat, label, smooth):
    obj = bpy.data.objects.new(name, mesh)
    obj["label"] = label
    mesh.materials.append(mat)
    if smooth:
        for p in mesh.polygons:
            p.use_smooth = True
    sc.collection.objects.link(obj)
    return obj


def mesh_from(name, verts, faces):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in verts], [], [tuple(map(int, f)) for f in faces])
    me.update()
    return me


def uv_sphere(r, stretch=0.0, rings=16, segments=24):
    """A sphere of radius r about the origin along z; with `stretch`, its
    halves pulled apart by that much (a capsule of that length)."""
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=segments, v_segments=rings, radius=r)
    for v in bm.verts:
        if v.co.z > 1e-9:
            v.co.z += stretch / 2
        elif v.co.z < -1e-9:
            v.co.z -= stretch / 2
    me = bpy.data.meshes.new("solid")
    bm.to_mesh(me)
    bm.free()
    return me


def cylinder(r, length):
    bm = bmesh.new()
    bmesh.ops.create_cone(bm, cap_ends=True, segments=32, radius1=r, radius2=r, depth=length)
    me = bpy.data.meshes.new("solid")
    bm.to_mesh(me)
    bm.free()
    return me


def along(obj, a, b):
    a, b = Vector(a), Vector(b)
    d = b - a
    obj.location = (a + b) / 2
    obj.rotation_mode = "QUATERNION"
    obj.rotation_quaternion = Vector((0, 0, 1)).rotation_difference(d.normalized() if d.length > 1e-12 else Vector((0, 0, 1)))


def solid(sc, s, mat):
    shape, label = s["shape"], s["label"]
    if shape == "sphere":
        obj = link(sc, "sphere", uv_sphere(s["r"]), mat, label, True)
        obj.location = s["c"]
    elif shape == "capsule":
        length = (Vector(s["b"]) - Vector(s["a"])).length
        obj = link(sc, "capsule", uv_sphere(s["r"], stretch=length), mat, label, True)
        along(obj, s["a"], s["b"])
    elif shape == "cylinder":
        length = (Vector(s["b"]) - Vector(s["a"])).length
        obj = link(sc, "cylinder", cylinder(s["r"], length), mat, label, False)
        for p in obj.data.polygons:
            p.use_smooth = len(p.vertices) == 4  # the side, not the caps
        along(obj, s["a"], s["b"])
    elif shape == "cuboid":
        c, axes, half = np.array(s["c"]), np.array(s["axes"]), np.array(s["half"])
        corners = [c + sum(sg * half[k] * axes[k] for k, sg in enumerate(signs))
                   for signs in [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]]
        faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
        obj = link(sc, "cuboid", mesh_from("cuboid", corners, faces), mat, label, False)
        # The winding above is not checked per axis handedness: recompute outward normals.
        bm = bmesh.new()
        bm.from_mesh(obj.data)
        bmesh.ops.recalc_face_normals(bm, faces=bm.faces)
        bm.to_mesh(obj.data)
        bm.free()
    elif shape == "mesh":
        me = mesh_from("mesh", s["positions"], s["triangles"])
        obj = link(sc, "mesh", me, mat, label, True)
        me.normals_split_custom_set_from_vertices([tuple(n) for n in s["normals"]])
    else:
        sys.exit(f"unknown solid shape {shape!r}")
    return obj


def backdrop(sc, b, rng, randomise, warm):
    n = Vector(b["normal"]).normalized()
    plane = mesh_from("backdrop", [(-10, -10, 0), (10, -10, 0), (10, 10, 0), (-10, 10, 0)], [(0, 1, 2, 3)])
    base, second = b["base"], b["second"]
    if randomise and warm is not None and warm.uniform() < 0.35:
        # A wall in skin, sand or ochre tones: warm patches that are not hands.
        shade = warm.uniform(0.5, 1.2)
        base, second = ([min(1.0, c * shade) for c in skin_tone(warm)] for _ in range(2))
    pat = b["pattern"]

    def texture(tree, bsdf, _albedo):
        nodes, links = tree.nodes, tree.links
        coord = nodes.new("ShaderNodeTexCoord")
        sep = nodes.new("ShaderNodeSeparateXYZ")
        links.new(coord.outputs["Object"], sep.inputs[0])
        mix = nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.inputs[6].default_value = (*base, 1)
        mix.inputs[7].default_value = (*second, 1)
        kind = pat["kind"]
        if kind in ("stripes", "gradient"):
            a = pat["angle_rad"]
            along_x = nodes.new("ShaderNodeMath"); along_x.operation = "MULTIPLY"
            along_x.inputs[1].default_value = math.cos(a)
            along_y = nodes.new("ShaderNodeMath"); along_y.operation = "MULTIPLY"
            along_y.inputs[1].default_value = math.sin(a)
            links.new(sep.outputs["X"], along_x.inputs[0])
            links.new(sep.outputs["Y"], along_y.inputs[0])
            s = nodes.new("ShaderNodeMath"); s.operation = "ADD"
            links.new(along_x.outputs[0], s.inputs[0]); links.new(along_y.outputs[0], s.inputs[1])
            scale = nodes.new("ShaderNodeMath"); scale.operation = "DIVIDE"
            scale.inputs[1].default_value = pat["period_m"] if kind == "stripes" else pat["span_m"]
            links.new(s.outputs[0], scale.inputs[0])
            if kind == "stripes":
                frac = nodes.new("ShaderNodeMath"); frac.operation = "FRACT"
                links.new(scale.outputs[0], frac.inputs[0])
                step = nodes.new("ShaderNodeMath"); step.operation = "GREATER_THAN"
                step.inputs[1].default_value = 0.5
                links.new(frac.outputs[0], step.inputs[0])
                links.new(step.outputs[0], mix.inputs[0])
            else:
                shift = nodes.new("ShaderNodeMath"); shift.operation = "ADD"; shift.use_clamp = True
                shift.inputs[1].default_value = 0.5
                links.new(scale.outputs[0], shift.inputs[0])
                links.new(shift.outputs[0], mix.inputs[0])
        elif kind == "tiles":
            brick = nodes.new("ShaderNodeTexBrick")
            brick.inputs["Color1"].default_value = (*base, 1)
            brick.inputs["Color2"].default_value = (*base, 1)
            brick.inputs["Mortar"].default_value = (*second, 1)
            brick.inputs["Scale"].default_value = 1.0
            brick.inputs["Brick Width"].default_value = pat["w_m"]
            brick.inputs["Row Height"].default_value = pat["h_m"]
            links.new(coord.outputs["Object"], brick.inputs["Vector"])
            links.new(brick.outputs["Color"], bsdf.inputs["Base Color"])
            return
        elif kind == "noise":
            # Blender's own noise at the description's cell size (not the ray
            # caster's lattice: the two renderers differ in texture too).
            noise = nodes.new("ShaderNodeTexNoise")
            noise.inputs["Scale"].default_value = 1.0 / pat["cell_m"]
            noise.inputs["Detail"].default_value = 2.0
            links.new(coord.outputs["Object"], noise.inputs["Vector"])
            links.new(noise.outputs["Fac"], mix.inputs[0])
        else:
            mix.inputs[0].default_value = 0.0
        if randomise:
            # Texture on the wall: a little noise in its colour.
            noise = nodes.new("ShaderNodeTexNoise")
            noise.inputs["Scale"].default_value = rng.uniform(2, 40)
            links.new(coord.outputs["Object"], noise.inputs["Vector"])
            over = nodes.new("ShaderNodeMix"); over.data_type = "RGBA"; over.blend_type = "OVERLAY"
            over.inputs[0].default_value = rng.uniform(0.0, 0.4)
            links.new(mix.outputs[2], over.inputs[6]); links.new(noise.outputs["Color"], over.inputs[7])
            links.new(over.outputs[2], bsdf.inputs["Base Color"])
        else:
            links.new(mix.outputs[2], bsdf.inputs["Base Color"])

    mat = material("backdrop", base, roughness=0.9, specular=0.2, texture=texture)
    obj = link(sc, "backdrop", plane, mat, 0, False)
    obj.location = -b["distance_m"] * n
    obj.rotation_mode = "QUATERNION"
    obj.rotation_quaternion = Vector((0, 0, 1)).rotation_difference(n)


def kelvin_rgb(k):
    """Approximate blackbody colour (Tanner Helland's fit), linear-ish 0..1."""
    t = k / 100.0
    r = 1.0 if t <= 66 else min(1.0, 1.2929 * (t - 60) ** -0.1332)
    g = min(1.0, 0.3901 * math.log(t) - 0.6318) if t <= 66 else min(1.0, 1.1299 * (t - 60) ** -0.0755)
    b = 1.0 if t >= 66 else (0.0 if t <= 19 else min(1.0, 0.5432 * math.log(t - 10) - 1.1963))
    return (max(r, 0.0), max(g, 0.0), max(b, 0.0))


def lights(sc, light, rng, randomise):
    """The description's light: a sun toward `to_light` of strength pi x
    intensity (Lambert's albedo x intensity x cos) and a uniform world of
    `ambient`; with --randomise, 1-3 suns of random size (hard to soft
    shadows), colour temperature and strength, and a tinted world."""
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    amb = light["ambient"] * (rng.uniform(0.5, 1.6) if randomise else 1.0)
    tint = kelvin_rgb(rng.uniform(4000, 9000)) if randomise else (1, 1, 1)
    bg.inputs["Color"].default_value = (*tint, 1)
    bg.inputs["Strength"].default_value = amb
    sc.world = world
    count = rng.integers(1, 4) if randomise else 1
    for i in range(count):
        to = Vector(light["to_light"]).normalized()
        strength = math.pi * light["intensity"]
        if i > 0 or randomise:
            if i > 0:
                to = Vector((rng.uniform(-0.8, 0.8), -rng.uniform(0.1, 1.0), -rng.uniform(0.2, 1.0))).normalized()
            strength *= rng.uniform(0.4, 1.5) / (1 if i == 0 else 2)
        sun = bpy.data.lights.new(f"sun{i}", "SUN")
        sun.energy = strength
        sun.angle = rng.uniform(0.0, 0.5) if randomise else 0.02
        sun.color = kelvin_rgb(rng.uniform(2700, 7500)) if randomise else (1, 1, 1)
        obj = bpy.data.objects.new(f"sun{i}", sun)
        obj.rotation_mode = "QUATERNION"
        obj.rotation_quaternion = Vector((0, 0, 1)).rotation_difference(to)
        sc.collection.objects.link(obj)


def skin_tone(rng):
    """Linear albedo of a skin tone, light to dark."""
    t = rng.uniform(0, 1)
    light, dark = np.array([0.75, 0.52, 0.42]), np.array([0.12, 0.06, 0.035])
    return tuple(float(c) for c in (light * (1 - t) + dark * t) ** 1.0)


def object_texture(rng):
    """A printed label or mottled surface on the object (randomised)."""
    scale, ink = rng.uniform(3, 60), tuple(float(c) for c in rng.uniform(0, 1, 3))
    kind = rng.integers(0, 3)

    def texture(tree, bsdf, albedo):
        nodes, links = tree.nodes, tree.links
        coord = nodes.new("ShaderNodeTexCoord")
        tex = nodes.new("ShaderNodeTexChecker" if kind == 0 else ("ShaderNodeTexWave" if kind == 1 else "ShaderNodeTexVoronoi"))
        tex.inputs["Scale"].default_value = scale
        links.new(coord.outputs["Object"], tex.inputs["Vector"])
        mix = nodes.new("ShaderNodeMix"); mix.data_type = "RGBA"
        mix.inputs[6].default_value = (*albedo, 1)
        mix.inputs[7].default_value = (*ink, 1)
        out = tex.outputs["Fac"] if "Fac" in tex.outputs else tex.outputs["Distance"]
        links.new(out, mix.inputs[0])
        links.new(mix.outputs[2], bsdf.inputs["Base Color"])

    return texture


def build(sc, header, frame, rng, randomise, warm):
    """`warm` (--warm-clutter) draws the skin-toned walls and clutter: a
    stream of its own, so `rng`'s draws, and the sets randomised without it,
    keep their values. None: no warm walls or clutter."""
    camera(sc, header["camera"]["color"])
    backdrop(sc, frame["backdrop"], rng, randomise, warm)
    lights(sc, frame["light"], rng, randomise)
    mats = {}
    skin = skin_tone(rng) if randomise else None
    sleeve = tuple(float(c) for c in rng.uniform(0.02, 0.9, 3)) if randomise else None
    for i, s in enumerate(frame["solids"]):
        label, albedo = s["label"], tuple(s["albedo"])
        key = (label, albedo)
        if key not in mats:
            if not randomise:
                mats[key] = material(f"m{label}", albedo, roughness=0.45 if label == OBJECT else 0.55)
            elif label == OBJECT:
                mats[key] = material("object", albedo, roughness=rng.uniform(0.05, 0.8),
                                     specular=rng.uniform(0.2, 0.9),
                                     texture=object_texture(rng) if rng.uniform() < 0.6 else None)
            elif label == FOREARM:
                mats[key] = material("forearm", sleeve, roughness=rng.uniform(0.4, 1.0))
            elif label == DISTRACTOR:
                # The ray caster's clutter keeps its colour (half are skin-toned).
                mats[key] = material("clutter", albedo, roughness=rng.uniform(0.2, 1.0),
                                     subsurface=rng.uniform(0.0, 0.2))
            else:
                # Skin (nails keep their own albedo's lightness over the tone).
                tone = skin if sum(albedo) < 2.2 else tuple(min(1.0, c * 1.3) for c in skin)
                mats[key] = material(f"skin{label}", tone, roughness=rng.uniform(0.35, 0.7),
                                     specular=rng.uniform(0.3, 0.6), subsurface=rng.uniform(0.0, 0.3))
        solid(sc, s, mats[key])
    if randomise:
        # Distractors behind the object: clutter the wall and the scene.
        for k in range(rng.integers(0, 5)):
            c = (rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4), rng.uniform(0.5, 1.5))
            r = rng.uniform(0.02, 0.12)
            me = uv_sphere(r) if rng.uniform() < 0.5 else cylinder(r, rng.uniform(0.05, 0.3))
            colour = tuple(float(x) for x in rng.uniform(0, 1, 3))
            if warm is not None and warm.uniform() < 0.5:
                colour = skin_tone(warm)
            m = material(f"distractor{k}", colour, roughness=rng.uniform(0, 1))
            obj = link(sc, f"distractor{k}", me, m, 0, True)
            obj.location = c
            obj.rotation_euler = tuple(rng.uniform(0, math.tau, 3))


# ---- labels through Blender's camera, depth by ray casts ---------------------

def label_pass(sc, path):
    """Each pixel's label as Blender's own camera sees it: every solid an
    emitter of its label's value (the rest black), one sample at the pixel
    centre, written raw. So a camera model that disagrees with the
    description's intrinsics shows in the labels, not only in the colours."""
    emit = {}
    for obj in sc.objects:
        if obj.type != "MESH":
            continue
        label = int(obj.get("label", 0))
        if label not in emit:
            m = bpy.data.materials.new(f"label{label}")
            m.use_nodes = True
            nodes = m.node_tree.nodes
            nodes.clear()
            e = nodes.new("ShaderNodeEmission")
            e.inputs["Color"].default_value = (label / 16.0, 0.0, 0.0, 1.0)
            out = nodes.new("ShaderNodeOutputMaterial")
            m.node_tree.links.new(e.outputs[0], out.inputs["Surface"])
            emit[label] = m
        for slot in obj.material_slots:
            slot.material = emit[label]
    sc.world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    sc.cycles.samples = 1
    sc.cycles.filter_width = 0.01
    sc.cycles.max_bounces = 0
    sc.view_settings.view_transform = "Raw"
    sc.render.filepath = path
    bpy.ops.render.render(write_still=True)
    red = np.asarray(Image.open(path).convert("RGB"))[..., 0].astype(np.float64)
    os.remove(path)
    return np.round(red * 16.0 / 255.0).astype(np.uint8)


DEPTH_SCALE_M = 10.0  # the depth pass's 16-bit value 65535 is this far


def depth_pass(sc, k, path):
    """Per pixel centre of intrinsics k: the hit's z (m, 0 = nothing), as
    a ray cast finds it but by Cycles: every solid an emitter of its own
    camera-plane distance (Camera Data's View Z Depth), one sample at each
    pixel's centre, no bounces, written as 16-bit raw (0.15 mm a step).
    Run after the label pass (which sets one sample, no bounces, no world)."""
    intrinsics(sc, sc.camera.data, k)
    m = bpy.data.materials.new("depth")
    m.use_nodes = True
    nodes, links = m.node_tree.nodes, m.node_tree.links
    nodes.clear()
    data = nodes.new("ShaderNodeCameraData")
    scale = nodes.new("ShaderNodeMath")
    scale.operation = "DIVIDE"
    scale.inputs[1].default_value = DEPTH_SCALE_M
    links.new(data.outputs["View Z Depth"], scale.inputs[0])
    grey = nodes.new("ShaderNodeCombineColor")
    for c in range(3):
        links.new(scale.outputs[0], grey.inputs[c])
    e = nodes.new("ShaderNodeEmission")
    links.new(grey.outputs[0], e.inputs["Color"])
    out = nodes.new("ShaderNodeOutputMaterial")
    links.new(e.outputs[0], out.inputs["Surface"])
    for obj in sc.objects:
        for slot in obj.material_slots:
            slot.material = m
    sc.render.dither_intensity = 0.0
    sc.render.image_settings.color_mode = "BW"
    sc.render.image_settings.color_depth = "16"
    sc.render.filepath = path
    bpy.ops.render.render(write_still=True)
    v = np.asarray(Image.open(path)).astype(np.float64)
    os.remove(path)
    return v * DEPTH_SCALE_M / 65535.0


def sensor_depth(z, cam, sensor, rng):
    """The description's depth sensor on Blender's depth: z² noise, random
    and edge dropouts (a neighbour over 2 cm away), millimetres."""
    out = z.copy()
    out += rng.normal(0, 1, z.shape) * sensor["depth_noise_per_m2"] * z * z
    jump = np.zeros(z.shape, bool)
    for axis in (0, 1):
        d = np.abs(np.diff(z, axis=axis)) > 0.02
        if axis == 0:
            jump[1:, :] |= d; jump[:-1, :] |= d
        else:
            jump[:, 1:] |= d; jump[:, :-1] |= d
    drop = (rng.uniform(0, 1, z.shape) < sensor["dropout"]) | (jump & (rng.uniform(0, 1, z.shape) < sensor["edge_dropout"]))
    out[drop] = 0
    out[(out < cam["min_depth_m"]) | (out > cam["max_depth_m"])] = 0
    return np.round(out * 1000).clip(0, 65535).astype(np.uint16)


def camera_effects(rgb, sensor, rng, randomise):
    """Sensor noise on the 8-bit image; with --randomise the camera's own:
    exposure, white balance, gamma, shot and read noise, blur, vignetting, JPEG."""
    img = rgb.astype(np.float64)
    if randomise:
        img *= rng.uniform(0.6, 1.5)                       # exposure
        img *= rng.uniform(0.85, 1.15, 3)                  # white balance
        img = 255 * (np.clip(img, 0, 255) / 255) ** rng.uniform(0.8, 1.25)  # gamma
        h, w = img.shape[:2]
        yy, xx = np.mgrid[0:h, 0:w]
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        img *= (1 - rng.uniform(0, 0.4) * r2)[..., None]    # vignetting
        shot = rng.uniform(0, 0.6)
        img += rng.normal(0, 1, img.shape) * np.sqrt(np.clip(img, 0, None)) * shot
        img += rng.normal(0, rng.uniform(0.5, 4), img.shape)  # read noise
    else:
        img += rng.normal(0, sensor["color_noise"], img.shape)
    out = Image.fromarray(np.clip(np.round(img), 0, 255).astype(np.uint8))
    if (randomise and rng.uniform() < 0.4) or (not randomise and sensor["blur"]):
        out = out.filter(ImageFilter.GaussianBlur(rng.uniform(0.4, 1.2) if randomise else 0.6))
    if randomise and rng.uniform() < 0.5:
        buf = io.BytesIO()
        out.save(buf, "JPEG", quality=int(rng.integers(35, 95)), subsampling=int(rng.integers(0, 3)))
        out = Image.open(io.BytesIO(buf.getvalue())).convert("RGB")
    return out


# ---- labels as VOC ---------------------------------------------------------

def voc(name, labels, abs_images):
    h, w = labels.shape
    min_px = max(3, round(MIN_TIP_PIXELS_320X180 * w * h / (320 * 180)))
    objs = []
    for value, cls, minimum in [(THUMB, "thumb_tip", min_px)] + [(f, "finger_tip", min_px) for f in FINGERS] + [(OBJECT, "object", 1)]:
        ys, xs = np.nonzero(labels == value)
        if len(xs) < minimum:
            continue
        # VOC's 1-based inclusive pixels; truncated where the box meets the border.
        x0, y0, x1, y1 = xs.min() + 1, ys.min() + 1, xs.max() + 1, ys.max() + 1
        trunc = int(x0 <= 1 or y0 <= 1 or x1 >= w or y1 >= h)
        objs.append((cls, trunc, x0, y0, x1, y1))
    x = ["<annotation>", "\t<folder>images</folder>", f"\t<filename>{name}.png</filename>",
         f"\t<path>{os.path.join(abs_images, name + '.png')}</path>",
         "\t<source>\n\t\t<database>Unknown</database>\n\t</source>",
         f"\t<size>\n\t\t<width>{w}</width>\n\t\t<height>{h}</height>\n\t\t<depth>3</depth>\n\t</size>",
         "\t<segmented>0</segmented>"]
    for cls, trunc, x0, y0, x1, y1 in objs:
        x += ["\t<object>", f"\t\t<name>{cls}</name>", "\t\t<pose>Unspecified</pose>",
              f"\t\t<truncated>{trunc}</truncated>", "\t\t<difficult>0</difficult>", "\t\t<bndbox>",
              f"\t\t\t<xmin>{x0}</xmin>\n\t\t\t<ymin>{y0}</ymin>\n\t\t\t<xmax>{x1}</xmax>\n\t\t\t<ymax>{y1}</ymax>",
              "\t\t</bndbox>", "\t</object>"]
    return "\n".join(x + ["</annotation>"]) + "\n"


def index_row(f):
    """The frame's row of index.csv, as `sim images` writes it."""
    tr, truth = f["trial"], f["truth"]
    row = f"{f['name']},{tr['index'] if tr else ''},{tr['subject'] if tr else ''},{tr['action'] if tr else ''}," \
          f"{f['t_s']:.4f},{'true' if truth['grasped'] else 'false'},{truth['object']}"
    row += "".join(",{:.5f},{:.5f},{:.5f}".format(*p) for p in truth["tips"]) if truth["tips"] else ",,," * 5
    return row


INDEX_HEADER = "name,trial,subject,action,time_s,grasped,object" + "".join(
    f",{d}_x,{d}_y,{d}_z" for d in ("thumb", "index", "middle", "ring", "little"))


def render_frame(a, header, f, dirs, abs_images, randomise):
    images, depth, labels_dir = dirs
    cam = header["camera"]
    seed = (a.randomise if randomise else header["seed"]) * 1_000_003 + f["index"]
    rng = np.random.default_rng(seed)
    sc = reset(a.samples, a.threads)
    build(sc, header, f, rng, randomise, np.random.default_rng([seed, 2]) if a.warm_clutter else None)
    path = os.path.join(images, f["name"] + "_raw.png")
    sc.render.filepath = path
    bpy.ops.render.render(write_still=True)
    rgb = np.asarray(Image.open(path).convert("RGB"))
    os.remove(path)
    colour = camera_effects(rgb, f["sensor"], rng, randomise)
    # Each file is written under a temporary name and renamed, so a frame
    # whose four files exist is whole (what --resume trusts).
    def save(img, dst):
        tmp = dst[:-4] + ".part.png"
        img.save(tmp, format="PNG")
        os.replace(tmp, dst)
    lab = label_pass(sc, os.path.join(labels_dir, f["name"] + "_raw.png"))
    z = depth_pass(sc, cam["depth"], os.path.join(depth, f["name"] + "_raw.png"))
    save(Image.fromarray(sensor_depth(z, cam, f["sensor"], rng)), os.path.join(depth, f["name"] + ".png"))
    save(Image.fromarray(lab), os.path.join(labels_dir, f["name"] + ".png"))
    with open(os.path.join(images, f["name"] + ".xml.part"), "w") as x:
        x.write(voc(f["name"], lab, abs_images))
    os.replace(os.path.join(images, f["name"] + ".xml.part"), os.path.join(images, f["name"] + ".xml"))
    save(colour, os.path.join(images, f["name"] + ".png"))  # last: its presence marks the frame whole


def whole(dirs, name):
    images, depth, labels_dir = dirs
    return all(os.path.exists(p) for p in (os.path.join(images, name + ".png"), os.path.join(images, name + ".xml"),
                                           os.path.join(depth, name + ".png"), os.path.join(labels_dir, name + ".png")))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", help="scene.jsonl from `handover sim images --scene` or `sim session --scene`")
    ap.add_argument("--out", required=True)
    ap.add_argument("--samples", type=int, default=32, help="Cycles samples per pixel")
    ap.add_argument("--randomise", type=int, default=None, metavar="SEED",
                    help="domain randomisation, seeded (per frame: SEED and the frame index)")
    ap.add_argument("--warm-clutter", action="store_true",
                    help="with --randomise: a third of the walls in skin, sand and ochre tones and half the "
                         "distractors skin-toned (off: the randomisation the shipped SSD's Cycles frames had)")
    ap.add_argument("--only", nargs="*", default=None, help="frame names to render (default: all)")
    ap.add_argument("--threads", type=int, default=2, help="Cycles threads per process")
    ap.add_argument("--jobs", type=int, default=1,
                    help="processes, each drawing every JOBS-th frame with --threads 1 (Python's depth, "
                         "labels and noise are one thread each)")
    ap.add_argument("--resume", action="store_true",
                    help="keep frames already drawn whole in OUT (a long run stopped)")
    ap.add_argument("--shard", default=None, help=argparse.SUPPRESS)  # K/N: a --jobs worker
    a = ap.parse_args()
    header = read_header(a.scene)
    dirs = tuple(os.path.join(a.out, d) for d in ("images", "depth", "labels"))
    for d in dirs:
        os.makedirs(d, exist_ok=True)
    abs_images = os.path.abspath(dirs[0])
    randomise = a.randomise is not None
    only = set(a.only) if a.only else None
    t0 = time.time()
    if a.shard is None and a.jobs > 1:
        import subprocess
        base = [sys.executable, os.path.abspath(__file__), a.scene, "--out", a.out, "--samples", str(a.samples),
                "--threads", "1"] + (["--randomise", str(a.randomise)] if randomise else []) \
            + (["--warm-clutter"] if a.warm_clutter else []) \
            + (["--only", *a.only] if a.only else []) + (["--resume"] if a.resume else [])
        workers = [subprocess.Popen(base + ["--shard", f"{k}/{a.jobs}"]) for k in range(a.jobs)]
        codes = [w.wait() for w in workers]
        if any(codes):
            sys.exit(f"render_scene.py: a worker failed (exit codes {codes}); --resume keeps what they drew")
    else:
        k, n = (int(v) for v in a.shard.split("/")) if a.shard else (0, 1)
        todo = 0
        for f in frames_of(a.scene, keep=lambda i: i % n == k):
            if f is None or (only and f["name"] not in only):
                continue
            todo += 1
            if a.resume and whole(dirs, f["name"]):
                continue
            render_frame(a, header, f, dirs, abs_images, randomise)
            print(f"[{k}/{n}] {todo} {f['name']} ({time.time() - t0:.0f} s)", flush=True)
        if a.shard:
            return
    # index.csv (for `handover sim score` and `sim session --frames-from`):
    # the description's rows, in its order, of the frames drawn.
    rows, missing = [INDEX_HEADER], []
    for f in frames_of(a.scene):
        if only and f["name"] not in only:
            continue
        (rows if whole(dirs, f["name"]) else missing).append(index_row(f) if whole(dirs, f["name"]) else f["name"])
    if missing:
        sys.exit(f"render_scene.py: {len(missing)} frames not drawn (first {missing[0]}); --resume draws them")
    with open(os.path.join(a.out, "index.csv"), "w") as c:
        c.write("\n".join(rows) + "\n")
    with open(os.path.join(a.out, "render.json"), "w") as r:
        json.dump({"renderer": f"Blender {bpy.app.version_string} Cycles (CPU)", "samples": a.samples,
                   "randomise": a.randomise, "warm_clutter": a.warm_clutter, "scene": os.path.basename(a.scene), "frames": len(rows) - 1}, r,
                  indent=1)
        r.write("\n")
    print(f"{len(rows) - 1} frames in {a.out} ({time.time() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
