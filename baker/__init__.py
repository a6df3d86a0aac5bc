"""lightbake: a radiosity lightmap baker for glTF game assets.

    from lightbake import bake, Settings, BakeError
    result = bake("scene.glb", "lit.glb", Settings(quality="medium"))

The package is the pipeline, bottom up; imports run one way, down:
- lightbake.core: the data crossing stages, settings, errors, tolerances, colour, transforms;
- lightbake.io: reading scenes (load and its glTF, OBJ and compression readers) and writing them
  (export, images);
- lightbake.rays: Embree ray casting (tracer, rtcore), compiled kernels, rasterisation, sampling,
  the Dask cluster;
- lightbake.stages: one module a stage (sides, unwrap, texels, surface, patches, form factors,
  solve, gather, relight, lightmap);
- lightbake.run: the orchestrator (bake) and what runs around it (report, cache, resources,
  info, convergence, batches);
- lightbake.cli (the command line), lightbake.viewer (reads only the files a bake wrote) and
  lightbake.fixtures (scenes shipped and generated).
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("lightbake")
except PackageNotFoundError:  # run from a checkout that was never installed
    __version__ = "unknown"

# Loaded when first used (PEP 562), so that importing lightbake.viewer or lightbake.cli does not
# load the whole baker (numba's kernels, Embree) before it needs it.
_PUBLIC = {"bake": "lightbake.run.bake", "Settings": "lightbake.core.settings", "BakeError": "lightbake.core.errors"}
__all__ = [*_PUBLIC, "__version__"]


def __getattr__(name):
    if name in _PUBLIC:
        return getattr(import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'lightbake' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_PUBLIC])
