"""Scale (issue 7, item 3): a generated city block of about a million triangles, baked at medium
quality on this machine, with seconds and peak memory per stage.

    python benchmarks/city.py [--buildings 400] [--subdivide 14] [--texel-size 0.5] [--quality medium]
    python benchmarks/city.py --buildings 100 --subdivide 8 --write city.glb   (the scene alone: 84,000 triangles)

Buildings are boxes on a 20 x 20 grid (random heights), each face split into subdivide x
subdivide quads (6 x s^2 x 2 triangles a building), on a ground plane, under a sun and a sky.
Each stage's seconds come from the report; peak memory is VmHWM after resetting the watermark past
the imports, read after each stage by a stage listener. xatlas runs in a forked child
(core.isolate), whose peak (ru_maxrss, the pages it shares with the parent counted too) is printed
apart.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from peak import reset, since  # benchmarks/peak.py, beside this script

from lightbake.fixtures.city import city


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
    from lightbake.core.settings import Settings
    from lightbake.run import report
    from lightbake.run.bake import bake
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
              f"(core.isolate, the parent's pages shared with it counted too): {child / 2**30:.2f} GiB")
        print(json.dumps({"triangles": tris, "texels": rep["texels"], "seconds": rep["seconds_total"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
