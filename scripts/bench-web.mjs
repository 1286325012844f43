// Browser figures for BENCHMARKS.md: load the built site (dist/) in headless Chromium, time the
// first plot, run the wasm Simulator's own bench (environment, optimum, SAC rollout), solve the
// optimum on every calendar day in the browser, and measure the data a region-month costs.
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

// Every region-month file the site serves, as a path relative to dist/.
function monthFiles() {
  const root = path.join(repo, 'dist/calendar');
  return fs.readdirSync(root, { withFileTypes: true }).filter((d) => d.isDirectory())
    .flatMap((d) => fs.readdirSync(path.join(root, d.name)).filter((f) => f.endsWith('.csv')).map((f) => `calendar/${d.name}/${f}`));
}

// What loading one region-month costs: mean and largest, raw and gzipped (-9) bytes.
function monthBytes() {
  const sizes = monthFiles().map((f) => {
    const raw = fs.readFileSync(path.join(repo, 'dist', f));
    return { file: f, raw: raw.length, gzip: zlib.gzipSync(raw, { level: 9 }).length };
  });
  const mean = (key) => Math.round(sizes.reduce((a, s) => a + s[key], 0) / sizes.length);
  const largest = sizes.reduce((a, s) => (s.raw > a.raw ? s : a));
  return { files: sizes.length, mean_raw: mean('raw'), mean_gzip: mean('gzip'), largest };
}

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
    // The page runs the module in its worker; here it is loaded into the page for the bench.
    const { default: init, Simulator } = await import('./pkg/bess_wasm.js');
    await init();
    const sim = new Simulator();
    const [m, w] = await Promise.all([fetch('policies/NSW_uniform.json').then((r) => r.text()), fetch('policies/NSW_uniform.safetensors').then((r) => r.arrayBuffer())]);
    sim.load_policy(m, new Uint8Array(w), 'NSW_uniform');
    const result = sim.bench('NSW', 3_000_000, 50);
    return result instanceof Map ? Object.fromEntries(result) : result;
  });
  // The optimum on every calendar day of the five regions, in this browser.
  const calendar = await page.evaluate(async (files) => {
    // The page runs the module in its worker; here it is loaded into the page for the bench.
    const { default: init, Simulator } = await import('./pkg/bess_wasm.js');
    await init();
    const sim = new Simulator();
    for (const file of files) {
      const [, region, month] = file.match(/^calendar\/(\w+)\/(\d{4}-\d{2})\.csv$/);
      sim.load_month(region, month, await fetch(file).then((r) => r.text()), file);
    }
    const result = sim.bench_optimum_calendar();
    return result instanceof Map ? Object.fromEntries(result) : result;
  }, monthFiles());
  loads.sort((a, b) => a - b);
  console.log(JSON.stringify({
    wasm_bytes: wasm.length,
    wasm_gzip_bytes: zlib.gzipSync(wasm, { level: 9 }).length,
    first_plot_ms_median_of_5: loads[2],
    first_plot_ms_all: loads.map((x) => Math.round(x)),
    ...figures,
    calendar_optimum: calendar,
    region_month_bytes: monthBytes(),
  }, null, 2));
} finally {
  await browser.close();
  server.close();
}
