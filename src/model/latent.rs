//! The latent model of L-MBOP-E, trained jointly with
//! `L = |e(s') - f_m(e(s), a)_z|^2 + l1 (r - f_m(e(s), a)_r)^2 + l2 |s - d(e(s))|^2`
//! on standardised observations and rewards (statistics travel with the model). `e`'s output
//! and `f_m`'s predicted latent are projected onto the unit hypersphere. The target `e(s')` is
//! detached by default (`stop_gradient_target`), which keeps the encoder from shrinking the
//! latent dynamics to a constant; set it false to let gradients flow through both sides.
//! With K heads, `bootstrap` decides what each head sees: false (the old rule), a batch is split
//! into K equal blocks, one per head, so every head sees 1/K of the rows per epoch; true (as
//! MBOP trains its ensemble), head `k` draws a whole batch per step from its own bootstrap
//! resample of the training rows, so the heads differ by their data as well as by their
//! initialisation, and their disagreement means something (at K times the heads' cost).
//! `residual` makes the transition `z' = normalise(z + delta(z, a))`, the latent form of the
//! ensemble's state change, instead of `z' = normalise(f(z, a))`. Validation loss on held-out
//! episodes picks the best epoch and stops training early.

use burn::module::{AutodiffModule, Module};
use burn::optim::{AdamConfig, GradientsParams, Optimizer};
use burn::prelude::{Backend, Tensor};
use burn::tensor::backend::AutodiffBackend;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::dataset::{ColumnStats, Dataset, Transitions};
use crate::model::early_stop::EarlyStopping;
use crate::model::fit::bootstrap;
use crate::model::inference::LatentModel;
use crate::nn::{DenseMlp, Mlp, MlpConfig, tensor2, to_vec};
use crate::validation::{Checker, Real, Validate};

/// Settings of the latent model and its training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LatentConfig {
    /// Latent size. Valid: >= 1. Default 9 (the paper's Fig. 2b).
    pub latent_dim: usize,
    /// Hidden sizes of encoder, decoder and each dynamics head, each >= 1. Default [256, 256].
    pub hidden: Vec<usize>,
    /// Dynamics heads K (sharing encoder and decoder). Valid: >= 1. Default 1.
    pub heads: usize,
    /// With more than one head: each head trains on its own bootstrap resample of the training
    /// rows, a whole batch per step (K times the heads' cost); false: the heads split each
    /// batch. Default false. Left out of saved configs at false, so that the cache keys and
    /// cell inputs of runs made before it existed stay the same.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub bootstrap: bool,
    /// The heads predict a change of the latent state, `z' = normalise(z + delta(z, a))`;
    /// false: the next latent state itself, `z' = normalise(f(z, a))`. Default false. Left out
    /// of saved configs at false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub residual: bool,
    /// Weight l1 of the reward term. Valid: finite, >= 0. Default 1.0 (0.3 and 3 scored the same on hopper-medium).
    pub reward_weight: f64,
    /// Weight l2 of the reconstruction term. Valid: finite, >= 0. Default 0.3: on hopper-medium (L-MBOP-E, 3 seeds
    /// x 10 episodes) it scored 32.7 against 31.5 for 1.0 (3.0: 30.3 on one seed), and its
    /// decoded 10-step prediction error was 40% lower.
    pub recon_weight: f64,
    /// Detach the target e(s'). Default true (false scored 30.6 against 32.0 on one seed).
    pub stop_gradient_target: bool,
    /// Adam learning rate. Valid: finite, > 0. Default 1e-3.
    pub learning_rate: f64,
    /// Mini-batch size. Valid: >= 1. Default 256.
    pub batch_size: usize,
    /// Passes over the training transitions at most. Valid: >= 1. Default 40.
    pub max_epochs: usize,
    /// Stop after this many epochs without a better validation loss. Valid: >= 0. Default 5.
    pub patience: usize,
    /// Fraction of episodes held out for validation (at least one episode is). Valid:
    /// (0, 1). Default 0.1.
    pub validation_fraction: f64,
    /// Seed of initialisation, split and batches. Default 0.
    pub seed: u64,
    /// Seed of the held-out split alone, where it differs from `seed`; None (the default) is
    /// `seed`. A run sets it from its top-level `split_seed`. Absent from saved configs when
    /// unset.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub split_seed: Option<u64>,
}

impl Validate for LatentConfig {
    fn check(&self, c: &mut Checker) {
        c.count("latent_dim", self.latent_dim, 1);
        c.layers("hidden", &self.hidden);
        c.count("heads", self.heads, 1);
        c.real("reward_weight", self.reward_weight, Real::AtLeast(0.0));
        c.real("recon_weight", self.recon_weight, Real::AtLeast(0.0));
        c.count("max_epochs", self.max_epochs, 1);
        c.optimiser(
            self.learning_rate,
            self.batch_size,
            self.validation_fraction,
        );
    }
}

impl Default for LatentConfig {
    fn default() -> Self {
        Self {
            latent_dim: 9,
            hidden: vec![256, 256],
            heads: 1,
            bootstrap: false,
            residual: false,
            reward_weight: 1.0,
            recon_weight: 0.3,
            stop_gradient_target: true,
            learning_rate: 1e-3,
            batch_size: 256,
            max_epochs: 40,
            patience: 5,
            validation_fraction: 0.1,
            seed: 0,
            split_seed: None,
        }
    }
}

/// The latent model's networks.
#[derive(Module, Debug)]
pub struct LatentNet<B: Backend> {
    /// e.
    pub encoder: Mlp<B>,
    /// d.
    pub decoder: Mlp<B>,
    /// f_m heads: (z, a) -> (z', r).
    pub heads: Vec<Mlp<B>>,
}

fn sphere<B: Backend>(z: Tensor<B, 2>) -> Tensor<B, 2> {
    let norm = z
        .clone()
        .powf_scalar(2.0)
        .sum_dim(1)
        .sqrt()
        .add_scalar(1e-8);
    z / norm
}

/// Loss terms of one evaluation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LatentLoss {
    /// Latent prediction term.
    pub latent: f64,
    /// Reward term (unweighted).
    pub reward: f64,
    /// Reconstruction term (unweighted).
    pub recon: f64,
    /// The weighted total.
    pub total: f64,
}

impl<B: Backend> LatentNet<B> {
    /// Fresh networks.
    pub fn new(cfg: &LatentConfig, obs_dim: usize, act_dim: usize, device: &B::Device) -> Self {
        let mlp = |i, o| {
            MlpConfig {
                input: i,
                hidden: cfg.hidden.clone(),
                output: o,
            }
            .init(device)
        };
        Self {
            encoder: mlp(obs_dim, cfg.latent_dim),
            decoder: mlp(cfg.latent_dim, obs_dim),
            heads: (0..cfg.heads.max(1))
                .map(|_| mlp(cfg.latent_dim + act_dim, cfg.latent_dim + 1))
                .collect(),
        }
    }

    /// The joint loss on a batch of standardised (s, a, r, s'), its rows split into K equal
    /// consecutive blocks, block `k` for head `k`.
    pub fn loss(
        &self,
        cfg: &LatentConfig,
        s: Tensor<B, 2>,
        a: Tensor<B, 2>,
        r: Tensor<B, 2>,
        s2: Tensor<B, 2>,
    ) -> (Tensor<B, 1>, LatentLoss) {
        let [n, _] = s.dims();
        let k = self.heads.len();
        let z = sphere(self.encoder.forward(s.clone()));
        let mut target = sphere(self.encoder.forward(s2));
        if cfg.stop_gradient_target {
            target = target.detach();
        }
        let recon = (self.decoder.forward(z.clone()) - s)
            .powf_scalar(2.0)
            .sum_dim(1)
            .mean();
        let chunk = n.div_ceil(k);
        let (mut lat, mut rew) = (Vec::new(), Vec::new());
        for (h, head) in self.heads.iter().enumerate() {
            let (lo, hi) = (h * chunk, ((h + 1) * chunk).min(n));
            if lo >= hi {
                continue;
            }
            let x = Tensor::cat(
                vec![
                    z.clone().narrow(0, lo, hi - lo),
                    a.clone().narrow(0, lo, hi - lo),
                ],
                1,
            );
            let out = head.forward(x);
            let d = cfg.latent_dim;
            let mut pz = out.clone().slice([0..hi - lo, 0..d]);
            if cfg.residual {
                pz = pz + z.clone().narrow(0, lo, hi - lo);
            }
            let pz = sphere(pz);
            let pr = out.slice([0..hi - lo, d..d + 1]);
            lat.push(
                (pz - target.clone().narrow(0, lo, hi - lo))
                    .powf_scalar(2.0)
                    .sum_dim(1),
            );
            rew.push((pr - r.clone().narrow(0, lo, hi - lo)).powf_scalar(2.0));
        }
        let lat = Tensor::cat(lat, 0).mean();
        let rew = Tensor::cat(rew, 0).mean();
        let total = lat.clone()
            + rew.clone().mul_scalar(cfg.reward_weight)
            + recon.clone().mul_scalar(cfg.recon_weight);
        let v = |t: Tensor<B, 1>| to_vec(t)[0] as f64;
        let parts = LatentLoss {
            latent: v(lat),
            reward: v(rew),
            recon: v(recon),
            total: v(total.clone()),
        };
        (total, parts)
    }
}

/// A trained latent model with the statistics it was trained with.
#[derive(Debug, Clone)]
pub struct TrainedLatent<B: Backend> {
    /// The networks.
    pub net: LatentNet<B>,
    /// Observation statistics.
    pub obs_stats: ColumnStats,
    /// Reward statistics.
    pub reward_stats: ColumnStats,
    /// (epoch, train loss, validation loss) per epoch.
    pub curve: Vec<(usize, LatentLoss, LatentLoss)>,
    /// The heads predict changes of the latent state ([`LatentConfig::residual`]).
    pub residual: bool,
}

/// Standardised batch tensors of the transitions `idx`.
fn batch<B: Backend>(
    t: &Transitions,
    idx: &[usize],
    os: &ColumnStats,
    rs: &ColumnStats,
    dev: &B::Device,
) -> [Tensor<B, 2>; 4] {
    let (d, a) = (t.obs_dim, t.act_dim);
    let mut s = Vec::with_capacity(idx.len() * d);
    let mut s2 = Vec::with_capacity(idx.len() * d);
    let mut act = Vec::with_capacity(idx.len() * a);
    let mut r = Vec::with_capacity(idx.len());
    for &i in idx {
        let mut row = t.obs[i * d..(i + 1) * d].to_vec();
        os.standardize(&mut row);
        s.extend(row);
        let mut row = t.next_obs[i * d..(i + 1) * d].to_vec();
        os.standardize(&mut row);
        s2.extend(row);
        act.extend_from_slice(&t.actions[i * a..(i + 1) * a]);
        r.push(((t.rewards[i] as f64 - rs.mean[0]) / rs.std[0]) as f32);
    }
    let n = idx.len();
    [
        tensor2(s, n, d, dev),
        tensor2(act, n, a, dev),
        tensor2(r, n, 1, dev),
        tensor2(s2, n, d, dev),
    ]
}

/// Each head's bootstrap resample of the `n` training rows (seeded per head), when the heads
/// train on their own (`bootstrap` with more than one head); None: the heads split batches.
fn head_resamples(cfg: &LatentConfig, n: usize) -> Option<Vec<Vec<usize>>> {
    (cfg.bootstrap && cfg.heads > 1).then(|| {
        let rows: Vec<usize> = (0..n).collect();
        (0..cfg.heads)
            .map(|k| bootstrap(&rows, cfg.seed.wrapping_add(0xb007 + k as u64)))
            .collect()
    })
}

/// One epoch's batches of row indices. Without resamples: a shuffle of all `n` rows in
/// batches of `batch_size` (split over the heads by [`LatentNet::loss`]). With them: each
/// head's resample shuffled, and batch `j` the concatenation of every head's `j`-th run of
/// `batch_size` rows, so that block `k` of each batch (equal blocks, since every resample has
/// `n` rows) is head `k`'s.
fn epoch_batches(
    resamples: &Option<Vec<Vec<usize>>>,
    n: usize,
    batch_size: usize,
    rng: &mut Pcg64Mcg,
) -> Vec<Vec<usize>> {
    let bs = batch_size.max(1);
    match resamples {
        None => {
            let mut order: Vec<usize> = (0..n).collect();
            order.shuffle(rng);
            order.chunks(bs).map(<[usize]>::to_vec).collect()
        }
        Some(per_head) => {
            let orders: Vec<Vec<usize>> = per_head
                .iter()
                .map(|r| {
                    let mut o = r.clone();
                    o.shuffle(rng);
                    o
                })
                .collect();
            (0..n.div_ceil(bs))
                .map(|j| {
                    let (lo, hi) = (j * bs, ((j + 1) * bs).min(n));
                    orders
                        .iter()
                        .flat_map(|o| o[lo..hi].iter().copied())
                        .collect()
                })
                .collect()
        }
    }
}

/// Trains the latent model on `ds` (episodes split into train / validation), keeping the
/// networks of the best validation epoch. `on_epoch` sees each epoch's losses.
pub fn train_latent<B: AutodiffBackend>(
    ds: &Dataset,
    cfg: &LatentConfig,
    device: &B::Device,
    on_epoch: &mut dyn FnMut(usize, &LatentLoss, &LatentLoss),
) -> TrainedLatent<B::InnerBackend> {
    let _draws = crate::nn::seeded_fit::<B>(device, cfg.seed);
    crate::nn::flush_denormals_on_this_thread();
    let stats = ds.stats();
    let (os, rs) = (stats.observations, stats.rewards);
    let (train, val) = ds.split(cfg.validation_fraction, cfg.split_seed.unwrap_or(cfg.seed));
    let (tt, vt) = (train.transitions(), val.transitions());
    let mut net = LatentNet::<B>::new(cfg, ds.obs_dim(), ds.act_dim(), device);
    let mut opt = AdamConfig::new().init::<B, LatentNet<B>>();
    let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed ^ 0x1a7e);
    let mut stopping = EarlyStopping::new(cfg.patience);
    let mut curve = Vec::new();
    let heads = cfg.heads.max(1);
    let resamples = head_resamples(cfg, tt.len());
    // With bootstrap heads every head is scored on every held-out row (the rows repeat once
    // per head, each copy in its head's block); else the blocks split the rows.
    let val_idx: Vec<usize> = (0..vt.len()).collect();
    let val_copies = if resamples.is_some() { heads } else { 1 };
    for epoch in 0..cfg.max_epochs {
        let batches_of_epoch = epoch_batches(&resamples, tt.len(), cfg.batch_size, &mut rng);
        let mut sum = LatentLoss::default();
        let mut batches = 0;
        for idx in &batches_of_epoch {
            let [s, a, r, s2] = batch::<B>(&tt, idx, &os, &rs, device);
            let (loss, parts) = net.loss(cfg, s, a, r, s2);
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = opt.step(cfg.learning_rate, net, grads);
            sum.latent += parts.latent;
            sum.reward += parts.reward;
            sum.recon += parts.recon;
            sum.total += parts.total;
            batches += 1;
        }
        let b = batches.max(1) as f64;
        let train_loss = LatentLoss {
            latent: sum.latent / b,
            reward: sum.reward / b,
            recon: sum.recon / b,
            total: sum.total / b,
        };
        let valid = net.valid();
        let val_loss = if vt.is_empty() {
            train_loss
        } else {
            let mut acc = LatentLoss::default();
            let mut nb = 0.0;
            for chunk in val_idx.chunks(4096) {
                let idx = chunk.repeat(val_copies);
                let idx = idx.as_slice();
                let [s, a, r, s2] = batch::<B::InnerBackend>(&vt, idx, &os, &rs, device);
                let (_, p) = valid.loss(cfg, s, a, r, s2);
                let w = chunk.len() as f64;
                acc.latent += p.latent * w;
                acc.reward += p.reward * w;
                acc.recon += p.recon * w;
                acc.total += p.total * w;
                nb += w;
            }
            LatentLoss {
                latent: acc.latent / nb,
                reward: acc.reward / nb,
                recon: acc.recon / nb,
                total: acc.total / nb,
            }
        };
        on_epoch(epoch, &train_loss, &val_loss);
        curve.push((epoch, train_loss, val_loss));
        if stopping.observe(val_loss.total, valid) {
            break;
        }
    }
    let net = stopping.into_best().unwrap_or_else(|| net.valid());
    TrainedLatent {
        net,
        obs_stats: os,
        reward_stats: rs,
        curve,
        residual: cfg.residual,
    }
}

impl<B: Backend> TrainedLatent<B> {
    /// The planner's inference model (GEMM weights).
    pub fn to_planner_model(&self, parallel: bool) -> Result<LatentModel, crate::nn::LayoutError> {
        Ok(LatentModel {
            obs_stats: self.obs_stats.clone(),
            reward_stats: self.reward_stats.clone(),
            encoder: DenseMlp::from_named("e", &self.net.encoder.export("e"))?,
            decoder: DenseMlp::from_named("d", &self.net.decoder.export("d"))?,
            heads: self
                .net
                .heads
                .iter()
                .enumerate()
                .map(|(k, h)| DenseMlp::from_named(&format!("f{k}"), &h.export(&format!("f{k}"))))
                .collect::<Result<_, _>>()?,
            residual: self.residual,
            with_disagreement: self.net.heads.len() > 1,
            mean_reward_over_heads: false,
            parallel,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::tests::synthetic;
    use crate::model::DynamicsModel;
    use crate::nn::TrainBackend;

    /// A small latent model with two heads, for the synthetic dataset.
    fn tiny() -> LatentConfig {
        LatentConfig {
            latent_dim: 3,
            hidden: vec![32, 32],
            heads: 2,
            max_epochs: 10,
            patience: 20,
            batch_size: 32,
            ..Default::default()
        }
    }

    fn train_tiny(
        cfg: LatentConfig,
    ) -> TrainedLatent<<TrainBackend as AutodiffBackend>::InnerBackend> {
        let ds = synthetic(&[30, 25, 40, 35, 30, 20, 45, 30, 25, 30]);
        train_latent::<TrainBackend>(&ds, &cfg, &Default::default(), &mut |_, _, _| {})
    }

    #[test]
    fn training_lowers_the_validation_loss_and_exports_consistently() {
        let t = train_tiny(LatentConfig {
            max_epochs: 15,
            ..tiny()
        });
        let first = t.curve.first().expect("epochs").2.total;
        let best = t
            .curve
            .iter()
            .map(|c| c.2.total)
            .fold(f64::INFINITY, f64::min);
        assert!(best < 0.5 * first, "validation loss {first} -> {best}");
        let m = t.to_planner_model(false).expect("export");
        let z = m.encode(&[1.0, -1.0]).expect("encode");
        assert!((z.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-4);
        assert_eq!(m.heads(), 2);
        let one = |v: &[f32]| crate::nn::Rows::one(v.to_vec());
        let out = m.step(&one(&z), &one(&[0.5])).expect("step");
        assert_eq!(
            (out.next_states().as_slice().len(), out.rewards().len()),
            (3, 1)
        );
        assert!(out.rewards()[0].is_finite());
    }

    #[test]
    fn bootstrap_heads_each_draw_their_own_resample_and_one_head_batches_are_unchanged() {
        let cfg = LatentConfig {
            heads: 3,
            bootstrap: true,
            ..Default::default()
        };
        let n = 50;
        let res = head_resamples(&cfg, n).expect("bootstrap heads");
        assert_eq!(res.len(), 3);
        assert!(res.iter().all(|r| r.len() == n));
        assert!(
            res[0] != res[1] && res[1] != res[2],
            "each head its own resample"
        );
        let distinct = |r: &Vec<usize>| r.iter().collect::<std::collections::BTreeSet<_>>().len();
        assert!(
            res.iter().all(|r| distinct(r) < n),
            "drawn with replacement"
        );
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let batches = epoch_batches(&Some(res.clone()), n, 16, &mut rng);
        assert_eq!(batches.len(), n.div_ceil(16));
        // Block k of every batch is head k's, and over the epoch each head sees its resample.
        let mut seen = vec![Vec::new(); 3];
        for b in &batches {
            let m = b.len() / 3;
            assert_eq!(b.len(), 3 * m, "equal blocks");
            for (k, block) in b.chunks(m).enumerate() {
                seen[k].extend_from_slice(block);
            }
        }
        for (k, mut s) in seen.into_iter().enumerate() {
            let mut r = res[k].clone();
            s.sort_unstable();
            r.sort_unstable();
            assert_eq!(s, r, "head {k}");
        }
        // Without bootstrap (or with one head) an epoch is the plain shuffle it always was,
        // so runs made before `bootstrap` existed train the same.
        for c in [
            LatentConfig {
                heads: 3,
                ..Default::default()
            },
            LatentConfig {
                heads: 1,
                bootstrap: true,
                ..Default::default()
            },
        ] {
            assert!(head_resamples(&c, n).is_none());
            let mut a = Pcg64Mcg::seed_from_u64(7);
            let mut order: Vec<usize> = (0..n).collect();
            order.shuffle(&mut a);
            let plain: Vec<Vec<usize>> = order.chunks(16).map(<[usize]>::to_vec).collect();
            let mut b = Pcg64Mcg::seed_from_u64(7);
            assert_eq!(epoch_batches(&None, n, 16, &mut b), plain);
        }
    }

    #[test]
    fn a_residual_transition_trains_and_steps_from_the_state_it_is_given() {
        let t = train_tiny(LatentConfig {
            bootstrap: true,
            residual: true,
            ..tiny()
        });
        let first = t.curve.first().expect("epochs").2.total;
        let last = t.curve.last().expect("epochs").2.total;
        assert!(
            last.is_finite() && last < first,
            "validation loss {first} -> {last}"
        );
        let m = t.to_planner_model(false).expect("export");
        assert!(m.residual);
        // The step is normalise(z + head output): check it against the head by hand.
        let z = m.encode(&[1.0, -1.0]).expect("encode");
        let one = |v: &[f32]| crate::nn::Rows::one(v.to_vec());
        let out = m.step(&one(&z), &one(&[0.5])).expect("step");
        let x: Vec<f32> = z.iter().copied().chain([0.5]).collect();
        let raw = m.heads[0].forward(&one(&x)).expect("head");
        let mut want = one(&z
            .iter()
            .zip(raw.as_slice())
            .map(|(z, d)| z + d)
            .collect::<Vec<_>>());
        crate::model::inference::l2_normalize_rows(&mut want);
        for (a, b) in out.next_states().as_slice().iter().zip(want.as_slice()) {
            assert!(
                (a - b).abs() < 1e-5,
                "{:?} against {want:?}",
                out.next_states()
            );
        }
        // The flag survives the run's file.
        let c = crate::algo::checkpoint::latent_component(&m);
        let back = crate::algo::checkpoint::latent_from(&c, std::path::Path::new("latent"))
            .expect("reads back");
        assert!(back.residual);
        let direct = LatentModel {
            residual: false,
            ..m
        };
        let c = crate::algo::checkpoint::latent_component(&direct);
        assert!(
            c.tensors.iter().all(|t| t.name != "residual"),
            "old files stay as they were"
        );
    }
}
