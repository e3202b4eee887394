//! Learned models trained on offline datasets with the burn layer: the latent model (encoder
//! on the unit hypersphere, decoder, K-head latent dynamics with reward), MBOP's
//! observation-space ensemble, supervised fits (BC policies, MBOP's truncated-return value) and
//! FQE critics; the [`DynamicsModel`] seam the planner steps, and the inference-side models
//! behind it ([`inference`]).

pub mod dynamics;
pub mod early_stop;
pub mod ensemble;
pub mod fit;
pub mod fqe;
pub mod inference;
pub mod latent;
pub mod throughput;

pub use dynamics::{DynamicsModel, ModelStep};
