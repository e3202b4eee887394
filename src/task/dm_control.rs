//! DeepMind Control suite `humanoid-{walk,run}` and `quadruped-{walk,run}` (dm_control 1.0.50,
//! suite/humanoid.py and suite/quadruped.py): the same models (quadruped edited at load time as
//! dm_control does), rewards built from dm_control's tolerance functions, observations flattened
//! in dm_control's key order, the control timestep as physics sub-steps, and dm_control's
//! legacy physics step. Episodes last 1000 control steps and never terminate early.

use mujoco_rs::mujoco_c::{mjtJoint, mjtSensor};
use mujoco_rs::prelude::MjtObjBase;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use super::TaskError;
use super::physics::Physics;
use super::tolerance::{DEFAULT_VALUE_AT_MARGIN, Sigmoid, tolerance};

/// dm_control's humanoid domain with a target speed (walk: 1, run: 10).
#[derive(Debug, Clone)]
pub(crate) struct Humanoid {
    move_speed: f64,
    head: usize,
    torso: usize,
    /// left_hand, left_foot, right_hand, right_foot, the order of `extremities()`.
    limbs: [usize; 4],
    com_velocity_sensor: usize,
}

/// `_STAND_HEIGHT` of suite/humanoid.py.
const STAND_HEIGHT: f64 = 1.4;

fn rotate_into(frame: &[f64; 9], v: [f64; 3]) -> [f64; 3] {
    // numpy's `v.dot(R)` with R row-major: component j is sum_i v_i R[i][j].
    let mut out = [0.0; 3];
    for (j, o) in out.iter_mut().enumerate() {
        *o = v[0] * frame[j] + v[1] * frame[3 + j] + v[2] * frame[6 + j];
    }
    out
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

impl Humanoid {
    pub(crate) const MODEL_FILE: &'static str = "dm_control/humanoid.xml";
    /// `_CONTROL_TIMESTEP` / physics timestep (0.025 / 0.005).
    pub(crate) const CONTROL_TIMESTEP: f64 = 0.025;

    pub(crate) fn new(physics: &Physics, move_speed: f64) -> Result<Self, TaskError> {
        let body = |n: &str| physics.id(MjtObjBase::mjOBJ_BODY, n);
        Ok(Self {
            move_speed,
            head: body("head")?,
            torso: body("torso")?,
            limbs: [
                body("left_hand")?,
                body("left_foot")?,
                body("right_hand")?,
                body("right_foot")?,
            ],
            com_velocity_sensor: physics.id(MjtObjBase::mjOBJ_SENSOR, "torso_subtreelinvel")?,
        })
    }

    pub(crate) fn obs_dim(&self, physics: &Physics) -> usize {
        (physics.nq() - 7) + 1 + 12 + 3 + 3 + physics.nv()
    }

    /// `get_observation` with `pure_state=False`, flattened: joint_angles, head_height,
    /// extremities, torso_vertical, com_velocity, velocity.
    pub(crate) fn observe(&self, physics: &Physics, out: &mut Vec<f64>) {
        out.clear();
        out.extend_from_slice(&physics.qpos()[7..]);
        out.push(physics.body_xpos(self.head)[2]);
        let frame = physics.body_xmat(self.torso);
        let torso_pos = physics.body_xpos(self.torso);
        for limb in self.limbs {
            out.extend(rotate_into(&frame, sub(physics.body_xpos(limb), torso_pos)));
        }
        out.extend_from_slice(&frame[6..9]);
        out.extend_from_slice(physics.sensor(self.com_velocity_sensor));
        out.extend_from_slice(physics.qvel());
    }

    /// `get_reward` for a non-zero move speed.
    pub(crate) fn reward(&self, physics: &Physics) -> f64 {
        let head_height = physics.body_xpos(self.head)[2];
        let standing = tolerance(
            head_height,
            (STAND_HEIGHT, f64::INFINITY),
            STAND_HEIGHT / 4.0,
            Sigmoid::Gaussian,
            DEFAULT_VALUE_AT_MARGIN,
        );
        let upright = tolerance(
            physics.body_xmat(self.torso)[8],
            (0.9, f64::INFINITY),
            1.9,
            Sigmoid::Linear,
            0.0,
        );
        let stand_reward = standing * upright;
        let ctrl = physics.ctrl();
        let small_control = ctrl
            .iter()
            .map(|&c| tolerance(c, (0.0, 0.0), 1.0, Sigmoid::Quadratic, 0.0))
            .sum::<f64>()
            / ctrl.len() as f64;
        let small_control = (4.0 + small_control) / 5.0;
        let v = physics.sensor(self.com_velocity_sensor);
        let com_velocity = (v[0] * v[0] + v[1] * v[1]).sqrt();
        let moving = tolerance(
            com_velocity,
            (self.move_speed, f64::INFINITY),
            self.move_speed,
            Sigmoid::Linear,
            0.0,
        );
        let moving = (5.0 * moving + 1.0) / 6.0;
        small_control * stand_reward * moving
    }

    /// `initialize_episode`: joints drawn by `randomize_limited_and_rotational_joints` until the
    /// body does not touch anything.
    pub(crate) fn reset(&self, physics: &mut Physics, rng: &mut Pcg64Mcg) {
        physics.reset_data();
        loop {
            randomize_limited_and_rotational_joints(physics, rng);
            physics.forward_without_actuation();
            if physics.ncon() == 0 {
                break;
            }
        }
        physics.forward_without_actuation();
    }
}

/// dm_control's `randomizers.randomize_limited_and_rotational_joints`: limited hinges and slides
/// uniform in their range, unlimited hinges uniform in [-pi, pi], unlimited balls uniform on
/// the 3-sphere, free joints keep their position and get `rand(4)` normalised as orientation
/// (dm_control's own quirk, kept for the same start distribution).
fn randomize_limited_and_rotational_joints(physics: &mut Physics, rng: &mut Pcg64Mcg) {
    let model = physics.model();
    let njnt = model.ffi().njnt as usize;
    let types: Vec<mjtJoint> = model.jnt_type().to_vec();
    let limited: Vec<bool> = model.jnt_limited().to_vec();
    let ranges: Vec<[f64; 2]> = model.jnt_range().to_vec();
    let adrs: Vec<usize> = model.jnt_qposadr().iter().map(|&a| a as usize).collect();
    for j in 0..njnt {
        let adr = adrs[j];
        let qpos = physics.qpos_mut();
        match (types[j], limited[j]) {
            (mjtJoint::mjJNT_HINGE | mjtJoint::mjJNT_SLIDE, true) => {
                qpos[adr] = uniform(rng, ranges[j][0], ranges[j][1]);
            }
            (mjtJoint::mjJNT_HINGE, false) => {
                qpos[adr] = uniform(rng, -std::f64::consts::PI, std::f64::consts::PI);
            }
            (mjtJoint::mjJNT_BALL, false) => {
                let q = normalized(std::array::from_fn(|_| StandardNormal.sample(rng)));
                qpos[adr..adr + 4].copy_from_slice(&q);
            }
            (mjtJoint::mjJNT_FREE, _) => {
                let q = normalized(std::array::from_fn(|_| rng.random::<f64>()));
                qpos[adr + 3..adr + 7].copy_from_slice(&q);
            }
            // Limited ball joints do not occur in the humanoid; leave them at their default.
            _ => {}
        }
    }
}

fn uniform(rng: &mut Pcg64Mcg, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

fn normalized(q: [f64; 4]) -> [f64; 4] {
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    q.map(|x| x / n)
}

/// dm_control's quadruped `Move` task (walk: 0.5, run: 5) on the edited model.
#[derive(Debug, Clone)]
pub(crate) struct Quadruped {
    desired_speed: f64,
    torso: usize,
    root_qpos: usize,
    velocimeter: usize,
    /// (qpos address, dof address) of every hinge, in joint order.
    hinges: Vec<(usize, usize)>,
    /// Gyro and accelerometer sensors, in sensor order.
    imu: Vec<usize>,
    /// Force and torque sensors, in sensor order.
    force_torque: Vec<usize>,
}

impl Quadruped {
    pub(crate) const MODEL_FILE: &'static str = "dm_control/quadruped.xml";
    /// `_CONTROL_TIMESTEP` of suite/quadruped.py.
    pub(crate) const CONTROL_TIMESTEP: f64 = 0.02;
    /// `_DEFAULT_TIME_LIMIT` of suite/quadruped.py, used for the floor size.
    pub(crate) const TIME_LIMIT_SECS: f64 = 20.0;

    pub(crate) fn new(physics: &Physics, desired_speed: f64) -> Result<Self, TaskError> {
        let model = physics.model();
        let hinges = (0..model.ffi().njnt as usize)
            .filter(|&j| model.jnt_type()[j] == mjtJoint::mjJNT_HINGE)
            .map(|j| {
                (
                    model.jnt_qposadr()[j] as usize,
                    model.jnt_dofadr()[j] as usize,
                )
            })
            .collect();
        let sensors_of = |kinds: &[mjtSensor]| -> Vec<usize> {
            (0..model.ffi().nsensor as usize)
                .filter(|&s| kinds.contains(&model.sensor_type()[s]))
                .collect()
        };
        let root = physics.id(MjtObjBase::mjOBJ_JOINT, "root")?;
        Ok(Self {
            desired_speed,
            torso: physics.id(MjtObjBase::mjOBJ_BODY, "torso")?,
            root_qpos: model.jnt_qposadr()[root] as usize,
            velocimeter: physics.id(MjtObjBase::mjOBJ_SENSOR, "velocimeter")?,
            hinges,
            imu: sensors_of(&[mjtSensor::mjSENS_GYRO, mjtSensor::mjSENS_ACCELEROMETER]),
            force_torque: sensors_of(&[mjtSensor::mjSENS_FORCE, mjtSensor::mjSENS_TORQUE]),
        })
    }

    pub(crate) fn obs_dim(&self, physics: &Physics) -> usize {
        let mut v = Vec::new();
        self.observe(physics, &mut v);
        v.len()
    }

    /// `_common_observations`, flattened: egocentric_state, torso_velocity, torso_upright, imu,
    /// force_torque (arcsinh-squashed).
    pub(crate) fn observe(&self, physics: &Physics, out: &mut Vec<f64>) {
        out.clear();
        out.extend(self.hinges.iter().map(|&(q, _)| physics.qpos()[q]));
        out.extend(self.hinges.iter().map(|&(_, d)| physics.qvel()[d]));
        out.extend_from_slice(physics.act());
        out.extend_from_slice(physics.sensor(self.velocimeter));
        out.push(physics.body_xmat(self.torso)[8]);
        for &s in &self.imu {
            out.extend_from_slice(physics.sensor(s));
        }
        for &s in &self.force_torque {
            out.extend(physics.sensor(s).iter().map(|x| x.asinh()));
        }
    }

    /// `Move.get_reward`: upright (linear, 0 upside down) times forward speed.
    pub(crate) fn reward(&self, physics: &Physics) -> f64 {
        let deviation = 0.0_f64.to_radians().cos();
        let upright = tolerance(
            physics.body_xmat(self.torso)[8],
            (deviation, f64::INFINITY),
            1.0 + deviation,
            Sigmoid::Linear,
            0.0,
        );
        let forward = physics.sensor(self.velocimeter)[0];
        let moving = tolerance(
            forward,
            (self.desired_speed, f64::INFINITY),
            self.desired_speed,
            Sigmoid::Linear,
            0.5,
        );
        upright * moving
    }

    /// `Move.initialize_episode`: a random orientation, then the lowest height (in 1 cm steps
    /// from the floor) at which the body touches nothing.
    pub(crate) fn reset(&self, physics: &mut Physics, rng: &mut Pcg64Mcg) -> Result<(), TaskError> {
        let orientation = normalized(std::array::from_fn(|_| StandardNormal.sample(rng)));
        let mut z = 0.0;
        for _ in 0..=10_000 {
            physics.reset_data();
            let root = self.root_qpos;
            let qpos = physics.qpos_mut();
            qpos[root..root + 3].copy_from_slice(&[0.0, 0.0, z]);
            qpos[root + 3..root + 7].copy_from_slice(&orientation);
            physics.forward_without_actuation();
            if physics.ncon() == 0 {
                physics.forward_without_actuation();
                return Ok(());
            }
            z += 0.01;
        }
        Err(TaskError::Model(
            "quadruped: no non-contacting start height found in 10000 tries".into(),
        ))
    }
}

/// A dm_control task: which domain, and its sub-steps per control step.
#[derive(Debug, Clone)]
pub(crate) enum DmControl {
    Humanoid(Humanoid),
    Quadruped(Quadruped),
}

impl DmControl {
    pub(crate) fn observe(&self, physics: &Physics, out: &mut Vec<f64>) {
        match self {
            Self::Humanoid(h) => h.observe(physics, out),
            Self::Quadruped(q) => q.observe(physics, out),
        }
    }

    pub(crate) fn reward(&self, physics: &Physics) -> f64 {
        match self {
            Self::Humanoid(h) => h.reward(physics),
            Self::Quadruped(q) => q.reward(physics),
        }
    }

    pub(crate) fn reset(&self, physics: &mut Physics, rng: &mut Pcg64Mcg) -> Result<(), TaskError> {
        match self {
            Self::Humanoid(h) => {
                h.reset(physics, rng);
                Ok(())
            }
            Self::Quadruped(q) => q.reset(physics, rng),
        }
    }

    /// dm_control's `reset_context` around a state write (after `mj_resetData`, done by the
    /// caller): write qpos and qvel, then the forward pass without actuation.
    pub(crate) fn set_state(&self, physics: &mut Physics, qpos: &[f64], qvel: &[f64]) {
        physics.qpos_mut().copy_from_slice(qpos);
        physics.qvel_mut().copy_from_slice(qvel);
        physics.forward_without_actuation();
    }

    pub(crate) fn obs_dim(&self, physics: &Physics) -> usize {
        match self {
            Self::Humanoid(h) => h.obs_dim(physics),
            Self::Quadruped(q) => q.obs_dim(physics),
        }
    }
}
