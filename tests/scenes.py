"""Small scenes with closed-form answers, written as real glTF files with baker.gltfdoc."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib as gl

from baker import gltfdoc


def quad_mesh(corners):
    """corners (4, 3) counter-clockwise seen from the front -> positions, normals, uv0, indices."""
    from fixtures.make_cornell import quad
    return quad(corners)


def write(doc_builder, path: Path) -> Path:
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    doc_builder(doc, blob)
    blob.finish().save_binary(str(path))
    return path


def add_quad(doc, blob, name, corners, material, **node):
    p, n, uv, i = quad_mesh(corners)
    return gltfdoc.add_node(doc, name, gltfdoc.add_mesh(blob, name, p, i, material, n, uv), **node)


def two_squares(path: Path, config: str, distance: float = 1.0, emit: float = 1.0) -> Path:
    """Square 1 (unit, at z=0 facing +z, emitting) and square 2: 'parallel' (unit, at z=distance,
    facing -z) or 'perpendicular' (unit, sharing the edge y=0, in the plane y=0 facing +y, standing
    on square 1's edge). The receiver is black; the emitter reflects too (albedo 0.5), so that it is
    not 'purely emissive' and gets patches of its own."""
    def build(doc, blob):
        m1 = gltfdoc.add_material(doc, "emitter", (0.5, 0.5, 0.5, 1), emissive=(1, 1, 1), emissive_strength=emit)
        m2 = gltfdoc.add_material(doc, "receiver", (0, 0, 0, 1))
        add_quad(doc, blob, "S1", [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], m1)
        if config == "parallel":
            d = distance
            add_quad(doc, blob, "S2", [[0, 0, d], [0, 1, d], [1, 1, d], [1, 0, d]], m2)
        else:  # the plane y = 0, z in [0, 1], facing +y (towards square 1's side)
            add_quad(doc, blob, "S2", [[0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 0]], m2)
    return write(build, path)


def closed_box(path: Path, albedo: float, emission: float, size: float = 1.0, offset=(0.0, 0.0, 0.0)) -> Path:
    """A closed cube, faces inward, every face albedo `albedo` and emitted radiance `emission`."""
    s, o = size, np.asarray(offset, np.float64)

    def build(doc, blob):
        kw = dict(emissive=(1, 1, 1), emissive_strength=emission) if emission > 0 else {}
        m = gltfdoc.add_material(doc, "wall", (albedo, albedo, albedo, 1), **kw)
        x0, x1 = 0.0, s
        faces = {  # counter-clockwise seen from inside
            "floor": [[x0, x0, x0], [x0, x0, x1], [x1, x0, x1], [x1, x0, x0]],
            "ceiling": [[x0, x1, x0], [x1, x1, x0], [x1, x1, x1], [x0, x1, x1]],
            "back": [[x0, x0, x0], [x1, x0, x0], [x1, x1, x0], [x0, x1, x0]],
            "front": [[x0, x0, x1], [x0, x1, x1], [x1, x1, x1], [x1, x0, x1]],
            "left": [[x0, x0, x0], [x0, x1, x0], [x0, x1, x1], [x0, x0, x1]],
            "right": [[x1, x0, x0], [x1, x0, x1], [x1, x1, x1], [x1, x1, x0]],
        }
        for name, c in faces.items():
            add_quad(doc, blob, name, np.asarray(c) + o, m)
    return write(build, path)


def plane_with_point_light(path: Path, height: float, intensity: float, size: float = 4.0,
                           kind: str = "point", spot=None, direction=None) -> Path:
    """A black plane z=0 (size x size, centred, facing +z) and one KHR_lights_punctual light at
    (0, 0, height) pointing down (-z)."""
    def build(doc, blob):
        m = gltfdoc.add_material(doc, "floor", (0, 0, 0, 1))
        h = size / 2
        add_quad(doc, blob, "plane", [[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], m)
        light = {"type": kind, "intensity": intensity, "color": [1, 1, 1]}
        if spot:
            light["spot"] = spot
        doc.extensions = {"KHR_lights_punctual": {"lights": [light]}}
        gltfdoc.use_extension(doc, "KHR_lights_punctual")
        # A light points down its local -Z; rotate -Z onto the world -Z (identity) or as asked.
        rot = direction if direction is not None else None
        gltfdoc.add_node(doc, "light", translation=(0, 0, height), rotation=rot,
                         extensions={"KHR_lights_punctual": {"light": 0}})
    return write(build, path)


def plane_under_disk(path: Path, radius: float, height: float, emission: float, segments: int = 256,
                     size: float = 2.0) -> Path:
    """A black plane z=0 and an emitting disk (a fan of `segments` triangles) at z=height facing down."""
    def build(doc, blob):
        floor = gltfdoc.add_material(doc, "floor", (0, 0, 0, 1))
        lamp = gltfdoc.add_material(doc, "lamp", (0, 0, 0, 1), emissive=(1, 1, 1), emissive_strength=emission)
        h = size / 2
        add_quad(doc, blob, "plane", [[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], floor)
        a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        # Same area as the circle: scale the polygon's circumradius.
        R = radius * np.sqrt(2 * np.pi / (segments * np.sin(2 * np.pi / segments)))
        rim = np.stack([R * np.cos(a), R * np.sin(a), np.full(segments, height)], 1)
        pos = np.vstack([[0, 0, height], rim])
        k = np.arange(segments)
        faces = np.stack([np.zeros(segments, int), 1 + (k + 1) % segments, 1 + k], 1)  # facing -z
        nrm = np.tile([0, 0, -1.0], (len(pos), 1))
        uv = np.zeros((len(pos), 2), np.float32)
        gltfdoc.add_node(doc, "disk", gltfdoc.add_mesh(blob, "disk", pos, faces, lamp, nrm, uv))
    return write(build, path)


def disk_reference(radius, height, offset):
    """Lightmap (E/pi per unit radiance) at horizontal `offset` under a coaxial parallel disk:
    the differential-area-to-disk view factor (Howell's catalogue)."""
    h2, a2, r2 = height ** 2, np.asarray(offset) ** 2, radius ** 2
    return 0.5 * (1 - (h2 + a2 - r2) / np.sqrt((h2 + a2 + r2) ** 2 - 4 * a2 * r2))


def parallel_rectangles(a, b, c):
    X, Y = a / c, b / c
    return 2 / (np.pi * X * Y) * (np.log(np.sqrt((1 + X * X) * (1 + Y * Y) / (1 + X * X + Y * Y)))
                                  + X * np.sqrt(1 + Y * Y) * np.arctan(X / np.sqrt(1 + Y * Y))
                                  + Y * np.sqrt(1 + X * X) * np.arctan(Y / np.sqrt(1 + X * X))
                                  - X * np.arctan(X) - Y * np.arctan(Y))


def perpendicular_rectangles(l, w, h):
    W, H = w / l, h / l
    a = (1 + W * W) * (1 + H * H) / (1 + W * W + H * H)
    b = (W * W * (1 + W * W + H * H) / ((1 + W * W) * (W * W + H * H))) ** (W * W)
    c = (H * H * (1 + H * H + W * W) / ((1 + H * H) * (H * H + W * W))) ** (H * H)
    return 1 / (np.pi * W) * (W * np.arctan(1 / W) + H * np.arctan(1 / H)
                              - np.sqrt(H * H + W * W) * np.arctan(1 / np.sqrt(H * H + W * W))
                              + 0.25 * np.log(a * b * c))


def transformed(src: Path, dst: Path, scale: float = 1.0, translation=(0.0, 0.0, 0.0), rotation=None) -> Path:
    """src under a new root node scaling by `scale`, rotating by the quaternion `rotation` and
    moving by `translation`. Point and spot intensities scale by scale^2 (E = I / d^2), so the
    lightmap should not change."""
    doc = gl.GLTF2().load(str(src))
    roots = list(doc.scenes[doc.scene or 0].nodes)
    doc.nodes.append(gl.Node(name="root", children=roots, scale=[scale] * 3, translation=list(translation),
                             rotation=None if rotation is None else [float(v) for v in rotation]))
    doc.scenes[doc.scene or 0].nodes = [len(doc.nodes) - 1]
    for light in ((doc.extensions or {}).get("KHR_lights_punctual") or {}).get("lights", []):
        if light["type"] != "directional":
            light["intensity"] = light.get("intensity", 1.0) * scale * scale
    doc.save_binary(str(dst))
    return dst


def box_faces(lo, hi, inward: bool):
    """Six quads (name, corners) of the box [lo, hi], facing in or out."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    out = {
        "-y": [[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]],
        "+y": [[x0, y1, z0], [x0, y1, z1], [x1, y1, z1], [x1, y1, z0]],
        "-z": [[x0, y0, z0], [x0, y1, z0], [x1, y1, z0], [x1, y0, z0]],
        "+z": [[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]],
        "-x": [[x0, y0, z0], [x0, y0, z1], [x0, y1, z1], [x0, y1, z0]],
        "+x": [[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]],
    }  # counter-clockwise seen from outside
    return {k: (v[::-1] if inward else v) for k, v in out.items()}


def two_rooms(path: Path, wall: float = 0.01, intensity: float = 5.0, albedo: float = 0.7, at: float = 1.0) -> Path:
    """A 2-room building: one floor and one ceiling plane across both, an inner wall `wall` thick
    (a closed solid) at x = at between room A (x < at, lit by a point light) and room B
    (x > at + wall, dark); the building is 2 m + wall long."""
    def build(doc, blob):
        m = gltfdoc.add_material(doc, "plaster", (albedo, albedo, albedo, 1))
        for name, c in box_faces((0, 0, 0), (2 + wall, 1, 1), inward=True).items():
            add_quad(doc, blob, f"room{name}", c, m)
        for name, c in box_faces((at, 0, 0), (at + wall, 1, 1), inward=False).items():
            add_quad(doc, blob, f"wall{name}", c, m)
        doc.extensions = {"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": intensity}]}}
        gltfdoc.use_extension(doc, "KHR_lights_punctual")
        gltfdoc.add_node(doc, "lamp", translation=(at / 2, 0.6, 0.5), extensions={"KHR_lights_punctual": {"light": 0}})
    return write(build, path)


def rays_from_surfaces(scene, count: int, seed: int = 0):
    """count random points on a Scene's triangles (area-uniform per triangle pick), their geometric
    normals and cosine-weighted directions: (triangle, points, normals, directions)."""
    from baker.raycast import cosine_directions
    rng = np.random.default_rng(seed)
    tri = rng.integers(0, scene.triangle_count, count)
    b = rng.dirichlet([1, 1, 1], count)
    pts = np.einsum("ik,ikj->ij", b, scene.positions[tri])
    n = scene.geometric_normals[tri].astype(np.float64)
    return tri, pts, n, cosine_directions(n, rng.random(count), rng.random(count))


def random_quads(path: Path, quads, emitter: int, light=None) -> Path:
    """quads: list of (centre (3,), normal (3,), size, albedo); quad `emitter` emits Le = 5; light:
    optional (position (3,), intensity) point light."""
    def build(doc, blob):
        for k, (c, n, size, albedo) in enumerate(quads):
            n = np.asarray(n, float) / np.linalg.norm(n)
            t1 = np.cross(n, [0, 0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0, 0])
            t1 /= np.linalg.norm(t1)
            t2 = np.cross(n, t1)
            h = size / 2
            corners = [np.asarray(c) + h * (a * t1 + b * t2) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            kw = dict(emissive=(1, 1, 1), emissive_strength=5.0) if k == emitter else {}
            m = gltfdoc.add_material(doc, f"m{k}", (albedo, albedo, albedo, 1), **kw)
            add_quad(doc, blob, f"q{k}", corners, m)
        if light is not None:
            doc.extensions = {"KHR_lights_punctual": {"lights": [{"type": "point", "intensity": light[1]}]}}
            gltfdoc.use_extension(doc, "KHR_lights_punctual")
            gltfdoc.add_node(doc, "lamp", translation=light[0], extensions={"KHR_lights_punctual": {"light": 0}})
    return write(build, path)
