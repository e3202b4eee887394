//! `lmbope model-contest`: the model part of the latent-model contest (candidates judged by
//! held-out model error alone against the observation ensemble; `docs/guide/contest.md`).

use std::path::PathBuf;

use crate::output::outln;
use anyhow::Result;
use clap::Args;
use lmbope::algo::train::TrainEvent;
use lmbope::experiment::model_contest::{ContestEvent, run_contest};

/// Arguments of `model-contest`.
#[derive(Args)]
pub struct ModelContestArgs {
    /// The contest file (experiments/contest/models.toml).
    file: PathBuf,
    /// Output folder: one run per dataset and candidate, the stage cache, contest.json.
    #[arg(long)]
    out: PathBuf,
    /// Keep each run's measurement here as it ends (with contest.json): a contest whose run
    /// folders are gone (another machine) resumes from them without training again.
    #[arg(long)]
    keep_to: Option<PathBuf>,
    /// Stop after this round.
    #[arg(long)]
    only: Option<String>,
    /// Print the report as JSON (contest.json's content).
    #[arg(long)]
    json: bool,
}

/// Runs `model-contest`.
pub fn run(a: ModelContestArgs) -> Result<()> {
    let report = run_contest(
        &a.file,
        &a.out,
        a.only.as_deref(),
        a.keep_to.as_deref(),
        &mut |e| match e {
            ContestEvent::Training { run } => eprintln!("{}", run.display()),
            ContestEvent::Kept { run, file } => {
                eprintln!("{} (kept: {})", run.display(), file.display())
            }
            ContestEvent::Train(TrainEvent::Start { stage, .. }) => {
                eprintln!("  {stage}: training")
            }
            ContestEvent::Train(TrainEvent::Stopped { stage, stop }) => {
                let flag = if stop.at_budget() {
                    " (did not converge)"
                } else {
                    ""
                };
                eprintln!("  {stage}: {}{flag}", stop.describe());
            }
            ContestEvent::Train(_) => {}
            ContestEvent::Round(r) => {
                let criteria: Vec<String> = r
                    .candidates
                    .iter()
                    .map(|c| format!("{} {:.3}", c.name, c.criterion))
                    .collect();
                eprintln!("round {}: {}", r.name, criteria.join(", "));
            }
        },
    )?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    for r in &report.rounds {
        outln!("round {}", r.name);
        for c in &r.candidates {
            let ratios: Vec<String> = c
                .datasets
                .iter()
                .map(|(d, x)| format!("{d} {:.3}", x.ratio))
                .collect();
            outln!(
                "  {:<14} criterion {:.3}   ({})",
                c.name,
                c.criterion,
                ratios.join(", ")
            );
        }
        if let Some(w) = &r.chosen {
            outln!("  chosen: {w}");
        }
        for (task, t) in r.chosen_per_task.iter().flatten() {
            outln!("  chosen for {task}: {} (latent {})", t.name, t.latent_dim);
        }
    }
    outln!("-> {}", a.out.join("contest.json").display());
    Ok(())
}
