//! Simulated tasks: gymnasium's v5 locomotion robots and DeepMind Control's humanoid and
//! quadruped, step for step, on MuJoCo 3.17 through `mujoco-rs`.
//!
//! [`Task`] is the seam the rest of the library uses; [`make`] builds one by name. What the
//! planner needs without a simulator (dimensions, the termination rule as a pure function of an
//! observation, reward overrides, reference scores) lives in the plain [`TaskSpec`].

mod assets;
mod dm_control;
mod locomotion;
mod mujoco_task;
mod physics;
pub mod replay;
pub mod scene;
mod spec;
pub mod tolerance;
mod vector;

pub use mujoco_task::MujocoTask;
pub use scene::{GeomPoses, Scene};
pub use spec::{
    ReferenceScores, RewardOverride, TASK_NAMES, TaskFamily, TaskSpec, TerminationRule, spec,
};
pub use vector::VecTask;

/// What one step of a task returns.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Step {
    /// The observation after the step.
    pub obs: Vec<f64>,
    /// The reward of the step.
    pub reward: f64,
    /// The episode ended for a reason inside the MDP (the robot fell): do not bootstrap.
    pub terminated: bool,
    /// The episode was cut by the time limit: bootstrap from `obs`.
    pub truncated: bool,
}

/// Errors of the task layer.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    /// The task name is not one of [`TASK_NAMES`].
    #[error("unknown task '{name}'; valid tasks: {}", TASK_NAMES.join(", "))]
    UnknownTask {
        /// The name asked for.
        name: String,
    },
    /// The action has the wrong number of components.
    #[error("task {task}: action has {got} components, expected {expected}")]
    ActionLength {
        /// The task.
        task: String,
        /// Components given.
        got: usize,
        /// Components the task takes.
        expected: usize,
    },
    /// The action holds NaN or an infinity.
    #[error("task {task}: action component {index} is {value}, expected a finite number")]
    NonFiniteAction {
        /// The task.
        task: String,
        /// Which component.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A state of the wrong size or with non-finite values.
    #[error("task {task}: {what}")]
    BadState {
        /// The task.
        task: String,
        /// What is wrong.
        what: String,
    },
    /// `step` was called after the episode ended, before `reset` or `set_state`.
    #[error("task {task}: step after the episode ended; call reset or set_state first")]
    EpisodeOver {
        /// The task.
        task: String,
    },
    /// The model could not be built.
    #[error("MuJoCo model: {0}")]
    Model(String),
}

/// A simulated task with gymnasium's episode semantics (terminated and truncated kept apart).
///
/// Out-of-bounds actions are passed to the simulator as gymnasium and dm_control do: MuJoCo
/// clamps the controls to the actuators' ranges, and control costs are computed on the action
/// as given. NaN or infinite actions and actions of the wrong length are rejected.
pub trait Task: Send {
    /// Dimensions, bounds, limits, termination rule and reference scores.
    fn spec(&self) -> &TaskSpec;

    /// Starts an episode from the task's own start distribution, drawn with `seed`.
    fn reset(&mut self, seed: u64) -> Result<Vec<f64>, TaskError>;

    /// Starts an episode from the given MuJoCo state (`qpos`, `qvel`); returns its observation.
    fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<Vec<f64>, TaskError>;

    /// Applies one action for one control step.
    fn step(&mut self, action: &[f64]) -> Result<Step, TaskError>;

    /// The current MuJoCo state (qpos, qvel).
    fn state(&self) -> (Vec<f64>, Vec<f64>);

    /// Control steps since the episode started.
    fn elapsed_steps(&self) -> usize;

    /// The robot's drawable geoms; None for a task with nothing to draw.
    fn scene(&self) -> Option<Scene> {
        None
    }

    /// The world poses of [`Task::scene`]'s geoms at the current state, in its order.
    fn geom_poses(&mut self) -> Option<GeomPoses> {
        None
    }
}

/// Builds the task called `name` (one of [`TASK_NAMES`]).
pub fn make(name: &str) -> Result<MujocoTask, TaskError> {
    MujocoTask::new(name)
}
