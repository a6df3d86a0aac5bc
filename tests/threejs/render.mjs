// Screenshot of a GLB rendered by three.js in headless Chromium.
// usage: node render.mjs SCENE.glb OUT.png WIDTH HEIGHT [CHROMIUM] [QUERY]  (QUERY: more of index.html's parameters)
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { launch, load, serve, under } from '../browser/serve.mjs';

const here = path.dirname(fileURLToPath(import.meta.url));
const [glb, out, w, h, exe = '/usr/bin/chromium', query = ''] = process.argv.slice(2);
const { server, origin } = await serve((pathname) => {
  if (pathname === '/' || pathname === '/index.html') return path.join(here, 'index.html');
  if (pathname === '/scene.glb') return glb;
  return under(pathname, '/three/', path.join(here, 'node_modules', 'three'));
});
const browser = await launch(chromium, exe);
let code = 0;
try {
  const { page, logs, done } = await load(browser, `${origin}/?w=${w}&h=${h}${query ? '&' + query : ''}`,
    { viewport: { width: +w, height: +h }, timeout: 60000 });
  if (done !== 'ok') { console.error(done, logs.join('\n')); code = 1; }
  else await page.locator('canvas').screenshot({ path: out });
  if (process.env.RENDER_LOGS) console.error(logs.join('\n'));
} finally {
  await browser.close();
  server.close();
}
process.exit(code);
