"""Which nodes a glTF's node animations move (translation, rotation and scale channels), with
their descendants, and how: a bake is static, so what moves is either baked at the pose the
nodes store (`--animated static`) or left out as skinned meshes are (`--animated skip`).

A channel moves its node when one of its keyframes differs from the node's stored value (the
pose glTF shows with no animation playing): exporters that sample every object write constant
channels for objects that stand still, and those move nothing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pygltflib as gl

from lightbake.core.errors import InputError

STAGE = "load"
PATHS = ("translation", "rotation", "scale")
REST = {"translation": (0.0, 0.0, 0.0), "rotation": (0.0, 0.0, 0.0, 1.0), "scale": (1.0, 1.0, 1.0)}
STILL = 1e-6  # keyframes within this of the stored value move nothing


@dataclass(frozen=True)
class Motion:
    """What moves one node: (animation name, node name, path) of each channel that moves it or
    an ancestor."""

    channels: tuple

    def describe(self) -> str:
        parts = [f"{path} of node '{node}' by animation '{anim}'" for anim, node, path in self.channels[:3]]
        more = len(self.channels) - 3
        return "; ".join(parts) + (f" and {more} more channels" if more > 0 else "")


def moving_nodes(doc: gl.GLTF2, reader, path) -> dict:
    """{node index: Motion} for every node that a TRS channel moves, or whose ancestor it moves."""
    own: dict = {}
    for a_index, anim in enumerate(doc.animations or []):
        samplers = anim.samplers or []
        for c_index, ch in enumerate(anim.channels or []):
            target = ch.target
            if target is None or target.path not in PATHS or target.node is None:
                continue
            where = f"/animations/{a_index}/channels/{c_index}"
            if not (0 <= target.node < len(doc.nodes)):
                raise InputError(STAGE, f"{path}: {where}/target/node is {target.node}, there are {len(doc.nodes)} nodes")
            if not isinstance(ch.sampler, int) or not (0 <= ch.sampler < len(samplers)):
                raise InputError(STAGE, f"{path}: {where}/sampler is {ch.sampler!r}, there are {len(samplers)}")
            sampler = samplers[ch.sampler]
            out = reader.accessor(sampler.output, f"/animations/{a_index}/samplers/{ch.sampler}/output")
            if _moves(doc.nodes[target.node], target.path, out, sampler.interpolation == "CUBICSPLINE"):
                node = doc.nodes[target.node]
                own.setdefault(target.node, []).append((anim.name or f"animation{a_index}", node.name or str(target.node),
                                                        target.path))
    if not own:
        return {}
    parent = {c: p for p, n in enumerate(doc.nodes) for c in (n.children or []) if isinstance(c, int)}
    moved = {}
    for i in range(len(doc.nodes)):
        chain, j, seen = [], i, set()
        while j is not None and j not in seen:  # walk_nodes refuses cycles; this only must not loop
            seen.add(j)
            chain.extend(own.get(j, []))
            j = parent.get(j)
        if chain:
            moved[i] = Motion(channels=tuple(chain))
    return moved


def _moves(node, path: str, values: np.ndarray, cubic: bool) -> bool:
    """Whether keyframe values (a CUBICSPLINE sampler's as in-tangent, value, out-tangent
    triples) take the node's `path` away from its stored value."""
    stored = getattr(node, path, None)
    rest = np.asarray(stored if stored is not None else REST[path], np.float64)
    if node.matrix is not None and stored is None:
        return True  # a node with a matrix may not be animated; if it is, it moves
    v = np.asarray(values, np.float64)
    width = len(rest)
    if v.size == 0 or v.size % width:
        return False
    v = v.reshape(-1, width)
    if cubic:
        if len(v) % 3 or np.abs(v[0::3]).max() > STILL or np.abs(v[2::3]).max() > STILL:
            return True  # non-zero tangents move it between keyframes
        v = v[1::3]
    if path == "rotation":  # q and -q are the same rotation
        return bool(np.minimum(np.abs(v - rest).max(1), np.abs(v + rest).max(1)).max() > STILL)
    return bool(np.abs(v - rest).max() > STILL)
