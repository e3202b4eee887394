//! Replaying a fixed action sequence from a given MuJoCo state: the format of
//! `lmbope task replay` and of the parity fixtures recorded from gymnasium and dm_control.

use serde::{Deserialize, Serialize};

use super::{Step, Task, TaskError};

/// A start state and the actions to apply from it.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayInput {
    /// MuJoCo `qpos` to start from.
    pub qpos: Vec<f64>,
    /// MuJoCo `qvel` to start from.
    pub qvel: Vec<f64>,
    /// One action per step.
    pub actions: Vec<Vec<f64>>,
}

/// What a replay produced.
#[derive(Debug, Clone)]
pub struct Replay {
    /// The observation of the start state.
    pub initial_obs: Vec<f64>,
    /// One record per applied action.
    pub steps: Vec<Step>,
    /// Actions left unapplied because the episode ended (terminated or truncated) before them.
    pub unapplied: usize,
}

/// Sets the start state, then applies the actions until they run out or the episode ends.
pub fn replay(task: &mut dyn Task, input: &ReplayInput) -> Result<Replay, TaskError> {
    let initial_obs = task.set_state(&input.qpos, &input.qvel)?;
    let mut steps = Vec::with_capacity(input.actions.len());
    for action in &input.actions {
        let step = task.step(action)?;
        let over = step.terminated || step.truncated;
        steps.push(step);
        if over {
            break;
        }
    }
    let unapplied = input.actions.len() - steps.len();
    Ok(Replay {
        initial_obs,
        steps,
        unapplied,
    })
}
