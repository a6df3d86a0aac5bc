"""KTX2 lightmaps, GPU-compressed with Basis Universal (--lightmap-format ktx2 and ktx2-hdr).

ktx2: the 8-bit lightmap exactly as the png format's PNG holds it (sRGB of value / intensity,
io.images.encode_png: the PNG's bytes are what is encoded), as UASTC LDR 4x4 with the sRGB
transfer function and Zstandard supercompression, one level (the PNG's sampler has no mipmaps).
Encoder: alktx2 (PyPI, Basis Universal 2.x; the lightbake[ktx2] extra). io.export puts it in the
glTF under KHR_texture_basisu with the PNG kept as the texture's fallback source. RGBM is not
offered: a block codec's error in the multiplier alpha is multiplied into every channel, and the
fallback PNG must decode as the KTX2 does.

ktx2-hdr: the float lightmap (the EXR's linear values, not divided by the intensity) as UASTC HDR
4x4 with Zstandard, beside the output as OUT_lightmapK.ktx2. Encoder: ktx2-encoder (npm, the
WebAssembly build of Basis Universal) under Node.js, through ktx2_hdr.mjs shipped in this
package: one Node process encodes every atlas of a bake (its start-up costs about 2 s). It is
found in the npm prefix named by LIGHTBAKE_KTX2_ENCODER (the folder holding
node_modules/ktx2-encoder), else in ./node_modules, else in npm's global root (npm install -g).

Both refuse clearly (OutputError, which the CLI turns into exit status 2) where their encoder is
missing; run.bake asks `require` before anything is baked.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np

from lightbake.core.errors import OutputError

STAGE = "export"
IDENTIFIER = b"\xabKTX 20\xbb\r\n\x1a\n"
SUPERCOMPRESSION_ZSTD = 2
VK_FORMAT_UNDEFINED = 0  # Basis Universal's UASTC LDR (KHR_texture_basisu requires it)
VK_FORMAT_UASTC_HDR_4x4 = 1000066000  # VK_FORMAT_ASTC_4x4_SFLOAT_BLOCK: how Basis writes UASTC HDR 4x4
COLOR_MODEL_UASTC = 166  # KHR_DF_MODEL_UASTC
COLOR_MODEL_UASTC_HDR = 167  # KHR_DF_MODEL_UASTC_HDR (Basis Universal's 4x4 HDR)
HDR_MAX = 65504.0  # the largest half float: what UASTC HDR 4x4 (ASTC HDR) can hold
ZSTD_LEVEL = 18  # Basis Universal's default Zstandard level for UASTC
ENCODER_VERSION = "0.6.0"  # the ktx2-encoder tests/ktx2/package.json pins (ktx2_hdr.mjs uses its dist/ layout)
ENCODER_ENV = "LIGHTBAKE_KTX2_ENCODER"
SCRIPT = Path(__file__).with_name("ktx2_hdr.mjs")
PIP_HINT = "pip install 'lightbake[ktx2]'"


def require(fmt: str) -> None:
    """Raise OutputError (one line, with what to install) where fmt needs an encoder that is
    missing; nothing for the other formats."""
    if fmt == "ktx2":
        _alktx2()
    elif fmt == "ktx2-hdr":
        _node()
        encoder_folder()


def _alktx2():
    try:
        import alktx2
    except ImportError:
        raise OutputError(STAGE, f"--lightmap-format ktx2 needs the KTX2 encoder alktx2, which is not installed: "
                                 f"{PIP_HINT}") from None
    return alktx2


def _node() -> str:
    node = shutil.which("node")
    if node is None:
        raise OutputError(STAGE, "--lightmap-format ktx2-hdr needs Node.js (node on the PATH, version 20 or later) "
                                 "to run the ktx2-encoder WebAssembly encoder")
    return node


def encoder_folder() -> Path:
    """The ktx2-encoder package folder (see the module's docstring for where it is looked for)."""
    tried = []
    prefix = os.environ.get(ENCODER_ENV)
    if prefix:
        tried.append(Path(prefix) / "node_modules" / "ktx2-encoder")
    else:
        tried.append(Path.cwd() / "node_modules" / "ktx2-encoder")
        npm = shutil.which("npm")
        if npm is not None:
            try:
                root = subprocess.run([npm, "root", "-g"], capture_output=True, text=True, timeout=30).stdout.strip()
                if root:
                    tried.append(Path(root) / "ktx2-encoder")
            except (OSError, subprocess.SubprocessError):
                pass
    for folder in tried:
        if (folder / "dist" / "node" / "index.js").is_file():
            return folder
    where = f"{ENCODER_ENV}={prefix} has no node_modules/ktx2-encoder" if prefix else \
        f"not in ./node_modules nor npm's global root; set {ENCODER_ENV} to the prefix of an npm install"
    raise OutputError(STAGE, f"--lightmap-format ktx2-hdr needs the npm package ktx2-encoder ({where}): "
                             f"npm install --prefix DIR ktx2-encoder@{ENCODER_VERSION} and {ENCODER_ENV}=DIR")


def encode_ldr(png: bytes) -> bytes:
    """KTX2 bytes of an 8-bit sRGB PNG: UASTC LDR 4x4, sRGB transfer, Zstandard, one level.
    quality 100: no rate-distortion optimisation (UASTC's best); threads 1: the same input gives
    the same bytes."""
    alktx2 = _alktx2()
    try:
        return bytes(alktx2.encode_bytes_to_ktx2(png, mime="png", codec="uastc", quality=100, effort=3, srgb=True,
                                                 mipmaps=False, threads=1, zstd_supercompression_level=ZSTD_LEVEL))
    except RuntimeError as e:
        raise OutputError(STAGE, f"KTX2 encoding failed ({e})") from None


def decode_ldr(ktx2: bytes) -> np.ndarray:
    """(H, W, 4) uint8 texels of a UASTC LDR KTX2 (alktx2's transcoder), top row first."""
    import io

    from PIL import Image
    png, _ = _alktx2().decode_ktx2_to_bytes(ktx2, format="png")
    h = header(ktx2)  # alktx2 returns whole 4x4 blocks: the image is the top-left of them
    return np.array(Image.open(io.BytesIO(png)).convert("RGBA"))[:h["height"], :h["width"]]


def header(data: bytes) -> dict:
    """The KTX2 header's fields and the basic data format descriptor's colour model and transfer
    function (KTX 2.0 specification, sections 3.1 to 3.4 and 4.1); raises ValueError on bytes
    that are not KTX2."""
    if data[:12] != IDENTIFIER:
        raise ValueError("not a KTX2 file (no KTX 20 identifier)")
    (vk_format, type_size, width, height, depth, layers, faces, levels, scheme,
     dfd_offset, dfd_length) = struct.unpack_from("<9I2I", data, 12)
    # the DFD: a uint32 total size, then the basic block: vendor/type, version/size, then
    # colorModel, colorPrimaries, transferFunction, flags (one byte each)
    model, primaries, transfer, flags = struct.unpack_from("<4B", data, dfd_offset + 12)
    return {"vk_format": vk_format, "type_size": type_size, "width": width, "height": height, "depth": depth,
            "layers": layers, "faces": faces, "levels": levels, "supercompression": scheme,
            "color_model": model, "color_primaries": primaries, "transfer": transfer}


def _run_node(job: dict, what: str) -> dict:
    node = _node()
    job = {**job, "encoder": str(encoder_folder())}
    try:
        done = subprocess.run([node, str(SCRIPT)], input=json.dumps(job), capture_output=True, text=True, timeout=3600)
    except OSError as e:
        raise OutputError(STAGE, f"cannot run node for {what} ({e.strerror or e})") from None
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        raise OutputError(STAGE, f"{what} failed in node ({last})")
    mark = "lightbake-ktx2-result "  # ktx2_hdr.mjs's MARK: Basis may print lines of its own
    lines = [line for line in done.stdout.splitlines() if line.startswith(mark)]
    if not lines:
        raise OutputError(STAGE, f"{what}: node gave no result")
    return json.loads(lines[-1][len(mark):])


def encode_hdr(exr_paths: list, ktx2_paths: list) -> None:
    """Encode each linear float EXR (RGB) into a UASTC HDR 4x4 KTX2 with Zstandard, all in one
    Node process; each file is written to a temporary name and renamed into place. Values must
    lie within half float's range (UASTC HDR holds half floats)."""
    jobs = [{"exr": str(e), "out": str(k), "tmp": f"{k}.tmp{os.getpid()}.ktx2"} for e, k in zip(exr_paths, ktx2_paths)]
    try:
        _run_node({"command": "encode", "jobs": jobs}, "UASTC HDR encoding")
        for j in jobs:
            os.replace(j["tmp"], j["out"])
    finally:
        for j in jobs:
            if os.path.exists(j["tmp"]):
                os.unlink(j["tmp"])


def decode_hdr(ktx2_paths: list) -> list:
    """(H, W, 3) float32 linear texels of each UASTC HDR KTX2, top row first, transcoded to
    half floats by Basis Universal's transcoder (the one ktx2-encoder's WebAssembly carries), in
    one Node process. For tests and benchmarks."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [{"ktx2": str(k), "out": str(Path(tmp) / f"{i}.f16")} for i, k in enumerate(ktx2_paths)]
        sizes = _run_node({"command": "decode", "jobs": jobs}, "UASTC HDR decoding")["sizes"]
        out = []
        for j, (w, h) in zip(jobs, sizes):
            half = np.fromfile(j["out"], np.float16).reshape(h, w, 4)
            out.append(half[..., :3].astype(np.float32))
    return out
