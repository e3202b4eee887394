//! `lmbope model-report`: the dynamics models of runs on held-out episodes, and each critic's
//! calibration against Monte-Carlo returns.

use std::path::PathBuf;

use crate::output::outln;
use anyhow::{Context, Result, bail};
use clap::Args;
use lmbope::algo::agent::LoadedRun;
use lmbope::eval::calibration::calibrate_run_critics;
use lmbope::eval::model_quality::compounding_error;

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
    let mut reports = Vec::new();
    let mut held_key: Option<(String, u64, String)> = None;
    for dir in &a.runs {
        let run = LoadedRun::load_measuring_disagreement(dir)?;
        let m = &run.manifest;
        let Some(model) = run.model.as_deref() else {
            bail!("{}: a {} run has no dynamics model", dir.display(), m.algo);
        };
        let held = match &a.dataset {
            Some(p) => super::data::load(std::slice::from_ref(p), false)?,
            None => {
                if !m.config.stage_split_seeds.is_empty() {
                    bail!(
                        "{}: its stages hold out different episodes (stage_split_seeds in \
                         run.json), so no one held-out set is unseen by all of them; pass \
                         --dataset with a file none of them trained on",
                        dir.display()
                    );
                }
                let key = (
                    m.dataset.clone(),
                    m.config.held_out_seed(),
                    format!("{}", m.config.latent.validation_fraction),
                );
                if let Some(k) = &held_key
                    && *k != key
                {
                    bail!(
                        "{}: trained on other data or with another split seed than {}, so \
                             their held-out episodes differ; pass --dataset to compare on one dataset",
                        dir.display(),
                        a.runs[0].display()
                    );
                }
                held_key = Some(key);
                let paths = m.dataset_paths(a.data_dir.as_deref());
                let ds = super::data::load(&paths, false).with_context(|| {
                    format!(
                        "{}: reading the run's dataset '{}' (an experiment cell's paths are \
                         relative to its experiment file: pass --data-dir with that file's \
                         folder, or --dataset to evaluate on a whole file)",
                        dir.display(),
                        m.dataset
                    )
                })?;
                if ds.num_transitions() != m.transitions {
                    bail!(
                        "{}: the run was trained on {} transitions, but its dataset '{}' holds \
                         {} (a subsample, `dataset.size` of an experiment?): its held-out \
                         episodes cannot be rebuilt; pass --dataset to evaluate on a whole file",
                        dir.display(),
                        m.transitions,
                        m.dataset,
                        ds.num_transitions()
                    );
                }
                ds.split(
                    m.config.latent.validation_fraction,
                    m.config.held_out_seed(),
                )
                .1
            }
        };
        let e = compounding_error(model, &held, a.horizon, a.stride)
            .with_context(|| format!("{}: the run's model and its dataset", dir.display()))?;
        let critics = calibrate_run_critics(&run, &held, a.task_episodes, 5000)
            .with_context(|| format!("{}: calibrating the critics", dir.display()))?;
        let stages = lmbope::algo::train::stage_stops(dir, m)
            .with_context(|| format!("{}: how its stages ended", dir.display()))?;
        reports.push(serde_json::json!({
            "run": dir.display().to_string(),
            "stages": stages,
            "algo": m.algo.name(),
            "model": if m.algo.latent() { "latent" } else { "observation" },
            "heads": model.heads(),
            "held_out_episodes": held.num_episodes(),
            "report": e,
            "critics": critics,
        }));
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&reports)?);
        return Ok(());
    }
    for r in &reports {
        outln!(
            "{} ({} model, {} heads, {} held-out episodes, {} segments)",
            r["run"].as_str().unwrap_or(""),
            r["model"].as_str().unwrap_or(""),
            r["heads"],
            r["held_out_episodes"],
            r["report"]["segments"]
        );
        for (stage, stop) in r["stages"].as_object().into_iter().flatten() {
            let stop: lmbope::model::early_stop::StageStop = serde_json::from_value(stop.clone())?;
            let flag = if stop.at_budget() {
                "  (did not converge)"
            } else {
                ""
            };
            outln!("   {stage:<9} {}{flag}", stop.describe());
        }
        outln!(
            "   h   state MSE    reward MAE   disagreement   heads' spread (state)   (observation)"
        );
        let col = |k: &str, h: usize| r["report"][k][h].as_f64().unwrap_or(f64::NAN);
        for h in 0..a.horizon {
            outln!(
                "{:>4}   {:>10.4}   {:>10.4}   {:>12.4}   {:>21.4}   {:>13.4}",
                h + 1,
                col("state_mse", h),
                col("reward_mae", h),
                col("disagreement", h),
                col("disagreement_state", h),
                col("disagreement_obs", h)
            );
        }
        outln!(
            "   critic   against         points   mean est.   mean return     bias    slope  \
             corr.  rank corr."
        );
        for c in r["critics"].as_array().into_iter().flatten() {
            let f = |k: &str| c["calibration"][k].as_f64().unwrap_or(f64::NAN);
            outln!(
                "   {:<8} {:<7} ({:>3} ep) {:>7}   {:>9.2}   {:>11.2}   {:>6.2}   {:>6.3}  {:>5.3}  {:>9.3}",
                c["critic"].as_str().unwrap_or(""),
                c["against"].as_str().unwrap_or(""),
                c["episodes"],
                c["calibration"]["points"],
                f("mean_estimate"),
                f("mean_return"),
                f("bias"),
                f("slope"),
                f("correlation"),
                f("rank_correlation")
            );
        }
    }
    Ok(())
}
