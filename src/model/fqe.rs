//! Fitted Q evaluation: `Q(x, a)` of a fixed policy from offline transitions, with targets
//! `r + gamma (1 - terminated) Q_target(x', a')`, where `a'` is the dataset's next action for
//! the behaviour policy (SARSA, `Q_b`) or a sample of the evaluated policy at the real next
//! state (`Q_c`). Truncated steps bootstrap; terminated ones do not. The target network follows
//! by Polyak averaging. The net learns `Q / q_scale` (returns are O(100) on locomotion data);
//! [`Fqe::to_dense`] folds the scale back in. Rows without a next action (the last step of a
//! cut episode, for SARSA) are left out of training by the caller's `usable` mask.
//!
//! FQE's TD loss on held-out episodes is recorded, but no early stopping uses it: its targets
//! move, so a lower TD error does not mean a better estimate. Training runs `steps` updates.

use burn::module::AutodiffModule;
use burn::optim::{AdamConfig, GradientsParams, Optimizer};
use burn::prelude::Backend;
use burn::tensor::backend::AutodiffBackend;
use rand::SeedableRng;
use rand::seq::IndexedRandom;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::fit::{EpochLoss, gather, split_rows};
use crate::nn::{DenseMlp, Mlp, MlpConfig, tensor2, to_vec};

/// FQE settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FqeConfig {
    /// Hidden layer sizes. Default [256, 256].
    pub hidden: Vec<usize>,
    /// Discount. Default 0.99 (SPEC.md: gamma = 1 diverges on long data).
    pub gamma: f64,
    /// Adam learning rate. Default 3e-4.
    pub learning_rate: f64,
    /// Mini-batch size. Default 256.
    pub batch_size: usize,
    /// Gradient steps. Default 20000.
    pub steps: usize,
    /// Polyak rate of the target network. Default 0.005.
    pub tau: f64,
    /// Held-out episodes for the recorded TD loss. Default 0.1.
    pub validation_fraction: f64,
    /// Steps between loss-curve entries. Default 1000.
    pub log_every: usize,
}

impl Default for FqeConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            gamma: 0.99,
            learning_rate: 3e-4,
            batch_size: 256,
            steps: 20_000,
            tau: 0.005,
            validation_fraction: 0.1,
            log_every: 1000,
        }
    }
}

/// FQE's transitions: inputs `x` (latent states or observations, as the critic reads them),
/// the next inputs `x'`, actions, rewards and flags.
#[derive(Debug, Clone, Copy)]
pub struct FqeData<'a> {
    /// n x x_dim.
    pub x: &'a [f32],
    /// n x x_dim.
    pub next_x: &'a [f32],
    /// n x a_dim.
    pub actions: &'a [f32],
    /// n rewards, in return units.
    pub rewards: &'a [f32],
    /// Terminated after this step: no bootstrap.
    pub terminated: &'a [bool],
    /// Rows that may train (see the module docs).
    pub usable: &'a [bool],
    /// Episode of each row.
    pub episode: &'a [usize],
    /// Seed of the train / validation split.
    pub split_seed: u64,
    /// Input size.
    pub x_dim: usize,
    /// Action size.
    pub a_dim: usize,
}

/// The next actions `a'` of rows `idx` (n x a_dim), for the policy under evaluation.
pub type NextActions<'a> = dyn FnMut(&[usize], &mut Pcg64Mcg) -> Vec<f32> + 'a;

/// A fitted critic.
#[derive(Debug, Clone)]
pub struct Fqe<B: Backend> {
    /// Predicts Q / q_scale from `[x, a]`.
    pub net: Mlp<B>,
    /// Multiplies the net's output into return units.
    pub q_scale: f64,
    /// TD losses (scaled units) every `log_every` steps.
    pub curve: Vec<EpochLoss>,
}

impl<B: Backend> Fqe<B> {
    /// The critic in return units for the planner, named `prefix`.
    pub fn to_dense(&self, prefix: &str) -> Result<DenseMlp, String> {
        let mut d = DenseMlp::from_named(prefix, &self.net.export(prefix))?;
        d.scale_output(self.q_scale as f32);
        Ok(d)
    }
}

/// A scale for Q values of rewards `r`: `(|mean r| + std r) / (1 - gamma)`, at least 1e-3.
pub fn q_scale_of(rewards: &[f32], gamma: f64) -> f64 {
    let n = rewards.len().max(1) as f64;
    let m = rewards.iter().map(|&r| r as f64).sum::<f64>() / n;
    let v = rewards.iter().map(|&r| (r as f64 - m).powi(2)).sum::<f64>() / n;
    ((m.abs() + v.sqrt()) / (1.0 - gamma).max(1e-3)).max(1e-3)
}

/// Runs FQE. `next_actions` gives a' for a batch of row indices.
pub fn fit_fqe<B: AutodiffBackend>(
    data: FqeData<'_>,
    cfg: &FqeConfig,
    seed: u64,
    device: &B::Device,
    next_actions: &mut NextActions<'_>,
    on_log: &mut dyn FnMut(&EpochLoss),
) -> Fqe<B::InnerBackend> {
    B::seed(device, seed);
    crate::nn::flush_denormals_on_this_thread();
    let q_scale = q_scale_of(data.rewards, cfg.gamma);
    let in_dim = data.x_dim + data.a_dim;
    let mut net: Mlp<B> = MlpConfig {
        input: in_dim,
        hidden: cfg.hidden.clone(),
        output: 1,
    }
    .init(device);
    let mut target = net.valid();
    let (train, val) = split_rows(data.episode, cfg.validation_fraction, data.split_seed);
    let train: Vec<usize> = train.into_iter().filter(|&i| data.usable[i]).collect();
    let val: Vec<usize> = val.into_iter().filter(|&i| data.usable[i]).collect();
    let mut opt = AdamConfig::new().init::<B, Mlp<B>>();
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0xf9e);
    let mut curve = Vec::new();
    let (mut sum, mut count) = (0.0, 0usize);
    if train.is_empty() {
        return Fqe {
            net: net.valid(),
            q_scale,
            curve,
        };
    }
    let inputs = |x: &[f32], idx: &[usize], acts: &[f32]| -> Vec<f32> {
        let mut out = Vec::with_capacity(idx.len() * in_dim);
        for (j, &i) in idx.iter().enumerate() {
            out.extend_from_slice(&x[i * data.x_dim..(i + 1) * data.x_dim]);
            out.extend_from_slice(&acts[j * data.a_dim..(j + 1) * data.a_dim]);
        }
        out
    };
    let targets = |target: &Mlp<B::InnerBackend>, idx: &[usize], a2: &[f32]| -> Vec<f32> {
        let x2 =
            tensor2::<B::InnerBackend>(inputs(data.next_x, idx, a2), idx.len(), in_dim, device);
        let q2 = to_vec(target.forward(x2));
        idx.iter()
            .zip(q2)
            .map(|(&i, q)| {
                let boot = if data.terminated[i] {
                    0.0
                } else {
                    cfg.gamma as f32 * q
                };
                (data.rewards[i] as f64 / q_scale) as f32 + boot
            })
            .collect()
    };
    for step in 0..cfg.steps {
        let idx: Vec<usize> = (0..cfg.batch_size.max(1))
            .map(|_| *train.choose(&mut rng).unwrap_or(&train[0]))
            .collect();
        let a2 = next_actions(&idx, &mut rng);
        let y = targets(&target, &idx, &a2);
        let acts = gather(data.actions, data.a_dim, &idx);
        let x = tensor2::<B>(inputs(data.x, &idx, &acts), idx.len(), in_dim, device);
        let y = tensor2::<B>(y, idx.len(), 1, device);
        let l = (net.forward(x) - y).powf_scalar(2.0).mean();
        sum += to_vec(l.clone())[0] as f64;
        count += 1;
        let grads = GradientsParams::from_grads(l.backward(), &net);
        net = opt.step(cfg.learning_rate, net, grads);
        target = target.polyak(&net.valid(), cfg.tau);
        let log_every = cfg.log_every.max(1);
        if (step + 1) % log_every == 0 || step + 1 == cfg.steps {
            let valid = net.valid();
            let validation = if val.is_empty() {
                f64::NAN
            } else {
                let mut acc = 0.0;
                for c in val.chunks(4096) {
                    let a2 = next_actions(c, &mut rng);
                    let y = targets(&target, c, &a2);
                    let acts = gather(data.actions, data.a_dim, c);
                    let x = tensor2::<B::InnerBackend>(
                        inputs(data.x, c, &acts),
                        c.len(),
                        in_dim,
                        device,
                    );
                    let q = to_vec(valid.forward(x));
                    acc += q
                        .iter()
                        .zip(&y)
                        .map(|(a, b)| ((a - b) as f64).powi(2))
                        .sum::<f64>();
                }
                acc / val.len() as f64
            };
            let e = EpochLoss {
                epoch: step + 1,
                train: sum / count.max(1) as f64,
                validation,
            };
            on_log(&e);
            curve.push(e);
            (sum, count) = (0.0, 0);
        }
    }
    Fqe {
        net: net.valid(),
        q_scale,
        curve,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::TrainBackend;

    #[test]
    fn fqe_recovers_the_discounted_return_of_a_chain() {
        // A 1-D chain: x = position 0..10 / 10, reward 1 per step, terminated at the end.
        // Q(x_t) = sum_{k < T - t} gamma^k.
        let t_len = 10;
        let episodes = 40;
        let (mut x, mut nx, mut r, mut term, mut ep) = (vec![], vec![], vec![], vec![], vec![]);
        for e in 0..episodes {
            for t in 0..t_len {
                x.push(t as f32 / t_len as f32);
                nx.push((t + 1) as f32 / t_len as f32);
                r.push(1.0f32);
                term.push(t + 1 == t_len);
                ep.push(e);
            }
        }
        let n = x.len();
        let acts = vec![0.0f32; n];
        let usable = vec![true; n];
        let data = FqeData {
            x: &x,
            next_x: &nx,
            actions: &acts,
            rewards: &r,
            terminated: &term,
            usable: &usable,
            episode: &ep,
            split_seed: 0,
            x_dim: 1,
            a_dim: 1,
        };
        let cfg = FqeConfig {
            hidden: vec![64, 64],
            gamma: 0.9,
            steps: 3000,
            tau: 0.02,
            learning_rate: 1e-3,
            batch_size: 64,
            ..Default::default()
        };
        let f = fit_fqe::<TrainBackend>(
            data,
            &cfg,
            0,
            &Default::default(),
            &mut |idx, _| vec![0.0; idx.len()],
            &mut |_| {},
        );
        let q = f.to_dense("q").expect("dense");
        for t in [0usize, 5, 9] {
            let want: f64 = (0..t_len - t).map(|k| 0.9f64.powi(k as i32)).sum();
            let got = q.forward(&[t as f32 / t_len as f32, 0.0], 1)[0] as f64;
            assert!(
                (got - want).abs() < 0.1 * want + 0.1,
                "Q(t={t}) = {got}, want {want}"
            );
        }
    }
}
