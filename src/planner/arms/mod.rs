//! The planner's arms: policies that propose actions inside rollouts and value the rollouts'
//! last states. The seam ([`ArmPolicy`], [`ArmRows`]) and its implementations, on
//! [`crate::nn::DenseMlp`] (GEMM) weights exported from trained burn modules: the Gaussian BC
//! arm with max-Q proposals ([`bc`]) and extrinsic policies ([`extrinsic`]).

pub mod bc;
pub mod extrinsic;

pub use bc::GaussianArm;
pub use extrinsic::{DeterministicArm, SacArm};

use rand_pcg::Pcg64Mcg;

use crate::nn::{Rows, ShapeError};

/// The rows an arm acts on: model states, their observations (the real one at h = 0, decoded
/// ones inside rollouts; absent when no arm reads them) and each row's previous action, one
/// row of each per rollout, as [`ArmRows::new`] checks.
#[derive(Debug, Clone, Copy)]
pub struct ArmRows<'a> {
    states: &'a Rows,
    obs: Option<&'a Rows>,
    obs_dim: usize,
    prev_actions: &'a Rows,
}

impl<'a> ArmRows<'a> {
    /// Checks that the batches have the same number of rows.
    pub fn new(
        states: &'a Rows,
        obs: Option<&'a Rows>,
        prev_actions: &'a Rows,
    ) -> Result<Self, ShapeError> {
        let n = states.rows();
        if let Some(o) = obs {
            o.expect_shape("arm input: observations", n, o.cols())?;
        }
        prev_actions.expect_shape("arm input: previous actions", n, prev_actions.cols())?;
        Ok(Self {
            states,
            obs,
            obs_dim: obs.map_or(0, Rows::cols),
            prev_actions,
        })
    }

    /// Rows.
    pub fn n(&self) -> usize {
        self.states.rows()
    }

    /// The model states.
    pub fn states(&self) -> &'a Rows {
        self.states
    }

    /// The observations; an error when the planner was not asked to provide them (an arm
    /// that reads them must say so in [`ArmPolicy::reads_observations`]).
    pub fn obs(&self) -> Result<&'a Rows, ShapeError> {
        self.obs.ok_or_else(|| ShapeError {
            what: "arm input: observations (not provided)".into(),
            got: 0,
            rows: self.n(),
            cols: self.obs_dim,
        })
    }

    /// Each row's previous action.
    pub fn prev_actions(&self) -> &'a Rows {
        self.prev_actions
    }
}

/// A policy that proposes actions inside rollouts, with the terminal value of its arm.
pub trait ArmPolicy: Sync {
    /// Whether the arm reads observations (then the planner decodes every rollout step).
    fn reads_observations(&self) -> bool {
        true
    }
    /// One action a row.
    fn propose(&self, rows: ArmRows<'_>, rng: &mut Pcg64Mcg) -> Result<Rows, ShapeError>;
    /// Terminal values `V(x_H)` of the rows, one a row (0 where the arm has no value
    /// function); the previous action is the rollout's last one.
    fn value(&self, rows: ArmRows<'_>, rng: &mut Pcg64Mcg) -> Result<Vec<f32>, ShapeError>;
}
