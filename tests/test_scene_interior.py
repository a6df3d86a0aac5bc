"""The generated interior (lightbake.fixtures.interior, benchmarks/interior.py): every triangle
wound as its normals say, none degenerate, and the file reads back with all of them."""

from pathlib import Path

import numpy as np

from lightbake.fixtures.interior import build, interior
from lightbake.io import load


def test_every_triangle_faces_the_way_its_normals_do():
    for name, parts in build(detail=0.25).items():
        p, n, f = parts.arrays()
        tri = p[f]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = np.linalg.norm(cross, axis=1) / 2
        assert area.min() > 1e-6, name
        facing = np.einsum("ij,ij->i", cross / (2 * area[:, None]), n[f].mean(1))
        assert facing.min() > 0.5, (name, int((facing <= 0.5).sum()))


def test_the_file_holds_every_triangle(tmp_path: Path):
    count = interior(tmp_path / "i.glb", detail=0.25)
    assert count == sum(p.triangles for p in build(detail=0.25).values())
    scene = load.load(tmp_path / "i.glb")
    assert len(scene.positions) == count
    lo, hi = scene.bounds
    assert np.allclose(hi - lo, [32.8, 11.4, 29.6], atol=0.01), hi - lo


def test_the_decimated_copy_is_smaller_faces_its_normals_and_is_the_same_each_time(tmp_path: Path):
    """fixtures/interior_decimated.py: vertex clustering keeps the flat parts (walls, slabs, steps
    larger than a cube), thins the curved ones, drops no triangle the wrong way round, and writes
    the same bytes twice."""
    from lightbake.fixtures.interior_decimated import decimate, decimated
    full = build(detail=0.25)
    small = decimate(full, 0.04)
    assert len(small["plaster"][2]) == full["plaster"].triangles  # boxes of 40 cm and more: untouched
    assert sum(len(f) for _, _, f in small.values()) < 0.9 * sum(p.triangles for p in full.values())
    for name, (p, n, f) in small.items():
        tri = p[f]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = np.linalg.norm(cross, axis=1) / 2
        assert area.min() > 1e-6, name
        assert np.einsum("ij,ij->i", cross / (2 * area[:, None]), n[f].mean(1)).min() > 0.5, name
    a, b = tmp_path / "a.glb", tmp_path / "b.glb"
    assert decimated(a, detail=0.25) == decimated(b, detail=0.25) == sum(len(f) for _, _, f in small.values())
    assert a.read_bytes() == b.read_bytes()
    lo, hi = load.load(a).bounds
    assert np.allclose(hi - lo, [32.8, 11.4, 29.6], atol=0.05), hi - lo
