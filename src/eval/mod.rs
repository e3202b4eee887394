//! Evaluation: running policies (and, later, planners) in a task and scoring the episodes.

use serde::{Deserialize, Serialize};

use crate::policy::Policy;
use crate::task::{Task, TaskError};

/// The outcome of one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// The episode's seed (start state and policy noise).
    pub seed: u64,
    /// Sum of rewards.
    pub episode_return: f64,
    /// Normalised score of the return (see [`crate::task::ReferenceScores`]).
    pub normalized_score: f64,
    /// Steps taken.
    pub steps: usize,
    /// Whether the episode ended by termination (not by the time limit).
    pub terminated: bool,
}

/// Runs one episode of `policy` in `task` from `task.reset(seed)`, for at most `max_steps`
/// steps (the task's own time limit applies as well).
pub fn run_episode(
    task: &mut dyn Task,
    policy: &mut dyn Policy,
    seed: u64,
    max_steps: usize,
) -> Result<EpisodeResult, TaskError> {
    let mut obs = task.reset(seed)?;
    policy.reset(seed);
    let mut episode_return = 0.0;
    let mut steps = 0;
    let mut terminated = false;
    while steps < max_steps {
        let action = policy.act(&obs);
        let step = task.step(&action)?;
        episode_return += step.reward;
        steps += 1;
        terminated = step.terminated;
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    Ok(EpisodeResult {
        seed,
        episode_return,
        normalized_score: task.spec().normalized_score(episode_return),
        steps,
        terminated,
    })
}
