"""The Blender add-on end to end, run by tests/test_blender_addon.py (issue 27):

    BLENDER_USER_CONFIG=... BLENDER_USER_SCRIPTS=... blender -b --factory-startup \
        --python tests/blender/addon_check.py -- ZIP LIGHTBAKE WORK_DIR RESULT_JSON

Installs the add-on from ZIP into the (fresh) user config, points its preferences at LIGHTBAKE,
builds a small scene in Python, sets lightbake's settings through the panels' properties, bakes
with bpy.ops.lightbake.bake() (which in background mode runs to the end before it returns),
cancels a second bake mid-way, removes the bake, bakes again, exports for engines, and writes
what it saw to RESULT_JSON and WORK_DIR/loops_*.npz, WORK_DIR/image_*.npy for the pytest side to
check against files it reads itself. Blender's exit status is 0 if the script ran to its end."""

import hashlib
import io
import json
import math
import os
import sys
import traceback

import numpy

numpy.bool = bool  # Blender 3.4's glTF add-on still uses numpy.bool
import bpy  # noqa: E402

ZIP, LIGHTBAKE, WORK, RESULT = sys.argv[sys.argv.index("--") + 1:][:4]
OUT = os.path.join(WORK, "out")
RUN = os.path.basename(sys.argv[sys.argv.index("--python") + 1]) == "addon_check.py"  # ui_check.py imports it
out = {"steps": []}


def step(name):
    out["steps"].append(name)
    print(f"addon_check: {name}", flush=True)


def install():
    bpy.ops.preferences.addon_install(filepath=ZIP, overwrite=True)
    bpy.ops.preferences.addon_enable(module="lightbake_blender")
    prefs = bpy.context.preferences.addons["lightbake_blender"].preferences
    prefs.command = LIGHTBAKE
    import lightbake_blender
    out["addon_file"] = lightbake_blender.__file__
    return lightbake_blender


def principled(name, colour, emission=0.0):
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    bsdf = m.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Specular"].default_value = 0.0
    bsdf.inputs["Roughness"].default_value = 1.0
    if emission:
        bsdf.inputs["Emission"].default_value = (1.0, 0.9, 0.7, 1.0)
        bsdf.inputs["Emission Strength"].default_value = emission
    return m


def add(op, name, mat, **kw):
    op(**kw)
    ob = bpy.context.active_object
    ob.name = name
    ob.data.name = name
    ob.data.materials.append(mat)
    return ob


def build():
    """A floor, a back wall, a box, a box without UVs, a glowing panel and a point light; the
    settings set through the panels' properties (what an artist's clicks set)."""
    grey, red = principled("Grey", (0.7, 0.7, 0.7)), principled("Red", (0.8, 0.2, 0.1))
    glow = principled("Glow", (0.8, 0.8, 0.8), emission=4.0)
    floor = add(bpy.ops.mesh.primitive_plane_add, "Floor", grey, size=4.0)
    add(bpy.ops.mesh.primitive_plane_add, "Wall", grey, size=4.0, location=(0, 2, 2), rotation=(math.pi / 2, 0, 0))
    add(bpy.ops.mesh.primitive_cube_add, "Box", red, size=1.0, location=(-0.6, 0.4, 0.5))
    bare = add(bpy.ops.mesh.primitive_cube_add, "Bare", grey, size=0.6, location=(1.0, -0.2, 0.3))
    bare.data.uv_layers.remove(bare.data.uv_layers[0])
    add(bpy.ops.mesh.primitive_plane_add, "Panel", glow, size=0.8, location=(0.8, 1.95, 1.6),
        rotation=(math.pi / 2, 0, 0))
    lamp = bpy.data.lights.new("Lamp", "POINT")
    lamp.energy, lamp.shadow_soft_size = 150.0, 0.0
    lamp_ob = bpy.data.objects.new("Lamp", lamp)
    lamp_ob.location = (0.0, -0.5, 2.6)
    bpy.context.scene.collection.objects.link(lamp_ob)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.location, cam.rotation_euler = (0.0, -4.5, 2.2), (math.radians(75), 0, 0)
    bpy.context.scene.collection.objects.link(cam)
    bpy.context.scene.camera = cam
    bpy.context.view_layer.update()  # matrix_world of objects made through bpy.data (the snapshots compare it)
    # flat keys an artist typed by hand (a node's and a light data block's): the panels read them,
    # and keep them equal to what they write (lightbake refuses a key given two ways, differently)
    box = bpy.data.objects["Box"]
    box["lightbake_scale"] = 0.5
    lamp["lightbake_mode"] = "baked"
    out["flat_reads"] = [box.lightmap_bake_scale, lamp.lightmap_bake_mode]
    # the panels' properties
    floor.lightmap_bake_scale = 2.0
    box.lightmap_bake_scale = 1.5
    bare.lightmap_bake_cast_shadows = False
    bpy.data.objects["Box"].lightmap_bake_static = True  # the default, set explicitly: it must be written as 1
    lamp.lightmap_bake_mode = "INDIRECT"
    lamp.lightmap_bake_layer = "night"
    lamp.lightmap_bake_range = 12.5
    glow.lightmap_bake_layer = "night"
    s = bpy.context.scene.lightmap_bake
    s.resolution, s.quality, s.seed, s.output_folder = 64, "draft", 3, OUT
    out["panel_settings"] = {
        "objects": {"Floor": {"scale": 2.0}, "Bare": {"cast_shadows": False}, "Box": {"static": True}},
        "lights": {"Lamp": {"mode": "indirect", "layer": "night", "range": 12.5}},
        "materials": {"Glow": {"layer": "night"}}}
    out["custom_properties"] = {
        "Floor": bpy.data.objects["Floor"]["lightbake"].to_dict(), "Bare": bare["lightbake"].to_dict(),
        "Lamp": lamp["lightbake"].to_dict(), "Glow": glow["lightbake"].to_dict()}
    # reading back through the panel's properties gives what was set
    out["flat_after"] = {"Box": [box["lightbake_scale"], box["lightbake"].to_dict()],
                         "Lamp": [lamp["lightbake_mode"], lamp["lightbake"].to_dict()]}
    out["panel_reads"] = [floor.lightmap_bake_scale, bare.lightmap_bake_cast_shadows, lamp.lightmap_bake_mode,
                          lamp.lightmap_bake_layer, glow.lightmap_bake_layer, lamp.lightmap_bake_range]


def tree_state(m):
    if m.node_tree is None:
        return None
    nodes = sorted((n.name, n.bl_idname) for n in m.node_tree.nodes)
    links = sorted((lk.from_node.name, lk.from_socket.identifier, lk.to_node.name, lk.to_socket.identifier)
                   for lk in m.node_tree.links)
    return [m.use_nodes, nodes, links]


def scene_state():
    """Everything a cancelled bake must leave as it was."""
    state = {"objects": {}, "materials": {}, "images": sorted(i.name for i in bpy.data.images),
             "node_groups": sorted(g.name for g in bpy.data.node_groups), "scene_keys": sorted(bpy.context.scene.keys())}
    for ob in bpy.data.objects:
        entry = {"type": ob.type, "keys": sorted(ob.keys()), "matrix": [list(r) for r in ob.matrix_world],
                 "materials": [s.material.name if s.material else None for s in ob.material_slots]}
        if ob.type == "MESH":
            layers = {}
            for layer in ob.data.uv_layers:
                uv = numpy.zeros(len(ob.data.loops) * 2, numpy.float32)
                layer.data.foreach_get("uv", uv)
                layers[layer.name] = hashlib.sha1(uv.tobytes()).hexdigest()
            entry["uv_layers"] = [layer.name for layer in ob.data.uv_layers]
            entry["attributes"] = sorted(a.name for a in ob.data.attributes)
            entry["uv_hashes"] = layers
        state["objects"][ob.name] = entry
    for m in bpy.data.materials:
        state["materials"][m.name] = tree_state(m)
    return state


def folder_state():
    found = {}
    if not os.path.isdir(OUT):
        return None
    for root, _dirs, files in os.walk(OUT):
        for f in files:
            p = os.path.join(root, f)
            st = os.stat(p)
            found[os.path.relpath(p, OUT)] = [st.st_size, st.st_mtime_ns]
    for root, dirs, _files in os.walk(OUT):
        for d in dirs:
            found[os.path.relpath(os.path.join(root, d), OUT) + "/"] = None
    return found


def dump_result(tag):
    """Per baked mesh its loops (glTF axes) and Lightmap UVs; per image its pixels (top row first);
    per material what its node tree reads."""
    from lightbake_blender import result
    meshes = {}
    for ob in bpy.data.objects:
        if ob.type != "MESH":
            continue
        names = [layer.name for layer in ob.data.uv_layers]
        meshes[ob.name] = {"uv_layers": names}
        if "Lightmap" not in names:
            continue
        positions, normals, uv0 = result.mesh_loops(ob)
        lm = numpy.zeros(len(ob.data.loops) * 2, numpy.float32)
        ob.data.uv_layers["Lightmap"].data.foreach_get("uv", lm)
        path = os.path.join(WORK, f"loops_{tag}_{ob.name}.npz")
        tris = result.loop_triangles(ob.data)
        poly = numpy.zeros(len(ob.data.loop_triangles), numpy.int64)
        ob.data.loop_triangles.foreach_get("polygon_index", poly)
        slot = numpy.zeros(len(ob.data.polygons), numpy.int64)
        ob.data.polygons.foreach_get("material_index", slot)
        names = [s.material.name if s.material else "" for s in ob.material_slots]
        face_atlas = numpy.full(len(ob.data.polygons), numpy.nan, numpy.float32)  # nan: no attribute
        if ob.data.attributes.get("lightbake_atlas") is not None:
            attribute = ob.data.attributes["lightbake_atlas"]
            out.setdefault("atlas_attribute", {})[ob.name] = [attribute.domain, attribute.data_type]
            attribute.data.foreach_get("value", face_atlas)
        numpy.savez(path, positions=positions, normals=normals, uv0=uv0 if uv0 is not None else numpy.zeros((0, 2)),
                    lightmap=lm.reshape(-1, 2), triangles=tris, material=numpy.array([names[i] for i in slot[poly]]),
                    face_atlas=face_atlas[poly])
        meshes[ob.name]["loops"] = path
    images = {}
    for img in bpy.data.images:
        if not img.name.startswith(result.IMAGE_PREFIX):
            continue
        w, h = img.size
        px = numpy.zeros(w * h * 4, numpy.float32)
        img.pixels.foreach_get(px)
        px = px.reshape(h, w, 4)[::-1]  # Blender's rows run bottom up
        path = os.path.join(WORK, f"image_{tag}_{img.name.split()[-1]}.npy")
        numpy.save(path, px)
        images[img.name] = {"path": path, "size": [w, h], "packed": img.packed_file is not None,
                            "is_float": img.is_float}
    materials = {}
    for m in bpy.data.materials:
        tree = m.node_tree
        outs = [n for n in tree.nodes if n.type == "OUTPUT_MATERIAL" and n.is_active_output]
        entry = {"surface_from": None}
        if outs and outs[0].inputs["Surface"].is_linked:
            g = outs[0].inputs["Surface"].links[0].from_node
            entry["surface_from"] = [g.bl_idname, g.node_tree.name if g.type == "GROUP" else None]
            if g.type == "GROUP":
                lm = g.inputs["Lightmap"]
                tex = lm.links[0].from_node if lm.is_linked else None
                entry["lightmap_from"] = tex.bl_idname if tex else None
                if tex is not None and tex.bl_idname == "ShaderNodeTexImage":  # one atlas: the image itself
                    entry["image"] = tex.image.name if tex.image else None
                    vec = tex.inputs["Vector"]
                    uvn = vec.links[0].from_node if vec.is_linked else None
                    entry["uv_node"] = [uvn.bl_idname, uvn.uv_map] if uvn is not None else None
                entry["reads"] = lightmap_reads(lm)
                entry["base_colour"] = list(g.inputs["Base Color"].default_value)
                entry["emission_strength"] = g.inputs["Emission Strength"].default_value
        materials[m.name] = entry
    return {"meshes": meshes, "images": images, "materials": materials}


def lightmap_reads(socket):
    """What feeds the group's Lightmap input, read from the links: [[atlas or None, image name, UV
    map]] per image texture reached, atlas being K where the texture is scaled by a COMPARE of the
    `lightbake_atlas` attribute with K (None: read on every face); sums pass both sides on."""
    reads = []

    def walk(sock, atlas):
        if not sock.is_linked:
            return
        node = sock.links[0].from_node
        if node.bl_idname == "ShaderNodeTexImage":
            vec = node.inputs["Vector"]
            uvn = vec.links[0].from_node if vec.is_linked else None
            reads.append([atlas, node.image.name if node.image else None,
                          uvn.uv_map if uvn is not None and uvn.bl_idname == "ShaderNodeUVMap" else None])
        elif node.bl_idname == "ShaderNodeVectorMath" and node.operation == "ADD":
            walk(node.inputs[0], atlas)
            walk(node.inputs[1], atlas)
        elif node.bl_idname == "ShaderNodeVectorMath" and node.operation == "SCALE":
            gate = node.inputs["Scale"]
            test = gate.links[0].from_node if gate.is_linked else None
            source = test.inputs[0].links[0].from_node if test is not None and test.inputs[0].is_linked else None
            if (test is not None and test.bl_idname == "ShaderNodeMath" and test.operation == "COMPARE" and source
                    is not None and source.bl_idname == "ShaderNodeAttribute" and source.attribute_name == "lightbake_atlas"):
                walk(node.inputs[0], [test.inputs[1].default_value, test.inputs[2].default_value])
            else:
                reads.append(["unknown gate", None, None])
        else:
            reads.append(["unknown node " + node.bl_idname, None, None])
    walk(socket, None)
    return reads


def keep(n):
    """Copies of bake n's export, output and command (the next bake replaces .lightbake)."""
    import shutil
    last = os.path.join(OUT, ".lightbake")
    shutil.copyfile(os.path.join(last, "scene.glb"), os.path.join(WORK, f"export{n}.glb"))
    shutil.copyfile(os.path.join(last, "out", "Scene.glb"), os.path.join(WORK, f"output{n}.glb"))
    out[f"command{n}"] = json.load(open(os.path.join(last, "command.json")))


def main():
    bpy.ops.wm.read_factory_settings(use_empty=True)  # before the install: it would turn add-ons off
    addon = install()
    step("installed")
    build()
    step("built")
    before_bake = scene_state()

    # a bake lightbake refuses (exit 2: a sky file that is not there) changes nothing, and says why
    settings = bpy.context.scene.lightmap_bake
    settings.extra_arguments = "--sky " + os.path.join(WORK, "no_such_sky.exr")
    try:
        code, raised = bpy.ops.lightbake.bake(), None
    except RuntimeError as e:  # an operator that reports an error raises in a script
        code, raised = {"CANCELLED"}, str(e)
    settings.extra_arguments = ""
    out["refused"] = {"result": sorted(code), "raised": raised, "message": addon.jobs.last_message,
                      "folder": folder_state(), "scene_same": scene_state() == before_bake}
    # a bake cancelled before the output folder existed leaves no folder
    seen0 = []

    def cancel_at_once(job, event):
        seen0.append(event["stage"])
        if not job.cancelled:
            job.cancel()
    addon.jobs.listeners.append(cancel_at_once)
    code = bpy.ops.lightbake.bake()
    addon.jobs.listeners.remove(cancel_at_once)
    out["first_cancel"] = {"result": sorted(code), "stages_seen": seen0, "folder": folder_state(),
                           "scene_same": scene_state() == before_bake}
    step("refused and cancelled")

    # the progress listeners: each hears every event, in order; one that raises is reported on the
    # console (jobs.log writes to sys.stdout) and neither stops the bake nor the listeners after it
    heard, failing = [], []

    def fails(job, event):
        failing.append(event["stage"])
        raise ValueError("a script's mistake")

    def listens(job, event):
        heard.append([event["stage"], job.status])
    addon.jobs.listeners.extend([fails, listens])
    console, stdout = io.StringIO(), sys.stdout
    sys.stdout = console
    try:
        result_code = bpy.ops.lightbake.bake()
    finally:
        sys.stdout = stdout
        addon.jobs.listeners.remove(fails)
        addon.jobs.listeners.remove(listens)
    print(console.getvalue(), end="", flush=True)
    out["listeners"] = {"heard": heard, "failing": failing, "console": console.getvalue()}
    out["bake1"] = sorted(result_code)
    out["bake1_message"] = addon.jobs.last_message
    step("baked")
    last = os.path.join(OUT, ".lightbake")
    out["last_bake"] = last
    out["command"] = json.load(open(os.path.join(last, "command.json")))
    out["result1"] = dump_result("1")
    keep(1)
    out["folder_after_bake1"] = sorted(os.listdir(OUT))

    # cancel mid-bake: SIGINT at the first stage after unwrap starts
    seen = []

    def cancel_when(job, event):
        seen.append(event["stage"])
        if event["stage"] in ("texels", "surface", "patches", "form_factors") and not job.cancelled:
            job.cancel()
    state, folder = scene_state(), folder_state()
    addon.jobs.listeners.append(cancel_when)
    code = bpy.ops.lightbake.bake()
    addon.jobs.listeners.remove(cancel_when)
    out["cancel"] = {"result": sorted(code), "stages_seen": seen, "message": addon.jobs.last_message,
                     "scene_same": scene_state() == state, "folder_same": folder_state() == folder,
                     "folder_before": folder, "folder_after": folder_state()}
    step("cancelled")

    # export for engines
    code = bpy.ops.lightbake.export()
    out["export"] = {"result": sorted(code), "files": sorted(f for f in os.listdir(OUT) if not f.startswith("."))}
    step("exported")

    # remove bake: the materials as they were, the images gone, the Lightmap UVs kept
    code = bpy.ops.lightbake.remove()
    after_remove = scene_state()
    out["remove"] = {"result": sorted(code),
                     "materials_restored": after_remove["materials"] == before_bake["materials"],
                     "images": after_remove["images"], "node_groups": after_remove["node_groups"],
                     "uv_layers": {k: v.get("uv_layers") for k, v in after_remove["objects"].items()}}
    step("removed")

    # a second bake reuses the Lightmap UV maps (TEXCOORD_1 of the export)
    code = bpy.ops.lightbake.bake()
    out["bake2"] = sorted(code)
    out["bake2_message"] = addon.jobs.last_message
    out["result2"] = dump_result("2")
    keep(2)
    step("baked again")

    # texel size 5 cm, atlases at most 64 texels a side: several atlases, materials across them
    settings.size_mode, settings.texel_size, settings.extra_arguments = "TEXEL_SIZE", 0.05, "--max-size 64 --unwrap"
    code = bpy.ops.lightbake.bake()
    out["bake3"] = sorted(code)
    out["bake3_message"] = addon.jobs.last_message
    out["result3"] = dump_result("3")
    keep(3)
    # a bake while the faces carry the atlas attribute: what the exporter wrote for it
    code = bpy.ops.lightbake.bake()
    out["bake4"] = sorted(code)
    keep(4)
    out["remove3"] = {"result": sorted(bpy.ops.lightbake.remove()),
                      "materials_restored": scene_state()["materials"] == before_bake["materials"],
                      "attributes": sorted(a.name for me in bpy.data.meshes for a in me.attributes
                                           if a.name.startswith("lightbake")),
                      "images": sorted(i.name for i in bpy.data.images),
                      "slots": {ob.name: [s.material.name if s.material else None for s in ob.material_slots]
                                for ob in bpy.data.objects if ob.type == "MESH"},
                      "material_names": sorted(m.name for m in bpy.data.materials)}
    step("baked in several atlases")


if RUN:
    try:
        main()
        out["ok"] = True
    except Exception:
        out["ok"] = False
        out["error"] = traceback.format_exc()
    with open(RESULT, "w") as f:
        json.dump(out, f, indent=1)
    print("addon_check: done" if out["ok"] else out["error"], flush=True)
