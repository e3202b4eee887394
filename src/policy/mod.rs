//! Policies: anything that maps an observation to an action. The BC policy, SAC actors and
//! extrinsic policies of later stages implement [`Policy`] too.

mod sac_actor;

pub use sac_actor::{Dense, SacActor, SacPolicy};

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Maps observations to actions.
pub trait Policy: Send {
    /// The action for `obs`.
    fn act(&mut self, obs: &[f64]) -> Vec<f64>;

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
    fn act(&mut self, _obs: &[f64]) -> Vec<f64> {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(&lo, &hi)| lo + (hi - lo) * self.rng.random::<f64>())
            .collect()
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
            let a = p.act(&[]);
            assert!((-1.0..=1.0).contains(&a[0]) && (0.0..=0.5).contains(&a[1]));
            assert_eq!(a, q.act(&[]));
        }
    }
}
