// three.js (tests/threejs's pinned copy) reads a lightbake --lightmap-format ktx2 file: screenshot of
// its MOZ_lightmap texture as KTX2Loader decoded it, and what three.js made of it on stdout (JSON).
// usage: node three_ktx2.mjs SCENE.glb OUT.png [CHROMIUM]
import http from 'node:http';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { createRequire } from 'node:module';

const here = path.dirname(fileURLToPath(import.meta.url));
const threejs = path.join(here, '..', 'threejs', 'node_modules');
const { chromium } = createRequire(path.join(threejs, 'x.js'))('playwright-core');
const [glb, out, exe = '/usr/bin/chromium'] = process.argv.slice(2);
const types = { '.html': 'text/html', '.js': 'text/javascript', '.wasm': 'application/wasm' };
const server = http.createServer((req, res) => {
  const url = new URL(req.url, 'http://localhost');
  let file = null;
  if (url.pathname === '/') file = path.join(here, 'three_ktx2.html');
  else if (url.pathname === '/scene.glb') file = glb;
  else if (url.pathname.startsWith('/three/')) {
    const root = path.join(threejs, 'three');
    const f = path.normalize(path.join(root, url.pathname.slice('/three/'.length)));
    if (f.startsWith(root)) file = f;
  }
  if (!file || !fs.existsSync(file)) { res.writeHead(404); res.end(); return; }
  res.writeHead(200, { 'content-type': types[path.extname(file)] || 'application/octet-stream' });
  fs.createReadStream(file).pipe(res);
});
await new Promise((r) => server.listen(0, '127.0.0.1', r));
const browser = await chromium.launch({ executablePath: exe, headless: true,
  args: ['--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist', '--no-sandbox'] });
let code = 0;
try {
  const page = await browser.newPage({ deviceScaleFactor: 1 });
  const logs = [];
  page.on('console', (m) => logs.push(m.text()));
  await page.goto(`http://127.0.0.1:${server.address().port}/`);
  await page.waitForFunction(() => window.__done, null, { timeout: 60000 });
  const done = await page.evaluate(() => window.__done);
  if (done !== 'ok') { console.error(done, logs.join('\n')); code = 1; }
  else {
    const info = await page.evaluate(() => window.__info);
    await page.setViewportSize({ width: info.width, height: info.height });
    await page.locator('canvas').screenshot({ path: out });
    process.stdout.write(JSON.stringify(info) + '\n');
  }
} finally {
  await browser.close();
  server.close();
}
process.exit(code);
