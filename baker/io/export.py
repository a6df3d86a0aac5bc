"""Stage export: source document + Atlas + Lightmaps -> lightmapped glTF/GLB and EXR files.

Every lightmapped primitive is rewritten with xatlas's vertex split: each source attribute
(positions, normals, TEXCOORD_0, colours, joints, morph targets ...) gathered through the vertex
map in its own component type, plus TEXCOORD_1 (and a TEXCOORD_0 copy where the source had none,
which glTF requires before a TEXCOORD_1). A TEXCOORD_1 the source had and the unwrap did not
reuse is kept as the first texture coordinate set no primitive uses (moved_texcoord), and the
textures of those primitives' materials that read set 1 read it there. A primitive whose charts
lie in several atlases is split into one primitive per atlas. A mesh placed by several nodes is copied per node, since each
placement has lightmap space of its own. Each (material, atlas) pair gets a material carrying
MOZ_lightmap {index, texCoord: 1, intensity}; the 8-bit sRGB PNG of each atlas is embedded.
Accessors and views that the rewrite left unused are pruned. Everything else of the source is
kept. Files are written to a temporary name and renamed into place.
"""

from __future__ import annotations

import dataclasses
import os
import urllib.parse
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.colour import LEVELS_LINEAR, LUMINANCE, linear_to_srgb
from lightbake.core.data import Atlas, Lightmaps, Scene
from lightbake.core.errors import OutputError
from lightbake.core.settings import LIGHTMAP_FORMATS
from lightbake.io import gltfdoc, ktx2
from lightbake.io.atomic import write_bytes, write_json  # noqa: F401 (write_json: run.report's)
from lightbake.io.gltf_accessors import Reader
from lightbake.io.gltf_modes import ModeOutputs, merge_lightbake, with_layer_files, with_png
from lightbake.io.gltf_textures import decode_image_u8, texture_image
from lightbake.io.images import bilinear, dilate, encode_occlusion, encode_png, encode_rgbm, encode_signed, signed_range, write_exr

STAGE = "export"
EXTENSION = "MOZ_lightmap"
BASISU = "KHR_texture_basisu"


def export(scene: Scene, atlas: Atlas, maps: Lightmaps, out: str | os.PathLike, fmt: str = "png",
           texels=None, fallback: bool = False, occlusion: list | None = None, probes: dict | None = None,
           directional: dict | None = None, shadowmask: dict | None = None, layers: dict | None = None) -> dict:
    """Write OUT (.glb or .gltf) and OUT's EXR lightmaps; with fallback (needs texels), also
    OUT_unlit.glb. fmt: png (MOZ_lightmap on an sRGB PNG), rgbm (MOZ_lightmap on an RGBM PNG,
    extras say so), exr (no 8-bit image; the material's extras name the EXR), ktx2 (the png
    format's texture with a UASTC LDR KTX2 of the same PNG under KHR_texture_basisu, the PNG its
    fallback source), ktx2-hdr (the png format, plus OUT_lightmapK.ktx2 beside the EXR: the EXR's
    values as UASTC HDR 4x4, which the material's extras.lightbake.ktx2_hdr names; io.ktx2). occlusion: per
    atlas an (H, W) ambient occlusion in [0, 1] (stages.ao), each lightmapped material's core
    occlusionTexture on TEXCOORD_1 (an 8-bit linear PNG), but where the source material has one.
    probes: the light probes' JSON document (stages.probes), written to OUT_probes.json and kept
    in the glTF scene's extras.lightbake.probes. directional: {"images": per atlas (H, W, 9)
    float32 L1 vectors (stages.directional: x, y, z of red, then green, then blue), "channels"
    their names, "encoding", "formula"}: written to OUT_lightmapK_dir.exr and as three 8-bit linear
    PNGs (x, y, z in R, G, B, one a colour) that each lightmapped material's
    extras.lightbake.directional names.
    shadowmask (issue 29): {"images": per atlas (H, W, 4) float32 in [0, 1] (stages.shadowmask.images),
    "lights": [(glTF light, glTF node, channel)] those with a channel}: OUT_shadowmaskK.png (8-bit linear
    RGBA), embedded, and the materials' and lights' extras (io.gltf_modes). layers: {"names", "images": per layer
    per atlas (H, W, 3) float32}: OUT_lightmapK_LAYER.exr, 8-bit textures, materials' extras.lightbake.layers.
    Returns {"output", "exr": [paths], "fallback": path or None, "probes", "directional": [paths],
    "ktx2": [paths] (ktx2-hdr's files), "shadowmask": [paths]}."""
    out = Path(out)
    if out.suffix.lower() not in (".glb", ".gltf"):
        raise OutputError(STAGE, f"{out}: the output must end in .glb or .gltf")
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(STAGE, f"{out}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise OutputError(STAGE, f"{out}: the folder {folder} is not writable")
    if fmt not in LIGHTMAP_FORMATS:
        raise OutputError(STAGE, f"lightmap format must be one of {', '.join(LIGHTMAP_FORMATS)}, not {fmt!r}")
    top = max((float(np.max(img)) for img in maps.images), default=0.0) if fmt == "ktx2-hdr" else 0.0
    if top > ktx2.HDR_MAX:
        raise OutputError(STAGE, f"{out}: the lightmap reaches {top:.6g}, beyond what UASTC HDR holds ({ktx2.HDR_MAX:g}, "
                                 "half float's range); use --lightmap-format exr, or check the light units")
    ktx2.require(fmt)
    if fmt == "ktx2":  # KHR_texture_basisu: the KTX2's width and height must be multiples of 4
        atlas, maps, occlusion, directional, shadowmask, layers = pad_to_blocks(scene, atlas, maps, occlusion,
                                                                                 directional, shadowmask, layers)
    shadowmask, (layers, layer_paths) = with_png(shadowmask), with_layer_files(layers, folder, out.stem)
    mask_paths = [folder / f"{out.stem}_shadowmask{k}.png" for k in range(atlas.count)] if shadowmask else []
    exr_paths = [folder / f"{out.stem}_lightmap{k}.exr" for k in range(atlas.count)]
    ktx2_paths = [folder / f"{out.stem}_lightmap{k}.ktx2" for k in range(atlas.count)] if fmt == "ktx2-hdr" else []
    dir_paths = [folder / f"{out.stem}_lightmap{k}_dir.exr" for k in range(atlas.count)] if directional else []
    if directional:
        directional = {**directional, "exr": [p.name for p in dir_paths]}
    doc = build_document(scene, atlas, maps, fmt, [p.name for p in exr_paths], occlusion=occlusion,
                         directional=directional, ktx2_names=[p.name for p in ktx2_paths], shadowmask=shadowmask,
                         layers=layers)
    probes_path = out.with_name(f"{out.stem}_probes.json") if probes is not None else None
    if probes is not None:
        merge_lightbake(doc.scenes[doc.scene or 0], {"probes": probes})
    unlit_path = out.with_name(f"{out.stem}_unlit{out.suffix}") if fallback else None
    written = []
    try:
        for path, img in zip(exr_paths, maps.images):
            write_exr(str(path), img)
            written.append(path)
        if ktx2_paths:
            written.extend(ktx2_paths)  # before they are written: a failed encoding leaves none
            ktx2.encode_hdr(exr_paths, ktx2_paths)
        for path, img in zip(dir_paths, directional["images"] if directional else []):
            write_exr(str(path), img, directional["channels"])
            written.append(path)
        if probes_path is not None:
            write_json(probes, probes_path)
            written.append(probes_path)
        for path, png in zip(mask_paths, shadowmask["png"] if shadowmask else []):
            written.append(path)
            write_bytes(png, path)
        for path, img in zip(layer_paths, [img for row in layers["images"] for img in row] if layers else []):
            write_exr(str(path), img)
            written.append(path)
        if unlit_path is not None:
            _write_document(build_unlit_document(scene, atlas, maps, texels), unlit_path)
            written.append(unlit_path)
        _write_document(doc, out)
    except OSError as e:
        for p in written:
            _unlink(p)
        raise OutputError(STAGE, f"{out}: cannot write ({e.strerror or e})") from None
    except BaseException:
        for p in written:
            _unlink(p)
        raise
    return {"output": str(out), "exr": [str(p) for p in exr_paths],
            "fallback": str(unlit_path) if unlit_path else None, "probes": str(probes_path) if probes_path else None,
            "directional": [str(p) for p in dir_paths], "ktx2": [str(p) for p in ktx2_paths],
            "shadowmask": [str(p) for p in mask_paths], "layers": [str(p) for p in layer_paths]}


def pad_to_blocks(scene: Scene, atlas: Atlas, maps: Lightmaps, occlusion=None, directional=None, shadowmask=None,
                  layers=None, block: int = 4):
    """(atlas, maps, occlusion, directional, shadowmask, layers) with each atlas widened and
    heightened to multiples of `block` texels: the images (lightmap, coverage, occlusion,
    directional, the shadowmask's and each layer's) grow at the right and bottom, repeating their
    edge texels, and the lightmap uvs are scaled by old / new size, so that every texel keeps its
    place ((x + 0.5) / W stays texel x's centre). A shadowmask's PNG bytes of the old size are
    dropped (gltf_modes.with_png makes them again). Unchanged where the sizes are multiples already."""
    sizes = np.asarray(atlas.sizes, np.int64)
    padded = -(-sizes // block) * block
    if (padded == sizes).all():
        return atlas, maps, occlusion, directional, shadowmask, layers
    scale = (sizes / padded).astype(np.float64)  # (a, 2) per atlas, u and v

    def grow(img, k):
        (w, h), (pw, ph) = sizes[k], padded[k]
        pad = ((0, int(ph - h)), (0, int(pw - w))) + ((0, 0),) * (img.ndim - 2)
        return np.pad(img, pad, mode="edge" if img.dtype != bool else "constant")

    inst = scene.instances
    vertex_uv = list(atlas.vertex_uv)
    for i, uv in enumerate(atlas.vertex_uv):
        if uv is None:
            continue
        s, c = int(inst.first_triangle[i]), int(inst.triangle_count[i])
        vertex_atlas = np.zeros(len(uv), np.int64)
        vertex_atlas[atlas.indices[i].ravel()] = np.repeat(np.maximum(atlas.atlas[s:s + c], 0), 3)
        vertex_uv[i] = (uv * scale[vertex_atlas]).astype(uv.dtype)
    tri_scale = scale[np.maximum(atlas.atlas, 0)][:, None, :]
    atlas = dataclasses.replace(atlas, uv=(atlas.uv * tri_scale).astype(atlas.uv.dtype), vertex_uv=vertex_uv,
                                sizes=padded.astype(atlas.sizes.dtype))
    maps = dataclasses.replace(maps, images=[grow(m, k) for k, m in enumerate(maps.images)],
                               coverage=[grow(m, k) for k, m in enumerate(maps.coverage)])
    if occlusion is not None:
        occlusion = [grow(m, k) for k, m in enumerate(occlusion)]
    if directional is not None:
        directional = {**directional, "images": [grow(m, k) for k, m in enumerate(directional["images"])]}
    if shadowmask is not None:
        shadowmask = {**{key: v for key, v in shadowmask.items() if key != "png"},
                      "images": [grow(m, k) for k, m in enumerate(shadowmask["images"])]}
    if layers is not None:
        layers = {**layers, "images": [[grow(m, k) for k, m in enumerate(row)] for row in layers["images"]]}
    return atlas, maps, occlusion, directional, shadowmask, layers


def build_document(scene: Scene, atlas: Atlas, maps: Lightmaps, fmt: str = "png", exr_names=None,
                   lighting=None, occlusion: list | None = None, directional: dict | None = None,
                   ktx2_names=None, shadowmask: dict | None = None, layers: dict | None = None) -> gl.GLTF2:
    """lighting: None (lightmaps as `fmt` says) or a callable (material, atlas, texture, doc) that
    rewrites a material itself (the unlit fallback); occlusion, directional: see export (directional
    with "exr", the EXRs' names); ktx2_names: with ktx2-hdr, the HDR KTX2 files' names; shadowmask, layers: see export."""
    src = scene.document
    doc = gltfdoc.copy_document(src)
    doc.set_binary_blob(src.binary_blob())
    reader = Reader(doc, Path(scene.path))  # reads the source's accessors before any are appended
    blob = gltfdoc.Blob(doc)
    if lighting is not None:
        textures = [gltfdoc.add_png_image(blob, png, f"baked{k}") for k, png in enumerate(lighting.images)]
    elif fmt in ("png", "ktx2", "ktx2-hdr"):
        pngs = [encode_png(img, maps.intensity) for img in maps.images]
        textures = [gltfdoc.add_png_image(blob, png, f"lightmap{k}") for k, png in enumerate(pngs)]
        if fmt == "ktx2":
            for k, (texture, png) in enumerate(zip(textures, pngs)):
                _add_basisu_source(blob, texture, ktx2.encode_ldr(png), f"lightmap{k}_ktx2")
    elif fmt == "rgbm":
        textures = [gltfdoc.add_png_image(blob, encode_rgbm(img, maps.intensity), f"lightmap{k}_rgbm")
                    for k, img in enumerate(maps.images)]
    else:
        textures = [None] * len(maps.images)
    if lighting is None and fmt != "exr":
        gltfdoc.use_extension(doc, EXTENSION)
    ao_textures = None
    if occlusion is not None and lighting is None:
        ao_textures = [gltfdoc.add_png_image(blob, encode_occlusion(img), f"occlusion{k}")
                       for k, img in enumerate(occlusion)]
    dir_entries = _directional_entries(blob, directional, maps) if directional is not None and lighting is None \
        else None
    modes = ModeOutputs(blob, shadowmask, layers) if lighting is None else None
    inst = scene.instances
    material_for = {}  # (source material or None, atlas, single-sided) -> new material index
    mesh_nodes = {}
    baked = [i for i in range(len(inst)) if atlas.vertex_map[i] is not None]
    for i in baked:
        mesh_nodes.setdefault(int(inst.mesh[i]), set()).add(int(inst.node[i]))
    node_mesh = {}  # node -> its own mesh index (a copy where the mesh is shared)
    for i in baked:
        node, mesh = int(inst.node[i]), int(inst.mesh[i])
        if node not in node_mesh:
            if len(mesh_nodes[mesh]) > 1 and node != min(mesh_nodes[mesh]):
                doc.meshes.append(gltfdoc.copy_document(src.meshes[mesh]))
                node_mesh[node] = len(doc.meshes) - 1
                doc.nodes[node].mesh = node_mesh[node]
            else:
                node_mesh[node] = mesh
    new_prims = {}  # (output mesh, primitive index) -> list of primitives replacing it
    keep = None if atlas.reused.any() else moved_texcoord(src, [(int(inst.mesh[i]), int(inst.primitive[i]))
                                                               for i in baked])
    moved = []  # the rewritten primitives that keep their source's TEXCOORD_1 as TEXCOORD_<keep>
    rewritten = set()  # id() of every primitive written with a lightmap
    back_of = inst.back_of if inst.back_of is not None else np.full(len(inst), -1)
    two_sided = set(back_of[back_of >= 0].tolist())  # front instances with a back copy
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
            back = bool(back_of[i] >= 0)
            has_uv1 = source_prim.attributes.TEXCOORD_1 is not None and keep is not None
            prim = _rewrite_primitive(reader, blob, source_prim, atlas.vertex_map[i], atlas.vertex_uv[i], faces,
                                      f"/meshes/{mesh}/primitives/{p_index}", negate_normals=back,
                                      keep_texcoord1=keep if has_uv1 else None)
            if has_uv1:
                moved.append(prim)
            # Front and back of a two-sided surface each show their own side: single-sided.
            single = back or i in two_sided
            key = (source_prim.material, int(k), single)
            if key not in material_for:
                first = not any(m == source_prim.material for m, _, _ in material_for)
                if lighting is not None:
                    material_for[key] = lighting.material(doc, source_prim.material, int(k), textures[int(k)], first)
                else:
                    material_for[key] = _lightmapped_material(doc, source_prim.material, textures[int(k)],
                                                              maps.intensity, first, fmt,
                                                              exr_names[int(k)] if exr_names else None,
                                                              ktx2_names[int(k)] if ktx2_names else None)
                    own = source_prim.material is not None and src.materials[source_prim.material].occlusionTexture
                    if ao_textures is not None and not own:
                        doc.materials[material_for[key]].occlusionTexture = gl.OcclusionTextureInfo(
                            index=ao_textures[int(k)], texCoord=1)
                    if dir_entries is not None:
                        merge_lightbake(doc.materials[material_for[key]], {"directional": dir_entries[int(k)]})
                    if modes is not None:
                        modes.mark(doc.materials[material_for[key]], int(k))
                if single:
                    doc.materials[material_for[key]].doubleSided = False
                elif source_prim.material is not None:  # a copy of a material made single above
                    doc.materials[material_for[key]].doubleSided = src.materials[source_prim.material].doubleSided
            prim.material = material_for[key]
            prim.extras = {**(prim.extras or {}), "lightbake": {"atlas": int(k), **({"side": "back"} if back else {})}}
            parts.append(prim)
            rewritten.add(id(prim))
        new_prims.setdefault((node_mesh[node], p_index), []).extend(parts)  # a back copy follows its front
    for (mesh, p_index) in sorted(new_prims, key=lambda x: (x[0], -x[1])):  # back to front keeps indices valid
        prims = doc.meshes[mesh].primitives
        prims[p_index:p_index + 1] = new_prims[(mesh, p_index)]
    _unlit_keep_their_materials(doc, src, rewritten)
    if moved:
        ours = textures + (ao_textures or []) + [i for e in dir_entries or [] for i in e["textures"]] + getattr(modes, "textures", [])
        _read_moved_texcoord(doc, moved, keep, {t for t in ours if t is not None})
    doc = blob.finish()
    doc = gltfdoc.prune(doc)
    if fmt == "ktx2" and lighting is None:  # after pruning, which leaves files using it alone
        gltfdoc.use_extension(doc, BASISU)  # not required: the PNG is every texture's fallback
    doc.asset.generator = "lightbake" if not src.asset.generator else f"{src.asset.generator}; lightbake"
    return doc


def _directional_entries(blob, directional: dict, maps: Lightmaps) -> list:
    """Per atlas the material's extras.lightbake.directional, its three 8-bit textures added to
    the blob (a colour each, the range holding 99.5% of the lightmap's light: signed_range)."""
    entries = []
    for k, img in enumerate(directional["images"]):
        entry = {"textures": [], "texCoord": 1, "encoding": directional["encoding"], "scale": [], "bias": [],
                 "exr": directional["exr"][k], "channels": directional["channels"], "formula": directional["formula"]}
        for c, colour in enumerate("rgb"):
            part = img[..., 3 * c:3 * c + 3]
            scale, bias = signed_range(part, maps.images[k] @ LUMINANCE)
            entry["textures"].append(int(gltfdoc.add_png_image(blob, encode_signed(part, scale, bias),
                                                               f"directional{k}_{colour}")))
            entry["scale"].append(scale)
            entry["bias"].append(bias)
        entries.append(entry)
    return entries


def _unlit_keep_their_materials(doc: gl.GLTF2, src: gl.GLTF2, rewritten: set) -> None:
    """A primitive left as it was (skinned, morph-animated, ...) whose material a lightmapped one
    also uses, and which the export changed (MOZ_lightmap on TEXCOORD_1, which it has not), gets
    the source's material back, as a copy of its own."""
    lit = {p.material for m in doc.meshes for p in m.primitives if id(p) in rewritten and p.material is not None}
    originals = {}
    for m in doc.meshes:
        for p in m.primitives:
            if id(p) not in rewritten and p.material in lit and p.material < len(src.materials):
                if p.material not in originals:
                    doc.materials.append(gltfdoc.copy_document(src.materials[p.material]))
                    originals[p.material] = len(doc.materials) - 1
                p.material = originals[p.material]


def moved_texcoord(doc: gl.GLTF2, prims: list) -> int | None:
    """The set a replaced TEXCOORD_1 moves to: the first one after every TEXCOORD_n of the
    primitives (mesh, primitive) that get a lightmap, one for all (their materials may be shared);
    None when none of them has a TEXCOORD_1."""
    used = [int(k.split("_")[1]) for m, p in prims for k, a in gltfdoc.attribute_items(
        doc.meshes[m].primitives[p].attributes) if k.startswith("TEXCOORD_") and k[9:].isdigit()]
    return max(used) + 1 if 1 in used else None


def _texture_infos(obj):
    """Every textureInfo of a material (pygltflib objects and the raw dicts of its extensions):
    (holder, is_dict) pairs, where holder has `index` and maybe `texCoord` and extensions."""
    found = []

    def walk(x, key=""):
        if isinstance(x, dict):
            if key.endswith("Texture") and isinstance(x.get("index"), int):
                found.append((x, True))
            for k, v in x.items():
                walk(v, k)
        elif isinstance(x, list):
            for v in x:
                walk(v, key)
        elif hasattr(x, "__dict__") and not isinstance(x, type):
            if key.endswith("Texture") and isinstance(getattr(x, "index", None), int):
                found.append((x, False))
            for k, v in vars(x).items():
                walk(v, k)
    walk(obj)
    return found


def _read_moved_texcoord(doc: gl.GLTF2, moved: list, keep: int, ours: set) -> None:
    """The textures that read set 1 in the materials of primitives whose TEXCOORD_1 moved to set
    `keep` read `keep` instead (a KHR_texture_transform texCoord too), but for the bake's own
    textures `ours` (the unlit fallback's, which are on the new TEXCOORD_1). A material that
    other primitives with a TEXCOORD_1 also use (rewritten ones whose source had none, whose set 1
    is the lightmap's; left-out ones have their own copies already, _unlit_keep_their_materials)
    is copied for the moved ones first."""
    moved_ids = {id(p) for p in moved}
    others = {p.material for m in doc.meshes for p in m.primitives
              if id(p) not in moved_ids and p.attributes.TEXCOORD_1 is not None and p.material is not None}
    copies = {}
    for prim in moved:
        if prim.material is None:
            continue
        if prim.material in others:
            if prim.material not in copies:
                doc.materials.append(gltfdoc.copy_document(doc.materials[prim.material]))
                copies[prim.material] = len(doc.materials) - 1
            prim.material = copies[prim.material]
    for index in {p.material for p in moved if p.material is not None}:
        for info, raw in _texture_infos(doc.materials[index]):
            get = info.get if raw else (lambda k, i=info: getattr(i, k, None))
            if get("index") in ours:
                continue
            if (get("texCoord") or 0) == 1:
                if raw:
                    info["texCoord"] = keep
                else:
                    info.texCoord = keep
            tt = (get("extensions") or {}).get("KHR_texture_transform")
            if isinstance(tt, dict) and tt.get("texCoord") == 1:
                tt["texCoord"] = keep


def _rewrite_primitive(reader, blob, prim, vmap, vuv, faces, where, negate_normals=False,
                       keep_texcoord1: int | None = None) -> gl.Primitive:
    """A TRIANGLES primitive over the vertices that `faces` (output vertex indices) use; with
    negate_normals (a back face), NORMAL and TANGENT's xyz point the other way; keep_texcoord1: the
    set the source's TEXCOORD_1 moves to (None: it is dropped, the unwrap reused it)."""
    used, local = np.unique(faces.reshape(-1), return_inverse=True)
    local = local.reshape(-1, 3)
    source_vertex = vmap[used]
    new = gl.Primitive(attributes=gl.Attributes(), mode=gl.TRIANGLES, material=prim.material,
                       extensions=gltfdoc.copy_document(prim.extensions), extras=gltfdoc.copy_document(prim.extras))
    for name, acc in gltfdoc.attribute_items(prim.attributes):
        if acc is None or (name == "TEXCOORD_1" and keep_texcoord1 is None):
            continue
        data = reader.accessor(acc, f"{where}/attributes/{name}", raw=True)[source_vertex]
        if negate_normals and name in ("NORMAL", "TANGENT"):
            data = data.copy()
            data[:, :3] = -np.maximum(data[:, :3], -np.iinfo(data.dtype).max) if data.dtype.kind == "i" else -data[:, :3]
        src_acc = reader.doc.accessors[acc]
        setattr(new.attributes, f"TEXCOORD_{keep_texcoord1}" if name == "TEXCOORD_1" else name,
                blob.add_accessor(data if data.shape[1] > 1 else data[:, 0], gl.ARRAY_BUFFER,
                                  minmax=name == "POSITION", normalized=bool(src_acc.normalized)))
    uv = np.ascontiguousarray(vuv[used], np.float32)
    new.attributes.TEXCOORD_1 = blob.add_accessor(uv, gl.ARRAY_BUFFER)
    if new.attributes.TEXCOORD_0 is None:
        new.attributes.TEXCOORD_0 = new.attributes.TEXCOORD_1
    if prim.targets:
        new.targets = []
        for t_index, target in enumerate(prim.targets):
            out_t = {}
            for name, acc in gltfdoc.attribute_items(target):
                data = reader.accessor(acc, f"{where}/targets/{t_index}/{name}", raw=True)[source_vertex]
                out_t[name] = blob.add_accessor(data, gl.ARRAY_BUFFER, minmax=name == "POSITION")
            new.targets.append(out_t)
    idx = local.reshape(-1).astype(np.uint16 if len(used) < 65535 else np.uint32)
    new.indices = blob.add_accessor(idx, gl.ELEMENT_ARRAY_BUFFER, minmax=True)
    return new


def _material_slot(doc, source, first, suffix):
    """(index, material): the source itself for its first atlas, a copy for each further one."""
    if source is None:
        mat = gl.Material(name="lightbake_default", alphaCutoff=None)
        doc.materials.append(mat)
        return len(doc.materials) - 1, mat
    if first:
        return source, doc.materials[source]
    mat = gltfdoc.copy_document(doc.materials[source])
    mat.name = f"{mat.name or 'material'}_{suffix}"
    doc.materials.append(mat)
    return len(doc.materials) - 1, mat


def _add_basisu_source(blob, texture: int, data: bytes, name: str) -> None:
    """A KTX2 image in the binary buffer as `texture`'s KHR_texture_basisu source (its PNG source
    stays, for readers without the extension)."""
    doc = blob.doc
    view = blob.add_view(data)
    doc.images.append(gl.Image(bufferView=view, mimeType="image/ktx2", name=name))
    t = doc.textures[texture]
    t.extensions = {**(t.extensions or {}), BASISU: {"source": len(doc.images) - 1}}


def _lightmapped_material(doc, source, texture, intensity, first, fmt="png", exr_name=None, ktx2_name=None) -> int:
    """Index of a material like `source` lit by the atlas's lightmap: MOZ_lightmap on `texture`
    (png, rgbm, ktx2, ktx2-hdr; rgbm also says so in extras, ktx2-hdr names its KTX2 there), or
    extras naming the EXR (exr)."""
    index, mat = _material_slot(doc, source, first, f"lightmap{texture if texture is not None else exr_name}")
    if mat.alphaMode in (None, "OPAQUE", "BLEND") and mat.alphaCutoff == 0.5:
        mat.alphaCutoff = None  # pygltflib's default; glTF says it must be absent outside MASK
    if fmt == "exr":
        merge_lightbake(mat, {"lightmap": exr_name, "texCoord": 1, "encoding": "linear float EXR"})
    else:
        mat.extensions = {**(mat.extensions or {}), EXTENSION: {"index": int(texture), "texCoord": 1,
                                                                "intensity": float(intensity)}}
        if fmt == "rgbm":
            merge_lightbake(mat, {"encoding": "rgbm", "rgbm_range": float(intensity),
                                  "decode": "value = rgb * a * rgbm_range, linear"})
        if fmt == "ktx2-hdr":
            merge_lightbake(mat, {"ktx2_hdr": ktx2_name, "ktx2_hdr_encoding": "UASTC HDR 4x4, linear value, no intensity"})
    mat.extras = mat.extras or None  # no empty extras in the output
    return index


class _Unlit:
    """The unlit fallback's lighting: per atlas a PNG of base colour x lightmap + emission, shown
    by KHR_materials_unlit materials through TEXCOORD_1."""

    def __init__(self, images):
        self.images = images

    def material(self, doc, source, atlas_index, texture, first) -> int:
        index, mat = _material_slot(doc, source, first, f"unlit{atlas_index}")
        mat.pbrMetallicRoughness = gl.PbrMetallicRoughness(baseColorFactor=[1, 1, 1, 1], metallicFactor=0.0,
                                                           roughnessFactor=1.0,
                                                           baseColorTexture=gl.TextureInfo(index=texture, texCoord=1))
        mat.emissiveFactor, mat.emissiveTexture = None, None
        ext = {k: v for k, v in (mat.extensions or {}).items() if k != "KHR_materials_emissive_strength"}
        ext["KHR_materials_unlit"] = {}
        mat.extensions = ext
        if mat.alphaCutoff == 0.5 and mat.alphaMode in (None, "OPAQUE", "BLEND"):
            mat.alphaCutoff = None
        gltfdoc.use_extension(doc, "KHR_materials_unlit")
        return index


def build_unlit_document(scene: Scene, atlas: Atlas, maps: Lightmaps, texels) -> gl.GLTF2:
    """The output with the lighting baked into unlit base colour textures on TEXCOORD_1."""
    import io

    from PIL import Image
    colour = base_colour(scene, texels)  # (t, 3) linear
    emission = scene.materials.emission[scene.material[texels.triangle]]
    pngs = []
    for k, (img, cov) in enumerate(zip(maps.images, maps.coverage)):
        sel = (texels.atlas == k) & texels.shown
        out = np.zeros_like(img)
        out[texels.y[sel], texels.x[sel]] = colour[sel] * img[texels.y[sel], texels.x[sel]] + emission[sel]
        out = dilate(out, cov)
        buf = io.BytesIO()
        Image.fromarray(np.round(linear_to_srgb(out) * 255).astype(np.uint8), "RGB").save(buf, format="PNG")
        pngs.append(buf.getvalue())
    doc = build_document(scene, atlas, maps, lighting=_Unlit(pngs))
    # No lightmap extension here; emissive strength only if a material still uses it.
    in_use = {name for m in doc.materials for name in (m.extensions or {})}
    doc.extensionsUsed = [e for e in doc.extensionsUsed
                          if e != EXTENSION and (e != "KHR_materials_emissive_strength" or e in in_use)]
    return gltfdoc.prune(doc)


def base_colour(scene: Scene, texels) -> np.ndarray:
    """(t, 3) linear base colour (factor x texture at TEXCOORD_0, bilinear, wrapping) averaged over
    each texel's samples."""
    doc = scene.document
    live = texels.sample_triangle >= 0
    ti, si = np.nonzero(live)
    tri = texels.sample_triangle[ti, si]
    p = texels.sample_position[ti, si]
    a, b, c = (scene.positions[tri, i] for i in range(3))
    e1, e2, d = b - a, c - a, p - a
    g11, g12, g22 = (np.einsum("ij,ij->i", x, y) for x, y in ((e1, e1), (e1, e2), (e2, e2)))
    r1, r2 = np.einsum("ij,ij->i", d, e1), np.einsum("ij,ij->i", d, e2)
    det = np.maximum(g11 * g22 - g12 * g12, 1e-300)
    b1, b2 = (g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det
    uv0 = np.nan_to_num(scene.uv0[tri, 0] * (1 - b1 - b2)[:, None] + scene.uv0[tri, 1] * b1[:, None]
                        + scene.uv0[tri, 2] * b2[:, None])
    mat = scene.material[tri]
    out = np.ones((len(tri), 3))
    cache = {}
    for m in np.unique(mat):
        src = int(scene.materials.source[m])
        rows = mat == m
        if src < 0:
            continue
        pbr = doc.materials[src].pbrMetallicRoughness
        factor = np.asarray((pbr.baseColorFactor if pbr and pbr.baseColorFactor else [1, 1, 1, 1])[:3], float)
        out[rows] = factor
        info = pbr.baseColorTexture if pbr else None
        img_index = None if info is None or info.index is None else texture_image(doc, info.index)
        if img_index is not None:
            if img_index not in cache:
                cache[img_index] = LEVELS_LINEAR[decode_image_u8(doc, img_index, Path(scene.path))[..., :3]]
            out[rows] *= bilinear(cache[img_index], uv0[rows], wrap=True)
    summed = np.stack([np.bincount(ti, weights=out[:, j], minlength=len(live)) for j in range(3)], 1)
    return summed / np.maximum(live.sum(1), 1)[:, None]


def _write_document(doc: gl.GLTF2, out: Path) -> None:
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    try:
        if out.suffix.lower() == ".glb":
            tmp.write_bytes(gltfdoc.glb_bytes(doc))
            os.replace(tmp, out)
        else:
            bin_path = out.with_suffix(".bin")
            bin_tmp = bin_path.with_name(f".{bin_path.name}.tmp{os.getpid()}")
            data = doc.binary_blob() or b""
            bin_tmp.write_bytes(data)
            doc.buffers[0].uri = urllib.parse.quote(bin_path.name)  # a URI: "my scene #1.bin" -> my%20scene%20%231.bin
            doc._glb_data = None
            tmp.write_text(gltfdoc.document_json(doc))
            os.replace(bin_tmp, bin_path)
            os.replace(tmp, out)
    finally:
        _unlink(tmp)


def _unlink(p) -> None:
    try:
        os.unlink(p)
    except FileNotFoundError:
        pass
