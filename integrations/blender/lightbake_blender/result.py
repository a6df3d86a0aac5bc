"""A bake's result on the artist's own objects (issue 27), and taking it off again.

- Each baked mesh gets a UV map `Lightmap` holding lightbake's TEXCOORD_1 for its own loops,
  each loop matched to the exported vertex it became (match.py). A mesh with no UV map first
  gets `UVMap` (a copy), so that `Lightmap` is its second UV map: Blender's exporter writes the
  n-th UV map as TEXCOORD_n, and lightbake reuses a valid TEXCOORD_1, so the next bake keeps the
  layout.
- Each atlas's EXR becomes an image, packed into the .blend.
- A material whose faces lie in several atlases reads each atlas's image and shows, on each face,
  the one its face attribute `lightbake_atlas` names (a float per face; Eevee reads it through an
  Attribute node, and Blender's exporter leaves it out unless told to export attributes, so the
  export the next bake reads is the artist's own). The artist's materials and slots stay as they
  are: an edit to a material shows on all its faces.
- Each material gets a node group that multiplies its base colour by the lightmap (on the
  Lightmap UV map) and adds its own emission, into an Emission shader feeding the Material
  Output: Material Preview and Eevee show the baked light. What the output had before is noted
  on the group node, and `remove` puts it back.
"""

from __future__ import annotations

import bpy
import numpy as np

from .glb import Glb
from .match import gltf_from_blender, match_corners

UV_NAME = "Lightmap"
GROUP_NAME = "Lightbake Lightmap"
IMAGE_PREFIX = "Lightbake lightmap "
MARK = "lightbake_addon"  # a custom property on the nodes the add-on adds (nodes' properties are not exported)
ATLAS_ATTRIBUTE = "lightbake_atlas"  # per face (FLOAT): the atlas its lightmap is in (-1: none matched)


# --- Blender 3.4 to 4.x differences, in one place --------------------------------------------

def loop_normals(mesh) -> np.ndarray:
    """(loops, 3) float32 split normals, as the exporter writes them."""
    out = np.zeros(len(mesh.loops) * 3, np.float32)
    if hasattr(mesh, "corner_normals"):  # 4.1+
        mesh.corner_normals.foreach_get("vector", out)
    else:
        mesh.calc_normals_split()  # 3.x to 4.0
        mesh.loops.foreach_get("normal", out)
    return out.reshape(-1, 3)


def loop_triangles(mesh) -> np.ndarray:
    """(t, 3) int64 loop indices of the mesh's triangles (as the exporter triangulates)."""
    mesh.calc_loop_triangles()
    out = np.zeros(len(mesh.loop_triangles) * 3, np.int64)
    mesh.loop_triangles.foreach_get("loops", out)
    return out.reshape(-1, 3)


def _new_socket(group, in_out: str, socket_type: str, name: str):
    if hasattr(group, "interface"):  # 4.0+
        return group.interface.new_socket(name, in_out=in_out, socket_type=socket_type)
    return (group.inputs if in_out == "INPUT" else group.outputs).new(socket_type, name)


def _principled_inputs(bsdf):
    """(base colour, emission colour, emission strength) sockets of a Principled BSDF (or None)."""
    if bsdf is None:
        return None, None, None
    emission = bsdf.inputs.get("Emission Color") or bsdf.inputs.get("Emission")  # 4.x, 3.x
    return bsdf.inputs.get("Base Color"), emission, bsdf.inputs.get("Emission Strength")


# --- reading the bake ---------------------------------------------------------------------------

def mesh_loops(ob):
    """(positions, normals, uv0 or None) of ob's mesh loops in glTF's axes and uv convention."""
    mesh = ob.data
    n = len(mesh.loops)
    vi = np.zeros(n, np.int64)
    mesh.loops.foreach_get("vertex_index", vi)
    co = np.zeros(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    positions = gltf_from_blender(co.reshape(-1, 3)[vi])
    normals = gltf_from_blender(loop_normals(mesh))
    uv0 = None
    if len(mesh.uv_layers) > 0:
        uv = np.zeros(n * 2, np.float32)
        mesh.uv_layers[0].data.foreach_get("uv", uv)
        uv0 = uv.reshape(-1, 2).copy()
        uv0[:, 1] = 1.0 - uv0[:, 1]
    return positions, normals, uv0


def match_object(ob, glb: Glb, node: int) -> dict | None:
    """What the bake gave ob's loops: {"uv": (loops, 2) Blender uv of the lightmap, "matched": (loops,)
    bool, "atlas": (loops,) int (-1 unmatched)}; None if the bake gave ob no lightmap."""
    prims = [p for p in glb.primitives(node) if p["uv1"] is not None and p["side"] != "back"]
    if not prims:
        return None
    pos = np.concatenate([p["position"] for p in prims])
    nor = np.concatenate([p["normal"] if p["normal"] is not None else np.zeros_like(p["position"]) for p in prims])
    has_uv0 = all(p["uv0"] is not None for p in prims)
    uv0 = np.concatenate([p["uv0"] for p in prims]) if has_uv0 else None
    uv1 = np.concatenate([p["uv1"] for p in prims])
    atlas = np.concatenate([np.full(len(p["position"]), p["atlas"]) for p in prims])
    starts = np.cumsum([0] + [len(p["position"]) for p in prims])[:-1]
    triangles = np.concatenate([p["triangles"] + s for p, s in zip(prims, starts)])
    lp, ln, luv0 = mesh_loops(ob)
    idx = match_corners(lp, ln, luv0 if uv0 is not None else None, loop_triangles(ob.data), pos, nor, uv0, triangles)
    ok = idx >= 0
    uv = np.zeros((len(idx), 2), np.float32)
    uv[ok] = uv1[idx[ok]]
    uv[ok, 1] = 1.0 - uv[ok, 1]
    return {"uv": uv, "matched": ok, "atlas": np.where(ok, atlas[np.maximum(idx, 0)], -1)}


# --- writing it onto the scene ------------------------------------------------------------------

def _set_lightmap_uv(mesh, uv: np.ndarray, matched: np.ndarray) -> None:
    if len(mesh.uv_layers) == 0:
        first = mesh.uv_layers.new(name="UVMap")
        first.data.foreach_set("uv", uv.ravel())
    layer = mesh.uv_layers.get(UV_NAME) or mesh.uv_layers.new(name=UV_NAME)
    current = np.zeros(len(mesh.loops) * 2, np.float32)
    layer.data.foreach_get("uv", current)
    current = current.reshape(-1, 2)
    current[matched] = uv[matched]
    layer.data.foreach_set("uv", current.ravel())


def _group():
    group = bpy.data.node_groups.get(GROUP_NAME)
    if group is not None:
        return group
    group = bpy.data.node_groups.new(GROUP_NAME, "ShaderNodeTree")
    for socket_type, name in (("NodeSocketColor", "Base Color"), ("NodeSocketColor", "Lightmap"),
                              ("NodeSocketColor", "Emission"), ("NodeSocketFloat", "Emission Strength")):
        _new_socket(group, "INPUT", socket_type, name)
    _new_socket(group, "OUTPUT", "NodeSocketShader", "Emission")
    nodes, links = group.nodes, group.links
    gin, gout = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    gin.location, gout.location = (-500, 0), (300, 0)
    own = nodes.new("ShaderNodeVectorMath")  # the material's own emission: colour x strength
    own.operation, own.location = "SCALE", (-250, -150)
    links.new(gin.outputs["Emission"], own.inputs[0])
    links.new(gin.outputs["Emission Strength"], own.inputs["Scale"])
    lit = nodes.new("ShaderNodeVectorMath")  # albedo x lightmap (E/pi) + own emission: the radiance shown
    lit.operation, lit.location = "MULTIPLY_ADD", (-50, 0)
    links.new(gin.outputs["Base Color"], lit.inputs[0])
    links.new(gin.outputs["Lightmap"], lit.inputs[1])
    links.new(own.outputs[0], lit.inputs[2])
    emission = nodes.new("ShaderNodeEmission")
    emission.location = (120, 0)
    emission.inputs["Strength"].default_value = 1.0
    links.new(lit.outputs[0], emission.inputs["Color"])
    links.new(emission.outputs["Emission"], gout.inputs["Emission"])
    return group


def _output_node(tree):
    outs = [n for n in tree.nodes if n.type == "OUTPUT_MATERIAL"]
    active = [n for n in outs if n.is_active_output]
    return (active or outs or [None])[0]


def _ours(tree) -> list:
    return [n for n in tree.nodes if n.get(MARK)]


def _group_node(material):
    if material.node_tree is None:
        return None
    return next((n for n in _ours(material.node_tree) if n.type == "GROUP"), None)


def _lightmap_source(tree, images: list, x: float, y: float):
    """The nodes that read the lightmap on the Lightmap UV map; returns (output socket, nodes made).
    images: [(atlas, image)]. One image: its texture node. Several: each image's texture node
    scaled by (face attribute == its atlas) and the products summed, so each face reads exactly
    its own atlas (the attribute is constant over a face, and the atlases are whole numbers
    0.5 or more apart)."""
    uv = tree.nodes.new("ShaderNodeUVMap")
    uv.uv_map, uv.name, uv.location = UV_NAME, "Lightbake UV", (x - 900, y)
    made, sockets = [uv], []
    if len(images) > 1:
        attribute = tree.nodes.new("ShaderNodeAttribute")
        attribute.attribute_type, attribute.attribute_name = "GEOMETRY", ATLAS_ATTRIBUTE
        attribute.name, attribute.location = "Lightbake Atlas", (x - 900, y - 250)
        made.append(attribute)
    for row, (k, image) in enumerate(images):
        tex = tree.nodes.new("ShaderNodeTexImage")
        tex.image, tex.location = image, (x - 700, y - 280 * row)
        tex.name = "Lightbake Image" if len(images) == 1 else f"Lightbake Image {k}"
        tex.interpolation, tex.extension = "Linear", "EXTEND"
        tree.links.new(uv.outputs["UV"], tex.inputs["Vector"])
        made.append(tex)
        if len(images) == 1:
            sockets.append(tex.outputs["Color"])
            break
        test = tree.nodes.new("ShaderNodeMath")
        test.operation, test.name, test.location = "COMPARE", f"Lightbake Is Atlas {k}", (x - 450, y - 280 * row - 150)
        test.inputs[1].default_value, test.inputs[2].default_value = float(k), 0.5
        tree.links.new(attribute.outputs["Fac"], test.inputs[0])
        masked = tree.nodes.new("ShaderNodeVectorMath")
        masked.operation, masked.name, masked.location = "SCALE", f"Lightbake Atlas {k} Only", (x - 300, y - 280 * row)
        tree.links.new(tex.outputs["Color"], masked.inputs[0])
        tree.links.new(test.outputs["Value"], masked.inputs["Scale"])
        made += [test, masked]
        sockets.append(masked.outputs["Vector"])
    total = sockets[0]
    for row, socket in enumerate(sockets[1:], start=1):
        add = tree.nodes.new("ShaderNodeVectorMath")
        add.operation, add.name, add.location = "ADD", f"Lightbake Sum {row}", (x - 150, y - 280 * row)
        tree.links.new(total, add.inputs[0])
        tree.links.new(socket, add.inputs[1])
        made.append(add)
        total = add.outputs["Vector"]
    return total, made


def install(material, images: list) -> None:
    """Add the lightmap nodes to `material` (replacing an earlier bake's) and show the baked light.
    images: [(atlas, image)], the atlases the material's faces lie in."""
    restore(material)
    made_nodes = not material.use_nodes
    material.use_nodes = True
    tree = material.node_tree
    out = _output_node(tree)
    made_output = out is None
    if out is None:
        out = tree.nodes.new("ShaderNodeOutputMaterial")
    surface = out.inputs["Surface"]
    before = surface.links[0].from_socket if surface.is_linked else None
    bsdf = before.node if before is not None and before.node.type == "BSDF_PRINCIPLED" else \
        next((n for n in tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    base, emission, strength = _principled_inputs(bsdf)

    x, y = out.location
    group = tree.nodes.new("ShaderNodeGroup")
    group.node_tree = _group()
    group.name = group.label = "Lightbake"
    group.location = (x, y + 300)
    lightmap, made = _lightmap_source(tree, images, x, y + 300)
    for n in [group] + made:
        n[MARK] = 1
    group["restore_output"] = out.name
    group["restore_made_output"] = int(made_output)
    group["restore_from"] = before.node.name if before is not None else ""
    group["restore_socket"] = before.identifier if before is not None else ""
    group["restore_use_nodes"] = 0 if made_nodes else 1
    tree.links.new(lightmap, group.inputs["Lightmap"])
    for source, name in ((base, "Base Color"), (emission, "Emission"), (strength, "Emission Strength")):
        target = group.inputs[name]
        if source is None:
            continue
        if source.is_linked:
            tree.links.new(source.links[0].from_socket, target)
        else:
            value = source.default_value
            target.default_value = value if name == "Emission Strength" else tuple(value)
    if base is None:  # no Principled BSDF: the viewport colour stands for the albedo
        group.inputs["Base Color"].default_value = tuple(material.diffuse_color)
        group.inputs["Emission Strength"].default_value = 0.0
    elif emission is None or strength is None:
        group.inputs["Emission Strength"].default_value = 0.0
    attach(material)


def attach(material) -> None:
    """Show the lightmap: the group feeds the Material Output."""
    g = _group_node(material)
    if g is not None:
        out = material.node_tree.nodes.get(g["restore_output"])
        if out is not None:
            material.node_tree.links.new(g.outputs["Emission"], out.inputs["Surface"])


def detach(material) -> None:
    """Show the material as it was (the lightmap nodes stay): for an export, or to remove them."""
    g = _group_node(material)
    if g is None:
        return
    tree = material.node_tree
    out = tree.nodes.get(g["restore_output"])
    if out is None:
        return
    surface = out.inputs["Surface"]
    for link in list(surface.links):
        tree.links.remove(link)
    source = tree.nodes.get(g["restore_from"]) if g["restore_from"] else None
    if source is not None:
        socket = next((s for s in source.outputs if s.identifier == g["restore_socket"]), None)
        if socket is not None:
            tree.links.new(socket, surface)


def restore(material) -> bool:
    """Take the add-on's nodes off `material` and link its output as it was; True if there were any."""
    g = _group_node(material)
    if g is None:
        return False
    detach(material)
    tree = material.node_tree
    made_output = g.get("restore_made_output")
    out = tree.nodes.get(g["restore_output"])
    use_nodes = bool(g.get("restore_use_nodes", 1))
    for n in _ours(tree):
        tree.nodes.remove(n)
    if made_output and out is not None:
        tree.nodes.remove(out)
    material.use_nodes = use_nodes
    return True


class detached:
    """Within the block, every material shows as it was (what Blender's exporter must see)."""

    def __init__(self, materials):
        self.materials = [m for m in materials if _group_node(m) is not None]

    def __enter__(self):
        for m in self.materials:
            detach(m)
        return self

    def __exit__(self, *exc):
        for m in self.materials:
            attach(m)
        return False


def remove(data) -> dict:
    """Remove bake: every material restored, the lightmap images and the node group removed (the
    Lightmap UV maps stay: the next bake keeps their layout)."""
    materials = sum(restore(m) for m in data.materials)
    for mesh in data.meshes:
        attribute = mesh.attributes.get(ATLAS_ATTRIBUTE)
        if attribute is not None:
            mesh.attributes.remove(attribute)
    images = 0
    for img in list(data.images):
        if img.name.startswith(IMAGE_PREFIX):
            data.images.remove(img)
            images += 1
    group = data.node_groups.get(GROUP_NAME)
    if group is not None and group.users == 0:
        data.node_groups.remove(group)
    return {"materials": materials, "images": images}


def apply(objects, glb_path, lightmap_paths: list) -> dict:
    """Put a bake's result on `objects` (the mesh objects exported). glb_path: lightbake's output
    GLB; lightmap_paths: its EXR per atlas, in atlas order. Returns {"objects", "loops",
    "unmatched", "images", "several_atlases" (the materials whose faces lie in more than one),
    "warnings"}."""
    glb = Glb(glb_path)
    nodes = glb.node_by_name()
    found, warnings = [], []
    for ob in objects:
        if ob.type != "MESH" or ob.name not in nodes:
            continue
        m = match_object(ob, glb, nodes[ob.name])
        if m is not None:
            found.append((ob, m))
    # every change after every read: a failed read leaves the scene as it was
    remove(bpy.data)
    images = {}

    def image(k: int):
        """Atlas k's EXR as a packed float image (loaded once; only atlases a face shows: the backs
        of double-sided surfaces have atlases of their own, which Blender cannot show)."""
        if k not in images:
            img = bpy.data.images.load(str(lightmap_paths[k]), check_existing=False)
            img.name = f"{IMAGE_PREFIX}{k}"
            img.pack()
            images[k] = img
        return images[k]
    loops = unmatched = 0
    written, faces = {}, []  # faces: (mesh, (polygons,) atlas, {material name: (polygons,) bool})
    for ob, m in found:
        mesh = ob.data
        if mesh.name in written:
            warnings.append(f"{ob.name} shares its mesh with {written[mesh.name]}: both show {written[mesh.name]}'s "
                            "lightmap (make the mesh single-user to bake each)")
            continue
        written[mesh.name] = ob.name
        _set_lightmap_uv(mesh, m["uv"], m["matched"])
        loops += len(m["matched"])
        unmatched += int((~m["matched"]).sum())
        starts = np.zeros(len(mesh.polygons), np.int64)
        mesh.polygons.foreach_get("loop_start", starts)
        slot = np.zeros(len(mesh.polygons), np.int64)
        mesh.polygons.foreach_get("material_index", slot)
        poly_atlas = m["atlas"][starts] if len(starts) else np.zeros(0, np.int64)
        poly_atlas = np.where(poly_atlas < len(lightmap_paths), poly_atlas, -1)
        with_material = {}
        for i, s_ in enumerate(ob.material_slots):
            if s_.material is not None and (slot == i).any():
                with_material[s_.material.name] = with_material.get(s_.material.name, False) | (slot == i)
        if not with_material:
            warnings.append(f"{ob.name} has no material to show its lightmap")
        faces.append((mesh, poly_atlas, with_material))
    used: dict = {}  # material name -> the atlases its faces lie in
    for _, atlas, with_material in faces:
        for name, mask in with_material.items():
            used.setdefault(name, set()).update(int(a) for a in np.unique(atlas[mask]) if a >= 0)
    for name, atlases in used.items():
        if atlases:
            install(bpy.data.materials[name], [(k, image(k)) for k in sorted(atlases)])
    several = {name for name, atlases in used.items() if len(atlases) > 1}
    for mesh, atlas, with_material in faces:
        if several & set(with_material):  # a material here picks its atlas per face
            mesh.attributes.new(ATLAS_ATTRIBUTE, "FLOAT", "FACE").data.foreach_set("value", atlas.astype(np.float32))
    if unmatched:
        warnings.append(f"{unmatched} of {loops} loops matched no baked vertex (their Lightmap UV is unchanged)")
    return {"objects": len(written), "loops": loops, "unmatched": unmatched, "images": len(images),
            "several_atlases": sorted(several), "warnings": warnings}
