"""Unwrap of curved meshes (issue 7, item 3): xatlas in one pass against the two-step unwrap
(each mesh charted on its own in worker processes, cached by content), cold and warm.

    python benchmarks/unwrap.py [--tori 8] [--segments 64]

Tori of segments^2 x 2 triangles each, 0.02 m texels, 2 threads.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lightbake.core.settings import Settings
from lightbake.fixtures.make_materials import torus
from lightbake.io import gltfdoc, load
from lightbake.stages import unwrap

ROOT = Path(__file__).resolve().parents[1]



def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tori", type=int, default=8)
    ap.add_argument("--segments", type=int, default=64)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        doc = gltfdoc.new_document()
        blob = gltfdoc.Blob(doc)
        m = gltfdoc.add_material(doc, "m", (0.5, 0.5, 0.5, 1))
        for k in range(a.tori):
            p, n, uv, f = torus(1.0, 0.3, (3.0 * k, 0, 0), rings=a.segments, segments=a.segments)
            gltfdoc.add_node(doc, f"t{k}", gltfdoc.add_mesh(blob, f"t{k}", p, f, m, n, uv.astype(np.float32)))
        blob.finish().save_binary(str(d / "tori.glb"))
        s = load.load(d / "tori.glb")
        print(f"{a.tori} tori, {s.triangle_count} triangles")
        unwrap.TWO_STEP_TRIANGLES = 1
        runs = (("one pass (xatlas on all cores)", 2, None), ("two steps, 1 process, cache cold", 1, d / "c1"),
                ("two steps, 2 processes, cache cold", 2, d / "c2"), ("two steps, cache warm", 2, d / "c2"))
        for label, threads, cache in runs:
            t = time.perf_counter()
            atlas = unwrap.unwrap(s, Settings(texel_size=0.02, threads=threads, cache=str(cache) if cache else None))
            print(f"{label:36s} {time.perf_counter() - t:6.2f} s  atlas {atlas.sizes.tolist()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
