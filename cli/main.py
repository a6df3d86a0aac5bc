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

# OpenBLAS on one thread unless told otherwise, set before numpy loads it: the bake's parallel work
# is its own (Embree's and numba's threads, OIDN's), and BLAS threads only slow the solver's
# vector operations (GMRES on 10^4 unknowns, 3 to 6 times slower on two threads here:
# benchmarks/relight.py --cli, docs/benchmarks.md).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

try:  # a Ctrl-C while the modules load (a quarter of a second) ends like one during a bake
    from lightbake.cli import options
    from lightbake.core import errors
    from lightbake.core.errors import BakeError, Terminated
    from lightbake.core.settings import Settings
    from lightbake.viewer.scene import ViewerError
except KeyboardInterrupt:
    print("lightbake: interrupted; nothing was written", file=sys.stderr)
    raise SystemExit(130) from None

DEFAULTS = Settings()


def _settings(a) -> Settings:
    """Settings from the parsed flags; info's parser has only the flags it reads, the rest default."""
    d = DEFAULTS
    g = lambda name, default: getattr(a, name, default)  # noqa: E731
    kw = dict(quality=a.quality, seed=a.seed, texel_size=a.texel_size, resolution=a.resolution, max_size=a.max_size,
              padding=a.padding, join_creases=bool(g("join_creases", False)),
              packing=g("packing", d.packing), patch_texels=a.patch_size,
              form_factors=g("form_factors", d.form_factors),
              ff_rays=a.ff_rays, gather_rays=a.gather_rays, emitter_samples=a.emitter_samples, force_unwrap=a.unwrap,
              target_error=g("target_error", None), max_rays=g("max_rays", None), error_map=bool(g("error_map", False)),
              solver_tolerance=g("tolerance", d.solver_tolerance), denoise=g("denoise", None),
              light_units=a.light_units, animated=a.animated, lightmap_format=g("lightmap_format", d.lightmap_format),
              fallback_unlit=g("fallback", "none") == "unlit", max_memory=g("max_memory", None), sky=g("sky", None),
              cache=g("cache", None), relightable=bool(g("relightable", False)), layers=bool(g("layers", False)),
              seams=g("seams", d.seams),
              ao=g("ao", None), probes=g("probes", None),
              directional=bool(g("directional", False)), object_rules=tuple(g("object_rules", ())),
              light_mode=g("light_mode", d.light_mode))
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


def _progress(name: str, stream=None):
    """A StageClock listener that redraws one progress line on a terminal: the stages reached
    (the bar never goes back, though gather runs before and after the solve), the running stage,
    how much of it is done and the time its pass has left."""
    from lightbake.run.report import STAGE_NAMES
    stream = stream or sys.stderr
    reached = [0]

    def count(x):
        return f"{x / 1e6:.2f} M" if x >= 1e5 else f"{x:.0f}"

    def show(p):
        reached[0] = max(reached[0], STAGE_NAMES.index(p.stage) + 1)
        bar = "#" * reached[0] + "." * (len(STAGE_NAMES) - reached[0])
        line = f"{name[:32]:<32} [{bar}] {p.stage:<12}"
        if p.done is not None and p.total:
            line += f" {100 * p.done / p.total:.0f}%" if p.unit is None else \
                f" {count(p.done)} of {count(p.total)} {p.unit}"
            if p.seconds_left is not None and p.done < p.total:
                line += f", {p.seconds_left:.0f} s left"
        stream.write(f"\r{line:<100}")
        stream.flush()
    return show


def _progress_json(name: str, clock, stream=None):
    """A StageClock listener for programs that run lightbake (the Blender add-on): one JSON line
    per update on stderr, {"input", "stage", "done", "total", "unit", "seconds_left", "elapsed"};
    done and total are null at a stage's start, unit null for a fraction of total, elapsed the
    seconds since the bake started. Any other stderr line (an error) is not JSON."""
    stream = stream or sys.stderr

    def show(p):
        stream.write(json.dumps({"input": name, "stage": p.stage, "done": p.done, "total": p.total, "unit": p.unit,
                                 "seconds_left": p.seconds_left, "elapsed": round(clock.elapsed(), 3)}) + "\n")
        stream.flush()
    return show


def _first_run_note() -> None:
    """Say so when this run compiles the kernels (the first after an install), which would
    otherwise look like a hang."""
    from lightbake.rays.compiled import COMPILE_SECONDS, kernels_cached
    if kernels_cached() is False:
        print(f"lightbake: the first run after an install compiles the ray kernels once (about {COMPILE_SECONDS} s "
              "on 2 cores); later runs start at once", file=sys.stderr, flush=True)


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
    progress = getattr(a, "progress", "auto")
    tty = sys.stderr.isatty() and not a.json and progress == "auto"
    status = 0

    def out_of(src):
        return (out_dir / f"{src.stem}.glb") if out_dir else (Path(a.output) if a.output else default_output(src))
    from lightbake.run.outputs import refuse_overwriting
    refuse_overwriting([(src, out_of(src), None if several else a.report) for src in inputs])  # before any bake
    _first_run_note()
    if getattr(a, "scheduler", None) and not several:
        # One scene: this process bakes it, and its form-factor and gather ray blocks run on the
        # cluster's workers.
        from lightbake.rays.cluster import client_for
        src = inputs[0]
        out = out_of(src)
        client, cluster = client_for(a.scheduler)
        try:
            clock = report_mod.StageClock()
            if progress == "json":
                clock.listeners.append(_progress_json(str(src), clock))
            result = bake(src, out, settings, a.report, clock, cluster=client)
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
        jobs = [(src, out_of(src)) for src in inputs]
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
        out = out_of(src)
        clock = report_mod.StageClock()
        if tty:
            clock.listeners.append(_progress(src.name))
        elif progress == "json":
            clock.listeners.append(_progress_json(str(src), clock))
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
          f"solver error <= {summary['solver_error_bound']:.1e}, {_texel_error(summary)} (report {summary['report']})")
    for w in summary["warnings"]:
        print(f"warning: {w}", file=sys.stderr)


def _texel_error(summary: dict) -> str:
    """The summary line's texel error: the 95th percentile of the texels' half-widths with the
    radiosity's propagated error (the gather's alone in an older summary), to two significant
    digits, never a tight figure for an error that is not a Monte Carlo error (draft's
    interpolation)."""
    p95 = summary.get("texel_error_p95_total")
    p95 = summary["texel_error_p95"] if p95 is None else p95
    if "interpolation" in summary.get("texel_error_not_covered", ()) or summary["texel_error_p95"] is None:
        return "texel error not estimated (draft: indirect light interpolated from the patches)"
    pct = 100 * p95
    shown = "<0.01%" if pct < 0.01 else f"{pct:.2g}%" if pct < 10 else f"{pct:.0f}%"
    extra = " (contact texels not covered)" if "contact_texels" in summary.get("texel_error_not_covered", ()) else ""
    return f"95% of texels within {shown if shown[0] == '<' else '+-' + shown}{extra}"


def cmd_info(a) -> int:
    from lightbake.run import info
    _first_run_note()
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
    if path.is_dir():
        found = sorted(path.glob("*.report.json"))
        raise BakeError("report", f"{path}: a folder; name the report JSON a bake wrote" + (
            f", e.g. {found[0]}" if found else " (this folder holds no *.report.json)"))
    try:
        rep = json.loads(path.read_text())
    except FileNotFoundError:
        raise BakeError("report", f"{path}: no such file") from None
    except OSError as e:
        raise BakeError("report", f"{path}: cannot read ({e.strerror or e})") from None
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


BAKE_DESCRIPTION = (
    "Bake radiosity lightmaps for a scene (.glb, .gltf, .obj, .ply) and write a lightmapped GLB (lightmap UVs in "
    "TEXCOORD_1, MOZ_lightmap materials), float EXR lightmaps beside it, and a JSON report. With no INPUT, bakes the "
    "built-in Cornell box into ./lightbake-out/. Several inputs or folders bake one by one; --json prints one line "
    "per asset. No output may be an input.")
INFO_DESCRIPTION = (
    "Load each scene and run the bake's geometry stages (sides, unwrap, texels, patches), then print what a bake "
    "would do: meshes, triangles, lights, atlases, the texels and patches, the rays the quality would cast, and what "
    "is left out. Its options are the bake options it reads.")


def build_parser() -> argparse.ArgumentParser:
    common = options.common()
    parser = options.Parser(prog="lightbake", description="Radiosity lightmap baker for glTF game assets.",
                            parents=[options.common(top=True)])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    bp = sub.add_parser("bake", help="bake lightmaps into a glTF scene", description=BAKE_DESCRIPTION, parents=[common])
    options.add_scene_options(bp).set_defaults(func=cmd_bake)
    bp.add_argument("--progress", choices=("auto", "json", "none"), default="auto",
                    help="auto: a progress line on a terminal; json: one JSON line per update on stderr (stage, done, "
                         "total, unit, seconds_left, elapsed), for programs that run lightbake; none: nothing")
    ip = sub.add_parser("info", help="what a bake would do, without baking", description=INFO_DESCRIPTION,
                        parents=[common])
    options.add_scene_options(ip, info=True).set_defaults(func=cmd_info)
    rp = sub.add_parser("report", help="summarise a bake's report; plot its error against run time", parents=[common],
                        description="Print a bake report's error figures; with --plot, draw the solver's residual and "
                                    "unshot power and the gather's standard error against seconds.")
    rp.add_argument("report", help="the report JSON a bake wrote")
    rp.add_argument("--plot", metavar="PNG", help="write the error-against-time plot here")
    rp.set_defaults(func=cmd_report)
    cp = sub.add_parser("convergence", help="measure error against run time over a ladder of settings",
                        parents=[common],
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
    viewer_cli.add_parser(sub, parents=[common])
    return parser


def _apply_toml(parser, argv) -> None:
    """Defaults from --settings FILE.toml (keys: flag names, - or _), before the real parse."""
    if not argv or "--settings" not in argv[:-1]:
        return
    from lightbake.io.gltf_settings import object_rules, read_toml
    path = Path(argv[argv.index("--settings") + 1])
    values = read_toml(path)  # SettingsError, a BakeError: exit 2 with its one line
    rules = tuple(object_rules(values, path))  # [[objects]] tables: checked here, the bake's Settings.object_rules
    sub = next((act for act in parser._actions if isinstance(act, argparse._SubParsersAction)), None)
    command = next((x for x in argv if x in sub.choices), None) if sub else None
    if command is None:
        return
    known = {act.dest: act for act in sub.choices[command]._actions}
    shared = options.bake_only() if command == "info" else set()  # a bake's settings file serves info too
    defaults = {"object_rules": rules} if rules else {}
    for key, value in values.items():
        dest = key.replace("-", "_")
        if dest in shared or key == "objects":
            continue
        if dest not in known or dest in ("help", "input", "settings", "verbose", "version"):
            raise BakeError("settings", f"{path}: unknown setting {key!r} (keys are the flags' names, e.g. quality, "
                                        "texel-size)")
        flag = isinstance(known[dest], (argparse._StoreTrueAction, argparse._StoreFalseAction,
                                        argparse.BooleanOptionalAction))
        if flag and not isinstance(value, bool):
            raise BakeError("settings", f"{path}: {key} is on or off: true or false, not {value!r}")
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


def run() -> None:
    """The `lightbake` command (and `python -m lightbake`): main(), then exit with its status. After
    an interrupt (130, 143), when every cleanup of the output has run, the process leaves through
    os._exit once atexit's handlers have run and the streams are flushed: the interpreter's own
    teardown of native state an interrupt left half made (numba's LLVM objects, Embree's scenes)
    crashed it with SIGSEGV (status -11 instead of 143), once in a CI run."""
    code = main()
    if code in (130, 143):
        import atexit
        atexit._run_exitfuncs()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    run()
