//! Learned models trained on offline datasets with the burn layer. So far: the latent model
//! (encoder on the unit hypersphere, decoder, K-head latent dynamics with reward). BC
//! policies, FQE critics and MBOP's observation-space ensemble follow (issue 4).

pub mod latent;
