//! The seam between the planner and a dynamics model: batched steps over model states
//! (latent vectors, or observations for an observation-space model), in [`Rows`].

use crate::nn::{Rows, ShapeError};

/// A batched dynamics model over model states. Row `i` of a batch is stepped by ensemble head
/// `i % heads()`. Rows of another width than the model's are a [`ShapeError`].
pub trait DynamicsModel: Sync {
    /// Size of a model state.
    fn state_dim(&self) -> usize;
    /// Size of an action.
    fn act_dim(&self) -> usize;
    /// Size of a decoded observation.
    fn obs_dim(&self) -> usize;
    /// Ensemble heads (1 for a single model).
    fn heads(&self) -> usize;
    /// The model states of a batch of observations.
    fn encode_rows(&self, obs: &Rows) -> Result<Rows, ShapeError>;
    /// The model state of one observation.
    fn encode(&self, obs: &[f32]) -> Result<Vec<f32>, ShapeError> {
        Ok(self.encode_rows(&Rows::one(obs.to_vec()))?.into_vec())
    }
    /// Observations of model states (identity for an observation-space model).
    fn decode(&self, states: &Rows) -> Result<Rows, ShapeError>;
    /// One step of a batch: next states, rewards, and the ensemble disagreement of each row's
    /// prediction (0 when there is one head). With K heads, row `i`'s next state is head
    /// `i mod K`'s (rollout `i` follows one head, as MBOP's do).
    fn step(&self, states: &Rows, actions: &Rows) -> Result<ModelStep, ShapeError>;
}

/// What [`DynamicsModel::step`] returns: one reward and one disagreement per next state, as
/// its constructor checks.
#[derive(Debug, Clone, Default)]
pub struct ModelStep {
    next_states: Rows,
    rewards: Vec<f32>,
    disagreement: Vec<f32>,
}

impl ModelStep {
    /// A step of `next_states.rows()` rows; a [`ShapeError`] unless there is one reward and
    /// one disagreement value a row.
    pub fn new(
        next_states: Rows,
        rewards: Vec<f32>,
        disagreement: Vec<f32>,
    ) -> Result<Self, ShapeError> {
        let n = next_states.rows();
        ShapeError::check("model rewards", &rewards, n, 1)?;
        ShapeError::check("model disagreement", &disagreement, n, 1)?;
        Ok(Self {
            next_states,
            rewards,
            disagreement,
        })
    }

    /// The next model states.
    pub fn next_states(&self) -> &Rows {
        &self.next_states
    }

    /// The next model states, owned.
    pub fn into_next_states(self) -> Rows {
        self.next_states
    }

    /// One reward a row, in the dataset's units.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    /// One disagreement value a row (for MOPP's pruning).
    pub fn disagreement(&self) -> &[f32] {
        &self.disagreement
    }
}
