//! Training throughput of every model stage, measured through the stages' own training
//! functions (batch assembly, optimiser steps and the per-epoch validation pass included), for
//! `lmbope bench train`. A PyTorch loop of the same sizes, batch and optimiser
//! (`scripts/bench_train_torch.py`) measures the same figures for a side-by-side comparison.

use serde::Serialize;

use super::ensemble::{EnsembleConfig, train_ensemble};
use super::fit::{FitConfig, FitData, FitLoss, fit_mlp, split_rows};
use super::fqe::{FqeConfig, FqeData, fit_fqe};
use super::latent::{LatentConfig, train_latent};
use crate::algo::train::standardized;
use crate::dataset::Dataset;
use crate::nn::TrainBackend;

/// One stage's measured throughput.
#[derive(Debug, Clone, Serialize)]
pub struct StageSpeed {
    /// The stage: `latent`, `ensemble`, `bc`, `value` or `fqe`.
    pub stage: String,
    /// Dynamics heads trained together (latent) or one after the other (ensemble).
    pub heads: usize,
    /// Each latent head on its own bootstrap resample (a whole batch per head per step).
    pub bootstrap: bool,
    /// Training rows per epoch and head (held-out episodes excluded); for FQE, TD steps x batch.
    pub rows: usize,
    /// Epochs (FQE: TD steps).
    pub epochs: usize,
    /// Wall time of the whole stage.
    pub secs: f64,
    /// Training samples (rows x epochs x heads) per second.
    pub samples_per_sec: f64,
}

/// How much of each stage to time.
#[derive(Debug, Clone)]
pub struct ThroughputPlan {
    /// Epochs of each supervised stage.
    pub epochs: usize,
    /// TD steps of FQE (its warm start is not timed).
    pub fqe_steps: usize,
    /// Latent head counts to time (each with and without bootstrap when above one).
    pub latent_heads: Vec<usize>,
    /// Heads of the observation ensemble.
    pub ensemble_heads: usize,
    /// Mini-batch size of every stage.
    pub batch_size: usize,
    /// Hidden sizes of every network.
    pub hidden: Vec<usize>,
}

impl Default for ThroughputPlan {
    fn default() -> Self {
        Self {
            epochs: 3,
            fqe_steps: 2000,
            latent_heads: vec![1, 3],
            ensemble_heads: 3,
            batch_size: 256,
            hidden: vec![256, 256],
        }
    }
}

/// Why a stage could not be timed.
#[derive(Debug, thiserror::Error)]
pub enum ThroughputError {
    /// A batch had the wrong shape.
    #[error(transparent)]
    Shape(#[from] crate::nn::ShapeError),
    /// The ensemble's export failed.
    #[error("ensemble: {0}")]
    Ensemble(String),
}

/// One stage's figure: `copies` is how many times each row is trained on per epoch (the
/// heads that each see every row).
fn speed(
    (stage, heads, bootstrap): (&str, usize, bool),
    rows: usize,
    epochs: usize,
    copies: usize,
    secs: f64,
) -> StageSpeed {
    StageSpeed {
        stage: stage.into(),
        heads,
        bootstrap,
        rows,
        epochs,
        secs,
        samples_per_sec: (rows * epochs * copies) as f64 / secs.max(1e-9),
    }
}

/// FQE's speed: `plan.fqe_steps` TD steps of Q_b.
fn fqe_speed(
    t: &crate::dataset::Transitions,
    x: &[f32],
    stats: &crate::dataset::DatasetStats,
    plan: &ThroughputPlan,
) -> Result<StageSpeed, ThroughputError> {
    let dev = Default::default();
    let (d, a) = (t.obs_dim, t.act_dim);
    let next_x = standardized(&stats.observations, &t.next_obs);
    let usable: Vec<bool> = (0..t.len())
        .map(|i| t.has_next_action[i] || t.terminated[i])
        .collect();
    let fqe = FqeConfig {
        hidden: plan.hidden.clone(),
        batch_size: plan.batch_size,
        max_steps: plan.fqe_steps,
        // The rule asks for more than the cap: exactly `fqe_steps` TD steps run.
        target_residual: 1e-9,
        warm_start_steps: 0,
        log_every: plan.fqe_steps.max(1),
        ..FqeConfig::default()
    };
    let fdata = FqeData {
        x,
        next_x: &next_x,
        actions: &t.actions,
        rewards: &t.rewards,
        terminated: &t.terminated,
        usable: &usable,
        episode: &t.episode,
        split_seed: 0,
        x_dim: d,
        a_dim: a,
    };
    let start = std::time::Instant::now();
    fit_fqe::<TrainBackend>(
        fdata,
        &fqe,
        0,
        &dev,
        &mut |idx, _| Ok(super::fit::gather(&t.next_actions, a, idx)),
        &mut |_| {},
    )?;
    Ok(speed(
        ("fqe", 1, false),
        plan.batch_size,
        plan.fqe_steps,
        1,
        start.elapsed().as_secs_f64(),
    ))
}

/// The latent model's speed at each head count of `plan` (split and bootstrap batches with
/// more than one head).
fn latent_speeds(ds: &Dataset, plan: &ThroughputPlan) -> Vec<StageSpeed> {
    let dev = Default::default();
    let mut out = Vec::new();
    for &heads in &plan.latent_heads {
        for bootstrap in if heads > 1 {
            vec![false, true]
        } else {
            vec![false]
        } {
            let cfg = LatentConfig {
                hidden: plan.hidden.clone(),
                heads,
                bootstrap,
                batch_size: plan.batch_size,
                max_epochs: plan.epochs,
                patience: usize::MAX,
                ..LatentConfig::default()
            };
            let start = std::time::Instant::now();
            train_latent::<TrainBackend>(ds, &cfg, &dev, &mut |_, _, _| {});
            // Split batches give each head 1/K of the rows; bootstrap heads each see them all.
            out.push(speed(
                ("latent", heads, bootstrap),
                ds.split(cfg.validation_fraction, 0).0.num_transitions(),
                plan.epochs,
                if bootstrap { heads } else { 1 },
                start.elapsed().as_secs_f64(),
            ));
        }
    }
    out
}

/// Times each stage on `ds` at `plan` (no early stop: every epoch runs).
pub fn measure_stages(
    ds: &Dataset,
    plan: &ThroughputPlan,
) -> Result<Vec<StageSpeed>, ThroughputError> {
    let dev = Default::default();
    let t = ds.transitions();
    let stats = ds.stats();
    let (d, a) = (t.obs_dim, t.act_dim);
    let fit = FitConfig {
        hidden: plan.hidden.clone(),
        batch_size: plan.batch_size,
        max_epochs: plan.epochs,
        patience: usize::MAX,
        ..FitConfig::default()
    };
    let train_rows = split_rows(&t.episode, fit.validation_fraction, 0).0.len();
    let mut out = latent_speeds(ds, plan);
    let ens = EnsembleConfig {
        heads: plan.ensemble_heads,
        bootstrap: true,
        fit: fit.clone(),
    };
    let start = std::time::Instant::now();
    train_ensemble::<TrainBackend>(&t, &stats.observations, &ens, 0, 0, &dev, &mut |_, _| {})
        .map_err(|e| ThroughputError::Ensemble(e.to_string()))?;
    out.push(speed(
        ("ensemble", plan.ensemble_heads, true),
        train_rows,
        plan.epochs,
        plan.ensemble_heads,
        start.elapsed().as_secs_f64(),
    ));
    let x = standardized(&stats.observations, &t.obs);
    fn data<'a>(
        x: &'a [f32],
        x_dim: usize,
        y: &'a [f32],
        y_dim: usize,
        episode: &'a [usize],
    ) -> FitData<'a> {
        FitData {
            x,
            y,
            x_dim,
            y_dim,
            episode,
            split_seed: 0,
            bootstrap_seed: None,
        }
    }
    let start = std::time::Instant::now();
    fit_mlp::<TrainBackend>(
        data(&x, d, &t.actions, a, &t.episode),
        FitLoss::GaussianNll { beta: 0.0 },
        &fit,
        0,
        &dev,
        &mut |_| {},
    );
    out.push(speed(
        ("bc", 1, false),
        train_rows,
        plan.epochs,
        1,
        start.elapsed().as_secs_f64(),
    ));
    let xa: Vec<f32> = x
        .chunks(d)
        .zip(t.actions.chunks(a))
        .flat_map(|(s, act)| s.iter().chain(act).copied())
        .collect();
    let y: Vec<f32> = t.rewards.iter().map(|r| r / 10.0).collect();
    let start = std::time::Instant::now();
    fit_mlp::<TrainBackend>(
        data(&xa, d + a, &y, 1, &t.episode),
        FitLoss::Mse,
        &fit,
        0,
        &dev,
        &mut |_| {},
    );
    out.push(speed(
        ("value", 1, false),
        train_rows,
        plan.epochs,
        1,
        start.elapsed().as_secs_f64(),
    ));
    out.push(fqe_speed(&t, &x, &stats, plan)?);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::tests::synthetic;

    #[test]
    fn every_stage_is_timed_with_finite_positive_throughput() {
        let ds = synthetic(&[30, 25, 40, 35, 30, 20, 45, 30, 25, 30]);
        let plan = ThroughputPlan {
            epochs: 1,
            fqe_steps: 5,
            latent_heads: vec![1, 2],
            ensemble_heads: 2,
            batch_size: 32,
            hidden: vec![16],
        };
        let s = measure_stages(&ds, &plan).expect("measures");
        let names: Vec<(&str, usize, bool)> = s
            .iter()
            .map(|x| (x.stage.as_str(), x.heads, x.bootstrap))
            .collect();
        assert_eq!(
            names,
            [
                ("latent", 1, false),
                ("latent", 2, false),
                ("latent", 2, true),
                ("ensemble", 2, true),
                ("bc", 1, false),
                ("value", 1, false),
                ("fqe", 1, false),
            ]
        );
        assert!(
            s.iter()
                .all(|x| x.samples_per_sec.is_finite() && x.samples_per_sec > 0.0)
        );
    }
}
