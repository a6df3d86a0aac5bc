"""Type check of a glTF document's JSON before pygltflib and the loader read it.

pygltflib accepts any JSON value in any field, so a file whose accessor count is a string or whose
node matrix has 5 numbers would otherwise fail deep in numpy with a message that names nothing.
This checks every field lightbake reads (and the indices that link objects) against the glTF 2.0
schema: the type, the range, the length of fixed-size arrays, finite numbers, and that every index
names an existing object. Fields lightbake does not read are left alone, as is anything in
extras. The first problem is raised as an InputError with its JSON pointer, e.g.
``load: scene.glb: /nodes/3/matrix has 5 numbers, expected 16``.

Found by the fuzzer (tests/fuzz.py): each rule here stands for a crash it found before.
"""

from __future__ import annotations

import math

from lightbake.core.errors import InputError

STAGE = "load"
COMPONENT_TYPES = {5120, 5121, 5122, 5123, 5125, 5126}
ACCESSOR_TYPES = {"SCALAR", "VEC2", "VEC3", "VEC4", "MAT2", "MAT3", "MAT4"}
_FLOAT, _UNORM = {5126}, {5121, 5123}
_ATTRIBUTE_TYPES = {  # glTF 2.0 section 3.7.2.1, with KHR_mesh_quantization's wider component types
    "POSITION": ({"VEC3"}, _FLOAT | {5120, 5121, 5122, 5123}),
    "NORMAL": ({"VEC3"}, _FLOAT | {5120, 5122}),
    "TANGENT": ({"VEC4"}, _FLOAT | {5120, 5122}),
    "TEXCOORD": ({"VEC2"}, _FLOAT | _UNORM | {5120, 5122}),
    "COLOR": ({"VEC3", "VEC4"}, _FLOAT | _UNORM),
}
ARRAYS = ("accessors", "animations", "buffers", "bufferViews", "cameras", "images", "materials", "meshes",
          "nodes", "samplers", "scenes", "skins", "textures")


class _Check:
    def __init__(self, js: dict, path):
        self.js, self.path = js, path

    def fail(self, where: str, what: str):
        raise InputError(STAGE, f"{self.path}: {where} {what}")

    # --- scalars -----------------------------------------------------------------------------
    def dict(self, v, where, required=False):
        if v is None:
            if required:
                self.fail(where, "is missing")
            return {}
        if not isinstance(v, dict):
            self.fail(where, f"is {_kind(v)}, expected an object")
        return v

    def list(self, v, where, item=None):
        if v is None:
            return []
        if not isinstance(v, list):
            self.fail(where, f"is {_kind(v)}, expected an array")
        if item is not None:
            for i, x in enumerate(v):
                item(x, f"{where}/{i}")
        return v

    def int(self, v, where, lo=0, hi=None, required=False):
        if v is None:
            if required:
                self.fail(where, "is missing")
            return
        if not isinstance(v, int) or isinstance(v, bool):
            self.fail(where, f"is {_kind(v)}, expected an integer")
        if v < lo or (hi is not None and v > hi):
            self.fail(where, f"is {v}, outside {lo}..{hi if hi is not None else 'infinity'}")

    def number(self, v, where, lo=-math.inf, hi=math.inf, required=False):
        if v is None:
            if required:
                self.fail(where, "is missing")
            return
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            self.fail(where, f"is {_kind(v)}, expected a number")
        if not math.isfinite(v):
            self.fail(where, f"is {v}, not a finite number")
        if not (lo <= v <= hi):
            self.fail(where, f"is {v}, outside {lo}..{hi}")

    def numbers(self, v, where, n, lo=-math.inf, hi=math.inf):
        if v is None:
            return
        self.list(v, where)
        if len(v) != n:
            self.fail(where, f"has {len(v)} numbers, expected {n}")
        for i, x in enumerate(v):
            self.number(x, f"{where}/{i}", lo, hi)

    def bool(self, v, where):
        if v is not None and not isinstance(v, bool):
            self.fail(where, f"is {_kind(v)}, expected true or false")

    def str(self, v, where, choices=None, required=False):
        if v is None:
            if required:
                self.fail(where, "is missing")
            return
        if not isinstance(v, str):
            self.fail(where, f"is {_kind(v)}, expected a string")
        if choices is not None and v not in choices:
            self.fail(where, f"is {v!r}, expected one of {', '.join(sorted(choices))}")

    def index(self, v, where, array, required=False, items=None):
        """v names an element of the top-level array `array` (or of `items`)."""
        items = self.js.get(array) or [] if items is None else items
        if v is None:
            if required:
                self.fail(where, "is missing")
            return
        if not isinstance(v, int) or isinstance(v, bool):
            self.fail(where, f"is {_kind(v)}, expected an index into /{array}")
        if not (0 <= v < len(items)):
            self.fail(where, f"is {v}, but /{array} has {len(items)} elements")

    def accessor_kind(self, a, where, kinds):
        """The accessor a (an index checked already) has one of the (types, component types)."""
        if a is None or kinds is None:
            return
        acc = self.js["accessors"][a]
        types, components = kinds
        if acc.get("type") not in types or acc.get("componentType") not in components:
            self.fail(where, f"names /accessors/{a}, a {acc.get('type')} of component type "
                             f"{acc.get('componentType')}; expected {' or '.join(sorted(types))} of "
                             f"{', '.join(map(str, sorted(components)))}")

    # --- objects -----------------------------------------------------------------------------
    def texture_info(self, v, where):
        if v is None:
            return
        t = self.dict(v, where)
        self.index(t.get("index"), f"{where}/index", "textures", required=True)
        self.int(t.get("texCoord"), f"{where}/texCoord", 0, 7)
        self.number(t.get("scale"), f"{where}/scale")
        self.number(t.get("strength"), f"{where}/strength")
        ext = self.dict(t.get("extensions"), f"{where}/extensions")
        if "KHR_texture_transform" in ext:
            w = f"{where}/extensions/KHR_texture_transform"
            tt = self.dict(ext["KHR_texture_transform"], w)
            self.numbers(tt.get("offset"), f"{w}/offset", 2)
            self.number(tt.get("rotation"), f"{w}/rotation")
            self.numbers(tt.get("scale"), f"{w}/scale", 2)
            self.int(tt.get("texCoord"), f"{w}/texCoord", 0, 7)

    def run(self):
        """Check the whole document, array by array, in the order a reader meets them."""
        js = self.js
        if not isinstance(js, dict):
            self.fail("the document", f"is {_kind(js)}, expected a JSON object")
        asset = self.dict(js.get("asset"), "/asset", required=True)
        self.str(asset.get("version"), "/asset/version", required=True)
        self.str(asset.get("generator"), "/asset/generator")
        for name in ARRAYS:
            self.list(js.get(name), f"/{name}", lambda x, w: self.dict(x, w))
        self.list(js.get("extensionsUsed"), "/extensionsUsed", lambda x, w: self.str(x, w))
        self.list(js.get("extensionsRequired"), "/extensionsRequired", lambda x, w: self.str(x, w))
        self.index(js.get("scene"), "/scene", "scenes")
        lights = self._punctual_lights()
        self._buffers()
        self._accessors()
        self._meshes()
        self._nodes(lights)
        self._materials()
        self._textures()
        self._cameras()
        self._scenes()

    def _punctual_lights(self) -> list:
        """KHR_lights_punctual's light definitions (the nodes name them by index)."""
        js = self.js
        root_ext = self.dict(js.get("extensions"), "/extensions")
        lights = []
        if "KHR_lights_punctual" in root_ext:
            w = "/extensions/KHR_lights_punctual"
            lights = self.list(self.dict(root_ext["KHR_lights_punctual"], w).get("lights"), f"{w}/lights")
            for i, light in enumerate(lights):
                lw = f"{w}/lights/{i}"
                light = self.dict(light, lw)
                self.str(light.get("type"), f"{lw}/type", {"directional", "point", "spot"}, required=True)
                self.numbers(light.get("color"), f"{lw}/color", 3, 0.0)
                self.number(light.get("intensity"), f"{lw}/intensity", 0.0)
                self.number(light.get("range"), f"{lw}/range", 0.0)
                if light.get("type") == "spot":
                    spot = self.dict(light.get("spot"), f"{lw}/spot")
                    self.number(spot.get("innerConeAngle"), f"{lw}/spot/innerConeAngle", 0.0, math.pi / 2)
                    self.number(spot.get("outerConeAngle"), f"{lw}/spot/outerConeAngle", 0.0, math.pi / 2)
        return lights

    def _buffers(self):
        """Buffers and their views."""
        js = self.js
        for i, b in enumerate(js.get("buffers") or []):
            self.int(b.get("byteLength"), f"/buffers/{i}/byteLength", 0, required=True)
            self.str(b.get("uri"), f"/buffers/{i}/uri")
        for i, v in enumerate(js.get("bufferViews") or []):
            w = f"/bufferViews/{i}"
            self.index(v.get("buffer"), f"{w}/buffer", "buffers", required=True)
            self.int(v.get("byteOffset"), f"{w}/byteOffset", 0)
            self.int(v.get("byteLength"), f"{w}/byteLength", 1, required=True)
            self.int(v.get("byteStride"), f"{w}/byteStride", 4, 252)

    def _accessors(self):
        """Accessors, sparse ones too."""
        js = self.js
        for i, a in enumerate(js.get("accessors") or []):
            w = f"/accessors/{i}"
            self.index(a.get("bufferView"), f"{w}/bufferView", "bufferViews")
            self.int(a.get("byteOffset"), f"{w}/byteOffset", 0)
            self.int(a.get("componentType"), f"{w}/componentType", required=True)
            if a["componentType"] not in COMPONENT_TYPES:
                self.fail(f"{w}/componentType", f"is {a['componentType']}, not a glTF component type")
            self.bool(a.get("normalized"), f"{w}/normalized")
            self.int(a.get("count"), f"{w}/count", 0, required=True)  # 0: "no triangles" later
            self.str(a.get("type"), f"{w}/type", ACCESSOR_TYPES, required=True)
            for key in ("min", "max"):
                self.list(a.get(key), f"{w}/{key}", lambda x, ww: self.number(x, ww))
            if a.get("sparse") is not None:
                s = self.dict(a["sparse"], f"{w}/sparse")
                self.int(s.get("count"), f"{w}/sparse/count", 1, required=True)
                ind = self.dict(s.get("indices"), f"{w}/sparse/indices", required=True)
                self.index(ind.get("bufferView"), f"{w}/sparse/indices/bufferView", "bufferViews", required=True)
                self.int(ind.get("byteOffset"), f"{w}/sparse/indices/byteOffset", 0)
                self.int(ind.get("componentType"), f"{w}/sparse/indices/componentType", required=True)
                if ind["componentType"] not in (5121, 5123, 5125):
                    self.fail(f"{w}/sparse/indices/componentType", f"is {ind['componentType']}, expected "
                                                                   "5121, 5123 or 5125")
                val = self.dict(s.get("values"), f"{w}/sparse/values", required=True)
                self.index(val.get("bufferView"), f"{w}/sparse/values/bufferView", "bufferViews", required=True)
                self.int(val.get("byteOffset"), f"{w}/sparse/values/byteOffset", 0)

    def _meshes(self):
        """Meshes: primitives, their attributes and morph targets."""
        js = self.js
        for i, m in enumerate(js.get("meshes") or []):
            prims = self.list(m.get("primitives"), f"/meshes/{i}/primitives")
            self.list(m.get("weights"), f"/meshes/{i}/weights", lambda x, ww: self.number(x, ww))
            for j, p in enumerate(prims):
                w = f"/meshes/{i}/primitives/{j}"
                p = self.dict(p, w)
                attrs = self.dict(p.get("attributes"), f"{w}/attributes", required=True)
                if not attrs:  # found by the fuzzer: pygltflib then leaves a plain dict
                    self.fail(f"{w}/attributes", "is empty (a primitive needs at least POSITION)")
                for k, a in attrs.items():
                    self.index(a, f"{w}/attributes/{k}", "accessors")
                    self.accessor_kind(a, f"{w}/attributes/{k}", _ATTRIBUTE_TYPES.get(k.split("_")[0]))
                self.index(p.get("indices"), f"{w}/indices", "accessors")
                self.accessor_kind(p.get("indices"), f"{w}/indices", ({"SCALAR"}, {5121, 5123, 5125}))
                self.index(p.get("material"), f"{w}/material", "materials")
                self.int(p.get("mode"), f"{w}/mode", 0, 6)
                for t, target in enumerate(self.list(p.get("targets"), f"{w}/targets")):
                    for k, a in self.dict(target, f"{w}/targets/{t}").items():
                        self.index(a, f"{w}/targets/{t}/{k}", "accessors")

    def _nodes(self, lights: list):
        """Nodes: hierarchy, transforms, lights and visibility."""
        js = self.js
        for i, n in enumerate(js.get("nodes") or []):
            w = f"/nodes/{i}"
            self.list(n.get("children"), f"{w}/children", lambda x, ww: self.index(x, ww, "nodes"))
            self.index(n.get("mesh"), f"{w}/mesh", "meshes")
            self.index(n.get("camera"), f"{w}/camera", "cameras")
            self.index(n.get("skin"), f"{w}/skin", "skins")
            self.numbers(n.get("matrix"), f"{w}/matrix", 16)
            self.numbers(n.get("translation"), f"{w}/translation", 3)
            self.numbers(n.get("rotation"), f"{w}/rotation", 4)
            self.numbers(n.get("scale"), f"{w}/scale", 3)
            self.list(n.get("weights"), f"{w}/weights", lambda x, ww: self.number(x, ww))
            ext = self.dict(n.get("extensions"), f"{w}/extensions")
            if "KHR_lights_punctual" in ext:
                e = self.dict(ext["KHR_lights_punctual"], f"{w}/extensions/KHR_lights_punctual")
                self.index(e.get("light"), f"{w}/extensions/KHR_lights_punctual/light",
                           "extensions/KHR_lights_punctual/lights", required=True, items=lights)
            if "KHR_node_visibility" in ext:
                e = self.dict(ext["KHR_node_visibility"], f"{w}/extensions/KHR_node_visibility")
                self.bool(e.get("visible"), f"{w}/extensions/KHR_node_visibility/visible")

    def _materials(self):
        """Materials: factors, texture infos, emissive strength and transmission."""
        js = self.js
        for i, m in enumerate(js.get("materials") or []):
            w = f"/materials/{i}"
            pbr = self.dict(m.get("pbrMetallicRoughness"), f"{w}/pbrMetallicRoughness")
            self.numbers(pbr.get("baseColorFactor"), f"{w}/pbrMetallicRoughness/baseColorFactor", 4, 0.0, 1.0)
            self.number(pbr.get("metallicFactor"), f"{w}/pbrMetallicRoughness/metallicFactor", 0.0, 1.0)
            self.number(pbr.get("roughnessFactor"), f"{w}/pbrMetallicRoughness/roughnessFactor", 0.0, 1.0)
            for key in ("baseColorTexture", "metallicRoughnessTexture"):
                self.texture_info(pbr.get(key), f"{w}/pbrMetallicRoughness/{key}")
            for key in ("emissiveTexture", "normalTexture", "occlusionTexture"):
                self.texture_info(m.get(key), f"{w}/{key}")
            self.numbers(m.get("emissiveFactor"), f"{w}/emissiveFactor", 3, 0.0, 1.0)
            self.str(m.get("alphaMode"), f"{w}/alphaMode", {"OPAQUE", "MASK", "BLEND"})
            self.number(m.get("alphaCutoff"), f"{w}/alphaCutoff", 0.0)
            self.bool(m.get("doubleSided"), f"{w}/doubleSided")
            ext = self.dict(m.get("extensions"), f"{w}/extensions")
            if "KHR_materials_emissive_strength" in ext:
                ww = f"{w}/extensions/KHR_materials_emissive_strength"
                self.number(self.dict(ext["KHR_materials_emissive_strength"], ww).get("emissiveStrength"),
                            f"{ww}/emissiveStrength", 0.0)
            if "KHR_materials_transmission" in ext:
                ww = f"{w}/extensions/KHR_materials_transmission"
                t = self.dict(ext["KHR_materials_transmission"], ww)
                self.number(t.get("transmissionFactor"), f"{ww}/transmissionFactor", 0.0, 1.0)
                self.texture_info(t.get("transmissionTexture"), f"{ww}/transmissionTexture")

    def _textures(self):
        """Textures, images and samplers."""
        js = self.js
        for i, t in enumerate(js.get("textures") or []):
            self.index(t.get("source"), f"/textures/{i}/source", "images")
            webp = self.dict(t.get("extensions") or {}, f"/textures/{i}/extensions").get("EXT_texture_webp")
            if webp is not None:
                w = f"/textures/{i}/extensions/EXT_texture_webp"
                self.index(self.dict(webp, w).get("source"), f"{w}/source", "images", required=True)
            self.index(t.get("sampler"), f"/textures/{i}/sampler", "samplers")
        for i, img in enumerate(js.get("images") or []):
            self.str(img.get("uri"), f"/images/{i}/uri")
            self.str(img.get("mimeType"), f"/images/{i}/mimeType")
            self.index(img.get("bufferView"), f"/images/{i}/bufferView", "bufferViews")
        for i, s in enumerate(js.get("samplers") or []):
            for key in ("magFilter", "minFilter", "wrapS", "wrapT"):
                self.int(s.get(key), f"/samplers/{i}/{key}", 0, 65535)

    def _cameras(self):
        """Cameras."""
        js = self.js
        for i, c in enumerate(js.get("cameras") or []):
            w = f"/cameras/{i}"
            self.str(c.get("type"), f"{w}/type", {"perspective", "orthographic"}, required=True)
            if c["type"] == "perspective":
                p = self.dict(c.get("perspective"), f"{w}/perspective", required=True)
                self.number(p.get("yfov"), f"{w}/perspective/yfov", 1e-6, math.pi, required=True)
                self.number(p.get("znear"), f"{w}/perspective/znear", 0.0, required=True)
                self.number(p.get("zfar"), f"{w}/perspective/zfar", 0.0)
                self.number(p.get("aspectRatio"), f"{w}/perspective/aspectRatio", 1e-6)
            else:
                o = self.dict(c.get("orthographic"), f"{w}/orthographic", required=True)
                for key in ("xmag", "ymag", "znear", "zfar"):
                    self.number(o.get(key), f"{w}/orthographic/{key}", required=True)

    def _scenes(self):
        """Scenes, skins and animations."""
        js = self.js
        for i, s in enumerate(js.get("scenes") or []):
            self.list(s.get("nodes"), f"/scenes/{i}/nodes", lambda x, ww: self.index(x, ww, "nodes"))
        for i, s in enumerate(js.get("skins") or []):
            self.list(s.get("joints"), f"/skins/{i}/joints", lambda x, ww: self.index(x, ww, "nodes"))
            self.index(s.get("inverseBindMatrices"), f"/skins/{i}/inverseBindMatrices", "accessors")
            self.index(s.get("skeleton"), f"/skins/{i}/skeleton", "nodes")
        for i, a in enumerate(js.get("animations") or []):
            w = f"/animations/{i}"
            samplers = self.list(a.get("samplers"), f"{w}/samplers", lambda x, ww: self.dict(x, ww))
            for j, c in enumerate(self.list(a.get("channels"), f"{w}/channels", lambda x, ww: self.dict(x, ww))):
                self.index(c.get("sampler"), f"{w}/channels/{j}/sampler", f"animations/{i}/samplers",
                           required=True, items=samplers)
                target = self.dict(c.get("target"), f"{w}/channels/{j}/target", required=True)
                self.index(target.get("node"), f"{w}/channels/{j}/target/node", "nodes")
                self.str(target.get("path"), f"{w}/channels/{j}/target/path", required=True)
            for j, s in enumerate(samplers):
                self.index(s.get("input"), f"{w}/samplers/{j}/input", "accessors", required=True)
                self.index(s.get("output"), f"{w}/samplers/{j}/output", "accessors", required=True)


def _kind(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return f"{str(v).lower()}"
    if isinstance(v, (int, float)):
        return f"the number {v}"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    return "an array" if isinstance(v, list) else "an object"


def check(js, path) -> None:
    """Raise InputError at the first field of the glTF JSON `js` that lightbake cannot read."""
    _Check(js, path).run()
