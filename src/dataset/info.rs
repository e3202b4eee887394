//! `lmbope data info`: the summary of a dataset.

use serde::{Deserialize, Serialize};

use super::Dataset;

/// What `data info` reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// Files or folders read.
    pub sources: Vec<String>,
    /// The lmbope task, when known.
    pub task: Option<String>,
    /// Simulator id recorded in the file.
    pub env_id: Option<String>,
    /// Quality recorded in the file.
    pub quality: Option<String>,
    /// Minari id.
    pub dataset_id: Option<String>,
    /// Episodes.
    pub episodes: usize,
    /// Transitions.
    pub transitions: usize,
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Mean episode return.
    pub return_mean: f64,
    /// Standard deviation of episode returns (population).
    pub return_std: f64,
    /// Smallest episode return.
    pub return_min: f64,
    /// Largest episode return.
    pub return_max: f64,
    /// Episodes that ended by termination.
    pub terminations: usize,
    /// Episodes that ended by truncation.
    pub truncations: usize,
    /// Mean episode length.
    pub mean_episode_length: f64,
    /// Whether MuJoCo states (qpos, qvel) are stored.
    pub has_states: bool,
    /// Episode ends the file did not mark (see `DatasetMeta`).
    pub unmarked_episode_ends: usize,
    /// Episodes dropped for NaN or infinite values.
    pub dropped_nonfinite_episodes: usize,
    /// Steps dropped for want of a next observation.
    pub dropped_last_steps: usize,
    /// Mean normalised score of the episodes, with the task's reference scores (when known).
    pub normalized_return_mean: Option<f64>,
    /// Mean normalised score with the dataset's own reference scores (Minari metadata).
    pub dataset_normalized_return_mean: Option<f64>,
}

impl DatasetInfo {
    /// The summary of `ds`.
    pub fn of(ds: &Dataset) -> Self {
        let returns: Vec<f64> = ds.episodes().map(|e| e.episode_return()).collect();
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
        let terminations = ds.episodes().filter(|e| e.terminated()).count();
        let truncations = ds
            .episodes()
            .filter(|e| e.truncations.last().copied().unwrap_or(false))
            .count();
        let task_scores = ds
            .meta
            .task
            .as_deref()
            .and_then(|t| crate::task::spec(t).ok())
            .map(|s| s.reference_scores);
        let m = &ds.meta;
        Self {
            sources: m.sources.clone(),
            task: m.task.clone(),
            env_id: m.env_id.clone(),
            quality: m.quality.clone(),
            dataset_id: m.dataset_id.clone(),
            episodes: ds.num_episodes(),
            transitions: ds.num_transitions(),
            obs_dim: ds.obs_dim(),
            act_dim: ds.act_dim(),
            return_mean: mean,
            return_std: std,
            return_min: returns.iter().copied().fold(f64::INFINITY, f64::min),
            return_max: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            terminations,
            truncations,
            mean_episode_length: ds.num_transitions() as f64 / n,
            has_states: ds.state_dims().is_some(),
            unmarked_episode_ends: m.unmarked_episode_ends,
            dropped_nonfinite_episodes: m.dropped_nonfinite_episodes,
            dropped_last_steps: m.dropped_last_steps,
            normalized_return_mean: task_scores.map(|s| s.normalize(mean)),
            dataset_normalized_return_mean: m.reference_scores.as_ref().map(|s| s.normalize(mean)),
        }
    }
}
