"""lightbake: the command line. Parses arguments and calls baker; holds no baking logic.

Exit status: 0 success, 2 bad input or settings (one line on stderr), 1 internal error,
130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

try:  # a Ctrl-C while the modules load (a quarter of a second) ends like one during a bake
    from lightbake.core import errors
    from lightbake.core.errors import BakeError, Terminated
    from lightbake.core.settings import ANIMATED, FORM_FACTOR_METHODS, LIGHT_UNITS, LIGHTMAP_FORMATS, QUALITY, Settings
    from lightbake.viewer.scene import ViewerError
except KeyboardInterrupt:
    print("lightbake: interrupted; nothing was written", file=sys.stderr)
    raise SystemExit(130) from None

DEFAULTS = Settings()


def _bake_parser(sub, name="bake", help_="bake lightmaps into a glTF scene", description=None):
    p = sub.add_parser(
        name, help=help_,
        description=description or "Bake radiosity lightmaps for a scene (.glb, .gltf, .obj, .ply) and write a "
                    "lightmapped GLB (lightmap UVs in TEXCOORD_1, MOZ_lightmap materials), float EXR lightmaps beside "
                    "it, and a JSON report. With no INPUT, bakes the built-in Cornell box into ./lightbake-out/. "
                    "Several inputs or folders bake one by one; --json prints one line per asset.")
    p.add_argument("input", nargs="*", help="scene files or folders of them (.glb .gltf .obj .ply); default: the "
                                            "built-in Cornell box")
    p.add_argument("-o", "--output", help="output .glb/.gltf for one input, or a folder (default: lightbake-out/"
                                          "<input name>.glb)")
    p.add_argument("--report", help="report JSON path for one input (default: beside the output, <name>.report.json)")
    p.add_argument("--settings", metavar="TOML", help="a TOML file of settings whose keys are these flags' names "
                                                      "(quality = \"high\", texel-size = 0.02 ...); flags given here win")
    p.add_argument("--quality", choices=list(QUALITY), default=DEFAULTS.quality,
                   help=f"rays per patch and texel (default {DEFAULTS.quality}); draft interpolates patch light, "
                        "no final gather")
    p.add_argument("--seed", type=int, default=DEFAULTS.seed, help=f"random seed (default {DEFAULTS.seed})")
    p.add_argument("--texel-size", type=float, default=DEFAULTS.texel_size,
                   help="metres per lightmap texel; atlases are then at most --max-size texels a side")
    p.add_argument("--resolution", type=int, default=DEFAULTS.resolution,
                   help=f"atlas size to fit everything into when --texel-size is not given (default {DEFAULTS.resolution})")
    p.add_argument("--max-size", type=int, default=DEFAULTS.max_size,
                   help=f"largest atlas side with --texel-size; more atlases beyond it (default {DEFAULTS.max_size})")
    p.add_argument("--padding", type=int, default=DEFAULTS.padding, help=f"texels between charts (default {DEFAULTS.padding})")
    p.add_argument("--patch-size", type=int, default=DEFAULTS.patch_texels,
                   help=f"patch side in texels (default {DEFAULTS.patch_texels})")
    p.add_argument("--form-factors", choices=FORM_FACTOR_METHODS, default=DEFAULTS.form_factors,
                   help=f"form factor method (default {DEFAULTS.form_factors})")
    p.add_argument("--ff-rays", type=int, help="form factor rays per patch (overrides --quality)")
    p.add_argument("--gather-rays", type=int, help="final gather rays per texel (overrides --quality)")
    p.add_argument("--emitter-samples", type=int, help="emitter shadow rays per texel (overrides --quality)")
    p.add_argument("--target-error", type=float, default=None, metavar="E",
                   help="adaptive sampling: more samples (up to 16x) where a texel's relative 95%% half-width is over E; "
                        "0 for none (default: " + ", ".join(f"{q} {v['target_error']:g}" for q, v in QUALITY.items())
                        + "; off with --cache and --relightable)")
    p.add_argument("--error-map", action="store_true",
                   help="also write OUT_errorK.exr beside the output: each texel's relative 95%% half-width")
    p.add_argument("--unwrap", action="store_true", help="unwrap anew even where a valid TEXCOORD_1 exists")
    p.add_argument("--light-units", choices=LIGHT_UNITS,
                   default=DEFAULTS.light_units,
                   help="how to read punctual light intensities: gltf (as stated: cd, lx), blender-* (undo Blender's "
                        "exporter lighting mode, to match Cycles); auto: for files Blender wrote, by its exporter's "
                        "version (raw before v3.4, spec since), else gltf")
    p.add_argument("--animated", choices=ANIMATED, default=DEFAULTS.animated,
                   help="what node animations move: static (baked at the pose the nodes store; default) or skip "
                        "(left out of the bake, as skinned meshes are); the report's left_out lists them")
    p.add_argument("--lightmap-format", choices=LIGHTMAP_FORMATS, default=DEFAULTS.lightmap_format,
                   help="what the glTF carries: png (MOZ_lightmap, sRGB 8-bit; default), rgbm (MOZ_lightmap on an RGBM "
                        "PNG, value = rgb*a*range, said in the material's extras), exr (no 8-bit image; the "
                        "material's extras name the EXR beside the file)")
    p.add_argument("--fallback", choices=("none", "unlit"), default="none",
                   help="unlit: also write OUT_unlit.glb, the lighting baked into KHR_materials_unlit base colour "
                        "textures on TEXCOORD_1, for viewers that know no lightmap extension")
    p.add_argument("--denoise", action=argparse.BooleanOptionalAction, default=None,
                   help="Open Image Denoise (RTLightmap) chart by chart (default: on above draft quality)")
    p.add_argument("--seams", action=argparse.BooleanOptionalAction, default=DEFAULTS.seams,
                   help="stitch the lightmap across chart boundaries on smooth surfaces, within and across meshes "
                        "(default: on)")
    p.add_argument("--threads", type=int, default=None, help="ray casting threads (default: all cores)")
    p.add_argument("--tolerance", type=float, default=DEFAULTS.solver_tolerance,
                   help=f"solver: bound on the relative radiosity error (default {DEFAULTS.solver_tolerance})")
    p.add_argument("--max-memory", type=_gib, default=None, metavar="GIB",
                   help="refuse a bake estimated to need more memory than this many GiB (default: half the machine's)")
    p.add_argument("--sky", type=_sky, default=None, metavar="R,G,B|FILE",
                   help="a uniform sky of this radiance (emission units), or an equirectangular .exr/.hdr of radiance "
                        "(+Y up, image centre toward -Z), importance-sampled; light enters through openings and "
                        "bounces (default: the file's EXT_lights_image_based, else no sky)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="keep unwrap, texels, patches, form factors and direct light in DIR, keyed by the geometry "
                        "and settings: a bake that changes only light colours or intensities re-solves only")
    p.add_argument("--relightable", action="store_true",
                   help="solve and denoise each punctual light and each emissive material apart (one "
                        "more solve and denoising pass each on the first bake), so that with --cache a bake changing "
                        "only light colours or intensities, or emissive colours or strengths, sums the stored lights: "
                        "no ray, no solve, no denoising")
    p.add_argument("--scheduler", default=None, metavar="local:N|tcp://HOST:PORT",
                   help="bake on a Dask cluster: a batch's assets are its tasks; one scene's form-factor and gather "
                        "ray blocks are. local:N starts N worker processes here; an address uses a running "
                        "scheduler (for a batch, its workers must see the same paths)")
    p.add_argument("--json", action="store_true", help="print one JSON line per asset instead of text")
    p.add_argument("-v", "--verbose", action="store_true", help="log each stage; tracebacks on internal errors")
    return p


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


def _gib(text: str) -> float:
    try:
        v = float(str(text).rstrip("Gg"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--max-memory takes a number of GiB, not {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError("--max-memory must be > 0")
    return v * 2**30


def _settings(a) -> Settings:
    kw = dict(quality=a.quality, seed=a.seed, texel_size=a.texel_size, resolution=a.resolution, max_size=a.max_size,
              padding=a.padding, patch_texels=a.patch_size, form_factors=a.form_factors, ff_rays=a.ff_rays,
              gather_rays=a.gather_rays, emitter_samples=a.emitter_samples, force_unwrap=a.unwrap,
              target_error=getattr(a, "target_error", None), error_map=bool(getattr(a, "error_map", False)),
              solver_tolerance=a.tolerance, denoise=a.denoise, light_units=a.light_units, animated=a.animated,
              lightmap_format=a.lightmap_format, fallback_unlit=a.fallback == "unlit",
              max_memory=getattr(a, "max_memory", None), sky=getattr(a, "sky", None), cache=getattr(a, "cache", None),
              relightable=bool(getattr(a, "relightable", False)), seams=getattr(a, "seams", DEFAULTS.seams))
    if a.threads is not None:
        kw["threads"] = a.threads
    return Settings(**kw)


SCENE_SUFFIXES = (".glb", ".gltf", ".obj", ".ply")


def _inputs(paths) -> list:
    """Files named, and the scene files of folders named (sorted, recursively)."""
    from lightbake import fixtures
    if not paths:
        return [Path(fixtures.CORNELL_BOX)]
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.suffix.lower() in SCENE_SUFFIXES and f.is_file())
            if not found:
                raise BakeError("bake", f"{p}: the folder holds no {', '.join(SCENE_SUFFIXES)} file")
            out.extend(found)
        else:
            out.append(p)
    return out


def _progress(name: str):
    """A stage listener that redraws one progress line on a terminal's stderr."""
    from lightbake.run.report import STAGE_NAMES

    def show(stage):
        k = STAGE_NAMES.index(stage) + 1
        bar = "#" * k + "." * (len(STAGE_NAMES) - k)
        sys.stderr.write(f"\r{name[:40]:<40} [{bar}] {stage:<13}")
        sys.stderr.flush()
    return show


def cmd_bake(a) -> int:
    from lightbake.run import report as report_mod
    from lightbake.run.bake import bake, default_output
    settings = _settings(a)
    inputs = _inputs(a.input)
    several = len(inputs) > 1
    out_dir = None
    if a.output and (several or Path(a.output).is_dir() or a.output.endswith(("/", "\\"))):
        out_dir = Path(a.output)
    if several and a.report:
        raise BakeError("bake", "--report names one file; with several inputs each report goes beside its output")
    tty = sys.stderr.isatty() and not a.json
    status = 0
    if getattr(a, "scheduler", None) and not several:
        # One scene: this process bakes it, and its form-factor and gather ray blocks run on the
        # cluster's workers.
        from lightbake.rays.cluster import client_for
        src = inputs[0]
        out = (out_dir / f"{src.stem}.glb") if out_dir else (Path(a.output) if a.output else default_output(src))
        client, cluster = client_for(a.scheduler)
        try:
            result = bake(src, out, settings, a.report, report_mod.StageClock(), cluster=client)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        _summary(src, result, a.json)
        return 0
    if getattr(a, "scheduler", None):
        from lightbake.run import batch
        if a.report:
            raise BakeError("bake", "--report is not used with --scheduler: each report goes beside its output")
        jobs = [(src, (out_dir / f"{src.stem}.glb") if out_dir else (Path(a.output) if a.output else default_output(src)))
                for src in inputs]
        for r in batch.bake_batch(jobs, settings, a.scheduler):
            if not r["ok"]:
                status = max(status, 2)
                if a.json:
                    print(json.dumps(r), flush=True)
                else:
                    print(f"lightbake: {r['error']}", file=sys.stderr)
                continue
            _print_summary(r, a.json)
        return status
    for src in inputs:
        out = (out_dir / f"{src.stem}.glb") if out_dir else (Path(a.output) if a.output else default_output(src))
        clock = report_mod.StageClock()
        if tty:
            clock.listeners.append(_progress(src.name))
        try:
            result = bake(src, out, settings, None if several else a.report, clock)
        except BakeError as e:
            if tty:
                sys.stderr.write("\n")
            if not several:
                raise
            status = max(status, 2)
            if a.json:
                print(json.dumps({"input": str(src), "ok": False, "error": str(e)}))
            else:
                print(f"lightbake: {e}", file=sys.stderr)
            continue
        if tty:
            sys.stderr.write("\n")
        _summary(src, result, a.json)
    return status


def _summary(src, result, as_json: bool) -> None:
    from lightbake.run.batch import summary
    _print_summary(summary(src, result), as_json)


def _print_summary(summary: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary), flush=True)
        return
    print(f"baked {summary['input']} -> {summary['output']} in {summary['seconds']:.2f} s: {summary['triangles']} "
          f"triangles, {summary['patches']} patches, {summary['texels']} texels, {summary['rays'] / 1e6:.2f} M rays, "
          f"solver error <= {summary['solver_error_bound']:.1e}, " + (
              "texel error not estimated (no gather rays)" if summary["texel_error_p95"] is None else
              f"95% of texels within +-{100 * summary['texel_error_p95']:.1f}%") + f" (report {summary['report']})")
    for w in summary["warnings"]:
        print(f"warning: {w}", file=sys.stderr)


def cmd_info(a) -> int:
    from lightbake.run import info
    for src in _inputs(a.input):
        facts = info.describe(src, _settings(a))
        if a.json:
            print(json.dumps(facts))
        else:
            print(info.format_text(facts))
    return 0


def cmd_report(a) -> int:
    from lightbake.run import report
    path = Path(a.report)
    try:
        rep = json.loads(path.read_text())
    except FileNotFoundError:
        raise BakeError("report", f"{path}: no such file") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise BakeError("report", f"{path}: not a report JSON ({e})") from None
    if not isinstance(rep, dict) or "solver" not in rep or "stages" not in rep:
        raise BakeError("report", f"{path}: not a lightbake report (no 'solver' or 'stages')")
    err = rep.get("error", {})
    print(f"{rep.get('input')}: {rep.get('seconds_total', 0):.2f} s, solver {rep['solver'].get('method')} "
          f"error bound {err.get('solver_error_bound', 0):.1e} at {err.get('solver_reached_at', 0):.2f} s, "
          f"gather std error {100 * err.get('gather_relative_rms_std_error', 0):.2f}% at "
          f"{err.get('gather_reached_at', 0):.2f} s")
    if a.plot:
        report.plot(rep, a.plot)
        print(f"wrote {a.plot}")
    return 0


def cmd_convergence(a) -> int:
    from lightbake import fixtures
    from lightbake.run import convergence
    scene = a.scene or str(fixtures.CORNELL_BOX)
    base = Settings(resolution=a.resolution, seed=a.seed, **({"threads": a.threads} if a.threads else {}))
    points = convergence.run(scene, a.reference, a.out, base)
    for p in points:
        print(f"{p.series:<24} ff {p.ff_rays:>5} gather {p.gather_rays:>4} patch {p.patch_texels}: "
              f"{p.seconds:7.2f} s  relative RMSE {p.rel_rmse:.4f}")
    print(f"wrote {Path(a.out) / 'convergence.csv'} and {Path(a.out) / 'convergence.png'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lightbake", description="Radiosity lightmap baker for glTF game assets.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _bake_parser(sub).set_defaults(func=cmd_bake)
    ip = _bake_parser(sub, "info", "what a bake would do, without baking",
                      "Load and unwrap each scene and print what a bake would do: meshes, triangles, lights, the "
                      "texel and patch budget, atlases, the rays the quality would cast, and what is left out.")
    ip.set_defaults(func=cmd_info)
    rp = sub.add_parser("report", help="summarise a bake's report; plot its error against run time",
                        description="Print a bake report's error figures; with --plot, draw the solver's residual and "
                                    "unshot power and the gather's standard error against seconds.")
    rp.add_argument("report", help="the report JSON a bake wrote")
    rp.add_argument("--plot", metavar="PNG", help="write the error-against-time plot here")
    rp.set_defaults(func=cmd_report)
    cp = sub.add_parser("convergence", help="measure error against run time over a ladder of settings",
                        description="Bake SCENE at a ladder of settings (rays per patch and per texel, patch size, "
                                    "form factor method, denoising) and write convergence.csv and a log-log plot of "
                                    "relative RMSE against seconds into --out.")
    cp.add_argument("scene", nargs="?", help="scene file (default: the built-in Cornell box)")
    cp.add_argument("--reference", default="auto", help="a number (a closed-form lightmap value, e.g. a furnace's "
                                                        "Le/(1-rho)), an EXR of the same unwrap, or 'auto' (a long bake)")
    cp.add_argument("--out", required=True, help="folder for convergence.csv and convergence.png")
    cp.add_argument("--resolution", type=int, default=DEFAULTS.resolution)
    cp.add_argument("--seed", type=int, default=DEFAULTS.seed)
    cp.add_argument("--threads", type=int, default=None)
    cp.set_defaults(func=cmd_convergence)
    from lightbake.viewer import cli as viewer_cli
    viewer_cli.add_parser(sub)
    return parser


def _apply_toml(parser, argv) -> None:
    """Defaults from --settings FILE.toml (keys: flag names, - or _), before the real parse."""
    if not argv or "--settings" not in argv[:-1]:
        return
    path = Path(argv[argv.index("--settings") + 1])
    import tomllib
    try:
        values = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise BakeError("settings", f"{path}: no such file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise BakeError("settings", f"{path}: not valid TOML ({e})") from None
    sub = next((act for act in parser._actions if isinstance(act, argparse._SubParsersAction)), None)
    command = next((x for x in argv if x in sub.choices), None) if sub else None
    if command is None:
        return
    known = {act.dest: act for act in sub.choices[command]._actions}
    defaults = {}
    for key, value in values.items():
        dest = key.replace("-", "_")
        if dest not in known or dest in ("help", "input", "settings"):
            raise BakeError("settings", f"{path}: unknown setting {key!r} (keys are the flags' names, e.g. quality, "
                                        "texel-size)")
        defaults[dest] = value
    sub.choices[command].set_defaults(**defaults)


def main(argv=None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # before _main's handlers were in place (while the arguments were read)
        print("lightbake: interrupted; nothing was written", file=sys.stderr)
        return 130


def _main(argv) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        _apply_toml(parser, argv)
    except BakeError as e:
        print(f"lightbake: {e}", file=sys.stderr)
        return 2
    a = parser.parse_args(argv)
    if a.command is None:
        parser.print_help()
        return 2
    logging.basicConfig(level=logging.INFO if getattr(a, "verbose", False) else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    import signal

    bakes = a.command in ("bake", "convergence")  # commands whose stage boundaries raise a noted signal

    def on_signal(signum, frame):  # SIGTERM unwinds like Ctrl-C, so every cleanup runs
        errors.raise_for_signal(KeyboardInterrupt if signum == signal.SIGINT else Terminated, frame if bakes else None)
    errors.clear_pending()
    unraisable = sys.unraisablehook

    def quiet_signals(u):  # a signal's exception dropped in a ctypes callback: noted, raised at the next stage
        if not isinstance(u.exc_value, (KeyboardInterrupt, Terminated)):
            unraisable(u)
    sys.unraisablehook = quiet_signals
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) == signal.SIG_IGN:  # ignored by whoever started us (`lightbake &` in a script)
            continue
        try:
            previous[sig] = signal.signal(sig, on_signal)
        except ValueError:  # not the main thread (e.g. called from a test runner's worker)
            pass
    try:
        return a.func(a)
    except BakeError as e:
        print(f"lightbake: {e}", file=sys.stderr)
        return 2
    except ViewerError as e:
        print(f"lightbake: view: {e}", file=sys.stderr)
        return 2
    except Terminated:
        print("lightbake: terminated (SIGTERM); nothing was written", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("lightbake: interrupted; nothing was written", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout went away (| head): stop quietly
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except Exception as e:  # an internal error: one line, the traceback only with -v
        if getattr(a, "verbose", False):
            raise
        print(f"lightbake: internal error: {type(e).__name__}: {e} (run with -v for the traceback)", file=sys.stderr)
        return 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        sys.unraisablehook = unraisable
        errors.clear_pending()  # a library bake after this one (main called in-process) starts clean


if __name__ == "__main__":
    sys.exit(main())
