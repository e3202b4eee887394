//! One SAC gradient step: temperature, critics, actor, then the target critics (SB3's order).

use burn::module::{AutodiffModule, Module};
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, AdamConfig, GradientsParams, Optimizer};
use burn::prelude::Tensor;
use burn::tensor::backend::AutodiffBackend;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use super::SacConfig;
use super::networks::{ActorNet, Critics, Temperature};
use crate::nn::{tensor2, to_vec};

/// A mini-batch, row-major.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// Rows.
    pub n: usize,
    /// s.
    pub obs: Vec<f32>,
    /// a.
    pub actions: Vec<f32>,
    /// r.
    pub rewards: Vec<f32>,
    /// s'.
    pub next_obs: Vec<f32>,
    /// 1 where the transition terminated (no bootstrap), else 0.
    pub terminated: Vec<f32>,
}

/// Losses and temperature of one update.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct UpdateStats {
    /// Critic loss (mean of the two critics' halved MSE).
    pub critic_loss: f64,
    /// Actor loss.
    pub actor_loss: f64,
    /// Temperature after the update.
    pub alpha: f64,
    /// Mean log-probability of the sampled actions.
    pub log_prob: f64,
}

/// The networks, their optimisers and the sampling noise of SAC.
pub struct SacLearner<B: AutodiffBackend> {
    /// The actor.
    pub actor: ActorNet<B>,
    /// The twin critics.
    pub critics: Critics<B>,
    /// Their Polyak-averaged targets (no gradients).
    pub target: Critics<B::InnerBackend>,
    /// log alpha.
    pub temperature: Temperature<B>,
    /// Actor optimiser.
    pub actor_opt: OptimizerAdaptor<Adam, ActorNet<B>, B>,
    /// Critic optimiser.
    pub critic_opt: OptimizerAdaptor<Adam, Critics<B>, B>,
    /// Temperature optimiser.
    pub alpha_opt: OptimizerAdaptor<Adam, Temperature<B>, B>,
    /// Noise generator of the reparameterised samples.
    pub rng: Pcg64Mcg,
    cfg: SacConfig,
    obs_dim: usize,
    act_dim: usize,
    target_entropy: f64,
    device: B::Device,
}

impl<B: AutodiffBackend> SacLearner<B> {
    /// Fresh networks for the given sizes. burn draws the initial weights from the backend's
    /// generator, seeded here with `cfg.seed`.
    pub fn new(cfg: &SacConfig, obs_dim: usize, act_dim: usize, device: &B::Device) -> Self {
        B::seed(device, cfg.seed);
        let actor = ActorNet::new(obs_dim, &cfg.hidden, act_dim, device);
        let critics = Critics::new(obs_dim, &cfg.hidden, act_dim, device);
        let target = critics.valid();
        let adam = AdamConfig::new();
        Self {
            actor,
            critics,
            target,
            temperature: Temperature::new(cfg.initial_alpha, device),
            actor_opt: adam.init(),
            critic_opt: adam.init(),
            alpha_opt: adam.init(),
            rng: Pcg64Mcg::seed_from_u64(cfg.seed ^ 0xace),
            cfg: cfg.clone(),
            obs_dim,
            act_dim,
            target_entropy: cfg.target_entropy.unwrap_or(-(act_dim as f64)),
            device: device.clone(),
        }
    }

    /// The device.
    pub fn device(&self) -> &B::Device {
        &self.device
    }

    /// The actor's log-std clip range.
    pub fn log_std_range(&self) -> (f64, f64) {
        self.cfg.log_std_range
    }

    /// The current temperature.
    pub fn alpha(&self) -> f64 {
        (to_vec(self.temperature.log_alpha.val().inner())[0] as f64).exp()
    }

    fn noise(&mut self, n: usize) -> Vec<f32> {
        (0..n * self.act_dim)
            .map(|_| StandardNormal.sample(&mut self.rng))
            .collect()
    }

    /// One gradient step on `b`.
    pub fn update(&mut self, b: &Batch) -> UpdateStats {
        let (n, d, a) = (b.n, self.obs_dim, self.act_dim);
        let dev = self.device.clone();
        let range = self.cfg.log_std_range;
        let lr = self.cfg.learning_rate;
        let obs = tensor2::<B>(b.obs.clone(), n, d, &dev);
        let act = tensor2::<B>(b.actions.clone(), n, a, &dev);

        // Actions of the current policy (kept for the actor loss) and the temperature step.
        let eps = tensor2::<B>(self.noise(n), n, a, &dev);
        let (pi, logp) = self.actor.sample(obs.clone(), eps, range);
        let alpha = self.alpha();
        let mean_logp = logp.clone().detach().mean();
        let alpha_loss = self
            .temperature
            .log_alpha
            .val()
            .mul(mean_logp.clone().add_scalar(self.target_entropy))
            .neg();
        let grads = GradientsParams::from_grads(alpha_loss.backward(), &self.temperature);
        self.temperature = self.alpha_opt.step(lr, self.temperature.clone(), grads);

        // Critics towards r + gamma (1 - terminated) (min target Q(s', a') - alpha log pi(a'|s')).
        let inner = |v: &Vec<f32>, c: usize| tensor2::<B::InnerBackend>(v.clone(), n, c, &dev);
        let next_obs = inner(&b.next_obs, d);
        let eps2 = tensor2::<B::InnerBackend>(self.noise(n), n, a, &dev);
        let (next_a, next_logp) = self.actor.valid().sample(next_obs.clone(), eps2, range);
        let (t1, t2) = self.target.forward(next_obs, next_a);
        let soft_q = t1.min_pair(t2) - next_logp.mul_scalar(alpha);
        let not_done = inner(&b.terminated, 1).neg().add_scalar(1.0);
        let y = inner(&b.rewards, 1) + not_done.mul(soft_q).mul_scalar(self.cfg.gamma);
        let y = Tensor::<B, 2>::from_inner(y);
        let (q1, q2) = self.critics.forward(obs.clone(), act);
        let critic_loss = ((q1 - y.clone()).powf_scalar(2.0).mean()
            + (q2 - y).powf_scalar(2.0).mean())
        .mul_scalar(0.5);
        let critic_value = to_vec(critic_loss.clone().inner())[0] as f64;
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critics);
        self.critics = self.critic_opt.step(lr, self.critics.clone(), grads);

        // Actor: alpha log pi(a|s) - min Q(s, a), a ~ pi, through the updated critics.
        // The critics are constants here: untracked parameters spare the backward pass their
        // weight gradients (the actor's optimiser would drop them anyway).
        let (pq1, pq2) = self.critics.clone().no_grad().forward(obs, pi);
        let actor_loss = (logp.mul_scalar(alpha) - pq1.min_pair(pq2)).mean();
        let actor_value = to_vec(actor_loss.clone().inner())[0] as f64;
        let mut grads = actor_loss.backward();
        let grads = GradientsParams::from_module(&mut grads, &self.actor);
        self.actor = self.actor_opt.step(lr, self.actor.clone(), grads);

        self.target = self
            .target
            .clone()
            .polyak(&self.critics.valid(), self.cfg.tau);
        UpdateStats {
            critic_loss: critic_value,
            actor_loss: actor_value,
            alpha: self.alpha(),
            log_prob: to_vec(mean_logp.inner())[0] as f64,
        }
    }

    /// Deterministic actions `tanh(mu(obs))` for a batch of observations.
    pub fn act_deterministic(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let o = tensor2::<B::InnerBackend>(obs.to_vec(), n, self.obs_dim, &self.device);
        to_vec(self.actor.valid().deterministic(o, self.cfg.log_std_range))
    }

    /// Sampled actions for a batch of observations (exploration).
    pub fn act_sample(&mut self, obs: &[f32], n: usize) -> Vec<f32> {
        let o = tensor2::<B::InnerBackend>(obs.to_vec(), n, self.obs_dim, &self.device);
        let eps = tensor2::<B::InnerBackend>(self.noise(n), n, self.act_dim, &self.device);
        to_vec(self.actor.valid().sample(o, eps, self.cfg.log_std_range).0)
    }
}
