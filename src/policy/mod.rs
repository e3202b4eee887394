//! Policies: anything that maps an observation to an action. The BC policy, SAC actors and
//! extrinsic policies of later stages implement [`Policy`] too.

pub mod onnx;
mod sac_actor;

pub use onnx::MlpPolicy;
pub use sac_actor::{Dense, SacActor, SacPolicy};

use std::path::Path;

use crate::nn::TensorFileError;

/// An extrinsic policy for the planner's bandit: a SAC actor (sampling from its own
/// distribution) or a deterministic MLP read from ONNX.
#[derive(Debug, Clone, PartialEq)]
pub enum ExtrinsicPolicy {
    /// A SAC actor in the safetensors layout.
    Sac(SacActor),
    /// A deterministic MLP (ONNX).
    Mlp(MlpPolicy),
}

impl ExtrinsicPolicy {
    /// Reads `path`: ONNX when it ends in `.onnx`, else a SAC actor (safetensors); a
    /// safetensors file that [`Self::save`] wrote for an MLP reads back as one.
    pub fn load(path: &Path) -> Result<Self, TensorFileError> {
        if path.extension().is_some_and(|e| e == "onnx") {
            return MlpPolicy::from_onnx(path).map(Self::Mlp);
        }
        let f = crate::nn::TensorFile::read(path)?;
        let layout = |detail: String| TensorFileError::Layout {
            file: path.display().to_string(),
            detail,
        };
        // A policy with a NaN or infinite weight acts NaN somewhere: refused here, by file,
        // not at the first such action mid-evaluation.
        for t in &f.tensors {
            if let Some(i) = t.data.iter().position(|x| !x.is_finite()) {
                return Err(layout(format!(
                    "tensor {} holds {} at index {i}: expected finite weights",
                    t.name, t.data[i]
                )));
            }
        }
        if f.metadata.get("kind").map(String::as_str) == Some(MLP_KIND) {
            let net = DenseMlp::from_named("p", &f.tensors).map_err(|e| layout(e.to_string()))?;
            let tanh_output = f.metadata.get("tanh_output").map(String::as_str) == Some("true");
            return Ok(Self::Mlp(MlpPolicy { net, tanh_output }));
        }
        SacActor::load(path).map(Self::Sac).map_err(|e| match e {
            TensorFileError::Layout { file, detail } => TensorFileError::Layout {
                file,
                detail: format!(
                    "{detail} (expected a SAC actor in the safetensors layout or an ONNX MLP)"
                ),
            },
            other => other,
        })
    }

    /// Writes the policy as safetensors (SAC layout, or `p.<i>.*` with metadata for an MLP).
    pub fn save(&self, path: &Path) -> Result<(), TensorFileError> {
        match self {
            Self::Sac(a) => a.save(path),
            Self::Mlp(m) => crate::nn::TensorFile {
                tensors: m.net.to_named("p"),
                metadata: std::collections::HashMap::from([
                    ("kind".to_string(), MLP_KIND.to_string()),
                    ("tanh_output".to_string(), m.tanh_output.to_string()),
                ]),
            }
            .write(path),
        }
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        match self {
            Self::Sac(a) => a.obs_dim(),
            Self::Mlp(m) => m.obs_dim(),
        }
    }

    /// Action size.
    pub fn act_dim(&self) -> usize {
        match self {
            Self::Sac(a) => a.act_dim(),
            Self::Mlp(m) => m.act_dim(),
        }
    }

    /// Every weight as bytes (for cache keys).
    pub fn fingerprint(&self) -> Vec<u8> {
        let named = match self {
            Self::Sac(a) => a.to_named(),
            Self::Mlp(m) => m.net.to_named("p"),
        };
        let mut b = Vec::new();
        for t in named {
            b.extend(t.name.bytes());
            for v in t.data {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
        b
    }
}

const MLP_KIND: &str = "lmbope-deterministic-mlp";

use crate::nn::{DenseMlp, ShapeError};

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Maps observations to actions.
pub trait Policy: Send {
    /// The action for `obs`; a [`ShapeError`] when `obs` is not of the size the policy's
    /// networks read.
    fn act(&mut self, obs: &[f64]) -> Result<Vec<f64>, ShapeError>;

    /// Called at the start of each episode with that episode's seed; stateless policies and
    /// deterministic ones ignore it.
    fn reset(&mut self, _seed: u64) {}

    /// What the policy computed for its last action, for episode logs (planners report p_t,
    /// arm returns, ...); None for plain policies.
    fn step_report(&self) -> Option<serde_json::Value> {
        None
    }
}

/// Actions drawn uniformly inside the task's action bounds (D4RL's "random" behaviour).
pub struct UniformRandom {
    low: Vec<f64>,
    high: Vec<f64>,
    rng: Pcg64Mcg,
}

impl UniformRandom {
    /// A uniform policy over the box `[low, high]`, seeded.
    pub fn new(low: Vec<f64>, high: Vec<f64>, seed: u64) -> Self {
        assert_eq!(low.len(), high.len(), "bounds of equal length");
        Self {
            low,
            high,
            rng: Pcg64Mcg::seed_from_u64(seed),
        }
    }
}

impl Policy for UniformRandom {
    fn act(&mut self, _obs: &[f64]) -> Result<Vec<f64>, ShapeError> {
        Ok(self
            .low
            .iter()
            .zip(&self.high)
            .map(|(&lo, &hi)| lo + (hi - lo) * self.rng.random::<f64>())
            .collect())
    }

    fn reset(&mut self, seed: u64) {
        self.rng = Pcg64Mcg::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_stays_in_bounds_and_is_seeded() {
        let mut p = UniformRandom::new(vec![-1.0, 0.0], vec![1.0, 0.5], 3);
        let mut q = UniformRandom::new(vec![-1.0, 0.0], vec![1.0, 0.5], 3);
        for _ in 0..1000 {
            let a = p.act(&[]).expect("act");
            assert!((-1.0..=1.0).contains(&a[0]) && (0.0..=0.5).contains(&a[1]));
            assert_eq!(a, q.act(&[]).expect("act"));
        }
    }
}
