// The simulator off the main thread. The page posts `{ id, method, args }`; this worker calls
// that method of the wasm Simulator and posts `{ id, value }`, or `{ id, error }` with the
// error's message and the `field` Rust named. Solving never blocks the page, whatever the
// tariff or the battery typed in.
import init, { Simulator } from './pkg/bess_wasm.js';

// What the page may call: the Simulator's methods (crates/bess-wasm/src/lib.rs).
const METHODS = new Set(['catalog', 'day', 'uploaded_day', 'run', 'load_policy', 'load_month', 'load_adam',
  'load_day_csv', 'realised_csv', 'policy_names']);
const simulator = init().then(() => new Simulator());

self.onmessage = async ({ data: { id, method, args } }) => {
  try {
    if (!METHODS.has(method)) throw new Error(`the simulator has no method “${method}”`);
    const sim = await simulator;
    self.postMessage({ id, value: sim[method](...args) });
  } catch (e) {
    self.postMessage({ id, error: { message: String(e?.message ?? e), field: e?.field } });
  }
};
