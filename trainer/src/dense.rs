//! Multilayer perceptrons on plain f32 buffers, forward and backward written out, with the
//! products through gemm and matrixmultiply: what the hand-written updates of SAC
//! (`sac_hand.rs`) and of TD3 and DDPG (`td3_hand.rs`) are built from.
//!
//! Why not candle: at 2 × 64 and batch 256 candle's per-op cost and autograd's zeroed gradient
//! tensors are a quarter of an off-policy step or more (BENCHMARKS.md). Each network is one
//! buffer laid out as the policy file's tensors, so reading and writing candle's `Params` is a
//! copy per tensor (`Slots`).

use crate::nn::Params;
use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::ops::Range;

/// A read-only matrix: element `(r, c)` at `data[r * row_stride + c * col_stride]`.
#[derive(Clone, Copy)]
pub(crate) struct View<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> View<'a> {
    /// `data` as a row-major `rows × cols` matrix.
    pub(crate) fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// `data` as a column-major `rows × cols` matrix.
    pub(crate) fn col_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::row_major(data, cols, rows).t()
    }

    pub(crate) fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            ..self
        }
    }

    /// Every element lies inside `data` (what makes the raw product below safe).
    fn fits(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride
                < self.data.len()
    }
}

/// `out = a · b`, or `out += a · b` when `accumulate`; `out` row-major `a.rows × b.cols`.
///
/// Two libraries, each where it is faster at our shapes (one thread; `bench --only products`,
/// BENCHMARKS.md): a weight gradient `gᵀ · x` (the left operand a transposed view, the batch
/// its inner dimension) runs 5–9 % faster in matrixmultiply at 64 wide and more; every other
/// product runs faster in gemm (the one-column products 10 times faster). The exception, a
/// first layer's weight gradient at 8 or 9 inputs (gemm 28 % faster), is left to
/// matrixmultiply so that the updates' rounding stays that of the recorded runs.
pub(crate) fn matmul(out: &mut [f32], a: View<'_>, b: View<'_>, accumulate: bool) {
    assert!(out.len() >= a.rows * b.cols, "matmul: output");
    // SAFETY: `out` holds the product's elements (checked above) and is initialised.
    unsafe { matmul_into(out.as_mut_ptr(), a, b, accumulate) }
}

/// `a · b` in a new row-major buffer, which the library writes without its being zeroed
/// first: zeroing the outputs of products that overwrite them was 3–4 % of a hand-written
/// step (`memset` and mimalloc's zeroed pages, `perf record`).
pub(crate) fn product(a: View<'_>, b: View<'_>) -> Vec<f32> {
    let len = a.rows * b.cols;
    let mut out = Vec::with_capacity(len);
    // SAFETY: the buffer has room for the `len` elements; with `accumulate` false both
    // libraries write every element of the output without reading it (gemm's `read_dst`
    // false, matrixmultiply's beta 0), so all `len` are initialised when the length is set.
    unsafe {
        matmul_into(out.as_mut_ptr(), a, b, false);
        out.set_len(len);
    }
    out
}

/// `matmul` to a raw output of `a.rows × b.cols` elements, tallied, by the library `matmul`
/// chooses.
///
/// # Safety
/// `out` is valid for writes of `a.rows * b.cols` elements, initialised when `accumulate`,
/// and does not overlap the inputs.
unsafe fn matmul_into(out: *mut f32, a: View<'_>, b: View<'_>, accumulate: bool) {
    tally(Shape::of(a, b));
    let library = if a.row_stride == 1 && a.rows > 1 && b.cols > 1 {
        Library::Matrixmultiply
    } else {
        Library::Gemm
    };
    // SAFETY: the caller's contract.
    unsafe { matmul_raw(library, out, OutLayout::RowMajor, a, b, accumulate) }
}

/// `a · b` in a new column-major buffer (`a.rows` elements a column), by gemm. For a product
/// of a few rows (acting on 8 environments) from a column-major `a` gemm then packs neither
/// operand; a row-major output makes it transpose the problem and pack the 64 × 64 weights
/// instead, more work than the product's own at 8 rows (12 % of a hand-written A2C step,
/// `perf record`).
pub(crate) fn product_col_major(a: View<'_>, b: View<'_>) -> Vec<f32> {
    tally(Shape {
        form: Form::ColumnLayer,
        ..Shape::of(a, b)
    });
    let len = a.rows * b.cols;
    let mut out = Vec::with_capacity(len);
    // SAFETY: as `product`'s; the column-major output has the same `len` elements.
    unsafe {
        matmul_raw(
            Library::Gemm,
            out.as_mut_ptr(),
            OutLayout::ColMajor,
            a,
            b,
            false,
        );
        out.set_len(len);
    }
    out
}

/// A product as `matmul` takes it: `(m × k) · (k × n)` in one of the three forms of a layer's
/// passes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Shape {
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub form: Form,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Form {
    /// `x · Wᵀ`, the right operand a transposed weight (a layer's forward pass).
    Layer,
    /// `d · W`, both row-major (the gradient of a layer's input).
    InputGradient,
    /// `dᵀ · x`, the left operand transposed (the gradient of a layer's weight).
    WeightGradient,
    /// `x · Wᵀ` with `x` and the output column-major (`Net::forward_output`, acting).
    ColumnLayer,
}

impl Shape {
    fn of(a: View<'_>, b: View<'_>) -> Self {
        let form = if a.col_stride != 1 {
            Form::WeightGradient
        } else if b.col_stride != 1 {
            Form::Layer
        } else {
            Form::InputGradient
        };
        Self {
            m: a.rows,
            k: a.cols,
            n: b.cols,
            form,
        }
    }

    pub fn flop(&self) -> f64 {
        2.0 * (self.m * self.k * self.n) as f64
    }
}

thread_local! {
    /// Each shape's count of products while `count_products` runs on this thread.
    static TALLY: RefCell<Option<BTreeMap<Shape, u64>>> = const { RefCell::new(None) };
}

/// One product of `shape` into the tally, when `count_products` is running.
fn tally(shape: Shape) {
    TALLY.with_borrow_mut(|tally| {
        if let Some(tally) = tally {
            *tally.entry(shape).or_default() += 1;
        }
    });
}

/// Runs `f`, counting by shape every product `matmul` takes on this thread meanwhile: the
/// products an update actually ran, for `bench`'s ceiling at their own shapes.
pub fn count_products<T>(f: impl FnOnce() -> T) -> (T, BTreeMap<Shape, u64>) {
    TALLY.set(Some(BTreeMap::new()));
    let result = f();
    (result, TALLY.take().unwrap_or_default())
}

/// The two libraries `matmul` chooses between (`bench --only products` times both).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Library {
    Gemm,
    Matrixmultiply,
}

/// How a product's output is laid out.
#[derive(Clone, Copy, PartialEq)]
enum OutLayout {
    RowMajor,
    ColMajor,
}

/// `a · b` by `library` to a raw output laid out as `layout`.
///
/// # Safety
/// As `matmul_into`.
unsafe fn matmul_raw(
    library: Library,
    out: *mut f32,
    layout: OutLayout,
    a: View<'_>,
    b: View<'_>,
    accumulate: bool,
) {
    assert!(a.cols == b.rows && a.fits() && b.fits(), "matmul: shapes");
    if a.rows == 0 || b.cols == 0 {
        return;
    }
    let (out_rs, out_cs) = match layout {
        OutLayout::RowMajor => (b.cols as isize, 1),
        OutLayout::ColMajor => (1, a.rows as isize),
    };
    if library == Library::Matrixmultiply {
        let beta = if accumulate { 1.0 } else { 0.0 };
        // SAFETY: as below; with beta 0 matrixmultiply writes `out` without reading it.
        unsafe {
            matrixmultiply::sgemm(
                a.rows,
                a.cols,
                b.cols,
                1.0,
                a.data.as_ptr(),
                a.row_stride as isize,
                a.col_stride as isize,
                b.data.as_ptr(),
                b.row_stride as isize,
                b.col_stride as isize,
                beta,
                out,
                out_rs,
                out_cs,
            );
        }
        return;
    }
    // SAFETY: every index gemm reads lies inside the input slices (checked above), the
    // output's are the caller's to give; the output does not alias the inputs.
    unsafe {
        gemm::gemm(
            a.rows,
            b.cols,
            a.cols,
            out,
            out_cs,
            out_rs,
            accumulate,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// GFLOP/s of `library` on `shape`, its operands laid out as its form has them. The mean over
/// about 2 GFLOP of calls after one warm-up call.
pub fn product_rate(library: Library, shape: Shape) -> f64 {
    let Shape { m, k, n, form } = shape;
    let (lhs, rhs) = (vec![0.5f32; m * k], vec![0.25f32; k * n]);
    let mut out = vec![0.0f32; m * n];
    let a = match form {
        Form::WeightGradient | Form::ColumnLayer => View::row_major(&lhs, k, m).t(),
        _ => View::row_major(&lhs, m, k),
    };
    let b = match form {
        Form::Layer | Form::ColumnLayer => View::row_major(&rhs, n, k).t(),
        _ => View::row_major(&rhs, k, n),
    };
    let layout = if form == Form::ColumnLayer {
        OutLayout::ColMajor
    } else {
        OutLayout::RowMajor
    };
    // SAFETY: `out` holds the `m × n` elements and is initialised; the inputs fit (`View`).
    let call = |out: &mut [f32]| unsafe {
        matmul_raw(library, out.as_mut_ptr(), layout, a, b, false);
    };
    let flop = shape.flop();
    let calls = (2e9 / flop).ceil() as usize;
    call(&mut out);
    let start = std::time::Instant::now();
    for _ in 0..calls {
        call(&mut out);
        std::hint::black_box(&out);
    }
    flop * calls as f64 / start.elapsed().as_secs_f64() / 1e9
}

/// Runs `f` compiled for AVX2 where the CPU has it, else as built (SSE2 on x86-64): for the
/// element-wise loops of the updates, which the default target runs four lanes wide. The bits
/// are the same at either width: each lane is one IEEE operation, nothing is reassociated, and
/// Rust never contracts a multiply and an add into a fused one.
#[inline(always)]
pub(crate) fn wide<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: only where the CPU has AVX2.
        return unsafe { with_avx2(f) };
    }
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn with_avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}

/// An MLP's parameters in one buffer, layer by layer its weight (`outputs × inputs`, the
/// policy file's layout) then its bias; ReLU after every layer but the last.
#[derive(Clone)]
pub(crate) struct Net {
    /// `(inputs, outputs)` of each layer.
    pub(crate) layers: Vec<(usize, usize)>,
    pub(crate) params: Vec<f32>,
}

/// Each layer's input and the output, as the backward pass reads them. The first layer's
/// input is borrowed: the twin critics read one `[obs | action]`, and a copy of it for each
/// was most of an off-policy step's `memmove` (`perf record`).
pub(crate) struct Trace<'x> {
    pub(crate) rows: usize,
    input: &'x [f32],
    /// The later layers' inputs, the hidden activations.
    hidden: Vec<Vec<f32>>,
    pub(crate) output: Vec<f32>,
}

impl Trace<'_> {
    fn layer_input(&self, i: usize) -> &[f32] {
        if i == 0 {
            self.input
        } else {
            &self.hidden[i - 1]
        }
    }
}

impl Net {
    pub(crate) fn new(widths: &[usize]) -> Self {
        let layers: Vec<(usize, usize)> = widths.windows(2).map(|w| (w[0], w[1])).collect();
        let len = layers.iter().map(|(i, o)| (i + 1) * o).sum();
        Self {
            layers,
            params: vec![0.0; len],
        }
    }

    /// Where layer `i`'s weight and bias lie in `params`.
    pub(crate) fn ranges(&self, i: usize) -> (Range<usize>, Range<usize>) {
        let start: usize = self.layers[..i].iter().map(|(n, o)| (n + 1) * o).sum();
        let (inputs, outputs) = self.layers[i];
        let bias = start + inputs * outputs;
        (start..bias, bias..bias + outputs)
    }

    pub(crate) fn forward<'x>(&self, x: &'x [f32], rows: usize) -> Trace<'x> {
        let last = self.layers.len() - 1;
        let mut hidden: Vec<Vec<f32>> = Vec::with_capacity(last);
        let mut output = Vec::new();
        for (i, &(n_in, n_out)) in self.layers.iter().enumerate() {
            let (w, b) = self.ranges(i);
            let input = if i == 0 { x } else { &hidden[i - 1] };
            let weight = View::row_major(&self.params[w], n_out, n_in).t();
            let mut y = product(View::row_major(input, rows, n_in), weight);
            add_bias(&mut y, &self.params[b], i < last);
            if i < last {
                hidden.push(y);
            } else {
                output = y;
            }
        }
        Trace {
            rows,
            input: x,
            hidden,
            output,
        }
    }

    /// `forward(x, rows).output` alone, for acting on a few rows: the hidden activations
    /// column-major (`product_col_major`), only the output row-major. gemm sums the same terms
    /// in tiles of another order, so it equals `forward`'s to rounding, not to the bit (a test
    /// holds it to 1e-6).
    pub(crate) fn forward_output(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let last = self.layers.len() - 1;
        let mut hidden: Option<Vec<f32>> = None;
        for (i, &(n_in, n_out)) in self.layers.iter().enumerate() {
            let (w, b) = self.ranges(i);
            let input = match &hidden {
                None => View::row_major(x, rows, n_in),
                Some(h) => View::col_major(h, rows, n_in),
            };
            let weight = View::row_major(&self.params[w], n_out, n_in).t();
            let mut y = product_col_major(input, weight);
            add_bias_col_major(&mut y, &self.params[b], i < last);
            if i == last {
                // Row-major, as `forward` gives it (the same numbers for one output).
                return (0..rows * n_out)
                    .map(|e| y[(e % n_out) * rows + e / n_out])
                    .collect();
            }
            hidden = Some(y);
        }
        unreachable!("a network has at least one layer")
    }

    /// Backward from `d_output`, the loss's gradient at `trace`'s output: the parameters'
    /// gradient into `grads` (laid out as `params`) when given, and the gradient of the
    /// first layer's input columns `first_input` (for the actor's loss through a critic).
    pub(crate) fn backward(
        &self,
        trace: &Trace,
        d_output: Vec<f32>,
        mut grads: Option<&mut [f32]>,
        first_input: Option<Range<usize>>,
    ) -> Option<Vec<f32>> {
        let rows = trace.rows;
        let mut dy = d_output;
        for i in (0..self.layers.len()).rev() {
            let (n_in, n_out) = self.layers[i];
            let (w, b) = self.ranges(i);
            let x = trace.layer_input(i);
            if let Some(grads) = grads.as_deref_mut() {
                let d = View::row_major(&dy, rows, n_out).t();
                matmul(
                    &mut grads[w.clone()],
                    d,
                    View::row_major(x, rows, n_in),
                    false,
                );
                column_sums(&mut grads[b], &dy);
            }
            let weight = &self.params[w];
            let columns = if i > 0 { 0..n_in } else { first_input.clone()? };
            let weight = View {
                data: &weight[columns.start..],
                rows: n_out,
                cols: columns.len(),
                row_stride: n_in,
                col_stride: 1,
            };
            let mut dx = product(View::row_major(&dy, rows, n_out), weight);
            if i == 0 {
                return Some(dx);
            }
            // Through the ReLU: its output (this layer's input) is positive where it passed.
            // Not `wide`: with AVX, LLVM stores only the zeros, by a masked store, which is
            // slower on AMD's cores than SSE's blend and full store (`perf annotate`).
            for (d, &x) in dx.iter_mut().zip(x) {
                *d = if x > 0.0 { *d } else { 0.0 };
            }
            dy = dx;
        }
        None
    }
}

/// `y ← y + bias` in every row (the product was taken alone: gemm's `dst + a·b` is the same one
/// rounding of the same two terms), then the ReLU when `relu`: as `kernels::dense_relu`, a NaN
/// passes through, so a diverged critic shows (a select, not a branch: the signs are a coin toss
/// to the branch predictor).
fn add_bias(y: &mut [f32], bias: &[f32], relu: bool) {
    // `move`, and a loop for each case: a flag or slice the closure reads through a reference is
    // read again at every element, which keeps LLVM from vectorising the loop.
    wide(move || {
        let rows = y.chunks_exact_mut(bias.len());
        if relu {
            for row in rows {
                for (v, &b) in row.iter_mut().zip(bias) {
                    let sum = *v + b;
                    *v = if sum < 0.0 { 0.0 } else { sum };
                }
            }
        } else {
            for row in rows {
                for (v, &b) in row.iter_mut().zip(bias) {
                    *v += b;
                }
            }
        }
    });
}

/// `add_bias` on a column-major `y`: the bias is one number a column, the same sum (and
/// select) an element.
fn add_bias_col_major(y: &mut [f32], bias: &[f32], relu: bool) {
    let rows = y.len() / bias.len();
    wide(move || {
        for (column, &b) in y.chunks_exact_mut(rows).zip(bias) {
            if relu {
                for v in column {
                    let sum = *v + b;
                    *v = if sum < 0.0 { 0.0 } else { sum };
                }
            } else {
                column.iter_mut().for_each(|v| *v += b);
            }
        }
    });
}

/// `sums[j] = Σ_rows d[r][j]`, rows in order: a bias's gradient.
fn column_sums(sums: &mut [f32], d: &[f32]) {
    sums.fill(0.0);
    wide(move || {
        for row in d.chunks_exact(sums.len()) {
            for (g, d) in sums.iter_mut().zip(row) {
                *g += d;
            }
        }
    });
}

/// `[obs | action]` row by row: a critic's input.
pub(crate) fn concat(obs: &[f32], obs_len: usize, action: &[f32], action_len: usize) -> Vec<f32> {
    let mut x = Vec::with_capacity(obs.len() + action.len());
    for (o, a) in obs
        .chunks_exact(obs_len)
        .zip(action.chunks_exact(action_len))
    {
        x.extend_from_slice(o);
        x.extend_from_slice(a);
    }
    x
}

/// Where a network's policy-file tensors lie in its `Net::params`: `(name, range)`.
pub(crate) type Slots = Vec<(String, Range<usize>)>;

impl Net {
    /// The slots of a net whose layers are the policy file's `names`, in order: each layer's
    /// `<name>.weight`, then its `<name>.bias`.
    pub(crate) fn slots(&self, names: &[String]) -> Slots {
        let mut slots = Vec::new();
        for (i, name) in names.iter().enumerate() {
            let (w, b) = self.ranges(i);
            slots.push((format!("{name}.weight"), w));
            slots.push((format!("{name}.bias"), b));
        }
        slots
    }

    /// Copy the tensors `slots` names from `params` into this net's buffer (after a checkpoint
    /// is loaded, or to start from candle's initial weights).
    pub(crate) fn read(&mut self, slots: &Slots, params: &Params) -> Result<()> {
        for (name, range) in slots {
            let var = params
                .vars
                .get(name)
                .with_context(|| format!("no tensor {name}"))?;
            let values = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            if values.len() != range.len() {
                bail!(
                    "tensor {name}: {} values, the update expects {}",
                    values.len(),
                    range.len()
                );
            }
            self.params[range.clone()].copy_from_slice(&values);
        }
        Ok(())
    }

    /// Write this net's buffer into the tensors `slots` names in `params` (to save, check or
    /// act through candle).
    pub(crate) fn write(&self, slots: &Slots, params: &Params) -> Result<()> {
        for (name, range) in slots {
            let var = params
                .vars
                .get(name)
                .with_context(|| format!("no tensor {name}"))?;
            let values = &self.params[range.clone()];
            var.set(&Tensor::from_slice(values, var.shape(), &Device::Cpu)?)?;
        }
        Ok(())
    }
}

/// A one-output network's mean squared error against `target` at the inputs `x` (a row per
/// target) and its gradient in the parameters: a critic's TD loss.
pub(crate) fn squared_error_gradient(net: &Net, x: &[f32], target: &[f32]) -> (f32, Vec<f32>) {
    let rows = target.len();
    let trace = net.forward(x, rows);
    let error: Vec<f32> = trace
        .output
        .iter()
        .zip(target)
        .map(|(q, y)| q - y)
        .collect();
    let loss = error.iter().map(|e| e * e).sum::<f32>() / rows as f32;
    let d_q = error.iter().map(|e| 2.0 * e / rows as f32).collect();
    let mut grad = vec![0.0; net.params.len()];
    net.backward(&trace, d_q, Some(&mut grad), None);
    (loss, grad)
}

/// What the hand-written updates' tests share: random transitions, and gradients compared
/// tensor by tensor with candle's autograd.
#[cfg(test)]
pub(crate) mod testing {
    use super::Slots;
    use crate::nn::{Params, ReplayBuffer, Transition};
    use candle_core::Tensor;
    use candle_core::backprop::GradStore;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    pub(crate) fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    /// `a` within `relative` of `b`, or of 1 when `b` is smaller.
    pub(crate) fn close(a: f32, b: f32, relative: f32) -> bool {
        (a - b).abs() <= relative * b.abs().max(1.0)
    }

    /// 400 random transitions into `buffer` (a tenth of them terminal), with random
    /// demonstrations and `regret_len` regrets each.
    pub(crate) fn fill(buffer: &mut ReplayBuffer, obs_len: usize, regret_len: usize) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut row =
            |n: usize| -> Vec<f64> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
        for i in 0..400 {
            let (obs, action, next_obs) = (row(obs_len), row(1), row(obs_len));
            let reward = row(1)[0] * 3.0;
            let demo_action = row(1);
            let demo_regrets: Vec<f64> = row(regret_len).iter().map(|r| r.abs() * 0.01).collect();
            buffer.add(&Transition {
                obs: &obs,
                action: &action,
                demo_action: &demo_action,
                demo_regrets: &demo_regrets,
                reward,
                next_obs: &next_obs,
                terminated: i % 10 == 9,
            });
        }
    }

    /// Every tensor of `ours` within Adam's rounding of `theirs` after a few steps from the
    /// same state: at most one weight in a hundred more than `lr / 10` apart. (Adam's first
    /// steps are ±lr whatever the gradient's size, so a gradient within rounding of zero may
    /// step either way; those are a few in a thousand.)
    pub(crate) fn assert_weights_close(ours: &Params, theirs: &Params, lr: f64) {
        for (name, var) in &theirs.vars {
            let (a, b) = (values(ours.vars[name].as_tensor()), values(var.as_tensor()));
            let apart = |(x, y): (&f32, &f32)| (x - y).abs() > 0.1 * lr as f32;
            let far = a.iter().zip(&b).filter(|&pair| apart(pair)).count();
            assert!(
                far * 100 <= a.len(),
                "{name}: {far} of {} weights apart",
                a.len()
            );
        }
    }

    /// The deterministic actions `act` gives on 50 observations of 8 inputs against candle's
    /// (`agent`'s `deterministic_actions`): equal to 1e-6.
    pub(crate) fn assert_acts_alike(
        agent: &dyn crate::agent::Agent,
        act: impl Fn(Vec<f32>) -> Vec<f32>,
    ) {
        let obs: Vec<Vec<f64>> = (0..50)
            .map(|i| vec![f64::from(i) / 50.0 - 0.5; 8])
            .collect();
        let candle = agent.deterministic_actions(&obs).unwrap();
        let ours = act(crate::nn::flat(&obs));
        for (a, b) in ours.iter().zip(candle.iter().flatten()) {
            assert!((a - b).abs() <= 1e-6, "hand {a} vs candle {b}");
        }
    }

    /// Every tensor `slots` names, in the hand-written gradient `grad`, against candle's
    /// gradient of the same tensor in `params`: equal to f32 rounding (2·10⁻⁵ of the tensor's
    /// largest gradient).
    pub(crate) fn assert_gradients_agree(
        slots: &Slots,
        grad: &[f32],
        params: &Params,
        grads: &GradStore,
    ) {
        for (name, range) in slots {
            let candle = values(grads.get(&params.vars[name]).unwrap());
            let scale = candle.iter().fold(1e-3f32, |m, g| m.max(g.abs()));
            for (i, (a, b)) in grad[range.clone()].iter().zip(&candle).enumerate() {
                assert!(
                    (a - b).abs() <= 2e-5 * scale,
                    "{name}[{i}]: hand {a}, candle {b} (largest {scale})"
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_output_alone_agrees_with_the_traced_forward_pass() {
        let mut net = Net::new(&[9, 64, 64, 2]);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        net.params
            .iter_mut()
            .for_each(|p| *p = rng.random_range(-0.3..0.3));
        for rows in [1, 3, 8, 16, 40] {
            let x: Vec<f32> = (0..rows * 9).map(|_| rng.random_range(-2.0..2.0)).collect();
            let (ours, traced) = (net.forward_output(&x, rows), net.forward(&x, rows).output);
            assert_eq!(ours.len(), traced.len());
            let worst = ours
                .iter()
                .zip(&traced)
                .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
                .fold(0.0f32, f32::max);
            assert!(worst <= 1e-6, "rows {rows}: {worst}");
        }
    }

    #[test]
    fn the_tally_counts_each_pass_s_products_in_their_forms() {
        let net = Net::new(&[3, 5, 2]);
        let (_, counts) = count_products(|| {
            let trace = net.forward(&[0.5; 4 * 3], 4);
            let mut grads = vec![0.0; net.params.len()];
            net.backward(&trace, vec![1.0; 4 * 2], Some(&mut grads), Some(0..3));
        });
        let shape = |m, k, n, form| (Shape { m, k, n, form }, 1);
        let expected = BTreeMap::from([
            shape(4, 3, 5, Form::Layer),
            shape(4, 5, 2, Form::Layer),
            shape(5, 4, 3, Form::WeightGradient),
            shape(2, 4, 5, Form::WeightGradient),
            shape(4, 2, 5, Form::InputGradient),
            shape(4, 5, 3, Form::InputGradient),
        ]);
        assert_eq!(counts, expected);
        // Outside `count_products` nothing is counted.
        net.forward(&[0.5; 3], 1);
        assert_eq!(count_products(|| ()).1, BTreeMap::new());
    }
}
