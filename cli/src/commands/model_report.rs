//! `lmbope model-report`: the dynamics models of runs on held-out episodes, and each critic's
//! calibration against Monte-Carlo returns.

use std::path::PathBuf;

use crate::output::outln;
use anyhow::Result;
use clap::Args;
use lmbope::eval::model_report::{ModelReportSettings, RunModelReport, model_reports};

/// Arguments of `model-report`.
#[derive(Args)]
pub struct ModelReportArgs {
    /// Run directories (a latent and an observation-space run on the same data compare the
    /// two kinds of model).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Evaluate on this whole dataset instead of the runs' held-out episodes.
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Read the runs' own datasets with relative paths from this folder: for the cells of an
    /// experiment, the folder of the experiment file (`--data-dir experiments`), whose
    /// `[[datasets]]` paths are relative to it. Default: the current folder.
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Prediction horizon H.
    #[arg(long, default_value_t = 10)]
    horizon: usize,
    /// Start a segment every this many steps.
    #[arg(long, default_value_t = 10)]
    stride: usize,
    /// Episodes of each extrinsic policy run in the task to calibrate its Q_c against
    /// (0: skip).
    #[arg(long, default_value_t = 5)]
    task_episodes: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `model-report`.
pub fn run(a: ModelReportArgs) -> Result<()> {
    let whole = a
        .dataset
        .as_ref()
        .map(|p| super::data::load(std::slice::from_ref(p), false))
        .transpose()?;
    let reports = model_reports(
        &a.runs,
        &ModelReportSettings {
            dataset: whole.as_ref(),
            data_dir: a.data_dir.as_deref(),
            horizon: a.horizon,
            stride: a.stride,
            task_episodes: a.task_episodes,
        },
    )?;
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&reports)?);
        return Ok(());
    }
    for r in &reports {
        print_report(r)?;
    }
    Ok(())
}

/// One run's report as text: its stages, the model's errors by h, the critics' calibration.
fn print_report(r: &RunModelReport) -> Result<()> {
    outln!(
        "{} ({} model, {} heads, {} held-out episodes, {} segments)",
        r.run,
        r.model,
        r.heads,
        r.held_out_episodes,
        r.report.segments
    );
    for (stage, stop) in &r.stages {
        let flag = if stop.at_budget() {
            "  (did not converge)"
        } else {
            ""
        };
        outln!("   {stage:<9} {}{flag}", stop.describe());
    }
    outln!("   h   state MSE    reward MAE   disagreement   heads' spread (state)   (observation)");
    let at = |v: &[f64], h: usize| v.get(h).copied().unwrap_or(f64::NAN);
    let e = &r.report;
    for h in 0..e.state_mse.len() {
        outln!(
            "{:>4}   {:>10.4}   {:>10.4}   {:>12.4}   {:>21.4}   {:>13.4}",
            h + 1,
            at(&e.state_mse, h),
            at(&e.reward_mae, h),
            at(&e.disagreement, h),
            at(&e.disagreement_state, h),
            at(&e.disagreement_obs, h)
        );
    }
    outln!(
        "   critic   against         points   mean est.   mean return     bias    slope  \
         corr.  rank corr."
    );
    for c in &r.critics {
        let k = &c.calibration;
        outln!(
            "   {:<8} {:<7} ({:>3} ep) {:>7}   {:>9.2}   {:>11.2}   {:>6.2}   {:>6.3}  {:>5.3}  {:>9.3}",
            c.critic,
            c.against,
            c.episodes,
            k.points,
            k.mean_estimate,
            k.mean_return,
            k.bias,
            k.slope,
            k.correlation,
            k.rank_correlation
        );
    }
    Ok(())
}
