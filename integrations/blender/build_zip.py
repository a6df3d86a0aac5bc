"""Build the installable zip of the Blender add-on (issue 27):

    python integrations/blender/build_zip.py -o dist/

writes dist/lightbake_blender-VERSION.zip holding lightbake_blender/ (its __init__.py with
bl_info for Blender 3.4 to 4.1's Install, and blender_manifest.toml for 4.2+'s extensions, which
accept an archive whose files sit in one folder). Needs nothing but Python: it imports neither
bpy nor lightbake. Entries are sorted and dated 1980-01-01, so the same sources give the same
bytes."""

from __future__ import annotations

import argparse
import re
import sys
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PACKAGE = HERE / "lightbake_blender"


def version() -> str:
    m = re.search(r'^version\s*=\s*"([^"]+)"', (PACKAGE / "blender_manifest.toml").read_text(), re.M)
    if not m:
        raise SystemExit("build_zip: blender_manifest.toml has no version")
    return m.group(1)


def files() -> list:
    return sorted(p for p in PACKAGE.rglob("*") if p.is_file() and "__pycache__" not in p.parts
                  and p.suffix in (".py", ".toml", ".md", ".txt"))


def build(out_dir: Path) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"lightbake_blender-{version()}.zip"
    tmp = target.with_suffix(".zip.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for p in files():
            info = zipfile.ZipInfo(str(Path("lightbake_blender") / p.relative_to(PACKAGE)), date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, p.read_bytes())
    tmp.replace(target)
    return target


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Build the Blender add-on's zip.")
    parser.add_argument("-o", "--output", default="dist", help="folder for the zip (default dist/)")
    a = parser.parse_args(argv)
    print(build(Path(a.output)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
