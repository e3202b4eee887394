//! The normalised return of an extrinsic policy alone in its task: what `extrinsic_pick`
//! compares with the BC cells' mean score where the file gives the policy no `score`. Measured
//! as a cell is evaluated (the file's episode count, episode seeds and step limit), the policy
//! acting with its mean action (a SAC actor's `tanh(mu)`, as the data generator measures its
//! actors), and kept in `OUT/extrinsic/<name>.json` so that a report, which runs nothing, can
//! read it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{EvalSection, ExperimentError, path_safe};
use crate::policy::{ExtrinsicPolicy, Policy, SacPolicy};
use crate::task::Task;

/// A measured score, with what it was measured with (a change of any of them measures again).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExtrinsicScore {
    /// The `[[extrinsic]]` name.
    pub name: String,
    /// Its file, as the experiment file gives it.
    pub path: String,
    /// The fingerprint of its weights.
    pub fingerprint: String,
    /// The task it ran in.
    pub task: String,
    /// Episodes.
    pub episodes: usize,
    /// Seed of the first episode.
    pub seed: u64,
    /// Step limit, when the file sets one.
    pub max_steps: Option<usize>,
    /// The reference returns of its scores: the BC cells' own, so that the pick compares like
    /// with like (None in files kept before it was recorded). One kept score serves every
    /// dataset that names the policy, so those datasets should share one reference (the
    /// qualities of one generated task do); where they do not, each run measures again.
    #[serde(default)]
    pub reference: Option<crate::task::ReferenceScores>,
    /// Mean normalised score over the episodes.
    pub score: f64,
    /// Each episode's normalised score.
    pub episode_scores: Vec<f64>,
}

/// Where the score of extrinsic policy `name` is kept.
pub fn score_path(out: &Path, name: &str) -> PathBuf {
    out.join("extrinsic")
        .join(format!("{}.json", path_safe(name)))
}

/// The kept score of `name`, if one was measured.
pub fn read_score(out: &Path, name: &str) -> Option<ExtrinsicScore> {
    let text = std::fs::read_to_string(score_path(out, name)).ok()?;
    serde_json::from_str(&text).ok()
}

/// The kept score of `name` if it was measured from `path` with `eval`'s episode count, seeds
/// and step limit (the weights are checked when the runner measures, which reads them).
pub fn kept_score(out: &Path, name: &str, path: &str, eval: &EvalSection) -> Option<f64> {
    read_score(out, name)
        .filter(|k| {
            k.path == path
                && (k.episodes, k.seed, k.max_steps) == (eval.episodes, eval.seed, eval.max_steps)
        })
        .map(|k| k.score)
}

/// What a measurement of `policy` would record, before its scores.
pub struct ScoreRequest<'a> {
    /// The `[[extrinsic]]` name.
    pub name: &'a str,
    /// Its file, as the experiment file gives it.
    pub path: &'a str,
    /// The policy.
    pub policy: &'a ExtrinsicPolicy,
    /// The fingerprint of its weights.
    pub fingerprint: &'a str,
    /// The task to run it in.
    pub task: &'a str,
    /// The reference returns of its scores: those of the dataset's cells
    /// ([`crate::task::TaskSpec::score_reference`]).
    pub reference: &'a crate::task::ReferenceScores,
}

/// The kept score of the request when it was measured with the same policy, task and
/// evaluation settings; else measures it (sequentially: a few episodes of an MLP) and keeps it.
pub fn ensure_score(
    out: &Path,
    req: &ScoreRequest<'_>,
    eval: &EvalSection,
) -> Result<ExtrinsicScore, ExperimentError> {
    if let Some(kept) = read_score(out, req.name)
        && kept.path == req.path
        && kept.fingerprint == req.fingerprint
        && kept.task == req.task
        && kept
            .reference
            .as_ref()
            .is_some_and(|r| (r.min, r.max) == (req.reference.min, req.reference.max))
        && (kept.episodes, kept.seed, kept.max_steps) == (eval.episodes, eval.seed, eval.max_steps)
    {
        return Ok(kept);
    }
    let what = |e: String| {
        ExperimentError::File(format!(
            "extrinsic '{}' ({}) alone in {}: {e}",
            req.name, req.path, req.task
        ))
    };
    let mut task = crate::task::make(req.task).map_err(|e| what(e.to_string()))?;
    let spec = task.spec().clone();
    if (req.policy.obs_dim(), req.policy.act_dim()) != (spec.obs_dim, spec.act_dim) {
        return Err(what(format!(
            "the policy reads {} observations and acts in {} dimensions; the task has {} and {}",
            req.policy.obs_dim(),
            req.policy.act_dim(),
            spec.obs_dim,
            spec.act_dim
        )));
    }
    let mut policy: Box<dyn Policy> = match req.policy {
        ExtrinsicPolicy::Sac(a) => Box::new(SacPolicy::new(a.clone(), true, 0)),
        ExtrinsicPolicy::Mlp(m) => Box::new(m.clone()),
    };
    let max_steps = eval.max_steps.unwrap_or(spec.max_episode_steps);
    let mut episode_scores = Vec::with_capacity(eval.episodes);
    for i in 0..eval.episodes {
        let r = crate::eval::run_episode_scored(
            &mut task,
            policy.as_mut(),
            eval.seed.wrapping_add(i as u64),
            max_steps,
            req.reference,
        )
        .map_err(|e| what(e.to_string()))?;
        episode_scores.push(r.normalized_score);
    }
    let score = ExtrinsicScore {
        name: req.name.to_string(),
        path: req.path.to_string(),
        fingerprint: req.fingerprint.to_string(),
        task: req.task.to_string(),
        episodes: eval.episodes,
        seed: eval.seed,
        max_steps: eval.max_steps,
        reference: Some(req.reference.clone()),
        score: episode_scores.iter().sum::<f64>() / episode_scores.len().max(1) as f64,
        episode_scores,
    };
    let json = serde_json::to_string_pretty(&score).map_err(|e| what(e.to_string()))?;
    crate::algo::checkpoint::write_atomic(&score_path(out, req.name), json.as_bytes())?;
    Ok(score)
}
