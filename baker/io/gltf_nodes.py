"""The glTF node graph: the default scene's visible nodes with their world transforms,
EXT_mesh_gpu_instancing expanded into nodes, what moves at run time (skins, animated morph
weights), and morph targets applied at their default weights (glTF 3.7.2.2)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pygltflib as gl

from lightbake.core.errors import InputError
from lightbake.core.transforms import parent_from_node
from lightbake.io import gltfdoc

log = logging.getLogger(__name__)
STAGE = "load"


def moving_reason(doc: gl.GLTF2, node_index: int, mesh) -> str | None:
    """Why a placed mesh must stay out of a static bake, or None."""
    node = doc.nodes[node_index]
    if node.skin is not None or any(getattr(p.attributes, "JOINTS_0", None) is not None for p in mesh.primitives):
        return "skinned (it moves at run time)"
    if any(p.targets for p in mesh.primitives) or mesh.weights:
        if any(c.target is not None and c.target.node == node_index and c.target.path == "weights"
               for a in doc.animations for c in a.channels or []):
            return "morph-animated (an animation changes its shape)"
    return None


def morph_weights(doc: gl.GLTF2, path: Path, node_index: int) -> np.ndarray:
    """The default weights (k,) of the mesh a node places, whose k morph targets no animation
    moves: the node's `weights`, else the mesh's, 0 where neither has any; its static shape, as
    engines and Blender show it."""
    node = doc.nodes[node_index]
    mesh = doc.meshes[node.mesh]
    counts = {len(p.targets or []) for p in mesh.primitives}
    if len(counts) != 1:
        raise InputError(STAGE, f"{path}: /meshes/{node.mesh}: its primitives have {sorted(counts)} morph targets, "
                                "glTF needs the same number in each")
    k = counts.pop()
    own = getattr(node, "weights", None)
    weights, where = (own, f"/nodes/{node_index}/weights") if own is not None else \
        (mesh.weights, f"/meshes/{node.mesh}/weights")
    if not weights or k == 0:  # none (pygltflib reads none as []) is all 0; stray weights move nothing
        return np.zeros(k)
    if len(weights) != k:
        raise InputError(STAGE, f"{path}: {where} has {len(weights)} entries for {k} morph targets")
    return np.asarray(weights, np.float64)


def morphed(reader, prim, weights: np.ndarray, name: str, values: np.ndarray, where: str) -> np.ndarray:
    """values (v, n) of attribute `name` plus each morph target's displacement of it times its
    weight (glTF 3.7.2.2); unchanged where no target moves it or every weight is 0."""
    out = values
    for t, target in enumerate(prim.targets or []):
        acc = dict(gltfdoc.attribute_items(target)).get(name)
        if acc is None or weights[t] == 0:
            continue
        d = reader.accessor(acc, f"{where}/targets/{t}/{name}")[:, :values.shape[1]]
        if not np.all(np.isfinite(d)):
            raise InputError(STAGE, f"{reader.path}: {where}/targets/{t}/{name} is not finite")
        out = out + weights[t] * d
    return out


def hidden(node) -> bool:
    vis = (node.extensions or {}).get("KHR_node_visibility")
    return isinstance(vis, dict) and vis.get("visible", True) is False


def walk_nodes(doc: gl.GLTF2, path: Path, skipped: list | None = None):
    """Yield (node index, world_from_object) for every visible node of the default scene, depth
    first; hidden subtrees (KHR_node_visibility) are noted in `skipped` and not entered."""
    parent_of: dict = {}
    for p, n in enumerate(doc.nodes):
        for c in n.children or []:
            if not isinstance(c, int) or isinstance(c, bool):
                raise InputError(STAGE, f"{path}: /nodes/{p}/children holds {c!r}, not a node index")
            if c in parent_of or c == p:
                # glTF nodes form disjoint trees; a node with two parents could make the walk
                # exponential (a chain of nodes each listing the next twice).
                raise InputError(STAGE, f"{path}: /nodes/{c} is a child of more than one node "
                                        f"(/nodes/{parent_of.get(c, p)} and /nodes/{p}); glTF nodes form trees")
            parent_of[c] = p
    if doc.scenes:
        scene = doc.scenes[doc.scene if doc.scene is not None and 0 <= doc.scene < len(doc.scenes) else 0]
        roots = list(scene.nodes or [])
    else:
        children = {c for n in doc.nodes for c in (n.children or [])}
        roots = [i for i in range(len(doc.nodes)) if i not in children]
    stack = [(r, np.eye(4), ()) for r in reversed(roots)]
    while stack:
        i, parent, seen = stack.pop()
        if not isinstance(i, int) or not (0 <= i < len(doc.nodes)):
            raise InputError(STAGE, f"{path}: node index {i} is out of range (there are {len(doc.nodes)} nodes)")
        if i in seen:
            raise InputError(STAGE, f"{path}: /nodes/{i} is its own ancestor (a cycle in the node hierarchy)")
        node = doc.nodes[i]
        if hidden(node):
            if skipped is not None:
                skipped.append({"what": f"node '{node.name or i}' and its children", "reason": "hidden "
                                "(KHR_node_visibility): left out of the bake, kept in the output as it was"})
            continue
        try:
            world = parent @ parent_from_node(node)
        except (ValueError, TypeError) as e:
            raise InputError(STAGE, f"{path}: /nodes/{i} has an invalid transform ({e})") from None
        if not np.all(np.isfinite(world)):
            raise InputError(STAGE, f"{path}: /nodes/{i} has a non-finite transform")
        yield i, world
        for c in reversed(node.children or []):
            stack.append((c, world, seen + (i,)))


GPU_INSTANCING = "EXT_mesh_gpu_instancing"


def expand_gpu_instances(doc: gl.GLTF2, path: Path, reader) -> None:
    """EXT_mesh_gpu_instancing: each instance of a node's mesh becomes a child node of its own
    (the instance's TRANSLATION, ROTATION and SCALE, applied in the node's frame, as the
    extension says), and the node keeps no mesh. Every copy is then baked, casts its shadows and
    gets lightmap space of its own, and the output, which needs a mesh (a TEXCOORD_1) per copy, has
    plain nodes. Changes doc in place; the extension is gone from it afterwards."""
    users = [i for i, n in enumerate(doc.nodes) if isinstance(n.extensions, dict) and GPU_INSTANCING in n.extensions]
    for i in users:
        node = doc.nodes[i]
        ext = node.extensions.pop(GPU_INSTANCING)
        where = f"{path}: /nodes/{i}/extensions/{GPU_INSTANCING}"
        attrs = ext.get("attributes") if isinstance(ext, dict) else None
        if not isinstance(attrs, dict):
            raise InputError(STAGE, f"{where} has no attributes")
        cols = {}
        for key, width in (("TRANSLATION", 3), ("ROTATION", 4), ("SCALE", 3)):
            if key in attrs:
                if not isinstance(attrs[key], int) or isinstance(attrs[key], bool):
                    raise InputError(STAGE, f"{where}/attributes/{key} is {attrs[key]!r}, not an accessor index")
                a = reader.accessor(attrs[key], f"/nodes/{i}/extensions/{GPU_INSTANCING}/attributes/{key}")
                if a.shape[1] != width or not np.all(np.isfinite(a)):
                    raise InputError(STAGE, f"{where}/attributes/{key} must be finite VEC{width} values")
                cols[key] = a.astype(np.float64)
        counts = sorted({len(v) for v in cols.values()})
        if not cols or len(counts) != 1:
            raise InputError(STAGE, f"{where}: TRANSLATION, ROTATION and SCALE must be given with as many elements "
                                    f"each (found {counts or 'none'})")
        if node.mesh is None:
            continue  # instances of nothing
        n = counts[0]
        rotation = cols.get("ROTATION")
        if rotation is not None:
            norm = np.linalg.norm(rotation, axis=1, keepdims=True)
            if (norm < 1e-12).any():
                raise InputError(STAGE, f"{where}/attributes/ROTATION holds a zero quaternion")
            rotation = rotation / norm
        first = len(doc.nodes)
        for k in range(n):
            doc.nodes.append(gl.Node(
                name=f"{node.name or i} instance {k}", mesh=node.mesh,
                translation=None if "TRANSLATION" not in cols else [float(x) for x in cols["TRANSLATION"][k]],
                rotation=None if rotation is None else [float(x) for x in rotation[k]],
                scale=None if "SCALE" not in cols else [float(x) for x in cols["SCALE"][k]]))
        node.children = list(node.children or []) + list(range(first, first + n))
        node.mesh = None
        log.info("load: %s: node %d's %d GPU instances made nodes of their own", path, i, n)
    if users:  # every node's use of it was taken out above
        doc.extensionsUsed = [e for e in doc.extensionsUsed or [] if e != GPU_INSTANCING]
        doc.extensionsRequired = [e for e in doc.extensionsRequired or [] if e != GPU_INSTANCING] or None
