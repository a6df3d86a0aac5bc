"""`lightbake view` loads no scipy (half a second of its start): the chart labels of the viewer's
uv modes come from viewer.scene.components, checked here against scipy's connected components."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from lightbake.viewer.scene import components


@pytest.mark.parametrize("seed", range(6))
def test_component_labels_are_scipy_s(seed):
    """Random sparse graphs (isolated nodes, paths numbered backwards, self-loops, repeated edges)
    get exactly scipy's labels, numbered in order of each component's lowest node."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 3000))
    m = int(rng.integers(0, 2 * n))
    a, b = rng.integers(0, n, m), rng.integers(0, n, m)
    if seed % 2:  # a long path visited from its high end: the most rounds of hooking
        path = np.arange(n)[::-1]
        a, b = np.concatenate([a, path[:-1]]), np.concatenate([b, path[1:]])
    count, want = connected_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)), directed=False)
    got = components(n, a, b)
    assert np.array_equal(got, want) and got.max() + 1 == count


def test_no_edges_and_no_nodes():
    assert np.array_equal(components(4, np.zeros(0, int), np.zeros(0, int)), [0, 1, 2, 3])
    assert len(components(0, np.zeros(0, int), np.zeros(0, int))) == 0


def test_reading_a_lightmapped_file_loads_no_scipy():
    """The viewer reads Blender's hierarchy scene (a second, Lightmap Pack UV map: TEXCOORD_1) and
    labels its charts without scipy, in a fresh interpreter."""
    code = ("import sys\nfrom lightbake import fixtures\nfrom lightbake.viewer import scene\n"
            "v = scene.read(fixtures.path('blender/hierarchy_yup.glb'))\n"
            "print('scipy' in sys.modules, max(int(d.chart.max()) for d in v.draws if d.chart is not None) > 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "True"]
