//! The model part of the latent-model contest (`docs/guide/contest.md`): candidates for the
//! latent model trained on tuning datasets and judged by held-out model error alone, against
//! the observation ensemble on the same episodes. No score is read.
//!
//! A contest file names the datasets, a reference (`algo = "mbop"` by default), the settings
//! every run shares (`base`) and rounds of candidates. A round's candidates are laid over the
//! winner of the rounds before it, so the rounds go one knob at a time in the file's order.
//! Each (dataset, candidate) trains into `OUT/DATASET/ROUND-CANDIDATE` (a killed contest
//! resumes there; stages are shared through `OUT/cache`; with `--keep-to KEEP` its measurement
//! is kept in `KEEP/DATASET/ROUND-CANDIDATE.json`, which stands in for the run where its folder
//! is gone), and its decoded state MSE at h =
//! `rule.horizon` on the held-out episodes is divided by the reference's. A candidate's
//! criterion is the geometric mean of that ratio over the datasets; the lowest wins, but a
//! candidate listed earlier (the cheaper) wins when within `rule.tolerance` of it. The latent
//! size is a multiple of the observation size (`latent_scale`), so one candidate means the same
//! on every task; a round with `per_task = true` (the last) chooses one winner per task.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::algo::agent::LoadedRun;
use crate::algo::train::{TrainEvent, TrainInput, stage_stops, train_run};
use crate::algo::{Algo, TrainConfig};
use crate::dataset::{Dataset, ReadOptions, read_all};
use crate::eval::model_quality::compounding_error;
use crate::model::early_stop::StageStop;

/// A contest file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContestFile {
    /// Seed of every run. Default 0.
    #[serde(default)]
    pub seed: u64,
    /// The latent size, as a multiple of the observation size, before a round sets it.
    /// Default 1.
    #[serde(default = "one")]
    pub latent_scale: f64,
    /// The tuning datasets.
    pub datasets: Vec<ContestDataset>,
    /// The choice rule.
    #[serde(default)]
    pub rule: ContestRule,
    /// Config keys of every run (quick critics, model budgets).
    #[serde(default)]
    pub base: toml::Table,
    /// The model every candidate is measured against.
    #[serde(default)]
    pub reference: ContestReference,
    /// The rounds, in order.
    pub rounds: Vec<ContestRound>,
}

fn one() -> f64 {
    1.0
}

/// A tuning dataset.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContestDataset {
    /// Its name in the report.
    pub name: String,
    /// The task (a per-task round groups by it); default the files' own.
    pub task: Option<String>,
    /// The observation size, checked against the files when given.
    pub obs_dim: Option<usize>,
    /// The files, relative to the contest file.
    pub paths: Vec<String>,
}

/// The choice rule.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContestRule {
    /// Open-loop steps of the measured error (its last). Default 10.
    pub horizon: usize,
    /// A cheaper candidate within this fraction of the lowest criterion wins. Default 0.05.
    pub tolerance: f64,
    /// With it, the first candidate (the cheapest, listed first) whose criterion is at most
    /// this multiple of the reference's error wins, and only where none is does the rule
    /// above decide (the rule that chose the DeepMind Control latent sizes: `horizon = 1`,
    /// `within_reference = 1.5`). Default none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub within_reference: Option<f64>,
}

impl Default for ContestRule {
    fn default() -> Self {
        Self {
            horizon: 10,
            tolerance: 0.05,
            within_reference: None,
        }
    }
}

/// The reference model.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContestReference {
    /// Its algorithm. Default `mbop` (the observation ensemble).
    pub algo: String,
    /// Its config keys (laid over `base`).
    pub config: toml::Table,
}

impl Default for ContestReference {
    fn default() -> Self {
        Self {
            algo: "mbop".into(),
            config: toml::Table::new(),
        }
    }
}

/// A round of candidates.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContestRound {
    /// Its name (a prefix of its runs' folders).
    pub name: String,
    /// The candidates' algorithm. Default `l-mbop`.
    #[serde(default = "latent_algo")]
    pub algo: String,
    /// Choose one winner per task (only in the last round).
    #[serde(default)]
    pub per_task: bool,
    /// The candidates, the cheaper first.
    pub candidates: Vec<ContestCandidate>,
}

fn latent_algo() -> String {
    "l-mbop".into()
}

/// A candidate.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContestCandidate {
    /// Its name.
    pub name: String,
    /// Its config keys (laid over the previous rounds' winner).
    #[serde(default)]
    pub config: toml::Table,
    /// Its latent size as a multiple of the observation size.
    pub latent_scale: Option<f64>,
    /// Its latent size itself, the same on every task (instead of `latent_scale`).
    pub latent_dim: Option<usize>,
}

/// One candidate's figures on one dataset.
#[derive(Debug, Clone, Serialize)]
pub struct CandidateOnDataset {
    /// Its run folder.
    pub run: String,
    /// Decoded state MSE at h = 1..H.
    pub state_mse: Vec<f64>,
    /// Reward MAE at h = 1..H.
    pub reward_mae: Vec<f64>,
    /// The heads' spread in the model's own space at h = 1..H.
    pub disagreement_state: Vec<f64>,
    /// The heads' spread decoded into observations at h = 1..H.
    pub disagreement_obs: Vec<f64>,
    /// The reference's decoded state MSE at h = 1..H.
    pub reference_state_mse: Vec<f64>,
    /// The reference's spread in observations at h = 1..H.
    pub reference_disagreement_obs: Vec<f64>,
    /// State MSE at h = H over the reference's.
    pub ratio: f64,
    /// How the candidate's stages ended.
    pub stages: BTreeMap<String, StageStop>,
    /// How the reference's stages ended.
    pub reference_stages: BTreeMap<String, StageStop>,
}

/// One candidate of a round.
#[derive(Debug, Clone, Serialize)]
pub struct CandidateResult {
    /// Its name.
    pub name: String,
    /// Its config keys (the previous winner's with its own laid over them).
    pub config: toml::Table,
    /// Its latent size as a multiple of the observation size.
    pub latent_scale: f64,
    /// Its latent size where the candidate gives it itself (then `latent_scale` is unused).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latent_dim: Option<usize>,
    /// Per dataset.
    pub datasets: BTreeMap<String, CandidateOnDataset>,
    /// The geometric mean of the ratios (over all datasets, or the task's in a per-task round).
    pub criterion: f64,
}

/// A per-task choice.
#[derive(Debug, Clone, Serialize)]
pub struct TaskChoice {
    /// The winner.
    pub name: String,
    /// Its criterion on the task.
    pub criterion: f64,
    /// The latent size it gives the task.
    pub latent_dim: usize,
    /// Every candidate's criterion on the task.
    pub criteria: BTreeMap<String, f64>,
}

/// A round's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct RoundResult {
    /// The round.
    pub name: String,
    /// Its candidates.
    pub candidates: Vec<CandidateResult>,
    /// The winner (not in a per-task round).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub chosen: Option<String>,
    /// The winner per task (a per-task round).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub chosen_per_task: Option<BTreeMap<String, TaskChoice>>,
}

/// What a contest found: `OUT/contest.json`.
#[derive(Debug, Clone, Serialize)]
pub struct ContestReport {
    /// The contest file.
    pub contest: String,
    /// The runs' seed.
    pub seed: u64,
    /// The rule.
    pub rule: ContestRule,
    /// The rounds run so far.
    pub rounds: Vec<RoundResult>,
    /// The config keys of the last winner.
    pub chosen_config: toml::Table,
    /// The latent size multiple of the last winner.
    pub chosen_latent_scale: f64,
    /// The last winner's latent size, where it gave one itself (`latent_dim`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub chosen_latent_dim: Option<usize>,
}

/// What the contest needs of one trained run, kept outside its folder (`--keep-to`): a contest
/// on another machine, or after its run folders are gone, resumes from it without training
/// that run again. It is used only where the run would be trained with the same settings on the
/// same data and measured at the same horizon; otherwise the run is trained and it is replaced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeptMeasure {
    /// The run's algorithm.
    pub algo: String,
    /// The run's config, resolved.
    pub config: TrainConfig,
    /// The dataset's files as the contest file gives them (relative to it).
    pub dataset_files: Vec<String>,
    /// Transitions in the dataset.
    pub transitions: usize,
    /// The measured horizon.
    pub horizon: usize,
    /// The held-out errors.
    pub error: crate::eval::model_quality::CompoundingError,
    /// How the run's stages ended.
    pub stops: BTreeMap<String, StageStop>,
}

/// Why a contest stopped.
#[derive(Debug, thiserror::Error)]
pub enum ContestError {
    /// The file or an input is not what the contest needs.
    #[error("{0}")]
    Input(String),
    /// A run failed.
    #[error("{run}: {detail}")]
    Run {
        /// The run folder.
        run: String,
        /// What failed.
        detail: String,
    },
}

impl ContestFile {
    /// Reads and checks a contest file.
    pub fn read(path: &Path) -> Result<Self, ContestError> {
        let bad = |d: String| ContestError::Input(format!("{}: {d}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let c: Self = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if c.datasets.is_empty() || c.rounds.is_empty() {
            return Err(bad("needs at least one of `datasets` and `rounds`".into()));
        }
        if let Some(w) = c
            .rule
            .within_reference
            .filter(|w| !(*w > 0.0 && w.is_finite()))
        {
            return Err(bad(format!(
                "rule: within_reference {w}; expected a finite number > 0"
            )));
        }
        if c.rule.horizon == 0 || !(c.rule.tolerance >= 0.0 && c.rule.tolerance.is_finite()) {
            return Err(bad(format!(
                "rule: horizon {} and tolerance {}; expected a horizon >= 1 and a finite \
                 tolerance >= 0",
                c.rule.horizon, c.rule.tolerance
            )));
        }
        for (i, r) in c.rounds.iter().enumerate() {
            if r.candidates.is_empty() {
                return Err(bad(format!("round '{}' has no candidates", r.name)));
            }
            if r.per_task && i + 1 != c.rounds.len() {
                return Err(bad(format!(
                    "round '{}': only the last round may choose per task",
                    r.name
                )));
            }
            if let Some(x) = r.candidates.iter().find(|x| {
                x.latent_dim == Some(0) || (x.latent_dim.is_some() && x.latent_scale.is_some())
            }) {
                return Err(bad(format!(
                    "round '{}': candidate '{}': latent_dim {:?} with latent_scale {:?}; \
                     expected one of them, a latent_dim >= 1",
                    r.name, x.name, x.latent_dim, x.latent_scale
                )));
            }
            for s in r.candidates.iter().filter_map(|x| x.latent_scale) {
                if !(s > 0.0 && s.is_finite()) {
                    return Err(bad(format!(
                        "round '{}': latent_scale {s}; expected a finite number > 0",
                        r.name
                    )));
                }
            }
        }
        Ok(c)
    }
}

/// What a contest reports as it goes.
pub enum ContestEvent<'a> {
    /// A run is trained (or found trained).
    Training {
        /// Its folder.
        run: &'a Path,
    },
    /// A run's measurement was found kept (`--keep-to`): it is not trained.
    Kept {
        /// Its folder.
        run: &'a Path,
        /// The kept measurement.
        file: &'a Path,
    },
    /// An event of that run's training.
    Train(TrainEvent<'a>),
    /// A round ended.
    Round(&'a RoundResult),
}

fn algo_of(name: &str) -> Result<Algo, ContestError> {
    Algo::from_name(name).ok_or_else(|| ContestError::Input(format!("unknown algo '{name}'")))
}

/// A table `{latent = {latent_dim = D}}`.
fn latent_dim_table(d: usize) -> toml::Table {
    let mut inner = toml::Table::new();
    inner.insert("latent_dim".into(), toml::Value::Integer(d as i64));
    let mut t = toml::Table::new();
    t.insert("latent".into(), toml::Value::Table(inner));
    t
}

fn latent_dim_of(scale: f64, obs_dim: usize) -> usize {
    ((scale * obs_dim as f64).round() as usize).max(1)
}

/// A loaded tuning dataset.
struct Tuning {
    name: String,
    task: String,
    paths: Vec<PathBuf>,
    /// The files as the contest file gives them (what a kept measurement records).
    files: Vec<String>,
    data: Dataset,
}

/// What every run of a contest shares: the stage cache, the measured horizon and where
/// measurements are kept.
struct Places<'a> {
    cache: &'a Path,
    horizon: usize,
    /// `--keep-to`: a kept measurement per (dataset, run), `KEEP/DATASET/RUN.json`.
    keep: Option<&'a Path>,
}

/// A run's measurement: its held-out errors and how its stages ended.
type Measured = (
    crate::eval::model_quality::CompoundingError,
    BTreeMap<String, StageStop>,
);

impl KeptMeasure {
    /// The kept measurement in `file`; None where there is none. A file that is not one is
    /// refused by name rather than overwritten.
    fn read(file: &Path) -> Result<Option<Self>, ContestError> {
        let text = match std::fs::read_to_string(file) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(ContestError::Input(format!("{}: {e}", file.display()))),
        };
        serde_json::from_str(&text).map(Some).map_err(|e| {
            ContestError::Input(format!(
                "{}: not a kept contest measurement ({e}); move it away to measure that run \
                 again",
                file.display()
            ))
        })
    }

    /// Whether it measured the run that `algo` and `config` would train on `t` at `horizon`.
    fn measured(&self, algo: Algo, config: &TrainConfig, t: &Tuning, horizon: usize) -> bool {
        self.algo == algo.name()
            && &self.config == config
            && self.dataset_files == t.files
            && self.transitions == t.data.num_transitions()
            && self.horizon == horizon
    }
}

/// Trains (or resumes) one run and measures its model on its held-out episodes; a kept
/// measurement of the same run stands in for both.
fn trained(
    run: &Path,
    algo: Algo,
    config: TrainConfig,
    t: &Tuning,
    at: &Places<'_>,
    on_event: &mut dyn FnMut(ContestEvent<'_>),
) -> Result<Measured, ContestError> {
    let fail = |d: String| ContestError::Run {
        run: run.display().to_string(),
        detail: d,
    };
    let kept_file = at.keep.map(|k| {
        k.join(&t.name).join(format!(
            "{}.json",
            run.file_name().unwrap_or_default().to_string_lossy()
        ))
    });
    if let Some(file) = &kept_file
        && let Some(k) = KeptMeasure::read(file)?
        && k.measured(algo, &config, t, at.horizon)
    {
        on_event(ContestEvent::Kept { run, file });
        return Ok((k.error, k.stops));
    }
    on_event(ContestEvent::Training { run });
    let input = TrainInput {
        dataset: &t.data,
        // As `lmbope train` records it, so the two resume each other's runs.
        dataset_path: t
            .paths
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" + "),
        task: t.task.clone(),
        algo,
        config: config.clone(),
        extrinsic: Vec::new(),
        cache: Some(at.cache.to_path_buf()),
        memory_limit_mb: crate::planner::DEFAULT_MEMORY_LIMIT_MB,
    };
    let m = train_run(&input, run, &mut |e| on_event(ContestEvent::Train(e)))
        .map_err(|e| fail(e.to_string()))?;
    let loaded = LoadedRun::load_measuring_disagreement(run).map_err(|e| fail(e.to_string()))?;
    let model = loaded
        .model
        .as_deref()
        .ok_or_else(|| fail(format!("a {} run has no dynamics model", m.algo)))?;
    let held = m.config.held_out_episodes(&t.data);
    let e = compounding_error(model, &held, at.horizon, 10).map_err(|e| fail(e.to_string()))?;
    let stops = stage_stops(run, &m).map_err(|e| fail(e.to_string()))?;
    if let Some(file) = &kept_file {
        let kept = KeptMeasure {
            algo: algo.name().to_string(),
            config,
            dataset_files: t.files.clone(),
            transitions: t.data.num_transitions(),
            horizon: at.horizon,
            error: e.clone(),
            stops: stops.clone(),
        };
        let json =
            serde_json::to_string_pretty(&kept).map_err(|e| ContestError::Input(e.to_string()))?;
        file.parent()
            .map_or(Ok(()), std::fs::create_dir_all)
            .and_then(|()| crate::atomic_file::write(file, format!("{json}\n").as_bytes()))
            .map_err(|e| ContestError::Input(format!("{}: {e}", file.display())))?;
    }
    Ok((e, stops))
}

/// A round's candidates laid over the winner so far (its config, latent scale and size).
fn candidates_of(
    round: &ContestRound,
    win_config: &toml::Table,
    win_scale: f64,
    win_dim: Option<usize>,
) -> Vec<CandidateResult> {
    round
        .candidates
        .iter()
        .map(|cand| CandidateResult {
            name: cand.name.clone(),
            config: crate::algo::merged(&[win_config, &cand.config]),
            latent_scale: cand.latent_scale.unwrap_or(win_scale),
            // A size a winner gave itself holds until a candidate sets a scale.
            latent_dim: cand
                .latent_dim
                .or(win_dim.filter(|_| cand.latent_scale.is_none())),
            datasets: BTreeMap::new(),
            criterion: f64::NAN,
        })
        .collect()
}

/// The criterion of each candidate over `names` (geometric mean of the ratios), and the rule's
/// winner: the first candidate within `within_reference` of the reference, if the rule has
/// one and a candidate is; else the first within `tolerance` of the lowest.
fn choose(rows: &mut [CandidateResult], names: &[&str], rule: &ContestRule) -> usize {
    for r in rows.iter_mut() {
        let logs: Vec<f64> = names.iter().map(|n| r.datasets[*n].ratio.ln()).collect();
        r.criterion = (logs.iter().sum::<f64>() / logs.len().max(1) as f64).exp();
    }
    if let Some(w) = rule
        .within_reference
        .and_then(|w| rows.iter().position(|r| r.criterion <= w))
    {
        return w;
    }
    let best = rows
        .iter()
        .map(|r| r.criterion)
        .fold(f64::INFINITY, f64::min);
    rows.iter()
        .position(|r| r.criterion <= best * (1.0 + rule.tolerance))
        .unwrap_or(0)
}

/// The contest's datasets, read and checked against their tasks.
fn tuning_sets(c: &ContestFile, file: &Path) -> Result<Vec<Tuning>, ContestError> {
    let abs = std::path::absolute(file).map_err(|e| ContestError::Input(e.to_string()))?;
    let base_dir = abs.parent().unwrap_or(Path::new("."));
    let mut sets = Vec::new();
    for d in &c.datasets {
        let paths: Vec<PathBuf> = d.paths.iter().map(|p| base_dir.join(p)).collect();
        let data = read_all(&paths, ReadOptions::default())
            .map_err(|e| ContestError::Input(format!("dataset '{}': {e}", d.name)))?;
        if let Some(o) = d.obs_dim.filter(|&o| o != data.obs_dim()) {
            return Err(ContestError::Input(format!(
                "{}: dataset '{}': obs_dim = {o}, but its files hold {} observations",
                file.display(),
                d.name,
                data.obs_dim()
            )));
        }
        let task = d
            .task
            .clone()
            .or_else(|| data.meta.task.clone())
            .ok_or_else(|| {
                ContestError::Input(format!(
                    "dataset '{}': its files name no task; set `task`",
                    d.name
                ))
            })?;
        let spec = crate::task::spec(&task)
            .map_err(|e| ContestError::Input(format!("dataset '{}': {e}", d.name)))?;
        data.check_fits(&spec)
            .map_err(|e| ContestError::Input(format!("dataset '{}': {e}", d.name)))?;
        sets.push(Tuning {
            name: d.name.clone(),
            task,
            paths,
            files: d.paths.clone(),
            data,
        });
    }
    Ok(sets)
}

/// A per-task round's winners: the rule over each task's datasets.
fn per_task_choice(
    sets: &[Tuning],
    rows: &mut [CandidateResult],
    rule: &ContestRule,
) -> BTreeMap<String, TaskChoice> {
    let mut per_task = BTreeMap::new();
    let tasks: std::collections::BTreeSet<&str> = sets.iter().map(|t| t.task.as_str()).collect();
    for task in tasks {
        let names: Vec<&str> = sets
            .iter()
            .filter(|t| t.task == task)
            .map(|t| t.name.as_str())
            .collect();
        let obs = sets
            .iter()
            .find(|t| t.task == task)
            .map_or(1, |t| t.data.obs_dim());
        let w = choose(rows, &names, rule);
        per_task.insert(
            task.to_string(),
            TaskChoice {
                name: rows[w].name.clone(),
                criterion: rows[w].criterion,
                latent_dim: rows[w]
                    .latent_dim
                    .unwrap_or_else(|| latent_dim_of(rows[w].latent_scale, obs)),
                criteria: rows.iter().map(|r| (r.name.clone(), r.criterion)).collect(),
            },
        );
    }
    per_task
}

/// `OUT/contest.json`, through a temporary name.
fn write_report(out: &Path, report: &ContestReport) -> Result<(), ContestError> {
    let p = out.join("contest.json");
    // A contest that found every run kept has made no folder there yet.
    std::fs::create_dir_all(out).map_err(|e| ContestError::Run {
        run: out.display().to_string(),
        detail: e.to_string(),
    })?;
    let json =
        serde_json::to_string_pretty(report).map_err(|e| ContestError::Input(e.to_string()))?;
    crate::atomic_file::write(&p, format!("{json}\n").as_bytes()).map_err(|e| ContestError::Run {
        run: p.display().to_string(),
        detail: e.to_string(),
    })
}

/// Runs the contest of `file` into `out`; `contest.json` is rewritten after every round.
/// With `keep_to`, each run's measurement is kept there as it ends, with `contest.json`, and a
/// kept measurement of the same run is used instead of training it.
pub fn run_contest(
    file: &Path,
    out: &Path,
    stop_after: Option<&str>,
    keep_to: Option<&Path>,
    on_event: &mut dyn FnMut(ContestEvent<'_>),
) -> Result<ContestReport, ContestError> {
    let c = ContestFile::read(file)?;
    let sets = tuning_sets(&c, file)?;
    let cache = out.join("cache");
    let at = Places {
        cache: &cache,
        horizon: c.rule.horizon,
        keep: keep_to,
    };
    let config = |algo: Algo, layers: &[&toml::Table], what: &str| {
        let mut seed = toml::Table::new();
        seed.insert("seed".into(), toml::Value::Integer(c.seed as i64));
        let mut all: Vec<&toml::Table> = layers.to_vec();
        all.push(&seed);
        super::base_config(algo, &all, what).map_err(|e| ContestError::Input(e.to_string()))
    };
    let ref_algo = algo_of(&c.reference.algo)?;
    let (mut win_config, mut win_scale) = (toml::Table::new(), c.latent_scale);
    let mut report = ContestReport {
        contest: file.display().to_string(),
        seed: c.seed,
        rule: c.rule.clone(),
        rounds: Vec::new(),
        chosen_config: toml::Table::new(),
        chosen_latent_scale: c.latent_scale,
        chosen_latent_dim: None,
    };
    let mut win_dim: Option<usize> = None;
    for round in &c.rounds {
        let algo = algo_of(&round.algo)?;
        let mut rows = candidates_of(round, &win_config, win_scale, win_dim);
        for t in &sets {
            let ref_run = out.join(&t.name).join("reference");
            let ref_cfg = config(
                ref_algo,
                &[&c.base, &c.reference.config],
                &format!("{}: reference", file.display()),
            )?;
            let (r, r_stops) = trained(&ref_run, ref_algo, ref_cfg, t, &at, on_event)?;
            let ref_mse = r.state_mse[c.rule.horizon - 1];
            for row in rows.iter_mut() {
                let run = out
                    .join(&t.name)
                    .join(format!("{}-{}", round.name, row.name));
                let size = latent_dim_table(
                    row.latent_dim
                        .unwrap_or_else(|| latent_dim_of(row.latent_scale, t.data.obs_dim())),
                );
                let cfg = config(
                    algo,
                    &[&c.base, &row.config, &size],
                    &format!("{}: candidate '{}'", file.display(), row.name),
                )?;
                let (e, stops) = trained(&run, algo, cfg, t, &at, on_event)?;
                row.datasets.insert(
                    t.name.clone(),
                    CandidateOnDataset {
                        run: run.display().to_string(),
                        ratio: e.state_mse[c.rule.horizon - 1] / ref_mse,
                        state_mse: e.state_mse,
                        reward_mae: e.reward_mae,
                        disagreement_state: e.disagreement_state,
                        disagreement_obs: e.disagreement_obs,
                        reference_state_mse: r.state_mse.clone(),
                        reference_disagreement_obs: r.disagreement_obs.clone(),
                        stages: stops,
                        reference_stages: r_stops.clone(),
                    },
                );
            }
        }
        let all: Vec<&str> = sets.iter().map(|t| t.name.as_str()).collect();
        let mut result = RoundResult {
            name: round.name.clone(),
            candidates: Vec::new(),
            chosen: None,
            chosen_per_task: None,
        };
        if round.per_task {
            let per_task = per_task_choice(&sets, &mut rows, &c.rule);
            // The rows keep their criterion over every dataset.
            choose(&mut rows, &all, &c.rule);
            result.chosen_per_task = Some(per_task);
        } else {
            let w = choose(&mut rows, &all, &c.rule);
            win_config = rows[w].config.clone();
            win_scale = rows[w].latent_scale;
            win_dim = rows[w].latent_dim;
            result.chosen = Some(rows[w].name.clone());
        }
        result.candidates = rows;
        on_event(ContestEvent::Round(&result));
        report.rounds.push(result);
        report.chosen_config = win_config.clone();
        report.chosen_latent_scale = win_scale;
        report.chosen_latent_dim = win_dim;
        write_report(out, &report)?;
        if let Some(k) = keep_to {
            write_report(k, &report)?;
        }
        if stop_after == Some(round.name.as_str()) {
            break;
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_file(dir: &Path) -> PathBuf {
        let data = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("experiments/demo_data/hopper-medium-replay-15k.hdf5");
        let text = format!(
            r#"
seed = 0
datasets = [{{ name = "demo", task = "hopper", obs_dim = 11, paths = ["{}"] }}]
[rule]
horizon = 3
[base]
latent = {{ max_epochs = 2, hidden = [16] }}
bc = {{ max_epochs = 1, hidden = [8] }}
value = {{ fit = {{ max_epochs = 1, hidden = [8] }} }}
fqe = {{ max_steps = 20, warm_start_steps = 5, log_every = 10, hidden = [8] }}
[reference]
config = {{ ensemble = {{ heads = 2, fit = {{ max_epochs = 2, hidden = [16] }} }} }}
[[rounds]]
name = "heads"
candidates = [
  {{ name = "k1", config = {{ latent = {{ heads = 1 }} }} }},
  {{ name = "k2", config = {{ latent = {{ heads = 2, bootstrap = true }} }} }},
]
[[rounds]]
name = "size"
per_task = true
candidates = [{{ name = "x0.5", latent_scale = 0.5 }}, {{ name = "x1", latent_scale = 1.0 }}]
"#,
            data.display()
        );
        let p = dir.join("contest.toml");
        std::fs::write(&p, text).expect("write");
        p
    }

    #[test]
    fn a_contest_chooses_by_held_out_error_and_resumes_its_runs() {
        let dir = tempfile::tempdir().expect("tmp");
        let file = tiny_file(dir.path());
        let out = dir.path().join("out");
        let kept = dir.path().join("kept");
        let mut trained_runs = 0;
        let report = run_contest(&file, &out, None, Some(&kept), &mut |e| {
            if let ContestEvent::Train(TrainEvent::Start { .. }) = e {
                trained_runs += 1;
            }
        })
        .expect("runs");
        assert_eq!(report.rounds.len(), 2);
        let heads = &report.rounds[0];
        let chosen = heads.chosen.clone().expect("a winner");
        let w = heads
            .candidates
            .iter()
            .find(|c| c.name == chosen)
            .expect("listed");
        let best = heads
            .candidates
            .iter()
            .map(|c| c.criterion)
            .fold(f64::INFINITY, f64::min);
        assert!(w.criterion <= best * 1.05, "{heads:?}");
        for c in &heads.candidates {
            let d = &c.datasets["demo"];
            assert!(c.criterion.is_finite() && c.criterion > 0.0);
            assert!((d.ratio - d.state_mse[2] / d.reference_state_mse[2]).abs() < 1e-12);
            assert_eq!(d.stages["latent"].budget, 2, "stops recorded");
        }
        let k2 = &heads.candidates[1].datasets["demo"];
        assert!(
            k2.disagreement_obs.iter().all(|x| *x > 0.0),
            "two heads spread"
        );
        // The size round lays its scale over the winner and chooses per task.
        let size = &report.rounds[1];
        let per_task = size.chosen_per_task.as_ref().expect("per task");
        assert!([5, 11].contains(&per_task["hopper"].latent_dim));
        assert_eq!(size.candidates[0].config, w.config);
        let json: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("contest.json")).expect("contest.json"),
        )
        .expect("json");
        assert_eq!(json["rounds"][1]["name"], "size");
        assert!(trained_runs > 0);
        // Run again: every run is found trained, nothing trains, and the choice is the same.
        let mut again = 0;
        let second = run_contest(&file, &out, None, Some(&kept), &mut |e| {
            if let ContestEvent::Train(TrainEvent::Start { .. }) = e {
                again += 1;
            }
        })
        .expect("resumes");
        assert_eq!(again, 0);
        assert_eq!(second.rounds[0].chosen, report.rounds[0].chosen);
        // The run folders gone (another machine): the kept measurements stand in for every
        // run, nothing trains, and every figure is the same.
        std::fs::remove_dir_all(&out).expect("rm");
        let (mut trained, mut found) = (0, 0);
        let third = run_contest(&file, &out, None, Some(&kept), &mut |e| match e {
            ContestEvent::Train(TrainEvent::Start { .. }) => trained += 1,
            ContestEvent::Kept { .. } => found += 1,
            _ => {}
        })
        .expect("resumes from the kept measurements");
        assert_eq!((trained, found > 0), (0, true));
        let ratios = |r: &ContestReport| -> Vec<f64> {
            r.rounds
                .iter()
                .flat_map(|x| x.candidates.iter().map(|c| c.datasets["demo"].ratio))
                .collect()
        };
        assert_eq!(ratios(&third), ratios(&report));
        assert!(kept.join("contest.json").is_file());
        // A kept measurement of other settings is not used: that run trains again.
        let k1 = kept.join("demo/heads-k1.json");
        let mut m: KeptMeasure =
            serde_json::from_str(&std::fs::read_to_string(&k1).expect("kept")).expect("parse");
        m.horizon = 7;
        std::fs::write(&k1, serde_json::to_string(&m).expect("json")).expect("write");
        std::fs::remove_dir_all(&out).expect("rm");
        let mut trained = 0;
        run_contest(&file, &out, Some("heads"), Some(&kept), &mut |e| {
            if let ContestEvent::Train(TrainEvent::Start { .. }) = e {
                trained += 1;
            }
        })
        .expect("runs");
        assert!(trained > 0, "the stale measurement is measured again");
        let m: KeptMeasure =
            serde_json::from_str(&std::fs::read_to_string(&k1).expect("kept")).expect("parse");
        assert_eq!(m.horizon, 3, "and replaced");
        // A file there that is not a kept measurement is refused by name, not overwritten.
        std::fs::write(&k1, "not json").expect("write");
        let e =
            run_contest(&file, &out, None, Some(&kept), &mut |_| {}).expect_err("a foreign file");
        assert!(e.to_string().contains("heads-k1.json"), "{e}");
        assert_eq!(std::fs::read_to_string(&k1).expect("kept"), "not json");
    }

    #[test]
    fn a_bad_contest_file_is_refused_by_name() {
        let dir = tempfile::tempdir().expect("tmp");
        let file = tiny_file(dir.path());
        let text = std::fs::read_to_string(&file).expect("read");
        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, text.replace("horizon = 3", "horizon = 0")).expect("write");
        let e = ContestFile::read(&bad).expect_err("horizon 0").to_string();
        assert!(e.contains("bad.toml") && e.contains("horizon"), "{e}");
        std::fs::write(
            &bad,
            text.replace("per_task = true", "per_task = true\nfoo = 1"),
        )
        .expect("write");
        let e = ContestFile::read(&bad)
            .expect_err("unknown key")
            .to_string();
        assert!(e.contains("foo"), "{e}");
        std::fs::write(&bad, text.replace("obs_dim = 11", "obs_dim = 12")).expect("write");
        let e = run_contest(&bad, &dir.path().join("o"), None, None, &mut |_| {})
            .expect_err("obs_dim")
            .to_string();
        assert!(e.contains("obs_dim = 12") && e.contains("11"), "{e}");
    }

    fn row(name: &str, ratio: f64) -> CandidateResult {
        let mut datasets = BTreeMap::new();
        datasets.insert(
            "d".to_string(),
            CandidateOnDataset {
                run: String::new(),
                ratio,
                state_mse: vec![],
                reward_mae: vec![],
                disagreement_state: vec![],
                disagreement_obs: vec![],
                reference_state_mse: vec![],
                reference_disagreement_obs: vec![],
                stages: BTreeMap::new(),
                reference_stages: BTreeMap::new(),
            },
        );
        CandidateResult {
            name: name.into(),
            config: toml::Table::new(),
            latent_scale: 1.0,
            latent_dim: None,
            datasets,
            criterion: f64::NAN,
        }
    }

    /// The two rules: the cheapest within 5% of the lowest; with `within_reference`, the
    /// cheapest within that multiple of the reference, the first rule only where none is.
    #[test]
    fn the_rule_takes_the_cheapest_close_enough() {
        let mut rows = vec![row("a", 1.8), row("b", 1.4), row("c", 1.34)];
        let plain = ContestRule::default();
        assert_eq!(choose(&mut rows, &["d"], &plain), 1, "b is within 5% of c");
        let within = ContestRule {
            within_reference: Some(1.5),
            ..ContestRule::default()
        };
        assert_eq!(
            choose(&mut rows, &["d"], &within),
            1,
            "b is the first within 1.5x"
        );
        let loose = ContestRule {
            within_reference: Some(2.0),
            ..ContestRule::default()
        };
        assert_eq!(choose(&mut rows, &["d"], &loose), 0, "a is within 2x");
        let tight = ContestRule {
            within_reference: Some(1.0),
            ..ContestRule::default()
        };
        assert_eq!(
            choose(&mut rows, &["d"], &tight),
            1,
            "none within 1x: the first rule"
        );
    }

    #[test]
    fn a_candidate_gives_a_scale_or_a_size_not_both() {
        let dir = tempfile::tempdir().expect("tmp");
        let file = tiny_file(dir.path());
        let text = std::fs::read_to_string(&file).expect("read");
        let bad = dir.path().join("bad.toml");
        for (from, to, says) in [
            (
                r#"name = "x0.5", latent_scale = 0.5"#,
                r#"name = "x0.5", latent_scale = 0.5, latent_dim = 9"#,
                "expected one of them",
            ),
            (
                r#"name = "x0.5", latent_scale = 0.5"#,
                r#"name = "x0.5", latent_dim = 0"#,
                "latent_dim >= 1",
            ),
            (
                "horizon = 3",
                "horizon = 3\nwithin_reference = -1",
                "within_reference -1",
            ),
        ] {
            std::fs::write(&bad, text.replace(from, to)).expect("write");
            let e = ContestFile::read(&bad).expect_err(to).to_string();
            assert!(e.contains("bad.toml") && e.contains(says), "{e}");
        }
        std::fs::write(
            &bad,
            text.replace(
                r#"name = "x0.5", latent_scale = 0.5"#,
                r#"name = "d9", latent_dim = 9"#,
            ),
        )
        .expect("write");
        let c = ContestFile::read(&bad).expect("a size of its own");
        assert_eq!(c.rounds[1].candidates[0].latent_dim, Some(9));
    }
}
