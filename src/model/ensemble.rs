//! MBOP's observation-space dynamics ensemble: K independent heads (own initialisation, batch
//! order and, by default, bootstrap resample of the training rows, as MBOP and MOPP train
//! theirs), each mapping standardised (s, a) to the standardised change of state and the
//! standardised reward, fitted by mean squared error with early stopping.

use burn::tensor::backend::AutodiffBackend;
use serde::{Deserialize, Serialize};

use super::fit::{EpochLoss, FitConfig, FitData, FitLoss, fit_mlp};
use crate::dataset::{ColumnStats, Transitions};
use crate::model::inference::ObservationModel;
use crate::nn::DenseMlp;
use crate::validation::{Checker, Validate};

/// Settings of the observation-space ensemble.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct EnsembleConfig {
    /// Heads K. Valid: >= 1. Default 3.
    pub heads: usize,
    /// Each head trains on its own bootstrap resample of the training rows (with more than
    /// one head). Default true.
    pub bootstrap: bool,
    /// Fitting of each head.
    pub fit: FitConfig,
}

impl Validate for EnsembleConfig {
    fn check(&self, c: &mut Checker) {
        c.count("heads", self.heads, 1);
        c.section("fit", &self.fit);
    }
}

impl Default for EnsembleConfig {
    fn default() -> Self {
        Self {
            heads: 3,
            bootstrap: true,
            fit: FitConfig::default(),
        }
    }
}

/// Trains the ensemble on `t`, with initialisation, batches and bootstrap from `seed` and the
/// held-out episodes from `split_seed`; `on_epoch(head, loss)` sees every epoch.
pub fn train_ensemble<B: AutodiffBackend>(
    t: &Transitions,
    obs_stats: &ColumnStats,
    cfg: &EnsembleConfig,
    seed: u64,
    split_seed: u64,
    device: &B::Device,
    on_epoch: &mut dyn FnMut(usize, &EpochLoss),
) -> Result<(ObservationModel, Vec<Vec<EpochLoss>>), crate::nn::LayoutError> {
    let (d, a) = (t.obs_dim, t.act_dim);
    let n = t.len();
    let delta: Vec<f32> = t
        .next_obs
        .iter()
        .zip(&t.obs)
        .map(|(s2, s)| s2 - s)
        .collect();
    let delta_stats = ColumnStats::of(&delta, d);
    let reward_stats = ColumnStats::of(&t.rewards, 1);
    let mut x = Vec::with_capacity(n * (d + a));
    let mut y = Vec::with_capacity(n * (d + 1));
    for i in 0..n {
        let mut s = t.obs[i * d..(i + 1) * d].to_vec();
        obs_stats.standardize(&mut s);
        x.extend(s);
        x.extend_from_slice(&t.actions[i * a..(i + 1) * a]);
        let mut dl = delta[i * d..(i + 1) * d].to_vec();
        delta_stats.standardize(&mut dl);
        y.extend(dl);
        y.push(((t.rewards[i] as f64 - reward_stats.mean[0]) / reward_stats.std[0]) as f32);
    }
    let data = FitData {
        x: &x,
        y: &y,
        x_dim: d + a,
        y_dim: d + 1,
        episode: &t.episode,
        split_seed,
        bootstrap_seed: None,
    };
    let mut heads = Vec::new();
    let mut curves = Vec::new();
    for k in 0..cfg.heads.max(1) {
        let head_data = FitData {
            bootstrap_seed: (cfg.bootstrap && cfg.heads > 1)
                .then(|| seed.wrapping_add(0xb007 + k as u64)),
            ..data
        };
        let f = fit_mlp::<B>(
            head_data,
            FitLoss::Mse,
            &cfg.fit,
            seed.wrapping_add(1000 * k as u64),
            device,
            &mut |e| on_epoch(k, e),
        );
        heads.push(DenseMlp::from_named("h", &f.net.export("h"))?);
        curves.push(f.curve);
    }
    Ok((
        ObservationModel {
            obs_stats: obs_stats.clone(),
            delta_stats,
            reward_stats,
            with_disagreement: heads.len() > 1,
            mean_reward_over_heads: false,
            heads,
            parallel: false,
        },
        curves,
    ))
}
