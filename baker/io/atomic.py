"""Files written atomically: a temporary name in the same folder, renamed into place, so that a
failed or interrupted write leaves no broken file."""

from __future__ import annotations

import os
from pathlib import Path


def write_bytes(data: bytes, path: str | os.PathLike) -> None:
    """Bytes at path (the shadowmask PNGs, write_json)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_json(data: dict, path: str | os.PathLike, indent: int | None = None) -> None:
    """JSON at path; compact without indent. The probes' file, and run.report's report."""
    import json
    text = json.dumps(data, indent=indent) if indent is not None else json.dumps(data, separators=(",", ":"))
    write_bytes((text + "\n").encode(), path)  # json.dumps writes ASCII: the bytes write_text wrote
