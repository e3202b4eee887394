//! Experiments: a grid of cells (dataset x variant x swept value x seed) from one TOML file,
//! each trained (stages shared through a cache keyed by what they depend on) and evaluated,
//! with its result in `OUT/cells/<id>/result.json`. Finished cells are skipped, so a killed run
//! resumes; `--shard I/N` runs the cells whose index is I modulo N, and shards never write the
//! same file. [`report`] merges whatever cells have finished.
//!
//! The runner knows nothing of recordings: a [`CellSink`] gets an observer per cell (the CLI
//! passes the Rerun recorder of `viz/`).

pub mod adopt;
pub mod arm_lead;
pub mod compare;
mod data_check;
pub mod diff;
pub mod extrinsic_score;
pub mod figure_claims;
mod file;
pub mod inputs;
pub mod keep;
pub mod migrate;
pub mod model_contest;
pub mod planner_contest;
pub mod provenance;
mod report;
pub mod results_page;
mod status;
pub mod step_stats;

pub use data_check::DataCheck;
pub use file::{
    DatasetEntry, EvalSection, ExperimentFile, ExtrinsicEntry, ExtrinsicPick, FigureKind,
    FileError, PickedExtrinsic, ResolvedPicks, Sweep, Variant, path_safe,
};
pub use report::{Group, Report, mean_sample_std, report};
pub use status::{CellLine, CellState, cell_states};

use std::cell::RefCell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use serde::{Deserialize, Serialize};

use crate::algo::agent::LoadedRun;
use crate::algo::train::{TrainInput, train_run};
use crate::algo::{Algo, TrainConfig};
use crate::dataset::Dataset;
use crate::eval::trained::{EvalConfig, EvalObserver, EvalSummary, evaluate_run};
use crate::eval::{EpisodeResult, StepInfo};
use crate::planner::StepReport;
use crate::policy::ExtrinsicPolicy;
pub use inputs::{CellInputs, ChangedCell, DatasetInputs, EvalInputs, ExtrinsicInputs};
pub use provenance::{Invocation, Provenance};

/// One cell of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Position in the grid (shards split on it).
    pub index: usize,
    /// Folder name under `OUT/cells/`.
    pub id: String,
    /// Dataset name.
    pub dataset: String,
    /// Variant name.
    pub variant: String,
    /// The variant's algorithm.
    pub algo: Algo,
    /// The swept value (as written), if the experiment sweeps.
    pub sweep_value: Option<String>,
    /// Seed.
    pub seed: u64,
}

/// The layout of `result.json` that this library writes; a reader refuses a later one by name.
/// Files written before results carried a version read as 0, the same layout, and
/// `lmbope experiment migrate` stamps them ([`migrate::migrate_results`]).
pub const RESULT_SCHEMA_VERSION: u32 = 1;

/// A finished cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    /// The file's layout, [`RESULT_SCHEMA_VERSION`] when written (0: written before results
    /// carried a version).
    #[serde(default)]
    pub schema_version: u32,
    /// The cell.
    pub cell: Cell,
    /// Its evaluation.
    pub summary: EvalSummary,
    /// Mean p_t over the last half of each episode's steps ("converged" p_t, Fig. 3a); None
    /// without a planner.
    pub converged_p_t: Option<f64>,
    /// Seconds of training (0 when every stage came from the cache).
    pub train_secs: f64,
    /// Seconds each stage this cell trained took (`bc`, `dynamics`, `q_b`, ...); a stage taken
    /// from the cache or found finished is not in it, so the sums over a grid's cells are what
    /// each stage cost (empty in results written before stages were timed).
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub stage_secs: std::collections::BTreeMap<String, f64>,
    /// How each model stage of the cell's run stopped (patience, rule or budget; empty in
    /// results written before stops were recorded).
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub stages: std::collections::BTreeMap<String, crate::model::early_stop::StageStop>,
    /// What the result depends on (None in results written before inputs were recorded).
    #[serde(default)]
    pub inputs: Option<CellInputs>,
    /// What produced it (None in results written before provenance was recorded).
    #[serde(default)]
    pub provenance: Option<Provenance>,
    /// The planner's signals per step over the episodes (None without a planner, or in
    /// results written before they were recorded).
    #[serde(default)]
    pub step_stats: Option<step_stats::StepStats>,
    /// Where each arm led the planning ([`arm_lead`]); absent for cells without a planner of
    /// two or more arms, and in results written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_lead: Option<arm_lead::ArmLead>,
}

/// How `run_experiment` treats finished cells, and what it records of its caller.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Rerun the finished cells whose inputs no longer match the file (default: refuse).
    pub rerun_changed: bool,
    /// Run only the cells of the shard whose id contains one of these (empty: all of them), so
    /// that a part of a grid (one dataset, one variant) can be run first.
    pub only: Vec<String>,
    /// Where finished stages are shared (default `OUT/cache`): another experiment's cache lets
    /// an ablation reuse the models its baseline trained (entries are keyed by what they depend
    /// on and verified when read, so sharing never mixes runs up).
    pub cache: Option<PathBuf>,
    /// The caller's commit and command line, for each result's provenance.
    pub invocation: Invocation,
    /// After the shard's own cells, go on with the other shards' cells that no process holds
    /// (lanes: N processes on one folder share out its cells, each starting with its own).
    pub then_other_shards: bool,
}

/// Where recordings of cells go.
pub trait CellSink: Sync {
    /// The observer of `cell`'s evaluation.
    fn observer<'a>(&'a self, cell: &'a Cell, dir: &Path) -> Box<dyn EvalObserver + 'a>;
    /// An event of the cell's training (before its evaluation): epochs as they end, stages
    /// found finished or taken from the cache.
    fn on_train(&self, _cell: &Cell, _dir: &Path, _event: &crate::algo::train::TrainEvent<'_>) {}
    /// A cell finished, with its result (its observer is dropped before this call): the sink
    /// may record the result's provenance and inputs before it closes the recording. An error
    /// (a recording that could not be written whole) ends the run before the cell's result is
    /// written, so the cell counts as not run and runs again on resume.
    fn finished(&self, _result: &CellResult, _dir: &Path) -> Result<(), SinkError> {
        Ok(())
    }
}

/// A cell's recording could not be finished; the message names the file.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct SinkError(pub String);

/// A sink that records nothing.
pub struct NoSink;

impl CellSink for NoSink {
    fn observer<'a>(&'a self, _cell: &'a Cell, _dir: &Path) -> Box<dyn EvalObserver + 'a> {
        Box::new(crate::eval::trained::NoObserver)
    }
}

/// Progress of an experiment.
#[derive(Debug, Clone)]
pub enum ExperimentEvent<'a> {
    /// A cell starts (`done` cells of this shard finished before).
    Cell {
        /// The cell.
        cell: &'a Cell,
        /// Cells of this shard before it.
        position: usize,
        /// Cells in this shard.
        total: usize,
    },
    /// Every input was read and every finished cell matches the file (or was cleared for a
    /// rerun); the first cell starts next.
    InputsChecked {
        /// Finished cells that will run again (`--rerun-changed`).
        rerun: &'a [ChangedCell],
    },
    /// A cell was found finished.
    Skipped(&'a Cell),
    /// An episode of the current cell ended.
    Episode(&'a EpisodeResult),
    /// A cell ended.
    Finished(&'a CellResult),
    /// The datasets' `extrinsic_pick`s were decided by their BC cells (before the cells that
    /// use them start).
    Picked(&'a [PickedExtrinsic]),
    /// Another process (a shard, a second run on the folder) holds this cell: this one goes
    /// on with the others and comes back to it at the end.
    PutOff {
        /// The cell.
        cell: &'a Cell,
        /// Who runs it (`pid 123: lmbope experiment run ...`).
        holder: &'a str,
    },
    /// Another process still holds this cell when every other is done: this one waits for
    /// it, then keeps its result.
    WaitingFor {
        /// The cell.
        cell: &'a Cell,
        /// Who runs it (`pid 123: lmbope experiment run ...`).
        holder: &'a str,
    },
}

/// Errors of experiments.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// The experiment file is wrong.
    #[error("{0}")]
    File(String),
    /// The experiment file cannot be used, or a cell's config cannot be made from it.
    #[error(transparent)]
    Invalid(#[from] FileError),
    /// Training or loading a cell's run failed.
    #[error(transparent)]
    Run(#[from] crate::algo::checkpoint::RunError),
    /// Reading a dataset failed.
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    /// Reading one of the experiment file's dataset entries failed.
    #[error("{experiment}: dataset '{entry}': {detail}")]
    DatasetEntry {
        /// The experiment's name.
        experiment: String,
        /// The entry's name.
        entry: String,
        /// What went wrong (in the message, so not also a source for the error chain).
        detail: Box<crate::dataset::DatasetError>,
    },
    /// Evaluation failed.
    #[error(transparent)]
    Eval(#[from] crate::eval::EvalError),
    /// A cell's lock could not be taken.
    #[error(transparent)]
    Lock(#[from] crate::output_lock::LockError),
    /// A cell's recording could not be written (its result is not written either).
    #[error("{0} (the cell's result was not written: it runs again on resume)")]
    Recording(#[from] SinkError),
    /// Finished cells no longer match the experiment file.
    #[error(
        "{} finished cell(s) of {out} no longer match the experiment file (what differs, \
         stored -> now):{}\nrerun them with --rerun-changed, or choose another --out",
        changed.len(),
        inputs::describe_changed(changed, 6)
    )]
    Changed {
        /// The output folder.
        out: String,
        /// The cells and what differs.
        changed: Vec<ChangedCell>,
    },
    /// Writing a result failed.
    #[error("{file}: {detail}")]
    Io {
        /// The file.
        file: String,
        /// What failed.
        detail: String,
    },
}

impl ExperimentError {
    /// A file that could not be read or written, or does not hold what it should.
    pub(crate) fn io(path: &Path, detail: impl ToString) -> Self {
        Self::Io {
            file: path.display().to_string(),
            detail: detail.to_string(),
        }
    }
}

/// What a cell's evaluation gives its result.
struct Evaluated {
    summary: EvalSummary,
    converged_p_t: Option<f64>,
    step_stats: Option<step_stats::StepStats>,
    arm_lead: Option<arm_lead::ArmLead>,
}

/// Keeps every episode's planning reports (p_t, ESS, arm returns by step) and contested steps,
/// and forwards everything.
struct PtCollector<'a> {
    inner: &'a dyn EvalObserver,
    on_episode: &'a (dyn Fn(&EpisodeResult) + Sync),
    per_episode: std::sync::Mutex<HashMap<usize, Vec<step_stats::StepSignals>>>,
    /// The task's state features for the lead table.
    features: Vec<(&'static str, usize)>,
    /// Each episode's contested steps and the number of arms.
    leads: std::sync::Mutex<HashMap<usize, (usize, Vec<arm_lead::LeadStep>)>>,
}

impl EvalObserver for PtCollector<'_> {
    fn wants_poses(&self) -> bool {
        self.inner.wants_poses()
    }

    fn on_scene(&self, scene: &crate::task::Scene) {
        self.inner.on_scene(scene);
    }

    fn on_step(&self, episode: usize, step: &StepInfo<'_>, report: Option<&StepReport>) {
        if let Some(r) = report {
            self.per_episode
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .entry(episode)
                .or_default()
                .push(step_stats::StepSignals::of(step.step, r));
            let mut leads = self.leads.lock().unwrap_or_else(|p| p.into_inner());
            let e = leads.entry(episode).or_default();
            e.0 = r.arm_mean_returns.len();
            e.1.extend(arm_lead::LeadStep::of(
                r,
                step.obs,
                step.action,
                &self.features,
            ));
        }
        self.inner.on_step(episode, step, report);
    }

    fn on_episode(&self, episode: usize, result: &EpisodeResult) {
        self.inner.on_episode(episode, result);
        (self.on_episode)(result);
    }
}

impl PtCollector<'_> {
    /// Mean p_t over the second half of each episode's steps, averaged over episodes.
    fn converged(&self) -> Option<f64> {
        let m = self.per_episode.lock().unwrap_or_else(|p| p.into_inner());
        let tails: Vec<f64> = m
            .values()
            .filter(|v| !v.is_empty())
            .map(|v| {
                let tail = &v[v.len() / 2..];
                tail.iter().map(|s| s.p_t).sum::<f64>() / tail.len() as f64
            })
            .collect();
        (!tails.is_empty()).then(|| tails.iter().sum::<f64>() / tails.len() as f64)
    }

    /// Where each arm led, over the episodes in order (the same bits whatever thread ran
    /// which episode).
    fn arm_lead(&self) -> Option<arm_lead::ArmLead> {
        let m = self.leads.lock().unwrap_or_else(|p| p.into_inner());
        let mut episodes: Vec<&usize> = m.keys().collect();
        episodes.sort();
        let arms = m.values().map(|(a, _)| *a).max().unwrap_or(0);
        let steps: Vec<arm_lead::LeadStep> = episodes
            .iter()
            .flat_map(|e| m[e].1.iter().cloned())
            .collect();
        arm_lead::ArmLead::of(&steps, arms, &self.features)
    }

    /// The per-step moments, summed in episode order (the same bits whatever thread ran
    /// which episode).
    fn step_stats(&self) -> Option<step_stats::StepStats> {
        let m = self.per_episode.lock().unwrap_or_else(|p| p.into_inner());
        let mut episodes: Vec<&usize> = m.keys().collect();
        episodes.sort();
        let mut s = step_stats::StepStats::default();
        for e in episodes {
            for signals in &m[e] {
                s.add_signals(signals);
            }
        }
        (!s.signals.is_empty()).then_some(s)
    }
}

/// A `--shard` that is not `I/N` with 0 <= I < N.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--shard '{given}': {detail}")]
pub struct ShardError {
    /// The text given.
    pub given: String,
    /// What is wrong.
    pub detail: String,
}

/// `I/N`: this process runs cells `index % N == I`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// I.
    pub index: usize,
    /// N.
    pub count: usize,
}

impl Shard {
    /// Parses `I/N` (0 <= I < N).
    pub fn parse(s: &str) -> Result<Self, ShardError> {
        let bad = |detail: String| ShardError {
            given: s.to_string(),
            detail,
        };
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| bad("expected I/N, e.g. 0/4".into()))?;
        let (index, count) = (
            i.trim().parse::<usize>().map_err(|e| bad(e.to_string()))?,
            n.trim().parse::<usize>().map_err(|e| bad(e.to_string()))?,
        );
        if count == 0 || index >= count {
            return Err(bad("expected 0 <= I < N".into()));
        }
        Ok(Self { index, count })
    }

    /// All cells.
    pub const ALL: Self = Self { index: 0, count: 1 };

    /// Whether the cell is this shard's.
    pub fn owns(&self, cell: &Cell) -> bool {
        cell.index % self.count == self.index
    }
}

/// The result file of a cell.
pub fn result_path(out: &Path, cell: &Cell) -> PathBuf {
    out.join("cells").join(&cell.id).join("result.json")
}

/// The size a cell's dataset is cut to (a sweep over `dataset.size`), or None.
fn size_of(exp: &ExperimentFile, cell: &Cell) -> Result<Option<usize>, ExperimentError> {
    match (&exp.sweep, &cell.sweep_value) {
        (Some(s), Some(v)) if s.key == "dataset.size" => v.parse().map(Some).map_err(|_| {
            ExperimentError::File(format!(
                "{}: sweep value '{v}' of dataset.size is not a number",
                exp.name
            ))
        }),
        _ => Ok(None),
    }
}

/// The datasets a run reads, each once: the extrinsic pick's measurement and every batch of
/// cells (a pick file runs up to three) share one read of an entry's files.
#[derive(Default)]
struct DatasetReads(RefCell<HashMap<String, Rc<Dataset>>>);

impl DatasetReads {
    /// Entry `d` of `exp`, read on the first call. Keyed by the entry's name, files and size,
    /// so the pick-resolved copy of a file finds the original's reads.
    fn get(
        &self,
        exp: &ExperimentFile,
        d: &DatasetEntry,
        base: &Path,
    ) -> Result<Rc<Dataset>, ExperimentError> {
        let key = format!("{}\u{0}{:?}\u{0}{:?}", d.name, d.paths, d.size);
        if let Some(ds) = self.0.borrow().get(&key) {
            return Ok(Rc::clone(ds));
        }
        let read = exp.load_dataset(d, base);
        let ds = Rc::new(read.map_err(|detail| ExperimentError::DatasetEntry {
            experiment: exp.name.clone(),
            entry: d.name.clone(),
            detail: Box::new(detail),
        })?);
        self.0.borrow_mut().insert(key, Rc::clone(&ds));
        Ok(ds)
    }
}

/// The datasets the cells train on, each made once: the named ones, and their cuts for a sweep
/// over `dataset.size`; with each one's transition count and fingerprint.
struct CellData {
    named: HashMap<String, Rc<Dataset>>,
    cut: HashMap<(String, usize), Dataset>,
    prints: HashMap<(String, Option<usize>), (usize, String)>,
}

impl CellData {
    fn new(
        exp: &ExperimentFile,
        cells: &[Cell],
        named: HashMap<String, Rc<Dataset>>,
    ) -> Result<Self, ExperimentError> {
        let mut d = Self {
            named,
            cut: HashMap::new(),
            prints: HashMap::new(),
        };
        for c in cells {
            let size = size_of(exp, c)?;
            if let Some(n) = size
                && !d.cut.contains_key(&(c.dataset.clone(), n))
            {
                let cut = d.get(&c.dataset, None)?.subsample(n, exp.data_seed);
                d.cut.insert((c.dataset.clone(), n), cut);
            }
            if !d.prints.contains_key(&(c.dataset.clone(), size)) {
                let print = data_print(d.get(&c.dataset, size)?);
                d.prints.insert((c.dataset.clone(), size), print);
            }
        }
        Ok(d)
    }

    fn get(&self, name: &str, size: Option<usize>) -> Result<&Dataset, ExperimentError> {
        let ds = match size {
            Some(n) => self.cut.get(&(name.to_string(), n)),
            None => self.named.get(name).map(|d| &**d),
        };
        ds.ok_or_else(|| ExperimentError::File(format!("no dataset '{name}'")))
    }
}

/// A dataset's transition count and fingerprint, as a cell's [`DatasetInputs`] stores them:
/// the runner and [`DataCheck`] compare data through this one function.
pub(crate) fn data_print(ds: &Dataset) -> (usize, String) {
    let t = ds.transitions();
    (t.len(), crate::algo::train::data_fingerprint(&t))
}

/// The evaluation settings of `cell` that shape its scores.
pub(crate) fn eval_inputs(exp: &ExperimentFile, cell: &Cell) -> EvalInputs {
    let variant = exp.variant_of(cell);
    EvalInputs {
        episodes: exp.eval.episodes,
        seed: exp.eval.seed,
        max_steps: exp.eval.max_steps,
        reward: variant
            .as_ref()
            .and_then(|v| v.eval_reward)
            .or(exp.eval.reward),
        reward_in_rollouts: variant.as_ref().is_none_or(|v| v.plan_with_eval_reward),
    }
}

/// Reads a finished cell's result.
pub fn read_result(path: &Path) -> Result<CellResult, ExperimentError> {
    let io = |e: &dyn std::fmt::Display| ExperimentError::io(path, e);
    let text = std::fs::read_to_string(path).map_err(|e| io(&e))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| io(&e))?;
    check_schema_version(&value).map_err(|e| io(&e))?;
    serde_json::from_value(value).map_err(|e| io(&e))
}

/// A result's `schema_version` is one this library reads: absent (written before versions)
/// or at most [`RESULT_SCHEMA_VERSION`].
fn check_schema_version(value: &serde_json::Value) -> Result<u32, String> {
    match value.get("schema_version") {
        None => Ok(0),
        Some(v) => match v.as_u64() {
            Some(n) if n <= u64::from(RESULT_SCHEMA_VERSION) => Ok(n as u32),
            Some(n) => Err(format!(
                "schema_version {n}: written by a newer lmbope (this one reads result.json up to \
                 schema_version {RESULT_SCHEMA_VERSION}); read it with that version"
            )),
            None => Err(format!(
                "schema_version {v}: expected a whole number (the result.json layout, at most \
                 {RESULT_SCHEMA_VERSION})"
            )),
        },
    }
}

/// Every extrinsic policy a selected cell may use (each candidate of a pick) maps its dataset's
/// observations to its actions: refused before any cell runs, not at the first cell with an
/// extrinsic arm, after the others.
fn check_extrinsic_fits(
    exp: &ExperimentFile,
    base: &Path,
    reads: &DatasetReads,
    cells: &[Cell],
) -> Result<(), ExperimentError> {
    let mut dims: HashMap<String, (usize, usize)> = HashMap::new();
    for c in cells.iter().filter(|c| c.algo.extrinsic()) {
        let Some(entry) = exp.datasets.iter().find(|d| d.name == c.dataset) else {
            continue;
        };
        let ds = reads.get(exp, entry, base)?;
        for name in exp.extrinsic_of(c) {
            // A name with no [[extrinsic]] entry is refused where the cell's inputs are read.
            let Some(e) = exp.extrinsic.iter().find(|e| e.name == name) else {
                continue;
            };
            let (obs, act) = match dims.get(&name) {
                Some(&d) => d,
                None => {
                    let p = ExtrinsicPolicy::load(&base.join(&e.path))
                        .map_err(|e| ExperimentError::File(e.to_string()))?;
                    let d = (p.obs_dim(), p.act_dim());
                    dims.insert(name.clone(), d);
                    d
                }
            };
            if (obs, act) != (ds.obs_dim(), ds.act_dim()) {
                return Err(ExperimentError::File(format!(
                    "{}: [[extrinsic]] '{name}' ({}) maps {obs} observations to {act} actions, \
                     but dataset '{}' has obs_dim {} and act_dim {} (cell {}); no cell was run",
                    exp.name,
                    e.path,
                    entry.name,
                    ds.obs_dim(),
                    ds.act_dim(),
                    c.id
                )));
            }
        }
    }
    Ok(())
}

/// Runs the cells of `shard` that have no result yet. Every input is read and checked first;
/// finished cells whose stored inputs differ from what the file makes of them now are refused
/// ([`ExperimentError::Changed`]) or, with `opts.rerun_changed`, cleared and run again.
pub fn run_experiment(
    exp: &ExperimentFile,
    base: &Path,
    out: &Path,
    shard: Shard,
    opts: &RunOptions,
    sink: &dyn CellSink,
    on_event: &mut dyn FnMut(ExperimentEvent<'_>),
) -> Result<Vec<CellResult>, ExperimentError> {
    // The evaluation settings again: the command line may have changed them after parsing.
    let mut check = crate::validation::Checker::new();
    check.section("eval", &exp.eval);
    check
        .finish()
        .map_err(|e| ExperimentError::File(format!("{}: {e}", exp.name)))?;
    let cells = selected_cells(exp, shard, opts)?;
    let reads = DatasetReads::default();
    check_extrinsic_fits(exp, base, &reads, &cells)?;
    if !exp.has_picks() {
        return run_cells(
            exp,
            base,
            &reads,
            out,
            &cells,
            Some(shard),
            opts,
            sink,
            on_event,
        );
    }
    measure_candidates(exp, &cells, base, &reads, out)?;
    let resolve = || resolve_picks_in(exp, out);
    let waits = |picks: &ResolvedPicks, c: &Cell| {
        c.algo.extrinsic() && picks.pending.iter().any(|(d, _)| d == &c.dataset)
    };
    // First the cells that wait for nothing, this selection's BC cells first: another
    // shard's extrinsic cells may wait for them.
    let picks = resolve();
    on_event(ExperimentEvent::Picked(&picks.picked));
    let (waiting, mut ready): (Vec<Cell>, Vec<Cell>) =
        cells.into_iter().partition(|c| waits(&picks, c));
    ready.sort_by_key(|c| c.algo != Algo::Bc);
    let mut results = run_cells(
        &picks.file,
        base,
        &reads,
        out,
        &ready,
        Some(shard),
        opts,
        sink,
        on_event,
    )?;
    if waiting.is_empty() {
        return Ok(results);
    }
    // Then the BC cells the others still wait for, whichever shard or `--only` selects them:
    // they are those cells' inputs. Two shards may both run one; they write the same files,
    // each through a temporary name.
    // (A stale result counts as missing: running it again is refused, or done with
    // `--rerun-changed`, as for any other cell.)
    let missing = pick_inputs_missing(exp, &picks, &waiting);
    if !missing.is_empty() {
        results.extend(run_cells(
            exp, base, &reads, out, &missing, None, opts, sink, on_event,
        )?);
    }
    let decided = resolve();
    if let Some((d, missing)) = decided
        .pending
        .iter()
        .find(|(d, _)| waiting.iter().any(|c| &c.dataset == d))
    {
        return Err(ExperimentError::File(format!(
            "{}: dataset '{d}' picks its extrinsic policy by scores that are missing: {}",
            exp.name,
            missing.join(", ")
        )));
    }
    let new: Vec<PickedExtrinsic> = decided
        .picked
        .iter()
        .filter(|p| !picks.picked.contains(p))
        .cloned()
        .collect();
    on_event(ExperimentEvent::Picked(&new));
    results.extend(run_cells(
        &decided.file,
        base,
        &reads,
        out,
        &waiting,
        Some(shard),
        opts,
        sink,
        on_event,
    )?);
    Ok(results)
}

/// Measures, once, the extrinsic candidates without a `score` of the datasets whose
/// extrinsic cells are selected, each alone in its dataset's task.
fn measure_candidates(
    exp: &ExperimentFile,
    cells: &[Cell],
    base: &Path,
    reads: &DatasetReads,
    out: &Path,
) -> Result<(), ExperimentError> {
    let picking = exp.datasets.iter().filter(|d| {
        d.extrinsic_pick.is_some()
            && cells
                .iter()
                .any(|c| c.dataset == d.name && c.algo.extrinsic())
    });
    for d in picking {
        measure_unscored(exp, d, base, reads, out)?;
    }
    Ok(())
}

/// The BC cells whose scores the `waiting` cells' extrinsic picks still need.
fn pick_inputs_missing(exp: &ExperimentFile, picks: &ResolvedPicks, waiting: &[Cell]) -> Vec<Cell> {
    picks
        .pending
        .iter()
        .filter(|(d, _)| waiting.iter().any(|c| &c.dataset == d))
        .flat_map(|(d, ids)| {
            exp.pick_bc_cells(d)
                .into_iter()
                .filter(|c| ids.contains(&c.id))
        })
        .collect()
}

/// The cells a run takes on, in the order it runs them: the shard's own (those of `--only`),
/// in the file's run order; with `then_other_shards` the other shards' after them.
fn selected_cells(
    exp: &ExperimentFile,
    shard: Shard,
    opts: &RunOptions,
) -> Result<Vec<Cell>, ExperimentError> {
    let selected =
        |c: &Cell| opts.only.is_empty() || opts.only.iter().any(|p| c.id.contains(p.as_str()));
    let (own, others): (Vec<Cell>, Vec<Cell>) = exp
        .in_run_order(exp.cells())
        .into_iter()
        .filter(|c| selected(c))
        .partition(|c| shard.owns(c));
    let cells: Vec<Cell> = if opts.then_other_shards {
        own.into_iter().chain(others).collect()
    } else {
        own
    };
    if cells.is_empty() && !opts.only.is_empty() {
        return Err(ExperimentError::File(format!(
            "{}: no cell of this shard has an id containing {}",
            exp.name,
            opts.only
                .iter()
                .map(|p| format!("'{p}'"))
                .collect::<Vec<_>>()
                .join(" or ")
        )));
    }
    Ok(cells)
}

/// The file's extrinsic picks as the results under `out` decide them: the finished BC cells'
/// scores (a result made with other settings than the file's decides nothing) and the kept
/// measured scores. The runner and the report decide alike.
pub(crate) fn resolve_picks_in(exp: &ExperimentFile, out: &Path) -> ResolvedPicks {
    resolve_picks_from(exp, out, &|c| {
        read_result(&result_path(out, c))
            .ok()
            .and_then(|r| pick_score(exp, &r, None))
    })
}

/// A finished BC cell's score as the extrinsic pick reads it: none for a result made with
/// other settings than the file's (or, with `data`, on other data).
pub(crate) fn pick_score(
    exp: &ExperimentFile,
    r: &CellResult,
    data: Option<&DataCheck>,
) -> Option<f64> {
    status::stale_keys(exp, r, data)
        .is_empty()
        .then_some(r.summary.mean_normalized_score)
}

/// [`resolve_picks_in`] with the BC cells' scores from `bc_score` ([`pick_score`] of results
/// a caller has read already).
pub(crate) fn resolve_picks_from(
    exp: &ExperimentFile,
    out: &Path,
    bc_score: &dyn Fn(&Cell) -> Option<f64>,
) -> ResolvedPicks {
    exp.resolve_picks(bc_score, &|n| {
        let e = exp.extrinsic.iter().find(|e| e.name == n)?;
        extrinsic_score::kept_score(out, n, &e.path, &exp.eval)
    })
}

/// The fingerprint of an actor's weights that cells' inputs and kept scores record.
fn actor_print(p: &ExtrinsicPolicy) -> String {
    format!("{:016x}", crate::algo::train::fnv1a(&p.fingerprint()))
}

/// Measures (or finds kept) the score of each of `d`'s pick candidates that the file gives
/// none, in the dataset's task.
fn measure_unscored(
    exp: &ExperimentFile,
    d: &DatasetEntry,
    base: &Path,
    reads: &DatasetReads,
    out: &Path,
) -> Result<(), ExperimentError> {
    let unscored: Vec<&ExtrinsicEntry> = d
        .extrinsic
        .iter()
        .flatten()
        .filter_map(|n| exp.extrinsic.iter().find(|e| &e.name == n))
        .filter(|e| e.score.is_none())
        .collect();
    if unscored.is_empty() {
        return Ok(());
    }
    // The dataset decides the task (when the entry names none) and the scores' reference.
    let ds = reads.get(exp, d, base)?;
    let task = match &d.task {
        Some(t) => t.clone(),
        None => exp.task_of(d, &ds)?,
    };
    let spec = crate::task::spec(&task).map_err(|e| ExperimentError::File(e.to_string()))?;
    let reference = spec.score_reference(ds.meta.reference_scores.as_ref());
    for e in unscored {
        let policy = ExtrinsicPolicy::load(&base.join(&e.path))
            .map_err(|e| ExperimentError::File(e.to_string()))?;
        let fingerprint = actor_print(&policy);
        let req = extrinsic_score::ScoreRequest {
            name: &e.name,
            path: &e.path,
            policy: &policy,
            fingerprint: &fingerprint,
            task: &task,
            reference,
        };
        extrinsic_score::ensure_score(out, &req, &exp.eval)?;
    }
    Ok(())
}

/// Runs `cells` of a file whose extrinsic picks are decided for them (see [`run_experiment`]).
/// A cell another process holds (a second `experiment run` on the same folder, a shard) is
/// put off to the end of the list, so that processes on one folder share out its cells; at
/// the end this one waits for those still held and keeps their results: every one with
/// `wait_for` None, else those of that shard (another shard's cell is its own process's).
#[allow(clippy::too_many_arguments)]
fn run_cells(
    exp: &ExperimentFile,
    base: &Path,
    reads: &DatasetReads,
    out: &Path,
    cells: &[Cell],
    wait_for: Option<Shard>,
    opts: &RunOptions,
    sink: &dyn CellSink,
    on_event: &mut dyn FnMut(ExperimentEvent<'_>),
) -> Result<Vec<CellResult>, ExperimentError> {
    let prepared = prepare_cells(exp, base, reads, cells)?;
    clear_changed(out, cells, &prepared.inputs, opts, on_event)?;
    let ctx = CellRun {
        exp,
        out,
        opts,
        sink,
        prepared: &prepared,
    };
    let mut results = Vec::new();
    let mut deferred = Vec::new();
    let total = cells.len();
    for (position, (cell, inputs)) in cells.iter().zip(&prepared.inputs).enumerate() {
        if result_path(out, cell).exists() {
            on_event(ExperimentEvent::Skipped(cell));
            continue;
        }
        let dir = out.join("cells").join(&cell.id);
        let lock = match crate::output_lock::OutputLock::exclusive(&dir, CELL_LOCK) {
            Ok(lock) => lock,
            Err(crate::output_lock::LockError::Held { holder, .. }) => {
                on_event(ExperimentEvent::PutOff {
                    cell,
                    holder: &holder,
                });
                deferred.push((position, cell, inputs));
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        results.extend(ctx.run_locked(cell, inputs, (position, total), lock, on_event)?);
    }
    for (position, cell, inputs) in deferred {
        if result_path(out, cell).exists() {
            on_event(ExperimentEvent::Skipped(cell));
            continue;
        }
        // Another shard's cell that its own process runs: that process keeps its result.
        if wait_for.is_some_and(|s| !s.owns(cell)) {
            continue;
        }
        let dir = out.join("cells").join(&cell.id);
        let mut holder = None;
        let lock = crate::output_lock::OutputLock::exclusive_waiting(&dir, CELL_LOCK, &mut |h| {
            holder = Some(h.to_string())
        })?;
        if let Some(h) = &holder {
            on_event(ExperimentEvent::WaitingFor { cell, holder: h });
        }
        results.extend(ctx.run_locked(cell, inputs, (position, total), lock, on_event)?);
    }
    Ok(results)
}

/// The lock file in a cell's folder: one process runs a cell.
const CELL_LOCK: &str = ".lmbope-cell.lock";

/// Everything the cells of one `run_cells` call read, checked before the first long step.
struct PreparedCells {
    data: CellData,
    extrinsic: HashMap<String, ExtrinsicPolicy>,
    /// Each cell's inputs, in the cells' order.
    inputs: Vec<CellInputs>,
}

/// Reads the cells' datasets and extrinsic policies, checks each planner's memory and makes
/// each cell's inputs.
fn prepare_cells(
    exp: &ExperimentFile,
    base: &Path,
    reads: &DatasetReads,
    cells: &[Cell],
) -> Result<PreparedCells, ExperimentError> {
    // Check every input before the first long step (the datasets of the cells to run).
    let mut datasets: HashMap<String, Rc<Dataset>> = HashMap::new();
    for d in &exp.datasets {
        if cells.iter().any(|c| c.dataset == d.name) {
            datasets.insert(d.name.clone(), reads.get(exp, d, base)?);
        }
    }
    let mut extrinsic: HashMap<String, ExtrinsicPolicy> = HashMap::new();
    for e in &exp.extrinsic {
        let p = base.join(&e.path);
        let pol = ExtrinsicPolicy::load(&p).map_err(|e| ExperimentError::File(e.to_string()))?;
        extrinsic.insert(e.name.clone(), pol);
    }
    let data = CellData::new(exp, cells, datasets)?;
    let mut all_inputs: Vec<CellInputs> = Vec::new();
    for c in cells {
        let cfg = exp.config_of(c)?;
        let size = size_of(exp, c)?;
        let ds = data.get(&c.dataset, size)?;
        if c.algo != Algo::Bc {
            let sizes = cfg.plan_sizes(c.algo, ds.obs_dim(), ds.act_dim());
            let at_once = exp.eval.threads.min(exp.eval.episodes);
            cfg.planner
                .check_memory(&sizes, at_once, exp.eval.memory_limit_mb)
                .map_err(|e| ExperimentError::File(format!("{} (cell {}): {e}", exp.name, c.id)))?;
        }
        let (transitions, fingerprint) = data
            .prints
            .get(&(c.dataset.clone(), size))
            .cloned()
            .ok_or_else(|| ExperimentError::File(format!("no dataset '{}'", c.dataset)))?;
        let entry = exp
            .datasets
            .iter()
            .find(|d| d.name == c.dataset)
            .ok_or_else(|| ExperimentError::File(format!("no dataset '{}'", c.dataset)))?;
        let ext = exp
            .extrinsic_of(c)
            .iter()
            .map(|n| {
                let e = exp.extrinsic.iter().find(|e| &e.name == n);
                match (e, extrinsic.get(n)) {
                    (Some(e), Some(p)) => Ok(ExtrinsicInputs {
                        name: n.clone(),
                        path: e.path.clone(),
                        fingerprint: actor_print(p),
                    }),
                    _ => Err(ExperimentError::File(format!("no extrinsic '{n}'"))),
                }
            })
            .collect::<Result<Vec<_>, _>>()?;
        all_inputs.push(CellInputs::new(
            cfg,
            DatasetInputs {
                name: c.dataset.clone(),
                paths: entry.paths.clone(),
                transitions,
                fingerprint,
            },
            ext,
            eval_inputs(exp, c),
        ));
    }
    Ok(PreparedCells {
        data,
        extrinsic,
        inputs: all_inputs,
    })
}

/// Finished cells whose inputs no longer match the file: refused, or with
/// `opts.rerun_changed` cleared so that they run again.
fn clear_changed(
    out: &Path,
    cells: &[Cell],
    all_inputs: &[CellInputs],
    opts: &RunOptions,
    on_event: &mut dyn FnMut(ExperimentEvent<'_>),
) -> Result<(), ExperimentError> {
    let mut changed: Vec<ChangedCell> = Vec::new();
    for (cell, now) in cells.iter().zip(all_inputs) {
        let p = result_path(out, cell);
        if !p.exists() {
            continue;
        }
        let old = read_result(&p)?;
        match &old.inputs {
            Some(i) if i.matches(now, cell.algo) => {}
            Some(i) => changed.push(ChangedCell {
                cell: cell.id.clone(),
                changes: i.changes(now, cell.algo),
                retrain: !i.same_training(now, cell.algo),
            }),
            None => changed.push(ChangedCell {
                cell: cell.id.clone(),
                changes: vec!["(the result was written before cells recorded their inputs)".into()],
                retrain: true,
            }),
        }
    }
    if !changed.is_empty() {
        if !opts.rerun_changed {
            return Err(ExperimentError::Changed {
                out: out.display().to_string(),
                changed,
            });
        }
        for c in &changed {
            let dir = out.join("cells").join(&c.cell);
            let gone = |p: PathBuf| -> Result<(), ExperimentError> {
                let r = if p.is_dir() {
                    std::fs::remove_dir_all(&p)
                } else if p.exists() {
                    std::fs::remove_file(&p)
                } else {
                    Ok(())
                };
                r.map_err(|e| ExperimentError::Io {
                    file: p.display().to_string(),
                    detail: format!("cannot clear a changed cell: {e}"),
                })
            };
            gone(dir.join("result.json"))?;
            gone(dir.join("recording.rrd"))?;
            if c.retrain {
                gone(dir.join("run"))?;
            }
        }
    }
    on_event(ExperimentEvent::InputsChecked { rerun: &changed });
    Ok(())
}

/// Seconds each stage a cell trained took, by stage.
type TrainedSecs = std::collections::BTreeMap<String, f64>;

/// What running one cell needs besides the cell.
struct CellRun<'a> {
    exp: &'a ExperimentFile,
    out: &'a Path,
    opts: &'a RunOptions,
    sink: &'a dyn CellSink,
    prepared: &'a PreparedCells,
}

impl CellRun<'_> {
    /// Runs a cell whose lock this process holds: trains (or finds trained) its run,
    /// evaluates it and writes its result; None when another process finished it first.
    fn run_locked(
        &self,
        cell: &Cell,
        inputs: &CellInputs,
        (position, total): (usize, usize),
        _lock: crate::output_lock::OutputLock,
        on_event: &mut dyn FnMut(ExperimentEvent<'_>),
    ) -> Result<Option<CellResult>, ExperimentError> {
        let (out, opts, sink) = (self.out, self.opts, self.sink);
        let res_path = result_path(out, cell);
        if res_path.exists() {
            on_event(ExperimentEvent::Skipped(cell));
            return Ok(None);
        }
        let dir = out.join("cells").join(&cell.id);
        on_event(ExperimentEvent::Cell {
            cell,
            position,
            total,
        });
        let started = provenance::now_utc();
        let (manifest, train_secs, stage_secs) = self.train(cell, inputs, &dir)?;
        let Evaluated {
            summary,
            converged_p_t,
            step_stats,
            arm_lead,
        } = self.evaluate(cell, inputs, &dir, on_event)?;
        let result = CellResult {
            schema_version: RESULT_SCHEMA_VERSION,
            cell: cell.clone(),
            summary,
            converged_p_t,
            arm_lead,
            train_secs,
            stage_secs,
            stages: manifest.stages,
            provenance: Some(Provenance::of(&opts.invocation, started, cell.seed)),
            inputs: Some(inputs.clone()),
            step_stats,
        };
        sink.finished(&result, &dir)?;
        let json = serde_json::to_string_pretty(&result).map_err(|e| ExperimentError::Io {
            file: res_path.display().to_string(),
            detail: e.to_string(),
        })?;
        crate::algo::checkpoint::write_atomic(&res_path, json.as_bytes())?;
        on_event(ExperimentEvent::Finished(&result));
        Ok(Some(result))
    }

    /// Trains the cell's run (stages found finished or in the cache are taken as they are):
    /// its manifest, the seconds of training and each trained stage's seconds.
    fn train(
        &self,
        cell: &Cell,
        inputs: &CellInputs,
        dir: &Path,
    ) -> Result<(crate::algo::checkpoint::RunManifest, f64, TrainedSecs), ExperimentError> {
        let (exp, out, opts, sink) = (self.exp, self.out, self.opts, self.sink);
        let (data, extrinsic) = (&self.prepared.data, &self.prepared.extrinsic);
        let entry = exp
            .datasets
            .iter()
            .find(|d| d.name == cell.dataset)
            .ok_or_else(|| ExperimentError::File(format!("no dataset '{}'", cell.dataset)))?;
        let ds = data.get(&cell.dataset, size_of(exp, cell)?)?;
        let ext_names = exp.extrinsic_of(cell);
        let input = TrainInput {
            dataset: ds,
            dataset_path: format!("{}:{}", entry.name, entry.paths.join("+")),
            task: exp.task_of(entry, ds)?,
            algo: cell.algo,
            config: inputs.config.clone(),
            extrinsic: ext_names
                .iter()
                .map(|n| {
                    extrinsic
                        .get(n)
                        .map(|p| (n.clone(), p.clone()))
                        .ok_or_else(|| ExperimentError::File(format!("no extrinsic '{n}'")))
                })
                .collect::<Result<_, _>>()?,
            cache: Some(opts.cache.clone().unwrap_or_else(|| out.join("cache"))),
            memory_limit_mb: exp.eval.memory_limit_mb,
        };
        let start = std::time::Instant::now();
        let mut trained = false;
        let mut stage_secs = std::collections::BTreeMap::new();
        let manifest = train_run(&input, &dir.join("run"), &mut |e| {
            use crate::algo::train::TrainEvent;
            match &e {
                TrainEvent::Start { .. } => trained = true,
                TrainEvent::Done {
                    stage,
                    secs: Some(s),
                } => {
                    stage_secs.insert(stage.to_string(), *s);
                }
                _ => {}
            }
            sink.on_train(cell, dir, &e);
        })?;
        let train_secs = if trained {
            start.elapsed().as_secs_f64()
        } else {
            0.0
        };
        Ok((manifest, train_secs, stage_secs))
    }

    /// Evaluates the cell's trained run: its summary, converged p_t, per-step signals and
    /// where each arm led.
    fn evaluate(
        &self,
        cell: &Cell,
        inputs: &CellInputs,
        dir: &Path,
        on_event: &mut dyn FnMut(ExperimentEvent<'_>),
    ) -> Result<Evaluated, ExperimentError> {
        let (exp, sink) = (self.exp, self.sink);
        let run = LoadedRun::load(&dir.join("run"))?;
        let eval_cfg = EvalConfig {
            episodes: inputs.eval.episodes,
            threads: exp.eval.threads,
            seed: inputs.eval.seed,
            reward: inputs.eval.reward,
            reward_in_rollouts: inputs.eval.reward_in_rollouts,
            max_steps: inputs.eval.max_steps,
            planner: None,
            log_dir: None,
            memory_limit_mb: exp.eval.memory_limit_mb,
        };
        let evaluated = {
            let obs = sink.observer(cell, dir);
            let (tx, rx) = std::sync::mpsc::channel::<EpisodeResult>();
            let tx = std::sync::Mutex::new(tx);
            let collector = PtCollector {
                inner: obs.as_ref(),
                on_episode: &move |r: &EpisodeResult| {
                    let _ = tx.lock().unwrap_or_else(|p| p.into_inner()).send(r.clone());
                },
                per_episode: Default::default(),
                features: arm_lead::state_features(&run.manifest.task),
                leads: Default::default(),
            };
            let summary = evaluate_run(&run, &eval_cfg, &collector)?;
            for r in rx.try_iter() {
                on_event(ExperimentEvent::Episode(&r));
            }
            Evaluated {
                summary,
                converged_p_t: collector.converged(),
                step_stats: collector.step_stats(),
                arm_lead: collector.arm_lead(),
            }
        };
        Ok(evaluated)
    }
}

/// A Slurm array script that runs the experiment's cells in `shards` shards.
pub fn slurm_script(file: &Path, out: &Path, shards: usize, exp: &ExperimentFile) -> String {
    format!(
        "#!/bin/bash\n\
         # {name}: {cells} cells in {shards} shards. Submit with: sbatch THIS_FILE\n\
         # then merge with: lmbope experiment report {out}\n\
         #SBATCH --job-name=lmbope-{name}\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task=2\n\
         #SBATCH --time=24:00:00\n\
         #SBATCH --output={out}/slurm-%A_%a.log\n\
         set -euo pipefail\n\
         lmbope experiment run {file} --out {out} --shard ${{SLURM_ARRAY_TASK_ID}}/{shards}\n",
        name = exp.name,
        cells = exp.cells().len(),
        last = shards.max(1) - 1,
        out = out.display(),
        file = file.display(),
    )
}

/// The configuration of a variant's training before the sweep and seed: its algorithm's
/// preset with the experiment's defaults and the variant's overrides laid over it.
pub fn base_config(
    algo: Algo,
    layers: &[&toml::Table],
    what: &str,
) -> Result<TrainConfig, crate::algo::ConfigError> {
    TrainConfig::from_table(algo, crate::algo::merged(layers), what)
}

#[cfg(test)]
mod tests;
