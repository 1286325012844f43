//! SAC's dense layers as one fused candle custom op.
//!
//! Our networks are 64 wide with batch 256, so per-op overhead, not arithmetic, sets the
//! speed (`perf record`, BENCHMARKS.md):
//! - candle's autograd gives ReLU a backward of five tensor ops (a zeros tensor, a
//!   comparison, a cast, a product and a sum); `dense_relu` applies it inside the layer and
//!   its backward is one pass.
//! - a dense layer `x W^T + b` is a transpose, a product and a broadcast add, whose backward
//!   always computes every gradient and sums the bias's over the batch with strided loops;
//!   `dense` is one op whose backward computes only the gradients someone needs (the actor's
//!   loss needs the critics' input gradient, not their weights'), the bias's as a product.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

/// `x W^T + b` for `x` of shape `(rows, in)`, `weight` `(out, in)` (PyTorch's layout, as
/// stored in the policy file) and `bias` `(1, out)`. Pass `weight.detach()` to keep the
/// weights out of the backward pass.
pub fn dense(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    x.apply_op3_arc(
        weight,
        bias,
        std::sync::Arc::new(Box::new(Dense { relu: false })),
    )
}

/// `relu(x W^T + b)` as one op: the same as `dense(..)?.relu()`, one tensor fewer each way.
pub fn dense_relu(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    x.apply_op3_arc(
        weight,
        bias,
        std::sync::Arc::new(Box::new(Dense { relu: true })),
    )
}

struct Dense {
    relu: bool,
}

impl CustomOp3 for Dense {
    fn name(&self) -> &'static str {
        if self.relu { "dense-relu" } else { "dense" }
    }

    fn cpu_fwd(
        &self,
        x: &CpuStorage,
        x_layout: &Layout,
        weight: &CpuStorage,
        weight_layout: &Layout,
        bias: &CpuStorage,
        bias_layout: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, inputs) = x_layout.shape().dims2()?;
        let (outputs, weight_inputs) = weight_layout.shape().dims2()?;
        if inputs != weight_inputs || bias_layout.shape().elem_count() != outputs {
            candle_core::bail!(
                "dense: x {:?}, weight {:?}, bias {:?} do not fit",
                x_layout.shape(),
                weight_layout.shape(),
                bias_layout.shape()
            );
        }
        let product = x.matmul(
            weight,
            (1, rows, outputs, inputs),
            x_layout,
            &weight_layout.transpose(0, 1)?,
        )?;
        let CpuStorage::F32(mut y) = product else {
            candle_core::bail!("dense: only f32 tensors are supported")
        };
        let b = contiguous_f32(bias, bias_layout, self.name())?;
        for row in y.chunks_exact_mut(outputs) {
            for (v, b) in row.iter_mut().zip(b) {
                *v += b;
                // A NaN passes through (candle's ReLU turns it into 0), so a diverged critic shows.
                if self.relu && *v < 0.0 {
                    *v = 0.0;
                }
            }
        }
        Ok((CpuStorage::F32(y), Shape::from((rows, outputs))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // Through the activation first: d/dz relu(z) is 1 where the output is positive.
        let grad = &if self.relu {
            grad.contiguous()?
                .apply_op2_no_bwd(&res.contiguous()?, &ReluGrad)?
        } else {
            grad.clone()
        };
        let grad_x = x.track_op().then(|| grad.matmul(weight)).transpose()?;
        let grad_weight = weight.track_op().then(|| grad.t()?.matmul(x)).transpose()?;
        let grad_bias = bias
            .track_op()
            .then(|| {
                let ones = Tensor::ones((1, grad.dim(0)?), grad.dtype(), grad.device())?;
                ones.matmul(grad)
            })
            .transpose()?;
        Ok((grad_x, grad_weight, grad_bias))
    }
}

/// The f32 values of a contiguous CPU tensor, for custom ops (here and in `optim`).
pub(crate) fn contiguous_f32<'a>(
    storage: &'a CpuStorage,
    layout: &Layout,
    op: &str,
) -> Result<&'a [f32]> {
    let CpuStorage::F32(values) = storage else {
        candle_core::bail!("{op}: only f32 tensors are supported")
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&values[start..end]),
        None => candle_core::bail!("{op}: the input must be contiguous"),
    }
}

/// `contiguous_f32` for the tensor an in-place op writes.
pub(crate) fn contiguous_f32_mut<'a>(
    storage: &'a mut CpuStorage,
    layout: &Layout,
    op: &str,
) -> Result<&'a mut [f32]> {
    let CpuStorage::F32(values) = storage else {
        candle_core::bail!("{op}: only f32 tensors are supported")
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&mut values[start..end]),
        None => candle_core::bail!("{op}: the tensor written in place must be contiguous"),
    }
}

/// `grad * (y > 0)` for ReLU's output `y`.
struct ReluGrad;

impl CustomOp2 for ReluGrad {
    fn name(&self) -> &'static str {
        "relu-grad"
    }

    fn cpu_fwd(
        &self,
        grad: &CpuStorage,
        grad_layout: &Layout,
        out: &CpuStorage,
        out_layout: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = contiguous_f32(grad, grad_layout, self.name())?;
        let y = contiguous_f32(out, out_layout, self.name())?;
        let dx = g
            .iter()
            .zip(y)
            .map(|(&g, &y)| if y > 0.0 { g } else { 0.0 })
            .collect();
        Ok((CpuStorage::F32(dx), grad_layout.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn dense_and_its_gradients_match_candles_own_ops() -> Result<()> {
        let dev = &Device::Cpu;
        let x = Var::from_vec(
            (0..30).map(|i| (i as f32 * 0.7).sin()).collect(),
            (5, 6),
            dev,
        )?;
        let w = Var::from_vec(
            (0..24).map(|i| (i as f32 * 1.3).cos()).collect(),
            (4, 6),
            dev,
        )?;
        let b = Var::from_vec(vec![0.1f32, -0.2, 0.3, -0.4], (1, 4), dev)?;
        let upstream = Tensor::arange(0f32, 20., dev)?.reshape((5, 4))?;
        let ours = dense(x.as_tensor(), w.as_tensor(), b.as_tensor())?;
        let theirs = x
            .as_tensor()
            .matmul(&w.as_tensor().t()?)?
            .broadcast_add(b.as_tensor())?;
        let close = |a: &Tensor, b: &Tensor| -> Result<f32> {
            (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
        };
        assert!(close(&ours, &theirs)? < 1e-6);
        let g_ours = (ours * &upstream)?.sum_all()?.backward()?;
        let g_theirs = (theirs * &upstream)?.sum_all()?.backward()?;
        for var in [&x, &w, &b] {
            assert!(close(g_ours.get(var).unwrap(), g_theirs.get(var).unwrap())? < 1e-4);
        }
        let fused = dense_relu(x.as_tensor(), w.as_tensor(), b.as_tensor())?;
        let split = dense(x.as_tensor(), w.as_tensor(), b.as_tensor())?.relu()?;
        assert_eq!(fused.to_vec2::<f32>()?, split.to_vec2::<f32>()?);
        let g_fused = (fused * &upstream)?.sum_all()?.backward()?;
        let g_split = (split * &upstream)?.sum_all()?.backward()?;
        for var in [&x, &w, &b] {
            assert!(close(g_fused.get(var).unwrap(), g_split.get(var).unwrap())? < 1e-6);
        }
        // Detached weights get no gradient, and the input's is still right.
        let frozen = dense(
            x.as_tensor(),
            &w.as_tensor().detach(),
            &b.as_tensor().detach(),
        )?;
        let g_frozen = (frozen * &upstream)?.sum_all()?.backward()?;
        assert!(g_frozen.get(&w).is_none() && g_frozen.get(&b).is_none());
        assert!(close(g_frozen.get(&x).unwrap(), g_theirs.get(&x).unwrap())? < 1e-4);
        Ok(())
    }
}
