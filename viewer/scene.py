"""What the viewer shows, read from the files alone: a glTF/GLB and its images.

This module reads the output as a game engine would (its own JSON, buffer and accessor decoding,
DracoPy for Draco-compressed sources, Pillow for images) and imports nothing of the baker (only
lightbake.viewer): a screenshot is then a check of the files, not of the baker's memory.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from .gltf_file import ARRAYS, parse
from .lights import MAX_LAYERS, read_light


class ViewerError(Exception):
    """A file the viewer cannot show. The CLI maps it to exit status 2."""


_DT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_N = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_NORM = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_DRACO = "KHR_draco_mesh_compression"
_MESHOPT = ("EXT_meshopt_compression", "KHR_meshopt_compression")
# Extensions a file may require that the viewer reads (the compressions, quantised accessors,
# texture transforms, WebP, emissive strength) or may leave aside without drawing the scene wrong
# (lights: the lightmaps light it; unlit; MOZ_lightmap, which it reads). Any other required one is
# refused, as a glTF loader must: a file requiring KTX2 textures or GPU instancing would be drawn
# untextured or one instance only.
_REQUIRED_READ = {_DRACO, *_MESHOPT, "KHR_mesh_quantization", "KHR_texture_transform", "EXT_texture_webp",
                  "KHR_materials_emissive_strength", "KHR_lights_punctual", "KHR_materials_unlit", "MOZ_lightmap"}


@dataclass
class Texture:
    """RGBA8 pixels (H, W, 4) uint8 as stored, whether they are sRGB-encoded, and the glTF
    sampler's filters and wraps (GL enums; None: the viewer's choice)."""

    pixels: np.ndarray  # uint8 RGBA, or float32 RGB (an EXR lightmap)
    srgb: bool
    min_filter: int | None = None
    mag_filter: int | None = None
    wrap_s: int = 10497
    wrap_t: int = 10497


@dataclass
class Draw:
    """One primitive placed by one node, in world space.

    positions, normals: (v, 3) float32; uv0, uv1: (v, 2) float32 (uv1 zeros where absent);
    indices: (t, 3) uint32; base_color: (4,) linear; base_texture: index into View.textures or
    -1; emission: (3,) linear radiance; emissive_texture; lightmap: texture index or -1;
    lightmap_intensity; chart: (t,) int32 lightmap chart per triangle (connected in TEXCOORD_1);
    texel_size: (t,) float32 world metres per unit of TEXCOORD_1 per triangle, sqrt(world area / uv area)
    (0 where unknown; over the lightmap's sqrt(width x height): metres per texel)."""

    name: str
    positions: np.ndarray
    normals: np.ndarray
    uv0: np.ndarray
    uv1: np.ndarray
    indices: np.ndarray
    base_color: np.ndarray
    base_texture: int
    emission: np.ndarray
    emissive_texture: int
    lightmap: int
    lightmap_intensity: float
    chart: np.ndarray
    texel_size: np.ndarray
    base_uv: int = 0  # the TEXCOORD the base colour texture reads
    base_uv_transform: np.ndarray = None  # (3, 3) KHR_texture_transform of the base colour's uvs (None: identity)
    emissive_uv_transform: np.ndarray = None  # (3, 3) the emissive texture's, likewise
    lightmap_rgbm: bool = False  # the lightmap is RGBM: value = rgb * a * intensity
    double_sided: bool = False  # glTF doubleSided: else back faces are culled, as engines do
    alpha_mode: str = "OPAQUE"  # glTF alphaMode: OPAQUE (alpha ignored), MASK (alpha test), BLEND (blended)
    alpha_cutoff: float = 0.5  # MASK: fragments whose alpha is below this are discarded
    tangents: np.ndarray = None  # (v, 4) float32 world tangent xyz and handedness w (glTF TANGENT, else from uv0)
    normal_texture: int = -1  # the material's normalTexture (linear), or -1
    normal_scale: float = 1.0
    normal_uv: int = 0
    normal_uv_transform: np.ndarray = None
    directional: tuple = None  # lightbake --directional: (r, g, b) texture indices on TEXCOORD_1, or None
    directional_scale: np.ndarray = None  # (3, 3) per colour, per axis: u = texel x scale + bias
    directional_bias: np.ndarray = None
    layers: tuple = ()  # issue 29's light layers: (name, texture, intensity) each (lights.LAYERS_GLSL)
    shadowmask: int = -1  # issue 29: the material's extras.lightbake.shadowmask texture (linear RGBA, TEXCOORD_1), or -1


@dataclass
class Camera:
    name: str
    world_from_camera: np.ndarray  # (4, 4)
    yfov: float
    znear: float
    zfar: float | None


@dataclass
class View:
    draws: list
    textures: list
    cameras: list
    bounds: np.ndarray  # (2, 3)
    notes: list = field(default_factory=list)
    probes: dict | None = None  # the scene's extras.lightbake.probes (lightbake --probes), or None
    lights: list = field(default_factory=list)  # lights.Light: every punctual light of the default scene


def read_layers(entries, path, material: int) -> tuple:
    """((name, texture index into the glTF's textures, intensity), ...) of a material's
    extras.lightbake.layers, () where it has none."""
    if entries is None:
        return ()
    try:
        out = tuple((str(e["name"]), int(e["index"]), float(e.get("intensity", 1.0))) for e in entries)
    except (KeyError, TypeError, ValueError):
        raise ViewerError(f"{path}: material {material}'s extras.lightbake.layers is not a list of "
                          f"{{name, index, intensity}}: {entries}") from None
    if len(out) > MAX_LAYERS:
        raise ViewerError(f"{path}: material {material} has {len(out)} light layers; the viewer draws at most {MAX_LAYERS}")
    return out


def check_layer_weights(view, weights: dict | None) -> dict | None:
    """weights {layer name: weight} (None: none given), refused where no material of the view has
    that layer."""
    if not weights:
        return None
    names = {name for d in view.draws for name, _, _ in d.layers}
    unknown = sorted(set(weights) - names)
    if unknown:
        raise ViewerError(f"--layer {unknown[0]}: the file has no such light layer (layers: {', '.join(sorted(names)) or 'none'}; "
                          "bake with --layers)")
    return dict(weights)


def _local(n) -> np.ndarray:
    if n.matrix:
        return np.asarray(n.matrix, np.float64).reshape(4, 4).T
    t = np.asarray(n.translation or [0, 0, 0], float)
    x, y, z, w = n.rotation or [0, 0, 0, 1]
    q = np.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / q, y / q, z / q, w / q
    s = np.asarray(n.scale or [1, 1, 1], float)
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = r * s
    m[:3, 3] = t
    return m


class _Doc:
    def __init__(self, path: Path):
        self.path = path
        try:
            self.doc, blob = parse(path)
        except Exception as e:
            raise ViewerError(f"{path}: not a glTF file the viewer can read ({type(e).__name__}: {e})") from None
        for name in ARRAYS:
            if not isinstance(self.doc.get(name), list):
                raise ViewerError(f"{path}: /{name} is not an array")
        unread = [e for e in self.doc.extensionsRequired if e not in _REQUIRED_READ]
        if unread:
            raise ViewerError(f"{path}: /extensionsRequired lists {', '.join(map(str, unread))}, which the viewer "
                              "does not read")
        self.buffers = []
        self._meshopt_views = {}  # view index -> its decoded bytes (EXT_meshopt_compression)
        for i, b in enumerate(self.doc.buffers):
            ext = b.extensions if isinstance(b.extensions, dict) else {}
            if any(isinstance(ext.get(e), dict) and ext[e].get("fallback") is True for e in _MESHOPT):
                self.buffers.append(b"")  # a meshopt fallback: its views are read decoded
                continue
            if b.uri is None:
                data = blob
                if data is None:
                    raise ViewerError(f"{path}: /buffers/{i} has no data")
            elif b.uri.startswith("data:"):
                import base64
                data = base64.b64decode(b.uri.split(",", 1)[1])
            else:
                f = (path.parent / unquote(b.uri)).resolve()
                if path.parent.resolve() not in f.parents or not f.is_file():
                    raise ViewerError(f"{path}: /buffers/{i} uri {b.uri!r} is not a file beside the asset")
                data = f.read_bytes()
            self.buffers.append(bytes(data))
        self.decoded = self._decode_draco()

    def _decode_draco(self) -> dict:
        """KHR_draco_mesh_compression: {accessor index: decoded values (count, k)} for the accessors
        of every compressed primitive (its attributes by Draco attribute id, its indices from the
        decoded faces), read by `accessor` in place of their buffer views, as the extension says."""
        out = {}
        for m_index, mesh in enumerate(self.doc.meshes):
            for p_index, prim in enumerate(mesh.primitives or []):
                ext = (prim.extensions or {}).get(_DRACO)
                if ext is None:
                    continue
                where = f"{self.path}: /meshes/{m_index}/primitives/{p_index}/extensions/{_DRACO}"
                try:
                    import DracoPy
                    decoded = DracoPy.decode(self.view_bytes(int(ext["bufferView"])))
                    faces = np.asarray(decoded.faces).reshape(-1, 1)
                    if prim.indices is not None:
                        out[prim.indices] = faces
                    for name, uid in ext["attributes"].items():
                        acc = getattr(prim.attributes, name, None)
                        found = decoded.get_attribute_by_unique_id(uid)
                        if acc is not None and found is not None:
                            values = np.asarray(found["data"]).reshape(len(found["data"]), -1)
                            if found.get("data_type") in range(1, 9):  # Draco stored integers (as floats, at times)
                                values = values.astype(np.int64)
                            out[acc] = values
                except ViewerError:
                    raise
                except Exception as e:
                    raise ViewerError(f"{where} cannot be decoded ({type(e).__name__}: {e})") from None
        return out

    def view_bytes(self, v_index: int) -> bytes:
        v = self.doc.bufferViews[v_index]
        name = next((e for e in _MESHOPT if e in (v.extensions or {})), None)
        if name is not None:
            if v_index not in self._meshopt_views:
                self._meshopt_views[v_index] = self._decode_meshopt(v_index, name, v.extensions[name], v.byteLength)
            return self._meshopt_views[v_index]
        buf = self.buffers[v.buffer]
        start = v.byteOffset or 0
        if start + v.byteLength > len(buf):
            raise ViewerError(f"{self.path}: /bufferViews/{v_index} runs past its buffer")
        return buf[start:start + v.byteLength]

    def _decode_meshopt(self, v_index: int, name: str, ext: dict, length: int) -> bytes:
        """A meshopt-compressed buffer view's plain bytes (the meshopt package, meshoptimizer's
        decoder), padded to the view's byteLength."""
        where = f"{self.path}: /bufferViews/{v_index}/extensions/{name}"
        try:
            import meshopt
        except ImportError:
            raise ViewerError(f"{where}: the meshopt decoder (the meshopt package, Python 3.11 or newer) is not "
                              "installed") from None
        try:
            buf = self.buffers[int(ext["buffer"])]
            start = int(ext.get("byteOffset", 0))
            data = buf[start:start + int(ext["byteLength"])]
            count, stride = int(ext["count"]), int(ext["byteStride"])
            filt = ext.get("filter", "NONE")
            plain = (meshopt.decode_gltf_buffer(data, count, stride, ext["mode"], None if filt == "NONE" else filt)
                     .tobytes() if count else b"")
        except Exception as e:
            raise ViewerError(f"{where} cannot be decoded ({type(e).__name__}: {e})") from None
        if not len(plain) <= (length or 0) <= len(plain) + 3:  # the view holds the decoded data, padded to 4 at most
            raise ViewerError(f"{where}: decoded {len(plain)} bytes, the view's byteLength is {length}")
        return plain + b"\0" * ((length or 0) - len(plain))

    def accessor(self, i: int) -> np.ndarray:
        a = self.doc.accessors[i]
        dt = np.dtype(_DT[a.componentType]).newbyteorder("<")
        k = _N[a.type]
        if i in self.decoded:
            out = self.decoded[i]
            if out.shape != (a.count, k):
                raise ViewerError(f"{self.path}: /accessors/{i} declares {a.count} x {a.type}, its Draco data hold "
                                  f"{out.shape[0]} x {out.shape[1]}")
            if a.normalized and a.componentType in _NORM and out.dtype.kind != "f":
                return np.maximum(out.astype(np.float32) / _NORM[a.componentType], -1.0)
            return out
        if a.bufferView is None:
            return np.zeros((a.count, k), np.float32)
        v = self.doc.bufferViews[a.bufferView]
        raw = self.view_bytes(a.bufferView)
        stride = v.byteStride or dt.itemsize * k
        off = a.byteOffset or 0
        if a.count and off + stride * (a.count - 1) + dt.itemsize * k > len(raw):
            raise ViewerError(f"{self.path}: /accessors/{i} runs past its buffer view")
        out = np.ndarray((a.count, k), dt, raw, off, (stride, dt.itemsize)).copy()
        if a.sparse is not None:
            raise ViewerError(f"{self.path}: /accessors/{i} is sparse, which the viewer does not read")
        if a.normalized and a.componentType in _NORM:
            return np.maximum(out.astype(np.float32) / _NORM[a.componentType], -1.0)
        return out

    def image(self, i: int) -> np.ndarray:
        from PIL import Image
        img = self.doc.images[i]
        if img.bufferView is not None:
            data = self.view_bytes(img.bufferView)
        elif img.uri and img.uri.startswith("data:"):
            import base64
            data = base64.b64decode(img.uri.split(",", 1)[1])
        elif img.uri:
            f = (self.path.parent / unquote(img.uri)).resolve()
            if self.path.parent.resolve() not in f.parents or not f.is_file():
                raise ViewerError(f"{self.path}: /images/{i} uri {img.uri!r} is not a file beside the asset")
            data = f.read_bytes()
        else:
            raise ViewerError(f"{self.path}: /images/{i} has no data")
        try:
            with Image.open(io.BytesIO(data)) as im:
                return np.asarray(im.convert("RGBA"), np.uint8)
        except Exception as e:
            raise ViewerError(f"{self.path}: /images/{i} does not decode ({e})") from None


def read(path: str | Path) -> View:
    """Everything needed to draw the file."""
    path = Path(path)
    if not path.is_file():
        raise ViewerError(f"{path}: no such file")
    d = _Doc(path)
    doc = d.doc
    textures, tex_of = [], {}

    def exr(name):
        key = ("exr", name)
        if key not in tex_of:
            f = (path.parent / name).resolve()
            if path.parent.resolve() not in f.parents or not f.is_file():
                raise ViewerError(f"{path}: the lightmap EXR {name!r} named by a material is not beside the file")
            import OpenImageIO as oiio
            inp = oiio.ImageInput.open(str(f))
            if inp is None:
                raise ViewerError(f"{path}: cannot read the lightmap {f} ({oiio.geterror()})")
            pixels = np.asarray(inp.read_image(oiio.FLOAT), np.float32)[..., :3]
            inp.close()
            textures.append(Texture(pixels, False, 9729, 9729, 33071, 33071))
            tex_of[key] = len(textures) - 1
        return tex_of[key]

    def texture(tex_index, srgb):
        if tex_index is None or not (0 <= tex_index < len(doc.textures)):
            return -1
        t = doc.textures[tex_index]
        source = t.source if t.source is not None else ((t.extensions or {}).get("EXT_texture_webp") or {}).get("source")
        if not isinstance(source, int) or not (0 <= source < len(doc.images)):
            return -1
        key = (source, srgb)
        if key not in tex_of:
            t = doc.textures[tex_index]
            smp = doc.samplers[t.sampler] if t.sampler is not None and 0 <= t.sampler < len(doc.samplers) else None
            textures.append(Texture(d.image(key[0]), srgb, smp.minFilter if smp else None,
                                    smp.magFilter if smp else None, (smp.wrapS or 10497) if smp else 10497,
                                    (smp.wrapT or 10497) if smp else 10497))
            tex_of[key] = len(textures) - 1
        return tex_of[key]

    draws, cameras, notes, lights = [], [], [], []
    if not doc.scenes and not doc.nodes:
        raise ViewerError(f"{path}: the file has no scene")
    roots = (doc.scenes[doc.scene or 0].nodes or []) if doc.scenes else list(range(len(doc.nodes)))
    stack = [(r, np.eye(4)) for r in roots]
    while stack:
        i, parent = stack.pop()
        node = doc.nodes[i]
        world = parent @ _local(node)
        stack.extend((c, world) for c in node.children or [])
        light = read_light(doc, node, i, world, notes)
        if light is not None:
            lights.append(light)
        if node.camera is not None:
            cam = doc.cameras[node.camera]
            if cam.type == "perspective" and cam.perspective:
                cameras.append(Camera(cam.name or node.name or f"camera{node.camera}", world, cam.perspective.yfov,
                                      cam.perspective.znear, cam.perspective.zfar))
        if node.mesh is None:
            continue
        for p_index, prim in enumerate(doc.meshes[node.mesh].primitives or []):
            if prim.mode not in (None, 4):
                notes.append(f"mesh {node.mesh} primitive {p_index}: mode {prim.mode} not drawn")
                continue
            weights = node.weights if node.weights is not None else (doc.meshes[node.mesh].weights or [])
            draws.append(_draw(d, prim, world, texture, exr, f"{node.name or i}/{p_index}", weights))
    if not draws:
        raise ViewerError(f"{path}: nothing to draw (no triangle meshes in the default scene)")
    _charts(draws)
    pts = np.concatenate([x.positions for x in draws])
    scene_obj = doc.scenes[doc.scene or 0] if doc.scenes else None
    probes = ((scene_obj.extras or {}).get("lightbake") or {}).get("probes") if scene_obj is not None else None
    return View(draws, textures, cameras, np.stack([pts.min(0), pts.max(0)]).astype(np.float64), notes,
                probes if isinstance(probes, dict) else None, lights)


def _morphed(d: _Doc, prim, weights, attribute: str, values: np.ndarray) -> np.ndarray:
    """values plus each morph target's displacement of `attribute` times the mesh's default weight
    (the shape an engine shows when no animation sets the weights)."""
    for t, target in enumerate(prim.targets or []):
        items = target.items() if isinstance(target, dict) else vars(target).items()
        acc = dict(items).get(attribute)
        w = float(weights[t]) if t < len(weights) else 0.0
        if acc is not None and w != 0.0:
            values = values + w * d.accessor(acc)[:, :values.shape[1]].astype(np.float64)
    return values


def _draw(d: _Doc, prim, world, texture, exr, name, weights=()) -> Draw:
    doc = d.doc
    a = prim.attributes
    if a.POSITION is None:
        raise ViewerError(f"{d.path}: primitive {name} has no POSITION")
    pos = _morphed(d, prim, weights, "POSITION", d.accessor(a.POSITION)[:, :3].astype(np.float64))
    n = len(pos)
    idx = d.accessor(prim.indices)[:, 0].astype(np.int64) if prim.indices is not None else np.arange(n)
    if len(idx) % 3 or (len(idx) and (idx.min() < 0 or idx.max() >= n)):
        raise ViewerError(f"{d.path}: primitive {name} has indices outside its {n} vertices")
    tri = idx.reshape(-1, 3)
    det = np.linalg.det(world[:3, :3])
    if det < 0:
        tri = tri[:, [0, 2, 1]]
    wp = pos @ world[:3, :3].T + world[:3, 3]
    if a.NORMAL is not None:
        nrm = _morphed(d, prim, weights, "NORMAL", d.accessor(a.NORMAL)[:, :3].astype(np.float64)) \
            @ np.linalg.inv(world[:3, :3])
    else:
        nrm = np.zeros_like(wp)
        fn = np.cross(wp[tri[:, 1]] - wp[tri[:, 0]], wp[tri[:, 2]] - wp[tri[:, 0]])
        for k in range(3):
            np.add.at(nrm, tri[:, k], fn)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    uv0 = _morphed(d, prim, weights, "TEXCOORD_0", d.accessor(a.TEXCOORD_0)[:, :2]).astype(np.float32) \
        if a.TEXCOORD_0 is not None else np.zeros((n, 2), np.float32)
    uv1 = d.accessor(a.TEXCOORD_1)[:, :2].astype(np.float32) if a.TEXCOORD_1 is not None else np.zeros((n, 2), np.float32)
    base, btex, emis, etex, lm, lmi = np.ones(4), -1, np.zeros(3), -1, -1, 1.0
    base_uv, rgbm, double, base_xf, emis_xf = 0, False, False, None, None
    alpha_mode, cutoff = "OPAQUE", 0.5
    if prim.material is not None:
        m = doc.materials[prim.material]
        double = bool(m.doubleSided)
        alpha_mode = m.alphaMode if m.alphaMode in ("OPAQUE", "MASK", "BLEND") else "OPAQUE"
        cutoff = float(m.alphaCutoff) if isinstance(m.alphaCutoff, (int, float)) else 0.5
        pbr = m.pbrMetallicRoughness
        if pbr is not None:
            base = np.asarray(pbr.baseColorFactor or [1, 1, 1, 1], float)
            if pbr.baseColorTexture is not None:
                btex = texture(pbr.baseColorTexture.index, True)
                base_uv, base_xf = _uv_transform(pbr.baseColorTexture, d.path)
        strength = ((m.extensions or {}).get("KHR_materials_emissive_strength") or {}).get("emissiveStrength", 1.0)
        emis = np.asarray(m.emissiveFactor or [0, 0, 0], float) * strength
        if m.emissiveTexture is not None:
            etex = texture(m.emissiveTexture.index, True)
            emis_xf = _uv_transform(m.emissiveTexture, d.path)[1]
        ext = (m.extensions or {}).get("MOZ_lightmap")
        extra = ((m.extras or {}) if isinstance(m.extras, dict) else {}).get("lightbake") or {}
        if ext is not None:
            rgbm = extra.get("encoding") == "rgbm"
            lm = texture(ext.get("index"), not rgbm)  # RGBM is stored linear
            lmi = float(ext.get("intensity", 1.0))
        elif extra.get("lightmap"):
            lm = exr(extra["lightmap"])
            if lm >= 0 and a.TEXCOORD_1 is None:
                raise ViewerError(f"{d.path}: primitive {name} has a MOZ_lightmap material but no TEXCOORD_1")
    ntex, nscale, nuv, nxf, dirs, dscale, dbias = -1, 1.0, 0, None, None, None, None
    if prim.material is not None:
        if m.normalTexture is not None:
            ntex = texture(m.normalTexture.index, False)
            nscale = float(m.normalTexture.scale if m.normalTexture.scale is not None else 1.0)
            nuv, nxf = _uv_transform(m.normalTexture, d.path)
        entry = extra.get("directional")
        if isinstance(entry, dict) and lm >= 0:
            try:
                dirs = tuple(texture(int(i), False) for i in entry["textures"])
                dscale = np.asarray(entry["scale"], np.float32).reshape(3, 3)
                dbias = np.asarray(entry["bias"], np.float32).reshape(3, 3)
            except (KeyError, TypeError, ValueError):
                raise ViewerError(f"{d.path}: material {prim.material}'s extras.lightbake.directional is not three "
                                  f"textures with a scale and bias each: {entry}") from None
            if min(dirs) < 0:
                dirs = None
    mask, layers = -1, ()
    if prim.material is not None and lm >= 0:
        entry = extra.get("shadowmask")
        if isinstance(entry, dict) and isinstance(entry.get("index"), int):
            if entry.get("texCoord", 1) != 1:
                raise ViewerError(f"{d.path}: material {prim.material}'s extras.lightbake.shadowmask reads "
                                  f"TEXCOORD_{entry.get('texCoord')}, not the lightmap's TEXCOORD_1")
            mask = texture(entry["index"], False)  # linear: visibility, not colour
        layers = tuple((n, texture(i, True), w) for n, i, w in read_layers(extra.get("layers"), d.path, prim.material))
        layers = layers if all(t >= 0 for _, t, _ in layers) else ()
    if a.TANGENT is not None:
        tan = d.accessor(a.TANGENT)[:, :4].astype(np.float64)
        wtan = tan[:, :3] @ world[:3, :3].T
        wtan /= np.maximum(np.linalg.norm(wtan, axis=1, keepdims=True), 1e-30)
        wtan = np.concatenate([wtan, tan[:, 3:4] * (-1.0 if det < 0 else 1.0)], 1)
    else:
        wtan = _tangents(wp, nrm, uv0.astype(np.float64), tri)
    return Draw(name, wp.astype(np.float32), nrm.astype(np.float32), uv0, uv1, tri.astype(np.uint32), base, btex, emis,
                etex, lm, lmi, None, _density(wp, uv1, tri), base_uv, base_xf, emis_xf, rgbm, double, alpha_mode,
                cutoff, wtan.astype(np.float32), ntex, nscale, nuv, nxf, dirs, dscale, dbias, layers, mask)


def _tangents(pos: np.ndarray, nrm: np.ndarray, uv: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(v, 4) world tangents from the uvs where the file gives none (glTF asks for MikkTSpace;
    this is its per-triangle start, summed at the vertices): xyz along +u, w the handedness that
    makes cross(N, T) w point up the image (toward -v: glTF's v runs down it)."""
    t = np.zeros((len(pos), 3))
    b = np.zeros((len(pos), 3))
    if len(tri):
        e1, e2 = pos[tri[:, 1]] - pos[tri[:, 0]], pos[tri[:, 2]] - pos[tri[:, 0]]
        d1, d2 = uv[tri[:, 1]] - uv[tri[:, 0]], uv[tri[:, 2]] - uv[tri[:, 0]]
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        r = np.where(np.abs(det) > 1e-20, 1.0 / np.where(det == 0, 1.0, det), 0.0)[:, None]
        for k in range(3):
            np.add.at(t, tri[:, k], (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * r)  # dP/du
            np.add.at(b, tri[:, k], (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * r)  # dP/dv
    t -= np.einsum("ij,ij->i", t, nrm)[:, None] * nrm
    length = np.linalg.norm(t, axis=1, keepdims=True)
    t = np.where(length > 1e-20, t / np.maximum(length, 1e-30), np.array([1.0, 0.0, 0.0]))
    w = np.where(np.einsum("ij,ij->i", np.cross(nrm, t), b) > 0, -1.0, 1.0)
    return np.concatenate([t, w[:, None]], 1)


def _uv_transform(info, path) -> tuple[int, np.ndarray | None]:
    """A textureInfo's texture coordinate set and its KHR_texture_transform as a (3, 3) matrix on
    (u, v, 1), translation x rotation x scale as the extension defines them (None without one);
    the extension's texCoord, when given, overrides the textureInfo's."""
    ext = (info.extensions or {}).get("KHR_texture_transform")
    uv = int(info.texCoord or 0)
    if not isinstance(ext, dict):
        return uv, None
    try:
        ox, oy = (float(x) for x in ext.get("offset", (0.0, 0.0)))
        sx, sy = (float(x) for x in ext.get("scale", (1.0, 1.0)))
        r = float(ext.get("rotation", 0.0))
        uv = int(ext.get("texCoord", uv))
    except (TypeError, ValueError):
        raise ViewerError(f"{path}: a KHR_texture_transform is not offset, scale and rotation numbers: {ext}") from None
    c, s = np.cos(r), np.sin(r)
    t = np.array([[1, 0, ox], [0, 1, oy], [0, 0, 1]]) @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) \
        @ np.array([[sx, 0, 0], [0, sy, 0], [0, 0, 1]])
    return uv, t


def _density(wp, uv1, tri):
    """Per triangle: world metres per unit of uv (scaled to texels once the lightmap size is known)."""
    e1, e2 = wp[tri[:, 1]] - wp[tri[:, 0]], wp[tri[:, 2]] - wp[tri[:, 0]]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    u1, u2 = uv1[tri[:, 1]] - uv1[tri[:, 0]], uv1[tri[:, 2]] - uv1[tri[:, 0]]
    uv_area = 0.5 * np.abs(u1[:, 0] * u2[:, 1] - u1[:, 1] * u2[:, 0])
    per_uv = np.where(uv_area > 0, np.sqrt(area / np.maximum(uv_area, 1e-30)), 0.0)
    return per_uv.astype(np.float32)


def components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) int64 connected-component labels of n nodes joined by the edges a[k]-b[k], numbered
    from 0 in order of each component's lowest node (as scipy.sparse.csgraph.connected_components
    numbers them; scipy's import is half a second of `lightbake view`'s start). Each round hooks
    every edge's higher root under its lower one, then jumps every node to its root."""
    parent = np.arange(n, dtype=np.int64)
    a, b = np.asarray(a, np.int64), np.asarray(b, np.int64)
    while True:
        ra, rb = parent[a], parent[b]
        apart = ra != rb
        if not apart.any():
            break
        np.minimum.at(parent, np.maximum(ra, rb)[apart], np.minimum(ra, rb)[apart])
        while True:  # a root is its own parent; a node's parent is never above it
            up = parent[parent]
            if np.array_equal(up, parent):
                break
            parent = up
    return np.unique(parent, return_inverse=True)[1].reshape(-1)


def _charts(draws: list) -> None:
    """Each draw's chart per triangle (triangles connected through shared TEXCOORD_1 corners,
    numbered from 0 in each draw, in order of their first triangle), for all draws in one graph:
    one connected-components pass over the draws' blocks side by side gives each block the labels
    it would get alone (a component lies in one block, and blocks are labelled in order), where a
    pass a draw cost a millisecond and more each (3.9 of 7.2 s for 3,000 draws)."""
    draws = [x for x in draws if len(x.indices)]
    if not draws:
        return
    counts = np.array([len(x.indices) for x in draws])
    which = np.repeat(np.arange(len(draws)), 3 * counts)
    uv = np.concatenate([x.uv1[x.indices.reshape(-1).astype(np.int64)] for x in draws])
    key = np.column_stack([which, np.round(uv * (1 << 16)).astype(np.int64)])
    corner_keys, corner = np.unique(key, axis=0, return_inverse=True)
    corner = corner.reshape(-1)
    corners = np.bincount(corner_keys[:, 0], minlength=len(draws))  # distinct corners per draw
    # Block k: its triangles, then its corners.
    block = np.concatenate([[0], np.cumsum(counts + corners)])
    tri_node = np.concatenate([block[k] + np.arange(counts[k]) for k in range(len(draws))])
    first_corner = np.concatenate([[0], np.cumsum(corners)])
    corner_node = block[which] + counts[which] + (corner - first_corner[which])
    labels = components(int(block[-1]), np.repeat(tri_node, 3), corner_node)
    first_tri = np.concatenate([[0], np.cumsum(counts)])
    for k, x in enumerate(draws):
        lab = labels[tri_node[first_tri[k]:first_tri[k + 1]]]
        x.chart = (lab - lab[0]).astype(np.int32)  # its first triangle's component is labelled first
