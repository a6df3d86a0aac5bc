"""The light across a merged crease (docs/benchmarks.md, packing's second pass): a flat-shaded UV
sphere on a floor under a white sky, baked with unwrap.HARD_ANGLE 88 (its 26-30 degree creases
merged into charts) and 1 (the creases chart boundaries), and at 88 with another seed (the Monte
Carlo noise)
the gathered value of the texel holding points 0.05 of the way from each crease
into its facet, compared.

    python benchmarks/unwrap_crease.py [RESOLUTION]   (default 256
    docs: 128)
"""
import sys
import tempfile
from pathlib import Path

import numpy as np

from lightbake import Settings, bake
from lightbake.io import gltfdoc
from lightbake.stages import unwrap as U

RESOLUTION = int(sys.argv[1]) if len(sys.argv) > 1 else 256
PATH = Path(tempfile.mkdtemp()) / "lowpoly_sphere.glb"

def write_scene(path, seg=12, rings=7):
    """A flat-shaded UV sphere (r 0.5, seg x rings facets: creases of about 30 degrees) on a 4 m floor."""
    th = np.linspace(0, np.pi, rings + 1)
    ph = np.linspace(0, 2 * np.pi, seg + 1)
    def P(i, j):
        return 0.5 * np.array([np.sin(th[i]) * np.cos(ph[j]), np.cos(th[i]), np.sin(th[i]) * np.sin(ph[j])]) + [0, 0.5, 0]
    tris = []
    for i in range(rings):
        for j in range(seg):
            a, b, c, d = P(i, j), P(i + 1, j), P(i + 1, j + 1), P(i, j + 1)
            if i > 0:
                tris.append((a, d, c))
            if i < rings - 1:
                tris.append((a, c, b))
    pos = np.array(tris, float).reshape(-1, 3)
    e = np.cross(pos[1::3] - pos[0::3], pos[2::3] - pos[0::3])
    out = pos[0::3] - [0, 0.5, 0]
    flip = np.einsum("ij,ij->i", e, out) < 0
    t = np.array(tris, float)
    t[flip] = t[flip][:, ::-1]
    pos = t.reshape(-1, 3)
    e = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    e /= np.linalg.norm(e, axis=1)[:, None]
    nrm = np.repeat(e, 3, 0)
    doc = gltfdoc.new_document()
    blob = gltfdoc.Blob(doc)
    m = gltfdoc.add_material(doc, "grey", (0.7, 0.7, 0.7, 1))
    gltfdoc.add_node(doc, "sphere", gltfdoc.add_mesh(blob, "sphere", pos.astype(np.float32), np.arange(len(pos)).reshape(-1, 3),
                                                      m, normals=nrm.astype(np.float32)))
    fp = np.array([[-2, 0, -2], [-2, 0, 2], [2, 0, 2], [2, 0, -2]], np.float32)
    gltfdoc.add_node(doc, "floor", gltfdoc.add_mesh(blob, "floor", fp, np.array([[0, 1, 2], [0, 2, 3]]), m,
                                                    normals=np.tile([[0, 1, 0]], (4, 1)).astype(np.float32)))
    blob.finish().save_binary(str(path))

def run(hard, seed):
    U.HARD_ANGLE = hard
    d = tempfile.mkdtemp()
    return bake(PATH, Path(d) / "o.glb", Settings(resolution=RESOLUTION, seed=seed, quality="medium", sky=(1.0, 1.0, 1.0)))

def points(r, rng):
    """Points just inside triangles, 0.05 of the way from a crease edge (dihedral 5-80 deg) to the opposite corner."""
    s = r.scene
    pos = s.positions.astype(np.float64)
    key = np.round(pos.reshape(-1, 3) / s.diagonal * (1 << 20)).astype(np.int64)
    _, vid = np.unique(key, axis=0, return_inverse=True)
    vid = vid.reshape(-1, 3)
    gn = s.geometric_normals.astype(np.float64)
    edges = {}
    for t in range(len(vid)):
        for k in range(3):
            a, b = vid[t, k], vid[t, (k + 1) % 3]
            edges.setdefault((min(a, b), max(a, b)), []).append((t, k))
    out = []
    for e, lst in edges.items():
        if len(lst) != 2:
            continue
        (t1, k1), (t2, k2) = lst
        c = np.clip(gn[t1] @ gn[t2], -1, 1)
        ang = np.degrees(np.arccos(c))
        if 5 < ang < 80:
            for t, k in lst:
                b = np.full(3, 0.0)
                b[k] = 0.475
                b[(k + 1) % 3] = 0.475
                b[(k + 2) % 3] = 0.05
                out.append((t, b))
    return out

def value_at(r, pts):
    """gathered luminance of the texel holding each point (via the triangle's lightmap uv)."""
    a, tx = r.atlas, r.texels
    v = np.asarray(r.gathered.value, np.float64)
    v = v.reshape(len(v), -1)[:, :3].mean(1) if v.ndim > 1 else v
    out = np.full(len(pts), np.nan)
    for i, (t, b) in enumerate(pts):
        k = a.atlas[t]
        if k < 0:
            continue
        w, h = a.sizes[k]
        uv = (b @ a.uv[t].astype(np.float64)) * [w, h]
        x, y = int(uv[0]), int(uv[1])
        if 0 <= x < w and 0 <= y < h:
            row = tx.lookup[tx.offset[k] + y * w + x]
            if row >= 0 and tx.valid[row]:
                out[i] = v[row]
    return out

def main():
    write_scene(PATH)
    r88 = run(88.0, 0)
    pts = points(r88, None)
    print("points next to creases of 5-80 deg:", len(pts))
    v88 = value_at(r88, pts)
    r88b = run(88.0, 1)
    v88b = value_at(r88b, pts)
    r1 = run(1.0, 0)
    v1 = value_at(r1, pts)
    for name, rr in (("88 s0", r88), ("88 s1", r88b), ("1 s0", r1)):
        print(name, "atlas", rr.atlas.sizes.tolist(),
              "used", [round(x["used"], 3) for x in rr.report["lightmaps"]] if "lightmaps" in rr.report else "")
    ok = np.isfinite(v88) & np.isfinite(v88b) & np.isfinite(v1) & (v88 > 0)
    ref = v88[ok]
    noise = (v88b[ok] - ref) / ref
    diff = (v1[ok] - ref) / ref
    print(f"points {ok.sum()}: relative, 88 seed1 vs seed0 (noise): mean {noise.mean():+.4f} rms {np.sqrt((noise**2).mean()):.4f}")
    print(f"               1 vs 88 (crease kept vs merged):   mean {diff.mean():+.4f} rms {np.sqrt((diff**2).mean()):.4f}"
          f"  (mean's std error {diff.std() / np.sqrt(ok.sum()):.4f})")
    def tot(rr):
        return float(np.asarray(rr.gathered.value, np.float64).reshape(len(rr.texels.area), -1)[:, :3].mean(1) @ rr.texels.area)
    print("area-weighted total light: 88 s0 %.5g, 88 s1 %.5g, 1 s0 %.5g" % (tot(r88), tot(r88b), tot(r1)))


if __name__ == "__main__":
    main()
