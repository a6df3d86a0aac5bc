// Screenshots of lightbake outputs drawn by three.js with LightbakePlugin, in one headless Chromium.
// usage: node render.mjs JOBS.json [CHROMIUM]
//   JOBS.json: {"root": folder served as /files/, "jobs": [{"file": path under root, "out": PNG,
//   "w", "h", "query": more page.html parameters}]}; writes each PNG and OUT.json (the page's info).
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { launch, load, serve, under } from '../../../tests/browser/serve.mjs';

const here = path.dirname(fileURLToPath(import.meta.url));
const plugin = path.dirname(here);
const [jobsFile, exe = '/usr/bin/chromium'] = process.argv.slice(2);
const { root, jobs } = JSON.parse(fs.readFileSync(jobsFile, 'utf8'));
const mounts = [['/three/', path.join(plugin, 'node_modules', 'three')], ['/plugin/', plugin], ['/files/', path.resolve(root)]];
const { server, origin } = await serve((pathname) => {
  let file = null;
  if (pathname === '/') file = path.join(here, 'page.html');
  for (const [prefix, dir] of mounts) file = under(pathname, prefix, dir) ?? file;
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
process.exit(code);
