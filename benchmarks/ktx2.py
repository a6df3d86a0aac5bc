"""KTX2 lightmaps: size against the PNG and the EXR, error against them, and encoding time.

    python benchmarks/ktx2.py [--resolutions 128,256] [--quality medium] [--repeat 3] [--rdo 0.5,1,2]

Bakes the Cornell box at each resolution with --lightmap-format ktx2 (atlases grown to multiples
of 4 texels; the PNG and the KTX2 (alktx2: UASTC LDR 4x4, Zstandard, from the PNG's bytes) are
taken from the glTF), encodes each atlas's EXR as ktx2-hdr does (ktx2-encoder under Node: UASTC
HDR 4x4, Zstandard), and decodes both back (alktx2's transcoder; Basis Universal's transcoder from
the WebAssembly build, to half floats). Prints per atlas:
- bytes of the PNG (8-bit sRGB RGB), the LDR KTX2, the EXR (float32, zip) and the HDR KTX2;
- LDR: the decoded KTX2 against the PNG, and both against the exact sRGB encoding of the EXR
  (value / intensity, unrounded), in 8-bit levels (RMS, 99th percentile) over every texel;
- HDR: the decoded KTX2 against the EXR, per texel relative to its largest channel (mean, 95th
  percentile), and in 8-bit levels of the same sRGB encoding (RMS), to set beside the LDR figures;
- encoding seconds, medians of --repeat runs: alktx2 per atlas in this process; ktx2-encoder one
  Node process per atlas (its WebAssembly start-up, about 2 s, included).
--rdo: per atlas, the LDR KTX2's bytes and error against the PNG with alktx2's UASTC
rate-distortion optimisation at each lambda (lightbake uses none).
The HDR encoder is looked for as lightbake's is (LIGHTBAKE_KTX2_ENCODER), defaulting here to
tests/ktx2 (npm ci --prefix tests/ktx2).
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _srgb8(x):
    x = np.clip(x, 0.0, 1.0)
    return 255.0 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def main(argv=None) -> int:
    import pygltflib as gl
    from PIL import Image

    from lightbake import fixtures
    from lightbake.core.settings import Settings
    from lightbake.io import ktx2
    from lightbake.io.images import read_exr
    from lightbake.run.bake import bake

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolutions", default="128,256")
    ap.add_argument("--quality", default="medium")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rdo", default="", help="UASTC RDO lambdas to try on each atlas, e.g. 0.5,1,2")
    args = ap.parse_args(argv)
    os.environ.setdefault(ktx2.ENCODER_ENV, str(ROOT / "tests" / "ktx2"))
    print(f"Cornell box, quality {args.quality}; sizes in bytes; LDR levels of 8-bit sRGB of value / intensity")
    print(f"{'atlas':>9s} {'PNG':>7s} {'KTX2':>7s} {'EXR':>8s} {'KTX2 HDR':>8s} | {'LDR vs PNG':>11s} {'PNG vs EXR':>11s} "
          f"{'LDR vs EXR':>11s} | {'HDR rel mean/p95':>16s} {'HDR vs EXR':>10s} | {'enc LDR s':>9s} {'enc HDR s':>9s}")
    with tempfile.TemporaryDirectory() as tmp:
        for res in (int(v) for v in args.resolutions.split(",")):
            out = Path(tmp) / f"c{res}.glb"
            result = bake(fixtures.CORNELL_BOX, out, Settings(quality=args.quality, resolution=res,
                                                              lightmap_format="ktx2"))
            doc = gl.GLTF2().load(str(out))
            blob = doc.binary_blob()
            for k in range(result.atlas.count):
                def image(name):
                    view = doc.bufferViews[doc.images[[i.name for i in doc.images].index(name)].bufferView]
                    return blob[view.byteOffset or 0:(view.byteOffset or 0) + view.byteLength]
                png, written = image(f"lightmap{k}"), image(f"lightmap{k}_ktx2")
                exr_path = out.with_name(f"{out.stem}_lightmap{k}.exr")
                exr = read_exr(str(exr_path))
                exact = _srgb8(exr / result.lightmaps.intensity)
                times = []
                for _ in range(args.repeat):
                    t = time.perf_counter()
                    ldr = ktx2.encode_ldr(png)
                    times.append(time.perf_counter() - t)
                assert ldr == written  # what the bake embedded
                enc_ldr = float(np.median(times))
                hdr_path = Path(tmp) / f"c{res}_{k}.ktx2"
                times = []
                for _ in range(args.repeat):
                    t = time.perf_counter()
                    ktx2.encode_hdr([exr_path], [hdr_path])
                    times.append(time.perf_counter() - t)
                enc_hdr = float(np.median(times))
                png_px = np.array(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.float64)
                ldr_px = ktx2.decode_ldr(ldr)[..., :3].astype(np.float64)
                hdr_px = ktx2.decode_hdr([hdr_path])[0].astype(np.float64)

                def levels(a, b):
                    d = np.abs(a - b)
                    return f"{np.sqrt((d ** 2).mean()):5.2f}/{np.percentile(d, 99):4.1f}"
                rel = np.abs(hdr_px - exr) / np.maximum(exr.max(2, keepdims=True), 1e-3 * exr.max())
                hdr_levels = np.sqrt(((_srgb8(hdr_px / result.lightmaps.intensity) - exact) ** 2).mean())
                w, h = (int(v) for v in result.atlas.sizes[k])
                print(f"{f'{w}x{h}':>9s} {len(png):7d} {len(ldr):7d} {exr_path.stat().st_size:8d} "
                      f"{hdr_path.stat().st_size:8d} | {levels(ldr_px, png_px):>11s} {levels(png_px, exact):>11s} "
                      f"{levels(ldr_px, exact):>11s} | {f'{rel.mean():.4f}/{np.percentile(rel, 95):.4f}':>16s} "
                      f"{hdr_levels:10.2f} | {enc_ldr:9.3f} {enc_hdr:9.2f}")
                for lam in (float(v) for v in args.rdo.split(",") if v):
                    import alktx2
                    data = bytes(alktx2.encode_bytes_to_ktx2(png, mime="png", codec="uastc", quality=100, effort=3,
                                                             srgb=True, threads=1, zstd_supercompression_level=ktx2.ZSTD_LEVEL,
                                                             uastc_rdo_lambda=lam))
                    print(f"{'':9s} RDO lambda {lam:g}: {len(data)} bytes ({len(data) / len(png):.2f} of the PNG), "
                          f"against the PNG {levels(ktx2.decode_ldr(data)[..., :3].astype(np.float64), png_px)}")
    print("levels: RMS/p99")
    return 0


if __name__ == "__main__":
    sys.exit(main())
