//! Helpers of the tests that hold fast operators against candle's.

use candle_core::{Device, Tensor};
use dmloc_world::rng::Rng;

/// Values uniform in [offset − scale / 2, offset + scale / 2), from the project's seeded
/// generator.
pub(crate) fn random(shape: &[usize], seed: u64, scale: f32, offset: f32) -> Tensor {
    let mut rng = Rng::new(seed);
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|_| rng.range(-0.5, 0.5) as f32 * scale + offset)
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// The largest absolute difference of two tensors of one shape.
pub(crate) fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}
