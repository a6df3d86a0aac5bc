// Screenshot of a GLB rendered by three.js in headless Chromium.
// usage: node render.mjs SCENE.glb OUT.png WIDTH HEIGHT [CHROMIUM] [QUERY]  (QUERY: more of index.html's parameters)
import http from 'node:http';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = path.dirname(fileURLToPath(import.meta.url));
const [glb, out, w, h, exe = '/usr/bin/chromium', query = ''] = process.argv.slice(2);
const types = { '.html': 'text/html', '.js': 'text/javascript', '.glb': 'model/gltf-binary' };
const server = http.createServer((req, res) => {
  const url = new URL(req.url, 'http://localhost');
  let file = null;
  if (url.pathname === '/' || url.pathname === '/index.html') file = path.join(here, 'index.html');
  else if (url.pathname === '/scene.glb') file = glb;
  else if (url.pathname.startsWith('/three/')) {
    const root = path.join(here, 'node_modules', 'three');
    const f = path.normalize(path.join(root, url.pathname.slice('/three/'.length)));
    if (f.startsWith(root)) file = f;
  }
  if (!file || !fs.existsSync(file)) { res.writeHead(404); res.end(); return; }
  res.writeHead(200, { 'content-type': types[path.extname(file)] || 'application/octet-stream' });
  fs.createReadStream(file).pipe(res);
});
await new Promise((r) => server.listen(0, '127.0.0.1', r));
const port = server.address().port;
const browser = await chromium.launch({ executablePath: exe, headless: true,
  args: ['--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist', '--no-sandbox'] });
let code = 0;
try {
  const page = await browser.newPage({ viewport: { width: +w, height: +h }, deviceScaleFactor: 1 });
  const logs = [];
  page.on('console', (m) => logs.push(m.text()));
  await page.goto(`http://127.0.0.1:${port}/?w=${w}&h=${h}${query ? '&' + query : ''}`);
  await page.waitForFunction(() => window.__done, null, { timeout: 60000 });
  const done = await page.evaluate(() => window.__done);
  if (done !== 'ok') { console.error(done, logs.join('\n')); code = 1; }
  else await page.locator('canvas').screenshot({ path: out });
  if (process.env.RENDER_LOGS) console.error(logs.join('\n'));
} finally {
  await browser.close();
  server.close();
}
process.exit(code);
