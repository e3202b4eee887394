//! The planner: one MPC algorithm with switches that covers BC, MBOP, MOPP, L-MBOP, MBOP-E and
//! L-MBOP-E (SPEC.md, "Components"). At each step it rolls N trajectories of horizon H out of
//! a dynamics model from the current (latent) state, each following one arm (the BC policy or
//! an extrinsic policy) chosen by Thompson sampling, scores them by predicted rewards plus the
//! arm's terminal value, updates the arms' return statistics, and executes the first action of
//! the MPPI average of the rollouts.
//!
//! State that lives across steps (the previous plan and the bandit statistics) is the value
//! [`PlannerState`], held by the caller and reset at each episode start. What a step computed
//! comes back as a [`StepReport`] for recorders and logs.

pub mod arms;
pub mod bandit;
pub mod mppi;
pub mod throughput;

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::validation::{Checker, Real, Validate};

pub use crate::model::{DynamicsModel, ModelStep};
use crate::nn::Rows;
pub use crate::nn::ShapeError;
use crate::task::{RewardOverride, TerminationRule};
pub use arms::{ArmPolicy, ArmRows};
pub use bandit::{ArmStats, Bandit, normal_cdf};
pub use mppi::{ReturnScale, effective_sample_size, mppi_weights, scaled_returns, weighted_plan};

/// Default of [`PlannerConfig::prune_min_kept`].
pub const PRUNE_MIN_KEPT_DEFAULT: usize = 10;

fn is_default_min_kept(n: &usize) -> bool {
    *n == PRUNE_MIN_KEPT_DEFAULT
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// The planner's switches and sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerConfig {
    /// Rollouts per step, N. Valid: 1 to [`MAX_ROLLOUTS`] (and within the memory limit, see
    /// [`PlannerConfig::buffer_bytes`]). Default 100.
    pub rollouts: usize,
    /// Horizon, H. Valid: 1 to [`MAX_HORIZON`] (and within the memory limit). Default 10.
    pub horizon: usize,
    /// MPPI inverse temperature kappa, applied to returns on the scale `return_scale` says
    /// (default: in units of the step's spread of returns, so that kappa means the same on
    /// every task). Valid: finite, >= 0. Default [`KAPPA_DEFAULT`].
    pub kappa: f64,
    /// The scale MPPI's kappa applies to. Default `spread`: `(R - max R) / std(R)` over the
    /// step's kept rollouts; `raw` is the paper's form on returns in reward units.
    pub return_scale: ReturnScale,
    /// Mixing with the previous plan, beta. Valid: [0, 1]. Default 0.5.
    pub beta: f64,
    /// Mixing with the previous plan for the rollouts of the extrinsic arms (arm 1 on), when
    /// it should differ from the BC arm's `beta`. None: `beta` for every arm, the paper's
    /// Algorithm 1. A reactive extrinsic policy acts on the real s_t at h = 0, and the previous
    /// plan's action for that step was proposed on the model's prediction of it: on walker2d
    /// the -E planners lose most of their extrinsic policy's return to that mix
    /// (docs/guide/planner.md, "Why the presets are what they are"). Valid: [0, 1]. Default None here; the presets of
    /// the -E planners set 0 ([`crate::algo::TrainConfig::preset`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub extrinsic_beta: Option<f64>,
    /// Stop accumulating reward after the termination rule fires on a decoded state.
    /// Default true.
    pub stop_at_termination: bool,
    /// MOPP's pruning: keep this fraction of rollouts with the lowest maximum ensemble
    /// disagreement (None: no pruning). Valid: (0, 1]. Default None.
    pub prune_keep_fraction: Option<f64>,
    /// MOPP's pruning as its paper states it: drop the rollouts whose largest disagreement
    /// between heads over the horizon (in model-state units) exceeds this threshold L, keeping
    /// at least `prune_min_kept` rollouts (the least uncertain ones) when more would go. With
    /// `prune_keep_fraction` too, a rollout must pass both. None: no threshold. Valid:
    /// finite, >= 0. Default None.
    // This key and the next are left out of the JSON at their defaults, so that configs (and
    // the cell inputs hashed from them) of runs made before they existed stay the same.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prune_threshold: Option<f64>,
    /// The fewest rollouts `prune_threshold` leaves, N_m in MOPP's paper. Valid: >= 1.
    /// Default [`PRUNE_MIN_KEPT_DEFAULT`] (10).
    #[serde(skip_serializing_if = "is_default_min_kept")]
    pub prune_min_kept: usize,
    /// Each rollout's predicted reward is the mean over the ensemble's heads, as in MBOP's
    /// paper (its next state still comes from head `n mod K`); false: its own head's reward.
    /// No effect with one head. Default true.
    pub mean_reward_over_heads: bool,
    /// Prior std of arms with fewer than two returns (see [`Bandit`]). Valid: finite, > 0.
    /// Default 1e6.
    pub bandit_prior_std: f64,
    /// Probe rollouts every arm gets at each step before the Thompson draws share out the
    /// rest, an exploration floor that is not in the paper (at most (N - 1) / arms each; see
    /// [`Bandit::assign`]). Probes update the arms' statistics (Eq. 2) but take no part in
    /// the MPPI average, so the plan is made from the drawn rollouts alone and the spread
    /// that kappa is scaled by is theirs. Without a floor an arm whose rollout returns are
    /// narrow and below another's stops being drawn and its statistics freeze (seen on
    /// hopper-medium-replay at K_Q 3: the bandit leaves the BC arm within the first steps).
    /// Default 0, the paper's Thompson sampling; left out
    /// of the JSON at 0, so that configs made before it existed keep their cell inputs.
    #[serde(skip_serializing_if = "is_zero")]
    pub bandit_min_rollouts: usize,
    /// Seed of the planner's sampling. Default 0.
    pub seed: u64,
}

impl Validate for PlannerConfig {
    fn check(&self, c: &mut Checker) {
        c.count("rollouts", self.rollouts, 1);
        c.count_at_most(
            "rollouts",
            self.rollouts,
            MAX_ROLLOUTS,
            "a step's buffers grow with it",
        );
        c.count("horizon", self.horizon, 1);
        c.count_at_most(
            "horizon",
            self.horizon,
            MAX_HORIZON,
            "a step's buffers grow with it",
        );
        c.real("kappa", self.kappa, Real::AtLeast(0.0));
        c.real("beta", self.beta, Real::Closed(0.0, 1.0));
        if let Some(b) = self.extrinsic_beta {
            c.real("extrinsic_beta", b, Real::Closed(0.0, 1.0));
        }
        if let Some(f) = self.prune_keep_fraction {
            c.real("prune_keep_fraction", f, Real::OpenClosed(0.0, 1.0));
        }
        if let Some(l) = self.prune_threshold {
            c.real("prune_threshold", l, Real::AtLeast(0.0));
        }
        c.count("prune_min_kept", self.prune_min_kept, 1);
        c.real("bandit_prior_std", self.bandit_prior_std, Real::Above(0.0));
    }
}

impl PlannerConfig {
    /// Whether MOPP's pruning is on (by fraction or by threshold): the model must then report
    /// its heads' disagreement.
    pub fn prunes(&self) -> bool {
        self.prune_keep_fraction.is_some() || self.prune_threshold.is_some()
    }

    /// MOPP's pruning of a step's rollouts by their largest disagreement between heads: which
    /// are kept (all of them when [`Self::prunes`] is false).
    pub fn pruned(&self, max_disagreement: &[f32]) -> Vec<bool> {
        let n = max_disagreement.len();
        if !self.prunes() {
            return vec![true; n];
        }
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| max_disagreement[a].total_cmp(&max_disagreement[b]));
        let mut keep = n;
        if let Some(f) = self.prune_keep_fraction {
            keep = keep.min(((n as f64 * f.clamp(0.0, 1.0)).ceil() as usize).max(1));
        }
        if let Some(l) = self.prune_threshold {
            let below = order
                .iter()
                .take_while(|&&i| f64::from(max_disagreement[i]) <= l)
                .count();
            keep = keep.min(below.max(self.prune_min_kept.min(n)));
        }
        let mut kept = vec![false; n];
        for &i in &order[..keep] {
            kept[i] = true;
        }
        kept
    }
}

/// The most rollouts a step may plan with: far above any useful planner, low enough that no
/// size of a step's buffers overflows.
pub const MAX_ROLLOUTS: usize = 1 << 20;

/// The longest horizon a step may plan over (episodes are at most a few thousand steps).
pub const MAX_HORIZON: usize = 1 << 16;

/// The sizes that decide a planning step's buffers (see [`PlannerConfig::buffer_bytes`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanSizes {
    /// Size of a model state.
    pub state_dim: usize,
    /// Size of an observation.
    pub obs_dim: usize,
    /// Size of an action.
    pub act_dim: usize,
    /// The widest layer of any network the planner runs (model heads, arms, critics).
    pub widest_layer: usize,
    /// Rows a network call handles per rollout at most: the ensemble's heads, K_Q candidates
    /// or the value's action samples, whichever is largest.
    pub rows_per_rollout: usize,
}

impl PlannerConfig {
    /// An upper estimate of the bytes one planning step holds at once: the plans
    /// (N x H x act_dim), the rollouts' states, observations and actions with their per-arm
    /// copies, and two activation buffers of the widest layer for `rows_per_rollout` rows a
    /// rollout (f32 throughout; per-rollout returns and reports in f64). Saturates at
    /// `u64::MAX` instead of overflowing, so that any size, however large, is refused by
    /// [`Self::check_memory`] rather than wrapped to a small one.
    pub fn buffer_bytes(&self, s: &PlanSizes) -> u64 {
        let (n, sd, od, ad) = (
            self.rollouts as u64,
            s.state_dim as u64,
            s.obs_dim as u64,
            s.act_dim as u64,
        );
        let sum = |xs: &[u64]| xs.iter().fold(0u64, |a, &x| a.saturating_add(x));
        let plans = (self.horizon as u64).saturating_mul(ad);
        // z and next z, observation rows and decoded ones, prev and step actions, gathered
        // copies of all three for the arms.
        let rollout = sum(&[3 * sd, 3 * od, 3 * ad]);
        let rows = s.rows_per_rollout.max(1) as u64;
        let width = sum(&[(s.widest_layer as u64).saturating_mul(2), sd, od, 2 * ad, 1]);
        let activations = rows.saturating_mul(width);
        let per_rollout = sum(&[plans, rollout, activations]).saturating_mul(4);
        sum(&[n.saturating_mul(per_rollout), n.saturating_mul(32)])
    }
}

impl PlannerConfig {
    /// Refuses a configuration whose buffers for `episodes_at_once` concurrent episodes
    /// ([`Self::buffer_bytes`] each) exceed `limit_mb` MiB, with the estimate.
    pub fn check_memory(
        &self,
        sizes: &PlanSizes,
        episodes_at_once: usize,
        limit_mb: u64,
    ) -> Result<(), crate::validation::InvalidSetting> {
        let need = self
            .buffer_bytes(sizes)
            .saturating_mul(episodes_at_once.max(1) as u64);
        let need_mb = need.div_ceil(1 << 20);
        if need_mb <= limit_mb {
            return Ok(());
        }
        // The key furthest above its default is the one to name.
        let defaults = Self::default();
        let ratio = |v: usize, d: usize| v as f64 / d.max(1) as f64;
        let (key, value) = [
            (
                "planner.rollouts",
                ratio(self.rollouts, defaults.rollouts),
                self.rollouts,
            ),
            (
                "planner.horizon",
                ratio(self.horizon, defaults.horizon),
                self.horizon,
            ),
            (
                "arms.k_q (rows a network runs per rollout)",
                ratio(sizes.rows_per_rollout, 10),
                sizes.rows_per_rollout,
            ),
        ]
        .into_iter()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(k, _, v)| (k, v))
        .unwrap_or(("planner.rollouts", self.rollouts));
        Err(crate::validation::InvalidSetting {
            key: key.into(),
            value: value.to_string(),
            expected: format!(
                "a planner that fits the memory limit: N = {} rollouts x H = {} with {} \
                 episode(s) at once need about {need_mb} MiB of buffers, over the limit of \
                 {limit_mb} MiB (lower rollouts, horizon or threads, or raise \
                 --memory-limit-mb / memory_limit_mb)",
                self.rollouts,
                self.horizon,
                episodes_at_once.max(1)
            ),
        })
    }
}

/// The default limit on the planner's buffers of one evaluation (all episodes that run at
/// once): 4 GiB, a sixth of this project's 24 GiB reference machine.
pub const DEFAULT_MEMORY_LIMIT_MB: u64 = 4096;

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            rollouts: 100,
            horizon: 10,
            kappa: KAPPA_DEFAULT,
            return_scale: ReturnScale::Spread,
            beta: 0.5,
            extrinsic_beta: None,
            stop_at_termination: true,
            prune_keep_fraction: None,
            prune_threshold: None,
            prune_min_kept: PRUNE_MIN_KEPT_DEFAULT,
            mean_reward_over_heads: true,
            bandit_prior_std: 1e6,
            bandit_min_rollouts: 0,
            seed: 0,
        }
    }
}

/// The default MPPI temperature on spread-scaled returns (see [`PlannerConfig::kappa`]).
/// Measured on hopper-medium-expert, seed 0, 5 episodes a value (docs/guide/planner.md, "Why
/// the presets are what they are"): L-MBOP-E scored 31.8 / 33.0 / 35.1 / 91.2 / 98.3 / 94.8 at kappa 0.1 / 0.3 / 1 / 2 /
/// 3 / 5; MBOP is best with uniform weights (70.9 at raw kappa 0.1, 32.0 at 3): one kappa for
/// all variants, the one the paper's method plans with.
pub const KAPPA_DEFAULT: f64 = 3.0;

/// What lives across planning steps; the caller holds it and resets it per episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlannerState {
    /// The previous plan T_prev, H x act_dim (zeros at the episode start).
    pub prev_plan: Vec<f32>,
    /// The executed action of the previous step (zeros at the start).
    pub prev_action: Vec<f32>,
    /// The arms' statistics this episode.
    pub bandit: Bandit,
    /// The sampling generator.
    pub rng: Pcg64Mcg,
}

impl PlannerState {
    /// The state at an episode start, with its own seed.
    pub fn new(cfg: &PlannerConfig, act_dim: usize, arms: usize, episode_seed: u64) -> Self {
        Self {
            prev_plan: vec![0.0; cfg.horizon * act_dim],
            prev_action: vec![0.0; act_dim],
            bandit: Bandit::new(arms, cfg.bandit_prior_std),
            rng: Pcg64Mcg::seed_from_u64(cfg.seed ^ episode_seed.wrapping_mul(0x9e37_79b9)),
        }
    }
}

/// What one planning step computed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    /// The action executed, T'_0.
    pub action: Vec<f32>,
    /// p_t: the fraction of rollouts that followed the BC arm.
    pub p_bc: f64,
    /// P(x_b >= x_c) for each extrinsic arm (None until both arms have a variance).
    pub p_bc_ge: Vec<Option<f64>>,
    /// Each rollout's arm (0 = BC).
    pub rollout_arms: Vec<usize>,
    /// Each rollout's return (predicted rewards + terminal value).
    pub rollout_returns: Vec<f64>,
    /// Mean rollout return of each arm this step (None for an arm no rollout followed).
    pub arm_mean_returns: Vec<Option<f64>>,
    /// Mean first action of each arm's rollouts, mixed with the previous plan as the MPPI
    /// average reads it (None for an arm no rollout followed): what the executed action is
    /// compared with to say which arm it followed.
    #[serde(default)]
    pub arm_first_actions: Vec<Option<Vec<f32>>>,
    /// Whether each rollout took part in the MPPI average: not pruned, and not one of the
    /// bandit floor's probes.
    pub kept: Vec<bool>,
    /// Effective sample size of the MPPI weights.
    pub effective_sample_size: f64,
    /// The model state of the observation.
    pub latent: Vec<f32>,
}

/// The planner over a model and arms (arm 0 is the BC policy).
pub struct Planner<'a> {
    /// Settings.
    pub cfg: PlannerConfig,
    /// The dynamics model.
    pub model: &'a dyn DynamicsModel,
    /// The arms; the first is the BC arm.
    pub arms: Vec<&'a dyn ArmPolicy>,
    /// Termination rule applied to decoded states.
    pub termination: TerminationRule,
    /// Reward computed from decoded next states instead of the model's (zero-shot).
    pub reward_override: Option<RewardOverride>,
}

impl Planner<'_> {
    /// A fresh [`PlannerState`] for an episode.
    pub fn start_episode(&self, episode_seed: u64) -> PlannerState {
        PlannerState::new(
            &self.cfg,
            self.model.act_dim(),
            self.arms.len(),
            episode_seed,
        )
    }

    /// Whether rollouts need decoded observations (an arm reads them, the termination rule
    /// or a reward override looks at them).
    fn needs_observations(&self) -> bool {
        self.arms.iter().any(|a| a.reads_observations())
            || (self.cfg.stop_at_termination && self.termination != TerminationRule::Never)
            || self.reward_override.is_some()
    }

    /// Plans one step from observation `obs`, updating `state`. A [`ShapeError`] means the
    /// observation or a model does not have the sizes the planner was built with.
    pub fn plan(&self, obs: &[f32], state: &mut PlannerState) -> Result<StepReport, ShapeError> {
        let (n, h_len, a_dim) = (
            self.cfg.rollouts.max(1),
            self.cfg.horizon.max(1),
            self.model.act_dim(),
        );
        ShapeError::check("observation", obs, 1, self.model.obs_dim())?;
        ShapeError::check("previous plan", &state.prev_plan, h_len, a_dim)?;
        ShapeError::check("previous action", &state.prev_action, 1, a_dim)?;
        let z0 = self.model.encode(obs)?;
        ShapeError::check("encoded observation", &z0, 1, self.model.state_dim())?;
        // The bandit floor's probes, the first rollouts: they feed the bandit, not the plan.
        let probes = state.bandit.reserved(n, self.cfg.bandit_min_rollouts);
        let arms_of = state.bandit.assign(n, probes, &mut state.rng);
        let rows_of: Vec<Vec<usize>> = (0..self.arms.len())
            .map(|k| (0..n).filter(|&i| arms_of[i] == k).collect())
            .collect();
        let mut r = self.roll_out(obs, &z0, state, &arms_of, &rows_of)?;
        self.add_terminal_values(&mut r, &rows_of, &mut state.rng)?;
        // Bandit update with this step's returns per arm (Eq. 2).
        let arm_returns: Vec<Vec<f64>> = rows_of
            .iter()
            .map(|rows| rows.iter().map(|&i| r.returns[i]).collect())
            .collect();
        for (k, ret) in arm_returns.iter().enumerate() {
            state.bandit.arms[k].update(ret);
        }
        // Pruning ranks the drawn rollouts; the probes take no part in the average.
        let mut kept = vec![false; probes];
        kept.extend(self.cfg.pruned(&r.max_disagreement[probes..]));
        let masked: Vec<f64> = (0..n)
            .map(|i| {
                if kept[i] {
                    r.returns[i]
                } else {
                    f64::NEG_INFINITY
                }
            })
            .collect();
        let w = mppi_weights(
            &scaled_returns(&masked, self.cfg.return_scale),
            self.cfg.kappa,
        );
        let plan = weighted_plan(&w, &r.actions, h_len * a_dim);
        let arm_first_actions = rows_of
            .iter()
            .map(|rows| {
                (!rows.is_empty()).then(|| {
                    let mut mean = vec![0.0f32; a_dim];
                    for &i in rows {
                        let first = &r.actions[i * h_len * a_dim..i * h_len * a_dim + a_dim];
                        mean.iter_mut().zip(first).for_each(|(m, v)| *m += v);
                    }
                    mean.iter_mut().for_each(|m| *m /= rows.len() as f32);
                    mean
                })
            })
            .collect();
        let action = plan[..a_dim].to_vec();
        state.prev_plan = plan;
        state.prev_action = action.clone();
        Ok(StepReport {
            action,
            p_bc: arms_of.iter().filter(|&&k| k == 0).count() as f64 / n as f64,
            p_bc_ge: (1..self.arms.len())
                .map(|k| state.bandit.p_first_ge(k))
                .collect(),
            rollout_arms: arms_of,
            rollout_returns: r.returns,
            arm_mean_returns: arm_returns
                .iter()
                .map(|r| (!r.is_empty()).then(|| r.iter().sum::<f64>() / r.len() as f64))
                .collect(),
            arm_first_actions,
            kept,
            effective_sample_size: effective_sample_size(&w),
            latent: z0,
        })
    }

    /// The N rollouts over the horizon from `z0`: each rollout's arm proposes, the proposal is
    /// mixed with the previous plan, the model steps, and the rewards add up until the
    /// termination rule fires on a decoded state.
    fn roll_out(
        &self,
        obs: &[f32],
        z0: &[f32],
        state: &mut PlannerState,
        arms_of: &[usize],
        rows_of: &[Vec<usize>],
    ) -> Result<Rollouts, ShapeError> {
        let (n, h_len, a_dim) = (
            self.cfg.rollouts.max(1),
            self.cfg.horizon.max(1),
            self.model.act_dim(),
        );
        let (s_dim, o_dim) = (self.model.state_dim(), self.model.obs_dim());
        let mut r = Rollouts {
            actions: vec![0.0f32; n * h_len * a_dim],
            returns: vec![0.0f64; n],
            done: vec![false; n],
            max_disagreement: vec![0.0f32; n],
            states: Rows::repeated(z0, n),
            // At h = 0 the arms act on the real s_t (Eq. 1), not on d(e(s_t)): the
            // autoencoder's error must not reach the executed action.
            obs: self.needs_observations().then(|| Rows::repeated(obs, n)),
            prev_actions: Rows::repeated(&state.prev_action, n),
        };
        // Each rollout's mixing with the previous plan, by its arm (arm 0 is the BC arm).
        let beta_of: Vec<f32> = arms_of
            .iter()
            .map(|&k| match (k, self.cfg.extrinsic_beta) {
                (1.., Some(b)) => b as f32,
                _ => self.cfg.beta as f32,
            })
            .collect();
        for h in 0..h_len {
            let mut step_actions = self.propose(&r, rows_of, &mut state.rng)?;
            // A[n,h] = (1 - beta) a_h + beta T_prev[min(h + 1, H - 1)]
            let shifted = &state.prev_plan
                [(h + 1).min(h_len - 1) * a_dim..((h + 1).min(h_len - 1) + 1) * a_dim];
            for (i, (row, &beta)) in step_actions.iter_mut().zip(&beta_of).enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = (1.0 - beta) * *v + beta * shifted[j];
                    r.actions[(i * h_len + h) * a_dim + j] = *v;
                }
            }
            let out = self.model.step(&r.states, &step_actions)?;
            out.next_states()
                .expect_shape("model next states", n, s_dim)?;
            let next_obs = match r.obs {
                Some(_) => {
                    let o = self.model.decode(out.next_states())?;
                    o.expect_shape("decoded states", n, o_dim)?;
                    Some(o)
                }
                None => None,
            };
            for i in 0..n {
                if r.done[i] {
                    continue;
                }
                let row = || -> Vec<f64> {
                    let o = next_obs.as_ref().and_then(|o| o.row(i)).unwrap_or_default();
                    o.iter().map(|&x| x as f64).collect()
                };
                let mut reward = out.rewards()[i] as f64;
                if let Some(o) = self.reward_override {
                    reward = o.apply(reward, &row());
                }
                r.returns[i] += reward;
                r.max_disagreement[i] = r.max_disagreement[i].max(out.disagreement()[i]);
                if self.cfg.stop_at_termination && next_obs.is_some() {
                    r.done[i] = self.termination.is_terminal(&row());
                }
            }
            r.states = out.into_next_states();
            r.obs = next_obs;
            r.prev_actions = step_actions;
        }
        Ok(r)
    }

    /// Each arm's proposals for its rollouts at the rollouts' current states, one row per
    /// rollout.
    fn propose(
        &self,
        r: &Rollouts,
        rows_of: &[Vec<usize>],
        rng: &mut Pcg64Mcg,
    ) -> Result<Rows, ShapeError> {
        let mut step_actions = Rows::zeros(r.returns.len(), self.model.act_dim());
        for (k, arm) in self.arms.iter().enumerate() {
            let rows = &rows_of[k];
            if rows.is_empty() {
                continue;
            }
            let input = Gathered::of(r, rows)?;
            let proposed = arm.propose(input.rows()?, rng)?;
            step_actions.scatter(rows, &proposed)?;
        }
        Ok(step_actions)
    }

    /// Adds the terminal values of the rollouts that did not terminate, from their own arm,
    /// with each rollout's last action as the previous action (MBOP's BC reads it).
    fn add_terminal_values(
        &self,
        r: &mut Rollouts,
        rows_of: &[Vec<usize>],
        rng: &mut Pcg64Mcg,
    ) -> Result<(), ShapeError> {
        for (k, arm) in self.arms.iter().enumerate() {
            let rows: Vec<usize> = rows_of[k].iter().copied().filter(|&i| !r.done[i]).collect();
            if rows.is_empty() {
                continue;
            }
            let v = arm.value(Gathered::of(r, &rows)?.rows()?, rng)?;
            ShapeError::check("terminal values", &v, rows.len(), 1)?;
            for (j, &i) in rows.iter().enumerate() {
                r.returns[i] += v[j] as f64;
            }
        }
        Ok(())
    }
}

/// The rollouts of one planning step as they go.
struct Rollouts {
    /// Every rollout's mixed actions, N x H x action size.
    actions: Vec<f32>,
    /// Returns so far.
    returns: Vec<f64>,
    /// Whether each rollout has terminated.
    done: Vec<bool>,
    /// Each rollout's largest disagreement between heads so far.
    max_disagreement: Vec<f32>,
    /// Current model states, one row a rollout.
    states: Rows,
    /// Current (decoded) observations; None when nothing reads them.
    obs: Option<Rows>,
    /// Each rollout's last action.
    prev_actions: Rows,
}

/// Rows `idx` of [`Rollouts`], owned, for an arm's [`ArmRows`].
struct Gathered {
    states: Rows,
    obs: Option<Rows>,
    prev_actions: Rows,
}

impl Gathered {
    fn of(r: &Rollouts, idx: &[usize]) -> Result<Self, ShapeError> {
        Ok(Self {
            states: r.states.gather(idx)?,
            obs: r.obs.as_ref().map(|o| o.gather(idx)).transpose()?,
            prev_actions: r.prev_actions.gather(idx)?,
        })
    }

    fn rows(&self) -> Result<ArmRows<'_>, ShapeError> {
        ArmRows::new(&self.states, self.obs.as_ref(), &self.prev_actions)
    }
}

#[cfg(test)]
mod tests;
