//! The heatmap network's eval-mode forward for inference on the CPU, without autograd.
//!
//! Why: candle's CPU convolution re-lays every input out channel-last one element at a
//! time, builds its patch matrix with strided writes and scatters its result back, and
//! each batch norm costs four more passes over the activation; on this network those
//! copies cost more than the arithmetic. Here each batch norm is folded into its
//! convolution's weights and bias once at load, activations are kept channel-major over
//! the batch (`[C][B][H][W]`) so every layer is one matrix product whose result is already
//! the next layer's input, and bias, shortcut and ReLU are applied in one pass over it.
//! Only the finest head and the floor head are computed (what a sensor plane needs).
//! [`crate::net::HeatmapNet::forward_all`] stays the reference: a test holds the two
//! together on random weights, batch-norm statistics and images.

use crate::config::ModelConfig;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use rayon::prelude::*;
use std::collections::HashMap;

/// Errors of this module are the tensor library's, or a variable the config implies but
/// the map lacks.
type Result<T> = std::result::Result<T, crate::HeatmapError>;

/// Activations `[c][b][h][w]`, row-major.
struct Act {
    c: usize,
    b: usize,
    h: usize,
    w: usize,
    data: Vec<f32>,
}

/// A convolution with its batch norm folded in: `[cout, cin · k · k]` weights (candle's
/// `[cout, cin, kh, kw]` flattened), a bias per output channel.
struct Conv {
    w: Tensor,
    bias: Vec<f32>,
    cin: usize,
    k: usize,
    stride: usize,
    pad: usize,
}

/// What follows the matrix product.
#[derive(Clone, Copy)]
enum Epilogue<'a> {
    /// Bias only (a head).
    Linear,
    /// Bias, then ReLU.
    Relu,
    /// Bias, plus the shortcut, then ReLU (a residual block's end).
    AddRelu(&'a Act),
}

fn var(vars: &HashMap<String, Tensor>, name: &str) -> Result<Tensor> {
    vars.get(name)
        .cloned()
        .ok_or_else(|| crate::HeatmapError::Config(format!("the network has no variable {name}")))
}

fn vec1(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
}

impl Conv {
    /// The convolution `conv` (`{conv}.weight`, optionally `{conv}.bias`) followed by the
    /// batch norm `bn` (`None`: no batch norm).
    fn load(
        vars: &HashMap<String, Tensor>,
        conv: &str,
        bn: Option<&str>,
        stride: usize,
        pad: usize,
    ) -> Result<Self> {
        let w = var(vars, &format!("{conv}.weight"))?;
        let (cout, cin, k, _) = w.dims4()?;
        let mut wv = vec1(&w)?;
        let mut bias = match vars.get(&format!("{conv}.bias")) {
            Some(b) => vec1(b)?,
            None => vec![0.0; cout],
        };
        if let Some(bn) = bn {
            let gamma = vec1(&var(vars, &format!("{bn}.weight"))?)?;
            let beta = vec1(&var(vars, &format!("{bn}.bias"))?)?;
            let mean = vec1(&var(vars, &format!("{bn}.running_mean"))?)?;
            let var_ = vec1(&var(vars, &format!("{bn}.running_var"))?)?;
            let per = cin * k * k;
            for o in 0..cout {
                // candle's BatchNorm in eval mode: (x − μ) / √(σ² + ε) · γ + β, ε = 1e-5.
                let scale = gamma[o] / (var_[o] + 1e-5).sqrt();
                for v in &mut wv[o * per..(o + 1) * per] {
                    *v *= scale;
                }
                bias[o] = (bias[o] - mean[o]) * scale + beta[o];
            }
        }
        Ok(Self {
            w: Tensor::from_vec(wv, (cout, cin * k * k), &Device::Cpu)?,
            bias,
            cin,
            k,
            stride,
            pad,
        })
    }

    fn cout(&self) -> usize {
        self.bias.len()
    }

    /// The convolution of `x`, then `epi`.
    fn forward(&self, x: &Act, epi: Epilogue) -> Result<Act> {
        let (k, s, p) = (self.k, self.stride, self.pad);
        let oh = (x.h + 2 * p - k) / s + 1;
        let ow = (x.w + 2 * p - k) / s + 1;
        let n = x.b * oh * ow;
        let rows = self.cin * k * k;
        let col = if k == 1 && s == 1 && p == 0 {
            x.data.clone()
        } else {
            im2col(x, k, s, p, oh, ow)
        };
        let col = Tensor::from_vec(col, (rows, n), &Device::Cpu)?;
        let mut out = vec1(&self.w.matmul(&col)?)?;
        let hw = n;
        out.par_chunks_mut(hw).enumerate().for_each(|(o, row)| {
            let b = self.bias[o];
            match epi {
                Epilogue::Linear => row.iter_mut().for_each(|v| *v += b),
                Epilogue::Relu => row.iter_mut().for_each(|v| *v = (*v + b).max(0.0)),
                Epilogue::AddRelu(s) => {
                    let sr = &s.data[o * hw..(o + 1) * hw];
                    row.iter_mut()
                        .zip(sr)
                        .for_each(|(v, &r)| *v = (*v + b + r).max(0.0));
                }
            }
        });
        Ok(Act {
            c: self.cout(),
            b: x.b,
            h: oh,
            w: ow,
            data: out,
        })
    }
}

/// The patch matrix `[cin · k · k, b · oh · ow]` of `x`: row `(c, ky, kx)` holds input
/// pixel `(oy·s + ky − p, ox·s + kx − p)` of channel `c` for every output pixel, 0 outside.
fn im2col(x: &Act, k: usize, s: usize, p: usize, oh: usize, ow: usize) -> Vec<f32> {
    let n = x.b * oh * ow;
    let mut col = vec![0.0f32; x.c * k * k * n];
    let plane = x.h * x.w;
    col.par_chunks_mut(n).enumerate().for_each(|(r, row)| {
        let (c, ky, kx) = (r / (k * k), (r / k) % k, r % k);
        for b in 0..x.b {
            let src = &x.data[(c * x.b + b) * plane..(c * x.b + b + 1) * plane];
            for oy in 0..oh {
                let iy = (oy * s + ky) as isize - p as isize;
                if iy < 0 || iy >= x.h as isize {
                    continue;
                }
                let src_row = &src[iy as usize * x.w..(iy as usize + 1) * x.w];
                let dst = &mut row[(b * oh + oy) * ow..(b * oh + oy + 1) * ow];
                // Output columns whose input column lies inside the image.
                let ox0 = p.saturating_sub(kx).div_ceil(s);
                let ox1 = ((x.w + p).saturating_sub(kx)).div_ceil(s).min(ow);
                if s == 1 {
                    if ox0 < ox1 {
                        let ix0 = ox0 + kx - p;
                        dst[ox0..ox1].copy_from_slice(&src_row[ix0..ix0 + (ox1 - ox0)]);
                    }
                } else {
                    for (ox, d) in dst.iter_mut().enumerate().take(ox1).skip(ox0) {
                        *d = src_row[ox * s + kx - p];
                    }
                }
            }
        }
    });
    col
}

/// A 2 × 2, stride-2 transposed convolution: `[(cout, i, j), cin]` weights and a bias.
struct Up {
    w: Tensor,
    bias: Vec<f32>,
}

impl Up {
    fn load(vars: &HashMap<String, Tensor>, name: &str) -> Result<Self> {
        let w = var(vars, &format!("{name}.weight"))?;
        let (cin, cout, kh, kw) = w.dims4()?;
        if (kh, kw) != (2, 2) {
            return Err(crate::HeatmapError::Config(format!(
                "{name}: a {kh} × {kw} transposed convolution, the decoder's are 2 × 2"
            )));
        }
        let w = w.reshape((cin, cout * 4))?.t()?.contiguous()?;
        let bias = vec1(&var(vars, &format!("{name}.bias"))?)?;
        Ok(Self { w, bias })
    }

    fn forward(&self, x: &Act) -> Result<Act> {
        let cout = self.bias.len();
        let n = x.b * x.h * x.w;
        let xt = Tensor::from_slice(&x.data, (x.c, n), &Device::Cpu)?;
        let t = vec1(&self.w.matmul(&xt)?)?;
        let (oh, ow) = (2 * x.h, 2 * x.w);
        let mut out = vec![0.0f32; cout * x.b * oh * ow];
        out.par_chunks_mut(x.b * oh * ow)
            .enumerate()
            .for_each(|(o, dst)| {
                let bias = self.bias[o];
                for i in 0..2 {
                    for j in 0..2 {
                        let src = &t[(o * 4 + i * 2 + j) * n..(o * 4 + i * 2 + j + 1) * n];
                        for b in 0..x.b {
                            for y in 0..x.h {
                                let row = &src[(b * x.h + y) * x.w..(b * x.h + y + 1) * x.w];
                                let d = &mut dst[(b * oh + 2 * y + i) * ow..];
                                for (xx, &v) in row.iter().enumerate() {
                                    d[2 * xx + j] = v + bias;
                                }
                            }
                        }
                    }
                }
            });
        Ok(Act {
            c: cout,
            b: x.b,
            h: oh,
            w: ow,
            data: out,
        })
    }
}

/// A residual block: `a` (conv + BN + ReLU), `b` (conv + BN), the shortcut.
struct Block {
    a: Conv,
    b: Conv,
    shortcut: Option<Conv>,
}

/// A decoder block: up, two conv + BN + ReLU, the head where it is the finest.
struct UpBlock {
    up: Up,
    c1: Conv,
    c2: Conv,
}

/// A dense layer `[out, in]` and its bias.
struct Dense {
    w: Tensor,
    bias: Vec<f32>,
}

impl Dense {
    fn load(vars: &HashMap<String, Tensor>, name: &str) -> Result<Self> {
        Ok(Self {
            w: var(vars, &format!("{name}.weight"))?,
            bias: vec1(&var(vars, &format!("{name}.bias"))?)?,
        })
    }

    /// `x`: `[rows, in]` → `[rows, out]`, with ReLU when `relu`.
    fn forward(&self, x: Vec<f32>, rows: usize, relu: bool) -> Result<Vec<f32>> {
        let din = self.w.dim(1)?;
        let x = Tensor::from_vec(x, (rows, din), &Device::Cpu)?;
        let mut y = vec1(&x.matmul(&self.w.t()?)?)?;
        let dout = self.bias.len();
        for r in y.chunks_mut(dout) {
            for (v, &b) in r.iter_mut().zip(&self.bias) {
                *v += b;
                if relu {
                    *v = v.max(0.0);
                }
            }
        }
        Ok(y)
    }
}

/// The inference network of one heatmap model.
pub struct InferenceNet {
    cfg: ModelConfig,
    stem: Conv,
    blocks: Vec<Block>,
    bridge: Dense,
    floor: Option<(Dense, Dense)>,
    ups: Vec<UpBlock>,
    head: Conv,
}

/// What [`InferenceNet::forward`] gives: the finest head's band logits `[B, N, S, S]`
/// (after the pixel shuffle of a sub-pixel head) and, with a floor head, `[B, floors]`.
pub struct InferenceOut {
    /// The finest head's band logits.
    pub logits: Tensor,
    /// The floor logits, with a floor head.
    pub floor_logits: Option<Tensor>,
}

impl InferenceNet {
    /// Folds the trained variables of a [`crate::net::HeatmapNet`] of `cfg` into the
    /// inference layers.
    pub fn new(cfg: &ModelConfig, varmap: &VarMap) -> Result<Self> {
        let vars: HashMap<String, Tensor> = varmap
            .data()
            .lock()
            .map_err(|_| crate::HeatmapError::Config("variable map poisoned".into()))?
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        let [_, stem_stride, stem_pad] = cfg.stem_geometry();
        let stem = Conv::load(
            &vars,
            "encoder.stem.conv",
            Some("encoder.stem.bn"),
            stem_stride,
            stem_pad,
        )?;
        let mut blocks = Vec::new();
        let mut cin = cfg.encoder_widths[0];
        for (s, &cout) in cfg.encoder_widths.iter().enumerate() {
            for b in 0..cfg.blocks_per_stage.max(1) {
                let stride = if s > 0 && b == 0 { 2 } else { 1 };
                let p = format!("encoder.stage{s}.{b}");
                let shortcut = if stride != 1 || cin != cout {
                    Some(Conv::load(
                        &vars,
                        &format!("{p}.down"),
                        Some(&format!("{p}.down_bn")),
                        stride,
                        0,
                    )?)
                } else {
                    None
                };
                blocks.push(Block {
                    a: Conv::load(
                        &vars,
                        &format!("{p}.a.conv"),
                        Some(&format!("{p}.a.bn")),
                        stride,
                        1,
                    )?,
                    b: Conv::load(&vars, &format!("{p}.b"), Some(&format!("{p}.b_bn")), 1, 1)?,
                    shortcut,
                });
                cin = cout;
            }
        }
        let floor = if cfg.floors >= 2 {
            Some((
                Dense::load(&vars, "floor_fc1")?,
                Dense::load(&vars, "floor_fc2")?,
            ))
        } else {
            None
        };
        let mut ups = Vec::new();
        for k in 0..cfg.decoder_widths.len() {
            let p = format!("up{k}");
            ups.push(UpBlock {
                up: Up::load(&vars, &format!("{p}.up"))?,
                c1: Conv::load(
                    &vars,
                    &format!("{p}.c1.conv"),
                    Some(&format!("{p}.c1.bn")),
                    1,
                    1,
                )?,
                c2: Conv::load(
                    &vars,
                    &format!("{p}.c2.conv"),
                    Some(&format!("{p}.c2.bn")),
                    1,
                    1,
                )?,
            });
        }
        let last = cfg.decoder_widths.len() - 1;
        Ok(Self {
            cfg: cfg.clone(),
            stem,
            blocks,
            bridge: Dense::load(&vars, "bridge")?,
            floor,
            ups,
            head: Conv::load(&vars, &format!("up{last}.head"), None, 1, 0)?,
        })
    }

    /// `x`: `[B · cameras, 3, H, W]` at the input size, each frame set's views
    /// consecutive in rig order, as [`crate::net::HeatmapNet::forward_all`] takes it.
    pub fn forward(&self, x: &Tensor) -> Result<InferenceOut> {
        let (bn, c, h, w) = x.dims4()?;
        let n_cam = self.cfg.cameras.max(1);
        // A wrong shape would index out of the folded weights' bounds below.
        if c != 3 || [w, h] != self.cfg.input || bn == 0 || bn % n_cam != 0 {
            return Err(crate::HeatmapError::Input(format!(
                "input batch [{bn}, {c}, {h}, {w}] is not [k · {n_cam}, 3, {}, {}] \
                 (model.input, model.cameras)",
                self.cfg.input[1], self.cfg.input[0]
            )));
        }
        // [B, C, H, W] → [C, B, H, W].
        let data = vec1(&x.permute((1, 0, 2, 3))?.contiguous()?)?;
        let mut y = self.stem.forward(
            &Act {
                c,
                b: bn,
                h,
                w,
                data,
            },
            Epilogue::Relu,
        )?;
        for blk in &self.blocks {
            let a = blk.a.forward(&y, Epilogue::Relu)?;
            let s = match &blk.shortcut {
                Some(sc) => sc.forward(&y, Epilogue::Linear)?,
                None => y,
            };
            y = blk.b.forward(&a, Epilogue::AddRelu(&s))?;
        }
        let bsz = bn / n_cam;
        let plane = y.h * y.w;
        // Each frame set's views side by side: [B, cameras · C · h · w].
        let per_img = y.c * plane;
        let mut fused = vec![0.0f32; bn * per_img];
        for img in 0..bn {
            for ch in 0..y.c {
                let src = &y.data[(ch * bn + img) * plane..(ch * bn + img + 1) * plane];
                fused[img * per_img + ch * plane..img * per_img + (ch + 1) * plane]
                    .copy_from_slice(src);
            }
        }
        let bridged = self.bridge.forward(fused, bsz, true)?;
        let dbb = self.bridge.bias.len();
        let floor_logits = match &self.floor {
            Some((fc1, fc2)) => {
                let mut inp = Vec::with_capacity(bsz * (y.c + dbb));
                for set in 0..bsz {
                    for ch in 0..y.c {
                        let mut sum = 0.0f32;
                        for k in 0..n_cam {
                            let img = set * n_cam + k;
                            let src = &y.data[(ch * bn + img) * plane..(ch * bn + img + 1) * plane];
                            sum += src.iter().sum::<f32>() / plane as f32;
                        }
                        inp.push(sum / n_cam as f32);
                    }
                    inp.extend_from_slice(&bridged[set * dbb..(set + 1) * dbb]);
                }
                let hidden = fc1.forward(inp, bsz, true)?;
                let logits = fc2.forward(hidden, bsz, false)?;
                let floors = fc2.bias.len();
                Some(Tensor::from_vec(logits, (bsz, floors), &Device::Cpu)?)
            }
            None => None,
        };
        // [B, (c, y, x)] → [c, B, y, x].
        let b = self.cfg.bridge_size;
        let c0 = dbb / (b * b);
        let mut d = vec![0.0f32; dbb * bsz];
        for set in 0..bsz {
            for ch in 0..c0 {
                d[(ch * bsz + set) * b * b..(ch * bsz + set + 1) * b * b].copy_from_slice(
                    &bridged[set * dbb + ch * b * b..set * dbb + (ch + 1) * b * b],
                );
            }
        }
        let mut y = Act {
            c: c0,
            b: bsz,
            h: b,
            w: b,
            data: d,
        };
        for blk in &self.ups {
            let u = blk.up.forward(&y)?;
            let u = blk.c1.forward(&u, Epilogue::Relu)?;
            y = blk.c2.forward(&u, Epilogue::Relu)?;
        }
        let h = self.head.forward(&y, Epilogue::Linear)?;
        let logits = Tensor::from_vec(h.data, (h.c, h.b, h.h, h.w), &Device::Cpu)?
            .permute((1, 0, 2, 3))?
            .contiguous()?;
        let logits = if self.cfg.subpixel_head {
            crate::net::pixel_shuffle(&logits, self.cfg.bands, self.cfg.subpixel())?
        } else {
            logits
        };
        Ok(InferenceOut {
            logits,
            floor_logits,
        })
    }
}
