//! `lmbope sweep`: trained runs evaluated again at other planning settings, with the table.

use std::path::PathBuf;

use crate::output::outln;
use anyhow::{Result, bail};
use clap::Args;
use lmbope::eval::sweep::{
    SweepEval, SweepEvent, SweepSetting, SweepTable, run_dir, run_sweep, sensitivity_settings,
};

/// Arguments of `sweep`.
#[derive(Args)]
pub struct SweepArgs {
    /// Run directories made by `lmbope train`, or experiment cells (their `run/` is used),
    /// e.g. the training seeds of one (dataset, variant).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// A setting: `key=value[,key=value...]` over the runs' own, keys rollouts, horizon,
    /// kappa, return_scale (spread, raw), beta, extrinsic_beta, bandit_min_rollouts, k_q,
    /// sigma_m (repeatable; each is one row).
    #[arg(long = "set")]
    settings: Vec<String>,
    /// The sensitivity table's settings (kappa 1 and 10, raw returns at kappa 0.1, beta 0 and
    /// 0.9, sigma_M 0.5 and 2, K_Q 10, H 5 and 20, the extrinsic arm at the paper's mix for
    /// the -E planners, N 1000), after any --set.
    #[arg(long)]
    sensitivity: bool,
    /// Episodes per run and setting.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Episodes run at once.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Seed of the first episode (every setting plays the same episodes).
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// Steps per episode at most.
    #[arg(long)]
    max_steps: Option<usize>,
    /// Also keep the table in this JSON file (settings added to what it holds; it must be of
    /// the same runs), e.g. experiments/results/sensitivity/DATASET__VARIANT.json.
    #[arg(long)]
    keep: Option<PathBuf>,
    /// Print the table as JSON (the kept form) instead of text.
    #[arg(long)]
    json: bool,
    /// Limit in MiB on the planner's buffers of the episodes that run at once.
    #[arg(long, default_value_t = lmbope::planner::DEFAULT_MEMORY_LIMIT_MB)]
    memory_limit_mb: u64,
}

/// Runs `sweep`.
pub fn run(a: SweepArgs) -> Result<()> {
    // The runs' own settings first: every other row is read against it.
    let mut settings = vec![SweepSetting::default_setting()];
    for text in &a.settings {
        settings.push(SweepSetting::parse(text)?);
    }
    if a.sensitivity {
        let extrinsic = a.runs.iter().any(|r| {
            lmbope::algo::checkpoint::RunManifest::read(&run_dir(r))
                .is_ok_and(|m| !m.extrinsic.is_empty())
        });
        settings.extend(sensitivity_settings(extrinsic));
    }
    let mut seen = std::collections::BTreeSet::new();
    for s in &settings {
        if !seen.insert(s.name.clone()) {
            bail!("setting '{}' is given twice", s.name);
        }
    }
    let eval = SweepEval {
        episodes: a.episodes,
        threads: a.threads,
        seed: a.seed,
        max_steps: a.max_steps,
        memory_limit_mb: a.memory_limit_mb,
    };
    if let Some(file) = &a.keep {
        let runs: Vec<String> = a
            .runs
            .iter()
            .map(|r| run_dir(r).display().to_string())
            .collect();
        SweepTable::check_keep(file, &runs)?;
    }
    let quiet = a.json;
    let table = run_sweep(
        &a.runs,
        &settings,
        &eval,
        &super::eval::PrintEpisodes { quiet: true },
        &mut |e| match e {
            SweepEvent::Evaluating {
                run,
                setting,
                stale,
            } => eprintln!(
                "{} [{setting}]: evaluating{}",
                run.display(),
                if stale {
                    " again (the stored evaluation was made with other settings)"
                } else {
                    ""
                }
            ),
            SweepEvent::Row {
                run,
                setting,
                row,
                kept,
            } if !quiet => eprintln!(
                "{} [{setting}]: {:.1} ({} ep), ESS/N {}, p_t {}{}",
                run.display(),
                row.score,
                row.episodes,
                opt(row.ess_fraction, 3),
                opt(row.p_t, 2),
                if kept { " (kept)" } else { "" }
            ),
            SweepEvent::Row { .. } => {}
        },
    )?;
    let kept = match &a.keep {
        Some(file) => Some(table.keep_into(file)?),
        None => None,
    };
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&table)?);
    } else {
        print_table(&table, &settings)?;
    }
    if let (Some(file), Some(k)) = (&a.keep, kept) {
        eprintln!("kept {} settings in {}", k.settings.len(), file.display());
    }
    Ok(())
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

/// One row per setting: each run's score, their mean +- sample std, ESS / N and p_t.
fn print_table(table: &SweepTable, settings: &[SweepSetting]) -> Result<()> {
    let names: Vec<String> = settings.iter().map(|s| s.name.clone()).collect();
    let head: Vec<String> = (0..table.runs.len()).map(|i| format!("run {i}")).collect();
    outln!(
        "| setting | {} | mean +- std over runs | ESS / N | p_t |",
        head.join(" | ")
    );
    outln!("|---|{}---|---|---|", "---|".repeat(head.len()));
    for s in table.summaries(&names) {
        let scores: Vec<String> = s.scores.iter().map(|x| opt(*x, 1)).collect();
        outln!(
            "| {} | {} | {:.1} +- {:.1} | {} | {} |",
            s.setting,
            scores.join(" | "),
            s.mean,
            s.spread,
            opt(s.ess_fraction, 3),
            opt(s.p_t, 2)
        );
    }
    for (i, r) in table.runs.iter().enumerate() {
        outln!("run {i}: {r}");
    }
    Ok(())
}
