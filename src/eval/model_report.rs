//! A run's dynamics model on held-out episodes and its critics' calibration, side by side for
//! several runs: what `lmbope model-report` prints.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::algo::agent::LoadedRun;
use crate::algo::checkpoint::RunManifest;
use crate::dataset::{Dataset, ReadOptions, read_all};
use crate::eval::calibration::{CriticCalibration, calibrate_run_critics};
use crate::eval::model_quality::{CompoundingError, compounding_error};
use crate::model::early_stop::StageStop;

/// Seed of the critics' task episodes.
const TASK_SEED: u64 = 5000;

/// What the runs are judged on and how.
#[derive(Debug, Clone, Copy)]
pub struct ModelReportSettings<'a> {
    /// A whole dataset every run is judged on, instead of the runs' own held-out episodes.
    pub dataset: Option<&'a Dataset>,
    /// The folder the runs' relative dataset paths start from (an experiment cell's: its
    /// experiment file's folder); None: the current folder.
    pub data_dir: Option<&'a Path>,
    /// Open-loop steps H.
    pub horizon: usize,
    /// A segment starts every this many steps.
    pub stride: usize,
    /// Episodes of each extrinsic policy run in the task to calibrate its Q_c against (0:
    /// Q_c is left out).
    pub task_episodes: usize,
}

/// One run's report.
#[derive(Debug, Clone, Serialize)]
pub struct RunModelReport {
    /// The run folder.
    pub run: String,
    /// How its stages ended.
    pub stages: BTreeMap<String, StageStop>,
    /// Its algorithm.
    pub algo: String,
    /// `latent` or `observation`.
    pub model: String,
    /// Its dynamics heads.
    pub heads: usize,
    /// Episodes judged on.
    pub held_out_episodes: usize,
    /// The model's errors at h = 1..H.
    pub report: CompoundingError,
    /// Each critic against Monte-Carlo returns.
    pub critics: Vec<CriticCalibration>,
}

/// Why a report could not be made: the run and what failed.
#[derive(Debug, thiserror::Error)]
#[error("{run}: {detail}")]
pub struct ModelReportError {
    /// The run folder.
    pub run: String,
    /// What failed, and what to pass instead where there is a way.
    pub detail: String,
}

/// The runs' reports, each on its held-out episodes (the same for all of them, or refused) or
/// on `settings.dataset`.
pub fn model_reports(
    runs: &[PathBuf],
    settings: &ModelReportSettings<'_>,
) -> Result<Vec<RunModelReport>, ModelReportError> {
    let mut first_split: Option<(&Path, (String, u64, String))> = None;
    let mut reports = Vec::new();
    for dir in runs {
        let fail = |detail: String| ModelReportError {
            run: dir.display().to_string(),
            detail,
        };
        let run = LoadedRun::load_measuring_disagreement(dir).map_err(|e| fail(e.to_string()))?;
        let m = &run.manifest;
        let model = run
            .model
            .as_deref()
            .ok_or_else(|| fail(format!("a {} run has no dynamics model", m.algo)))?;
        let own;
        let held = match settings.dataset {
            Some(d) => d,
            None => {
                let split = split_of(m).map_err(fail)?;
                if let Some((first, k)) = &first_split
                    && *k != split
                {
                    return Err(fail(format!(
                        "trained on other data or with another split seed than {}, so their \
                         held-out episodes differ; pass --dataset to compare on one dataset",
                        first.display()
                    )));
                }
                first_split.get_or_insert((dir, split));
                own = held_out_of(m, settings.data_dir).map_err(fail)?;
                &own
            }
        };
        let e = compounding_error(model, held, settings.horizon, settings.stride)
            .map_err(|e| fail(format!("the run's model and its dataset: {e}")))?;
        let critics = calibrate_run_critics(&run, held, settings.task_episodes, TASK_SEED)
            .map_err(|e| fail(format!("calibrating the critics: {e}")))?;
        let stages = crate::algo::train::stage_stops(dir, m)
            .map_err(|e| fail(format!("how its stages ended: {e}")))?;
        reports.push(RunModelReport {
            run: dir.display().to_string(),
            stages,
            algo: m.algo.name().to_string(),
            model: if m.algo.latent() {
                "latent"
            } else {
                "observation"
            }
            .to_string(),
            heads: model.heads(),
            held_out_episodes: held.num_episodes(),
            report: e,
            critics,
        });
    }
    Ok(reports)
}

/// What decides a run's held-out episodes: its dataset, split seed and held-out fraction.
fn split_of(m: &RunManifest) -> Result<(String, u64, String), String> {
    if !m.config.stage_split_seeds.is_empty() {
        return Err(
            "its stages hold out different episodes (stage_split_seeds in run.json), \
                    so no one held-out set is unseen by all of them; pass --dataset with a \
                    file none of them trained on"
                .into(),
        );
    }
    Ok((
        m.dataset.clone(),
        m.config.held_out_seed(),
        format!("{}", m.config.latent.validation_fraction),
    ))
}

/// The run's held-out episodes, rebuilt from its own dataset as its training split it.
fn held_out_of(m: &RunManifest, data_dir: Option<&Path>) -> Result<Dataset, String> {
    let paths = m.dataset_paths(data_dir);
    let ds = read_all(&paths, ReadOptions::default()).map_err(|e| {
        format!(
            "reading the run's dataset '{}': {e} (an experiment cell's paths are relative to \
             its experiment file: pass --data-dir with that file's folder, or --dataset to \
             evaluate on a whole file)",
            m.dataset
        )
    })?;
    if let Some(task) = &ds.meta.task {
        crate::task::spec(task)
            .map_err(|e| e.to_string())
            .and_then(|spec| ds.check_fits(&spec).map_err(|e| e.to_string()))
            .map_err(|e| format!("the run's dataset '{}': {e}", m.dataset))?;
    }
    if ds.num_transitions() != m.transitions {
        return Err(format!(
            "the run was trained on {} transitions, but its dataset '{}' holds {} (a \
             subsample, `dataset.size` of an experiment?): its held-out episodes cannot be \
             rebuilt; pass --dataset to evaluate on a whole file",
            m.transitions,
            m.dataset,
            ds.num_transitions()
        ));
    }
    Ok(m.config.held_out_episodes(&ds))
}
