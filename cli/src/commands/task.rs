//! `lmbope task ...`.

use std::io::{BufWriter, Read, Write};
use std::path::PathBuf;

use crate::output::outln;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use lmbope::eval::run_episode;
use lmbope::policy::UniformRandom;
use lmbope::task::replay::{ReplayInput, replay};
use lmbope::task::{TASK_NAMES, Task, make};
use serde_json::json;

/// Task subcommands.
#[derive(Subcommand)]
pub enum TaskCommand {
    /// Prints every task with its dimensions and reference scores.
    List {
        /// One JSON object per task instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Sets a MuJoCo state, applies actions, and writes one JSON line per step.
    Replay(ReplayArgs),
    /// Mean return of the uniform random policy (the DMC tasks' score-0 reference).
    RandomReturn {
        /// Task name.
        #[arg(long)]
        task: String,
        /// Episodes (seeds 0..episodes).
        #[arg(long, default_value_t = 100)]
        episodes: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Arguments of `task replay`.
#[derive(Args)]
pub struct ReplayArgs {
    /// Task name (see `lmbope task list`).
    #[arg(long)]
    task: String,
    /// JSON file `{"qpos": [...], "qvel": [...], "actions": [[...], ...]}`; `-` for stdin.
    #[arg(long)]
    input: PathBuf,
    /// Where to write the JSON lines (default: stdout).
    #[arg(long)]
    output: Option<PathBuf>,
}

/// Runs a task subcommand.
pub fn run(cmd: TaskCommand) -> Result<()> {
    match cmd {
        TaskCommand::List { json } => list(json),
        TaskCommand::Replay(args) => replay_cmd(args),
        TaskCommand::RandomReturn {
            task,
            episodes,
            json,
        } => random_return(&task, episodes, json),
    }
}

fn list(as_json: bool) -> Result<()> {
    let mut out = crate::output::stdout();
    if !as_json {
        writeln!(
            out,
            "{:<15} {:<26} {:>4} {:>4} {:>7} {:>12} {:>10}  reference scores",
            "task", "semantics of", "obs", "act", "dt", "score 0", "score 100"
        )?;
    }
    for name in TASK_NAMES {
        let task = make(name)?;
        let s = task.spec();
        if as_json {
            writeln!(out, "{}", serde_json::to_string(s)?)?;
        } else {
            writeln!(
                out,
                "{:<15} {:<26} {:>4} {:>4} {:>7.3} {:>12.4} {:>10.1}  {}",
                s.name,
                s.reference,
                s.obs_dim,
                s.act_dim,
                s.control_dt_secs,
                s.reference_scores.min,
                s.reference_scores.max,
                s.reference_scores.source
            )?;
        }
    }
    Ok(())
}

fn replay_cmd(args: ReplayArgs) -> Result<()> {
    let mut task = make(&args.task)?;
    let shown = args.input.display().to_string();
    let text = if shown == "-" {
        let mut s = String::new();
        std::io::stdin()
            .read_to_string(&mut s)
            .context("reading stdin")?;
        s
    } else {
        std::fs::read_to_string(&args.input).with_context(|| format!("reading {shown}"))?
    };
    let input: ReplayInput = serde_json::from_str(&text).with_context(|| {
        format!("{shown}: expected {{\"qpos\": [...], \"qvel\": [...], \"actions\": [[...], ...]}}")
    })?;
    let spec = task.spec().clone();
    if let Some((i, a)) = input
        .actions
        .iter()
        .enumerate()
        .find(|(_, a)| a.len() != spec.act_dim)
    {
        bail!(
            "{shown}: actions[{i}] has {} components, task {} takes {}",
            a.len(),
            spec.name,
            spec.act_dim
        );
    }
    let result = replay(&mut task, &input).with_context(|| format!("replaying {shown}"))?;
    let sink: Box<dyn Write> = match &args.output {
        Some(p) => {
            Box::new(std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?)
        }
        None => Box::new(crate::output::stdout()),
    };
    let mut out = BufWriter::new(sink);
    for step in &result.steps {
        serde_json::to_writer(&mut out, step)?;
        out.write_all(b"\n")?;
    }
    out.flush()?;
    if result.unapplied > 0 {
        eprintln!(
            "lmbope: the episode ended after {} steps; the last {} actions were not applied",
            result.steps.len(),
            result.unapplied
        );
    }
    Ok(())
}

fn random_return(name: &str, episodes: u64, as_json: bool) -> Result<()> {
    let mut task = make(name)?;
    let spec = task.spec().clone();
    let mut returns = Vec::new();
    for seed in 0..episodes {
        let mut policy =
            UniformRandom::new(spec.action_low.clone(), spec.action_high.clone(), seed);
        let r = run_episode(&mut task, &mut policy, seed, spec.max_episode_steps)?;
        returns.push(r.episode_return);
    }
    let n = returns.len().max(1) as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    if as_json {
        outln!(
            "{}",
            json!({"task": name, "episodes": episodes, "mean": mean, "std": std})
        );
    } else {
        outln!(
            "{name}: uniform random policy, {episodes} episodes: mean return {mean:.4} (std {std:.4})"
        );
    }
    Ok(())
}
