// Validates glTF/GLB files with the Khronos glTF-Validator; prints one JSON report per file.
// usage: node validate.mjs FILE...   exit 0 always; the caller reads numErrors/numWarnings.
import fs from 'node:fs';
import path from 'node:path';
import validator from 'gltf-validator';

const out = [];
for (const file of process.argv.slice(2)) {
  const dir = path.dirname(file);
  const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
    uri: path.basename(file),
    maxIssues: 100,
    externalResourceFunction: (uri) =>
      new Promise((resolve, reject) => {
        try { resolve(new Uint8Array(fs.readFileSync(path.join(dir, decodeURIComponent(uri))))); }
        catch (e) { reject(e.toString()); }
      }),
  });
  out.push({ file, numErrors: report.issues.numErrors, numWarnings: report.issues.numWarnings,
             messages: report.issues.messages });
}
process.stdout.write(JSON.stringify(out) + '\n');
