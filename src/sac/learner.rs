//! One SAC gradient step: temperature, critics, actor, then the target critics (SB3's order).
//!
//! The gradients are the hand-written ones of [`super::backprop`] (burn's autodiff serialises
//! two threads on its graph locks), applied by burn's Adam. The step runs its independent parts
//! two at a time on the learner's own pool (rayon): a ~ pi(s) beside a' ~ pi(s'), the two target
//! critics, critic 1's step beside critic 2's (their losses share no parameters), the actor's
//! gradient over one half of the rows beside the other half, and the actor's Adam step beside
//! the Polyak update. The halves are fixed by the batch, not by the threads: a seed gives one
//! run on one thread or two.

use burn::module::AutodiffModule;
use burn::optim::adaptor::OptimizerAdaptor;
use burn::optim::{Adam, AdamConfig, GradientsParams, Optimizer};
use burn::prelude::{Backend, Tensor};
use burn::tensor::backend::AutodiffBackend;
use std::sync::Arc;

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use super::SacConfig;
use super::backprop::{ActorTape, register_scalar, stack_backward, stack_forward};
use super::networks::{ActorNet, Critics, Temperature};
use crate::nn::{Mlp, tensor2, to_vec};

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
    /// Optimiser of the first critic.
    pub q1_opt: OptimizerAdaptor<Adam, Mlp<B>, B>,
    /// Optimiser of the second critic.
    pub q2_opt: OptimizerAdaptor<Adam, Mlp<B>, B>,
    /// Temperature optimiser.
    pub alpha_opt: OptimizerAdaptor<Adam, Temperature<B>, B>,
    /// Noise generator of the reparameterised samples.
    pub rng: Pcg64Mcg,
    /// The threads of a gradient step: a step runs inside this pool, so that its parallel
    /// parts hand work to one waiting thread instead of waking the pool from outside.
    pool: Arc<rayon::ThreadPool>,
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
        let draws = crate::nn::seeded_fit::<B>(device, cfg.seed);
        let actor = ActorNet::new(obs_dim, &cfg.hidden, act_dim, device);
        let critics = Critics::new(obs_dim, &cfg.hidden, act_dim, device);
        // burn draws a parameter's initial values at its first use: use them all now, while
        // the generator holds this seed.
        let target = critics.valid();
        let _ = actor.valid();
        drop(draws);
        let adam = AdamConfig::new();
        Self {
            actor,
            critics,
            target,
            temperature: Temperature::new(cfg.initial_alpha, device),
            actor_opt: adam.init(),
            q1_opt: adam.init(),
            q2_opt: adam.init(),
            alpha_opt: adam.init(),
            rng: Pcg64Mcg::seed_from_u64(cfg.seed ^ 0xace),
            pool: Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(cfg.learner_threads.clamp(1, 2))
                    .thread_name(|i| format!("sac-learner-{i}"))
                    .start_handler(|_| crate::nn::flush_denormals_on_this_thread())
                    .build()
                    .expect("a thread pool of one or two threads starts"),
            ),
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
        let pool = Arc::clone(&self.pool);
        pool.install(|| self.step_in_pool(b))
    }

    fn step_in_pool(&mut self, b: &Batch) -> UpdateStats {
        let (n, d, a) = (b.n, self.obs_dim, self.act_dim);
        let dev = self.device.clone();
        let (range, lr) = (self.cfg.log_std_range, self.cfg.learning_rate);
        let (gamma, tau, target_entropy) = (self.cfg.gamma, self.cfg.tau, self.target_entropy);
        // Noise in the order of the sequential step: a ~ pi(s) first, then a' ~ pi(s').
        let eps = self.noise(n);
        let eps2 = self.noise(n);
        // The TD target and the actor's loss use the temperature from before this step's
        // update (as SB3 does).
        let alpha = self.alpha();
        let t = |v: &Vec<f32>, c: usize| tensor2::<B::InnerBackend>(v.clone(), n, c, &dev);
        let Self {
            actor: actor_ad,
            critics: critics_ad,
            target,
            temperature,
            actor_opt,
            q1_opt,
            q2_opt,
            alpha_opt,
            ..
        } = self;
        let actor = actor_ad.valid();
        let obs = t(&b.obs, d);

        // a ~ pi(s), taped for the actor's backward, beside a' ~ pi(s').
        let ((pi, logp, tape), (next_obs, next_a, next_logp)) = rayon::join(
            || actor.sample_taped(obs.clone(), t(&eps, a), range),
            || {
                let next_obs = t(&b.next_obs, d);
                let (next_a, next_logp) = actor.sample(next_obs.clone(), t(&eps2, a), range);
                (next_obs, next_a, next_logp)
            },
        );

        // The critics' target r + gamma (1 - terminated) (min target Q(s', a') - alpha
        // log pi(a'|s')).
        let next_x = Tensor::cat(vec![next_obs, next_a], 1);
        let (t1, t2) = rayon::join(
            || target.q1.forward(next_x.clone()),
            || target.q2.forward(next_x.clone()),
        );
        let soft_q = t1.min_pair(t2) - next_logp.mul_scalar(alpha);
        let not_done = t(&b.terminated, 1).neg().add_scalar(1.0);
        let y = t(&b.rewards, 1) + not_done.mul(soft_q).mul_scalar(gamma);

        // The temperature: loss -log alpha (mean log pi + target entropy).
        let mean_logp = to_vec(logp.clone().mean())[0] as f64;
        let mut grads = GradientsParams::new();
        let id = temperature.log_alpha.id;
        register_scalar::<B::InnerBackend>(&mut grads, id, -(mean_logp + target_entropy), &dev);
        *temperature = alpha_opt.step(lr, temperature.clone(), grads);

        // Each critic towards y: loss 0.5 mean (Q_i - y)^2 (the two halves of SB3's 0.5 (mse_1 +
        // mse_2)), gradient (Q_i - y)/n at the output.
        let x = Tensor::cat(vec![obs.clone(), t(&b.actions, a)], 1);
        let critic_step = |q: &Mlp<B>, opt: &mut OptimizerAdaptor<Adam, Mlp<B>, B>| {
            let qi = q.valid();
            let (out, tape) = stack_forward(qi.layers(), x.clone(), false);
            let diff = out - y.clone();
            let value = 0.5 * to_vec(diff.clone().powf_scalar(2.0).mean())[0] as f64;
            let mut grads = GradientsParams::new();
            let g = diff.mul_scalar(1.0 / n as f64);
            stack_backward(qi.layers(), &tape, g, Some(&mut grads), false);
            (opt.step(lr, q.clone(), grads), value)
        };
        let ((q1, loss1), (q2, loss2)) = rayon::join(
            || critic_step(&critics_ad.q1, q1_opt),
            || critic_step(&critics_ad.q2, q2_opt),
        );
        *critics_ad = Critics { q1, q2 };

        // The actor's loss through the updated critics (SB3's order).
        let critics = critics_ad.valid();
        let (grads, min_q_sum) =
            actor_gradients(&actor, &critics, &obs, &pi, &tape, alpha, range, &dev);
        let logp_sum = to_vec(logp.sum())[0] as f64;
        let actor_loss = (alpha * logp_sum - min_q_sum) / n as f64;

        // The actor's step beside the Polyak update of the targets.
        let (new_actor, new_target) = rayon::join(
            || actor_opt.step(lr, actor_ad.clone(), grads),
            || target.clone().polyak(&critics, tau),
        );
        *actor_ad = new_actor;
        *target = new_target;
        UpdateStats {
            critic_loss: loss1 + loss2,
            actor_loss,
            alpha: self.alpha(),
            log_prob: mean_logp,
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

/// The gradient of the actor's loss mean(alpha log pi(a|s) - min Q(s, a)) through `critics`,
/// one half of the rows per thread: each critic's dQ/da, the one min Q picks per row
/// (min_pair's choice: Q2 where Q2 < Q1, else Q1), then the actor's backward with
/// d loss/da = -(dmin Q/da)/n. The halves' weight gradients add up. Also the sum of min Q.
#[allow(clippy::too_many_arguments)]
fn actor_gradients<C: Backend>(
    actor: &ActorNet<C>,
    critics: &Critics<C>,
    obs: &Tensor<C, 2>,
    pi: &Tensor<C, 2>,
    tape: &ActorTape<C>,
    alpha: f64,
    range: (f64, f64),
    dev: &C::Device,
) -> (GradientsParams, f64) {
    let [n, d] = obs.dims();
    let a = pi.dims()[1];
    let mid = n / 2;
    let actor_half = |lo: usize, hi: usize| {
        let m = hi - lo;
        let sa = Tensor::cat(
            vec![
                obs.clone().slice([lo..hi, 0..d]),
                pi.clone().slice([lo..hi, 0..a]),
            ],
            1,
        );
        let q_and_grad = |q: &Mlp<C>| {
            let (out, tape) = stack_forward(q.layers(), sa.clone(), false);
            let ones = Tensor::<C, 2>::ones([m, 1], dev);
            let dx = stack_backward(q.layers(), &tape, ones, None, true)
                .expect("the input gradient was asked for");
            (out, dx.slice([0..m, d..d + a]))
        };
        let (pq1, g1) = q_and_grad(&critics.q1);
        let (pq2, g2) = q_and_grad(&critics.q2);
        let q2_lower = pq2.clone().lower(pq1.clone());
        let dmin = g1.mask_where(q2_lower.expand([m, a]), g2);
        let min_q_sum = to_vec(pq1.min_pair(pq2).sum())[0] as f64;
        let mut grads = GradientsParams::new();
        let d_pi = dmin.mul_scalar(-1.0 / n as f64);
        actor.backward(tape.rows(lo, hi), d_pi, alpha / n as f64, range, &mut grads);
        (grads, min_q_sum)
    };
    if mid == 0 {
        actor_half(0, n)
    } else {
        let ((mut grads, min_q0), (grads1, min_q1)) =
            rayon::join(|| actor_half(0, mid), || actor_half(mid, n));
        actor.sum_gradients(&mut grads, grads1);
        (grads, min_q0 + min_q1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::TrainBackend;
    use burn::module::Module;

    type B = TrainBackend;

    fn config() -> SacConfig {
        SacConfig {
            hidden: vec![16, 16],
            learning_rate: 1e-3,
            // Narrow enough that some log-stds are clipped and some are not.
            log_std_range: (-0.05, 0.05),
            seed: 3,
            ..SacConfig::default()
        }
    }

    fn batch(n: usize, d: usize, a: usize, seed: u64) -> Batch {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut draw = |k: usize| -> Vec<f32> {
            (0..k)
                .map(|_| StandardNormal.sample(&mut rng))
                .collect::<Vec<f32>>()
        };
        let actions = draw(n * a).iter().map(|x| x.tanh()).collect();
        Batch {
            n,
            obs: draw(n * d),
            actions,
            rewards: draw(n),
            next_obs: draw(n * d),
            terminated: (0..n).map(|i| (i % 3 == 0) as u8 as f32).collect(),
        }
    }

    /// The update as burn's autodiff computes it, one part after the other (the step before the
    /// hand-written gradients).
    fn reference_update(l: &mut SacLearner<B>, b: &Batch) -> UpdateStats {
        let (n, d, a) = (b.n, l.obs_dim, l.act_dim);
        let dev = l.device;
        let (range, lr) = (l.cfg.log_std_range, l.cfg.learning_rate);
        let eps = tensor2::<B>(l.noise(n), n, a, &dev);
        let eps2 = l.noise(n);
        let obs = tensor2::<B>(b.obs.clone(), n, d, &dev);
        let (pi, logp) = l.actor.sample(obs.clone(), eps, range);
        let alpha = l.alpha();
        let mean_logp = logp.clone().detach().mean();
        let alpha_loss = l
            .temperature
            .log_alpha
            .val()
            .mul(mean_logp.clone().add_scalar(l.target_entropy))
            .neg();
        let grads = GradientsParams::from_grads(alpha_loss.backward(), &l.temperature);
        l.temperature = l.alpha_opt.step(lr, l.temperature.clone(), grads);

        let inner = |v: &Vec<f32>, c: usize| {
            tensor2::<<B as AutodiffBackend>::InnerBackend>(v.clone(), n, c, &dev)
        };
        let next_obs = inner(&b.next_obs, d);
        let (next_a, next_logp) = l
            .actor
            .valid()
            .sample(next_obs.clone(), inner(&eps2, a), range);
        let (t1, t2) = l.target.forward(next_obs, next_a);
        let soft_q = t1.min_pair(t2) - next_logp.mul_scalar(alpha);
        let not_done = inner(&b.terminated, 1).neg().add_scalar(1.0);
        let y = inner(&b.rewards, 1) + not_done.mul(soft_q).mul_scalar(l.cfg.gamma);
        let y = Tensor::<B, 2>::from_inner(y);
        let act = tensor2::<B>(b.actions.clone(), n, a, &dev);
        let (q1, q2) = l.critics.forward(obs.clone(), act);
        let critic_loss = ((q1 - y.clone()).powf_scalar(2.0).mean()
            + (q2 - y).powf_scalar(2.0).mean())
        .mul_scalar(0.5);
        let critic_value = to_vec(critic_loss.clone().inner())[0] as f64;
        let mut grads = critic_loss.backward();
        let g1 = GradientsParams::from_module(&mut grads, &l.critics.q1);
        let g2 = GradientsParams::from_module(&mut grads, &l.critics.q2);
        l.critics = Critics {
            q1: l.q1_opt.step(lr, l.critics.q1.clone(), g1),
            q2: l.q2_opt.step(lr, l.critics.q2.clone(), g2),
        };

        let (pq1, pq2) = l.critics.clone().no_grad().forward(obs, pi);
        let actor_loss = (logp.mul_scalar(alpha) - pq1.min_pair(pq2)).mean();
        let actor_value = to_vec(actor_loss.clone().inner())[0] as f64;
        let mut grads = actor_loss.backward();
        let grads = GradientsParams::from_module(&mut grads, &l.actor);
        l.actor = l.actor_opt.step(lr, l.actor.clone(), grads);
        l.target = l.target.clone().polyak(&l.critics.valid(), l.cfg.tau);
        UpdateStats {
            critic_loss: critic_value,
            actor_loss: actor_value,
            alpha: l.alpha(),
            log_prob: to_vec(mean_logp.inner())[0] as f64,
        }
    }

    struct Flat(Vec<f32>);

    impl<BB: burn::prelude::Backend> burn::module::ModuleVisitor<BB> for Flat {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<BB, D>>) {
            self.0.extend(to_vec(p.val()));
        }
    }

    fn params<BB: burn::prelude::Backend, M: Module<BB>>(m: &M) -> Vec<f32> {
        let mut f = Flat(Vec::new());
        m.visit(&mut f);
        f.0
    }

    fn max_diff(x: &[f32], y: &[f32]) -> f32 {
        assert_eq!(x.len(), y.len());
        x.iter()
            .zip(y)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn hand_written_gradients_step_like_burns_autodiff() {
        let (d, a) = (5, 2);
        let dev = Default::default();
        for threads in [1, 2] {
            let cfg = SacConfig {
                learner_threads: threads,
                ..config()
            };
            let mut ours = SacLearner::<B>::new(&cfg, d, a, &dev);
            let mut reference = SacLearner::<B>::new(&cfg, d, a, &dev);
            assert_eq!(params(&ours.actor), params(&reference.actor), "same start");
            // An odd batch (halves of the actor's rows differ in size), then a single row
            // (no halves).
            for (step, rows) in [9, 9, 1, 9].into_iter().enumerate() {
                let b = batch(rows, d, a, step as u64);
                let s = ours.update(&b);
                let r = reference_update(&mut reference, &b);
                for (name, x, y) in [
                    ("critic loss", s.critic_loss, r.critic_loss),
                    ("actor loss", s.actor_loss, r.actor_loss),
                    ("alpha", s.alpha, r.alpha),
                    ("log prob", s.log_prob, r.log_prob),
                ] {
                    assert!(
                        (x - y).abs() <= 1e-4 * (1.0 + y.abs()),
                        "step {step}, {threads} threads: {name} {x} vs {y}"
                    );
                }
                // Adam moves each weight by up to the learning rate (1e-3) a step: a wrong
                // gradient shows far above float noise.
                for (name, x, y) in [
                    ("actor", params(&ours.actor), params(&reference.actor)),
                    ("critics", params(&ours.critics), params(&reference.critics)),
                    ("target", params(&ours.target), params(&reference.target)),
                ] {
                    let m = max_diff(&x, &y);
                    assert!(
                        m < 2e-5,
                        "step {step}, {threads} threads: {name} differ by {m}"
                    );
                }
            }
        }
    }
}
