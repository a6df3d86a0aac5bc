"""Line-by-line check of an OBJ file (and the MTL files it names) before trimesh reads it.

trimesh is lenient: it drops what it cannot parse, and its errors name no line. A file from an
unknown tool should instead be refused with the line that is wrong, so this pass checks what the
bake depends on and leaves every other statement (groups, smoothing, curves ...) to trimesh:

- ``v``, ``vt``, ``vn``: numbers that parse, and are finite (``v`` takes 3, plus an optional w
  or an RGB colour);
- ``f``: at least 3 corners, each ``v[/vt][/vn]`` index a non-zero integer naming an element
  defined above it (negative indices count back from the last one). A ``vt`` or ``vn`` index
  that names nothing is only a warning, since widely used files (catmark_torus_creases0.obj)
  have them and the bake does not need them;
- ``mtllib`` and the texture maps of an MTL: relative paths inside the asset's folder, as for a
  glTF URI (gltf_file.read_uri). A missing MTL is a warning, as in other OBJ readers.

Errors name the file and the line: ``load: scene.obj:14: a face needs 3 corners, this one has 1``.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

from lightbake.core.errors import InputError

log = logging.getLogger(__name__)
STAGE = "load"
MAX_MTL_FILES = 64
_MAPS = ("map_", "bump", "disp", "decal", "refl", "norm")


def _number(token: str, where: str) -> float:
    try:
        x = float(token)
    except ValueError:
        raise InputError(STAGE, f"{where}: {token!r} is not a number") from None
    if not math.isfinite(x):
        raise InputError(STAGE, f"{where}: {token!r} is not a finite number")
    return x


def _inside(folder: Path, name: str, where: str) -> Path:
    """The path of a file an OBJ or MTL names, refused if it is absolute or leaves the folder."""
    name = name.strip().strip('"')
    if os.path.isabs(name) or name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":"):
        raise InputError(STAGE, f"{where}: {name!r} is an absolute path; only files beside the asset are read")
    target = (folder / name.replace("\\", "/")).resolve()
    if folder not in target.parents:
        raise InputError(STAGE, f"{where}: {name!r} leaves the asset's folder {folder}")
    return target


def _lines(path: Path):
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(STAGE, f"{path}: cannot read ({e.strerror or e})") from None
    if b"\0" in data[:65536]:
        raise InputError(STAGE, f"{path}: not a text file (NUL bytes)")
    text = data.decode("utf-8", errors="replace")
    joined = ""
    for number, raw in enumerate(text.splitlines(), 1):
        line = joined + raw
        if line.endswith("\\"):  # OBJ's line continuation
            joined = line[:-1] + " "
            continue
        joined = ""
        line = line.split("#", 1)[0].strip()
        if line:
            yield number, line


def check_obj(path: Path) -> None:
    """Raise InputError naming the line of the first statement the bake cannot use."""
    path = Path(path)
    folder = path.resolve().parent
    counts = {"v": 0, "vt": 0, "vn": 0}
    faces = 0
    dangling: dict[str, str] = {}
    mtl_files: list[Path] = []
    for number, line in _lines(path):
        where = f"{path}:{number}"
        keyword, _, rest = line.partition(" ")
        tokens = rest.split()
        if keyword in counts:
            need = 3 if keyword != "vt" else 1
            if len(tokens) < need:
                raise InputError(STAGE, f"{where}: '{keyword}' needs {need} numbers, this one has {len(tokens)}")
            for t in tokens[:7 if keyword == "v" else 3]:
                _number(t, where)
            counts[keyword] += 1
        elif keyword == "f":
            if len(tokens) < 3:
                raise InputError(STAGE, f"{where}: a face needs 3 corners, this one has {len(tokens)}")
            for corner in tokens:
                parts = corner.split("/")
                if len(parts) > 3 or not parts[0]:
                    raise InputError(STAGE, f"{where}: face corner {corner!r} is not v, v/vt, v//vn or v/vt/vn")
                for part, kind in zip(parts, ("v", "vt", "vn")):
                    if part == "" and kind != "v":
                        continue
                    try:
                        i = int(part)
                    except ValueError:
                        raise InputError(STAGE, f"{where}: face index {part!r} is not an integer") from None
                    n = counts[kind]
                    if i == 0 or i > n or i < -n:
                        message = f"{where}: face index {i} names no '{kind}': {n} are defined above this line"
                        if kind == "v":
                            raise InputError(STAGE, message)
                        dangling.setdefault(kind, message)
            faces += 1
        elif keyword == "mtllib":
            # One name per token, unless the only name has spaces in it (as some exporters write).
            names = tokens if all(t.lower().endswith(".mtl") for t in tokens) else [rest]
            for name in names:
                mtl_files.append(_inside(folder, name, where))
    for kind, message in dangling.items():
        log.warning("load: %s (the file's %s are not used)", message,
                    "texture coordinates" if kind == "vt" else "normals")
    for mtl in mtl_files[:MAX_MTL_FILES]:
        try:
            found = mtl.is_file()
        except OSError as e:  # a name too long for the file system, ...
            raise InputError(STAGE, f"{path}: material library {mtl.name[:60]!r}: {e.strerror or e}") from None
        if not found:
            log.warning("%s: material library %s not found; its materials are grey", path, mtl.name)
            continue
        check_mtl(mtl, folder, path)


def check_mtl(path: Path, folder: Path, obj: Path) -> None:
    """The texture maps of an MTL file (named by the OBJ file obj) stay inside the asset's folder."""
    for number, line in _lines(path):
        keyword, _, rest = line.partition(" ")
        if not keyword.lower().startswith(_MAPS):
            continue
        where = f"{obj}: material library {path.name}:{number}"
        for token in rest.split():
            if token.startswith("-"):
                continue
            try:
                float(token)
                continue
            except ValueError:
                pass
            _inside(folder, token, where)
