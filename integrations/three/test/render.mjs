// Screenshots of lightbake outputs drawn by three.js with LightbakePlugin, in one headless Chromium.
// usage: node render.mjs JOBS.json [CHROMIUM]
//   JOBS.json: {"root": folder served as /files/, "jobs": [{"file": path under root, "out": PNG,
//   "w", "h", "query": more page.html parameters}]}; writes each PNG and OUT.json (the page's info).
import http from 'node:http';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = path.dirname(fileURLToPath(import.meta.url));
const plugin = path.dirname(here);
const [jobsFile, exe = '/usr/bin/chromium'] = process.argv.slice(2);
const { root, jobs } = JSON.parse(fs.readFileSync(jobsFile, 'utf8'));
const types = { '.html': 'text/html', '.js': 'text/javascript', '.mjs': 'text/javascript', '.wasm': 'application/wasm', '.glb': 'model/gltf-binary' };
const mounts = [['/three/', path.join(plugin, 'node_modules', 'three')], ['/plugin/', plugin], ['/files/', path.resolve(root)]];
const server = http.createServer((req, res) => {
  const url = new URL(req.url, 'http://localhost');
  let file = null;
  if (url.pathname === '/') file = path.join(here, 'page.html');
  for (const [prefix, dir] of mounts) {
    if (!url.pathname.startsWith(prefix)) continue;
    const f = path.normalize(path.join(dir, decodeURIComponent(url.pathname.slice(prefix.length))));
    if (f.startsWith(dir)) file = f;
  }
  if (!file || !fs.existsSync(file) || fs.statSync(file).isDirectory()) { res.writeHead(404); res.end(); return; }
  res.writeHead(200, { 'content-type': types[path.extname(file)] || 'application/octet-stream' });
  fs.createReadStream(file).pipe(res);
});
await new Promise((r) => server.listen(0, '127.0.0.1', r));
const port = server.address().port;
const browser = await chromium.launch({ executablePath: exe, headless: true,
  args: ['--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist', '--no-sandbox'] });
let code = 0;
try {
  for (const job of jobs) {
    const page = await browser.newPage({ viewport: { width: job.w, height: job.h }, deviceScaleFactor: 1 });
    const logs = [];
    page.on('console', (m) => logs.push(m.text()));
    page.on('pageerror', (e) => logs.push(String(e)));
    const q = `w=${job.w}&h=${job.h}&file=/files/${encodeURIComponent(job.file)}${job.query ? '&' + job.query : ''}`;
    await page.goto(`http://127.0.0.1:${port}/?${q}`);
    await page.waitForFunction(() => window.__done, null, { timeout: 120000 });
    const done = await page.evaluate(() => window.__done);
    if (done !== 'ok') { console.error(job.out, done, logs.join('\n')); code = 1; }
    else {
      await page.locator('canvas').screenshot({ path: job.out });
      fs.writeFileSync(job.out + '.json', JSON.stringify({ info: await page.evaluate(() => window.__info), logs }));
    }
    await page.close();
  }
} finally {
  await browser.close();
  server.close();
}
process.exit(code);
