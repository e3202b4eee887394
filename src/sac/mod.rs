//! Soft Actor-Critic (Haarnoja et al. 2018, with the automatic entropy temperature), on the
//! burn layer: twin critics with Polyak-averaged targets, a tanh-squashed Gaussian actor,
//! uniform random actions for the first steps. Used to make D4RL-style datasets and the
//! extrinsic policies of L-MBOP-E. Defaults follow Stable-Baselines3's SAC.

mod backprop;
mod config;
mod learner;
mod networks;
mod replay;
mod train;

pub use config::SacConfig;
pub use learner::{Batch, SacLearner, UpdateStats};
pub use networks::{ActorNet, Critics, Temperature};
pub use replay::ReplayBuffer;
pub use train::{
    CheckpointInfo, EvalRecord, SacRun, SacRunError, TrainEvent, checkpoint_info,
    mark_carried_over, read_evals, train_sac, train_sac_repeating, write_evals,
};
