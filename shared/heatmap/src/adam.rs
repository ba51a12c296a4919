//! Adam (the paper's optimiser; candle's AdamW with no weight decay computes the same
//! update) whose moment estimates and step count are saved beside each checkpoint, so
//! `--resume` continues the optimisation itself, not a fresh one from the same weights.

use crate::HeatmapError;
use candle_core::backprop::GradStore;
use candle_core::{DType, Tensor, Var};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// One trainable variable and its first and second moment estimates.
struct Slot {
    name: String,
    var: Var,
    m: Var,
    v: Var,
}

/// Adam over named variables.
pub struct Adam {
    slots: Vec<Slot>,
    step_t: u64,
    lr: f64,
}

/// Where the optimiser's state of the checkpoint `weights` lives: `NAME.optim.safetensors`.
pub fn state_path(weights: &Path) -> PathBuf {
    weights.with_extension("optim.safetensors")
}

impl Adam {
    /// Zero moments for every `(name, variable)`.
    pub fn new(vars: Vec<(String, Var)>, lr: f64) -> Result<Self, HeatmapError> {
        let slots = vars
            .into_iter()
            .map(|(name, var)| {
                let t = var.as_tensor();
                let m = Var::zeros(t.shape(), t.dtype(), t.device())?;
                let v = Var::zeros(t.shape(), t.dtype(), t.device())?;
                Ok(Slot { name, var, m, v })
            })
            .collect::<Result<_, candle_core::Error>>()?;
        Ok(Self {
            slots,
            step_t: 0,
            lr,
        })
    }

    /// Sets the learning rate for the steps that follow (the step decay changes it per epoch).
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// Steps taken so far (the bias corrections depend on it).
    pub fn steps(&self) -> u64 {
        self.step_t
    }

    /// Back-propagates `loss` and takes one step.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<(), HeatmapError> {
        let grads = loss.backward()?;
        self.step(&grads)
    }

    /// One step on `grads` (one backward pass's, or several summed).
    pub fn step(&mut self, grads: &GradStore) -> Result<(), HeatmapError> {
        self.step_t += 1;
        let t = i32::try_from(self.step_t).unwrap_or(i32::MAX);
        let (scale_m, scale_v) = (1.0 / (1.0 - BETA1.powi(t)), 1.0 / (1.0 - BETA2.powi(t)));
        for s in &self.slots {
            let Some(g) = grads.get(s.var.as_tensor()) else {
                continue;
            };
            let m = ((s.m.as_tensor() * BETA1)? + (g * (1.0 - BETA1))?)?;
            let v = ((s.v.as_tensor() * BETA2)? + (g.sqr()? * (1.0 - BETA2))?)?;
            let update = ((&m * scale_m)? / ((&v * scale_v)?.sqrt()? + EPS)?)?;
            s.var.set(&(s.var.as_tensor() - (update * self.lr)?)?)?;
            s.m.set(&m)?;
            s.v.set(&v)?;
        }
        Ok(())
    }

    /// Writes the moments and the step count to `path` (safetensors).
    pub fn save(&self, path: &Path) -> Result<(), HeatmapError> {
        let mut tensors: HashMap<String, Tensor> = HashMap::new();
        for s in &self.slots {
            tensors.insert(format!("m/{}", s.name), s.m.as_tensor().clone());
            tensors.insert(format!("v/{}", s.name), s.v.as_tensor().clone());
        }
        // f64 holds every step count a training can reach exactly.
        let device = self
            .slots
            .first()
            .map_or(candle_core::Device::Cpu, |s| s.var.device().clone());
        tensors.insert(
            "step_t".into(),
            Tensor::new(&[self.step_t as f64], &device)?,
        );
        candle_core::safetensors::save(&tensors, path)
            .map_err(|e| HeatmapError::Model(format!("{}: {e}", path.display())))
    }

    /// Restores what [`Adam::save`] wrote; every variable must be there with its shape.
    pub fn load(&mut self, path: &Path) -> Result<(), HeatmapError> {
        let bad = |why: String| HeatmapError::Mismatch(format!("{}: {why}", path.display()));
        let device = self
            .slots
            .first()
            .map_or(candle_core::Device::Cpu, |s| s.var.device().clone());
        let tensors = candle_core::safetensors::load(path, &device)
            .map_err(|e| HeatmapError::Model(format!("{}: {e}", path.display())))?;
        for s in &self.slots {
            for (kind, dst) in [("m", &s.m), ("v", &s.v)] {
                let key = format!("{kind}/{}", s.name);
                let t = tensors.get(&key).ok_or_else(|| bad(format!("no {key}")))?;
                if t.shape() != dst.as_tensor().shape() || t.dtype() != dst.as_tensor().dtype() {
                    return Err(bad(format!("{key} has shape {:?}", t.shape())));
                }
                dst.set(t)?;
            }
        }
        let step = tensors
            .get("step_t")
            .ok_or_else(|| bad("no step_t".into()))?
            .to_dtype(DType::F64)?
            .to_vec1::<f64>()?;
        match step.as_slice() {
            [s] if s.is_finite() && *s >= 0.0 && s.fract() == 0.0 => self.step_t = *s as u64,
            other => return Err(bad(format!("step_t = {other:?}"))),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};

    fn loss_of(w: &Var) -> Tensor {
        // A bowl with a non-trivial gradient per element.
        let target = Tensor::new(&[1.0f32, -2.0, 0.5, 3.0], &Device::Cpu).unwrap();
        (w.as_tensor() - target)
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
    }

    fn fresh() -> Var {
        Var::from_tensor(&Tensor::new(&[0.3f32, 0.1, -0.4, 2.0], &Device::Cpu).unwrap()).unwrap()
    }

    /// The update is candle's AdamW at weight decay 0 (the optimiser the training used
    /// before), to float rounding.
    #[test]
    fn matches_candles_adamw_without_weight_decay() {
        let (a, b) = (fresh(), fresh());
        let mut mine = Adam::new(vec![("w".into(), a.clone())], 0.05).unwrap();
        let mut theirs = AdamW::new(
            vec![b.clone()],
            ParamsAdamW {
                lr: 0.05,
                weight_decay: 0.0,
                ..Default::default()
            },
        )
        .unwrap();
        for _ in 0..20 {
            mine.backward_step(&loss_of(&a)).unwrap();
            theirs.backward_step(&loss_of(&b)).unwrap();
        }
        let (x, y) = (
            a.as_tensor().to_vec1::<f32>().unwrap(),
            b.as_tensor().to_vec1::<f32>().unwrap(),
        );
        for (p, q) in x.iter().zip(&y) {
            assert!((p - q).abs() < 1e-6, "{x:?} vs {y:?}");
        }
    }

    /// Stopping, saving, loading into a fresh optimiser and going on gives exactly the
    /// uninterrupted run; restarting the moments from zero does not.
    #[test]
    fn a_saved_state_resumes_the_same_optimisation() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.optim.safetensors");
        let straight = fresh();
        let mut opt = Adam::new(vec![("w".into(), straight.clone())], 0.05).unwrap();
        for _ in 0..20 {
            opt.backward_step(&loss_of(&straight)).unwrap();
        }
        let resumed = fresh();
        let mut first = Adam::new(vec![("w".into(), resumed.clone())], 0.05).unwrap();
        for _ in 0..10 {
            first.backward_step(&loss_of(&resumed)).unwrap();
        }
        first.save(&path).unwrap();
        // A copy: a Var made from a variable's tensor would share its storage.
        let restarted = Var::from_tensor(&resumed.as_tensor().copy().unwrap()).unwrap();
        let mut second = Adam::new(vec![("w".into(), resumed.clone())], 0.05).unwrap();
        second.load(&path).unwrap();
        assert_eq!(second.steps(), 10);
        let mut afresh = Adam::new(vec![("w".into(), restarted.clone())], 0.05).unwrap();
        for _ in 0..10 {
            second.backward_step(&loss_of(&resumed)).unwrap();
            afresh.backward_step(&loss_of(&restarted)).unwrap();
        }
        let want = straight.as_tensor().to_vec1::<f32>().unwrap();
        let got = resumed.as_tensor().to_vec1::<f32>().unwrap();
        assert_eq!(got, want, "resumed vs uninterrupted");
        let other = restarted.as_tensor().to_vec1::<f32>().unwrap();
        let apart = other
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            apart > 1e-3,
            "fresh moments should differ: {other:?} vs {want:?}"
        );
        // A state for other variables is refused, naming the file.
        let mut wrong = Adam::new(vec![("x".into(), fresh())], 0.05).unwrap();
        let e = wrong.load(&path).unwrap_err().to_string();
        assert!(
            e.contains("o.optim.safetensors") && e.contains("m/x"),
            "{e}"
        );
    }
}
