"""Stage export: source document + Atlas + Lightmaps -> lightmapped glTF/GLB and EXR files.

Every lightmapped primitive is rewritten with xatlas's vertex split: each source attribute
(positions, normals, TEXCOORD_0, colours, joints, morph targets ...) gathered through the vertex
map in its own component type, plus TEXCOORD_1 (and a TEXCOORD_0 copy where the source had none,
which glTF requires before a TEXCOORD_1). A primitive whose charts lie in several atlases is split
into one primitive per atlas. A mesh placed by several nodes is copied per node, since each
placement has lightmap space of its own. Each (material, atlas) pair gets a material carrying
MOZ_lightmap {index, texCoord: 1, intensity}; the 8-bit sRGB PNG of each atlas is embedded.
Accessors and views that the rewrite left unused are pruned. Everything else of the source is
kept. Files are written to a temporary name and renamed into place.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path

import numpy as np
import pygltflib as gl

from . import gltfdoc
from .data import Atlas, Lightmaps, Scene
from .errors import OutputError
from .lightmap import encode_png, write_exr
from .load import _Reader

STAGE = "export"
EXTENSION = "MOZ_lightmap"


def export(scene: Scene, atlas: Atlas, maps: Lightmaps, out: str | os.PathLike) -> dict:
    """Write OUT (.glb or .gltf) and OUT's EXR lightmaps. Returns {"output", "exr": [paths]}."""
    out = Path(out)
    if out.suffix.lower() not in (".glb", ".gltf"):
        raise OutputError(STAGE, f"{out}: the output must end in .glb or .gltf")
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(STAGE, f"{out}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise OutputError(STAGE, f"{out}: the folder {folder} is not writable")
    doc = build_document(scene, atlas, maps)
    exr_paths = [folder / f"{out.stem}_lightmap{k}.exr" for k in range(atlas.count)]
    written = []
    try:
        for path, img in zip(exr_paths, maps.images):
            write_exr(str(path), img)
            written.append(path)
        _write_document(doc, out)
    except OSError as e:
        for p in written:
            _unlink(p)
        raise OutputError(STAGE, f"{out}: cannot write ({e.strerror or e})") from None
    except BaseException:
        for p in written:
            _unlink(p)
        raise
    return {"output": str(out), "exr": [str(p) for p in exr_paths]}


def build_document(scene: Scene, atlas: Atlas, maps: Lightmaps) -> gl.GLTF2:
    src = scene.document
    doc = copy.deepcopy(src)
    doc.set_binary_blob(src.binary_blob())
    reader = _Reader(doc, Path(scene.path))  # reads the source's accessors before any are appended
    blob = gltfdoc.Blob(doc)
    textures = [gltfdoc.add_png_image(blob, encode_png(img, maps.intensity), f"lightmap{k}")
                for k, img in enumerate(maps.images)]
    gltfdoc.use_extension(doc, EXTENSION)
    inst = scene.instances
    material_for = {}  # (source material or None, atlas) -> new material index
    mesh_nodes = {}
    baked = [i for i in range(len(inst)) if atlas.vertex_map[i] is not None]
    for i in baked:
        mesh_nodes.setdefault(int(inst.mesh[i]), set()).add(int(inst.node[i]))
    node_mesh = {}  # node -> its own mesh index (a copy where the mesh is shared)
    for i in baked:
        node, mesh = int(inst.node[i]), int(inst.mesh[i])
        if node not in node_mesh:
            if len(mesh_nodes[mesh]) > 1 and node != min(mesh_nodes[mesh]):
                doc.meshes.append(copy.deepcopy(src.meshes[mesh]))
                node_mesh[node] = len(doc.meshes) - 1
                doc.nodes[node].mesh = node_mesh[node]
            else:
                node_mesh[node] = mesh
    new_prims = {}  # (output mesh, primitive index) -> list of primitives replacing it
    for i in baked:
        node, mesh, p_index = int(inst.node[i]), int(inst.mesh[i]), int(inst.primitive[i])
        source_prim = src.meshes[mesh].primitives[p_index]
        s, c = int(inst.first_triangle[i]), int(inst.triangle_count[i])
        tri_atlas = atlas.atlas[s:s + c]
        mirrored = np.linalg.det(inst.world_from_object[i][:3, :3]) < 0
        parts = []
        for k in np.unique(tri_atlas):
            faces = atlas.indices[i][tri_atlas == k]
            if mirrored:  # load turned the winding for the mirroring transform; the file keeps its own
                faces = faces[:, [0, 2, 1]]
            prim = _rewrite_primitive(reader, blob, source_prim, atlas.vertex_map[i], atlas.vertex_uv[i], faces,
                                      f"/meshes/{mesh}/primitives/{p_index}")
            key = (source_prim.material, int(k))
            if key not in material_for:
                material_for[key] = _lightmapped_material(doc, source_prim.material, textures[int(k)], maps.intensity,
                                                          first=not any(m == source_prim.material for m, _ in material_for))
            prim.material = material_for[key]
            prim.extras = {**(prim.extras or {}), "lightbake": {"atlas": int(k)}}
            parts.append(prim)
        new_prims[(node_mesh[node], p_index)] = parts
    for (mesh, p_index) in sorted(new_prims, key=lambda x: (x[0], -x[1])):  # back to front keeps indices valid
        prims = doc.meshes[mesh].primitives
        prims[p_index:p_index + 1] = new_prims[(mesh, p_index)]
    doc = blob.finish()
    doc = gltfdoc.prune(doc)
    doc.asset.generator = "lightbake" if not src.asset.generator else f"{src.asset.generator}; lightbake"
    return doc


def _rewrite_primitive(reader, blob, prim, vmap, vuv, faces, where) -> gl.Primitive:
    """A TRIANGLES primitive over the vertices that `faces` (output vertex indices) use."""
    used, local = np.unique(faces.reshape(-1), return_inverse=True)
    local = local.reshape(-1, 3)
    source_vertex = vmap[used]
    new = gl.Primitive(attributes=gl.Attributes(), mode=gl.TRIANGLES, material=prim.material,
                       extensions=copy.deepcopy(prim.extensions), extras=copy.deepcopy(prim.extras))
    for name, acc in gltfdoc._attribute_items(prim.attributes):
        if name == "TEXCOORD_1":
            continue
        data = reader.accessor(acc, f"{where}/attributes/{name}", raw=True)[source_vertex]
        src_acc = reader.doc.accessors[acc]
        setattr(new.attributes, name, blob.add_accessor(data if data.shape[1] > 1 else data[:, 0], gl.ARRAY_BUFFER,
                                                        minmax=name == "POSITION", normalized=bool(src_acc.normalized)))
    uv = np.ascontiguousarray(vuv[used], np.float32)
    new.attributes.TEXCOORD_1 = blob.add_accessor(uv, gl.ARRAY_BUFFER)
    if new.attributes.TEXCOORD_0 is None:
        new.attributes.TEXCOORD_0 = new.attributes.TEXCOORD_1
    if prim.targets:
        new.targets = []
        for t_index, target in enumerate(prim.targets):
            out_t = {}
            for name, acc in gltfdoc._attribute_items(target):
                data = reader.accessor(acc, f"{where}/targets/{t_index}/{name}", raw=True)[source_vertex]
                out_t[name] = blob.add_accessor(data, gl.ARRAY_BUFFER, minmax=name == "POSITION")
            new.targets.append(out_t)
    idx = local.reshape(-1).astype(np.uint16 if len(used) < 65535 else np.uint32)
    new.indices = blob.add_accessor(idx, gl.ELEMENT_ARRAY_BUFFER, minmax=True)
    return new


def _lightmapped_material(doc, source, texture, intensity, first) -> int:
    """Index of a material like `source` with MOZ_lightmap on `texture`: the source itself for
    its first atlas, a copy for each further atlas."""
    if source is None:
        mat = gl.Material(name="lightbake_default", alphaCutoff=None)
        doc.materials.append(mat)
        index = len(doc.materials) - 1
    elif first:
        index = source
        mat = doc.materials[source]
    else:
        mat = copy.deepcopy(doc.materials[source])
        mat.name = f"{mat.name or 'material'}_lightmap{texture}"
        doc.materials.append(mat)
        index = len(doc.materials) - 1
    if mat.alphaMode in (None, "OPAQUE", "BLEND") and mat.alphaCutoff == 0.5:
        mat.alphaCutoff = None  # pygltflib's default; glTF says it must be absent outside MASK
    mat.extensions = {**(mat.extensions or {}), EXTENSION: {"index": int(texture), "texCoord": 1,
                                                            "intensity": float(intensity)}}
    return index


def _write_document(doc: gl.GLTF2, out: Path) -> None:
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    try:
        if out.suffix.lower() == ".glb":
            doc.save_binary(str(tmp))
            os.replace(tmp, out)
        else:
            bin_path = out.with_suffix(".bin")
            bin_tmp = bin_path.with_name(f".{bin_path.name}.tmp{os.getpid()}")
            data = doc.binary_blob() or b""
            bin_tmp.write_bytes(data)
            doc.buffers[0].uri = bin_path.name
            doc._glb_data = None
            doc.save_json(str(tmp))
            os.replace(bin_tmp, bin_path)
            os.replace(tmp, out)
    finally:
        _unlink(tmp)


def _unlink(p) -> None:
    try:
        os.unlink(p)
    except FileNotFoundError:
        pass
