"""The two-step unwrap of big scenes (issue 7, item 3): each mesh charted on its own, in worker
processes, cached by its content; then every chart packed at one world density."""

import numpy as np
import pytest

from lightbake import fixtures
from lightbake.core.settings import Settings
from lightbake.io import load
from lightbake.rays.raster import cross2
from lightbake.run.bake import bake
from lightbake.stages import unwrap


@pytest.fixture
def two_step(monkeypatch):
    monkeypatch.setattr(unwrap, "TWO_STEP_TRIANGLES", 1)
    monkeypatch.setattr(unwrap, "PARALLEL_TRIANGLES", 1)


def _density(scene, atlas):
    w, h = atlas.sizes[0]
    t = atlas.uv.astype(np.float64) * [w, h]
    area = 0.5 * np.abs(cross2(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))
    return np.bincount(scene.instance, area) / np.bincount(scene.instance, scene.areas)


def test_every_mesh_gets_the_requested_density(two_step, tmp_path):
    s = load.load(fixtures.CORNELL_BOX)
    a = unwrap.unwrap(s, Settings(texel_size=0.01, threads=2, cache=str(tmp_path)))
    # 1 / texel_size^2 = 1e4 texels per m^2; xatlas rounds each chart up to whole texels with
    # padding, so small charts (the 13 x 10 cm light) come out a little denser.
    d = _density(s, a)
    assert np.all((d > 0.95e4) & (d < 1.2e4)), d
    assert a.texels_per_metre == pytest.approx(100.0)


def test_parallel_equals_serial_and_the_cache_returns_the_same_charts(two_step, tmp_path, monkeypatch):
    s = load.load(fixtures.CORNELL_BOX)
    serial = unwrap.unwrap(s, Settings(resolution=128, threads=1, cache=str(tmp_path / "serial")))
    parallel = unwrap.unwrap(s, Settings(resolution=128, threads=2, cache=str(tmp_path)))
    np.testing.assert_array_equal(serial.uv, parallel.uv)
    assert len(list((tmp_path / "charts").glob("*.npz"))) == len(s.instances)
    log = tmp_path / "atlases"  # xatlas runs in a forked child (core.isolate): count through a file
    real = unwrap.xatlas.Atlas

    class Counted(real):  # counts the meshes charted (packing adds UV meshes, charting meshes)
        def add_mesh(self, *args, **kwargs):
            with open(log, "a") as f:
                f.write("1")
            return super().add_mesh(*args, **kwargs)

    def calls():
        return len(log.read_text()) if log.exists() else 0
    monkeypatch.setattr(unwrap.xatlas, "Atlas", Counted)
    cached = unwrap.unwrap(s, Settings(resolution=128, threads=1, cache=str(tmp_path)))
    assert calls() == 0  # only packing: every mesh's charts came from the cache
    np.testing.assert_array_equal(serial.uv, cached.uv)
    for i in range(len(s.instances)):
        np.testing.assert_array_equal(serial.vertex_map[i], cached.vertex_map[i])
    # A moved scene (the key is each mesh in its own frame) takes its charts from the cache too.
    from lightbake.fixtures import analytic
    moved = load.load(analytic.transformed(fixtures.CORNELL_BOX, tmp_path / "moved.glb", translation=(5.0, 1.0, -2.0)))
    log.unlink(missing_ok=True)
    unwrap.unwrap(moved, Settings(resolution=128, threads=1, cache=str(tmp_path)))
    assert calls() == 0


def test_a_two_step_bake_round_trips(two_step, tmp_path):
    r = bake(fixtures.CORNELL_BOX, tmp_path / "o.glb", Settings(quality="draft", resolution=64, cache=str(tmp_path / "c")))
    assert r.atlas.count == 1 and 40 < r.atlas.sizes[0].max() < 100
    v = r.gathered.value
    assert np.isfinite(v).all() and v.max() > 0
    # The vertex map composes back to the source vertices: TEXCOORD_1 per source corner.
    inst = r.scene.instances
    for i in range(len(inst)):
        s, c = inst.first_triangle[i], inst.triangle_count[i]
        corner_source = r.atlas.vertex_map[i][r.atlas.indices[i]]
        np.testing.assert_array_equal(corner_source, r.scene.corner_vertex[s:s + c])


def _chart_in_a_daemon(queue, cache):
    try:
        unwrap.TWO_STEP_TRIANGLES, unwrap.PARALLEL_TRIANGLES = 1, 1
        s = load.load(fixtures.CORNELL_BOX)
        queue.put(unwrap.unwrap(s, Settings(resolution=128, threads=2, cache=cache)).uv)
    except BaseException as e:  # noqa: BLE001 - sent to the test
        queue.put(f"{type(e).__name__}: {e}")


def test_parallel_charting_works_inside_a_daemonic_process(two_step, tmp_path):
    # A Dask worker is a daemonic process, where multiprocessing starts no children: a batch
    # bake of a big scene on a cluster failed with "daemonic processes are not allowed to have
    # children". The charting processes are forked directly (core.isolate).
    import multiprocessing
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    p = ctx.Process(target=_chart_in_a_daemon, args=(queue, str(tmp_path / "d")), daemon=True)
    p.start()
    uv = queue.get(timeout=120)
    p.join()
    assert not isinstance(uv, str), uv
    serial = unwrap.unwrap(load.load(fixtures.CORNELL_BOX), Settings(resolution=128, threads=1, cache=str(tmp_path / "s")))
    np.testing.assert_array_equal(uv, serial.uv)
