//! Supervised fitting of one MLP on rows `(x, y)`: mean squared error (dynamics heads,
//! MBOP's truncated-return value) or the Gaussian negative log-likelihood of the BC policies.
//! Rows are split into train / validation by episode (no episode on both sides), the epoch of
//! the lowest validation loss is kept, and training stops after `patience` epochs without a
//! better one.

use burn::module::AutodiffModule;
use burn::optim::{AdamConfig, GradientsParams, Optimizer};
use burn::prelude::{Backend, Tensor};
use burn::tensor::backend::AutodiffBackend;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::model::early_stop::EarlyStopping;
use crate::nn::{Mlp, MlpConfig, tensor2, to_vec};
use crate::validation::{Checker, Real, Validate};

/// The range of the BC's log sigma, in training (the likelihood) and in the planner's
/// sampling alike: one constant, so the planner samples the distribution that was fitted.
pub const BC_LOG_STD_RANGE: (f32, f32) = (-5.0, 2.0);

/// Settings shared by every supervised fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct FitConfig {
    /// Hidden layer sizes, each >= 1. Default [256, 256].
    pub hidden: Vec<usize>,
    /// Adam learning rate. Valid: finite, > 0. Default 1e-3.
    pub learning_rate: f64,
    /// Mini-batch size. Valid: >= 1. Default 256.
    pub batch_size: usize,
    /// Passes over the training rows at most. Valid: >= 1. Default 30.
    pub max_epochs: usize,
    /// Stop after this many epochs without a better validation loss. Valid: >= 0. Default 4.
    pub patience: usize,
    /// Fraction of episodes held out for validation (at least one episode is). Valid:
    /// (0, 1). Default 0.1.
    pub validation_fraction: f64,
    /// Gaussian-likelihood fits only (the BC): beta of the beta-NLL (Seitzer et al. 2022),
    /// each dimension's NLL weighted by its detached `sigma^(2 beta)`. 0: the plain
    /// likelihood, whose mean gradient `(mu - y) / sigma^2` lets low-variance rows dominate;
    /// 1: the mean gets the gradient of MSE while sigma is still fitted. Valid: [0, 1].
    /// Default 0.
    pub nll_beta: f64,
    /// BC only: Some(sigma): fit the mean alone by mean squared error and act, or propose, with
    /// this fixed standard deviation in every action dimension (MBOP's BC: deterministic, MSE,
    /// noise of a set std at planning; the exported net outputs the constant log sigma, so
    /// everything that reads (mu, log sigma) reads it unchanged). None: the Gaussian
    /// likelihood fits sigma too. Valid: [0.0068, 7.38] (inside the log-sigma range [e^-5, e^2]),
    /// or 0 in a config file: None (how a file takes back the `bc` preset's 0.2). Default None.
    // Left out of the JSON while unset, so that configs (and the cache keys and cell inputs
    // hashed from them) of runs made before this key existed stay the same.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fixed_std: Option<f64>,
    /// BC only, with `fixed_std`: the mean is `tanh` of the net's output, fitted by MSE on the
    /// squashed value (d3rlpy's deterministic BC; actions in [-1, 1], as every task here has).
    /// Default false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub squash_mean: bool,
    /// BC only, variants that plan in observation space: the BC reads raw observations
    /// instead of standardised ones (d3rlpy's BC does by default). The latent variants refuse
    /// it: their BC reads z. Default false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub raw_inputs: bool,
    /// Adam's epsilon (the term added to the root of the second moment). None: burn's default,
    /// 1e-5; PyTorch's, and so d3rlpy's, is 1e-8 (a smaller epsilon lets parameters with small
    /// gradients take larger steps). Valid: (0, 0.01]. Default None.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub adam_epsilon: Option<f64>,
}

impl Validate for FitConfig {
    fn check(&self, c: &mut Checker) {
        c.layers("hidden", &self.hidden);
        c.count("max_epochs", self.max_epochs, 1);
        c.optimiser(
            self.learning_rate,
            self.batch_size,
            self.validation_fraction,
        );
        c.real("nll_beta", self.nll_beta, Real::Closed(0.0, 1.0));
        if let Some(eps) = self.adam_epsilon {
            c.real("adam_epsilon", eps, Real::OpenClosed(0.0, 0.01));
        }
        if let Some(sd) = self.fixed_std {
            // Inside the log-sigma range [e^-5, e^2], written with short bounds.
            c.real("fixed_std", sd, Real::Closed(0.0068, 7.38));
        }
        if self.squash_mean && self.fixed_std.is_none() {
            c.other(
                "squash_mean",
                "true".into(),
                "false without fixed_std (the squashed mean is fitted by MSE)",
            );
        }
    }
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            learning_rate: 1e-3,
            batch_size: 256,
            max_epochs: 30,
            patience: 4,
            validation_fraction: 0.1,
            nll_beta: 0.0,
            fixed_std: None,
            squash_mean: false,
            raw_inputs: false,
            adam_epsilon: None,
        }
    }
}

/// What is minimised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FitLoss {
    /// Mean over rows of the squared error summed over outputs.
    Mse,
    /// As `Mse`, on `tanh` of the outputs (a mean squashed into [-1, 1]).
    SquashedMse,
    /// The net outputs (mu, log sigma) for each target column; the loss is the Gaussian
    /// negative log-likelihood (without the constant), log sigma clamped to
    /// `BC_LOG_STD_RANGE` ([-5, 2], the range the planner samples with), each dimension
    /// weighted by the detached `sigma^(2 beta)` (beta-NLL; beta = 0 is the plain likelihood).
    GaussianNll {
        /// beta of the beta-NLL.
        beta: f64,
    },
}

/// Training rows: `n` inputs of `x_dim` and targets of `y_dim`, with the episode of each row.
#[derive(Debug, Clone, Copy)]
pub struct FitData<'a> {
    /// n x x_dim.
    pub x: &'a [f32],
    /// n x y_dim.
    pub y: &'a [f32],
    /// Input size.
    pub x_dim: usize,
    /// Target size.
    pub y_dim: usize,
    /// Episode index of each row (validation holds out whole episodes).
    pub episode: &'a [usize],
    /// Seed of the train / validation split (see [`split_rows`]).
    pub split_seed: u64,
    /// Some(seed): train on a bootstrap resample (with replacement, as many rows) of the
    /// training rows, drawn with this seed; None: on the training rows themselves.
    pub bootstrap_seed: Option<u64>,
}

impl FitData<'_> {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.episode.len()
    }

    /// True without rows.
    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }
}

/// One epoch's mean losses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochLoss {
    /// Epoch (0-based) or, for step-based training, the step.
    pub epoch: usize,
    /// Mean training loss.
    pub train: f64,
    /// Validation loss.
    pub validation: f64,
}

/// A fitted network and its loss curve.
#[derive(Debug, Clone)]
pub struct Fitted<B: Backend> {
    /// The network of the best validation epoch.
    pub net: Mlp<B>,
    /// Losses per epoch.
    pub curve: Vec<EpochLoss>,
}

/// Row indices of the training and validation episodes, for rows whose episodes are numbered
/// 0.. in order: the same episodes [`crate::dataset::Dataset::split`] holds out with this
/// `fraction` and `seed` (so every model of a run, and `model-report`, share one held-out set).
pub fn split_rows(episode: &[usize], fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let e = episode.iter().max().map_or(0, |m| m + 1);
    let held_out = crate::dataset::held_out_episodes(e, fraction, seed);
    (0..episode.len()).partition(|&i| !held_out[episode[i]])
}

/// The loss of a batch.
pub fn loss_of<B: Backend>(loss: FitLoss, out: Tensor<B, 2>, y: Tensor<B, 2>) -> Tensor<B, 1> {
    match loss {
        FitLoss::Mse => (out - y).powf_scalar(2.0).sum_dim(1).mean(),
        FitLoss::SquashedMse => (out.tanh() - y).powf_scalar(2.0).sum_dim(1).mean(),
        FitLoss::GaussianNll { beta } => {
            let [n, d2] = out.dims();
            let d = d2 / 2;
            let mu = out.clone().slice([0..n, 0..d]);
            let log_std = out
                .slice([0..n, d..d2])
                .clamp(BC_LOG_STD_RANGE.0, BC_LOG_STD_RANGE.1);
            let z = (y - mu) / log_std.clone().exp();
            let nll = z.powf_scalar(2.0).mul_scalar(0.5) + log_std.clone();
            let nll = if beta > 0.0 {
                // sigma^(2 beta) = exp(2 beta log sigma), as a constant weight.
                nll * log_std.mul_scalar(2.0 * beta).exp().detach()
            } else {
                nll
            };
            nll.sum_dim(1).mean()
        }
    }
}

/// Gathers rows `idx` of a row-major array with `d` columns.
pub fn gather(x: &[f32], d: usize, idx: &[usize]) -> Vec<f32> {
    let mut out = Vec::with_capacity(idx.len() * d);
    for &i in idx {
        out.extend_from_slice(&x[i * d..(i + 1) * d]);
    }
    out
}

/// A bootstrap resample of `rows`: as many rows, drawn with replacement, seeded.
pub fn bootstrap(rows: &[usize], seed: u64) -> Vec<usize> {
    use rand::Rng;
    if rows.is_empty() {
        return Vec::new();
    }
    let mut r = Pcg64Mcg::seed_from_u64(seed);
    (0..rows.len())
        .map(|_| rows[r.random_range(0..rows.len())])
        .collect()
}

/// Fits an MLP from `x_dim` to `y_dim` (or 2 `y_dim` for [`FitLoss::GaussianNll`]).
pub fn fit_mlp<B: AutodiffBackend>(
    data: FitData<'_>,
    loss: FitLoss,
    cfg: &FitConfig,
    seed: u64,
    device: &B::Device,
    on_epoch: &mut dyn FnMut(&EpochLoss),
) -> Fitted<B::InnerBackend> {
    let _draws = crate::nn::seeded_fit::<B>(device, seed);
    crate::nn::flush_denormals_on_this_thread();
    let out_dim = match loss {
        FitLoss::Mse | FitLoss::SquashedMse => data.y_dim,
        FitLoss::GaussianNll { .. } => 2 * data.y_dim,
    };
    let mut net: Mlp<B> = MlpConfig {
        input: data.x_dim,
        hidden: cfg.hidden.clone(),
        output: out_dim,
    }
    .init(device);
    let (mut train, val) = split_rows(data.episode, cfg.validation_fraction, data.split_seed);
    if let Some(s) = data.bootstrap_seed {
        train = bootstrap(&train, s);
    }
    let mut adam = AdamConfig::new();
    if let Some(eps) = cfg.adam_epsilon {
        adam = adam.with_epsilon(eps as f32);
    }
    let mut opt = adam.init::<B, Mlp<B>>();
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0xf17);
    let mut stopping = EarlyStopping::new(cfg.patience);
    let mut curve = Vec::new();
    let mut order = train.clone();
    // Epochs are compared by the plain likelihood: beta-NLL's weights shrink with sigma, so
    // its value falls or rises with sigma alone and would pick the wrong epoch.
    let validation_loss = match loss {
        FitLoss::GaussianNll { .. } => FitLoss::GaussianNll { beta: 0.0 },
        l => l,
    };
    for epoch in 0..cfg.max_epochs.max(1) {
        order.shuffle(&mut rng);
        let (mut sum, mut batches) = (0.0, 0usize);
        for idx in order.chunks(cfg.batch_size.max(1)) {
            let x = tensor2::<B>(
                gather(data.x, data.x_dim, idx),
                idx.len(),
                data.x_dim,
                device,
            );
            let y = tensor2::<B>(
                gather(data.y, data.y_dim, idx),
                idx.len(),
                data.y_dim,
                device,
            );
            let l = loss_of(loss, net.forward(x), y);
            sum += to_vec(l.clone())[0] as f64;
            batches += 1;
            let grads = GradientsParams::from_grads(l.backward(), &net);
            net = opt.step(cfg.learning_rate, net, grads);
        }
        let train_loss = sum / batches.max(1) as f64;
        let valid = net.valid();
        let val_loss = if val.is_empty() {
            train_loss
        } else {
            mean_loss(&valid, data, &val, validation_loss, device)
        };
        let e = EpochLoss {
            epoch,
            train: train_loss,
            validation: val_loss,
        };
        on_epoch(&e);
        curve.push(e);
        if stopping.observe(val_loss, valid) {
            break;
        }
    }
    let net = stopping.into_best().unwrap_or_else(|| net.valid());
    Fitted { net, curve }
}

/// The mean loss of `net` over rows `idx`, in chunks.
pub fn mean_loss<B: Backend>(
    net: &Mlp<B>,
    data: FitData<'_>,
    idx: &[usize],
    loss: FitLoss,
    device: &B::Device,
) -> f64 {
    let (mut acc, mut n) = (0.0, 0.0);
    for c in idx.chunks(4096) {
        let x = tensor2::<B>(gather(data.x, data.x_dim, c), c.len(), data.x_dim, device);
        let y = tensor2::<B>(gather(data.y, data.y_dim, c), c.len(), data.y_dim, device);
        acc += to_vec(loss_of(loss, net.forward(x), y))[0] as f64 * c.len() as f64;
        n += c.len() as f64;
    }
    acc / n.max(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{DenseMlp, TrainBackend};

    #[test]
    fn split_keeps_episodes_whole() {
        let ep: Vec<usize> = (0..100).map(|i| i / 10).collect();
        let (t, v) = split_rows(&ep, 0.2, 3);
        assert_eq!((t.len(), v.len()), (80, 20));
        for &i in &v {
            assert!(t.iter().all(|&j| ep[j] != ep[i]));
        }
        assert_eq!(
            split_rows(&[0, 0, 0], 0.5, 1).1.len(),
            0,
            "one episode: no split"
        );
        let ds = crate::dataset::tests::synthetic(&[3, 4, 2, 5, 3, 3, 2, 4, 3, 1]);
        let t = ds.transitions();
        let (_, val) = ds.split(0.3, 9);
        let (_, v) = split_rows(&t.episode, 0.3, 9);
        assert_eq!(v.len(), val.num_transitions(), "the dataset's own split");
    }

    /// y = 2x + noise of std 0.5 on x in [-1, 1], episodes of rows i % 20.
    fn noisy_line(n: usize) -> (Vec<f32>, Vec<f32>, Vec<usize>) {
        let mut rng = Pcg64Mcg::seed_from_u64(0);
        let x: Vec<f32> = (0..n).map(|i| (i as f32 / n as f32) * 2.0 - 1.0).collect();
        let y: Vec<f32> = x
            .iter()
            .map(|&v| {
                let e: f32 =
                    rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng);
                2.0 * v + 0.5 * e
            })
            .collect();
        (x, y, (0..n).map(|i| i % 20).collect())
    }

    /// Fits `noisy_line(4000)` with a 32-unit MLP for `epochs` epochs (no early stop).
    fn fit_noisy_line(
        bootstrap_seed: Option<u64>,
        loss: FitLoss,
        epochs: usize,
    ) -> (DenseMlp, Vec<EpochLoss>) {
        let cfg = FitConfig {
            hidden: vec![32],
            max_epochs: epochs,
            patience: 100,
            ..Default::default()
        };
        fit_noisy_line_with(&cfg, bootstrap_seed, loss)
    }

    /// Fits `noisy_line(4000)` with `cfg`.
    fn fit_noisy_line_with(
        cfg: &FitConfig,
        bootstrap_seed: Option<u64>,
        loss: FitLoss,
    ) -> (DenseMlp, Vec<EpochLoss>) {
        let (x, y, episode) = noisy_line(4000);
        let data = FitData {
            x: &x,
            y: &y,
            x_dim: 1,
            y_dim: 1,
            episode: &episode,
            split_seed: 0,
            bootstrap_seed,
        };
        let f = fit_mlp::<TrainBackend>(data, loss, cfg, 1, &Default::default(), &mut |_| {});
        let m = DenseMlp::from_named("p", &f.net.export("p")).expect("export");
        (m, f.curve)
    }

    #[test]
    fn adam_epsilon_reaches_the_optimiser_and_unset_is_burns_default() {
        let with = |eps| {
            let cfg = FitConfig {
                hidden: vec![32],
                max_epochs: 2,
                patience: 100,
                adam_epsilon: eps,
                ..Default::default()
            };
            fit_noisy_line_with(&cfg, None, FitLoss::Mse).0
        };
        let unset = with(None);
        assert_eq!(unset, with(Some(1e-5)), "unset is burn's 1e-5");
        assert_ne!(unset, with(Some(1e-8)), "PyTorch's 1e-8 trains another net");
        // Unset, the key stays out of the JSON (the cache keys of earlier runs are unchanged).
        let json = serde_json::to_string(&FitConfig::default()).expect("json");
        assert!(!json.contains("adam_epsilon"), "{json}");
    }

    #[test]
    fn bootstrap_heads_see_their_own_resample_and_beta_nll_still_fits_sigma() {
        let rows: Vec<usize> = (0..1000).collect();
        let r = bootstrap(&rows, 1);
        assert_eq!(r, bootstrap(&rows, 1), "a resample is seeded");
        assert_ne!(r, bootstrap(&rows, 2));
        let distinct = r.iter().collect::<std::collections::HashSet<_>>().len();
        assert!(
            r.len() == 1000 && (550..750).contains(&distinct),
            "{distinct} distinct rows"
        );
        let fit = |seed, loss, epochs| fit_noisy_line(seed, loss, epochs).0;
        let (a, b) = (fit(Some(1), FitLoss::Mse, 3), fit(Some(2), FitLoss::Mse, 3));
        assert_ne!(a, b, "two resamples train two different heads");
        assert_ne!(a, fit(None, FitLoss::Mse, 3));
        let m = fit(None, FitLoss::GaussianNll { beta: 1.0 }, 60);
        let out = m
            .forward(&crate::nn::Rows::one(vec![0.5]))
            .expect("shape")
            .into_vec();
        assert!((out[0] - 1.0).abs() < 0.2, "mu(0.5) = {}", out[0]);
        assert!(
            (out[1].exp() - 0.5).abs() < 0.15,
            "sigma = {}",
            out[1].exp()
        );
    }

    #[test]
    fn gaussian_fit_learns_mean_and_spread() {
        // y = 2x + noise of std 0.5: the fitted mu follows 2x and sigma comes out near 0.5.
        let (m, curve) = fit_noisy_line(None, FitLoss::GaussianNll { beta: 0.0 }, 30);
        let out = m
            .forward(&crate::nn::Rows::one(vec![0.5]))
            .expect("shape")
            .into_vec();
        assert!((out[0] - 1.0).abs() < 0.15, "mu(0.5) = {}", out[0]);
        assert!((out[1].exp() - 0.5).abs() < 0.1, "sigma = {}", out[1].exp());
        assert!(curve.last().expect("epochs").validation < curve[0].validation);
    }
}
