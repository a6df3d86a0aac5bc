// Encodes raw RGBA8 images to KTX2 (Basis Universal UASTC LDR, Zstandard) with ktx2-encoder, for
// the plugin's KTX2 test (lightbake's own KTX2 export is another task's).
// usage: node ktx2.mjs IN.rgba WIDTH HEIGHT OUT.ktx2 srgb|linear
import fs from 'node:fs';
import { encodeToKTX2 } from 'ktx2-encoder';

const [input, w, h, out, space] = process.argv.slice(2);
const data = new Uint8Array(fs.readFileSync(input));
const ktx2 = await encodeToKTX2(data, {
  isUASTC: true, needSupercompression: true, generateMipmap: true, isKTX2File: true,
  isSetKTX2SRGBTransferFunc: space === 'srgb', isPerceptual: space === 'srgb',
  imageDecoder: async () => ({ width: +w, height: +h, data }),
});
fs.writeFileSync(out, ktx2);
