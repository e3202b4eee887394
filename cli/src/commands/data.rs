//! `lmbope data ...`: inspect and convert datasets.

use std::path::PathBuf;

use crate::output::outln;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use lmbope::dataset::{
    Dataset, MinariDescription, ReadOptions, read_all, write_d4rl, write_minari,
};
use lmbope::task::spec;

/// Data subcommands.
#[derive(Subcommand)]
pub enum DataCommand {
    /// Episodes, transitions, dims, return statistics, flags and task of a dataset.
    Info(InfoArgs),
    /// Converts between D4RL HDF5 files and Minari dataset folders.
    Convert(ConvertArgs),
    /// D4RL's recipe: train SAC, keep actors of four qualities, write random / medium /
    /// medium-replay / medium-expert / expert datasets (resumes when OUT holds a run).
    Generate(GenerateArgs),
    /// Copies the small part of a generation (settings, learning curve, the actors that can
    /// still be picked, a checkpoint without its replay buffer; once finished the summary and
    /// the four actors) into a folder a repository can hold. Safe while the run goes on.
    Keep(KeepArgs),
    /// A data card of a finished generation: how it was made, its actors and datasets with
    /// their scores beside D4RL v2's, each file's sha256, and the remake command.
    Card(CardArgs),
}

/// Arguments of `data card`.
#[derive(Args)]
pub struct CardArgs {
    /// The generation's output folder (`data generate --out`, holding summary.json).
    run: PathBuf,
    /// The folder its small part is kept in, named in the remake command (default
    /// experiments/results/generated/TASK).
    #[arg(long)]
    kept: Option<String>,
    /// D4RL v2's dataset scores.
    #[arg(long, default_value = "experiments/paper/d4rl_datasets.toml")]
    d4rl: PathBuf,
    /// Write the card here (through a temporary name) instead of printing it.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Arguments of `data keep`.
#[derive(Args)]
pub struct KeepArgs {
    /// The generation's output folder (`data generate --out`).
    #[arg(long)]
    from: PathBuf,
    /// The kept folder (experiments/results/generated/TASK).
    #[arg(long)]
    to: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Arguments of `data generate`.
#[derive(Args)]
pub struct GenerateArgs {
    /// Task name.
    #[arg(long)]
    task: String,
    /// Output folder (SAC run, policies, datasets under OUT/lmbope/, summary.json).
    #[arg(long)]
    out: PathBuf,
    /// TOML file with `[sac]` and `[generate]` sections (every key optional).
    #[arg(long)]
    config: Option<PathBuf>,
    /// SAC environment steps (overrides sac.total_steps).
    #[arg(long)]
    steps: Option<usize>,
    /// Transitions per dataset (overrides generate.size).
    #[arg(long)]
    size: Option<usize>,
    /// Evaluate and snapshot the actor every this many steps (overrides sac.eval_every and
    /// sac.checkpoint_every).
    #[arg(long)]
    eval_every: Option<usize>,
    /// Seed (overrides sac.seed and generate.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Remake the datasets of a kept generation (a folder with its summary.json,
    /// generate.toml and policies/, as in experiments/results/generated/TASK): its actors
    /// instead of new picks, and SAC trained again only up to the medium actor's step (for
    /// medium-replay). A kept part of a run that has not finished (no summary.json yet, a
    /// portable checkpoint in sac/checkpoint) is carried on instead: SAC goes on from that
    /// checkpoint (its replay buffer refills first) and the recipe finishes. The settings are
    /// KEPT/generate.toml's; --config, if given, must agree.
    #[arg(long, conflicts_with_all = ["steps", "size", "eval_every", "seed"])]
    kept: Option<PathBuf>,
    /// Keep the run's small part in this folder after every checkpoint and at the end (what
    /// `data keep --from OUT --to DIR` copies).
    #[arg(long)]
    keep_to: Option<PathBuf>,
}

/// Arguments of `data info`.
#[derive(Args)]
pub struct InfoArgs {
    /// D4RL `.hdf5` files or Minari dataset folders; several are joined in order
    /// (walker2d's medium-expert: medium.hdf5 expert.hdf5).
    #[arg(required = true)]
    paths: Vec<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Drop episodes holding NaN or infinite values instead of refusing the file.
    #[arg(long)]
    drop_nonfinite: bool,
}

/// Arguments of `data convert`.
#[derive(Args)]
pub struct ConvertArgs {
    /// Inputs (joined in order), then the output: a `.hdf5` file (D4RL layout) or a Minari
    /// dataset folder named `NAME-vN` (loads with `minari.load_dataset("PARENT/NAME-vN")`).
    #[arg(required = true, num_args = 2..)]
    paths: Vec<PathBuf>,
    /// Drop episodes holding NaN or infinite values instead of refusing the input.
    #[arg(long)]
    drop_nonfinite: bool,
    /// Keep whole episodes, chosen with --seed, up to this many transitions (a small cut).
    #[arg(long)]
    size: Option<usize>,
    /// Seed of --size.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Runs a data subcommand.
pub fn run(cmd: DataCommand) -> Result<()> {
    match cmd {
        DataCommand::Info(a) => info(a),
        DataCommand::Convert(a) => convert(a),
        DataCommand::Generate(a) => generate(a),
        DataCommand::Keep(a) => keep(a),
        DataCommand::Card(a) => card(a),
    }
}

fn card(a: CardArgs) -> Result<()> {
    use lmbope::generate::card::{D4rlDatasetScores, data_card};
    let d4rl = D4rlDatasetScores::read(&a.d4rl)?;
    let md = data_card(&a.run, a.kept.as_deref(), &d4rl)?;
    match &a.out {
        Some(p) => {
            lmbope::atomic_file::write(p, md.as_bytes())
                .with_context(|| format!("writing {}", p.display()))?;
            outln!("wrote {}", p.display());
        }
        None => outln!("{md}"),
    }
    Ok(())
}

fn keep(a: KeepArgs) -> Result<()> {
    let p = lmbope::generate::kept::keep(&a.from, &a.to)?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&p)?);
    } else {
        outln!(
            "kept {} at step {}: {} evaluations, {} actors that can still be picked{}, {:.1} MB",
            a.to.display(),
            p.step,
            p.evaluations,
            p.actor_steps.len(),
            if p.finished {
                ", the summary and the four chosen actors"
            } else {
                ""
            },
            p.bytes as f64 / 1e6
        );
    }
    Ok(())
}

/// Reads and checks the inputs against their task, when the task is known.
pub fn load(paths: &[PathBuf], drop_nonfinite: bool) -> Result<Dataset> {
    let ds = read_all(paths, ReadOptions { drop_nonfinite })?;
    if let Some(task) = &ds.meta.task {
        ds.check_fits(&spec(task)?)?;
    }
    Ok(ds)
}

fn info(a: InfoArgs) -> Result<()> {
    let ds = load(&a.paths, a.drop_nonfinite)?;
    let i = ds.info();
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&i)?);
        return Ok(());
    }
    let opt = |o: &Option<String>| o.clone().unwrap_or_else(|| "unknown".into());
    outln!("dataset       {}", i.sources.join(" + "));
    outln!(
        "task          {} (env id {}, quality {})",
        opt(&i.task),
        opt(&i.env_id),
        opt(&i.quality)
    );
    if let Some(id) = &i.dataset_id {
        outln!("minari id     {id}");
    }
    outln!(
        "episodes      {} ({} terminated, {} truncated), mean length {:.1}",
        i.episodes,
        i.terminations,
        i.truncations,
        i.mean_episode_length
    );
    outln!("transitions   {}", i.transitions);
    outln!(
        "dims          observations {}, actions {}{}",
        i.obs_dim,
        i.act_dim,
        if i.has_states {
            ", with MuJoCo states"
        } else {
            ""
        }
    );
    outln!(
        "return        mean {:.3}, std {:.3}, min {:.3}, max {:.3}",
        i.return_mean,
        i.return_std,
        i.return_min,
        i.return_max
    );
    if let Some(s) = i.normalized_return_mean {
        outln!("score         {s:.2} (normalised mean return, task reference scores)");
    }
    if let Some(s) = i.dataset_normalized_return_mean {
        outln!("score         {s:.2} (normalised mean return, the dataset's own reference scores)");
    }
    if i.unmarked_episode_ends + i.dropped_nonfinite_episodes + i.dropped_last_steps > 0 {
        outln!(
            "repairs       {} unmarked episode ends, {} episodes dropped for NaN/inf, {} last steps dropped (no next observation)",
            i.unmarked_episode_ends,
            i.dropped_nonfinite_episodes,
            i.dropped_last_steps
        );
    }
    Ok(())
}

fn convert(a: ConvertArgs) -> Result<()> {
    let (out, inputs) = a.paths.split_last().context("an output path")?;
    let mut ds = load(inputs, a.drop_nonfinite)?;
    if let Some(n) = a.size {
        let meta = ds.meta.clone();
        ds = ds.subsample(n, a.seed);
        ds.meta = meta;
    }
    let is_file = out.extension().is_some_and(|e| e == "hdf5" || e == "h5");
    if is_file {
        write_d4rl(&ds, out)?;
    } else {
        if out.exists() {
            bail!("{} already exists", out.display());
        }
        let bounds = ds.meta.task.as_deref().and_then(|t| spec(t).ok());
        let desc = MinariDescription {
            action_low: bounds.as_ref().map(|s| s.action_low.clone()),
            action_high: bounds.as_ref().map(|s| s.action_high.clone()),
            algorithm_name: ds.meta.policy.clone().unwrap_or_else(|| "unknown".into()),
            code_permalink: "lmbope data convert".into(),
            author: "lmbope".into(),
        };
        if ds.meta.reference_scores.is_none() {
            ds.meta.reference_scores = bounds.map(|s| s.reference_scores);
        }
        write_minari(&ds, out, &desc)?;
    }
    eprintln!(
        "wrote {} episodes, {} transitions to {}",
        ds.num_episodes(),
        ds.num_transitions(),
        out.display()
    );
    Ok(())
}

fn read_generate_file(p: &std::path::Path) -> Result<lmbope::generate::GenerateFile> {
    let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    toml::from_str(&text).with_context(|| {
        format!(
            "{}: expected sections [sac] and [generate] with known keys",
            p.display()
        )
    })
}

/// The generation's settings: the config file (checked against the kept run's when both are
/// given), else the kept run's, else the defaults; then the flags over them, validated.
fn generate_settings(a: &GenerateArgs) -> Result<lmbope::generate::GenerateFile> {
    use lmbope::generate::{GenerateConfig, GenerateFile};
    let kept_path = a.kept.as_ref().map(|k| k.join("generate.toml"));
    let kept_file = kept_path.as_deref().map(read_generate_file).transpose()?;
    let mut file: GenerateFile = match (&a.config, &kept_file) {
        (Some(p), kept) => {
            let f = read_generate_file(p)?;
            if let Some(k) = kept {
                // Thread counts and the step budget do not change what is made.
                let same_generate = GenerateConfig {
                    threads: 0,
                    ..f.generate.clone()
                } == GenerateConfig {
                    threads: 0,
                    ..k.generate.clone()
                };
                if !f.sac.continues(&k.sac) || !same_generate {
                    anyhow::bail!(
                        "{}: its [sac] or [generate] settings differ from {}'s, which made the kept datasets",
                        p.display(),
                        kept_path.unwrap_or_default().display()
                    );
                }
            }
            f
        }
        (None, Some(k)) => k.clone(),
        (None, None) => GenerateFile::default(),
    };
    if let Some(s) = a.steps {
        file.sac.total_steps = s;
        file.sac.learning_starts = file.sac.learning_starts.min(s / 2);
    }
    if let Some(s) = a.size {
        file.generate.size = s;
    }
    if let Some(k) = a.eval_every {
        file.sac.eval_every = k;
        file.sac.checkpoint_every = k;
    }
    if let Some(s) = a.seed {
        file.sac.seed = s;
        file.generate.seed = s;
    }
    let mut check = lmbope::validation::Checker::new();
    check.section("sac", &file.sac);
    check.finish().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(file)
}

/// The generation's progress on one bar, with a line per evaluation, checkpoint and dataset,
/// keeping the run's small part at each checkpoint when asked.
struct GenerateProgress {
    bar: indicatif::ProgressBar,
    keep_to: Option<PathBuf>,
    out: PathBuf,
    /// The last step of a replay-buffer refill after a portable resume.
    refill_until: usize,
}

impl GenerateProgress {
    fn new(total_steps: usize, keep_to: Option<PathBuf>, out: PathBuf) -> Result<Self> {
        let bar = indicatif::ProgressBar::new(total_steps as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{prefix:>14} [{bar:30}] {pos}/{len} {msg} ({eta})",
            )?
            .progress_chars("=> "),
        );
        bar.set_prefix("SAC");
        Ok(Self {
            bar,
            keep_to,
            out,
            refill_until: 0,
        })
    }

    fn line(&self, text: impl Into<String>) {
        crate::output::progress_line(&self.bar, text.into());
    }

    fn keep_now(&self) {
        if let Some(k) = &self.keep_to {
            match lmbope::generate::kept::keep(&self.out, k) {
                Ok(p) => self.line(format!(
                    "kept step {} in {} ({:.1} MB)",
                    p.step,
                    k.display(),
                    p.bytes as f64 / 1e6
                )),
                Err(e) => self.line(format!("warning: keeping in {}: {e}", k.display())),
            }
        }
    }

    fn on_event(&mut self, e: lmbope::generate::GenerateEvent) {
        use lmbope::generate::GenerateEvent;
        use lmbope::sac::TrainEvent;
        match e {
            GenerateEvent::Train(TrainEvent::Step(s)) => self.bar.set_position(s as u64),
            GenerateEvent::Train(TrainEvent::Resumed(0)) => self.line(
                "SAC had written no checkpoint yet: it starts again from step 0 (seeded, so as before)",
            ),
            GenerateEvent::Train(TrainEvent::Resumed(s)) => {
                self.line(format!("resumed SAC at step {s}"))
            }
            GenerateEvent::Train(TrainEvent::ResumedWithoutReplay(s, until)) => {
                self.refill_until = until;
                self.line(format!(
                    "resumed SAC at step {s} from a portable checkpoint (no replay buffer): the buffer refills with the actor's own actions until step {until}, then learning goes on"
                ))
            }
            GenerateEvent::Train(TrainEvent::Checkpoint(_)) => self.keep_now(),
            GenerateEvent::Train(TrainEvent::Eval(r)) => self.on_eval(&r),
            GenerateEvent::Collect(q, n, total) => {
                if self.bar.prefix() != q {
                    self.line(format!("collecting {q}: {total} transitions"));
                    self.bar.set_prefix(q);
                    self.bar.set_length(total as u64);
                    self.bar.set_message("");
                }
                self.bar.set_position(n as u64);
            }
            GenerateEvent::Skipped(q) => self.line(format!("{q}: already made, kept")),
        }
    }

    fn on_eval(&self, r: &lmbope::sac::EvalRecord) {
        self.bar.set_message(format!(
            "eval {:.1} (score {:.1}, {:.0} steps/s)",
            r.mean_return, r.normalized_score, r.steps_per_sec
        ));
        let left = (self.bar.length().unwrap_or(0) as f64 - r.step as f64).max(0.0);
        // A window of the refill after a portable resume had no gradient steps: its speed
        // says nothing of the learning's.
        let estimate = if r.step <= self.refill_until {
            "no estimate while the replay buffer refills".to_string()
        } else {
            format!(
                "~{} left",
                crate::output::clock(left / r.steps_per_sec.max(1e-9))
            )
        };
        self.line(format!(
            "step {:>8}: deterministic return {:.1} +- {:.1} ({:.0} steps/s, {} elapsed, {estimate})",
            r.step,
            r.mean_return,
            r.std_return,
            r.steps_per_sec,
            crate::output::clock(r.wall_secs),
        ));
    }
}

fn generate(a: GenerateArgs) -> Result<()> {
    use lmbope::generate::{generate, remake};
    spec(&a.task)?;
    let file = generate_settings(&a)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let resolved = toml::to_string_pretty(&file)?;
    let resolved_path = a.out.join("generate.toml");
    lmbope::atomic_file::write(&resolved_path, resolved.as_bytes())
        .with_context(|| format!("writing {}", resolved_path.display()))?;
    let dev = Default::default();
    let carry_on = a
        .kept
        .as_deref()
        .is_some_and(lmbope::generate::kept::is_unfinished);
    if let (true, Some(k)) = (carry_on, &a.kept) {
        let (step, restored) = lmbope::generate::kept::restore(k, &a.out)?;
        if restored {
            eprintln!(
                "carrying on the unfinished run kept in {} from its checkpoint at step {step}",
                k.display()
            );
        }
    }
    let mut progress =
        GenerateProgress::new(file.sac.total_steps, a.keep_to.clone(), a.out.clone())?;
    let mut on_event = |e| progress.on_event(e);
    let summary = match &a.kept {
        Some(k) if !carry_on => {
            remake::<lmbope::nn::TrainBackend>(&a.task, &file, k, &a.out, &dev, &mut on_event)?
        }
        _ => generate::<lmbope::nn::TrainBackend>(&a.task, &file, &a.out, &dev, &mut on_event)?,
    };
    progress.bar.finish_and_clear();
    if let Some(k) = &a.keep_to {
        let p = lmbope::generate::kept::keep(&a.out, k)
            .with_context(|| format!("keeping the finished run in {}", k.display()))?;
        outln!(
            "kept the finished run in {} ({:.1} MB)",
            k.display(),
            p.bytes as f64 / 1e6
        );
    }
    print_generate_summary(&summary)?;
    outln!("summary: {}", a.out.join("summary.json").display());
    Ok(())
}

fn print_generate_summary(summary: &lmbope::generate::GenerateSummary) -> Result<()> {
    for act in &summary.actors {
        outln!(
            "actor {:<14} step {:>8}  return {:>9.1} (re-measured {:>9.1})  score {:>6.1}  {}",
            act.quality,
            act.train_steps,
            act.eval_return,
            act.measured_return,
            act.normalized_score,
            act.file
        );
    }
    for d in &summary.datasets {
        outln!(
            "data  {:<14} {:>6} episodes {:>8} steps  return {:>9.1}  score {:>6.1}  {}",
            d.quality,
            d.episodes,
            d.transitions,
            d.return_mean,
            d.normalized_return_mean,
            d.dataset_id
        );
    }
    if let Some(r) = &summary.remade_from {
        if r.differences.is_empty() {
            outln!(
                "remade from {} (SAC retrained to step {}): every figure as kept",
                r.kept,
                r.sac_steps_retrained
            );
        } else {
            outln!(
                "remade from {} (SAC retrained to step {}); differs from the kept figures in:",
                r.kept,
                r.sac_steps_retrained
            );
            for d in &r.differences {
                outln!("  {d}");
            }
        }
    }
    Ok(())
}
