"""Thin gaps against Cycles: the Blender gap rooms (fixtures/blender/gaps: an emissive
double-sided plane 0.1 mm, 1 mm and 1 cm under the ceiling) baked at each --resolution, and the
room's mean (walls and floor, tests/test_gaps.py's room_mean) over Cycles' stored one.

    python benchmarks/gaps.py [--resolutions 256] [--seeds 0] [--kind double|single]

Prints one row a resolution and seed: the ratio for each gap (1.000: as bright as Cycles).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LABELS = ("0.1mm", "1mm", "10mm")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolutions", nargs="+", type=int, default=[256])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--kind", choices=("double", "single"), default="double")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT / "tests"))
    import test_gaps  # room_mean, cycles_room_mean and the fixtures' folder

    from lightbake import Settings, bake
    print(f"{'resolution':>10} {'seed':>4} " + " ".join(f"{label:>7}" for label in LABELS))
    with tempfile.TemporaryDirectory() as d:
        for resolution in a.resolutions:
            for seed in a.seeds:
                ratios = []
                for label in LABELS:
                    result = bake(test_gaps.GAPS / f"gap_{label}_{a.kind}.glb", Path(d) / f"{label}.glb",
                                  Settings(resolution=resolution, seed=seed))
                    ratios.append(test_gaps.room_mean(result) / test_gaps.cycles_room_mean(label, a.kind))
                print(f"{resolution:>10} {seed:>4} " + " ".join(f"{r:>7.4f}" for r in ratios), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
