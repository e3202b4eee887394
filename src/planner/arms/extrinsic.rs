//! Extrinsic policies as arms. They act on observations (the real `s_t` at h = 0, decoded
//! states inside rollouts) and value their rows with their own critic `Q_c`, which reads the
//! model state.

use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use super::{ArmPolicy, ArmRows};
use crate::nn::{DenseMlp, NamedTensor, Rows, ShapeError};

/// An extrinsic SAC actor as an arm: it samples its own stochastic policy (tanh-squashed
/// Gaussian); its terminal value is `V_c(x) = mean_k Q_c(x, a_k)`.
#[derive(Debug, Clone)]
pub struct SacArm {
    /// The actor's hidden layers (ReLU after the last one too).
    pub trunk: DenseMlp,
    /// Mean and log-std heads stacked: 2 x act_dim outputs.
    pub heads: DenseMlp,
    /// log-std clip range.
    pub log_std_range: (f32, f32),
    /// Q_c on (model state, action); None: zero terminal value.
    pub critic: Option<DenseMlp>,
    /// Actions averaged for the terminal value.
    pub value_samples: usize,
    /// Split large batches over the current rayon pool.
    pub parallel: bool,
}

impl SacArm {
    /// From a loaded actor; fails when its tensors do not chain.
    pub fn from_actor(
        actor: &crate::policy::SacActor,
        critic: Option<DenseMlp>,
        value_samples: usize,
    ) -> Result<Self, crate::nn::LayoutError> {
        let named = actor.to_named();
        // Both heads as one layer: in the (out, in) layout stacking them is appending the
        // log-std rows after the mean rows.
        let (m, s) = (&actor.mean, &actor.log_std);
        let stacked = [
            NamedTensor {
                name: "heads.0.weight".into(),
                shape: vec![2 * m.out, m.inp],
                data: [m.weight.clone(), s.weight.clone()].concat(),
            },
            NamedTensor {
                name: "heads.0.bias".into(),
                shape: vec![2 * m.out],
                data: [m.bias.clone(), s.bias.clone()].concat(),
            },
        ];
        Ok(Self {
            trunk: DenseMlp::from_named("hidden", &named)?,
            heads: DenseMlp::from_named("heads", &stacked)?,
            log_std_range: (actor.log_std_min, actor.log_std_max),
            critic,
            value_samples,
            parallel: false,
        })
    }

    /// Mean and (unclipped) log-std of each row, 2 act_dim values a row.
    pub fn distribution(&self, obs: &Rows) -> Result<Rows, ShapeError> {
        let mut h = self.trunk.forward_par(obs, self.parallel)?;
        h.as_mut_slice().iter_mut().for_each(|v| *v = v.max(0.0));
        self.heads.forward_par(&h, self.parallel)
    }

    /// `k` actions per row of observations from the actor's own distribution (n k rows,
    /// grouped by observation).
    pub fn sample(&self, obs: &Rows, k: usize, rng: &mut Pcg64Mcg) -> Result<Rows, ShapeError> {
        let out = self.distribution(obs)?;
        let a = self.heads.output() / 2;
        let mut acts = Vec::with_capacity(out.rows() * k * a);
        let (lo, hi) = self.log_std_range;
        for row in out.iter() {
            let (mu, ls) = row.split_at(a);
            for _ in 0..k {
                for j in 0..a {
                    let eps: f32 = StandardNormal.sample(rng);
                    acts.push((mu[j] + ls[j].clamp(lo, hi).exp() * eps).tanh());
                }
            }
        }
        Rows::new("SAC actions", acts, out.rows() * k, a)
    }
}

impl ArmPolicy for SacArm {
    fn propose(&self, rows: ArmRows<'_>, rng: &mut Pcg64Mcg) -> Result<Rows, ShapeError> {
        self.sample(rows.obs()?, 1, rng)
    }

    fn value(&self, rows: ArmRows<'_>, rng: &mut Pcg64Mcg) -> Result<Vec<f32>, ShapeError> {
        let Some(critic) = &self.critic else {
            return Ok(vec![0.0; rows.n()]);
        };
        let k = self.value_samples.max(1);
        let acts = self.sample(rows.obs()?, k, rng)?;
        let q = critic.forward_par(&Rows::each_beside(rows.states(), &acts, k)?, self.parallel)?;
        q.group_means("critic output", k)
    }
}

/// A deterministic extrinsic policy (ONNX MLP) as an arm; its terminal value is
/// `Q_c(x, pi(obs))`.
#[derive(Debug, Clone)]
pub struct DeterministicArm {
    /// The policy.
    pub policy: crate::policy::MlpPolicy,
    /// Q_c on (model state, action); None: zero terminal value.
    pub critic: Option<DenseMlp>,
}

impl ArmPolicy for DeterministicArm {
    fn propose(&self, rows: ArmRows<'_>, _rng: &mut Pcg64Mcg) -> Result<Rows, ShapeError> {
        self.policy.actions(rows.obs()?)
    }

    fn value(&self, rows: ArmRows<'_>, _rng: &mut Pcg64Mcg) -> Result<Vec<f32>, ShapeError> {
        let Some(critic) = &self.critic else {
            return Ok(vec![0.0; rows.n()]);
        };
        let acts = self.policy.actions(rows.obs()?)?;
        let q = critic.forward(&Rows::beside(rows.states(), &acts)?)?;
        q.expect_cols("critic output", 1)?;
        Ok(q.into_vec())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn sac_arm_computes_what_the_actor_computes() {
        use crate::policy::{Dense, SacActor};
        let d = |out, inp, s: u64| {
            let m = DenseMlp::random(&[inp, out], s);
            let l = &m.layers[0];
            let mut w = vec![0.0; out * inp];
            for o in 0..out {
                for j in 0..inp {
                    w[o * inp + j] = l.weight[j * out + o];
                }
            }
            Dense {
                out,
                inp,
                weight: w,
                bias: l.bias.clone(),
            }
        };
        let actor = SacActor {
            hidden: vec![d(8, 5, 1), d(8, 8, 2)],
            mean: d(2, 8, 3),
            log_std: d(2, 8, 4),
            log_std_min: -20.0,
            log_std_max: 2.0,
            metadata: Default::default(),
        };
        let arm = SacArm::from_actor(&actor, None, 4).expect("arm");
        let obs = [0.2, -0.4, 1.0, 0.0, 0.7];
        let (mu, ls) = actor.distribution(&obs);
        let both = arm
            .distribution(&Rows::one(obs.to_vec()))
            .expect("distribution");
        for (a, b) in both.as_slice().iter().zip(mu.iter().chain(&ls)) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        let mut rng = Pcg64Mcg::seed_from_u64(0);
        let (many, prev) = (Rows::repeated(&obs, 10), Rows::zeros(10, 2));
        let none = Rows::zeros(10, 0);
        let rows = ArmRows::new(&none, Some(&many), &prev).expect("rows");
        let acts = arm.propose(rows, &mut rng).expect("acts");
        assert!(acts.as_slice().iter().all(|a| (-1.0..=1.0).contains(a)));
        let narrow = Rows::zeros(10, 4);
        let wrong = ArmRows::new(&none, Some(&narrow), &prev).expect("rows");
        assert!(
            arm.propose(wrong, &mut rng).is_err(),
            "4 columns for a 5-input actor"
        );
    }
}
