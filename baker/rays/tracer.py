"""Embree ray casting for the stages that cast rays (texels, form factors, gather).

The scene is recentred on its bounding box and scaled by its diagonal in float64 before the cast
to float32 (as trimesh's Embree wrapper does), so a scene at 1 mm, at 10 km or 100 km from the
origin is traced with the same relative precision. A triangle whose node says cast_shadows =
false (Scene.node_settings) is not in Embree's scene at all (its corners are NaN there, which
Embree's build skips, so every other triangle keeps its primitive index): no ray of any stage
(shadow, gather, form factor, texel probes) meets it, while its own texels still cast rays and
receive light. Ray origins move off their surface by
tolerances.RAY_OFFSET of the diagonal. Rays go to Embree in chunks on a thread pool, through
compiled loops that call it directly (rays.rtcore) or, where that is not available, through
embreex's batch call; both release the GIL, and every ray's result depends on that ray alone, so
the output does not depend on the thread count. Stages split into blocks with their own random
streams (map_blocks) run whole blocks on the threads, or on a Dask cluster.
"""

from __future__ import annotations

import os
import socket
import threading
import types
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from embreex.mesh_construction import TriangleMesh
from embreex.rtcore_scene import EmbreeScene

from lightbake.core import errors, progress, tolerances
from lightbake.core.data import Scene
from lightbake.core.errors import BakeError
from lightbake.rays import kernels, rtcore

_NO_TWIN = np.zeros(0, np.int32)
_NO_LIMIT = np.zeros(0, np.float32)
_serial = threading.local()  # set on a thread that runs one of map_blocks' items


class Tracer:
    """Casts world-space rays against a Scene's triangles. Counts every ray it casts."""

    MAX_LAYERS = 64  # see-through surfaces a ray passes before it counts as stopped

    def __init__(self, scene: Scene, threads: int = 1, chunk: int = 1 << 16, surface=None, seed: int = 0):
        """surface: a surface.Surface; with MASK or BLEND materials, rays pass where they are
        transparent (`intersect` and `transmittance`). seed: for BLEND's random pass-through."""
        self.centre = scene.bounds.mean(0)
        self.scale = scene.diagonal
        self.geometric_normals = scene.geometric_normals.astype(np.float64)
        self.scene_material = scene.material
        self.twin = None
        self.front_triangles = scene.triangle_count
        self._positions = ((scene.positions - self.centre) / self.scale).astype(np.float32)
        self.occluders = occluders(scene)
        if not self.occluders.all():
            self._positions[~self.occluders] = np.nan  # out of Embree's scene (its build skips NaN triangles)
        self._embree = self._build(self._positions)
        self.threads = max(1, int(threads))
        self.chunk = max(1024, int(chunk))
        self.offset = tolerances.RAY_OFFSET * self.scale  # metres
        self.rays = 0
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.surface = surface if surface is not None and surface.see_through.any() else None
        self.seed = int(seed) & 0xFFFFFFFF
        self._calls = 0
        self.passed = 0  # see-through layers rays went through
        self.cluster = None  # a dask.distributed Client: map_blocks sends its blocks there
        self.cluster_blocks = 0  # blocks that ran on the cluster, and the worker processes that ran them
        self.cluster_processes = set()
        self.stage = None  # the report's name of the stage casting (run.bake sets it), for cluster_stages
        self.cluster_stages = set()  # the stages whose blocks ran on the cluster
        self._cluster_data = {}  # id -> (object, its future on the cluster)

    @property
    def embree(self):
        """Embree's scene: an rtcore.Scene (Embree's C API from compiled loops) or embreex's."""
        return self._embree

    @property
    def local_positions(self) -> np.ndarray:
        """(n, 3, 3) float32 the triangles in Embree's frame (recentred, over the diagonal); NaN
        for the triangles that block no light (`occluders` False)."""
        return self._positions

    @staticmethod
    def _build(local_positions):
        """Embree's BVH: called directly from compiled loops (rays.rtcore) where that is
        checked to work, else through embreex's batch call."""
        if rtcore.available():
            return rtcore.Scene(local_positions)
        es = EmbreeScene()
        TriangleMesh(es, local_positions)
        return es

    def __getstate__(self):
        """For a Dask worker (map_blocks with a cluster): everything but Embree's BVH, the thread
        pool, the lock and the cluster; the worker builds its own BVH from the same float32
        triangles, so its rays meet exactly what this process's would, and casts on one thread
        (the worker's threads each run a block)."""
        state = {k: v for k, v in self.__dict__.items()
                 if k not in ("_embree", "_pool", "_lock", "cluster", "cluster_processes", "_cluster_data")}
        state["threads"] = 1
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._embree = self._build(self._positions)
        self._pool = None
        self._lock = threading.Lock()
        self.cluster = None
        self.cluster_processes = set()
        self.cluster_stages = set()
        self._cluster_data = {}

    def set_scene(self, scene: Scene, surface=None):
        """Adopt a scene with back faces appended (stages.sides): the ray scene is unchanged (its
        front triangles); a ray meeting the back of a triangle with a copy now meets the copy's
        front. surface: the new scene's surface.Surface, for transparency."""
        if scene.front_triangles not in (None, self.front_triangles):
            raise ValueError("the new scene's front triangles are not this tracer's")
        self.geometric_normals = scene.geometric_normals.astype(np.float64)
        self.scene_material = scene.material
        self.twin = scene.twin if scene.twin is not None and (scene.twin >= 0).any() else None
        if surface is not None:
            self.surface = surface if surface.see_through.any() else None

    def close(self):
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self._cluster_data and self.cluster is not None:
            self.cluster.cancel([f for _, f in self._cluster_data.values()])
        self._cluster_data = {}

    def _local(self, origins, directions):
        origins = np.ascontiguousarray(origins, np.float64).reshape(-1, 3)
        directions = np.ascontiguousarray(directions, np.float64).reshape(-1, 3)
        o = np.empty(origins.shape, np.float32)
        d = np.empty(directions.shape, np.float32)
        kernels.to_local(origins, directions, self.centre, float(self.scale), o, d)
        return o, d

    def _distances(self, distances):
        dist = np.ascontiguousarray(distances, np.float64).reshape(-1)
        out = np.empty(len(dist), np.float32)
        kernels.scale_distances(dist, float(self.scale), out)
        return out

    def map_blocks(self, fn, items, work=None):
        """fn(item) for each item, in order (an iterator), the items spread over the tracer's
        threads; the casts inside one item run on its own thread. For work split into independent
        blocks (each with its own random stream): the ray generation and hit processing around the
        casts then run in parallel with them, and results do not depend on the thread count.
        work: the rays each item casts (default: one each), told to core.progress as items finish."""
        items = list(items)
        if progress.listening() and not _on_block_thread() and items:
            return self._told(self._map(fn, items), [1] * len(items) if work is None else list(work),
                              None if work is None else "rays")
        return _interruptible(self._map(fn, items))

    @staticmethod
    def _told(results, work, unit):
        total, done = float(sum(work)), 0.0
        progress.tell(0.0, total, unit)
        for k, r in enumerate(_interruptible(results)):
            done += work[k]
            progress.tell(done, total)
            yield r

    def _map(self, fn, items):
        if self.cluster is not None and len(items) > 1 and not _on_block_thread():
            return self._map_on_cluster(fn, items)
        if self._pool is None or len(items) <= 1 or _on_block_thread():
            return (fn(item) for item in items)

        def call(item):
            _serial.on = True
            try:
                return fn(item)
            finally:
                _serial.on = False
        return self._pool.map(call, items)

    def count(self, n: int) -> None:
        """Count n rays cast (and, on a map_blocks or cluster thread, the block's)."""
        with self._lock:
            self.rays += n
        if _on_block_thread():
            _serial.rays = getattr(_serial, "rays", 0) + n
        else:
            errors.raise_pending_on_main_thread()  # a signal noted inside numba's compiler: stop here

    def _map_on_cluster(self, fn, items):
        """map_blocks on a Dask cluster. fn is a closure over this tracer and the stage's arrays:
        each object it closes over is sent to every worker once a bake (scatter, broadcast; the
        gather's passes and the form factors share the texels, patches and tracer), the function
        itself without them, and each item is a task; results come back in item order. A task
        whose worker dies runs again elsewhere (rays.cluster.RETRIES): a block's result depends on
        its item alone (its own random stream), so a retry gives the same numbers."""
        from dask.distributed import KilledWorker

        from lightbake.rays.cluster import RETRIES
        client = self.cluster
        cells = [c.cell_contents for c in fn.__closure__ or ()]
        shared = [self._shared_future(v) for v in cells]
        bare = client.scatter(types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__,
                                                 tuple(types.CellType() for _ in cells)), broadcast=True, hash=False)
        stage = getattr(fn, "__qualname__", "block").split(".")[0]
        futures = [client.submit(_run_block, bare, shared, item, retries=RETRIES, pure=False,
                                 key=f"lightbake-{stage}-{k}-{id(items)}") for k, item in enumerate(items)]
        try:
            for k, f in enumerate(futures):
                try:
                    result, rays, where = f.result()
                except KilledWorker:
                    raise BakeError(stage, f"ray block {k} of {len(futures)}: the cluster's workers running it died "
                                           f"{RETRIES + 1} times") from None
                self.count(rays)
                with self._lock:
                    self.cluster_blocks += 1
                    self.cluster_processes.add(where)
                    if self.stage is not None:
                        self.cluster_stages.add(self.stage)
                yield result
        finally:
            client.cancel(futures + [bare])

    def _shared_future(self, value):
        """The cluster's copy of an object a stage closes over, sent once (kept with the object,
        so that its id stays its own) until the tracer closes."""
        with self._lock:
            if id(value) not in self._cluster_data:
                future = self.cluster.scatter(value, broadcast=True, hash=False)
                self._cluster_data[id(value)] = (value, future)
            return self._cluster_data[id(value)][1]

    def _chunks(self, n, fn):
        bounds = [(s, min(s + self.chunk, n)) for s in range(0, n, self.chunk)]
        if self._pool is None or len(bounds) == 1 or _on_block_thread():
            for s, e in bounds:
                fn(s, e)
        else:
            list(self._pool.map(lambda b: fn(*b), bounds))
        self.count(n)

    def intersect(self, origins: np.ndarray, directions: np.ndarray, max_distance: np.ndarray | None = None,
                  stream: int | None = None, local: tuple | None = None, first: int = 0):
        """Closest hits of rays (m, 3) world origins and directions (any length).

        Returns (triangle (m,) int32, -1 for a miss; u, v (m,) float32 barycentrics of corners 1
        and 2; distance (m,) float64 metres, inf for a miss; front (m,) bool, the ray met the
        triangle's front face). With see-through materials, a ray passes a MASK surface where
        its alpha is under the cutoff, and a BLEND surface with probability (1 - alpha) x its
        mean colour (a random choice per ray and layer, reproducible from the seed and `stream`:
        callers on map_blocks' threads pass their block's, the others get one per call in turn).
        local: the same rays in Embree's frame, (origins, unit directions) (m, 3) float32, as
        `_local` makes them, from a caller that made them with the rays (kernels.gather_rays).
        first: the index of the first ray in its stream, for a caller that casts a stream's rays
        in pieces (its see-through choices are then those of one call)."""
        tri, u, v, t, front = self._intersect(origins, directions, max_distance, local)
        if self.surface is None:
            return tri, u, v, t, front
        if stream is None:
            with self._lock:
                call = self._calls
                self._calls += 1
        else:
            call = int(stream) & 0xFFFFFFFFFFFF
        origins = np.asarray(origins, np.float64)
        d = np.asarray(directions, np.float64)
        d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        travelled = np.zeros(len(tri))
        live = np.flatnonzero(tri >= 0)
        for layer in range(self.MAX_LAYERS):
            live = live[self.surface.see_through[tri[live]]]
            if len(live) == 0:
                break
            albedo, alpha, blend = self._layer(tri[live], u[live], v[live])
            p_pass = (1 - alpha) * np.where(blend, albedo.mean(1), 1.0)
            go = _uniform(live + first, layer, call, self.seed) < np.clip(p_pass, 0, 1)
            live = live[go]
            if len(live) == 0:
                break
            self.passed += len(live)
            travelled[live] += t[live] + self.offset
            start = origins[live] + d[live] * travelled[live, None]
            rest = None if max_distance is None else np.maximum(np.asarray(max_distance, np.float64)[live] - travelled[live], 0)
            tri[live], u[live], v[live], t2, front[live] = self._intersect(start, d[live], rest)
            t[live] = t2
        hit = tri >= 0
        t[hit] += travelled[hit]
        return tri, u, v, t, front

    def transmittance(self, origins: np.ndarray, directions: np.ndarray, distances: np.ndarray) -> np.ndarray:
        """(m, 3) fraction of light that travels `distances` (metres) along each ray: 0 where an
        opaque surface is in the way; with see-through materials the product over the layers
        passed of 1 for a MASK cut-out and (1 - alpha) x colour for BLEND."""
        if self.surface is None:
            return np.where(self.occluded(origins, directions, distances), 0.0, 1.0)[:, None].repeat(3, 1)
        # Closest hits from the start (an occlusion query first would cast every blocked ray twice).
        start = np.asarray(origins, np.float64)
        d = np.asarray(directions, np.float64)
        d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        rest = np.asarray(distances, np.float64)
        out = np.zeros((len(start), 3))
        live = np.arange(len(start))
        weight = np.ones((len(start), 3))
        for _ in range(self.MAX_LAYERS):
            tri, u, v, t, _ = self._intersect(start, d[live], rest)
            clear = tri < 0
            out[live[clear]] = weight[clear]
            keep = np.flatnonzero(~clear & self.surface.see_through[np.maximum(tri, 0)])
            if len(keep) == 0:
                break
            albedo, alpha, blend = self._layer(tri[keep], u[keep], v[keep])
            tint = np.where(blend[:, None], np.clip(albedo, 0, 1), 1.0)
            self.passed += len(keep)
            step = t[keep] + self.offset
            live, weight = live[keep], weight[keep] * (1 - alpha)[:, None] * tint
            start, rest = start[keep] + d[live] * step[:, None], rest[keep] - step
            lit = weight.max(1) > 0
            out[live[lit & (rest <= 0)]] = weight[lit & (rest <= 0)]  # past the last layer: at the light
            go = lit & (rest > 0)
            live, weight, start, rest = live[go], weight[go], start[go], rest[go]
            if len(live) == 0:
                break
        return out

    def _layer(self, tri, u, v):
        """albedo (m, 3), alpha (m,) and whether BLEND (m,) at ray hits on see-through triangles."""
        bary = np.stack([1 - u - v, u, v], 1).astype(np.float64)
        albedo, _, alpha = self.surface.at(tri, bary)
        return albedo, alpha, self.surface.alpha_mode[self.scene_material[tri]] == 2

    def _intersect(self, origins, directions, max_distance=None, local=None):
        o, d = self._local(origins, directions) if local is None else local
        m = len(o)
        tri = np.full(m, -1, np.int32)
        u = np.zeros(m, np.float32)
        v = np.zeros(m, np.float32)
        t = np.empty(m, np.float64)
        front = np.empty(m, bool)
        dists = None if max_distance is None else self._distances(max_distance)
        twin = self.twin if self.twin is not None else _NO_TWIN
        scale = float(self.scale)

        def run(s, e):
            # The back of a double-sided triangle is its copy's front (kernels.hits).
            if isinstance(self._embree, rtcore.Scene):
                prim, hu, hv, tfar = np.empty(e - s, np.int32), u[s:e], v[s:e], np.empty(e - s, np.float32)
                self._embree.intersect(o[s:e], d[s:e], _NO_LIMIT if dists is None else dists[s:e], prim, hu, hv, tfar)
                kernels.hits(prim, prim, hu, hv, tfar, d[s:e], scale,
                             self.geometric_normals, twin, tri[s:e], u[s:e], v[s:e], t[s:e], front[s:e])
                return
            kw = {} if dists is None else {"dists": dists[s:e]}
            r = self._embree.run(o[s:e], d[s:e], output=1, **kw)
            kernels.hits(r["primID"], r["geomID"], r["u"], r["v"], r["tfar"], d[s:e], scale,
                         self.geometric_normals, twin, tri[s:e], u[s:e], v[s:e], t[s:e], front[s:e])

        if m:
            self._chunks(m, run)
        return tri, u, v, t, front

    def occluded(self, origins: np.ndarray, directions: np.ndarray, distances: np.ndarray) -> np.ndarray:
        """(m,) bool: something lies within `distances` (metres) along each ray."""
        o, d = self._local(origins, directions)
        m = len(o)
        out = np.zeros(m, bool)
        dist = self._distances(distances)

        def run(s, e):
            if isinstance(self._embree, rtcore.Scene):
                self._embree.occluded(o[s:e], d[s:e], dist[s:e], out[s:e])
                return
            r = self._embree.run(o[s:e], d[s:e], dists=dist[s:e], query="OCCLUDED")
            out[s:e] = np.asarray(r) >= 0

        if m:
            self._chunks(m, run)
        return out

    def lift(self, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Points moved off their surface along the normals by the scene's ray offset."""
        return points + normals * self.offset


def _interruptible(results):
    """The results of map_blocks, raising between them a signal noted where it could not be raised
    (core.errors.raise_for_signal: inside numba's compiler, on the main thread)."""
    for r in results:
        errors.raise_pending_on_main_thread()
        yield r


def _on_block_thread() -> bool:
    """Whether this thread runs one of map_blocks' items (its casts then stay on it)."""
    return getattr(_serial, "on", False)


def items_per_block(n: int, per: int, block_rays: int, least: int) -> int:
    """Items (texels or patches, `per` rays each) in one block of a ray stage: at most block_rays
    rays, and at least 8 blocks (of `least` items or more) so that the threads finish together.
    The split depends on the items and rays alone, not on the threads."""
    step = max(1, block_rays // max(per, 1))
    return max(min(step, -(-n // 8)), min(step, least))


def block_streams(blocks: list, rng: np.random.Generator) -> list:
    """[(block, its own random stream)], the streams drawn from rng in block order: a block's rays
    do not depend on which thread (or machine) casts it, or when."""
    seeds = rng.integers(0, 1 << 63, size=len(blocks))
    return [(b, np.random.default_rng(int(k))) for b, k in zip(blocks, seeds)]


def _run_block(bare, cells, item):
    """A Dask task: one block of a ray stage. bare: the stage's function without its closure;
    cells: the worker's copies of what it closes over (each unpickled once a worker, the tracer
    rebuilding its BVH then). Returns the result, the rays the block cast and where it ran (host
    name and process id)."""
    fn = types.FunctionType(bare.__code__, bare.__globals__, bare.__name__, bare.__defaults__,
                            tuple(types.CellType(v) for v in cells))
    _serial.on, _serial.rays = True, 0
    try:
        return fn(item), _serial.rays, f"{socket.gethostname()}:{os.getpid()}"
    finally:
        _serial.on = False


def _uniform(index: np.ndarray, layer: int, call: int, seed: int) -> np.ndarray:
    """Uniform numbers in [0, 1) from a hash (splitmix64) of (ray index, layer, call, seed): the
    same for a ray whatever the thread count or chunking."""
    with np.errstate(over="ignore"):
        x = (np.asarray(index, np.uint64) * np.uint64(0x9E3779B97F4A7C15)
             ^ np.uint64((layer * 0x632BE59BD9B4E019 + call * 0x85EBCA77C2B2AE63 + seed) & 0xFFFFFFFFFFFFFFFF))
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        x = x ^ (x >> np.uint64(31))
    return (x >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def occluders(scene: Scene) -> np.ndarray:
    """(n,) bool: the triangles that block light, those of nodes that do not say cast_shadows =
    false (Scene.node_settings; back copies follow their node, but are not in the ray scene)."""
    settings = scene.node_settings()
    if settings is None:
        return np.ones(scene.triangle_count, bool)
    return np.asarray(settings.cast_shadows, bool)[scene.instance]
