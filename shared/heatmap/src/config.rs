//! The network's shape as data: a small default that trains on a 2-core CPU, and the
//! paper's sizes as a named preset for a GPU.

use serde::{Deserialize, Serialize};

/// Which network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Arch {
    /// Image → bird's-eye pose-likelihood heatmap (the paper's sensor model).
    Heatmap,
    /// Image → (x, y, cos θ, sin θ) by direct regression (the PoseNet baseline).
    Posenet,
}

impl Arch {
    /// The lowercase name, as the model card writes it.
    pub fn as_str(&self) -> &'static str {
        match self {
            Arch::Heatmap => "heatmap",
            Arch::Posenet => "posenet",
        }
    }
}

/// Shape of the encoder and the decoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Which network this shape is for.
    pub arch: Arch,
    /// Network input `[width, height]`; frames are box-downsampled to it.
    pub input: [usize; 2],
    /// Encoder stage widths; the stem halves the resolution, every stage after the first
    /// halves it again (a ResNet without its fully connected layers).
    pub encoder_widths: Vec<usize>,
    /// Residual blocks per stage (basic blocks, two 3 × 3 convolutions each).
    pub blocks_per_stage: usize,
    /// Side of the square feature map the bridge produces.
    pub bridge_size: usize,
    /// Decoder widths, one per upsampling block: the first `base_blocks` are base blocks,
    /// the rest output blocks that each emit a heatmap.
    pub decoder_widths: Vec<usize>,
    /// How many leading decoder blocks emit no heatmap.
    pub base_blocks: usize,
    /// Likelihood bands N.
    pub bands: usize,
    /// Bands summed into the sensor plane (the top n of N).
    pub top_bands: usize,
    /// σ of the target Gaussian around the true position, metres.
    pub target_sigma_m: f64,
    /// The last head predicts each band at r × r sub-cells (a 1 × 1 convolution to r²N
    /// channels, then a pixel shuffle; r = `subpixel_factor`), so the finest heatmap has r
    /// times the last block's resolution at a fraction of the cost of another upsampling
    /// block.
    #[serde(default)]
    pub subpixel_head: bool,
    /// r of the sub-pixel head (2 ..= 4): 3 turns the default's 64 × 64 into 192 × 192, 0.42 m
    /// per cell over the 80 m car park, finer than the 0.5 m belief grid. Ignored without
    /// `subpixel_head`.
    #[serde(default = "two", skip_serializing_if = "is_two")]
    pub subpixel_factor: usize,
    /// The stem reads the camera's frame at twice the resolution a plain stem would: a
    /// 6 × 6 stride-4 convolution (`input` is then the full frame) in place of the
    /// 3 × 3 stride-2 one over a 2 × box-downsampled frame. Its features are the same size,
    /// so it costs one wider first layer; a plain model's stem converts exactly (each tap
    /// spread over the 2 × 2 pixels it averaged), so fine-tuning starts from its function.
    #[serde(default, skip_serializing_if = "is_false")]
    pub full_res_stem: bool,
    /// Views per input: a rig's cameras, each through the one shared encoder; their
    /// features are laid side by side into the bridge, so each camera has its own bridge
    /// weights (where a view's content lies on the map depends on where the camera looks).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub cameras: usize,
    /// Storeys the model tells apart: with 2 or more, a floor head (the views' pooled
    /// features and the bridge's) gives p(floor | views), and floor f's likelihood is the
    /// plane × p(f). 1: no floor head, the plane is every floor's.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub floors: usize,
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if takes a reference
fn is_false(v: &bool) -> bool {
    !*v
}

fn one() -> usize {
    1
}

fn two() -> usize {
    2
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if takes a reference
fn is_two(v: &usize) -> bool {
    *v == 2
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's skip_serializing_if takes a reference
fn is_one(v: &usize) -> bool {
    *v == 1
}

impl ModelConfig {
    /// The CPU default: 64 × 48 input, encoder widths 12–96, a bridge to 2 × 2, five
    /// decoder blocks to 64 × 64 with heads at 8, 16, 32 and 64 (1.25 m per cell over the
    /// 80 m car park). A sub-pixel last head (`subpixel_head`) gives 128 × 128 (r = 2) or
    /// 192 × 192 (r = 3); neither is the default: fine-tuned into the rig's model, the finer
    /// plane was no more precise on the validation drive and surer of its false peaks.
    pub fn small(arch: Arch) -> Self {
        Self {
            arch,
            input: [64, 48],
            encoder_widths: vec![12, 24, 48, 96],
            blocks_per_stage: 1,
            bridge_size: 2,
            decoder_widths: vec![96, 64, 48, 32, 16],
            base_blocks: 1,
            bands: 8,
            top_bands: 2,
            target_sigma_m: 3.0,
            subpixel_head: false,
            subpixel_factor: 2,
            full_res_stem: false,
            cameras: 1,
            floors: 1,
        }
    }

    /// A few-thousand-parameter network for tests of the whole pipeline (learns little).
    pub fn tiny(arch: Arch) -> Self {
        Self {
            arch,
            input: [32, 24],
            encoder_widths: vec![8, 16],
            blocks_per_stage: 1,
            bridge_size: 2,
            decoder_widths: vec![16, 8, 8],
            base_blocks: 1,
            bands: 4,
            top_bands: 1,
            target_sigma_m: 4.0,
            subpixel_head: false,
            subpixel_factor: 2,
            full_res_stem: false,
            cameras: 1,
            floors: 1,
        }
    }

    /// The paper's network (ResNet-50-like widths, 256 × 256 heatmaps at 32 … 256): for a GPU.
    pub fn paper(arch: Arch) -> Self {
        Self {
            arch,
            input: [256, 192],
            encoder_widths: vec![256, 512, 1024, 2048],
            blocks_per_stage: 3,
            bridge_size: 1,
            decoder_widths: vec![1024, 512, 256, 256, 128, 64, 32, 32],
            base_blocks: 4,
            bands: 8,
            top_bands: 2,
            target_sigma_m: 1.0,
            subpixel_head: false,
            subpixel_factor: 2,
            full_res_stem: false,
            cameras: 1,
            floors: 1,
        }
    }

    /// Heatmap side M of the final output.
    pub fn heatmap_size(&self) -> usize {
        (self.bridge_size << self.decoder_widths.len()) * self.subpixel()
    }

    /// The last head's sub-cells per side: `subpixel_factor` with a sub-pixel head, else 1.
    pub fn subpixel(&self) -> usize {
        if self.subpixel_head {
            self.subpixel_factor
        } else {
            1
        }
    }

    /// Sides of the supervised heatmaps, coarse to fine.
    pub fn head_sizes(&self) -> Vec<usize> {
        let n = self.decoder_widths.len();
        (self.base_blocks..n)
            .map(|k| {
                let s = self.bridge_size << (k + 1);
                if k + 1 == n { s * self.subpixel() } else { s }
            })
            .collect()
    }

    /// Spatial size `[w, h]` of the encoder output.
    pub fn encoder_output(&self) -> [usize; 2] {
        let [kernel, stride, pad] = self.stem_geometry();
        // The stem, then stages 2.. each /2 (3 × 3, padding 1: ⌈n / 2⌉).
        let stem = |n: usize| (n + 2 * pad).saturating_sub(kernel) / stride + 1;
        let mut s = [stem(self.input[0]), stem(self.input[1])];
        for _ in 1..self.encoder_widths.len() {
            s = [s[0].div_ceil(2), s[1].div_ceil(2)];
        }
        s
    }

    /// The stem convolution's `[kernel, stride, padding]`.
    pub fn stem_geometry(&self) -> [usize; 3] {
        if self.full_res_stem {
            [6, 4, 2]
        } else {
            [3, 2, 1]
        }
    }

    /// Checks the shape against the network's structural rules and size limits (a card is
    /// untrusted input); the error says which value is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if self.encoder_widths.is_empty() || self.decoder_widths.is_empty() {
            return Err("encoder_widths and decoder_widths must not be empty".into());
        }
        if self.base_blocks >= self.decoder_widths.len() {
            return Err(format!(
                "base_blocks ({}) must leave at least one output block of {}",
                self.base_blocks,
                self.decoder_widths.len()
            ));
        }
        if self.bands < 2 || self.top_bands == 0 || self.top_bands >= self.bands {
            return Err(format!(
                "need 2 ≤ bands and 1 ≤ top_bands < bands, got {} / {}",
                self.bands, self.top_bands
            ));
        }
        if self.input[0] < 16 || self.input[1] < 16 || self.bridge_size == 0 {
            return Err("input must be at least 16 × 16 and bridge_size ≥ 1".into());
        }
        // Upper bounds, checked before anything is allocated: a card is input like any other.
        let bound = |what: &str, v: usize, max: usize| {
            if v > max {
                Err(format!("{what} = {v} is over the limit of {max}"))
            } else {
                Ok(())
            }
        };
        bound("input width", self.input[0], 2048)?;
        bound("input height", self.input[1], 2048)?;
        bound("encoder stages", self.encoder_widths.len(), 8)?;
        bound("decoder blocks", self.decoder_widths.len(), 10)?;
        bound("blocks_per_stage", self.blocks_per_stage, 16)?;
        bound("bridge_size", self.bridge_size, 64)?;
        bound("bands", self.bands, 256)?;
        bound("cameras", self.cameras, 8)?;
        bound("floors", self.floors, 12)?;
        if self.subpixel_head && !(2..=4).contains(&self.subpixel_factor) {
            return Err(format!(
                "subpixel_factor = {} must be 2, 3 or 4",
                self.subpixel_factor
            ));
        }
        if self.cameras == 0 || self.floors == 0 {
            return Err(format!(
                "cameras = {} and floors = {} must be ≥ 1",
                self.cameras, self.floors
            ));
        }
        for (name, widths) in [
            ("encoder_widths", &self.encoder_widths),
            ("decoder_widths", &self.decoder_widths),
        ] {
            for (i, &w) in widths.iter().enumerate() {
                bound(&format!("{name}[{i}]"), w, 8192)?;
                if w == 0 {
                    return Err(format!("{name}[{i}] = 0: layer widths must be ≥ 1"));
                }
            }
        }
        bound("heatmap size", self.heatmap_size(), 4096)?;
        if !(self.target_sigma_m.is_finite()
            && self.target_sigma_m > 0.0
            && self.target_sigma_m <= 1000.0)
        {
            return Err(format!(
                "target_sigma_m = {} must be in (0, 1000]",
                self.target_sigma_m
            ));
        }
        // The bridge is a dense layer from the encoder output to the bridge map.
        let [ew, eh] = self.encoder_output();
        let bridge = self
            .encoder_widths
            .last()
            .copied()
            .unwrap_or(1)
            .checked_mul(ew * eh * self.cameras)
            .and_then(|n| n.checked_mul(self.decoder_widths[0]))
            .and_then(|n| n.checked_mul(self.bridge_size * self.bridge_size));
        match bridge {
            Some(n) if n <= 1 << 28 => Ok(()),
            _ => Err(format!(
                "the bridge would have more than {limit} weights (encoder output {ew} × {eh}, bridge {b} × {b})",
                limit = 1u64 << 28,
                b = self.bridge_size
            )),
        }
    }
}
