//! Convolutions written as matrix products, for training. candle's CPU backend runs the
//! forward convolution in gemm, but its backward pass (the gradient of a convolution's
//! input is a transposed convolution) and the decoder's transposed convolutions run a
//! direct loop of dot products over the input channels, short at this network's widths:
//! most of a training step. Unfolded (im2col) into one matrix product, the forward and
//! both gradients run in gemm. The same weights, the same results within f32 rounding
//! (tested against candle's operators on random inputs, values and gradients);
//! inference keeps candle's own operators.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use candle_nn::{Conv2d, ConvTranspose2d};
use rayon::prelude::*;

/// im2col: `[B, C, H, W]` → `[B, C · kh · kw, H' · W']`, row (c, i, j) holding input pixel
/// `(y' · stride + i − padding, x' · stride + j − padding)` of channel c (0 outside); its
/// gradient is the matching col2im ([`Fold`]), one pass each way.
#[derive(Debug, Clone, Copy)]
struct Unfold {
    c: usize,
    h: usize,
    w: usize,
    kh: usize,
    kw: usize,
    stride: usize,
    padding: usize,
    ho: usize,
    wo: usize,
}

impl Unfold {
    /// The input row under output row `oy` of tap row `i`, if inside the image.
    fn source_row(&self, i: usize, oy: usize) -> Option<usize> {
        let y = (oy * self.stride + i).checked_sub(self.padding)?;
        (y < self.h).then_some(y)
    }

    /// The output columns whose tap column `j` falls inside the image and the input
    /// column under the first (the next ones `stride` apart); `None` if there are none.
    fn source_cols(&self, j: usize) -> Option<(std::ops::Range<usize>, usize)> {
        // x = ox · stride + j − padding must lie in [0, w).
        let start = self.padding.saturating_sub(j).div_ceil(self.stride);
        let end = ((self.w + self.padding).checked_sub(j + 1)? / self.stride + 1).min(self.wo);
        (start < end).then(|| (start..end, start * self.stride + j - self.padding))
    }

    /// One channel's rows of the unfolded matrix (`kh · kw` rows of `H' · W'`).
    fn channel_len(&self) -> usize {
        self.kh * self.kw * self.ho * self.wo
    }
}

/// f32 contents of a contiguous CPU tensor (this crate's custom operators take no other).
pub(crate) fn f32_slice<'a>(storage: &'a CpuStorage, layout: &Layout) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = storage else {
        candle_core::bail!("custom operator: f32 tensors only");
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&v[start..end]),
        None => candle_core::bail!("custom operator: contiguous tensors only"),
    }
}

impl CustomOp1 for Unfold {
    fn name(&self) -> &'static str {
        "unfold"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(storage, layout)?;
        let plane = self.h * self.w;
        let b = x.len() / (self.c * plane).max(1);
        let mut out = vec![0.0f32; b * self.c * self.channel_len()];
        out.par_chunks_mut(self.channel_len())
            .zip(x.par_chunks(plane))
            .for_each(|(rows, src)| {
                let n = self.ho * self.wo;
                for i in 0..self.kh {
                    for j in 0..self.kw {
                        let row = &mut rows[(i * self.kw + j) * n..][..n];
                        let Some((cols, x0)) = self.source_cols(j) else {
                            continue;
                        };
                        for oy in 0..self.ho {
                            let Some(y) = self.source_row(i, oy) else {
                                continue;
                            };
                            let dst = &mut row[oy * self.wo..][cols.clone()];
                            let src = &src[y * self.w + x0..];
                            if self.stride == 1 {
                                dst.copy_from_slice(&src[..dst.len()]);
                            } else {
                                for (d, s) in dst.iter_mut().zip(src.iter().step_by(self.stride)) {
                                    *d = *s;
                                }
                            }
                        }
                    }
                }
            });
        let shape = Shape::from((b, self.c * self.kh * self.kw, self.ho * self.wo));
        Ok((CpuStorage::F32(out), shape))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&Fold(*self))?))
    }
}

/// col2im, [`Unfold`]'s gradient: every row entry added back onto its input pixel.
struct Fold(Unfold);

impl CustomOp1 for Fold {
    fn name(&self) -> &'static str {
        "fold"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let u = self.0;
        let cols = f32_slice(storage, layout)?;
        let plane = u.h * u.w;
        let b = cols.len() / (u.c * u.channel_len()).max(1);
        let mut out = vec![0.0f32; b * u.c * plane];
        out.par_chunks_mut(plane)
            .zip(cols.par_chunks(u.channel_len()))
            .for_each(|(dst, rows)| {
                let n = u.ho * u.wo;
                for i in 0..u.kh {
                    for j in 0..u.kw {
                        let row = &rows[(i * u.kw + j) * n..][..n];
                        let Some((cols, x0)) = u.source_cols(j) else {
                            continue;
                        };
                        for oy in 0..u.ho {
                            let Some(y) = u.source_row(i, oy) else {
                                continue;
                            };
                            let src = &row[oy * u.wo..][cols.clone()];
                            let dst = &mut dst[y * u.w + x0..];
                            for (d, s) in dst.iter_mut().step_by(u.stride).zip(src) {
                                *d += *s;
                            }
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(out), Shape::from((b, u.c, u.h, u.w))))
    }
}

/// `conv2d(x, w) + bias` with groups 1 and dilation 1: `x` `[B, C, H, W]`, `w`
/// `[O, C, kh, kw]`, the output `[B, O, H', W']` as candle's `Tensor::conv2d`.
pub fn conv2d(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    stride: usize,
    padding: usize,
) -> Result<Tensor> {
    let (b, c, h, wd) = x.dims4()?;
    let (o, c_w, kh, kw) = w.dims4()?;
    if c != c_w || stride == 0 || h + 2 * padding < kh || wd + 2 * padding < kw {
        candle_core::bail!(
            "conv2d: input {:?} does not fit kernel {:?} (stride {stride}, padding {padding})",
            x.dims(),
            w.dims()
        );
    }
    let ho = (h + 2 * padding - kh) / stride + 1;
    let wo = (wd + 2 * padding - kw) / stride + 1;
    let cols = if kh == 1 && kw == 1 && stride == 1 && padding == 0 {
        x.reshape((b, c, ho * wo))?
    } else {
        x.contiguous()?.apply_op1(Unfold {
            c,
            h,
            w: wd,
            kh,
            kw,
            stride,
            padding,
            ho,
            wo,
        })?
    };
    let y = w
        .reshape((o, c * kh * kw))?
        .broadcast_matmul(&cols)?
        .reshape((b, o, ho, wo))?;
    add_channel_bias(y, bias)
}

/// `y` `[B, O, H, W]` plus `bias` `[O]` on every pixel of its channel.
fn add_channel_bias(y: Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    match bias {
        Some(bias) => y.broadcast_add(&bias.reshape((1, bias.elem_count(), 1, 1))?),
        None => Ok(y),
    }
}

/// The decoder's transposed convolution, 2 × 2 with stride 2 (no padding): `x`
/// `[B, C, H, W]`, `w` `[C, O, 2, 2]`, the output `[B, O, 2H, 2W]` as candle's
/// `Tensor::conv_transpose2d`; each input pixel spreads over its own 2 × 2 output block,
/// so it is one matrix product and a pixel shuffle.
pub fn conv_transpose2x2(x: &Tensor, w: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    let (b, c, h, wd) = x.dims4()?;
    let (c_w, o, kh, kw) = w.dims4()?;
    if c != c_w || kh != 2 || kw != 2 {
        candle_core::bail!(
            "conv_transpose2x2: input {:?} does not fit kernel {:?}",
            x.dims(),
            w.dims()
        );
    }
    let z = w
        .reshape((c, o * 4))?
        .t()?
        .broadcast_matmul(&x.reshape((b, c, h * wd))?)?;
    // [B, (O, i, j), (h, w)] → y[b, o, 2h + i, 2w + j].
    let y = z
        .reshape((b, o, 2, 2, h, wd))?
        .permute((0, 1, 4, 2, 5, 3))?
        .reshape((b, o, 2 * h, 2 * wd))?;
    add_channel_bias(y, bias)
}

/// A candle `Conv2d` layer: in gemm while training, candle's operator otherwise.
pub fn conv_layer(conv: &Conv2d, x: &Tensor, train: bool) -> Result<Tensor> {
    let cfg = conv.config();
    if train && cfg.groups == 1 && cfg.dilation == 1 {
        conv2d(x, conv.weight(), conv.bias(), cfg.stride, cfg.padding)
    } else {
        candle_core::Module::forward(conv, x)
    }
}

/// A candle `ConvTranspose2d` layer: in gemm while training when it is 2 × 2 / stride 2,
/// candle's operator otherwise.
pub fn conv_transpose_layer(up: &ConvTranspose2d, x: &Tensor, train: bool) -> Result<Tensor> {
    let cfg = up.config();
    let plain = cfg.stride == 2
        && cfg.padding == 0
        && cfg.output_padding == 0
        && cfg.dilation == 1
        && up.weight().dims().get(2..) == Some(&[2, 2][..]);
    if train && plain {
        conv_transpose2x2(x, up.weight(), up.bias())
    } else {
        candle_core::Module::forward(up, x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    use crate::testutil::max_abs_diff;

    /// Values uniform in [-0.5, 0.5), from the project's seeded generator.
    fn random(shape: &[usize], seed: u64) -> Tensor {
        crate::testutil::random(shape, seed, 1.0, 0.0)
    }

    /// `ours` against candle's `theirs` on random input, weight and bias of `shapes`
    /// (seeded by `case`): the value and the gradients within 1e-4 (inputs in [-0.5, 0.5)).
    fn compare(
        case: usize,
        shapes: [&[usize]; 3],
        ours: impl Fn(&Tensor, &Tensor, &Tensor) -> Result<Tensor>,
        theirs: impl Fn(&Tensor, &Tensor, &Tensor) -> Result<Tensor>,
    ) {
        let seed = 10 * case as u64;
        let [x, w, bias] = [0, 1, 2].map(|i| random(shapes[i], seed + i as u64 + 1));
        let ours = value_and_grads(ours, &x, &w, &bias, seed + 4);
        let theirs = value_and_grads(theirs, &x, &w, &bias, seed + 4);
        for (what, (a, t)) in ["value", "d/dx", "d/dw", "d/dbias"]
            .iter()
            .zip(ours.iter().zip(&theirs))
        {
            assert_eq!(a.dims(), t.dims(), "case {case} {what}");
            let d = max_abs_diff(a, t);
            assert!(d < 1e-4, "case {case} {what}: differs by {d}");
        }
    }

    /// The value and both gradients (of Σ y · r for a random r) of `f` at `x`, `w`, `bias`.
    fn value_and_grads(
        f: impl Fn(&Tensor, &Tensor, &Tensor) -> Result<Tensor>,
        x: &Tensor,
        w: &Tensor,
        bias: &Tensor,
        seed: u64,
    ) -> [Tensor; 4] {
        let (xv, wv, bv) = (
            Var::from_tensor(x).unwrap(),
            Var::from_tensor(w).unwrap(),
            Var::from_tensor(bias).unwrap(),
        );
        let y = f(xv.as_tensor(), wv.as_tensor(), bv.as_tensor()).unwrap();
        let r = random(y.dims(), seed);
        let loss = (&y * &r).unwrap().sum_all().unwrap();
        let g = loss.backward().unwrap();
        [
            y,
            g.get(xv.as_tensor()).unwrap().clone(),
            g.get(wv.as_tensor()).unwrap().clone(),
            g.get(bv.as_tensor()).unwrap().clone(),
        ]
    }

    #[test]
    fn conv2d_matches_candle_in_value_and_gradients() {
        // (batch, channels in, out, size h × w, kernel, stride, padding): the network's
        // 3 × 3 blocks, a stride-2 stem, 1 × 1 shortcuts and heads, a 5 × 5 kernel (even
        // sizes under stride 2 with 1 × 1: candle's own backward cannot size the rest).
        let cases = [
            (2, 3, 8, 12, 16, 3, 1, 1),
            (3, 8, 12, 9, 11, 3, 2, 1),
            (2, 3, 6, 24, 32, 5, 2, 2),
            (2, 6, 10, 8, 6, 1, 2, 0),
            (2, 16, 8, 8, 8, 1, 1, 0),
            (1, 4, 5, 6, 6, 3, 1, 0),
        ];
        for (k, &(b, c, o, h, w, kern, stride, pad)) in cases.iter().enumerate() {
            compare(
                k,
                [&[b, c, h, w], &[o, c, kern, kern], &[o]],
                |x, w, bias| conv2d(x, w, Some(bias), stride, pad),
                |x, w, bias| {
                    x.conv2d(w, pad, stride, 1, 1)?
                        .broadcast_add(&bias.reshape((1, o, 1, 1))?)
                },
            );
        }
    }

    #[test]
    fn conv_transpose2x2_matches_candle_in_value_and_gradients() {
        for (k, &(b, c, o, h, w)) in [(2, 8, 6, 3, 4), (1, 5, 3, 1, 1), (3, 4, 8, 6, 5)]
            .iter()
            .enumerate()
        {
            compare(
                100 + k,
                [&[b, c, h, w], &[c, o, 2, 2], &[o]],
                |x, w, bias| conv_transpose2x2(x, w, Some(bias)),
                |x, w, bias| {
                    x.conv_transpose2d(w, 0, 0, 2, 1)?
                        .broadcast_add(&bias.reshape((1, o, 1, 1))?)
                },
            );
        }
    }

    #[test]
    fn shapes_that_do_not_fit_are_errors() {
        let x = Tensor::zeros((1, 3, 4, 4), DType::F32, &Device::Cpu).unwrap();
        let w = Tensor::zeros((2, 4, 3, 3), DType::F32, &Device::Cpu).unwrap();
        assert!(conv2d(&x, &w, None, 1, 1).is_err());
        let w = Tensor::zeros((3, 2, 3, 3), DType::F32, &Device::Cpu).unwrap();
        assert!(conv_transpose2x2(&x, &w, None).is_err());
    }
}
