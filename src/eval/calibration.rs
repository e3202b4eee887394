//! Calibration of value estimates against what happened: a critic's `Q(x_t, a_t)` beside the
//! Monte-Carlo discounted return-to-go of the same step, on held-out episodes of a dataset or
//! on episodes run in the task. The planner ranks rollouts by predicted rewards plus these
//! terminal values, so their bias and, above all, their ranking decide what MPPI picks.

use serde::{Deserialize, Serialize};

use crate::algo::agent::{LoadedRun, RunCritic};
use crate::algo::checkpoint::RunError;
use crate::dataset::Dataset;
use crate::nn::{Rows, ShapeError};
use crate::policy::{ExtrinsicPolicy, Policy, SacPolicy};
use crate::task::{RewardOverride, Task, TaskError};

/// How well estimates match returns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Pairs compared.
    pub points: usize,
    /// Mean estimate.
    pub mean_estimate: f64,
    /// Mean return.
    pub mean_return: f64,
    /// Mean of estimate - return (positive: the critic overrates).
    pub bias: f64,
    /// Least-squares slope of the estimates on the returns (1: estimates move one for one
    /// with the returns; below 1: they are compressed).
    pub slope: f64,
    /// Pearson correlation of estimates and returns.
    pub correlation: f64,
    /// Spearman rank correlation (what MPPI's ranking of rollouts depends on).
    pub rank_correlation: f64,
}

/// Compares `estimates` with `returns` (pairs at the same index). NaN where fewer than two
/// pairs or no spread.
pub fn calibration(estimates: &[f64], returns: &[f64]) -> Calibration {
    let n = estimates.len().min(returns.len());
    let (e, r) = (&estimates[..n], &returns[..n]);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let (me, mr) = (mean(e), mean(r));
    let cov = e
        .iter()
        .zip(r)
        .map(|(a, b)| (a - me) * (b - mr))
        .sum::<f64>();
    let (ve, vr) = (
        e.iter().map(|a| (a - me).powi(2)).sum::<f64>(),
        r.iter().map(|b| (b - mr).powi(2)).sum::<f64>(),
    );
    let ratio = |a: f64, b: f64| {
        if n >= 2 && b > 0.0 { a / b } else { f64::NAN }
    };
    Calibration {
        points: n,
        mean_estimate: me,
        mean_return: mr,
        bias: if n > 0 { me - mr } else { f64::NAN },
        slope: ratio(cov, vr),
        correlation: ratio(cov, (ve * vr).sqrt()),
        rank_correlation: {
            let (re, rr) = (ranks(e), ranks(r));
            let (me, mr) = (mean(&re), mean(&rr));
            let cov = re
                .iter()
                .zip(&rr)
                .map(|(a, b)| (a - me) * (b - mr))
                .sum::<f64>();
            let v = re.iter().map(|a| (a - me).powi(2)).sum::<f64>()
                * rr.iter().map(|b| (b - mr).powi(2)).sum::<f64>();
            ratio(cov, v.sqrt())
        },
    }
}

/// Ranks 1..n with ties given their mean rank.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut out = vec![0.0; v.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            out[k] = rank;
        }
        i = j + 1;
    }
    out
}

/// The discounted returns-to-go of one episode's `rewards` where they are complete: every step
/// when the episode `terminated`, else only the steps whose left-out tail could weigh at most
/// `tail` of a return (`gamma^(steps left) <= tail`); None elsewhere.
pub fn complete_returns_to_go(
    rewards: &[f64],
    terminated: bool,
    gamma: f64,
    tail: f64,
) -> Vec<Option<f64>> {
    let mut g = 0.0;
    let mut out = vec![None; rewards.len()];
    for t in (0..rewards.len()).rev() {
        g = rewards[t] + gamma * g;
        let left = (rewards.len() - t) as f64;
        if terminated || gamma.powf(left) <= tail {
            out[t] = Some(g);
        }
    }
    out
}

/// The left-out tail of a return-to-go that still counts as complete (see
/// [`complete_returns_to_go`]): 1% of the return.
pub const COMPLETE_TAIL: f64 = 0.01;

/// Errors of a run's critic calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The run's files.
    #[error(transparent)]
    Run(#[from] RunError),
    /// A network does not fit the data.
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// The task failed.
    #[error(transparent)]
    Task(#[from] TaskError),
}

/// One critic's calibration against one kind of returns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CriticCalibration {
    /// Stage name: `value`, `q_b`, `q_c_<k>`.
    pub critic: String,
    /// What it was compared with: `dataset` (Monte-Carlo returns-to-go of the held-out
    /// episodes, behaviour actions) or `task` (returns of the extrinsic policy run in the
    /// task from fresh start states).
    pub against: String,
    /// Episodes the pairs came from.
    pub episodes: usize,
    /// The figures.
    pub calibration: Calibration,
}

/// Rows of episodes: observations, actions and the return-to-go each estimate is compared
/// with.
#[derive(Default)]
struct Pairs {
    obs: Vec<f32>,
    actions: Vec<f32>,
    returns: Vec<f64>,
}

impl Pairs {
    /// Adds the steps of one episode whose return-to-go is complete. `horizon`: the sum is cut
    /// after that many steps (MBOP's truncated value); None: the full discounted return.
    #[allow(clippy::too_many_arguments)]
    fn push_episode(
        &mut self,
        obs: &[f32],
        actions: &[f32],
        rewards: &[f64],
        terminated: bool,
        (obs_dim, act_dim): (usize, usize),
        gamma: f64,
        horizon: Option<usize>,
    ) {
        let g: Vec<Option<f64>> = match horizon {
            None => complete_returns_to_go(rewards, terminated, gamma, COMPLETE_TAIL),
            Some(h) => (0..rewards.len())
                .map(|t| {
                    let end = (t + h).min(rewards.len());
                    (t + h <= rewards.len() || terminated).then(|| {
                        (t..end)
                            .map(|k| gamma.powi((k - t) as i32) * rewards[k])
                            .sum()
                    })
                })
                .collect(),
        };
        for (t, g) in g.into_iter().enumerate() {
            if let Some(g) = g {
                self.obs
                    .extend_from_slice(&obs[t * obs_dim..(t + 1) * obs_dim]);
                self.actions
                    .extend_from_slice(&actions[t * act_dim..(t + 1) * act_dim]);
                self.returns.push(g);
            }
        }
    }

    fn estimates(&self, run: &LoadedRun, critic: &RunCritic) -> Result<Vec<f64>, ShapeError> {
        let n = self.returns.len();
        let (o, a) = (run.manifest.obs_dim, run.manifest.act_dim);
        let obs = Rows::new("calibration observations", self.obs.clone(), n, o)?;
        let actions = Rows::new("calibration actions", self.actions.clone(), n, a)?;
        let input = Rows::beside(&run.critic_inputs(&obs)?, &actions)?;
        let q = critic.net.forward(&input)?;
        q.expect_cols("critic output", 1)?;
        Ok(q.into_vec().into_iter().map(f64::from).collect())
    }
}

/// The rewards of an episode as the run's critics were trained on them (relabelled from the
/// next observations when the run was trained with `--relabel`).
fn rewards_of(
    rewards: &[f32],
    next_obs: &[f32],
    d: usize,
    relabel: Option<RewardOverride>,
) -> Vec<f64> {
    match relabel {
        Some(o) => o.relabel(rewards, next_obs, d),
        None => rewards.iter().map(|&r| r as f64).collect(),
    }
}

/// Calibrates every critic of `run`: the BC arm's against the Monte-Carlo returns-to-go of
/// `held` (the behaviour policy's own returns, with the dataset's actions), each `Q_c`
/// against the discounted returns of its extrinsic policy run for `task_episodes` episodes in
/// the run's task (seeds `seed`, `seed + 1`, ...; the actor samples its own distribution;
/// with `task_episodes` 0 the `Q_c` critics are left out). Steps whose return-to-go is cut by
/// the end of the data (more than 1% of it left out) are not compared.
pub fn calibrate_run_critics(
    run: &LoadedRun,
    held: &Dataset,
    task_episodes: usize,
    seed: u64,
) -> Result<Vec<CriticCalibration>, CalibrationError> {
    let m = &run.manifest;
    let (d, a) = (m.obs_dim, m.act_dim);
    let relabel = m.config.relabel;
    let mut out = Vec::new();
    for critic in run.critics()? {
        // No episode to compare with: a row of NaNs would read as a broken critic.
        if critic.extrinsic.is_some() && task_episodes == 0 {
            continue;
        }
        let (gamma, horizon) = if critic.name == "value" {
            (m.config.value.gamma, Some(m.config.value.horizon))
        } else {
            (m.config.fqe.gamma, None)
        };
        let mut pairs = Pairs::default();
        let (against, episodes) = match critic.extrinsic {
            None => {
                for e in held.episodes() {
                    let next = &e.observations[d..];
                    let terminated = e.terminations.last().copied().unwrap_or(false);
                    pairs.push_episode(
                        e.observations,
                        e.actions,
                        &rewards_of(e.rewards, next, d, relabel),
                        terminated,
                        (d, a),
                        gamma,
                        horizon,
                    );
                }
                ("dataset", held.num_episodes())
            }
            Some(k) => {
                let mut task = crate::task::make(&m.task)?;
                let mut policy: Box<dyn Policy> = match &run.extrinsic[k] {
                    ExtrinsicPolicy::Sac(actor) => {
                        Box::new(SacPolicy::new(actor.clone(), false, seed))
                    }
                    ExtrinsicPolicy::Mlp(p) => Box::new(p.clone()),
                };
                for ep in 0..task_episodes as u64 {
                    let mut o = task.reset(seed.wrapping_add(ep))?;
                    policy.reset(seed.wrapping_add(ep));
                    let (mut obs, mut acts, mut next, mut rewards) =
                        (vec![], vec![], vec![], vec![]);
                    let terminated = loop {
                        let act = policy.act(&o)?;
                        let s = task.step(&act)?;
                        obs.extend(o.iter().map(|&v| v as f32));
                        acts.extend(act.iter().map(|&v| v as f32));
                        next.extend(s.obs.iter().map(|&v| v as f32));
                        rewards.push(s.reward as f32);
                        o = s.obs;
                        if s.terminated || s.truncated {
                            break s.terminated;
                        }
                    };
                    pairs.push_episode(
                        &obs,
                        &acts,
                        &rewards_of(&rewards, &next, d, relabel),
                        terminated,
                        (d, a),
                        gamma,
                        horizon,
                    );
                }
                ("task", task_episodes)
            }
        };
        let estimates = pairs.estimates(run, &critic)?;
        out.push(CriticCalibration {
            critic: critic.name.clone(),
            against: against.to_string(),
            episodes,
            calibration: calibration(&estimates, &pairs.returns),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_perfect_critic_and_a_biased_compressed_one() {
        let r = [1.0, 4.0, 2.0, 8.0, 5.0];
        let c = calibration(&r, &r);
        assert!(c.bias.abs() < 1e-12 && (c.slope - 1.0).abs() < 1e-12);
        assert!((c.rank_correlation - 1.0).abs() < 1e-12);
        let half: Vec<f64> = r.iter().map(|x| 0.5 * x + 10.0).collect();
        let c = calibration(&half, &r);
        assert!((c.slope - 0.5).abs() < 1e-12, "{}", c.slope);
        assert!((c.bias - (10.0 - 0.5 * 4.0)).abs() < 1e-12, "{}", c.bias);
        assert!((c.rank_correlation - 1.0).abs() < 1e-12);
        let reversed: Vec<f64> = r.iter().map(|x| -x).collect();
        assert!((calibration(&reversed, &r).rank_correlation + 1.0).abs() < 1e-12);
        assert!(calibration(&[1.0], &[2.0]).slope.is_nan());
        assert_eq!(ranks(&[3.0, 1.0, 3.0]), vec![2.5, 1.0, 2.5]);
    }

    #[test]
    fn returns_to_go_are_kept_only_where_complete() {
        let g = complete_returns_to_go(&[1.0, 1.0, 1.0], true, 0.5, 0.0);
        assert_eq!(g, vec![Some(1.75), Some(1.5), Some(1.0)]);
        // Truncated: 0.5^3 = 0.125 <= 0.2 at t = 0 only.
        let g = complete_returns_to_go(&[1.0, 1.0, 1.0], false, 0.5, 0.2);
        assert_eq!(g, vec![Some(1.75), None, None]);
    }
}
