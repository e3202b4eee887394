//! What a cell's result depends on: its resolved training config, its data, its extrinsic
//! policies and its evaluation settings, with a key (a hash of all four). A finished cell whose
//! stored inputs differ from what the experiment file makes of it now is *changed*: the runner
//! refuses to go on (or reruns it, with `--rerun-changed`), and the report leaves it out of
//! the table, naming it.

use serde::{Deserialize, Serialize};

use crate::algo::{Algo, TrainConfig};
use crate::task::RewardOverride;

/// A cell's dataset as it was trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInputs {
    /// The `[[datasets]]` name.
    pub name: String,
    /// Its files, as the experiment file gives them.
    pub paths: Vec<String>,
    /// Transitions after subsampling (`dataset.size`).
    pub transitions: usize,
    /// [`crate::algo::train::data_fingerprint`] of those transitions.
    pub fingerprint: String,
}

/// One extrinsic policy of a cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExtrinsicInputs {
    /// The `[[extrinsic]]` name.
    pub name: String,
    /// Its file, as the experiment file gives it.
    pub path: String,
    /// FNV-1a of the actor's weights.
    pub fingerprint: String,
}

/// The evaluation settings that shape a cell's scores (not `threads` or the memory limit,
/// which change how fast, not what).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalInputs {
    /// Episodes.
    pub episodes: usize,
    /// Seed of the first episode.
    pub seed: u64,
    /// Steps per episode at most (None: the task's limit).
    pub max_steps: Option<usize>,
    /// The reward scored with.
    pub reward: Option<RewardOverride>,
    /// Whether the rollouts plan with it.
    pub reward_in_rollouts: bool,
}

/// Everything a cell's result depends on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellInputs {
    /// The resolved training configuration.
    pub config: TrainConfig,
    /// The data.
    pub dataset: DatasetInputs,
    /// The extrinsic policies, one bandit arm each.
    pub extrinsic: Vec<ExtrinsicInputs>,
    /// The evaluation settings.
    pub eval: EvalInputs,
    /// FNV-1a of the four above.
    pub key: String,
}

impl CellInputs {
    /// The inputs with their key computed, the config in its [`canonical_config`] form.
    pub fn new(
        config: TrainConfig,
        dataset: DatasetInputs,
        extrinsic: Vec<ExtrinsicInputs>,
        eval: EvalInputs,
    ) -> Self {
        let mut c = Self {
            config: canonical_config(config),
            dataset,
            extrinsic,
            eval,
            key: String::new(),
        };
        c.key = format!(
            "{:016x}",
            crate::algo::train::fnv1a(
                serde_json::to_string(&(&c.config, &c.dataset, &c.extrinsic, &c.eval))
                    .unwrap_or_default()
                    .as_bytes()
            )
        );
        c
    }

    /// The inputs as a cell of `algo` reads them: the config in its
    /// [`TrainConfig::as_read_by`] form, no key (it hashes the config as stored).
    fn as_read_by(&self, algo: Algo) -> Self {
        Self {
            config: self.config.as_read_by(algo),
            key: String::new(),
            ..self.clone()
        }
    }

    /// Whether a cell of `algo` stored with these inputs is the cell `now` makes: equal but
    /// for the sections `algo` never reads (a result kept across a change of the latent
    /// default is still an MBOP cell's).
    pub fn matches(&self, now: &Self, algo: Algo) -> bool {
        self.as_read_by(algo) == now.as_read_by(algo)
    }

    /// The keys that differ from `now` (`config.planner.kappa: 3.0 -> 2.0`) in a cell of
    /// `algo`, the key itself and the sections `algo` never reads left out.
    pub fn changes(&self, now: &Self, algo: Algo) -> Vec<String> {
        crate::diff::differing_keys(&self.as_read_by(algo), &now.as_read_by(algo))
    }

    /// Whether the trained run is still valid for `now`: only evaluation settings changed.
    pub fn same_training(&self, now: &Self, algo: Algo) -> bool {
        self.config.as_read_by(algo) == now.config.as_read_by(algo)
            && self.dataset == now.dataset
            && self.extrinsic == now.extrinsic
    }
}

/// A config as cell inputs hold it: an `extrinsic_beta` equal to `beta` is the same planner as
/// none (every arm mixes alike) and is stored as absent, so that a cell that spells the paper's
/// mix out matches one measured before the key existed.
pub fn canonical_config(mut config: TrainConfig) -> TrainConfig {
    if config.planner.extrinsic_beta == Some(config.planner.beta) {
        config.planner.extrinsic_beta = None;
    }
    config
}

/// A finished cell that no longer matches the experiment file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChangedCell {
    /// The cell's id.
    pub cell: String,
    /// What differs, `key: STORED -> NOW`; a result written before inputs were recorded says
    /// so.
    pub changes: Vec<String>,
    /// Whether its trained run must go too (the training inputs changed or are unknown).
    pub retrain: bool,
}

/// The changed-cell list as a message: each cell with at most `per_cell` of its keys.
pub fn describe_changed(changed: &[ChangedCell], per_cell: usize) -> String {
    let mut s = String::new();
    for c in changed {
        s.push_str(&format!("\n  {}:", c.cell));
        for k in c.changes.iter().take(per_cell) {
            s.push_str(&format!("\n    {k}"));
        }
        if c.changes.len() > per_cell {
            s.push_str(&format!("\n    ... {} more", c.changes.len() - per_cell));
        }
    }
    s
}
