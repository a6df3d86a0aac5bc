"""Scale (issue 7, item 3): a generated city block of about a million triangles, baked at medium
quality on this machine, with seconds and peak memory per stage.

    python benchmarks/city.py [--buildings 400] [--subdivide 14] [--texel-size 0.5] [--quality medium]
    python benchmarks/city.py --buildings 100 --subdivide 8 --write city.glb   (the scene alone: 84,000 triangles)

Buildings are boxes on a 20 x 20 grid (random heights), each face split into subdivide x
subdivide quads (6 x s^2 x 2 triangles a building), on a ground plane, under a sun and a sky.
Each stage's seconds come from the report; peak memory is VmHWM after resetting the watermark past
the imports, read after each stage by a stage listener. xatlas runs in a forked child
(baker.isolate), whose peak (ru_maxrss, the pages it shares with the parent counted too) is printed
apart.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "benchmarks"))
from baker import gltfdoc  # noqa: E402
from peak import reset, since  # noqa: E402


def grid_quad(origin, du, dv, n):
    """An n x n grid of quads spanning origin + [0, 1] du + [0, 1] dv: positions, faces."""
    s = np.linspace(0, 1, n + 1)
    a, b = np.meshgrid(s, s, indexing="ij")
    p = origin + a.reshape(-1, 1) * du + b.reshape(-1, 1) * dv
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v0 = (i * (n + 1) + j).ravel()
    v1, v2, v3 = v0 + n + 1, v0 + n + 2, v0 + 1
    return p, np.concatenate([np.stack([v0, v1, v2], 1), np.stack([v0, v2, v3], 1)])


def building(x, z, w, d, h, n):
    faces_def = [  # origin, du, dv: counter-clockwise seen from outside
        ((x, 0, z + d), (w, 0, 0), (0, h, 0)), ((x + w, 0, z), (-w, 0, 0), (0, h, 0)),
        ((x, 0, z), (0, 0, d), (0, h, 0)), ((x + w, 0, z + d), (0, 0, -d), (0, h, 0)),
        ((x, h, z + d), (w, 0, 0), (0, 0, -d)),
    ]
    ps, fs, base = [], [], 0
    for o, du, dv in faces_def:
        p, f = grid_quad(np.array(o, float), np.array(du, float), np.array(dv, float), n)
        ps.append(p), fs.append(f + base)
        base += len(p)
    # The x faces above are wound the other way: fix winding by the outward normal.
    pos, faces = np.concatenate(ps), np.concatenate(fs)
    centre = np.array([x + w / 2, h / 2, z + d / 2])
    tri = pos[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out = (tri.mean(1) - centre)
    flip = np.einsum("ij,ij->i", nrm, out) < 0
    faces[flip] = faces[flip][:, ::-1]
    return pos, faces


def city(path: Path, buildings: int, n: int, seed: int = 0) -> int:
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(buildings)))
    pitch = 12.0
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    concrete = gltfdoc.add_material(doc, "concrete", (0.6, 0.6, 0.58, 1))
    asphalt = gltfdoc.add_material(doc, "asphalt", (0.2, 0.2, 0.2, 1))
    total = 0
    for k in range(buildings):
        i, j = divmod(k, side)
        p, f = building(i * pitch, j * pitch, 8.0, 8.0, float(rng.uniform(6, 40)), n)
        gltfdoc.add_node(doc, f"b{k}", gltfdoc.add_mesh(blob, f"b{k}", p, f, concrete))
        total += len(f)
    extent = side * pitch
    p, f = grid_quad(np.array([-4.0, 0, extent]), np.array([extent + 4, 0, 0]), np.array([0, 0, -extent - 4]), 100)
    gltfdoc.add_node(doc, "ground", gltfdoc.add_mesh(blob, "ground", p, f, asphalt))
    total += len(f)
    doc.extensions = {"KHR_lights_punctual": {"lights": [{"type": "directional", "intensity": 3.0}]}}
    gltfdoc.use_extension(doc, "KHR_lights_punctual")
    gltfdoc.add_node(doc, "sun", rotation=[-0.5, 0.3, 0.1, 0.8], extensions={"KHR_lights_punctual": {"light": 0}})
    blob.finish().save_binary(str(path))
    return total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--buildings", type=int, default=400)
    ap.add_argument("--subdivide", type=int, default=14)
    ap.add_argument("--texel-size", type=float, default=0.5)
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--write", metavar="FILE", help="only write the generated scene to FILE (.glb), for other benchmarks")
    a = ap.parse_args(argv)
    if a.write:
        print(f"city: {city(Path(a.write), a.buildings, a.subdivide)} triangles, written to {a.write}")
        return 0
    from baker import report
    from baker.bake import bake
    from baker.settings import Settings
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        t = time.perf_counter()
        tris = city(d / "city.glb", a.buildings, a.subdivide)
        print(f"city: {tris} triangles, written in {time.perf_counter() - t:.1f} s", flush=True)
        base = reset()
        clock = report.StageClock()
        peaks = {}
        last = [None]

        def listen(stage):
            if last[0] is not None:
                peaks[last[0]] = max(peaks.get(last[0], 0), since(base))
            last[0] = stage
            print(f"  ... {stage} at {clock.elapsed():.1f} s, peak so far {since(base) / 2**30:.2f} GiB",
                  flush=True)
        clock.listeners.append(listen)
        r = bake(d / "city.glb", d / "out" / "city.glb",
                 Settings(quality=a.quality, texel_size=a.texel_size, sky=(0.3, 0.35, 0.4)), clock=clock)
        peaks[last[0]] = max(peaks.get(last[0], 0), since(base))
        rep = r.report
        print(f"\n{tris} triangles, {rep['texels']} texels, {rep['patches']} patches, {r.atlas.count} atlases, "
              f"{rep['rays']['total'] / 1e6:.1f} M rays, {rep['seconds_total']:.1f} s in all")
        print(f"{'stage':13s} {'seconds':>8s} {'peak GiB':>9s}")
        for s in rep["stages"]:
            note = f"  (skipped: {s['reason']})" if s["skipped"] else ""
            print(f"{s['name']:13s} {s['seconds']:8.2f} {peaks.get(s['name'], 0) / 2**30:9.2f}{note}")
        import resource
        child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024  # KiB on Linux
        print(f"peak resident memory of the bake: {since(base) / 2**30:.2f} GiB; "
              f"estimate {rep['memory_estimate']['bytes'] / 2**30:.2f} GiB; xatlas's child process "
              f"(baker.isolate, the parent's pages shared with it counted too): {child / 2**30:.2f} GiB")
        print(json.dumps({"triangles": tris, "texels": rep["texels"], "seconds": rep["seconds_total"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
