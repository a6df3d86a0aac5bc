"""Many objects: the load and export stages' seconds for a scene of N nodes, each with a small mesh
of its own (12-triangle boxes on a floor: game levels place thousands of props), where the work is
in the glTF document, not the geometry.

    python benchmarks/nodes.py [--count 3000] [--repeat 3] [--resolution 256]

Draft bakes, in this process after one warm-up bake; prints each stage's median seconds, and the
viewer's reading of the output (viewer.scene.read: the file to draw lists, before any GL).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from lightbake.core.settings import Settings
from lightbake.fixtures import make_materials as mm
from lightbake.io import gltfdoc
from lightbake.run.bake import bake
from lightbake.viewer import scene as vscene

BOX = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float) * 0.4
FACES = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [2, 3, 7], [2, 7, 6],
                  [1, 2, 6], [1, 6, 5], [0, 4, 7], [0, 7, 3]])


def scene(path: Path, count: int) -> Path:
    side = int(np.ceil(np.sqrt(count)))

    def build(doc, blob):
        mats = [gltfdoc.add_material(doc, f"m{k}", (0.2 + 0.1 * (k % 7), 0.5, 0.5, 1)) for k in range(50)]
        mm.add_quad(doc, blob, "floor", [[-1, 0, side * 1.1], [side * 1.1, 0, side * 1.1], [side * 1.1, 0, -1],
                                         [-1, 0, -1]], mats[0])
        for i in range(count):
            mesh = gltfdoc.add_mesh(blob, f"box{i}", BOX, FACES, mats[i % len(mats)])
            gltfdoc.add_node(doc, f"n{i}", mesh, translation=((i % side) * 1.1, 0.0, (i // side) * 1.1))
        mm.add_lights(doc, [({"type": "directional", "intensity": 2.0}, {"rotation": [-0.5, 0, 0, 0.866]})])
    return mm.write(build, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--resolution", type=int, default=256)
    a = ap.parse_args(argv)
    settings = Settings(quality="draft", resolution=a.resolution)
    runs = []
    with tempfile.TemporaryDirectory() as d:
        p = scene(Path(d) / "nodes.glb", a.count)
        for i in range(a.repeat + 1):
            r = bake(p, Path(d) / "o.glb", settings).report
            t = time.perf_counter()
            vscene.read(Path(d) / "o.glb")  # what the viewer does before it draws
            view = time.perf_counter() - t
            if i:
                runs.append({s["name"]: s["seconds"] for s in r["stages"]} | {"total": r["seconds_total"],
                                                                              "viewer read": view})
    med = {k: statistics.median(x[k] for x in runs) for k in runs[0]}
    print(f"{a.count} nodes with a mesh each ({a.count * 12 + 2} triangles), draft at {a.resolution}, "
          f"median of {a.repeat}")
    print("  ".join(f"{k} {v:.2f} s" for k, v in med.items() if v >= 0.01))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
