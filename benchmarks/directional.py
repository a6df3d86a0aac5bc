"""How well `--directional`'s L1 vector gives the irradiance at a turned normal, against rays.

    python benchmarks/directional.py [SCENE.glb] [--texels 200] [--tilt 30] [--rays 16384] [--quality medium]

Bakes SCENE (default: the Cornell box) with --directional, picks texels at random, turns each
one's normal by --tilt degrees toward four random azimuths (n'), and casts --rays cosine-weighted
rays about n' from the texel's first sub-sample, meeting the same radiance the stage sees
(stages.incoming: the sky, albedo x the gathered lightmap, emitters in full; nothing below the
surface's own plane): the reference E(n')/pi. Against it, relative to the texel's L0, it prints
the mean and 95th percentile of the error of
- flat: L0 alone (what an undirected lightmap shows at n'),
- monosh: L0 x (1 + u . (n' - n)), one vector for the luminance,
- sh: the same with a vector per colour (what the bake writes),
and the reference's own standard error. The two encodings' difference is the "measure both" of
issue 21; run it on a scene whose walls are coloured.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def main(argv=None) -> int:
    from lightbake import fixtures
    from lightbake.core.colour import LUMINANCE
    from lightbake.core.settings import Settings
    from lightbake.rays.sampling import cosine_directions, tangent_frames
    from lightbake.rays.tracer import Tracer
    from lightbake.run.bake import bake
    from lightbake.stages import directional, incoming

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default=str(fixtures.CORNELL_BOX))
    ap.add_argument("--texels", type=int, default=200)
    ap.add_argument("--tilt", type=float, default=30.0)
    ap.add_argument("--rays", type=int, default=16384)
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        res = bake(a.scene, Path(tmp) / "out.glb", Settings(quality=a.quality, directional=True))
    tx, dr = res.texels, res.directional
    tracer = Tracer(res.scene, 2)
    images = incoming.lit_images(tx, res.atlas, res.gathered.value)
    rng = np.random.default_rng(a.seed)
    live = np.flatnonzero(tx.valid & (dr.l0 @ LUMINANCE > 1e-6) & (tx.sample_triangle[:, 0] >= 0))
    pick = rng.choice(live, min(a.texels, len(live)), replace=False)
    tilt = np.radians(a.tilt)
    errs = {"flat": [], "monosh": [], "sh": []}
    ref_se = []
    mono = dr.mono()
    for t in pick:
        p = tx.sample_position[t, 0]
        n = tx.sample_normal[t].astype(float)
        n = n[tx.sample_triangle[t] >= 0].mean(0)
        n /= np.linalg.norm(n)
        ng = tracer.geometric_normals[tx.sample_triangle[t, 0]]
        tangent, bitangent = (f[0] for f in tangent_frames(n[None]))
        for phi in rng.random(4) * 2 * np.pi:
            nt = np.cos(tilt) * n + np.sin(tilt) * (np.cos(phi) * tangent + np.sin(phi) * bitangent)
            d = cosine_directions(np.repeat(nt[None], a.rays, 0), rng.random(a.rays), rng.random(a.rays))
            light, _ = incoming.radiance(res.scene, res.patches, res.atlas, tracer, images,
                                         np.repeat(tracer.lift(p[None], ng[None]), a.rays, 0), d)
            light[d @ ng <= 0] = 0.0
            ref = light.mean(0)
            lum0 = float(dr.l0[t] @ LUMINANCE)
            ref_se.append(float((light @ LUMINANCE).std() / np.sqrt(a.rays)) / lum0)
            got = {"flat": dr.l0[t],
                   "monosh": directional.shade(dr.l0[t][None], mono[t][None], n[None], nt[None])[0],
                   "sh": directional.shade(dr.l0[t][None], dr.u[t][None], n[None], nt[None])[0]}
            for k, v in got.items():
                errs[k].append(float(np.abs(v - ref).max()) / lum0)
    tracer.close()
    print(f"{a.scene}: {len(pick)} texels x 4 normals turned {a.tilt:g} degrees, {a.rays} rays each, quality {a.quality}")
    print(f"  reference's own standard error: mean {np.mean(ref_se):.4f} of L0")
    for k, v in errs.items():
        print(f"  {k:7s} |error| / L0 (worst colour): mean {np.mean(v):.4f}  p95 {np.percentile(v, 95):.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
