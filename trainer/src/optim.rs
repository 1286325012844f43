//! Adam and the Polyak average as in-place candle ops.
//!
//! candle-nn's `AdamW::step` is fifteen tensor ops and three copies per variable, each
//! allocating a fresh tensor, and SAC updates 21 small variables every step: doing it in place
//! takes 15 % off a step's time (`perf record`, BENCHMARKS.md). [`Adam`] does the same
//! arithmetic, in the same order and rounding, as three passes that write into the moments and
//! the variable: its steps are bit-identical to `AdamW`'s (the test below checks it), so trained
//! weights do not change; a moment that decays into the subnormal range is stored as 0 (see
//! `Moment`). [`polyak_update`] does the same for the target critics'
//! `tau θ + (1 − tau) θ_targ`.

use crate::kernels::{contiguous_f32, contiguous_f32_mut};
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp2, InplaceOp3, Layout, Result, Tensor, Var};
use candle_nn::{Optimizer, ParamsAdamW};

/// Adam (with AdamW's decoupled weight decay, 0 for plain Adam), updating in place.
pub struct Adam {
    /// Each variable with its first and second moments.
    vars: Vec<(Var, Tensor, Tensor)>,
    step_t: usize,
    params: ParamsAdamW,
}

impl Adam {
    /// Plain Adam at `lr` with the usual settings (β 0.9 / 0.999, ε 1e-8, no weight decay), as
    /// SAC and the paper's Adam reference use it.
    pub fn plain(vars: Vec<Var>, lr: f64) -> Result<Self> {
        <Self as Optimizer>::new(vars, plain_settings(lr))
    }
}

/// Adam's usual settings at `lr`: β 0.9 / 0.999, ε 1e-8, no weight decay.
fn plain_settings(lr: f64) -> ParamsAdamW {
    ParamsAdamW {
        lr,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 0.0,
    }
}

/// [`Adam::plain`] over one flat buffer of parameters (the hand-written SAC update keeps each
/// network in one), element by element the same arithmetic.
pub struct SliceAdam {
    m: Vec<f32>,
    v: Vec<f32>,
    step_t: usize,
    params: ParamsAdamW,
}

impl SliceAdam {
    pub fn plain(len: usize, lr: f64) -> Self {
        Self {
            m: vec![0.0; len],
            v: vec![0.0; len],
            step_t: 0,
            params: plain_settings(lr),
        }
    }

    /// One step of `theta` along its gradient `g` (both `len` long): `Adam`'s three passes as
    /// one, element by element the same operations.
    pub fn step(&mut self, theta: &mut [f32], g: &[f32]) {
        assert_eq!((theta.len(), g.len()), (self.m.len(), self.m.len()));
        self.step_t += 1;
        let update = Update::at(&self.params, self.step_t).in_f32();
        let (beta1, beta2) = (betas(self.params.beta1), betas(self.params.beta2));
        let (m, v) = (&mut self.m, &mut self.v);
        crate::dense::wide(move || {
            for (((theta, &g), m), v) in theta.iter_mut().zip(g).zip(m).zip(v) {
                *m = moment(*m, g, beta1);
                *v = moment(*v, g * g, beta2);
                *theta = update.apply_one(*theta, *m, *v);
            }
        });
    }

    pub fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr;
    }
}

impl Optimizer for Adam {
    type Config = ParamsAdamW;

    fn new(vars: Vec<Var>, params: ParamsAdamW) -> Result<Self> {
        let vars = vars
            .into_iter()
            .filter(|var| var.dtype().is_float())
            .map(|var| {
                let m = Tensor::zeros(var.shape(), var.dtype(), var.device())?;
                let v = Tensor::zeros(var.shape(), var.dtype(), var.device())?;
                Ok((var, m, v))
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            vars,
            step_t: 0,
            params,
        })
    }

    fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_t += 1;
        let p = &self.params;
        let update = Update::at(p, self.step_t);
        for (theta, m, v) in &self.vars {
            if let Some(g) = grads.get(theta) {
                let g = g.contiguous()?;
                m.inplace_op2(
                    &g,
                    &Moment {
                        beta: p.beta1,
                        square: false,
                    },
                )?;
                v.inplace_op2(
                    &g,
                    &Moment {
                        beta: p.beta2,
                        square: true,
                    },
                )?;
                theta.as_tensor().inplace_op3(m, v, &update)?;
            }
        }
        Ok(())
    }

    fn learning_rate(&self) -> f64 {
        self.params.lr
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr
    }
}

/// RMSprop as PyTorch writes it (no momentum, not centred), SB3's A2C optimiser:
/// `v ← alpha v + (1 − alpha) g²`, `θ ← θ − lr g / (sqrt(v) + eps)`.
pub struct RmsProp {
    vars: Vec<(Var, Tensor)>,
    lr: f64,
    alpha: f64,
    eps: f64,
}

impl RmsProp {
    pub fn new(vars: Vec<Var>, lr: f64, alpha: f64, eps: f64) -> Result<Self> {
        let vars = vars
            .into_iter()
            .map(|var| {
                let v = Tensor::zeros(var.shape(), var.dtype(), var.device())?;
                Ok((var, v))
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            vars,
            lr,
            alpha,
            eps,
        })
    }

    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        for (theta, v) in &mut self.vars {
            if let Some(g) = grads.get(theta) {
                *v = ((&*v * self.alpha)? + (g.sqr()? * (1.0 - self.alpha))?)?;
                let step = (g / (v.sqrt()? + self.eps)?)?;
                theta.set(&(theta.as_tensor() - (step * self.lr)?)?)?;
            }
        }
        Ok(())
    }
}

/// Scale `grads` of `vars` so their joint L2 norm is at most `max_norm` (PyTorch's
/// `clip_grad_norm_`, which SB3's PPO and A2C call with 0.5). Returns the norm before.
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> Result<f64> {
    let mut total = 0.0f64;
    for var in vars {
        if let Some(g) = grads.get(var) {
            total += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
        }
    }
    let norm = total.sqrt();
    if let Some(scale) = clip_scale(norm, max_norm) {
        for var in vars {
            if let Some(g) = grads.get(var) {
                let clipped = (g * scale)?;
                grads.insert(var, clipped);
            }
        }
    }
    Ok(norm)
}

/// The factor that brings gradients of global norm `norm` down to `max_norm` (torch's
/// `clip_grad_norm_`: `max_norm / (norm + 1e-6)`), when it is below 1.
fn clip_scale(norm: f64, max_norm: f64) -> Option<f64> {
    let scale = max_norm / (norm + 1e-6);
    (scale < 1.0).then_some(scale)
}

/// [`clip_grad_norm`] on plain gradient buffers (the hand-written PPO update): each buffer's
/// sum of squares in f32 ([`sum_of_squares`]), their total in f64, then every element scaled
/// as candle's `g * scale` scales it. Returns the norm before clipping.
pub fn clip_slices_norm(grads: &mut [&mut [f32]], max_norm: f64) -> f64 {
    let total: f64 = grads.iter().map(|g| f64::from(sum_of_squares(g))).sum();
    let norm = total.sqrt();
    if let Some(scale) = clip_scale(norm, max_norm) {
        let scale = scale as f32;
        for g in grads.iter_mut() {
            for x in g.iter_mut() {
                *x = *x * scale + 0.0;
            }
        }
    }
    norm
}

/// `Σ x²` in sixteen running sums, element `i` into sum `i mod 16`, added in order at the end.
///
/// Why not one running sum: each addition would wait for the last (four cycles), and over
/// PPO's 9,603 parameters, once a minibatch, that was 7 % of a hand-written PPO step (`perf
/// annotate`). Sixteen sums are two AVX registers' worth; the result differs from a
/// sequential sum by rounding only (and is, if anything, the more accurate).
pub fn sum_of_squares(x: &[f32]) -> f32 {
    const LANES: usize = 16;
    // `inline(always)`: without it LLVM kept this closure out of `wide`'s AVX2 copy, as SSE
    // code (`perf annotate`).
    crate::dense::wide(
        #[inline(always)]
        move || {
            let mut sums = [0.0f32; LANES];
            let chunks = x.chunks_exact(LANES);
            let rest = chunks.remainder();
            for chunk in chunks {
                for (s, v) in sums.iter_mut().zip(chunk) {
                    *s += v * v;
                }
            }
            for (s, v) in sums.iter_mut().zip(rest) {
                *s += v * v;
            }
            sums.iter().sum()
        },
    )
}

/// `target ← tau source + (1 − tau) target`, as candle computes `source * tau + target * (1 − tau)`.
pub fn polyak_update(target: &Var, source: &Var, tau: f64) -> Result<()> {
    target
        .as_tensor()
        .inplace_op2(&source.as_tensor().contiguous()?, &Polyak { tau })
}

fn same_len(op: &str, a: usize, b: usize) -> Result<()> {
    if a != b {
        candle_core::bail!("{op}: {a} elements against {b}");
    }
    Ok(())
}

// Every `x * c + 0.0` below is candle's `Tensor * f64` (an affine op with add 0), kept so the
// rounding, and the sign of a zero, is the same as `AdamW`'s.

/// `m ← beta m + (1 − beta) g`, or the same of `g²` for the second moment, with a moment below
/// f32's smallest normal number stored as 0.
///
/// Why the flush: the moments of a weight whose gradient is (nearly) always zero, such as one
/// feeding a ReLU unit that never fires, decay geometrically through the subnormal range, and
/// x86 takes a microcode assist of about a hundred cycles on every operation with a subnormal
/// operand. Before the flush Adam's update pass was 11 % of a SAC step and after it 1 %
/// (`perf record`, BENCHMARKS.md). The weights do not change: a moment under 1.2e-38 moves its
/// weight by at most `lr × 1.2e-38 / eps`, about 1e-33, far below half an ulp of any weight
/// not itself that small, and `sqrt(v̂) + eps` is `eps` to the last bit for any `v` that small.
/// Trained policies came out byte-identical with and without it (BENCHMARKS.md).
struct Moment {
    beta: f64,
    square: bool,
}

impl InplaceOp2 for Moment {
    fn name(&self) -> &'static str {
        "adam-moment"
    }

    fn cpu_fwd(&self, m: &mut CpuStorage, ml: &Layout, g: &CpuStorage, gl: &Layout) -> Result<()> {
        let m = contiguous_f32_mut(m, ml, self.name())?;
        let g = contiguous_f32(g, gl, self.name())?;
        same_len(self.name(), m.len(), g.len())?;
        adam_moment(m, g, self.beta, self.square);
        Ok(())
    }
}

/// `Moment` on plain slices (the hand-written SAC update calls it too).
pub(crate) fn adam_moment(m: &mut [f32], g: &[f32], beta: f64, square: bool) {
    let beta = betas(beta);
    crate::dense::wide(move || {
        for (m, &g) in m.iter_mut().zip(g) {
            *m = moment(*m, if square { g * g } else { g }, beta);
        }
    });
}

/// `(beta, 1 − beta)` in f32, as `adam_moment` multiplies by them.
fn betas(beta: f64) -> (f32, f32) {
    (beta as f32, (1.0 - beta) as f32)
}

/// One element of `adam_moment`: `g` already squared for the second moment.
#[inline(always)]
fn moment(m: f32, g: f32, (beta, rest): (f32, f32)) -> f32 {
    flush_subnormal((m * beta + 0.0) + (g * rest + 0.0))
}

/// `x`, or 0 where `x` is subnormal (see `Moment`).
#[inline(always)]
fn flush_subnormal(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE { 0.0 } else { x }
}

/// `θ ← θ (1 − lr λ) − lr m̂ / (√v̂ + eps)` with the bias-corrected moments.
struct Update {
    scale_m: f64,
    scale_v: f64,
    decay: f64,
    lr: f64,
    eps: f64,
}

impl InplaceOp3 for Update {
    fn name(&self) -> &'static str {
        "adam-update"
    }

    fn cpu_fwd(
        &self,
        theta: &mut CpuStorage,
        tl: &Layout,
        m: &CpuStorage,
        ml: &Layout,
        v: &CpuStorage,
        vl: &Layout,
    ) -> Result<()> {
        let theta = contiguous_f32_mut(theta, tl, self.name())?;
        let m = contiguous_f32(m, ml, self.name())?;
        let v = contiguous_f32(v, vl, self.name())?;
        same_len(self.name(), theta.len(), m.len())?;
        same_len(self.name(), theta.len(), v.len())?;
        self.apply(theta, m, v);
        Ok(())
    }
}

impl Update {
    /// The bias corrections and step size of Adam's step number `step_t` (from 1).
    fn at(p: &ParamsAdamW, step_t: usize) -> Self {
        Self {
            scale_m: 1.0 / (1.0 - p.beta1.powi(step_t as i32)),
            scale_v: 1.0 / (1.0 - p.beta2.powi(step_t as i32)),
            decay: 1.0 - p.lr * p.weight_decay,
            lr: p.lr,
            eps: p.eps,
        }
    }

    fn apply(&self, theta: &mut [f32], m: &[f32], v: &[f32]) {
        let update = self.in_f32();
        crate::dense::wide(move || {
            for ((theta, &m), &v) in theta.iter_mut().zip(m).zip(v) {
                *theta = update.apply_one(*theta, m, v);
            }
        });
    }

    fn in_f32(&self) -> UpdateF32 {
        UpdateF32 {
            scale_m: self.scale_m as f32,
            scale_v: self.scale_v as f32,
            decay: self.decay as f32,
            lr: self.lr as f32,
            eps: self.eps as f32,
        }
    }
}

/// `Update`'s factors as its arithmetic uses them.
#[derive(Clone, Copy)]
struct UpdateF32 {
    scale_m: f32,
    scale_v: f32,
    decay: f32,
    lr: f32,
    eps: f32,
}

impl UpdateF32 {
    /// One weight's step from its moments.
    #[inline(always)]
    fn apply_one(self, theta: f32, m: f32, v: f32) -> f32 {
        let m_hat = m * self.scale_m + 0.0;
        let v_hat = v * self.scale_v + 0.0;
        let step = (m_hat / (v_hat.sqrt() * 1.0 + self.eps)) * self.lr + 0.0;
        (theta * self.decay + 0.0) - step
    }
}

struct Polyak {
    tau: f64,
}

impl InplaceOp2 for Polyak {
    fn name(&self) -> &'static str {
        "polyak"
    }

    fn cpu_fwd(&self, t: &mut CpuStorage, tl: &Layout, s: &CpuStorage, sl: &Layout) -> Result<()> {
        let t = contiguous_f32_mut(t, tl, self.name())?;
        let s = contiguous_f32(s, sl, self.name())?;
        same_len(self.name(), t.len(), s.len())?;
        polyak(t, s, self.tau);
        Ok(())
    }
}

/// `polyak_update` on plain slices (the hand-written SAC update calls it too).
pub(crate) fn polyak(target: &mut [f32], source: &[f32], tau: f64) {
    let (tau, keep) = (tau as f32, (1.0 - tau) as f32);
    for (t, &s) in target.iter_mut().zip(source) {
        *t = (s * tau + 0.0) + (*t * keep + 0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::AdamW;

    fn bits(var: &Var) -> Vec<u32> {
        let values: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        values.iter().map(|v| v.to_bits()).collect()
    }

    fn var(seed: f32, shape: (usize, usize)) -> Var {
        let n = shape.0 * shape.1;
        let values = (0..n)
            .map(|i| ((i as f32 + seed) * 0.37).sin() * 2.0)
            .collect();
        Var::from_vec(values, shape, &Device::Cpu).unwrap()
    }

    /// A loss whose gradients change sign, vanish and grow over the steps.
    fn loss(w: &Var, b: &Var, step: usize) -> Tensor {
        let k = (step as f64 * 0.9).cos();
        let wl = (w.as_tensor().sqr().unwrap() * k)
            .unwrap()
            .sum_all()
            .unwrap();
        let bl = (b.as_tensor().tanh().unwrap() * (step as f64 - 3.0))
            .unwrap()
            .sum_all()
            .unwrap();
        (wl + bl).unwrap()
    }

    #[test]
    fn the_sum_of_squares_is_the_exact_one_to_f32_rounding_at_every_length() {
        for len in (0..40).chain([9_603]) {
            let x: Vec<f32> = (0..len).map(|i| ((i as f32) * 0.61).sin() * 3.0).collect();
            let exact: f64 = x.iter().map(|&v| f64::from(v) * f64::from(v)).sum();
            let ours = f64::from(sum_of_squares(&x));
            assert!(
                (ours - exact).abs() <= 1e-6 * exact.max(1e-30),
                "{len} elements: {ours} against {exact}"
            );
        }
        assert!(sum_of_squares(&[f32::NAN, 1.0]).is_nan());
    }

    #[test]
    fn adam_steps_are_bit_identical_to_candles_adamw() -> Result<()> {
        for weight_decay in [0.0, 0.01] {
            let params = ParamsAdamW {
                lr: 3e-3,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
                weight_decay,
            };
            let (w1, b1) = (var(0.0, (7, 5)), var(1.0, (1, 5)));
            let (w2, b2) = (var(0.0, (7, 5)), var(1.0, (1, 5)));
            let mut theirs = AdamW::new(vec![w1.clone(), b1.clone()], params.clone())?;
            let mut ours = Adam::new(vec![w2.clone(), b2.clone()], params)?;
            for step in 0..40 {
                if step == 20 {
                    theirs.set_learning_rate(1e-3);
                    ours.set_learning_rate(1e-3);
                }
                theirs.backward_step(&loss(&w1, &b1, step))?;
                ours.backward_step(&loss(&w2, &b2, step))?;
                assert_eq!(bits(&w1), bits(&w2), "weights after step {step}");
                assert_eq!(bits(&b1), bits(&b2), "bias after step {step}");
            }
            // The test would pass on no-ops if nothing moved.
            assert_ne!(bits(&w2), bits(&var(0.0, (7, 5))));
        }
        Ok(())
    }

    #[test]
    fn moments_that_decay_into_the_subnormal_range_are_stored_as_zero() -> Result<()> {
        // One gradient of 1e-30, then zeros: m starts at 1e-31, decays by 0.9 a step and passes
        // f32's smallest normal number (1.18e-38) after about 150 steps; without the flush it
        // would stay subnormal for about 150 more.
        let m = Tensor::zeros((1, 2), candle_core::DType::F32, &Device::Cpu)?;
        let moment = Moment {
            beta: 0.9,
            square: false,
        };
        let first = Tensor::new(&[[1e-30f32, 1.0]], &Device::Cpu)?;
        m.inplace_op2(&first, &moment)?;
        let zero = Tensor::zeros((1, 2), candle_core::DType::F32, &Device::Cpu)?;
        for _ in 0..200 {
            m.inplace_op2(&zero, &moment)?;
            let values: Vec<f32> = m.flatten_all()?.to_vec1()?;
            assert!(
                values.iter().all(|v| *v == 0.0 || v.is_normal()),
                "{values:?}"
            );
        }
        let values: Vec<f32> = m.flatten_all()?.to_vec1()?;
        assert_eq!(values[0], 0.0);
        // A normal moment is untouched: 0.1 × 0.9^200, about 7e-11.
        assert!((values[1] / (0.1 * 0.9f32.powi(200)) - 1.0).abs() < 1e-3);
        assert_eq!(flush_subnormal(f32::MIN_POSITIVE), f32::MIN_POSITIVE);
        assert_eq!(flush_subnormal(-f32::MIN_POSITIVE / 2.0), 0.0);
        assert_eq!(flush_subnormal(-3.0), -3.0);
        Ok(())
    }

    #[test]
    fn polyak_update_matches_candles_tensor_arithmetic() -> Result<()> {
        let (source, target) = (var(0.0, (6, 4)), var(5.0, (6, 4)));
        let expected = ((source.as_tensor() * 0.005)? + (target.as_tensor() * (1.0 - 0.005))?)?;
        polyak_update(&target, &source, 0.005)?;
        let expected: Vec<u32> = expected
            .flatten_all()?
            .to_vec1::<f32>()?
            .iter()
            .map(|v| v.to_bits())
            .collect();
        assert_eq!(bits(&target), expected);
        Ok(())
    }

    #[test]
    fn rms_prop_follows_pytorchs_update_by_hand() {
        // Loss sum(theta^2): g = 2 theta. Two steps of v <- a v + (1 - a) g^2,
        // theta <- theta - lr g / (sqrt(v) + eps), computed here in f64.
        let theta = Var::from_vec(vec![1.0f32, -0.5], (1, 2), &Device::Cpu).unwrap();
        let (lr, alpha, eps) = (0.01, 0.99, 1e-5);
        let mut rms = RmsProp::new(vec![theta.clone()], lr, alpha, eps).unwrap();
        let (mut expected, mut v) = (vec![1.0f64, -0.5], vec![0.0f64; 2]);
        for _ in 0..2 {
            let grads = theta
                .as_tensor()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            rms.step(&grads).unwrap();
            for k in 0..2 {
                let g = 2.0 * expected[k];
                v[k] = alpha * v[k] + (1.0 - alpha) * g * g;
                expected[k] -= lr * g / (v[k].sqrt() + eps);
            }
        }
        let got: Vec<f32> = theta.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        for (g, e) in got.iter().zip(&expected) {
            assert!((f64::from(*g) - e).abs() < 1e-5, "{g} vs {e}");
        }
    }

    #[test]
    fn clip_grad_norm_scales_to_the_limit_and_leaves_small_gradients() {
        let a = Var::from_vec(vec![3.0f32], (1, 1), &Device::Cpu).unwrap();
        let b = Var::from_vec(vec![4.0f32], (1, 1), &Device::Cpu).unwrap();
        // Loss a^2/2 + b^2/2: gradients (3, 4), norm 5.
        let loss = || {
            ((a.as_tensor().sqr().unwrap() + b.as_tensor().sqr().unwrap()).unwrap() * 0.5)
                .unwrap()
                .sum_all()
                .unwrap()
        };
        let mut grads = loss().backward().unwrap();
        let norm = clip_grad_norm(&mut grads, &[a.clone(), b.clone()], 0.5).unwrap();
        assert!((norm - 5.0).abs() < 1e-6);
        let ga: f32 = grads
            .get(&a)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()[0];
        assert!((ga - 0.3).abs() < 1e-5, "{ga}");
        let mut grads = loss().backward().unwrap();
        clip_grad_norm(&mut grads, &[a.clone(), b.clone()], 10.0).unwrap();
        let gb: f32 = grads
            .get(&b)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()[0];
        assert_eq!(gb, 4.0);
    }
}
