//! `lmbope train`: trains one of the six algorithms on a dataset into a run directory.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lmbope::algo::train::{TrainEvent, TrainInput, train_run};
use lmbope::algo::{ALGOS, Algo, TrainConfig};
use lmbope::policy::ExtrinsicPolicy;
use lmbope::task::{RewardOverride, spec};

/// Arguments of `train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Dataset: a D4RL `.hdf5` file or a Minari dataset folder; repeat to join several.
    #[arg(long, required = true)]
    dataset: Vec<PathBuf>,
    /// bc, mbop, mopp, l-mbop, mbop-e or l-mbop-e.
    #[arg(long)]
    algo: String,
    /// Extrinsic policy files, one bandit arm each: SAC actors in the safetensors layout, or
    /// deterministic MLPs as ONNX (`.onnx`).
    #[arg(long, num_args = 1..)]
    extrinsic: Vec<PathBuf>,
    /// TOML file over the algorithm's defaults (sections latent, ensemble, bc, value, fqe,
    /// planner, arms; every key optional, unknown keys rejected).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The run directory (resumed when it holds the same run).
    #[arg(long)]
    out: PathBuf,
    /// Task of the dataset when its metadata does not name one.
    #[arg(long)]
    task: Option<String>,
    /// Seed (overrides the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// Relabel the critics' rewards from the next observation (New-Q): hopper-jump.
    #[arg(long)]
    relabel: Option<String>,
    /// Drop episodes holding NaN or infinite values instead of refusing the dataset.
    #[arg(long)]
    drop_nonfinite: bool,
    /// A folder of finished stages shared between runs: a stage whose inputs and config match
    /// one trained before is copied instead of trained (L-MBOP after L-MBOP-E, MOPP after MBOP).
    #[arg(long)]
    cache: Option<PathBuf>,
    /// No progress bars (logs one line per stage).
    #[arg(long)]
    quiet: bool,
    /// Limit in MiB on the planner's buffers of one evaluation episode with the run's planner
    /// settings, checked before training.
    #[arg(long, default_value_t = lmbope::planner::DEFAULT_MEMORY_LIMIT_MB)]
    memory_limit_mb: u64,
}

/// Parses a reward override name.
pub fn reward_override(name: &str) -> Result<RewardOverride> {
    RewardOverride::from_name(name)
        .with_context(|| format!("unknown reward '{name}'; known: hopper-jump"))
}

/// Runs `train`.
pub fn run(a: TrainArgs) -> Result<()> {
    let algo = Algo::from_name(&a.algo).with_context(|| {
        format!(
            "unknown --algo '{}'; expected one of: {}",
            a.algo,
            ALGOS.map(|x| x.name()).join(", ")
        )
    })?;
    let config = config_of(&a, algo)?;
    let mut extrinsic = Vec::new();
    for p in &a.extrinsic {
        let policy = ExtrinsicPolicy::load(p)?;
        extrinsic.push((p.display().to_string(), policy));
    }
    let ds = super::data::load(&a.dataset, a.drop_nonfinite)?;
    let task = task_of(&a, &ds)?;
    let input = TrainInput {
        dataset: &ds,
        dataset_path: a
            .dataset
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" + "),
        task,
        algo,
        config,
        extrinsic,
        cache: a.cache.clone(),
        memory_limit_mb: a.memory_limit_mb,
    };
    // train_run checks the inputs (`validate`) before it writes anything.
    let start = std::time::Instant::now();
    let mut progress = Progress {
        quiet: a.quiet,
        bar: None,
    };
    crate::locked::with_output_lock(&a.out, ".lmbope-train.lock", || {
        Ok(train_run(&input, &a.out, &mut |e| progress.show(e))?)
    })?;
    eprintln!(
        "trained {} on {} in {:.1} s -> {}",
        algo,
        input.dataset_path,
        start.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(())
}

/// The preset of `algo` with the config file, seed and relabelling of the arguments laid
/// over it, resolved.
fn config_of(a: &TrainArgs, algo: Algo) -> Result<TrainConfig> {
    let mut config = match &a.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            TrainConfig::from_toml(algo, &text, &p.display().to_string())?
        }
        None => TrainConfig::preset(algo),
    };
    if let Some(s) = a.seed {
        config.seed = s;
    }
    if let Some(r) = &a.relabel {
        config.relabel = Some(reward_override(r)?);
    }
    config.resolve();
    Ok(config)
}

/// The task: `--task` (checked against the data) or the one the dataset names.
fn task_of(a: &TrainArgs, ds: &lmbope::dataset::Dataset) -> Result<String> {
    match (&a.task, &ds.meta.task) {
        (Some(t), _) => {
            ds.check_fits(&spec(t)?)?;
            Ok(t.clone())
        }
        (None, Some(t)) => Ok(t.clone()),
        (None, None) => bail!(
            "{}: the dataset does not say which task it is of; pass --task",
            a.dataset[0].display()
        ),
    }
}

/// A progress bar per stage (or a line per stage with `--quiet`).
struct Progress {
    quiet: bool,
    bar: Option<ProgressBar>,
}

impl Progress {
    fn show(&mut self, e: TrainEvent<'_>) {
        match e {
            TrainEvent::Start { stage, epochs } => {
                if self.quiet {
                    eprintln!("{stage}: training");
                    return;
                }
                let b = ProgressBar::new(epochs as u64);
                if let Ok(s) = ProgressStyle::with_template(
                    "{prefix:>10} [{bar:30}] {pos}/{len} {msg} ({elapsed})",
                ) {
                    b.set_style(s.progress_chars("=> "));
                }
                b.set_prefix(stage.to_string());
                self.bar = Some(b);
            }
            TrainEvent::Epoch { loss, .. } => {
                if let Some(b) = &self.bar {
                    b.inc(1);
                    b.set_message(format!(
                        "train {:.4} val {:.4}",
                        loss.train, loss.validation
                    ));
                }
            }
            TrainEvent::Cached { stage } => eprintln!("{stage}: taken from the cache"),
            TrainEvent::Damaged { stage, detail } => {
                eprintln!(
                    "{stage}: the finished stage's file failed its check, training again: {detail}"
                )
            }
            TrainEvent::Done { stage, secs } => {
                if let Some(b) = self.bar.take() {
                    b.finish();
                }
                match secs {
                    Some(s) => eprintln!("{stage}: done in {s:.1} s"),
                    None => eprintln!("{stage}: already trained, kept"),
                }
            }
            TrainEvent::Stopped { stage, stop } => {
                if stop.at_budget() {
                    eprintln!(
                        "lmbope: warning: {stage} did not converge: {} (raise its budget: max_epochs, or fqe.max_steps for a critic)",
                        stop.describe()
                    )
                } else {
                    eprintln!("{stage}: {}", stop.describe())
                }
            }
        }
    }
}
