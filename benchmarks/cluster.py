"""One scene's ray blocks on a Dask cluster (issue 7, item 5): seconds against a bake in one process,
and whether the bytes are the same.

    python benchmarks/cluster.py [SCENE] [--workers 2] [--resolution 256] [--repeat 3]

The in-process bake uses as many threads as the cluster has workers (each worker one thread), so
both have the same cores. On one machine the cluster cannot be faster: the figure is its overhead
(the stage's arrays sent to each worker once a stage, a task a block). The cluster is started once
and reused, as a pipeline's would be; its start-up is printed apart.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.rays.cluster import client_for
from lightbake.run.bake import bake


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", default=str(fixtures.CORNELL_BOX))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    here = Settings(quality=a.quality, resolution=a.resolution, threads=a.workers, seed=1)
    remote = Settings(quality=a.quality, resolution=a.resolution, threads=1, seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        local_s, cluster_s, blocks = [], [], 0
        bake(a.scene, tmp / "warm" / "c.glb", here)  # imports and compiled kernels
        for _ in range(a.repeat):
            t = time.perf_counter()
            bake(a.scene, tmp / "here" / "c.glb", here)
            local_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        client, cluster = client_for(f"local:{a.workers}")
        start = time.perf_counter() - t
        try:
            bake(a.scene, tmp / "warm" / "d.glb", remote, cluster=client)  # the workers' imports
            for _ in range(a.repeat):
                t = time.perf_counter()
                res = bake(a.scene, tmp / "dask" / "c.glb", remote, cluster=client)
                cluster_s.append(time.perf_counter() - t)
                blocks = res.report["cluster"]["blocks"]
        finally:
            client.close()
            cluster.close()
        same = all((tmp / "here" / n).read_bytes() == (tmp / "dask" / n).read_bytes()
                   for n in ("c.glb", "c_lightmap0.exr"))
    lm, cm = statistics.median(local_s), statistics.median(cluster_s)
    print(f"scene {a.scene}, {a.quality}, resolution {a.resolution}, median of {a.repeat}")
    print(f"in one process, {a.workers} threads: {lm:.2f} s")
    print(f"LocalCluster of {a.workers} workers (1 thread each), {blocks} ray blocks: {cm:.2f} s "
          f"({cm / lm:.2f}x); cluster start-up {start:.1f} s apart")
    print(f"same bytes (glb and EXR): {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
