"""Fuzz the loader (and optionally the whole bake) with atheris for a bounded time (issue 6.6).

Not a test: CI does not run it (pytest collects only test_*.py). Run it by hand:

    python tests/fuzz.py --format glb --seconds 600 --out /tmp/fuzz-glb
    python tests/fuzz.py --format obj --seconds 300 --out /tmp/fuzz-obj
    python tests/fuzz.py --format glb --target bake --seconds 600 --out /tmp/fuzz-bake

Coverage-guided (atheris instruments baker and pygltflib), with a structure-aware mutator: for
GLB, half the mutations edit the JSON chunk (a value replaced by an awkward one, a key dropped,
an array element duplicated) or the binary chunk (a 4-byte slot set to NaN, infinity, a huge or
a negative number) and re-frame the chunks so the header is right and the input reaches the
code past it; the rest are libFuzzer's byte mutations. OBJ inputs get line-level edits.

An input is counted as clean when it loads (or bakes), or is refused with a BakeError, the
baker's clean error. Anything else is a crash: its input is saved in --out with the traceback,
one file per distinct (exception type, raising line). At the end it prints one JSON line:
inputs tried, loaded, refused, crashed, distinct crashes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import struct
import sys
import tempfile
import time
import traceback
from pathlib import Path

import atheris

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

with atheris.instrument_imports(include=["lightbake", "pygltflib"]):
    import pygltflib  # noqa: F401

    from lightbake.core.errors import BakeError
    from lightbake.core.settings import Settings
    from lightbake.io import load
    from lightbake.run import bake as bake_mod

AWKWARD = [0, -1, 1, 2, 3, 4, 5, 255, 256, 65535, 2 ** 31, 2 ** 31 - 1, 2 ** 32, -2 ** 31, 2 ** 53, 10 ** 30,
           0.5, -0.0, 1e-30, 1e30, 1e308, -1e308, "", "x", "data:,", "../x.bin", "/etc/passwd", None, True,
           False, [], {}, [0], [0, 0], [1e30, 0, 0], {"x": 1}]
FLOATS = [float("nan"), float("inf"), -float("inf"), 3.4e38, -3.4e38, 1e-45, 0.0, -0.0, 1e20, 1.0]
INTS = [0xFFFFFFFF, 0x7FFFFFFF, 0x80000000, 65535, 65536, 1 << 24]


def glb_split(data: bytes):
    """(json dict, bin bytes) of a GLB, or None when it does not parse that far."""
    if len(data) < 20 or data[:4] != b"glTF":
        return None
    n, kind = struct.unpack_from("<II", data, 12)
    if kind != 0x4E4F534A or 20 + n > len(data):
        return None
    try:
        js = json.loads(data[20:20 + n])
    except ValueError:
        return None
    rest = data[20 + n + ((-n) % 4):]
    binc = b""
    if len(rest) >= 8:
        m, _ = struct.unpack_from("<II", rest, 0)
        binc = rest[8:8 + m]
    return js, binc


def glb_join(js, binc: bytes) -> bytes:
    j = json.dumps(js, separators=(",", ":")).encode()
    j += b" " * ((-len(j)) % 4)
    b = binc + b"\0" * ((-len(binc)) % 4)
    chunks = struct.pack("<II", len(j), 0x4E4F534A) + j
    if b:
        chunks += struct.pack("<II", len(b), 0x004E4942) + b
    return b"glTF" + struct.pack("<II", 2, 12 + len(chunks)) + chunks


def _slots(obj, path=()):
    """Every (container, key) in a JSON tree."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield obj, k
            yield from _slots(v, path + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield obj, i
            yield from _slots(v, path + (i,))


def mutate_json(js, rng: random.Random):
    slots = list(_slots(js))
    if not slots:
        return js
    container, key = rng.choice(slots)
    op = rng.random()
    if op < 0.6:
        container[key] = json.loads(json.dumps(rng.choice(AWKWARD)))
    elif op < 0.75 and isinstance(container, dict):
        del container[key]
    elif op < 0.9 and isinstance(container, list):
        container.insert(key, json.loads(json.dumps(container[key])))
    else:
        v = container[key]
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            container[key] = v + rng.choice([-1, 1, 4, -4, 1 << 16])
        else:
            container[key] = rng.choice(AWKWARD)
    return js


def mutate_bin(binc: bytes, rng: random.Random) -> bytes:
    if len(binc) < 4:
        return binc
    b = bytearray(binc)
    for _ in range(rng.randint(1, 4)):
        at = rng.randrange(0, len(b) - 3) & ~3
        if rng.random() < 0.7:
            struct.pack_into("<f", b, at, rng.choice(FLOATS))
        else:
            struct.pack_into("<I", b, at, rng.choice(INTS))
    return bytes(b)


def mutate_obj(data: bytes, rng: random.Random) -> bytes:
    lines = data.decode("utf-8", "replace").splitlines()
    if not lines:
        return b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    i = rng.randrange(len(lines))
    tokens = lines[i].split()
    op = rng.random()
    if op < 0.5 and len(tokens) > 1:
        j = rng.randrange(1, len(tokens))
        tokens[j] = rng.choice(["nan", "inf", "-1", "0", "1e999", "x", "1/", "//", "-99", "2147483648",
                                "1/2/3/4", "../x.mtl", "/etc/passwd", "1.#IND", ""])
        lines[i] = " ".join(tokens)
    elif op < 0.7:
        del lines[i]
    elif op < 0.9:
        lines.insert(i, lines[rng.randrange(len(lines))])
    else:
        lines.insert(i, rng.choice(["f 1 2", "f -1 -2 -3", "mtllib ../../a.mtl", "v 1 2", "vt", "usemtl",
                                    "f 1/1/1 2/2/2 3/3/3", "o \0", "l 1 2", "\\"]))
    return ("\n".join(lines) + "\n").encode()


class Campaign:
    def __init__(self, args):
        self.args = args
        self.out = Path(args.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.work = Path(tempfile.mkdtemp(prefix="lightbake-fuzz-"))
        self.ext = {"glb": ".glb", "gltf": ".gltf", "obj": ".obj"}[args.format]
        self.start = time.monotonic()
        self.counts = {"inputs": 0, "loaded": 0, "refused": 0, "crashed": 0}
        self.signatures: dict[str, str] = {}
        self.settings = Settings(quality="draft", resolution=16, denoise=False, threads=1, max_memory=8 << 30) \
            if args.target == "bake" else None

    def done(self):
        summary = dict(self.counts, distinct_crashes=len(self.signatures), seconds=round(time.monotonic() - self.start),
                       format=self.args.format, target=self.args.target,
                       crashes=sorted(self.signatures.values()))
        print(json.dumps(summary), flush=True)
        (self.out / "summary.json").write_text(json.dumps(summary, indent=1))
        os._exit(0)

    def one(self, data: bytes):
        if time.monotonic() - self.start > self.args.seconds:
            self.done()
        self.counts["inputs"] += 1
        path = self.work / ("input" + self.ext)
        path.write_bytes(data)
        try:
            if self.settings is None:
                load.load(path)
            else:
                bake_mod.bake(path, self.work / "out" / "x.glb", self.settings)
            self.counts["loaded"] += 1
        except BakeError:
            self.counts["refused"] += 1
        except Exception as e:  # a crash: anything but the clean error
            self.counts["crashed"] += 1
            tb = traceback.extract_tb(e.__traceback__)
            ours = [f for f in tb if "/baker/" in f.filename] or tb
            where = f"{Path(ours[-1].filename).name}:{ours[-1].lineno}"
            sig = f"{type(e).__name__} at {where}"
            if sig not in self.signatures:
                name = "crash-" + hashlib.sha1(data).hexdigest()[:12]
                self.signatures[sig] = f"{sig} ({name}{self.ext})"
                (self.out / (name + self.ext)).write_bytes(data)
                (self.out / (name + ".txt")).write_text("".join(traceback.format_exception(e)))
                print(f"new crash: {sig}: {e}", file=sys.stderr, flush=True)
        if self.counts["inputs"] % 2000 == 0:
            print(json.dumps(self.counts), file=sys.stderr, flush=True)

    def mutate(self, data: bytes, max_size: int, seed: int) -> bytes:
        rng = random.Random(seed)
        if rng.random() < 0.5:
            if self.args.format == "glb":
                parts = glb_split(data)
                if parts is not None:
                    js, binc = parts
                    if rng.random() < 0.75:
                        js = mutate_json(js, rng)
                    else:
                        binc = mutate_bin(binc, rng)
                    out = glb_join(js, binc)
                    if len(out) <= max_size:
                        return out
            elif self.args.format == "obj":
                out = mutate_obj(data, rng)
                if len(out) <= max_size:
                    return out
            elif self.args.format == "gltf":
                try:
                    out = json.dumps(mutate_json(json.loads(data), rng)).encode()
                    if len(out) <= max_size:
                        return out
                except ValueError:
                    pass
        return atheris.Mutate(data, max_size)


def seeds(fmt: str, folder: Path) -> None:
    """Valid small inputs of the format to start from."""
    import base64

    from lightbake.fixtures import analytic
    folder.mkdir(parents=True, exist_ok=True)
    made = [analytic.two_squares(folder / "squares.glb", "parallel"), ROOT / "fixtures" / "cornell_box.glb"]
    if fmt == "glb":
        # And the compressed files, so that the Draco and meshopt decoders are fuzzed too.
        compressed = [ROOT / "fixtures" / "gltfpack" / "cornell.glb", ROOT / "fixtures" / "gltf_transform" / "cornell_draco.glb"]
        for p in made + compressed:
            (folder / ("seed-" + p.parent.name + "-" + p.name)).write_bytes(p.read_bytes())
    elif fmt == "gltf":
        doc = pygltflib.GLTF2().load(str(made[0]))
        blob = doc.binary_blob()
        j = json.loads(doc.to_json())
        j["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
        (folder / "seed.gltf").write_text(json.dumps(j))
    else:
        (folder / "seed.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\n"
                                         "o quad\nf 1/1/1 2/2/1 3/3/1\nf 1/1 3/3 4\nf -4 -3 -2\n")
    for p in made:
        if p.parent == folder:
            p.unlink()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--format", choices=("glb", "gltf", "obj"), default="glb")
    ap.add_argument("--target", choices=("load", "bake"), default="load")
    ap.add_argument("--seconds", type=float, default=300)
    ap.add_argument("--out", default="fuzz-out")
    ap.add_argument("--max-len", type=int, default=1 << 16)
    args, rest = ap.parse_known_args()
    campaign = Campaign(args)
    corpus = Path(args.out) / "corpus"
    seeds(args.format, corpus)
    import logging
    logging.disable(logging.CRITICAL)
    atheris.Setup([sys.argv[0], f"-max_len={args.max_len}", "-rss_limit_mb=8192", "-timeout=60",
                   str(corpus), *rest], campaign.one, custom_mutator=campaign.mutate)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
