//! MBOP's observation-space ensemble: heads map standardised (s, a) to the standardised change
//! of state and the standardised reward.

use super::{EnsembleSwitches, ensemble_step, standardize};
use crate::dataset::ColumnStats;
use crate::model::{DynamicsModel, ModelStep};
use crate::nn::{DenseMlp, Rows, ShapeError};

/// The observation-space ensemble for planning: its model state is the observation.
#[derive(Debug, Clone)]
pub struct ObservationModel {
    /// Input observation statistics.
    pub obs_stats: ColumnStats,
    /// Statistics of s' - s.
    pub delta_stats: ColumnStats,
    /// Reward statistics.
    pub reward_stats: ColumnStats,
    /// Heads: (standardised s, a) -> (standardised delta, standardised r).
    pub heads: Vec<DenseMlp>,
    /// Compute ensemble disagreement in `step`.
    pub with_disagreement: bool,
    /// Each row's reward is the mean over the heads, as in MBOP's paper (else its own
    /// head's).
    pub mean_reward_over_heads: bool,
    /// Split large batches over the current rayon pool.
    pub parallel: bool,
}

impl DynamicsModel for ObservationModel {
    fn state_dim(&self) -> usize {
        self.obs_stats.mean.len()
    }
    fn act_dim(&self) -> usize {
        self.heads
            .first()
            .map_or(0, |h| h.input().saturating_sub(self.state_dim()))
    }
    fn obs_dim(&self) -> usize {
        self.state_dim()
    }
    fn heads(&self) -> usize {
        self.heads.len()
    }
    fn encode_rows(&self, obs: &Rows) -> Result<Rows, ShapeError> {
        obs.expect_cols("observations to encode", self.state_dim())?;
        Ok(obs.clone())
    }
    fn decode(&self, states: &Rows) -> Result<Rows, ShapeError> {
        states.expect_cols("states to decode", self.state_dim())?;
        Ok(states.clone())
    }
    fn step(&self, states: &Rows, actions: &Rows) -> Result<ModelStep, ShapeError> {
        let sd = self.state_dim();
        let s_std = standardize("model states", &self.obs_stats, states)?;
        let out = ensemble_step(
            &self.heads,
            &Rows::beside(&s_std, actions)?,
            sd,
            EnsembleSwitches {
                mean_reward: self.mean_reward_over_heads,
                with_disagreement: self.with_disagreement,
                parallel: self.parallel,
            },
        )?;
        let d = &self.delta_stats;
        super::stats_fit("state changes", d, sd)?;
        let next = Rows::from_fn("next observations", states.rows(), sd, |i| {
            match (out.own.row(i), states.row(i)) {
                (Some(row), Some(s)) => (0..sd)
                    .map(|j| (s[j] as f64 + row[j] as f64 * d.std[j] + d.mean[j]) as f32)
                    .collect(),
                _ => Vec::new(),
            }
        })?;
        out.into_step(next, &self.reward_stats)
    }
}
