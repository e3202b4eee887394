//! SAC's hyper-parameters, as a plain serde struct (TOML and JSON).

use serde::{Deserialize, Serialize};

/// SAC settings. Every field has a default; unknown keys are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Hidden layer sizes of the actor and of each critic. Default [256, 256].
    pub hidden: Vec<usize>,
    /// Adam learning rate of actor, critics and temperature. Default 3e-4.
    pub learning_rate: f64,
    /// Mini-batch size. Default 256.
    pub batch_size: usize,
    /// Discount. Default 0.99.
    pub gamma: f64,
    /// Polyak coefficient of the target critics. Default 0.005.
    pub tau: f64,
    /// Environment steps with uniform random actions before learning starts. Default 10000.
    pub learning_starts: usize,
    /// Replay buffer capacity in transitions. Default 1000000.
    pub buffer_size: usize,
    /// Environment steps in all (summed over the parallel environments). Default 1000000.
    pub total_steps: usize,
    /// Environments stepped in parallel; one gradient step per environment step. Default 1.
    pub num_envs: usize,
    /// Evaluate the deterministic policy every this many environment steps. Default 10000.
    pub eval_every: usize,
    /// Episodes per evaluation. Default 10.
    pub eval_episodes: usize,
    /// Write a resumable checkpoint every this many environment steps. Default 10000.
    pub checkpoint_every: usize,
    /// Entropy target; default `-act_dim`.
    pub target_entropy: Option<f64>,
    /// Initial temperature alpha. Default 1.0 (SB3's "auto").
    pub initial_alpha: f64,
    /// Clip range of the actor's log-std. Default [-20, 2].
    pub log_std_range: (f64, f64),
    /// Threads for stepping the environments (0: one per core). Default 0.
    pub env_threads: usize,
    /// Threads of a gradient step, whose independent parts run two at a time: 1 or 2 (more
    /// are not used). Results do not depend on it. Default 2.
    pub learner_threads: usize,
    /// Seed of networks, noise, sampling and environments. Default 0.
    pub seed: u64,
}

impl SacConfig {
    /// Whether a run made with `old` can go on with these settings: every setting that shapes
    /// the learning is the same. Thread counts do not change the results, and the step budget
    /// only says where the run stops (a longer budget extends it, as on a machine with more
    /// time than the first).
    pub fn continues(&self, old: &SacConfig) -> bool {
        let same_shape = |c: &SacConfig| SacConfig {
            env_threads: 0,
            learner_threads: 1,
            total_steps: 0,
            ..c.clone()
        };
        same_shape(self) == same_shape(old)
    }
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            learning_rate: 3e-4,
            batch_size: 256,
            gamma: 0.99,
            tau: 0.005,
            learning_starts: 10_000,
            buffer_size: 1_000_000,
            total_steps: 1_000_000,
            num_envs: 1,
            eval_every: 10_000,
            eval_episodes: 10,
            checkpoint_every: 10_000,
            target_entropy: None,
            initial_alpha: 1.0,
            log_std_range: (-20.0, 2.0),
            env_threads: 0,
            learner_threads: 2,
            seed: 0,
        }
    }
}

impl crate::validation::Validate for SacConfig {
    fn check(&self, c: &mut crate::validation::Checker) {
        use crate::validation::Real;
        if self.hidden.is_empty() {
            c.other("hidden", "[]".into(), "one or more positive layer sizes");
        }
        c.layers("hidden", &self.hidden);
        c.real("learning_rate", self.learning_rate, Real::Above(0.0));
        c.count("batch_size", self.batch_size, 1);
        if self.buffer_size < self.batch_size {
            c.other(
                "buffer_size",
                self.buffer_size.to_string(),
                &format!("at least batch_size ({})", self.batch_size),
            );
        }
        c.real("gamma", self.gamma, Real::Closed(0.0, 1.0));
        c.real("tau", self.tau, Real::Closed(0.0, 1.0));
        c.count("num_envs", self.num_envs, 1);
        c.count("eval_every", self.eval_every, 1);
        c.count("checkpoint_every", self.checkpoint_every, 1);
        c.count("eval_episodes", self.eval_episodes, 1);
        c.count("learner_threads", self.learner_threads, 1);
        c.real("initial_alpha", self.initial_alpha, Real::Above(0.0));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_continues_with_other_threads_or_budget_but_not_other_learning() {
        let old = SacConfig::default();
        let more = SacConfig {
            total_steps: 3_000_000,
            learner_threads: 1,
            env_threads: 4,
            ..old.clone()
        };
        assert!(more.continues(&old));
        for other in [
            SacConfig {
                learning_rate: 1e-3,
                ..old.clone()
            },
            SacConfig {
                num_envs: 2,
                ..old.clone()
            },
            SacConfig {
                seed: 1,
                ..old.clone()
            },
        ] {
            assert!(!other.continues(&old), "{other:?}");
        }
    }
}
