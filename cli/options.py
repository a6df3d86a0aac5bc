"""The command line's options: one table for bake and info (info takes the ones it reads), the
options every command has (-v, --version), and a parser whose errors suggest the nearest option,
choice or command."""

from __future__ import annotations

import argparse
import difflib
import re
from importlib.metadata import PackageNotFoundError, version

from lightbake.core.lighting_settings import LIGHT_MODES
from lightbake.core.settings import ADAPTIVE_SHARE, ANIMATED, FORM_FACTOR_METHODS, LIGHT_UNITS, LIGHTMAP_FORMATS, QUALITY, Settings

DEFAULTS = Settings()


class Parser(argparse.ArgumentParser):
    """argparse's parser, whose errors add the nearest spelling: of an option (the command's own
    first), of a choice, or of a command. A value that is a list of numbers starting with a minus
    (--look-from -10,1.7,3) is a value, not an option, as a lone negative number is to argparse."""

    NUMBERS = re.compile(r"^-(\d+\.?\d*|\.\d+)(e[-+]?\d+)?(,[-+]?(\d+\.?\d*|\.\d+)(e[-+]?\d+)?)*$", re.I)

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self._negative_number_matcher = self.NUMBERS

    def parse_known_args(self, args=None, namespace=None):
        self._words = list(args) if args is not None else None
        return super().parse_known_args(args, namespace)

    def error(self, message):
        super().error(message + _suggestion(self, message, getattr(self, "_words", None) or []))


def _commands(parser) -> dict:
    for act in parser._actions:
        if isinstance(act, argparse._SubParsersAction):
            return dict(act.choices)
    return {}


def _options(parser) -> list:
    return [s for act in parser._actions for s in act.option_strings if s.startswith("--")]


def _suggestion(parser, message: str, words: list) -> str:
    if message.startswith("unrecognized arguments:"):
        commands = _commands(parser)
        command = next((w for w in words if w in commands), None)
        own = _options(commands[command]) if command else _options(parser)
        hints = []
        for word in message.split(":", 1)[1].split():
            if not word.startswith("--"):
                continue
            flag = word.split("=")[0]
            near = difflib.get_close_matches(flag, own, n=1, cutoff=0.6)
            elsewhere = [c for c, p in commands.items() if c != command and flag in _options(p)]
            if near:
                hints.append(f"{flag}: did you mean {near[0]}?")
            elif elsewhere:
                hints.append(f"{flag} is an option of 'lightbake {elsewhere[0]}', not of '{command}'")
        return " (" + "; ".join(hints) + ")" if hints else ""
    m = re.search(r"invalid choice: '?([^'(]*?)'? \(choose from (.*)\)", message)
    if m:
        choices = [c.strip().strip("'\"") for c in m.group(2).split(",")]
        near = difflib.get_close_matches(m.group(1), choices, n=1, cutoff=0.5)
        if near:
            return f"; did you mean {near[0]!r}?"
    return ""


def _version() -> str:
    try:
        return version("lightbake")
    except PackageNotFoundError:  # a checkout that was never installed
        return "unknown"


def common(top: bool = False) -> argparse.ArgumentParser:
    """The options every command takes, before its name or after it. A command's parser leaves
    -v unset unless given (argparse copies a command's defaults over the top level's)."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("-v", "--verbose", action="store_true", default=False if top else argparse.SUPPRESS,
                   help="log each stage; tracebacks on internal errors")
    p.add_argument("--version", action="version", version=f"lightbake {_version()}")
    return p


def _gib(text: str) -> float:
    """--max-memory GIB (a trailing G allowed; a TOML number too) -> bytes."""
    try:
        v = float(str(text).rstrip("Gg"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--max-memory takes a number of GiB, not {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError("--max-memory must be > 0")
    return v * 2**30


def _length(option: str, what: str, auto: bool = False):
    """The type of an option taking a finite number of metres > 0 (`what`: a distance, a
    spacing), or also 'auto' where auto is True."""
    also = " or 'auto'" if auto else ""

    def parse(text: str):
        if auto and str(text).lower() == "auto":
            return "auto"
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} takes {what} in metres{also}, not {text!r}") from None
        if not (0 < v < float("inf")):
            raise argparse.ArgumentTypeError(f"{option} must be {what} > 0 metres{also}, not {text}")
        return v
    return parse


def _sky(text: str):
    if str(text).lower().endswith((".exr", ".hdr")):
        return str(text)  # an environment map; read (and checked) by the bake
    parts = str(text).split(",")
    try:
        values = tuple(float(v) for v in parts)
    except ValueError:
        values = ()
    if len(parts) == 1 and values:
        values = values * 3  # one number: a grey sky
    if len(values) != 3 or not all(v >= 0 and v < float("inf") for v in values):
        raise argparse.ArgumentTypeError(f"--sky takes R,G,B radiances >= 0, one grey value or an .exr/.hdr file, "
                                         f"not {text!r}")
    return values


# (group, flags, keyword arguments, whether info reads it). info runs the geometry stages (load,
# sides, unwrap, texels, patches) and counts rays from the quality: the rest is light, solve,
# lightmap and output, which it never reaches.
_OUTPUT, _QUALITY, _GEOMETRY, _SCENE, _LIGHTMAPS, _RUN = (
    "input and output", "quality and sampling", "unwrap, texels and patches", "reading the scene", "lightmaps", "running")
OPTIONS = [
    (_OUTPUT, ("-o", "--output"), dict(help="output .glb/.gltf for one input, or a folder (default: lightbake-out/"
                                            "<input name>.glb); never an input"), False),
    (_OUTPUT, ("--report",), dict(help="report JSON path for one input (default: beside the output, "
                                       "<name>.report.json)"), False),
    (_OUTPUT, ("--json",), dict(action="store_true", help="print one JSON line per asset instead of text"), True),
    (_OUTPUT, ("--settings",), dict(metavar="TOML", help="a TOML file of settings whose keys are these flags' names "
                                                          "(quality = \"high\", texel-size = 0.02 ...); flags given "
                                                          "here win"), True),
    (_QUALITY, ("--quality",), dict(choices=list(QUALITY), default=DEFAULTS.quality,
                                    help=f"rays per patch and texel (default {DEFAULTS.quality}); draft interpolates "
                                         "patch light, no final gather"), True),
    (_QUALITY, ("--seed",), dict(type=int, default=DEFAULTS.seed, help=f"random seed (default {DEFAULTS.seed})"), True),
    (_QUALITY, ("--form-factors",), dict(choices=FORM_FACTOR_METHODS, default=DEFAULTS.form_factors,
                                         help=f"form factor method (default {DEFAULTS.form_factors})"), False),
    (_QUALITY, ("--ff-rays",), dict(type=int, help="form factor rays per patch (overrides --quality)"), True),
    (_QUALITY, ("--gather-rays",), dict(type=int, help="final gather rays per texel (overrides --quality)"), True),
    (_QUALITY, ("--emitter-samples",), dict(type=int, help="emitter shadow rays per texel (overrides --quality)"), True),
    (_QUALITY, ("--target-error",), dict(
        type=float, default=None, metavar="E",
        help="adaptive sampling: more samples (up to 16x) where a texel's relative 95%% half-width is over E and more "
             "samples pay; 0 for "
             "none (default: " + ", ".join(f"{q} {v['target_error']:g}" for q, v in QUALITY.items())
             + "; off with --cache and --relightable)"), False),
    (_QUALITY, ("--max-rays",), dict(
        type=int, default=DEFAULTS.max_rays, metavar="N",
        help="adaptive sampling stops before the bake has cast N rays for its light (texels, form factors, gather); "
             f"default: its rounds cast at most {ADAPTIVE_SHARE:g} times the rays before them"), False),
    (_QUALITY, ("--tolerance",), dict(type=float, default=DEFAULTS.solver_tolerance,
                                      help="solver: bound on the relative radiosity error "
                                           f"(default {DEFAULTS.solver_tolerance})"), False),
    (_GEOMETRY, ("--texel-size",), dict(type=float, default=DEFAULTS.texel_size,
                                        help="metres per lightmap texel; atlases are then at most --max-size texels "
                                             "a side"), True),
    (_GEOMETRY, ("--resolution",), dict(
        type=int, default=DEFAULTS.resolution,
        help="without --texel-size: every atlas at most this many texels a side, one at the highest density that fits, "
             f"several of this size where the charts cannot fit one (default {DEFAULTS.resolution})"), True),
    (_GEOMETRY, ("--max-size",), dict(type=int, default=DEFAULTS.max_size,
                                      help="largest atlas side with --texel-size; more atlases beyond it "
                                           f"(default {DEFAULTS.max_size})"), True),
    (_GEOMETRY, ("--padding",), dict(type=int, default=DEFAULTS.padding,
                                     help="texels between charts' bilinear footprints (the texels filtering reads); 0: they "
                                          f"touch, never overlap (default {DEFAULTS.padding})"), True),
    (_GEOMETRY, ("--join-creases",), dict(
        action="store_true",
        help="join the charts across hard edges into nets (a box unfolds as one chart, a cylinder's caps hang off its "
             "side): up to a third more texels at low resolutions on props of boxes and cylinders, and the texels along "
             "a joined crease mix both faces' light (off by default)"), True),
    (_GEOMETRY, ("--packing",), dict(
        choices=("xatlas", "footprints"), default=DEFAULTS.packing,
        help="how the fit to --resolution packs the charts: xatlas (each chart with a ring of a texel all round) or "
             "footprints (each by the texels bilinear filtering reads: 1.3 to 1.9 times the texels at 256 on props "
             f"of many small charts, one atlas for a Sponza-size interior; default {DEFAULTS.packing})"), True),
    (_GEOMETRY, ("--patch-size",), dict(type=int, default=DEFAULTS.patch_texels,
                                        help=f"patch side in texels (default {DEFAULTS.patch_texels})"), True),
    (_GEOMETRY, ("--unwrap",), dict(action="store_true", help="unwrap anew even where a valid TEXCOORD_1 exists"),
     True),
    (_SCENE, ("--light-units",), dict(
        choices=LIGHT_UNITS, default=DEFAULTS.light_units,
        help="how to read punctual light intensities: gltf (as stated: cd, lx), blender-* (undo Blender's exporter "
             "lighting mode, to match Cycles); auto: for files Blender wrote, by its exporter's version (raw before "
             "v3.4, spec since), else gltf"), True),
    (_SCENE, ("--animated",), dict(
        choices=ANIMATED, default=DEFAULTS.animated,
        help="what node animations move: static (baked at the pose the nodes store; default) or skip (left out of "
             "the bake, as skinned meshes are); the report's left_out lists them"), True),
    (_SCENE, ("--light-mode",), dict(
        default=DEFAULTS.light_mode, metavar="|".join(LIGHT_MODES),
        help="the mode of punctual lights whose extras say none (a light's extras.lightbake.mode, or Blender's "
             "lightbake_mode custom property, wins): baked (direct and bounce; default), indirect (bounce only: the "
             "engine draws the direct light), shadowmask (as indirect, plus its visibility in OUT_shadowmaskK.png), realtime "
             "(left out)"), True),
    (_SCENE, ("--sky",), dict(
        type=_sky, default=None, metavar="R,G,B|FILE",
        help="a uniform sky of this radiance (emission units), or an equirectangular .exr/.hdr of radiance (+Y up, "
             "image centre toward -Z), importance-sampled; light enters through openings and bounces (default: the "
             "file's EXT_lights_image_based, else no sky)"), False),
    (_LIGHTMAPS, ("--lightmap-format",), dict(
        choices=LIGHTMAP_FORMATS, default=DEFAULTS.lightmap_format,
        help="what the glTF carries: png (MOZ_lightmap, sRGB 8-bit; default), rgbm (MOZ_lightmap on an RGBM PNG, "
             "value = rgb*a*range, said in the material's extras), exr (no 8-bit image; the material's extras name "
             "the EXR beside the file), ktx2 (the png, plus a UASTC KTX2 of it under KHR_texture_basisu; needs "
             "lightbake[ktx2]), ktx2-hdr (the png, plus OUT_lightmapK.ktx2 beside it: UASTC HDR 4x4 of the EXR; needs "
             "node and the npm package ktx2-encoder)"), False),
    (_LIGHTMAPS, ("--fallback",), dict(
        choices=("none", "unlit"), default="none",
        help="unlit: also write OUT_unlit.glb, the lighting baked into KHR_materials_unlit base colour textures on "
             "TEXCOORD_1, for viewers that know no lightmap extension"), False),
    (_LIGHTMAPS, ("--denoise",), dict(action=argparse.BooleanOptionalAction, default=None,
                                      help="Open Image Denoise (RTLightmap) chart by chart (default: on above draft "
                                           "quality)"), False),
    (_LIGHTMAPS, ("--seams",), dict(action=argparse.BooleanOptionalAction, default=DEFAULTS.seams,
                                    help="stitch the lightmap across chart boundaries on smooth surfaces, within and "
                                         "across meshes (default: on)"), False),
    (_LIGHTMAPS, ("--error-map",), dict(action="store_true",
                                        help="also write OUT_errorK.exr beside the output: each texel's relative 95%% "
                                             "half-width"), False),
    (_LIGHTMAPS, ("--ao",), dict(
        type=_length("--ao", "a distance"), default=None, metavar="DISTANCE",
        help="also bake ambient occlusion: the share of each texel's cosine-weighted hemisphere open within DISTANCE "
             "metres, into each lightmapped material's core occlusionTexture (R channel, TEXCOORD_1); a material "
             "with an occlusionTexture of its own keeps it"), True),
    (_LIGHTMAPS, ("--probes",), dict(
        type=_length("--probes", "a spacing", auto=True), default=None, metavar="SPACING|auto",
        help="also bake light probes for dynamic objects: a grid over the scene at SPACING metres (auto: from the "
             "scene's size), SH L2 irradiance each, into OUT_probes.json and the glTF scene's "
             "extras.lightbake.probes"), True),
    (_LIGHTMAPS, ("--directional",), dict(
        action="store_true",
        help="also bake directional lightmaps for normal maps: an L1 vector per texel and colour (SH L1), into "
             "OUT_lightmapK_dir.exr and three 8-bit textures that each lightmapped material's "
             "extras.lightbake.directional names"), True),
    (_LIGHTMAPS, ("--layers",), dict(
        action="store_true",
        help="also one lightmap per light layer (the lights and emissive materials sharing extras.lightbake.layer, "
             "or Blender's lightbake_layer property; default \"default\"), summing to the full bake: "
             "OUT_lightmapK_LAYER.exr and an 8-bit texture each, named by each lightmapped material's "
             "extras.lightbake.layers, for blending at runtime; bakes as --relightable does"), False),
    (_RUN, ("--threads",), dict(type=int, default=None, help="ray casting threads (default: all cores)"), True),
    (_RUN, ("--max-memory",), dict(type=_gib, default=None, metavar="GIB",
                                   help="refuse a bake estimated to need more memory than this many GiB (default: "
                                        "half the machine's)"), False),
    (_RUN, ("--cache",), dict(default=None, metavar="DIR",
                              help="keep unwrap, texels, patches, form factors and direct light in DIR, keyed by the "
                                   "geometry and settings: a bake that changes only light colours or intensities "
                                   "re-solves only"), True),
    (_RUN, ("--relightable",), dict(
        action="store_true",
        help="solve and denoise each punctual light and each emissive material apart (one more solve and denoising "
             "pass each on the first bake), so that with --cache a bake changing only light colours or intensities, "
             "or emissive colours or strengths, sums the stored lights: no ray, no solve, no denoising"), False),
    (_RUN, ("--scheduler",), dict(
        default=None, metavar="local:N|tcp://HOST:PORT",
        help="bake on a Dask cluster: a batch's assets are its tasks; one scene's form-factor and gather ray blocks "
             "are. local:N starts N worker processes here; an address uses a running scheduler (for a batch, its "
             "workers must see the same paths)"), False),
]


def add_scene_options(p, info: bool = False):
    """bake's options, by group; info's (info=True): only those it reads."""
    p.add_argument("input", nargs="*", help="scene files or folders of them (.glb .gltf .obj .ply); default: the "
                                            "built-in Cornell box")
    groups = {}
    for group, flags, kw, info_reads in OPTIONS:
        if info and not info_reads:
            continue
        if group not in groups:
            groups[group] = p.add_argument_group(group)
        groups[group].add_argument(*flags, **kw)
    return p


def bake_only() -> set:
    """dest names of the options bake takes and info does not (a shared --settings file may set them)."""
    return {flags[-1].lstrip("-").replace("-", "_") for _, flags, _, info_reads in OPTIONS if not info_reads}
