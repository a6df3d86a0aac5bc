// three.js (tests/threejs's pinned copy) reads a lightbake --lightmap-format ktx2 file: screenshot of
// its MOZ_lightmap texture as KTX2Loader decoded it, and what three.js made of it on stdout (JSON).
// usage: node three_ktx2.mjs SCENE.glb OUT.png [CHROMIUM]
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { createRequire } from 'node:module';
import { launch, load, serve, under } from '../browser/serve.mjs';

const here = path.dirname(fileURLToPath(import.meta.url));
const threejs = path.join(here, '..', 'threejs', 'node_modules');
const { chromium } = createRequire(path.join(threejs, 'x.js'))('playwright-core');
const [glb, out, exe = '/usr/bin/chromium'] = process.argv.slice(2);
const { server, origin } = await serve((pathname) => {
  if (pathname === '/') return path.join(here, 'three_ktx2.html');
  if (pathname === '/scene.glb') return glb;
  return under(pathname, '/three/', path.join(threejs, 'three'));
});
const browser = await launch(chromium, exe);
let code = 0;
try {
  const { page, logs, done } = await load(browser, `${origin}/`, { timeout: 60000 });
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
