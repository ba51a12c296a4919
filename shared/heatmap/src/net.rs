//! The networks (paper §III-B): a ResNet encoder without its fully connected layers, a
//! bridge from image space to heatmap space, and a decoder of upsampling blocks whose last
//! blocks each emit a heatmap (multi-scale supervision); and PoseNet on the same encoder.

use crate::bntrain::batch_norm as batch_norm_layer;
use crate::config::ModelConfig;
use crate::gemmconv::{conv_layer, conv_transpose_layer};
use candle_core::{Module, Result, Tensor};
use candle_nn::{
    BatchNorm, Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig, Linear, VarBuilder,
    batch_norm, conv_transpose2d, conv2d, conv2d_no_bias, linear,
};

fn conv3(cin: usize, cout: usize, stride: usize, vb: VarBuilder) -> Result<Conv2d> {
    conv2d_no_bias(
        cin,
        cout,
        3,
        Conv2dConfig {
            padding: 1,
            stride,
            ..Default::default()
        },
        vb,
    )
}

/// How a forward pass normalises: with the running statistics (evaluation) or the batch's
/// (training). A data-parallel training step runs several replicas of one step over parts
/// of its batch at once; only the first updates the running statistics, so they are the
/// same from run to run whatever the threads' timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pass {
    /// The running statistics; the weights are not trained.
    Eval,
    /// The batch's statistics, updating the running ones.
    Train,
    /// The batch's statistics, leaving the running ones to the first replica.
    Replica,
}

impl Pass {
    /// A training pass: batch statistics and the training convolutions.
    pub fn train(self) -> bool {
        self != Pass::Eval
    }
}

impl From<bool> for Pass {
    fn from(train: bool) -> Self {
        if train { Pass::Train } else { Pass::Eval }
    }
}

/// The batch norm of a pass, then a ReLU with `relu`.
fn norm(bn: &BatchNorm, x: &Tensor, pass: Pass, relu: bool) -> Result<Tensor> {
    batch_norm_layer(bn, x, pass.train(), pass == Pass::Train, relu)
}

/// conv → BatchNorm → ReLU.
struct ConvBnRelu {
    conv: Conv2d,
    bn: BatchNorm,
}

impl ConvBnRelu {
    fn new(cin: usize, cout: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            conv: conv3(cin, cout, stride, vb.pp("conv"))?,
            bn: batch_norm(cout, 1e-5, vb.pp("bn"))?,
        })
    }

    /// The encoder's stem: [`ModelConfig::stem_geometry`]'s kernel, stride and padding.
    fn stem(
        cin: usize,
        cout: usize,
        [kernel, stride, padding]: [usize; 3],
        vb: VarBuilder,
    ) -> Result<Self> {
        let cfg = Conv2dConfig {
            padding,
            stride,
            ..Default::default()
        };
        Ok(Self {
            conv: conv2d_no_bias(cin, cout, kernel, cfg, vb.pp("conv"))?,
            bn: batch_norm(cout, 1e-5, vb.pp("bn"))?,
        })
    }

    fn forward(&self, x: &Tensor, pass: Pass) -> Result<Tensor> {
        norm(
            &self.bn,
            &conv_layer(&self.conv, x, pass.train())?,
            pass,
            true,
        )
    }
}

/// ResNet basic block: two 3 × 3 convolutions and a shortcut.
struct BasicBlock {
    a: ConvBnRelu,
    b_conv: Conv2d,
    b_bn: BatchNorm,
    shortcut: Option<(Conv2d, BatchNorm)>,
}

impl BasicBlock {
    fn new(cin: usize, cout: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        let shortcut = if stride != 1 || cin != cout {
            let cfg = Conv2dConfig {
                stride,
                ..Default::default()
            };
            Some((
                conv2d_no_bias(cin, cout, 1, cfg, vb.pp("down"))?,
                batch_norm(cout, 1e-5, vb.pp("down_bn"))?,
            ))
        } else {
            None
        };
        Ok(Self {
            a: ConvBnRelu::new(cin, cout, stride, vb.pp("a"))?,
            b_conv: conv3(cout, cout, 1, vb.pp("b"))?,
            b_bn: batch_norm(cout, 1e-5, vb.pp("b_bn"))?,
            shortcut,
        })
    }

    fn forward(&self, x: &Tensor, pass: Pass) -> Result<Tensor> {
        let train = pass.train();
        let y = self.a.forward(x, pass)?;
        let y = norm(
            &self.b_bn,
            &conv_layer(&self.b_conv, &y, train)?,
            pass,
            false,
        )?;
        let s = match &self.shortcut {
            Some((c, bn)) => norm(bn, &conv_layer(c, x, train)?, pass, false)?,
            None => x.clone(),
        };
        (y + s)?.relu()
    }
}

/// The encoder: a stride-2 stem (stride 4 over a frame twice as fine with
/// [`ModelConfig::full_res_stem`]), then stages of basic blocks, each after the first halving
/// the resolution.
pub struct Encoder {
    stem: ConvBnRelu,
    blocks: Vec<BasicBlock>,
}

impl Encoder {
    /// Builds the stem and stages for `cfg`, with variables under `vb`'s prefix.
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<Self> {
        let w = &cfg.encoder_widths;
        let stem = ConvBnRelu::stem(3, w[0], cfg.stem_geometry(), vb.pp("stem"))?;
        let mut blocks = Vec::new();
        let mut cin = w[0];
        for (s, &cout) in w.iter().enumerate() {
            for b in 0..cfg.blocks_per_stage.max(1) {
                let stride = if s > 0 && b == 0 { 2 } else { 1 };
                blocks.push(BasicBlock::new(
                    cin,
                    cout,
                    stride,
                    vb.pp(format!("stage{s}.{b}")),
                )?);
                cin = cout;
            }
        }
        Ok(Self { stem, blocks })
    }

    /// `[B, C, h, w]` features of a `[B, 3, H, W]` batch: `C` is the last stage's width,
    /// `[w, h]` is [`ModelConfig::encoder_output`]. In a training pass ([`Pass::train`]),
    /// batch norm uses the batch's statistics.
    pub fn forward(&self, x: &Tensor, pass: impl Into<Pass>) -> Result<Tensor> {
        let pass = pass.into();
        let mut y = self.stem.forward(x, pass)?;
        for b in &self.blocks {
            y = b.forward(&y, pass)?;
        }
        Ok(y)
    }
}

/// Decoder block: transposed convolution 2 × 2 / stride 2, then 2 × [3 × 3 conv + BN + ReLU].
struct UpBlock {
    up: ConvTranspose2d,
    c1: ConvBnRelu,
    c2: ConvBnRelu,
    head: Option<Conv2d>,
}

impl UpBlock {
    fn forward(&self, x: &Tensor, pass: Pass) -> Result<(Tensor, Option<Tensor>)> {
        let train = pass.train();
        let y = conv_transpose_layer(&self.up, x, train)?;
        let y = self.c2.forward(&self.c1.forward(&y, pass)?, pass)?;
        let h = match &self.head {
            Some(head) => Some(conv_layer(head, &y, train)?),
            None => None,
        };
        Ok((y, h))
    }
}

/// The heatmap regressor.
pub struct HeatmapNet {
    cfg: ModelConfig,
    encoder: Encoder,
    bridge: Linear,
    blocks: Vec<UpBlock>,
    /// With `floors` ≥ 2: pooled encoder features and the bridge's → hidden → floor logits.
    floor_head: Option<(Linear, Linear)>,
}

/// What [`HeatmapNet::forward_all`] gives.
pub struct HeatmapOut {
    /// The band logits of every output block, coarse to fine, each `[B, N, S, S]`.
    pub heads: Vec<Tensor>,
    /// `[B, floors]` floor logits, with a floor head.
    pub floor_logits: Option<Tensor>,
}

/// Width of the floor head's hidden layer.
const FLOOR_HIDDEN: usize = 64;

impl HeatmapNet {
    /// Builds the encoder, bridge and decoder for `cfg`, with variables under `vb`'s prefix.
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<Self> {
        let encoder = Encoder::new(cfg, vb.pp("encoder"))?;
        let [ew, eh] = cfg.encoder_output();
        let enc_c = *cfg.encoder_widths.last().unwrap_or(&1);
        let b = cfg.bridge_size;
        let dw = &cfg.decoder_widths;
        // A convolution whose kernel covers the whole encoder output, i.e. a linear map:
        // every image position may vote for every map position (pooling would lose where
        // things are in the view).
        // With a rig, the cameras' features lie side by side (camera-major) at its input.
        let bridge = linear(
            enc_c * ew * eh * cfg.cameras,
            dw[0] * b * b,
            vb.pp("bridge"),
        )?;
        let floor_head = if cfg.floors >= 2 {
            Some((
                linear(enc_c + dw[0] * b * b, FLOOR_HIDDEN, vb.pp("floor_fc1"))?,
                linear(FLOOR_HIDDEN, cfg.floors, vb.pp("floor_fc2"))?,
            ))
        } else {
            None
        };
        let mut blocks = Vec::new();
        for (k, &cout) in dw.iter().enumerate() {
            let cin = if k == 0 { dw[0] } else { dw[k - 1] };
            let vbk = vb.pp(format!("up{k}"));
            let up = conv_transpose2d(
                cin,
                cout,
                2,
                ConvTranspose2dConfig {
                    stride: 2,
                    ..Default::default()
                },
                vbk.pp("up"),
            )?;
            let last = k + 1 == dw.len();
            let head = if k >= cfg.base_blocks {
                Some(conv2d(
                    cout,
                    if last {
                        cfg.subpixel() * cfg.subpixel() * cfg.bands
                    } else {
                        cfg.bands
                    },
                    1,
                    Default::default(),
                    vbk.pp("head"),
                )?)
            } else {
                None
            };
            blocks.push(UpBlock {
                up,
                c1: ConvBnRelu::new(cout, cout, 1, vbk.pp("c1"))?,
                c2: ConvBnRelu::new(cout, cout, 1, vbk.pp("c2"))?,
                head,
            });
        }
        Ok(Self {
            cfg: cfg.clone(),
            encoder,
            bridge,
            blocks,
            floor_head,
        })
    }

    /// `x`: `[B · cameras, 3, H, W]` in [0, 1], each frame set's views consecutive in rig
    /// order. Returns the band logits of every output block, coarse to fine, each
    /// `[B, N, S, S]`.
    pub fn forward(&self, x: &Tensor, pass: impl Into<Pass>) -> Result<Vec<Tensor>> {
        Ok(self.forward_all(x, pass)?.heads)
    }

    /// [`Self::forward`] and the floor logits.
    pub fn forward_all(&self, x: &Tensor, pass: impl Into<Pass>) -> Result<HeatmapOut> {
        let pass = pass.into();
        let f = self.encoder.forward(x, pass)?;
        let n_cam = self.cfg.cameras.max(1);
        let bsz = f.dim(0)? / n_cam;
        let b = self.cfg.bridge_size;
        // [B·N, C, h, w] → [B, N·C·h·w]: the views' features side by side.
        let fused = f.reshape((bsz, ()))?;
        let bridged = self.bridge.forward(&fused)?.relu()?;
        let floor_logits = match &self.floor_head {
            Some((fc1, fc2)) => {
                let c = f.dim(1)?;
                let pooled = f.mean((2, 3))?.reshape((bsz, n_cam, c))?.mean(1)?;
                let h = fc1
                    .forward(&Tensor::cat(&[&pooled, &bridged], 1)?)?
                    .relu()?;
                Some(fc2.forward(&h)?)
            }
            None => None,
        };
        let mut y = bridged.reshape((bsz, self.cfg.decoder_widths[0], b, b))?;
        let mut heads = Vec::new();
        let n = self.blocks.len();
        for (k, blk) in self.blocks.iter().enumerate() {
            let (next, h) = blk.forward(&y, pass)?;
            if let Some(h) = h {
                heads.push(if k + 1 == n && self.cfg.subpixel_head {
                    pixel_shuffle(&h, self.cfg.bands, self.cfg.subpixel())?
                } else {
                    h
                });
            }
            y = next;
        }
        Ok(HeatmapOut {
            heads,
            floor_logits,
        })
    }
}

/// `[B, r²N, S, S]` → `[B, N, rS, rS]`: channel `r²n + ri + j` becomes sub-cell (i, j) of
/// band n (row offset i, column offset j).
pub(crate) fn pixel_shuffle(h: &Tensor, bands: usize, r: usize) -> Result<Tensor> {
    let (b, _, s, _) = h.dims4()?;
    h.reshape((b, bands, r, r, s, s))?
        .permute((0, 1, 4, 2, 5, 3))?
        .contiguous()?
        .reshape((b, bands, r * s, r * s))
}

/// PoseNet: the same encoder, global average pooling, two fully connected layers to
/// (x, y, cos θ, sin θ), positions normalised to the map extent.
pub struct PoseNet {
    encoder: Encoder,
    fc1: Linear,
    fc2: Linear,
}

impl PoseNet {
    /// Builds the encoder and the two fully connected layers for `cfg`, with variables under
    /// `vb`'s prefix.
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<Self> {
        let c = *cfg.encoder_widths.last().unwrap_or(&1);
        Ok(Self {
            encoder: Encoder::new(cfg, vb.pp("encoder"))?,
            fc1: linear(c, 256, vb.pp("fc1"))?,
            fc2: linear(256, 4, vb.pp("fc2"))?,
        })
    }

    /// `[B, 4]`: x and y in [0, 1] of the map extent, cos θ, sin θ.
    pub fn forward(&self, x: &Tensor, pass: impl Into<Pass>) -> Result<Tensor> {
        let f = self.encoder.forward(x, pass)?.mean((2, 3))?;
        self.fc2.forward(&self.fc1.forward(&f)?.relu()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn pixel_shuffle_puts_each_channel_in_its_sub_cell() {
        // 2 bands, r² sub-channels each, on a 3 × 3 grid: value = 1000·band + 100·i + 10·j
        // + cell, so every output cell says where it came from; for r = 2 and 3.
        let (bands, s) = (2usize, 3usize);
        for r in [2usize, 3] {
            let mut v = Vec::new();
            for n in 0..bands {
                for i in 0..r {
                    for j in 0..r {
                        for cell in 0..s * s {
                            v.push((1000 * n + 100 * i + 10 * j + cell) as f32);
                        }
                    }
                }
            }
            let h = Tensor::from_vec(v, (1, r * r * bands, s, s), &Device::Cpu).unwrap();
            let out = pixel_shuffle(&h, bands, r).unwrap();
            assert_eq!(out.dims(), &[1, bands, r * s, r * s]);
            let out = out.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for n in 0..bands {
                for y in 0..r * s {
                    for x in 0..r * s {
                        let (row, i, c, j) = (y / r, y % r, x / r, x % r);
                        let want = (1000 * n + 100 * i + 10 * j + row * s + c) as f32;
                        assert_eq!(
                            out[(n * r * s + y) * r * s + x],
                            want,
                            "r {r}, band {n} at ({x}, {y})"
                        );
                    }
                }
            }
        }
    }
}
