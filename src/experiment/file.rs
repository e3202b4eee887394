//! The experiment file (TOML). Paths are relative to the file's folder.
//!
//! ```toml
//! name = "fig3c_sigma_m"
//! figure = "score-vs-parameter"       # or "table", "pt-heatmap"
//! seeds = [0, 1, 2]
//! [[datasets]]
//! name = "hopper-medium"
//! paths = ["../../shared/data/hopper/medium.hdf5"]
//! size = 50000                         # optional: whole episodes up to this many transitions
//! extrinsic = ["medium"]               # optional: the policies for this dataset (default all)
//! # extrinsic_pick = "closest-to-bc"   # optional: one of `extrinsic`, by the paper's rule
//! [[extrinsic]]
//! name = "medium"
//! path = "../../shared/data/hopper/policies/sac-medium.safetensors"
//! score = 31.9                         # optional: its normalised return, for `extrinsic_pick`
//! [[variants]]                         # or `algos = ["mbop", "l-mbop-e"]`
//! name = "l-mbop-e"
//! algo = "l-mbop-e"
//! extrinsic = ["medium"]               # default: every [[extrinsic]]
//! config = { arms = { k_q = 10 } }     # laid over the defaults below
//! # datasets = ["hopper-medium"]       # optional: only these datasets' cells (default all);
//! #                                    # variants may share a name on disjoint lists
//! eval_reward = "hopper-jump"          # optional zero-shot reward
//! [sweep]
//! key = "arms.sigma_m"                 # a config key, or "extrinsic" (one policy per value)
//! values = [0.2, 0.5, 1.0, 2.0]
//! [defaults]                           # a TrainConfig laid over every preset
//! planner = { rollouts = 100 }
//! [eval]
//! episodes = 10
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::Cell;
use crate::algo::{Algo, TrainConfig};
use crate::dataset::{Dataset, ReadOptions};
use crate::task::RewardOverride;
use crate::validation::{Checker, Validate};

/// What the experiment's figure is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FigureKind {
    /// A table of scores (datasets x variants): Table I.
    #[default]
    Table,
    /// Score against the swept value, one series per dataset and variant (Fig. 2a/2b/3b/3c).
    ScoreVsParameter,
    /// Converged p_t over datasets x swept values (Fig. 3a).
    PtHeatmap,
}

/// A dataset of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetEntry {
    /// Its name in cell ids and tables.
    pub name: String,
    /// Files joined in order.
    pub paths: Vec<String>,
    /// Task, when the files do not name it.
    #[serde(default)]
    pub task: Option<String>,
    /// Keep whole episodes up to this many transitions (seeded by the file's `data_seed`).
    #[serde(default)]
    pub size: Option<usize>,
    /// The `[[extrinsic]]` policies (by name) that may guide this dataset's cells; default all.
    /// A file over several tasks gives each dataset its own task's policies here.
    #[serde(default)]
    pub extrinsic: Option<Vec<String>>,
    /// How the cells choose among `extrinsic`; absent: every listed policy guides them (one
    /// extrinsic arm each).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extrinsic_pick: Option<ExtrinsicPick>,
}

/// How a dataset's `extrinsic` list becomes the one policy of its cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ExtrinsicPick {
    /// The paper's rule (the extrinsic policy is "trained with SAC on the same task until it
    /// performs reasonably well as the BC policy"): the listed policy whose `score` is closest
    /// to the mean normalised score of the dataset's `bc` cells over the file's seeds (the
    /// first listed on a tie). The runner runs the BC cells before the cells that wait for them.
    ClosestToBc,
}

/// An extrinsic policy of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtrinsicEntry {
    /// Its name.
    pub name: String,
    /// A SAC actor (safetensors) or an ONNX MLP.
    pub path: String,
    /// Its normalised return in the task (as the cells' scores are normalised), e.g. from the
    /// data generator's summary, for `extrinsic_pick`. Absent: the runner measures it (the
    /// policy alone in the dataset's task, with the file's evaluation settings).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f64>,
}

/// A dataset's extrinsic policy as its `extrinsic_pick` chose it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PickedExtrinsic {
    /// The dataset.
    pub dataset: String,
    /// The BC cells whose scores decided it.
    pub bc_cells: Vec<String>,
    /// Their mean normalised score.
    pub bc_mean: f64,
    /// The chosen policy.
    pub chosen: String,
    /// Its `score`.
    pub chosen_score: f64,
}

impl PickedExtrinsic {
    /// One line for a report: the dataset, the choice and why.
    pub fn describe(&self) -> String {
        format!(
            "{}: extrinsic '{}' (score {:.1}), the closest to the BC's {:.1} (mean of {})",
            self.dataset,
            self.chosen,
            self.chosen_score,
            self.bc_mean,
            self.bc_cells.join(", ")
        )
    }
}

/// The file with every `extrinsic_pick` that its finished BC cells decide replaced by the
/// chosen policy ([`ExperimentFile::resolve_picks`]).
#[derive(Debug, Clone)]
pub struct ResolvedPicks {
    /// The file, its decided datasets listing only their chosen policy.
    pub file: ExperimentFile,
    /// What was chosen, per dataset.
    pub picked: Vec<PickedExtrinsic>,
    /// Datasets still waiting, with what has no score yet (BC cell ids; candidates as "the
    /// score of extrinsic 'NAME'").
    pub pending: Vec<(String, Vec<String>)>,
}

/// A named variant: an algorithm with overrides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    /// Its name.
    pub name: String,
    /// Its algorithm.
    pub algo: Algo,
    /// Extrinsic policies by name (default: all, for algorithms that use them).
    #[serde(default)]
    pub extrinsic: Option<Vec<String>>,
    /// Config keys laid over the experiment's defaults.
    #[serde(default)]
    pub config: toml::Table,
    /// The datasets (by name) whose cells this variant makes; default all. Variants that share
    /// a name on disjoint lists are one column of the table with a setting per dataset (a
    /// latent size per task, say), which leaves the other datasets' cells as they were.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub datasets: Option<Vec<String>>,
    /// Zero-shot reward at evaluation (the episodes are scored with it).
    #[serde(default)]
    pub eval_reward: Option<RewardOverride>,
    /// Whether the rollouts plan with `eval_reward` (New-Reward) or with the model's reward.
    /// Default true.
    #[serde(default = "yes")]
    pub plan_with_eval_reward: bool,
}

impl Variant {
    /// Whether the variant makes cells of dataset `name`.
    pub fn covers(&self, name: &str) -> bool {
        self.datasets
            .as_ref()
            .is_none_or(|d| d.iter().any(|n| n == name))
    }
}

fn yes() -> bool {
    true
}

/// A swept parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    /// A dotted config key (`arms.sigma_m`, `latent.latent_dim`), `dataset.size` (transitions)
    /// or `extrinsic` (values are extrinsic names; each cell gets that one policy).
    pub key: String,
    /// The values.
    pub values: Vec<toml::Value>,
}

/// Evaluation of every cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalSection {
    /// Episodes per cell. Valid: >= 1. Default 10.
    pub episodes: usize,
    /// Episodes at once. Valid: >= 1. Default 2.
    pub threads: usize,
    /// Seed of the first episode. Default 1000.
    pub seed: u64,
    /// Steps per episode at most. Valid: >= 1. Default: the task's limit.
    pub max_steps: Option<usize>,
    /// Zero-shot reward of every cell. Default none.
    pub reward: Option<RewardOverride>,
    /// Limit in MiB on the planner's buffers of the episodes that run at once. Valid: >= 1.
    /// Default [`crate::planner::DEFAULT_MEMORY_LIMIT_MB`] (4096).
    pub memory_limit_mb: u64,
}

impl Validate for EvalSection {
    fn check(&self, c: &mut Checker) {
        crate::eval::trained::check_eval_counts(
            c,
            self.episodes,
            self.threads,
            self.max_steps,
            self.memory_limit_mb,
        );
    }
}

impl Default for EvalSection {
    fn default() -> Self {
        Self {
            episodes: 10,
            threads: 2,
            seed: 1000,
            max_steps: None,
            reward: None,
            memory_limit_mb: crate::planner::DEFAULT_MEMORY_LIMIT_MB,
        }
    }
}

/// An experiment file that cannot be used, or a cell's config it cannot make.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FileError {
    /// The file cannot be read or parsed, or its parts do not fit together.
    #[error("{file}: {detail}")]
    Invalid {
        /// The file (or, for a file given as text, what it was called; for a cell, the
        /// experiment's name).
        file: String,
        /// What is wrong and what was expected.
        detail: String,
    },
    /// A cell's training config cannot be made from the file's layers.
    #[error(transparent)]
    Config(#[from] crate::algo::ConfigError),
}

fn invalid(file: &str, detail: String) -> FileError {
    FileError::Invalid {
        file: file.to_string(),
        detail,
    }
}

/// Refuses the first `[[section]]` entry whose name an earlier entry has.
fn unique_names<'a>(
    what: &str,
    section: &str,
    names: impl Iterator<Item = &'a str>,
) -> Result<(), FileError> {
    let mut seen = std::collections::HashSet::new();
    for (i, n) in names.enumerate() {
        if !seen.insert(n) {
            return Err(invalid(
                what,
                format!(
                    "[[{section}]] #{}: name '{n}' is taken by an earlier entry; expected a \
                 name of its own",
                    i + 1
                ),
            ));
        }
    }
    Ok(())
}

fn default_seeds() -> Vec<u64> {
    vec![0, 1, 2]
}

/// An experiment file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentFile {
    /// Name (recording and report titles).
    pub name: String,
    /// What it reproduces.
    #[serde(default)]
    pub description: String,
    /// The figure the report draws.
    #[serde(default)]
    pub figure: FigureKind,
    /// Seeds per cell. Default [0, 1, 2].
    #[serde(default = "default_seeds")]
    pub seeds: Vec<u64>,
    /// Seed of dataset sub-sampling. Default 0.
    #[serde(default)]
    pub data_seed: u64,
    /// Datasets.
    pub datasets: Vec<DatasetEntry>,
    /// Extrinsic policies.
    #[serde(default)]
    pub extrinsic: Vec<ExtrinsicEntry>,
    /// Shorthand for variants named after their algorithm.
    #[serde(default)]
    pub algos: Vec<Algo>,
    /// Named variants.
    #[serde(default)]
    pub variants: Vec<Variant>,
    /// The swept parameter, if any.
    #[serde(default)]
    pub sweep: Option<Sweep>,
    /// Config keys laid over every algorithm's preset.
    #[serde(default)]
    pub defaults: toml::Table,
    /// Evaluation.
    #[serde(default)]
    pub eval: EvalSection,
    /// The order cells run in: groups of dataset names, first group first; within a group
    /// seed by seed (the first seed of every dataset of the group before the second), each
    /// (dataset, seed)'s variants together, so that they share its stages through the cache
    /// and the first seed fills each row of a table once before the others start. Datasets
    /// in no group run after, in the file's order. Empty (the default): the grid's order.
    /// It decides when a cell runs, never what it is: results and cell ids do not depend on
    /// it.
    #[serde(default)]
    pub run_order: Vec<Vec<String>>,
    /// A contest over the grid's planner configurations: the report picks each algorithm's
    /// winner by this rule ([`super::planner_contest`]). Default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contest: Option<super::planner_contest::PlannerContestRule>,
}

fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// `s` with every character but ASCII letters, digits, `-`, `_` and `.` replaced by `_`: a
/// name safe in paths and entity paths.
pub fn path_safe(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

impl ExperimentFile {
    /// Parses and checks a file's text (`what` names it in errors).
    pub fn parse(text: &str, what: &str) -> Result<Self, FileError> {
        let exp: Self = toml::from_str(text).map_err(|e| invalid(what, e.to_string()))?;
        if exp.datasets.is_empty() {
            return Err(invalid(what, "no [[datasets]]".to_string()));
        }
        if exp.variants().is_empty() {
            return Err(invalid(
                what,
                "no variants (give `algos = [...]` or [[variants]])".to_string(),
            ));
        }
        if exp.seeds.is_empty() {
            return Err(invalid(what, "`seeds` is empty".to_string()));
        }
        // Cells are named by their dataset's name (and arms by their extrinsic's): two entries
        // of one name would share one cell folder, and half of them never be found.
        unique_names(
            what,
            "datasets",
            exp.datasets.iter().map(|d| d.name.as_str()),
        )?;
        unique_names(
            what,
            "extrinsic",
            exp.extrinsic.iter().map(|e| e.name.as_str()),
        )?;
        let mut c = Checker::new();
        c.section("eval", &exp.eval);
        if let Some(rule) = &exp.contest {
            c.section("contest", rule);
        }
        c.finish().map_err(|e| invalid(what, e.to_string()))?;
        exp.check_variants(what)?;
        exp.check_datasets(what)?;
        for c in exp.cells() {
            if c.algo.extrinsic() && exp.extrinsic_of(&c).is_empty() {
                return Err(invalid(
                    what,
                    format!(
                        "cell {} ({}) needs an extrinsic policy and gets none: no \
                     [[extrinsic]] is in both dataset '{}'s `extrinsic` list and variant '{}'s",
                        c.id,
                        c.algo.name(),
                        c.dataset,
                        c.variant
                    ),
                ));
            }
        }
        let mut ordered = std::collections::BTreeSet::new();
        for n in exp.run_order.iter().flatten() {
            if !exp.datasets.iter().any(|d| &d.name == n) {
                return Err(invalid(
                    what,
                    format!("run_order names '{n}', which no [[datasets]] defines"),
                ));
            }
            if !ordered.insert(n.as_str()) {
                return Err(invalid(what, format!("run_order names '{n}' twice")));
            }
        }
        if let Some(s) = exp.sweep.as_ref().filter(|s| s.key == "extrinsic") {
            for v in &s.values {
                let n = value_text(v);
                if !exp.extrinsic.iter().any(|e| e.name == n) {
                    return Err(invalid(
                        what,
                        format!("sweep value '{n}' is no [[extrinsic]] name"),
                    ));
                }
            }
        }
        Ok(exp)
    }

    /// Every variant's datasets and extrinsic policies exist, and a name given twice covers
    /// disjoint datasets.
    fn check_variants(&self, what: &str) -> Result<(), FileError> {
        let exp = self;
        let variants = exp.variants();
        for (i, v) in variants.iter().enumerate() {
            for n in v.datasets.iter().flatten() {
                if !exp.datasets.iter().any(|d| &d.name == n) {
                    return Err(invalid(
                        what,
                        format!(
                            "variant '{}': datasets names '{n}', which no [[datasets]] \
                         defines",
                            v.name
                        ),
                    ));
                }
            }
            if let Some(d) = exp.datasets.iter().find(|d| {
                v.covers(&d.name)
                    && variants[..i]
                        .iter()
                        .any(|w| w.name == v.name && w.covers(&d.name))
            }) {
                return Err(invalid(
                    what,
                    format!(
                        "variant '{}' is given twice for dataset '{}': variants that share \
                     a name need disjoint `datasets` lists",
                        v.name, d.name
                    ),
                ));
            }
            for n in v.extrinsic.iter().flatten() {
                if !exp.extrinsic.iter().any(|e| &e.name == n) {
                    return Err(invalid(
                        what,
                        format!(
                            "variant '{}' names extrinsic '{n}', which no [[extrinsic]] defines",
                            v.name
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Every dataset's extrinsic policies exist, and its extrinsic pick has what it needs.
    fn check_datasets(&self, what: &str) -> Result<(), FileError> {
        let exp = self;
        for d in &exp.datasets {
            for n in d.extrinsic.iter().flatten() {
                if !exp.extrinsic.iter().any(|e| &e.name == n) {
                    return Err(invalid(
                        what,
                        format!(
                            "dataset '{}' names extrinsic '{n}', which no [[extrinsic]] defines",
                            d.name
                        ),
                    ));
                }
            }
        }
        for d in exp.datasets.iter().filter(|d| d.extrinsic_pick.is_some()) {
            let listed = d.extrinsic.as_deref().unwrap_or_default();
            if listed.is_empty() {
                return Err(invalid(
                    what,
                    format!(
                        "dataset '{}': extrinsic_pick needs its `extrinsic` list, the \
                     policies to pick from",
                        d.name
                    ),
                ));
            }
            if !exp
                .variants()
                .iter()
                .any(|v| v.algo == Algo::Bc && v.covers(&d.name))
            {
                return Err(invalid(
                    what,
                    format!(
                        "dataset '{}' picks its extrinsic policy by closest-to-bc, which \
                     needs a `bc` variant (its cells' scores decide)",
                        d.name
                    ),
                ));
            }
            if let Some(s) = exp
                .sweep
                .as_ref()
                .filter(|s| s.key == "extrinsic" || s.key == "dataset.size")
            {
                return Err(invalid(
                    what,
                    format!(
                        "dataset '{}': extrinsic_pick and a sweep over `{}` exclude each \
                     other",
                        d.name, s.key
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Reads and checks a file.
    pub fn read(path: &Path) -> Result<Self, FileError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| invalid(&path.display().to_string(), e.to_string()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The swept values as written (strings without quotes), in order; empty without a sweep.
    pub fn sweep_values(&self) -> Vec<String> {
        self.sweep
            .as_ref()
            .map(|s| s.values.iter().map(value_text).collect())
            .unwrap_or_default()
    }

    /// The swept values as positions on an integer axis (a recording's sequence timeline),
    /// with the axis' name: the values themselves when all are integers (`latent.latent_dim`);
    /// the values x 100, rounded, when all are numbers (`arms.sigma_m x100`); else their order,
    /// the name listing it (`extrinsic: 0 low, 1 medium`). Empty without a sweep.
    pub fn sweep_axis(&self) -> (String, Vec<i64>) {
        let Some(sw) = &self.sweep else {
            return ("sweep".into(), Vec::new());
        };
        let ints: Option<Vec<i64>> = sw.values.iter().map(|v| v.as_integer()).collect();
        if let Some(x) = ints {
            return (sw.key.clone(), x);
        }
        let nums: Option<Vec<f64>> = sw
            .values
            .iter()
            .map(|v| v.as_float().or(v.as_integer().map(|i| i as f64)))
            .collect();
        if let Some(x) = nums {
            let x = x.iter().map(|v| (v * 100.0).round() as i64).collect();
            return (format!("{} x100", sw.key), x);
        }
        let names = self.sweep_values();
        let listing: Vec<String> = names
            .iter()
            .enumerate()
            .map(|(i, n)| format!("{i} {n}"))
            .collect();
        (
            format!("{}: {}", sw.key, listing.join(", ")),
            (0..names.len() as i64).collect(),
        )
    }

    /// Every variant: `algos` first, then `[[variants]]`.
    pub fn variants(&self) -> Vec<Variant> {
        let mut v: Vec<Variant> = self
            .algos
            .iter()
            .map(|&a| Variant {
                name: a.name().into(),
                algo: a,
                extrinsic: None,
                config: toml::Table::new(),
                datasets: None,
                eval_reward: None,
                plan_with_eval_reward: true,
            })
            .collect();
        v.extend(self.variants.iter().cloned());
        v
    }

    /// The variant names in order, each once (the table's columns).
    pub fn variant_names(&self) -> Vec<String> {
        first_seen(self.variants().into_iter().map(|v| v.name))
    }

    /// The variant that makes `cell`: its name, covering its dataset.
    pub fn variant_of(&self, cell: &Cell) -> Option<Variant> {
        self.variants()
            .into_iter()
            .find(|v| v.name == cell.variant && v.covers(&cell.dataset))
    }

    /// Whether the swept key leaves variant `v`'s cells on dataset `d` unchanged: an
    /// `extrinsic` sweep for a variant without an extrinsic arm, or a key whose every value
    /// gives the same config as the variant's algorithm reads it (`latent.*` for MBOP, say).
    /// Such a variant gets one cell per seed, not one per value. A config that cannot be made
    /// keeps the whole sweep, so its error is reported when the cell runs.
    fn sweep_untouched(&self, d: &str, v: &Variant) -> bool {
        let Some(sw) = &self.sweep else {
            return false;
        };
        match sw.key.as_str() {
            "extrinsic" => !v.algo.extrinsic(),
            "dataset.size" => false,
            _ => {
                let mut configs = self.sweep_values().into_iter().map(|val| {
                    let cell = Cell {
                        index: 0,
                        id: String::new(),
                        dataset: d.to_string(),
                        variant: v.name.clone(),
                        algo: v.algo,
                        sweep_value: Some(val),
                        seed: 0,
                    };
                    self.config_of(&cell).ok().map(|c| c.as_read_by(v.algo))
                });
                let Some(Some(first)) = configs.next() else {
                    return false;
                };
                configs.all(|c| c.as_ref() == Some(&first))
            }
        }
    }

    /// The grid, in a fixed order: dataset, variant, swept value, seed. A variant the sweep
    /// does not touch ([`Self::sweep_untouched`]) has one cell per seed, without a swept value
    /// (drawn as a reference line across the sweep).
    pub fn cells(&self) -> Vec<Cell> {
        let values: Vec<Option<String>> = match &self.sweep {
            Some(_) => self.sweep_values().into_iter().map(Some).collect(),
            None => vec![None],
        };
        let mut cells = Vec::new();
        for d in &self.datasets {
            for v in self.variants().into_iter().filter(|v| v.covers(&d.name)) {
                let values = if self.sweep_untouched(&d.name, &v) {
                    vec![None]
                } else {
                    values.clone()
                };
                for val in &values {
                    for &seed in &self.seeds {
                        let key = self
                            .sweep
                            .as_ref()
                            .map(|s| s.key.clone())
                            .unwrap_or_default();
                        let id = match val {
                            Some(x) => format!("{}__{}__{key}-{x}__seed{seed}", d.name, v.name),
                            None => format!("{}__{}__seed{seed}", d.name, v.name),
                        };
                        cells.push(Cell {
                            index: cells.len(),
                            id: path_safe(&id),
                            dataset: d.name.clone(),
                            variant: v.name.clone(),
                            algo: v.algo,
                            sweep_value: val.clone(),
                            seed,
                        });
                    }
                }
            }
        }
        cells
    }

    /// `cells` in the order [`Self::run_order`] gives (a stable sort: cells of one dataset
    /// and seed keep the grid's order).
    pub fn in_run_order(&self, mut cells: Vec<Cell>) -> Vec<Cell> {
        let groups = self.run_order.len();
        let key = |c: &Cell| {
            let seed = self.seeds.iter().position(|&s| s == c.seed).unwrap_or(0);
            match self
                .run_order
                .iter()
                .enumerate()
                .find_map(|(g, names)| Some((g, names.iter().position(|n| n == &c.dataset)?)))
            {
                Some((g, d)) => (g, seed, d),
                // Unordered datasets after every group, in the grid's order.
                None => (groups, 0, 0),
            }
        };
        cells.sort_by_key(key);
        cells
    }

    /// The training config of a cell: preset, defaults, variant overrides, swept value, seed.
    /// A key or value no config takes is named by its layer and key path
    /// (`t: [defaults] arms.kapa: unknown field ...`).
    pub fn config_of(&self, cell: &Cell) -> Result<TrainConfig, FileError> {
        let v = self.variant_of(cell).ok_or_else(|| {
            invalid(
                &self.name,
                format!(
                    "no variant '{}' for dataset '{}'",
                    cell.variant, cell.dataset
                ),
            )
        })?;
        let mut sweep = toml::Table::new();
        if let (Some(s), Some(val)) = (&self.sweep, &cell.sweep_value)
            && s.key != "extrinsic"
            && s.key != "dataset.size"
        {
            {
                let raw = s
                    .values
                    .iter()
                    .find(|x| &value_text(x) == val)
                    .cloned()
                    .unwrap_or(toml::Value::String(val.clone()));
                let parts: Vec<&str> = s.key.split('.').collect();
                let mut t = toml::Table::new();
                t.insert(parts[parts.len() - 1].to_string(), raw);
                for p in parts[..parts.len() - 1].iter().rev() {
                    let mut outer = toml::Table::new();
                    outer.insert(p.to_string(), toml::Value::Table(t));
                    t = outer;
                }
                sweep = t;
            }
        }
        // Each layer alone first, so that a wrong key is named by where the file has it (its
        // section and key path) rather than by a line of the merged config.
        let variant_layer = format!("variant '{}' config", v.name);
        let sweep_layer = self
            .sweep
            .as_ref()
            .map(|s| format!("[sweep] key = \"{}\"", s.key))
            .unwrap_or_default();
        for (layer, table) in [
            ("[defaults]", &self.defaults),
            (variant_layer.as_str(), &v.config),
            (sweep_layer.as_str(), &sweep),
        ] {
            check_layer(&self.name, layer, table)?;
        }
        let mut seed = toml::Table::new();
        seed.insert("seed".into(), toml::Value::Integer(cell.seed as i64));
        super::base_config(
            v.algo,
            &[&self.defaults, &v.config, &sweep, &seed],
            &format!("{} (cell {})", self.name, cell.id),
        )
        .map_err(FileError::from)
    }

    /// Whether a dataset picks its extrinsic policy from the BC cells' scores.
    pub fn has_picks(&self) -> bool {
        self.datasets.iter().any(|d| d.extrinsic_pick.is_some())
    }

    /// The cells whose scores decide dataset `name`'s `extrinsic_pick`: its `bc` cells.
    pub fn pick_bc_cells(&self, name: &str) -> Vec<Cell> {
        self.cells()
            .into_iter()
            .filter(|c| c.dataset == name && c.algo == Algo::Bc)
            .collect()
    }

    /// Decides every `extrinsic_pick` whose BC cells and candidates all have a score
    /// (`bc_score`: a finished cell's mean normalised score; `measured`: the measured score of
    /// a candidate the file gives no `score`; None while there is none).
    pub fn resolve_picks(
        &self,
        bc_score: &dyn Fn(&Cell) -> Option<f64>,
        measured: &dyn Fn(&str) -> Option<f64>,
    ) -> ResolvedPicks {
        let mut file = self.clone();
        let (mut picked, mut pending) = (Vec::new(), Vec::new());
        for d in file.datasets.iter_mut() {
            let Some(ExtrinsicPick::ClosestToBc) = d.extrinsic_pick else {
                continue;
            };
            let bc = self.pick_bc_cells(&d.name);
            let scores: Vec<Option<f64>> = bc.iter().map(bc_score).collect();
            let mut missing: Vec<String> = bc
                .iter()
                .zip(&scores)
                .filter(|(_, s)| s.is_none())
                .map(|(c, _)| c.id.clone())
                .collect();
            let candidates: Vec<(&String, Option<f64>)> = d
                .extrinsic
                .iter()
                .flatten()
                .map(|n| {
                    let given = self.extrinsic.iter().find(|e| &e.name == n);
                    (n, given.and_then(|e| e.score).or_else(|| measured(n)))
                })
                .collect();
            missing.extend(
                candidates
                    .iter()
                    .filter(|(_, s)| s.is_none())
                    .map(|(n, _)| format!("the score of extrinsic '{n}'")),
            );
            if !missing.is_empty() || bc.is_empty() {
                pending.push((d.name.clone(), missing));
                continue;
            }
            let bc_mean = scores.iter().flatten().sum::<f64>() / scores.len() as f64;
            // min_by keeps the first of equal distances: the first listed wins a tie.
            let Some((chosen, chosen_score)) = candidates
                .into_iter()
                .filter_map(|(n, s)| Some((n, s?)))
                .min_by(|a, b| (a.1 - bc_mean).abs().total_cmp(&(b.1 - bc_mean).abs()))
            else {
                pending.push((d.name.clone(), Vec::new()));
                continue;
            };
            picked.push(PickedExtrinsic {
                dataset: d.name.clone(),
                bc_cells: bc.iter().map(|c| c.id.clone()).collect(),
                bc_mean,
                chosen: chosen.clone(),
                chosen_score,
            });
            d.extrinsic = Some(vec![chosen.clone()]);
            d.extrinsic_pick = None;
        }
        ResolvedPicks {
            file,
            picked,
            pending,
        }
    }

    /// The extrinsic policies of a cell, by name. Where the dataset's `extrinsic_pick` is not
    /// decided yet, every candidate: resolve the picks first ([`Self::resolve_picks`]).
    pub fn extrinsic_of(&self, cell: &Cell) -> Vec<String> {
        if !cell.algo.extrinsic() {
            return Vec::new();
        }
        if let (Some(s), Some(val)) = (&self.sweep, &cell.sweep_value)
            && s.key == "extrinsic"
        {
            return vec![val.clone()];
        }
        let of_dataset = self
            .datasets
            .iter()
            .find(|d| d.name == cell.dataset)
            .and_then(|d| d.extrinsic.clone());
        let allowed = |n: &String| of_dataset.as_ref().is_none_or(|d| d.contains(n));
        match self.variant_of(cell).and_then(|v| v.extrinsic) {
            Some(names) => names.into_iter().filter(allowed).collect(),
            None => self
                .extrinsic
                .iter()
                .map(|e| e.name.clone())
                .filter(allowed)
                .collect(),
        }
    }

    /// Reads a dataset entry (cut to `size` when given).
    pub fn load_dataset(
        &self,
        d: &DatasetEntry,
        base: &Path,
    ) -> Result<Dataset, crate::dataset::DatasetError> {
        let paths: Vec<std::path::PathBuf> = d.paths.iter().map(|p| base.join(p)).collect();
        let ds = crate::dataset::read_all(&paths, ReadOptions::default())?;
        Ok(match d.size {
            Some(n) if n < ds.num_transitions() => ds.subsample(n, self.data_seed),
            _ => ds,
        })
    }

    /// The task of a dataset entry.
    pub fn task_of(&self, d: &DatasetEntry, ds: &Dataset) -> Result<String, FileError> {
        d.task
            .clone()
            .or_else(|| ds.meta.task.clone())
            .ok_or_else(|| {
                invalid(
                    &self.name,
                    format!("dataset '{}': its files name no task; set `task`", d.name),
                )
            })
    }
}

/// The distinct items in the order they first appear (the grid's order of rows). Quadratic,
/// and fine for a grid's few dozen datasets; the items need no hash or order.
pub(super) fn first_seen<T: PartialEq>(items: impl IntoIterator<Item = T>) -> Vec<T> {
    let mut seen = Vec::new();
    for item in items {
        if !seen.contains(&item) {
            seen.push(item);
        }
    }
    seen
}

/// One layer of a cell's config (`[defaults]`, a variant's `config`, the swept key) read
/// alone as a training config: Err naming the layer and the key path that fails.
fn check_layer(experiment: &str, layer: &str, table: &toml::Table) -> Result<(), FileError> {
    if table.is_empty() {
        return Ok(());
    }
    serde_path_to_error::deserialize::<_, TrainConfig>(toml::Value::Table(table.clone()))
        .map(|_| ())
        .map_err(|e| {
            invalid(
                experiment,
                format!("{layer} {}: {}", e.path(), e.inner().message()),
            )
        })
}
