//! The six algorithms as presets of one pipeline (SPEC.md, "Variants"): which models a run
//! trains, which arms its planner gets, and the resolved configuration that a run saves.
//!
//! | algo | dynamics model | BC arm reads | BC terminal value | extrinsic arms | other |
//! |---|---|---|---|---|---|
//! | `bc` | none (acts with the BC mean) | standardised s | - | - | - |
//! | `mbop` | observation ensemble | (s, a_prev) | truncated return | - | plain samples |
//! | `mopp` | observation ensemble | (s, a_prev) | FQE Q_b on s | - | max-Q over K_Q = 10 with Q_b, boosted sigma_M, pruning |
//! | `l-mbop` | latent | z | FQE Q_b | - | max-Q over K_Q = 3 |
//! | `mbop-e` | observation ensemble | (s, a_prev) | FQE Q_b on s | SAC actors, FQE Q_c on s | bandit, max-Q over K_Q = 3 |
//! | `l-mbop-e` | latent | z | FQE Q_b | SAC actors, FQE Q_c on z | bandit, max-Q over K_Q = 3 |
//!
//! MBOP-E uses FQE values for both of its arms (not MBOP's truncated return) so that the bandit
//! compares returns of the same kind. MOPP ranks its max-Q candidates with an FQE critic, as
//! its paper does ("an offline-evaluated Q function"); MBOP keeps its truncated-return value.
//! Two config keys swap parts between the variants for the component-swap study
//! (`experiments/component_swap.toml`): `bc_previous_action` (what the BC reads) and
//! `bc_critic` (the BC arm's critic, see `Algo::bc_critic`). `bc_heads` gives the planners'
//! BC K heads, as MBOP's paper has it (`experiments/bc_heads.toml`).

pub mod agent;
pub mod checkpoint;
pub mod component_swap;
pub mod reference;
pub mod train;

use serde::{Deserialize, Serialize};

use crate::model::ensemble::EnsembleConfig;
use crate::model::fit::FitConfig;
use crate::model::fqe::FqeConfig;
use crate::model::latent::LatentConfig;
use crate::planner::{PlanSizes, PlannerConfig};
use crate::task::RewardOverride;
use crate::validation::{Checker, Real, Validate};

/// One of the six variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Behaviour cloning: the BC policy's mean, no planning.
    Bc,
    /// MBOP (Argenson & Dulac-Arnold 2021).
    Mbop,
    /// MOPP (Zhan et al. 2022): MBOP with variance boosting, max-Q sampling and pruning.
    Mopp,
    /// L-MBOP: the latent model with the BC arm only.
    #[serde(rename = "l-mbop")]
    LMbop,
    /// MBOP-E: the observation-space model with the bandit over BC and extrinsic arms.
    #[serde(rename = "mbop-e")]
    MbopE,
    /// L-MBOP-E: the paper's method.
    #[serde(rename = "l-mbop-e")]
    LMbopE,
}

/// Every algorithm, in the paper's order.
pub const ALGOS: [Algo; 6] = [
    Algo::Bc,
    Algo::Mbop,
    Algo::Mopp,
    Algo::LMbop,
    Algo::MbopE,
    Algo::LMbopE,
];

impl Algo {
    /// The command-line name (`l-mbop-e`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Bc => "bc",
            Self::Mbop => "mbop",
            Self::Mopp => "mopp",
            Self::LMbop => "l-mbop",
            Self::MbopE => "mbop-e",
            Self::LMbopE => "l-mbop-e",
        }
    }

    /// Parses a command-line name.
    pub fn from_name(name: &str) -> Option<Self> {
        ALGOS.into_iter().find(|a| a.name() == name)
    }

    /// Plans in the latent space.
    pub fn latent(self) -> bool {
        matches!(self, Self::LMbop | Self::LMbopE)
    }

    /// Whether the BC of a run with `cfg` reads the previous action (see
    /// [`TrainConfig::bc_previous_action`]).
    pub fn bc_reads_previous_action(self, cfg: &TrainConfig) -> bool {
        cfg.bc_previous_action.unwrap_or(self.observation_model())
    }

    /// Plans with MBOP's observation-space ensemble.
    pub fn observation_model(self) -> bool {
        matches!(self, Self::Mbop | Self::Mopp | Self::MbopE)
    }

    /// Uses extrinsic policies (one bandit arm each); they are required.
    pub fn extrinsic(self) -> bool {
        matches!(self, Self::MbopE | Self::LMbopE)
    }

    /// The BC arm's critic of a run with `cfg`: [`TrainConfig::bc_critic`], else the
    /// algorithm's own (MBOP's truncated-return regression for `mbop`, FQE's Q_b for the other
    /// planners); None for `bc`, which plans nothing.
    pub fn bc_critic(self, cfg: &TrainConfig) -> Option<BcCritic> {
        match self {
            Self::Bc => None,
            Self::Mbop => Some(cfg.bc_critic.unwrap_or(BcCritic::TruncatedReturn)),
            Self::Mopp | Self::LMbop | Self::MbopE | Self::LMbopE => {
                Some(cfg.bc_critic.unwrap_or(BcCritic::Fqe))
            }
        }
    }

    /// The BC arm's terminal value is MBOP's truncated-return regression (stage `value`).
    pub fn truncated_value(self, cfg: &TrainConfig) -> bool {
        self.bc_critic(cfg) == Some(BcCritic::TruncatedReturn)
    }

    /// The BC arm's terminal value is FQE's Q_b (stage `q_b`).
    pub fn fqe_value(self, cfg: &TrainConfig) -> bool {
        self.bc_critic(cfg) == Some(BcCritic::Fqe)
    }

    /// The stage of the BC arm's critic: `value` (MBOP's truncated return) or `q_b` (FQE).
    pub fn bc_critic_stage(self, cfg: &TrainConfig) -> &'static str {
        if self.truncated_value(cfg) {
            "value"
        } else {
            "q_b"
        }
    }
}

/// The critic that gives the BC arm's rollouts their terminal value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum BcCritic {
    /// MBOP's regression of the truncated return on (x_t, a_t) ([`TruncatedValueConfig`]).
    TruncatedReturn,
    /// FQE's Q_b of the behaviour policy ([`FqeConfig`]).
    Fqe,
}

impl std::fmt::Display for Algo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// MBOP's truncated-return value: a regression of `sum_{k < horizon} gamma^k r_{t+k}`
/// (inside the episode) on (s_t, a_t).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TruncatedValueConfig {
    /// Steps summed. Valid: >= 1. Default 10.
    pub horizon: usize,
    /// Discount inside the sum. Valid: [0, 1]. Default 0.99.
    pub gamma: f64,
    /// Fitting.
    pub fit: FitConfig,
}

impl Validate for TruncatedValueConfig {
    fn check(&self, c: &mut Checker) {
        c.count("horizon", self.horizon, 1);
        c.real("gamma", self.gamma, Real::Closed(0.0, 1.0));
        c.section("fit", &self.fit);
    }
}

impl Default for TruncatedValueConfig {
    fn default() -> Self {
        Self {
            horizon: 10,
            gamma: 0.99,
            fit: FitConfig::default(),
        }
    }
}

/// Settings of the planner's arms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// Candidate actions per BC proposal, K_Q: the one of highest Q_b is kept (1: plain
    /// samples, no critic call). Valid: >= 1. Default 3, measured where planning matters
    /// (docs/guide/planner.md, "Why the presets are what they are"): L-MBOP-E on
    /// hopper-medium-expert, 3 seeds x 10 episodes, 93.8 at K_Q 3 against 81.8 at K_Q 1 (one
    /// seed's BC arm left the expert mode); K_Q 10 gains no more there and loses 7 points on
    /// medium-replay. The `mbop`
    /// preset keeps 1, MBOP's plain BC samples (its paper's; its truncated-return value was not
    /// measured as a ranker), and `bc` plans nothing.
    pub k_q: usize,
    /// Scale of the BC proposals' standard deviation, sigma_M (0: the BC mean). Valid: finite,
    /// >= 0. Default 1.0.
    pub sigma_m: f64,
    /// Actions averaged in each terminal value `V(z) = mean_k Q(z, a_k)`. Valid: >= 1.
    /// Default 4.
    pub value_samples: usize,
}

impl Validate for ArmConfig {
    fn check(&self, c: &mut Checker) {
        c.count("k_q", self.k_q, 1);
        c.count_at_most(
            "k_q",
            self.k_q,
            crate::planner::MAX_ROLLOUTS,
            "a step's buffers grow with it",
        );
        c.real("sigma_m", self.sigma_m, Real::AtLeast(0.0));
        c.count("value_samples", self.value_samples, 1);
    }
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            k_q: 3,
            sigma_m: 1.0,
            value_samples: 4,
        }
    }
}

/// The held-out split of one group of stages, apart from the others' (see
/// [`TrainConfig::stage_split_seeds`]).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(default, deny_unknown_fields)]
pub struct StageSplitSeeds {
    /// The model: the latent model or the observation ensemble.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<u64>,
    /// The BC policy (every head).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bc: Option<u64>,
    /// The critics: MBOP's truncated-return value, Q_b and every Q_c.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub critics: Option<u64>,
}

impl StageSplitSeeds {
    /// True when no stage has a split of its own.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }
}

/// A group of training stages that share a held-out split unless
/// [`TrainConfig::stage_split_seeds`] parts them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplitStage {
    /// The latent model or the observation ensemble.
    Model,
    /// The BC policy.
    Bc,
    /// The truncated-return value, Q_b and Q_c.
    Critics,
}

/// Everything a run is trained and planned with; saved resolved in the run directory.
/// Sections absent from a config file keep the algorithm's preset ([`TrainConfig::preset`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of every model's initialisation, batches and (unless `split_seed` is set) held-out
    /// split (it overrides `latent.seed`), and of the planner. Default 0.
    pub seed: u64,
    /// Seed of which episodes every fit holds out for validation (left out of its training,
    /// used for its early stopping, and the held-out episodes of `model-report`), but the
    /// fits that `stage_split_seeds` parts off: None (the default) is `seed`. Held fixed while
    /// `seed` varies, runs differ only in their initialisation and batches, which separates
    /// the two sources of spread over seeds. Absent from saved configs when unset, so that runs
    /// saved before it existed still match.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub split_seed: Option<u64>,
    /// Per-stage overrides of `split_seed`, to tell which stage's held-out episodes carry the
    /// spread a split causes (each unset: `split_seed`, else `seed`). Default none. Absent
    /// from saved configs when unset.
    #[serde(skip_serializing_if = "StageSplitSeeds::is_empty")]
    pub stage_split_seeds: StageSplitSeeds,
    /// Rewards of the critics' targets recomputed from the next observation (New-Q):
    /// `hopper-jump` or none. Default none.
    pub relabel: Option<RewardOverride>,
    /// The latent model (latent variants).
    pub latent: LatentConfig,
    /// The observation-space ensemble (MBOP variants).
    pub ensemble: EnsembleConfig,
    /// The BC policy fit (Gaussian likelihood).
    pub bc: FitConfig,
    /// Whether the BC reads the previous action beside the state, `f_b(x, a_prev)`: None (the
    /// default) is the algorithm's choice (MBOP, MOPP and MBOP-E yes, the latent variants no);
    /// `true` on a latent variant gives `f_b(z, a_prev)`, for the component-swap study.
    /// Not for `bc`, which acts without a planner.
    pub bc_previous_action: Option<bool>,
    /// The BC arm's critic, `truncated-return` (MBOP's) or `fqe`: None (the default) is the
    /// algorithm's choice (`mbop` truncated-return, the other planners FQE); set, it swaps the
    /// critic between the variants, for the component-swap study. Not for `bc`. Absent from
    /// saved configs when unset, so that runs saved before it existed still match.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bc_critic: Option<BcCritic>,
    /// Heads of the planners' BC policy: K networks fitted alike but for their initialisation
    /// and batch order, rollout n of the BC arm proposing with head n mod K (MBOP's BC
    /// ensemble: its paper's f_b is K networks used as its dynamics heads are). None (the
    /// default) is one network. Valid: 1..=16. Not for `bc`, which acts with one policy.
    /// Absent from saved configs when unset, so that runs saved before it existed still match.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bc_heads: Option<usize>,
    /// MBOP's truncated-return value.
    pub value: TruncatedValueConfig,
    /// FQE critics Q_b and Q_c.
    pub fqe: FqeConfig,
    /// Planner sizes and switches.
    pub planner: PlannerConfig,
    /// Arm settings.
    pub arms: ArmConfig,
}

impl Validate for TrainConfig {
    /// Every section, used by the algorithm or not: all of them are saved in `run.json`.
    fn check(&self, c: &mut Checker) {
        c.section("latent", &self.latent);
        c.section("ensemble", &self.ensemble);
        c.section("bc", &self.bc);
        c.section("value", &self.value);
        c.section("fqe", &self.fqe);
        c.section("planner", &self.planner);
        c.section("arms", &self.arms);
        if let Some(k) = self.bc_heads
            && !(1..=16).contains(&k)
        {
            c.other("bc_heads", k.to_string(), "1 to 16 heads");
        }
        // Only the BC acts with a fixed std; elsewhere the key would be silently ignored.
        for (section, fit) in [
            ("ensemble.fit", &self.ensemble.fit),
            ("value.fit", &self.value.fit),
        ] {
            if let Some(sd) = fit.fixed_std {
                c.other(
                    &format!("{section}.fixed_std"),
                    sd.to_string(),
                    "absent: only [bc] fits a fixed-std policy",
                );
            }
            if fit.squash_mean {
                c.other(
                    &format!("{section}.squash_mean"),
                    "true".into(),
                    "false: only [bc] squashes its mean",
                );
            }
            if fit.raw_inputs {
                c.other(
                    &format!("{section}.raw_inputs"),
                    "true".into(),
                    "false: only [bc] reads raw observations",
                );
            }
        }
    }
}

impl TrainConfig {
    /// The defaults of `algo`: the planners with an FQE Q_b keep the best of K_Q = 3 BC
    /// samples by it (the tuned default), `mbop` plain samples as its paper does (K_Q = 1);
    /// MOPP boosts sigma_M to 1.5, picks max-Q over K_Q = 10 with its FQE critic and prunes
    /// the 10% of rollouts with the highest ensemble disagreement; `bc` fits its policy's mean
    /// by MSE (`bc.fixed_std = 0.2`); the -E planners' extrinsic arms do not mix
    /// with the previous plan (`planner.extrinsic_beta = 0`; the BC arm keeps beta).
    pub fn preset(algo: Algo) -> Self {
        let mut c = Self::default();
        match algo {
            Algo::Mopp => {
                c.arms.k_q = 10;
                c.arms.sigma_m = 1.5;
                c.planner.prune_keep_fraction = Some(0.9);
            }
            // The BC alone acts with its mean, fitted by MSE (d3rlpy's and MBOP's loss): over
            // ten or more training seeds on every hopper quality it is level with or above
            // d3rlpy's BC and the beta-NLL 0.5 it replaced (docs/history/notebook-2026-12.md "Planners that plan":
            // random 3.7 against d3rlpy's 3.7 and the beta-NLL's 2.5, medium-replay 13.0 /
            // 12.8 / 11.8). The std only matters where it samples. The planners keep the plain
            // likelihood they were measured with.
            Algo::Bc => {
                c.bc.fixed_std = Some(0.2);
                // It plans nothing; 1 keeps its config free of a setting it does not use.
                c.arms.k_q = 1;
            }
            // The paper mixes every arm's rollouts with the previous plan (Algorithm 1, line
            // 11); mixed, a better extrinsic policy's return is mostly lost (docs/history/notebook-2026-12.md, "Mixing
            // with the previous plan": walker2d-random L-MBOP-E 5.8 against 22.9 unmixed,
            // 3 seeds; no loss where the BC arm leads). `extrinsic_beta = 0.5` is the paper's.
            Algo::MbopE | Algo::LMbopE => c.planner.extrinsic_beta = Some(0.0),
            // MBOP's paper proposes plain BC samples; K_Q 3 was measured with FQE's Q_b as
            // the ranker, not MBOP's truncated-return value.
            Algo::Mbop => c.arms.k_q = 1,
            Algo::LMbop => {}
        }
        c
    }

    /// The config as `algo` reads it: the model section it never trains at its defaults (the
    /// latent model but for the latent planners, the observation ensemble but for MBOP, MOPP
    /// and MBOP-E; `bc` trains neither). Two configs whose forms here agree train the same
    /// run, so that a shared layer's `latent` does not mark an MBOP cell as changed, nor its
    /// `ensemble` an L-MBOP one.
    pub fn as_read_by(&self, algo: Algo) -> Self {
        let mut c = self.clone();
        if !algo.latent() {
            c.latent = LatentConfig::default();
        }
        if !algo.observation_model() {
            c.ensemble = EnsembleConfig::default();
        }
        c
    }

    /// The preset of `algo` with the keys of a TOML document laid over it (tables merge key
    /// by key), validated ([`Validate`]). Unknown keys are rejected with the list of valid
    /// ones; a value of the wrong type with its line and key.
    pub fn from_toml(algo: Algo, text: &str, what: &str) -> Result<Self, ConfigError> {
        let parse = |detail: String| ConfigError::Parse {
            what: what.to_string(),
            detail,
        };
        // Read the document alone first: its errors then carry the line, the column and the
        // key, which the merged table no longer knows.
        toml::from_str::<Self>(text).map_err(|e| parse(e.to_string().trim_end().to_string()))?;
        let over: toml::Table = text
            .parse()
            .map_err(|e| parse(format!("not valid TOML: {e}")))?;
        Self::from_table(algo, over, what)
    }

    /// [`Self::from_toml`] from keys already parsed (an experiment's layers merged): laid over
    /// `algo`'s preset, resolved and checked, with no text in between.
    pub fn from_table(algo: Algo, over: toml::Table, what: &str) -> Result<Self, ConfigError> {
        let parse = |detail: String| ConfigError::Parse {
            what: what.to_string(),
            detail,
        };
        let mut base = toml::Table::try_from(Self::preset(algo))
            .map_err(|e| parse(format!("preset of {algo}: {e}")))?;
        merge(&mut base, over);
        let mut cfg: Self = toml::Value::Table(base)
            .try_into()
            .map_err(|e: toml::de::Error| parse(e.message().to_string()))?;
        cfg.resolve();
        cfg.validate().map_err(|settings| ConfigError::Settings {
            what: Some(what.to_string()),
            settings,
        })?;
        Ok(cfg)
    }

    /// The sizes that decide the planner's buffers for a run of `algo` on `obs_dim`
    /// observations and `act_dim` actions (the extrinsic actors' layers are taken to be no
    /// wider than the widest configured one, 256 at least, as the reference SAC actors are).
    pub fn plan_sizes(&self, algo: Algo, obs_dim: usize, act_dim: usize) -> PlanSizes {
        let model_hidden: &[usize] = if algo.latent() {
            &self.latent.hidden
        } else {
            &self.ensemble.fit.hidden
        };
        let critic_hidden: &[usize] = if algo.truncated_value(self) {
            &self.value.fit.hidden
        } else {
            &self.fqe.hidden
        };
        let widest = model_hidden
            .iter()
            .chain(&self.bc.hidden)
            .chain(critic_hidden)
            .copied()
            .chain([obs_dim, act_dim, if algo.extrinsic() { 256 } else { 0 }])
            .max()
            .unwrap_or(0);
        let heads = if algo.latent() {
            self.latent.heads
        } else {
            self.ensemble.heads
        };
        PlanSizes {
            state_dim: if algo.latent() {
                self.latent.latent_dim
            } else {
                obs_dim
            },
            obs_dim,
            act_dim,
            widest_layer: widest,
            rows_per_rollout: heads.max(self.arms.k_q).max(self.arms.value_samples),
        }
    }

    /// Heads of the BC policy (see [`TrainConfig::bc_heads`]).
    pub fn bc_head_count(&self) -> usize {
        self.bc_heads.unwrap_or(1)
    }

    /// The seed of the held-out split every fit uses: `split_seed`, else `seed`.
    pub fn held_out_seed(&self) -> u64 {
        self.split_seed.unwrap_or(self.seed)
    }

    /// The episodes of `data` that every fit of a run at this config holds out (when no stage
    /// asks for its own split): the ones a model report or contest measures on.
    pub fn held_out_episodes(&self, data: &crate::dataset::Dataset) -> crate::dataset::Dataset {
        data.split(self.latent.validation_fraction, self.held_out_seed())
            .1
    }

    /// The split seed a stage asked for beyond the run's own: its `stage_split_seeds` entry,
    /// else `split_seed` (None: the stage holds out the episodes of `seed`).
    pub fn stage_split_override(&self, stage: SplitStage) -> Option<u64> {
        let own = match stage {
            SplitStage::Model => self.stage_split_seeds.model,
            SplitStage::Bc => self.stage_split_seeds.bc,
            SplitStage::Critics => self.stage_split_seeds.critics,
        };
        own.or(self.split_seed)
    }

    /// The seed of the held-out split `stage` fits with.
    pub fn stage_held_out_seed(&self, stage: SplitStage) -> u64 {
        self.stage_split_override(stage).unwrap_or(self.seed)
    }

    /// Applies the top-level seeds where sub-configs carry their own, and reads
    /// `bc.fixed_std = 0` as unset.
    pub fn resolve(&mut self) {
        // `bc.fixed_std = 0` is how a file takes back the `bc` preset's fixed std (TOML has
        // no "unset"): the Gaussian likelihood fits sigma again, and the key drops out of the
        // config as if never set.
        if self.bc.fixed_std == Some(0.0) {
            self.bc.fixed_std = None;
        }
        self.latent.seed = self.seed;
        self.latent.split_seed = self.stage_split_override(SplitStage::Model);
        self.planner.seed = self.seed;
    }
}

/// A training configuration, or a run's inputs, that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The keys cannot be read as a configuration (an unknown key, a value of the wrong type).
    #[error("{what}: {detail}")]
    Parse {
        /// Where the keys came from (a file, an experiment's cell).
        what: String,
        /// What is wrong.
        detail: String,
    },
    /// Settings outside their valid ranges.
    #[error("{}{settings}", .what.as_ref().map(|w| format!("{w}: ")).unwrap_or_default())]
    Settings {
        /// Where the settings came from, when known.
        what: Option<String>,
        /// Every setting outside its range.
        settings: crate::validation::InvalidSettings,
    },
    /// Inputs that do not go together (an algorithm and its extrinsic policies, their sizes
    /// and the dataset's, the planner's buffers and the memory limit).
    #[error("{0}")]
    Inputs(String),
}

/// `layers` laid over each other in order (see [`merge`]).
pub fn merged(layers: &[&toml::Table]) -> toml::Table {
    let mut out = toml::Table::new();
    for l in layers {
        merge(&mut out, (*l).clone());
    }
    out
}

/// Lays `over` on `base`, tables merged key by key (config files over presets, experiment
/// layers over each other).
pub fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod preset_tests {
    use super::*;

    #[test]
    fn names_round_trip_and_presets_differ() {
        for a in ALGOS {
            assert_eq!(Algo::from_name(a.name()), Some(a));
            let json = serde_json::to_string(&a).expect("json");
            assert_eq!(json, format!("\"{}\"", a.name()));
        }
        assert_eq!(TrainConfig::preset(Algo::Mbop).arms.k_q, 1);
        assert_eq!(TrainConfig::preset(Algo::Bc).arms.k_q, 1);
        for a in [Algo::LMbop, Algo::MbopE, Algo::LMbopE] {
            assert_eq!(TrainConfig::preset(a).arms.k_q, 3, "{a}");
        }
        assert_eq!(TrainConfig::preset(Algo::Mopp).arms.k_q, 10);
        assert!(
            TrainConfig::preset(Algo::Mopp)
                .planner
                .prune_keep_fraction
                .is_some()
        );
    }

    #[test]
    fn the_shipped_defaults_file_is_the_default_config() {
        let text = include_str!("../../experiments/planner_defaults.toml");
        for a in ALGOS {
            TrainConfig::from_toml(a, text, "planner_defaults.toml").expect("parses");
        }
        let c = TrainConfig::from_toml(Algo::LMbopE, text, "planner_defaults.toml").expect("ok");
        assert_eq!(c, TrainConfig::preset(Algo::LMbopE));
    }

    /// The BC alone fits an MSE mean with a fixed std; the planners' BC arms keep the
    /// Gaussian likelihood (their configs, and the cache keys hashed from them, unchanged),
    /// and `fixed_std = 0` gives the BC the likelihood back.
    #[test]
    fn only_the_bc_preset_fixes_its_std_and_zero_takes_it_back() {
        assert_eq!(TrainConfig::preset(Algo::Bc).bc.fixed_std, Some(0.2));
        for a in ALGOS.into_iter().filter(|&a| a != Algo::Bc) {
            let c = TrainConfig::preset(a);
            assert_eq!(c.bc.fixed_std, None, "{a}");
            let json = serde_json::to_string(&c).expect("json");
            assert!(!json.contains("fixed_std"), "{a}: {json}");
        }
        let c =
            TrainConfig::from_toml(Algo::Bc, "[bc]\nfixed_std = 0.0\n", "x.toml").expect("valid");
        assert_eq!(c.bc.fixed_std, None);
        assert_eq!(c.bc, TrainConfig::default().bc);
        let c =
            TrainConfig::from_toml(Algo::Bc, "[bc]\nfixed_std = 0.5\n", "x.toml").expect("valid");
        assert_eq!(c.bc.fixed_std, Some(0.5));
        let e = TrainConfig::from_toml(Algo::Bc, "[bc]\nfixed_std = 0.001\n", "x.toml")
            .expect_err("below the range")
            .to_string();
        assert!(e.contains("fixed_std"), "{e}");
    }

    #[test]
    fn toml_overrides_merge_and_unknown_keys_are_named() {
        let c = TrainConfig::from_toml(
            Algo::Mopp,
            "seed = 4\n[planner]\nhorizon = 5\n[arms]\nk_q = 3\n",
            "x.toml",
        )
        .expect("valid");
        assert_eq!((c.planner.horizon, c.arms.k_q, c.latent.seed), (5, 3, 4));
        assert_eq!(
            c.arms.sigma_m, 1.5,
            "the preset survives where not overridden"
        );
        assert_eq!(c.planner.prune_keep_fraction, Some(0.9));
        let e = TrainConfig::from_toml(Algo::Bc, "[planner]\nhorizn = 5\n", "x.toml")
            .expect_err("unknown key")
            .to_string();
        assert!(
            e.contains("x.toml") && e.contains("horizn") && e.contains("horizon"),
            "{e}"
        );
        let e = TrainConfig::from_toml(Algo::Bc, "sede = 1\n", "y.toml")
            .expect_err("unknown")
            .to_string();
        assert!(e.contains("sede") && e.contains("seed"), "{e}");
    }
}
