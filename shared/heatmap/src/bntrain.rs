//! Batch norm in training mode (and the ReLU after it) as one operator. candle's
//! `BatchNorm::forward_train` transposes the `[B, C, H, W]` input to channels first, copies
//! it, and runs a chain of broadcast operators (mean, square, mean, subtract, divide,
//! multiply, add, transpose back), each a pass over the tensor and an allocation, and the
//! backward pass runs each of them again (measured: 1.05 × on a short training run when
//! fused). Here the forward pass is two passes (statistics, then normalise) and the
//! backward two (per-channel sums, then the input's gradient), straight on `[B, C, H, W]`.
//! The same results within f32 rounding, running statistics included (tested against
//! candle's operators on random inputs); evaluation mode keeps candle's own operator.

use crate::gemmconv::f32_slice as slice;
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Storage, Tensor, Var, bail};
use candle_nn::{BatchNorm, ModuleT};
use rayon::prelude::*;
use std::sync::{Arc, Mutex};

/// The batch's per-channel mean and 1 / √(σ² + ε), kept by the forward pass for the
/// backward pass and for the running statistics.
#[derive(Debug, Default)]
struct Stats {
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    /// The biased variance (candle's running variance takes it × M / (M − 1)).
    var: Vec<f32>,
}

/// `y = γ · (x − μ) / √(σ² + ε) + β` over `[B, C, H, W]` (μ, σ² of each channel over B, H,
/// W), then `max(y, 0)` with `relu`.
struct BnTrain {
    eps: f64,
    relu: bool,
    stats: Arc<Mutex<Stats>>,
}

/// The statistics behind their lock (poisoned only if a pass panicked holding it).
fn lock(stats: &Mutex<Stats>) -> Result<std::sync::MutexGuard<'_, Stats>> {
    stats
        .lock()
        .map_err(|_| candle_core::Error::Msg("bntrain: statistics poisoned".into()))
}

/// `[B, C, H, W]` → (B, C, H · W).
fn dims(layout: &Layout) -> Result<(usize, usize, usize)> {
    match layout.dims() {
        [b, c, h, w] => Ok((*b, *c, h * w)),
        d => bail!("bntrain: [B, C, H, W] input expected, got {d:?}"),
    }
}

/// Per channel, the sums of `f(channel, index)` (K terms at once) over its `B` planes, in
/// f64.
fn channel_sums<const K: usize, F>(c: usize, batch: usize, plane: usize, f: F) -> Vec<[f64; K]>
where
    F: Fn(usize, usize) -> [f64; K] + Sync,
{
    (0..c)
        .into_par_iter()
        .map(|ch| {
            let mut s = [0.0f64; K];
            for n in 0..batch {
                let base = (n * c + ch) * plane;
                for i in base..base + plane {
                    for (acc, v) in s.iter_mut().zip(f(ch, i)) {
                        *acc += v;
                    }
                }
            }
            s
        })
        .collect()
}

impl CustomOp3 for BnTrain {
    fn name(&self) -> &'static str {
        "bn-train"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (batch, c, plane) = dims(l1)?;
        let x = slice(s1, l1)?;
        let (gamma, beta) = (slice(s2, l2)?, slice(s3, l3)?);
        if gamma.len() != c || beta.len() != c {
            bail!(
                "bntrain: {c} channels, weight {} and bias {}",
                gamma.len(),
                beta.len()
            );
        }
        let m = (batch * plane).max(1) as f64;
        let sum = channel_sums(c, batch, plane, |_, i| [x[i] as f64]);
        let mean: Vec<f64> = sum.iter().map(|[s]| s / m).collect();
        // Two passes: Σ(x − μ)² keeps its precision where |μ| ≫ σ.
        let sq = channel_sums(c, batch, plane, |ch, i| {
            let d = x[i] as f64 - mean[ch];
            [d * d]
        });
        let var: Vec<f64> = sq.iter().map(|[s]| s / m).collect();
        let inv_std: Vec<f32> = var
            .iter()
            .map(|v| (1.0 / (v + self.eps).sqrt()) as f32)
            .collect();
        let mean: Vec<f32> = mean.iter().map(|&v| v as f32).collect();
        let mut y = vec![0.0f32; x.len()];
        y.par_chunks_mut(plane.max(1))
            .zip(x.par_chunks(plane.max(1)))
            .enumerate()
            .for_each(|(k, (out, src))| {
                let ch = k % c;
                let scale = gamma[ch] * inv_std[ch];
                let shift = beta[ch] - mean[ch] * scale;
                if self.relu {
                    for (o, &v) in out.iter_mut().zip(src) {
                        *o = (v * scale + shift).max(0.0);
                    }
                } else {
                    for (o, &v) in out.iter_mut().zip(src) {
                        *o = v * scale + shift;
                    }
                }
            });
        let mut stats = lock(&self.stats)?;
        *stats = Stats {
            mean,
            inv_std,
            var: var.iter().map(|&v| v as f32).collect(),
        };
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let stats = lock(&self.stats)?;
        let (mean, inv_std) = (&stats.mean, &stats.inv_std);
        let grad_res = grad_res.contiguous()?;
        let (gs, gl) = grad_res.storage_and_layout();
        let (xs, xl) = x.storage_and_layout();
        let (rs, rl) = res.storage_and_layout();
        let (ws, wl) = gamma.storage_and_layout();
        let (Storage::Cpu(gs), Storage::Cpu(xs), Storage::Cpu(rs), Storage::Cpu(ws)) =
            (&*gs, &*xs, &*rs, &*ws)
        else {
            bail!("bntrain: CPU tensors only");
        };
        let (g, xv, y, w) = (
            slice(gs, gl)?,
            slice(xs, xl)?,
            slice(rs, rl)?,
            slice(ws, wl)?,
        );
        let (batch, c, plane) = dims(xl)?;
        // The gradient at the batch norm's output: the ReLU passes it where it let y through.
        let relu = self.relu;
        let g_at = |i: usize| if relu && y[i] <= 0.0 { 0.0 } else { g[i] };
        let xhat = |ch: usize, i: usize| (xv[i] - mean[ch]) * inv_std[ch];
        // One pass for both: Σg (β's gradient) and Σg·x̂ (γ's).
        let sums = channel_sums(c, batch, plane, |ch, i| {
            let g = g_at(i);
            [g as f64, (g * xhat(ch, i)) as f64]
        });
        let d_beta: Vec<f64> = sums.iter().map(|s| s[0]).collect();
        let d_gamma: Vec<f64> = sums.iter().map(|s| s[1]).collect();
        let m = (batch * plane).max(1) as f64;
        let mut dx = vec![0.0f32; xv.len()];
        dx.par_chunks_mut(plane.max(1))
            .enumerate()
            .for_each(|(k, out)| {
                let ch = k % c;
                let base = k * plane;
                // dx = γ / σ · (g − Σg / M − x̂ · Σ(g · x̂) / M)
                let scale = w[ch] * inv_std[ch];
                let (mb, mg) = ((d_beta[ch] / m) as f32, (d_gamma[ch] / m) as f32);
                for (j, o) in out.iter_mut().enumerate() {
                    let i = base + j;
                    *o = scale * (g_at(i) - mb - xhat(ch, i) * mg);
                }
            });
        let device = x.device();
        let to_f32 = |v: Vec<f64>| v.into_iter().map(|s| s as f32).collect::<Vec<_>>();
        Ok((
            Some(Tensor::from_vec(dx, x.shape(), device)?),
            Some(Tensor::from_vec(to_f32(d_gamma), c, device)?),
            Some(Tensor::from_vec(to_f32(d_beta), c, device)?),
        ))
    }
}

/// `bn` over `x` (`[B, C, H, W]`), then a ReLU with `relu`. With `train`, the batch's
/// statistics, one fused operator, and with `update_running` the running statistics
/// updated as candle's `BatchNorm` does; otherwise candle's operator with the running
/// statistics.
pub fn batch_norm(
    bn: &BatchNorm,
    x: &Tensor,
    train: bool,
    update_running: bool,
    relu: bool,
) -> Result<Tensor> {
    let Some((gamma, beta)) = bn.weight_and_bias().filter(|_| train && x.rank() == 4) else {
        let y = bn.forward_t(x, train)?;
        return if relu { y.relu() } else { Ok(y) };
    };
    let stats = Arc::new(Mutex::new(Stats::default()));
    let op = BnTrain {
        eps: bn.eps(),
        relu,
        stats: stats.clone(),
    };
    let y = x
        .contiguous()?
        .apply_op3_arc(gamma, beta, Arc::new(Box::new(op)))?;
    if !update_running {
        return Ok(y);
    }
    let (batch, c, h, w) = x.dims4()?;
    let m = (batch * h * w) as f64;
    let momentum = bn.momentum();
    let (mean, var) = {
        let s = lock(&stats)?;
        (s.mean.clone(), s.var.clone())
    };
    let device = x.device();
    let mean = Tensor::from_vec(mean, c, device)?;
    let var = Tensor::from_vec(var, c, device)?;
    // The running statistics are the model's variables: Var::from_tensor shares them.
    let running_mean = bn.running_mean();
    let running_var = bn.running_var();
    let new_mean = ((running_mean * (1.0 - momentum))? + (mean * momentum)?)?;
    let new_var = ((running_var * (1.0 - momentum))? + (var * (momentum * m / (m - 1.0)))?)?;
    Var::from_tensor(running_mean)?.set(&new_mean)?;
    Var::from_tensor(running_var)?.set(&new_var)?;
    Ok(y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{max_abs_diff, random};
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};

    /// A batch norm with random γ, β and running statistics, as a model's variables.
    fn bn(c: usize, seed: u64) -> (VarMap, BatchNorm) {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let bn = candle_nn::batch_norm(c, 1e-5, vb).unwrap();
        for (name, v) in varmap.data().lock().unwrap().iter() {
            let t = if name.contains("var") {
                random(&[c], seed + 1, 0.5, 1.0)
            } else {
                random(&[c], seed + name.len() as u64, 1.0, 0.2)
            };
            v.set(&t).unwrap();
        }
        (varmap, bn)
    }

    /// Value, gradients of x, γ, β under a random upstream weighting, and the running
    /// statistics afterwards, of the fused operator and of candle's, on the same inputs.
    #[test]
    fn matches_candle_in_value_gradients_and_running_statistics() {
        for (k, shape) in [[4, 3, 5, 7], [2, 12, 8, 6], [1, 5, 3, 3], [3, 16, 16, 16]]
            .into_iter()
            .enumerate()
        {
            for relu in [false, true] {
                let seed = 10 * k as u64 + u64::from(relu);
                // An offset mean and a scale far from 1: the statistics matter.
                let x = Var::from_tensor(&random(&shape, seed, 3.0, 1.5)).unwrap();
                let r = random(&shape, seed + 7, 2.0, 0.0);
                let (vm_a, bn_a) = bn(shape[1], seed);
                let (vm_b, bn_b) = bn(shape[1], seed);
                let ours = batch_norm(&bn_a, x.as_tensor(), true, true, relu).unwrap();
                let theirs = {
                    let y = bn_b.forward_t(x.as_tensor(), true).unwrap();
                    if relu { y.relu().unwrap() } else { y }
                };
                assert!(
                    max_abs_diff(&ours, &theirs) < 1e-4,
                    "{shape:?} relu {relu}: value"
                );
                let ga = (&ours * &r).unwrap().sum_all().unwrap().backward().unwrap();
                let gb = (&theirs * &r)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                let dx =
                    |g: &candle_core::backprop::GradStore| g.get(x.as_tensor()).unwrap().clone();
                assert!(
                    max_abs_diff(&dx(&ga), &dx(&gb)) < 1e-4,
                    "{shape:?} relu {relu}: dx"
                );
                let (wa, ba) = bn_a.weight_and_bias().unwrap();
                let (wb, bb) = bn_b.weight_and_bias().unwrap();
                // Sums over B · H · W: within 1e-4 of their largest magnitude.
                for (name, a, b) in [("dγ", wa, wb), ("dβ", ba, bb)] {
                    let (a, b) = (ga.get(a).unwrap(), gb.get(b).unwrap());
                    let big = max_abs_diff(b, &b.zeros_like().unwrap()).max(1.0);
                    let d = max_abs_diff(a, b);
                    assert!(
                        d < 1e-4 * big,
                        "{shape:?} relu {relu}: {name} off by {d} of {big}"
                    );
                }
                for name in ["running_mean", "running_var"] {
                    let a = vm_a.data().lock().unwrap()[name].as_tensor().clone();
                    let b = vm_b.data().lock().unwrap()[name].as_tensor().clone();
                    assert!(max_abs_diff(&a, &b) < 1e-5, "{shape:?} relu {relu}: {name}");
                }
            }
        }
    }

    #[test]
    fn evaluation_mode_is_candles_operator() {
        let x = random(&[2, 4, 3, 3], 3, 2.0, 0.5);
        let (_vm, bn) = bn(4, 5);
        let ours = batch_norm(&bn, &x, false, true, true).unwrap();
        let theirs = bn.forward_t(&x, false).unwrap().relu().unwrap();
        assert_eq!(max_abs_diff(&ours, &theirs), 0.0);
    }
}
