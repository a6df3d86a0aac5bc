"""What a bake writes, so that no bake writes over what it reads: the output may not be an input,
nor any file beside it that the bake writes (lightmap EXRs, report, .bin, unlit copy, error maps),
nor one of a .gltf input's own buffers and images; and two bakes of one batch may not share an
output."""

from __future__ import annotations

import json
import re
from pathlib import Path
from urllib.parse import unquote

from lightbake.core.errors import InputError

STAGE = "bake"


def report_path_for(output: Path) -> Path:
    return output.with_name(f"{output.stem}.report.json")


def _writes(output: Path, report_path: Path):
    """(exact paths, name patterns in the output's folder) of what a bake into output writes."""
    exact = [output, report_path, output.with_name(f"{output.stem}_unlit{output.suffix}"),
             output.with_name(f"{output.stem}_probes.json")]
    if output.suffix.lower() == ".gltf":
        exact.append(output.with_suffix(".bin"))
    stem = re.escape(output.stem)
    pattern = re.compile(rf"{stem}_(lightmap|error)\d+\.(exr|ktx2)")  # ktx2: --lightmap-format ktx2-hdr
    return list(dict.fromkeys(_resolved(p) for p in exact)), (_resolved(output.parent), pattern)


def _resolved(p: Path) -> Path:
    return Path(p).expanduser().resolve()


def _read_files(src: Path) -> set:
    """The input and, for a .gltf, the files beside it that it names (buffers, images)."""
    files = {_resolved(src)}
    if src.suffix.lower() == ".gltf" and src.is_file():
        try:
            js = json.loads(src.read_text(encoding="utf-8"))
        except (OSError, ValueError, UnicodeDecodeError):
            return files  # load says what is wrong with the file
        if isinstance(js, dict):
            for key in ("buffers", "images"):
                for item in js.get(key) or []:
                    uri = item.get("uri") if isinstance(item, dict) else None
                    if isinstance(uri, str) and uri and not uri.startswith("data:"):
                        files.add(_resolved(src.parent / unquote(uri)))
    return files


def refuse_overwriting(jobs: list) -> None:
    """jobs: (input, output, report path or None) triples. Raises InputError (exit status 2)
    before anything is baked when an output would overwrite any job's input, or two jobs would
    write the same file."""
    reads = {}
    for src, _, _ in jobs:
        for f in _read_files(Path(src)):
            reads.setdefault(f, Path(src))
    claimed = {}
    for src, out, rep in jobs:
        out = Path(out)
        exact, (folder, pattern) = _writes(out, Path(rep) if rep is not None else report_path_for(out))
        for f in exact:
            if f in reads:
                what = "the input itself" if f == _resolved(reads[f]) else f"{f.name}, which {reads[f].name} reads"
                raise InputError(STAGE, f"{src}: the output {out} would overwrite {what}; name another output "
                                        "(-o); the input is untouched")
            if f in claimed and claimed[f] != Path(src):
                raise InputError(STAGE, f"{src} and {claimed[f]} would both be baked into {f}; bake them into "
                                        "separate folders")
            claimed[f] = Path(src)
        for f, first in reads.items():
            if f.parent == folder and pattern.fullmatch(f.name):
                raise InputError(STAGE, f"{src}: the bake into {out} would overwrite {f.name}, which {first.name} "
                                        "reads; name another output (-o)")


def remove_written(written: dict | None) -> None:
    """Every file the export wrote (the output, its .bin, the fallback, the probes, the EXRs)."""
    if written is None:
        return
    for p in [written["output"], written.get("fallback"), written.get("probes"), *written["exr"],
              *written.get("error_maps", []), *written.get("directional", []), *written.get("ktx2", [])]:
        if p:
            Path(p).unlink(missing_ok=True)
    if Path(written["output"]).suffix.lower() == ".gltf":
        Path(written["output"]).with_suffix(".bin").unlink(missing_ok=True)
