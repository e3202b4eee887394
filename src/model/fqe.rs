//! Fitted Q evaluation: `Q(x, a)` of a fixed policy from offline transitions, with targets
//! `r + gamma (1 - terminated) Q_target(x', a')`, where `a'` is the dataset's next action for
//! the behaviour policy (SARSA, `Q_b`) or a sample of the evaluated policy at the real next
//! state (`Q_c`). Truncated steps bootstrap; terminated ones do not. The target network follows
//! by Polyak averaging. The net learns `Q / q_scale` (returns are O(100) on locomotion data);
//! [`Fqe::to_dense`] folds the scale back in. Rows without a next action (the last step of a
//! cut episode, for SARSA) are left out of training by the caller's `usable` mask.
//!
//! How long it trains (the stopping rule). The target network moves a fraction `tau` of the
//! way to the online one per step, and a Bellman backup contracts the error by gamma, so one
//! step removes at most `tau (1 - gamma)` of the distance to the fixed point: after `S` steps
//! at least `exp(-S tau (1 - gamma))` of the initial error is left. The old setting (20,000
//! steps, tau = 0.005, gamma = 0.99) left 37%. Training now runs
//! `S = ln(1 / target_residual) / (tau (1 - gamma))` steps (capped by `max_steps`; 15,000 at the
//! defaults, for 5% left), and starts from a regression on the dataset's Monte-Carlo discounted
//! returns-to-go (`warm_start_steps`), which is the fixed point itself for the behaviour policy
//! on complete episodes, so the backups only have to correct truncated tails (and, for `Q_c`,
//! the change of policy). [`Fqe::probe_means`] records the mean estimate on held-out rows at
//! every log entry: a flat tail shows the estimate stopped moving.
//!
//! FQE's TD loss on held-out episodes is recorded too, but no early stopping uses it: its
//! targets move, so a lower TD error does not mean a better estimate.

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
use crate::validation::{Checker, Real, Validate};

/// FQE settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct FqeConfig {
    /// Hidden layer sizes, each >= 1. Default [256, 256].
    pub hidden: Vec<usize>,
    /// Discount. Valid: [0, 1) (SPEC.md: gamma = 1 diverges on long data, and the stopping
    /// rule divides by 1 - gamma). Default 0.99.
    pub gamma: f64,
    /// Adam learning rate. Valid: finite, > 0. Default 3e-4.
    pub learning_rate: f64,
    /// Mini-batch size. Valid: >= 1. Default 256.
    pub batch_size: usize,
    /// Upper bound on the TD gradient steps (see the module docs for the rule that picks
    /// them). Valid: >= 1. Default 50000.
    pub max_steps: usize,
    /// Fraction of the initial error the stopping rule may leave,
    /// `exp(-steps tau (1 - gamma))`. Valid: (0, 1). Default 0.05.
    pub target_residual: f64,
    /// Gradient steps of the Monte-Carlo warm start (0: start from random weights).
    /// Valid: >= 0. Default 2000.
    pub warm_start_steps: usize,
    /// Polyak rate of the target network. Valid: (0, 1]. Default 0.02.
    pub tau: f64,
    /// Held-out episodes for the recorded TD loss (at least one episode is). Valid: (0, 1).
    /// Default 0.1.
    pub validation_fraction: f64,
    /// Steps between loss-curve entries. Valid: >= 1. Default 1000.
    pub log_every: usize,
}

impl Validate for FqeConfig {
    fn check(&self, c: &mut Checker) {
        c.layers("hidden", &self.hidden);
        c.real("gamma", self.gamma, Real::ClosedOpen(0.0, 1.0));
        c.count("max_steps", self.max_steps, 1);
        c.real(
            "target_residual",
            self.target_residual,
            Real::Open(0.0, 1.0),
        );
        c.real("tau", self.tau, Real::OpenClosed(0.0, 1.0));
        c.optimiser(
            self.learning_rate,
            self.batch_size,
            self.validation_fraction,
        );
        c.count("log_every", self.log_every, 1);
    }
}

impl Default for FqeConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            gamma: 0.99,
            learning_rate: 3e-4,
            batch_size: 256,
            max_steps: 50_000,
            target_residual: 0.05,
            warm_start_steps: 2000,
            tau: 0.02,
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

impl FqeConfig {
    /// TD steps of the stopping rule: `ln(1 / target_residual) / (tau (1 - gamma))`, at most
    /// `max_steps`, at least 1.
    pub fn td_steps(&self) -> usize {
        self.td_steps_by_rule().clamp(1, self.max_steps.max(1))
    }

    /// TD steps the stopping rule asks for before the `max_steps` cap (at least 1).
    pub fn td_steps_by_rule(&self) -> usize {
        let per_step = self.tau.clamp(1e-9, 1.0) * (1.0 - self.gamma).max(1e-9);
        let s = (1.0 / self.target_residual.clamp(1e-12, 1.0)).ln() / per_step;
        // A float beyond usize saturates on the cast.
        (s.ceil() as usize).max(1)
    }

    /// `exp(-td_steps tau (1 - gamma))`: the fraction of the initial error the rule can leave.
    pub fn residual_bound(&self) -> f64 {
        (-(self.td_steps() as f64) * self.tau * (1.0 - self.gamma)).exp()
    }
}

/// The next actions `a'` of rows `idx` (n x a_dim), for the policy under evaluation.
pub type NextActions<'a> =
    dyn FnMut(&[usize], &mut Pcg64Mcg) -> Result<Vec<f32>, crate::nn::ShapeError> + 'a;

/// Discounted returns-to-go `G_t = r_t + gamma G_{t+1}` inside each episode (rows in order,
/// `episode` their episode ids); a terminated row or an episode's last row ends the sum
/// (a truncated tail is left out, so these are biased low there: the backups correct it).
pub fn discounted_returns(
    rewards: &[f32],
    terminated: &[bool],
    episode: &[usize],
    gamma: f64,
) -> Vec<f64> {
    let n = rewards.len();
    let mut g = vec![0.0f64; n];
    for i in (0..n).rev() {
        let last = i + 1 == n || episode[i + 1] != episode[i] || terminated[i];
        g[i] = rewards[i] as f64 + if last { 0.0 } else { gamma * g[i + 1] };
    }
    g
}

/// A fitted critic.
#[derive(Debug, Clone)]
pub struct Fqe<B: Backend> {
    /// Predicts Q / q_scale from `[x, a]`.
    pub net: Mlp<B>,
    /// Multiplies the net's output into return units.
    pub q_scale: f64,
    /// TD losses (scaled units) every `log_every` steps.
    pub curve: Vec<EpochLoss>,
    /// Mean estimate (return units) on the held-out rows at each curve entry.
    pub probe_means: Vec<f64>,
}

impl<B: Backend> Fqe<B> {
    /// The critic in return units for the planner, named `prefix`.
    pub fn to_dense(&self, prefix: &str) -> Result<DenseMlp, crate::nn::LayoutError> {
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

/// The rows of an FQE fit as the TD steps read them: inputs (x, a) and bootstrapped targets,
/// on the scale `q_scale`.
struct TdRows<'a, 'd> {
    data: &'a FqeData<'d>,
    in_dim: usize,
    gamma: f32,
    q_scale: f64,
}

impl TdRows<'_, '_> {
    /// The network inputs (x_i, a_j) of rows `idx` with their actions `acts`, one per row.
    fn inputs(&self, x: &[f32], idx: &[usize], acts: &[f32]) -> Vec<f32> {
        let (xd, ad) = (self.data.x_dim, self.data.a_dim);
        let mut out = Vec::with_capacity(idx.len() * self.in_dim);
        for (j, &i) in idx.iter().enumerate() {
            out.extend_from_slice(&x[i * xd..(i + 1) * xd]);
            out.extend_from_slice(&acts[j * ad..(j + 1) * ad]);
        }
        out
    }

    /// The TD targets r / scale + gamma Q_target(x', a') of rows `idx` (no bootstrap where
    /// the row terminated).
    fn targets<C: Backend>(
        &self,
        target: &Mlp<C>,
        idx: &[usize],
        a2: &[f32],
        device: &C::Device,
    ) -> Vec<f32> {
        let d = self.data;
        let x2 = tensor2::<C>(
            self.inputs(d.next_x, idx, a2),
            idx.len(),
            self.in_dim,
            device,
        );
        let q2 = to_vec(target.forward(x2));
        idx.iter()
            .zip(q2)
            .map(|(&i, q)| {
                let boot = if d.terminated[i] { 0.0 } else { self.gamma * q };
                (d.rewards[i] as f64 / self.q_scale) as f32 + boot
            })
            .collect()
    }

    /// The held-out TD error of `valid` against `target` on rows `val`, and its mean Q in
    /// reward units (NaN, NaN without held-out rows).
    fn validation<C: Backend>(
        &self,
        valid: &Mlp<C>,
        target: &Mlp<C>,
        val: &[usize],
        next_actions: &mut NextActions<'_>,
        rng: &mut Pcg64Mcg,
        device: &C::Device,
    ) -> Result<(f64, f64), crate::nn::ShapeError> {
        let d = self.data;
        let (mut acc, mut q_sum) = (0.0, 0.0);
        for c in val.chunks(4096) {
            let a2 = next_actions(c, rng)?;
            crate::nn::ShapeError::check("next actions", &a2, c.len(), d.a_dim)?;
            let y = self.targets(target, c, &a2, device);
            let acts = gather(d.actions, d.a_dim, c);
            let x = tensor2::<C>(self.inputs(d.x, c, &acts), c.len(), self.in_dim, device);
            let q = to_vec(valid.forward(x));
            q_sum += q.iter().map(|&v| v as f64).sum::<f64>();
            acc += q
                .iter()
                .zip(&y)
                .map(|(a, b)| ((a - b) as f64).powi(2))
                .sum::<f64>();
        }
        Ok(if val.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            (
                acc / val.len() as f64,
                q_sum / val.len() as f64 * self.q_scale,
            )
        })
    }
}

/// Runs FQE (see the module docs for the stopping rule). `next_actions` gives a' for a
/// batch of row indices; its [`crate::nn::ShapeError`] ends the fit.
pub fn fit_fqe<B: AutodiffBackend>(
    data: FqeData<'_>,
    cfg: &FqeConfig,
    seed: u64,
    device: &B::Device,
    next_actions: &mut NextActions<'_>,
    on_log: &mut dyn FnMut(&EpochLoss),
) -> Result<Fqe<B::InnerBackend>, crate::nn::ShapeError> {
    let _draws = crate::nn::seeded_fit::<B>(device, seed);
    crate::nn::flush_denormals_on_this_thread();
    let q_scale = q_scale_of(data.rewards, cfg.gamma);
    let in_dim = data.x_dim + data.a_dim;
    let mut net: Mlp<B> = MlpConfig {
        input: in_dim,
        hidden: cfg.hidden.clone(),
        output: 1,
    }
    .init(device);
    let (train, val) = split_rows(data.episode, cfg.validation_fraction, data.split_seed);
    let train: Vec<usize> = train.into_iter().filter(|&i| data.usable[i]).collect();
    let val: Vec<usize> = val.into_iter().filter(|&i| data.usable[i]).collect();
    let mut opt = AdamConfig::new().init::<B, Mlp<B>>();
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0xf9e);
    let (mut curve, mut probe_means) = (Vec::new(), Vec::new());
    if train.is_empty() {
        return Ok(Fqe {
            net: net.valid(),
            q_scale,
            curve,
            probe_means,
        });
    }
    let rows = TdRows {
        data: &data,
        in_dim,
        gamma: cfg.gamma as f32,
        q_scale,
    };
    let batch = |rng: &mut Pcg64Mcg| -> Vec<usize> {
        (0..cfg.batch_size.max(1))
            .map(|_| *train.choose(rng).unwrap_or(&train[0]))
            .collect()
    };
    // Monte-Carlo warm start: regress on the discounted returns-to-go.
    let mc = discounted_returns(data.rewards, data.terminated, data.episode, cfg.gamma);
    for _ in 0..cfg.warm_start_steps {
        let idx = batch(&mut rng);
        let y: Vec<f32> = idx.iter().map(|&i| (mc[i] / q_scale) as f32).collect();
        let acts = gather(data.actions, data.a_dim, &idx);
        let x = tensor2::<B>(rows.inputs(data.x, &idx, &acts), idx.len(), in_dim, device);
        let l = (net.forward(x) - tensor2::<B>(y, idx.len(), 1, device))
            .powf_scalar(2.0)
            .mean();
        let grads = GradientsParams::from_grads(l.backward(), &net);
        net = opt.step(cfg.learning_rate, net, grads);
    }
    let mut target = net.valid();
    let steps = cfg.td_steps();
    let log_every = cfg.log_every.max(1);
    let (mut sum, mut count) = (0.0, 0usize);
    for step in 0..steps {
        let idx = batch(&mut rng);
        let a2 = next_actions(&idx, &mut rng)?;
        crate::nn::ShapeError::check("next actions", &a2, idx.len(), data.a_dim)?;
        let y = rows.targets(&target, &idx, &a2, device);
        let acts = gather(data.actions, data.a_dim, &idx);
        let x = tensor2::<B>(rows.inputs(data.x, &idx, &acts), idx.len(), in_dim, device);
        let y = tensor2::<B>(y, idx.len(), 1, device);
        let l = (net.forward(x) - y).powf_scalar(2.0).mean();
        sum += to_vec(l.clone())[0] as f64;
        count += 1;
        let grads = GradientsParams::from_grads(l.backward(), &net);
        net = opt.step(cfg.learning_rate, net, grads);
        target = target.polyak(&net.valid(), cfg.tau);
        if (step + 1) % log_every == 0 || step + 1 == steps {
            let (validation, probe) =
                rows.validation(&net.valid(), &target, &val, next_actions, &mut rng, device)?;
            let e = EpochLoss {
                epoch: step + 1,
                train: sum / count.max(1) as f64,
                validation,
            };
            on_log(&e);
            curve.push(e);
            probe_means.push(probe);
            (sum, count) = (0.0, 0);
        }
    }
    Ok(Fqe {
        net: net.valid(),
        q_scale,
        curve,
        probe_means,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::TrainBackend;

    /// x, x', rewards, terminated, episode of each row.
    type Rows = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<bool>, Vec<usize>);

    /// Rows of `episodes` episodes of `t_len` steps, reward 1 per step, the last step
    /// terminated or (with `truncate`) a timeout that bootstraps; `x` from `state`.
    fn chain(
        episodes: usize,
        t_len: usize,
        truncate: bool,
        state: impl Fn(usize, usize) -> f32,
    ) -> Rows {
        let (mut x, mut nx, mut r, mut term, mut ep) = (vec![], vec![], vec![], vec![], vec![]);
        for e in 0..episodes {
            for t in 0..t_len {
                x.push(state(e, t));
                nx.push(state(e, t + 1));
                r.push(1.0f32);
                term.push(!truncate && t + 1 == t_len);
                ep.push(e);
            }
        }
        (x, nx, r, term, ep)
    }

    fn fit(rows: &Rows, cfg: &FqeConfig) -> DenseMlp {
        let (x, nx, r, term, ep) = rows;
        let n = x.len();
        let (acts, usable) = (vec![0.0f32; n], vec![true; n]);
        let data = FqeData {
            x,
            next_x: nx,
            actions: &acts,
            rewards: r,
            terminated: term,
            usable: &usable,
            episode: ep,
            split_seed: 0,
            x_dim: 1,
            a_dim: 1,
        };
        let f = fit_fqe::<TrainBackend>(
            data,
            cfg,
            0,
            &Default::default(),
            &mut |idx, _| Ok(vec![0.0; idx.len()]),
            &mut |_| {},
        )
        .expect("shapes");
        assert_eq!(f.probe_means.len(), f.curve.len());
        f.to_dense("q").expect("dense")
    }

    fn q_at(q: &DenseMlp, x: f32) -> f64 {
        q.forward(&crate::nn::Rows::one(vec![x, 0.0]))
            .expect("shape")
            .as_slice()[0] as f64
    }

    #[test]
    fn fqe_recovers_the_discounted_return_of_a_chain() {
        // A 1-D chain: x = position 0..10 / 10, reward 1 per step, terminated at the end.
        // Q(x_t) = sum_{k < T - t} gamma^k.
        let t_len = 10;
        let rows = chain(40, t_len, false, |_, t| t as f32 / t_len as f32);
        let cfg = FqeConfig {
            hidden: vec![64, 64],
            gamma: 0.9,
            learning_rate: 1e-3,
            batch_size: 64,
            ..Default::default()
        };
        let q = fit(&rows, &cfg);
        for t in [0usize, 5, 9] {
            let want: f64 = (0..t_len - t).map(|k| 0.9f64.powi(k as i32)).sum();
            let got = q_at(&q, t as f32 / t_len as f32);
            assert!(
                (got - want).abs() < 0.1 * want + 0.1,
                "Q(t={t}) = {got}, want {want}"
            );
        }
    }

    /// Regression: at gamma = 0.99 the old rule (20,000 steps at tau = 0.005, from random
    /// weights) left a third of the value of a task that never terminates. Episodes of 50
    /// steps end in timeouts (which bootstrap), the state carries no information, so
    /// Q = 1 / (1 - gamma) = 100 everywhere, and the truncated Monte-Carlo returns (at most
    /// 39.5) are far below it: only the backups can close the gap.
    #[test]
    fn fqe_reaches_its_fixed_point_at_gamma_0_99_through_timeouts() {
        let rows = chain(20, 50, true, |e, t| ((e * 31 + t * 17) % 50) as f32 / 50.0);
        assert_eq!(FqeConfig::default().td_steps(), 14_979);
        assert!((FqeConfig::default().residual_bound() - 0.05).abs() < 1e-3);
        let cfg = FqeConfig {
            hidden: vec![32, 32],
            batch_size: 64,
            learning_rate: 1e-3,
            ..Default::default()
        };
        let q = fit(&rows, &cfg);
        for x in [0.1f32, 0.5, 0.9] {
            let got = q_at(&q, x);
            assert!((got - 100.0).abs() < 10.0, "Q({x}) = {got}, want 100");
        }
        let old = FqeConfig {
            max_steps: 20_000,
            target_residual: 1e-9,
            warm_start_steps: 0,
            tau: 0.005,
            ..cfg
        };
        assert_eq!(old.td_steps(), 20_000);
        let got = q_at(&fit(&rows, &old), 0.5);
        assert!(got < 75.0, "the old rule stops short: Q = {got}");
    }

    #[test]
    fn returns_to_go_stop_at_terminations_and_episode_ends() {
        let g = discounted_returns(
            &[1.0, 1.0, 1.0, 2.0, 2.0],
            &[false, true, false, false, false],
            &[0, 0, 0, 1, 1],
            0.5,
        );
        assert_eq!(g, vec![1.5, 1.0, 1.0, 3.0, 2.0]);
    }
}
