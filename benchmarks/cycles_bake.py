"""Runs inside Blender: bake Cycles DIFFUSE (direct + indirect, no colour) into TEXCOORD_1.

    blender -b --factory-startup --python benchmarks/cycles_bake.py -- IN.glb OUT_DIR W H S1,S2,... [--seed N]
        [--normal-maps]

Imports IN.glb (a lightbake output) with Blender's glTF importer; makes every material a
Lambertian diffuse (the base colour) plus emission, from the front faces only where the glTF
material is single-sided (the importer turns backface culling on for it; Cycles' emission shader is
two-sided), from both where it is doubleSided, as glTF says; gives lights radius 0 (glTF lights are
points; the importer makes them 0.25 m); sets unlimited-enough diffuse bounces (128, no
clamping, no adaptive sampling, no denoising) so that Cycles solves the same problem as radiosity;
with --normal-maps, keeps the material's normal map (the importer's Normal Map node, on
TEXCOORD_0) as the diffuse's Normal, so that Cycles bakes the normal-mapped irradiance; turns on
next-event estimation toward emissive meshes (the imported materials come with it off,
which leaves Cycles hitting the light by chance: 4x the noise); then for each sample count bakes
into a W x H float image on the second UV map (TEXCOORD_1, 'UVMap.001') and saves
OUT_DIR/cycles_<samples>_seed<N>.exr, Non-Color (linear), and OUT_DIR/cycles_seed<N>.json with the
seconds each bake took (the bake operator's wall time, scene sync included).
"""

import json
import sys
import time

import numpy

numpy.bool = bool  # Blender 3.4's glTF importer still uses numpy.bool
import bpy  # noqa: E402


TWO_SIDED = False  # --two-sided-emission: let Cycles emit from back faces too (no Backfacing mix)
NORMAL_MAPS = False  # --normal-maps: keep each material's normal map (the importer's Normal Map node) on the diffuse


def upstream(nt, socket) -> set:
    """The nodes that feed `socket`, through every link."""
    found, todo = set(), [link.from_node for link in nt.links if link.to_socket == socket]
    while todo:
        node = todo.pop()
        if node.name in found:
            continue
        found.add(node.name)
        todo += [link.from_node for link in nt.links if link.to_node == node]
    return found


def lambertian(mat, two_sided=False):
    nt = mat.node_tree
    pr = next((n for n in nt.nodes if n.type == "BSDF_PRINCIPLED"), None)
    base = tuple(pr.inputs["Base Color"].default_value) if pr else (0.8, 0.8, 0.8, 1)
    emis = tuple(pr.inputs["Emission"].default_value) if pr else (0, 0, 0, 1)
    strength = pr.inputs["Emission Strength"].default_value if pr else 0.0
    keep = upstream(nt, pr.inputs["Normal"]) if NORMAL_MAPS and pr else set()
    normal = next((link.from_socket for link in nt.links if pr and link.to_socket == pr.inputs["Normal"]), None)
    for n in list(nt.nodes):
        if n.name not in keep:
            nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    diff = nt.nodes.new("ShaderNodeBsdfDiffuse")
    if normal is not None and keep:
        nt.links.new(normal, diff.inputs["Normal"])
    diff.inputs["Color"].default_value = base
    if strength > 0 and max(emis[:3]) > 0:
        em = nt.nodes.new("ShaderNodeEmission")
        em.inputs["Color"].default_value = emis
        em.inputs["Strength"].default_value = strength
        add = nt.nodes.new("ShaderNodeAddShader")
        nt.links.new(diff.outputs[0], add.inputs[0])
        nt.links.new(em.outputs[0], add.inputs[1])
        if TWO_SIDED or two_sided or not mat.use_backface_culling:  # doubleSided in glTF: both faces emit
            nt.links.new(add.outputs[0], out.inputs["Surface"])
        else:
            geo = nt.nodes.new("ShaderNodeNewGeometry")
            mix = nt.nodes.new("ShaderNodeMixShader")  # back faces: diffuse only
            nt.links.new(geo.outputs["Backfacing"], mix.inputs["Fac"])
            nt.links.new(add.outputs[0], mix.inputs[1])
            nt.links.new(diff.outputs[0], mix.inputs[2])
            nt.links.new(mix.outputs[0], out.inputs["Surface"])
    else:
        nt.links.new(diff.outputs[0], out.inputs["Surface"])
    return nt


def drop_back_copies(ob) -> set:
    """lightbake writes the back of a double-sided surface as a second primitive in its plane,
    normals turned, after its front, both single-sided: an engine culls one side of each, but
    Cycles traces both, and a bake from one meets the other at distance 0 (black floors). Of each
    pair of faces on the same corners facing opposite ways, the later (the back) goes (its texels
    are not compared), and the front's material is returned: it was double-sided in the source,
    and emits from both faces."""
    import bmesh
    bm = bmesh.new()
    bm.from_mesh(ob.data)
    seen, drop = {}, []
    for f in bm.faces:
        key = tuple(sorted(tuple(round(c, 6) for c in v.co) for v in f.verts))
        first = seen.get(key)
        if first is None:
            seen[key] = f
        elif first.normal.dot(f.normal) < 0:
            drop.append(f)
    fronts = {seen[tuple(sorted(tuple(round(c, 6) for c in v.co) for v in f.verts))].material_index for f in drop}
    if drop:
        bmesh.ops.delete(bm, geom=drop, context="FACES")
        bm.to_mesh(ob.data)
    bm.free()
    return {ob.material_slots[i].material.name for i in fronts if i < len(ob.material_slots) and ob.material_slots[i].material}


def main():
    global TWO_SIDED, NORMAL_MAPS
    argv = sys.argv[sys.argv.index("--") + 1:]
    if "--pattern" in argv:
        i = argv.index("--pattern")
        del argv[i:i + 2]
    if "--normal-maps" in argv:
        argv.remove("--normal-maps")
        NORMAL_MAPS = True
    if "--two-sided-emission" in argv:
        argv.remove("--two-sided-emission")
        TWO_SIDED = True
    seed = 0
    if "--seed" in argv:
        i = argv.index("--seed")
        seed = int(argv[i + 1])
        del argv[i:i + 2]
    src, out_dir, w, h, counts = argv[0], argv[1], int(argv[2]), int(argv[3]), [int(x) for x in argv[4].split(",")]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=src)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    cy = scene.cycles
    cy.device = "CPU"
    cy.use_adaptive_sampling = False
    cy.use_denoising = False
    cy.seed = seed
    if "--pattern" in sys.argv:
        cy.sampling_pattern = sys.argv[sys.argv.index("--pattern") + 1]
    cy.max_bounces = 128
    cy.diffuse_bounces = 128
    cy.glossy_bounces = 0
    cy.transmission_bounces = 0
    cy.transparent_max_bounces = 0
    cy.sample_clamp_direct = 0.0
    cy.sample_clamp_indirect = 0.0
    cy.caustics_reflective = cy.caustics_refractive = False
    scene.render.threads_mode = "AUTO"
    two_sided = set()
    for o in [o for o in bpy.data.objects if o.type == "MESH"]:
        two_sided |= drop_back_copies(o)
    for mat in bpy.data.materials:
        if mat.node_tree is None:
            continue
        if hasattr(mat.cycles, "sample_as_light"):
            mat.cycles.sample_as_light = True  # next-event estimation toward emissive meshes (3.4)
        nt = lambertian(mat, mat.name in two_sided)
        node = nt.nodes.new("ShaderNodeTexImage")
        node.name = "lightbake_target"
        nt.nodes.active = node
        node.select = True
    for o in bpy.data.objects:  # glTF lights are points: the importer gives them a 0.25 m radius
        if o.type == "LIGHT":
            if hasattr(o.data, "shadow_soft_size"):
                o.data.shadow_soft_size = 0.0
            if o.data.type == "SUN":
                o.data.angle = 0.0
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    for o in bpy.data.objects:
        o.select_set(False)
    for o in meshes:
        o.data.uv_layers.active = o.data.uv_layers[1]  # TEXCOORD_1
        o.select_set(True)
    bpy.context.view_layer.objects.active = meshes[0]
    times = {}
    for n in counts:
        # A fresh image per bake: re-baking into an image that was saved leaves the saved file's
        # pixels in it (measured: a second bake in one session wrote the first one's result).
        img = bpy.data.images.new(f"lightmap_{n}", w, h, float_buffer=True, alpha=False)
        img.colorspace_settings.name = "Non-Color"  # else Blender saves the bake sRGB-encoded
        for mat in bpy.data.materials:
            if mat.node_tree is not None and "lightbake_target" in mat.node_tree.nodes:
                mat.node_tree.nodes["lightbake_target"].image = img
        cy.samples = n
        t = time.perf_counter()
        bpy.ops.object.bake(type="DIFFUSE", pass_filter={"DIRECT", "INDIRECT"}, margin=2, use_clear=True,
                            target="IMAGE_TEXTURES")
        times[n] = time.perf_counter() - t
        img.filepath_raw = f"{out_dir}/cycles_{n}_seed{seed}.exr"
        img.file_format = "OPEN_EXR"
        img.save()
        print(f"cycles: {n} samples in {times[n]:.2f} s", flush=True)
    with open(f"{out_dir}/cycles_seed{seed}.json", "w") as f:
        json.dump({"seconds": times, "width": w, "height": h, "threads": scene.render.threads}, f)


main()
