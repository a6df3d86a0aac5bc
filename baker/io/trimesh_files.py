"""OBJ (after io.objcheck has checked it line by line) and PLY files, read by trimesh into an
in-memory glTF document, so that every later stage, the export included, sees one kind of
source: one mesh and node per geometry, Kd as base colour (and map_Kd), Ke as emission."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.errors import InputError
from lightbake.io import gltfdoc

STAGE = "load"


def document_from_trimesh(path: Path) -> gl.GLTF2:
    """An in-memory glTF document of an OBJ/PLY file: one mesh and node per geometry, Kd as base
    colour (and map_Kd), Ke as emission."""
    import trimesh
    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as e:
        raise InputError(STAGE, f"{path}: cannot read ({type(e).__name__}: {e})") from None
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    mat_index = {}
    count = 0
    for node_name in loaded.graph.nodes_geometry:
        transform, geom_name = loaded.graph[node_name]
        g = loaded.geometry[geom_name]
        if not isinstance(g, trimesh.Trimesh) or len(g.faces) == 0:
            continue
        v = np.asarray(g.vertices, np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise InputError(STAGE, f"{path}: geometry '{geom_name}': vertices read as shape {v.shape}, not x y z")
        if not np.all(np.isfinite(v)):
            raise InputError(STAGE, f"{path}: geometry '{geom_name}' has non-finite vertex positions")
        faces = np.asarray(g.faces, np.int64)
        if faces.min() < 0 or faces.max() >= len(v):
            raise InputError(STAGE, f"{path}: geometry '{geom_name}' has face indices outside its {len(v)} vertices")
        uv = getattr(g.visual, "uv", None)
        material = getattr(g.visual, "material", None)
        key = id(material)
        if key not in mat_index:
            mat_index[key] = _material_from_trimesh(doc, blob, material, path)
        try:
            normals = np.asarray(g.vertex_normals, np.float64) if len(v) else None
        except (ValueError, IndexError) as e:  # trimesh on geometry it parsed into odd shapes
            raise InputError(STAGE, f"{path}: geometry '{geom_name}': cannot compute normals ({e})") from None
        uv0 = None
        if uv is not None and len(uv) == len(v):
            uv = np.asarray(uv, np.float32).reshape(len(v), -1)
            uv0 = np.zeros((len(v), 2), np.float32)  # 'vt u' alone means v = 0
            uv0[:, :min(2, uv.shape[1])] = uv[:, :2]
            uv0[:, 1] = 1.0 - uv0[:, 1]  # OBJ's v points up, glTF's down
        mesh = gltfdoc.add_mesh(blob, str(geom_name), v, faces, mat_index[key], normals, uv0)
        gltfdoc.add_node(doc, str(node_name), mesh, matrix=np.asarray(transform, np.float64))
        count += 1
    if count == 0:
        raise InputError(STAGE, f"{path}: no triangle meshes read: the file has no valid faces (only points or lines, "
                                "or face indices that name no vertex)")
    return blob.finish()


def _material_from_trimesh(doc, blob, material, path) -> int:
    if material is None:
        return gltfdoc.add_material(doc, "default", (0.8, 0.8, 0.8, 1.0))
    kw = getattr(material, "kwargs", {}) or {}

    def colour(key, fallback):
        v = kw.get(key)
        try:
            v = np.asarray(v, np.float64).reshape(-1)[:3] if v is not None else None
        except (TypeError, ValueError):
            v = None
        return fallback if v is None or len(v) < 3 or not np.all(np.isfinite(v)) else v

    diffuse = colour("kd", np.asarray(getattr(material, "diffuse", [204, 204, 204, 255])[:3], np.float64) / 255.0)
    emission = np.maximum(colour("ke", np.zeros(3)), 0.0)
    strength = float(emission.max())
    tex = None
    image = getattr(material, "image", None)
    if image is not None:
        buf = io.BytesIO()
        image.convert("RGBA").save(buf, format="PNG")
        tex = gltfdoc.add_png_image(blob, buf.getvalue(), f"{getattr(material, 'name', 'texture')}")
    return gltfdoc.add_material(
        doc, str(getattr(material, "name", None) or "material"), (*np.clip(diffuse, 0, 1), 1.0),
        emissive=(emission / strength) if strength > 0 else (0, 0, 0),
        emissive_strength=strength if strength > 0 else None, base_color_texture=tex)
