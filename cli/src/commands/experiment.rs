//! `lmbope experiment run | report | cells | slurm`: grids of cells from a TOML file, with a Rerun
//! recording per cell and one for the report.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::output::{out, outln};
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use lmbope::algo::train::TrainEvent;
use lmbope::eval::trained::EvalObserver;
use lmbope::eval::{EpisodeResult, StepInfo};
use lmbope::experiment::compare::group_key;
use lmbope::experiment::{
    Cell, CellLine, CellResult, CellSink, CellState, DataCheck, ExperimentEvent, ExperimentFile,
    FigureKind, Invocation, Report, RunOptions, Shard, SinkError, cell_states, report,
    run_experiment, slurm_script,
};
use lmbope::planner::StepReport;
use lmbope_viz::{CellTab, FigureView, Layout, Recorder};

/// Experiment subcommands.
#[derive(Subcommand)]
pub enum ExperimentCommand {
    /// Runs the cells of an experiment file that have no result yet (a killed run resumes).
    Run(RunArgs),
    /// Merges finished cells into OUT/report.md, OUT/report.csv and OUT/report.rrd.
    Report(ReportArgs),
    /// Prints a Slurm array script that runs the experiment in shards.
    Slurm(SlurmArgs),
    /// Lists the file's cells in grid order with their state in an output folder: finished,
    /// stale (made with other inputs than the file now makes), waiting (for the dataset's
    /// extrinsic pick) or missing.
    Cells(CellsArgs),
    /// Prints the keys (config, data, extrinsic files, evaluation, code version) that differ
    /// between the finished cells of two output folders, cells matched by id.
    Diff(DiffArgs),
    /// Writes one recording that overlays several output folders (versions of an experiment,
    /// or experiments over other extrinsic qualities): scores side by side, and the per-step
    /// mean and spread of p_t, each arm's return and ESS of every (dataset, variant, value).
    Compare(CompareArgs),
    /// Stamps the finished cells' result.json files written before results carried a
    /// schema_version with the current one (each file replaced whole; nothing else changes).
    Migrate(MigrateArgs),
    /// Copies the finished cells of FILE's grid from one folder to another (a run's results
    /// into the repository's kept folder, a kept folder back into runs/, or cells shared
    /// between two experiments), leaving out the ones stale against FILE; then writes the
    /// table over the destination (report.md, report.csv).
    Keep(KeepArgs),
    /// Gives kept cells without a recording the recordings of a re-run of the same file into
    /// another folder (with the stage cache, training nothing): a re-run cell whose episodes'
    /// returns equal the kept ones to the last digit takes the kept cell's place (the kept
    /// one moved to DST.kept/); one that differs is left alone and named.
    Adopt(AdoptArgs),
}

/// Arguments of `experiment adopt`.
#[derive(Args)]
pub struct AdoptArgs {
    /// The re-run's output folder (cells with result.json and recording.rrd).
    src: PathBuf,
    /// The folder of kept cells lacking recording.rrd.
    dst: PathBuf,
    /// Compare only; move nothing.
    #[arg(long)]
    dry_run: bool,
}

fn adopt(a: AdoptArgs) -> Result<()> {
    // The destination's cells change folders: no report or keep writes it meanwhile.
    let _lock = lmbope::output_lock::OutputLock::exclusive(&a.dst, ".lmbope-report.lock")?;
    let done = lmbope::experiment::adopt::adopt_recordings(&a.src, &a.dst, a.dry_run)?;
    for (id, old, new) in &done.differ {
        eprintln!("{id}: returns differ, left alone\n  kept {old:?}\n  new  {new:?}");
    }
    let verb = if a.dry_run { "equal" } else { "adopted" };
    for id in &done.adopted {
        outln!("{verb} {id}");
    }
    outln!(
        "{} cell(s) {verb}{}, {} differ, {} still without a finished re-run",
        done.adopted.len(),
        if a.dry_run || done.adopted.is_empty() {
            String::new()
        } else {
            format!(" (the kept ones moved to {})", done.moved_to.display())
        },
        done.differ.len(),
        done.waiting
    );
    if !done.differ.is_empty() {
        anyhow::bail!("{} cell(s) re-ran to other returns", done.differ.len());
    }
    Ok(())
}

/// Arguments of `experiment compare`.
#[derive(Args)]
pub struct CompareArgs {
    /// Output folders of `experiment run` (two or more).
    #[arg(required = true, num_args = 2..)]
    outs: Vec<PathBuf>,
    /// The recording to write (`.rrd`); a markdown table goes beside it (`.md`).
    #[arg(long)]
    out: PathBuf,
}

/// Arguments of `experiment diff`.
#[derive(Args)]
pub struct DiffArgs {
    /// The first output folder.
    a: PathBuf,
    /// The second output folder.
    b: PathBuf,
    /// Every cell with its own differing keys (default: each key once, with the number of
    /// cells it differs in).
    #[arg(long)]
    cells: bool,
    /// Compare the host, CPU and command line too.
    #[arg(long)]
    invocation: bool,
}

/// Arguments of `experiment run`.
#[derive(Args)]
pub struct RunArgs {
    /// The experiment file (TOML).
    file: PathBuf,
    /// Output folder (default runs/NAME).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run only the cells whose index is I modulo N.
    #[arg(long)]
    shard: Option<String>,
    /// Run only the cells whose id contains this text (repeatable: any of them), e.g.
    /// `--only hopper-medium-replay__` or `--only __l-mbop-e__`; the others are left as they are.
    #[arg(long)]
    only: Vec<String>,
    /// Share finished stages through this folder instead of OUT/cache, e.g. the cache of the
    /// experiment an ablation starts from (`--cache runs/table1/cache`).
    #[arg(long)]
    cache: Option<PathBuf>,
    /// Episodes per cell instead of the file's.
    #[arg(long)]
    episodes: Option<usize>,
    /// Steps per episode at most, instead of the file's.
    #[arg(long)]
    max_steps: Option<usize>,
    /// No Rerun recordings of the cells.
    #[arg(long)]
    no_record: bool,
    /// Run again the finished cells whose inputs (config, data, extrinsic files, evaluation
    /// settings) no longer match the file; without it such a folder is refused.
    #[arg(long)]
    rerun_changed: bool,
    /// Add this experiment's cells to a folder that holds another experiment's (its
    /// experiment.toml names another experiment); without it such a folder is refused.
    #[arg(long)]
    reuse_folder: bool,
    /// After this shard's cells, run the other shards' cells that no process holds: with
    /// `--shard I/N`, N processes (lanes) on one folder share out its cells, each starting
    /// with its own share and then helping the others.
    #[arg(long, requires = "shard")]
    then_others: bool,
    /// Keep each cell's result in this folder as the cell ends (compact, as `experiment keep`
    /// writes it), and when the run ends keep every finished cell there and write the table
    /// over them (report.md, report.csv): e.g. `--keep-to experiments/results/NAME`.
    #[arg(long)]
    keep_to: Option<PathBuf>,
}

/// Arguments of `experiment cells`.
#[derive(Args)]
pub struct CellsArgs {
    /// The experiment file (TOML).
    file: PathBuf,
    /// Output folder (default runs/NAME).
    #[arg(long)]
    out: Option<PathBuf>,
    /// List only cells in these states (repeatable): finished, stale, waiting, missing.
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(CellState::NAMES))]
    state: Vec<String>,
    /// One JSON object a line (the cell's index, id, dataset, variant, algo, sweep_value,
    /// seed, and its state, score and changes) instead of the table.
    #[arg(long)]
    json: bool,
    /// Compare the finished cells with the file's settings only, without reading the data to
    /// check its fingerprint.
    #[arg(long)]
    no_data_check: bool,
    /// Episodes per cell instead of the file's: as a run given `--episodes` made them.
    #[arg(long)]
    episodes: Option<usize>,
    /// Steps per episode at most instead of the file's: as a run given `--max-steps` made them.
    #[arg(long)]
    max_steps: Option<usize>,
}

/// Arguments of `experiment report`.
#[derive(Args)]
pub struct ReportArgs {
    /// The output folder of `experiment run`.
    out: PathBuf,
    /// The experiment file (default: the copy in OUT).
    #[arg(long)]
    file: Option<PathBuf>,
    /// Compare the finished cells with the file's settings only, without reading the data to
    /// check its fingerprint (a cell made on data remade since is then counted).
    #[arg(long)]
    no_data_check: bool,
}

/// The data a report or listing compares finished cells with (see [`DataCheck`]): read unless
/// `skip`, with a warning for each entry whose files could not be read.
fn data_check(exp: &ExperimentFile, file: &Path, skip: bool) -> Option<DataCheck> {
    if skip {
        return None;
    }
    let check = DataCheck::read(exp, &data_base(file));
    for (name, why) in &check.unread {
        eprintln!(
            "lmbope: warning: dataset '{name}' not read ({why}): its cells are compared with \
             the file's settings only, not with the data's fingerprint"
        );
    }
    Some(check)
}

/// A report's table as `OUT/report.md` and `OUT/report.csv`.
fn write_tables(out: &Path, rep: &lmbope::experiment::Report) -> Result<()> {
    lmbope::algo::checkpoint::write_atomic(&out.join("report.md"), rep.markdown.as_bytes())?;
    lmbope::algo::checkpoint::write_atomic(&out.join("report.csv"), rep.csv.as_bytes())?;
    Ok(())
}

/// Arguments of `experiment keep`.
#[derive(Args)]
pub struct KeepArgs {
    /// The experiment file whose grid and settings decide which cells go over.
    file: PathBuf,
    /// The folder the finished cells are taken from (an output folder or a kept one).
    #[arg(long)]
    from: PathBuf,
    /// The folder they are copied into (made if missing).
    #[arg(long)]
    to: PathBuf,
    /// Compare the cells with the file's settings only, without reading its data.
    #[arg(long)]
    no_data_check: bool,
}

fn keep(a: KeepArgs) -> Result<()> {
    let exp = ExperimentFile::read(&a.file).map_err(anyhow::Error::msg)?;
    keep_into(&exp, &a.file, &a.from, &a.to, a.no_data_check, false)
}

/// Keeps the finished cells of `exp` from `from` in `to` and writes the table there; with
/// `wait`, waits for another keep or report that writes `to` instead of refusing.
fn keep_into(
    exp: &ExperimentFile,
    file: &Path,
    from: &Path,
    to: &Path,
    no_data_check: bool,
    wait: bool,
) -> Result<()> {
    use lmbope::output_lock::OutputLock;
    let data = data_check(exp, file, no_data_check);
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    // One keep or report at a time writes into the destination.
    let _lock = if wait {
        OutputLock::exclusive_waiting(to, ".lmbope-report.lock", &mut |_| {})?
    } else {
        OutputLock::exclusive(to, ".lmbope-report.lock")?
    };
    let k = lmbope::experiment::keep::keep_cells(exp, from, to, data.as_ref())?;
    let (rep, _) = report(exp, to, data.as_ref()).map_err(anyhow::Error::msg)?;
    write_tables(to, &rep)?;
    outln!(
        "{} -> {}: {} result(s) copied, {} already there, {} stale left behind{}; {} of {} \
         cells finished there (report.md, report.csv)",
        from.display(),
        to.display(),
        k.copied.len(),
        k.unchanged,
        k.stale.len(),
        if k.scores > 0 {
            format!(", {} extrinsic score(s) copied", k.scores)
        } else {
            String::new()
        },
        rep.finished,
        rep.cells
    );
    for id in &k.stale {
        eprintln!(
            "lmbope: {id}: stale against {} (left behind)",
            file.display()
        );
    }
    Ok(())
}

/// Arguments of `experiment migrate`.
#[derive(Args)]
pub struct MigrateArgs {
    /// Experiment output folders (or kept results folders) holding `cells/<id>/result.json`.
    #[arg(required = true)]
    out: Vec<PathBuf>,
    /// Write nothing; list the results that would be stamped and fail if there are any.
    #[arg(long)]
    check: bool,
}

fn migrate(a: MigrateArgs) -> Result<()> {
    let mut behind = 0;
    for out in &a.out {
        // Not while a run writes results into the folder.
        let _lock = lmbope::output_lock::OutputLock::exclusive(out, ".lmbope-run.lock")?;
        let m = lmbope::experiment::migrate::migrate_results(out, a.check)?;
        let verb = if a.check { "to stamp" } else { "stamped" };
        outln!(
            "{}: {} result(s) {verb} with schema_version {}, {} already current",
            out.display(),
            m.stamped.len(),
            lmbope::experiment::RESULT_SCHEMA_VERSION,
            m.current
        );
        behind += m.stamped.len();
    }
    if a.check && behind > 0 {
        bail!(
            "{behind} result(s) predate result versions: run `lmbope experiment migrate` on the folders above"
        );
    }
    Ok(())
}

/// The header of the copy of the experiment file that `experiment run` keeps in its output
/// folder: `{COPY_HEADER}FILE{COPY_HEADER_BASE}BASE)`, BASE the folder its paths are relative to.
const COPY_HEADER: &str = "# copied from ";
const COPY_HEADER_BASE: &str = " (paths relative to ";

/// Where the dataset paths of `file` are relative to: the folder named in the header of the
/// copy `experiment run` keeps in its output folder, or else the file's own folder.
fn data_base(file: &Path) -> PathBuf {
    let first = std::fs::read_to_string(file)
        .ok()
        .and_then(|t| t.lines().next().map(str::to_string))
        .unwrap_or_default();
    if first.starts_with(COPY_HEADER)
        && let Some(at) = first.rfind(COPY_HEADER_BASE)
        && let Some(base) = first[at + COPY_HEADER_BASE.len()..].strip_suffix(')')
    {
        return PathBuf::from(base);
    }
    file.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf()
}

/// Arguments of `experiment slurm`.
#[derive(Args)]
pub struct SlurmArgs {
    /// The experiment file.
    file: PathBuf,
    /// Shards (array tasks).
    #[arg(long, default_value_t = 8)]
    shards: usize,
    /// Output folder (default runs/NAME).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs an experiment subcommand.
pub fn run(cmd: ExperimentCommand) -> Result<()> {
    match cmd {
        ExperimentCommand::Run(a) => run_cells(a),
        ExperimentCommand::Report(a) => make_report(a),
        ExperimentCommand::Diff(a) => diff(a),
        ExperimentCommand::Cells(a) => list_cells(a),
        ExperimentCommand::Compare(a) => compare(a),
        ExperimentCommand::Migrate(a) => migrate(a),
        ExperimentCommand::Keep(a) => keep(a),
        ExperimentCommand::Adopt(a) => adopt(a),
        ExperimentCommand::Slurm(a) => {
            let exp = ExperimentFile::read(&a.file).map_err(anyhow::Error::msg)?;
            let out = a.out.unwrap_or_else(|| default_out(&exp));
            out!("{}", slurm_script(&a.file, &out, a.shards, &exp));
            Ok(())
        }
    }
}

fn list_cells(a: CellsArgs) -> Result<()> {
    let mut exp = ExperimentFile::read(&a.file).map_err(anyhow::Error::msg)?;
    if let Some(n) = a.episodes {
        exp.eval.episodes = n;
    }
    if let Some(n) = a.max_steps {
        exp.eval.max_steps = Some(n);
    }
    let out = a.out.unwrap_or_else(|| default_out(&exp));
    let data = data_check(&exp, &a.file, a.no_data_check);
    let (_, states) = cell_states(&exp, &out, data.as_ref()).map_err(anyhow::Error::msg)?;
    let mut counts: Vec<(&str, usize)> = CellState::NAMES.into_iter().map(|n| (n, 0)).collect();
    for (_, s) in &states {
        if let Some(c) = counts.iter_mut().find(|(n, _)| *n == s.name()) {
            c.1 += 1;
        }
    }
    let listed = states
        .iter()
        .filter(|(_, s)| a.state.is_empty() || a.state.iter().any(|n| n == s.name()));
    if !a.json {
        let summary: Vec<String> = counts.iter().map(|(n, k)| format!("{k} {n}")).collect();
        outln!(
            "{}: {} cells in {}: {}",
            a.file.display(),
            states.len(),
            out.display(),
            summary.join(", ")
        );
    }
    for (c, s) in listed {
        if a.json {
            outln!("{}", serde_json::to_string(&CellLine::new(c, s))?);
        } else {
            let detail = match s {
                CellState::Finished(r) => format!("{:.1}", r.summary.mean_normalized_score),
                CellState::Stale(k) => k.join("; "),
                _ => String::new(),
            };
            outln!("{:>5}  {:<48} {:<8} {detail}", c.index, c.id, s.name());
        }
    }
    Ok(())
}

fn diff(a: DiffArgs) -> Result<()> {
    let d = lmbope::experiment::diff::diff_outputs(&a.a, &a.b, a.invocation)?;
    let (same, differ): (Vec<_>, Vec<_>) = d.cells.iter().partition(|(_, k)| k.is_empty());
    outln!(
        "{} cells finished in both: {} the same, {} differ; {} only in {}, {} only in {}",
        d.cells.len(),
        same.len(),
        differ.len(),
        d.only_a.len(),
        a.a.display(),
        d.only_b.len(),
        a.b.display()
    );
    if a.cells {
        for (id, keys) in &differ {
            outln!("{id}:");
            for k in keys {
                outln!("  {k}");
            }
        }
    } else {
        for (key, n, example) in d.keys() {
            outln!(
                "  {key} ({n} cells), e.g. {}",
                example.split_once(": ").map_or(example.as_str(), |x| x.1)
            );
        }
    }
    for (side, ids) in [(&a.a, &d.only_a), (&a.b, &d.only_b)] {
        for id in ids {
            outln!("only in {}: {id}", side.display());
        }
    }
    Ok(())
}

/// A group's key across folders: (dataset, variant, swept value).
fn compare(a: CompareArgs) -> Result<()> {
    // Each folder with its label (its name, or its path where two names clash).
    let names: Vec<String> = a
        .outs
        .iter()
        .map(|o| {
            o.file_name()
                .map_or(o.display().to_string(), |n| n.to_string_lossy().into())
        })
        .collect();
    let mut folders = Vec::new();
    for (o, name) in a.outs.iter().zip(&names) {
        let file = o.join("experiment.toml");
        let exp = ExperimentFile::read(&file).map_err(anyhow::Error::msg)?;
        // An overlay of folders: their cells are compared with their files' settings only
        // (`experiment report` on a folder checks its data too).
        let (rep, results) = report(&exp, o, None).map_err(anyhow::Error::msg)?;
        if !rep.stale.is_empty() {
            eprintln!(
                "lmbope: warning: {}: {} stale cell(s) left out (see `experiment report`)",
                o.display(),
                rep.stale.len()
            );
        }
        let label = if names.iter().filter(|n| *n == name).count() > 1 {
            o.display().to_string()
        } else {
            name.clone()
        };
        folders.push((label, rep, results));
    }
    let labelled: Vec<(&str, &lmbope::experiment::Report)> =
        folders.iter().map(|(l, r, _)| (l.as_str(), r)).collect();
    let comparison = lmbope::experiment::compare::compare_reports(&labelled)?;
    let (keys, md) = (&comparison.keys, &comparison.markdown);
    let mut views = vec![(
        "score by group (timeline group)".to_string(),
        "summary/score".to_string(),
    )];
    views.extend(summary_views());
    let layout = Layout {
        figures: vec![],
        tables: vec!["comparison".into()],
        cells: vec![],
        summaries: views,
        // The scores side by side, the comparison's first view, are on the group timeline.
        timeline: Some("group".into()),
    };
    let rec = Recorder::create(&a.out, "lmbope-compare", &layout)?;
    rec.log_table("comparison", md);
    for (fi, (label, rep, results)) in folders.iter().enumerate() {
        let color = PALETTE[fi % PALETTE.len()];
        let safe = lmbope::experiment::path_safe(label);
        let scores: Vec<SeriesPoint> = rep
            .groups
            .iter()
            .filter_map(|g| {
                let i = keys.iter().position(|k| *k == group_key(g))?;
                Some((i as i64, g.score_mean, g.score_spread))
            })
            .collect();
        rec.log_band(
            &format!("summary/score/{safe}"),
            "group",
            label,
            &scores,
            color,
        );
        for g in &rep.groups {
            let stats = group_step_stats(results, g);
            log_step_bands(&rec, &stats, &format!("{safe}/{}", group_label(g)), color);
        }
    }
    let path = rec.finish()?;
    let md_path = a.out.with_extension("md");
    lmbope::algo::checkpoint::write_atomic(&md_path, md.as_bytes())?;
    out!("{md}");
    eprintln!(
        "{} folders -> {}, {}",
        folders.len(),
        path.display(),
        md_path.display()
    );
    Ok(())
}

fn default_out(exp: &ExperimentFile) -> PathBuf {
    PathBuf::from("runs").join(&exp.name)
}

/// Records each cell in `OUT/cells/<id>/recording.rrd`.
struct RerunSink {
    app: String,
    open: Mutex<HashMap<String, Arc<Recorder>>>,
}

struct CellObserver {
    rec: Arc<Recorder>,
    cell: String,
}

impl EvalObserver for CellObserver {
    fn wants_poses(&self) -> bool {
        true
    }

    fn on_scene(&self, scene: &lmbope::task::Scene) {
        self.rec.log_scene(&self.cell, scene);
    }

    fn on_step(&self, episode: usize, step: &StepInfo<'_>, report: Option<&StepReport>) {
        self.rec.log_step(&self.cell, episode, step, report);
    }

    fn on_episode(&self, episode: usize, result: &EpisodeResult) {
        self.rec.log_episode(&self.cell, episode, result);
    }
}

impl RerunSink {
    /// The cell's open recording, created at its first use (training, or evaluation).
    fn recorder(&self, cell: &Cell, dir: &Path) -> Option<Arc<Recorder>> {
        let mut open = self.open.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(r) = open.get(&cell.id) {
            return Some(r.clone());
        }
        let layout = Layout {
            figures: vec![],
            tables: vec![],
            cells: vec![CellTab::Recorded(cell.id.clone())],
            summaries: vec![],
            timeline: None,
        };
        match Recorder::create(&dir.join("recording.rrd"), &self.app, &layout) {
            Ok(r) => {
                let rec = Arc::new(r);
                open.insert(cell.id.clone(), rec.clone());
                Some(rec)
            }
            Err(e) => {
                eprintln!("lmbope: warning: no recording for {}: {e}", cell.id);
                None
            }
        }
    }
}

impl CellSink for RerunSink {
    fn on_train(&self, cell: &Cell, dir: &Path, event: &TrainEvent<'_>) {
        if let TrainEvent::Stopped { stage, stop } = event
            && stop.at_budget()
        {
            eprintln!(
                "lmbope: warning: {}: {stage} did not converge: {}",
                cell.id,
                stop.describe()
            );
        }
        let Some(rec) = self.recorder(cell, dir) else {
            return;
        };
        match event {
            TrainEvent::Epoch { stage, loss } => {
                rec.log_training(&cell.id, stage, loss.epoch, loss.train, loss.validation)
            }
            // Stages not trained now: their stored curve, so every recording has them all.
            TrainEvent::Cached { stage } | TrainEvent::Done { stage, secs: None } => {
                let curve = lmbope::algo::checkpoint::read_curve(&dir.join("run"), stage);
                for e in curve.ok().flatten().unwrap_or_default() {
                    rec.log_training(&cell.id, stage, e.epoch, e.train, e.validation);
                }
            }
            _ => {}
        }
    }

    fn observer<'a>(&'a self, cell: &'a Cell, dir: &Path) -> Box<dyn EvalObserver + 'a> {
        match self.recorder(cell, dir) {
            Some(rec) => Box::new(CellObserver {
                rec,
                cell: cell.id.clone(),
            }),
            None => Box::new(lmbope::eval::trained::NoObserver),
        }
    }

    fn finished(&self, result: &CellResult, _dir: &Path) -> Result<(), SinkError> {
        let cell = &result.cell;
        let rec = self
            .open
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(&cell.id);
        if let Some(rec) = rec {
            rec.log_pca(&cell.id);
            if let Some(p) = &result.provenance {
                rec.log_properties("provenance", &p.fields());
            }
            if let Some(i) = &result.inputs {
                let json = |v: serde_json::Result<String>| v.unwrap_or_default();
                rec.log_properties(
                    "inputs",
                    &[
                        ("key", i.key.clone()),
                        ("config", json(serde_json::to_string(&i.config))),
                        ("dataset", json(serde_json::to_string(&i.dataset))),
                        ("extrinsic", json(serde_json::to_string(&i.extrinsic))),
                        ("eval", json(serde_json::to_string(&i.eval))),
                    ],
                );
            }
            match Arc::try_unwrap(rec) {
                Ok(r) => {
                    r.finish().map_err(|e| SinkError(e.to_string()))?;
                }
                Err(_) => eprintln!("lmbope: warning: recording of {} still in use", cell.id),
            }
        }
        Ok(())
    }
}

fn run_cells(a: RunArgs) -> Result<()> {
    let mut exp = ExperimentFile::read(&a.file).map_err(anyhow::Error::msg)?;
    if let Some(n) = a.episodes {
        exp.eval.episodes = n;
    }
    if let Some(n) = a.max_steps {
        exp.eval.max_steps = Some(n);
    }
    let shard = match &a.shard {
        Some(s) => Shard::parse(s).map_err(anyhow::Error::msg)?,
        None => Shard::ALL,
    };
    let out = a.out.clone().unwrap_or_else(|| default_out(&exp));
    let existed = out.exists();
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let result = run_cells_into(a, exp, shard, &out);
    // A refused run leaves no folder behind that it made and wrote nothing of worth into
    // (its locks and its copy of the file at most); one that ran cells keeps them.
    if result.is_err() && !existed {
        crate::locked::remove_if_only(&out, |n| {
            n.starts_with(".lmbope-") || n.starts_with("experiment.toml")
        });
    }
    result
}

/// One run writes a folder at a time; the shards of one run side by side, each alone in its
/// shard.
fn lock_output(
    a: &RunArgs,
    shard: Shard,
    out: &Path,
) -> Result<(
    lmbope::output_lock::OutputLock,
    Option<lmbope::output_lock::OutputLock>,
)> {
    use lmbope::output_lock::OutputLock;
    Ok(match &a.shard {
        None => (OutputLock::exclusive(out, ".lmbope-run.lock")?, None),
        Some(_) => (
            OutputLock::shared(out, ".lmbope-run.lock")?,
            Some(OutputLock::exclusive(
                out,
                &format!(".lmbope-shard-{}-of-{}.lock", shard.index, shard.count),
            )?),
        ),
    })
}

/// Refuses a folder another experiment file made: it holds that file's cells, not this one's.
fn refuse_foreign_folder(a: &RunArgs, exp: &ExperimentFile, out: &Path) -> Result<()> {
    let copy_path = out.join("experiment.toml");
    if copy_path.exists() && !a.reuse_folder {
        let theirs = ExperimentFile::read(&copy_path).map_err(anyhow::Error::msg)?;
        if theirs.name != exp.name {
            bail!(
                "{} holds the results of experiment '{}' ({}), not '{}': choose another --out, \
                 or pass --reuse-folder to add this experiment's cells to it",
                out.display(),
                theirs.name,
                copy_path.display(),
                exp.name
            );
        }
    }
    Ok(())
}

/// The experiment file's text as its results folder keeps it: a header naming the file and
/// its folder, and the command line's evaluation overrides written into `[eval]` (they are
/// part of what the results depend on, so `report OUT` judges the cells by what they ran
/// with).
fn copy_text(a: &RunArgs, base: &Path) -> Result<String> {
    let text = std::fs::read_to_string(&a.file)
        .with_context(|| format!("reading {}", a.file.display()))?;
    let abs_base = std::fs::canonicalize(base).unwrap_or_else(|_| base.to_path_buf());
    let text = if a.episodes.is_some() || a.max_steps.is_some() {
        let mut table: toml::Table = text
            .parse()
            .with_context(|| format!("{}: not valid TOML", a.file.display()))?;
        let eval = table
            .entry("eval")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let toml::Value::Table(e) = eval {
            if let Some(n) = a.episodes {
                e.insert("episodes".into(), toml::Value::Integer(n as i64));
            }
            if let Some(n) = a.max_steps {
                e.insert("max_steps".into(), toml::Value::Integer(n as i64));
            }
        }
        format!(
            "# [eval] as run: {}{}\n{}",
            a.episodes
                .map_or(String::new(), |n| format!("--episodes {n} ")),
            a.max_steps
                .map_or(String::new(), |n| format!("--max-steps {n}")),
            toml::to_string(&table)?
        )
    } else {
        text
    };
    Ok(format!(
        "{COPY_HEADER}{}{COPY_HEADER_BASE}{})\n{text}",
        a.file.display(),
        abs_base.display()
    ))
}

/// This binary's commit and command line, for each cell's provenance.
fn invocation() -> Invocation {
    Invocation {
        git_commit: env!("LMBOPE_GIT_COMMIT").into(),
        git_dirty: match env!("LMBOPE_GIT_DIRTY") {
            "true" => Some(true),
            "false" => Some(false),
            _ => None,
        },
        command_line: std::env::args().collect(),
    }
}

/// What `experiment run` does as its cells go: a progress bar with a line per cell (for logs
/// read later), the file's copy written once the finished cells are known to match it, and
/// each finished cell kept when asked. Errors of the copy and of keeping wait until the run
/// has ended, so that finished cells are never lost to them.
struct CellProgress<'a> {
    bar: ProgressBar,
    /// Episodes of the current cell.
    episodes: usize,
    /// Episodes a cell evaluates.
    episodes_per_cell: usize,
    /// Cells run (not skipped) so far.
    ran: usize,
    started: std::time::Instant,
    /// The file's copy: its text, its temporary name and its name.
    copy: (String, PathBuf, PathBuf),
    copy_error: Option<anyhow::Error>,
    keep_to: Option<&'a Path>,
    keep_error: Option<anyhow::Error>,
}

impl CellProgress<'_> {
    fn line(&self, text: String) {
        crate::output::progress_line(&self.bar, text);
    }

    fn on_event(&mut self, e: ExperimentEvent<'_>) {
        match e {
            ExperimentEvent::InputsChecked { rerun } => {
                for c in rerun {
                    self.line(format!(
                        "{}: changed, run again ({})",
                        c.cell,
                        c.changes.first().cloned().unwrap_or_default()
                    ));
                }
                let (text, tmp, copy) = &self.copy;
                let written = std::fs::write(tmp, text).and_then(|()| std::fs::rename(tmp, copy));
                if let Err(e) = written {
                    self.copy_error = Some(anyhow::anyhow!("writing {}: {e}", copy.display()));
                }
            }
            ExperimentEvent::Cell { cell, total, .. } => {
                // The cells of this shard (and of --only), not the whole grid.
                self.bar.set_length(total as u64);
                self.episodes = 0;
                self.bar
                    .set_message(format!("{} (training, then evaluating)", cell.id));
            }
            ExperimentEvent::Picked(picks) => {
                for p in picks {
                    self.line(p.describe());
                }
            }
            ExperimentEvent::Skipped(cell) => {
                self.bar.inc(1);
                self.line(format!("{}: finished before, kept", cell.id));
            }
            ExperimentEvent::PutOff { cell, holder } => self.line(format!(
                "{}: being run by {holder}; on with the others",
                cell.id
            )),
            ExperimentEvent::WaitingFor { cell, holder } => self.line(format!(
                "{}: being run by {holder}; waiting for its result",
                cell.id
            )),
            ExperimentEvent::Episode(r) => {
                self.episodes += 1;
                self.bar.set_message(format!(
                    "episode {}/{}: score {:.1}",
                    self.episodes, self.episodes_per_cell, r.normalized_score
                ));
            }
            ExperimentEvent::Finished(r) => self.on_finished(r),
        }
    }

    fn on_finished(&mut self, r: &lmbope::experiment::CellResult) {
        self.bar.inc(1);
        self.ran += 1;
        if let Some(to) = self.keep_to
            && self.keep_error.is_none()
            && let Err(e) = lmbope::experiment::keep::keep_result(r, to)
        {
            self.keep_error = Some(anyhow::anyhow!("keeping {}: {e}", r.cell.id));
        }
        // Elapsed time and an estimate from the cells run so far, for logs read later.
        let elapsed = self.started.elapsed().as_secs_f64();
        let (done, total) = (self.bar.position(), self.bar.length().unwrap_or(0));
        let left = total.saturating_sub(done);
        self.line(format!(
            "{}: score {:.1} ± {:.1} over {} episodes{} [{done}/{total} cells, {} elapsed, ~{} left]",
            r.cell.id,
            r.summary.mean_normalized_score,
            r.summary.std_normalized_score,
            self.episodes,
            r.converged_p_t
                .map_or(String::new(), |p| format!(", converged p_t {p:.2}")),
            crate::output::clock(elapsed),
            crate::output::clock(elapsed / self.ran as f64 * left as f64)
        ));
    }
}

/// `run_cells` once its output folder exists.
fn run_cells_into(a: RunArgs, exp: ExperimentFile, shard: Shard, out: &Path) -> Result<()> {
    let out = out.to_path_buf();
    let _locks = lock_output(&a, shard, &out)?;
    refuse_foreign_folder(&a, &exp, &out)?;
    let base = a
        .file
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    // The file travels with its results, so `report OUT` needs nothing else; every shard
    // writes the same bytes, through a temporary name of its own. It is written once the
    // finished cells are known to match it, so a refused rerun leaves the old copy.
    let copy = (
        copy_text(&a, base)?,
        out.join(format!("experiment.toml.{}.partial", shard.index)),
        out.join("experiment.toml"),
    );
    let opts = RunOptions {
        rerun_changed: a.rerun_changed,
        only: a.only.clone(),
        cache: a.cache.clone(),
        invocation: invocation(),
        then_other_shards: a.then_others,
    };
    let sink = RerunSink {
        app: format!("lmbope-{}", exp.name),
        open: Mutex::new(HashMap::new()),
    };
    let no_sink = lmbope::experiment::NoSink;
    let sink_ref: &dyn CellSink = if a.no_record { &no_sink } else { &sink };
    let bar = ProgressBar::new(exp.cells().len() as u64);
    if let Ok(s) =
        ProgressStyle::with_template("{prefix:>10} [{bar:30}] {pos}/{len} {msg} ({elapsed})")
    {
        bar.set_style(s.progress_chars("=> "));
    }
    bar.set_prefix("cells");
    let mut progress = CellProgress {
        bar,
        episodes: 0,
        episodes_per_cell: exp.eval.episodes,
        ran: 0,
        started: std::time::Instant::now(),
        copy,
        copy_error: None,
        keep_to: a.keep_to.as_deref(),
        keep_error: None,
    };
    let results = run_experiment(&exp, base, &out, shard, &opts, sink_ref, &mut |e| {
        progress.on_event(e)
    });
    progress.bar.finish_and_clear();
    // What finished is kept even when a later cell failed.
    if let Some(to) = &a.keep_to {
        let kept = keep_into(&exp, &a.file, &out, to, false, true);
        if let Err(e) = kept.and(progress.keep_error.map_or(Ok(()), Err)) {
            eprintln!("lmbope: keeping into {}: {e:#}", to.display());
            if results.is_ok() {
                return Err(e);
            }
        }
    }
    let results = results?;
    if let Some(e) = progress.copy_error {
        return Err(e);
    }
    eprintln!(
        "{} cells run in this shard -> {} (merge with `lmbope experiment report {}`)",
        results.len(),
        out.display(),
        out.display()
    );
    Ok(())
}

/// (swept value's position on the figure's axis, mean score, spread over seeds).
type SeriesPoint = (i64, f64, f64);

/// Line colours of series, in order.
const PALETTE: [[u8; 3]; 6] = [
    [220, 40, 40],
    [40, 90, 220],
    [40, 160, 60],
    [200, 140, 20],
    [140, 60, 180],
    [20, 160, 160],
];

/// The summary tab's views: one per planner signal.
fn summary_views() -> Vec<(String, String)> {
    vec![
        ("p_t (timeline step)".into(), "summary/p_t".into()),
        (
            "mean rollout return per arm (timeline step)".into(),
            "summary/arm_return".into(),
        ),
        (
            "MPPI effective sample size (timeline step)".into(),
            "summary/ess".into(),
        ),
    ]
}

/// Where a finished cell's recording is, when it was kept.
fn recording_of(out: &Path, r: &CellResult) -> PathBuf {
    out.join("cells").join(&r.cell.id).join("recording.rrd")
}

/// Whether a result holds the planner's per-step signals (a BC cell's holds none).
fn has_planner_signals(r: &CellResult) -> bool {
    r.step_stats.as_ref().is_some_and(|s| !s.signals.is_empty())
}

/// The note in the tab of a cell kept without its recording: what the tab shows, what made
/// the result, and how to get the recording back.
fn kept_cell_note(r: &CellResult) -> String {
    let s = &r.summary;
    let planner = if has_planner_signals(r) {
        format!(
            " and, on timeline `step`, the mean and spread over its {} episodes of p_t, the \
             MPPI effective sample size and each arm's mean rollout return",
            s.episodes.len()
        )
    } else {
        String::new()
    };
    let mut md = format!(
        "# {}\n\nThis cell's `recording.rrd` was not kept (the result was copied from another \
         machine, or run with `--no-record`), so this tab shows what its `result.json` \
         holds: the score of each episode (below){planner}. Step traces, training curves and \
         PCA maps were only in the recording. `lmbope experiment run` of the same file into \
         another folder, with this one's stage cache, makes them again: to the last digit \
         where the stages are cached or trained again on the same kind of CPU, as a new \
         sample of the planner's scores where they are trained on another.\n\n\
         | | this cell |\n|---|---|\n| normalised score | {:.1} ± {:.1} ({}) |\n\
         | return | {:.1} ± {:.1} |\n",
        r.cell.id,
        s.mean_normalized_score,
        s.std_normalized_score,
        s.score_reference,
        s.mean_return,
        s.std_return,
    );
    if let Some(p) = &s.planning {
        md.push_str(&format!(
            "| ESS / N, mean p_t | {:.2}, {:.2} |\n",
            p.mean_ess_fraction, p.mean_p_t
        ));
    }
    md.push_str(&format!("| training | {:.0} s |\n", r.train_secs));
    if let Some(p) = &r.provenance {
        md.push_str(&format!(
            "| made by | lmbope {}{} on {} ({}), {} to {} |\n",
            p.git_commit,
            if p.git_dirty == Some(true) {
                " (dirty)"
            } else {
                ""
            },
            p.host,
            p.cpu.as_deref().unwrap_or("cpu not recorded"),
            p.started,
            p.finished
        ));
    }
    md.push_str("\n| episode | seed | return | normalised score | steps | ended by |\n|---|---|---|---|---|---|\n");
    for (i, e) in s.episodes.iter().enumerate() {
        md.push_str(&format!(
            "| {i} | {} | {:.1} | {:.1} | {} | {} |\n",
            e.seed,
            e.episode_return,
            e.normalized_score,
            e.steps,
            if e.terminated {
                "termination"
            } else {
                "time limit"
            }
        ));
    }
    md
}

/// A group's name in entity paths: `dataset_variant[_value]`, path-safe.
fn group_label(g: &lmbope::experiment::Group) -> String {
    let mut s = format!("{}_{}", g.dataset, g.variant);
    if let Some(v) = &g.sweep_value {
        s.push('_');
        s.push_str(v);
    }
    lmbope::experiment::path_safe(&s)
}

/// The merged per-step moments of a group's cells.
fn group_step_stats(
    results: &[CellResult],
    g: &lmbope::experiment::Group,
) -> lmbope::experiment::step_stats::StepStats {
    let mut s = lmbope::experiment::step_stats::StepStats::default();
    for r in results.iter().filter(|r| {
        r.cell.dataset == g.dataset
            && r.cell.variant == g.variant
            && r.cell.sweep_value == g.sweep_value
    }) {
        if let Some(x) = &r.step_stats {
            s.merge(x);
        }
    }
    s
}

/// `summary/<signal>/<label>/{mean,upper,lower}` on the timeline `step` for every signal.
fn log_step_bands(
    rec: &Recorder,
    stats: &lmbope::experiment::step_stats::StepStats,
    label: &str,
    color: [u8; 3],
) {
    for (signal, m) in &stats.signals {
        rec.log_step_band(&format!("summary/{signal}/{label}"), label, m, color);
    }
}

fn make_report(a: ReportArgs) -> Result<()> {
    let file = a
        .file
        .clone()
        .unwrap_or_else(|| a.out.join("experiment.toml"));
    let exp = ExperimentFile::read(&file).map_err(anyhow::Error::msg)?;
    // One report at a time writes report.*; runs and their shards may go on meanwhile.
    let _lock = if a.out.is_dir() {
        Some(lmbope::output_lock::OutputLock::exclusive(
            &a.out,
            ".lmbope-report.lock",
        )?)
    } else {
        None
    };
    let data = data_check(&exp, &file, a.no_data_check);
    let (rep, results) = report(&exp, &a.out, data.as_ref()).map_err(anyhow::Error::msg)?;
    warn_left_out(&rep, &file);
    write_tables(&a.out, &rep)?;
    let figure = exp.name.clone();
    let (axis, _) = exp.sweep_axis();
    let tabs = cell_tabs(&a.out, &results)?;
    let layout = Layout {
        figures: match exp.figure {
            FigureKind::Table => vec![],
            FigureKind::ScoreVsParameter => vec![(
                figure.clone(),
                FigureView::Plot {
                    timeline: axis.clone(),
                },
            )],
            FigureKind::PtHeatmap => vec![(figure.clone(), FigureView::Map)],
        },
        tables: vec!["results".into()],
        cells: tabs.iter().map(|(t, _)| t.clone()).collect(),
        summaries: summary_views(),
        timeline: None,
    };
    let rec = Recorder::create(
        &a.out.join("report.rrd"),
        &format!("lmbope-{}", exp.name),
        &layout,
    )?;
    rec.log_table("results", &rep.markdown);
    log_figure(&rec, &exp, &rep);
    // Per-step mean and spread over episodes and seeds, one band per group.
    for (i, g) in rep.groups.iter().enumerate() {
        let stats = group_step_stats(&results, g);
        log_step_bands(&rec, &stats, &group_label(g), PALETTE[i % PALETTE.len()]);
    }
    // The cells' own recordings (planner series, per-episode scores, PCA maps) go into the
    // report too, so that one file holds the whole experiment.
    for (tab, r) in &tabs {
        match tab {
            CellTab::Recorded(id) => {
                rec.include(&recording_of(&a.out, r))
                    .with_context(|| format!("copying cell {id}'s recording into the report"))?;
            }
            CellTab::Kept { id, .. } => rec.log_kept_cell(
                id,
                &kept_cell_note(r),
                &r.summary.episodes,
                r.step_stats.as_ref(),
            ),
        }
    }
    let path = rec.finish()?;
    out!("{}", rep.markdown);
    eprintln!(
        "{} of {} cells -> {}, {}, {}",
        rep.finished,
        rep.cells,
        a.out.join("report.md").display(),
        a.out.join("report.csv").display(),
        path.display()
    );
    print_report_notes(&rep, &tabs, results.len());
    Ok(())
}

/// Says which finished cells the report leaves out, and why.
fn warn_left_out(rep: &Report, file: &Path) {
    if !rep.stale.is_empty() {
        eprintln!(
            "lmbope: warning: {} finished cell(s) left out of the report, made with other \
             settings than {} (listed in report.md):{}",
            rep.stale.len(),
            file.display(),
            lmbope::experiment::inputs::describe_changed(&rep.stale, 3)
        );
    }
    if !rep.waiting.is_empty() {
        eprintln!(
            "lmbope: {} finished cell(s) left out until their dataset's extrinsic pick is \
             decided by its BC cells (listed in report.md)",
            rep.waiting.len()
        );
    }
}

/// Each finished cell's tab: its recording when it is whole, else one drawn from its
/// `result.json`.
fn cell_tabs<'r>(out: &Path, results: &'r [CellResult]) -> Result<Vec<(CellTab, &'r CellResult)>> {
    // A result kept without its recording (copied from another machine, or run with
    // --no-record) gets a tab drawn from what result.json holds; those are named below.
    // A recording cut short (a full disk, a killed copy) or not a recording at all is left
    // out the same way, and named.
    let mut tabs: Vec<(CellTab, &CellResult)> = Vec::new();
    for r in results {
        let id = r.cell.id.clone();
        let file = recording_of(out, r);
        let whole = file.exists()
            && match lmbope_viz::recording_problem(&file)? {
                None => true,
                Some(why) => {
                    eprintln!(
                        "lmbope: {}: {why}; cell {id}'s tab is drawn from its result.json",
                        file.display()
                    );
                    false
                }
            };
        if whole {
            tabs.push((CellTab::Recorded(id), r));
        } else {
            let planner = has_planner_signals(r);
            tabs.push((CellTab::Kept { id, planner }, r));
        }
    }
    Ok(tabs)
}

/// The experiment's figure: score against the swept parameter, or the p_t heat map.
fn log_figure(rec: &Recorder, exp: &ExperimentFile, rep: &Report) {
    let figure = exp.name.as_str();
    let (axis, xs) = exp.sweep_axis();
    match exp.figure {
        FigureKind::Table => {}
        FigureKind::ScoreVsParameter => {
            let values = exp.sweep_values();
            let x_of = |v: &Option<String>| -> i64 {
                let i = values.iter().position(|x| Some(x) == v.as_ref());
                i.and_then(|i| xs.get(i).copied()).unwrap_or(0)
            };
            let mut series: Vec<(String, Vec<SeriesPoint>)> = Vec::new();
            for g in &rep.groups {
                let name = format!("{}_{}", g.dataset, g.variant);
                // A variant the sweep does not touch has one group: a flat reference line.
                let pts: Vec<SeriesPoint> = match &g.sweep_value {
                    Some(_) => vec![(x_of(&g.sweep_value), g.score_mean, g.score_spread)],
                    None => values
                        .iter()
                        .map(|v| (x_of(&Some(v.clone())), g.score_mean, g.score_spread))
                        .collect(),
                };
                match series.iter_mut().find(|(n, _)| *n == name) {
                    Some((_, v)) => v.extend(pts),
                    None => series.push((name, pts)),
                }
            }
            for (i, (name, mut pts)) in series.into_iter().enumerate() {
                pts.sort_by_key(|p| p.0);
                rec.log_series(figure, &axis, &name, &pts, PALETTE[i % PALETTE.len()]);
            }
        }
        FigureKind::PtHeatmap => {
            let rows: Vec<String> = exp.datasets.iter().map(|d| d.name.clone()).collect();
            let cols = exp.sweep_values();
            let values: Vec<Vec<f64>> = rows
                .iter()
                .map(|r| {
                    cols.iter()
                        .map(|c| {
                            rep.groups
                                .iter()
                                .find(|g| {
                                    &g.dataset == r
                                        && g.sweep_value.as_deref() == Some(c.as_str())
                                        && g.converged_p_t.is_some()
                                })
                                .and_then(|g| g.converged_p_t)
                                .unwrap_or(f64::NAN)
                        })
                        .collect()
                })
                .collect();
            rec.log_heatmap(figure, &rows, &cols, &values);
        }
    }
}

/// Which tabs hold less than a recording, and the cells' wall times.
fn print_report_notes(rep: &Report, tabs: &[(CellTab, &CellResult)], finished: usize) {
    // Say which tabs hold less, so that a missing trace is not a mystery.
    let kept: Vec<&str> = tabs
        .iter()
        .filter_map(|(t, _)| match t {
            CellTab::Kept { id, .. } => Some(id.as_str()),
            CellTab::Recorded(_) => None,
        })
        .collect();
    if !kept.is_empty() {
        eprintln!(
            "lmbope: {} of {} finished cell(s) have no recording.rrd (kept without it): their \
             tabs in report.rrd show what result.json holds (scores per episode, per-step mean \
             and spread of p_t, ESS and arm returns), no step traces, training curves or PCA \
             maps: {}{}",
            kept.len(),
            finished,
            kept[..kept.len().min(5)].join(", "),
            if kept.len() > 5 { ", ..." } else { "" }
        );
    }
    // Wall times vary from run to run, so they stay out of the table (and the CSV has them
    // per group).
    // h:mm:ss, as the progress lines and the stage table's minutes read it (not "0.00 h" for
    // a 12-second grid).
    eprintln!(
        "their wall time: training {}, evaluation {} (h:mm:ss; a stage taken from the cache \
         counts nothing; per group in report.csv)",
        crate::output::clock(rep.train_secs()),
        crate::output::clock(rep.eval_secs())
    );
    let stages = rep.stage_minutes_table();
    if !stages.is_empty() {
        eprint!("{stages}");
    }
}
