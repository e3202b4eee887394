//! SAC's networks as burn modules: the tanh-squashed Gaussian actor (layout of
//! `policy::SacActor`) and the twin Q critics.

use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::{Backend, Tensor};
use burn::tensor::activation::{relu, softplus};

use crate::nn::mlp::{linear_export, linear_import};
use crate::nn::{Mlp, MlpConfig, NamedTensor};
use crate::policy::{Dense, SacActor};

/// The actor: ReLU trunk, then mean and log-std heads.
#[derive(Module, Debug)]
pub struct ActorNet<B: Backend> {
    pub(super) hidden: Vec<Linear<B>>,
    pub(super) mean: Linear<B>,
    pub(super) log_std: Linear<B>,
}

/// ln(2 pi) / 2.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

impl<B: Backend> ActorNet<B> {
    /// An actor of the given sizes with burn's default initialisation.
    pub fn new(obs_dim: usize, hidden: &[usize], act_dim: usize, device: &B::Device) -> Self {
        let mut dims = vec![obs_dim];
        dims.extend(hidden);
        let trunk = *dims.last().unwrap_or(&obs_dim);
        Self {
            hidden: dims
                .windows(2)
                .map(|w| LinearConfig::new(w[0], w[1]).init(device))
                .collect(),
            mean: LinearConfig::new(trunk, act_dim).init(device),
            log_std: LinearConfig::new(trunk, act_dim).init(device),
        }
    }

    /// Mean and clipped log-std of the pre-squash Gaussian.
    pub fn distribution(
        &self,
        obs: Tensor<B, 2>,
        log_std_range: (f64, f64),
    ) -> (Tensor<B, 2>, Tensor<B, 2>) {
        let mut h = obs;
        for l in &self.hidden {
            h = relu(l.forward(h));
        }
        let mu = self.mean.forward(h.clone());
        let ls = self
            .log_std
            .forward(h)
            .clamp(log_std_range.0, log_std_range.1);
        (mu, ls)
    }

    /// A reparameterised sample `tanh(mu + std * eps)` and its log-probability (summed over
    /// action components), given standard normal noise `eps`.
    pub fn sample(
        &self,
        obs: Tensor<B, 2>,
        eps: Tensor<B, 2>,
        log_std_range: (f64, f64),
    ) -> (Tensor<B, 2>, Tensor<B, 2>) {
        let (mu, ls) = self.distribution(obs, log_std_range);
        let (pi, logp, _) = squashed_gaussian(mu, ls, eps);
        (pi, logp)
    }

    /// `tanh(mu)`.
    pub fn deterministic(&self, obs: Tensor<B, 2>, log_std_range: (f64, f64)) -> Tensor<B, 2> {
        self.distribution(obs, log_std_range).0.tanh()
    }

    /// The weights as a [`SacActor`] (plain f32, the shared safetensors layout).
    pub fn to_sac_actor(&self, log_std_range: (f64, f64)) -> SacActor {
        let dense = |l: &Linear<B>, name: &str| {
            let t = linear_export(l, name);
            Dense {
                out: t[0].shape[0],
                inp: t[0].shape[1],
                weight: t[0].data.clone(),
                bias: t[1].data.clone(),
            }
        };
        SacActor {
            hidden: self
                .hidden
                .iter()
                .enumerate()
                .map(|(i, l)| dense(l, &format!("hidden.{i}")))
                .collect(),
            mean: dense(&self.mean, "mean"),
            log_std: dense(&self.log_std, "log_std"),
            log_std_min: log_std_range.0 as f32,
            log_std_max: log_std_range.1 as f32,
            metadata: Default::default(),
        }
    }

    /// An actor with the weights of `actor` (same sizes).
    pub fn from_sac_actor(
        self,
        actor: &SacActor,
        device: &B::Device,
    ) -> Result<Self, crate::nn::LayoutError> {
        let tensors = actor.to_named();
        Ok(Self {
            hidden: self
                .hidden
                .into_iter()
                .enumerate()
                .map(|(i, l)| linear_import(l, &format!("hidden.{i}"), &tensors, device))
                .collect::<Result<_, _>>()?,
            mean: linear_import(self.mean, "mean", &tensors, device)?,
            log_std: linear_import(self.log_std, "log_std", &tensors, device)?,
        })
    }
}

/// `tanh(u)` with `u = mu + std * eps`, its log-probability summed over action components,
/// and `std = exp(ls)`.
pub(super) fn squashed_gaussian<B: Backend>(
    mu: Tensor<B, 2>,
    ls: Tensor<B, 2>,
    eps: Tensor<B, 2>,
) -> (Tensor<B, 2>, Tensor<B, 2>, Tensor<B, 2>) {
    let std = ls.clone().exp();
    let u = mu + std.clone() * eps.clone();
    // log N(u; mu, std) = -eps^2/2 - log std - ln(2 pi)/2; tanh's Jacobian in the stable
    // form log(1 - tanh(u)^2) = 2 (ln 2 - u - softplus(-2u)).
    let gauss = eps.powf_scalar(2.0).mul_scalar(-0.5) - ls - HALF_LN_2PI;
    let jac = (u.clone().neg() - softplus(u.clone().mul_scalar(-2.0), 1.0)
        + std::f64::consts::LN_2)
        .mul_scalar(2.0);
    let logp = (gauss - jac).sum_dim(1);
    (u.tanh(), logp, std)
}

/// The twin critics Q1, Q2 on (observation, action).
#[derive(Module, Debug)]
pub struct Critics<B: Backend> {
    /// First critic.
    pub q1: Mlp<B>,
    /// Second critic.
    pub q2: Mlp<B>,
}

impl<B: Backend> Critics<B> {
    /// Two critics of the given sizes.
    pub fn new(obs_dim: usize, hidden: &[usize], act_dim: usize, device: &B::Device) -> Self {
        let cfg = MlpConfig {
            input: obs_dim + act_dim,
            hidden: hidden.to_vec(),
            output: 1,
        };
        Self {
            q1: cfg.init(device),
            q2: cfg.init(device),
        }
    }

    /// (Q1, Q2) of a batch.
    pub fn forward(&self, obs: Tensor<B, 2>, act: Tensor<B, 2>) -> (Tensor<B, 2>, Tensor<B, 2>) {
        let x = Tensor::cat(vec![obs, act], 1);
        (self.q1.forward(x.clone()), self.q2.forward(x))
    }

    /// Polyak averaging: `self <- (1 - tau) self + tau source`.
    pub fn polyak(self, source: &Critics<B>, tau: f64) -> Self {
        Self {
            q1: self.q1.polyak(&source.q1, tau),
            q2: self.q2.polyak(&source.q2, tau),
        }
    }

    /// Named tensors `q1.i.*`, `q2.i.*`.
    pub fn export(&self) -> Vec<NamedTensor> {
        let mut v = self.q1.export("q1");
        v.extend(self.q2.export("q2"));
        v
    }
}

/// The entropy temperature, as `log alpha`.
#[derive(Module, Debug)]
pub struct Temperature<B: Backend> {
    /// `log alpha`, one element.
    pub log_alpha: Param<Tensor<B, 1>>,
}

impl<B: Backend> Temperature<B> {
    /// `alpha = init`.
    pub fn new(init: f64, device: &B::Device) -> Self {
        Self {
            log_alpha: Param::from_tensor(Tensor::from_floats([init.ln() as f32], device)),
        }
    }
}
