//! gymnasium 1.x `Hopper-v5`, `HalfCheetah-v5` and `Walker2d-v5` (gymnasium/envs/mujoco/*_v5.py),
//! with their default arguments: the same model files, frame skip, observation layout
//! (`qpos[1:]` then `qvel`, clipped to +-10 for hopper and walker), reward terms, health rules
//! and reset noise. The time limit (1000 steps) is applied by [`super::MujocoTask`].

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use super::physics::Physics;
use super::{TaskError, TerminationRule};

/// Which of the three locomotion robots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Robot {
    Hopper,
    HalfCheetah,
    Walker2d,
}

/// The v5 constructor defaults of each robot.
#[derive(Debug, Clone)]
pub(crate) struct Locomotion {
    robot: Robot,
    frame_skip: usize,
    ctrl_cost_weight: f64,
    reset_noise_scale: f64,
    /// The velocity part of the observation is clipped to +-this (hopper, walker).
    obs_velocity_clip: Option<f64>,
}

impl Locomotion {
    pub(crate) fn new(robot: Robot) -> Self {
        match robot {
            Robot::Hopper => Self {
                robot,
                frame_skip: 4,
                ctrl_cost_weight: 1e-3,
                reset_noise_scale: 5e-3,
                obs_velocity_clip: Some(10.0),
            },
            Robot::Walker2d => Self {
                robot,
                frame_skip: 4,
                ctrl_cost_weight: 1e-3,
                reset_noise_scale: 5e-3,
                obs_velocity_clip: Some(10.0),
            },
            Robot::HalfCheetah => Self {
                robot,
                frame_skip: 5,
                ctrl_cost_weight: 0.1,
                reset_noise_scale: 0.1,
                obs_velocity_clip: None,
            },
        }
    }

    pub(crate) fn model_file(&self) -> &'static str {
        match self.robot {
            Robot::Hopper => "gymnasium/hopper.xml",
            Robot::HalfCheetah => "gymnasium/half_cheetah.xml",
            Robot::Walker2d => "gymnasium/walker2d_v5.xml",
        }
    }

    pub(crate) fn frame_skip(&self) -> usize {
        self.frame_skip
    }

    /// The health rule, as the spec's pure function of an observation.
    pub(crate) fn termination(&self) -> TerminationRule {
        match self.robot {
            Robot::Hopper => TerminationRule::Hopper,
            Robot::Walker2d => TerminationRule::Walker2d,
            Robot::HalfCheetah => TerminationRule::Never,
        }
    }

    pub(crate) fn obs_dim(&self, physics: &Physics) -> usize {
        physics.nq() - 1 + physics.nv()
    }

    /// `_get_obs`.
    pub(crate) fn observe(&self, physics: &Physics, out: &mut Vec<f64>) {
        out.clear();
        out.extend_from_slice(&physics.qpos()[1..]);
        match self.obs_velocity_clip {
            Some(c) => out.extend(physics.qvel().iter().map(|v| v.clamp(-c, c))),
            None => out.extend_from_slice(physics.qvel()),
        }
    }

    /// `reset_model` after `mj_resetData`: uniform noise on qpos, and uniform (hopper, walker)
    /// or Gaussian (half-cheetah) noise on qvel, around the model's default pose at rest.
    pub(crate) fn reset(&self, physics: &mut Physics, rng: &mut Pcg64Mcg) {
        let s = self.reset_noise_scale;
        physics.reset_data();
        let qpos0: Vec<f64> = physics.model().qpos0().to_vec();
        for (q, q0) in physics.qpos_mut().iter_mut().zip(&qpos0) {
            *q = q0 + rng.random_range(-s..s);
        }
        let gaussian = self.robot == Robot::HalfCheetah;
        for v in physics.qvel_mut() {
            *v = if gaussian {
                let n: f64 = StandardNormal.sample(rng);
                s * n
            } else {
                rng.random_range(-s..s)
            };
        }
        physics.forward();
    }

    /// `set_state`: writes qpos and qvel, then `mj_forward`.
    pub(crate) fn set_state(&self, physics: &mut Physics, qpos: &[f64], qvel: &[f64]) {
        physics.qpos_mut().copy_from_slice(qpos);
        physics.qvel_mut().copy_from_slice(qvel);
        physics.forward();
    }

    /// `step`: returns (reward, terminated).
    pub(crate) fn step(
        &self,
        physics: &mut Physics,
        action: &[f64],
    ) -> Result<(f64, bool), TaskError> {
        let x_before = physics.qpos()[0];
        physics.set_ctrl(action);
        physics.step(self.frame_skip);
        let x_after = physics.qpos()[0];
        let dt = physics.timestep() * self.frame_skip as f64;
        let x_velocity = (x_after - x_before) / dt;
        let ctrl_cost = self.ctrl_cost_weight * action.iter().map(|a| a * a).sum::<f64>();
        let forward_reward = x_velocity;
        Ok(match self.robot {
            Robot::HalfCheetah => (forward_reward - ctrl_cost, false),
            Robot::Hopper | Robot::Walker2d => {
                let healthy = self.is_healthy(physics);
                let healthy_reward = if healthy { 1.0 } else { 0.0 };
                ((forward_reward + healthy_reward) - ctrl_cost, !healthy)
            }
        })
    }

    /// `is_healthy` on the full state (the observation clips velocities, the env does not).
    fn is_healthy(&self, physics: &Physics) -> bool {
        let qpos = physics.qpos();
        let (z, angle) = (qpos[1], qpos[2]);
        match self.robot {
            Robot::Hopper => {
                let state_ok = qpos[2..]
                    .iter()
                    .chain(physics.qvel())
                    .all(|&s| -100.0 < s && s < 100.0);
                state_ok && 0.7 < z && z < f64::INFINITY && -0.2 < angle && angle < 0.2
            }
            Robot::Walker2d => 0.8 < z && z < 2.0 && -1.0 < angle && angle < 1.0,
            Robot::HalfCheetah => true,
        }
    }
}
