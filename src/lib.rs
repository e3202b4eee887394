//! lmbope: latent-model based offline planning with extrinsic-policy-guided exploration
//! (L-MBOP-E) and its baselines, on MuJoCo tasks equal to gymnasium's and DeepMind Control's.
//!
//! The layers, in data-flow order (ARCHITECTURE.md says which may use which):
//! [`task`] (simulated tasks) -> datasets -> models -> [`policy`] / planner -> [`eval`] ->
//! experiment runner; the recorder lives outside the core library, in `viz/`.

pub mod algo;
pub mod atomic_file;
pub mod dataset;
pub mod diff;
pub mod eval;
pub mod experiment;
pub mod generate;
pub mod model;
pub mod nn;
pub mod output_lock;
pub mod planner;
pub mod policy;
pub mod sac;
pub mod task;
pub mod validation;
