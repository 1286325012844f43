// The page: settings in, one call to the wasm Simulator, charts and figures out.
// All physics, sampling and solving happen in Rust (crates/bess-core via crates/bess-wasm),
// in a Web Worker (worker.js), so the page stays responsive while solvers run; this file only
// gathers settings, draws, and keeps the settings in the URL.

// Colours are the page's own; which solvers exist, their labels, the day's length, the SPEC's
// battery and every field's limits come from the wasm crate (`sim.catalog()`), never from here.
const COLORS = {
  optimum: '#1b9e77', 'day-ahead': '#7570b3', mpc: '#e6ab02', 'price-rule': '#d95f02', 'grid-only': '#6b6b6b',
  user: '#e7298a', sac: '#1f78b4', adam: '#a6761d', ddpg: '#66a61e', td3: '#e41a1c', ppo: '#984ea3', a2c: '#17becf',
};
// The page's label of each settings field that Rust errors name (`RunError::field`).
const FIELD_INPUTS = {
  'system.capacity_kwh': 'capacity', 'system.battery_power_kw': 'power', 'system.soc_initial': 'soc0',
  'system.eta_charge': 'efficiency', 'system.eta_discharge': 'efficiency', envelope: 'envelope',
  region: 'region', date: 'date', dist: 'dist', tariff: 'tariff-value', user_battery_kw: 'user-on',
};
const $ = (id) => document.getElementById(id);

// The Simulator in the worker: `await sim.method(...args)` calls its method there. Rust's
// errors come back as Errors with the `field` they name.
const sim = (() => {
  const worker = new Worker(new URL('./worker.js', import.meta.url), { type: 'module' });
  const waiting = new Map();
  let next = 0;
  worker.onmessage = ({ data: { id, value, error } }) => {
    const { resolve, reject } = waiting.get(id);
    waiting.delete(id);
    if (error) reject(Object.assign(new Error(error.message), { field: error.field }));
    else resolve(value);
  };
  worker.onerror = (event) => {
    const error = new Error(`the simulator stopped: ${event.message ?? 'the worker failed to load'}`);
    for (const { reject } of waiting.values()) reject(error);
    waiting.clear();
  };
  return new Proxy({}, {
    get: (_, method) => (...args) => new Promise((resolve, reject) => {
      const id = next++;
      waiting.set(id, { resolve, reject });
      worker.postMessage({ id, method, args });
    }),
  });
})();
let catalog;              // sim.catalog(): solvers, intervals, system defaults and limits
let INTERVALS;
const label = (solver) => catalog.solvers.find((s) => s.solver === solver)?.label ?? solver;
const color = (solver) => COLORS[solver] ?? '#333';
const policyState = new Map();   // "SA_beta" -> 'loading' | 'loaded' | 'missing'
const loadedPolicies = new Set(); // policy names loaded into the worker
const adamFiles = new Set();     // "SA_beta": Adam schedules asked for
const months = new Map();        // "SA/2024-03" -> 'loading' | 'loaded' | 'missing'
let last = null;          // the last successful RunResult
let charts = [];          // uPlot instances
let chartKey = '';        // which solvers the charts were built for
const state = { tariffEdits: new Map(), user: null, uploaded: null };   // uploaded: its file name

class SettingsError extends Error {}

// The limits Rust validates `system.<field>` against, for the input that sets it.
function limitsOf(field) {
  const limit = catalog.limits.find((l) => l.field === field);
  return limit ? { min: limit.min, max: limit.max ?? Infinity, minExclusive: limit.min_exclusive } : {};
}

function numberField(id, label, { min = -Infinity, max = Infinity, minExclusive = false, integer = false } = {}) {
  const el = $(id);
  const text = el.value.trim();
  const value = Number(text);
  // A number input holding text reports value '' with validity.badInput set.
  if (el.validity.badInput) throw new SettingsError(`${label}: what was typed is not a number.`);
  if (text === '') throw new SettingsError(`${label}: enter a number.`);
  if (!Number.isFinite(value)) throw new SettingsError(`${label}: “${text}” is not a number.`);
  if (integer && !Number.isInteger(value)) throw new SettingsError(`${label}: use a whole number.`);
  if (value < min || value > max || (minExclusive && value === min)) {
    throw new SettingsError(`${label}: ${value} is not allowed (${minExclusive ? 'above' : 'from'} ${min}${Number.isFinite(max) ? ` to ${max}` : ''}).`);
  }
  return value;
}

// The nominal day shown (its AEMO tariff is what presets and edits start from), fetched once.
const nominalDays = new Map();
async function nominalDay(region) {
  const key = state.uploaded ? `upload:${state.uploaded}` : `${region}/${$('date').value}`;
  if (!nominalDays.has(key)) nominalDays.set(key, await (state.uploaded ? sim.uploaded_day() : sim.day(region, $('date').value)));
  return nominalDays.get(key);
}

async function forecastTariff(region) {
  const aemo = (await nominalDay(region)).tariff;
  const mean = aemo.reduce((a, b) => a + b, 0) / aemo.length;
  const hour = (t) => t * 24 / INTERVALS;          // start of interval t
  const preset = $('preset').value;
  const base = aemo.map((p, t) => {
    switch (preset) {
      case 'flat': return mean;
      case 'tou': { const h = hour(t); return h >= 16 && h < 21 ? 0.35 : (h >= 7 && h < 22 ? 0.15 : 0.08); }
      case 'spike': { const h = hour(t); return h >= 17 && h < 19 ? 2.0 : p; }
      case 'negative': { const h = hour(t); return h >= 10 && h < 15 ? -0.05 : p; }
      default: return p;
    }
  });
  for (const [t, v] of state.tariffEdits) base[t] = v;
  return base;
}

// Every numeric setting, each checked against the limits Rust gave; all that are wrong are
// reported together, so mending one does not uncover the next.
async function readOptions() {
  const problems = [];
  const field = (...args) => {
    try { return numberField(...args); } catch (e) { if (e instanceof SettingsError) { problems.push(e.message); return NaN; } throw e; }
  };
  const efficiency = field('efficiency', 'Efficiency', limitsOf('eta_charge'));
  const options = {
    region: $('region').value,
    date: $('date').value,
    uploaded: state.uploaded !== null,
    distribution: $('dist').value,
    envelope: field('envelope', 'Envelope'),
    seed: field('seed', 'Seed', { min: 0, max: Number.MAX_SAFE_INTEGER, integer: true }),
    system: {
      soc_initial: field('soc0', 'Initial SOC', limitsOf('soc_initial')),
      capacity_kwh: field('capacity', 'Capacity (kWh)', limitsOf('capacity_kwh')),
      battery_power_kw: field('power', 'Power (kW)', limitsOf('battery_power_kw')),
      eta_charge: efficiency,
      eta_discharge: efficiency,
    },
  };
  if (problems.length) throw new SettingsError(problems.join(' '));
  // The AEMO tariff is sent only when edited: Rust replays the shipped Adam schedules on
  // exactly the days they were solved for.
  if ($('preset').value !== 'aemo' || state.tariffEdits.size > 0) options.tariff = await forecastTariff($('region').value);
  if ($('user-on').checked) options.user_battery_kw = state.user ?? new Array(INTERVALS).fill(0);
  options.other_algorithms = $('others-on').checked;
  return options;
}

// The label of the input that sets a settings field Rust names (`system.capacity_kwh`), if any.
function fieldLabel(field) {
  const input = FIELD_INPUTS[field];
  return (input && $(input)?.closest('label')?.childNodes[0]?.textContent)?.trim();
}

// Rust's errors carry `field`, the setting at fault: say the message beside that input's label.
function friendly(error) {
  const labelText = fieldLabel(error.field);
  const message = String(error.message ?? error);
  return labelText ? `${labelText}: ${message}` : message;
}

function showMessage(text) { $('message').textContent = text; }

function hours(n, dt) { return Array.from({ length: n + 1 }, (_, i) => i * dt); }
function padded(series) { return [...series, series[series.length - 1]]; }

function chartSpec(result) {
  const dt = result.dt_h;
  const x = hours(result.nominal.tariff.length, dt);
  const stepped = uPlot.paths.stepped({ align: 1 });
  const line = (label, stroke, values, extra = {}) => ({ series: { label, stroke, width: 1.5, paths: stepped, ...extra }, values });
  const solvers = result.solvers;
  const perSolver = (key, transform = padded) => solvers.map((s) => line(label(s.solver), color(s.solver), transform(s[key])));
  const soc = solvers.map((s) => ({ series: { label: label(s.solver), stroke: color(s.solver), width: 1.5 }, values: s.soc }));
  const constant = (v) => x.map(() => v);
  const corrected = (c) => c !== 'none';
  const corrections = solvers.filter((s) => s.correction.some(corrected)).map((s) => ({
    series: { label: `${label(s.solver)}: proposed, corrected`, stroke: color(s.solver), paths: () => null, points: { show: true, size: 7, fill: '#fff' } },
    values: padded(s.proposed_battery_kw.map((p, t) => (corrected(s.correction[t]) ? p : null))),
  }));
  const specs = [
    { id: 'tariff', title: 'Tariff ($/kWh) — drag to edit the forecast', editable: 'tariff', lines: [
      line('forecast', '#0b6e4f', padded(result.nominal.tariff), { width: 2 }),
      line('realised', '#8fbfa8', padded(result.realised.tariff)) ] },
    { id: 'load', title: 'Demand and PV (kW)', lines: [
      line('demand forecast', '#3b4c5a', padded(result.nominal.demand_kw)),
      line('demand realised', '#9aa8b5', padded(result.realised.demand_kw)),
      line('PV forecast', '#e6a100', padded(result.nominal.pv_kw)),
      line('PV realised', '#f3d27a', padded(result.realised.pv_kw)) ] },
    { id: 'grid', title: 'Grid power (kW, import)', lines: perSolver('grid_kw') },
    { id: 'battery', title: 'Battery power (kW, discharge > 0); circles: set points the safety layer corrected', lines: [...perSolver('battery_kw'), ...corrections] },
    { id: 'soc', title: 'State of charge (window 0.2–0.8, end target 0.5)', lines: [...soc,
      { series: { label: 'soft window', stroke: '#c44', dash: [4, 4], width: 1, points: { show: false } }, values: constant(0.2) },
      { series: { label: 'soft window (top)', stroke: '#c44', dash: [4, 4], width: 1, points: { show: false } }, values: constant(0.8) },
      { series: { label: 'end target', stroke: '#555', dash: [2, 6], width: 1, points: { show: false } }, values: constant(0.5) } ] },
    { id: 'cost', title: 'Cumulative cost ($)', lines: solvers.map((s) => ({ series: { label: label(s.solver), stroke: color(s.solver), width: 1.5 }, values: [0, ...s.cumulative_cost] })) },
  ];
  if ($('user-on').checked) {
    const power = Number($('power').value) || catalog.system.battery_power_kw;
    specs.push({ id: 'user', title: 'Your schedule (kW, discharge > 0) — drag to draw', editable: 'user', yRange: [-power, power],
      lines: [line('your set points', color('user'), padded(state.user ?? new Array(INTERVALS).fill(0)), { width: 2 })] });
  }
  return { x, specs };
}

function buildCharts(result) {
  const { x, specs } = chartSpec(result);
  const key = specs.map((s) => `${s.id}:${s.yRange ?? ''}:${s.lines.map((l) => l.series.label).join('|')}`).join(';');
  const container = $('charts');
  if (key !== chartKey) {
    charts.forEach((c) => c.destroy());
    container.replaceChildren();
    // Lay every box out first, so each chart is sized to its own grid cell.
    const boxes = specs.map((spec) => {
      const box = document.createElement('div');
      box.className = `chart${spec.editable ? ' editable' : ''}`;
      box.id = `chart-${spec.id}`;
      const h2 = document.createElement('h2');
      h2.textContent = spec.title;
      box.append(h2);
      container.append(box);
      return box;
    });
    charts = specs.map((spec, i) => {
      const box = boxes[i];
      const opts = {
        width: Math.max(280, box.clientWidth || 560), height: 210,
        cursor: { sync: { key: 'day' }, drag: { x: false, y: false } },
        scales: spec.yRange ? { x: { time: false }, y: { range: spec.yRange } } : { x: { time: false } },
        axes: [{ label: 'time of day (NEM time)', values: (u, splits) => splits.map(clock) }, { size: 64 }],
        series: [{ label: 'hour' }, ...spec.lines.map((l) => l.series)],
      };
      const chart = new uPlot(opts, [x, ...spec.lines.map((l) => l.values)], box);
      if (spec.editable) attachEditing(chart, spec.editable, result.dt_h);
      return chart;
    });
    chartKey = key;
  } else {
    specs.forEach((spec, i) => charts[i].setData([x, ...spec.lines.map((l) => l.values)]));
  }
}

// Dragging on an editable chart sets the value under the pointer for each interval crossed.
function attachEditing(chart, target, dt) {
  let dragging = false;
  const apply = (event) => {
    const rect = chart.over.getBoundingClientRect();
    const t = Math.min(INTERVALS - 1, Math.max(0, Math.floor(chart.posToVal(event.clientX - rect.left, 'x') / dt)));
    const value = chart.posToVal(event.clientY - rect.top, 'y');
    if (target === 'tariff') state.tariffEdits.set(t, Math.round(value * 1000) / 1000);
    else {
      state.user ??= new Array(INTERVALS).fill(0);
      const limit = Number($('power').value) || catalog.system.battery_power_kw;
      state.user[t] = Math.round(Math.max(-limit, Math.min(limit, value)));
    }
  };
  chart.over.addEventListener('pointerdown', (e) => { dragging = true; chart.over.setPointerCapture(e.pointerId); apply(e); scheduleRun(); });
  chart.over.addEventListener('pointermove', (e) => { if (dragging) { apply(e); scheduleRun(); } });
  chart.over.addEventListener('pointerup', () => { dragging = false; scheduleRun(); });
}

// Hours since midnight as clock time: 13.5 -> "13:30".
function clock(hours) {
  const minutes = Math.round(hours * 60);
  return `${String(Math.floor(minutes / 60)).padStart(2, '0')}:${String(minutes % 60).padStart(2, '0')}`;
}

function fmt(v, digits) { return Number.isFinite(v) ? v.toFixed(digits) : '—'; }

function renderTable(result) {
  const body = $('kpi').querySelector('tbody');
  body.replaceChildren(...result.solvers.map((s) => {
    const m = s.metrics;
    const tr = document.createElement('tr');
    tr.dataset.solver = s.solver;
    const cells = [
      ['cost', m.cost, 2], ['gap_pct', m.gap_pct, 2], ['throughput_kwh', m.throughput_kwh, 0],
      ['soc_violations', m.soc_violations, 0], ['soc_end', m.soc_end, 3],
      ['interventions', null, 0], ['unserved_kwh', m.unserved_kwh, 1], ['curtailed_kwh', m.curtailed_kwh, 1], ['wall_time_ms', m.wall_time_s * 1e3, 2],
    ];
    const name = document.createElement('th');
    name.scope = 'row';
    name.innerHTML = `<span class="swatch" style="background:${color(s.solver)}"></span>`;
    name.append(label(s.solver));
    name.title = `sees ${catalog.solvers.find((c) => c.solver === s.solver)?.sees ?? ''}`;
    tr.append(name);
    for (const [field, value, digits] of cells) {
      const td = document.createElement('td');
      td.dataset.field = field;
      if (field === 'interventions') {
        td.textContent = `${m.clip_interventions} / ${m.rescale_interventions} / ${m.repair_interventions}`;
      } else {
        td.dataset.value = String(value);
        td.textContent = field === 'soc_end' && !m.meets_end_target ? `${fmt(value, digits)} (below 0.5)` : fmt(value, digits);
        // A count alone cannot tell a hair past 0.8 from a deep excursion.
        if (field === 'soc_violations' && value > 0) td.textContent += ` (${fmt(m.window_excursion_kwh, 0)} kWh past)`;
      }
      tr.append(td);
    }
    return tr;
  }));
  const select = $('export-solver');
  const chosen = select.value;
  select.replaceChildren(...result.solvers.map((s) => new Option(label(s.solver), s.solver)), new Option('realised day', 'realised day'));
  if ([...select.options].some((o) => o.value === chosen)) select.value = chosen;
}

// The shipped policies' names (dist/policies/index.json), fetched once.
let policyIndex = null;
async function shippedPolicies() {
  policyIndex ??= fetch('policies/index.json').then((r) => (r.ok ? r.json() : []), () => []);
  return policyIndex;
}

// Fetch the policies that may act for the pair once: the first shipped one, by Rust's rule,
// for the paper's setting and for any other day (Rust picks between them run by run); the
// run after them includes SAC.
// `url`'s body as `kind` ('text', 'json' or 'arrayBuffer'), or a rejection naming the HTTP status.
const fetchBody = (url, kind) => fetch(url).then((r) => (r.ok ? r[kind]() : Promise.reject(new Error(`HTTP ${r.status}`))));

// A policy's two files (`<stem>.json`, `<stem>.safetensors`) fetched and handed to Rust, which
// checks them and names `stem` in any error.
async function loadPolicy(stem) {
  const [manifest, weights] = await Promise.all([
    fetchBody(`${stem}.json`, 'text'),
    fetchBody(`${stem}.safetensors`, 'arrayBuffer'),
  ]);
  await sim.load_policy(manifest, new Uint8Array(weights), stem);
}

async function ensurePolicy(region, distribution) {
  const stem = `${region}_${distribution}`;
  if (policyState.has(stem)) return;
  policyState.set(stem, 'loading');
  const done = loadStarted();
  try {
    const [names, shipped] = await Promise.all([sim.policy_names(region, distribution), shippedPolicies()]);
    const wanted = new Set([names.paper_day, names.any_day].map((list) => list.find((n) => shipped.includes(n))));
    wanted.delete(undefined);
    if (wanted.size === 0) throw new Error('none shipped');
    await Promise.all([...wanted].filter((name) => !loadedPolicies.has(name)).map(async (name) => {
      await loadPolicy(`policies/${name}`);
      loadedPolicies.add(name);
    }));
    policyState.set(stem, 'loaded');
    scheduleRun();
  } catch (e) {
    policyState.set(stem, 'missing');
    renderNote();
  } finally { done(); }
}

// The algorithm comparisons' policies (dist/policies/comparison/index.json: `<algo>/<stem>`,
// seed 1 of each `trainer sweep`: the paper's day per pair, and the calendar's pooled
// `ALL_mixed`), fetched for a pair once when asked for; Rust picks the one for the run's
// setting, the paper-day ones in that setting only.
let comparisonIndex = null;
const othersState = new Map();   // "NSW_uniform" -> 'loading' | 'loaded'
async function ensureOthers(region, distribution) {
  const stem = `${region}_${distribution}`;
  if (othersState.has(stem)) return;
  othersState.set(stem, 'loading');
  const done = loadStarted();
  try {
    comparisonIndex ??= fetch('policies/comparison/index.json').then((r) => (r.ok ? r.json() : []), () => []);
    // The pair's own (paper's day) and the pooled ones trained across the calendar; Rust
    // picks which acts (`policy::pooled_policy_names`).
    const wanted = [stem, `${region}_mixed`, `ALL_${distribution}`, 'ALL_mixed'];
    const names = (await comparisonIndex).filter((name) => wanted.includes(name.split('/')[1]));
    await Promise.all(names.map((name) => loadPolicy(`policies/comparison/${name}`)));
    othersState.set(stem, names.length ? 'loaded' : 'none');
    scheduleRun();
  } catch (e) {
    othersState.set(stem, 'none');
    renderNote();
  } finally { done(); }
}

// A day other than the paper's comes from its region-month of the calendar, fetched once
// (`calendar/<REGION>/<YYYY-MM>.csv`, a month at a time); the run after it shows the day.
async function ensureMonth(region, date) {
  if (date === catalog.date) return true;
  const key = `${region}/${date.slice(0, 7)}`;
  if (months.get(key) === 'loaded') return true;
  if (months.has(key)) return false;
  months.set(key, 'loading');
  const done = loadStarted();
  try {
    const text = await fetchBody(`calendar/${key}.csv`, 'text');
    await sim.load_month(region, date.slice(0, 7), text, `calendar/${key}.csv`);
    months.set(key, 'loaded');
    scheduleRun();
  } catch (e) {
    months.set(key, 'missing');
    showMessage(`Date: the data for ${key} could not be loaded (${e.message ?? e}).`);
  } finally { done(); }
  return false;
}

// The shipped Adam schedules exist for a few seeds of each pair; Rust replays one only on
// exactly the day it was solved for (default battery, AEMO tariff, the SPEC envelope).
// dist/policies/adam/index.json names the pairs that have them (none without the file).
let adamIndex = null;
async function ensureAdam(region, distribution) {
  const stem = `${region}_${distribution}`;
  if (adamFiles.has(stem)) return;
  adamFiles.add(stem);
  adamIndex ??= fetch('policies/adam/index.json').then((r) => (r.ok ? r.json() : []), () => []);
  if (!(await adamIndex).includes(stem)) return;
  const done = loadStarted();
  try {
    const text = await fetch(`policies/adam/${stem}.json`).then((r) => (r.ok ? r.text() : Promise.reject()));
    await sim.load_adam(text, `policies/adam/${stem}.json`);
    scheduleRun();
  } catch { /* no shipped schedules for this pair */ } finally { done(); }
}

function renderNote() {
  const stem = `${$('region').value}_${$('dist').value}`;
  const state = policyState.get(stem);
  const notes = [];
  if (state === 'missing') notes.push(`No trained SAC policy is shipped for ${$('region').value} / ${$('dist').value}.`);
  if (state === 'loading') notes.push('Loading the SAC policy…');
  if (last?.sac_policy) {
    const combined = last.sac_combine === 'median-where-split'
      ? 'their mean action, or the middle one where they split between charging and discharging'
      : 'their mean action';
    const late = last.sac_late_spike;
    const everyday = last.sac_actors - (late ? late.members : 0);
    const ensemble = everyday > 1 ? ` (${everyday} trainings, seeds of one recipe: ${combined})` : '';
    notes.push(`SAC acts with the policy ${last.sac_policy}${ensemble}.`);
    if (late) {
      const gate = `a forecast price in the day's last ${late.last_hours} hours at least ${late.above_median} $/kWh above the day's median`;
      notes.push(late.acting
        ? `This day's forecast holds ${gate}: the policy's ${late.members} late-spike members, trained with spikes that end at midnight, act instead, all day (a rule over learned policies: policies/EXPERIMENTS.md, "Late-spike members").`
        : `Its ${late.members} late-spike members act only on a day whose forecast holds ${gate}; not on this one.`);
    }
  }
  // Rust names each setting outside the policy's training; both efficiencies share one input.
  const departures = new Set((last?.sac_outside_training ?? [])
    .map((d) => `${fieldLabel(d.field) ?? d.field} ${d.value} (trained on ${d.trained})`));
  if (departures.size) notes.push(`It acts outside its training here: ${[...departures].join('; ')}.`);
  if ($('others-on').checked) {
    const shown = last?.solvers.some((s) => ['ddpg', 'td3', 'ppo', 'a2c'].includes(s.solver));
    if (othersState.get(stem) === 'none') notes.push(`The algorithm comparison has no policies for ${$('region').value} / ${$('dist').value} (it trained on uniform noise).`);
    else if (!shown && othersState.get(stem) === 'loaded') notes.push('DDPG, TD3, PPO and A2C were trained on 13 June 2023 with its AEMO tariff and the default battery only: they are shown in that setting.');
    else if (shown) notes.push('DDPG, TD3, PPO and A2C act with seed 1 of their comparison: in the paper\'s setting (13 June 2023, uniform noise) the policy trained on that day, anywhere else the one trained across the calendar, as published (no imitation term).');
  }
  $('note').textContent = notes.join(' ');
}

// One run at a time in the worker; settings changed meanwhile run once it is done, so a drag
// on a chart never queues up stale days.
let running = null;
let rerun = false;
function run() {
  if (running) { rerun = true; return running; }
  running = (async () => {
    do {
      rerun = false;
      // `data-runs` counts runs shown with the settings of their time still current (what the
      // page tests wait for).
      if (await runOnce() && !rerun) document.body.dataset.runs = String(Number(document.body.dataset.runs ?? 0) + 1);
    } while (rerun);
    running = null;
    updateBusy();
  })();
  updateBusy();   // after the assignment: the loop above has already reached its first await
  return running;
}

// Run the solvers on the current settings and show the result; false if nothing was shown.
async function runOnce() {
  ensurePolicy($('region').value, $('dist').value);
  ensureAdam($('region').value, $('dist').value);
  if ($('others-on').checked) ensureOthers($('region').value, $('dist').value);
  if (!ensureMonthSync()) return false;
  let options;
  // Say so when a run takes long enough to notice (a slow device, a long day).
  const busy = setTimeout(() => { $('note').textContent = 'Solving…'; }, 300);
  try {
    options = await readOptions();
    last = await sim.run(options);
  } catch (e) {
    showMessage(e instanceof SettingsError ? e.message : friendly(e));
    return false;
  } finally {
    clearTimeout(busy);
  }
  showMessage('');
  $('split').textContent = state.uploaded ? `your day: ${state.uploaded}` : (last.split ? `${last.split} day` : `a day ${sideOfCalendar($('date').value)} the calendar: outside the split`);
  renderNote();
  renderTable(last);
  buildCharts(last);
  writeUrl();
  renderYear();
  return true;
}

// The days the page opens: the shipped calendar (SPEC §1b), widened to every month that
// calendar/calendar.json lists (AEMO's later months, added with `import-aemo --calendar --add`
// before the page was built: days outside the split).
const dayRange = { first: '', last: '' };
async function loadDayRange() {
  Object.assign(dayRange, { first: catalog.first_day, last: catalog.last_day });
  try {
    const manifest = await fetchBody('calendar/calendar.json', 'json');
    for (const month of manifest.regions.flatMap((r) => Object.keys(r.months))) {
      const [year, m] = month.split('-').map(Number);
      const lastDay = new Date(Date.UTC(year, m, 0)).getUTCDate();
      if (`${month}-01` < dayRange.first) dayRange.first = `${month}-01`;
      if (`${month}-${lastDay}` > dayRange.last) dayRange.last = `${month}-${lastDay}`;
    }
  } catch { /* without the manifest the shipped calendar's range stands */ }
}

// Whether the chosen day is loaded; if not, its month is fetched and the run comes after.
function ensureMonthSync() {
  if (state.uploaded) return true;
  const date = $('date').value;
  if (!date) { showMessage('Date: choose a day.'); return false; }
  if (date < dayRange.first || date > dayRange.last) {
    showMessage(`Date: ${date} is outside the calendar (${dayRange.first} to ${dayRange.last}).`);
    return false;
  }
  const key = `${$('region').value}/${date.slice(0, 7)}`;
  if (date === catalog.date || months.get(key) === 'loaded') return true;
  ensureMonth($('region').value, date);
  showMessage(months.get(key) === 'missing' ? `Date: the data for ${key} could not be loaded.` : '');
  $('note').textContent = `Loading ${key}…`;
  return false;
}

let pending = 0;
let scheduled = false;
function scheduleRun() {
  cancelAnimationFrame(pending);
  scheduled = true;
  updateBusy();
  pending = requestAnimationFrame(() => { scheduled = false; run(); });
}

// `data-busy` on <body> is "true" while a run, a scheduled run or a fetch is pending: the page
// is idle, and shows its settings' result, when it is "false".
let loads = 0;
function loadStarted() {
  loads += 1;
  updateBusy();
  return () => { loads -= 1; updateBusy(); };
}
function updateBusy() { document.body.dataset.busy = String(Boolean(running) || scheduled || loads > 0); }

// --- Year at a glance: each day's battery value (grid-only less the optimum, no noise), which
// `trainer battery-value` precomputes into calendar/battery_value.json ------------------------
let batteryValues = null;   // the file, once fetched
const SVG = 'http://www.w3.org/2000/svg';
const PALETTE = ['#f7fcb9', '#addd8e', '#41ab5d', '#006837', '#00361c'];   // low to high value

function svgNode(name, attrs) {
  const node = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  return node;
}

function valueColor(v, top) {
  const x = Math.max(0, Math.min(1, v / top)) * (PALETTE.length - 1);
  const i = Math.min(PALETTE.length - 2, Math.floor(x));
  const mix = (a, b, f) => Math.round(a + (b - a) * f);
  const rgb = (hex) => [1, 3, 5].map((k) => parseInt(hex.slice(k, k + 2), 16));
  const [a, b] = [rgb(PALETTE[i]), rgb(PALETTE[i + 1])];
  return `rgb(${a.map((c, k) => mix(c, b[k], x - i)).join(',')})`;
}

// One row of weeks per year (Monday on top), a cell a day; validation days carry a dot and the
// test months sit under a label, as SPEC §1b splits them.
function renderYear() {
  const region = $('region').value;
  const values = batteryValues?.regions[region];
  $('year-region').textContent = region;
  if (!values) return;
  const first = new Date(`${batteryValues.first_day}T00:00:00Z`);
  const day = (i) => new Date(first.getTime() + i * 86400000);
  const iso = (d) => d.toISOString().slice(0, 10);
  const known = values.filter((v) => v !== null).sort((a, b) => a - b);
  const top = known[Math.floor(0.98 * (known.length - 1))] || 1;
  const cell = 12, left = 34, rowHeight = 8 * cell + 14;
  const years = [...new Set(values.map((_, i) => day(i).getUTCFullYear()))];
  const svg = svgNode('svg', { width: left + 54 * cell, height: years.length * rowHeight, role: 'img',
    'aria-label': `Battery value per day in ${region}, ${batteryValues.first_day} to ${batteryValues.last_day}` });
  years.forEach((year, row) => svg.append(Object.assign(svgNode('text', { x: 0, y: row * rowHeight + 4 * cell + 12 }), { textContent: String(year) })));
  const chosen = $('date').value;
  values.forEach((v, i) => {
    const d = day(i);
    const row = years.indexOf(d.getUTCFullYear());
    const jan1 = Date.UTC(d.getUTCFullYear(), 0, 1);
    const offset = (new Date(jan1).getUTCDay() + 6) % 7;          // Monday = 0
    const index = Math.round((d.getTime() - jan1) / 86400000) + offset;
    const [x, y] = [left + Math.floor(index / 7) * cell, row * rowHeight + 12 + (index % 7) * cell];
    const split = batteryValues.splits[Number(batteryValues.split_of_day[i])];
    const rect = svgNode('rect', { x, y, width: cell - 2, height: cell - 2, rx: 2, class: `day${iso(d) === chosen ? ' chosen' : ''}`,
      fill: v === null ? '#e4e4e4' : valueColor(v, top), 'data-date': iso(d) });
    const missing = split === 'outside' ? 'not imported' : 'left out at import';
    const label = split === 'outside' ? `${sideOfCalendar(iso(d))} the calendar, outside the split` : split;
    rect.append(Object.assign(svgNode('title', {}), { textContent: `${iso(d)} (${label}): ${v === null ? missing : `$${v.toFixed(0)}`}` }));
    svg.append(rect);
    if (d.getUTCDate() === 1) svg.append(Object.assign(svgNode('text', { x, y: row * rowHeight + 9 }), { textContent: d.toLocaleString('en', { month: 'short', timeZone: 'UTC' }) }));
    if (split === 'validation') svg.append(svgNode('circle', { cx: x + (cell - 2) / 2, cy: y + (cell - 2) / 2, r: 1.6, fill: '#fff', 'pointer-events': 'none' }));
  });
  $('year').replaceChildren(svg);
  const added = batteryValues.splits.includes('outside');
  $('year-legend').textContent = `Lightest: $0 a day; darkest: $${top.toFixed(0)} or more (the region's 98th percentile). `
    + `Grey: a day the import left out${added ? ', or of a month not imported' : ''}. A white dot: a validation day; January to April 2024 is the test period (SPEC §1b)`
    + (added ? `, and the days ${addedSides()} are months added to the calendar, outside the split.` : '.');
}

// A day outside the calendar (a month added with `import-aemo --calendar --add`) lies before or after it.
function sideOfCalendar(date) { return date < catalog.first_day ? 'before' : 'after'; }

// Where the year at a glance holds months added to the calendar: before it, after it, or both.
function addedSides() {
  const before = batteryValues.first_day < catalog.first_day && 'before the calendar';
  const after = batteryValues.last_day > catalog.last_day && 'after the test period';
  return [before, after].filter(Boolean).join(' and ');
}

async function loadBatteryValues() {
  try {
    batteryValues = await fetchBody('calendar/battery_value.json', 'json');
    renderYear();
  } catch (e) {
    $('year-legend').textContent = `The year at a glance could not be loaded (${e.message ?? e}).`;
  }
}

// --- URL state: every setting, so a teacher can share a link -------------------------------
const FIELDS = { region: 'region', date: 'date', dist: 'dist', envelope: 'envelope', seed: 'seed', soc0: 'soc0', capacity: 'capacity', power: 'power', efficiency: 'efficiency', preset: 'preset' };

function writeUrl() {
  const p = new URLSearchParams();
  for (const [key, id] of Object.entries(FIELDS)) p.set(key, $(id).value);
  if (state.tariffEdits.size) p.set('tariff', [...state.tariffEdits].map(([t, v]) => `${t}:${v}`).join(','));
  if ($('user-on').checked) p.set('user', (state.user ?? []).join(','));
  if ($('others-on').checked) p.set('others', '1');
  history.replaceState(null, '', `#${p}`);
}

function applySettings(p) {
  for (const [key, id] of Object.entries(FIELDS)) if (p.has(key)) $(id).value = p.get(key);
  state.tariffEdits = new Map();
  for (const pair of (p.get('tariff') ?? '').split(',').filter(Boolean)) {
    const [t, v] = pair.split(':').map(Number);
    if (Number.isInteger(t) && t >= 0 && t < INTERVALS && Number.isFinite(v)) state.tariffEdits.set(t, v);
  }
  $('user-on').checked = p.has('user');
  $('others-on').checked = p.has('others');
  const user = (p.get('user') ?? '').split(',').filter((s) => s !== '').map(Number);
  state.user = user.length === INTERVALS && user.every(Number.isFinite) ? user : null;
}

// --- Classroom helpers -------------------------------------------------------------------------
async function fillFromRule() {
  const low = numberField('rule-low', 'Charge below');
  const high = numberField('rule-high', 'Discharge above');
  const power = numberField('power', 'Power (kW)');
  state.user = (await forecastTariff($('region').value)).map((p) => (p <= low ? -power : p >= high ? power : 0));
  $('user-on').checked = true;
}

// The user's own day, in the CLI's day format; a bad file is refused by line and field and the
// page keeps what it showed.
async function uploadDay() {
  const file = $('day-file').files[0];
  if (!file) return;
  try {
    await sim.load_day_csv(await file.text(), file.name);
  } catch (e) {
    showMessage(`Your day: ${String(e.message ?? e)}`);
    return;
  }
  state.uploaded = file.name;
  nominalDays.delete(`upload:${file.name}`);   // the same name may hold a new file
  state.tariffEdits.clear();
  $('day-clear').hidden = false;
  run();
}

// Back from the user's own day to the AEMO day of the date field.
function leaveUpload() {
  state.uploaded = null;
  $('day-clear').hidden = true;
  $('day-file').value = '';
}

function download(name, text) {
  const url = URL.createObjectURL(new Blob([text], { type: 'text/csv' }));
  const a = Object.assign(document.createElement('a'), { href: url, download: name });
  document.body.append(a);
  a.click();
  a.remove();
  URL.revokeObjectURL(url);
}

async function exportCsv() {
  if (!last) return;
  const which = $('export-solver').value;
  if (which === 'realised day') {
    try {
      download(`${last.region}_realised_seed${$('seed').value}.csv`, await sim.realised_csv(await readOptions()));
    } catch (e) { showMessage(e instanceof SettingsError ? e.message : friendly(e)); }
    return;
  }
  const s = last.solvers.find((x) => x.solver === which);
  const rows = ['interval,start_h,tariff,demand_kw,pv_kw,grid_kw,battery_kw,proposed_battery_kw,soc_end,cumulative_cost,curtailed_kw,unserved_kw,correction'];
  s.grid_kw.forEach((g, t) => rows.push([t, t * last.dt_h, last.realised.tariff[t], last.realised.demand_kw[t], last.realised.pv_kw[t], g,
    s.battery_kw[t], s.proposed_battery_kw[t], s.soc[t + 1], s.cumulative_cost[t], s.curtailed_kw[t], s.unserved_kw[t],
    s.correction[t]].join(',')));
  download(`${last.region}_${which}.csv`, `${rows.join('\n')}\n`);
}

async function loadExercises() {
  try {
    const exercises = await (await fetch('exercises.json')).json();
    const select = $('exercise');
    for (const ex of exercises) select.append(new Option(ex.title, ex.id));
    select.addEventListener('change', () => {
      const ex = exercises.find((e) => e.id === select.value);
      $('exercise-text').textContent = ex ? `${ex.question} Look at: ${ex.look_at}` : '';
      if (ex) { applySettings(new URLSearchParams(ex.settings)); run(); }
    });
  } catch (e) {
    $('exercise-text').textContent = 'Exercises could not be loaded.';
  }
}

// The inputs' defaults and ranges from Rust's SystemConfig and its limits (index.html's
// values are only placeholders until the module has loaded).
function applyCatalog() {
  const inputs = { soc0: 'soc_initial', capacity: 'capacity_kwh', power: 'battery_power_kw', efficiency: 'eta_charge' };
  for (const [id, field] of Object.entries(inputs)) {
    const el = $(id);
    el.value = String(catalog.system[field]);
    const { min, max } = limitsOf(field);
    if (min !== undefined) el.min = String(min);
    if (Number.isFinite(max)) el.max = String(max);
  }
  $('envelope').value = String(catalog.default_envelope);
  Object.assign($('date'), { min: dayRange.first, max: dayRange.last, value: catalog.date });
  $('tariff-interval').max = String(INTERVALS - 1);
}

async function main() {
  catalog = await sim.catalog();
  INTERVALS = catalog.intervals;
  for (const r of catalog.regions) $('region').append(new Option(r, r));
  for (const d of catalog.distributions) $('dist').append(new Option(d, d));
  await loadDayRange();
  applyCatalog();
  $('dist').value = 'uniform';
  applySettings(new URLSearchParams(location.hash.slice(1)));
  document.querySelectorAll('#settings select, #settings input').forEach((el) => {
    if (!el.id.startsWith('tariff-') && !el.id.startsWith('rule-') && el.id !== 'exercise' && el.id !== 'export-solver' && el.id !== 'day-file') {
      el.addEventListener('change', () => { if (['preset', 'region', 'date'].includes(el.id)) state.tariffEdits.clear(); scheduleRun(); });
    }
  });
  $('tariff-set').addEventListener('click', () => {
    try {
      const t = numberField('tariff-interval', 'Interval', { min: 0, max: INTERVALS - 1, integer: true });
      state.tariffEdits.set(t, numberField('tariff-value', 'Price ($/kWh)'));
      run();
    } catch (e) { if (e instanceof SettingsError) showMessage(e.message); else throw e; }
  });
  $('rule-fill').addEventListener('click', async () => {
    try { await fillFromRule(); run(); } catch (e) { showMessage(e instanceof SettingsError ? e.message : friendly(e)); }
  });
  $('user-clear').addEventListener('click', () => { state.user = new Array(INTERVALS).fill(0); run(); });
  $('export').addEventListener('click', exportCsv);
  $('day-file').addEventListener('change', uploadDay);
  $('day-clear').addEventListener('click', () => { leaveUpload(); state.tariffEdits.clear(); run(); });
  $('share').addEventListener('click', async () => {
    try { await navigator.clipboard.writeText(location.href); showMessage(''); $('exercise-text').textContent = 'Link copied.'; }
    catch { $('exercise-text').textContent = location.href; }
  });
  window.addEventListener('resize', () => { chartKey = ''; if (last) buildCharts(last); });
  $('year').addEventListener('click', (event) => {
    const date = event.target.closest?.('rect.day')?.dataset.date;
    if (!date || (date === $('date').value && !state.uploaded)) return;
    $('date').value = date;
    leaveUpload();
    state.tariffEdits.clear();
    scheduleRun();
  });
  loadExercises();
  await run();
  // The first run has drawn every chart: this is "first plot" in BENCHMARKS.md.
  performance.mark('first-plot');
  loadBatteryValues();
  document.body.dataset.ready = 'true';
}

main().catch((e) => showMessage(`The simulator failed to start: ${e.message ?? e}`));
