// Screenshots of lightbake outputs drawn by Babylon.js with lightbake-babylon, in one headless Chromium.
// usage: node render.mjs JOBS.json [CHROMIUM]
//   JOBS.json: {"root": folder served as /files/, "jobs": [{"file": path under root, "out": PNG,
//   "w", "h", "query": more page.html parameters}]}; writes each PNG and OUT.json (the page's info).
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { renderJobs } from '../../../tests/browser/serve.mjs';

const here = path.dirname(fileURLToPath(import.meta.url));
const plugin = path.dirname(here);
const [jobsFile, exe = '/usr/bin/chromium'] = process.argv.slice(2);
const mounts = [['/babylon/', path.join(plugin, 'node_modules', 'babylonjs')], ['/fflate/', path.join(plugin, 'node_modules', 'fflate')],
  ['/loaders/', path.join(plugin, 'node_modules', 'babylonjs-loaders')], ['/plugin/', plugin]];
process.exit(await renderJobs(chromium, { jobsFile, exe, here, mounts }));
