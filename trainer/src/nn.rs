//! What the five agents are built from: named parameters in the policy file's layout, dense
//! layers on the fused kernels, the Q-network the off-policy agents share, and the replay
//! buffer. Each algorithm's own file holds only what its paper says.

use crate::kernels;
use anyhow::{Context, Result, bail};
use bess_core::policy::{ACTOR_HIDDEN_LAYERS, POLICY_FORMAT, POLICY_FORMAT_VERSION};
use candle_core::{Device, Tensor, Var};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};
use std::collections::BTreeMap;

/// All trainable and target tensors by name: the file format (`<net>.<layer>.weight|bias`).
#[derive(Default)]
pub struct Params {
    pub vars: BTreeMap<String, Var>,
}

impl Params {
    /// A dense layer with PyTorch's default init, `U(-1/sqrt(in), 1/sqrt(in))`, from our RNG.
    pub fn linear(
        &mut self,
        name: &str,
        inputs: usize,
        outputs: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Dense> {
        self.linear_scaled(name, inputs, outputs, 1.0, rng)
    }

    /// As `linear`, every weight and bias then multiplied by `scale`.
    pub fn linear_scaled(
        &mut self,
        name: &str,
        inputs: usize,
        outputs: usize,
        scale: f32,
        rng: &mut ChaCha8Rng,
    ) -> Result<Dense> {
        let bound = 1.0 / (inputs as f32).sqrt();
        let mut draw = |n: usize| -> Vec<f32> {
            (0..n)
                .map(|_| rng.random_range(-bound..bound) * scale)
                .collect()
        };
        let weight = Var::from_tensor(&Tensor::from_vec(
            draw(outputs * inputs),
            (outputs, inputs),
            &Device::Cpu,
        )?)?;
        let bias = Var::from_tensor(&Tensor::from_vec(draw(outputs), outputs, &Device::Cpu)?)?;
        let layer = Dense {
            weight: weight.as_tensor().clone(),
            bias: bias.as_tensor().reshape((1, outputs))?,
        };
        self.vars.insert(format!("{name}.weight"), weight);
        self.vars.insert(format!("{name}.bias"), bias);
        Ok(layer)
    }

    /// The actor's hidden layers (`ACTOR_HIDDEN_LAYERS`), `obs_len` inputs to `hidden` widths.
    pub fn actor_hidden(
        &mut self,
        obs_len: usize,
        hidden: &[usize],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<Dense>> {
        let mut layers = Vec::new();
        let mut inputs = obs_len;
        for (name, &width) in ACTOR_HIDDEN_LAYERS.iter().zip(hidden) {
            layers.push(self.linear(name, inputs, width, rng)?);
            inputs = width;
        }
        Ok(layers)
    }

    pub fn with_prefix(&self, prefix: &str) -> Vec<Var> {
        self.vars
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(_, v)| v.clone())
            .collect()
    }

    /// `(target, source)` pairs of `<net>_target.*` and `<net>.*`, each target set to its
    /// source: the targets start as copies.
    pub fn target_pairs(&self, nets: &[&str]) -> Result<Vec<(Var, Var)>> {
        let mut pairs = Vec::new();
        for net in nets {
            for (name, source) in self
                .vars
                .iter()
                .filter(|(k, _)| k.starts_with(&format!("{net}.")))
            {
                let target = &self.vars[&name.replacen(net, &format!("{net}_target"), 1)];
                target.set(source.as_tensor())?;
                pairs.push((target.clone(), source.clone()));
            }
        }
        Ok(pairs)
    }

    pub fn parameter_count(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// Every tensor as safetensors, with `metadata` and the policy format's name and version.
    pub fn to_safetensors(&self, metadata: BTreeMap<String, String>) -> Result<Vec<u8>> {
        let mut bytes: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (name, var) in &self.vars {
            let values: Vec<f32> = var.as_tensor().flatten_all()?.to_vec1()?;
            bytes.push((
                name.clone(),
                var.dims().to_vec(),
                values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ));
        }
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
            .iter()
            .map(|(name, shape, data)| {
                Ok((
                    name.clone(),
                    safetensors::tensor::TensorView::new(
                        safetensors::Dtype::F32,
                        shape.clone(),
                        data,
                    )?,
                ))
            })
            .collect::<Result<_, safetensors::SafeTensorError>>()?;
        let mut info: std::collections::HashMap<String, String> = metadata.into_iter().collect();
        info.insert("format".into(), POLICY_FORMAT.into());
        info.insert("format_version".into(), POLICY_FORMAT_VERSION.to_string());
        sorted_header(safetensors::tensor::serialize(views, Some(info))?)
    }

    /// Load every tensor back (bit-exact) from `to_safetensors` output.
    pub fn load_safetensors(&self, bytes: &[u8], file: &str) -> Result<()> {
        let tensors = safetensors::SafeTensors::deserialize(bytes)
            .with_context(|| format!("{file}: not a safetensors file"))?;
        for (name, var) in &self.vars {
            let view = tensors
                .tensor(name)
                .with_context(|| format!("{file}: tensor `{name}` is missing"))?;
            if view.shape() != var.dims() || view.dtype() != safetensors::Dtype::F32 {
                bail!(
                    "{file}: tensor `{name}` is {:?} {:?}, expected F32 {:?}",
                    view.dtype(),
                    view.shape(),
                    var.dims()
                );
            }
            let values: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            var.set(&Tensor::from_vec(values, view.shape(), &Device::Cpu)?)?;
        }
        Ok(())
    }

    /// Whether every tensor of `other` has the same bits.
    pub fn bits_equal(&self, other: &Params) -> Result<bool> {
        for (name, var) in &self.vars {
            let Some(theirs) = other.vars.get(name) else {
                return Ok(false);
            };
            let a: Vec<f32> = var.as_tensor().flatten_all()?.to_vec1()?;
            let b: Vec<f32> = theirs.as_tensor().flatten_all()?.to_vec1()?;
            if a.len() != b.len() || a.iter().zip(&b).any(|(x, y)| x.to_bits() != y.to_bits()) {
                return Ok(false);
            }
        }
        Ok(self.vars.len() == other.vars.len())
    }
}

/// A dense layer `x W^T + b` (PyTorch's layout), run by the fused `kernels::dense`.
pub struct Dense {
    pub weight: Tensor,
    /// `(1, outputs)`, a view of the stored bias.
    pub bias: Tensor,
}

impl Dense {
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(kernels::dense(x, &self.weight, &self.bias)?)
    }

    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        Ok(kernels::dense_relu(x, &self.weight, &self.bias)?)
    }

    /// The layer with its weights held fixed: gradients flow to `x` only.
    pub fn forward_frozen(&self, x: &Tensor) -> Result<Tensor> {
        Ok(kernels::dense(
            x,
            &self.weight.detach(),
            &self.bias.detach(),
        )?)
    }

    pub fn forward_relu_frozen(&self, x: &Tensor) -> Result<Tensor> {
        Ok(kernels::dense_relu(
            x,
            &self.weight.detach(),
            &self.bias.detach(),
        )?)
    }
}

/// The hidden layers' ReLU stack.
pub fn forward_hidden(layers: &[Dense], obs: &Tensor) -> Result<Tensor> {
    let mut x = obs.clone();
    for layer in layers {
        x = layer.forward_relu(&x)?;
    }
    Ok(x)
}

/// `Q(s, a)`: CleanRL's `SoftQNetwork` (SAC) and `QNetwork` (DDPG, TD3), one architecture.
pub struct QNetwork {
    layers: [Dense; 3],
}

impl QNetwork {
    pub fn new(
        params: &mut Params,
        prefix: &str,
        inputs: usize,
        hidden: &[usize],
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        Ok(Self {
            layers: [
                params.linear(&format!("{prefix}.fc1"), inputs, hidden[0], rng)?,
                params.linear(&format!("{prefix}.fc2"), hidden[0], hidden[1], rng)?,
                params.linear(&format!("{prefix}.fc3"), hidden[1], 1, rng)?,
            ],
        })
    }

    pub fn forward(&self, obs: &Tensor, action: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[obs, action], 1)?;
        let x = self.layers[0].forward_relu(&x)?;
        let x = self.layers[1].forward_relu(&x)?;
        self.layers[2].forward(&x)
    }

    /// `Q(s, a)` as a fixed function of `a`, for the actor's loss: the critics' weights are not
    /// the actor's to change, so their gradients need not be computed.
    pub fn forward_frozen(&self, obs: &Tensor, action: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[obs, action], 1)?;
        let x = self.layers[0].forward_relu_frozen(&x)?;
        let x = self.layers[1].forward_relu_frozen(&x)?;
        self.layers[2].forward_frozen(&x)
    }
}

/// Floating-point operations of an MLP's matrix products (`widths[0]` inputs through to
/// `widths[last]` outputs) at `batch` rows, counted as `2 m k n` per dense layer: what the
/// compute ceilings of BENCHMARKS.md divide by the measured matmul rate. Element-wise work
/// is a few per cent more and not counted.
#[derive(Clone, Copy, Debug)]
pub struct MlpFlop {
    pub forward: f64,
    /// The first layer's share of `forward`.
    first: f64,
}

impl MlpFlop {
    pub fn new(widths: &[usize], batch: usize) -> Self {
        let products: Vec<f64> = widths
            .windows(2)
            .map(|w| 2.0 * (batch * w[0] * w[1]) as f64)
            .collect();
        Self {
            forward: products.iter().sum(),
            first: products[0],
        }
    }

    /// Forward, then backward for every weight and for the input of every layer but the
    /// first (nothing upstream needs the network's input gradient).
    pub fn train(&self) -> f64 {
        2.0 * self.forward + (self.forward - self.first)
    }

    /// Forward, then backward for the inputs only: a network held fixed in another's loss
    /// (the critics in the actor's), whose gradient must reach its first layer's input.
    pub fn through(&self) -> f64 {
        2.0 * self.forward
    }
}

/// `obs -> hidden... -> outputs`.
pub fn widths(obs_len: usize, hidden: &[usize], outputs: usize) -> Vec<usize> {
    std::iter::once(obs_len)
        .chain(hidden.iter().copied())
        .chain(std::iter::once(outputs))
        .collect()
}

/// A `(rows, cols)` tensor of standard normal draws from `rng`.
pub fn standard_normal(rng: &mut ChaCha8Rng, rows: usize, cols: usize) -> Result<Tensor> {
    let values = standard_normal_values(rng, rows * cols);
    Ok(Tensor::from_vec(values, (rows, cols), &Device::Cpu)?)
}

/// `count` standard normal draws from `rng`, as `standard_normal` draws them.
pub fn standard_normal_values(rng: &mut ChaCha8Rng, count: usize) -> Vec<f32> {
    (0..count)
        .map(|_| StandardNormal.sample(&mut *rng))
        .collect()
}

/// `rows` actions drawn uniformly from [-1, 1]^cols, row by row: the off-policy agents'
/// warm-up before learning starts.
pub fn uniform_actions(rng: &mut ChaCha8Rng, rows: usize, cols: usize) -> Vec<Vec<f64>> {
    (0..rows)
        .map(|_| (0..cols).map(|_| rng.random_range(-1.0..=1.0)).collect())
        .collect()
}

/// Row-major f32 `values` as f64 rows of `cols` (a hand-written update's actions).
pub fn rows_of(values: &[f32], cols: usize) -> Vec<Vec<f64>> {
    values
        .chunks_exact(cols)
        .map(|row| row.iter().map(|&v| f64::from(v)).collect())
        .collect()
}

/// Observations (f64, one row each) as an f32 batch.
pub fn batch(rows: &[Vec<f64>], width: usize) -> Result<Tensor> {
    Ok(Tensor::from_vec(
        flat(rows),
        (rows.len(), width),
        &Device::Cpu,
    )?)
}

/// f64 rows as one row-major f32 buffer (what the hand-written updates act on).
pub fn flat(rows: &[Vec<f64>]) -> Vec<f32> {
    rows.iter().flatten().map(|&x| x as f32).collect()
}

/// A batch's rows back as f64.
pub fn rows(t: &Tensor) -> Result<Vec<Vec<f64>>> {
    Ok(t.to_vec2::<f32>()?
        .into_iter()
        .map(|r| r.into_iter().map(f64::from).collect())
        .collect())
}

/// One environment step as an agent learns from it. The action is the agent's own, before the
/// safety layer changed anything.
pub struct Transition<'a> {
    pub obs: &'a [f64],
    pub action: &'a [f64],
    /// The forecast day's optimal action at `obs`'s state (zeros when nobody asked for it).
    pub demo_action: &'a [f64],
    /// What each action of `REGRET_ACTIONS` would cost against that optimal one, in the
    /// reward's units (empty when nobody asked for it).
    pub demo_regrets: &'a [f64],
    pub reward: f64,
    pub next_obs: &'a [f64],
    /// The next state is the day's end: nothing to bootstrap past it. (The environment never
    /// truncates: every episode is a whole day.)
    pub terminated: bool,
}

/// Transitions as the off-policy agents replay them.
pub struct ReplayBuffer {
    obs_len: usize,
    action_len: usize,
    capacity: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<f32>,
    /// The imitation target of `SacConfig::demo_weight`; zeros when it is off.
    demo_actions: Vec<f32>,
    /// `Transition::demo_regrets`, `regret_len` a row (0 when `SacConfig::regret_weight` is off).
    demo_regrets: Vec<f32>,
    regret_len: usize,
    rewards: Vec<f32>,
    /// 1 where the next state is terminal (the day's end): no bootstrap past it.
    terminations: Vec<f32>,
    len: usize,
    cursor: usize,
}

impl ReplayBuffer {
    pub fn new(capacity: usize, obs_len: usize, action_len: usize, regret_len: usize) -> Self {
        Self {
            obs_len,
            action_len,
            capacity,
            obs: vec![0.0; capacity * obs_len],
            next_obs: vec![0.0; capacity * obs_len],
            actions: vec![0.0; capacity * action_len],
            demo_actions: vec![0.0; capacity * action_len],
            demo_regrets: vec![0.0; capacity * regret_len],
            regret_len,
            rewards: vec![0.0; capacity],
            terminations: vec![0.0; capacity],
            len: 0,
            cursor: 0,
        }
    }

    /// Store `t`, over the oldest row once the buffer is full; returns the row it went to.
    pub fn add(&mut self, t: &Transition<'_>) -> usize {
        let i = self.cursor;
        let (o, a) = (self.obs_len, self.action_len);
        let copy = |dst: &mut [f32], src: &[f64]| {
            for (d, s) in dst.iter_mut().zip(src) {
                *d = *s as f32;
            }
        };
        copy(&mut self.obs[i * o..(i + 1) * o], t.obs);
        copy(&mut self.next_obs[i * o..(i + 1) * o], t.next_obs);
        copy(&mut self.actions[i * a..(i + 1) * a], t.action);
        copy(&mut self.demo_actions[i * a..(i + 1) * a], t.demo_action);
        let r = self.regret_len;
        copy(&mut self.demo_regrets[i * r..(i + 1) * r], t.demo_regrets);
        self.rewards[i] = t.reward as f32;
        self.terminations[i] = f32::from(u8::from(t.terminated));
        self.cursor = (self.cursor + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        i
    }

    /// `batch` transitions drawn uniformly.
    pub fn sample(&self, batch: usize, rng: &mut ChaCha8Rng) -> Result<Batch> {
        let picks = self.uniform_rows(batch, rng);
        self.gather(&picks)
    }

    /// `count` rows drawn uniformly from those stored.
    pub fn uniform_rows(&self, count: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
        (0..count).map(|_| rng.random_range(0..self.len)).collect()
    }

    /// The transitions of rows `picks`, in that order.
    pub fn gather(&self, picks: &[usize]) -> Result<Batch> {
        let (o, a, batch) = (self.obs_len, self.action_len, picks.len());
        let values = self.gather_values(picks);
        let dev = &Device::Cpu;
        let r = self.regret_len;
        Ok(Batch {
            obs: Tensor::from_vec(values.obs, (batch, o), dev)?,
            actions: Tensor::from_vec(values.actions, (batch, a), dev)?,
            rewards: Tensor::from_vec(values.rewards, (batch, 1), dev)?,
            next_obs: Tensor::from_vec(values.next_obs, (batch, o), dev)?,
            terminations: Tensor::from_vec(values.terminations, (batch, 1), dev)?,
            demo_actions: Tensor::from_vec(values.demo_actions, (batch, a), dev)?,
            demo_regrets: (r > 0)
                .then(|| Tensor::from_vec(values.demo_regrets, (batch, r), dev))
                .transpose()?,
        })
    }

    /// `gather`'s rows as plain row-major values (the hand-written SAC update's input).
    pub fn gather_values(&self, picks: &[usize]) -> BatchValues {
        // Row by row with `extend_from_slice` (a memcpy each): gathering through
        // `flat_map(..).collect()` was 5 % of a SAC step.
        let gather = |source: &[f32], width: usize| -> Vec<f32> {
            let mut rows = Vec::with_capacity(picks.len() * width);
            for &i in picks {
                rows.extend_from_slice(&source[i * width..(i + 1) * width]);
            }
            rows
        };
        let (o, a) = (self.obs_len, self.action_len);
        BatchValues {
            obs: gather(&self.obs, o),
            actions: gather(&self.actions, a),
            rewards: gather(&self.rewards, 1),
            next_obs: gather(&self.next_obs, o),
            terminations: gather(&self.terminations, 1),
            demo_actions: gather(&self.demo_actions, a),
            demo_regrets: gather(&self.demo_regrets, self.regret_len),
        }
    }
}

/// A `Batch` as row-major f32 values (`demo_regrets` empty when the buffer keeps none).
pub struct BatchValues {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub terminations: Vec<f32>,
    pub demo_actions: Vec<f32>,
    pub demo_regrets: Vec<f32>,
}

/// Transitions drawn from a `ReplayBuffer`, one row each.
pub struct Batch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub next_obs: Tensor,
    pub terminations: Tensor,
    pub demo_actions: Tensor,
    /// `Transition::demo_regrets`, when the buffer keeps them.
    pub demo_regrets: Option<Tensor>,
}

/// The battery actions (the agent's units, `[-1, 1]`) whose regrets a demonstration tabulates:
/// a grid fine enough (0.05, 60 kW at the shipped headroom) that the interpolated regret's
/// minimum sits beside the optimum's own action.
pub const REGRET_ACTIONS: usize = 41;

/// The `k`-th of the `REGRET_ACTIONS` grid.
pub fn regret_action(k: usize) -> f64 {
    -1.0 + 2.0 * k as f64 / (REGRET_ACTIONS - 1) as f64
}

/// The regret at each row's `action` (`(batch, 1)`, in `[-1, 1]`) read off its table
/// (`(batch, REGRET_ACTIONS)`) by linear interpolation between grid actions: differentiable
/// in `action`, its slope the money a unit of action costs there.
pub fn interpolate_regret(action: &Tensor, regrets: &Tensor) -> Result<Tensor> {
    let grid: Vec<f32> = (0..REGRET_ACTIONS)
        .map(|k| regret_action(k) as f32)
        .collect();
    let grid = Tensor::from_vec(grid, (1, REGRET_ACTIONS), action.device())?;
    let spacing = 2.0 / (REGRET_ACTIONS - 1) as f64;
    // Hat functions: 1 at their grid action, 0 a spacing away; they sum to 1 on [-1, 1].
    let hats = action
        .broadcast_sub(&grid)?
        .abs()?
        .affine(-1.0 / spacing, 1.0)?
        .relu()?;
    Ok((hats * regrets)?.sum_keepdim(1)?)
}

/// `SacConfig::demo_nearest_optimal`'s imitation targets, `(batch, 1)`: for each row, of the
/// DP's own action and the grid actions whose regret is within `share` of the row's range above
/// its least, the one nearest the row's `action` (the actor's, detached). A row with one optimal
/// move gets about the DP's action; a row with two (a ridge between) the side the actor is on.
pub fn nearest_optimal_targets(
    action: &Tensor,
    demo_actions: &Tensor,
    regrets: &Tensor,
    share: f64,
) -> Result<Tensor> {
    let actions = action.detach().flatten_all()?.to_vec1::<f32>()?;
    let demos = demo_actions.flatten_all()?.to_vec1::<f32>()?;
    let table = regrets.to_vec2::<f32>()?;
    let targets: Vec<f32> = actions
        .iter()
        .zip(&demos)
        .zip(&table)
        .map(|((&a, &demo), row)| nearest_optimal(a, demo, row, share as f32))
        .collect();
    Ok(Tensor::from_vec(
        targets,
        demo_actions.shape(),
        demo_actions.device(),
    )?)
}

/// One row of `nearest_optimal_targets` (the hand-written update calls it row by row).
pub(crate) fn nearest_optimal(action: f32, demo: f32, regrets: &[f32], share: f32) -> f32 {
    let least = regrets.iter().copied().fold(f32::INFINITY, f32::min);
    let most = regrets.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let bound = least + share * (most - least);
    let grid = (0..regrets.len()).map(|k| regret_action(k) as f32);
    grid.zip(regrets)
        .filter(|&(_, &r)| r <= bound)
        .map(|(a, _)| a)
        .fold(demo, |best, a| {
            if (a - action).abs() < (best - action).abs() {
                a
            } else {
                best
            }
        })
}

/// The safetensors crate writes the header's metadata from a `HashMap`, so two identical
/// trainings gave files whose header keys came in different orders. Rewrite the header with
/// its keys sorted (serde_json's maps are ordered by key), space-padded to a multiple of 8 bytes
/// as the crate pads it; tensor offsets count from the end of the header, so the data is
/// untouched. The same weights are then the same bytes, which `sha256sum` can check.
pub(crate) fn sorted_header(file: Vec<u8>) -> Result<Vec<u8>> {
    let len_bytes: [u8; 8] = file
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .context("safetensors output shorter than its header length")?;
    let len = usize::try_from(u64::from_le_bytes(len_bytes))?;
    let header = file
        .get(8..8 + len)
        .context("safetensors output shorter than its header")?;
    let header: serde_json::Value = serde_json::from_slice(header)?;
    let mut text = serde_json::to_vec(&header)?;
    text.resize(text.len().div_ceil(8) * 8, b' ');
    let mut out = Vec::with_capacity(8 + text.len() + file.len() - 8 - len);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&file[8 + len..]);
    Ok(out)
}
