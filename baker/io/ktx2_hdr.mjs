// lightbake's UASTC HDR 4x4 KTX2 encoder and decoder (io/ktx2.py runs it; Node.js 20).
// stdin: {"command": "encode" | "decode", "encoder": the ktx2-encoder package folder, "jobs": [...]}
//   encode: jobs [{exr, tmp}]: each EXR (linear RGB) as UASTC HDR 4x4 with Zstandard, one level,
//           written to tmp (the caller renames it into place).
//   decode: jobs [{ktx2, out}]: each KTX2 transcoded to RGBA half floats (raw, top row first) in out.
// stdout, on a line after MARK: {"sizes": [[width, height], ...]}. One process for every atlas: WebAssembly start-up is ~2 s.
import { readFileSync, writeFileSync } from "node:fs";
import { join } from "node:path";
import { pathToFileURL } from "node:url";

const MARK = "lightbake-ktx2-result ";  // Basis may print its own lines on stdout
const job = JSON.parse(readFileSync(0, "utf8"));
const sizes = [];
if (job.command === "encode") {
  const { encodeToKTX2 } = await import(pathToFileURL(join(job.encoder, "dist", "node", "index.js")).href);
  for (const j of job.jobs) {
    const ktx2 = await encodeToKTX2(new Uint8Array(readFileSync(j.exr)), {
      isHDR: true, imageType: "exr", isUASTC: true, needSupercompression: true, generateMipmap: false,
      isSetKTX2SRGBTransferFunc: false, isPerceptual: false, isYFlip: false,
    });
    writeFileSync(j.tmp, ktx2);
    sizes.push([0, 0]);
  }
} else if (job.command === "decode") {
  const BASIS = (await import(pathToFileURL(join(job.encoder, "dist", "basis", "basis_encoder.js")).href)).default;
  const basis = await BASIS();
  basis.initializeBasis();
  const half = basis.transcoder_texture_format.cTFRGBA_HALF.value;
  for (const j of job.jobs) {
    const file = new basis.KTX2File(new Uint8Array(readFileSync(j.ktx2)));
    try {
      if (!file.isValid() || !file.startTranscoding()) throw new Error(`${j.ktx2}: not a KTX2 file Basis can transcode`);
      const n = file.getImageTranscodedSizeInBytes(0, 0, 0, half);
      const dst = new Uint8Array(n);
      if (!file.transcodeImage(dst, 0, 0, 0, half, 0, -1, -1)) throw new Error(`${j.ktx2}: transcoding failed`);
      writeFileSync(j.out, dst);
      sizes.push([file.getWidth(), file.getHeight()]);
    } finally {
      file.close();
      file.delete();
    }
  }
} else {
  throw new Error(`unknown command ${job.command}`);
}
process.stdout.write(`\n${MARK}${JSON.stringify({ sizes })}\n`);
