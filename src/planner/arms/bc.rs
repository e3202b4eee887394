//! The BC arm: `f_b(a|x) = N(mu(x), diag sigma(x)^2)` on the model state (latent), or on
//! (s, a_prev) for MBOP; proposals draw `k_q` actions from `N(mu, (sigma_m sigma)^2)` and keep
//! the one of highest `Q_b` (`k_q = 1`: a plain sample, no critic call). The terminal value is
//! `V(x) = mean_k Q_b(x, a_k)`, `a_k ~ f_b`. With K heads (MBOP's BC ensemble) row n reads
//! head n mod K, in proposals and terminal values alike.

use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use super::{ArmPolicy, ArmRows};
use crate::model::fit::BC_LOG_STD_RANGE;
use crate::model::inference::per_head;
use crate::nn::{DenseMlp, Rows, ShapeError};

/// The Gaussian BC policy as an arm.
#[derive(Debug, Clone)]
pub struct GaussianArm {
    /// The heads, each x -> (mu, log sigma), 2 x act_dim outputs; row n of a batch reads head
    /// n mod K (one head: every row reads it).
    pub policies: Vec<DenseMlp>,
    /// (x, a) -> Q; None: no max-Q selection and zero terminal value.
    pub critic: Option<DenseMlp>,
    /// Candidates per proposal, K_Q.
    pub k_q: usize,
    /// Standard-deviation scale of the proposals, sigma_M.
    pub sigma_m: f32,
    /// Actions averaged for the terminal value.
    pub value_samples: usize,
    /// The policy also takes the row's previous action (MBOP's f_b(s, a_prev)).
    pub uses_prev_action: bool,
    /// The arm reads observations instead of model states.
    pub reads_observations: bool,
    /// Lower action bounds (proposals are clipped).
    pub low: Vec<f32>,
    /// Upper action bounds.
    pub high: Vec<f32>,
    /// Split large batches over the current rayon pool.
    pub parallel: bool,
}

impl GaussianArm {
    /// `k` actions for each policy input row (n k rows, grouped by input row) from
    /// `N(mu, (scale sigma)^2)`, clipped to the bounds.
    fn samples(
        &self,
        x: &Rows,
        k: usize,
        scale: f32,
        rng: &mut Pcg64Mcg,
    ) -> Result<Rows, ShapeError> {
        let a = self.low.len();
        if self.high.len() != a {
            return Err(ShapeError {
                what: "BC action bounds (upper)".into(),
                got: self.high.len(),
                rows: 1,
                cols: a,
            });
        }
        // One head (the default) runs on the whole batch; K heads on rows n mod K each.
        let head = match &self.policies[..] {
            [] => {
                return Err(ShapeError {
                    what: "BC heads (the arm has none)".into(),
                    got: 0,
                    rows: 1,
                    cols: 1,
                });
            }
            [one] => one.forward_par(x, self.parallel)?,
            heads => per_head(heads, x, self.parallel)?,
        };
        head.expect_cols("BC output (mu, log sigma)", 2 * a)?;
        let (lo, hi) = BC_LOG_STD_RANGE;
        let mut out = Vec::with_capacity(head.rows() * k * a);
        for row in head.iter() {
            let (mu, ls) = row.split_at(a);
            for _ in 0..k {
                for j in 0..a {
                    let eps: f32 = StandardNormal.sample(rng);
                    let v = mu[j] + scale * ls[j].clamp(lo, hi).exp() * eps;
                    out.push(v.clamp(self.low[j], self.high[j]));
                }
            }
        }
        Rows::new("BC samples", out, head.rows() * k, a)
    }

    /// The policy's input `[x, a_prev]` (or `x`) and the critic's input `x`.
    fn inputs<'a>(&self, rows: &ArmRows<'a>) -> Result<BcInputs<'a>, ShapeError> {
        let base = if self.reads_observations {
            rows.obs()?
        } else {
            rows.states()
        };
        let policy = if self.uses_prev_action {
            Some(Rows::beside(base, rows.prev_actions())?)
        } else {
            None
        };
        Ok(BcInputs {
            policy,
            critic: base,
        })
    }

    /// The best of `k` candidates per row by the critic (n k candidate rows, grouped by row).
    fn best_by_critic(
        &self,
        critic: &DenseMlp,
        x: &Rows,
        cands: &Rows,
        k: usize,
    ) -> Result<Rows, ShapeError> {
        // The critic reads the model state (latent) or observation, without the previous action.
        let q = critic.forward_par(&Rows::each_beside(x, cands, k)?, self.parallel)?;
        q.expect_shape("critic output", cands.rows(), 1)?;
        let q = q.as_slice();
        let best: Vec<usize> = (0..x.rows())
            .map(|i| {
                i * k
                    + (0..k)
                        .max_by(|&p, &r| q[i * k + p].total_cmp(&q[i * k + r]))
                        .unwrap_or(0)
            })
            .collect();
        cands.gather(&best)
    }
}

/// What the BC arm's networks read for a batch of rows.
struct BcInputs<'a> {
    /// `[x, a_prev]` when the policy reads the previous action (else the policy reads `x`).
    policy: Option<Rows>,
    /// `x`.
    critic: &'a Rows,
}

impl BcInputs<'_> {
    fn policy(&self) -> &Rows {
        self.policy.as_ref().unwrap_or(self.critic)
    }
}

impl ArmPolicy for GaussianArm {
    fn reads_observations(&self) -> bool {
        self.reads_observations
    }

    fn propose(&self, rows: ArmRows<'_>, rng: &mut Pcg64Mcg) -> Result<Rows, ShapeError> {
        let inputs = self.inputs(&rows)?;
        let (k, critic) = match &self.critic {
            Some(c) if self.k_q > 1 => (self.k_q, c),
            _ => return self.samples(inputs.policy(), 1, self.sigma_m, rng),
        };
        let cands = self.samples(inputs.policy(), k, self.sigma_m, rng)?;
        self.best_by_critic(critic, inputs.critic, &cands, k)
    }

    fn value(&self, rows: ArmRows<'_>, rng: &mut Pcg64Mcg) -> Result<Vec<f32>, ShapeError> {
        let Some(critic) = &self.critic else {
            return Ok(vec![0.0; rows.n()]);
        };
        let k = self.value_samples.max(1);
        // The policy reads each rollout's own last action (not zeros, an input the BC saw
        // only at episode starts).
        let inputs = self.inputs(&rows)?;
        let acts = self.samples(inputs.policy(), k, 1.0, rng)?;
        let q = critic.forward_par(&Rows::each_beside(inputs.critic, &acts, k)?, self.parallel)?;
        q.expect_shape("critic output", rows.n() * k, 1)?;
        q.group_means("critic output", k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn arm(k_q: usize) -> GaussianArm {
        GaussianArm {
            policies: vec![DenseMlp::random(&[3, 16, 4], 5)],
            critic: Some(DenseMlp::random(&[5, 16, 1], 6)),
            k_q,
            sigma_m: 2.0,
            value_samples: 3,
            uses_prev_action: false,
            reads_observations: false,
            low: vec![-1.0, -1.0],
            high: vec![1.0, 1.0],
            parallel: false,
        }
    }

    /// Owned batches an [`ArmRows`] borrows: n model states and previous actions of 2.
    struct Batch(Rows, Rows);

    fn batch(z: &[f32], prev: &[f32], n: usize) -> Batch {
        Batch(
            Rows::new("z", z.to_vec(), n, z.len() / n).expect("z"),
            Rows::new("prev", prev.to_vec(), n, 2).expect("prev"),
        )
    }

    impl Batch {
        fn rows(&self) -> ArmRows<'_> {
            ArmRows::new(&self.0, None, &self.1).expect("rows")
        }
    }

    #[test]
    fn bc_arm_proposals_respect_bounds_and_max_q_differs_from_plain_sampling() {
        let z = [0.1f32, 0.2, -0.3].repeat(50);
        let prev = vec![0.0f32; 100];
        let (mut r1, mut r2) = (Pcg64Mcg::seed_from_u64(1), Pcg64Mcg::seed_from_u64(1));
        let b = batch(&z, &prev, 50);
        let plain = arm(1).propose(b.rows(), &mut r1).expect("plain");
        let maxq = arm(10).propose(b.rows(), &mut r2).expect("max-q");
        assert!(
            plain
                .as_slice()
                .iter()
                .chain(maxq.as_slice())
                .all(|a| (-1.0..=1.0).contains(a))
        );
        assert_ne!(plain, maxq);
        let critic = DenseMlp::random(&[5, 16, 1], 6);
        let q = |acts: &Rows| -> f32 {
            let input = Rows::each_beside(&b.0, acts, 1).expect("input");
            critic
                .forward(&input)
                .expect("q")
                .as_slice()
                .iter()
                .sum::<f32>()
                / 50.0
        };
        assert!(
            q(&maxq) > q(&plain),
            "max-Q proposals have the higher Q on average"
        );
        let v = arm(10)
            .value(b.rows(), &mut Pcg64Mcg::seed_from_u64(2))
            .expect("value");
        assert_eq!(v.len(), 50);
    }

    /// Regression: the terminal value of MBOP's BC (which reads (s, a_prev)) fed a_prev = 0.
    #[test]
    fn the_terminal_value_reads_each_rollouts_last_action() {
        let mut a = arm(1);
        a.policies = vec![DenseMlp::random(&[5, 16, 4], 5)];
        a.uses_prev_action = true;
        a.value_samples = 1;
        a.sigma_m = 1.0;
        // A wide BC so the sampled action depends on the mean the previous action moves.
        let z = [0.1f32, 0.2, -0.3].repeat(4);
        let zeros = vec![0.0f32; 8];
        let moved = vec![0.9f32; 8];
        let v0 = a
            .value(batch(&z, &zeros, 4).rows(), &mut Pcg64Mcg::seed_from_u64(3))
            .expect("v0");
        let v1 = a
            .value(batch(&z, &moved, 4).rows(), &mut Pcg64Mcg::seed_from_u64(3))
            .expect("v1");
        assert_ne!(v0, v1, "the previous action reaches the policy");
    }

    /// Regression: the planner sampled with log sigma clamped to [-10, 2] while the BC was
    /// fitted with [-5, 2].
    #[test]
    fn sampling_clamps_log_sigma_as_training_does() {
        let mut a = arm(1);
        a.sigma_m = 1.0;
        a.low = vec![-100.0; 2];
        a.high = vec![100.0; 2];
        // One layer: mu = 0, log sigma = -8 whatever the input.
        a.policies = vec![constant_policy(0.0, -8.0)];
        let z = [0.0f32; 3].repeat(2000);
        let prev = vec![0.0f32; 4000];
        let acts = a
            .propose(
                batch(&z, &prev, 2000).rows(),
                &mut Pcg64Mcg::seed_from_u64(4),
            )
            .expect("acts")
            .into_vec();
        let std = (acts.iter().map(|v| v * v).sum::<f32>() / acts.len() as f32).sqrt();
        let want = BC_LOG_STD_RANGE.0.exp();
        assert!((std / want - 1.0).abs() < 0.1, "std {std}, want {want}");
    }

    /// One layer whatever the input (3 values): mu = `mu`, log sigma = `log_std` (2 actions).
    fn constant_policy(mu: f32, log_std: f32) -> DenseMlp {
        DenseMlp {
            layers: vec![crate::nn::DenseLayer {
                inp: 3,
                out: 4,
                weight: vec![0.0; 12],
                bias: vec![mu, mu, log_std, log_std],
            }],
            tanh_outputs: 0,
            counter: None,
        }
    }

    /// MBOP's BC ensemble: row n proposes from head n mod K, and a batch of no head is refused.
    #[test]
    fn with_k_heads_row_n_proposes_from_head_n_mod_k() {
        let mut a = arm(1);
        a.policies = [-0.5, 0.0, 0.5]
            .iter()
            .map(|&mu| constant_policy(mu, -5.0))
            .collect();
        let n = 7;
        let z = [0.1f32, 0.2, -0.3].repeat(n);
        let prev = vec![0.0f32; 2 * n];
        let b = batch(&z, &prev, n);
        let acts = a
            .propose(b.rows(), &mut Pcg64Mcg::seed_from_u64(5))
            .expect("acts")
            .into_vec();
        for i in 0..n {
            let want = [-0.5, 0.0, 0.5][i % 3];
            for j in 0..2 {
                // sigma_m 2 x e^-5: within 0.1 of the head's mean.
                assert!((acts[2 * i + j] - want).abs() < 0.1, "row {i}: {acts:?}");
            }
        }
        a.policies.clear();
        let e = a
            .propose(b.rows(), &mut Pcg64Mcg::seed_from_u64(5))
            .expect_err("no head");
        assert!(e.to_string().contains("BC heads"), "{e}");
    }

    #[test]
    fn an_arm_that_reads_observations_refuses_rows_without_them() {
        let mut a = arm(1);
        a.reads_observations = true;
        let z = [0.1f32, 0.2, -0.3].repeat(2);
        let prev = vec![0.0f32; 4];
        let e = a
            .propose(batch(&z, &prev, 2).rows(), &mut Pcg64Mcg::seed_from_u64(0))
            .expect_err("no observations");
        assert!(e.to_string().contains("not provided"), "{e}");
    }
}
