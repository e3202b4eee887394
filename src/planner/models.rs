//! Inference-side models and arms for the planner, on [`DenseMlp`] (GEMM) weights exported
//! from trained burn modules: the latent model (encoder on the unit hypersphere, decoder,
//! K-head latent dynamics with reward), MBOP's observation-space ensemble, the Gaussian BC arm
//! with max-Q proposals, and a SAC actor as an extrinsic arm.

use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use super::{ArmPolicy, DynamicsModel, ModelStep};
use crate::dataset::ColumnStats;
use crate::nn::{DenseMlp, NamedTensor};

/// Projects each row of `x` (rows of `d`) onto the unit hypersphere.
pub fn l2_normalize_rows(x: &mut [f32], d: usize) {
    for row in x.chunks_mut(d.max(1)) {
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-8);
        row.iter_mut().for_each(|v| *v /= norm);
    }
}

fn standardize(stats: &ColumnStats, x: &[f32]) -> Vec<f32> {
    let d = stats.mean.len();
    x.iter()
        .enumerate()
        .map(|(i, &v)| ((v as f64 - stats.mean[i % d]) / stats.std[i % d]) as f32)
        .collect()
}

/// A standardised reward back in the dataset's units.
fn reward_of(stats: &ColumnStats, standardized: f32) -> f32 {
    (standardized as f64 * stats.std[0] + stats.mean[0]) as f32
}

fn unstandardize(stats: &ColumnStats, x: &mut [f32]) {
    let d = stats.mean.len();
    for (i, v) in x.iter_mut().enumerate() {
        *v = (*v as f64 * stats.std[i % d] + stats.mean[i % d]) as f32;
    }
}

/// Row-wise concatenation `[x_i, y_i]` of two row-major arrays of `n` rows.
fn concat_rows(x: &[f32], xd: usize, y: &[f32], yd: usize, n: usize) -> Vec<f32> {
    (0..n)
        .flat_map(|i| {
            x[i * xd..(i + 1) * xd]
                .iter()
                .chain(&y[i * yd..(i + 1) * yd])
                .copied()
        })
        .collect()
}

/// Rows `i` with `i % k == head`, gathered, stepped by `nets[head]`, and scattered back.
fn per_head(nets: &[DenseMlp], input: &[f32], in_dim: usize, n: usize, parallel: bool) -> Vec<f32> {
    let k = nets.len().max(1);
    let out_dim = nets[0].output();
    let mut out = vec![0.0f32; n * out_dim];
    for (h, net) in nets.iter().enumerate() {
        let rows: Vec<usize> = (h..n).step_by(k).collect();
        if rows.is_empty() {
            continue;
        }
        let x: Vec<f32> = rows
            .iter()
            .flat_map(|&i| input[i * in_dim..(i + 1) * in_dim].iter().copied())
            .collect();
        let y = net.forward_par(&x, rows.len(), parallel);
        for (j, &i) in rows.iter().enumerate() {
            out[i * out_dim..(i + 1) * out_dim].copy_from_slice(&y[j * out_dim..(j + 1) * out_dim]);
        }
    }
    out
}

/// Spread of the heads' predictions for each row: the mean over output dims of the standard
/// deviation across heads (0 with one head, or when not `wanted`). Costs a forward pass of
/// every head on every row.
fn disagreement(
    nets: &[DenseMlp],
    input: &[f32],
    n: usize,
    parallel: bool,
    wanted: bool,
) -> Vec<f32> {
    if !wanted || nets.len() < 2 {
        return vec![0.0; n];
    }
    let preds: Vec<Vec<f32>> = nets
        .iter()
        .map(|net| net.forward_par(input, n, parallel))
        .collect();
    let d = nets[0].output();
    let k = nets.len() as f32;
    (0..n)
        .map(|i| {
            (0..d)
                .map(|j| {
                    let vals: Vec<f32> = preds.iter().map(|p| p[i * d + j]).collect();
                    let m = vals.iter().sum::<f32>() / k;
                    (vals.iter().map(|v| (v - m).powi(2)).sum::<f32>() / k).sqrt()
                })
                .sum::<f32>()
                / d as f32
        })
        .collect()
}

/// The latent model for planning: `z = normalize(e(standardize(s)))`, `s = d(z)`,
/// `(z', r) = f_m(z, a)` with z' projected back onto the hypersphere.
#[derive(Debug, Clone)]
pub struct LatentModel {
    /// Observation statistics the encoder's input and the decoder's output use.
    pub obs_stats: ColumnStats,
    /// Reward statistics of the reward output.
    pub reward_stats: ColumnStats,
    /// e: obs -> latent.
    pub encoder: DenseMlp,
    /// d: latent -> standardised obs.
    pub decoder: DenseMlp,
    /// f_m heads: (latent, action) -> (latent', standardised reward).
    pub heads: Vec<DenseMlp>,
    /// Compute ensemble disagreement in `step` (for pruning).
    pub with_disagreement: bool,
    /// Split large batches over the current rayon pool.
    pub parallel: bool,
}

impl LatentModel {
    /// The latent states of `n` observations (rows), on the hypersphere.
    pub fn encode_batch(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let mut z = self
            .encoder
            .forward_par(&standardize(&self.obs_stats, obs), n, self.parallel);
        l2_normalize_rows(&mut z, self.state_dim());
        z
    }
}

impl DynamicsModel for LatentModel {
    fn state_dim(&self) -> usize {
        self.encoder.output()
    }
    fn act_dim(&self) -> usize {
        self.heads[0].input() - self.state_dim()
    }
    fn obs_dim(&self) -> usize {
        self.encoder.input()
    }
    fn heads(&self) -> usize {
        self.heads.len()
    }
    fn encode(&self, obs: &[f32]) -> Vec<f32> {
        let mut z = self.encoder.forward(&standardize(&self.obs_stats, obs), 1);
        l2_normalize_rows(&mut z, self.state_dim());
        z
    }
    fn decode(&self, states: &[f32], n: usize) -> Vec<f32> {
        let mut s = self.decoder.forward_par(states, n, self.parallel);
        unstandardize(&self.obs_stats, &mut s);
        s
    }
    fn step(&self, states: &[f32], actions: &[f32], n: usize) -> ModelStep {
        let (zd, ad) = (self.state_dim(), self.act_dim());
        let input = concat_rows(states, zd, actions, ad, n);
        let out = per_head(&self.heads, &input, zd + ad, n, self.parallel);
        let mut next = Vec::with_capacity(n * zd);
        let mut rewards = Vec::with_capacity(n);
        for row in out.chunks(zd + 1) {
            next.extend_from_slice(&row[..zd]);
            rewards.push(reward_of(&self.reward_stats, row[zd]));
        }
        l2_normalize_rows(&mut next, zd);
        let disagreement = disagreement(
            &self.heads,
            &input,
            n,
            self.parallel,
            self.with_disagreement,
        );
        ModelStep {
            next_states: next,
            rewards,
            disagreement,
        }
    }
}

/// MBOP's observation-space ensemble: heads map standardised (s, a) to the standardised change
/// of state and the standardised reward.
#[derive(Debug, Clone)]
pub struct ObservationModel {
    /// Input observation statistics.
    pub obs_stats: ColumnStats,
    /// Statistics of s' - s.
    pub delta_stats: ColumnStats,
    /// Reward statistics.
    pub reward_stats: ColumnStats,
    /// Heads: (standardised s, a) -> (standardised delta, standardised r).
    pub heads: Vec<DenseMlp>,
    /// Compute ensemble disagreement in `step`.
    pub with_disagreement: bool,
    /// Split large batches over the current rayon pool.
    pub parallel: bool,
}

impl DynamicsModel for ObservationModel {
    fn state_dim(&self) -> usize {
        self.obs_stats.mean.len()
    }
    fn act_dim(&self) -> usize {
        self.heads[0].input() - self.state_dim()
    }
    fn obs_dim(&self) -> usize {
        self.state_dim()
    }
    fn heads(&self) -> usize {
        self.heads.len()
    }
    fn encode(&self, obs: &[f32]) -> Vec<f32> {
        obs.to_vec()
    }
    fn decode(&self, states: &[f32], _n: usize) -> Vec<f32> {
        states.to_vec()
    }
    fn step(&self, states: &[f32], actions: &[f32], n: usize) -> ModelStep {
        let (sd, ad) = (self.state_dim(), self.act_dim());
        let s_std = standardize(&self.obs_stats, states);
        let input = concat_rows(&s_std, sd, actions, ad, n);
        let out = per_head(&self.heads, &input, sd + ad, n, self.parallel);
        let mut next = Vec::with_capacity(n * sd);
        let mut rewards = Vec::with_capacity(n);
        for (i, row) in out.chunks(sd + 1).enumerate() {
            for j in 0..sd {
                let delta = row[j] as f64 * self.delta_stats.std[j] + self.delta_stats.mean[j];
                next.push((states[i * sd + j] as f64 + delta) as f32);
            }
            rewards.push(reward_of(&self.reward_stats, row[sd]));
        }
        let disagreement = disagreement(
            &self.heads,
            &input,
            n,
            self.parallel,
            self.with_disagreement,
        );
        ModelStep {
            next_states: next,
            rewards,
            disagreement,
        }
    }
}

/// The BC arm: `f_b(a|x) = N(mu(x), diag sigma(x)^2)` on the model state (latent), or on
/// (s, a_prev) for MBOP; proposals draw `k_q` actions from `N(mu, (sigma_m sigma)^2)` and keep
/// the one of highest `Q_b` (`k_q = 1`: a plain sample, no critic call). The terminal value is
/// `V(x) = mean_k Q_b(x, a_k)`, `a_k ~ f_b`.
#[derive(Debug, Clone)]
pub struct GaussianArm {
    /// x -> (mu, log sigma), 2 x act_dim outputs.
    pub policy: DenseMlp,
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
    /// The arm reads decoded observations instead of model states.
    pub reads_observations: bool,
    /// Lower action bounds (proposals are clipped).
    pub low: Vec<f32>,
    /// Upper action bounds.
    pub high: Vec<f32>,
    /// Split large batches over the current rayon pool.
    pub parallel: bool,
}

impl GaussianArm {
    fn samples(&self, x: &[f32], n: usize, k: usize, scale: f32, rng: &mut Pcg64Mcg) -> Vec<f32> {
        let a = self.low.len();
        let head = self.policy.forward_par(x, n, self.parallel);
        let mut out = Vec::with_capacity(n * k * a);
        for i in 0..n {
            let (mu, ls) = head[i * 2 * a..(i + 1) * 2 * a].split_at(a);
            for _ in 0..k {
                for j in 0..a {
                    let eps: f32 = StandardNormal.sample(rng);
                    let v = mu[j] + scale * ls[j].clamp(-10.0, 2.0).exp() * eps;
                    out.push(v.clamp(self.low[j], self.high[j]));
                }
            }
        }
        out
    }

    fn q(
        &self,
        critic: &DenseMlp,
        x: &[f32],
        xd: usize,
        acts: &[f32],
        n: usize,
        k: usize,
    ) -> Vec<f32> {
        let a = self.low.len();
        let input: Vec<f32> = (0..n * k)
            .flat_map(|r| {
                x[(r / k) * xd..(r / k + 1) * xd]
                    .iter()
                    .chain(&acts[r * a..(r + 1) * a])
                    .copied()
            })
            .collect();
        critic.forward_par(&input, n * k, self.parallel)
    }

    fn input(&self, states: &[f32], obs: &[f32], prev: &[f32], n: usize) -> (Vec<f32>, usize) {
        let base = if self.reads_observations { obs } else { states };
        let bd = base.len() / n.max(1);
        if !self.uses_prev_action {
            return (base.to_vec(), bd);
        }
        let a = self.low.len();
        let x = (0..n)
            .flat_map(|i| {
                base[i * bd..(i + 1) * bd]
                    .iter()
                    .chain(&prev[i * a..(i + 1) * a])
                    .copied()
            })
            .collect();
        (x, bd + a)
    }
}

impl ArmPolicy for GaussianArm {
    fn propose(
        &self,
        states: &[f32],
        obs: &[f32],
        prev: &[f32],
        n: usize,
        rng: &mut Pcg64Mcg,
    ) -> Vec<f32> {
        let a = self.low.len();
        let (x, xd) = self.input(states, obs, prev, n);
        let (k, critic) = match &self.critic {
            Some(c) if self.k_q > 1 => (self.k_q, c),
            _ => return self.samples(&x, n, 1, self.sigma_m, rng),
        };
        let cands = self.samples(&x, n, k, self.sigma_m, rng);
        // The critic reads the model state (latent) or observation, without the previous action.
        let (qx, qd) = if self.uses_prev_action {
            (
                x.chunks(xd)
                    .flat_map(|r| r[..xd - a].to_vec())
                    .collect::<Vec<f32>>(),
                xd - a,
            )
        } else {
            (x.clone(), xd)
        };
        let q = self.q(critic, &qx, qd, &cands, n, k);
        (0..n)
            .flat_map(|i| {
                let best = (0..k)
                    .max_by(|&p, &r| q[i * k + p].total_cmp(&q[i * k + r]))
                    .unwrap_or(0);
                cands[(i * k + best) * a..(i * k + best + 1) * a].to_vec()
            })
            .collect()
    }

    fn value(&self, states: &[f32], obs: &[f32], n: usize, rng: &mut Pcg64Mcg) -> Vec<f32> {
        let Some(critic) = &self.critic else {
            return vec![0.0; n];
        };
        let a = self.low.len();
        let k = self.value_samples.max(1);
        let zeros = vec![0.0f32; n * a];
        let (x, xd) = self.input(states, obs, &zeros, n);
        let acts = self.samples(&x, n, k, 1.0, rng);
        let (qx, qd) = if self.uses_prev_action {
            (
                x.chunks(xd)
                    .flat_map(|r| r[..xd - a].to_vec())
                    .collect::<Vec<f32>>(),
                xd - a,
            )
        } else {
            (x, xd)
        };
        let q = self.q(critic, &qx, qd, &acts, n, k);
        q.chunks(k)
            .map(|c| c.iter().sum::<f32>() / k as f32)
            .collect()
    }
}

/// An extrinsic SAC actor as an arm: it acts on decoded observations with its own stochastic
/// policy (tanh-squashed Gaussian); its terminal value is `V_c(x) = mean_k Q_c(x, a_k)`.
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
    ) -> Result<Self, String> {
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

    /// Mean and (unclipped) log-std of each row, `n x 2 act_dim`.
    pub fn distribution(&self, obs: &[f32], n: usize) -> Vec<f32> {
        let mut h = self.trunk.forward_par(obs, n, self.parallel);
        h.iter_mut().for_each(|v| *v = v.max(0.0));
        self.heads.forward_par(&h, n, self.parallel)
    }

    /// `k` actions per row of `n` observations from the actor's own distribution
    /// (`n k x act_dim`, rows grouped by observation).
    pub fn sample(&self, obs: &[f32], n: usize, k: usize, rng: &mut Pcg64Mcg) -> Vec<f32> {
        let out = self.distribution(obs, n);
        let a = self.heads.output() / 2;
        let mut acts = Vec::with_capacity(n * k * a);
        for i in 0..n {
            let (mu, ls) = out[i * 2 * a..(i + 1) * 2 * a].split_at(a);
            for _ in 0..k {
                for j in 0..a {
                    let eps: f32 = StandardNormal.sample(rng);
                    acts.push(
                        (mu[j]
                            + ls[j]
                                .clamp(self.log_std_range.0, self.log_std_range.1)
                                .exp()
                                * eps)
                            .tanh(),
                    );
                }
            }
        }
        acts
    }
}

impl ArmPolicy for SacArm {
    fn propose(
        &self,
        _states: &[f32],
        obs: &[f32],
        _prev: &[f32],
        n: usize,
        rng: &mut Pcg64Mcg,
    ) -> Vec<f32> {
        self.sample(obs, n, 1, rng)
    }

    fn value(&self, states: &[f32], obs: &[f32], n: usize, rng: &mut Pcg64Mcg) -> Vec<f32> {
        let Some(critic) = &self.critic else {
            return vec![0.0; n];
        };
        let k = self.value_samples.max(1);
        let acts = self.sample(obs, n, k, rng);
        let a = self.heads.output() / 2;
        let sd = states.len() / n.max(1);
        let input: Vec<f32> = (0..n * k)
            .flat_map(|r| {
                states[(r / k) * sd..(r / k + 1) * sd]
                    .iter()
                    .chain(&acts[r * a..(r + 1) * a])
                    .copied()
            })
            .collect();
        let q = critic.forward_par(&input, n * k, self.parallel);
        q.chunks(k)
            .map(|c| c.iter().sum::<f32>() / k as f32)
            .collect()
    }
}

/// A deterministic extrinsic policy (ONNX MLP) as an arm: it acts on decoded observations;
/// its terminal value is `Q_c(x, pi(obs))`.
#[derive(Debug, Clone)]
pub struct DeterministicArm {
    /// The policy.
    pub policy: crate::policy::MlpPolicy,
    /// Q_c on (model state, action); None: zero terminal value.
    pub critic: Option<DenseMlp>,
}

impl ArmPolicy for DeterministicArm {
    fn propose(
        &self,
        _states: &[f32],
        obs: &[f32],
        _prev: &[f32],
        n: usize,
        _rng: &mut Pcg64Mcg,
    ) -> Vec<f32> {
        self.policy.actions(obs, n)
    }

    fn value(&self, states: &[f32], obs: &[f32], n: usize, _rng: &mut Pcg64Mcg) -> Vec<f32> {
        let Some(critic) = &self.critic else {
            return vec![0.0; n];
        };
        let acts = self.policy.actions(obs, n);
        let sd = states.len() / n.max(1);
        let input = concat_rows(states, sd, &acts, self.policy.act_dim(), n);
        critic.forward(&input, n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn latent_states_lie_on_the_unit_hypersphere() {
        let stats = |d: usize| ColumnStats {
            mean: vec![0.0; d],
            std: vec![1.0; d],
        };
        let m = LatentModel {
            obs_stats: stats(4),
            reward_stats: stats(1),
            encoder: DenseMlp::random(&[4, 16, 3], 1),
            decoder: DenseMlp::random(&[3, 16, 4], 2),
            heads: vec![
                DenseMlp::random(&[5, 16, 4], 3),
                DenseMlp::random(&[5, 16, 4], 4),
            ],
            with_disagreement: true,
            parallel: false,
        };
        let z = m.encode(&[0.3, -1.0, 2.0, 0.1]);
        assert!((z.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-5);
        let zs: Vec<f32> = z.iter().cycle().take(3 * 3).copied().collect();
        let out = m.step(&zs, &[0.1, 0.2, 0.3, -0.1, 0.0, 0.5], 3);
        for row in out.next_states.chunks(3) {
            assert!((row.iter().map(|v| v * v).sum::<f32>() - 1.0).abs() < 1e-5);
        }
        assert!(
            out.disagreement.iter().all(|d| *d > 0.0),
            "two different heads disagree"
        );
        let mut x = vec![3.0, 4.0, 0.0, 0.0];
        l2_normalize_rows(&mut x, 2);
        assert_eq!(x, vec![0.6, 0.8, 0.0, 0.0]);
    }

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
        let both = arm.distribution(&obs, 1);
        for (a, b) in both.iter().zip(mu.iter().chain(&ls)) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        let mut rng = Pcg64Mcg::seed_from_u64(0);
        let acts = arm.propose(&[], &obs.repeat(10), &[], 10, &mut rng);
        assert!(acts.iter().all(|a| (-1.0..=1.0).contains(a)));
    }

    #[test]
    fn bc_arm_proposals_respect_bounds_and_max_q_differs_from_plain_sampling() {
        let mk = |k_q| GaussianArm {
            policy: DenseMlp::random(&[3, 16, 4], 5),
            critic: Some(DenseMlp::random(&[5, 16, 1], 6)),
            k_q,
            sigma_m: 2.0,
            value_samples: 3,
            uses_prev_action: false,
            reads_observations: false,
            low: vec![-1.0, -1.0],
            high: vec![1.0, 1.0],
            parallel: false,
        };
        let z = [0.1f32, 0.2, -0.3].repeat(50);
        let (mut r1, mut r2) = (Pcg64Mcg::seed_from_u64(1), Pcg64Mcg::seed_from_u64(1));
        let plain = mk(1).propose(&z, &[], &[], 50, &mut r1);
        let maxq = mk(10).propose(&z, &[], &[], 50, &mut r2);
        assert!(plain.iter().chain(&maxq).all(|a| (-1.0..=1.0).contains(a)));
        assert_ne!(plain, maxq);
        let critic = DenseMlp::random(&[5, 16, 1], 6);
        let q = |acts: &[f32]| -> f32 {
            let input: Vec<f32> = (0..50)
                .flat_map(|i| {
                    z[i * 3..i * 3 + 3]
                        .iter()
                        .chain(&acts[i * 2..i * 2 + 2])
                        .copied()
                        .collect::<Vec<_>>()
                })
                .collect();
            critic.forward(&input, 50).iter().sum::<f32>() / 50.0
        };
        assert!(
            q(&maxq) > q(&plain),
            "max-Q proposals have the higher Q on average"
        );
        assert_eq!(
            mk(10)
                .value(&z, &[], 50, &mut Pcg64Mcg::seed_from_u64(2))
                .len(),
            50
        );
    }
}
