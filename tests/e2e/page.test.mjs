// The built page in a real headless Chromium: change region, distribution, seed and a tariff
// point, and check the KPI table against the native CLI for the same settings; then bad input.
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { serve, CHROMIUM_ARGS } from './serve.mjs';

const repo = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
let server, url, browser, page;
// Every request the page made that the site answered with an error (the last test reads it).
const failedRequests = [];

before(async () => {
  ({ server, url } = await serve(path.join(repo, 'dist')));
  // Playwright gives every launch a fresh, empty profile of its own.
  browser = await chromium.launch({ executablePath: process.env.CHROMIUM ?? '/usr/bin/chromium', args: CHROMIUM_ARGS });
  page = await browser.newPage({ viewport: { width: 1280, height: 900 } });
  page.on('pageerror', (e) => { throw e; });
  page.on('response', (r) => { if (r.status() >= 400) failedRequests.push(`${r.status()} ${r.url()}`); });
  await page.goto(url);
  await page.waitForSelector('body[data-ready="true"]');
});

after(async () => {
  await browser?.close();
  server?.close();
});

async function kpi() {
  return page.$$eval('#kpi tbody tr', (rows) => Object.fromEntries(rows.map((r) => [r.dataset.solver,
    Object.fromEntries([...r.querySelectorAll('td[data-value]')].map((td) => [td.dataset.field, Number(td.dataset.value)]))])));
}

// The page's own URL (Playwright's `page.url()` learns of `history.replaceState` by an event
// that can arrive after the run that wrote it).
async function href() { return page.evaluate(() => location.href); }

async function runs() { return Number(await page.getAttribute('body', 'data-runs')); }

// A run has finished since `before`, and nothing is pending: the page shows its settings.
async function settle(before) {
  await page.waitForFunction((n) => Number(document.body.dataset.runs) > n && document.body.dataset.busy === 'false', before);
}

function nativeFigures(args) {
  const out = path.join(fs.mkdtempSync(path.join(os.tmpdir(), 'bess-e2e-')), 'eval.json');
  execFileSync('cargo', ['run', '--release', '--quiet', '-p', 'bess-trainer', '--', 'evaluate', ...args, '--json', out], { cwd: repo, stdio: ['ignore', 'ignore', 'inherit'] });
  const doc = JSON.parse(fs.readFileSync(out, 'utf8'));
  return Object.fromEntries(doc.reports[0].solvers.map((s) => [s.solver, s.summary.mean]));
}

test('KPI table equals the native CLI for the same settings', async () => {
  let n = await runs();
  await page.selectOption('#region', 'SA');
  await settle(n);
  n = await runs();
  await page.selectOption('#dist', 'beta');
  await settle(n);
  n = await runs();
  await page.fill('#seed', '1000007');
  await page.press('#seed', 'Tab');
  await settle(n);
  n = await runs();
  await page.fill('#tariff-interval', '36');
  await page.fill('#tariff-value', '0.75');
  await page.click('#tariff-set');
  await settle(n);
  assert.match((await href()), /region=SA/);
  assert.match((await href()), /tariff=36%3A0.75/);

  const shown = await kpi();
  const native = nativeFigures(['--region', 'SA', '--dist', 'beta', '--seed-base', '1000007', '--days', '1', '--set-tariff', '36=0.75']);
  assert.deepEqual(Object.keys(shown), Object.keys(native));
  for (const [solver, m] of Object.entries(native)) {
    const close = (a, b) => Math.abs(a - b) <= 1e-9 * Math.max(1, Math.abs(b));
    assert.ok(close(shown[solver].cost, m.cost), `${solver} cost: page ${shown[solver].cost} vs native ${m.cost}`);
    assert.ok(close(shown[solver].gap_pct, m.gap_pct), `${solver} gap: page ${shown[solver].gap_pct} vs native ${m.gap_pct}`);
    assert.ok(close(shown[solver].soc_end, m.soc_end), `${solver} end SOC`);
    assert.equal(shown[solver].soc_violations, m.soc_violations, `${solver} SOC violations`);
    assert.ok(close(shown[solver].unserved_kwh, m.unserved_kwh) && close(shown[solver].curtailed_kwh, m.curtailed_kwh), `${solver} energy`);
  }
  // The optimum is the cheapest, and the edited price reached the solvers.
  for (const m of Object.values(shown)) assert.ok(m.cost >= shown.optimum.cost - 1e-6);
  fs.mkdirSync(path.join(repo, 'target/e2e'), { recursive: true });
  await page.screenshot({ path: path.join(repo, 'target/e2e/page.png'), fullPage: true });
});

test('the solvers run in a Web Worker: the page itself never loads the wasm module', async () => {
  const loadedHere = await page.evaluate(() => performance.getEntriesByType('resource').map((e) => e.name).filter((n) => n.endsWith('.wasm')));
  assert.deepEqual(loadedHere, []);
  assert.ok(await runs() > 0, 'and yet the page has shown runs');
});

test('bad values give a clear message and the page keeps working', async () => {
  let n = await runs();
  await page.fill('#capacity', '0');
  await page.press('#capacity', 'Tab');
  await page.waitForFunction(() => document.getElementById('message').textContent.includes('Capacity'));
  assert.match(await page.textContent('#message'), /Capacity \(kWh\): 0 is not allowed/);

  // Text typed into a number field: Chromium drops most letters but keeps `e`, so "1e" is what
  // a user's stray text leaves there (a malformed number, badInput).
  await page.click('#power', { clickCount: 3 });
  await page.keyboard.type('1eabc');
  await page.press('#power', 'Tab');
  await page.waitForFunction(() => document.getElementById('message').textContent.includes('Power'));
  assert.match(await page.textContent('#message'), /Power \(kW\): what was typed is not a number/);

  // An emptied field.
  await page.fill('#capacity', '');
  await page.press('#capacity', 'Tab');
  await page.waitForFunction(() => document.getElementById('message').textContent.includes('enter a number'));

  // Mend both: the message clears and a new run fills the table.
  n = await runs();
  await page.fill('#power', '1000');
  await page.fill('#capacity', '20000');
  await page.press('#capacity', 'Tab');
  await settle(n);
  assert.equal((await page.textContent('#message')).trim(), '');
  assert.ok(Object.keys(await kpi()).includes('optimum'));
});

test('settings survive a reload through the URL', async () => {
  await page.selectOption('#dist', 'normal');
  await page.waitForFunction(() => location.hash.includes('dist=normal'));
  const shared = (await href());
  const other = await browser.newPage();
  await other.goto(shared);
  await other.waitForSelector('body[data-ready="true"]');
  assert.equal(await other.inputValue('#dist'), 'normal');
  assert.equal(await other.inputValue('#region'), 'SA');
  assert.equal(await other.inputValue('#seed'), '1000007');
  await other.close();
});

test('a calendar day: its month is fetched, its split shown, its figures equal the native CLI', async () => {
  let n = await runs();
  await page.selectOption('#region', 'SA');
  await page.selectOption('#dist', 'uniform');
  await page.fill('#seed', '1000006');
  await page.press('#seed', 'Tab');
  await settle(n);
  n = await runs();
  await page.fill('#date', '2024-03-17');
  await page.press('#date', 'Tab');
  await settle(n);
  assert.equal((await page.textContent('#split')).trim(), 'test day');
  assert.match((await href()), /date=2024-03-17/);
  const shown = await kpi();
  const native = nativeFigures(['--region', 'SA', '--dist', 'uniform', '--date', '2024-03-17', '--seed-base', '1000006', '--days', '1']);
  assert.deepEqual(Object.keys(shown), Object.keys(native));
  for (const [solver, m] of Object.entries(native)) {
    const close = (a, b) => Math.abs(a - b) <= 1e-9 * Math.max(1, Math.abs(b));
    assert.ok(close(shown[solver].cost, m.cost), `${solver} cost: page ${shown[solver].cost} vs native ${m.cost}`);
    assert.ok(close(shown[solver].gap_pct, m.gap_pct), `${solver} gap`);
  }
  // A day outside the calendar is refused by name, and the page keeps what it showed.
  await page.fill('#date', '2024-05-02');
  await page.press('#date', 'Tab');
  await page.waitForFunction(() => document.getElementById('message').textContent.includes('outside the calendar'));
  assert.deepEqual(Object.keys(await kpi()), Object.keys(native));
});

// The page `p` shows every solver the native CLI scores for `args`, SAC among them, each at the
// CLI's cost to 1e-9.
async function costsEqualNative(p, args) {
  const shown = await p.$$eval('#kpi tbody tr', (rows) => Object.fromEntries(rows.map((r) => [r.dataset.solver,
    Number(r.querySelector('td[data-field="cost"]').dataset.value)])));
  const native = nativeFigures(args);
  assert.ok('sac' in shown, `SAC acts (${args.join(' ')})`);
  assert.deepEqual(Object.keys(shown), Object.keys(native));
  for (const [solver, m] of Object.entries(native)) {
    assert.ok(Math.abs(shown[solver] - m.cost) <= 1e-9 * Math.max(1, Math.abs(m.cost)), `${solver} cost: page ${shown[solver]} vs native ${m.cost}`);
  }
}

test('a month added after the calendar opens in the page, outside the split, as the CLI scores it, and in the year at a glance', async () => {
  // A build whose calendar holds SA's June 2024 (`import-aemo --calendar --add`): here June
  // 2023's days under June 2024's dates, served in place of the files such a build would copy.
  const june = fs.readFileSync(path.join(repo, 'dist/calendar/SA/2023-06.csv'), 'utf8').replaceAll('\n2023-06-', '\n2024-06-');
  const data = fs.mkdtempSync(path.join(os.tmpdir(), 'bess-e2e-later-'));
  fs.mkdirSync(path.join(data, 'calendar/SA'), { recursive: true });
  fs.writeFileSync(path.join(data, 'calendar/SA/2024-06.csv'), june);
  const manifest = JSON.parse(fs.readFileSync(path.join(repo, 'dist/calendar/calendar.json'), 'utf8'));
  manifest.regions.find((r) => r.region === 'SA').months['2024-06'] = 30;
  // Its year at a glance (`trainer battery-value` on it): May 2024 not imported, June's cells.
  const values = JSON.parse(fs.readFileSync(path.join(repo, 'dist/calendar/battery_value.json'), 'utf8'));
  const cellsBefore = values.regions.SA.length;
  Object.assign(values, { last_day: '2024-06-30', splits: [...values.splits, 'outside'], split_of_day: values.split_of_day + '3'.repeat(61) });
  for (const row of Object.values(values.regions)) row.push(...Array(61).fill(null));
  values.regions.SA.splice(-30, 30, ...Array.from({ length: 30 }, (_, i) => 1000 + 10 * i));
  const other = await browser.newPage();
  await other.route('**/calendar/battery_value.json', (route) => route.fulfill({ json: values }));
  await other.route('**/calendar/calendar.json', (route) => route.fulfill({ json: manifest }));
  await other.route('**/calendar/SA/2024-06.csv', (route) => route.fulfill({ body: june, contentType: 'text/csv' }));
  await other.goto(`${url}#region=SA&date=2024-06-13&dist=uniform&seed=1000006`);
  await other.waitForSelector('body[data-ready="true"]');
  await other.waitForFunction(() => document.getElementById('split').textContent.includes('outside the split')
    && document.getElementById('note').textContent.includes('policy ALL_mixed') && document.body.dataset.busy === 'false');
  assert.equal(await other.getAttribute('#date', 'max'), '2024-06-30');
  await costsEqualNative(other, ['--data', data, '--region', 'SA', '--dist', 'uniform', '--date', '2024-06-13', '--seed-base', '1000006', '--days', '1']);
  await other.waitForSelector('#year rect[data-date="2024-06-30"]');
  assert.equal(await other.$$eval('#year rect.day', (cells) => cells.length), cellsBefore + 61);
  const title = (date) => other.textContent(`#year rect[data-date="${date}"] title`);
  assert.equal(await title('2024-05-10'), '2024-05-10 (after the calendar, outside the split): not imported');
  assert.equal(await other.getAttribute('#year rect[data-date="2024-05-10"]', 'fill'), '#e4e4e4');
  assert.equal(await title('2024-06-20'), '2024-06-20 (after the calendar, outside the split): $1190');
  assert.match(await other.textContent('#year-legend'), /or of a month not imported.*months added to the calendar, outside the split/);
  await other.click('#year rect[data-date="2024-06-20"]');
  await other.waitForFunction(() => document.getElementById('date').value === '2024-06-20' && document.body.dataset.busy === 'false');
  assert.match(await other.textContent('#split'), /outside the split/);
  await other.close();
});

test('a month added before the calendar opens in the page, outside the split, as the CLI scores it, and in the year at a glance', async () => {
  // A build whose calendar holds SA's December 2021: here January 2022's days under December's
  // dates (both have 31), served in place of the files such a build would copy.
  const december = fs.readFileSync(path.join(repo, 'dist/calendar/SA/2022-01.csv'), 'utf8').replaceAll('\n2022-01-', '\n2021-12-');
  const data = fs.mkdtempSync(path.join(os.tmpdir(), 'bess-e2e-earlier-'));
  fs.mkdirSync(path.join(data, 'calendar/SA'), { recursive: true });
  fs.writeFileSync(path.join(data, 'calendar/SA/2021-12.csv'), december);
  const manifest = JSON.parse(fs.readFileSync(path.join(repo, 'dist/calendar/calendar.json'), 'utf8'));
  manifest.regions.find((r) => r.region === 'SA').months['2021-12'] = 31;
  // Its year at a glance (`trainer battery-value` on it): 31 cells more, first.
  const values = JSON.parse(fs.readFileSync(path.join(repo, 'dist/calendar/battery_value.json'), 'utf8'));
  const cellsBefore = values.regions.SA.length;
  Object.assign(values, { first_day: '2021-12-01', splits: [...values.splits, 'outside'], split_of_day: '3'.repeat(31) + values.split_of_day });
  for (const [region, row] of Object.entries(values.regions)) row.unshift(...Array.from({ length: 31 }, (_, i) => (region === 'SA' ? 2000 + i : null)));
  const other = await browser.newPage();
  await other.route('**/calendar/battery_value.json', (route) => route.fulfill({ json: values }));
  await other.route('**/calendar/calendar.json', (route) => route.fulfill({ json: manifest }));
  await other.route('**/calendar/SA/2021-12.csv', (route) => route.fulfill({ body: december, contentType: 'text/csv' }));
  await other.goto(`${url}#region=SA&date=2021-12-13&dist=uniform&seed=1000006`);
  await other.waitForSelector('body[data-ready="true"]');
  await other.waitForFunction(() => document.getElementById('split').textContent.includes('outside the split') && document.body.dataset.busy === 'false');
  assert.equal(await other.textContent('#split'), 'a day before the calendar: outside the split');
  assert.equal(await other.getAttribute('#date', 'min'), '2021-12-01');
  await costsEqualNative(other, ['--data', data, '--region', 'SA', '--dist', 'uniform', '--date', '2021-12-13', '--seed-base', '1000006', '--days', '1']);
  await other.waitForSelector('#year rect[data-date="2021-12-01"]');
  assert.equal(await other.$$eval('#year rect.day', (cells) => cells.length), cellsBefore + 31);
  const title = (date) => other.textContent(`#year rect[data-date="${date}"] title`);
  assert.equal(await title('2021-12-20'), '2021-12-20 (before the calendar, outside the split): $2019');
  assert.equal(await title('2022-01-01'), `2022-01-01 (train): $${values.regions.SA[31].toFixed(0)}`);
  assert.match(await other.textContent('#year-legend'), /the days before the calendar are months added to the calendar, outside the split\./);
  await other.close();
});

test('the year at a glance shows every day of the region and opens the one clicked', async () => {
  await page.waitForSelector('#year rect.day');
  assert.equal(await page.$$eval('#year rect.day', (cells) => cells.length), 851);
  assert.equal(await page.getAttribute('#year rect[data-date="2022-05-23"]', 'fill'), '#e4e4e4', 'the day left out at import is grey');
  const n = await runs();
  await page.click('#year rect[data-date="2024-02-13"]');
  await settle(n);
  assert.equal(await page.inputValue('#date'), '2024-02-13');
  assert.equal((await page.textContent('#split')).trim(), 'test day');
  assert.match(await href(), /date=2024-02-13/);
  assert.equal(await page.$$eval('#year rect.chosen', (cells) => cells.map((c) => c.dataset.date).join()), '2024-02-13');
});

test('a day uploaded as CSV is scored as the CLI scores it; a bad file is refused by line', async () => {
  const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'bess-e2e-day-'));
  const good = path.join(dir, 'vic.csv');
  execFileSync('cargo', ['run', '--release', '--quiet', '-p', 'bess-trainer', '--', 'scenario', '--region', 'VIC', '--dist', 'beta', '--seed', '7', '--out', good], { cwd: repo, stdio: ['ignore', 'ignore', 'inherit'] });
  let n = await runs();
  await page.fill('#date', '2023-06-13');   // the last test left a date outside the calendar
  await page.press('#date', 'Tab');
  await settle(n);
  n = await runs();
  await page.selectOption('#dist', 'none');
  await settle(n);
  n = await runs();
  await page.setInputFiles('#day-file', good);
  await settle(n);
  assert.equal((await page.textContent('#split')).trim(), 'your day: vic.csv');
  const shown = await kpi();
  // SAC acts on an uploaded day with the policy of the page's region and noise, as the CLI's.
  const native = nativeFigures(['--day', good, '--region', await page.inputValue('#region'), '--dist', 'none']);
  assert.ok('sac' in native, 'a policy acts for noise none too (the region\'s uniform one)');
  assert.deepEqual(Object.keys(shown), Object.keys(native));
  for (const [solver, m] of Object.entries(native)) {
    assert.ok(Math.abs(shown[solver].cost - m.cost) <= 1e-9 * Math.max(1, Math.abs(m.cost)), `${solver}: page ${shown[solver].cost} vs native ${m.cost}`);
  }
  // A file cut after 29 rows: refused, naming the line; the page keeps the day it showed.
  const cut = path.join(dir, 'cut.csv');
  fs.writeFileSync(cut, fs.readFileSync(good, 'utf8').split('\n').slice(0, 30).join('\n') + '\n');
  await page.setInputFiles('#day-file', cut);
  await page.waitForFunction(() => document.getElementById('message').textContent.includes('cut.csv, line 30'));
  const figures = (table) => Object.fromEntries(Object.entries(table).map(([s, m]) => [s, { ...m, wall_time_ms: undefined }]));
  assert.deepEqual(figures(await kpi()), figures(shown));
  await page.click('#day-clear');
  await page.waitForFunction(() => !document.getElementById('split').textContent.includes('your day'));
});

test('the paper\'s policy acts in the paper\'s setting, the calendar policy on any other day or tariff', async () => {
  const note = () => page.textContent('#note');
  const choose = async (id, value) => {
    const n = await runs();
    await page.selectOption(id, value);
    await settle(n);
  };
  const type = async (id, value) => {
    const n = await runs();
    await page.fill(id, value);
    await page.press(id, 'Tab');
    await settle(n);
  };
  await choose('#region', 'NSW');
  await choose('#dist', 'uniform');
  await type('#date', '2023-06-13');
  await choose('#preset', 'aemo');
  await page.waitForFunction(() => document.getElementById('note').textContent.includes('policy NSW_uniform'));
  assert.doesNotMatch(await note(), /outside its training|mean action/);
  await type('#date', '2024-02-13');
  await page.waitForFunction(() => document.getElementById('note').textContent.includes('policy ALL_mixed'));
  // The calendar policy is an ensemble, and the page says so; the paper's policies are not.
  assert.match(await note(), /policy ALL_mixed \(3 trainings, seeds of one recipe: their mean action, or the middle one where they split between charging and discharging\)/);
  // Outside its training the note names each setting, and what the policy was trained on.
  await type('#capacity', '40000');
  assert.match(await note(), /It acts outside its training here: Capacity \(kWh\) 40000 \(trained on 20000\)\./);
  await type('#capacity', '20000');
  assert.doesNotMatch(await note(), /outside its training/);
  // Back on the paper's day, a tariff edit hands over to the policy that reads the forecast.
  await type('#date', '2023-06-13');
  await page.waitForFunction(() => document.getElementById('note').textContent.includes('policy NSW_uniform'));
  const n = await runs();
  await page.fill('#tariff-interval', '14');
  await page.fill('#tariff-value', '2');
  await page.click('#tariff-set');
  await settle(n);
  await page.waitForFunction(() => document.getElementById('note').textContent.includes('policy ALL_mixed'));
  assert.ok('sac' in await kpi());
});

test('the other algorithms answer beside SAC on the paper\'s day and off it, as the native CLI scores them', async () => {
  const choose = async (id, value) => {
    const n = await runs();
    await page.selectOption(id, value);
    await settle(n);
  };
  await choose('#region', 'NSW');
  await choose('#dist', 'uniform');
  let n = await runs();
  await page.fill('#date', '2023-06-13');
  await page.press('#date', 'Tab');
  await settle(n);
  await choose('#preset', 'aemo');
  n = await runs();
  await page.fill('#seed', '1000000');
  await page.press('#seed', 'Tab');
  await settle(n);
  n = await runs();
  await page.check('#others-on');
  await settle(n);
  await page.waitForFunction(() => ['ddpg', 'td3', 'ppo', 'a2c'].every((s) => document.querySelector(`#kpi tbody tr[data-solver="${s}"]`)));
  assert.match(await href(), /others=1/);
  const shown = await kpi();
  // TD3 (a deterministic actor) and PPO (a clipped Gaussian mean) through the CLI, which
  // loads each folder's policy for the pair and names its row by the manifest's algorithm.
  for (const algo of ['td3', 'ppo']) {
    const native = nativeFigures(['--region', 'NSW', '--dist', 'uniform', '--seed-base', '1000000', '--days', '1',
      '--policies', `policies/comparison/${algo}/seed1`]);
    const close = (a, b) => Math.abs(a - b) <= 1e-9 * Math.max(1, Math.abs(b));
    assert.ok(close(shown[algo].cost, native[algo].cost), `${algo} cost: page ${shown[algo].cost} vs native ${native[algo].cost}`);
    assert.ok(close(shown[algo].gap_pct, native[algo].gap_pct), `${algo} gap`);
  }
  // Off the paper's day the calendar comparison's policies act (trained across the calendar):
  // the same figures as the CLI with that folder, and the note says which policies act.
  n = await runs();
  await page.fill('#date', '2024-02-13');
  await page.press('#date', 'Tab');
  await settle(n);
  await page.waitForFunction(() => document.getElementById('note').textContent.includes('the one trained across the calendar'));
  await page.waitForFunction(() => ['ddpg', 'td3', 'ppo', 'a2c'].every((s) => document.querySelector(`#kpi tbody tr[data-solver="${s}"]`)));
  const offDay = await kpi();
  for (const algo of ['td3', 'ppo']) {
    const native = nativeFigures(['--region', 'NSW', '--dist', 'uniform', '--date', '2024-02-13', '--seed-base', '1000000',
      '--days', '1', '--policies', `policies/calendar/comparison/${algo}/seed1`]);
    const close = (a, b) => Math.abs(a - b) <= 1e-9 * Math.max(1, Math.abs(b));
    assert.ok(close(offDay[algo].cost, native[algo].cost), `${algo} off the paper's day: page ${offDay[algo].cost} vs native ${native[algo].cost}`);
  }
  n = await runs();
  await page.uncheck('#others-on');
  await settle(n);
});

test('every classroom exercise runs with a SAC row; the negative-window one shows the optimum cycling, the covered-load one MPC behind SAC, the late-spike one MPC selling into it', async () => {
  const exercises = JSON.parse(fs.readFileSync(path.join(repo, 'web/exercises.json'), 'utf8'));
  for (const ex of exercises) {
    const n = await runs();
    await page.selectOption('#exercise', ex.id);
    await settle(n);
    const shown = await kpi();
    assert.ok(shown.sac && Number.isFinite(shown.sac.gap_pct), `${ex.id}: no SAC row (${Object.keys(shown)})`);
    assert.match(await page.textContent('#note'), /SAC acts with the policy/, ex.id);
    if (ex.id === 'negative-cycling') {
      // The exercise's point: the optimum moves more energy through the battery than SAC.
      assert.ok(shown.optimum.throughput_kwh > shown.sac.throughput_kwh, `${ex.id}: throughput`);
    }
    if (ex.id === 'late-spike') {
      // The exercise's point: a plan to the end of the day charges ahead and sells into the
      // whole spike (the optimum's own gap is 0 by definition; grid-only pays the spike).
      assert.ok(shown.mpc.gap_pct < 0.1 && shown['grid-only'].gap_pct > 50, `${ex.id}: MPC ${shown.mpc.gap_pct}, grid-only ${shown['grid-only'].gap_pct}`);
      // The day's forecast opens the late-spike members' gate, the note says so, and they
      // charge ahead too (the day-to-day members alone are 76 % above the optimum here).
      assert.match(await page.textContent('#note'), /3 late-spike members, trained with spikes that end at midnight, act instead/, ex.id);
      assert.ok(shown.sac.gap_pct < 1, `${ex.id}: SAC ${shown.sac.gap_pct}`);
      // The gated members act in wasm as natively: the CLI's SAC on the same day and spike.
      const spike = [44, 45, 46, 47].flatMap((t) => ['--set-tariff', `${t}=13.5`]);
      const native = nativeFigures(['--region', 'VIC', '--dist', 'uniform', '--date', '2023-05-20', '--seed-base', '1000000', '--days', '1', ...spike]);
      assert.ok(Math.abs(shown.sac.cost - native.sac.cost) <= 1e-9 * Math.abs(native.sac.cost), `${ex.id}: SAC cost page ${shown.sac.cost} vs native ${native.sac.cost}`);
    } else if ((await page.textContent('#note')).includes('policy ALL_mixed')) {
      assert.match(await page.textContent('#note'), /late-spike members act only on a day whose forecast holds .*; not on this one/, ex.id);
    }
    if (ex.id === 'plan-covers-load') {
      // The exercise's point: with noise, the plans that cover the forecast load cost more
      // than SAC, which proposes past the load and lets the safety layer cut it back.
      assert.ok(shown.mpc.gap_pct > shown.sac.gap_pct && shown['day-ahead'].gap_pct > shown.sac.gap_pct, `${ex.id}: MPC ${shown.mpc.gap_pct}, SAC ${shown.sac.gap_pct}`);
    }
  }
  const n = await runs();
  await page.selectOption('#exercise', '');
  await page.selectOption('#region', 'NSW');
  await settle(n);
});

// Last: after every test above (each region, distribution, exercise and calendar day they
// open), the page has asked only for files the site has: what it may lack (an Adam schedule,
// a policy) it looks up in the site's indexes first, so a visitor's console shows no error.
test('the page asks only for files the site has', () => {
  assert.deepEqual(failedRequests, []);
});
