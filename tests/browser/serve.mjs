// The static server and headless Chromium shared by the browser test scripts
// (integrations/*/test/render.mjs, tests/threejs/render.mjs, tests/ktx2/three_ktx2.mjs).
// Not part of any npm package (their "files" lists ship index.js and README.md only).
import http from 'node:http';
import fs from 'node:fs';
import path from 'node:path';

const types = { '.html': 'text/html', '.js': 'text/javascript', '.mjs': 'text/javascript', '.wasm': 'application/wasm', '.glb': 'model/gltf-binary' };

// The file under dir that url path pathname names below prefix, or null (outside dir or another prefix).
export function under(pathname, prefix, dir) {
  if (!pathname.startsWith(prefix)) return null;
  const f = path.normalize(path.join(dir, decodeURIComponent(pathname.slice(prefix.length))));
  return f.startsWith(dir) ? f : null;
}

// Serve on 127.0.0.1 (a free port) the file route(pathname) names (404 for null, missing or a folder).
export async function serve(route) {
  const server = http.createServer((req, res) => {
    const file = route(new URL(req.url, 'http://localhost').pathname);
    if (!file || !fs.existsSync(file) || fs.statSync(file).isDirectory()) { res.writeHead(404); res.end(); return; }
    res.writeHead(200, { 'content-type': types[path.extname(file)] || 'application/octet-stream' });
    fs.createReadStream(file).pipe(res);
  });
  await new Promise((r) => server.listen(0, '127.0.0.1', r));
  return { server, origin: `http://127.0.0.1:${server.address().port}` };
}

// Headless Chromium at exe drawing WebGL with SwiftShader (chromium: playwright-core's, as the caller resolves it).
export function launch(chromium, exe) {
  return chromium.launch({ executablePath: exe, headless: true,
    args: ['--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist', '--no-sandbox'] });
}

// Open url in a new page and wait for the page's window.__done; { page, logs (console, and page errors
// if pageErrors), done (window.__done: 'ok' or what went wrong) }.
export async function load(browser, url, { viewport, timeout, pageErrors = false }) {
  const page = await browser.newPage({ ...(viewport ? { viewport } : {}), deviceScaleFactor: 1 });
  const logs = [];
  page.on('console', (m) => logs.push(m.text()));
  if (pageErrors) page.on('pageerror', (e) => logs.push(String(e)));
  await page.goto(url);
  await page.waitForFunction(() => window.__done, null, { timeout });
  return { page, logs, done: await page.evaluate(() => window.__done) };
}

// integrations/*/test/render.mjs: JOBS.json {"root": folder served as /files/, "jobs": [{"file": path
// under root, "out": PNG, "w", "h", "query": more page.html parameters}]} drawn by here/page.html with
// mounts ([url prefix, folder]) and /files/ served; writes each PNG and OUT.json (the page's info and
// logs); the exit status (1 if a page failed).
export async function renderJobs(chromium, { jobsFile, exe, here, mounts }) {
  const { root, jobs } = JSON.parse(fs.readFileSync(jobsFile, 'utf8'));
  const served = [...mounts, ['/files/', path.resolve(root)]];
  const { server, origin } = await serve((pathname) => {
    let file = null;
    if (pathname === '/') file = path.join(here, 'page.html');
    for (const [prefix, dir] of served) file = under(pathname, prefix, dir) ?? file;
    return file;
  });
  const browser = await launch(chromium, exe);
  let code = 0;
  try {
    for (const job of jobs) {
      const q = `w=${job.w}&h=${job.h}&file=/files/${encodeURIComponent(job.file)}${job.query ? '&' + job.query : ''}`;
      const { page, logs, done } = await load(browser, `${origin}/?${q}`,
        { viewport: { width: job.w, height: job.h }, timeout: 120000, pageErrors: true });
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
  return code;
}
