//! [`MujocoTask`]: a [`Task`] over one MuJoCo model, with the time limit, action checks and
//! reward override common to every task.

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

use super::dm_control::{DmControl, Humanoid, Quadruped};
use super::locomotion::{Locomotion, Robot};
use super::physics::Physics;
use super::spec::{d4rl_scores, dmc_scores};
use super::{
    GeomPoses, RewardOverride, Scene, Step, Task, TaskError, TaskFamily, TaskSpec, TerminationRule,
    assets,
};

/// Which simulation rules a task follows.
#[derive(Debug, Clone)]
enum Rules {
    Locomotion(Locomotion),
    DmControl(DmControl),
}

/// One of the built-in tasks (see [`super::TASK_NAMES`]).
pub struct MujocoTask {
    spec: TaskSpec,
    rules: Rules,
    physics: Physics,
    /// The model's drawable geoms, read once.
    scene: Scene,
    steps: usize,
    over: bool,
    obs: Vec<f64>,
}

impl MujocoTask {
    /// Builds the task called `name`.
    pub fn new(name: &str) -> Result<Self, TaskError> {
        let (rules, physics, reference, reward_override) = match name {
            "hopper" | "hopper-jump" | "halfcheetah" | "walker2d" => {
                let robot = match name {
                    "halfcheetah" => Robot::HalfCheetah,
                    "walker2d" => Robot::Walker2d,
                    _ => Robot::Hopper,
                };
                let rules = Locomotion::new(robot);
                let physics = Physics::new(assets::compile(rules.model_file(), None)?)?;
                let reference = match robot {
                    Robot::Hopper => "Hopper-v5",
                    Robot::HalfCheetah => "HalfCheetah-v5",
                    Robot::Walker2d => "Walker2d-v5",
                };
                let over = (name == "hopper-jump").then_some(RewardOverride::HopperJump);
                (
                    Rules::Locomotion(rules),
                    physics,
                    reference.to_string(),
                    over,
                )
            }
            "humanoid-walk" | "humanoid-run" => {
                let physics = Physics::new(assets::compile(Humanoid::MODEL_FILE, None)?)?;
                let speed = if name == "humanoid-walk" { 1.0 } else { 10.0 };
                let rules = DmControl::Humanoid(Humanoid::new(&physics, speed)?);
                (
                    Rules::DmControl(rules),
                    physics,
                    format!("dm_control {name}"),
                    None,
                )
            }
            "quadruped-walk" | "quadruped-run" => {
                let speed = if name == "quadruped-walk" { 0.5 } else { 5.0 };
                let xml = assets::quadruped_xml(Quadruped::TIME_LIMIT_SECS * speed)?;
                let physics = Physics::new(assets::compile(Quadruped::MODEL_FILE, Some(&xml))?)?;
                let rules = DmControl::Quadruped(Quadruped::new(&physics, speed)?);
                (
                    Rules::DmControl(rules),
                    physics,
                    format!("dm_control {name}"),
                    None,
                )
            }
            _ => {
                return Err(TaskError::UnknownTask {
                    name: name.to_string(),
                });
            }
        };
        let model = physics.model();
        let nu = physics.nu();
        let ranges = model.actuator_ctrlrange();
        let (action_low, action_high) = (0..nu).map(|i| (ranges[i][0], ranges[i][1])).unzip();
        let (family, substeps, termination, obs_dim, scores) = match &rules {
            Rules::Locomotion(l) => (
                TaskFamily::Gymnasium,
                l.frame_skip(),
                l.termination(),
                l.obs_dim(&physics),
                d4rl_scores(if name == "hopper-jump" {
                    "hopper"
                } else {
                    name
                }),
            ),
            Rules::DmControl(d) => {
                let control_dt = match d {
                    DmControl::Humanoid(_) => Humanoid::CONTROL_TIMESTEP,
                    DmControl::Quadruped(_) => Quadruped::CONTROL_TIMESTEP,
                };
                // dm_control's `compute_n_steps`.
                let n = (control_dt / physics.timestep()).round() as usize;
                (
                    TaskFamily::DmControl,
                    n,
                    TerminationRule::Never,
                    d.obs_dim(&physics),
                    dmc_scores(name),
                )
            }
        };
        let spec = TaskSpec {
            name: name.to_string(),
            family,
            reference,
            obs_dim,
            act_dim: nu,
            action_low,
            action_high,
            nq: physics.nq(),
            nv: physics.nv(),
            max_episode_steps: 1000,
            control_dt_secs: physics.timestep() * substeps as f64,
            substeps,
            termination,
            reward_override,
            reference_scores: scores,
        };
        let mut task = Self {
            spec,
            rules,
            scene: physics.scene(),
            physics,
            steps: 0,
            over: true,
            obs: Vec::new(),
        };
        task.refresh_obs();
        Ok(task)
    }

    /// An independent copy of this task (same model, fresh state), cheaper than [`Self::new`].
    pub fn try_clone(&self) -> Result<Self, TaskError> {
        let mut task = Self {
            spec: self.spec.clone(),
            rules: self.rules.clone(),
            physics: self.physics.try_clone()?,
            scene: self.scene.clone(),
            steps: 0,
            over: true,
            obs: Vec::new(),
        };
        task.refresh_obs();
        Ok(task)
    }

    /// The current observation.
    pub fn observation(&self) -> &[f64] {
        &self.obs
    }

    fn refresh_obs(&mut self) {
        let mut obs = std::mem::take(&mut self.obs);
        match &self.rules {
            Rules::Locomotion(l) => l.observe(&self.physics, &mut obs),
            Rules::DmControl(d) => d.observe(&self.physics, &mut obs),
        }
        self.obs = obs;
    }

    fn bad_state(&self, what: String) -> TaskError {
        TaskError::BadState {
            task: self.spec.name.clone(),
            what,
        }
    }

    fn start_episode(&mut self) -> Vec<f64> {
        self.steps = 0;
        self.over = false;
        self.refresh_obs();
        self.obs.clone()
    }
}

impl Task for MujocoTask {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f64>, TaskError> {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        match &self.rules {
            Rules::Locomotion(l) => l.reset(&mut self.physics, &mut rng),
            Rules::DmControl(d) => d.reset(&mut self.physics, &mut rng)?,
        }
        Ok(self.start_episode())
    }

    fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<Vec<f64>, TaskError> {
        if qpos.len() != self.spec.nq || qvel.len() != self.spec.nv {
            return Err(self.bad_state(format!(
                "state has {} qpos and {} qvel values, expected {} and {}",
                qpos.len(),
                qvel.len(),
                self.spec.nq,
                self.spec.nv
            )));
        }
        if let Some(i) = qpos.iter().chain(qvel).position(|v| !v.is_finite()) {
            return Err(self.bad_state(format!("state value {i} (qpos then qvel) is not finite")));
        }
        // A fresh episode from this state: data reset first, so that controls, time and the
        // solver's warm start do not leak from an earlier episode.
        self.physics.reset_data();
        match &self.rules {
            Rules::Locomotion(l) => l.set_state(&mut self.physics, qpos, qvel),
            Rules::DmControl(d) => d.set_state(&mut self.physics, qpos, qvel),
        }
        Ok(self.start_episode())
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, TaskError> {
        let task = &self.spec.name;
        if self.over {
            return Err(TaskError::EpisodeOver { task: task.clone() });
        }
        if action.len() != self.spec.act_dim {
            return Err(TaskError::ActionLength {
                task: task.clone(),
                got: action.len(),
                expected: self.spec.act_dim,
            });
        }
        if let Some(index) = action.iter().position(|a| !a.is_finite()) {
            return Err(TaskError::NonFiniteAction {
                task: task.clone(),
                index,
                value: action[index],
            });
        }
        let (reward, terminated) = match &self.rules {
            Rules::Locomotion(l) => l.step(&mut self.physics, action)?,
            Rules::DmControl(d) => {
                self.physics.set_ctrl(action);
                self.physics.step_legacy(self.spec.substeps);
                (d.reward(&self.physics), false)
            }
        };
        self.steps += 1;
        self.refresh_obs();
        let reward = match self.spec.reward_override {
            Some(o) => o.apply(reward, &self.obs),
            None => reward,
        };
        // gymnasium's TimeLimit sets `truncated` at the limit whether or not the step terminated.
        let truncated = self.steps >= self.spec.max_episode_steps;
        self.over = terminated || truncated;
        Ok(Step {
            obs: self.obs.clone(),
            reward,
            terminated,
            truncated,
        })
    }

    fn state(&self) -> (Vec<f64>, Vec<f64>) {
        (self.physics.qpos().to_vec(), self.physics.qvel().to_vec())
    }

    fn elapsed_steps(&self) -> usize {
        self.steps
    }

    fn scene(&self) -> Option<Scene> {
        Some(self.scene.clone())
    }

    fn geom_poses(&mut self) -> Option<GeomPoses> {
        Some(self.physics.geom_poses(&self.scene.ids))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::{TASK_NAMES, VecTask};

    #[test]
    fn reset_is_deterministic_per_seed() {
        for name in TASK_NAMES {
            let mut a = MujocoTask::new(name).expect("task");
            let mut b = a.try_clone().expect("clone");
            assert_eq!(
                a.reset(7).expect("reset"),
                b.reset(7).expect("reset"),
                "{name}"
            );
            assert_ne!(
                a.reset(7).expect("reset"),
                a.reset(8).expect("reset"),
                "{name}"
            );
        }
    }

    #[test]
    fn locomotion_reset_noise_has_gymnasiums_scale() {
        let mut t = MujocoTask::new("hopper").expect("task");
        let qpos0 = t.physics.model().qpos0().to_vec();
        for seed in 0..50 {
            t.reset(seed).expect("reset");
            let (q, v) = t.state();
            assert!(q.iter().zip(&qpos0).all(|(a, b)| (a - b).abs() <= 5e-3));
            assert!(v.iter().all(|x| x.abs() <= 5e-3));
        }
        let mut c = MujocoTask::new("halfcheetah").expect("task");
        let mut spread = 0.0;
        for seed in 0..200 {
            c.reset(seed).expect("reset");
            spread += c.state().1.iter().map(|x| x * x).sum::<f64>();
        }
        // qvel ~ 0.1 N(0, 1) in 9 dimensions: mean squared norm 0.09.
        let mean = spread / 200.0;
        assert!((0.06..0.12).contains(&mean), "{mean}");
    }

    #[test]
    fn dm_control_resets_start_without_contacts() {
        for name in ["humanoid-run", "quadruped-run"] {
            let mut t = MujocoTask::new(name).expect("task");
            for seed in 0..5 {
                t.reset(seed).expect("reset");
                assert_eq!(t.physics.ncon(), 0, "{name} seed {seed}");
                let (q, _) = t.state();
                let quat = &q[3..7];
                let norm: f64 = quat.iter().map(|x| x * x).sum::<f64>().sqrt();
                assert!(
                    (norm - 1.0).abs() < 1e-9,
                    "{name}: root orientation is a unit quaternion"
                );
            }
        }
    }

    #[test]
    fn vectorised_copies_match_serial_stepping() {
        let mut vec = VecTask::new("walker2d", 3, 2).expect("vec");
        let mut serial = MujocoTask::new("walker2d").expect("task");
        let seeds = [1, 2, 3];
        let obs = vec.reset(&seeds).expect("reset");
        let actions: Vec<Vec<f64>> = (0..3).map(|i| vec![0.1 * i as f64; 6]).collect();
        let stepped = vec.step(&actions);
        for i in 0..3 {
            assert_eq!(obs[i], serial.reset(seeds[i]).expect("reset"));
            let s = serial.step(&actions[i]).expect("step");
            assert_eq!(stepped[i].as_ref().expect("step").obs, s.obs);
        }
    }
}

#[cfg(test)]
mod reference_score_tests {
    use crate::eval::run_episode;
    use crate::policy::UniformRandom;
    use crate::task::{Task, make};

    /// The DMC score-0 references are the uniform-random mean over seeds 0..99; seeds 0..7 must
    /// agree with them within four standard errors (measured spreads: humanoid 0.6, quadruped
    /// 190).
    #[test]
    fn dmc_random_references_agree_with_a_fresh_measurement() {
        for (name, std) in [("humanoid-run", 0.52), ("quadruped-walk", 191.0)] {
            let mut task = make(name).expect("task");
            let spec = task.spec().clone();
            let n = 8;
            let mean = (0..n)
                .map(|seed| {
                    let mut p =
                        UniformRandom::new(spec.action_low.clone(), spec.action_high.clone(), seed);
                    run_episode(&mut task, &mut p, seed, 1000)
                        .expect("episode")
                        .episode_return
                })
                .sum::<f64>()
                / n as f64;
            let reference = spec.reference_scores.min;
            assert!(
                (mean - reference).abs() < 4.0 * std / (n as f64).sqrt(),
                "{name}: {mean} vs {reference}"
            );
        }
    }
}
