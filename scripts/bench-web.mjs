// Browser figures for BENCHMARKS.md: load the built page in headless Chromium, time the first
// plot, and run the wasm Simulator's own bench (environment, optimum, SAC rollout).
// Run: bash scripts/build-web.sh && node scripts/bench-web.mjs   (needs tests/e2e's npm packages)
import fs from 'node:fs';
import path from 'node:path';
import zlib from 'node:zlib';
import { fileURLToPath } from 'node:url';
import { createRequire } from 'node:module';

const repo = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '..');
const require = createRequire(path.join(repo, 'tests/e2e/package.json'));
const { chromium } = require('playwright-core');
const { serve, CHROMIUM_ARGS } = await import(path.join(repo, 'tests/e2e/serve.mjs'));

const wasm = fs.readFileSync(path.join(repo, 'dist/pkg/bess_wasm_bg.wasm'));
const { server, url } = await serve(path.join(repo, 'dist'));
const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: CHROMIUM_ARGS });
try {
  const loads = [];
  for (let i = 0; i < 5; i++) {
    const page = await browser.newPage();
    await page.goto(url);
    await page.waitForSelector('body[data-ready="true"]');
    loads.push(await page.evaluate(() => performance.getEntriesByName('first-plot')[0].startTime));
    await page.close();
  }
  const page = await browser.newPage();
  await page.goto(`${url}#region=NSW&dist=uniform`);
  await page.waitForFunction(() => document.querySelector('#kpi tr[data-solver="sac"]'), null, { timeout: 10000 }).catch(() => {});
  const figures = await page.evaluate(async () => {
    const { Simulator } = await import('./pkg/bess_wasm.js');
    const sim = new Simulator();
    const [m, w] = await Promise.all([fetch('policies/NSW_uniform.json').then((r) => r.text()), fetch('policies/NSW_uniform.safetensors').then((r) => r.arrayBuffer())]);
    sim.load_policy(m, new Uint8Array(w), 'NSW_uniform');
    const result = sim.bench('NSW', 3_000_000, 50);
    return result instanceof Map ? Object.fromEntries(result) : result;
  });
  loads.sort((a, b) => a - b);
  console.log(JSON.stringify({
    wasm_bytes: wasm.length,
    wasm_gzip_bytes: zlib.gzipSync(wasm, { level: 9 }).length,
    first_plot_ms_median_of_5: loads[2],
    first_plot_ms_all: loads.map((x) => Math.round(x)),
    ...figures,
  }, null, 2));
} finally {
  await browser.close();
  server.close();
}
